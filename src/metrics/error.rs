//! Geodesic error against a ground truth (Kim, Lipman, Funkhouser 2011 protocol).
//!
//! Evaluation points are ground-truth pairs `(s_j, g_j)`: source vertex `s_j` corresponds to
//! target vertex `g_j` (identity: `g_j = s_j`; vertex map: `g_j = gt[s_j]`; `.vts` pairs as given,
//! repeated entries stay repeated). The error of a map T at point j is
//! `e_j = d_M(T(s_j), g_j) / sqrt(area M)`, with `d_M` the heat-method distance from `g_j`
//! evaluated at the surface point `T(s_j)` by barycentric interpolation (no vertex snapping).
//! With a symmetric ground truth `g'_j`, the "allowing flips" error is, per point,
//! `min(e_j, d_M(T(s_j), g'_j) / sqrt(area M))`.
//! Reported: mean, median, max and the cumulative curve `t -> #{j : e_j <= t} / P` at
//! `t = 0, 0.0025, ..., 0.25` (101 values). Unreachable points (other component) count as 1.

use super::geodesic::{HeatGeodesics, PointSource};
use super::{MetricsError, cumulative, quantile, sample_indices};
use crate::cancel::CancelToken;
use crate::correspondence::GroundTruth;
use crate::mesh::{Mesh, SurfacePoint};
use serde::{Deserialize, Serialize};
use std::collections::HashMap;

/// Thresholds of the cumulative curve: `0, 0.0025, ..., 0.25`.
pub fn error_thresholds() -> Vec<f64> {
    (0..=100).map(|k| 0.0025 * k as f64).collect()
}

/// Statistics of a set of normalised errors.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct ErrorSummary {
    pub mean: f64,
    pub median: f64,
    pub max: f64,
    /// `[t, fraction of points with e <= t]`, t = 0 ... 0.25 step 0.0025.
    pub curve: Vec<[f64; 2]>,
}

impl ErrorSummary {
    pub fn from_errors(errors: &[f64]) -> ErrorSummary {
        let mut s = errors.to_vec();
        s.sort_by(f64::total_cmp);
        let n = s.len().max(1) as f64;
        ErrorSummary {
            mean: s.iter().sum::<f64>() / n,
            median: quantile(&s, 0.5),
            max: s.last().copied().unwrap_or(f64::NAN),
            curve: cumulative(&s, &error_thresholds()),
        }
    }
}

/// The geodesic error of a map.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct GeodesicError {
    /// Number of evaluated ground-truth pairs.
    pub n_points: usize,
    /// Points whose ground-truth vertex is not reachable from the image (error set to 1).
    pub n_unreachable: usize,
    #[serde(flatten)]
    pub direct: ErrorSummary,
    /// Per point min(direct, symmetric) error; only with a symmetric ground truth.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub allowing_flips: Option<ErrorSummary>,
    /// Mean error against the symmetric ground truth alone (small when the map is a flip).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub symmetric_only_mean: Option<f64>,
    /// Per-point direct errors (not serialised; `eval` uses them).
    #[serde(skip)]
    pub per_point: Vec<f64>,
    /// Source vertex of each evaluated point (not serialised).
    #[serde(skip)]
    pub points: Vec<u32>,
}

/// The evaluated ground-truth pairs, all 0-based.
#[derive(Clone, Debug, PartialEq)]
pub struct EvalPairs {
    pub source: Vec<u32>,
    pub target: Vec<u32>,
    pub target_sym: Option<Vec<u32>>,
}

impl EvalPairs {
    /// Resolve a ground truth into pairs, checking every index, and keep a seeded subset of at
    /// most `max_points` (0 = all).
    pub fn from_ground_truth(
        gt: &GroundTruth,
        n_source: usize,
        n_target: usize,
        max_points: usize,
        seed: u64,
    ) -> Result<EvalPairs, MetricsError> {
        let bad = |index: usize, reason: String| MetricsError::InvalidGroundTruth { index, reason };
        let (source, target, target_sym): (Vec<u32>, Vec<u32>, Option<Vec<u32>>) = match gt {
            GroundTruth::Identity => {
                if n_source != n_target {
                    return Err(bad(
                        0,
                        format!(
                            "identity ground truth needs equal vertex counts ({n_source} vs {n_target})"
                        ),
                    ));
                }
                let v: Vec<u32> = (0..n_source as u32).collect();
                (v.clone(), v, None)
            }
            GroundTruth::VertexMap(m) => {
                if m.len() != n_source {
                    return Err(bad(
                        m.len().min(n_source),
                        format!("{} entries for {n_source} source vertices", m.len()),
                    ));
                }
                ((0..n_source as u32).collect(), m.clone(), None)
            }
            GroundTruth::Pairs {
                source,
                target,
                target_sym,
            } => {
                if source.len() != target.len() {
                    return Err(bad(
                        source.len().min(target.len()),
                        format!(
                            "{} source and {} target entries",
                            source.len(),
                            target.len()
                        ),
                    ));
                }
                if let Some(s) = target_sym
                    && s.len() != target.len()
                {
                    return Err(bad(
                        s.len().min(target.len()),
                        format!("{} symmetric entries for {} pairs", s.len(), target.len()),
                    ));
                }
                (source.clone(), target.clone(), target_sym.clone())
            }
        };
        for (j, &s) in source.iter().enumerate() {
            if s as usize >= n_source {
                return Err(bad(
                    j,
                    format!("source vertex {s} out of range ({n_source})"),
                ));
            }
        }
        for list in std::iter::once(&target).chain(target_sym.iter()) {
            for (j, &t) in list.iter().enumerate() {
                if t as usize >= n_target {
                    return Err(bad(
                        j,
                        format!("target vertex {t} out of range ({n_target})"),
                    ));
                }
            }
        }
        if source.is_empty() {
            return Err(bad(0, "no ground-truth pairs".into()));
        }
        let keep = sample_indices(source.len(), max_points, seed ^ 0xe77);
        let pick = |v: &[u32]| keep.iter().map(|&j| v[j]).collect::<Vec<u32>>();
        Ok(EvalPairs {
            source: pick(&source),
            target: pick(&target),
            target_sym: target_sym.as_deref().map(pick),
        })
    }
}

/// The geodesic errors of every map on the same evaluation points, sharing the heat solves
/// (one per distinct ground-truth target vertex, direct and symmetric).
pub fn geodesic_errors(
    target: &Mesh,
    target_geo: &HeatGeodesics,
    pairs: &EvalPairs,
    maps: &[&[SurfacePoint]],
    cancel: &CancelToken,
) -> Result<Vec<GeodesicError>, MetricsError> {
    let p = pairs.source.len();
    // Distinct sources and, for each, the (point, kind) entries it serves (kind 0 direct, 1 sym).
    let mut index: HashMap<u32, usize> = HashMap::new();
    let mut uses: Vec<Vec<(usize, u8)>> = Vec::new();
    let mut verts: Vec<u32> = Vec::new();
    let lists = std::iter::once(&pairs.target).chain(pairs.target_sym.iter());
    for (kind, list) in lists.enumerate() {
        for (j, &g) in list.iter().enumerate() {
            let k = *index.entry(g).or_insert_with(|| {
                verts.push(g);
                uses.push(Vec::new());
                verts.len() - 1
            });
            uses[k].push((j, kind as u8));
        }
    }
    let sources: Vec<PointSource> = verts.iter().map(|&v| PointSource::vertex(v)).collect();
    let images: Vec<Vec<PointSource>> = maps
        .iter()
        .map(|m| {
            pairs
                .source
                .iter()
                .map(|&s| PointSource::point(target, &m[s as usize]))
                .collect()
        })
        .collect();
    let scale = 1.0 / target.area().sqrt();
    let blocks = target_geo.for_each_block(&sources, cancel, |start, d| {
        let mut out = Vec::new();
        for c in 0..d.ncols() {
            let col = d.col(c);
            let col = col.try_as_col_major().map(|x| x.as_slice());
            let Some(col) = col else { continue };
            for &(j, kind) in &uses[start + c] {
                for (m, img) in images.iter().enumerate() {
                    out.push((m, kind, j, img[j].interpolate(col) * scale));
                }
            }
        }
        out
    })?;
    let nk = if pairs.target_sym.is_some() { 2 } else { 1 };
    let mut e = vec![vec![vec![f64::NAN; p]; nk]; maps.len()];
    for (m, kind, j, v) in blocks.into_iter().flatten() {
        e[m][kind as usize][j] = v;
    }
    Ok(e.into_iter()
        .map(|mut ek| {
            let mut unreachable = 0;
            for list in ek.iter_mut() {
                for x in list.iter_mut() {
                    if !x.is_finite() {
                        *x = 1.0;
                        unreachable += 1;
                    }
                }
            }
            let direct = &ek[0];
            let (allowing_flips, symmetric_only_mean) = match ek.get(1) {
                Some(sym) => {
                    let best: Vec<f64> = direct.iter().zip(sym).map(|(a, b)| a.min(*b)).collect();
                    (
                        Some(ErrorSummary::from_errors(&best)),
                        Some(sym.iter().sum::<f64>() / p.max(1) as f64),
                    )
                }
                None => (None, None),
            };
            GeodesicError {
                n_points: p,
                n_unreachable: unreachable,
                direct: ErrorSummary::from_errors(direct),
                allowing_flips,
                symmetric_only_mean,
                per_point: direct.clone(),
                points: pairs.source.clone(),
            }
        })
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::generate;
    use crate::metrics::geodesic::HeatOptions;
    use crate::metrics::vertex_map_points;

    #[test]
    fn ground_truth_map_has_zero_error_curve() {
        let m = generate::icosphere(3);
        let g = HeatGeodesics::new(&m, &HeatOptions::default()).unwrap();
        let id: Vec<u32> = (0..m.n_vertices() as u32).collect();
        let map = vertex_map_points(&m, &id).unwrap();
        let cancel = CancelToken::never();
        for gt in [GroundTruth::Identity, GroundTruth::VertexMap(id.clone())] {
            let pairs =
                EvalPairs::from_ground_truth(&gt, m.n_vertices(), m.n_vertices(), 0, 1).unwrap();
            let e = geodesic_errors(&m, &g, &pairs, &[&map], &cancel).unwrap();
            let e = &e[0];
            assert_eq!(e.n_points, m.n_vertices());
            assert!(e.direct.max < 1e-12, "max error {}", e.direct.max);
            assert!(e.direct.curve.iter().all(|&[_, f]| f == 1.0));
        }
    }

    #[test]
    fn antipodal_map_and_flips() {
        // T(x) = -x on the icosphere (which is centrally symmetric): the error of every point is
        // pi / sqrt(4 pi) against the identity; with the antipodal map as "symmetric" ground
        // truth the allowing-flips error vanishes.
        let m = generate::icosphere(3);
        let n = m.n_vertices();
        let anti: Vec<u32> = (0..n)
            .map(|i| {
                let p = m.vertices[i];
                (0..n)
                    .min_by(|&a, &b| {
                        let d = |v: usize| crate::mesh::norm(crate::mesh::add(m.vertices[v], p));
                        d(a).total_cmp(&d(b))
                    })
                    .unwrap() as u32
            })
            .collect();
        let g = HeatGeodesics::new(&m, &HeatOptions::default()).unwrap();
        let map = vertex_map_points(&m, &anti).unwrap();
        let ids: Vec<u32> = (0..n as u32).collect();
        let gt = GroundTruth::Pairs {
            source: ids.clone(),
            target: ids,
            target_sym: Some(anti.clone()),
        };
        let pairs = EvalPairs::from_ground_truth(&gt, n, n, 200, 3).unwrap();
        assert_eq!(pairs.source.len(), 200);
        let cancel = CancelToken::never();
        let e = &geodesic_errors(&m, &g, &pairs, &[&map], &cancel).unwrap()[0];
        let expect = std::f64::consts::PI / (m.area()).sqrt();
        assert!(
            (e.direct.mean - expect).abs() < 0.05 * expect,
            "{} vs {expect}",
            e.direct.mean
        );
        let flips = e.allowing_flips.as_ref().unwrap();
        assert!(flips.max < 1e-12);
        assert!(e.symmetric_only_mean.unwrap() < 1e-12);
    }

    #[test]
    fn bad_ground_truth_is_refused() {
        let r = EvalPairs::from_ground_truth(&GroundTruth::Identity, 10, 12, 0, 0);
        assert!(matches!(r, Err(MetricsError::InvalidGroundTruth { .. })));
        let r = EvalPairs::from_ground_truth(&GroundTruth::VertexMap(vec![0, 1, 20]), 3, 12, 0, 0);
        assert!(matches!(
            r,
            Err(MetricsError::InvalidGroundTruth { index: 2, .. })
        ));
        let gt = GroundTruth::Pairs {
            source: vec![0, 1],
            target: vec![0],
            target_sym: None,
        };
        assert!(EvalPairs::from_ground_truth(&gt, 3, 3, 0, 0).is_err());
    }
}
