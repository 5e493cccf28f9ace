//! The typed result of a job, serialised to the JSON of `flowmatch match` and of
//! `GET /v1/jobs/{id}/result` (the keys `openapi.yaml` documents).

use super::options::{FieldBasisKind, PipelineOptions};
use crate::correspondence::MapOutput;
use crate::flow::lbfgs::StopReason;
use crate::flow::untangle::UntangleInfo;
use crate::metrics::MapMetrics;
use crate::refine::PassStats;
use serde::Serialize;
use std::collections::BTreeMap;

/// Summary of a mesh in a result.
#[derive(Clone, Debug, Serialize, serde::Deserialize, PartialEq)]
pub struct MeshSummary {
    pub vertices: usize,
    pub faces: usize,
    pub area: f64,
}

/// The result of a job.
#[derive(Clone, Debug, Serialize)]
pub struct MatchResult {
    pub source: MeshSummary,
    pub target: MeshSummary,
    pub options: PipelineOptions,
    /// The final map source -> target (refined when the refinement ran).
    pub map: MapOutput,
    /// T0, the map the flow starts from (one target point per source vertex).
    pub initial_map: PointsOutput,
    /// The flowed (and untangled) map before the refinement; equal to `map` when the
    /// refinement did not run.
    pub flow_map: PointsOutput,
    /// Which functional map C the flow followed.
    pub functional_map: super::FunctionalMapReport,
    /// The per-point (NN) conversion of that C.
    pub baseline: Baseline,
    pub vector_field: VectorFieldReport,
    pub objective: ObjectiveReport,
    pub metrics: MatchMetrics,
    /// Present when the job ran on simplified copies of large meshes (`pipeline::multires`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub multiresolution: Option<super::MultiresReport>,
    pub timings_s: Timings,
    pub warnings: Vec<String>,
}

/// A map source -> target as surface points: source vertex i goes to the point of target face
/// `face[i]` with barycentric weights `bary[i]` (0-based).
#[derive(Clone, Debug, Serialize)]
pub struct PointsOutput {
    pub face: Vec<u32>,
    pub bary: Vec<[f64; 3]>,
}

impl PointsOutput {
    pub fn from_points(points: &[crate::mesh::SurfacePoint]) -> PointsOutput {
        PointsOutput {
            face: points.iter().map(|p| p.face).collect(),
            bary: points.iter().map(|p| p.bary).collect(),
        }
    }
}

/// The per-point conversion of C, reported for comparison (and BIM's guide).
#[derive(Clone, Debug, Serialize)]
pub struct Baseline {
    pub nn: VertexBaseline,
}

/// A vertex map source -> target: `vertex[i]` is the target vertex of source vertex i.
#[derive(Clone, Debug, Serialize)]
pub struct VertexBaseline {
    pub vertex: Vec<u32>,
}

/// The flow's field `sum a_i V_i`.
#[derive(Clone, Debug, Serialize)]
pub struct VectorFieldReport {
    pub basis: FieldBasisKind,
    /// `a` (one per field).
    pub coefficients: Vec<f64>,
    /// Eigenvalues of the fields' operator (ascending).
    pub eigenvalues: Vec<f64>,
}

/// The optimisation of Eq. (8) and the refinement after the flow.
#[derive(Clone, Debug, Serialize)]
pub struct ObjectiveReport {
    /// Eq. (8) at a = 0.
    pub initial: f64,
    #[serde(rename = "final")]
    pub final_value: f64,
    pub iterations: usize,
    pub evaluations: usize,
    pub stop: StopReason,
    /// Objective after each accepted iterate, starting with the initial value.
    pub trace: Vec<f64>,
    pub refine: RefineReport,
}

/// What the refinement stage did, or why it did not run.
#[derive(Clone, Debug, Serialize)]
#[serde(untagged)]
pub enum RefineReport {
    Ran {
        /// The refinement runs (`refine.start`) and their spectral energies under the chosen C;
        /// the one of smallest energy is the final map.
        candidates: Vec<super::stages::RefineCandidate>,
        /// Flipped source faces of the kept run's input map.
        flipped_initial: usize,
        passes: Vec<PassStats>,
        untangle_rounds: usize,
        /// The barrier-constrained passes after the untangling (`refine.polish`).
        #[serde(skip_serializing_if = "Vec::is_empty")]
        polish: Vec<PassStats>,
        flipped_final: usize,
    },
    Skipped {
        skipped: String,
    },
}

/// `metrics` of a result: one [`MapMetrics`] per map, all absent when metrics are off.
#[derive(Clone, Debug, Default, Serialize)]
pub struct MatchMetrics {
    /// The flowed map (before the refinement), with what the untangling did.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub flow: Option<FlowMetrics>,
    /// T0.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub initial: Option<MapMetrics>,
    /// The NN baseline.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub nn: Option<MapMetrics>,
    /// The refined (final) map, when the refinement ran.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub refine: Option<MapMetrics>,
    /// With a ground truth: the normalised geodesic error of each map at each evaluated
    /// ground-truth pair (the points behind the `geodesic_error` summaries).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub per_point_error: Option<PerPointErrors>,
}

/// Per-point geodesic errors `d_M(T(s_j), g_j) / sqrt(area M)` of every map on the same
/// evaluated ground-truth pairs j (`crate::metrics::error`).
#[derive(Clone, Debug, Serialize)]
pub struct PerPointErrors {
    /// Source vertex s_j of each evaluated pair (sorted; a vertex may repeat with `.vts` pairs).
    pub source: Vec<u32>,
    pub flow: Vec<f64>,
    pub initial: Vec<f64>,
    pub nn: Vec<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub refine: Option<Vec<f64>>,
}

/// Metrics of the flowed map.
#[derive(Clone, Debug, Serialize)]
pub struct FlowMetrics {
    #[serde(flatten)]
    pub map: MapMetrics,
    pub untangle: UntangleInfo,
}

/// Seconds per stage (`"total"` included), and the service's cache counts: eigenbases (two per
/// job) and the target's field set (one per job: `field_cache_hits` is 1 when the field basis
/// and its operators came from an earlier job).
#[derive(Clone, Debug, Default, Serialize)]
pub struct Timings {
    #[serde(flatten)]
    pub seconds: BTreeMap<String, f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub basis_cache_hits: Option<u64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub basis_cache_misses: Option<u64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub field_cache_hits: Option<u64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub field_cache_misses: Option<u64>,
}

impl Timings {
    /// Seconds of `stage`, if it ran.
    pub fn get(&self, stage: &str) -> Option<f64> {
        self.seconds.get(stage).copied()
    }
}
