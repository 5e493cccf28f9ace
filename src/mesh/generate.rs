//! Meshes generated in code, for tests and examples: spheres, a flat rectangle (with boundary),
//! tori, capsules, an analytic isometric-ish bending, and 1-to-4 midpoint subdivision.
//! All closed shapes have CCW faces seen from outside.

use super::{Mesh, norm, scale};
use std::collections::HashMap;

/// The unit icosphere of `subdivisions` with its axes scaled by `semi_axes` (an ellipsoid).
pub fn ellipsoid(subdivisions: usize, semi_axes: [f64; 3]) -> Mesh {
    let m = icosphere(subdivisions);
    let v = m
        .vertices
        .iter()
        .map(|p| {
            [
                semi_axes[0] * p[0],
                semi_axes[1] * p[1],
                semi_axes[2] * p[2],
            ]
        })
        .collect();
    Mesh::new(v, m.faces)
}

/// Unit icosphere: an icosahedron subdivided `subdivisions` times (1-to-4), vertices projected to
/// the unit sphere. Vertex count `10 * 4^s + 2`.
pub fn icosphere(subdivisions: usize) -> Mesh {
    let t = (1.0 + 5f64.sqrt()) / 2.0;
    let mut v: Vec<[f64; 3]> = vec![
        [-1.0, t, 0.0],
        [1.0, t, 0.0],
        [-1.0, -t, 0.0],
        [1.0, -t, 0.0],
        [0.0, -1.0, t],
        [0.0, 1.0, t],
        [0.0, -1.0, -t],
        [0.0, 1.0, -t],
        [t, 0.0, -1.0],
        [t, 0.0, 1.0],
        [-t, 0.0, -1.0],
        [-t, 0.0, 1.0],
    ];
    for p in &mut v {
        *p = scale(*p, 1.0 / norm(*p));
    }
    let f: Vec<[u32; 3]> = vec![
        [0, 11, 5],
        [0, 5, 1],
        [0, 1, 7],
        [0, 7, 10],
        [0, 10, 11],
        [1, 5, 9],
        [5, 11, 4],
        [11, 10, 2],
        [10, 7, 6],
        [7, 1, 8],
        [3, 9, 4],
        [3, 4, 2],
        [3, 2, 6],
        [3, 6, 8],
        [3, 8, 9],
        [4, 9, 5],
        [2, 4, 11],
        [6, 2, 10],
        [8, 6, 7],
        [9, 8, 1],
    ];
    let mut m = Mesh::new(v, f);
    for _ in 0..subdivisions {
        m = subdivide_midpoint(&m);
        for p in &mut m.vertices {
            *p = scale(*p, 1.0 / norm(*p));
        }
    }
    m
}

/// 1-to-4 midpoint subdivision: every edge gets its midpoint, every face four children.
/// Original vertices keep their ids; new vertices follow in order of first appearance.
pub fn subdivide_midpoint(mesh: &Mesh) -> Mesh {
    let mut vertices = mesh.vertices.clone();
    let mut mid: HashMap<(u32, u32), u32> = HashMap::new();
    let mut faces = Vec::with_capacity(4 * mesh.n_faces());
    let mut midpoint = |a: u32, b: u32, vertices: &mut Vec<[f64; 3]>| -> u32 {
        let key = (a.min(b), a.max(b));
        *mid.entry(key).or_insert_with(|| {
            let pa = vertices[a as usize];
            let pb = vertices[b as usize];
            vertices.push([
                0.5 * (pa[0] + pb[0]),
                0.5 * (pa[1] + pb[1]),
                0.5 * (pa[2] + pb[2]),
            ]);
            (vertices.len() - 1) as u32
        })
    };
    for &[a, b, c] in &mesh.faces {
        let ab = midpoint(a, b, &mut vertices);
        let bc = midpoint(b, c, &mut vertices);
        let ca = midpoint(c, a, &mut vertices);
        faces.push([a, ab, ca]);
        faces.push([b, bc, ab]);
        faces.push([c, ca, bc]);
        faces.push([ab, bc, ca]);
    }
    Mesh::new(vertices, faces)
}

/// Flat rectangle `[0, w] x [0, h]` in the z = 0 plane, `nx x ny` cells each split in two
/// triangles (alternating diagonals), normals +z. Has one boundary loop.
pub fn rectangle(w: f64, h: f64, nx: usize, ny: usize) -> Mesh {
    let mut v = Vec::with_capacity((nx + 1) * (ny + 1));
    for j in 0..=ny {
        for i in 0..=nx {
            v.push([w * i as f64 / nx as f64, h * j as f64 / ny as f64, 0.0]);
        }
    }
    let id = |i: usize, j: usize| (j * (nx + 1) + i) as u32;
    let mut f = Vec::with_capacity(2 * nx * ny);
    for j in 0..ny {
        for i in 0..nx {
            let (a, b, c, d) = (id(i, j), id(i + 1, j), id(i + 1, j + 1), id(i, j + 1));
            if (i + j) % 2 == 0 {
                f.push([a, b, c]);
                f.push([a, c, d]);
            } else {
                f.push([a, b, d]);
                f.push([b, c, d]);
            }
        }
    }
    Mesh::new(v, f)
}

/// Torus with major radius `big_r`, minor radius `r`, `nu` segments around the axis (z) and `nv`
/// around the tube. Genus 1.
pub fn torus(big_r: f64, r: f64, nu: usize, nv: usize) -> Mesh {
    let mut v = Vec::with_capacity(nu * nv);
    for i in 0..nu {
        let u = 2.0 * std::f64::consts::PI * i as f64 / nu as f64;
        for j in 0..nv {
            let w = 2.0 * std::f64::consts::PI * j as f64 / nv as f64;
            let rho = big_r + r * w.cos();
            v.push([rho * u.cos(), rho * u.sin(), r * w.sin()]);
        }
    }
    let id = |i: usize, j: usize| ((i % nu) * nv + (j % nv)) as u32;
    let mut f = Vec::with_capacity(2 * nu * nv);
    for i in 0..nu {
        for j in 0..nv {
            let (a, b, c, d) = (id(i, j), id(i + 1, j), id(i + 1, j + 1), id(i, j + 1));
            f.push([a, b, c]);
            f.push([a, c, d]);
        }
    }
    Mesh::new(v, f)
}

/// Capsule (cylinder with hemispherical caps) of `radius`, axis along x from `-half_length` to
/// `half_length` (cylinder part), `n_around` segments around the axis, `n_cyl` rings on the
/// cylinder and `n_cap` rings per cap. Closed, genus 0, mirror-symmetric in x, y and z.
pub fn capsule(radius: f64, half_length: f64, n_around: usize, n_cyl: usize, n_cap: usize) -> Mesh {
    use std::f64::consts::PI;
    // Profile from the -x pole to the +x pole: (x, rho).
    let mut prof: Vec<(f64, f64)> = Vec::new();
    for i in 1..=n_cap {
        let a = PI / 2.0 * i as f64 / n_cap as f64; // polar angle from the -x pole
        prof.push((-half_length - radius * a.cos(), radius * a.sin()));
    }
    for i in 1..n_cyl {
        let x = -half_length + 2.0 * half_length * i as f64 / n_cyl as f64;
        prof.push((x, radius));
    }
    for i in (1..=n_cap).rev() {
        let a = PI / 2.0 * i as f64 / n_cap as f64;
        prof.push((half_length + radius * a.cos(), radius * a.sin()));
    }
    let mut v = vec![[-half_length - radius, 0.0, 0.0]];
    for &(x, rho) in &prof {
        for k in 0..n_around {
            let t = 2.0 * PI * k as f64 / n_around as f64;
            v.push([x, rho * t.cos(), rho * t.sin()]);
        }
    }
    v.push([half_length + radius, 0.0, 0.0]);
    let last = (v.len() - 1) as u32;
    let ring = |r: usize, k: usize| (1 + r * n_around + (k % n_around)) as u32;
    let mut f = Vec::new();
    for k in 0..n_around {
        f.push([0, ring(0, k + 1), ring(0, k)]);
    }
    for r in 0..prof.len() - 1 {
        for k in 0..n_around {
            let (a, b, c, d) = (
                ring(r, k),
                ring(r, k + 1),
                ring(r + 1, k + 1),
                ring(r + 1, k),
            );
            f.push([a, b, c]);
            f.push([a, c, d]);
        }
    }
    let rl = prof.len() - 1;
    for k in 0..n_around {
        f.push([last, ring(rl, k), ring(rl, k + 1)]);
    }
    Mesh::new(v, f)
}

/// Bend a shape lying along the x axis around the circle of radius `bend_radius` in the x-z
/// plane (centre `(0, 0, bend_radius)`): the axis line `z = 0` is mapped isometrically onto the
/// arc, cross-sections stay rigid. The map is an isometry of the axis and only nearly isometric
/// off it (relative strain `z / bend_radius`), so keep `radius << bend_radius`.
pub fn bend_along_x(mesh: &Mesh, bend_radius: f64) -> Mesh {
    let vertices = mesh
        .vertices
        .iter()
        .map(|&[x, y, z]| {
            let th = x / bend_radius;
            let rr = bend_radius - z;
            [rr * th.sin(), y, bend_radius - rr * th.cos()]
        })
        .collect();
    Mesh::new(vertices, mesh.faces.clone())
}

/// `mesh` with holes: the faces whose centroid lies within `radius` (3-D) of any of `centres`
/// are removed, then the vertices no face uses. Returns the mesh and `new_to_old` (the input id
/// of every kept vertex, ascending).
pub fn punch_holes(mesh: &Mesh, centres: &[[f64; 3]], radius: f64) -> (Mesh, Vec<u32>) {
    let faces: Vec<[u32; 3]> = (0..mesh.n_faces())
        .filter(|&f| {
            let c = mesh.face_centroid(f);
            centres.iter().all(|&x| norm(super::sub(c, x)) > radius)
        })
        .map(|f| mesh.faces[f])
        .collect();
    let mut old_to_new = vec![u32::MAX; mesh.n_vertices()];
    for t in &faces {
        for &v in t {
            old_to_new[v as usize] = 0;
        }
    }
    let mut new_to_old = Vec::new();
    for (v, slot) in old_to_new.iter_mut().enumerate() {
        if *slot == 0 {
            *slot = new_to_old.len() as u32;
            new_to_old.push(v as u32);
        }
    }
    let vertices = new_to_old
        .iter()
        .map(|&v| mesh.vertices[v as usize])
        .collect();
    let faces = faces
        .iter()
        .map(|t| t.map(|v| old_to_new[v as usize]))
        .collect();
    (Mesh::new(vertices, faces), new_to_old)
}

/// Rotation matrix (row-major) about a unit `axis` by `angle` radians (Rodrigues).
pub fn rotation(axis: [f64; 3], angle: f64) -> [[f64; 3]; 3] {
    let l = norm(axis);
    let [x, y, z] = scale(axis, 1.0 / l);
    let (s, c) = angle.sin_cos();
    let t = 1.0 - c;
    [
        [t * x * x + c, t * x * y - s * z, t * x * z + s * y],
        [t * x * y + s * z, t * y * y + c, t * y * z - s * x],
        [t * x * z - s * y, t * y * z + s * x, t * z * z + c],
    ]
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::Topology;

    fn euler(m: &Mesh) -> i64 {
        let t = Topology::new(m);
        m.n_vertices() as i64 - t.n_edges() as i64 + m.n_faces() as i64
    }

    #[test]
    fn shapes_have_expected_topology() {
        assert_eq!(icosphere(3).n_vertices(), 642);
        assert_eq!(euler(&icosphere(3)), 2);
        assert_eq!(euler(&torus(2.0, 0.5, 16, 8)), 0);
        assert_eq!(euler(&capsule(0.5, 1.0, 12, 6, 4)), 2);
        assert_eq!(euler(&rectangle(2.0, 1.0, 5, 3)), 1);
    }

    #[test]
    fn closed_shapes_are_outward() {
        // Signed volume by the divergence theorem is positive for outward normals.
        for m in [
            icosphere(2),
            torus(2.0, 0.5, 16, 8),
            capsule(0.5, 1.0, 12, 6, 4),
        ] {
            let vol: f64 = (0..m.n_faces())
                .map(|f| {
                    let [a, b, c] = m.face_points(f);
                    crate::mesh::dot(a, crate::mesh::cross(b, c)) / 6.0
                })
                .sum();
            assert!(vol > 0.0);
        }
    }

    #[test]
    fn sphere_area_converges() {
        let a = icosphere(4).area();
        assert!((a - 4.0 * std::f64::consts::PI).abs() < 0.02);
    }
}
