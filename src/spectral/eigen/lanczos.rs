//! Shift-invert block Lanczos with full reorthogonalisation and thick restart (module doc of
//! [`super`] for the method).

use super::{EigenStats, SpectralError};
use crate::cancel::CancelToken;
use crate::linalg::{cholqr_pass_par, dot, hash_uniform, matmul_par, symmetric_evd};
use faer::linalg::matmul::matmul;
use faer::{Accum, Mat, MatMut, MatRef, Par};
use std::time::Instant;

/// The problem and the parameters of one run: the symmetric positive semi-definite operator `M`
/// (n x n, applied in place to a block of columns, e.g. `A^{1/2} K^{-1} A^{1/2}` of the
/// shift-invert Laplace-Beltrami problem or of the dual problem of the Hodge basis), whose `nw`
/// largest eigenvalues orthogonal to the kernel block `z` are wanted.
pub(crate) struct LanczosSetup<'a> {
    /// Dimension of the operator.
    pub n: usize,
    /// `x <- M x` for a block `x` (n x b); the same arithmetic per column whatever the block.
    pub apply: &'a (dyn Fn(MatMut<'_, f64>) + Sync),
    /// Kernel basis (u coordinates), orthonormal.
    pub z: MatRef<'a, f64>,
    pub nw: usize,
    pub b: usize,
    pub m_max: usize,
    pub tol: f64,
    pub max_restarts: usize,
    pub seed: u64,
    pub cluster_tol: f64,
    /// Thread budget of the products against the basis (Gram-Schmidt, Ritz vectors, restarts)
    /// and of Cholesky-QR; results are bit-identical for every value
    /// ([`crate::linalg::matmul_par`]). The operator `apply` has its own.
    pub par: Par,
}

/// `w -= basis (basis^T w)` twice (CGS2); the coefficients are added to `coef` when given.
fn orth_against(
    basis: MatRef<'_, f64>,
    mut w: MatMut<'_, f64>,
    mut coef: Option<MatMut<'_, f64>>,
    par: Par,
) {
    if basis.ncols() == 0 {
        return;
    }
    let mut c = Mat::<f64>::zeros(basis.ncols(), w.ncols());
    for _ in 0..2 {
        matmul_par(
            c.as_mut(),
            Accum::Replace,
            basis.transpose(),
            w.as_ref(),
            1.0,
            par,
        );
        matmul_par(w.as_mut(), Accum::Add, basis, c.as_ref(), -1.0, par);
        if let Some(cf) = coef.as_mut() {
            for j in 0..c.ncols() {
                for i in 0..c.nrows() {
                    cf[(i, j)] += c[(i, j)];
                }
            }
        }
    }
}

/// Orthogonalise `w` against `basis` (all columns), adding the coefficients to `coef`: one
/// classical Gram-Schmidt pass against the columns `local..` (in exact Lanczos arithmetic `w`
/// only has components there), then full passes against every column until no column lost
/// more than half its norm in the last pass (the "twice is enough" criterion of DGKS), at most
/// three. Returns the number of full passes.
fn orth_local_then_full(
    basis: MatRef<'_, f64>,
    local: usize,
    mut w: MatMut<'_, f64>,
    mut coef: MatMut<'_, f64>,
    par: Par,
) -> usize {
    let m = basis.ncols();
    let b = w.ncols();
    if m == 0 {
        return 0;
    }
    fn pass(
        basis: MatRef<'_, f64>,
        cols: usize,
        w: &mut MatMut<'_, f64>,
        coef: &mut MatMut<'_, f64>,
        par: Par,
    ) {
        let (m, b) = (basis.ncols(), w.ncols());
        let sub = basis.subcols(cols, m - cols);
        let mut cf = Mat::<f64>::zeros(m - cols, b);
        matmul_par(
            cf.as_mut(),
            Accum::Replace,
            sub.transpose(),
            w.as_ref(),
            1.0,
            par,
        );
        matmul_par(w.as_mut(), Accum::Add, sub, cf.as_ref(), -1.0, par);
        for j in 0..b {
            for i in 0..m - cols {
                coef[(cols + i, j)] += cf[(i, j)];
            }
        }
    }
    if local > 0 && local < m {
        pass(basis, local, &mut w, &mut coef, par);
    }
    let mut passes = 0;
    loop {
        let before: Vec<f64> = (0..b).map(|j| w.as_ref().col(j).norm_l2()).collect();
        pass(basis, 0, &mut w, &mut coef, par);
        passes += 1;
        let ok = (0..b).all(|j| w.as_ref().col(j).norm_l2() >= 0.5 * before[j]);
        if ok || passes >= 3 {
            return passes;
        }
    }
}

/// Orthonormalise the block `w` (already orthogonal to `prev`): `w_in = w_out R`. Columns whose
/// norm fell below `1e-9` of `ref_norms` (their norm before the orthogonalisation against
/// `prev`) are replaced by random vectors orthogonal to `prev` and to the block (their column
/// of R is zero): that only happens at a Krylov breakdown. Returns R and whether the robust
/// (Gram-Schmidt) path was needed.
fn orthonormalize_block(
    w: &mut Mat<f64>,
    prev: MatRef<'_, f64>,
    ref_norms: &[f64],
    seed: u64,
    counter: &mut u64,
    par: Par,
) -> (Mat<f64>, bool) {
    let b = w.ncols();
    let n = w.nrows();
    let norms: Vec<f64> = (0..b).map(|j| w.col(j).norm_l2()).collect();
    let healthy = (0..b).all(|j| norms[j].is_finite() && norms[j] > 1e-8 * ref_norms[j]);
    if healthy {
        // Cholesky-QR twice on the block with unit columns: R = R2 R1 diag(norms).
        let saved = w.clone();
        for (j, &nj) in norms.iter().enumerate() {
            for x in w.col_as_slice_mut(j) {
                *x /= nj;
            }
        }
        if let Some(r1) = cholqr_pass_par(w, par) {
            let d = (0..b).map(|j| r1[(j, j)]).fold(f64::INFINITY, f64::min);
            if d > 1e-5
                && let Some(r2) = cholqr_pass_par(w, par)
            {
                let mut r = Mat::<f64>::zeros(b, b);
                matmul(
                    r.as_mut(),
                    Accum::Replace,
                    r2.as_ref(),
                    r1.as_ref(),
                    1.0,
                    Par::Seq,
                );
                for (j, &nj) in norms.iter().enumerate() {
                    for i in 0..b {
                        r[(i, j)] *= nj;
                    }
                }
                return (r, false);
            }
        }
        *w = saved;
    }
    // Robust path: modified Gram-Schmidt (twice) with replacement of deficient columns.
    let mut r = Mat::<f64>::zeros(b, b);
    for j in 0..b {
        let mut x: Vec<f64> = w.col_as_slice(j).to_vec();
        for _ in 0..2 {
            for i in 0..j {
                let wi = w.col_as_slice(i);
                let d = dot(wi, &x);
                for (xp, wp) in x.iter_mut().zip(wi) {
                    *xp -= d * wp;
                }
                r[(i, j)] += d;
            }
        }
        let mut nrm = dot(&x, &x).sqrt();
        if nrm > 1e-9 * ref_norms[j] && nrm.is_finite() {
            r[(j, j)] = nrm;
        } else {
            for i in 0..b {
                r[(i, j)] = 0.0;
            }
            loop {
                let mut y =
                    Mat::from_fn(n, 1, |p, _| hash_uniform(seed ^ 0x77, p, *counter as usize));
                *counter += 1;
                let y0 = y.col(0).norm_l2();
                orth_against(prev, y.as_mut(), None, par);
                x = y.col_as_slice(0).to_vec();
                for _ in 0..2 {
                    for i in 0..j {
                        let wi = w.col_as_slice(i);
                        let d = dot(wi, &x);
                        for (xp, wp) in x.iter_mut().zip(wi) {
                            *xp -= d * wp;
                        }
                    }
                }
                nrm = dot(&x, &x).sqrt();
                if nrm > 1e-3 * y0 {
                    break;
                }
            }
        }
        for (wp, xp) in w.col_as_slice_mut(j).iter_mut().zip(&x) {
            *wp = xp / nrm;
        }
    }
    (r, true)
}

/// Returns `(theta descending, u = Ritz vectors (n x nw), cut_in_cluster)`. `stats.sigma` is
/// the shift of the reported eigenvalues `lambda = sigma + 1 / theta` (used to decide
/// `cut_in_cluster`); `stats` also receives the counts and the operator / orthogonalisation /
/// Rayleigh-Ritz times.
pub(crate) fn block_lanczos(
    s: &LanczosSetup<'_>,
    cancel: &CancelToken,
    stats: &mut EigenStats,
) -> Result<(Vec<f64>, Mat<f64>, bool), SpectralError> {
    let n = s.n;
    let c = s.z.ncols();
    let (b, m_max, nw) = (s.b, s.m_max, s.nw);
    // V = [Z | Krylov basis (m_max + b columns)]; H indexes Krylov columns only.
    let mut v = Mat::<f64>::zeros(n, c + m_max + b);
    v.subcols_mut(0, c).copy_from(s.z);
    let mut h = Mat::<f64>::zeros(m_max + b, m_max);
    let mut counter: u64 = 1 << 32;

    let mut w = Mat::from_fn(n, b, |i, j| hash_uniform(s.seed, i, j));
    let ref_norms: Vec<f64> = (0..b).map(|j| w.col(j).norm_l2()).collect();
    orth_against(s.z, w.as_mut(), None, s.par);
    let _ = orthonormalize_block(&mut w, s.z, &ref_norms, s.seed, &mut counter, s.par);
    v.subcols_mut(c, b).copy_from(&w);
    let (mut nexp, mut nv) = (0usize, b); // Krylov columns expanded / stored
    // Rayleigh-Ritz schedule (block counts): the first once the basis holds 1.5 nw vectors,
    // then predicted from the convergence rate seen so far (RR costs O(m^3)).
    let mut next_rr = (3 * nw).div_ceil(2 * b).max(1);
    let mut last_rr = (0usize, 0usize); // (block applications, converged count)

    loop {
        cancel.check()?;
        // W = A^{1/2} K^{-1} A^{1/2} X for the last block X.
        let t = Instant::now();
        let mut w = v.subcols(c + nexp, b).to_owned();
        (s.apply)(w.as_mut());
        stats.block_applications += 1;
        stats.op_s += t.elapsed().as_secs_f64();
        let t = Instant::now();
        let ref_norms: Vec<f64> = (0..b).map(|j| w.col(j).norm_l2()).collect();
        let mut coef = Mat::<f64>::zeros(c + nv, b);
        let local = (c + nexp).saturating_sub(b).max(c);
        stats.full_passes += orth_local_then_full(
            v.subcols(0, c + nv),
            local,
            w.as_mut(),
            coef.as_mut(),
            s.par,
        );
        h.submatrix_mut(0, nexp, nv, b)
            .copy_from(coef.submatrix(c, 0, nv, b));
        let (r, robust) = orthonormalize_block(
            &mut w,
            v.subcols(0, c + nv),
            &ref_norms,
            s.seed,
            &mut counter,
            s.par,
        );
        stats.robust_blocks += robust as usize;
        h.submatrix_mut(nv, nexp, b, b).copy_from(&r);
        v.subcols_mut(c + nv, b).copy_from(&w);
        nexp = nv;
        nv += b;
        stats.orth_s += t.elapsed().as_secs_f64();

        let full = nexp + b > m_max;
        if !(full || (nexp >= nw + b && stats.block_applications >= next_rr)) {
            continue;
        }
        stats.rayleigh_ritz += 1;
        let t = Instant::now();
        // Rayleigh-Ritz on the symmetric part of H[0..nexp, 0..nexp].
        let hs = Mat::from_fn(nexp, nexp, |i, j| 0.5 * (h[(i, j)] + h[(j, i)]));
        let (theta_asc, sv) = symmetric_evd(hs.as_ref()).map_err(|e| {
            SpectralError::NoConvergence(format!("Rayleigh-Ritz eigensolver: {e:?}"))
        })?;
        // residual estimates ||H[nexp..nv, 0..nexp] s_i||
        let mut bs = Mat::<f64>::zeros(b, nexp);
        matmul(
            bs.as_mut(),
            Accum::Replace,
            h.submatrix(nexp, 0, b, nexp),
            sv.as_ref(),
            1.0,
            Par::Seq,
        );
        let est = |col: usize| bs.col(col).norm_l2();
        // wanted: the nw largest theta, i.e. columns nexp-1 down to nexp-nw
        let nconv = (0..nw)
            .filter(|&q| {
                let col = nexp - 1 - q;
                let th = theta_asc[col];
                th > 0.0 && est(col) <= s.tol * th
            })
            .count();
        {
            let blocks = stats.block_applications;
            let (gained, spent) = (nconv.saturating_sub(last_rr.1), blocks - last_rr.0);
            let interval = if gained > 0 {
                ((nw - nconv) * spent).div_ceil(gained) * 3 / 4
            } else {
                nw / (4 * b)
            };
            next_rr = blocks + interval.clamp(1, 8);
            last_rr = (blocks, nconv);
        }
        if nconv == nw {
            let cols: Vec<usize> = (0..nw).map(|q| nexp - 1 - q).collect();
            let theta: Vec<f64> = cols.iter().map(|&cl| theta_asc[cl]).collect();
            let sel = Mat::from_fn(nexp, nw, |i, j| sv[(i, cols[j])]);
            let mut u = Mat::<f64>::zeros(n, nw);
            matmul_par(
                u.as_mut(),
                Accum::Replace,
                v.subcols(c, nexp),
                sel.as_ref(),
                1.0,
                s.par,
            );
            // is the next Ritz value (if well converged) in the same cluster as the last one?
            let cut = nexp > nw && {
                let (tk, tn) = (theta_asc[nexp - nw], theta_asc[nexp - nw - 1]);
                let (lk, ln) = (stats.sigma + 1.0 / tk, stats.sigma + 1.0 / tn);
                est(nexp - nw - 1) <= 1e3 * s.tol * tn
                    && (ln - lk).abs() <= s.cluster_tol * lk.abs().max(ln.abs())
            };
            stats.rr_s += t.elapsed().as_secs_f64();
            return Ok((theta, u, cut));
        }
        if !full {
            stats.rr_s += t.elapsed().as_secs_f64();
            continue;
        }
        if stats.restarts >= s.max_restarts {
            return Err(SpectralError::NoConvergence(format!(
                "{nconv} of {nw} eigenpairs converged after {} restarts (basis {m_max}, block {b})",
                stats.restarts
            )));
        }
        stats.restarts += 1;
        // Thick restart: keep the p largest Ritz vectors and the last block.
        let p = (nw + (m_max - nw) / 2).min(m_max - b);
        let cols: Vec<usize> = (0..p).map(|q| nexp - 1 - q).collect();
        let sel = Mat::from_fn(nexp, p, |i, j| sv[(i, cols[j])]);
        let mut y = Mat::<f64>::zeros(n, p);
        matmul_par(
            y.as_mut(),
            Accum::Replace,
            v.subcols(c, nexp),
            sel.as_ref(),
            1.0,
            s.par,
        );
        let last = v.subcols(c + nexp, b).to_owned();
        let mut bnew = Mat::<f64>::zeros(b, p);
        matmul(
            bnew.as_mut(),
            Accum::Replace,
            h.submatrix(nexp, 0, b, nexp),
            sel.as_ref(),
            1.0,
            Par::Seq,
        );
        v.subcols_mut(c, p).copy_from(&y);
        v.subcols_mut(c + p, b).copy_from(&last);
        h.fill(0.0);
        for (j, &cl) in cols.iter().enumerate() {
            h[(j, j)] = theta_asc[cl];
        }
        h.submatrix_mut(p, 0, b, p).copy_from(&bnew);
        nexp = p;
        nv = p + b;
        stats.rr_s += t.elapsed().as_secs_f64();
    }
}
