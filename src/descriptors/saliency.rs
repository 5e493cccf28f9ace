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
//!
//! Implementation: the distinct Gaussians (`{2,3,4,5,6} u {4,6,8,10,12} eps` gives 8, not 10)
//! are evaluated once each; the neighbours of a vertex within the largest cut-off are sorted
//! into rings by the cut-offs, so the Gaussian of scale s runs over a prefix of the rings, with a
//! branch-free exponential ([`exp_neg2`], |error| < 4e-15 relative on its domain) that the
//! compiler vectorises. Results agree with the direct formula to ~1e-14 relative.
//!
//! **Flat levels.** A level whose range `max S_i - min S_i` is at most the caller's `noise`
//! (e.g. constant curvature over both neighbourhoods, where `S_i = 0` in exact arithmetic) is
//! returned as exactly zero instead of rounding noise stretched to [0, 1]; it then adds nothing
//! to the combined map. [`crate::descriptors::compute_descriptors`] passes
//! `noise = NOISE_REL * max(max |H|, sqrt(4 pi / area))` (the second term is the mean curvature
//! of the sphere of the same area, so that a curvature that is itself rounding noise, e.g. H on
//! a plane, also gives flat levels). Both kernels apply the same rule.
//!
//! Both kernels poll `cancel` once per vertex and return `Err(Canceled)` when it is raised.

use crate::cancel::{CancelToken, Canceled};
use rayon::prelude::*;

/// Relative size of a level's range, against the curvature scale, under which the level counts
/// as identically zero (see the module documentation).
pub const NOISE_REL: f64 = 1e-10;

/// Per-level and combined saliency.
#[derive(Clone, Debug)]
pub struct Saliency {
    /// `S_i` rescaled to [0, 1], one vector (length n) per scale.
    pub levels: Vec<Vec<f64>>,
    /// `sum_i (M_i - m_i)^2 S_i` (length n).
    pub combined: Vec<f64>,
}

/// `e^x` for `x` in `[-2, 0]` (the domain of the truncated Gaussians, `|x - v| < 2 sigma`):
/// degree-12 Taylor polynomial of `e^{x/8}` (remainder < 3e-18) squared three times. Branch-free
/// so that loops over it vectorise; relative error < 4e-15 on the domain (tested).
#[inline(always)]
pub fn exp_neg2(x: f64) -> f64 {
    const C: [f64; 13] = [
        1.0,
        1.0,
        1.0 / 2.0,
        1.0 / 6.0,
        1.0 / 24.0,
        1.0 / 120.0,
        1.0 / 720.0,
        1.0 / 5040.0,
        1.0 / 40320.0,
        1.0 / 362880.0,
        1.0 / 3628800.0,
        1.0 / 39916800.0,
        1.0 / 479001600.0,
    ];
    let y = x * 0.125;
    let mut p = C[12];
    for c in C[..12].iter().rev() {
        p = p * y + *c; // not mul_add: without target-feature fma that is a libm call
    }
    let p = p * p;
    let p = p * p;
    p * p
}

/// `(sum_i w_i v_i, sum_i w_i)` with `w_i = exp_neg2(-d2_i * c)`, 8 lanes of partial sums.
fn gaussian_sums(d2: &[f64], val: &[f64], c: f64) -> (f64, f64) {
    const L: usize = 8;
    let (mut num, mut den) = ([0.0f64; L], [0.0f64; L]);
    let mut dc = d2.chunks_exact(L);
    let mut vc = val.chunks_exact(L);
    for (d, v) in (&mut dc).zip(&mut vc) {
        for j in 0..L {
            let w = exp_neg2(-d[j] * c);
            num[j] += w * v[j];
            den[j] += w;
        }
    }
    let (mut n, mut s) = (num.iter().sum::<f64>(), den.iter().sum::<f64>());
    for (d, v) in dc.remainder().iter().zip(vc.remainder()) {
        let w = exp_neg2(-d * c);
        n += w * v;
        s += w;
    }
    (n, s)
}

/// Per-thread buffers: ring-bucketed squared distances and values, then their concatenation.
type Buffers = (Vec<Vec<f64>>, Vec<Vec<f64>>, Vec<f64>, Vec<f64>);

/// Saliency of `values` (length n) on the points `positions` at the scales `sigmas` (absolute
/// lengths). `neighbours[v]` lists the 1-ring of v (for the local maxima); levels whose range is
/// `<= noise` are zero (module documentation). `Err(Canceled)` when `cancel` was raised.
pub fn saliency(
    positions: &[[f64; 3]],
    values: &[f64],
    neighbours: &[Vec<u32>],
    sigmas: &[f64],
    noise: f64,
    cancel: &CancelToken,
) -> Result<Saliency, Canceled> {
    let n = positions.len();
    let ns = sigmas.len();
    // Distinct Gaussians (ascending) among sigma_i and 2 sigma_i; `slot[i]` / `slot[ns + i]` is
    // the index of sigma_i / 2 sigma_i among them.
    let mut gs: Vec<f64> = sigmas.iter().chain(sigmas).copied().collect();
    for g in gs[ns..].iter_mut() {
        *g *= 2.0;
    }
    let bad = gs.iter().any(|g| !(g.is_finite() && *g > 0.0));
    if n == 0 || ns == 0 || bad {
        return Ok(Saliency {
            levels: vec![vec![0.0; n]; ns],
            combined: vec![0.0; n],
        });
    }
    let mut uniq = gs.clone();
    uniq.sort_by(f64::total_cmp);
    uniq.dedup_by(|a, b| (*a - *b).abs() <= 1e-12 * b.abs());
    let slot: Vec<usize> = gs
        .iter()
        .map(|g| {
            uniq.iter()
                .position(|u| (u - g).abs() <= 1e-12 * u.abs())
                .unwrap_or(0)
        })
        .collect();
    let m = uniq.len();
    // Cut-off radius 2 g (Lee et al.), ascending with g.
    let cut2: Vec<f64> = uniq.iter().map(|s| 4.0 * s * s).collect();
    let inv2s2: Vec<f64> = uniq.iter().map(|s| 1.0 / (2.0 * s * s)).collect();
    let r_max = 2.0 * uniq[m - 1];
    let grid = Grid::new(positions, r_max);
    let averages: Vec<Vec<f64>> = (0..n)
        .into_par_iter()
        .map_init(
            || {
                (
                    vec![Vec::new(); m],
                    vec![Vec::new(); m],
                    Vec::new(),
                    Vec::new(),
                )
            },
            |bufs: &mut Buffers, v| {
                if cancel.is_canceled() {
                    return Vec::new();
                }
                let (rd2, rval, sd2, sval) = bufs;
                let p = positions[v];
                rd2.iter_mut().for_each(Vec::clear);
                rval.iter_mut().for_each(Vec::clear);
                // Rings by cut-off: ring r holds cut2[r-1] <= d2 < cut2[r].
                grid.for_each_near(p, |u| {
                    let q = positions[u];
                    let d2 = (q[0] - p[0]).powi(2) + (q[1] - p[1]).powi(2) + (q[2] - p[2]).powi(2);
                    if d2 < cut2[m - 1] {
                        let r = cut2[..m - 1]
                            .iter()
                            .map(|&c| usize::from(d2 >= c))
                            .sum::<usize>();
                        rd2[r].push(d2);
                        rval[r].push(values[u]);
                    }
                });
                sd2.clear();
                sval.clear();
                let mut start = vec![0usize; m + 1];
                for r in 0..m {
                    sd2.extend_from_slice(&rd2[r]);
                    sval.extend_from_slice(&rval[r]);
                    start[r + 1] = sd2.len();
                }
                (0..m)
                    .map(|s| {
                        let end = start[s + 1];
                        let (num, den) = gaussian_sums(&sd2[..end], &sval[..end], inv2s2[s]);
                        if den > 0.0 { num / den } else { values[v] }
                    })
                    .collect()
            },
        )
        .collect();
    cancel.check()?;
    Ok(finish(
        n,
        ns,
        |v, i| (averages[v][slot[i]] - averages[v][slot[ns + i]]).abs(),
        neighbours,
        noise,
    ))
}

/// Levels and combined map from the raw `S_i(v) = raw(v, i)`: each level rescaled to [0, 1]
/// (zero when its range is `<= noise`), then Lee et al.'s suppression ([`add_level`]).
fn finish(
    n: usize,
    ns: usize,
    raw: impl Fn(usize, usize) -> f64,
    neighbours: &[Vec<u32>],
    noise: f64,
) -> Saliency {
    let mut levels = Vec::with_capacity(ns);
    let mut combined = vec![0.0; n];
    for i in 0..ns {
        let mut s: Vec<f64> = (0..n).map(|v| raw(v, i)).collect();
        let (lo, hi) = s
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &x| {
                (a.min(x), b.max(x))
            });
        let range = hi - lo;
        let flat = !(range > 0.0 && range > noise);
        for x in &mut s {
            *x = if flat { 0.0 } else { (*x - lo) / range };
        }
        add_level(&s, neighbours, &mut combined);
        levels.push(s);
    }
    Saliency { levels, combined }
}

/// Counting sort of point indices by grid cell: `start` (nc + 1 offsets) and `items` such that
/// the points of cell c are `items[start[c]..start[c + 1]]`, in index order.
fn bucket_by_cell(cells: &[usize], nc: usize) -> (Vec<usize>, Vec<usize>) {
    let mut start = vec![0usize; nc + 1];
    for &c in cells {
        start[c + 1] += 1;
    }
    for c in 0..nc {
        start[c + 1] += start[c];
    }
    let mut fill = start.clone();
    let mut items = vec![0; cells.len()];
    for (i, &c) in cells.iter().enumerate() {
        items[fill[c]] = i;
        fill[c] += 1;
    }
    (start, items)
}

/// Values of a normalised level (in [0, 1]) closer than this are ties for the local maxima.
pub const TIE: f64 = 1e-12;

/// Lee et al.'s non-linear suppression: add the normalised level `s` to `combined`, weighted by
/// `(global max - mean of the other local maxima)^2` (local maxima over the 1-ring `neighbours`:
/// `s[v] >= s[u] - TIE` for every neighbour u, so that exact ties, e.g. between symmetric
/// vertices, are decided the same way whatever the rounding of the two values).
fn add_level(s: &[f64], neighbours: &[Vec<u32>], combined: &mut [f64]) {
    let n = s.len();
    let gmax = (0..n).fold(0, |b, v| if s[v] > s[b] { v } else { b });
    let (mut sum, mut cnt) = (0.0, 0usize);
    for v in 0..n {
        if v != gmax
            && neighbours[v].iter().all(|&u| s[u as usize] <= s[v] + TIE)
            && !neighbours[v].is_empty()
        {
            sum += s[v];
            cnt += 1;
        }
    }
    let mean_max = if cnt > 0 { sum / cnt as f64 } else { 0.0 };
    let w = (s[gmax] - mean_max).powi(2);
    for (c, x) in combined.iter_mut().zip(s) {
        *c += w * x;
    }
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

/// Uniform grid of cell size ~r/2: [`Grid::for_each_near`] visits the cells that intersect the
/// ball of radius r around p (a superset of the points within r, in cell order).
struct Grid {
    lo: [f64; 3],
    h: f64,
    r: f64,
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
        let mut h = 0.5 * r;
        let dims = loop {
            let dims = [0, 1, 2].map(|d| (((hi[d] - lo[d]) / h).floor() as usize + 1).max(1));
            if dims.iter().product::<usize>() <= 8 * points.len() + 27 {
                break dims;
            }
            h *= 1.5;
        };
        let nc = dims.iter().product::<usize>();
        let cells: Vec<usize> = points
            .iter()
            .map(|p| {
                let c = [0, 1, 2].map(|d| Self::coord(p[d], lo[d], h, dims[d]));
                (c[2] * dims[1] + c[1]) * dims[0] + c[0]
            })
            .collect();
        let (count, items) = bucket_by_cell(&cells, nc);
        Grid {
            lo,
            h,
            r,
            dims,
            start: count,
            items,
        }
    }

    /// Cell index of coordinate x along one axis (clamped to the grid).
    fn coord(x: f64, lo: f64, h: f64, dim: usize) -> usize {
        (((x - lo) / h).max(0.0) as usize).min(dim - 1)
    }

    /// Distance from x to the cell interval `[lo + c h, lo + (c + 1) h]` along one axis.
    fn gap(&self, x: f64, d: usize, c: usize) -> f64 {
        let a = self.lo[d] + c as f64 * self.h;
        (a - x).max(x - (a + self.h)).max(0.0)
    }

    fn for_each_near(&self, p: [f64; 3], mut f: impl FnMut(usize)) {
        let r2 = self.r * self.r;
        let reach = (self.r / self.h).ceil() as usize + 1;
        let c = [0, 1, 2].map(|d| Self::coord(p[d], self.lo[d], self.h, self.dims[d]));
        let range = |d: usize| c[d].saturating_sub(reach)..(c[d] + reach + 1).min(self.dims[d]);
        for z in range(2) {
            let gz = self.gap(p[2], 2, z);
            if gz * gz >= r2 {
                continue;
            }
            for y in range(1) {
                let gy = self.gap(p[1], 1, y);
                let rest = r2 - gz * gz - gy * gy;
                if rest <= 0.0 {
                    continue;
                }
                // Cells along x that meet the disc of radius sqrt(rest) around p[0].
                let w = rest.sqrt();
                let x0 = Self::coord(p[0] - w, self.lo[0], self.h, self.dims[0]);
                let x1 = Self::coord(p[0] + w, self.lo[0], self.h, self.dims[0]);
                let row = (z * self.dims[1] + y) * self.dims[0];
                for &i in &self.items[self.start[row + x0]..self.start[row + x1 + 1]] {
                    f(i);
                }
            }
        }
    }
}

/// The reference kernel (the session-1 kernel, selected by
/// `DescriptorOptions::fast_saliency = false`): one libm exponential per (neighbour, Gaussian)
/// for all 10 Gaussians, in the order of a 27-cell grid (cell size = the largest cut-off). Same
/// definition and arguments as [`saliency`], about 10x slower; the two agree to ~1e-12 (tested).
/// Since session 3 it applies the same flat-level rule (it used to stretch rounding noise of
/// identically-zero levels to [0, 1]).
pub fn saliency_reference(
    positions: &[[f64; 3]],
    values: &[f64],
    neighbours: &[Vec<u32>],
    sigmas: &[f64],
    noise: f64,
    cancel: &CancelToken,
) -> Result<Saliency, Canceled> {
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
        return Ok(Saliency {
            levels: vec![vec![0.0; n]; sigmas.len()],
            combined: vec![0.0; n],
        });
    }
    let grid = RefGrid::new(positions, r_max);
    let inv2s2: Vec<f64> = gs.iter().map(|s| 1.0 / (2.0 * s * s)).collect();
    let cut2: Vec<f64> = gs.iter().map(|s| 4.0 * s * s).collect();
    let m = gs.len();
    let averages: Vec<Vec<f64>> = (0..n)
        .into_par_iter()
        .map(|v| {
            if cancel.is_canceled() {
                return Vec::new();
            }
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
    cancel.check()?;
    let ns = sigmas.len();
    Ok(finish(
        n,
        ns,
        |v, i| (averages[v][i] - averages[v][i + ns]).abs(),
        neighbours,
        noise,
    ))
}

struct RefGrid {
    lo: [f64; 3],
    h: f64,
    dims: [usize; 3],
    start: Vec<usize>,
    items: Vec<usize>,
}

impl RefGrid {
    fn new(points: &[[f64; 3]], r: f64) -> RefGrid {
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
        let cells: Vec<usize> = points.iter().map(cell_of).collect();
        let (count, items) = bucket_by_cell(&cells, nc);
        RefGrid {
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
        let mut rng = crate::linalg::Rng::lcg(12345);
        let mut rnd = || rng.uniform();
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
    fn exp_neg2_matches_libm_on_its_domain() {
        let mut worst = 0.0f64;
        for i in 0..=20000 {
            let x = -2.0 * i as f64 / 20000.0;
            let r = (exp_neg2(x) - x.exp()).abs() / x.exp();
            worst = worst.max(r);
        }
        assert!(worst < 4e-15, "worst relative error {worst}");
    }

    /// Lee et al.'s formula evaluated directly: all pairs, libm exp, one Gaussian per
    /// (level, fine/coarse), in vertex order.
    fn reference_averages(pos: &[[f64; 3]], val: &[f64], g: f64) -> Vec<f64> {
        (0..pos.len())
            .map(|v| {
                let (mut num, mut den) = (0.0, 0.0);
                for u in 0..pos.len() {
                    let d2: f64 = (0..3).map(|d| (pos[u][d] - pos[v][d]).powi(2)).sum();
                    if d2 < 4.0 * g * g {
                        let w = (-d2 / (2.0 * g * g)).exp();
                        num += w * val[u];
                        den += w;
                    }
                }
                num / den
            })
            .collect()
    }

    /// `|G(σ) - G(2σ)|` per vertex by the direct formula (one saliency level before scaling).
    fn raw_level(vertices: &[[f64; 3]], values: &[f64], sigma: f64) -> Vec<f64> {
        let fine = reference_averages(vertices, values, sigma);
        let coarse = reference_averages(vertices, values, 2.0 * sigma);
        fine.iter()
            .zip(&coarse)
            .map(|(a, b)| (a - b).abs())
            .collect()
    }

    #[test]
    fn saliency_levels_match_the_direct_formula() {
        // Jittered capsule (no symmetry, so no ties among local maxima) with a bumpy "curvature".
        let mut m = crate::mesh::generate::capsule(0.3, 1.0, 16, 16, 5);
        for (i, p) in m.vertices.iter_mut().enumerate() {
            let t = i as f64;
            p[0] += 0.004 * (1.7 * t).sin();
            p[1] += 0.004 * (2.3 * t).cos();
            p[2] += 0.004 * (0.9 * t).sin();
        }
        let val: Vec<f64> = m
            .vertices
            .iter()
            .map(|p| (3.0 * p[0]).sin() + p[1] * p[2] + 0.3 * (7.0 * p[2]).cos())
            .collect();
        let nb = vertex_neighbours(m.n_vertices(), &m.faces);
        // Scales where sigma_i and 2 sigma_j coincide (0.1 = 2 x 0.05), as in the default.
        let sigmas = [0.05, 0.075, 0.1];
        let go = CancelToken::never();
        let s = saliency(&m.vertices, &val, &nb, &sigmas, 1e-10, &go).unwrap();
        for (i, &sg) in sigmas.iter().enumerate() {
            let raw = raw_level(&m.vertices, &val, sg);
            let lo = raw.iter().copied().fold(f64::INFINITY, f64::min);
            let hi = raw.iter().copied().fold(f64::NEG_INFINITY, f64::max);
            for (v, r) in raw.iter().enumerate() {
                let want = (r - lo) / (hi - lo);
                assert!(
                    (s.levels[i][v] - want).abs() < 1e-12,
                    "level {i} vertex {v}: {} vs {want}",
                    s.levels[i][v]
                );
            }
        }
        assert!(s.combined.iter().all(|x| x.is_finite()));
        assert!(s.combined.iter().any(|&x| x > 0.0));
        // The reference kernel gives the same saliency (no degenerate level here).
        let r = saliency_reference(&m.vertices, &val, &nb, &sigmas, 1e-10, &go).unwrap();
        for (a, b) in s.levels.iter().flatten().zip(r.levels.iter().flatten()) {
            assert!((a - b).abs() < 1e-12);
        }
        for (a, b) in s.combined.iter().zip(&r.combined) {
            assert!((a - b).abs() < 1e-9 * (1.0 + b.abs()));
        }
    }

    #[test]
    fn constant_curvature_has_zero_saliency_and_a_bump_is_salient() {
        let m = crate::mesh::generate::icosphere(3);
        let nb = vertex_neighbours(m.n_vertices(), &m.faces);
        let go = CancelToken::never();
        let ones = vec![1.0; m.n_vertices()];
        for kernel in [saliency, saliency_reference] {
            let flat = kernel(&m.vertices, &ones, &nb, &[0.1, 0.2], 1e-10, &go).unwrap();
            assert!(flat.levels.iter().flatten().all(|&x| x == 0.0));
            assert!(flat.combined.iter().all(|&x| x == 0.0));
        }
        // A curvature spike at vertex 0: the most salient vertex is vertex 0's neighbourhood.
        let mut c = vec![0.0; m.n_vertices()];
        c[0] = 1.0;
        let s = saliency(&m.vertices, &c, &nb, &[0.05, 0.08], 1e-10, &go).unwrap();
        let best = (0..c.len()).fold(0, |b, v| if s.combined[v] > s.combined[b] { v } else { b });
        let d = crate::mesh::norm(crate::mesh::sub(m.vertices[best], m.vertices[0]));
        assert!(d < 0.2, "most salient vertex {best} at distance {d}");
    }

    #[test]
    fn identically_zero_levels_are_zero_in_both_kernels() {
        // The straight symmetric capsule of the service tests: on its cylinder the mean
        // curvature is constant, and at the fine scales both neighbourhoods of every vertex see
        // one constant value (or the vertex alone), so some levels are zero in exact arithmetic.
        let m = crate::mesh::generate::capsule(0.25, 0.75, 12, 6, 3);
        let h = crate::descriptors::curvature::mean_curvature(&m.vertices, &m.faces);
        let nb = vertex_neighbours(m.n_vertices(), &m.faces);
        let diag = crate::descriptors::diameter(&m.vertices);
        let sigmas: Vec<f64> = [2.0, 3.0, 4.0, 5.0, 6.0].map(|s| s * 0.003 * diag).to_vec();
        let scale = h.iter().fold(0.0f64, |a, x| a.max(x.abs()));
        let noise = NOISE_REL * scale;
        let go = CancelToken::never();
        let fast = saliency(&m.vertices, &h, &nb, &sigmas, noise, &go).unwrap();
        let refk = saliency_reference(&m.vertices, &h, &nb, &sigmas, noise, &go).unwrap();
        let (mut n_flat, mut n_live) = (0, 0);
        for (i, &sg) in sigmas.iter().enumerate() {
            let raw = raw_level(&m.vertices, &h, sg);
            let lo = raw.iter().copied().fold(f64::INFINITY, f64::min);
            let hi = raw.iter().copied().fold(f64::NEG_INFINITY, f64::max);
            if hi - lo <= 1e-12 * scale {
                // Rounding noise in the direct formula: both kernels return exact zeros.
                n_flat += 1;
                assert!(fast.levels[i].iter().all(|&x| x == 0.0), "fast level {i}");
                assert!(
                    refk.levels[i].iter().all(|&x| x == 0.0),
                    "reference level {i}"
                );
            } else {
                n_live += 1;
                for (v, r) in raw.iter().enumerate() {
                    let want = (r - lo) / (hi - lo);
                    assert!(
                        (fast.levels[i][v] - want).abs() < 1e-9,
                        "level {i} vertex {v}"
                    );
                    assert!(
                        (refk.levels[i][v] - want).abs() < 1e-9,
                        "level {i} vertex {v}"
                    );
                }
            }
        }
        assert!(n_flat >= 1 && n_live >= 1, "flat {n_flat}, live {n_live}");
        for (a, b) in fast.combined.iter().zip(&refk.combined) {
            assert!(a.is_finite() && (a - b).abs() < 1e-9 * (1.0 + b.abs()));
        }
        // Without the rule, the flat levels would be rounding noise stretched to [0, 1].
        let raw_noise = saliency_reference(&m.vertices, &h, &nb, &sigmas, 0.0, &go).unwrap();
        let stretched = (0..sigmas.len())
            .filter(|&i| fast.levels[i].iter().all(|&x| x == 0.0))
            .any(|i| raw_noise.levels[i].iter().any(|&x| x > 0.5));
        assert!(
            stretched,
            "the capsule has no noise-only level: the test checks nothing"
        );
    }

    #[test]
    fn a_raised_cancel_flag_stops_both_kernels() {
        let m = crate::mesh::generate::icosphere(2);
        let nb = vertex_neighbours(m.n_vertices(), &m.faces);
        let val: Vec<f64> = m.vertices.iter().map(|p| p[0]).collect();
        let stop = CancelToken::new();
        stop.cancel();
        assert_eq!(
            saliency(&m.vertices, &val, &nb, &[0.1], 0.0, &stop).err(),
            Some(Canceled)
        );
        assert_eq!(
            saliency_reference(&m.vertices, &val, &nb, &[0.1], 0.0, &stop).err(),
            Some(Canceled)
        );
    }
}
