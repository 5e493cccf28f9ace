//! One matching job, inputs to result (DESIGN.md §2): the single entry point that the CLI
//! (`flowmatch match`) and the HTTP service call.
//!
//! `run` takes typed inputs and options ([`PipelineInput`], validated once by
//! [`validate_input`]), a [`BasisProvider`] (the service passes its cache, the CLI computes
//! directly), a progress callback `(stage, fraction in [0, 1])` and a cooperative cancellation
//! token checked inside every long stage. The stages are the functions of [`stages`]; the result
//! is the typed [`MatchResult`].

mod error;
pub mod functional_map;
pub mod multires;
mod options;
mod result;
pub mod stages;
pub mod t0_choice;
mod validate;

pub use crate::correspondence::{GroundTruth, InitialMap, MapOutput};
pub use error::PipelineError;
pub use functional_map::{FmapCandidate, FmapOrigin, FunctionalMapReport};
pub use multires::{MultiresOptions, MultiresReport};
pub use options::{CandidateChoice, FieldBasisKind, PipelineOptions};
pub use result::{
    Baseline, FlowMetrics, MatchMetrics, MatchResult, MeshSummary, ObjectiveReport, PerPointErrors,
    PointsOutput, RefineReport, Timings, VectorFieldReport, VertexBaseline,
};
pub use validate::{InputError, InputField, InputParts, MeshCounts, check_parts, validate_input};

use crate::cancel::CancelToken;
use crate::mesh::{Mesh, MeshGeometry};
use crate::spectral::{EigenOptions, Eigenbasis, SpectralError, compute_eigenbasis};
use crate::vectorfield::FieldBasis;
use serde::{Deserialize, Serialize};
use stages::Recorder;
use std::sync::Arc;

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
    /// Optional basis Y_p of Eq. (8) (k_M x p); when absent and `model` is given, the model's.
    pub y_basis: Option<faer::Mat<f64>>,
    /// A learned model (`crate::learn::model`): C is the fit of Eq. (2) with its weights D
    /// (unless C is given) and Y_p defaults to its subspace. Its k must be `options.k`.
    pub model: Option<Arc<crate::learn::model::Model>>,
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

/// A target's vector-field basis and the operators `D_i` of its fields in the target's
/// eigenbasis (k x k each; stage `vector_field_basis`).
#[derive(Clone, Debug)]
pub struct FieldSet {
    pub fields: FieldBasis,
    pub operators: Vec<faer::Mat<f64>>,
}

impl FieldSet {
    /// Memory held (face vectors, eigenvalues, operators), in bytes.
    pub fn bytes(&self) -> u64 {
        let faces: usize = self.fields.fields.iter().map(|f| f.len()).sum();
        let ops: usize = self.operators.iter().map(|d| d.nrows() * d.ncols()).sum();
        ((3 * faces + 2 * self.fields.len() + ops) * 8) as u64
    }
}

/// Where eigenbases (and field bases) come from. `cache_hit` tells whether the basis was already
/// available.
pub trait BasisProvider: Sync {
    fn basis(&self, mesh: &Mesh, k: usize) -> Result<(Arc<Eigenbasis>, bool), SpectralError>;

    /// The field set of the target whose eigenbasis is `basis`, `kind` with `n` fields, made by
    /// `compute` (deterministic in its inputs, so a provider may keep it per
    /// (`basis.key`, `kind`, `n`)); the bool tells whether it is a kept copy. The default
    /// computes it every time.
    fn field_set(
        &self,
        basis: &Eigenbasis,
        kind: FieldBasisKind,
        n: usize,
        compute: &dyn Fn() -> Result<FieldSet, PipelineError>,
    ) -> Result<(Arc<FieldSet>, bool), PipelineError> {
        let _ = (basis, kind, n);
        Ok((Arc::new(compute()?), false))
    }
}

/// Computes every basis afresh with the default eigensolver options (one thread).
pub struct DirectBasis;

impl BasisProvider for DirectBasis {
    fn basis(&self, mesh: &Mesh, k: usize) -> Result<(Arc<Eigenbasis>, bool), SpectralError> {
        ComputedBasis::default().basis(mesh, k)
    }
}

/// Computes every basis afresh with the given eigensolver options (the CLI: its `--threads`
/// in [`EigenOptions::threads`]). The bases are those of [`DirectBasis`] up to rounding
/// (bit for bit at 12.5k vertices, ~1e-12 with the same signs at 50k; `spectral::eigen` doc).
#[derive(Clone, Debug, Default)]
pub struct ComputedBasis {
    pub eigen: EigenOptions,
}

impl ComputedBasis {
    /// Default options with a budget of `threads` threads.
    pub fn with_threads(threads: usize) -> Self {
        ComputedBasis {
            eigen: EigenOptions {
                threads,
                ..EigenOptions::default()
            },
        }
    }
}

impl BasisProvider for ComputedBasis {
    fn basis(&self, mesh: &Mesh, k: usize) -> Result<(Arc<Eigenbasis>, bool), SpectralError> {
        Ok((
            Arc::new(compute_eigenbasis(
                mesh,
                k,
                &self.eigen,
                &CancelToken::never(),
            )?),
            false,
        ))
    }
}

/// Run one matching job (DESIGN.md §2; Algorithm 1 of the paper).
///
/// Stages ([`stages`]): `basis` (both eigenbases through `bases`), `functional_map` (C given, or
/// estimated from descriptors by `crate::fmap`; its NN conversion is the baseline and BIM's
/// guide), `initial_map` (T0 given, else Blended Intrinsic Maps), `vector_field_basis` (fields +
/// operators D_i on the target), `optimisation` (Eq. 8 by L-BFGS from a = 0), `flow` (trace
/// `sum a_i V_i` for time 1 from every T0(p), then untangle), `refine` (`crate::refine`),
/// `metrics`. `progress(stage, fraction)` is called at the start and end of every stage and
/// during the long ones; `cancel` is polled between stages and inside the long ones.
///
/// Meshes above `options.multiresolution.above` vertices are matched on simplified copies and
/// the maps lifted back to every vertex ([`multires`]); the metrics are always those of the
/// input meshes.
pub fn run(
    input: &PipelineInput,
    bases: &dyn BasisProvider,
    progress: &(dyn Fn(Stage, f64) + Sync),
    cancel: &CancelToken,
) -> Result<MatchResult, PipelineError> {
    let t_start = std::time::Instant::now();
    validate_input(input)?;
    let mut rec = Recorder::new(progress, cancel);
    let (maps, multires_report) = match multires::plan(input, &mut rec)? {
        None => (compute(input, bases, &mut rec)?, None),
        Some(plan) => {
            let coarse = plan.coarse_input(input, &mut rec)?;
            let maps = compute(&coarse, bases, &mut rec)?;
            let maps = plan.lift(input, maps, &mut rec)?;
            (maps, Some(plan.report()))
        }
    };
    finish(input, maps, multires_report, &mut rec, t_start)
}

/// The maps and reports of one run of the stages up to the refinement, on the meshes of its
/// input (the coarse copies in a multiresolution run, until [`multires::Plan::lift`]).
pub(crate) struct StageMaps {
    pub t0: Vec<crate::mesh::SurfacePoint>,
    pub flowed: Vec<crate::mesh::SurfacePoint>,
    pub untangled: crate::flow::untangle::UntangleInfo,
    pub refined: Option<Vec<crate::mesh::SurfacePoint>>,
    /// The NN point map of the chosen C (target vertex per source vertex).
    pub nn: Vec<u32>,
    pub functional_map: FunctionalMapReport,
    pub vector_field: VectorFieldReport,
    pub objective: ObjectiveReport,
}

/// The stages from the eigenbases to the refinement ([`run`]'s doc).
fn compute(
    input: &PipelineInput,
    bases: &dyn BasisProvider,
    rec: &mut Recorder<'_>,
) -> Result<StageMaps, PipelineError> {
    let opts = &input.options;
    let (src, tgt) = (&*input.source, &*input.target);
    // Topology, face frames and adjacency of both meshes, built once for the stages that use them.
    let (geom_n, geom_m) = (MeshGeometry::new(src), MeshGeometry::new(tgt));

    let (basis_n, basis_m) = stages::eigenbases(src, tgt, opts.k, bases, rec)?;

    // C from the descriptors (or the given C), whose point map guides BIM.
    let y_basis = input
        .y_basis
        .clone()
        .or_else(|| input.model.as_ref().map(|m| m.y_basis_mat()));
    let zoomout_samples = functional_map::PairSamples::new(src, tgt);
    let (first, descriptors) = match input.functional_map.clone() {
        None if input.model.is_some() => {
            let model = input
                .model
                .as_deref()
                .ok_or_else(|| PipelineError::InvalidInput("model: missing".to_string()))?;
            let est =
                functional_map::supervised_estimate(src, &basis_n, tgt, &basis_m, model, rec)?;
            (est, None)
        }
        Some(c) => {
            rec.at(Stage::FunctionalMap, 0.0)?;
            let map = stages::nn_baseline(c.as_ref(), &basis_n, &basis_m, rec)?;
            let est = vec![functional_map::Estimate {
                origin: FmapOrigin::Given,
                orient_weight: None,
                family_weights: None,
                c,
                map,
            }];
            (est, None)
        }
        None => functional_map::descriptor_estimate(
            src,
            &basis_n,
            tgt,
            &basis_m,
            opts.zoomout,
            &zoomout_samples,
            rec,
        )?,
    };
    let guides = functional_map::guides(&first, &basis_n, &basis_m, opts.choose_by);
    let guide_maps: Vec<&[u32]> = guides.iter().map(|&i| &first[i].map[..]).collect();
    let choose_t0 = opts.choose_by == CandidateChoice::T0Agreement;
    let t0 = stages::initial_map(
        src,
        &geom_m,
        input.initial_map.as_ref(),
        &guide_maps,
        if choose_t0 {
            stages::T0Alternatives {
                groups: functional_map::T0_ALTERNATIVE_GROUPS,
                reverse: functional_map::T0_REVERSE_BIM,
            }
        } else {
            stages::T0Alternatives::default()
        },
        rec,
    )?;
    // ZoomOut from T0's functional map; with `choose_by = t0_agreement`, from each of BIM's
    // other selections' maps too, and T0 is the one of least ZoomOut energy (`t0_choice`).
    let zoomout_t0 = opts.zoomout
        && first
            .iter()
            .all(|e| !matches!(e.origin, FmapOrigin::Given | FmapOrigin::Supervised));
    let pick = t0_choice::choose_initial_map(
        t0.points,
        t0.selection,
        t0.alternatives,
        zoomout_t0,
        opts.choose_by,
        &t0_choice::ChoiceContext {
            source: src,
            target: tgt,
            basis_n: &basis_n,
            basis_m: &basis_m,
            k: opts.k,
            guides: &guides,
            descriptors: descriptors.as_ref(),
            ground_truth: input.ground_truth.as_ref(),
            samples: &zoomout_samples,
        },
        rec,
    )?;
    let (t0_points, c_t0, t0_zoomout) = (pick.points, pick.c_t0, pick.zoomout);
    let (chosen, fmap_report) = functional_map::choose(
        first,
        &t0_points,
        tgt,
        t0_zoomout,
        pick.choice,
        &functional_map::T0Guidance {
            guides: &guides,
            bim: t0.bim.as_ref(),
            selection: pick.selection,
        },
        &basis_n,
        &basis_m,
        opts.zoomout,
        opts.choose_by,
        rec,
    )?;
    let mut fmap_report = fmap_report;
    if let Some(gt) = input.ground_truth.as_ref() {
        for (c, e) in fmap_report.candidates.iter_mut().zip(&chosen.estimates) {
            c.gt_chord_error = t0_choice::gt_chord_error(gt, e.map.len(), tgt, |p| {
                tgt.vertices[e.map[p] as usize]
            });
        }
    }
    let estimate = &chosen.estimates[chosen.chosen];
    let (c, nn) = (&estimate.c, &estimate.map);
    let field_set = stages::field_basis(&geom_m, &basis_m, opts, bases, rec)?;
    let fields = &field_set.fields;
    let res = stages::optimise(c_t0, c, y_basis, field_set.operators.clone(), opts, rec)?;
    let (flowed, untangled) = stages::flow(&geom_n, &geom_m, fields, &res.x, &t0_points, rec)?;

    let (refined, refine_report) = match stages::refine_skipped(opts) {
        Some(why) => (None, RefineReport::Skipped { skipped: why }),
        None => {
            let (r, candidates) = stages::refine(
                &geom_n,
                &basis_n,
                &geom_m,
                &basis_m,
                &flowed,
                &chosen,
                &opts.refine,
                rec,
            )?;
            let report = RefineReport::Ran {
                candidates,
                flipped_initial: r.flipped_initial,
                passes: r.passes,
                untangle_rounds: r.untangle_rounds,
                polish: r.polish,
                flipped_final: r.flipped_final,
            };
            (Some(r.points), report)
        }
    };

    Ok(StageMaps {
        t0: t0_points,
        flowed,
        untangled,
        refined,
        nn: nn.clone(),
        functional_map: fmap_report,
        vector_field: VectorFieldReport {
            basis: opts.field_basis,
            coefficients: res.x,
            eigenvalues: fields.eigenvalues.clone(),
        },
        objective: ObjectiveReport {
            initial: res.initial_f,
            final_value: res.f,
            iterations: res.iterations,
            evaluations: res.evaluations,
            stop: res.stop,
            trace: res.trace,
            refine: refine_report,
        },
    })
}

/// The metrics on the input meshes and the result.
fn finish(
    input: &PipelineInput,
    maps: StageMaps,
    multiresolution: Option<MultiresReport>,
    rec: &mut Recorder<'_>,
    t_start: std::time::Instant,
) -> Result<MatchResult, PipelineError> {
    let opts = &input.options;
    let (src, tgt) = (&*input.source, &*input.target);
    let metrics = if opts.metrics {
        let (geom_n, geom_m) = (MeshGeometry::new(src), MeshGeometry::new(tgt));
        stages::metrics(
            &geom_n,
            &geom_m,
            input.ground_truth.as_ref(),
            &maps.flowed,
            maps.untangled,
            maps.refined.as_deref(),
            &maps.t0,
            &maps.nn,
            rec,
        )?
    } else {
        MatchMetrics::default()
    };
    rec.report(Stage::Metrics, 1.0);
    rec.time("total", t_start);
    let summary = |m: &Mesh| MeshSummary {
        vertices: m.n_vertices(),
        faces: m.n_faces(),
        area: m.area(),
    };
    let final_points = maps.refined.as_deref().unwrap_or(&maps.flowed);
    Ok(MatchResult {
        source: summary(src),
        target: summary(tgt),
        options: opts.clone(),
        map: MapOutput::from_points(tgt, final_points),
        initial_map: PointsOutput::from_points(&maps.t0),
        flow_map: PointsOutput::from_points(&maps.flowed),
        functional_map: maps.functional_map,
        baseline: Baseline {
            nn: VertexBaseline { vertex: maps.nn },
        },
        vector_field: maps.vector_field,
        objective: maps.objective,
        metrics,
        multiresolution,
        timings_s: Timings {
            seconds: std::mem::take(&mut rec.seconds),
            ..Default::default()
        },
        warnings: std::mem::take(&mut rec.warnings),
    })
}

#[cfg(test)]
mod tests;
