//! Matrix exponential by scaling and squaring with a degree-13 Padé approximant (Higham 2005,
//! "The scaling and squaring method for the matrix exponential revisited"), and its Fréchet
//! derivative `L_exp(A, E) = d/dh exp(A + h E)|_{h=0}` by the complex-free algorithm of
//! Al-Mohy & Higham 2009 ("Computing the Fréchet derivative of the matrix exponential", Alg. 6.4),
//! which differentiates the same Padé/squaring recurrences.
//!
//! All products run with `Par::Seq` (NOTES-numerics.md: parallelise at the outer level).
//! Matrices are square `m x m`.

use faer::linalg::matmul::matmul;
use faer::prelude::Solve;
use faer::{Accum, Mat, MatRef, Par};

/// Padé-13 numerator/denominator coefficients b_0..b_13 (Higham 2005, Table 2.3 / Eq. 2.4).
const B13: [f64; 14] = [
    64764752532480000.0,
    32382376266240000.0,
    7771770303897600.0,
    1187353796428800.0,
    129060195264000.0,
    10559470521600.0,
    670442572800.0,
    33522128640.0,
    1323241920.0,
    40840800.0,
    960960.0,
    16380.0,
    182.0,
    1.0,
];

/// theta_13 of Higham 2005 (Table 2.3): largest 1-norm for which Padé 13 needs no scaling.
const THETA13: f64 = 5.371920351148152;
/// ell_13 of Al-Mohy & Higham 2009 (Table 6.1): the same bound for the Fréchet derivative.
const ELL13: f64 = 4.74;

pub use crate::linalg::mm;

/// `c += alpha * a * b` (sequential GEMM).
fn mm_acc(c: &mut Mat<f64>, a: MatRef<'_, f64>, b: MatRef<'_, f64>, alpha: f64) {
    matmul(c.as_mut(), Accum::Add, a, b, alpha, Par::Seq);
}

/// Induced 1-norm (largest absolute column sum).
pub fn norm1(a: MatRef<'_, f64>) -> f64 {
    (0..a.ncols())
        .map(|j| (0..a.nrows()).map(|i| a[(i, j)].abs()).sum::<f64>())
        .fold(0.0, f64::max)
}

fn lin(terms: &[(f64, &Mat<f64>)], ident: Option<f64>, m: usize) -> Mat<f64> {
    let mut r = Mat::<f64>::zeros(m, m);
    for (c, x) in terms {
        r += x.as_ref() * faer::Scale(*c);
    }
    if let Some(d) = ident {
        for i in 0..m {
            r[(i, i)] += d;
        }
    }
    r
}

fn scaling_exponent(norm: f64, theta: f64) -> u32 {
    if norm <= theta || !norm.is_finite() {
        0
    } else {
        (norm / theta).log2().ceil().max(0.0) as u32
    }
}

/// `exp(A)` for a square `A` (m x m).
pub fn expm(a: MatRef<'_, f64>) -> Mat<f64> {
    let m = a.nrows();
    assert_eq!(m, a.ncols(), "expm: matrix must be square");
    if m == 0 {
        return Mat::zeros(0, 0);
    }
    let s = scaling_exponent(norm1(a), THETA13);
    let a = a * faer::Scale(0.5f64.powi(s as i32));
    let b = &B13;
    let a2 = mm(a.as_ref(), a.as_ref());
    let a4 = mm(a2.as_ref(), a2.as_ref());
    let a6 = mm(a2.as_ref(), a4.as_ref());
    let w1 = lin(&[(b[13], &a6), (b[11], &a4), (b[9], &a2)], None, m);
    let mut w = lin(&[(b[7], &a6), (b[5], &a4), (b[3], &a2)], Some(b[1]), m);
    mm_acc(&mut w, a6.as_ref(), w1.as_ref(), 1.0);
    let u = mm(a.as_ref(), w.as_ref());
    let z1 = lin(&[(b[12], &a6), (b[10], &a4), (b[8], &a2)], None, m);
    let mut v = lin(&[(b[6], &a6), (b[4], &a4), (b[2], &a2)], Some(b[0]), m);
    mm_acc(&mut v, a6.as_ref(), z1.as_ref(), 1.0);
    let lu = (&v - &u).partial_piv_lu();
    let mut r = lu.solve(&u + &v);
    for _ in 0..s {
        r = mm(r.as_ref(), r.as_ref());
    }
    r
}

/// `(exp(A), L_exp(A, E))`: the exponential and its Fréchet derivative in direction `E`
/// (both m x m), Al-Mohy & Higham 2009 with Padé degree 13.
pub fn expm_frechet(a: MatRef<'_, f64>, e: MatRef<'_, f64>) -> (Mat<f64>, Mat<f64>) {
    let m = a.nrows();
    assert!(
        m == a.ncols() && e.nrows() == m && e.ncols() == m,
        "expm_frechet: A and E must be square of the same size"
    );
    if m == 0 {
        return (Mat::zeros(0, 0), Mat::zeros(0, 0));
    }
    let s = scaling_exponent(norm1(a), ELL13);
    let sc = faer::Scale(0.5f64.powi(s as i32));
    let a = a * sc;
    let e = e * sc;
    let b = &B13;
    let a2 = mm(a.as_ref(), a.as_ref());
    let mut m2 = mm(a.as_ref(), e.as_ref());
    mm_acc(&mut m2, e.as_ref(), a.as_ref(), 1.0);
    let a4 = mm(a2.as_ref(), a2.as_ref());
    let mut m4 = mm(a2.as_ref(), m2.as_ref());
    mm_acc(&mut m4, m2.as_ref(), a2.as_ref(), 1.0);
    let a6 = mm(a2.as_ref(), a4.as_ref());
    let mut m6 = mm(a4.as_ref(), m2.as_ref());
    mm_acc(&mut m6, m4.as_ref(), a2.as_ref(), 1.0);

    let w1 = lin(&[(b[13], &a6), (b[11], &a4), (b[9], &a2)], None, m);
    let w2 = lin(&[(b[7], &a6), (b[5], &a4), (b[3], &a2)], Some(b[1]), m);
    let z1 = lin(&[(b[12], &a6), (b[10], &a4), (b[8], &a2)], None, m);
    let z2 = lin(&[(b[6], &a6), (b[4], &a4), (b[2], &a2)], Some(b[0]), m);
    let mut w = w2;
    mm_acc(&mut w, a6.as_ref(), w1.as_ref(), 1.0);
    let u = mm(a.as_ref(), w.as_ref());
    let mut v = z2;
    mm_acc(&mut v, a6.as_ref(), z1.as_ref(), 1.0);

    let lw1 = lin(&[(b[13], &m6), (b[11], &m4), (b[9], &m2)], None, m);
    let lw2 = lin(&[(b[7], &m6), (b[5], &m4), (b[3], &m2)], None, m);
    let lz1 = lin(&[(b[12], &m6), (b[10], &m4), (b[8], &m2)], None, m);
    let lz2 = lin(&[(b[6], &m6), (b[4], &m4), (b[2], &m2)], None, m);
    let mut lw = lw2;
    mm_acc(&mut lw, a6.as_ref(), lw1.as_ref(), 1.0);
    mm_acc(&mut lw, m6.as_ref(), w1.as_ref(), 1.0);
    let mut lu_ = mm(a.as_ref(), lw.as_ref());
    mm_acc(&mut lu_, e.as_ref(), w.as_ref(), 1.0);
    let mut lv = lz2;
    mm_acc(&mut lv, a6.as_ref(), lz1.as_ref(), 1.0);
    mm_acc(&mut lv, m6.as_ref(), z1.as_ref(), 1.0);

    let lu = (&v - &u).partial_piv_lu();
    let mut r = lu.solve(&u + &v);
    let mut rhs = &lu_ + &lv;
    mm_acc(&mut rhs, (&lu_ - &lv).as_ref(), r.as_ref(), 1.0);
    let mut l = lu.solve(rhs);
    for _ in 0..s {
        let mut nl = mm(r.as_ref(), l.as_ref());
        mm_acc(&mut nl, l.as_ref(), r.as_ref(), 1.0);
        l = nl;
        r = mm(r.as_ref(), r.as_ref());
    }
    (r, l)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rand_mat(m: usize, seed: u64, scale: f64) -> Mat<f64> {
        let mut rng = crate::linalg::Rng::lcg(seed);
        Mat::from_fn(m, m, |_, _| scale * (rng.uniform() - 0.5))
    }

    fn taylor_exp(a: &Mat<f64>, terms: usize) -> Mat<f64> {
        let m = a.nrows();
        let mut r = Mat::<f64>::identity(m, m);
        let mut t = Mat::<f64>::identity(m, m);
        for j in 1..terms {
            t = mm(t.as_ref(), a.as_ref()) * faer::Scale(1.0 / j as f64);
            r += &t;
        }
        r
    }

    fn rel(a: &Mat<f64>, b: &Mat<f64>) -> f64 {
        (a - b).norm_l2() / b.norm_l2().max(1e-300)
    }

    #[test]
    fn expm_matches_taylor_series_at_several_norms() {
        // norms from tiny (no scaling) to ~20 (several squarings)
        for (seed, scale) in [(1u64, 0.01), (2, 0.5), (3, 2.0), (4, 6.0)] {
            let a = rand_mat(12, seed, scale);
            let e = expm(a.as_ref());
            let t = taylor_exp(&a, 120);
            let err = rel(&e, &t);
            assert!(err < 1e-12, "scale {scale}: rel err {err}");
        }
    }

    #[test]
    fn expm_of_minus_a_is_the_inverse() {
        for seed in 0..3u64 {
            let a = rand_mat(30, 10 + seed, 3.0);
            let p = mm(expm(a.as_ref()).as_ref(), expm((-&a).as_ref()).as_ref());
            let err = (&p - Mat::<f64>::identity(30, 30)).norm_l2();
            assert!(err < 1e-10, "||exp(A)exp(-A) - I|| = {err}");
        }
    }

    #[test]
    fn expm_of_skew_matrix_is_orthogonal_and_rotation_is_exact() {
        let t = 0.7f64;
        let a = Mat::from_fn(2, 2, |i, j| match (i, j) {
            (0, 1) => -t,
            (1, 0) => t,
            _ => 0.0,
        });
        let r = expm(a.as_ref());
        assert!((r[(0, 0)] - t.cos()).abs() < 1e-15 && (r[(1, 0)] - t.sin()).abs() < 1e-15);
        let s = rand_mat(20, 7, 4.0);
        let k = &s - s.transpose();
        let q = expm(k.as_ref());
        let err = (mm(q.transpose(), q.as_ref()) - Mat::<f64>::identity(20, 20)).norm_l2();
        assert!(err < 1e-12, "{err}");
    }

    #[test]
    fn frechet_matches_central_differences_and_block_form() {
        for (seed, scale) in [(21u64, 0.3), (22, 3.0), (23, 12.0)] {
            let a = rand_mat(10, seed, scale);
            let e = rand_mat(10, seed + 100, 1.0);
            let (r, l) = expm_frechet(a.as_ref(), e.as_ref());
            assert!(rel(&r, &expm(a.as_ref())) < 1e-13);
            let h = 1e-5;
            let fd = (expm((&a + &e * faer::Scale(h)).as_ref())
                - expm((&a - &e * faer::Scale(h)).as_ref()))
                * faer::Scale(0.5 / h);
            let err = rel(&l, &fd);
            assert!(err < 1e-7, "scale {scale}: fd rel err {err}");
            // block identity exp([[A, E], [0, A]]) = [[exp A, L], [0, exp A]]
            let m = 10;
            let big = Mat::from_fn(2 * m, 2 * m, |i, j| match (i < m, j < m) {
                (true, true) => a[(i, j)],
                (true, false) => e[(i, j - m)],
                (false, false) => a[(i - m, j - m)],
                _ => 0.0,
            });
            let eb = expm(big.as_ref());
            let lb = eb.submatrix(0, m, m, m).to_owned();
            let err = rel(&l, &lb);
            assert!(err < 1e-12, "scale {scale}: block rel err {err}");
        }
    }
}
