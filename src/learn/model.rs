//! The model file of a supervised functional map: descriptor options, k, alpha, the learned
//! D and Y_p, the training and validation shapes and their errors.
//!
//! On disk (bytes; the CLI and the service read and write the files): one header line
//! `flowmatch-model <version> blake3=<64 hex digits>\n`, then the model as JSON; the checksum is
//! the BLAKE3 hash of the JSON bytes exactly as stored. Version 1 is the only one. Numbers
//! round-trip bit for bit (shortest representation written, `serde_json`'s `float_roundtrip`
//! parsing).

use crate::descriptors::DescriptorOptions;
use faer::Mat;
use serde::{Deserialize, Serialize};

/// First word of a model file.
pub const MAGIC: &str = "flowmatch-model";
/// The format version written and read.
pub const VERSION: u32 = 1;

/// What the weights are tied to.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum WeightsPer {
    /// One weight per descriptor column.
    Column,
    /// One weight per descriptor family (every column of a family alike).
    Family,
}

/// Mean `||C - C*||_F` over the pairs, at uniform weights (plain Eq. 1) and learned ones.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelErrors {
    pub training_pairs: usize,
    pub training_uniform: f64,
    pub training: f64,
    pub validation_pairs: usize,
    /// `None` without validation shapes.
    pub validation_uniform: Option<f64>,
    pub validation: Option<f64>,
}

/// A learned model (module doc).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Model {
    /// The descriptors the weights belong to (`crate::descriptors::compute_descriptors`).
    pub descriptors: DescriptorOptions,
    /// Basis size on both shapes: C is k x k.
    pub k: usize,
    /// Commutativity weight of Eq. (1).
    pub alpha: f64,
    pub weights_per: WeightsPer,
    /// diag(D) (length `descriptors.count()`): `fmap::EstimateOptions::weights`.
    pub weights: Vec<f64>,
    /// Dimension of the learned subspace.
    pub p: usize,
    /// Y_p (k x p, orthonormal columns, in the target's LB basis), row-major.
    pub y_basis: Vec<f64>,
    /// The p smallest eigenvalues of `sum_i E_i^T E_i` (`learn::learn_subspace`).
    pub y_eigenvalues: Vec<f64>,
    /// Names of the training and validation shapes.
    pub training: Vec<String>,
    pub validation: Vec<String>,
    pub errors: ModelErrors,
    /// Projected L-BFGS iterations and how it stopped.
    pub iterations: usize,
    pub stop: crate::flow::lbfgs::StopReason,
}

/// Why a model file was refused.
#[derive(Debug, thiserror::Error, Clone, PartialEq)]
pub enum ModelError {
    #[error("not a flowmatch model file (the first line must be `{MAGIC} <version> blake3=<hex>`)")]
    NotAModel,
    #[error("model format version {found} is not supported (this build reads version {VERSION})")]
    Version { found: String },
    #[error("checksum mismatch: the file is corrupted (header {expected}, content {found})")]
    Checksum { expected: String, found: String },
    #[error("model JSON: {0}")]
    Json(String),
    #[error("invalid model: {0}")]
    Invalid(String),
}

/// Why a model does not fit a job.
#[derive(Debug, thiserror::Error, Clone, PartialEq)]
pub enum ModelMismatch {
    #[error("the model was learned at k = {model}, the job asks for k = {job}")]
    K { model: usize, job: usize },
    #[error("the model's descriptor options differ from the job's")]
    Descriptors,
}

impl Model {
    /// Y_p as a k x p matrix.
    pub fn y_basis_mat(&self) -> Mat<f64> {
        Mat::from_fn(self.k, self.p, |i, j| self.y_basis[i * self.p + j])
    }

    /// Checks the model's own consistency (lengths, finite and non-negative weights).
    pub fn validate(&self) -> Result<(), ModelError> {
        let bad = |m: String| Err(ModelError::Invalid(m));
        let q = self.descriptors.count();
        if self.weights.len() != q {
            return bad(format!(
                "{} weights for {q} descriptor columns",
                self.weights.len()
            ));
        }
        if let Some(i) = self
            .weights
            .iter()
            .position(|w| !(w.is_finite() && *w >= 0.0))
        {
            return bad(format!(
                "weight {i} = {} is not finite and >= 0",
                self.weights[i]
            ));
        }
        if self.k == 0 || self.p == 0 || self.p > self.k {
            return bad(format!(
                "k = {} and p = {} (need 1 <= p <= k)",
                self.k, self.p
            ));
        }
        if self.y_basis.len() != self.k * self.p {
            return bad(format!(
                "y_basis has {} entries, k x p = {}",
                self.y_basis.len(),
                self.k * self.p
            ));
        }
        if let Some(i) = self.y_basis.iter().position(|x| !x.is_finite()) {
            return bad(format!("y_basis entry {i} is not finite"));
        }
        if !(self.alpha.is_finite() && self.alpha >= 0.0) {
            return bad(format!("alpha = {} is not finite and >= 0", self.alpha));
        }
        Ok(())
    }

    /// Whether the model can serve a job at basis size `k` with descriptor options `descriptors`
    /// (`None` = the model's own).
    pub fn fits(
        &self,
        k: usize,
        descriptors: Option<&DescriptorOptions>,
    ) -> Result<(), ModelMismatch> {
        if k != self.k {
            return Err(ModelMismatch::K {
                model: self.k,
                job: k,
            });
        }
        if descriptors.is_some_and(|d| d != &self.descriptors) {
            return Err(ModelMismatch::Descriptors);
        }
        Ok(())
    }

    /// The file's bytes (module doc).
    pub fn to_bytes(&self) -> Vec<u8> {
        // a Model always serialises (no maps with non-string keys, floats finite or null)
        let body = serde_json::to_vec_pretty(self).unwrap_or_default();
        let mut out = format!(
            "{MAGIC} {VERSION} blake3={}\n",
            blake3::hash(&body).to_hex()
        )
        .into_bytes();
        out.extend_from_slice(&body);
        out
    }

    /// Reads and checks a model file (header, version, checksum, JSON, [`Self::validate`]).
    pub fn from_bytes(bytes: &[u8]) -> Result<Model, ModelError> {
        let nl = bytes
            .iter()
            .position(|&b| b == b'\n')
            .ok_or(ModelError::NotAModel)?;
        let header = std::str::from_utf8(&bytes[..nl]).map_err(|_| ModelError::NotAModel)?;
        let mut words = header.split(' ');
        if words.next() != Some(MAGIC) {
            return Err(ModelError::NotAModel);
        }
        let version = words.next().ok_or(ModelError::NotAModel)?;
        if version != VERSION.to_string() {
            return Err(ModelError::Version {
                found: version.to_string(),
            });
        }
        let expected = words
            .next()
            .and_then(|w| w.strip_prefix("blake3="))
            .ok_or(ModelError::NotAModel)?;
        if words.next().is_some() {
            return Err(ModelError::NotAModel);
        }
        let body = &bytes[nl + 1..];
        let found = blake3::hash(body).to_hex().to_string();
        if found != expected {
            return Err(ModelError::Checksum {
                expected: expected.to_string(),
                found,
            });
        }
        let model: Model =
            serde_json::from_slice(body).map_err(|e| ModelError::Json(e.to_string()))?;
        model.validate()?;
        Ok(model)
    }
}

/// A small consistent model (k = 6, p = 4, 12 descriptor columns) for tests.
#[cfg(test)]
pub(crate) fn example_model() -> Model {
    tests::model()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::flow::lbfgs::StopReason;

    pub(super) fn model() -> Model {
        let descriptors = DescriptorOptions {
            hks: 3,
            wks: 3,
            curvature: 2,
            log_curvature: 2,
            saliency: 2,
            ..Default::default()
        };
        let q = descriptors.count();
        let (k, p) = (6, 4);
        Model {
            descriptors,
            k,
            alpha: 0.1,
            weights_per: WeightsPer::Column,
            weights: (0..q).map(|t| 0.1 * t as f64 + 1.0 / 3.0).collect(),
            p,
            y_basis: (0..k * p).map(|i| (i as f64).sin()).collect(),
            y_eigenvalues: vec![1e-3, 2e-3, 0.1, 0.7],
            training: vec!["mesh000".into(), "mesh001".into()],
            validation: vec![],
            errors: ModelErrors {
                training_pairs: 2,
                training_uniform: 3.5,
                training: 1.25,
                validation_pairs: 0,
                validation_uniform: None,
                validation: None,
            },
            iterations: 17,
            stop: StopReason::FunctionTolerance,
        }
    }

    #[test]
    fn a_model_round_trips_bit_for_bit() {
        let m = model();
        let bytes = m.to_bytes();
        let back = Model::from_bytes(&bytes).unwrap();
        assert_eq!(back, m);
        let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&back.weights), bits(&m.weights));
        assert_eq!(back.to_bytes(), bytes);
        let y = back.y_basis_mat();
        assert_eq!(y[(1, 2)], m.y_basis[6]);
    }

    #[test]
    fn corrupted_or_foreign_files_are_refused() {
        let bytes = model().to_bytes();
        // one changed digit in the body
        let mut bad = bytes.clone();
        let at = bad.iter().rposition(|b| b.is_ascii_digit()).unwrap();
        bad[at] = if bad[at] == b'1' { b'2' } else { b'1' };
        assert!(matches!(
            Model::from_bytes(&bad),
            Err(ModelError::Checksum { .. })
        ));
        // truncated
        assert!(matches!(
            Model::from_bytes(&bytes[..bytes.len() - 3]),
            Err(ModelError::Checksum { .. })
        ));
        assert!(matches!(
            Model::from_bytes(b"ply\nformat"),
            Err(ModelError::NotAModel)
        ));
        let v2 = String::from_utf8(bytes.clone())
            .unwrap()
            .replacen(" 1 ", " 2 ", 1);
        assert!(matches!(
            Model::from_bytes(v2.as_bytes()),
            Err(ModelError::Version { .. })
        ));
        // consistent checksum, inconsistent content
        let mut m = model();
        m.weights.pop();
        assert!(matches!(
            Model::from_bytes(&m.to_bytes()),
            Err(ModelError::Invalid(_))
        ));
        let mut m = model();
        m.weights[0] = -1.0;
        assert!(matches!(
            Model::from_bytes(&m.to_bytes()),
            Err(ModelError::Invalid(_))
        ));
    }

    #[test]
    fn fit_is_checked_against_k_and_descriptors() {
        let m = model();
        assert!(m.fits(6, None).is_ok());
        assert_eq!(
            m.fits(150, None),
            Err(ModelMismatch::K { model: 6, job: 150 })
        );
        let other = DescriptorOptions::default();
        assert_eq!(m.fits(6, Some(&other)), Err(ModelMismatch::Descriptors));
    }
}
