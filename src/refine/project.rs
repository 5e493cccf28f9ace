//! The point step of the refinement: closest point on an embedded triangle, in any dimension,
//! and the local search over target faces around a point's current face.

use crate::mesh::{Normalise, VertexAdjacency, closest_bary};

/// Closest point of `p` on the triangle `(a, b, c)` of R^d, as barycentric weights, and the
/// squared distance. Ericson, *Real-Time Collision Detection* §5.1.5: the Voronoi-region
/// tests ([`crate::mesh::closest_bary`]) use only dot products, so they hold in R^d unchanged;
/// here they come from the Gram entries of `ab`, `ac`, `ap`. All slices have length d.
pub fn closest_on_triangle(p: &[f64], a: &[f64], b: &[f64], c: &[f64]) -> ([f64; 3], f64) {
    corner_weighted_on_triangle(p, a, b, c, 0.0)
}

/// The minimiser over the triangle `(a, b, c)` of R^d of
/// `J(x) = (1 - beta) |p - x|^2 + beta sum_i b_i(x) |p - corner_i|^2` (b_i = barycentric
/// weights of x), and `J` there; `0 <= beta < 1`. `beta = 0` is the closest point; `beta -> 1`
/// tends to the nearest corner. The second term is the first plus the spread of the corners
/// about x, `sum_i b_i |corner_i - x|^2`: it removes the advantage that averaging gives an
/// interior point when the corners carry independent noise (refinement module doc).
///
/// With `v, w` the weights of `b, c`, `J = |ap|^2 - 2 v ab.ap - 2 w ac.ap + beta (v |ab|^2 +
/// w |ac|^2) + (1 - beta) |v ab + w ac|^2`: the closest-point problem of
/// [`crate::mesh::closest_bary`] with `ab.ap` replaced by `(ab.ap - beta |ab|^2 / 2) / (1 - beta)`
/// (likewise `ac.ap`), scaled by `1 - beta`.
pub fn corner_weighted_on_triangle(
    p: &[f64],
    a: &[f64],
    b: &[f64],
    c: &[f64],
    beta: f64,
) -> ([f64; 3], f64) {
    // Gram entries of ab = b - a, ac = c - a, ap = p - a.
    let (mut abab, mut abac, mut acac, mut abap, mut acap, mut apap) =
        (0.0, 0.0, 0.0, 0.0, 0.0, 0.0);
    for i in 0..p.len() {
        let (ab, ac, ap) = (b[i] - a[i], c[i] - a[i], p[i] - a[i]);
        abab += ab * ab;
        abac += ab * ac;
        acac += ac * ac;
        abap += ab * ap;
        acap += ac * ap;
        apap += ap * ap;
    }
    let keep = 1.0 - beta;
    let (abap_m, acap_m) = if beta == 0.0 {
        (abap, acap)
    } else {
        (
            (abap - 0.5 * beta * abab) / keep,
            (acap - 0.5 * beta * acac) / keep,
        )
    };
    // bp = ap - ab and cp = ap - ac give the other four dot products of Ericson's tests.
    let bary = closest_bary(
        [
            abap_m,
            acap_m,
            abap_m - abab,
            acap_m - abac,
            abap_m - abac,
            acap_m - acac,
        ],
        Normalise::Divide,
    );
    let (v, w) = (bary[1], bary[2]);
    let quad = v * v * abab + 2.0 * v * w * abac + w * w * acac;
    let j = apap - 2.0 * (v * abap + w * acap) + beta * (v * abab + w * acac) + keep * quad;
    (bary, j.max(0.0))
}

/// Scratch of [`LocalSearch::best_point`] (one per thread): generation stamps per target vertex.
pub struct Scratch {
    stamp: Vec<u32>,
    epoch: u32,
    ring: Vec<u32>,
}

impl Scratch {
    pub fn new(n_target: usize) -> Scratch {
        Scratch {
            stamp: vec![0; n_target],
            epoch: 0,
            ring: Vec::new(),
        }
    }
}

/// Local search on the target M: the target embedding `emb` (n_M x d, row-major: row q is
/// `emb[q * d..(q + 1) * d]`), faces, vertex adjacency and vertex-face incidence (the target's
/// `MeshGeometry`).
pub struct LocalSearch<'a> {
    pub emb: &'a [f64],
    pub d: usize,
    pub faces: &'a [[u32; 3]],
    pub adjacency: &'a VertexAdjacency,
    pub vertex_faces: &'a [Vec<u32>],
    /// beta of [`corner_weighted_on_triangle`] (`refine.corner_weight`).
    pub corner_weight: f64,
}

impl LocalSearch<'_> {
    fn row(&self, q: u32) -> &[f64] {
        &self.emb[q as usize * self.d..(q as usize + 1) * self.d]
    }

    fn dist2(&self, q: u32, x: &[f64]) -> f64 {
        self.row(q)
            .iter()
            .zip(x)
            .map(|(a, b)| (a - b) * (a - b))
            .sum()
    }

    /// The point of M closest to the query `x` (length d) in the embedding, searched locally:
    /// the target vertices within `rings` rings of `face`'s corners are ranked by distance to
    /// `x`, then `x` is projected ([`corner_weighted_on_triangle`]) onto every face incident to the two
    /// best vertices and onto `face` itself. Returns `(face, bary, squared distance)`.
    pub fn best_point(
        &self,
        x: &[f64],
        face: u32,
        rings: usize,
        s: &mut Scratch,
    ) -> (u32, [f64; 3], f64) {
        s.epoch = s.epoch.wrapping_add(1);
        if s.epoch == 0 {
            s.stamp.iter_mut().for_each(|v| *v = 0);
            s.epoch = 1;
        }
        s.ring.clear();
        for &v in &self.faces[face as usize] {
            if s.stamp[v as usize] != s.epoch {
                s.stamp[v as usize] = s.epoch;
                s.ring.push(v);
            }
        }
        let mut start = 0;
        for _ in 0..rings {
            let end = s.ring.len();
            for i in start..end {
                let v = s.ring[i] as usize;
                for &w in self.adjacency.of(v) {
                    if s.stamp[w as usize] != s.epoch {
                        s.stamp[w as usize] = s.epoch;
                        s.ring.push(w);
                    }
                }
            }
            start = end;
        }
        let (mut b1, mut b2) = ((f64::INFINITY, u32::MAX), (f64::INFINITY, u32::MAX));
        for &q in &s.ring {
            let dq = self.dist2(q, x);
            if dq < b1.0 {
                b2 = b1;
                b1 = (dq, q);
            } else if dq < b2.0 {
                b2 = (dq, q);
            }
        }
        let mut best = (face, [1.0 / 3.0; 3], f64::INFINITY);
        let mut try_face = |f: u32| {
            let [i, j, k] = self.faces[f as usize];
            let (bary, d2) = corner_weighted_on_triangle(
                x,
                self.row(i),
                self.row(j),
                self.row(k),
                self.corner_weight,
            );
            if d2 < best.2 {
                best = (f, bary, d2);
            }
        };
        try_face(face);
        for q in [b1.1, b2.1] {
            if q != u32::MAX {
                for &f in &self.vertex_faces[q as usize] {
                    try_face(f);
                }
            }
        }
        best
    }
}
