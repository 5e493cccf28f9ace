//! Triangle meshes: geometry and topology, readers/writers, validation, generated test shapes.
//!
//! Conventions (DESIGN.md §1): faces are counter-clockwise seen from outside (outward normals),
//! indices are 0-based `u32`, a point on a mesh is a [`SurfacePoint`].

pub mod closest;
pub mod generate;
pub mod geometry;
pub mod holes;
pub mod io;
pub mod simplify;
pub mod topology;
pub mod validate;

pub use geometry::{FaceFrames, MeshGeometry, VertexAdjacency};
pub use topology::Topology;

use serde::{Deserialize, Serialize};

/// A triangle mesh: vertex positions and CCW triangles (0-based vertex ids).
#[derive(Clone, Debug, PartialEq, Default)]
pub struct Mesh {
    pub vertices: Vec<[f64; 3]>,
    pub faces: Vec<[u32; 3]>,
}

/// A point on a mesh: a face and barycentric weights (sum 1, all >= -1e-12) with respect to the
/// face's vertices in order.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct SurfacePoint {
    pub face: u32,
    pub bary: [f64; 3],
}

impl SurfacePoint {
    /// The 3-D position of the point on `mesh`.
    pub fn position(&self, mesh: &Mesh) -> [f64; 3] {
        let f = mesh.faces[self.face as usize];
        let mut p = [0.0; 3];
        for (c, &v) in f.iter().enumerate() {
            let x = mesh.vertices[v as usize];
            for d in 0..3 {
                p[d] += self.bary[c] * x[d];
            }
        }
        p
    }

    /// The vertex of the face with the largest barycentric weight (first on ties).
    pub fn nearest_vertex(&self, mesh: &Mesh) -> u32 {
        let f = mesh.faces[self.face as usize];
        let mut best = 0;
        for c in 1..3 {
            if self.bary[c] > self.bary[best] {
                best = c;
            }
        }
        f[best]
    }

    /// The surface point sitting exactly on vertex `v`, using the first face incident to it.
    /// `vertex_faces` is [`Topology::vertex_faces`].
    pub fn at_vertex(mesh: &Mesh, vertex_faces: &[Vec<u32>], v: u32) -> Option<SurfacePoint> {
        let &face = vertex_faces.get(v as usize)?.first()?;
        let f = mesh.faces[face as usize];
        let mut bary = [0.0; 3];
        for c in 0..3 {
            if f[c] == v {
                bary[c] = 1.0;
            }
        }
        Some(SurfacePoint { face, bary })
    }
}

#[inline]
pub fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}
#[inline]
pub fn add(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}
#[inline]
pub fn scale(a: [f64; 3], s: f64) -> [f64; 3] {
    [a[0] * s, a[1] * s, a[2] * s]
}
#[inline]
pub fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}
#[inline]
pub fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}
#[inline]
pub fn norm(a: [f64; 3]) -> f64 {
    dot(a, a).sqrt()
}

impl Mesh {
    pub fn new(vertices: Vec<[f64; 3]>, faces: Vec<[u32; 3]>) -> Self {
        Mesh { vertices, faces }
    }
    pub fn n_vertices(&self) -> usize {
        self.vertices.len()
    }
    pub fn n_faces(&self) -> usize {
        self.faces.len()
    }

    /// Corner positions of face `f`.
    #[inline]
    pub fn face_points(&self, f: usize) -> [[f64; 3]; 3] {
        let [a, b, c] = self.faces[f];
        [
            self.vertices[a as usize],
            self.vertices[b as usize],
            self.vertices[c as usize],
        ]
    }

    /// Centroid (barycentre) of face `f`.
    #[inline]
    pub fn face_centroid(&self, f: usize) -> [f64; 3] {
        let [a, b, c] = self.face_points(f);
        scale(add(add(a, b), c), 1.0 / 3.0)
    }

    /// Un-normalised face normal `(p1 - p0) x (p2 - p0)`; its length is twice the area.
    #[inline]
    pub fn face_normal_scaled(&self, f: usize) -> [f64; 3] {
        let [p0, p1, p2] = self.face_points(f);
        cross(sub(p1, p0), sub(p2, p0))
    }

    /// Area of every face (length n_faces).
    pub fn face_areas(&self) -> Vec<f64> {
        (0..self.n_faces())
            .map(|f| 0.5 * norm(self.face_normal_scaled(f)))
            .collect()
    }

    /// Unit outward normal of every face (zero vector for a degenerate face).
    pub fn face_normals(&self) -> Vec<[f64; 3]> {
        (0..self.n_faces())
            .map(|f| {
                let n = self.face_normal_scaled(f);
                let l = norm(n);
                if l > 0.0 { scale(n, 1.0 / l) } else { [0.0; 3] }
            })
            .collect()
    }

    /// Area-weighted unit vertex normals (length n_vertices).
    pub fn vertex_normals(&self) -> Vec<[f64; 3]> {
        let mut n = vec![[0.0; 3]; self.n_vertices()];
        for f in 0..self.n_faces() {
            let fn_ = self.face_normal_scaled(f);
            for &v in &self.faces[f] {
                n[v as usize] = add(n[v as usize], fn_);
            }
        }
        for x in &mut n {
            let l = norm(*x);
            if l > 0.0 {
                *x = scale(*x, 1.0 / l);
            }
        }
        n
    }

    /// Total surface area.
    pub fn area(&self) -> f64 {
        self.face_areas().iter().sum()
    }

    /// Axis-aligned bounding box `(min, max)`; `None` for a mesh without vertices.
    pub fn bounding_box(&self) -> Option<([f64; 3], [f64; 3])> {
        let first = *self.vertices.first()?;
        let mut lo = first;
        let mut hi = first;
        for v in &self.vertices {
            for d in 0..3 {
                lo[d] = lo[d].min(v[d]);
                hi[d] = hi[d].max(v[d]);
            }
        }
        Some((lo, hi))
    }

    /// A 32-byte content hash (BLAKE3) of the vertex coordinates (bit patterns) and faces, as hex.
    /// Two meshes with the same hash have identical geometry and connectivity.
    pub fn content_hash(&self) -> String {
        let mut h = blake3::Hasher::new();
        h.update(b"flowmatch-mesh-v1");
        h.update(&(self.vertices.len() as u64).to_le_bytes());
        h.update(&(self.faces.len() as u64).to_le_bytes());
        for v in &self.vertices {
            for c in v {
                h.update(&c.to_bits().to_le_bytes());
            }
        }
        for f in &self.faces {
            for c in f {
                h.update(&c.to_le_bytes());
            }
        }
        h.finalize().to_hex().to_string()
    }

    /// Apply `x -> s * R x + t` to every vertex (`r` row-major 3x3).
    /// `count` vertices by farthest-point sampling in R^3 (Euclidean), starting from the vertex
    /// farthest from vertex 0: deterministic, O(n count). All vertices when `count >= n`.
    pub fn farthest_point_samples(&self, count: usize) -> Vec<u32> {
        let n = self.n_vertices();
        if count >= n {
            return (0..n as u32).collect();
        }
        let d2 = |a: [f64; 3], b: [f64; 3]| dot(sub(a, b), sub(a, b));
        let mut dist: Vec<f64> = self
            .vertices
            .iter()
            .map(|&v| d2(v, self.vertices[0]))
            .collect();
        let mut out = Vec::with_capacity(count);
        while out.len() < count {
            let (far, _) = dist
                .iter()
                .enumerate()
                .fold(
                    (0, f64::NEG_INFINITY),
                    |b, (i, &d)| if d > b.1 { (i, d) } else { b },
                );
            out.push(far as u32);
            let p = self.vertices[far];
            for (d, &v) in dist.iter_mut().zip(&self.vertices) {
                *d = d.min(d2(v, p));
            }
        }
        out
    }

    pub fn transformed(&self, r: [[f64; 3]; 3], s: f64, t: [f64; 3]) -> Mesh {
        let vertices = self
            .vertices
            .iter()
            .map(|p| {
                let mut q = [0.0; 3];
                for i in 0..3 {
                    q[i] = s * (r[i][0] * p[0] + r[i][1] * p[1] + r[i][2] * p[2]) + t[i];
                }
                q
            })
            .collect();
        Mesh {
            vertices,
            faces: self.faces.clone(),
        }
    }
}

/// Closest point of triangle (a, b, c) to p (Ericson, Real-Time Collision Detection §5.1.5):
/// barycentric weights ([`closest_bary`] on the six dot products, one reciprocal).
pub fn closest_on_triangle(p: [f64; 3], a: [f64; 3], b: [f64; 3], c: [f64; 3]) -> [f64; 3] {
    let (ab, ac) = (sub(b, a), sub(c, a));
    let (ap, bp, cp) = (sub(p, a), sub(p, b), sub(p, c));
    closest_bary(
        [
            dot(ab, ap),
            dot(ac, ap),
            dot(ab, bp),
            dot(ac, bp),
            dot(ab, cp),
            dot(ac, cp),
        ],
        Normalise::Reciprocal,
    )
}

/// How [`closest_bary`] turns the interior case's `va, vb, vc` into weights
/// (`s = va + vb + vc`): `v = vb * (1 / s)` ([`Normalise::Reciprocal`], Ericson's text, used by
/// the 3-D [`closest_on_triangle`]: BIM's blend and the untangler) or `v = vb / s`
/// ([`Normalise::Divide`], used by `refine::project`). The two differ in the last bit, and the
/// refinement's local search amplifies that (SCAPE mesh000 -> mesh037: 1% of the points move
/// by more than 2.5e-4 sqrt(area), the farthest by 1.1e-2), so each caller keeps the rounding
/// its outputs were produced with: the maps stay bit-identical.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Normalise {
    Reciprocal,
    Divide,
}

/// Ericson's Voronoi-region tests for the closest point of a triangle (a, b, c) to p, in any
/// dimension (they use dot products only), from `d = [ab.ap, ac.ap, ab.bp, ac.bp, ab.cp, ac.cp]`
/// (`ab = b - a`, `bp = p - b`, ...): the barycentric weights `[1 - v - w, v, w]` of the point.
/// Inside the face `v = vb / (va + vb + vc)`, `w = vc / (va + vb + vc)`, rounded as `rounding` says.
/// A degenerate (collinear or point) triangle that fails every region test has
/// `va + vb + vc <= 0` (or NaN): vertex a, `[1, 0, 0]`, is returned.
pub fn closest_bary(d: [f64; 6], rounding: Normalise) -> [f64; 3] {
    let [d1, d2, d3, d4, d5, d6] = d;
    if d1 <= 0.0 && d2 <= 0.0 {
        return [1.0, 0.0, 0.0];
    }
    if d3 >= 0.0 && d4 <= d3 {
        return [0.0, 1.0, 0.0];
    }
    let vc = d1 * d4 - d3 * d2;
    if vc <= 0.0 && d1 >= 0.0 && d3 <= 0.0 {
        let v = d1 / (d1 - d3);
        return [1.0 - v, v, 0.0];
    }
    if d6 >= 0.0 && d5 <= d6 {
        return [0.0, 0.0, 1.0];
    }
    let vb = d5 * d2 - d1 * d6;
    if vb <= 0.0 && d2 >= 0.0 && d6 <= 0.0 {
        let w = d2 / (d2 - d6);
        return [1.0 - w, 0.0, w];
    }
    let va = d3 * d6 - d5 * d4;
    if va <= 0.0 && (d4 - d3) >= 0.0 && (d5 - d6) >= 0.0 {
        let w = (d4 - d3) / ((d4 - d3) + (d5 - d6));
        return [0.0, 1.0 - w, w];
    }
    let s = va + vb + vc;
    if s.is_nan() || s <= 0.0 || s.is_infinite() {
        return [1.0, 0.0, 0.0];
    }
    let (v, w) = match rounding {
        Normalise::Reciprocal => {
            let denom = 1.0 / s;
            (vb * denom, vc * denom)
        }
        Normalise::Divide => (vb / s, vc / s),
    };
    [1.0 - v - w, v, w]
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The closest point against a brute-force search over a fine barycentric grid, for points
    /// in every Voronoi region; a degenerate triangle gives vertex a.
    #[test]
    fn closest_on_triangle_matches_a_grid_search_and_handles_degenerate_triangles() {
        let (a, b, c) = ([0.0, 0.0, 0.0], [2.0, 0.3, 0.1], [0.4, 1.5, -0.2]);
        let n = 400;
        let mut rng = crate::linalg::Rng::new(7);
        for _ in 0..200 {
            let p = [0, 1, 2].map(|_| 4.0 * rng.uniform() - 1.5);
            let w = closest_on_triangle(p, a, b, c);
            assert!((w.iter().sum::<f64>() - 1.0).abs() < 1e-12 && w.iter().all(|&x| x >= -1e-12));
            let at = |w: [f64; 3]| add(add(scale(a, w[0]), scale(b, w[1])), scale(c, w[2]));
            let d = norm(sub(at(w), p));
            let mut best = f64::INFINITY;
            for i in 0..=n {
                for j in 0..=(n - i) {
                    let (v, u) = (i as f64 / n as f64, j as f64 / n as f64);
                    best = best.min(norm(sub(at([1.0 - v - u, v, u]), p)));
                }
            }
            assert!(d <= best + 1e-12, "{p:?}: {d} > grid {best}");
            assert!(d >= best - 0.01, "{p:?}: {d} far below grid {best}");
        }
        let line = closest_on_triangle([0.5, 1.0, 0.0], a, a, a);
        assert_eq!(line, [1.0, 0.0, 0.0]);
        let collinear = closest_bary([1.0, 2.0, -1.0, -2.0, -3.0, -6.0], Normalise::Divide);
        assert!(collinear.iter().all(|x| x.is_finite()));
    }
}
