//! Dense helpers shared by the numerical modules (faer): products, the small Cholesky and
//! triangular inverse behind Cholesky-QR, and the symmetric eigensolver.
//!
//! Every faer kernel runs with `Par::Seq`. Where a caller gives a thread budget (`Par`), the
//! products ([`matmul_par`], [`mm_par`], [`cholqr_pass_par`]) split their **output** into panels
//! computed in parallel by sequential GEMMs, instead of passing the `Par` to faer: faer's own
//! parallel GEMM ran 1.2-12x slower than the sequential one on the tall-skinny shapes of the
//! eigensolver (2-core machine, 2026-12-22: `300 x 12500 · 12500 x 12` in 89 ms against 7.6 ms;
//! NOTES-numerics saw the same on a Gram product), and splitting the output
//! keeps every entry's arithmetic that of one sequential call, so results are bit-identical
//! whatever the thread count (tested below).

use faer::linalg::evd::EvdError;
use faer::linalg::matmul::matmul;
use faer::{Accum, Mat, MatMut, MatRef, Par};

/// `a * b` (sequential GEMM): (m x p) * (p x n) -> m x n.
pub fn mm(a: MatRef<'_, f64>, b: MatRef<'_, f64>) -> Mat<f64> {
    mm_par(a, b, Par::Seq)
}

/// `a * b` (m x p) * (p x n) -> m x n with the thread budget `par` ([`matmul_par`]).
pub fn mm_par(a: MatRef<'_, f64>, b: MatRef<'_, f64>, par: Par) -> Mat<f64> {
    let mut c = Mat::zeros(a.nrows(), b.ncols());
    matmul_par(c.as_mut(), Accum::Replace, a, b, 1.0, par);
    c
}

/// Products below this many multiply-adds run in one sequential call (a rayon split costs a
/// few microseconds).
const PAR_MIN_FLOPS: usize = 1 << 17;

/// `dst = alpha a b` (`Accum::Replace`) or `dst += alpha a b` (`Accum::Add`), shapes
/// (m x n) = (m x p) (p x n), with the budget `par`: `Par::Seq` is one sequential faer GEMM;
/// `Par::Rayon(t)` splits the rows of `dst` (and `a`) into `t` panels (a multiple of 8 rows)
/// computed by sequential GEMMs on the current rayon pool. Each entry is accumulated over `p`
/// exactly as in the one sequential call (faer's kernels block the shared dimension
/// independently of the row tiling), so the result is bit-identical for every `par` (tested on
/// the eigensolver's shapes). Outputs of fewer than 16 rows stay sequential: splitting their
/// columns changed the last bits of small Gram matrices (`w^T w`, 7 x 3001 x 7).
pub fn matmul_par(
    dst: MatMut<'_, f64>,
    accum: Accum,
    a: MatRef<'_, f64>,
    b: MatRef<'_, f64>,
    alpha: f64,
    par: Par,
) {
    let t = par.degree().max(1);
    let work = dst
        .nrows()
        .saturating_mul(dst.ncols())
        .saturating_mul(a.ncols());
    if t == 1 || work < PAR_MIN_FLOPS {
        matmul(dst, accum, a, b, alpha, Par::Seq);
    } else {
        split_matmul(dst, accum, a, b, alpha, t);
    }
}

fn split_matmul(
    dst: MatMut<'_, f64>,
    accum: Accum,
    a: MatRef<'_, f64>,
    b: MatRef<'_, f64>,
    alpha: f64,
    t: usize,
) {
    let m = dst.nrows();
    let t0 = t / 2;
    if t <= 1 || m < 16 {
        matmul(dst, accum, a, b, alpha, Par::Seq);
        return;
    }
    // the first t0 of t row panels, rounded to a multiple of 8 rows
    let h = ((m * t0 / t).div_ceil(8) * 8).clamp(8, m - 1);
    let (top, bot) = dst.split_at_row_mut(h);
    let (at, ab) = a.split_at_row(h);
    rayon::join(
        || split_matmul(top, accum, at, b, alpha, t0),
        || split_matmul(bot, accum, ab, b, alpha, t - t0),
    );
}

/// `x . y` over the shorter length, with four partial sums in a fixed order (lane `i mod 4`,
/// then `(s0 + s1) + (s2 + s3)`, then the tail): vectorisable and reproducible.
#[inline]
pub fn dot(x: &[f64], y: &[f64]) -> f64 {
    let mut acc = [0.0; 4];
    let (xc, yc) = (x.chunks_exact(4), y.chunks_exact(4));
    let (xr, yr) = (xc.remainder(), yc.remainder());
    for (a, b) in xc.zip(yc) {
        for q in 0..4 {
            acc[q] += a[q] * b[q];
        }
    }
    let mut s = (acc[0] + acc[1]) + (acc[2] + acc[3]);
    for (a, b) in xr.iter().zip(yr) {
        s += a * b;
    }
    s
}

/// Cholesky factor `R` (upper triangular, positive diagonal) of a small symmetric positive
/// definite `g = R^T R` (d x d, the upper triangle is read); `None` if a pivot is not positive
/// and finite.
pub fn cholesky_upper(g: &Mat<f64>) -> Option<Mat<f64>> {
    let d = g.nrows();
    let mut r = Mat::<f64>::zeros(d, d);
    for j in 0..d {
        let mut s = g[(j, j)];
        for p in 0..j {
            s -= r[(p, j)] * r[(p, j)];
        }
        if !(s > 0.0 && s.is_finite()) {
            return None;
        }
        let rjj = s.sqrt();
        r[(j, j)] = rjj;
        for i in j + 1..d {
            let mut t = g[(j, i)];
            for p in 0..j {
                t -= r[(p, j)] * r[(p, i)];
            }
            r[(j, i)] = t / rjj;
        }
    }
    Some(r)
}

/// Inverse of an upper triangular matrix with non-zero diagonal (back substitution, column by
/// column).
pub fn upper_inverse(r: &Mat<f64>) -> Mat<f64> {
    let d = r.nrows();
    let mut x = Mat::<f64>::zeros(d, d);
    for j in 0..d {
        x[(j, j)] = 1.0 / r[(j, j)];
        for i in (0..j).rev() {
            let mut s = 0.0;
            for p in i + 1..=j {
                s += r[(i, p)] * x[(p, j)];
            }
            x[(i, j)] = -s / r[(i, i)];
        }
    }
    x
}

/// One Cholesky-QR pass on a tall block `w` (n x b): `w <- w R^{-1}` with `w^T w = R^T R`, so
/// the new columns are orthonormal up to `cond(w)^2 eps`; returns `R` (b x b), or `None` (and
/// `w` unchanged) when `w^T w` is not numerically positive definite. Run it twice (CholQR2)
/// for orthonormality to working precision.
pub fn cholqr_pass(w: &mut Mat<f64>) -> Option<Mat<f64>> {
    cholqr_pass_par(w, Par::Seq)
}

/// [`cholqr_pass`] with its two products under the budget `par` (bit-identical results).
pub fn cholqr_pass_par(w: &mut Mat<f64>, par: Par) -> Option<Mat<f64>> {
    let b = w.ncols();
    let mut g = Mat::<f64>::zeros(b, b);
    matmul_par(
        g.as_mut(),
        Accum::Replace,
        w.transpose(),
        w.as_ref(),
        1.0,
        par,
    );
    let r = cholesky_upper(&g)?;
    let rinv = upper_inverse(&r);
    *w = mm_par(w.as_ref(), rinv.as_ref(), par);
    Some(r)
}

/// Eigen-decomposition `m = U diag(s) U^T` of a symmetric matrix (d x d, the lower triangle is
/// read): eigenvalues ascending and the orthonormal eigenvectors as columns, `Par::Seq`.
pub fn symmetric_evd(m: MatRef<'_, f64>) -> Result<(Vec<f64>, Mat<f64>), EvdError> {
    let d = m.nrows();
    let par = Par::Seq;
    let mut s = faer::diag::Diag::<f64>::zeros(d);
    let mut u = Mat::<f64>::zeros(d, d);
    let mut mem =
        faer::dyn_stack::MemBuffer::new(faer::linalg::evd::self_adjoint_evd_scratch::<f64>(
            d,
            faer::linalg::evd::ComputeEigenvectors::Yes,
            par,
            Default::default(),
        ));
    faer::linalg::evd::self_adjoint_evd(
        m,
        s.as_mut(),
        Some(u.as_mut()),
        par,
        faer::dyn_stack::MemStack::new(&mut mem),
        Default::default(),
    )?;
    Ok(((0..d).map(|i| s[i]).collect(), u))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::linalg::Rng;

    fn random(n: usize, m: usize, seed: u64) -> Mat<f64> {
        let mut rng = Rng::new(seed);
        Mat::from_fn(n, m, |_, _| rng.uniform() - 0.5)
    }

    #[test]
    fn cholqr_twice_orthonormalises_and_reconstructs() {
        let w0 = random(50, 6, 1);
        let mut w = w0.clone();
        let r1 = cholqr_pass(&mut w).unwrap();
        let r2 = cholqr_pass(&mut w).unwrap();
        let gram = mm(w.transpose(), w.as_ref());
        assert!((&gram - Mat::<f64>::identity(6, 6)).norm_max() < 1e-13);
        // w0 = Q R2 R1, R upper triangular with positive diagonal
        let r = mm(r2.as_ref(), r1.as_ref());
        assert!((mm(w.as_ref(), r.as_ref()) - &w0).norm_max() < 1e-13);
        for j in 0..6 {
            assert!(r[(j, j)] > 0.0);
            for i in j + 1..6 {
                assert_eq!(r[(i, j)], 0.0);
            }
        }
        let ri = upper_inverse(&r);
        assert!((mm(r.as_ref(), ri.as_ref()) - Mat::<f64>::identity(6, 6)).norm_max() < 1e-12);
        // a rank-deficient block (a zero column) is refused and left as it was
        let mut bad = Mat::from_fn(20, 2, |i, j| if j == 0 { i as f64 } else { 0.0 });
        let copy = bad.clone();
        assert!(cholqr_pass(&mut bad).is_none());
        assert_eq!(bad, copy);
    }

    fn bits(m: &Mat<f64>) -> Vec<u64> {
        (0..m.ncols())
            .flat_map(|j| (0..m.nrows()).map(move |i| (i, j)))
            .map(|(i, j)| m[(i, j)].to_bits())
            .collect()
    }

    /// The shapes of the eigensolver (Gram `V^T W`, update `W - V C`, Ritz vectors `V S`,
    /// Cholesky-QR), with odd sizes: splitting the output over 2, 3 and 7 panels gives the
    /// bits of the sequential product.
    #[test]
    fn parallel_products_are_bit_identical_to_sequential() {
        let v = random(3001, 45, 3);
        let w = random(3001, 7, 4);
        let c = random(45, 7, 5);
        let s = random(45, 33, 6);
        for par in [Par::rayon(2), Par::rayon(3), Par::rayon(7)] {
            assert_eq!(
                bits(&mm(v.transpose(), w.as_ref())),
                bits(&mm_par(v.transpose(), w.as_ref(), par))
            );
            assert_eq!(
                bits(&mm(v.as_ref(), s.as_ref())),
                bits(&mm_par(v.as_ref(), s.as_ref(), par))
            );
            let (mut w1, mut w2) = (w.clone(), w.clone());
            matmul_par(
                w1.as_mut(),
                Accum::Add,
                v.as_ref(),
                c.as_ref(),
                -1.0,
                Par::Seq,
            );
            matmul_par(w2.as_mut(), Accum::Add, v.as_ref(), c.as_ref(), -1.0, par);
            assert_eq!(bits(&w1), bits(&w2));
            let (mut q1, mut q2) = (w.clone(), w.clone());
            let r1 = cholqr_pass(&mut q1).unwrap();
            let r2 = cholqr_pass_par(&mut q2, par).unwrap();
            assert_eq!((bits(&q1), bits(&r1)), (bits(&q2), bits(&r2)));
        }
    }

    #[test]
    fn symmetric_evd_is_ascending_and_diagonalises() {
        let a = random(7, 7, 2);
        let s = Mat::from_fn(7, 7, |i, j| a[(i, j)] + a[(j, i)]);
        let (ev, u) = symmetric_evd(s.as_ref()).unwrap();
        assert!(ev.windows(2).all(|w| w[0] <= w[1]));
        let d = Mat::from_fn(7, 7, |i, j| if i == j { ev[i] } else { 0.0 });
        let back = mm(mm(u.as_ref(), d.as_ref()).as_ref(), u.transpose());
        assert!((back - &s).norm_max() < 1e-13);
        let x: Vec<f64> = (0..11).map(|i| i as f64).collect();
        assert_eq!(dot(&x, &x), (0..11).map(|i| (i * i) as f64).sum::<f64>());
    }
}
