//! Blended Intrinsic Maps (Kim, Lipman, Funkhouser, SIGGRAPH 2011): the continuous initial map
//! T0 when the user has none (issue 7; NOTES-algorithms §1).
//!
//! Steps ([`blended_intrinsic_map`]):
//! 1. per shape: edge-graph geodesics, approximate AGD, feature points (AGD maxima), mid-edge
//!    flattening cut at the min-AGD vertex ([`flatten`]), point locator ([`locate`]);
//! 2. candidate Möbius maps from feature triplets, confidence at farthest-point samples of the
//!    source ([`candidates`]);
//! 3. blending matrix, compatible groups, one blended map per group scored by area distortion
//!    on the samples' one-rings; the best group is evaluated at every source vertex ([`blend`]);
//! 4. optionally ([`blended_intrinsic_map_guided`]), a second selection among the candidates
//!    that agree with a rough guide map, used when plain BIM's choice disagrees with the guide
//!    (the front/back swaps of human bodies).
//!
//! The map goes from `source` (N) to `target` (M), one [`SurfacePoint`] per source vertex.
//! Both meshes must be closed, connected, genus 0 and consistently outward-oriented (a mirrored
//! mesh would make every direct conformal map orientation-reversing).

pub mod blend;
pub mod candidates;
pub mod flatten;
pub mod geodesic;
pub mod invert;
pub mod locate;
pub mod mobius;
pub mod open;
pub mod sampling;
pub mod shape;

pub use shape::{Shape, check_genus_zero, split_pinched_vertices};

use crate::cancel::CancelToken;
use crate::mesh::{Mesh, SurfacePoint, add, cross, dot, norm, sub};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::time::Instant;

/// Why BIM failed.
#[derive(Debug, thiserror::Error)]
pub enum BimError {
    #[error("{mesh} mesh is not a closed genus-0 surface: {reason}")]
    NotGenusZero { mesh: &'static str, reason: String },
    #[error("{mesh} mesh: {reason}")]
    TooFewFeatures { mesh: &'static str, reason: String },
    #[error("numerical failure: {0}")]
    Numerical(String),
    #[error("guide map: {0}")]
    InvalidGuide(String),
    #[error(transparent)]
    Canceled(#[from] crate::cancel::Canceled),
}

/// How the final group is chosen among the compatible groups.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum GroupChoice {
    /// The group seeded by the largest entry of B's top eigenvector (the maximiser of BIM's
    /// objective `E(w) = w^T B w`, |w| = 1). Default: on SCAPE the area score below could not
    /// tell the right group from a front/back-swapped one (orientation-preserving and nearly
    /// isometric for tube-like bodies), the top eigenvector could (3 of 3 pairs checked).
    #[default]
    TopEigenvector,
    /// Kim's rule: the best area-distortion confidence of the blended map.
    AreaScore,
}

/// Parameters (defaults from the paper and Kim's code where known, NOTES §1.8).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct BimOptions {
    /// Feature points (AGD maxima) per shape.
    pub max_features: usize,
    /// AGD maxima must be maximal, and apart, within this geodesic radius (× √Area).
    pub feature_radius: f64,
    /// Farthest-point samples of the source (P_even).
    pub samples: usize,
    /// FPS samples used to approximate AGD.
    pub agd_samples: usize,
    /// Random pruning of the candidate list.
    pub max_candidates: usize,
    /// Best-scored candidates entering the blending matrix.
    pub max_blend_candidates: usize,
    /// σ² of the pair consistency (distances in units of √Area).
    pub sigma2: f64,
    /// σ of the weight smoothing (× √Area).
    pub smoothing_sigma: f64,
    pub eigen_ratio: f64,
    pub entry_frac: f64,
    pub seed_frac: f64,
    pub max_eigenvectors: usize,
    /// Groups whose blended maps are scored (in eigenvector order).
    pub max_groups: usize,
    pub group_choice: GroupChoice,
    /// Use this group instead of the chosen one (diagnostics).
    pub force_group: Option<usize>,
    /// Also return every group's blended map (diagnostics).
    pub all_group_maps: bool,
    pub seed: u64,
    /// With a guide map: a sample agrees with the guide when its image lies within this
    /// distance (× √Area of the target, 3-D chord) of the guide's image.
    pub guide_radius: f64,
    /// With a guide map: candidates whose agreement is below this fraction of the best
    /// candidate's agreement are left out of the guided (second) selection.
    pub guide_keep: f64,
    /// With a guide map: the guided selection is used when plain BIM's top group agrees with
    /// the guide at fewer than this fraction of the guided top group's samples. 0.95: on the
    /// 71 SCAPE pairs every pair with a ratio below 0.92 gained from the switch (8 swaps among
    /// them), and the pairs above 0.96 gained or lost a few thousandths either way.
    pub guide_switch: f64,
    /// With guides: also return plain BIM's groups 1..=this (after the top one) as
    /// alternatives (`BimResult::alternatives`).
    pub alternative_groups: usize,
}

impl Default for BimOptions {
    fn default() -> Self {
        BimOptions {
            max_features: 10,
            feature_radius: 0.05,
            samples: 256,
            agd_samples: 48,
            max_candidates: 4000,
            max_blend_candidates: 300,
            sigma2: 0.25,
            smoothing_sigma: 0.1,
            eigen_ratio: 0.75,
            entry_frac: 0.25,
            seed_frac: 0.75,
            max_eigenvectors: 4,
            max_groups: 8,
            group_choice: GroupChoice::TopEigenvector,
            force_group: None,
            all_group_maps: false,
            seed: 0x5eed,
            guide_radius: 0.1,
            guide_keep: 0.5,
            guide_switch: 0.95,
            alternative_groups: 0,
        }
    }
}

/// Counts and timings of one run.
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
pub struct BimInfo {
    pub source_features: usize,
    pub target_features: usize,
    pub candidates: usize,
    pub blend_candidates: usize,
    pub groups: usize,
    pub group_sizes: Vec<usize>,
    /// Area-distortion confidence of each group's blended map on the samples' one-rings.
    pub group_scores: Vec<f64>,
    /// BIM objective `w^T B w / |w|^2` of each group's 0/1 weights.
    pub group_energies: Vec<f64>,
    /// Mean `|ln(area ratio)|` of each group's blended map on the samples' one-rings.
    pub group_log_distortion: Vec<f64>,
    pub chosen_group: usize,
    /// Point locations that fell outside the flat mesh and were snapped to the nearest node.
    pub location_fallbacks_candidates: usize,
    pub location_fallbacks_map: usize,
    /// Source vertices where no candidate could be evaluated (mapped to the best map's image).
    pub unmapped_vertices: usize,
    /// Source faces whose image triangle points against the target normals.
    pub flipped_faces: usize,
    pub source_foldovers: usize,
    pub target_foldovers: usize,
    /// Pinched (non-manifold) vertices split before flattening.
    pub source_split_vertices: usize,
    pub target_split_vertices: usize,
    /// Guide maps were given (see [`blended_intrinsic_map_guided`]).
    pub guided: bool,
    /// Per guide: agreement with it (fraction of samples) of the top group over the candidates
    /// that agree with it; the largest picks the guide below.
    pub guide_agreements: Vec<f64>,
    /// Index of the guide compared with plain BIM (the one of largest agreement).
    pub guide_chosen: usize,
    /// Best candidate agreement with that guide (fraction of samples).
    pub guide_best_candidate_agreement: f64,
    /// Candidates left out of its guided selection for disagreeing with it.
    pub guide_dropped_candidates: usize,
    /// Agreement with that guide (fraction of samples) of plain BIM's top group, and of the
    /// top group over the candidates that agree with it.
    pub guide_plain_agreement: f64,
    pub guide_filtered_agreement: f64,
    /// The guided selection replaced plain BIM's (`BimOptions::guide_switch`, `guide_min`).
    pub guide_switched: bool,
    pub timings_s: Vec<(String, f64)>,
}

/// Which selection of [`blended_intrinsic_map_guided`] a map is the top group of.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "kind", content = "index")]
pub enum BimSelection {
    /// Plain BIM's selection over every candidate.
    Plain,
    /// The selection over the candidates that agree with guide i.
    Guided(usize),
    /// Group g (> 0, eigenvector order) of plain BIM's selection (`BimOptions::alternative_groups`).
    PlainGroup(usize),
    /// Plain BIM from the target to the source, inverted ([`invert::invert_map`]).
    Reverse,
}

/// A blended map BIM did not return as its result (`BimResult::alternatives`).
#[derive(Clone, Debug)]
pub struct AlternativeMap {
    pub selection: BimSelection,
    pub map: Vec<SurfacePoint>,
}

/// The dense map (one target surface point per source vertex) and its info.
#[derive(Clone, Debug)]
pub struct BimResult {
    pub map: Vec<SurfacePoint>,
    /// Which selection `map` is the top group of.
    pub selection: BimSelection,
    pub info: BimInfo,
    /// The blended map of every group (only with `BimOptions::all_group_maps`).
    pub group_maps: Vec<Vec<SurfacePoint>>,
    /// With guides: the top group of every other selection (plain BIM's, each guide's), one map
    /// per distinct group of candidates, none equal to `map`'s; then plain BIM's next groups
    /// (`BimOptions::alternative_groups`). A guide right on half of the body can switch BIM
    /// either way, so the caller may choose among them (`pipeline::functional_map`).
    pub alternatives: Vec<AlternativeMap>,
}

/// Count source faces whose mapped triangle has a normal opposite to the target's normals at
/// the images (orientation reversal) or is degenerate.
pub fn count_flipped_faces(source: &Mesh, target: &Mesh, map: &[SurfacePoint]) -> usize {
    let normals = target.face_normals();
    source
        .faces
        .iter()
        .filter(|t| {
            let p = t.map(|v| map[v as usize].position(target));
            let n = cross(sub(p[1], p[0]), sub(p[2], p[0]));
            let mut nt = [0.0; 3];
            for &v in t.iter() {
                nt = add(nt, normals[map[v as usize].face as usize]);
            }
            norm(n) > 0.0 && dot(n, nt) <= 0.0
        })
        .count()
}

/// Blended Intrinsic Maps from `source` to `target` (both closed genus-0, validated).
pub fn blended_intrinsic_map(
    source: &Mesh,
    target: &Mesh,
    opts: &BimOptions,
    cancel: &CancelToken,
) -> Result<BimResult, BimError> {
    blended_intrinsic_map_guided(source, target, opts, &[], cancel)
}

/// Fraction of the samples (with a located image and a guide entry) whose image lies within
/// `radius` of the guide's image `target.vertices[guide[s]]`.
fn guide_agreement(
    images: &[[f64; 3]],
    samples: &[usize],
    guide: &[u32],
    target: &Mesh,
    radius: f64,
) -> f64 {
    let (mut hit, mut n) = (0usize, 0usize);
    for (x, &s) in images.iter().zip(samples) {
        if s >= guide.len() || !x[0].is_finite() {
            continue;
        }
        n += 1;
        if norm(sub(*x, target.vertices[guide[s] as usize])) <= radius {
            hit += 1;
        }
    }
    if n == 0 { 0.0 } else { hit as f64 / n as f64 }
}

/// [`blended_intrinsic_map`] steered by rough guide maps: `guides[i][v]` is a target vertex
/// for every source vertex `v` (e.g. the nearest-neighbour conversions of descriptor functional
/// maps, best first). BIM's candidates are all orientation preserving, but on near-symmetric
/// shapes (humans) a front/back-swapped set of candidates can be as conformal and as consistent
/// as the right one; descriptors tell them apart although their pointwise maps are noisy.
///
/// A sample agrees with a guide when its image is within `guide_radius` √Area(M) of the
/// guide's image. Plain BIM's selection is made first; per guide, a second one is made over the
/// candidates that agree with it at no fewer than `guide_keep` × the best candidate's fraction
/// of the samples, and the guide whose second selection agrees with it best is kept (a guide
/// with a tear no continuous map has, such as a body whose upper half is turned against its
/// legs, is followed less far than a right one). Its selection replaces plain BIM's only when
/// plain BIM's top group agrees with it at fewer than `guide_switch` × its fraction, so that a
/// guide with its own symmetric flips (NN maps flip left and right) leaves a good plain result
/// alone; plain BIM's map is then returned too (`BimResult::plain_map`): a guide that is right
/// on half of the shape only can switch BIM either way, and the caller can compare the two.
/// The output is still BIM's blend, so it stays continuous whatever the guides' tears.
pub fn blended_intrinsic_map_guided(
    source: &Mesh,
    target: &Mesh,
    opts: &BimOptions,
    guides: &[&[u32]],
    cancel: &CancelToken,
) -> Result<BimResult, BimError> {
    for (i, g) in guides.iter().enumerate() {
        if g.len() != source.n_vertices() {
            return Err(BimError::InvalidGuide(format!(
                "guide {i}: {} entries for a source of {} vertices",
                g.len(),
                source.n_vertices()
            )));
        }
        if let Some((v, &t)) = g
            .iter()
            .enumerate()
            .find(|&(_, &t)| t as usize >= target.n_vertices())
        {
            return Err(BimError::InvalidGuide(format!(
                "guide {i}: source vertex {v} goes to target vertex {t}, but the target has {} vertices",
                target.n_vertices()
            )));
        }
    }
    let mut info = BimInfo {
        guided: !guides.is_empty(),
        ..BimInfo::default()
    };
    let t0 = Instant::now();
    let lap = |info: &mut BimInfo, name: &str, t: &mut Instant| {
        info.timings_s
            .push((name.to_string(), t.elapsed().as_secs_f64()));
        *t = Instant::now();
    };
    let mut t = t0;
    let (src, tgt) = rayon::join(
        || Shape::new(source, opts, "source", cancel),
        || Shape::new(target, opts, "target", cancel),
    );
    let (src, tgt) = (src?, tgt?);
    info.source_features = src.features.len();
    info.target_features = tgt.features.len();
    info.source_foldovers = src.flat.foldovers;
    info.source_split_vertices = src.split_vertices;
    info.target_split_vertices = tgt.split_vertices;
    info.target_foldovers = tgt.flat.foldovers;
    lap(&mut info, "shapes", &mut t);

    // P_even on the source, seeded at the min-AGD vertex.
    let seed = (0..src.agd.len())
        .min_by(|&a, &b| src.agd[a].total_cmp(&src.agd[b]))
        .unwrap_or(0);
    let (samples, cover) = src.graph.farthest_points(seed, opts.samples.max(3));
    let cover_radius = cover.iter().cloned().fold(0.0, f64::max);
    let cands = candidates::generate(&src, &tgt, opts.max_candidates, opts.seed);
    info.candidates = cands.len();
    if cands.is_empty() {
        return Err(BimError::Numerical(
            "no non-degenerate candidate map".into(),
        ));
    }
    let (mut evals, fb) = candidates::evaluate(&src, &tgt, &samples, cands, cancel)?;
    info.location_fallbacks_candidates = fb;
    lap(&mut info, "candidates", &mut t);

    evals.sort_by(|a, b| b.mean_conf.total_cmp(&a.mean_conf));
    let splats = blend::sample_splats(&src, &samples, cover_radius, opts.smoothing_sigma);
    // Blending matrix and compatible groups over the best `max_blend_candidates` of `pool`
    // (indices into `evals`, best first).
    type Selection<'a> = (
        Vec<&'a candidates::Evaluated>,
        faer::Mat<f64>,
        Vec<Vec<usize>>,
    );
    let select = |pool: &[usize]| -> Selection<'_> {
        let maps: Vec<&candidates::Evaluated> = pool
            .iter()
            .take(opts.max_blend_candidates.max(1))
            .map(|&i| &evals[i])
            .collect();
        let bmat = blend::blending_matrix(&maps, opts.sigma2, tgt.area);
        let mut groups = blend::compatible_groups(
            &bmat,
            &maps,
            opts.eigen_ratio,
            opts.entry_frac,
            opts.seed_frac,
            opts.max_eigenvectors,
        );
        groups.truncate(opts.max_groups.max(1));
        if groups.is_empty() {
            groups.push(vec![0]);
        }
        (maps, bmat, groups)
    };
    let guide_radius = opts.guide_radius * tgt.area.sqrt();
    // Agreement with the guide of a group's blend at the samples.
    let group_agreement = |maps: &[&candidates::Evaluated], g: &[usize], gd: &[u32]| {
        let gm: Vec<&candidates::Evaluated> = g.iter().map(|&i| maps[i]).collect();
        let images: Vec<[f64; 3]> = samples
            .par_iter()
            .map(|&s| {
                let w = blend::weights_at(&gm, &splats[s]);
                blend::blend_at(&src, &tgt, &gm, &w, s)
                    .0
                    .map_or([f64::NAN; 3], |p| p.position(&tgt.mesh))
            })
            .collect();
        guide_agreement(&images, &samples, gd, &tgt.mesh, guide_radius)
    };
    let all: Vec<usize> = (0..evals.len()).collect();
    let (mut maps, mut bmat, mut groups) = select(&all);
    let mut selection = BimSelection::Plain;
    // The selections not returned: plain BIM's (after a switch) and every guide's but the one
    // that switched, as (which, maps, top group).
    let mut others: Vec<(BimSelection, Vec<&candidates::Evaluated>, Vec<usize>)> = Vec::new();
    // plain BIM's next groups (`BimOptions::alternative_groups`)
    let mut plain_rest = Vec::new();
    if !guides.is_empty() {
        // Per guide, a second pass over the candidates that agree with it; the one of best
        // agreement replaces plain BIM's only when it is followed far enough (`guide_min`) and
        // plain BIM's agrees markedly less (a symmetric swap), so that a guide with its own
        // symmetric flips cannot spoil a good plain result.
        let mut per_guide: Vec<(f64, usize, Selection<'_>)> = Vec::with_capacity(guides.len());
        for gd in guides {
            let agree: Vec<f64> = evals
                .par_iter()
                .map(|e| guide_agreement(&e.image, &samples, gd, &tgt.mesh, guide_radius))
                .collect();
            let top = agree.iter().cloned().fold(0.0, f64::max);
            let pool: Vec<usize> = all
                .iter()
                .copied()
                .filter(|&i| agree[i] >= opts.guide_keep * top)
                .collect();
            cancel.check()?;
            let sel = select(&pool);
            let filtered = group_agreement(&sel.0, &sel.2[0], gd);
            info.guide_agreements.push(filtered);
            per_guide.push((top, evals.len() - pool.len(), sel));
        }
        let mut gi = 0;
        for (i, &a) in info.guide_agreements.iter().enumerate() {
            if a > info.guide_agreements[gi] {
                gi = i;
            }
        }
        let filtered = info.guide_agreements[gi];
        let plain = group_agreement(&maps, &groups[0], guides[gi]);
        info.guide_chosen = gi;
        info.guide_best_candidate_agreement = per_guide[gi].0;
        info.guide_dropped_candidates = per_guide[gi].1;
        info.guide_plain_agreement = plain;
        info.guide_filtered_agreement = filtered;
        let switch = plain < opts.guide_switch * filtered;
        for (i, (_, _, sel)) in per_guide.into_iter().enumerate() {
            let (sel_maps, sel_bmat, sel_groups) = sel;
            if switch && i == gi {
                info.guide_switched = true;
                selection = BimSelection::Guided(gi);
                let plain_groups = std::mem::replace(&mut groups, sel_groups);
                let plain_maps = std::mem::replace(&mut maps, sel_maps);
                bmat = sel_bmat;
                for g in (1..plain_groups.len()).take(opts.alternative_groups) {
                    plain_rest.push((
                        BimSelection::PlainGroup(g),
                        plain_maps.clone(),
                        plain_groups[g].clone(),
                    ));
                }
                others.insert(
                    0,
                    (BimSelection::Plain, plain_maps, plain_groups[0].clone()),
                );
            } else {
                let top = sel_groups[0].clone();
                others.push((BimSelection::Guided(i), sel_maps, top));
            }
        }
    }
    info.blend_candidates = maps.len();
    info.groups = groups.len();
    info.group_sizes = groups.iter().map(|g| g.len()).collect();
    cancel.check()?;
    lap(&mut info, "consistency", &mut t);

    // Score each group on the closed one-rings of the samples.
    let mut ring: Vec<usize> = Vec::new();
    {
        let mut mark = vec![false; src.mesh.n_vertices()];
        for &s in &samples {
            for &f in &src.topo.vertex_faces[s] {
                for &u in &src.mesh.faces[f as usize] {
                    if !mark[u as usize] {
                        mark[u as usize] = true;
                        ring.push(u as usize);
                    }
                }
            }
        }
    }
    let mut scores = Vec::new();
    let mut log_dist = Vec::new();
    let score_groups = opts.group_choice == GroupChoice::AreaScore || opts.all_group_maps;
    for g in groups.iter().filter(|_| score_groups) {
        let gm: Vec<&candidates::Evaluated> = g.iter().map(|&i| maps[i]).collect();
        let imgs: Vec<(usize, Option<SurfacePoint>)> = ring
            .par_iter()
            .map(|&v| {
                let w = blend::weights_at(&gm, &splats[v]);
                (v, blend::blend_at(&src, &tgt, &gm, &w, v).0)
            })
            .collect();
        let mut lookup = vec![None; src.mesh.n_vertices()];
        for (v, p) in imgs {
            lookup[v] = p.map(|p| (p, p.position(target)));
        }
        let image = |u: usize| lookup[u];
        let per: Vec<(f64, f64)> = samples
            .iter()
            .map(|&s| blend::vertex_map_confidence(&src, &tgt, s, &image))
            .collect();
        let ns = samples.len() as f64;
        scores.push(per.iter().map(|p| p.0).sum::<f64>() / ns);
        log_dist.push(per.iter().map(|p| p.1).sum::<f64>() / ns);
        cancel.check()?;
    }
    // Choice among groups (see [`GroupChoice`]); energies and scores are reported either way.
    let energies: Vec<f64> = groups
        .iter()
        .map(|g| {
            let mut e = 0.0;
            for &i in g {
                for &j in g {
                    e += bmat[(i, j)];
                }
            }
            e / g.len() as f64
        })
        .collect();
    let best = match opts.group_choice {
        GroupChoice::TopEigenvector => 0,
        GroupChoice::AreaScore => (0..groups.len())
            .max_by(|&a, &b| scores[a].total_cmp(&scores[b]))
            .unwrap_or(0),
    };
    info.group_scores = scores;
    info.group_energies = energies;
    info.group_log_distortion = log_dist;
    info.chosen_group = best;
    lap(&mut info, "groups", &mut t);

    // The chosen blended map at every vertex (every group's map on request).
    let best = opts
        .force_group
        .filter(|&g| g < groups.len())
        .unwrap_or(best);
    info.chosen_group = best;
    let dense = |maps: &[&candidates::Evaluated],
                 g: &[usize],
                 info: &mut BimInfo|
     -> Result<Vec<SurfacePoint>, BimError> {
        let gm: Vec<&candidates::Evaluated> = g.iter().map(|&i| maps[i]).collect();
        let results: Vec<(Option<SurfacePoint>, usize)> = (0..source.n_vertices())
            .into_par_iter()
            .map(|v| {
                if cancel.is_canceled() {
                    return (None, 0);
                }
                let w = blend::weights_at(&gm, &splats[v]);
                blend::blend_at(&src, &tgt, &gm, &w, v)
            })
            .collect();
        cancel.check()?;
        let mut map = Vec::with_capacity(results.len());
        for (p, fb) in results {
            info.location_fallbacks_map += fb;
            match p {
                Some(p) => map.push(p),
                None => {
                    info.unmapped_vertices += 1;
                    map.push(SurfacePoint {
                        face: 0,
                        bary: [1.0 / 3.0; 3],
                    });
                }
            }
        }
        Ok(map)
    };
    let map = dense(&maps, &groups[best], &mut info)?;
    info.flipped_faces = count_flipped_faces(source, target, &map);
    let mut scratch = BimInfo::default();
    // One alternative per distinct group of candidates (a blend depends on its members only).
    let members =
        |m: &[&candidates::Evaluated], g: &[usize]| -> Vec<*const candidates::Evaluated> {
            g.iter().map(|&i| m[i] as *const _).collect()
        };
    let mut seen = vec![members(&maps, &groups[best])];
    if !guides.is_empty() && selection == BimSelection::Plain {
        for g in (1..groups.len()).take(opts.alternative_groups) {
            plain_rest.push((BimSelection::PlainGroup(g), maps.clone(), groups[g].clone()));
        }
    }
    others.append(&mut plain_rest);
    let mut alternatives = Vec::new();
    for (which, m, g) in &others {
        let key = members(m, g);
        if seen.contains(&key) {
            continue;
        }
        seen.push(key);
        alternatives.push(AlternativeMap {
            selection: *which,
            map: dense(m, g, &mut scratch)?,
        });
    }
    let mut group_maps = Vec::new();
    if opts.all_group_maps {
        for g in &groups {
            group_maps.push(dense(&maps, g, &mut scratch)?);
        }
    }
    lap(&mut info, "blend", &mut t);
    info.timings_s
        .push(("total".into(), t0.elapsed().as_secs_f64()));
    Ok(BimResult {
        map,
        selection,
        info,
        group_maps,
        alternatives,
    })
}

#[cfg(test)]
mod tests;
