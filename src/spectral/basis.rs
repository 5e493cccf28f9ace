//! The [`Eigenbasis`] value: the k smallest Laplace-Beltrami eigenpairs of a mesh.

use faer::Mat;

/// Cache key of an eigenbasis: content hash of the cleaned mesh, k and operator name.
#[derive(Clone, Debug, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
pub struct EigenbasisKey {
    pub mesh_hash: String,
    pub k: usize,
    /// Operator identifier, e.g. `"cotan-lumped-v1"`.
    pub operator: String,
}

/// The k smallest eigenpairs of `L phi = lambda A phi` (see [`crate::spectral`] for conventions).
#[derive(Clone, Debug)]
pub struct Eigenbasis {
    /// Eigenvalues, ascending (length k).
    pub evals: Vec<f64>,
    /// Eigenvectors `Phi` (n x k), A-orthonormal: `Phi^T A Phi = I`.
    pub evecs: Mat<f64>,
    /// Lumped mass diagonal `A` (length n).
    pub mass: Vec<f64>,
    /// Largest relative residual `||L x - lambda A x|| / ||A x||` over the k pairs.
    pub max_residual: f64,
    pub key: EigenbasisKey,
}

impl Eigenbasis {
    pub fn k(&self) -> usize {
        self.evals.len()
    }
    pub fn n(&self) -> usize {
        self.mass.len()
    }

    /// Projection `Phi^+ F = Phi^T A F` of functions `f` (n x q) onto the basis (k x q).
    pub fn project(&self, f: faer::MatRef<'_, f64>) -> Mat<f64> {
        let n = self.n();
        let mut af = f.to_owned();
        for j in 0..af.ncols() {
            for i in 0..n {
                af[(i, j)] *= self.mass[i];
            }
        }
        self.evecs.transpose() * af
    }

    /// The first `k` columns as a new basis (same key apart from k).
    pub fn truncated(&self, k: usize) -> Eigenbasis {
        let k = k.min(self.k());
        Eigenbasis {
            evals: self.evals[..k].to_vec(),
            evecs: self.evecs.subcols(0, k).to_owned(),
            mass: self.mass.clone(),
            max_residual: self.max_residual,
            key: EigenbasisKey {
                k,
                ..self.key.clone()
            },
        }
    }
}
