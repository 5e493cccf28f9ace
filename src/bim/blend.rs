//! Consistent map selection and blending (NOTES-algorithms §1.6, §1.7).
//!
//! - Blending matrix `B_ij = Σ_s c_i(s) c_j(s) exp(-|m_i(s) - m_j(s)| / (σ² √Area(M2)))` over
//!   the source samples (σ² = 0.25). Departure: the distance between the two images is the 3-D
//!   chord on the target instead of a geodesic (equal for nearby images, which dominate the
//!   sum), and B is dense over the best-scored candidates instead of sparsified by shared
//!   correspondences.
//! - Groups of mutually compatible maps from the top eigenvectors (eigenvalue >= 0.75 λ_max),
//!   entries >= 0.25 max joined, new groups seeded at >= 0.75 max.
//! - Per group, `b_i(s) = c_i(s) / Σ_j c_j(s)` at the samples, extended to every vertex by
//!   normalised Gaussian averaging (σ = 0.1 √Area on geodesic distance); per vertex, weights
//!   below `1/K` are dropped, the Euclidean weighted mean of the images is projected to the
//!   closest point of the target (local search from the nearest image's face).

use super::Shape;
use super::candidates::Evaluated;
use crate::mesh::{
    Mesh, SurfacePoint, Topology, add, closest_on_triangle, cross, dot, norm, scale, sub,
};
use faer::{Mat, Side};
use rayon::prelude::*;

/// `B` (m x m, symmetric, non-negative) for the given evaluated candidates.
pub fn blending_matrix(maps: &[&Evaluated], sigma2: f64, target_area: f64) -> Mat<f64> {
    let m = maps.len();
    let scale_d = 1.0 / (sigma2 * target_area.sqrt());
    let rows: Vec<Vec<f64>> = (0..m)
        .into_par_iter()
        .map(|i| {
            let mut row = vec![0.0; m];
            for (j, r) in row.iter_mut().enumerate().skip(i) {
                let (a, b) = (maps[i], maps[j]);
                let mut s = 0.0;
                for k in 0..a.conf.len() {
                    let w = a.conf[k] * b.conf[k];
                    if w > 0.0 {
                        let d = norm(sub(a.image[k], b.image[k]));
                        if d.is_finite() {
                            s += w * (-d * scale_d).exp();
                        }
                    }
                }
                *r = s;
            }
            row
        })
        .collect();
    Mat::from_fn(m, m, |i, j| if j >= i { rows[i][j] } else { rows[j][i] })
}

/// A group: candidate indices and the union of their correspondences.
type Group = (Vec<usize>, Vec<(u16, u16)>);

/// Compatible groups of candidate indices (into `maps`) from the top eigenvectors of `B`.
pub fn compatible_groups(
    b: &Mat<f64>,
    maps: &[&Evaluated],
    eigen_ratio: f64,
    entry_frac: f64,
    seed_frac: f64,
    max_eigvecs: usize,
) -> Vec<Vec<usize>> {
    let m = b.nrows();
    if m == 0 {
        return Vec::new();
    }
    let Ok(evd) = b.self_adjoint_eigen(Side::Lower) else {
        return vec![vec![0]];
    };
    let vals: Vec<f64> = (0..m).map(|i| evd.S()[i]).collect();
    let lmax = vals[m - 1];
    let mut groups: Vec<Group> = Vec::new();
    for k in (0..m).rev().take(max_eigvecs.max(1)) {
        if vals[k] < eigen_ratio * lmax || vals[k] <= 0.0 {
            break;
        }
        let v: Vec<f64> = (0..m).map(|i| evd.U()[(i, k)].abs()).collect();
        let mut order: Vec<usize> = (0..m).collect();
        order.sort_by(|&a, &b| v[b].total_cmp(&v[a]));
        let vmax = v[order[0]];
        let mut local: Vec<Group> = Vec::new();
        for &i in &order {
            if v[i] < entry_frac * vmax {
                break;
            }
            let pairs = maps[i].candidate.pairs;
            let compatible = |corr: &Vec<(u16, u16)>| {
                pairs
                    .iter()
                    .all(|&(p, q)| corr.iter().all(|&(p2, q2)| (p == p2) == (q == q2)))
            };
            if let Some(g) = local.iter_mut().find(|g| compatible(&g.1)) {
                g.0.push(i);
                for pq in pairs {
                    if !g.1.contains(&pq) {
                        g.1.push(pq);
                    }
                }
            } else if v[i] >= seed_frac * vmax {
                local.push((vec![i], pairs.to_vec()));
            }
        }
        for mut g in local {
            g.1.sort_unstable();
            if !groups.iter().any(|h| h.1 == g.1) {
                groups.push(g);
            }
        }
    }
    groups.into_iter().map(|g| g.0).collect()
}

/// Gaussian splats of the source samples: for every vertex, `(sample index, weight)` with
/// weights summing to 1.
pub fn sample_splats(
    src: &Shape,
    samples: &[usize],
    cover_radius: f64,
    sigma: f64,
) -> Vec<Vec<(u32, f64)>> {
    let n = src.mesh.n_vertices();
    let sqrt_a = src.area.sqrt();
    let radius = (3.0 * (src.area / (std::f64::consts::PI * samples.len() as f64)).sqrt())
        .max(1.05 * cover_radius);
    let balls: Vec<Vec<(u32, f64)>> = samples
        .par_iter()
        .map_init(
            || vec![f64::INFINITY; n],
            |scratch, &s| src.graph.ball(s, radius, scratch),
        )
        .collect();
    let mut per_vertex: Vec<Vec<(u32, f64)>> = vec![Vec::new(); n];
    for (k, ball) in balls.iter().enumerate() {
        for &(v, d) in ball {
            let x = d / (sqrt_a * sigma);
            per_vertex[v as usize].push((k as u32, (-x * x).exp()));
        }
    }
    for row in per_vertex.iter_mut() {
        let s: f64 = row.iter().map(|r| r.1).sum();
        if s > 0.0 {
            for r in row.iter_mut() {
                r.1 /= s;
            }
        }
    }
    per_vertex
}

/// Local closest-point search on `mesh` from `start` face: move to a better face among those
/// sharing a vertex with the current one until no improvement.
pub fn project_local(mesh: &Mesh, topo: &Topology, start: u32, x: [f64; 3]) -> (SurfacePoint, f64) {
    let eval = |f: u32| {
        let [a, b, c] = mesh.face_points(f as usize);
        let bary = closest_on_triangle(x, a, b, c);
        let p = add(add(scale(a, bary[0]), scale(b, bary[1])), scale(c, bary[2]));
        (SurfacePoint { face: f, bary }, norm(sub(p, x)))
    };
    let mut best = eval(start);
    for _ in 0..200 {
        let mut improved = false;
        let cur = mesh.faces[best.0.face as usize];
        for &v in &cur {
            for &g in &topo.vertex_faces[v as usize] {
                let cand = eval(g);
                if cand.1 < best.1 - 1e-15 {
                    best = cand;
                    improved = true;
                }
            }
        }
        if !improved {
            break;
        }
    }
    best
}

/// Blend the group's maps at source vertex `v` given per-map weights `w` (any scale).
/// Returns the target surface point and the number of location fallbacks.
pub fn blend_at(
    src: &Shape,
    tgt: &Shape,
    group: &[&Evaluated],
    w: &[f64],
    v: usize,
) -> (Option<SurfacePoint>, usize) {
    let k = group.len();
    let total: f64 = w.iter().sum();
    let mut wn: Vec<f64> = if total > 0.0 {
        w.iter().map(|x| x / total).collect()
    } else {
        vec![1.0 / k as f64; k]
    };
    let thr = 1.0 / k as f64;
    let best = (0..k).max_by(|&a, &b| wn[a].total_cmp(&wn[b])).unwrap_or(0);
    for x in wn.iter_mut() {
        if *x < thr {
            *x = 0.0;
        }
    }
    if wn.iter().all(|&x| x == 0.0) {
        wn[best] = 1.0;
    }
    let z = src.locator.vertex_position(v);
    let mut fallbacks = 0;
    let mut pts: Vec<(SurfacePoint, [f64; 3], f64)> = Vec::new();
    for i in 0..k {
        if wn[i] == 0.0 {
            continue;
        }
        if let Some(l) = group[i]
            .candidate
            .mobius
            .apply(z)
            .and_then(|w| tgt.locator.locate(w))
        {
            if l.snapped {
                fallbacks += 1;
            }
            pts.push((l.point, l.point.position(&tgt.mesh), wn[i]));
        } else {
            fallbacks += 1;
        }
    }
    let wsum: f64 = pts.iter().map(|p| p.2).sum();
    if pts.is_empty() || wsum <= 0.0 {
        return (None, fallbacks);
    }
    if pts.len() == 1 {
        return (Some(pts[0].0), fallbacks);
    }
    let mut xbar = [0.0; 3];
    for p in &pts {
        xbar = add(xbar, scale(p.1, p.2 / wsum));
    }
    let (near, dnear) = pts
        .iter()
        .map(|p| (p.0, norm(sub(p.1, xbar))))
        .min_by(|a, b| a.1.total_cmp(&b.1))
        .unwrap_or((pts[0].0, 0.0));
    let (proj, d) = project_local(&tgt.mesh, &tgt.topo, near.face, xbar);
    if d <= 1.001 * dnear {
        (Some(proj), fallbacks)
    } else {
        (Some(near), fallbacks)
    }
}

/// Per-map weights at vertex v: splatted `c_i(s) / Σ_j c_j(s)`.
pub fn weights_at(group: &[&Evaluated], splat: &[(u32, f64)]) -> Vec<f64> {
    let mut w = vec![0.0; group.len()];
    for &(s, g) in splat {
        let s = s as usize;
        let tot: f64 = group.iter().map(|m| m.conf[s]).sum();
        if tot > 0.0 {
            for (i, m) in group.iter().enumerate() {
                w[i] += g * m.conf[s] / tot;
            }
        }
    }
    w
}

/// Area-distortion confidence of a dense map around source vertex `v` (mode TRISTRETCH area:
/// face error `1 - 2/(a + 1/a)`, 1 for a flipped image triangle); area-weighted over the
/// one-ring. `image` gives the 3-D image of a vertex, `normal_at` the target normal there.
/// Also returns the area-weighted mean of `|ln a|` (flipped or degenerate faces count ln 10).
pub fn vertex_map_confidence(
    src: &Shape,
    tgt: &Shape,
    v: usize,
    image: &dyn Fn(usize) -> Option<(SurfacePoint, [f64; 3])>,
) -> (f64, f64) {
    let mut err = 0.0;
    let mut logd = 0.0;
    let mut wsum = 0.0;
    for &f in &src.topo.vertex_faces[v] {
        let t = src.mesh.faces[f as usize];
        let a1 = src.face_areas[f as usize] / src.area;
        let imgs: Vec<_> = t.iter().filter_map(|&u| image(u as usize)).collect();
        let (e, l) = if imgs.len() < 3 {
            (1.0, 10f64.ln())
        } else {
            let n2 = cross(sub(imgs[1].1, imgs[0].1), sub(imgs[2].1, imgs[0].1));
            let a2 = 0.5 * norm(n2) / tgt.area;
            let mut nt = [0.0; 3];
            for im in &imgs {
                nt = add(nt, tgt.face_normals[im.0.face as usize]);
            }
            if dot(n2, nt) <= 0.0 || a2 <= 0.0 {
                (1.0, 10f64.ln())
            } else {
                let a = a2 / a1;
                (1.0 - 2.0 / (a + 1.0 / a), a.ln().abs().min(10f64.ln()))
            }
        };
        err += a1 * e;
        logd += a1 * l;
        wsum += a1;
    }
    if wsum > 0.0 {
        (1.0 - err / wsum, logd / wsum)
    } else {
        (0.0, 10f64.ln())
    }
}
