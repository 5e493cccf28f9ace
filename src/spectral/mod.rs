//! Laplace-Beltrami operators and eigenbasis (DESIGN.md §1, §2.2).
//!
//! Sign convention: `L` is the **positive semi-definite** cotangent stiffness matrix in weak form,
//! `(L f)_i = sum_j (cot a_ij + cot b_ij)/2 (f_i - f_j)`, so `f^T L f = ∫ |grad f|^2` for P1
//! functions and `L 1 = 0`. `A` is the lumped (barycentric) mass. Eigenpairs solve
//! `L phi = lambda A phi` with `lambda >= 0` ascending and `Phi^T A Phi = I`. Boundary edges carry
//! a single cotangent, which is the natural (Neumann) boundary condition.

pub mod basis;
pub mod eigen;
pub mod operators;

pub use basis::{Eigenbasis, EigenbasisKey};
pub use eigen::{
    EigenMethod, EigenOptions, EigenStats, OPERATOR_ID, SpectralError, compute_eigenbasis,
    compute_eigenbasis_dense, compute_eigenbasis_stats,
};
pub use operators::{cotangent_stiffness, lumped_mass};
