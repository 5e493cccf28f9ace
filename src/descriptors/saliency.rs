//! Mesh saliency (Lee, Varshney, Jacobs, "Mesh Saliency", SIGGRAPH 2005) on plain arrays.
//!
//! For a per-vertex curvature map `C` (we pass the mean curvature) and a scale sigma, the
//! Gaussian-weighted average is
//! `G(C, sigma)(v) = sum_{x in N(v, 2 sigma)} C(x) e^{-|x-v|^2 / (2 sigma^2)} / sum_{...} e^{...}`,
//! with **Euclidean** neighbourhoods `N(v, r) = { x : |x - v| < r }` (not geodesic; found with a
//! uniform spatial grid). The saliency at scale sigma_i is `S_i = |G(C, sigma_i) - G(C, 2 sigma_i)|`.
//! Lee et al. use `sigma_i in {2, 3, 4, 5, 6} eps` with `eps = 0.3%` of the bounding-box diagonal.
//! Each `S_i` is rescaled to [0, 1], then multiplied by `(M_i - m_i)^2` where `M_i` (= 1) is its
//! maximum and `m_i` the mean of its local maxima (over 1-ring neighbours) other than the global
//! maximum; the final saliency is the sum of the weighted levels.

use rayon::prelude::*;

/// Per-level and combined saliency.
#[derive(Clone, Debug)]
pub struct Saliency {
    /// `S_i` rescaled to [0, 1], one vector (length n) per scale.
    pub levels: Vec<Vec<f64>>,
    /// `sum_i (M_i - m_i)^2 S_i` (length n).
    pub combined: Vec<f64>,
}

/// Saliency of `values` (length n) on the points `positions` at the scales `sigmas` (absolute
/// lengths). `neighbours[v]` lists the 1-ring of v (for the local maxima).
pub fn saliency(
    positions: &[[f64; 3]],
    values: &[f64],
    neighbours: &[Vec<u32>],
    sigmas: &[f64],
) -> Saliency {
    let n = positions.len();
    // Gaussians at sigma_i and 2 sigma_i; cut-off radius 2 * (2 sigma_i).
    let gs: Vec<f64> = sigmas
        .iter()
        .chain(sigmas.iter())
        .enumerate()
        .map(|(i, &s)| if i < sigmas.len() { s } else { 2.0 * s })
        .collect();
    let r_max = gs.iter().fold(0.0f64, |m, &s| m.max(2.0 * s));
    if n == 0 || sigmas.is_empty() || r_max.is_nan() || r_max <= 0.0 {
        return Saliency {
            levels: vec![vec![0.0; n]; sigmas.len()],
            combined: vec![0.0; n],
        };
    }
    let grid = Grid::new(positions, r_max);
    let inv2s2: Vec<f64> = gs.iter().map(|s| 1.0 / (2.0 * s * s)).collect();
    let cut2: Vec<f64> = gs.iter().map(|s| 4.0 * s * s).collect();
    let m = gs.len();
    let averages: Vec<Vec<f64>> = (0..n)
        .into_par_iter()
        .map(|v| {
            let p = positions[v];
            let mut num = vec![0.0; m];
            let mut den = vec![0.0; m];
            grid.for_each_near(p, |u| {
                let q = positions[u];
                let d2 = (q[0] - p[0]).powi(2) + (q[1] - p[1]).powi(2) + (q[2] - p[2]).powi(2);
                for s in 0..m {
                    if d2 < cut2[s] {
                        let w = (-d2 * inv2s2[s]).exp();
                        num[s] += w * values[u];
                        den[s] += w;
                    }
                }
            });
            (0..m)
                .map(|s| {
                    if den[s] > 0.0 {
                        num[s] / den[s]
                    } else {
                        values[v]
                    }
                })
                .collect()
        })
        .collect();
    let ns = sigmas.len();
    let mut levels = Vec::with_capacity(ns);
    let mut combined = vec![0.0; n];
    for i in 0..ns {
        let mut s: Vec<f64> = (0..n)
            .map(|v| (averages[v][i] - averages[v][i + ns]).abs())
            .collect();
        let (lo, hi) = s
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &x| {
                (a.min(x), b.max(x))
            });
        let range = hi - lo;
        for x in &mut s {
            *x = if range > 0.0 { (*x - lo) / range } else { 0.0 };
        }
        let gmax = (0..n).fold(0, |b, v| if s[v] > s[b] { v } else { b });
        let (mut sum, mut cnt) = (0.0, 0usize);
        for v in 0..n {
            if v != gmax
                && neighbours[v].iter().all(|&u| s[u as usize] <= s[v])
                && !neighbours[v].is_empty()
            {
                sum += s[v];
                cnt += 1;
            }
        }
        let mean_max = if cnt > 0 { sum / cnt as f64 } else { 0.0 };
        let w = (s[gmax] - mean_max).powi(2);
        for v in 0..n {
            combined[v] += w * s[v];
        }
        levels.push(s);
    }
    Saliency { levels, combined }
}

/// 1-ring vertex neighbours from faces (sorted, without duplicates).
pub fn vertex_neighbours(n: usize, faces: &[[u32; 3]]) -> Vec<Vec<u32>> {
    let mut nb = vec![Vec::new(); n];
    for f in faces {
        for c in 0..3 {
            nb[f[c] as usize].push(f[(c + 1) % 3]);
            nb[f[c] as usize].push(f[(c + 2) % 3]);
        }
    }
    for l in &mut nb {
        l.sort_unstable();
        l.dedup();
    }
    nb
}

/// Uniform grid with cell size >= r: all points within r of p are in the 27 cells around p's.
struct Grid {
    lo: [f64; 3],
    h: f64,
    dims: [usize; 3],
    start: Vec<usize>,
    items: Vec<usize>,
}

impl Grid {
    fn new(points: &[[f64; 3]], r: f64) -> Grid {
        let mut lo = [f64::INFINITY; 3];
        let mut hi = [f64::NEG_INFINITY; 3];
        for p in points {
            for d in 0..3 {
                lo[d] = lo[d].min(p[d]);
                hi[d] = hi[d].max(p[d]);
            }
        }
        // Cap the number of cells at ~8 per point.
        let mut h = r;
        let dims = loop {
            let dims = [0, 1, 2].map(|d| (((hi[d] - lo[d]) / h).floor() as usize + 1).max(1));
            if dims.iter().product::<usize>() <= 8 * points.len() + 27 {
                break dims;
            }
            h *= 1.5;
        };
        let cell_of = |p: &[f64; 3]| -> usize {
            let c = [0, 1, 2].map(|d| (((p[d] - lo[d]) / h) as usize).min(dims[d] - 1));
            (c[2] * dims[1] + c[1]) * dims[0] + c[0]
        };
        let nc = dims.iter().product::<usize>();
        let mut count = vec![0usize; nc + 1];
        let cells: Vec<usize> = points.iter().map(cell_of).collect();
        for &c in &cells {
            count[c + 1] += 1;
        }
        for c in 0..nc {
            count[c + 1] += count[c];
        }
        let mut fill = count.clone();
        let mut items = vec![0; points.len()];
        for (i, &c) in cells.iter().enumerate() {
            items[fill[c]] = i;
            fill[c] += 1;
        }
        Grid {
            lo,
            h,
            dims,
            start: count,
            items,
        }
    }

    fn for_each_near(&self, p: [f64; 3], mut f: impl FnMut(usize)) {
        let c = [0, 1, 2]
            .map(|d| (((p[d] - self.lo[d]) / self.h).max(0.0) as usize).min(self.dims[d] - 1));
        for z in c[2].saturating_sub(1)..(c[2] + 2).min(self.dims[2]) {
            for y in c[1].saturating_sub(1)..(c[1] + 2).min(self.dims[1]) {
                let row = (z * self.dims[1] + y) * self.dims[0];
                let x0 = c[0].saturating_sub(1);
                let x1 = (c[0] + 2).min(self.dims[0]);
                for &i in &self.items[self.start[row + x0]..self.start[row + x1]] {
                    f(i);
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn grid_finds_exactly_the_points_within_radius() {
        // Pseudo-random points; compare the grid's candidate set with brute force.
        let mut s = 12345u64;
        let mut rnd = || {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (s >> 11) as f64 / (1u64 << 53) as f64
        };
        let pts: Vec<[f64; 3]> = (0..500)
            .map(|_| [rnd(), 2.0 * rnd(), 0.5 * rnd()])
            .collect();
        let r = 0.15;
        let g = Grid::new(&pts, r);
        for (i, p) in pts.iter().enumerate().step_by(7) {
            let mut near = Vec::new();
            g.for_each_near(*p, |j| {
                let q = pts[j];
                if (0..3).map(|d| (q[d] - p[d]).powi(2)).sum::<f64>() < r * r {
                    near.push(j)
                }
            });
            near.sort_unstable();
            let brute: Vec<usize> = (0..pts.len())
                .filter(|&j| (0..3).map(|d| (pts[j][d] - p[d]).powi(2)).sum::<f64>() < r * r)
                .collect();
            assert_eq!(near, brute, "point {i}");
        }
    }

    #[test]
    fn constant_curvature_has_zero_saliency_and_a_bump_is_salient() {
        let m = crate::mesh::generate::icosphere(3);
        let nb = vertex_neighbours(m.n_vertices(), &m.faces);
        let flat = saliency(&m.vertices, &vec![1.0; m.n_vertices()], &nb, &[0.1, 0.2]);
        assert!(flat.combined.iter().all(|&x| x.abs() < 1e-12));
        // A curvature spike at vertex 0: the most salient vertex is vertex 0's neighbourhood.
        let mut c = vec![0.0; m.n_vertices()];
        c[0] = 1.0;
        let s = saliency(&m.vertices, &c, &nb, &[0.05, 0.08]);
        let best = (0..c.len()).fold(0, |b, v| if s.combined[v] > s.combined[b] { v } else { b });
        let d = crate::mesh::norm(crate::mesh::sub(m.vertices[best], m.vertices[0]));
        assert!(d < 0.2, "most salient vertex {best} at distance {d}");
    }
}
