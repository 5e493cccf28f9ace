//! Reusable sparse Cholesky (`LL^T`) factorisation of symmetric positive definite matrices such
//! as `L - sigma A` (shift-invert eigensolver, `sigma < 0`) or `A + t L` (heat method, implicit
//! Euler step of the heat equation).
//!
//! The matrix is a `sprs::CsMat<f64>` in CSC storage; faer reads its index and value slices
//! through [`csc_view`] (no copy). [`SparseLlt`] holds faer's symbolic analysis (AMD ordering + supernodal/simplicial structure,
//! shared through an `Arc`) and the numeric factor. Every kernel runs with `Par::Seq` (see
//! NOTES-numerics: sparse triangular solves are much slower with faer's global rayon setting);
//! parallelise at the outer level instead: [`SparseLlt::solve_in_place_par`] solves groups of
//! right-hand sides on several threads. A `SparseLlt` is `Send + Sync`: several threads may call
//! [`SparseLlt::solve_in_place`] at once.
//!
//! ```
//! use flowmatch::mesh::generate::icosphere;
//! use flowmatch::linalg::{SparseLlt, combine};
//! use flowmatch::spectral::{cotangent_stiffness, lumped_mass};
//! let m = icosphere(2);
//! let (l, a) = (cotangent_stiffness(&m), lumped_mass(&m));
//! // heat method step: (A + t L) u = A delta
//! let t = 1e-2;
//! let k = combine(&l, t, &a, 1.0).unwrap();
//! let llt = SparseLlt::new(&k).unwrap();
//! let mut rhs = faer::Mat::<f64>::zeros(m.n_vertices(), 1);
//! rhs[(0, 0)] = a[0];
//! llt.solve_in_place(rhs.as_mut());
//! assert!(rhs[(0, 0)] > 0.0);
//! // same sparsity, new coefficients: the symbolic analysis is reused
//! let llt2 = llt.refactor(&combine(&l, 2.0 * t, &a, 1.0).unwrap()).unwrap();
//! assert_eq!(llt2.n(), m.n_vertices());
//! ```

use super::csc_view;
use faer::dyn_stack::{MemBuffer, MemStack};
use faer::sparse::SparseColMatRef;
use faer::sparse::linalg::cholesky::{
    CholeskySymbolicParams, LltRef, SymbolicCholesky, SymmetricOrdering,
    factorize_symbolic_cholesky,
};
use faer::{Conj, MatMut, Par, Side};
use sprs::CsMat;
use std::sync::Arc;

/// Why a factorisation failed.
#[derive(Debug, thiserror::Error, Clone, PartialEq)]
pub enum FactorError {
    #[error("matrix is not square ({nrows} x {ncols})")]
    NotSquare { nrows: usize, ncols: usize },
    #[error("symbolic analysis failed: {0}")]
    Symbolic(String),
    #[error(
        "matrix is not numerically positive definite (non-positive pivot in the factorisation): {0}"
    )]
    NotPositiveDefinite(String),
    #[error("sparsity pattern differs from the one of the symbolic analysis")]
    PatternMismatch,
    #[error("matrix entry ({row}, {col}) is not finite ({value})")]
    NonFinite { row: usize, col: usize, value: f64 },
    #[error("missing diagonal entry in column {0}")]
    MissingDiagonal(usize),
    #[error("matrix is stored by rows (CSR); the operators are CSC")]
    NotCsc,
}

/// Sparse Cholesky factor `P K P^T = R R^T` of an SPD matrix `K` (n x n), with fill-reducing
/// permutation `P` (AMD). Only the lower triangle of `K` is read.
#[derive(Clone, Debug)]
pub struct SparseLlt {
    symbolic: Arc<SymbolicCholesky<usize>>,
    values: Vec<f64>,
    /// Column pointers and row indices of the matrix that was analysed (to check `refactor`).
    pattern: Arc<(Vec<usize>, Vec<usize>)>,
}

impl SparseLlt {
    /// Symbolic analysis + numeric factorisation of `k` (square, symmetric positive definite).
    pub fn new(k: &CsMat<f64>) -> Result<SparseLlt, FactorError> {
        let k = csc_view(k)?;
        check_matrix(k)?;
        let symbolic = factorize_symbolic_cholesky(
            k.symbolic(),
            Side::Lower,
            SymmetricOrdering::Amd,
            CholeskySymbolicParams::default(),
        )
        .map_err(|e| FactorError::Symbolic(format!("{e:?}")))?;
        let pattern = Arc::new((
            k.symbolic().col_ptr().to_vec(),
            k.symbolic().row_idx().to_vec(),
        ));
        Self::numeric(Arc::new(symbolic), pattern, k)
    }

    /// Factorise a new matrix with the same sparsity pattern, reusing the symbolic analysis
    /// (e.g. a new shift `sigma` or time step `t`).
    pub fn refactor(&self, k: &CsMat<f64>) -> Result<SparseLlt, FactorError> {
        let k = csc_view(k)?;
        check_matrix(k)?;
        if k.symbolic().col_ptr() != self.pattern.0.as_slice()
            || k.symbolic().row_idx() != self.pattern.1.as_slice()
        {
            return Err(FactorError::PatternMismatch);
        }
        Self::numeric(self.symbolic.clone(), self.pattern.clone(), k)
    }

    fn numeric(
        symbolic: Arc<SymbolicCholesky<usize>>,
        pattern: Arc<(Vec<usize>, Vec<usize>)>,
        k: SparseColMatRef<'_, usize, f64>,
    ) -> Result<SparseLlt, FactorError> {
        let mut values = vec![0.0; symbolic.len_val()];
        let par = Par::Seq;
        let mut mem = MemBuffer::try_new(
            symbolic.factorize_numeric_llt_scratch::<f64>(par, Default::default()),
        )
        .map_err(|_| FactorError::Symbolic("out of memory for factorisation scratch".into()))?;
        symbolic
            .factorize_numeric_llt(
                &mut values,
                k,
                Side::Lower,
                Default::default(),
                par,
                MemStack::new(&mut mem),
                Default::default(),
            )
            .map_err(|e| FactorError::NotPositiveDefinite(format!("{e:?}")))?;
        Ok(SparseLlt {
            symbolic,
            values,
            pattern,
        })
    }

    /// Dimension n.
    pub fn n(&self) -> usize {
        self.symbolic.nrows()
    }

    /// Number of stored values of the factor (memory: 8 bytes each).
    pub fn factor_nnz(&self) -> usize {
        self.values.len()
    }

    /// Solve `K X = B` in place for a block of right-hand sides `rhs` (n x q), `Par::Seq`.
    ///
    /// # Panics
    /// If `rhs.nrows() != self.n()` (a programming error, not an input error).
    pub fn solve_in_place(&self, rhs: MatMut<'_, f64>) {
        self.solve_block(rhs);
    }

    /// [`Self::solve_in_place`] with the thread budget `par`: the columns of `rhs` are split
    /// into `par.degree()` contiguous groups solved at the same time (rayon, current pool), each
    /// with the sequential kernels (faer's parallel triangular solves are slower, module doc).
    /// The result is bit-identical for every `par` on the tests' factors; faer picks the kernels
    /// of a supernode's update by size, so on large factors the last bits of a column may depend
    /// on the size of its group.
    ///
    /// # Panics
    /// If `rhs.nrows() != self.n()`.
    pub fn solve_in_place_par(&self, rhs: MatMut<'_, f64>, par: Par) {
        let t = par.degree().max(1).min(rhs.ncols());
        self.solve_split(rhs, t);
    }

    fn solve_split(&self, rhs: MatMut<'_, f64>, t: usize) {
        if t <= 1 {
            self.solve_block(rhs);
            return;
        }
        let t0 = t / 2;
        let h = (rhs.ncols() * t0 / t).max(1);
        let (left, right) = rhs.split_at_col_mut(h);
        rayon::join(
            || self.solve_split(left, t0),
            || self.solve_split(right, t - t0),
        );
    }

    fn solve_block(&self, rhs: MatMut<'_, f64>) {
        assert_eq!(
            rhs.nrows(),
            self.n(),
            "SparseLlt::solve_in_place: wrong row count"
        );
        let q = rhs.ncols();
        if q == 0 {
            return;
        }
        let par = Par::Seq;
        let mut mem = MemBuffer::new(self.symbolic.solve_in_place_scratch::<f64>(q, par));
        LltRef::new(&self.symbolic, &self.values).solve_in_place_with_conj(
            Conj::No,
            rhs,
            par,
            MemStack::new(&mut mem),
        );
    }
}

fn check_matrix(k: SparseColMatRef<'_, usize, f64>) -> Result<(), FactorError> {
    if k.nrows() != k.ncols() {
        return Err(FactorError::NotSquare {
            nrows: k.nrows(),
            ncols: k.ncols(),
        });
    }
    for j in 0..k.ncols() {
        for (i, &v) in k.row_idx_of_col(j).zip(k.val_of_col(j)) {
            if !v.is_finite() {
                return Err(FactorError::NonFinite {
                    row: i,
                    col: j,
                    value: v,
                });
            }
        }
    }
    Ok(())
}

/// `l_scale * L + a_scale * diag(mass)` with the sparsity pattern of `L` (which must store every
/// diagonal entry, as [`crate::spectral::cotangent_stiffness`] does). Examples: `L - sigma A` is
/// `combine(l, 1.0, mass, -sigma)`; `A + t L` is `combine(l, t, mass, 1.0)`.
pub fn combine(
    l: &CsMat<f64>,
    l_scale: f64,
    mass: &[f64],
    a_scale: f64,
) -> Result<CsMat<f64>, FactorError> {
    let n = l.cols();
    if l.rows() != n || mass.len() != n {
        return Err(FactorError::NotSquare {
            nrows: l.rows(),
            ncols: n,
        });
    }
    if !l.is_csc() {
        return Err(FactorError::NotCsc);
    }
    let mut out = l.clone();
    let col_ptr = l.indptr().into_raw_storage();
    let row_idx = l.indices();
    let vals = out.data_mut();
    for j in 0..n {
        let mut found = false;
        for p in col_ptr[j]..col_ptr[j + 1] {
            vals[p] *= l_scale;
            if row_idx[p] == j {
                vals[p] += a_scale * mass[j];
                found = true;
            }
        }
        if !found {
            return Err(FactorError::MissingDiagonal(j));
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::generate;
    use crate::spectral::{cotangent_stiffness, lumped_mass};
    use faer::Mat;

    #[test]
    fn solves_shifted_laplacian_and_refactors() {
        let m = generate::torus(2.0, 0.7, 24, 12);
        let (l, a) = (cotangent_stiffness(&m), lumped_mass(&m));
        let n = m.n_vertices();
        for t in [0.1, 3.0] {
            let k = combine(&l, 1.0, &a, t).unwrap();
            let llt = SparseLlt::new(&k).unwrap();
            let x = Mat::from_fn(n, 3, |i, j| ((i * 7 + j * 13) % 11) as f64 - 5.0);
            let mut b = Mat::<f64>::zeros(n, 3);
            faer::sparse::linalg::matmul::sparse_dense_matmul(
                b.as_mut(),
                faer::Accum::Replace,
                csc_view(&k).unwrap(),
                x.as_ref(),
                1.0,
                Par::Seq,
            );
            let llt2 = llt.refactor(&k).unwrap();
            // the columns solved in groups on several threads: the same bits
            let mut seq = b.clone();
            llt.solve_in_place(seq.as_mut());
            for par in [Par::rayon(2), Par::rayon(3)] {
                let mut y = b.clone();
                llt.solve_in_place_par(y.as_mut(), par);
                assert!(
                    (0..3).all(|j| (0..n).all(|i| y[(i, j)].to_bits() == seq[(i, j)].to_bits())),
                    "{par:?}"
                );
            }
            for f in [&llt, &llt2] {
                let mut y = b.clone();
                f.solve_in_place(y.as_mut());
                let err = (&y - &x).norm_max();
                assert!(err < 1e-9, "t = {t}: solve error {err}");
            }
        }
        // a singular matrix (L alone has the constants in its kernel) is refused or flagged,
        // and a non-finite entry is an error naming it
        let bad = combine(&l, 1.0, &a, f64::NAN).unwrap();
        assert!(matches!(
            SparseLlt::new(&bad),
            Err(FactorError::NonFinite { .. })
        ));
        let neg = combine(&l, -1.0, &a, 0.0).unwrap();
        assert!(matches!(
            SparseLlt::new(&neg),
            Err(FactorError::NotPositiveDefinite(_))
        ));
        // another pattern is refused by refactor, a CSR matrix by both
        let k = combine(&l, 1.0, &a, 1.0).unwrap();
        let llt = SparseLlt::new(&k).unwrap();
        let diag = sprs::CsMat::<f64>::eye_csc(n);
        assert_eq!(
            llt.refactor(&diag).unwrap_err(),
            FactorError::PatternMismatch
        );
        assert_eq!(
            SparseLlt::new(&k.to_csr()).unwrap_err(),
            FactorError::NotCsc
        );
    }
}
