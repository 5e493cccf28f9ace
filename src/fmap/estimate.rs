//! Least-squares functional map from descriptors, Eq. (1)-(2) of the paper in the convention of
//! DESIGN.md §1:
//!
//! `C = argmin_X || (X A_M - A_N) D ||_F^2 + alpha || X Lambda_M - Lambda_N X ||_F^2`
//!
//! with `C` k_N x k_M (target coefficients -> source coefficients), `A_M = Phi_M^+ F_M` (k_M x q),
//! `A_N = Phi_N^+ F_N` (k_N x q), `D = diag(weights)` (q x q, identity by default) and
//! `Lambda_X = diag(lambda_X) / s` with `s` the largest eigenvalue of both truncated spectra
//! (so the commutativity term is scale-free and `alpha` is comparable across meshes).
//!
//! Both Laplacians are diagonal, so the objective separates over the rows `x_i` (1 x k_M) of X:
//! `x_i (A_M D^2 A_M^T + alpha diag_j (lambda_M,j - lambda_N,i)^2) = a_N,i D^2 A_M^T`,
//! one k_M x k_M symmetric positive (semi-)definite system per row, solved by Cholesky
//! (rayon over rows, `Par::Seq` inside). A ridge of `1e-12 * trace(G) / k_M` keeps the systems
//! definite when the descriptors do not span all of the target basis.

use super::FmapError;
use crate::cancel::CancelToken;
use faer::dyn_stack::{MemBuffer, MemStack};
use faer::{Accum, Mat, MatRef, Par};
use rayon::prelude::*;

/// Options of [`estimate`].
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default)]
pub struct EstimateOptions {
    /// Weight of the Laplacian commutativity term (on eigenvalues divided by the largest one).
    pub alpha: f64,
    /// Per-descriptor weights (the diagonal of D, length q); `None` = all ones.
    pub weights: Option<Vec<f64>>,
}

impl Default for EstimateOptions {
    fn default() -> Self {
        EstimateOptions {
            alpha: 1e-1,
            weights: None,
        }
    }
}

/// What [`estimate`] found.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct EstimateInfo {
    pub k_source: usize,
    pub k_target: usize,
    pub descriptors: usize,
    /// `|| (C A_M - A_N) D ||_F`.
    pub descriptor_residual: f64,
    /// `|| C Lambda_M - Lambda_N C ||_F` (normalised eigenvalues).
    pub commutativity_residual: f64,
    /// The eigenvalue scale `s`.
    pub eigenvalue_scale: f64,
}

/// Solve Eq. (1) row by row. `a_source` is `A_N` (k_N x q), `a_target` is `A_M` (k_M x q),
/// `evals_source`/`evals_target` have lengths k_N / k_M. Returns C (k_N x k_M). Polls `cancel` before the Gram matrices and before every row solve
/// ([`FmapError::Canceled`] when it is raised).
pub fn estimate(
    a_source: MatRef<'_, f64>,
    a_target: MatRef<'_, f64>,
    evals_source: &[f64],
    evals_target: &[f64],
    opts: &EstimateOptions,
    cancel: &CancelToken,
) -> Result<(Mat<f64>, EstimateInfo), FmapError> {
    let (kn, km, q) = (a_source.nrows(), a_target.nrows(), a_source.ncols());
    if a_target.ncols() != q {
        return Err(FmapError::DescriptorCount {
            source_count: q,
            target_count: a_target.ncols(),
        });
    }
    if evals_source.len() != kn || evals_target.len() != km {
        return Err(FmapError::Shape(format!(
            "eigenvalues ({} source, {} target) do not match the coefficient rows ({kn}, {km})",
            evals_source.len(),
            evals_target.len()
        )));
    }
    if kn == 0 || km == 0 {
        return Err(FmapError::Shape("empty basis".into()));
    }
    if opts.alpha.is_nan() || opts.alpha < 0.0 || !opts.alpha.is_finite() {
        return Err(FmapError::InvalidOption(format!(
            "alpha must be finite and >= 0, got {}",
            opts.alpha
        )));
    }
    let d2: Vec<f64> = match &opts.weights {
        Some(w) if w.len() != q => {
            return Err(FmapError::WeightsLength {
                expected: q,
                found: w.len(),
            });
        }
        Some(w) => {
            if let Some(i) = w.iter().position(|x| !x.is_finite()) {
                return Err(FmapError::InvalidOption(format!(
                    "descriptor weight {i} is not finite"
                )));
            }
            w.iter().map(|x| x * x).collect()
        }
        None => vec![1.0; q],
    };
    for (name, m) in [("source", a_source), ("target", a_target)] {
        for j in 0..m.ncols() {
            for i in 0..m.nrows() {
                if !m[(i, j)].is_finite() {
                    return Err(FmapError::NonFinite(format!(
                        "{name} descriptor coefficient ({i}, {j})"
                    )));
                }
            }
        }
    }
    cancel.check()?;
    let ne = NormalEquations::new(a_source, a_target, evals_source, evals_target, &d2);
    let (ln, lm, scale) = (&ne.ln, &ne.lm, ne.scale);
    let rows: Vec<Result<Vec<f64>, FmapError>> = (0..kn)
        .into_par_iter()
        .map(|i| {
            cancel.check()?;
            let l = ne.factor_row(i, opts.alpha)?;
            let mut rhs = Mat::from_fn(km, 1, |j, _| ne.r[(j, i)]);
            solve_factored(l.as_ref(), rhs.as_mut());
            Ok((0..km).map(|j| rhs[(j, 0)]).collect())
        })
        .collect();
    let mut c = Mat::zeros(kn, km);
    for (i, row) in rows.into_iter().enumerate() {
        let row = row?;
        for j in 0..km {
            c[(i, j)] = row[j];
        }
    }
    if let Some((i, j)) =
        (0..kn).find_map(|i| (0..km).find(|&j| !c[(i, j)].is_finite()).map(|j| (i, j)))
    {
        return Err(FmapError::NonFinite(format!("C entry ({i}, {j})")));
    }

    // Residuals.
    let mut res = Mat::zeros(kn, q);
    faer::linalg::matmul::matmul(
        res.as_mut(),
        Accum::Replace,
        c.as_ref(),
        a_target,
        1.0,
        Par::Seq,
    );
    let mut dres = 0.0;
    for j in 0..q {
        for i in 0..kn {
            dres += d2[j] * (res[(i, j)] - a_source[(i, j)]).powi(2);
        }
    }
    let mut cres = 0.0;
    for j in 0..km {
        for i in 0..kn {
            cres += (c[(i, j)] * (lm[j] - ln[i])).powi(2);
        }
    }
    let info = EstimateInfo {
        k_source: kn,
        k_target: km,
        descriptors: q,
        descriptor_residual: dres.sqrt(),
        commutativity_residual: cres.sqrt(),
        eigenvalue_scale: scale,
    };
    Ok((c, info))
}

/// The row systems of Eq. (1) for squared weights `d2` (module doc): `G = A_M D^2 A_M^T`
/// (k_M x k_M), `R = A_M D^2 A_N^T` (k_M x k_N), the eigenvalues divided by their scale `s`,
/// and the ridge `1e-12 trace(G) / k_M`. Row i solves `H_i x_i^T = R[:, i]` with
/// `H_i = G + diag_j(alpha (lambda_M,j - lambda_N,i)^2) + ridge I`.
pub(crate) struct NormalEquations {
    pub g: Mat<f64>,
    pub r: Mat<f64>,
    pub ln: Vec<f64>,
    pub lm: Vec<f64>,
    pub ridge: f64,
    /// The eigenvalue scale `s` (1 for an all-zero spectrum).
    pub scale: f64,
}

impl NormalEquations {
    /// Inputs as [`estimate`]'s, checked by the caller; `d2` has length q.
    pub fn new(
        a_source: MatRef<'_, f64>,
        a_target: MatRef<'_, f64>,
        evals_source: &[f64],
        evals_target: &[f64],
        d2: &[f64],
    ) -> NormalEquations {
        let (kn, km, q) = (a_source.nrows(), a_target.nrows(), a_source.ncols());
        let scale = evals_source
            .iter()
            .chain(evals_target)
            .fold(0.0f64, |m, &l| m.max(l.abs()));
        let s = if scale > 0.0 { 1.0 / scale } else { 1.0 };
        let ln: Vec<f64> = evals_source.iter().map(|l| l * s).collect();
        let lm: Vec<f64> = evals_target.iter().map(|l| l * s).collect();
        // G = A_M D^2 A_M^T (k_M x k_M), R = A_M D^2 A_N^T (k_M x k_N).
        let am_d = Mat::from_fn(km, q, |i, j| a_target[(i, j)] * d2[j]);
        let mut g = Mat::zeros(km, km);
        faer::linalg::matmul::matmul(
            g.as_mut(),
            Accum::Replace,
            am_d.as_ref(),
            a_target.transpose(),
            1.0,
            Par::Seq,
        );
        let mut r = Mat::zeros(km, kn);
        faer::linalg::matmul::matmul(
            r.as_mut(),
            Accum::Replace,
            am_d.as_ref(),
            a_source.transpose(),
            1.0,
            Par::Seq,
        );
        let trace: f64 = (0..km).map(|j| g[(j, j)]).sum();
        let ridge = 1e-12 * (trace / km as f64).max(f64::MIN_POSITIVE);
        NormalEquations {
            g,
            r,
            ln,
            lm,
            ridge,
            scale: if scale > 0.0 { scale } else { 1.0 },
        }
    }

    /// The Cholesky factor (lower) of `H_i`.
    pub fn factor_row(&self, i: usize, alpha: f64) -> Result<Mat<f64>, FmapError> {
        let mut sys = self.g.clone();
        for j in 0..self.lm.len() {
            sys[(j, j)] += alpha * (self.lm[j] - self.ln[i]).powi(2) + self.ridge;
        }
        factor_spd(sys).map_err(|_| FmapError::NotPositiveDefinite { row: i })
    }
}

/// Solve `sys x = rhs` in place for a symmetric positive definite `sys` (lower triangle used).
pub(crate) fn solve_spd(sys: Mat<f64>, rhs: faer::MatMut<'_, f64>) -> Result<(), ()> {
    let l = factor_spd(sys)?;
    solve_factored(l.as_ref(), rhs);
    Ok(())
}

/// The Cholesky factor of a symmetric positive definite `sys` (lower triangle used), in place.
pub(crate) fn factor_spd(mut sys: Mat<f64>) -> Result<Mat<f64>, ()> {
    use faer::linalg::cholesky::llt;
    let n = sys.nrows();
    let mut mem = MemBuffer::new(llt::factor::cholesky_in_place_scratch::<f64>(
        n,
        Par::Seq,
        Default::default(),
    ));
    let stack = MemStack::new(&mut mem);
    llt::factor::cholesky_in_place(
        sys.as_mut(),
        Default::default(),
        Par::Seq,
        stack,
        Default::default(),
    )
    .map_err(|_| ())?;
    Ok(sys)
}

/// Solve `L L^T x = rhs` in place with the factor of [`factor_spd`].
pub(crate) fn solve_factored(l: MatRef<'_, f64>, rhs: faer::MatMut<'_, f64>) {
    use faer::linalg::cholesky::llt;
    let n = l.nrows();
    let mut mem = MemBuffer::new(llt::solve::solve_in_place_scratch::<f64>(
        n,
        rhs.ncols(),
        Par::Seq,
    ));
    let stack = MemStack::new(&mut mem);
    llt::solve::solve_in_place(l, rhs, Par::Seq, stack);
}

#[cfg(test)]
mod tests {
    use super::*;

    fn lcg(seed: u64) -> impl FnMut() -> f64 {
        let mut rng = crate::linalg::Rng::lcg(seed);
        move || rng.uniform() - 0.5
    }

    /// The row-decoupled solution equals the direct least-squares solution of the full problem
    /// `min || [ (A_M D)^T ⊗ I ; sqrt(alpha) diag(lambda_M,j - lambda_N,i) ] vec(X) - [...] ||`.
    #[test]
    fn decoupled_rows_solve_the_full_least_squares_problem() {
        let mut rnd = lcg(7);
        let (kn, km, q) = (4, 5, 9);
        let an = Mat::from_fn(kn, q, |_, _| rnd());
        let am = Mat::from_fn(km, q, |_, _| rnd());
        let ln: Vec<f64> = (0..kn).map(|i| i as f64 * 0.7).collect();
        let lm: Vec<f64> = (0..km).map(|i| i as f64 * 0.6 + 0.1).collect();
        let w: Vec<f64> = (0..q).map(|j| 0.5 + 0.1 * j as f64).collect();
        let opts = EstimateOptions {
            alpha: 0.3,
            weights: Some(w.clone()),
        };
        let (c, info) = estimate(
            an.as_ref(),
            am.as_ref(),
            &ln,
            &lm,
            &opts,
            &CancelToken::never(),
        )
        .unwrap();
        let s = info.eigenvalue_scale;
        // Unknown vec(X) with index i * km + j; rows: kn*q descriptor rows, kn*km commutativity rows.
        let nu = kn * km;
        let nr = kn * q + kn * km;
        let mut big = Mat::<f64>::zeros(nr, nu);
        let mut rhs = Mat::<f64>::zeros(nr, 1);
        for i in 0..kn {
            for t in 0..q {
                let row = i * q + t;
                for j in 0..km {
                    big[(row, i * km + j)] = am[(j, t)] * w[t];
                }
                rhs[(row, 0)] = an[(i, t)] * w[t];
            }
            for j in 0..km {
                let row = kn * q + i * km + j;
                big[(row, i * km + j)] = 0.3f64.sqrt() * (lm[j] - ln[i]) / s;
            }
        }
        // Normal equations of the big problem.
        let ata = big.transpose() * &big;
        let mut atb = big.transpose() * &rhs;
        solve_spd(ata, atb.as_mut()).unwrap();
        for i in 0..kn {
            for j in 0..km {
                assert!((c[(i, j)] - atb[(i * km + j, 0)]).abs() < 1e-9);
            }
        }
        // It is a minimum: perturbing C increases the objective.
        let obj = |x: &Mat<f64>| {
            let mut v = 0.0;
            for i in 0..kn {
                for t in 0..q {
                    let p: f64 = (0..km).map(|j| x[(i, j)] * am[(j, t)]).sum();
                    v += (w[t] * (p - an[(i, t)])).powi(2);
                }
                for j in 0..km {
                    v += 0.3 * (x[(i, j)] * (lm[j] - ln[i]) / s).powi(2);
                }
            }
            v
        };
        let f0 = obj(&c);
        let mut c2 = c.clone();
        c2[(1, 2)] += 1e-3;
        assert!(obj(&c2) > f0);
    }

    #[test]
    fn bad_inputs_are_refused() {
        let a = Mat::<f64>::zeros(3, 4);
        let b = Mat::<f64>::zeros(3, 5);
        let l = [0.0, 1.0, 2.0];
        assert!(matches!(
            estimate(
                a.as_ref(),
                b.as_ref(),
                &l,
                &l,
                &EstimateOptions::default(),
                &CancelToken::never()
            ),
            Err(FmapError::DescriptorCount { .. })
        ));
        let opts = EstimateOptions {
            alpha: 1.0,
            weights: Some(vec![1.0; 3]),
        };
        assert!(matches!(
            estimate(a.as_ref(), a.as_ref(), &l, &l, &opts, &CancelToken::never()),
            Err(FmapError::WeightsLength { .. })
        ));
    }
}
