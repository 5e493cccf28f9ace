//! One matching job, inputs to result (DESIGN.md §2): the single entry point that the CLI
//! (`flowmatch match`) and the HTTP service call.
//!
//! `run` takes typed inputs and options, a [`BasisProvider`] (the service passes its cache, the
//! CLI computes directly), a progress callback `(stage, fraction in [0, 1])` and a cooperative
//! cancellation flag checked inside every long stage.

use crate::cancel::{CancelToken, Canceled};
pub use crate::correspondence::{GroundTruth, InitialMap, MapOutput};
use crate::mesh::{Mesh, SurfacePoint};
use crate::spectral::{EigenOptions, Eigenbasis, SpectralError, compute_eigenbasis};
use serde::{Deserialize, Serialize};
use std::sync::Arc;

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
    /// Refinement of the flowed map (`crate::refine`); `refine.enabled = false` skips it.
    pub refine: crate::refine::RefineOptions,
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
            refine: crate::refine::RefineOptions::default(),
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
    Refine,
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
            Stage::Refine => "refine",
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
            Arc::new(compute_eigenbasis(
                mesh,
                k,
                &EigenOptions::default(),
                &CancelToken::never(),
            )?),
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
    #[error(transparent)]
    Canceled(#[from] crate::cancel::Canceled),
}

impl PipelineError {
    pub fn code(&self) -> &'static str {
        match self {
            PipelineError::InvalidInput(_) => "invalid_input",
            PipelineError::InitialMapRequired(_) => "initial_map_required",
            PipelineError::Spectral(SpectralError::Canceled(_)) | PipelineError::Canceled(_) => {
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

/// Run one matching job (DESIGN.md §2; Algorithm 1 of the paper).
///
/// Stages: `basis` (both eigenbases through `bases`), `functional_map` (C given, or estimated from
/// descriptors by `crate::fmap`), `initial_map` (T0 given, else Blended Intrinsic Maps), `vector_field_basis`
/// (fields + operators D_i on the target), `optimisation` (Eq. 8 by L-BFGS from a = 0),
/// `flow` (trace `sum a_i V_i` for time 1 from every T0(p)). The NN conversion of C (the
/// baseline in the result) is computed right after C: BIM uses it as its guide.
/// `progress(stage, fraction)` is called at the start and end of every stage and during the long
/// ones; `cancel` is polled inside the optimiser (every iteration) and the tracer (every chunk),
/// and inside the descriptor-based functional map (between descriptor families, per vertex of
/// the saliency, per row of the fit).
pub fn run(
    input: &PipelineInput,
    bases: &dyn BasisProvider,
    progress: &(dyn Fn(Stage, f64) + Sync),
    cancel: &CancelToken,
) -> Result<MatchResult, PipelineError> {
    use crate::flow::lbfgs::{LbfgsOptions, StopReason, minimize};
    use crate::flow::objective::Objective;
    use crate::flow::tracer::{TraceOptions, Tracer};
    use std::sync::atomic::Ordering;
    use std::time::Instant;

    let t_start = Instant::now();
    let mut timings = serde_json::Map::new();
    let mut warnings = Vec::new();
    let opts = &input.options;
    let (src, tgt) = (&*input.source, &*input.target);
    let check_cancel = || cancel.check();
    validate_input(input)?;
    let mut time_stage = |name: &str, t: Instant| {
        timings.insert(
            name.to_string(),
            serde_json::json!(t.elapsed().as_secs_f64()),
        );
    };

    // 1. bases
    check_cancel()?;
    progress(Stage::Basis, 0.0);
    let t = Instant::now();
    let (basis_n, hit_n) = bases.basis(src, opts.k)?;
    progress(Stage::Basis, 0.5);
    check_cancel()?;
    let (basis_m, hit_m) = bases.basis(tgt, opts.k)?;
    if basis_n.k() != opts.k || basis_m.k() != opts.k {
        return Err(PipelineError::Numerical {
            stage: "basis",
            message: format!(
                "basis provider returned k = {} / {} instead of {}",
                basis_n.k(),
                basis_m.k(),
                opts.k
            ),
        });
    }
    let _ = (hit_n, hit_m);
    time_stage("basis", t);
    progress(Stage::Basis, 1.0);

    // 2. functional map
    check_cancel()?;
    progress(Stage::FunctionalMap, 0.0);
    let c = match input.functional_map.clone() {
        Some(c) => c,
        None => {
            let t = Instant::now();
            let (c, _info) = crate::fmap::descriptor_functional_map(
                src,
                &basis_n,
                tgt,
                &basis_m,
                &crate::fmap::FmapOptions::default(),
                cancel,
            )
            .map_err(|e| match e {
                e if e.is_canceled() => PipelineError::Canceled(Canceled),
                e => PipelineError::Numerical {
                    stage: "functional_map",
                    message: e.to_string(),
                },
            })?;
            time_stage("functional_map", t);
            c
        }
    };
    // The NN conversion of C: the baseline reported with the result, and BIM's guide.
    check_cancel()?;
    let t = Instant::now();
    let nn = crate::fmap::nn_vertex_map(c.as_ref(), &basis_n, &basis_m).map_err(|e| {
        PipelineError::Numerical {
            stage: "baseline",
            message: e.to_string(),
        }
    })?;
    time_stage("baseline_nn", t);
    progress(Stage::FunctionalMap, 1.0);

    // 3. initial map
    check_cancel()?;
    progress(Stage::InitialMap, 0.0);
    let tgt_topo = crate::mesh::Topology::new(tgt);
    let t0_points = match input.initial_map.as_ref() {
        Some(init) => initial_points(tgt, &tgt_topo, init)?,
        // No T0 given: Blended Intrinsic Maps (genus 0; holes are capped on copies).
        None => {
            let t = Instant::now();
            let (r, holes) = crate::bim::open::blended_intrinsic_map_open(
                src,
                tgt,
                &crate::bim::BimOptions::default(),
                Some(&nn),
                cancel,
            )
            .map_err(|e| match e {
                crate::bim::BimError::Canceled(_) => {
                    PipelineError::Canceled(crate::cancel::Canceled)
                }
                crate::bim::BimError::Numerical(m) => PipelineError::Numerical {
                    stage: "initial_map",
                    message: format!("Blended Intrinsic Maps: {m}"),
                },
                other => PipelineError::InitialMapRequired(format!(
                    "no initial map given and Blended Intrinsic Maps cannot run: {other}"
                )),
            })?;
            time_stage("initial_map", t);
            warnings.extend(holes.warning());
            r.map
        }
    };
    progress(Stage::InitialMap, 1.0);

    // 4. vector-field basis and operators
    check_cancel()?;
    progress(Stage::VectorFieldBasis, 0.0);
    let t = Instant::now();
    let fields = match opts.field_basis {
        FieldBasisKind::LaplaceBeltrami => {
            crate::vectorfield::lb_field_basis(tgt, &basis_m, opts.fields)
        }
        FieldBasisKind::Hodge => {
            crate::vectorfield::hodge::hodge_field_basis(tgt, &basis_m, opts.fields, cancel)
                .map_err(|e| match e {
                    crate::vectorfield::hodge::HodgeError::Canceled(_) => {
                        PipelineError::Canceled(crate::cancel::Canceled)
                    }
                    e => PipelineError::Numerical {
                        stage: "vector_field_basis",
                        message: e.to_string(),
                    },
                })?
        }
    };
    if fields.len() < opts.fields {
        warnings.push(format!(
            "only {} vector fields available (requested {}): the basis is too small",
            fields.len(),
            opts.fields
        ));
    }
    progress(Stage::VectorFieldBasis, 0.5);
    check_cancel()?;
    let ops = crate::vectorfield::operators(tgt, &basis_m, &fields, cancel)?;
    time_stage("vector_field_basis", t);
    progress(Stage::VectorFieldBasis, 1.0);

    // 5. optimisation of Eq. (8)
    check_cancel()?;
    progress(Stage::Optimisation, 0.0);
    let t = Instant::now();
    let c_t0 =
        crate::fmap::surface_map_to_fmap(&t0_points, tgt, &basis_n, &basis_m, opts.k, opts.k)
            .map_err(|e| PipelineError::InvalidInput(format!("initial_map: {e}")))?;
    let obj = Objective::new(c_t0, &c, input.y_basis.clone(), ops, opts.eps);
    let lopts = LbfgsOptions {
        max_iters: opts.max_iters,
        ..Default::default()
    };
    let iters_seen = std::sync::atomic::AtomicUsize::new(0);
    let max_it = opts.max_iters.max(1) as f64;
    let res = minimize(
        |a| obj.value_grad(a),
        &vec![0.0; obj.n_fields()],
        &lopts,
        &|| {
            let i = iters_seen.fetch_add(1, Ordering::Relaxed);
            progress(Stage::Optimisation, (i as f64 / max_it).min(0.99));
            cancel.is_canceled()
        },
    )
    .map_err(|e| PipelineError::Numerical {
        stage: "optimisation",
        message: e.to_string(),
    })?;
    match res.stop {
        StopReason::Canceled => return Err(Canceled.into()),
        StopReason::MaxIterations => warnings.push(format!(
            "optimisation stopped at the iteration cap ({})",
            opts.max_iters
        )),
        StopReason::LineSearchFailed => warnings
            .push("optimisation stopped: the line search found no further decrease".to_string()),
        _ => {}
    }
    time_stage("optimisation", t);
    progress(Stage::Optimisation, 1.0);

    // 6. flow
    check_cancel()?;
    progress(Stage::Flow, 0.0);
    let t = Instant::now();
    let field = fields.combine(&res.x);
    let tracer = Tracer::new(tgt);
    let (mut points, stats) = tracer.trace(&field, &t0_points, &TraceOptions::default(), cancel)?;
    if stats.step_capped > 0 {
        warnings.push(format!(
            "{} flow lines reached the step cap",
            stats.step_capped
        ));
    }
    if stats.stopped_at_boundary > 0 {
        warnings.push(format!(
            "{} flow lines stopped at a boundary edge",
            stats.stopped_at_boundary
        ));
    }
    time_stage("flow", t);
    // Untangle the faces the flowed map folds (mostly T0's folds, which a flow keeps).
    let t = Instant::now();
    let untangled = crate::flow::untangle::untangle(
        src,
        tgt,
        tracer.topology(),
        &mut points,
        &crate::flow::untangle::UntangleOptions::default(),
    );
    time_stage("untangle", t);
    progress(Stage::Flow, 1.0);

    // 7. refinement of the flowed map (issue 13): all of C's frequencies, continuity kept
    let flowed = points;
    let run_refine = opts.refine.enabled && opts.k >= opts.refine.min_k;
    let (points, refine_json) = if run_refine {
        check_cancel()?;
        progress(Stage::Refine, 0.0);
        let t = Instant::now();
        let r = crate::refine::refine(
            src,
            &basis_n,
            tgt,
            &basis_m,
            &flowed,
            Some(c.as_ref()),
            &opts.refine,
            cancel,
        )
        .map_err(|e| match e {
            crate::refine::RefineError::Canceled(c) => PipelineError::Canceled(c),
            e => PipelineError::Numerical {
                stage: "refine",
                message: e.to_string(),
            },
        })?;
        time_stage("refine", t);
        progress(Stage::Refine, 1.0);
        let j = serde_json::json!({
            "flipped_initial": r.flipped_initial,
            "passes": r.passes,
            "untangle_rounds": r.untangle_rounds,
            "flipped_final": r.flipped_final,
        });
        (r.points, j)
    } else {
        let why = if opts.refine.enabled {
            format!(
                "skipped: k = {} < refine.min_k = {}",
                opts.k, opts.refine.min_k
            )
        } else {
            "disabled".to_string()
        };
        (flowed.clone(), serde_json::json!({ "skipped": why }))
    };

    // 8. metrics (issue 5) of T_C, T0 and the NN baseline, sharing geodesic solvers.
    let metrics = if opts.metrics {
        check_cancel()?;
        progress(Stage::Metrics, 0.0);
        let t = Instant::now();
        let refined = run_refine.then_some(&points[..]);
        let mut metrics = compute_metrics(input, &flowed, refined, &t0_points, &nn, cancel)?;
        metrics["flow"]["untangle"] = serde_json::json!(untangled);
        time_stage("metrics", t);
        metrics
    } else {
        serde_json::json!({})
    };
    progress(Stage::Metrics, 1.0);
    timings.insert(
        "total".into(),
        serde_json::json!(t_start.elapsed().as_secs_f64()),
    );
    let summary = |m: &Mesh| MeshSummary {
        vertices: m.n_vertices(),
        faces: m.n_faces(),
        area: m.area(),
    };
    Ok(MatchResult {
        source: summary(src),
        target: summary(tgt),
        options: opts.clone(),
        map: MapOutput::from_points(tgt, &points),
        baseline: serde_json::json!({ "nn": { "vertex": nn } }),
        vector_field: serde_json::json!({
            "basis": opts.field_basis,
            "coefficients": res.x,
            "eigenvalues": fields.eigenvalues,
        }),
        objective: serde_json::json!({
            "initial": res.initial_f,
            "final": res.f,
            "iterations": res.iterations,
            "evaluations": res.evaluations,
            "stop": res.stop,
            "trace": res.trace,
            "refine": refine_json,
        }),
        metrics,
        timings_s: timings,
        warnings,
    })
}

/// `{"flow": M, "initial": M, "nn": M}` (and `"refine": M` for the refined map) of
/// [`crate::metrics::maps_metrics`].
fn compute_metrics(
    input: &PipelineInput,
    flow: &[SurfacePoint],
    refined: Option<&[SurfacePoint]>,
    initial: &[SurfacePoint],
    nn: &[u32],
    cancel: &CancelToken,
) -> Result<serde_json::Value, PipelineError> {
    use crate::metrics::{GeodesicCache, MetricsError, MetricsOptions, maps_metrics};
    let (src, tgt) = (&*input.source, &*input.target);
    let err = |e: MetricsError| match e {
        MetricsError::Canceled(_) => PipelineError::Canceled(crate::cancel::Canceled),
        MetricsError::InvalidGroundTruth { .. } => PipelineError::InvalidInput(e.to_string()),
        e => PipelineError::Numerical {
            stage: "metrics",
            message: e.to_string(),
        },
    };
    let nn_points = crate::metrics::vertex_map_points(tgt, nn).map_err(err)?;
    let mut maps = vec![flow, initial, &nn_points];
    maps.extend(refined);
    let m = maps_metrics(
        src,
        tgt,
        &maps,
        input.ground_truth.as_ref(),
        &MetricsOptions::default(),
        &GeodesicCache::default(),
        cancel,
    )
    .map_err(err)?;
    let mut out = serde_json::json!({"flow": m[0], "initial": m[1], "nn": m[2]});
    if let Some(r) = m.get(3) {
        out["refine"] = serde_json::to_value(r).unwrap_or_default();
    }
    Ok(out)
}

/// Checks of the typed input that do not need any computation; errors name the offending item.
fn validate_input(input: &PipelineInput) -> Result<(), PipelineError> {
    let o = &input.options;
    let bad = |s: String| Err(PipelineError::InvalidInput(s));
    if o.k < 2 {
        return bad(format!("options.k = {} must be at least 2", o.k));
    }
    if o.fields == 0 {
        return bad("options.fields must be at least 1".into());
    }
    if !(o.eps.is_finite() && o.eps > 0.0) {
        return bad(format!("options.eps = {} must be a positive number", o.eps));
    }
    let (ns, nt) = (input.source.n_vertices(), input.target.n_vertices());
    if o.k > ns.min(nt) {
        return bad(format!(
            "options.k = {} exceeds the vertex count (source {ns}, target {nt})",
            o.k
        ));
    }
    if let Some(c) = &input.functional_map {
        if c.nrows() != o.k || c.ncols() != o.k {
            return bad(format!(
                "functional_map has shape {} x {} but k = {} needs {} x {}",
                c.nrows(),
                c.ncols(),
                o.k,
                o.k,
                o.k
            ));
        }
        if let Some((i, j)) = first_non_finite(c) {
            return bad(format!("functional_map[{i}][{j}] is not finite"));
        }
    }
    if let Some(y) = &input.y_basis {
        if y.nrows() != o.k || y.ncols() == 0 {
            return bad(format!(
                "y_basis has shape {} x {} but must be k x p with k = {} and p >= 1",
                y.nrows(),
                y.ncols(),
                o.k
            ));
        }
        if let Some((i, j)) = first_non_finite(y) {
            return bad(format!("y_basis[{i}][{j}] is not finite"));
        }
    }
    match &input.initial_map {
        None => {}
        Some(InitialMap::Vertex { vertex }) => {
            if vertex.len() != ns {
                return bad(format!(
                    "initial_map.vertex has {} entries but the source has {ns} vertices",
                    vertex.len()
                ));
            }
            if let Some((i, v)) = vertex.iter().enumerate().find(|(_, v)| **v as usize >= nt) {
                return bad(format!(
                    "initial_map.vertex[{i}] = {v} is out of range (target has {nt} vertices)"
                ));
            }
        }
        Some(InitialMap::Points { face, bary }) => {
            if face.len() != ns || bary.len() != ns {
                return bad(format!(
                    "initial_map has {} faces and {} barycentric triples but the source has {ns} vertices",
                    face.len(),
                    bary.len()
                ));
            }
            let nf = input.target.n_faces();
            if let Some((i, f)) = face.iter().enumerate().find(|(_, f)| **f as usize >= nf) {
                return bad(format!(
                    "initial_map.face[{i}] = {f} is out of range (target has {nf} faces)"
                ));
            }
            for (i, b) in bary.iter().enumerate() {
                let s: f64 = b.iter().sum();
                if !b.iter().all(|x| x.is_finite() && *x >= -1e-9) || (s - 1.0).abs() > 1e-6 {
                    return bad(format!(
                        "initial_map.bary[{i}] = {b:?} is not a barycentric triple (non-negative, sum 1)"
                    ));
                }
            }
        }
    }
    Ok(())
}

fn first_non_finite(m: &faer::Mat<f64>) -> Option<(usize, usize)> {
    for i in 0..m.nrows() {
        for j in 0..m.ncols() {
            if !m[(i, j)].is_finite() {
                return Some((i, j));
            }
        }
    }
    None
}

/// T0 as surface points on the target (validated by [`validate_input`]).
fn initial_points(
    target: &Mesh,
    topo: &crate::mesh::Topology,
    init: &InitialMap,
) -> Result<Vec<SurfacePoint>, PipelineError> {
    init.to_points(target, &topo.vertex_faces).map_err(|i| {
        // Only vertex maps can fail (surface points are always placed).
        let v = match init {
            InitialMap::Vertex { vertex } => vertex.get(i).copied().unwrap_or_default(),
            InitialMap::Points { .. } => 0,
        };
        PipelineError::InvalidInput(format!(
            "initial_map.vertex[{i}] = {v} is a target vertex without faces"
        ))
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::flow::tracer::{TraceOptions, Tracer};
    use crate::mesh::{cross, dot, generate, norm, scale, sub};
    use faer::Mat;

    fn ellipsoid(sub_: usize) -> Mesh {
        generate::ellipsoid(sub_, [1.2, 0.8, 0.6])
    }

    /// A smooth non-isometric field: a rotation about a tilted axis plus a constant push along y,
    /// projected on each face.
    fn distortion_field(m: &Mesh, amp: f64) -> Vec<[f64; 3]> {
        let axis = [0.2, 0.5, 1.0];
        let axis = scale(axis, 1.0 / norm(axis));
        (0..m.n_faces())
            .map(|f| {
                let c = m.face_centroid(f);
                let mut v = scale(cross(axis, c), 0.35 * amp);
                v[1] += 0.25 * amp * (1.0 - c[1] * c[1]);
                let n = m.face_normal_scaled(f);
                let n = scale(n, 1.0 / norm(n));
                sub(v, scale(n, dot(v, n)))
            })
            .collect()
    }

    fn flowed_identity(m: &Mesh, field: &[[f64; 3]]) -> Vec<SurfacePoint> {
        let tr = Tracer::new(m);
        let starts: Vec<SurfacePoint> = (0..m.n_vertices() as u32)
            .map(|v| SurfacePoint::at_vertex(m, &tr.topology().vertex_faces, v).unwrap())
            .collect();
        tr.trace(
            field,
            &starts,
            &TraceOptions::default(),
            &CancelToken::never(),
        )
        .unwrap()
        .0
    }

    fn mean_err(m: &Mesh, pts: &[SurfacePoint], truth: &[u32]) -> f64 {
        pts.iter()
            .zip(truth)
            .map(|(p, &t)| norm(sub(p.position(m), m.vertices[t as usize])))
            .sum::<f64>()
            / pts.len() as f64
    }

    fn out_points(r: &MatchResult) -> Vec<SurfacePoint> {
        r.map.points()
    }

    fn input(
        m: &Arc<Mesh>,
        t0: &[SurfacePoint],
        c: Mat<f64>,
        kind: FieldBasisKind,
        k: usize,
        n: usize,
    ) -> PipelineInput {
        PipelineInput {
            source: m.clone(),
            target: m.clone(),
            initial_map: Some(InitialMap::Points {
                face: t0.iter().map(|p| p.face).collect(),
                bary: t0.iter().map(|p| p.bary).collect(),
            }),
            functional_map: Some(c),
            y_basis: None,
            ground_truth: None,
            options: PipelineOptions {
                k,
                fields: n,
                max_iters: 100,
                field_basis: kind,
                ..Default::default()
            },
        }
    }

    #[test]
    fn recovers_the_ground_truth_from_a_flowed_initial_map() {
        let m = Arc::new(ellipsoid(3));
        let t0 = flowed_identity(&m, &distortion_field(&m, 1.0));
        let id: Vec<u32> = (0..m.n_vertices() as u32).collect();
        let e0 = mean_err(&m, &t0, &id);
        assert!(e0 > 0.15, "T0 is not distorted enough: {e0}");
        for kind in [FieldBasisKind::LaplaceBeltrami, FieldBasisKind::Hodge] {
            let k = 30;
            let inp = input(&m, &t0, Mat::identity(k, k), kind, k, 20);
            let r = run(&inp, &DirectBasis, &|_, _| {}, &CancelToken::never()).unwrap();
            let e = mean_err(&m, &out_points(&r), &id);
            let (fi, ff) = (
                r.objective["initial"].as_f64().unwrap(),
                r.objective["final"].as_f64().unwrap(),
            );
            eprintln!("{kind:?}: T0 mean err {e0:.4}, output {e:.4}, objective {fi:.4} -> {ff:.4}");
            assert!(ff < 0.5 * fi);
            assert!(e < 0.2 * e0, "{kind:?}: output mean error {e} vs T0 {e0}");
        }
    }

    #[test]
    fn result_metrics_show_what_the_flow_changed() {
        // Issue 5 layout: {"flow": M, "initial": M, "nn": M}; with the identity ground truth the
        // flow's geodesic error is below T0's.
        let m = Arc::new(ellipsoid(3));
        let t0 = flowed_identity(&m, &distortion_field(&m, 1.0));
        let k = 30;
        let mut inp = input(
            &m,
            &t0,
            Mat::identity(k, k),
            FieldBasisKind::LaplaceBeltrami,
            k,
            20,
        );
        inp.ground_truth = Some(GroundTruth::Identity);
        let r = run(&inp, &DirectBasis, &|_, _| {}, &CancelToken::never()).unwrap();
        let err = |w: &str| r.metrics[w]["geodesic_error"]["mean"].as_f64().unwrap();
        assert!(
            err("flow") < 0.5 * err("initial"),
            "{} vs {}",
            err("flow"),
            err("initial")
        );
        assert!(err("nn").is_finite());
        for w in ["flow", "initial", "nn"] {
            assert!(r.metrics[w]["edge_stretch"]["p99"].as_f64().unwrap() > 0.0);
            assert_eq!(
                r.metrics[w]["geodesic_error"]["curve"]
                    .as_array()
                    .unwrap()
                    .len(),
                101
            );
        }
        inp.ground_truth = None;
        let r = run(&inp, &DirectBasis, &|_, _| {}, &CancelToken::never()).unwrap();
        assert!(r.metrics["flow"].get("geodesic_error").is_none());
        assert!(r.metrics["flow"]["distortion"]["r"].is_array());
    }

    #[test]
    fn symmetric_blend_keeps_the_orientation_of_t0() {
        let m = Arc::new(ellipsoid(3));
        let n = m.n_vertices();
        // mirror x -> -x as a vertex permutation
        let sym: Vec<u32> = m
            .vertices
            .iter()
            .map(|p| {
                let q = [-p[0], p[1], p[2]];
                (0..n)
                    .min_by(|&a, &b| {
                        norm(sub(m.vertices[a], q)).total_cmp(&norm(sub(m.vertices[b], q)))
                    })
                    .unwrap() as u32
            })
            .collect();
        let k = 30;
        let b = DirectBasis.basis(&m, k).unwrap().0;
        let topo = crate::mesh::Topology::new(&m);
        let sym_pts: Vec<SurfacePoint> = sym
            .iter()
            .map(|&v| SurfacePoint::at_vertex(&m, &topo.vertex_faces, v).unwrap())
            .collect();
        let c_s = crate::fmap::surface_map_to_fmap(&sym_pts, &m, &b, &b, k, k).unwrap();
        let c = (Mat::<f64>::identity(k, k) + &c_s) * faer::Scale(0.5);
        let t0 = flowed_identity(&m, &distortion_field(&m, 0.6));
        let id: Vec<u32> = (0..n as u32).collect();
        let e0 = mean_err(&m, &t0, &id);
        for kind in [FieldBasisKind::LaplaceBeltrami, FieldBasisKind::Hodge] {
            let r = run(
                &input(&m, &t0, c.clone(), kind, k, 20),
                &DirectBasis,
                &|_, _| {},
                &CancelToken::never(),
            )
            .unwrap();
            let out = out_points(&r);
            let e_id = mean_err(&m, &out, &id);
            let e_sym = mean_err(&m, &out, &sym);
            eprintln!(
                "{kind:?}: T0 err {e0:.4}; output err vs identity {e_id:.4}, vs mirror {e_sym:.4}"
            );
            assert!(e_id < 0.25 * e_sym, "{kind:?}: drifted towards the mirror");
            assert!(e_id < e0, "{kind:?}: output {e_id} worse than T0 {e0}");
        }
    }

    #[test]
    fn invalid_inputs_are_named() {
        let m = Arc::new(generate::icosphere(1));
        let k = 10;
        let t0: Vec<SurfacePoint> = vec![
            SurfacePoint {
                face: 0,
                bary: [1.0, 0.0, 0.0]
            };
            m.n_vertices()
        ];
        let base = input(
            &m,
            &t0,
            Mat::identity(k, k),
            FieldBasisKind::LaplaceBeltrami,
            k,
            4,
        );
        let err = |inp: &PipelineInput| {
            run(inp, &DirectBasis, &|_, _| {}, &CancelToken::never())
                .err()
                .map(|e| e.to_string())
                .unwrap_or_default()
        };
        let mut a = base.clone();
        a.initial_map = Some(InitialMap::Vertex { vertex: vec![0; 5] });
        assert!(err(&a).contains("initial_map.vertex has 5 entries"));
        let mut a = base.clone();
        let mut v = vec![0u32; m.n_vertices()];
        v[3] = 999;
        a.initial_map = Some(InitialMap::Vertex { vertex: v });
        assert!(err(&a).contains("initial_map.vertex[3] = 999"));
        let mut a = base.clone();
        a.functional_map = Some(Mat::identity(k + 1, k));
        assert!(err(&a).contains("functional_map has shape 11 x 10"));
        let mut a = base.clone();
        a.initial_map = None;
        a.source = Arc::new(generate::torus(2.0, 0.5, 12, 6));
        assert_eq!(
            run(&a, &DirectBasis, &|_, _| {}, &CancelToken::never())
                .err()
                .unwrap()
                .code(),
            "initial_map_required"
        );
        let cancel = CancelToken::new();
        cancel.cancel();
        assert!(matches!(
            run(&base, &DirectBasis, &|_, _| {}, &cancel),
            Err(PipelineError::Canceled(_))
        ));
    }

    /// Raises `cancel` from the first progress call of `stage` (after the stage's entry check,
    /// so only the checks inside the stage can see it), asserts that the run stops there, and
    /// that the same input without the flag runs to the end.
    fn assert_cancel_stops_inside(inp: &PipelineInput, stage: Stage) {
        let cancel = CancelToken::never();
        let stages = std::sync::Mutex::new(Vec::new());
        let progress = |s: Stage, f: f64| {
            stages.lock().unwrap().push((s, f));
            if s == stage {
                cancel.cancel();
            }
        };
        let r = run(inp, &DirectBasis, &progress, &cancel);
        assert!(
            matches!(r, Err(PipelineError::Canceled(_))),
            "{:?}",
            r.err()
        );
        assert_eq!(stages.lock().unwrap().last(), Some(&(stage, 0.0)));
        assert!(run(inp, &DirectBasis, &|_, _| {}, &CancelToken::never()).is_ok());
    }

    /// T0 = the identity, one surface point at every vertex.
    fn identity_points(m: &Mesh) -> Vec<SurfacePoint> {
        let vf = crate::mesh::Topology::new(m).vertex_faces;
        (0..m.n_vertices() as u32)
            .map(|v| SurfacePoint::at_vertex(m, &vf, v).unwrap())
            .collect()
    }

    #[test]
    fn a_cancel_during_the_hodge_basis_stops_inside_the_stage() {
        // Only the checks inside the Hodge solver and the operator loop can see the flag.
        let m = Arc::new(ellipsoid(2));
        let t0 = identity_points(&m);
        let inp = input(&m, &t0, Mat::identity(20, 20), FieldBasisKind::Hodge, 20, 8);
        assert_cancel_stops_inside(&inp, Stage::VectorFieldBasis);
    }

    #[test]
    fn a_cancel_during_the_descriptor_functional_map_stops_inside_the_stage() {
        // No C given: only the checks inside descriptors / the fit can see the flag.
        let m = Arc::new(ellipsoid(2));
        let t0 = identity_points(&m);
        let mut inp = input(
            &m,
            &t0,
            Mat::identity(20, 20),
            FieldBasisKind::LaplaceBeltrami,
            20,
            8,
        );
        inp.functional_map = None;
        assert_cancel_stops_inside(&inp, Stage::FunctionalMap);
    }
}
