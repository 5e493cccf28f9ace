//! Which of BIM's maps is T0 (issue 13). With `choose_by = t0_agreement`, BIM's result and its
//! alternatives (`bim::BimResult::alternatives`: plain BIM's selection and each guide's, and
//! plain BIM from the target to the source inverted, `functional_map::T0_REVERSE_BIM`) are T0
//! candidates; ZoomOut runs from each one's functional map, and T0 is, among the candidates whose
//! ZoomOut point map has a [`descriptor_discrepancy`] (how far the descriptors of a source vertex
//! are from those of its image; no ground truth needed) within [`DESCRIPTOR_SLACK`] of the least,
//! the one of least ZoomOut energy. Without descriptors (a learned model, or `zoomout: false`)
//! there are no alternatives.
//!
//! Why not ZoomOut's energy: a map turned front to back (a half turn about the body's axis,
//! orientation-preserving as every BIM map is) is as isometric at low frequencies as the right
//! one, and on SCAPE it often reaches the smaller energy (mesh025 -> mesh058: 7.04 against the
//! right map's 7.81; mesh032 -> mesh046: 4.92 against 5.17), while its descriptor discrepancy is
//! 5-6x the right one's (0.35 against 0.061, 0.34 against 0.057): curvature, saliency and the
//! short-time heat kernel see the face, chest and toes land on the back. Where the discrepancies
//! are close, they do not tell the maps apart and the energy does better (TOSCA victoria0 ->
//! victoria10, with holes: 1.3e-4 for a map at ground-truth chord error 0.18, 1.4e-4 for one at
//! 0.07, whose energy is the smaller). Chosen on 12 SCAPE pairs (the 8 the energy rule got wrong
//! at main 8b8ed39, the 2 the T0-agreement rule broke, and 2 others) and the TOSCA16, FAUST5
//! and holes pairs; figures in docs/results/guide_choice.md.
//!
//! [`gt_chord_error`]: with a ground truth, the mean 3-D distance from each image to the true
//! one, / √Area(M), reported per candidate; a diagnostic that never takes part in a choice.

use super::functional_map::{self, Estimate};
use super::stages::Recorder;
use super::{CandidateChoice, PipelineError};
use crate::bim::{AlternativeMap, BimSelection};
use crate::correspondence::GroundTruth;
use crate::descriptors::Descriptors;
use crate::mesh::{Mesh, SurfacePoint, norm, sub};
use crate::spectral::Eigenbasis;
use faer::Mat;
use serde::Serialize;
use std::time::Instant;

/// A T0 candidate is compared by ZoomOut energy when its [`descriptor_discrepancy`] is at most
/// `1 + DESCRIPTOR_SLACK` times the least. Over the pairs it was chosen on (module doc), a wrong
/// map's ratio was never below 1.33 and a right one's never above 1.03; over all 71 SCAPE pairs
/// the two ranges overlap (docs/results/guide_choice.md prints both extremes).
pub const DESCRIPTOR_SLACK: f64 = 0.2;

/// Which of BIM's maps is T0 (module doc).
#[derive(Clone, Debug, Serialize)]
pub struct InitialMapChoice {
    /// Index into `candidates` of the one kept: the least `zoomout_energy` among those whose
    /// `descriptor_discrepancy` is within [`DESCRIPTOR_SLACK`] of the least.
    pub kept: usize,
    /// BIM's result first, then its alternatives.
    pub candidates: Vec<InitialMapCandidate>,
}

/// One T0 candidate of [`InitialMapChoice`].
#[derive(Clone, Debug, Serialize)]
pub struct InitialMapCandidate {
    /// The BIM selection it is the top group of; a guided one names its guide by the index of
    /// the descriptor candidate in `FunctionalMapReport::candidates`.
    pub selection: BimSelection,
    /// ZoomOut energy reached from its functional map.
    pub zoomout_energy: f64,
    /// [`descriptor_discrepancy`] of the ZoomOut's point map.
    pub descriptor_discrepancy: f64,
    /// With a ground truth: [`gt_chord_error`] of the candidate T0 itself.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub gt_chord_error: Option<f64>,
}

/// T0 with its functional map C_T0 and the ZoomOut from C_T0 (the `zoomout_of_initial_map`
/// candidate) and that ZoomOut's energy.
pub struct InitialMapPick {
    pub points: Vec<SurfacePoint>,
    pub selection: Option<BimSelection>,
    pub c_t0: Mat<f64>,
    pub zoomout: Option<Estimate>,
    pub choice: Option<InitialMapChoice>,
}

/// What the choice needs besides the maps.
pub struct ChoiceContext<'a> {
    pub source: &'a Mesh,
    pub target: &'a Mesh,
    pub basis_n: &'a Eigenbasis,
    pub basis_m: &'a Eigenbasis,
    pub k: usize,
    /// BIM's guides as indices of the descriptor candidates (to report guided selections).
    pub guides: &'a [usize],
    pub descriptors: Option<&'a (Descriptors, Descriptors)>,
    pub ground_truth: Option<&'a GroundTruth>,
    /// The ZoomOuts' vertex samples (shared with the descriptor candidates').
    pub samples: &'a functional_map::PairSamples<'a>,
}

/// T0 among `t0` (BIM's result, of `selection`) and `alternatives` (module doc). With
/// `zoomout` false no ZoomOut runs and T0 is `t0`; with `choice = energy`, no alternatives or no
/// descriptors, one ZoomOut runs from `t0` and T0 is `t0`.
pub fn choose_initial_map(
    t0: Vec<SurfacePoint>,
    selection: Option<BimSelection>,
    alternatives: Vec<AlternativeMap>,
    zoomout: bool,
    choice: CandidateChoice,
    cx: &ChoiceContext<'_>,
    rec: &mut Recorder<'_>,
) -> Result<InitialMapPick, PipelineError> {
    let fmap_of = |points: &[SurfacePoint]| {
        functional_map::initial_map_fmap(points, cx.target, cx.basis_n, cx.basis_m, cx.k)
    };
    let c_t0 = fmap_of(&t0)?;
    if !zoomout {
        return Ok(InitialMapPick {
            points: t0,
            selection,
            c_t0,
            zoomout: None,
            choice: None,
        });
    }
    let zoomout_of = |c: &Mat<f64>| {
        functional_map::zoomout_of_initial_map(
            cx.samples,
            c.as_ref(),
            cx.basis_n,
            cx.basis_m,
            rec.cancel,
        )
    };
    let choosing = matches!(
        (selection, cx.descriptors, choice, alternatives.is_empty()),
        (Some(_), Some(_), CandidateChoice::T0Agreement, false)
    );
    let c_alts: Vec<Mat<f64>> = if choosing {
        alternatives
            .iter()
            .map(|alt| fmap_of(&alt.map))
            .collect::<Result<_, _>>()?
    } else {
        Vec::new()
    };
    // the ZoomOuts from T0 and from each alternative are independent: run them side by side
    // (each is deterministic, so the result does not depend on the scheduling)
    let t = Instant::now();
    let mut zoomouts = {
        use rayon::prelude::*;
        std::iter::once(&c_t0)
            .chain(&c_alts)
            .collect::<Vec<_>>()
            .into_par_iter()
            .map(zoomout_of)
            .collect::<Result<Vec<_>, _>>()?
            .into_iter()
    };
    rec.time("zoomout_t0", t);
    let (z, e) = zoomouts
        .next()
        .ok_or_else(|| PipelineError::numerical("initial_map", "no ZoomOut from T0"))?;
    let (Some(first), Some((dn, dm)), true) = (selection, cx.descriptors, choosing) else {
        return Ok(InitialMapPick {
            points: t0,
            selection,
            c_t0,
            zoomout: Some(z),
            choice: None,
        });
    };
    // guides are reported by their index among the functional-map candidates
    let reported = |s: BimSelection| match s {
        BimSelection::Guided(g) => BimSelection::Guided(cx.guides.get(g).copied().unwrap_or(g)),
        other => other,
    };
    let describe =
        |s: BimSelection, points: &[SurfacePoint], e: f64, z: &Estimate| InitialMapCandidate {
            selection: reported(s),
            zoomout_energy: e,
            descriptor_discrepancy: descriptor_discrepancy(dn, dm, &z.map, cx.basis_n),
            gt_chord_error: cx.ground_truth.and_then(|gt| {
                gt_chord_error(gt, points.len(), cx.target, |p| {
                    points[p].position(cx.target)
                })
            }),
        };
    let mut report = InitialMapChoice {
        kept: 0,
        candidates: vec![describe(first, &t0, e, &z)],
    };
    let mut pick = InitialMapPick {
        points: t0,
        selection,
        c_t0,
        zoomout: Some(z),
        choice: None,
    };
    let mut others = Vec::with_capacity(alternatives.len());
    for ((alt, c_alt), (za, ea)) in alternatives.into_iter().zip(c_alts).zip(zoomouts) {
        report
            .candidates
            .push(describe(alt.selection, &alt.map, ea, &za));
        others.push((alt, c_alt, za));
    }
    report.kept = kept_candidate(&report.candidates);
    if report.kept > 0 {
        let (alt, c_alt, za) = others.swap_remove(report.kept - 1);
        pick.points = alt.map;
        pick.selection = Some(alt.selection);
        pick.c_t0 = c_alt;
        pick.zoomout = Some(za);
    }
    pick.choice = Some(report);
    Ok(pick)
}

/// Index of the T0 candidate kept ([`InitialMapChoice::kept`]); ties keep the earlier one.
/// The forward candidates (BIM's own selections) are compared first (module doc); the reverse
/// one (`BimSelection::Reverse`) replaces their pick only when its discrepancy is below the
/// least forward one by more than the slack (`(1 + DESCRIPTOR_SLACK) d_reverse < d_forward`):
/// an inverted map is less accurate than a forward blend in the same basin (SCAPE mesh016 ->
/// mesh067: chord error 0.047 against 0.031 at discrepancies 0.091 and 0.089, and the
/// smaller energy, 6.05 against 6.08), so it is a fallback for pairs whose forward selections
/// are all in a wrong basin (mesh033 -> mesh064: 0.092 against 0.324). Chosen on the first 17
/// SCAPE pairs and mesh033 -> mesh064.
pub fn kept_candidate(candidates: &[InitialMapCandidate]) -> usize {
    let is_reverse = |c: &InitialMapCandidate| c.selection == BimSelection::Reverse;
    let least = candidates
        .iter()
        .filter(|c| !is_reverse(c))
        .map(|c| c.descriptor_discrepancy)
        .fold(f64::INFINITY, f64::min);
    let mut kept: Option<usize> = None;
    for (i, c) in candidates.iter().enumerate() {
        let close = !is_reverse(c) && c.descriptor_discrepancy <= (1.0 + DESCRIPTOR_SLACK) * least;
        if close && kept.is_none_or(|k| c.zoomout_energy < candidates[k].zoomout_energy) {
            kept = Some(i);
        }
    }
    let reverse = candidates
        .iter()
        .enumerate()
        .filter(|(_, c)| is_reverse(c))
        .min_by(|a, b| {
            a.1.descriptor_discrepancy
                .total_cmp(&b.1.descriptor_discrepancy)
        });
    match (kept, reverse) {
        (None, Some((r, _))) => r,
        (Some(_), Some((r, c))) if (1.0 + DESCRIPTOR_SLACK) * c.descriptor_discrepancy < least => r,
        (k, _) => k.unwrap_or(0),
    }
}

/// Area-weighted mean over source vertices p of `|D_N[p, :] - D_M[map[p], :]|^2` (rows of the
/// normalised descriptors, `descriptors::compute_descriptors`), for the vertex map `map`
/// source -> target. 0 for a map that preserves every descriptor.
pub fn descriptor_discrepancy(
    dn: &Descriptors,
    dm: &Descriptors,
    map: &[u32],
    basis_n: &Eigenbasis,
) -> f64 {
    let (a, b) = (dn.values.as_ref(), dm.values.as_ref());
    let q = a.ncols().min(b.ncols());
    let (mut total, mut area) = (0.0, 0.0);
    for (p, &t) in map.iter().enumerate().take(a.nrows()) {
        let (w, t) = (basis_n.mass.get(p).copied().unwrap_or(0.0), t as usize);
        if t >= b.nrows() {
            continue;
        }
        let d: f64 = (0..q).map(|j| (a[(p, j)] - b[(t, j)]).powi(2)).sum();
        total += w * d;
        area += w;
    }
    if area > 0.0 { total / area } else { f64::NAN }
}

/// Mean over the ground truth's source vertices (every vertex, or the listed ones) of the 3-D
/// distance from `image(p)` to the true image, / √Area(target); `None` when the ground truth
/// does not fit `n` source vertices.
pub fn gt_chord_error(
    gt: &GroundTruth,
    n: usize,
    target: &Mesh,
    image: impl Fn(usize) -> [f64; 3],
) -> Option<f64> {
    let pairs: Vec<(usize, usize)> = match gt {
        GroundTruth::Identity => (0..n).map(|p| (p, p)).collect(),
        GroundTruth::VertexMap(v) => v
            .iter()
            .enumerate()
            .map(|(p, &t)| (p, t as usize))
            .collect(),
        GroundTruth::Pairs { source, target, .. } => source
            .iter()
            .zip(target)
            .map(|(&s, &t)| (s as usize, t as usize))
            .collect(),
    };
    let nt = target.n_vertices();
    if pairs.is_empty() || pairs.iter().any(|&(p, t)| p >= n || t >= nt) {
        return None;
    }
    let sum: f64 = pairs
        .iter()
        .map(|&(p, t)| norm(sub(image(p), target.vertices[t])))
        .sum();
    Some(sum / pairs.len() as f64 / target.area().sqrt())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cancel::CancelToken;
    use crate::descriptors::DescriptorOptions;
    use crate::spectral::{EigenOptions, compute_eigenbasis};

    #[test]
    fn descriptor_discrepancy_is_zero_for_the_identity_and_the_chord_error_counts_by_hand() {
        let m = crate::mesh::generate::ellipsoid(2, [1.2, 0.8, 0.6]);
        let never = CancelToken::never();
        let b = compute_eigenbasis(&m, 20, &EigenOptions::default(), &never).unwrap();
        let d =
            crate::descriptors::compute_descriptors(&m, &b, &DescriptorOptions::default(), &never)
                .unwrap();
        let n = m.n_vertices();
        let id: Vec<u32> = (0..n as u32).collect();
        assert_eq!(descriptor_discrepancy(&d, &d, &id, &b), 0.0);
        // one vertex sent elsewhere adds a_p |D[p] - D[q]|^2 / area
        let mut wrong = id.clone();
        wrong[0] = 7;
        let by_hand: f64 = (0..d.values.ncols())
            .map(|j| (d.values[(0, j)] - d.values[(7, j)]).powi(2))
            .sum::<f64>()
            * b.mass[0]
            / b.mass.iter().sum::<f64>();
        let got = descriptor_discrepancy(&d, &d, &wrong, &b);
        assert!(
            (got - by_hand).abs() <= 1e-12 * by_hand && got > 0.0,
            "{got} {by_hand}"
        );
        // chord error: the identity 0; vertex 0 on vertex 7 adds |x0 - x7| / n / sqrt(area)
        let mesh = &m;
        let pos = |map: &[u32]| {
            let map = map.to_vec();
            move |p: usize| mesh.vertices[map[p] as usize]
        };
        assert_eq!(
            gt_chord_error(&GroundTruth::Identity, n, &m, pos(&id)),
            Some(0.0)
        );
        let e = gt_chord_error(&GroundTruth::Identity, n, &m, pos(&wrong)).unwrap();
        let expect = norm(sub(m.vertices[7], m.vertices[0])) / n as f64 / m.area().sqrt();
        assert!((e - expect).abs() < 1e-15, "{e} {expect}");
        let pairs = GroundTruth::Pairs {
            source: vec![0, 1],
            target: vec![0, 1],
            target_sym: None,
        };
        let e2 = gt_chord_error(&pairs, n, &m, pos(&wrong)).unwrap();
        assert!((e2 - expect * n as f64 / 2.0).abs() < 1e-15);
        let bad = GroundTruth::VertexMap(vec![0; n + 1]);
        assert_eq!(gt_chord_error(&bad, n, &m, pos(&id)), None);
    }

    #[test]
    fn the_least_energy_among_the_close_descriptor_discrepancies_is_kept() {
        let cand = |zoomout_energy, descriptor_discrepancy| InitialMapCandidate {
            selection: BimSelection::Plain,
            zoomout_energy,
            descriptor_discrepancy,
            gt_chord_error: None,
        };
        // a front/back turn: the least energy, but 5x the discrepancy
        assert_eq!(kept_candidate(&[cand(7.04, 0.35), cand(7.81, 0.061)]), 1);
        // close discrepancies (within 20 %): the energy decides
        assert_eq!(kept_candidate(&[cand(1.23, 0.130), cand(1.11, 0.140)]), 1);
        assert_eq!(kept_candidate(&[cand(1.0, 0.100), cand(0.9, 0.121)]), 0);
        // ties keep the earlier one
        assert_eq!(kept_candidate(&[cand(1.0, 0.1), cand(1.0, 0.1)]), 0);
        assert_eq!(kept_candidate(&[cand(2.0, 0.1)]), 0);
    }

    #[test]
    fn the_reverse_candidate_is_kept_only_when_every_forward_one_is_far_off() {
        let cand = |selection, zoomout_energy, descriptor_discrepancy| InitialMapCandidate {
            selection,
            zoomout_energy,
            descriptor_discrepancy,
            gt_chord_error: None,
        };
        let (p, r) = (BimSelection::Plain, BimSelection::Reverse);
        let g = BimSelection::Guided(0);
        // SCAPE mesh016 -> mesh067: close discrepancies, the reverse one of smaller energy
        let near = [
            cand(g, 6.08, 0.0886),
            cand(p, 7.19, 0.126),
            cand(r, 6.05, 0.0911),
        ];
        assert_eq!(kept_candidate(&near), 0);
        // even with a discrepancy a little below the forward one's
        let below = [cand(g, 6.08, 0.0886), cand(r, 6.05, 0.080)];
        assert_eq!(kept_candidate(&below), 0);
        // mesh033 -> mesh064: every forward selection far off
        let far = [
            cand(g, 10.15, 0.334),
            cand(p, 10.44, 0.324),
            cand(r, 8.88, 0.092),
        ];
        assert_eq!(kept_candidate(&far), 2);
        // only the reverse one
        assert_eq!(kept_candidate(&[cand(r, 1.0, 0.5)]), 0);
    }
}
