//! Candidate conformal maps (NOTES-algorithms §1.3, §1.5): one Möbius transform per pairing of
//! an unordered triplet of source features with an ordered triplet of target features, in
//! BIM's canonical frame `m = T2^{-1} ∘ T1` (each triplet sent to the cube roots of unity), and
//! its confidence at the evenly spread source samples.
//!
//! Confidence from the conformal factors (no extra point location): with the flat area factors
//! `rho_X = dA_flat / dA_X`, the candidate scales area by `a = rho_1(p) |m'(z)|^2 / rho_2(m(z))`,
//! normalised by `Area(M1) / Area(M2)`, and `c = 2 / (a + 1/a)` (1 for an area-preserving map).
//! A sample whose image falls in a hole of the target's flat mesh gets `c = 0`.

use super::Shape;
use super::mobius::{Mobius, canonical_triplet};
use crate::cancel::{CancelToken, Canceled};
use rayon::prelude::*;

/// One candidate map: its Möbius transform (flat source -> flat target) and its three
/// generating correspondences (source feature index, target feature index).
#[derive(Clone, Debug)]
pub struct Candidate {
    pub mobius: Mobius,
    pub pairs: [(u16, u16); 3],
}

/// A candidate evaluated at the source samples.
#[derive(Clone, Debug)]
pub struct Evaluated {
    pub candidate: Candidate,
    /// Confidence per sample.
    pub conf: Vec<f64>,
    /// 3-D image on the target per sample.
    pub image: Vec<[f64; 3]>,
    pub mean_conf: f64,
}

/// All candidates (unordered source triplets x ordered target triplets), pruned to the
/// `max_count` whose triplets are closest to isometric: sum over the three feature pairs of
/// `|d_1(p_a, p_b) - d_2(q_a, q_b)|` plus over the three points of `|AGD_1(p) - AGD_2(q)|`
/// (geodesics in units of √Area). Departure from BIM's uniform random pruning, which at 10
/// features keeps too few correct triplets. Ties keep enumeration order; `seed` breaks nothing
/// (kept for reproducible tie-breaking if needed). Degenerate triplets are skipped.
pub fn generate(src: &Shape, tgt: &Shape, max_count: usize, seed: u64) -> Vec<Candidate> {
    let y = canonical_triplet();
    let (p1, p2) = (&src.features, &tgt.features);
    let mut src_t = Vec::new();
    for i in 0..p1.len() {
        for j in i + 1..p1.len() {
            for k in j + 1..p1.len() {
                let z = [i, j, k].map(|a| src.locator.vertex_position(p1[a]));
                if let Ok(m) = Mobius::exact_fit(z, y) {
                    src_t.push(([i, j, k], m));
                }
            }
        }
    }
    let mut tgt_t = Vec::new();
    for i in 0..p2.len() {
        for j in 0..p2.len() {
            for k in 0..p2.len() {
                if i == j || j == k || i == k {
                    continue;
                }
                let w = [i, j, k].map(|a| tgt.locator.vertex_position(p2[a]));
                if let Ok(m) = Mobius::exact_fit(w, y) {
                    tgt_t.push(([i, j, k], m.inverse()));
                }
            }
        }
    }
    let total = src_t.len() * tgt_t.len();
    let mut idx: Vec<usize> = (0..total).collect();
    if total > max_count {
        let cost = |k: usize| {
            let (s, _) = &src_t[k / tgt_t.len()];
            let (t, _) = &tgt_t[k % tgt_t.len()];
            let mut e = 0.0;
            for (a, b) in [(0, 1), (1, 2), (0, 2)] {
                e += (src.feature_dist[s[a]][s[b]] - tgt.feature_dist[t[a]][t[b]]).abs();
            }
            for a in 0..3 {
                e += (src.feature_agd[s[a]] - tgt.feature_agd[t[a]]).abs();
            }
            e
        };
        let costs: Vec<f64> = idx.iter().map(|&k| cost(k)).collect();
        idx.select_nth_unstable_by(max_count, |&a, &b| {
            costs[a].total_cmp(&costs[b]).then(a.cmp(&b))
        });
        idx.truncate(max_count);
        idx.sort_unstable();
        let _ = seed;
    }
    idx.into_iter()
        .map(|k| {
            let (s, t1) = &src_t[k / tgt_t.len()];
            let (t, t2inv) = &tgt_t[k % tgt_t.len()];
            Candidate {
                mobius: t2inv.compose(t1),
                pairs: [0, 1, 2].map(|c| (s[c] as u16, t[c] as u16)),
            }
        })
        .collect()
}

/// Evaluate every candidate at the source samples (parallel over candidates). Returns the
/// evaluations and the number of point-location fallbacks; `None` when canceled.
pub fn evaluate(
    src: &Shape,
    tgt: &Shape,
    samples: &[usize],
    cands: Vec<Candidate>,
    cancel: &CancelToken,
) -> Result<(Vec<Evaluated>, usize), Canceled> {
    let area_ratio = src.area / tgt.area;
    let out: Vec<(Evaluated, usize)> = cands
        .into_par_iter()
        .map(|cand| {
            let mut conf = Vec::with_capacity(samples.len());
            let mut image = Vec::with_capacity(samples.len());
            let mut fallbacks = 0;
            if cancel.is_canceled() {
                return (
                    Evaluated {
                        candidate: cand,
                        conf,
                        image,
                        mean_conf: 0.0,
                    },
                    0,
                );
            }
            for &s in samples {
                let z = src.locator.vertex_position(s);
                let loc = cand.mobius.apply(z).and_then(|w| tgt.locator.locate(w));
                match loc {
                    Some(l) => {
                        let p = l.point;
                        image.push(p.position(&tgt.mesh));
                        if l.snapped {
                            fallbacks += 1;
                            conf.push(0.0);
                            continue;
                        }
                        let f = tgt.mesh.faces[p.face as usize];
                        let lr2: f64 = (0..3)
                            .map(|c| p.bary[c] * tgt.flat.log_rho[f[c] as usize])
                            .sum();
                        let a = (src.flat.log_rho[s] - lr2).exp()
                            * cand.mobius.area_scale(z)
                            * area_ratio;
                        let c = if a.is_finite() && a > 0.0 {
                            2.0 / (a + 1.0 / a)
                        } else {
                            0.0
                        };
                        conf.push(c);
                    }
                    None => {
                        fallbacks += 1;
                        image.push([f64::NAN; 3]);
                        conf.push(0.0);
                    }
                }
            }
            let mean_conf = conf.iter().sum::<f64>() / samples.len().max(1) as f64;
            (
                Evaluated {
                    candidate: cand,
                    conf,
                    image,
                    mean_conf,
                },
                fallbacks,
            )
        })
        .collect();
    cancel.check()?;
    let fallbacks = out.iter().map(|o| o.1).sum();
    Ok((out.into_iter().map(|o| o.0).collect(), fallbacks))
}
