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

/// Points bucketed in a uniform grid over their bounding box: cell size `h` (the requested size,
/// grown by factors 1.5 until there are at most `8 n + 27` cells), `dims` cells per axis, cell
/// `(x, y, z)` at `(z dims[1] + y) dims[0] + x`; the points of cell `c` are
/// `items[start[c]..start[c + 1]]` (see [`bucket_by_cell`]).
struct Cells {
    lo: [f64; 3],
    h: f64,
    dims: [usize; 3],
    start: Vec<usize>,
    items: Vec<usize>,
}

impl Cells {
    fn new(points: &[[f64; 3]], h0: f64) -> Cells {
        let mut lo = [f64::INFINITY; 3];
        let mut hi = [f64::NEG_INFINITY; 3];
        for p in points {
            for d in 0..3 {
                lo[d] = lo[d].min(p[d]);
                hi[d] = hi[d].max(p[d]);
            }
        }
        // Cap the number of cells at ~8 per point.
        let mut h = h0;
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
                let c = [0, 1, 2].map(|d| Grid::coord(p[d], lo[d], h, dims[d]));
                (c[2] * dims[1] + c[1]) * dims[0] + c[0]
            })
            .collect();
        let (start, items) = bucket_by_cell(&cells, nc);
        Cells {
            lo,
            h,
            dims,
            start,
            items,
        }
    }
}

/// Uniform grid of cell size ~r/2: [`Grid::for_each_near`] visits the cells that intersect the
/// ball of radius r around p (a superset of the points within r, in cell order).
struct Grid {
    c: Cells,
    r: f64,
}

impl Grid {
    fn new(points: &[[f64; 3]], r: f64) -> Grid {
        Grid {
            c: Cells::new(points, 0.5 * r),
            r,
        }
    }

    /// Cell index of coordinate x along one axis (clamped to the grid).
    fn coord(x: f64, lo: f64, h: f64, dim: usize) -> usize {
        (((x - lo) / h).max(0.0) as usize).min(dim - 1)
    }

    /// Distance from x to the cell interval `[lo + c h, lo + (c + 1) h]` along one axis.
    fn gap(&self, x: f64, d: usize, c: usize) -> f64 {
        let a = self.c.lo[d] + c as f64 * self.c.h;
        (a - x).max(x - (a + self.c.h)).max(0.0)
    }

    fn for_each_near(&self, p: [f64; 3], mut f: impl FnMut(usize)) {
        let r2 = self.r * self.r;
        let reach = (self.r / self.c.h).ceil() as usize + 1;
        let c = [0, 1, 2].map(|d| Self::coord(p[d], self.c.lo[d], self.c.h, self.c.dims[d]));
        let range = |d: usize| c[d].saturating_sub(reach)..(c[d] + reach + 1).min(self.c.dims[d]);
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
                let x0 = Self::coord(p[0] - w, self.c.lo[0], self.c.h, self.c.dims[0]);
                let x1 = Self::coord(p[0] + w, self.c.lo[0], self.c.h, self.c.dims[0]);
                let row = (z * self.c.dims[1] + y) * self.c.dims[0];
                for &i in &self.c.items[self.c.start[row + x0]..self.c.start[row + x1 + 1]] {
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

/// The reference kernel's grid: cells of size ~r, [`RefGrid::for_each_near`] visits the 27 cells
/// around p's.
struct RefGrid {
    c: Cells,
}

impl RefGrid {
    fn new(points: &[[f64; 3]], r: f64) -> RefGrid {
        RefGrid {
            c: Cells::new(points, r),
        }
    }

    fn for_each_near(&self, p: [f64; 3], mut f: impl FnMut(usize)) {
        let c = [0, 1, 2].map(|d| {
            (((p[d] - self.c.lo[d]) / self.c.h).max(0.0) as usize).min(self.c.dims[d] - 1)
        });
        for z in c[2].saturating_sub(1)..(c[2] + 2).min(self.c.dims[2]) {
            for y in c[1].saturating_sub(1)..(c[1] + 2).min(self.c.dims[1]) {
                let row = (z * self.c.dims[1] + y) * self.c.dims[0];
                let x0 = c[0].saturating_sub(1);
                let x1 = (c[0] + 2).min(self.c.dims[0]);
                for &i in &self.c.items[self.c.start[row + x0]..self.c.start[row + x1]] {
                    f(i);
                }
            }
        }
    }
}

#[cfg(test)]
mod tests;
