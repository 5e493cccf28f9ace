//! Closest point on a mesh's surface to a point of R^3 ([`SurfaceIndex`]): a uniform grid of
//! cells over the faces' bounding boxes, searched in growing shells around the query's cell.
//!
//! Exactness: after the cells of Chebyshev radius r around the cell of `p'` (the projection of
//! p on the grid's box) are searched, every other face lies in a cell at distance >= r * cell
//! from `p'`, hence from p (projection on a convex set does not increase distances to its
//! points); the search stops once the best distance is at most that bound, so the answer is the
//! closest point over all faces (ties to the first face found).

use super::{Mesh, SurfacePoint, closest_on_triangle, dot, sub};

/// The grid over one mesh's faces.
pub struct SurfaceIndex<'a> {
    mesh: &'a Mesh,
    origin: [f64; 3],
    cell: f64,
    dims: [usize; 3],
    /// CSR lists of face ids per cell (`x + dims[0] * (y + dims[1] * z)`).
    starts: Vec<u32>,
    faces: Vec<u32>,
}

impl<'a> SurfaceIndex<'a> {
    /// Builds the grid (cell edge 1.5 mean edge lengths, at most 8 cells per face).
    pub fn new(mesh: &'a Mesh) -> SurfaceIndex<'a> {
        let (mut lo, mut hi) = ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3]);
        for p in &mesh.vertices {
            for d in 0..3 {
                lo[d] = lo[d].min(p[d]);
                hi[d] = hi[d].max(p[d]);
            }
        }
        if mesh.vertices.is_empty() {
            (lo, hi) = ([0.0; 3], [0.0; 3]);
        }
        let ext: Vec<f64> = (0..3).map(|d| (hi[d] - lo[d]).max(1e-12)).collect();
        let nf = mesh.n_faces().max(1) as f64;
        let mut edge_sum = 0.0;
        for f in 0..mesh.n_faces() {
            let [a, b, _] = mesh.face_points(f);
            let e = sub(b, a);
            edge_sum += dot(e, e).sqrt();
        }
        let mean_edge = edge_sum / nf;
        // About 1.5 mean edges a cell (a surface fills little of its box, so one cell per face
        // of the box's volume would put hundreds of faces in a cell), at most 8 cells a face.
        let cell = (1.5 * mean_edge)
            .max((ext[0] * ext[1] * ext[2] / (8.0 * nf)).cbrt())
            .max(ext.iter().fold(0.0f64, |a, &b| a.max(b)) / 1024.0)
            .max(1e-12);
        let dims = [0, 1, 2].map(|d| ((ext[d] / cell).ceil() as usize).clamp(1, 1025));
        let n_cells = dims[0] * dims[1] * dims[2];
        let cell_range = |lo_p: [f64; 3], hi_p: [f64; 3]| {
            let r = |d: usize, x: f64| {
                (((x - lo[d]) / cell).floor().max(0.0) as usize).min(dims[d] - 1)
            };
            (
                [0, 1, 2].map(|d| r(d, lo_p[d])),
                [0, 1, 2].map(|d| r(d, hi_p[d])),
            )
        };
        let face_box = |f: usize| {
            let pts = mesh.face_points(f);
            let mut b = (pts[0], pts[0]);
            for p in &pts[1..] {
                for (d, &x) in p.iter().enumerate() {
                    b.0[d] = b.0[d].min(x);
                    b.1[d] = b.1[d].max(x);
                }
            }
            cell_range(b.0, b.1)
        };
        let mut counts = vec![0u32; n_cells + 1];
        let each_cell = |f: usize, visit: &mut dyn FnMut(usize)| {
            let (a, b) = face_box(f);
            for z in a[2]..=b[2] {
                for y in a[1]..=b[1] {
                    for x in a[0]..=b[0] {
                        visit(x + dims[0] * (y + dims[1] * z));
                    }
                }
            }
        };
        for f in 0..mesh.n_faces() {
            each_cell(f, &mut |c| counts[c + 1] += 1);
        }
        for c in 0..n_cells {
            counts[c + 1] += counts[c];
        }
        let mut fill = counts.clone();
        let mut faces = vec![0u32; counts[n_cells] as usize];
        for f in 0..mesh.n_faces() {
            each_cell(f, &mut |c| {
                faces[fill[c] as usize] = f as u32;
                fill[c] += 1;
            });
        }
        SurfaceIndex {
            mesh,
            origin: lo,
            cell,
            dims,
            starts: counts,
            faces,
        }
    }

    /// The closest surface point to `p` and its squared distance; `None` for a mesh without faces.
    pub fn closest(&self, p: [f64; 3]) -> Option<(SurfacePoint, f64)> {
        if self.mesh.faces.is_empty() {
            return None;
        }
        let c: [usize; 3] = [0, 1, 2].map(|d| {
            (((p[d] - self.origin[d]) / self.cell).floor().max(0.0) as usize).min(self.dims[d] - 1)
        });
        let mut best: Option<(SurfacePoint, f64)> = None;
        let max_r = *self.dims.iter().max().unwrap_or(&1);
        for r in 0..=max_r {
            let lo = [0, 1, 2].map(|d| c[d].saturating_sub(r));
            let hi = [0, 1, 2].map(|d| (c[d] + r).min(self.dims[d] - 1));
            for z in lo[2]..=hi[2] {
                for y in lo[1]..=hi[1] {
                    for x in lo[0]..=hi[0] {
                        let on_shell = [x, y, z]
                            .iter()
                            .zip(&c)
                            .any(|(&i, &ci)| i.abs_diff(ci) == r);
                        if !on_shell {
                            continue;
                        }
                        let cell = x + self.dims[0] * (y + self.dims[1] * z);
                        let (s, e) = (self.starts[cell] as usize, self.starts[cell + 1] as usize);
                        for &f in &self.faces[s..e] {
                            let [a, b, cc] = self.mesh.face_points(f as usize);
                            let bary = closest_on_triangle(p, a, b, cc);
                            let q = [0, 1, 2]
                                .map(|d| bary[0] * a[d] + bary[1] * b[d] + bary[2] * cc[d]);
                            let v = sub(q, p);
                            let d2 = dot(v, v);
                            if best.as_ref().is_none_or(|(_, bd)| d2 < *bd) {
                                best = Some((SurfacePoint { face: f, bary }, d2));
                            }
                        }
                    }
                }
            }
            if let Some((_, d2)) = best {
                let bound = r as f64 * self.cell;
                if d2 <= bound * bound {
                    break;
                }
            }
        }
        best
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::linalg::rng::Rng;
    use crate::mesh::generate::{icosphere, torus};

    /// Brute force over every face: the independent answer.
    fn brute(m: &Mesh, p: [f64; 3]) -> f64 {
        (0..m.n_faces())
            .map(|f| {
                let [a, b, c] = m.face_points(f);
                let w = closest_on_triangle(p, a, b, c);
                let q = [0, 1, 2].map(|d| w[0] * a[d] + w[1] * b[d] + w[2] * c[d]);
                let v = sub(q, p);
                dot(v, v)
            })
            .fold(f64::INFINITY, f64::min)
    }

    #[test]
    fn the_grid_finds_the_brute_force_closest_point() {
        let mut rng = Rng::new(7);
        for m in [icosphere(3), torus(2.0, 0.5, 40, 20)] {
            let idx = SurfaceIndex::new(&m);
            for _ in 0..300 {
                // inside, near and far outside the bounding box
                let s = [0.5, 2.0, 8.0][rng.below(3)];
                let p = [0, 1, 2].map(|_| s * (2.0 * rng.uniform() - 1.0) * 2.5);
                let (sp, d2) = idx.closest(p).expect("faces");
                assert!((d2 - brute(&m, p)).abs() <= 1e-12 * (1.0 + d2), "{p:?}");
                let q = sp.position(&m);
                let v = sub(q, p);
                assert!((dot(v, v) - d2).abs() <= 1e-9 * (1.0 + d2));
            }
        }
    }

    #[test]
    fn a_vertex_is_its_own_closest_point() {
        let m = icosphere(2);
        let idx = SurfaceIndex::new(&m);
        for &v in &m.vertices {
            let (sp, d2) = idx.closest(v).expect("faces");
            assert!(d2 < 1e-24);
            let q = sp.position(&m);
            assert!(dot(sub(q, v), sub(q, v)) < 1e-24);
        }
    }
}
