//! The objective of Eq. (8)-(9): `f(a) = || (C_T0 exp(sum_i a_i D_i) - C) Y ||_{eps,*}` with the
//! regularised nuclear norm `||X||_{eps,*} = sum_j sqrt(sigma_j^2 + eps)`.
//!
//! Shapes: `C_T0`, `C` are k_N x k_M (coefficients on M -> coefficients on N, DESIGN.md §1), each
//! `D_i` is k_M x k_M, `Y` is k_M x p (identity when absent).
//!
//! Gradient (DESIGN.md §2.8): with `X = U S V^T` (thin SVD), `G = U diag(s / sqrt(s^2 + eps)) V^T`
//! and `df = <G, C_T0 L_exp(A, dA) Y>`. By the adjoint identity
//! `<W, L_exp(A, E)> = <L_exp(A^T, W), E>`, with `W = C_T0^T G Y^T`, all partial derivatives come
//! from ONE Fréchet derivative `Z = L_exp(A^T, W)`: `df/da_j = <Z, D_j>_F`.
//! [`Objective::value_grad_per_field`] is the paper's appendix version (one 2m x 2m block exponential
//! per field), kept as the reference for tests and the benchmark.

use super::expm::{expm, expm_frechet, mm};
use faer::Mat;

/// Failures of an objective evaluation.
#[derive(Debug, thiserror::Error, Clone, PartialEq)]
pub enum ObjectiveError {
    #[error("singular value decomposition failed: {0}")]
    Svd(String),
    #[error("non-finite objective value")]
    NonFinite,
}

/// Data of Eq. (8).
#[derive(Clone, Debug)]
pub struct Objective {
    /// `C_T0 Y` is not precomputed: the exponential sits between them.
    c_t0: Mat<f64>,
    /// `C Y` (k_N x p).
    cy: Mat<f64>,
    y: Option<Mat<f64>>,
    ops: Vec<Mat<f64>>,
    eps: f64,
}

impl Objective {
    /// `c_t0`, `c`: k_N x k_M; `ops[i]`: k_M x k_M; `y`: k_M x p. Shapes are checked by the caller
    /// ([`crate::pipeline`]); mismatches panic here (programming errors).
    pub fn new(
        c_t0: Mat<f64>,
        c: &Mat<f64>,
        y: Option<Mat<f64>>,
        ops: Vec<Mat<f64>>,
        eps: f64,
    ) -> Objective {
        assert_eq!(c_t0.nrows(), c.nrows());
        assert_eq!(c_t0.ncols(), c.ncols());
        let cy = match &y {
            Some(y) => mm(c.as_ref(), y.as_ref()),
            None => c.clone(),
        };
        Objective {
            c_t0,
            cy,
            y,
            ops,
            eps,
        }
    }

    pub fn n_fields(&self) -> usize {
        self.ops.len()
    }
    pub fn ops(&self) -> &[Mat<f64>] {
        &self.ops
    }

    /// `A = sum_i a_i D_i` (k_M x k_M).
    pub fn generator(&self, a: &[f64]) -> Mat<f64> {
        let m = self.c_t0.ncols();
        let mut g = Mat::<f64>::zeros(m, m);
        for (ai, d) in a.iter().zip(&self.ops) {
            if *ai != 0.0 {
                g += d * faer::Scale(*ai);
            }
        }
        g
    }

    /// `X = (C_T0 exp(A) - C) Y` (k_N x p).
    fn residual(&self, e: &Mat<f64>) -> Mat<f64> {
        let ce = mm(self.c_t0.as_ref(), e.as_ref());
        let x = match &self.y {
            Some(y) => mm(ce.as_ref(), y.as_ref()),
            None => ce,
        };
        x - &self.cy
    }

    /// `(f, G)` of the regularised nuclear norm of `x`.
    fn nuclear(&self, x: &Mat<f64>) -> Result<(f64, Mat<f64>), ObjectiveError> {
        let svd = x
            .thin_svd()
            .map_err(|e| ObjectiveError::Svd(format!("{e:?}")))?;
        let s = svd.S().column_vector();
        let r = s.nrows();
        let mut f = 0.0;
        let mut us = svd.U().to_owned();
        for j in 0..r {
            let q = (s[j] * s[j] + self.eps).sqrt();
            f += q;
            let w = s[j] / q;
            for i in 0..us.nrows() {
                us[(i, j)] *= w;
            }
        }
        if !f.is_finite() {
            return Err(ObjectiveError::NonFinite);
        }
        Ok((f, mm(us.as_ref(), svd.V().transpose())))
    }

    /// Objective value at `a`.
    pub fn value(&self, a: &[f64]) -> Result<f64, ObjectiveError> {
        let e = expm(self.generator(a).as_ref());
        Ok(self.nuclear(&self.residual(&e))?.0)
    }

    /// `W = C_T0^T G Y^T` (k_M x k_M).
    fn adjoint_seed(&self, g: &Mat<f64>) -> Mat<f64> {
        let gy = match &self.y {
            Some(y) => mm(g.as_ref(), y.transpose()),
            None => g.clone(),
        };
        mm(self.c_t0.transpose(), gy.as_ref())
    }

    /// Value and gradient at `a` with one expm and ONE Fréchet derivative (adjoint identity).
    pub fn value_grad(&self, a: &[f64]) -> Result<(f64, Vec<f64>), ObjectiveError> {
        let gen_ = self.generator(a);
        let e = expm(gen_.as_ref());
        let (f, g) = self.nuclear(&self.residual(&e))?;
        let w = self.adjoint_seed(&g);
        let (_, z) = expm_frechet(gen_.transpose(), w.as_ref());
        let grad = self.ops.iter().map(|d| frob(&z, d)).collect();
        Ok((f, grad))
    }

    /// Reference gradient of the paper's appendix: for every field j, the block exponential
    /// `exp([[A, D_j], [0, A]])` (2m x 2m) gives `L_exp(A, D_j)` and
    /// `df/da_j = <G, C_T0 L_exp(A, D_j) Y>`. n block exponentials per gradient.
    pub fn value_grad_per_field(&self, a: &[f64]) -> Result<(f64, Vec<f64>), ObjectiveError> {
        let gen_ = self.generator(a);
        let m = gen_.nrows();
        let e = expm(gen_.as_ref());
        let (f, g) = self.nuclear(&self.residual(&e))?;
        let w = self.adjoint_seed(&g);
        let mut grad = Vec::with_capacity(self.ops.len());
        for d in &self.ops {
            let big = Mat::from_fn(2 * m, 2 * m, |i, j| match (i < m, j < m) {
                (true, true) => gen_[(i, j)],
                (true, false) => d[(i, j - m)],
                (false, false) => gen_[(i - m, j - m)],
                _ => 0.0,
            });
            let eb = expm(big.as_ref());
            let l = eb.submatrix(0, m, m, m).to_owned();
            grad.push(frob(&w, &l));
        }
        Ok((f, grad))
    }
}

/// Frobenius inner product `<a, b>_F`.
pub fn frob(a: &Mat<f64>, b: &Mat<f64>) -> f64 {
    let mut s = 0.0;
    for j in 0..a.ncols() {
        for i in 0..a.nrows() {
            s += a[(i, j)] * b[(i, j)];
        }
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rand_mat(r: usize, c: usize, seed: u64, scale: f64) -> Mat<f64> {
        let mut rng = crate::linalg::Rng::lcg(seed);
        Mat::from_fn(r, c, |_, _| scale * (rng.uniform() - 0.5))
    }

    fn problem(with_y: bool) -> (Objective, Vec<f64>) {
        let (kn, km, n) = (9, 8, 5);
        let ops: Vec<Mat<f64>> = (0..n)
            .map(|i| rand_mat(km, km, 100 + i as u64, 1.0))
            .collect();
        let c_t0 = rand_mat(kn, km, 1, 1.0);
        let c = rand_mat(kn, km, 2, 1.0);
        let y = with_y.then(|| rand_mat(km, 6, 3, 1.0));
        let a: Vec<f64> = (0..n).map(|i| 0.3 * (i as f64 - 2.0)).collect();
        (Objective::new(c_t0, &c, y, ops, 1e-3), a)
    }

    #[test]
    fn adjoint_gradient_matches_central_differences() {
        for with_y in [false, true] {
            let (obj, a) = problem(with_y);
            let (f0, g) = obj.value_grad(&a).unwrap();
            assert!((f0 - obj.value(&a).unwrap()).abs() < 1e-13 * f0);
            let h = 1e-6;
            for j in 0..a.len() {
                let mut ap = a.clone();
                let mut am = a.clone();
                ap[j] += h;
                am[j] -= h;
                let fd = (obj.value(&ap).unwrap() - obj.value(&am).unwrap()) / (2.0 * h);
                let rel = (fd - g[j]).abs() / g[j].abs().max(1e-8);
                assert!(rel < 1e-5, "y={with_y} j={j}: fd {fd} vs adjoint {}", g[j]);
            }
        }
    }

    #[test]
    fn adjoint_gradient_equals_per_field_block_gradient() {
        let (obj, a) = problem(true);
        let (f1, g1) = obj.value_grad(&a).unwrap();
        let (f2, g2) = obj.value_grad_per_field(&a).unwrap();
        assert!((f1 - f2).abs() < 1e-12 * f1);
        for (x, y) in g1.iter().zip(&g2) {
            assert!((x - y).abs() < 1e-10 * (1.0 + y.abs()), "{x} vs {y}");
        }
    }

    #[test]
    fn objective_is_minimal_count_at_exact_match() {
        // C = C_T0 exp(A*) makes the residual vanish: f = min(k_N, p) * sqrt(eps), gradient ~ 0.
        let (obj0, a) = problem(false);
        let e = expm(obj0.generator(&a).as_ref());
        let c = mm(obj0.c_t0.as_ref(), e.as_ref());
        let obj = Objective::new(obj0.c_t0.clone(), &c, None, obj0.ops.clone(), 1e-3);
        let (f, g) = obj.value_grad(&a).unwrap();
        assert!((f - 8.0 * 1e-3f64.sqrt()).abs() < 1e-10);
        assert!(g.iter().all(|x| x.abs() < 1e-8));
    }
}
