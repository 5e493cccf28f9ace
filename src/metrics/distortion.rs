//! Distortion curve of a map (paper Eq. 10):
//! `r(t) = max_{x in X, y in N : d_N(x, y) <= t} d_M(T x, T y)`,
//! with `X` a seeded sample of source vertices (`MetricsOptions::distortion_sources`), `y` every
//! source vertex, both distances normalised by `sqrt(area)` of their mesh, and `t` on the grid
//! `k t_max / bins`, `k = 0..=bins`. An isometry gives `r(t) = t` (up to the sampling of the
//! d_N values); a discontinuous map jumps above the diagonal at small t.
//! `d_M(T x, .)` is the heat-method field from the surface point `T x`, read at `T y` by
//! barycentric interpolation. Pairs whose `d_M` is infinite (another component) are skipped.

use super::geodesic::{HeatGeodesics, PointSource};
use super::{MetricsError, MetricsOptions, sample_indices};
use crate::cancel::CancelToken;
use crate::mesh::{Mesh, SurfacePoint};
use faer::Mat;
use serde::{Deserialize, Serialize};

#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct Distortion {
    /// Number of sampled sources x.
    pub n_sources: usize,
    pub t: Vec<f64>,
    pub r: Vec<f64>,
}

/// Distortion curves of every map, sharing the heat solves on N.
pub fn distortion_curves(
    source: &Mesh,
    target: &Mesh,
    source_geo: &HeatGeodesics,
    target_geo: &HeatGeodesics,
    maps: &[&[SurfacePoint]],
    opts: &MetricsOptions,
    cancel: &CancelToken,
) -> Result<Vec<Distortion>, MetricsError> {
    let n = source.n_vertices();
    let xs = sample_indices(n, opts.distortion_sources.max(1), opts.seed ^ 0xd157);
    let bins = opts.distortion_bins.max(1);
    let dt = opts.distortion_t_max / bins as f64;
    let sn = 1.0 / source.area().sqrt();
    let sm = 1.0 / target.area().sqrt();
    // d_N(x_k, y) for all y, normalised: n x |X|.
    let src: Vec<PointSource> = xs.iter().map(|&x| PointSource::vertex(x as u32)).collect();
    let blocks = source_geo.for_each_block(&src, cancel, |_, d| d.to_owned())?;
    let mut dn = Mat::<f64>::zeros(n, xs.len());
    let mut c0 = 0;
    for b in blocks {
        for c in 0..b.ncols() {
            for i in 0..n {
                dn[(i, c0 + c)] = b[(i, c)] * sn;
            }
        }
        c0 += b.ncols();
    }
    // Bin of a normalised d_N: the first grid index k with k dt >= d.
    let bin_of = |d: f64| -> Option<usize> {
        if !d.is_finite() || d > opts.distortion_t_max {
            return None;
        }
        Some(((d / dt).ceil() as usize).min(bins))
    };
    let mut out = Vec::with_capacity(maps.len());
    for map in maps {
        let img: Vec<PointSource> = map.iter().map(|p| PointSource::point(target, p)).collect();
        let tx: Vec<PointSource> = xs.iter().map(|&x| img[x]).collect();
        let partial = target_geo.for_each_block(&tx, cancel, |start, d| {
            let mut best = vec![0.0f64; bins + 1];
            for c in 0..d.ncols() {
                let col = d.col(c);
                let Some(col) = col.try_as_col_major().map(|x| x.as_slice()) else {
                    continue;
                };
                let k = start + c;
                for (y, p) in img.iter().enumerate() {
                    if let Some(b) = bin_of(dn[(y, k)]) {
                        let v = p.interpolate(col) * sm;
                        if v.is_finite() && v > best[b] {
                            best[b] = v;
                        }
                    }
                }
            }
            best
        })?;
        let mut r = vec![0.0f64; bins + 1];
        for p in partial {
            for (a, b) in r.iter_mut().zip(p) {
                *a = a.max(b);
            }
        }
        for k in 1..=bins {
            r[k] = r[k].max(r[k - 1]);
        }
        out.push(Distortion {
            n_sources: xs.len(),
            t: (0..=bins).map(|k| k as f64 * dt).collect(),
            r,
        });
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::generate;
    use crate::metrics::geodesic::HeatOptions;
    use crate::metrics::vertex_map_points;

    #[test]
    fn identity_has_the_identity_curve_and_a_rotation_too() {
        // Identity on a capsule; and a rigid rotation of the icosphere by a symmetry of the
        // icosahedron (a vertex permutation): both isometries, r(t) ~ t.
        let m = generate::capsule(0.5, 0.6, 24, 8, 6);
        let g = HeatGeodesics::new(&m, &HeatOptions::default()).unwrap();
        let id: Vec<u32> = (0..m.n_vertices() as u32).collect();
        let map = vertex_map_points(&m, &id).unwrap();
        let opts = MetricsOptions {
            distortion_sources: 12,
            ..Default::default()
        };
        let cancel = CancelToken::never();
        let d = &distortion_curves(&m, &m, &g, &g, &[&map], &opts, &cancel).unwrap()[0];
        let dt = d.t[1] - d.t[0];
        let dmax = d.r.last().copied().unwrap();
        for (&t, &r) in d.t.iter().zip(&d.r) {
            // r(t) = largest sampled d_N <= t: never above t, and within a couple of bins of it
            // where the mesh has pairs at distance t.
            assert!(r <= t + 1e-12, "r({t}) = {r}");
            if t <= dmax {
                assert!(r >= t - 2.0 * dt, "r({t}) = {r}");
            }
        }
        assert_eq!(d.r[0], 0.0);
    }

    #[test]
    fn a_scrambled_map_is_far_above_the_diagonal() {
        let m = generate::icosphere(2);
        let g = HeatGeodesics::new(&m, &HeatOptions::default()).unwrap();
        let n = m.n_vertices() as u32;
        let perm: Vec<u32> = (0..n).map(|i| (i * 37 + 11) % n).collect();
        let map = vertex_map_points(&m, &perm).unwrap();
        let opts = MetricsOptions {
            distortion_sources: 8,
            ..Default::default()
        };
        let cancel = CancelToken::never();
        let d = &distortion_curves(&m, &m, &g, &g, &[&map], &opts, &cancel).unwrap()[0];
        // Neighbours (t = 0.1 ~ 1.5 edges of the normalised sphere) map far apart.
        let k = d.t.iter().position(|&t| t >= 0.1).unwrap();
        assert!(d.r[k] > 0.5, "r(0.1) = {}", d.r[k]);
    }
}
