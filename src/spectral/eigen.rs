//! Generalized symmetric eigensolver for `L x = lambda A x`, k smallest pairs.
//!
//! Current implementation: dense reference solver on `A^{-1/2} L A^{-1/2}` (small meshes only).

use super::basis::{Eigenbasis, EigenbasisKey};
use super::operators::{cotangent_stiffness, lumped_mass};
use crate::mesh::Mesh;
use faer::{Mat, Side};

/// Options of [`compute_eigenbasis`].
#[derive(Clone, Debug)]
pub struct EigenOptions {
    /// Relative residual tolerance.
    pub tol: f64,
}

impl Default for EigenOptions {
    fn default() -> Self {
        EigenOptions { tol: 1e-10 }
    }
}

/// Eigensolver failures.
#[derive(Debug, thiserror::Error, Clone, PartialEq)]
pub enum SpectralError {
    #[error("requested k = {k} eigenpairs but the mesh has only {n} vertices")]
    TooManyEigenpairs { k: usize, n: usize },
    #[error("mass matrix entry of vertex {vertex} is not positive ({value})")]
    NonPositiveMass { vertex: usize, value: f64 },
    #[error("factorisation of L + sigma A failed: {0}")]
    Factorization(String),
    #[error("eigensolver did not converge: {0}")]
    NoConvergence(String),
    #[error("canceled")]
    Canceled,
}

pub const OPERATOR_ID: &str = "cotan-lumped-v1";

/// The k smallest eigenpairs of the cotangent Laplacian of `mesh`.
pub fn compute_eigenbasis(
    mesh: &Mesh,
    k: usize,
    _opts: &EigenOptions,
) -> Result<Eigenbasis, SpectralError> {
    let n = mesh.n_vertices();
    if k > n {
        return Err(SpectralError::TooManyEigenpairs { k, n });
    }
    let mass = lumped_mass(mesh);
    for (i, &a) in mass.iter().enumerate() {
        if a.is_nan() || a <= 0.0 {
            return Err(SpectralError::NonPositiveMass {
                vertex: i,
                value: a,
            });
        }
    }
    let l = cotangent_stiffness(mesh).to_dense();
    let s: Vec<f64> = mass.iter().map(|a| 1.0 / a.sqrt()).collect();
    let m = Mat::from_fn(n, n, |i, j| s[i] * l[(i, j)] * s[j]);
    let evd = m
        .self_adjoint_eigen(Side::Lower)
        .map_err(|e| SpectralError::NoConvergence(format!("{e:?}")))?;
    let evals: Vec<f64> = (0..k).map(|i| evd.S()[i]).collect();
    let u = evd.U();
    let mut evecs = Mat::from_fn(n, k, |i, j| s[i] * u[(i, j)]);
    for j in 0..k {
        let mut best = 0;
        for i in 0..n {
            if evecs[(i, j)].abs() > evecs[(best, j)].abs() + 1e-12 {
                best = i;
            }
        }
        if evecs[(best, j)] < 0.0 {
            for i in 0..n {
                evecs[(i, j)] = -evecs[(i, j)];
            }
        }
    }
    let key = EigenbasisKey {
        mesh_hash: mesh.content_hash(),
        k,
        operator: OPERATOR_ID.to_string(),
    };
    Ok(Eigenbasis {
        evals,
        evecs,
        mass,
        max_residual: 0.0,
        key,
    })
}
