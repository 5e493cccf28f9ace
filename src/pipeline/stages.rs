//! The stages of a job as functions, in the order [`super::run`] calls them. `flowmatch eval`,
//! `flowmatch bim --guide descriptors` and the service reuse them (through `run` or directly), so
//! the chain "bases -> descriptor C -> NN guide -> BIM" exists once.
//!
//! Every stage takes a [`Recorder`]: it reports progress, polls the cancel token, and collects
//! the stage's seconds and warnings.

use super::options::FieldBasisKind;
use super::result::{FlowMetrics, MatchMetrics, PerPointErrors};
use super::{BasisProvider, FieldSet, InitialMap, PipelineError, PipelineOptions, Stage};
use crate::cancel::{CancelToken, Canceled};
use crate::flow::lbfgs::{LbfgsOptions, LbfgsResult, StopReason, minimize};
use crate::flow::objective::Objective;
use crate::flow::tracer::{TraceOptions, Tracer};
use crate::flow::untangle::{UntangleInfo, UntangleOptions, untangle};
use crate::mesh::{Mesh, MeshGeometry, SurfacePoint};
use crate::refine::{RefineError, RefineOptions, RefineResult, RefineSetup, RefineStart};
use crate::spectral::Eigenbasis;
use crate::vectorfield::FieldBasis;
use faer::{Mat, MatRef};
use std::collections::BTreeMap;
use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Instant;

/// Progress, cancellation, seconds and warnings of one job.
pub struct Recorder<'a> {
    progress: &'a (dyn Fn(Stage, f64) + Sync),
    pub cancel: &'a CancelToken,
    pub seconds: BTreeMap<String, f64>,
    pub warnings: Vec<String>,
}

impl<'a> Recorder<'a> {
    pub fn new(progress: &'a (dyn Fn(Stage, f64) + Sync), cancel: &'a CancelToken) -> Self {
        Recorder {
            progress,
            cancel,
            seconds: BTreeMap::new(),
            warnings: Vec::new(),
        }
    }

    /// Polls the token, then reports `stage` at `fraction`.
    pub fn at(&self, stage: Stage, fraction: f64) -> Result<(), Canceled> {
        self.cancel.check()?;
        (self.progress)(stage, fraction);
        Ok(())
    }

    /// Reports `stage` at `fraction` without polling (inside a stage).
    pub fn report(&self, stage: Stage, fraction: f64) {
        (self.progress)(stage, fraction);
    }

    /// Adds the seconds since `t` to `name` (a stage run several times sums its runs).
    pub fn time(&mut self, name: &str, t: Instant) {
        *self.seconds.entry(name.to_string()).or_insert(0.0) += t.elapsed().as_secs_f64();
    }
}

/// Both eigenbases (stage `basis`), checked to have `k` functions.
pub fn eigenbases(
    source: &Mesh,
    target: &Mesh,
    k: usize,
    bases: &dyn BasisProvider,
    rec: &mut Recorder<'_>,
) -> Result<(Arc<Eigenbasis>, Arc<Eigenbasis>), PipelineError> {
    rec.at(Stage::Basis, 0.0)?;
    let t = Instant::now();
    let (basis_n, _) = bases.basis(source, k)?;
    rec.at(Stage::Basis, 0.5)?;
    let (basis_m, _) = bases.basis(target, k)?;
    if basis_n.k() != k || basis_m.k() != k {
        return Err(PipelineError::numerical(
            "basis",
            format!(
                "basis provider returned k = {} / {} instead of {k}",
                basis_n.k(),
                basis_m.k(),
            ),
        ));
    }
    rec.time("basis", t);
    rec.report(Stage::Basis, 1.0);
    Ok((basis_n, basis_m))
}

/// The descriptor functional map C (k_N x k_M, Eq. 1; `crate::fmap`, default options).
pub fn descriptor_functional_map(
    source: &Mesh,
    basis_n: &Eigenbasis,
    target: &Mesh,
    basis_m: &Eigenbasis,
    rec: &mut Recorder<'_>,
) -> Result<Mat<f64>, PipelineError> {
    let t = Instant::now();
    let (c, _info) = crate::fmap::descriptor_functional_map(
        source,
        basis_n,
        target,
        basis_m,
        &crate::fmap::FmapOptions::default(),
        rec.cancel,
    )
    .map_err(|e| match e {
        e if e.is_canceled() => PipelineError::Canceled(Canceled),
        e => PipelineError::numerical("functional_map", e),
    })?;
    rec.time("functional_map", t);
    Ok(c)
}

/// The NN conversion of C (source vertex -> target vertex): the baseline of the result and
/// BIM's guide.
pub fn nn_baseline(
    c: MatRef<'_, f64>,
    basis_n: &Eigenbasis,
    basis_m: &Eigenbasis,
    rec: &mut Recorder<'_>,
) -> Result<Vec<u32>, PipelineError> {
    rec.cancel.check()?;
    let t = Instant::now();
    let nn = crate::fmap::nn_vertex_map(c, basis_n, basis_m)
        .map_err(|e| PipelineError::numerical("baseline", e))?;
    rec.time("baseline_nn", t);
    Ok(nn)
}

/// T0 from stage `initial_map`.
pub struct InitialMapOut {
    /// T0 as target surface points: the given map, or BIM's.
    pub points: Vec<SurfacePoint>,
    /// Which of BIM's selections T0 is (absent for a given T0).
    pub selection: Option<crate::bim::BimSelection>,
    /// BIM's other selections' maps (`bim::BimResult::alternatives`).
    pub alternatives: Vec<crate::bim::AlternativeMap>,
    /// BIM's info (absent for a given T0).
    pub bim: Option<crate::bim::BimInfo>,
}

/// Which extra T0 candidates [`initial_map`] computes besides BIM's result and its other
/// selections.
#[derive(Clone, Copy, Debug, Default)]
pub struct T0Alternatives {
    /// Plain BIM's next groups (`bim::BimOptions::alternative_groups`).
    pub groups: usize,
    /// Plain BIM from the target to the source, inverted (`bim::BimSelection::Reverse`;
    /// timed as `initial_map_reverse`).
    pub reverse: bool,
}

/// T0: the given map, or Blended Intrinsic Maps guided by `guides` (genus 0; holes are capped
/// on copies, with a warning), with the extra candidates `extra` asks for among its
/// alternatives.
pub fn initial_map(
    source: &Mesh,
    target: &MeshGeometry<'_>,
    given: Option<&InitialMap>,
    guides: &[&[u32]],
    extra: T0Alternatives,
    rec: &mut Recorder<'_>,
) -> Result<InitialMapOut, PipelineError> {
    rec.at(Stage::InitialMap, 0.0)?;
    let out = match given {
        Some(init) => InitialMapOut {
            points: given_points(target, init)?,
            selection: None,
            alternatives: Vec::new(),
            bim: None,
        },
        None => {
            let t = Instant::now();
            let bim_error = |e| match e {
                crate::bim::BimError::Canceled(_) => PipelineError::Canceled(Canceled),
                crate::bim::BimError::Numerical(m) => PipelineError::Numerical {
                    stage: "initial_map",
                    message: format!("Blended Intrinsic Maps: {m}"),
                },
                other => PipelineError::InitialMapRequired(format!(
                    "no initial map given and Blended Intrinsic Maps cannot run: {other}"
                )),
            };
            let (r, holes) = crate::bim::open::blended_intrinsic_map_open(
                source,
                target.mesh(),
                &crate::bim::BimOptions {
                    alternative_groups: extra.groups,
                    ..crate::bim::BimOptions::default()
                },
                guides,
                rec.cancel,
            )
            .map_err(bim_error)?;
            rec.time("initial_map", t);
            rec.warnings.extend(holes.warning());
            let mut alternatives = r.alternatives;
            if extra.reverse {
                // An extra candidate only: where it cannot be made, T0 is chosen without it.
                let t = Instant::now();
                let reverse = crate::bim::open::blended_intrinsic_map_open(
                    target.mesh(),
                    source,
                    &crate::bim::BimOptions::default(),
                    &[],
                    rec.cancel,
                )
                .and_then(|(back, _)| {
                    crate::bim::invert::invert_map(source, target.mesh(), &back.map)
                });
                match reverse {
                    Ok(map) => alternatives.push(crate::bim::AlternativeMap {
                        selection: crate::bim::BimSelection::Reverse,
                        map,
                    }),
                    Err(crate::bim::BimError::Canceled(_)) => {
                        return Err(PipelineError::Canceled(Canceled));
                    }
                    Err(e) => rec.warnings.push(format!(
                        "Blended Intrinsic Maps from the target to the source (a T0 candidate) \
                         failed and was left out: {e}"
                    )),
                }
                rec.time("initial_map_reverse", t);
            }
            InitialMapOut {
                points: r.map,
                selection: Some(r.selection),
                alternatives,
                bim: Some(r.info),
            }
        }
    };
    rec.report(Stage::InitialMap, 1.0);
    Ok(out)
}

/// A given T0 as surface points (validated by [`super::validate_input`]), with the target's
/// vertex faces.
fn given_points(
    target: &MeshGeometry<'_>,
    init: &InitialMap,
) -> Result<Vec<SurfacePoint>, PipelineError> {
    let vertex_faces = &target.topology().vertex_faces;
    init.to_points(target.mesh(), vertex_faces).map_err(|i| {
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

/// The flow's field basis on the target and its operators D_i (stage `vector_field_basis`),
/// through `bases` (the service's cache returns the set of an earlier job on the same target,
/// eigenbasis and field options; the CLI computes it).
pub fn field_basis(
    target: &MeshGeometry<'_>,
    basis_m: &Eigenbasis,
    opts: &PipelineOptions,
    bases: &dyn BasisProvider,
    rec: &mut Recorder<'_>,
) -> Result<Arc<FieldSet>, PipelineError> {
    rec.at(Stage::VectorFieldBasis, 0.0)?;
    let t = Instant::now();
    let compute = || -> Result<FieldSet, PipelineError> {
        let fields = match opts.field_basis {
            FieldBasisKind::LaplaceBeltrami => {
                crate::vectorfield::lb_field_basis(target, basis_m, opts.fields)
            }
            FieldBasisKind::Hodge => crate::vectorfield::hodge::hodge_field_basis(
                target,
                basis_m,
                opts.fields,
                rec.cancel,
            )
            .map_err(|e| match e {
                crate::vectorfield::hodge::HodgeError::Canceled(_) => {
                    PipelineError::Canceled(Canceled)
                }
                e => PipelineError::numerical("vector_field_basis", e),
            })?,
        };
        rec.at(Stage::VectorFieldBasis, 0.5)?;
        let operators = crate::vectorfield::operators(target, basis_m, &fields, rec.cancel)?;
        Ok(FieldSet { fields, operators })
    };
    let (set, _cached) = bases.field_set(basis_m, opts.field_basis, opts.fields, &compute)?;
    if set.fields.len() < opts.fields {
        rec.warnings.push(format!(
            "only {} vector fields available (requested {}): the basis is too small",
            set.fields.len(),
            opts.fields
        ));
    }
    rec.time("vector_field_basis", t);
    rec.report(Stage::VectorFieldBasis, 1.0);
    Ok(set)
}

/// Eq. (8) minimised by L-BFGS from a = 0 (stage `optimisation`). `c_t0` is T0's functional map,
/// `c` the map the flow should realise, `y_basis` the optional Y_p (k_M x p).
pub fn optimise(
    c_t0: Mat<f64>,
    c: &Mat<f64>,
    y_basis: Option<Mat<f64>>,
    ops: Vec<Mat<f64>>,
    opts: &PipelineOptions,
    rec: &mut Recorder<'_>,
) -> Result<LbfgsResult, PipelineError> {
    rec.at(Stage::Optimisation, 0.0)?;
    let t = Instant::now();
    let obj = Objective::new(c_t0, c, y_basis, ops, opts.eps);
    let lopts = LbfgsOptions {
        max_iters: opts.max_iters,
        ..Default::default()
    };
    let iters_seen = AtomicUsize::new(0);
    let max_it = opts.max_iters.max(1) as f64;
    let (progress, cancel) = (rec.progress, rec.cancel);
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
    .map_err(|e| PipelineError::numerical("optimisation", e))?;
    match res.stop {
        StopReason::Canceled => return Err(Canceled.into()),
        StopReason::MaxIterations => rec.warnings.push(format!(
            "optimisation stopped at the iteration cap ({})",
            opts.max_iters
        )),
        StopReason::LineSearchFailed => rec
            .warnings
            .push("optimisation stopped: the line search found no further decrease".to_string()),
        _ => {}
    }
    rec.time("optimisation", t);
    rec.report(Stage::Optimisation, 1.0);
    Ok(res)
}

/// Traces `sum a_i V_i` for time 1 from every T0(p), then untangles the faces the flowed map
/// folds (stage `flow`; seconds `flow` and `untangle`).
pub fn flow(
    source: &MeshGeometry<'_>,
    target: &MeshGeometry<'_>,
    fields: &FieldBasis,
    coefficients: &[f64],
    t0_points: &[SurfacePoint],
    rec: &mut Recorder<'_>,
) -> Result<(Vec<SurfacePoint>, UntangleInfo), PipelineError> {
    rec.at(Stage::Flow, 0.0)?;
    let t = Instant::now();
    let field = fields.combine(coefficients);
    let tracer = Tracer::new(target);
    let (mut points, stats) =
        tracer.trace(&field, t0_points, &TraceOptions::default(), rec.cancel)?;
    if stats.step_capped > 0 {
        rec.warnings.push(format!(
            "{} flow lines reached the step cap",
            stats.step_capped
        ));
    }
    if stats.stopped_at_boundary > 0 {
        rec.warnings.push(format!(
            "{} flow lines stopped at a boundary edge",
            stats.stopped_at_boundary
        ));
    }
    rec.time("flow", t);
    // Untangle the faces the flowed map folds (mostly T0's folds, which a flow keeps).
    let t = Instant::now();
    let untangled = untangle(source, target, &mut points, &UntangleOptions::default());
    rec.time("untangle", t);
    rec.report(Stage::Flow, 1.0);
    Ok((points, untangled))
}

/// Whether the refinement runs for these options, and if not, why.
pub fn refine_skipped(opts: &PipelineOptions) -> Option<String> {
    let r: &RefineOptions = &opts.refine;
    if !r.enabled {
        Some("disabled".to_string())
    } else if opts.k < r.min_k {
        Some(format!(
            "skipped: k = {} < refine.min_k = {}",
            opts.k, r.min_k
        ))
    } else {
        None
    }
}

/// Two candidates' point maps that agree on at least this fraction of the source vertices start
/// one refinement run, not two (`refine.start = best`).
pub const SAME_POINT_MAP: f64 = 0.9;

/// Fraction of source vertices on which two vertex maps agree.
fn agreement(a: &[u32], b: &[u32]) -> f64 {
    let same = a.iter().zip(b).filter(|(x, y)| x == y).count();
    same as f64 / a.len().max(1) as f64
}

/// One refinement run of [`refine`]: where it started and the energies that choose between runs.
#[derive(Clone, Debug, serde::Serialize)]
pub struct RefineCandidate {
    /// `flow`, or `nn` (the point map of a functional-map candidate).
    pub start: RefineStart,
    /// For `nn`: the functional-map candidate (`functional_map.candidates` order).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub fmap_candidate: Option<usize>,
    /// Spectral energy of the result under the chosen C (`functional_map::surface_zoomout_energy`).
    pub energy: f64,
    /// Spectral energy of the result's last pass under its own C_k (self-consistency).
    pub energy_self: f64,
    /// Flipped faces of the result.
    pub flipped: usize,
}

/// Refinement with all of C's frequencies (stage `refine`, `crate::refine`), from the flowed map,
/// from the NN map of the chosen C, or from the flowed map and every distinct plausible
/// candidate's NN map (`Chosen::plausible`)
/// ([`SAME_POINT_MAP`]) keeping the result of smallest energy under the chosen C (`opts.start`).
/// Returns the kept result and the candidates in the order they ran. The runs share one
/// [`RefineSetup`] (the job's geometry, the smoother factorised once).
#[allow(clippy::too_many_arguments)]
pub fn refine(
    source: &MeshGeometry<'_>,
    basis_n: &Eigenbasis,
    target: &MeshGeometry<'_>,
    basis_m: &Eigenbasis,
    flowed: &[SurfacePoint],
    fmaps: &super::functional_map::Chosen,
    opts: &RefineOptions,
    rec: &mut Recorder<'_>,
) -> Result<(RefineResult, Vec<RefineCandidate>), PipelineError> {
    rec.at(Stage::Refine, 0.0)?;
    let t = Instant::now();
    let c = fmaps.estimates[fmaps.chosen].c.as_ref();
    let starts: Vec<Option<usize>> = match opts.start {
        RefineStart::Flow => vec![None],
        RefineStart::Nn => vec![Some(fmaps.chosen)],
        RefineStart::Best => {
            // the chosen C's point map first, then the other plausible candidates' that differ
            // from every point map already kept
            let mut kept: Vec<usize> = vec![fmaps.chosen];
            for j in 0..fmaps.estimates.len() {
                let plausible = fmaps.plausible.get(j).copied().unwrap_or(true);
                let distinct = plausible
                    && kept.iter().all(|&i| {
                        agreement(&fmaps.estimates[i].map, &fmaps.estimates[j].map) < SAME_POINT_MAP
                    });
                if distinct {
                    kept.push(j);
                }
            }
            std::iter::once(None)
                .chain(kept.into_iter().map(Some))
                .collect()
        }
    };
    let refine_err = |e| match e {
        RefineError::Canceled(c) => PipelineError::Canceled(c),
        e => PipelineError::numerical("refine", e),
    };
    let setup = RefineSetup::new(source, target, basis_n, basis_m, opts).map_err(refine_err)?;
    let target = target.mesh();
    let mut best: Option<(RefineResult, f64)> = None;
    let mut flow_result: Option<Vec<SurfacePoint>> = None;
    let mut candidates = Vec::with_capacity(starts.len());
    for (i, &start) in starts.iter().enumerate() {
        let nn_points;
        let init = match start {
            Some(j) => {
                nn_points =
                    crate::correspondence::vertex_map_points(target, &fmaps.estimates[j].map)
                        .map_err(|e| PipelineError::numerical("refine", e))?;
                &nn_points[..]
            }
            None => flowed,
        };
        // a point-map start's crumpled regions fall back to the flow run's result (continuous)
        let fallback = match (start, &flow_result) {
            (Some(_), Some(f)) => Some(&f[..]),
            _ => None,
        };
        let point_map_opts;
        let run_opts = match start {
            Some(_) => {
                let kf = opts.k_final.unwrap_or_else(|| basis_n.k().min(basis_m.k()));
                point_map_opts = RefineOptions {
                    k0: opts.point_map_k0.unwrap_or(kf),
                    ..opts.clone()
                };
                &point_map_opts
            }
            None => opts,
        };
        let r = setup
            .refine(init, Some(c), fallback, run_opts, rec.cancel)
            .map_err(refine_err)?;
        let energy =
            super::functional_map::surface_zoomout_energy(c, &r.points, target, basis_n, basis_m);
        if start.is_none() {
            flow_result = Some(r.points.clone());
        }
        candidates.push(RefineCandidate {
            start: if start.is_some() {
                RefineStart::Nn
            } else {
                RefineStart::Flow
            },
            fmap_candidate: start,
            energy,
            energy_self: r.passes.last().map_or(f64::NAN, |p| p.energy),
            flipped: r.flipped_final,
        });
        // ties (and NaN) keep the earlier run
        if best.as_ref().is_none_or(|(_, e)| energy < *e) {
            best = Some((r, energy));
        }
        rec.report(Stage::Refine, (i + 1) as f64 / starts.len() as f64);
    }
    rec.time("refine", t);
    let (r, _) = best.ok_or_else(|| PipelineError::numerical("refine", "no start"))?;
    Ok((r, candidates))
}

/// Metrics (stage `metrics`, `crate::metrics::maps_metrics`) of the flowed map, T0, the NN
/// baseline and the refined map, sharing one geodesic solver per mesh.
#[allow(clippy::too_many_arguments)]
pub fn metrics(
    source: &MeshGeometry<'_>,
    target: &MeshGeometry<'_>,
    ground_truth: Option<&crate::correspondence::GroundTruth>,
    flowed: &[SurfacePoint],
    untangled: UntangleInfo,
    refined: Option<&[SurfacePoint]>,
    initial: &[SurfacePoint],
    nn: &[u32],
    rec: &mut Recorder<'_>,
) -> Result<MatchMetrics, PipelineError> {
    use crate::metrics::{GeodesicCache, MetricsError, MetricsOptions, maps_metrics};
    rec.at(Stage::Metrics, 0.0)?;
    let t = Instant::now();
    let err = |e: MetricsError| match e {
        MetricsError::Canceled(_) => PipelineError::Canceled(Canceled),
        MetricsError::InvalidGroundTruth { .. } => PipelineError::InvalidInput(e.to_string()),
        e => PipelineError::numerical("metrics", e),
    };
    let nn_points = crate::metrics::vertex_map_points(target.mesh(), nn).map_err(err)?;
    let mut maps = vec![flowed, initial, &nn_points];
    maps.extend(refined);
    let mut m = maps_metrics(
        source,
        target,
        &maps,
        ground_truth,
        &MetricsOptions::default(),
        &GeodesicCache::default(),
        rec.cancel,
    )
    .map_err(err)?
    .into_iter();
    let mut next = || {
        m.next()
            .ok_or_else(|| PipelineError::numerical("metrics", "fewer metrics than maps"))
    };
    let (flow, initial, nn) = (next()?, next()?, next()?);
    let refine = match refined {
        Some(_) => Some(next()?),
        None => None,
    };
    let errors = |m: &crate::metrics::MapMetrics| {
        m.geodesic_error
            .as_ref()
            .map(|g| (g.points.clone(), g.per_point.clone()))
    };
    let per_point_error = match (errors(&flow), errors(&initial), errors(&nn)) {
        (Some((source, flow)), Some((_, initial)), Some((_, nn))) => Some(PerPointErrors {
            source,
            flow,
            initial,
            nn,
            refine: refine.as_ref().and_then(errors).map(|e| e.1),
        }),
        _ => None,
    };
    let out = MatchMetrics {
        flow: Some(FlowMetrics {
            map: flow,
            untangle: untangled,
        }),
        initial: Some(initial),
        nn: Some(nn),
        refine,
        per_point_error,
    };
    rec.time("metrics", t);
    Ok(out)
}
