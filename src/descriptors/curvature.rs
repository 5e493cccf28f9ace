//! Discrete curvatures on plain arrays (vertex positions, CCW faces).
//!
//! - Gaussian curvature: angle defect divided by the lumped (barycentric) vertex area,
//!   `K_i = (2 pi - sum of corner angles at i) / A_i` (`pi` instead of `2 pi` at boundary vertices).
//!   Its area integral is `2 pi chi` on a closed mesh (discrete Gauss-Bonnet).
//! - Mean curvature: `H_i = <(L X)_i / A_i, n_i> / 2` with `L` the PSD cotangent stiffness of
//!   [`crate::spectral`] applied to the coordinates and `n_i` the area-weighted outward vertex
//!   normal. Sign: **positive on convex parts** (H = 1/r on a sphere of radius r, outward normals).

use crate::mesh::{add, cross, dot, norm, scale, sub};
use crate::spectral::operators::cot_at;

/// Lumped (barycentric) vertex areas: one third of the incident face areas.
fn vertex_areas(vertices: &[[f64; 3]], faces: &[[u32; 3]]) -> Vec<f64> {
    let mut a = vec![0.0; vertices.len()];
    for f in faces {
        let p = f.map(|v| vertices[v as usize]);
        let area = 0.5 * norm(cross(sub(p[1], p[0]), sub(p[2], p[0])));
        for &v in f {
            a[v as usize] += area / 3.0;
        }
    }
    a
}

/// Whether each vertex lies on a boundary edge (an edge used by exactly one face).
fn boundary_vertices(n: usize, faces: &[[u32; 3]]) -> Vec<bool> {
    let mut e: Vec<(u32, u32)> = faces
        .iter()
        .flat_map(|f| (0..3).map(move |c| (f[c].min(f[(c + 1) % 3]), f[c].max(f[(c + 1) % 3]))))
        .collect();
    e.sort_unstable();
    let mut on = vec![false; n];
    let mut i = 0;
    while i < e.len() {
        let mut j = i + 1;
        while j < e.len() && e[j] == e[i] {
            j += 1;
        }
        if j - i == 1 {
            on[e[i].0 as usize] = true;
            on[e[i].1 as usize] = true;
        }
        i = j;
    }
    on
}

/// Gaussian curvature per vertex (length n), angle defect / lumped area. Vertices with zero area
/// (unreferenced) get 0.
pub fn gaussian_curvature(vertices: &[[f64; 3]], faces: &[[u32; 3]]) -> Vec<f64> {
    let n = vertices.len();
    let mut angle = vec![0.0; n];
    for f in faces {
        let p = f.map(|v| vertices[v as usize]);
        for c in 0..3 {
            let u = sub(p[(c + 1) % 3], p[c]);
            let v = sub(p[(c + 2) % 3], p[c]);
            angle[f[c] as usize] += norm(cross(u, v)).atan2(dot(u, v));
        }
    }
    let area = vertex_areas(vertices, faces);
    let bnd = boundary_vertices(n, faces);
    (0..n)
        .map(|i| {
            let full = if bnd[i] {
                std::f64::consts::PI
            } else {
                2.0 * std::f64::consts::PI
            };
            if area[i] > 0.0 {
                (full - angle[i]) / area[i]
            } else {
                0.0
            }
        })
        .collect()
}

/// Mean curvature per vertex (length n): `<(L X)_i / A_i, n_i> / 2`, positive on convex parts.
pub fn mean_curvature(vertices: &[[f64; 3]], faces: &[[u32; 3]]) -> Vec<f64> {
    let n = vertices.len();
    let mut lx = vec![[0.0; 3]; n];
    let mut normal = vec![[0.0; 3]; n];
    for f in faces {
        let p = f.map(|v| vertices[v as usize]);
        let fn_ = cross(sub(p[1], p[0]), sub(p[2], p[0]));
        for c in 0..3 {
            normal[f[c] as usize] = add(normal[f[c] as usize], fn_);
            let (i, j) = ((c + 1) % 3, (c + 2) % 3);
            let w = 0.5 * cot_at(p[c], p[i], p[j]);
            let d = scale(sub(p[i], p[j]), w);
            let (vi, vj) = (f[i] as usize, f[j] as usize);
            lx[vi] = add(lx[vi], d);
            lx[vj] = sub(lx[vj], d);
        }
    }
    let area = vertex_areas(vertices, faces);
    (0..n)
        .map(|i| {
            let l = norm(normal[i]);
            if area[i] > 0.0 && l > 0.0 {
                0.5 * dot(lx[i], normal[i]) / (l * area[i])
            } else {
                0.0
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::generate;

    #[test]
    fn sphere_curvatures_are_one_over_r2_and_one_over_r() {
        let r = 2.0;
        let m = generate::icosphere(3).transformed(
            generate::rotation([0.0, 0.0, 1.0], 0.0),
            r,
            [0.0; 3],
        );
        let k = gaussian_curvature(&m.vertices, &m.faces);
        let h = mean_curvature(&m.vertices, &m.faces);
        // Pointwise within 20%, RMS within 3%.
        // (Lumped barycentric areas, not Voronoi: the 12 valence-5 vertices are off by ~15%.)
        let (mut rk, mut rh) = (0.0, 0.0);
        for i in 0..m.n_vertices() {
            assert!((k[i] - 0.25).abs() < 0.05, "K[{i}] = {}", k[i]);
            assert!((h[i] - 0.5).abs() < 0.1, "H[{i}] = {}", h[i]);
            rk += (k[i] / 0.25 - 1.0).powi(2);
            rh += (h[i] / 0.5 - 1.0).powi(2);
        }
        let nv = m.n_vertices() as f64;
        assert!((rk / nv).sqrt() < 0.03 && (rh / nv).sqrt() < 0.03);
        // Discrete Gauss-Bonnet: sum K_i A_i = 2 pi chi = 4 pi, exactly.
        let a = vertex_areas(&m.vertices, &m.faces);
        let total: f64 = k.iter().zip(&a).map(|(k, a)| k * a).sum();
        assert!((total - 4.0 * std::f64::consts::PI).abs() < 1e-9);
    }

    #[test]
    fn flat_rectangle_has_zero_curvature_inside() {
        let m = generate::rectangle(2.0, 1.0, 8, 4);
        let k = gaussian_curvature(&m.vertices, &m.faces);
        let h = mean_curvature(&m.vertices, &m.faces);
        let bnd = boundary_vertices(m.n_vertices(), &m.faces);
        for i in 0..m.n_vertices() {
            assert!(h[i].abs() < 1e-12);
            if !bnd[i] {
                assert!(k[i].abs() < 1e-9, "K[{i}] = {}", k[i]);
            }
        }
        // Boundary: corners carry the turning angle pi/2 (defect pi - pi/2), edges none.
        assert!(bnd.iter().filter(|&&b| b).count() == 2 * (8 + 4));
    }
}
