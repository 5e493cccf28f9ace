//! The functional map the flow follows (issue 13, item 2), in two stages around T0:
//!
//! - `descriptors` ([`descriptor_estimate`]): with `options.zoomout` (the default), one oriented
//!   K x K descriptor fit per entry of [`DESCRIPTOR_CANDIDATES`], each refined by ZoomOut
//!   to the full bases (`fmap::oriented_zoomout`, K = 30); without it, the plain k x k fit of
//!   Eq. (1). The point map of the one of least ZoomOut energy is BIM's guide.
//! - `functional_map` ([`choose`]): with `options.zoomout`, ZoomOut also runs from C_T0 (the
//!   functional map of T0, which carries T0's orientation), and the candidate with the smallest
//!   ZoomOut energy is handed to the flow. A given C is used as it is. Every candidate's point
//!   map is also a start of the refinement (`refine.start = best`, `stages::refine`).
//!
//! Why several fits: which one gets ZoomOut into the right basin depends on the pair
//! (docs/results/descriptor_candidates.md): all families at orientation weight 0.1 is best on
//! TOSCA cat0 -> cat1 (0.022 vs 0.048 with HKS and WKS alone); weight 1 rescues FAUST
//! tr_reg_088 -> tr_reg_089 (0.089 -> 0.015); HKS and WKS alone rescue TOSCA victoria0 ->
//! victoria10 (holes: 0.18 -> 0.014). ZoomOut is as sensitive to its vertex sample
//! (the same pair: 0.019 on all 5000 vertices, 0.087 on 3000 samples), hence
//! [`ZOOMOUT_SAMPLES`] covers the 5k benchmark meshes whole.
//!
//! Choosing by energy alone (`options.choose_by = energy`) let a wrong basin win on 8 of the
//! 71 SCAPE pairs (errors 0.16-0.50 at main 8b8ed39): descriptor candidates with the arms
//! swapped, or the upper body turned front to back against the legs, had ZoomOut energies as
//! low as the right ones. Such a map has a tear no continuous map has, so by default
//! (`t0_agreement`) every descriptor candidate guides BIM, which keeps the guide its
//! continuous blend follows best (`bim::BimOptions::guide_min`), and the candidates are then
//! compared by energy only among those that agree with T0 ([`t0_agreement`],
//! [`T0_AGREEMENT_SLACK`]); only those start the refinement (docs/results/guide_choice.md).
//! Unless BIM itself failed: when the agreeing candidates' energy is far above the least
//! ([`T0_AGREEMENT_MAX_ENERGY_RATIO`]), the least-energy candidate wins.
//!
//! The ZoomOut energy of `(C, T)` is the area-weighted mean over source vertices p of
//! `|Phi_N[p, :k_N] - Phi_M[T(p), :k_M] C^T|^2` (the quantity ZoomOut's point step minimises;
//! C is k_N x k_M, target to source, DESIGN.md §1). It needs no ground truth.

use super::CandidateChoice;
use super::stages::Recorder;
use super::{PipelineError, Stage};
use crate::bim::BimSelection;
use crate::cancel::Canceled;
use crate::descriptors::Descriptors;
use crate::fmap::{
    FmapError, FmapOptions, OrientedZoomOutOptions, ZoomOutOptions, ZoomOutSamples,
    both_descriptors, oriented_zoomout, zoomout_sampled,
};
use crate::mesh::{Mesh, SurfacePoint, norm, sub};
use crate::spectral::Eigenbasis;
use faer::{Mat, MatRef};
use serde::Serialize;
use std::time::Instant;

/// Farthest-point samples per mesh on which both ZoomOuts run (`fmap::zoomout_sampled`); the
/// last point map is computed for every vertex.
pub const ZOOMOUT_SAMPLES: usize = 5000;

/// The [`ZOOMOUT_SAMPLES`] farthest-point samples of a pair, drawn on first use and shared by
/// every ZoomOut of the job (the descriptor candidates' and the T0 candidates').
pub struct PairSamples<'a> {
    source: &'a Mesh,
    target: &'a Mesh,
    cell: std::sync::OnceLock<ZoomOutSamples>,
}

impl<'a> PairSamples<'a> {
    pub fn new(source: &'a Mesh, target: &'a Mesh) -> Self {
        PairSamples {
            source,
            target,
            cell: std::sync::OnceLock::new(),
        }
    }

    pub fn get(&self) -> &ZoomOutSamples {
        self.cell
            .get_or_init(|| ZoomOutSamples::farthest(self.source, self.target, ZOOMOUT_SAMPLES))
    }
}

/// The oriented descriptor fits, one ZoomOut candidate each: (orientation weight of
/// `fmap::OrientedZoomOutOptions`, per-family weights in the order hks, wks, curvature,
/// log_curvature, saliency; `None` = all 1). Module doc: which one is right depends on the pair.
pub const DESCRIPTOR_CANDIDATES: [(f64, Option<[f64; 5]>); 2] =
    [(0.1, None), (1.0, Some([1.0, 1.0, 0.0, 0.0, 0.0]))];

/// Where the flow's C comes from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum FmapOrigin {
    /// The job's `functional_map`.
    Given,
    /// The k x k descriptor fit of Eq. (1) (`options.zoomout = false`).
    DescriptorFit,
    /// The oriented descriptor fit refined by ZoomOut.
    OrientedZoomout,
    /// ZoomOut from C_T0, the functional map of T0.
    ZoomoutOfInitialMap,
    /// The k x k fit of Eq. (2) with a learned model's descriptor weights (`crate::learn`),
    /// used as it is (like a given C).
    Supervised,
}

/// One candidate C and its ZoomOut energy (module doc).
#[derive(Clone, Debug, Serialize)]
pub struct FmapCandidate {
    pub origin: FmapOrigin,
    /// Orientation weight of the descriptor fit ([`DESCRIPTOR_CANDIDATES`]), for descriptor
    /// candidates.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub orient_weight: Option<f64>,
    /// Per-family descriptor weights of the fit (hks, wks, curvature, log_curvature,
    /// saliency), when not all 1.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub family_weights: Option<[f64; 5]>,
    pub zoomout_energy: f64,
    /// With `choose_by = t0_agreement`: the agreement of its point map with T0 ([`t0_agreement`]).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub t0_agreement: Option<f64>,
    /// For a descriptor candidate that guided BIM: the agreement with it of BIM's top group
    /// over the candidates that agree with it (`bim::BimInfo::guide_agreements`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub bim_guide_agreement: Option<f64>,
    /// With a ground truth: `t0_choice::gt_chord_error` of its point map (a diagnostic).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub gt_chord_error: Option<f64>,
}

/// `functional_map` of a result: which C the flow followed, and the candidates compared.
#[derive(Clone, Debug, Serialize)]
pub struct FunctionalMapReport {
    pub chosen: FmapOrigin,
    /// The candidate (index into `candidates`) whose guided selection is T0; absent when T0 is
    /// plain BIM's, or was given.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub bim_guided_by: Option<usize>,
    /// When BIM's selections gave several maps: which one became T0, and why.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub initial_map_choice: Option<super::t0_choice::InitialMapChoice>,
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub candidates: Vec<FmapCandidate>,
}

/// A functional map (k_N x k_M) with its point map source vertex -> target vertex.
#[derive(Clone, Debug)]
pub struct Estimate {
    pub origin: FmapOrigin,
    pub orient_weight: Option<f64>,
    pub family_weights: Option<[f64; 5]>,
    pub c: Mat<f64>,
    pub map: Vec<u32>,
}

fn fmap_error(e: FmapError) -> PipelineError {
    if e.is_canceled() {
        PipelineError::Canceled(Canceled)
    } else {
        PipelineError::numerical("functional_map", e)
    }
}

/// The descriptors of the source and of the target.
pub type BothDescriptors = (Descriptors, Descriptors);

/// Stage `descriptors`: C from the descriptors, and its point map (module doc); with `zoomout`,
/// the descriptors too (source, target).
pub fn descriptor_estimate(
    source: &Mesh,
    basis_n: &Eigenbasis,
    target: &Mesh,
    basis_m: &Eigenbasis,
    zoomout: bool,
    samples: &PairSamples<'_>,
    rec: &mut Recorder<'_>,
) -> Result<(Vec<Estimate>, Option<BothDescriptors>), PipelineError> {
    rec.at(Stage::Descriptors, 0.0)?;
    let mut descriptors = None;
    let est = if zoomout {
        let t = Instant::now();
        let fo = FmapOptions::default();
        let (dn, dm) = both_descriptors(
            source,
            basis_n,
            target,
            basis_m,
            &fo.descriptors,
            rec.cancel,
        )
        .map_err(fmap_error)?;
        rec.time("descriptors", t);
        rec.at(Stage::Descriptors, 0.5)?;
        let t = Instant::now();
        // the candidates' ZoomOuts are independent: run them side by side (each is
        // deterministic, so the result does not depend on the scheduling)
        use rayon::prelude::*;
        let cancel = rec.cancel;
        let samples = samples.get();
        let est = DESCRIPTOR_CANDIDATES
            .par_iter()
            .map(|&(w, families)| -> Result<Estimate, PipelineError> {
                cancel.check()?;
                let mut estimate = fo.estimate.clone();
                if let Some(f) = families {
                    estimate.weights = Some(fo.descriptors.family_column_weights(&f));
                }
                let oz = oriented_zoomout(
                    source,
                    basis_n,
                    &dn,
                    target,
                    basis_m,
                    &dm,
                    &fo.descriptors,
                    &estimate,
                    &OrientedZoomOutOptions {
                        orient_weight: w,
                        ..OrientedZoomOutOptions::default()
                    },
                    Some(samples),
                )
                .map_err(fmap_error)?;
                Ok(Estimate {
                    origin: FmapOrigin::OrientedZoomout,
                    orient_weight: Some(w),
                    family_weights: families,
                    c: oz.refined.c,
                    map: oz.refined.map,
                })
            })
            .collect::<Result<Vec<_>, _>>()?;
        rec.time("zoomout", t);
        descriptors = Some((dn, dm));
        est
    } else {
        let c = super::stages::descriptor_functional_map(source, basis_n, target, basis_m, rec)?;
        let map = super::stages::nn_baseline(c.as_ref(), basis_n, basis_m, rec)?;
        vec![Estimate {
            origin: FmapOrigin::DescriptorFit,
            orient_weight: None,
            family_weights: None,
            c,
            map,
        }]
    };
    rec.report(Stage::Descriptors, 1.0);
    Ok((est, descriptors))
}

/// Stage `descriptors` with a learned model (`crate::learn::model`): the k x k fit of the
/// weighted Eq. (1) (paper Eq. 2) with the model's descriptor options, alpha and weights D, and
/// its point map (the baseline and BIM's guide). [`choose`] uses it as it is.
pub fn supervised_estimate(
    source: &Mesh,
    basis_n: &Eigenbasis,
    target: &Mesh,
    basis_m: &Eigenbasis,
    model: &crate::learn::model::Model,
    rec: &mut Recorder<'_>,
) -> Result<Vec<Estimate>, PipelineError> {
    rec.at(Stage::Descriptors, 0.0)?;
    let t = Instant::now();
    let fo = FmapOptions {
        k_source: None,
        k_target: None,
        descriptors: model.descriptors.clone(),
        estimate: crate::fmap::EstimateOptions {
            alpha: model.alpha,
            weights: Some(model.weights.clone()),
        },
    };
    let (c, _) =
        crate::fmap::descriptor_functional_map(source, basis_n, target, basis_m, &fo, rec.cancel)
            .map_err(fmap_error)?;
    rec.time("functional_map", t);
    let map = super::stages::nn_baseline(c.as_ref(), basis_n, basis_m, rec)?;
    rec.report(Stage::Descriptors, 1.0);
    Ok(vec![Estimate {
        origin: FmapOrigin::Supervised,
        orient_weight: None,
        family_weights: None,
        c,
        map,
    }])
}

/// The ZoomOut energy of `(c, map)` (module doc); `c` is k_N x k_M.
pub fn zoomout_energy(
    c: MatRef<'_, f64>,
    map: &[u32],
    basis_n: &Eigenbasis,
    basis_m: &Eigenbasis,
) -> f64 {
    let phi_m = basis_m.evecs.as_ref();
    energy_of_rows(c, map.len(), basis_n, |p, phi| {
        for (j, x) in phi.iter_mut().enumerate() {
            *x = phi_m[(map[p] as usize, j)];
        }
    })
}

/// [`zoomout_energy`] of a map given as surface points: the target row of `p` is the barycentric
/// combination of `Phi_M` at the corners of its face.
pub fn surface_zoomout_energy(
    c: MatRef<'_, f64>,
    points: &[SurfacePoint],
    target: &Mesh,
    basis_n: &Eigenbasis,
    basis_m: &Eigenbasis,
) -> f64 {
    let phi_m = basis_m.evecs.as_ref();
    energy_of_rows(c, points.len(), basis_n, |p, phi| {
        let (f, b) = (target.faces[points[p].face as usize], points[p].bary);
        for (j, x) in phi.iter_mut().enumerate() {
            *x = (0..3).map(|v| b[v] * phi_m[(f[v] as usize, j)]).sum();
        }
    })
}

/// Area-weighted mean over the first `n` source vertices p of `|Phi_N[p, :k_N] - C phi_p|^2`,
/// where `target_row(p, phi)` writes p's target row `phi` (length k_M). The products `C phi_p`
/// are one GEMM per block of [`ENERGY_ROWS`] vertices.
fn energy_of_rows(
    c: MatRef<'_, f64>,
    n: usize,
    basis_n: &Eigenbasis,
    mut target_row: impl FnMut(usize, &mut [f64]),
) -> f64 {
    let (kn, km) = (c.nrows(), c.ncols());
    let phi_n = basis_n.evecs.as_ref();
    let (mut total, mut area) = (0.0, 0.0);
    let mut phi = vec![0.0; km];
    let mut start = 0;
    while start < n {
        let len = ENERGY_ROWS.min(n - start);
        let mut rows = Mat::<f64>::zeros(len, km);
        for r in 0..len {
            target_row(start + r, &mut phi);
            for (j, &v) in phi.iter().enumerate() {
                rows[(r, j)] = v;
            }
        }
        // images[r, i] = (C phi_{start + r})_i
        let mut images = Mat::<f64>::zeros(len, kn);
        faer::linalg::matmul::matmul(
            images.as_mut(),
            faer::Accum::Replace,
            rows.as_ref(),
            c.transpose(),
            1.0,
            faer::Par::Seq,
        );
        for r in 0..len {
            let p = start + r;
            let d: f64 = (0..kn)
                .map(|i| (phi_n[(p, i)] - images[(r, i)]).powi(2))
                .sum();
            total += basis_n.mass[p] * d;
            area += basis_n.mass[p];
        }
        start += len;
    }
    if area > 0.0 { total / area } else { f64::NAN }
}

/// Vertices per GEMM block of [`energy_of_rows`].
const ENERGY_ROWS: usize = 2048;

/// ZoomOut energies of the candidates under their own C.
pub fn energies(estimates: &[Estimate], basis_n: &Eigenbasis, basis_m: &Eigenbasis) -> Vec<f64> {
    estimates
        .iter()
        .map(|e| zoomout_energy(e.c.as_ref(), &e.map, basis_n, basis_m))
        .collect()
}

/// Index of the least energy among the candidates marked `allowed` (all when `None`); ties and
/// NaN energies keep the earlier one; 0 when none is allowed.
pub fn least_allowed(energies: &[f64], allowed: Option<&[bool]>) -> usize {
    let mut best: Option<usize> = None;
    for (i, &e) in energies.iter().enumerate() {
        if allowed.is_none_or(|a| a[i]) && best.is_none_or(|b| e < energies[b]) {
            best = Some(i);
        }
    }
    best.unwrap_or(0)
}

/// The candidate of least energy when the least energy among the `plausible` ones (those that
/// agree with T0) exceeds it by more than [`T0_AGREEMENT_MAX_ENERGY_RATIO`]; `None`: T0's
/// choice stands.
pub fn t0_overruled(energies: &[f64], plausible: &[bool]) -> Option<usize> {
    let chosen = least_allowed(energies, Some(plausible));
    let least = least_allowed(energies, None);
    (energies.get(chosen)? > &(T0_AGREEMENT_MAX_ENERGY_RATIO * energies.get(least)?))
        .then_some(least)
}

/// BIM's guides among the descriptor candidates (indices, least energy first): all of them
/// with `t0_agreement`, the least-energy one with `energy`.
pub fn guides(
    estimates: &[Estimate],
    basis_n: &Eigenbasis,
    basis_m: &Eigenbasis,
    choice: CandidateChoice,
) -> Vec<usize> {
    let e = energies(estimates, basis_n, basis_m);
    match choice {
        CandidateChoice::Energy => vec![least_allowed(&e, None)],
        CandidateChoice::T0Agreement => {
            let mut order: Vec<usize> = (0..estimates.len()).collect();
            order.sort_by(|&a, &b| e[a].total_cmp(&e[b]));
            order
        }
    }
}

/// A source vertex agrees with T0 when its image under `map` lies within this distance
/// (× √Area of the target, 3-D chord) of T0's image: BIM's `guide_radius`.
pub const T0_AGREEMENT_RADIUS: f64 = 0.1;

/// A candidate may be the flow's C when its [`t0_agreement`] is at least the best one's minus
/// this. Chosen on the 8 SCAPE pairs the energy rule got wrong and 4 it got right
/// (docs/results/guide_choice.md): the wrong maps (arms swapped, upper body turned) agree at
/// 0.43-0.83, the right ones at 0.93-1 (mesh013 -> mesh038: 0.834 against 0.932; 0.1 let it in).
pub const T0_AGREEMENT_SLACK: f64 = 0.05;

/// When the least ZoomOut energy among the candidates that agree with T0 exceeds the least
/// energy of all candidates by more than this factor, T0 is taken to be wrong (BIM in a wrong
/// basin for every guide) and the candidate of least energy is handed to the flow, every
/// candidate starting the refinement (as with `choose_by = energy`), with a warning. Chosen on
/// two pairs: SCAPE mesh033 -> mesh064, where the T0-agreeing candidate is right at 1.16x the
/// least energy (a descriptor candidate in a wrong basin has the least), and FAUST tr_reg_080
/// -> tr_reg_089, where every BIM selection is wrong (chord error 0.27-0.29) and the
/// T0-agreeing candidate has 1.48x the least energy (final map 0.376 against ZoomOut's 0.017);
/// on the 11 other pairs inspected the ratio was 1.00.
pub const T0_AGREEMENT_MAX_ENERGY_RATIO: f64 = 1.3;

/// Area-weighted fraction of source vertices whose image under the vertex map `map` lies
/// within [`T0_AGREEMENT_RADIUS`] √Area(M) of T0's image.
pub fn t0_agreement(map: &[u32], t0: &[SurfacePoint], target: &Mesh, basis_n: &Eigenbasis) -> f64 {
    let radius = T0_AGREEMENT_RADIUS * target.area().sqrt();
    let (mut hit, mut total) = (0.0, 0.0);
    for (p, (&v, q)) in map.iter().zip(t0).enumerate() {
        let a = basis_n.mass.get(p).copied().unwrap_or(0.0);
        total += a;
        if norm(sub(target.vertices[v as usize], q.position(target))) <= radius {
            hit += a;
        }
    }
    if total > 0.0 { hit / total } else { 0.0 }
}

/// The functional maps of stage `functional_map` and the one the flow follows.
pub struct Chosen {
    /// Every candidate, in the report's order.
    pub estimates: Vec<Estimate>,
    /// Index of the C the flow follows.
    pub chosen: usize,
    /// Which candidates may start the refinement (all but those that disagree with T0).
    pub plausible: Vec<bool>,
}

/// How T0 was made from the descriptor candidates: the guides BIM was given (indices into the
/// candidates), BIM's info and which of BIM's selections T0 is (absent for a given T0).
pub struct T0Guidance<'a> {
    pub guides: &'a [usize],
    pub bim: Option<&'a crate::bim::BimInfo>,
    pub selection: Option<BimSelection>,
}

/// Plain BIM's groups after the top one that are also T0 candidates with `choose_by =
/// t0_agreement` (`t0_choice::InitialMapChoice`).
pub const T0_ALTERNATIVE_GROUPS: usize = 0;

/// With `choose_by = t0_agreement`, plain BIM from the target to the source, inverted, is also
/// a T0 candidate (`bim::BimSelection::Reverse`, `bim::invert`): BIM takes its samples and
/// feature triplets on the source, so the other direction sees other candidates (SCAPE
/// mesh033 -> mesh064: every forward selection turns the upper body, chord error >= 0.159; the
/// reverse map inverted: 0.069); a fallback only (`t0_choice::kept_candidate`). Costs one more
/// BIM and one more ZoomOut.
pub const T0_REVERSE_BIM: bool = true;

/// ZoomOut from the functional map `c_t0` of a T0 (on [`ZOOMOUT_SAMPLES`] samples): the
/// `zoomout_of_initial_map` candidate, and its ZoomOut energy. Polls `cancel` first.
pub fn zoomout_of_initial_map(
    samples: &PairSamples<'_>,
    c_t0: MatRef<'_, f64>,
    basis_n: &Eigenbasis,
    basis_m: &Eigenbasis,
    cancel: &crate::cancel::CancelToken,
) -> Result<(Estimate, f64), PipelineError> {
    cancel.check()?;
    let z = zoomout_sampled(
        c_t0,
        basis_n,
        basis_m,
        samples.get(),
        &ZoomOutOptions::default(),
    )
    .map_err(fmap_error)?;
    let e = Estimate {
        origin: FmapOrigin::ZoomoutOfInitialMap,
        orient_weight: None,
        family_weights: None,
        c: z.c,
        map: z.map,
    };
    let energy = zoomout_energy(e.c.as_ref(), &e.map, basis_n, basis_m);
    Ok((e, energy))
}

/// Stage `functional_map`: the C the flow follows (module doc). `descriptor` holds the
/// descriptor estimates; `t0` is T0 and `t0_zoomout` the ZoomOut from its functional map
/// (absent when `zoomout_enabled` is false or C is given).
#[allow(clippy::too_many_arguments)]
pub fn choose(
    mut descriptor: Vec<Estimate>,
    t0: &[SurfacePoint],
    target: &Mesh,
    t0_zoomout: Option<Estimate>,
    initial_map_choice: Option<super::t0_choice::InitialMapChoice>,
    guidance: &T0Guidance<'_>,
    basis_n: &Eigenbasis,
    basis_m: &Eigenbasis,
    zoomout_enabled: bool,
    choice: CandidateChoice,
    rec: &mut Recorder<'_>,
) -> Result<(Chosen, FunctionalMapReport), PipelineError> {
    rec.at(Stage::FunctionalMap, 0.0)?;
    let given = descriptor
        .iter()
        .any(|e| matches!(e.origin, FmapOrigin::Given | FmapOrigin::Supervised));
    let t0_zoomout = match t0_zoomout {
        Some(z) if zoomout_enabled && !given => z,
        _ => {
            let report = FunctionalMapReport {
                chosen: descriptor[0].origin,
                bim_guided_by: None,
                initial_map_choice,
                candidates: Vec::new(),
            };
            rec.report(Stage::FunctionalMap, 1.0);
            let plausible = vec![true; descriptor.len()];
            return Ok((
                Chosen {
                    estimates: descriptor,
                    chosen: 0,
                    plausible,
                },
                report,
            ));
        }
    };
    descriptor.push(t0_zoomout);
    rec.cancel.check()?;
    let energies = energies(&descriptor, basis_n, basis_m);
    let agreements: Option<Vec<f64>> = match choice {
        CandidateChoice::Energy => None,
        CandidateChoice::T0Agreement => Some(
            descriptor
                .iter()
                .map(|e| t0_agreement(&e.map, t0, target, basis_n))
                .collect(),
        ),
    };
    let plausible: Vec<bool> = match &agreements {
        None => vec![true; descriptor.len()],
        Some(a) => {
            let best = a.iter().copied().fold(0.0, f64::max);
            a.iter().map(|&x| x >= best - T0_AGREEMENT_SLACK).collect()
        }
    };
    let mut chosen = least_allowed(&energies, Some(&plausible));
    let mut plausible = plausible;
    if let Some(least) = t0_overruled(&energies, &plausible) {
        rec.warnings.push(format!(
            "T0 looks wrong: the functional maps that agree with it have ZoomOut energy {:.4}, \
             {:.2}x the least candidate's ({:.4}, which disagrees with T0); the flow follows \
             the least-energy candidate instead (BIM probably failed on this pair)",
            energies[chosen],
            energies[chosen] / energies[least],
            energies[least]
        ));
        chosen = least;
        plausible = vec![true; descriptor.len()];
    }
    // BIM's per-guide agreements, by candidate
    let mut bim_agreement: Vec<Option<f64>> = vec![None; descriptor.len()];
    let mut bim_guided_by = None;
    if let Some(info) = guidance.bim {
        for (gi, &cand) in guidance.guides.iter().enumerate() {
            if let Some(slot) = bim_agreement.get_mut(cand) {
                *slot = info.guide_agreements.get(gi).copied();
            }
        }
        if let Some(BimSelection::Guided(gi)) = guidance.selection {
            bim_guided_by = guidance.guides.get(gi).copied();
        }
    }
    let candidates = descriptor
        .iter()
        .enumerate()
        .map(|(i, e)| FmapCandidate {
            origin: e.origin,
            orient_weight: e.orient_weight,
            family_weights: e.family_weights,
            zoomout_energy: energies[i],
            t0_agreement: agreements.as_ref().map(|a| a[i]),
            bim_guide_agreement: bim_agreement[i],
            gt_chord_error: None,
        })
        .collect();
    rec.report(Stage::FunctionalMap, 1.0);
    let report = FunctionalMapReport {
        chosen: descriptor[chosen].origin,
        bim_guided_by,
        initial_map_choice,
        candidates,
    };
    Ok((
        Chosen {
            estimates: descriptor,
            chosen,
            plausible,
        },
        report,
    ))
}

/// T0's functional map C_T0 = Phi_N^+ P_T0 Phi_M (k x k).
pub fn initial_map_fmap(
    t0_points: &[SurfacePoint],
    target: &Mesh,
    basis_n: &Eigenbasis,
    basis_m: &Eigenbasis,
    k: usize,
) -> Result<Mat<f64>, PipelineError> {
    crate::fmap::surface_map_to_fmap(t0_points, target, basis_n, basis_m, k, k)
        .map_err(|e| PipelineError::InvalidInput(format!("initial_map: {e}")))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cancel::CancelToken;
    use crate::spectral::{EigenOptions, compute_eigenbasis};

    #[test]
    fn surface_energy_of_one_hot_points_is_the_vertex_energy_and_the_choice_helpers() {
        let m = crate::mesh::generate::ellipsoid(2, [1.2, 0.8, 0.6]);
        let b =
            compute_eigenbasis(&m, 10, &EigenOptions::default(), &CancelToken::never()).unwrap();
        let n = m.n_vertices() as u32;
        let shifted: Vec<u32> = (0..n).map(|v| (v * 7 + 3) % n).collect();
        let c = Mat::<f64>::from_fn(10, 10, |i, j| if i == j { 1.0 } else { 0.05 });
        let pts = crate::correspondence::vertex_map_points(&m, &shifted).unwrap();
        let e_vertex = zoomout_energy(c.as_ref(), &shifted, &b, &b);
        let e_surface = surface_zoomout_energy(c.as_ref(), &pts, &m, &b, &b);
        assert!(
            (e_vertex - e_surface).abs() <= 1e-12 * e_vertex,
            "{e_vertex} {e_surface}"
        );
        // A point halfway along an edge: its row is the mean of the corners' rows.
        let f = m.faces[0];
        let mid = [SurfacePoint {
            face: 0,
            bary: [0.5, 0.5, 0.0],
        }];
        let one = |p: &[SurfacePoint]| {
            let mut bb = b.clone();
            bb.evecs = Mat::from_fn(1, 10, |_, j| b.evecs[(0, j)]);
            bb.mass = vec![1.0];
            surface_zoomout_energy(c.as_ref(), p, &m, &bb, &b)
        };
        let expect: f64 = (0..10)
            .map(|i| {
                let row: f64 = (0..10)
                    .map(|j| {
                        c[(i, j)]
                            * 0.5
                            * (b.evecs[(f[0] as usize, j)] + b.evecs[(f[1] as usize, j)])
                    })
                    .sum();
                (b.evecs[(0, i)] - row).powi(2)
            })
            .sum();
        assert!((one(&mid) - expect).abs() <= 1e-12 * expect.max(1e-300));
        // least_allowed: the identity wins; among equal energies the earlier one.
        let id: Vec<u32> = (0..n).collect();
        let est = |map: &Vec<u32>| Estimate {
            origin: FmapOrigin::Given,
            orient_weight: None,
            family_weights: None,
            c: Mat::identity(10, 10),
            map: map.clone(),
        };
        let e = energies(&[est(&shifted), est(&id), est(&id)], &b, &b);
        assert_eq!(least_allowed(&e, None), 1);
        assert_eq!(least_allowed(&e, Some(&[true, false, true])), 2);
        assert_eq!(least_allowed(&e, Some(&[false; 3])), 0);
        // t0_overruled: the energies of the two pairs the ratio was chosen on
        let agree_last = [false, false, true];
        assert_eq!(t0_overruled(&[42.42, 40.21, 59.68], &agree_last), Some(1));
        assert_eq!(t0_overruled(&[7.87, 7.68, 8.88], &agree_last), None);
        assert_eq!(t0_overruled(&[42.42, 40.21, 59.68], &[true; 3]), None);
        assert_eq!(t0_overruled(&[1.0, 1.3], &[false, true]), None);
        assert_eq!(t0_overruled(&[1.0, 1.31], &[false, true]), Some(0));
        assert_eq!(e.len(), 3);
        assert!(e[1] < e[0] && e[1] == e[2]);
        // t0_agreement: the identity agrees with itself everywhere, the shifted map where its
        // images are within the radius only
        let t0 = crate::correspondence::vertex_map_points(&m, &id).unwrap();
        assert_eq!(t0_agreement(&id, &t0, &m, &b), 1.0);
        let r = T0_AGREEMENT_RADIUS * m.area().sqrt();
        let (mut hit, mut all) = (0.0, 0.0);
        for (p, &q) in shifted.iter().enumerate() {
            all += b.mass[p];
            if norm(sub(m.vertices[q as usize], m.vertices[p])) <= r {
                hit += b.mass[p];
            }
        }
        let a = t0_agreement(&shifted, &t0, &m, &b);
        assert!((a - hit / all).abs() < 1e-12 && a < 0.5, "{a}");
    }

    /// The blocked GEMM of `energy_of_rows` against the plain per-vertex sum, on a mesh of more
    /// than [`ENERGY_ROWS`] vertices and a rectangular C.
    #[test]
    fn zoomout_energy_equals_the_per_vertex_sum_across_blocks() {
        let m = crate::mesh::generate::ellipsoid(4, [1.2, 0.8, 0.6]);
        assert!(m.n_vertices() > ENERGY_ROWS);
        let b =
            compute_eigenbasis(&m, 10, &EigenOptions::default(), &CancelToken::never()).unwrap();
        let n = m.n_vertices();
        let map: Vec<u32> = (0..n).map(|p| ((p * 7 + 3) % n) as u32).collect();
        let c = Mat::<f64>::from_fn(8, 10, |i, j| ((i * 10 + j) as f64 * 0.37).sin());
        let (mut total, mut area) = (0.0, 0.0);
        for (p, &q) in map.iter().enumerate() {
            let q = q as usize;
            let d: f64 = (0..8)
                .map(|i| {
                    let img: f64 = (0..10).map(|j| c[(i, j)] * b.evecs[(q, j)]).sum();
                    (b.evecs[(p, i)] - img).powi(2)
                })
                .sum();
            total += b.mass[p] * d;
            area += b.mass[p];
        }
        let e = zoomout_energy(c.as_ref(), &map, &b, &b);
        assert!(
            (e - total / area).abs() <= 1e-12 * (total / area),
            "{e} vs {}",
            total / area
        );
    }

    #[test]
    fn zoomout_energy_is_zero_for_the_identity_and_grows_with_a_wrong_map() {
        let m = crate::mesh::generate::ellipsoid(2, [1.2, 0.8, 0.6]);
        let b =
            compute_eigenbasis(&m, 12, &EigenOptions::default(), &CancelToken::never()).unwrap();
        let id: Vec<u32> = (0..m.n_vertices() as u32).collect();
        let c = Mat::<f64>::identity(12, 12);
        let e0 = zoomout_energy(c.as_ref(), &id, &b, &b);
        assert!(e0.abs() < 1e-20, "{e0}");
        // An independent value: one source vertex mapped elsewhere adds
        // a_p |Phi[p] - Phi[q]|^2 / area.
        let mut wrong = id.clone();
        wrong[0] = 5;
        let e1 = zoomout_energy(c.as_ref(), &wrong, &b, &b);
        let d: f64 = (0..12)
            .map(|i| (b.evecs[(0, i)] - b.evecs[(5, i)]).powi(2))
            .sum();
        let area: f64 = b.mass.iter().sum();
        assert!((e1 - b.mass[0] * d / area).abs() < 1e-12 * (1.0 + e1));
    }
}
