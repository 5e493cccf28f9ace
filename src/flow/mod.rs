//! Matrix exponential, the objective of Eq. (8)-(9), its optimisation and the flow tracer
//! (paper §5-6; DESIGN.md §2.8-2.9). (Issue 4.)
//!
//! - [`expm`]: `exp(A)` (Padé 13 scaling and squaring) and its Fréchet derivative;
//! - [`objective`]: `f(a) = ||(C_T0 exp(sum a_i D_i) - C) Y||_{eps,*}` and its adjoint gradient;
//! - [`lbfgs`]: the minimiser;
//! - [`tracer`]: the flow of a per-face constant field (paper §6).

pub mod expm;
pub mod lbfgs;
pub mod objective;
pub mod tracer;

use crate::mesh::{Mesh, SurfacePoint};
use crate::spectral::Eigenbasis;
use faer::Mat;

/// `P_T Phi_M` (n_N x k_M): the target basis functions pulled back by the point map `T`
/// (`points[p]` is `T(p)` on the target, one per source vertex).
pub fn pullback_basis(
    target: &Mesh,
    target_basis: &Eigenbasis,
    points: &[SurfacePoint],
) -> Mat<f64> {
    let k = target_basis.k();
    let phi = &target_basis.evecs;
    Mat::from_fn(points.len(), k, |p, j| {
        let sp = &points[p];
        let tri = target.faces[sp.face as usize];
        sp.bary[0] * phi[(tri[0] as usize, j)]
            + sp.bary[1] * phi[(tri[1] as usize, j)]
            + sp.bary[2] * phi[(tri[2] as usize, j)]
    })
}

/// The functional map of a point map, `C_T = Phi_N^+ P_T Phi_M = Phi_N^T A_N P_T Phi_M`
/// (k_N x k_M, DESIGN.md §1).
pub fn functional_map_of_points(
    target: &Mesh,
    source_basis: &Eigenbasis,
    target_basis: &Eigenbasis,
    points: &[SurfacePoint],
) -> Mat<f64> {
    source_basis.project(pullback_basis(target, target_basis, points).as_ref())
}
