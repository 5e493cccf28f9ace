//! The [`Eigenbasis`] value: the k smallest Laplace-Beltrami eigenpairs of a mesh.

use crate::formats::eigenbasis as codec;
pub use crate::formats::eigenbasis::BasisDecodeError;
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
#[derive(Clone, Debug, PartialEq)]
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

impl Eigenbasis {
    /// The checksummed binary form of [`crate::formats::eigenbasis`] (versioned, little
    /// endian, BLAKE3 trailer); what the service's basis cache stores.
    pub fn to_bytes(&self) -> Vec<u8> {
        codec::encode(&codec::BasisParts {
            evals: &self.evals,
            evecs: self.evecs.as_ref(),
            mass: &self.mass,
            max_residual: self.max_residual,
            mesh_hash: &self.key.mesh_hash,
            operator: &self.key.operator,
        })
    }

    /// Inverse of [`Eigenbasis::to_bytes`]. Corrupted, truncated or foreign input is an error
    /// (never a panic); sizes are checked against the input length before any allocation.
    pub fn from_bytes(bytes: &[u8]) -> Result<Eigenbasis, BasisDecodeError> {
        let d = codec::decode(bytes)?;
        let k = d.evals.len();
        Ok(Eigenbasis {
            evals: d.evals,
            evecs: d.evecs,
            mass: d.mass,
            max_residual: d.max_residual,
            key: EigenbasisKey {
                mesh_hash: d.mesh_hash,
                k,
                operator: d.operator,
            },
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn byte_round_trip_keeps_every_field() {
        let (n, k) = (7, 3);
        let b = Eigenbasis {
            evals: vec![0.0, 1.5, 2.25],
            evecs: Mat::from_fn(n, k, |i, j| (i as f64 + 1.0) * 0.1 - j as f64),
            mass: (0..n).map(|i| 0.5 + i as f64).collect(),
            max_residual: 3.5e-12,
            key: EigenbasisKey {
                mesh_hash: "ab12".into(),
                k,
                operator: "cotan-lumped-v1".into(),
            },
        };
        assert_eq!(Eigenbasis::from_bytes(&b.to_bytes()).unwrap(), b);
        assert_eq!(
            Eigenbasis::from_bytes(b"garbage!garbage!garbage!garbage!garbage!garbage!"),
            Err(BasisDecodeError::BadMagic)
        );
    }
}
