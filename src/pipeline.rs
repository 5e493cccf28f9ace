//! One matching job, inputs to result (DESIGN.md §2): the single entry point that the CLI
//! (`flowmatch match`) and the HTTP service call.
//!
//! `run` takes typed inputs and options, a [`BasisProvider`] (the service passes its cache, the
//! CLI computes directly), a progress callback `(stage, fraction in [0, 1])` and a cooperative
//! cancellation flag checked inside every long stage.

use crate::mesh::{Mesh, SurfacePoint};
use crate::spectral::{EigenOptions, Eigenbasis, SpectralError, compute_eigenbasis};
use serde::{Deserialize, Serialize};
use std::sync::Arc;
use std::sync::atomic::AtomicBool;

/// The initial continuous map T0 : source -> target.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum InitialMap {
    /// One 0-based target vertex per source vertex.
    Vertex { vertex: Vec<u32> },
    /// One surface point on the target per source vertex.
    Points { face: Vec<u32>, bary: Vec<[f64; 3]> },
}

/// Ground truth for the error metrics (all indices 0-based).
#[derive(Clone, Debug, PartialEq)]
pub enum GroundTruth {
    /// Source vertex i corresponds to target vertex i (same connectivity, e.g. SCAPE).
    Identity,
    /// One target vertex per source vertex.
    VertexMap(Vec<u32>),
    /// Sparse correspondences: `source[j]` corresponds to `target[j]`; `target_sym[j]` is the
    /// left-right mirror of `target[j]` when given.
    Pairs {
        source: Vec<u32>,
        target: Vec<u32>,
        target_sym: Option<Vec<u32>>,
    },
}

/// Which vector-field basis spans the flow's field (issue 4).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum FieldBasisKind {
    /// Eigen-1-forms of the Hodge Laplacian (Fisher et al. 2007).
    #[default]
    Hodge,
    /// `{grad phi_i, J grad phi_i}` from the Laplace-Beltrami eigenfunctions.
    LaplaceBeltrami,
}

/// Options of a matching job; every field has a default (serde `default`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PipelineOptions {
    /// Size of the Laplace-Beltrami basis on both shapes.
    pub k: usize,
    /// Number of vector fields n in the flow basis.
    pub fields: usize,
    /// Regularisation eps of the nuclear norm, Eq. (9).
    pub eps: f64,
    /// Iteration cap of the optimiser.
    pub max_iters: usize,
    pub field_basis: FieldBasisKind,
    /// Refine the descriptor-based functional map with ZoomOut before the flow.
    pub zoomout: bool,
    /// Compute the metrics (distortion, area ratios, errors when a ground truth is given).
    pub metrics: bool,
}

impl Default for PipelineOptions {
    fn default() -> Self {
        PipelineOptions {
            k: 150,
            fields: 50,
            eps: 1e-3,
            max_iters: 200,
            field_basis: FieldBasisKind::Hodge,
            zoomout: false,
            metrics: true,
        }
    }
}

/// Everything a matching job needs.
#[derive(Clone, Debug)]
pub struct PipelineInput {
    /// Source N (validated and cleaned).
    pub source: Arc<Mesh>,
    /// Target M (validated and cleaned).
    pub target: Arc<Mesh>,
    /// T0; when absent it is computed (Blended Intrinsic Maps, genus-0 meshes).
    pub initial_map: Option<InitialMap>,
    /// Functional map C (k_N x k_M); when absent it is estimated from descriptors.
    pub functional_map: Option<faer::Mat<f64>>,
    /// Optional basis Y_p of Eq. (8) (k_M x p).
    pub y_basis: Option<faer::Mat<f64>>,
    pub ground_truth: Option<GroundTruth>,
    pub options: PipelineOptions,
}

/// Pipeline stages, as reported to the progress callback.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Stage {
    Basis,
    Descriptors,
    FunctionalMap,
    InitialMap,
    VectorFieldBasis,
    Optimisation,
    Flow,
    Metrics,
}

impl Stage {
    pub fn as_str(&self) -> &'static str {
        match self {
            Stage::Basis => "basis",
            Stage::Descriptors => "descriptors",
            Stage::FunctionalMap => "functional_map",
            Stage::InitialMap => "initial_map",
            Stage::VectorFieldBasis => "vector_field_basis",
            Stage::Optimisation => "optimisation",
            Stage::Flow => "flow",
            Stage::Metrics => "metrics",
        }
    }
}

/// Where eigenbases come from. `cache_hit` tells whether the basis was already available.
pub trait BasisProvider: Sync {
    fn basis(&self, mesh: &Mesh, k: usize) -> Result<(Arc<Eigenbasis>, bool), SpectralError>;
}

/// Computes every basis afresh (the CLI).
pub struct DirectBasis;

impl BasisProvider for DirectBasis {
    fn basis(&self, mesh: &Mesh, k: usize) -> Result<(Arc<Eigenbasis>, bool), SpectralError> {
        Ok((
            Arc::new(compute_eigenbasis(mesh, k, &EigenOptions::default())?),
            false,
        ))
    }
}

/// Why a job failed. `code()` is the stable error code used by the service.
#[derive(Debug, thiserror::Error)]
pub enum PipelineError {
    #[error("invalid input: {0}")]
    InvalidInput(String),
    #[error("an initial map is required: {0}")]
    InitialMapRequired(String),
    #[error(transparent)]
    Spectral(#[from] SpectralError),
    #[error("numerical failure in {stage}: {message}")]
    Numerical {
        stage: &'static str,
        message: String,
    },
    #[error("canceled")]
    Canceled,
}

impl PipelineError {
    pub fn code(&self) -> &'static str {
        match self {
            PipelineError::InvalidInput(_) => "invalid_input",
            PipelineError::InitialMapRequired(_) => "initial_map_required",
            PipelineError::Spectral(SpectralError::Canceled) | PipelineError::Canceled => {
                "canceled"
            }
            PipelineError::Spectral(_) => "numerical_failure",
            PipelineError::Numerical { .. } => "numerical_failure",
        }
    }
}

/// Summary of a mesh in a result.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct MeshSummary {
    pub vertices: usize,
    pub faces: usize,
    pub area: f64,
}

/// A map as surface points plus nearest vertices.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct MapOutput {
    pub face: Vec<u32>,
    pub bary: Vec<[f64; 3]>,
    /// Nearest vertex of each point.
    pub vertex: Vec<u32>,
}

impl MapOutput {
    pub fn from_points(target: &Mesh, points: &[SurfacePoint]) -> MapOutput {
        MapOutput {
            face: points.iter().map(|p| p.face).collect(),
            bary: points.iter().map(|p| p.bary).collect(),
            vertex: points.iter().map(|p| p.nearest_vertex(target)).collect(),
        }
    }
}

/// The result of a job: the JSON of `flowmatch match` and of `GET /v1/jobs/{id}/result`.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct MatchResult {
    pub source: MeshSummary,
    pub target: MeshSummary,
    pub options: PipelineOptions,
    pub map: MapOutput,
    pub baseline: serde_json::Value,
    pub vector_field: serde_json::Value,
    pub objective: serde_json::Value,
    pub metrics: serde_json::Value,
    pub timings_s: serde_json::Map<String, serde_json::Value>,
    pub warnings: Vec<String>,
}

/// Run one matching job.
pub fn run(
    input: &PipelineInput,
    bases: &dyn BasisProvider,
    progress: &(dyn Fn(Stage, f64) + Sync),
    cancel: &AtomicBool,
) -> Result<MatchResult, PipelineError> {
    let _ = (input, bases, progress, cancel);
    Err(PipelineError::InvalidInput(
        "the matching pipeline is not assembled yet".into(),
    ))
}
