//! Geodesic distances and map quality metrics (paper §7; DESIGN.md §2.10). (Issue 5.)
//!
//! A map `T : N -> M` is one [`SurfacePoint`] on the target M per source vertex of N (a vertex
//! map is the one-hot case). All distances are normalised by `sqrt(area)` of their own mesh
//! (`d_N / sqrt(area N)`, `d_M / sqrt(area M)`; Kim et al. 2011). The metrics of one map:
//! - [`GeodesicError`] against a [`GroundTruth`] (only when one is given): mean, median, max and the
//!   cumulative curve on `[0, 0.25]`, plus the "allowing flips" variant with a symmetric ground
//!   truth ([`error`]);
//! - [`Distortion`], `r(t) = max_{d_N(x,y) <= t} d_M(T x, T y)` (paper Eq. 10) on seeded sampled
//!   sources x ([`distortion`]);
//! - [`AreaRatio`] and [`EdgeStretch`] of the mapped triangles and edges ([`quality`]).
//!
//! Geodesics come from the heat method on a per-mesh cached factorisation ([`geodesic`],
//! [`GeodesicCache`]); the sources that a metric needs are solved, never all pairs.
//! Entry points: [`map_metrics`] for one map, [`maps_metrics`] for several maps of the same pair
//! (the pipeline's flow / initial / NN maps), sharing solvers and heat solves.

pub mod distortion;
pub mod error;
pub mod geodesic;
pub mod quality;

pub use distortion::Distortion;
pub use error::{ErrorSummary, GeodesicError};
pub use geodesic::{HeatGeodesics, HeatOptions, PointSource};
pub use quality::{AreaRatio, EdgeStretch};

use crate::cancel::CancelToken;
use crate::correspondence::GroundTruth;
use crate::mesh::{Mesh, MeshGeometry, SurfacePoint};
use serde::{Deserialize, Serialize};
use std::sync::{Arc, Mutex};

/// Why a metric could not be computed. Every variant names the element at fault.
#[derive(Debug, thiserror::Error)]
pub enum MetricsError {
    #[error("invalid mesh for metrics: {0}")]
    InvalidMesh(String),
    #[error("Cholesky factorisation of {matrix} failed: {reason}")]
    Factorisation {
        matrix: &'static str,
        reason: String,
    },
    #[error("invalid map: source vertex {index}: {reason}")]
    InvalidMap { index: usize, reason: String },
    #[error("invalid ground truth: entry {index}: {reason}")]
    InvalidGroundTruth { index: usize, reason: String },
    #[error(transparent)]
    Canceled(#[from] crate::cancel::Canceled),
}

/// Options of [`map_metrics`]; `Default` gives the values used by `match` and `eval`.
#[derive(Clone, Debug, PartialEq)]
pub struct MetricsOptions {
    /// At most this many ground-truth pairs are evaluated (a seeded subset without replacement,
    /// sorted); 0 means all of them. Each costs about one heat solve (~1.7 ms at 12.5k
    /// vertices), so the default keeps the metrics of a match cheap; the sampling error of the
    /// mean is ~std(e)/sqrt(500). `flowmatch eval` uses 2000 by default.
    pub max_error_points: usize,
    /// Number of sampled source vertices x of the distortion curve.
    pub distortion_sources: usize,
    /// The distortion curve is sampled at `t = k t_max / bins`, `k = 0..=bins`.
    pub distortion_t_max: f64,
    pub distortion_bins: usize,
    /// Seed of every sampling.
    pub seed: u64,
    pub heat: HeatOptions,
}

impl Default for MetricsOptions {
    fn default() -> Self {
        MetricsOptions {
            max_error_points: 500,
            distortion_sources: 32,
            distortion_t_max: 1.0,
            distortion_bins: 100,
            seed: 0x5eed_f10e,
            heat: HeatOptions::default(),
        }
    }
}

/// All metrics of one map (the `M` of `"metrics": {"flow": M, "initial": M, "nn": M}`).
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct MapMetrics {
    /// Absent without a ground truth.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub geodesic_error: Option<GeodesicError>,
    pub distortion: Distortion,
    pub area_ratio: AreaRatio,
    pub edge_stretch: EdgeStretch,
}

/// Heat-method solvers keyed by mesh content hash and heat options; shared by every map of a
/// pair and, in `eval`, across pairs. Holds at most `capacity` meshes (evicts the oldest).
pub struct GeodesicCache {
    inner: Mutex<Vec<(String, Arc<HeatGeodesics>)>>,
    capacity: usize,
}

impl Default for GeodesicCache {
    fn default() -> Self {
        GeodesicCache::new(4)
    }
}

impl GeodesicCache {
    pub fn new(capacity: usize) -> GeodesicCache {
        GeodesicCache {
            inner: Mutex::new(Vec::new()),
            capacity: capacity.max(2),
        }
    }

    /// The solver of `mesh`, built on first use.
    pub fn get(&self, mesh: &Mesh, opts: &HeatOptions) -> Result<Arc<HeatGeodesics>, MetricsError> {
        let key = format!(
            "{}:{}:{}:{}",
            mesh.content_hash(),
            opts.time_factor,
            opts.block,
            opts.chord_bound
        );
        if let Ok(g) = self.inner.lock()
            && let Some((_, s)) = g.iter().find(|(k, _)| *k == key)
        {
            return Ok(s.clone());
        }
        let solver = Arc::new(HeatGeodesics::new(mesh, opts)?);
        if let Ok(mut g) = self.inner.lock() {
            if g.len() >= self.capacity {
                g.remove(0);
            }
            g.push((key, solver.clone()));
        }
        Ok(solver)
    }
}

/// Check a map against the meshes: one point per source vertex, faces in range, finite
/// barycentric weights.
pub fn validate_map(
    source: &Mesh,
    target: &Mesh,
    map: &[SurfacePoint],
) -> Result<(), MetricsError> {
    if map.len() != source.n_vertices() {
        return Err(MetricsError::InvalidMap {
            index: map.len().min(source.n_vertices()),
            reason: format!(
                "the map has {} points for {} source vertices",
                map.len(),
                source.n_vertices()
            ),
        });
    }
    for (i, p) in map.iter().enumerate() {
        if p.face as usize >= target.n_faces() {
            return Err(MetricsError::InvalidMap {
                index: i,
                reason: format!("face {} out of range ({} faces)", p.face, target.n_faces()),
            });
        }
        if p.bary.iter().any(|w| !w.is_finite()) {
            return Err(MetricsError::InvalidMap {
                index: i,
                reason: "non-finite barycentric weight".into(),
            });
        }
    }
    Ok(())
}

/// One-hot surface points of a vertex map (`vertex[i]` is the target vertex of source vertex i);
/// [`crate::correspondence::vertex_map_points`] with the metrics' error.
pub fn vertex_map_points(target: &Mesh, vertex: &[u32]) -> Result<Vec<SurfacePoint>, MetricsError> {
    use crate::correspondence::VertexMapError as E;
    crate::correspondence::vertex_map_points(target, vertex).map_err(|e| match e {
        E::OutOfRange { index, vertex } => MetricsError::InvalidMap {
            index,
            reason: format!("target vertex {vertex} out of range"),
        },
        E::NoFace { index, vertex } => MetricsError::InvalidMap {
            index,
            reason: format!("target vertex {vertex} is in no face"),
        },
    })
}

/// All metrics of one map `T : source -> target`.
pub fn map_metrics(
    source: &MeshGeometry<'_>,
    target: &MeshGeometry<'_>,
    map: &[SurfacePoint],
    ground_truth: Option<&GroundTruth>,
    opts: &MetricsOptions,
    cancel: &CancelToken,
) -> Result<MapMetrics, MetricsError> {
    let cache = GeodesicCache::default();
    let mut v = maps_metrics(source, target, &[map], ground_truth, opts, &cache, cancel)?;
    v.pop()
        .ok_or_else(|| MetricsError::InvalidMesh("no map evaluated".into()))
}

/// The metrics of several maps of the same pair, in input order. Geodesic solvers come from
/// `cache`; the heat solves from ground-truth points and from distortion sources on N are done
/// once for all maps. Areas, normals and edges come from the meshes' geometry.
/// Geodesic errors of `maps` (source -> target surface points) against `gt`, at the
/// `opts.max_error_points` ground-truth pairs drawn with `opts.seed` ([`error::EvalPairs`]),
/// with the target's heat-method solver `target_geo`.
pub fn ground_truth_errors(
    source: &Mesh,
    target: &Mesh,
    target_geo: &HeatGeodesics,
    gt: &GroundTruth,
    maps: &[&[SurfacePoint]],
    opts: &MetricsOptions,
    cancel: &CancelToken,
) -> Result<Vec<GeodesicError>, MetricsError> {
    let pairs = error::EvalPairs::from_ground_truth(
        gt,
        source.n_vertices(),
        target.n_vertices(),
        opts.max_error_points,
        opts.seed,
    )?;
    error::geodesic_errors(target, target_geo, &pairs, maps, cancel)
}

pub fn maps_metrics(
    source_geometry: &MeshGeometry<'_>,
    target_geometry: &MeshGeometry<'_>,
    maps: &[&[SurfacePoint]],
    ground_truth: Option<&GroundTruth>,
    opts: &MetricsOptions,
    cache: &GeodesicCache,
    cancel: &CancelToken,
) -> Result<Vec<MapMetrics>, MetricsError> {
    let (source, target) = (source_geometry.mesh(), target_geometry.mesh());
    for m in maps {
        validate_map(source, target, m)?;
    }
    let target_geo = cache.get(target, &opts.heat)?;
    let source_geo = cache.get(source, &opts.heat)?;
    let errors = match ground_truth {
        Some(gt) => ground_truth_errors(source, target, &target_geo, gt, maps, opts, cancel)?
            .into_iter()
            .map(Some)
            .collect(),
        None => vec![None; maps.len()],
    };
    let dist = distortion::distortion_curves(
        source,
        target,
        &source_geo,
        &target_geo,
        maps,
        opts,
        cancel,
    )?;
    let mut out = Vec::with_capacity(maps.len());
    for ((m, e), d) in maps.iter().zip(errors).zip(dist) {
        let (area_ratio, edge_stretch) =
            quality::area_and_stretch(source_geometry, target_geometry, m);
        out.push(MapMetrics {
            geodesic_error: e,
            distortion: d,
            area_ratio,
            edge_stretch,
        });
    }
    Ok(out)
}

/// `k` distinct indices of `0..n`, sorted (all of them when `k == 0` or `k >= n`).
pub(crate) fn sample_indices(n: usize, k: usize, seed: u64) -> Vec<usize> {
    let mut idx: Vec<usize> = (0..n).collect();
    if k == 0 || k >= n {
        return idx;
    }
    let mut rng = crate::linalg::Rng::new(seed);
    for i in 0..k {
        let j = i + rng.below(n - i);
        idx.swap(i, j);
    }
    idx.truncate(k);
    idx.sort_unstable();
    idx
}

/// Fraction of `values` that are `<= t`, for each `t` of `thresholds` (`values` sorted).
pub(crate) fn cumulative(sorted: &[f64], thresholds: &[f64]) -> Vec<[f64; 2]> {
    let n = sorted.len().max(1) as f64;
    thresholds
        .iter()
        .map(|&t| [t, sorted.partition_point(|&e| e <= t) as f64 / n])
        .collect()
}

/// Linear-interpolated quantile of sorted values (`q` in [0, 1]).
pub(crate) fn quantile(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let x = q.clamp(0.0, 1.0) * (sorted.len() - 1) as f64;
    let lo = x.floor() as usize;
    let hi = x.ceil() as usize;
    let w = x - lo as f64;
    sorted[lo] * (1.0 - w) + sorted[hi] * w
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::generate;

    #[test]
    fn sampling_is_seeded_distinct_and_sorted() {
        let a = sample_indices(1000, 50, 7);
        assert_eq!(a, sample_indices(1000, 50, 7));
        assert_ne!(a, sample_indices(1000, 50, 8));
        assert_eq!(a.len(), 50);
        assert!(a.windows(2).all(|w| w[0] < w[1]));
        assert_eq!(sample_indices(10, 0, 1), (0..10).collect::<Vec<_>>());
    }

    #[test]
    fn quantiles_and_curves() {
        let v = [0.0, 1.0, 2.0, 3.0];
        assert_eq!(quantile(&v, 0.5), 1.5);
        assert_eq!(quantile(&v, 1.0), 3.0);
        let c = cumulative(&v, &[0.0, 1.5, 3.0]);
        assert_eq!(c, vec![[0.0, 0.25], [1.5, 0.5], [3.0, 1.0]]);
    }

    #[test]
    fn bad_maps_are_refused_with_the_index() {
        let m = generate::icosphere(1);
        let mut map =
            vertex_map_points(&m, &(0..m.n_vertices() as u32).collect::<Vec<_>>()).unwrap();
        map[5].face = 10_000;
        let e = validate_map(&m, &m, &map).unwrap_err();
        assert!(
            matches!(e, MetricsError::InvalidMap { index: 5, .. }),
            "{e}"
        );
        assert!(matches!(
            vertex_map_points(&m, &[0, 1, 99_999]),
            Err(MetricsError::InvalidMap { index: 2, .. })
        ));
        let short = &map[..3];
        assert!(validate_map(&m, &m, short).is_err());
    }
}
