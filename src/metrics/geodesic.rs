//! Geodesic distances by the heat method (Crane, Weischedel, Wardetzky 2013, "Geodesics in heat").
//!
//! For a source point `p` on a mesh with cotangent stiffness `L` (n x n, PSD, weak form) and
//! lumped mass `A` (n x n diagonal):
//! 1. heat flow, one backward-Euler step: `(A + t L) u = delta_p`, with `delta_p` the barycentric
//!    weights of `p` on its face's three vertices (the weak-form Dirac), `t = m h^2`, `h` the mean
//!    edge length, `m = time_factor` (1 by default, the paper's choice);
//! 2. per face `f`, `X_f = -grad u / |grad u|` (`X_f = 0` where the gradient vanishes);
//! 3. Poisson: `(L + eps A) phi = b`, `b_i = sum_f area_f <grad psi_i|_f, X_f>` (the weak
//!    divergence with the sign of the PSD `L`), `eps = 1e-6 / area` only removes the constant
//!    kernel; `phi` is shifted so that it vanishes at `p`;
//! 4. `d_i = max(phi_i, |x_i - p|)`: the chord is a lower bound of the geodesic distance, and this
//!    corrects the heat method's underestimate near the source (smoothing over ~sqrt(t)), which
//!    otherwise made mean errors of good maps (~1-2 edges) 4-6% lower than exact MMP.
//!
//! Both matrices have the pattern of `L`: one symbolic analysis, two numeric Cholesky
//! factorisations, done once per mesh ([`HeatGeodesics::new`]). Sources are solved in blocks of
//! right-hand sides (`Par::Seq` inside each solve, rayon over blocks; NOTES-numerics). Distances
//! to vertices of another connected component than the source are `f64::INFINITY`.
//!
//! Accuracy (tests below, vertex sources): on the unit icosphere the mean / max absolute error
//! against great-circle distances is 0.65% / 1.6% of pi at 642 vertices and 0.40% / 0.93% at
//! 2562. Within 1.5 mean edge lengths of the source the plain heat method is 12.7% low
//! (relative); with the chord bound 0.13% (642) and 0.03% (2562). On 5 SCAPE pairs x 2 pyFM
//! maps the mean geodesic errors agree with exact MMP (`peers/eval_map.py`) within 3% (they
//! were up to 6.3% low without the bound).

use super::MetricsError;
use crate::cancel::CancelToken;
use crate::linalg::{SparseLlt, assemble};
use crate::mesh::{Mesh, SurfacePoint, add, cross, dot, norm, scale, sub};
use crate::spectral::lumped_mass;
use crate::spectral::operators::cotangent_stiffness_triplets;
use faer::{Mat, MatRef};
use rayon::prelude::*;
use sprs::TriMat;

/// Options of the heat method.
#[derive(Clone, Debug, PartialEq)]
pub struct HeatOptions {
    /// `m` in `t = m h^2`.
    pub time_factor: f64,
    /// Right-hand sides per block solve.
    pub block: usize,
    /// Return `max(phi_i, |x_i - p|)` (step 4 of the module doc); `false` gives the plain heat
    /// method clamped at 0.
    pub chord_bound: bool,
}

impl Default for HeatOptions {
    fn default() -> Self {
        HeatOptions {
            time_factor: 1.0,
            block: 32,
            chord_bound: true,
        }
    }
}

/// A source of a distance field: a point given by up to three vertices and weights (sum 1).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PointSource {
    pub vertices: [u32; 3],
    pub weights: [f64; 3],
}

impl PointSource {
    pub fn vertex(v: u32) -> PointSource {
        PointSource {
            vertices: [v, v, v],
            weights: [1.0, 0.0, 0.0],
        }
    }
    pub fn point(mesh: &Mesh, p: &SurfacePoint) -> PointSource {
        PointSource {
            vertices: mesh.faces[p.face as usize],
            weights: p.bary,
        }
    }
    /// Value of a vertex function at the point (barycentric interpolation).
    #[inline]
    pub fn interpolate(&self, f: &[f64]) -> f64 {
        let mut s = 0.0;
        for c in 0..3 {
            if self.weights[c] != 0.0 {
                s += self.weights[c] * f[self.vertices[c] as usize];
            }
        }
        s
    }
}

/// The cached heat-method solver of one mesh.
pub struct HeatGeodesics {
    heat: SparseLlt,
    poisson: SparseLlt,
    faces: Vec<[u32; 3]>,
    vertices: Vec<[f64; 3]>,
    face_area: Vec<f64>,
    /// Gradients of the three hat functions of each face (constant per face).
    grads: Vec<[[f64; 3]; 3]>,
    /// Connected-component label of every vertex.
    component: Vec<u32>,
    n: usize,
    /// Heat time `t = m h^2`.
    pub t: f64,
    pub block: usize,
    pub chord_bound: bool,
}

/// Connected components of the vertex graph of the faces (isolated vertices are their own): the
/// smallest vertex id of each vertex's component.
pub fn vertex_components(mesh: &Mesh) -> Vec<u32> {
    crate::linalg::vertex_component_roots(mesh.n_vertices(), &mesh.faces)
}

impl HeatGeodesics {
    /// Factorise `A + t L` and `L + eps A` of `mesh` (which must be validated: indices in range,
    /// no degenerate faces).
    pub fn new(mesh: &Mesh, opts: &HeatOptions) -> Result<HeatGeodesics, MetricsError> {
        let n = mesh.n_vertices();
        if n == 0 || mesh.n_faces() == 0 {
            return Err(MetricsError::InvalidMesh("the mesh has no faces".into()));
        }
        if let Some((f, _)) = mesh
            .faces
            .iter()
            .enumerate()
            .find(|(_, t)| t.iter().any(|&v| v as usize >= n))
        {
            return Err(MetricsError::InvalidMesh(format!(
                "face {f} has a vertex index out of range"
            )));
        }
        let mut h = 0.0;
        for f in 0..mesh.n_faces() {
            let p = mesh.face_points(f);
            for c in 0..3 {
                h += norm(sub(p[(c + 1) % 3], p[c]));
            }
        }
        h /= 3.0 * mesh.n_faces() as f64;
        let t = opts.time_factor * h * h;
        let area = mesh.area();
        if !(t > 0.0 && t.is_finite() && area > 0.0) {
            return Err(MetricsError::InvalidMesh(
                "non-positive or non-finite edge lengths".into(),
            ));
        }
        let eps = 1e-6 / area;
        let stiff = cotangent_stiffness_triplets(mesh);
        let mass = lumped_mass(mesh);
        let build = |a: f64, b: f64| {
            // a * A + b * L, lower triangle only.
            let mut tri = TriMat::with_capacity((n, n), stiff.nnz() / 2 + n);
            for (&v, (i, j)) in stiff.triplet_iter() {
                if i >= j {
                    tri.add_triplet(i, j, b * v);
                }
            }
            for (i, &m) in mass.iter().enumerate() {
                tri.add_triplet(i, i, a * m);
            }
            assemble(&tri)
        };
        let heat_m = build(1.0, t);
        let poisson_m = build(eps, 1.0);
        let heat = SparseLlt::new(&heat_m).map_err(|e| MetricsError::Factorisation {
            matrix: "A + t L",
            reason: e.to_string(),
        })?;
        // Same pattern as the heat matrix: the symbolic analysis is reused.
        let poisson = heat
            .refactor(&poisson_m)
            .map_err(|e| MetricsError::Factorisation {
                matrix: "L + eps A",
                reason: e.to_string(),
            })?;
        let mut grads = Vec::with_capacity(mesh.n_faces());
        let mut face_area = Vec::with_capacity(mesh.n_faces());
        for f in 0..mesh.n_faces() {
            let p = mesh.face_points(f);
            let nrm = cross(sub(p[1], p[0]), sub(p[2], p[0]));
            let twice = norm(nrm);
            let mut g = [[0.0; 3]; 3];
            if twice > 0.0 {
                let nu = scale(nrm, 1.0 / twice);
                for (c, gc) in g.iter_mut().enumerate() {
                    // grad psi_c = (N x e_c) / (2 area), e_c the CCW edge opposite corner c.
                    let e = sub(p[(c + 2) % 3], p[(c + 1) % 3]);
                    *gc = scale(cross(nu, e), 1.0 / twice);
                }
            }
            grads.push(g);
            face_area.push(0.5 * twice);
        }
        Ok(HeatGeodesics {
            heat,
            poisson,
            faces: mesh.faces.clone(),
            vertices: mesh.vertices.clone(),
            face_area,
            grads,
            component: vertex_components(mesh),
            n,
            t,
            block: opts.block.max(1),
            chord_bound: opts.chord_bound,
        })
    }

    pub fn n_vertices(&self) -> usize {
        self.n
    }

    /// Distance fields of a block of sources: an n x b matrix, column j = distances from
    /// `sources[j]` to every vertex. Sequential; callers parallelise over blocks.
    pub fn distances(&self, sources: &[PointSource]) -> Mat<f64> {
        let n = self.n;
        let b = sources.len();
        let mut u = Mat::<f64>::zeros(n, b);
        for (j, s) in sources.iter().enumerate() {
            for c in 0..3 {
                u[(s.vertices[c] as usize, j)] += s.weights[c];
            }
        }
        self.heat.solve_in_place(u.as_mut());
        let mut rhs = Mat::<f64>::zeros(n, b);
        for j in 0..b {
            let uc = u.col(j);
            let mut bc = rhs.col_mut(j);
            for (f, tri) in self.faces.iter().enumerate() {
                let g = &self.grads[f];
                let mut grad = [0.0; 3];
                for c in 0..3 {
                    let w = uc[tri[c] as usize];
                    for d in 0..3 {
                        grad[d] += w * g[c][d];
                    }
                }
                let len = norm(grad);
                if len <= 0.0 || !len.is_finite() {
                    continue;
                }
                let x = scale(grad, -1.0 / len);
                for c in 0..3 {
                    bc[tri[c] as usize] += self.face_area[f] * dot(g[c], x);
                }
            }
        }
        drop(u);
        self.poisson.solve_in_place(rhs.as_mut());
        for (j, s) in sources.iter().enumerate() {
            let mut col = rhs.col_mut(j);
            let comp = self.component[s.vertices[0] as usize];
            let mut shift = 0.0;
            let mut p = [0.0; 3];
            for c in 0..3 {
                shift += s.weights[c] * col[s.vertices[c] as usize];
                p = add(
                    p,
                    scale(self.vertices[s.vertices[c] as usize], s.weights[c]),
                );
            }
            for i in 0..n {
                col[i] = if self.component[i] == comp {
                    let lower = if self.chord_bound {
                        norm(sub(self.vertices[i], p))
                    } else {
                        0.0
                    };
                    (col[i] - shift).max(lower)
                } else {
                    f64::INFINITY
                };
            }
        }
        rhs
    }

    /// Apply `visit(first_index, distances)` to every block of sources, blocks in parallel
    /// (rayon), and return the results in source order. `distances` is n x block.
    /// Checks `cancel` before each block.
    pub fn for_each_block<R: Send>(
        &self,
        sources: &[PointSource],
        cancel: &CancelToken,
        visit: impl Fn(usize, MatRef<'_, f64>) -> R + Sync,
    ) -> Result<Vec<R>, MetricsError> {
        for s in sources {
            if s.vertices.iter().any(|&v| v as usize >= self.n) {
                return Err(MetricsError::InvalidMesh(format!(
                    "geodesic source vertex {:?} out of range (n = {})",
                    s.vertices, self.n
                )));
            }
        }
        sources
            .par_chunks(self.block)
            .enumerate()
            .map(|(k, chunk)| {
                cancel.check()?;
                let d = self.distances(chunk);
                Ok(visit(k * self.block, d.as_ref()))
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::generate;

    fn great_circle(a: [f64; 3], b: [f64; 3]) -> f64 {
        norm(cross(a, b)).atan2(dot(a, b))
    }

    /// Mean and max absolute error (in units of pi) over all vertices for a few sources.
    fn sphere_errors(sub: usize) -> (f64, f64) {
        let m = generate::icosphere(sub);
        let g = HeatGeodesics::new(&m, &HeatOptions::default()).unwrap();
        let srcs: Vec<PointSource> = [0u32, 7, 100]
            .iter()
            .map(|&v| PointSource::vertex(v))
            .collect();
        let d = g.distances(&srcs);
        let (mut sum, mut max, mut cnt) = (0.0, 0.0f64, 0.0);
        for (j, s) in srcs.iter().enumerate() {
            let p = m.vertices[s.vertices[0] as usize];
            for i in 0..m.n_vertices() {
                let e = (d[(i, j)] - great_circle(p, m.vertices[i])).abs() / std::f64::consts::PI;
                sum += e;
                cnt += 1.0;
                max = max.max(e);
            }
        }
        (sum / cnt, max)
    }

    #[test]
    fn sphere_heat_distances_match_great_circles_and_converge() {
        let (mean3, max3) = sphere_errors(3);
        let (mean4, max4) = sphere_errors(4);
        eprintln!("icosphere(3): mean {mean3} max {max3}; icosphere(4): mean {mean4} max {max4}");
        assert!(mean4 < 0.02, "mean error {mean4} of pi at 2562 vertices");
        assert!(max4 < 0.04, "max error {max4} of pi at 2562 vertices");
        assert!(mean4 < 0.8 * mean3, "no convergence: {mean3} -> {mean4}");
        assert!(max4 < max3, "no convergence of the max: {max3} -> {max4}");
    }

    /// Mean relative error `|d - gc| / gc` over the vertices within `rings` mean edge lengths
    /// of three vertex sources (the source itself excluded).
    fn near_source_relative_error(sub: usize, rings: f64, chord_bound: bool) -> f64 {
        let m = generate::icosphere(sub);
        let opts = HeatOptions {
            chord_bound,
            ..Default::default()
        };
        let g = HeatGeodesics::new(&m, &opts).unwrap();
        let h = g.t.sqrt();
        let srcs: Vec<PointSource> = [0u32, 7, 100]
            .iter()
            .map(|&v| PointSource::vertex(v))
            .collect();
        let d = g.distances(&srcs);
        let (mut sum, mut cnt) = (0.0, 0.0);
        for (j, s) in srcs.iter().enumerate() {
            let p = m.vertices[s.vertices[0] as usize];
            for i in 0..m.n_vertices() {
                let gc = great_circle(p, m.vertices[i]);
                if gc > 1e-9 && gc <= rings * h {
                    sum += (d[(i, j)] - gc).abs() / gc;
                    cnt += 1.0;
                }
            }
        }
        assert!(cnt > 0.0);
        sum / cnt
    }

    #[test]
    fn chord_bound_fixes_the_short_distance_underestimate() {
        // The plain heat method smooths over ~sqrt(t) = h and reads short distances low; the
        // chord is a lower bound of the geodesic, so max(heat, chord) can only move towards it.
        for sub in [3, 4] {
            let plain1 = near_source_relative_error(sub, 1.5, false);
            let fixed1 = near_source_relative_error(sub, 1.5, true);
            let plain3 = near_source_relative_error(sub, 3.0, false);
            let fixed3 = near_source_relative_error(sub, 3.0, true);
            eprintln!(
                "icosphere({sub}): relative error within 1.5 h: plain {plain1:.4} chord {fixed1:.4}; \
                 within 3 h: plain {plain3:.4} chord {fixed3:.4}"
            );
            assert!(fixed1 < 0.5 * plain1, "{fixed1} vs {plain1}");
            assert!(fixed1 < 0.02, "1-ring relative error {fixed1}");
            assert!(fixed3 <= plain3 + 1e-12, "{fixed3} vs {plain3}");
        }
    }

    #[test]
    fn point_source_between_vertices_and_block_order() {
        // A source at a face centroid: distances are the same whichever block it lands in.
        let m = generate::icosphere(3);
        let g = HeatGeodesics::new(
            &m,
            &HeatOptions {
                block: 3,
                ..Default::default()
            },
        )
        .unwrap();
        let srcs: Vec<PointSource> = (0..8)
            .map(|f| {
                PointSource::point(
                    &m,
                    &SurfacePoint {
                        face: f * 31,
                        bary: [1.0 / 3.0; 3],
                    },
                )
            })
            .collect();
        let cancel = CancelToken::never();
        let cols = g
            .for_each_block(&srcs, &cancel, |start, d| (start, d.to_owned()))
            .unwrap();
        let all = g.distances(&srcs);
        for (start, d) in cols {
            for j in 0..d.ncols() {
                let s = srcs[start + j];
                // Read back at the source, the linear interpolation of the field is that of the
                // distances of the face's corners, which the chord bound makes at least the
                // chords |x_c - p| (and the heat distance is close to them there).
                let at = s.interpolate(d.col(j).try_as_col_major().unwrap().as_slice());
                let fp = m.face_points(s_face(&m, &s));
                let centroid = scale(add(add(fp[0], fp[1]), fp[2]), 1.0 / 3.0);
                let chords: f64 = fp.iter().map(|&x| norm(sub(x, centroid))).sum::<f64>() / 3.0;
                assert!(
                    at >= chords - 1e-12 && at <= 1.1 * chords,
                    "distance {at} at the source, chords {chords}"
                );
                for i in 0..m.n_vertices() {
                    assert!((d[(i, j)] - all[(i, start + j)]).abs() < 1e-12);
                }
                // The centroid of a face: error against great circles below 5% of pi.
                let c = m.face_points(s_face(&m, &s));
                let p = crate::mesh::scale(
                    crate::mesh::add(crate::mesh::add(c[0], c[1]), c[2]),
                    1.0 / 3.0,
                );
                let p = scale(p, 1.0 / norm(p));
                for i in 0..m.n_vertices() {
                    let e = (d[(i, j)] - great_circle(p, m.vertices[i])).abs();
                    assert!(e < 0.05 * std::f64::consts::PI, "error {e}");
                }
            }
        }
        cancel.cancel();
        assert!(matches!(
            g.for_each_block(&srcs, &cancel, |_, _| ()),
            Err(MetricsError::Canceled(_))
        ));
    }

    fn s_face(m: &Mesh, s: &PointSource) -> usize {
        m.faces.iter().position(|f| *f == s.vertices).unwrap()
    }

    #[test]
    fn other_components_are_unreachable() {
        let a = generate::icosphere(2);
        let b = a.transformed(
            generate::rotation([0.0, 0.0, 1.0], 0.0),
            1.0,
            [5.0, 0.0, 0.0],
        );
        let off = a.n_vertices() as u32;
        let mut m = a.clone();
        m.vertices.extend(b.vertices);
        m.faces
            .extend(b.faces.iter().map(|f| [f[0] + off, f[1] + off, f[2] + off]));
        let g = HeatGeodesics::new(&m, &HeatOptions::default()).unwrap();
        let d = g.distances(&[PointSource::vertex(0)]);
        assert!(d[(off as usize, 0)].is_infinite());
        assert!(d[(1, 0)].is_finite());
    }
}
