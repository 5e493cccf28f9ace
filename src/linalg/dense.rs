//! Dense helpers shared by the numerical modules (faer, every kernel `Par::Seq`): products, the
//! small Cholesky and triangular inverse behind Cholesky-QR, and the symmetric eigensolver.
//! Parallelise at the caller's level.

use faer::linalg::evd::EvdError;
use faer::linalg::matmul::matmul;
use faer::{Accum, Mat, MatRef, Par};

/// `a * b` (sequential GEMM): (m x p) * (p x n) -> m x n.
pub fn mm(a: MatRef<'_, f64>, b: MatRef<'_, f64>) -> Mat<f64> {
    let mut c = Mat::zeros(a.nrows(), b.ncols());
    matmul(c.as_mut(), Accum::Replace, a, b, 1.0, Par::Seq);
    c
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
    let b = w.ncols();
    let mut g = Mat::<f64>::zeros(b, b);
    matmul(
        g.as_mut(),
        Accum::Replace,
        w.transpose(),
        w.as_ref(),
        1.0,
        Par::Seq,
    );
    let r = cholesky_upper(&g)?;
    let rinv = upper_inverse(&r);
    *w = mm(w.as_ref(), rinv.as_ref());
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
