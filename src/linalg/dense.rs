//! Dense helpers shared by the numerical modules (faer, explicit parallelism).

use faer::linalg::matmul::matmul;
use faer::{Accum, Mat, MatRef, Par};

/// `a * b` (sequential GEMM): (m x p) * (p x n) -> m x n.
pub fn mm(a: MatRef<'_, f64>, b: MatRef<'_, f64>) -> Mat<f64> {
    let mut c = Mat::zeros(a.nrows(), b.ncols());
    matmul(c.as_mut(), Accum::Replace, a, b, 1.0, Par::Seq);
    c
}
