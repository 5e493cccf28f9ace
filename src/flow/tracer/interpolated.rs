//! The continuous field and its integrator (issue 13, item 4): the flow of a smooth field is a
//! diffeomorphism, tracing through per-face constant fields folds triangles.
//!
//! **Field.** A per-face field `V_f` (3-D, tangent) becomes one vector per vertex,
//! `W_v = P_v (sum_f A_f V_f / sum_f A_f)` over the faces at v, `P_v` the projection on the
//! plane normal to the area-weighted vertex normal. Inside face f the field is the linear
//! interpolation `V(b) = P_f sum_c b_c W_{f_c}`, continuous across edges up to the projection.
//!
//! **Integration.** With `grad lambda_c` in the face plane, the barycentric velocity is linear:
//! `db/dt = M_f b`, `(M_f)_{ck} = <grad lambda_c, W_{f_k}>` (rows sum to zero, so `sum b = 1`
//! is kept). Its solution `b(t) = exp(t M_f) b0` is evaluated by the Taylor polynomial of degree
//! 8. **Step control** (adaptive, no rejected steps since the ODE is linear in each face): with
//! `r = h ||M_f||_inf` the remainder is at most `r^9 / 9! / (1 - r / 10)` of `|b0|_inf`, so the
//! step is `h = r_tol / ||M_f||_inf` with `r_tol = min(1, (tolerance 9!)^(1/9))` (0.41 for the
//! default tolerance 1e-9): short steps where the field turns or shrinks quickly across the
//! face, one step where it is nearly constant. A step that leaves the face is cut exactly where
//! the first barycentric weight reaches zero (the first sign change on 16 sub-steps, then
//! bisection to 1e-13 of the step): the point lands on the edge and continues in the face
//! across it. On an edge or at a vertex the point enters the incident face that carries it
//! furthest, or slides along an edge with the interpolated field, in steps of at most a
//! quarter of the edge, when no face does (module doc of [`super`]).

use super::{Loc, Outcome, TraceOptions, TraceStats, Tracer};
use crate::mesh::topology::NO_FACE;
use crate::mesh::{Mesh, SurfacePoint, add, dot, norm, scale, sub};

/// Per-vertex vectors of a per-face field (module doc), one per vertex of `mesh`.
pub fn vertex_field(mesh: &Mesh, face_field: &[[f64; 3]]) -> Vec<[f64; 3]> {
    let mut w = vec![[0.0; 3]; mesh.n_vertices()];
    let mut wsum = vec![0.0; mesh.n_vertices()];
    let mut nrm = vec![[0.0; 3]; mesh.n_vertices()];
    for (f, t) in mesh.faces.iter().enumerate() {
        let n2 = mesh.face_normal_scaled(f);
        let a = 0.5 * norm(n2);
        for &v in t {
            let v = v as usize;
            w[v] = add(w[v], scale(face_field[f], a));
            wsum[v] += a;
            nrm[v] = add(nrm[v], n2);
        }
    }
    for v in 0..w.len() {
        if wsum[v] > 0.0 {
            w[v] = scale(w[v], 1.0 / wsum[v]);
        }
        let l = norm(nrm[v]);
        if l > 0.0 {
            let n = scale(nrm[v], 1.0 / l);
            w[v] = sub(w[v], scale(n, dot(w[v], n)));
        }
    }
    w
}

const TAYLOR: usize = 8;

/// A candidate face: id, start barycentrics, `M_f`, linearised distance.
type FaceStep = (usize, [f64; 3], [[f64; 3]; 3], f64);

/// Taylor coefficients `u_j = M^j b / j!`, j = 0..=TAYLOR.
fn taylor(m: &[[f64; 3]; 3], b: [f64; 3]) -> [[f64; 3]; TAYLOR + 1] {
    let mut u = [[0.0; 3]; TAYLOR + 1];
    u[0] = b;
    for j in 1..=TAYLOR {
        let p = u[j - 1];
        for c in 0..3 {
            u[j][c] = (m[c][0] * p[0] + m[c][1] * p[1] + m[c][2] * p[2]) / j as f64;
        }
    }
    u
}

fn eval(u: &[[f64; 3]; TAYLOR + 1], t: f64) -> [f64; 3] {
    let mut b = u[TAYLOR];
    for j in (0..TAYLOR).rev() {
        for c in 0..3 {
            b[c] = b[c] * t + u[j][c];
        }
    }
    b
}

/// `r_tol` of the module doc: the largest `r <= 1` with `r^9 / 9! / (1 - r / 10) <= tolerance`
/// (by the closed form of the leading term, then shrunk until the bound holds).
fn step_radius(tolerance: f64) -> f64 {
    const FACT9: f64 = 362_880.0;
    if tolerance.is_nan() || tolerance <= 0.0 {
        return 1e-3;
    }
    let mut r = (tolerance * FACT9).powf(1.0 / 9.0).min(1.0);
    while r > 1e-3 && r.powi(9) / FACT9 / (1.0 - r / 10.0) > tolerance {
        r *= 0.99;
    }
    r
}

fn min3(b: [f64; 3]) -> f64 {
    b[0].min(b[1]).min(b[2])
}

/// Normalise to sum 1 after clamping tiny negatives (and the `zero` component) to 0.
fn clean(mut b: [f64; 3], zero: Option<usize>) -> [f64; 3] {
    if let Some(c) = zero {
        b[c] = 0.0;
    }
    for x in &mut b {
        if *x < super::BTOL {
            *x = 0.0;
        }
    }
    let s: f64 = b.iter().sum();
    if s > 0.0 {
        for x in &mut b {
            *x /= s;
        }
    }
    b
}

impl Tracer<'_> {
    /// `M_f` of the module doc.
    fn face_matrix(&self, w: &[[f64; 3]], f: usize) -> [[f64; 3]; 3] {
        let g = &self.frames.hat_grads[f];
        let t = self.mesh.faces[f];
        let mut m = [[0.0; 3]; 3];
        for c in 0..3 {
            for k in 0..3 {
                m[c][k] = dot(g[c], w[t[k] as usize]);
            }
        }
        m
    }

    /// Interpolated 3-D field at `loc` (any incident face gives the same vector).
    fn field_at(&self, w: &[[f64; 3]], loc: Loc) -> [f64; 3] {
        match loc {
            Loc::Face(f, b) => {
                let t = self.mesh.faces[f as usize];
                (0..3).fold([0.0; 3], |s, c| add(s, scale(w[t[c] as usize], b[c])))
            }
            Loc::Edge(e, s) => {
                let [i, j] = self.topo.edges[e as usize];
                add(scale(w[i as usize], 1.0 - s), scale(w[j as usize], s))
            }
            Loc::Vertex(v) => w[v as usize],
        }
    }

    /// Trace one point along the vertex field `w` (see the module doc).
    pub(super) fn trace_one(
        &self,
        w: &[[f64; 3]],
        start: SurfacePoint,
        opts: &TraceOptions,
        stats: &mut TraceStats,
    ) -> SurfacePoint {
        let mut loc = self.classify(start);
        let mut tau = opts.time;
        let mut steps = 0;
        let outcome = 'outer: loop {
            if tau <= 0.0 {
                break Outcome::Done;
            }
            if steps >= opts.max_steps {
                stats.step_capped += 1;
                break Outcome::Done;
            }
            steps += 1;
            let faces: &[u32] = match &loc {
                Loc::Face(f, _) => std::slice::from_ref(f),
                Loc::Edge(e, _) => {
                    let ef = &self.topo.edge_faces[*e as usize];
                    if ef[1] == NO_FACE { &ef[..1] } else { &ef[..] }
                }
                Loc::Vertex(v) => &self.topo.vertex_faces[*v as usize],
            };
            // the face that carries the point furthest (linearised)
            let mut best: Option<FaceStep> = None;
            for &f in faces {
                let f = f as usize;
                let m = self.face_matrix(w, f);
                let b = self.bary_in(loc, f);
                let db = [dot(m[0], b), dot(m[1], b), dot(m[2], b)];
                // 3-D speed from the barycentric velocity: |sum_c db_c x_c|
                let p = self.mesh.face_points(f);
                let vel = add(
                    add(scale(p[0], db[0]), scale(p[1], db[1])),
                    scale(p[2], db[2]),
                );
                let speed = norm(vel);
                if speed == 0.0 || !speed.is_finite() {
                    continue;
                }
                let t = Self::exit_time(&b, &db);
                if t <= 1e-14 * tau.max(1e-300) {
                    continue;
                }
                let dist = t.min(tau) * speed;
                if best.as_ref().is_none_or(|x| dist > x.3) {
                    best = Some((f, b, m, dist));
                }
            }
            if let Some((f, mut b, m, _)) = best {
                let mnorm = m
                    .iter()
                    .map(|r| r[0].abs() + r[1].abs() + r[2].abs())
                    .fold(0.0, f64::max);
                let hmax = if mnorm > 0.0 {
                    step_radius(opts.tolerance) / mnorm
                } else {
                    f64::INFINITY
                };
                loop {
                    stats.segments += 1;
                    let h = tau.min(hmax);
                    let u = taylor(&m, b);
                    let end = eval(&u, h);
                    if min3(end) >= 0.0 {
                        b = clean(end, None);
                        tau -= h;
                        if tau <= 0.0 || steps >= opts.max_steps {
                            loc = self.loc_from_bary(f, b);
                            continue 'outer;
                        }
                        steps += 1;
                        continue;
                    }
                    // the step leaves the face: first sub-step with a negative weight, bisect
                    let mut lo = 0.0;
                    let mut hi = h;
                    for k in 1..=16 {
                        let t = h * k as f64 / 16.0;
                        if min3(eval(&u, t)) < 0.0 {
                            hi = t;
                            break;
                        }
                        lo = t;
                    }
                    while hi - lo > 1e-13 * h {
                        let mid = 0.5 * (lo + hi);
                        if min3(eval(&u, mid)) < 0.0 {
                            hi = mid;
                        } else {
                            lo = mid;
                        }
                    }
                    let x = eval(&u, hi);
                    let c0 = (0..3).fold(0, |a, c| if x[c] < x[a] { c } else { a });
                    let nb = clean(eval(&u, lo), Some(c0));
                    tau -= lo;
                    loc = self.loc_from_bary(f, nb);
                    continue 'outer;
                }
            }
            // no face carries the point: slide along an edge with the interpolated field
            let cands: Vec<(u32, f64)> = match &loc {
                Loc::Face(..) => break Outcome::Stationary,
                Loc::Edge(e, s) => vec![(*e, *s)],
                Loc::Vertex(v) => self.vertex_edges[*v as usize]
                    .iter()
                    .map(|&e| {
                        (
                            e,
                            if self.topo.edges[e as usize][0] == *v {
                                0.0
                            } else {
                                1.0
                            },
                        )
                    })
                    .collect(),
            };
            let wv = self.field_at(w, loc);
            let mut boundary_blocked = false;
            let mut best_edge: Option<(u32, f64, bool, f64, f64)> = None; // e, s0, towards j, speed, len
            for (e, s) in cands {
                let eu = e as usize;
                if self.topo.is_boundary_edge(eu) {
                    boundary_blocked = true;
                    continue;
                }
                let [i, j] = self.topo.edges[eu];
                let d = sub(
                    self.mesh.vertices[j as usize],
                    self.mesh.vertices[i as usize],
                );
                let len = norm(d);
                if len == 0.0 {
                    continue;
                }
                let sp = dot(wv, d) / len;
                if !sp.is_finite() {
                    continue;
                }
                let (speed, towards_j) = if sp > 0.0 && s < 1.0 {
                    (sp, true)
                } else if sp < 0.0 && s > 0.0 {
                    (-sp, false)
                } else {
                    continue;
                };
                if best_edge.as_ref().is_none_or(|x| speed > x.3) {
                    best_edge = Some((e, s, towards_j, speed, len));
                }
            }
            let Some((e, s0, towards_j, speed, len)) = best_edge else {
                break if boundary_blocked {
                    Outcome::Boundary
                } else {
                    Outcome::Stationary
                };
            };
            stats.segments += 1;
            let remaining = if towards_j { 1.0 - s0 } else { s0 };
            let ds = remaining.min(0.25);
            let t = ds * len / speed;
            if t <= tau && ds == remaining {
                tau -= t;
                loc = Loc::Vertex(self.topo.edges[e as usize][usize::from(towards_j)]);
            } else {
                let dt = t.min(tau);
                let step = dt * speed / len;
                tau -= dt;
                let s = if towards_j { s0 + step } else { s0 - step };
                loc = Loc::Edge(e, s.clamp(0.0, 1.0));
            }
        };
        match outcome {
            Outcome::Done => {}
            Outcome::Boundary => stats.stopped_at_boundary += 1,
            Outcome::Stationary => stats.stopped_stationary += 1,
        }
        self.to_point(loc)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::flow::tracer::trace_from_vertices;
    use crate::flow::untangle::flipped_faces;
    use crate::mesh::{cross, generate};

    /// A smooth non-isometric tangent field on the unit sphere: a rotation plus the tangential
    /// part of a constant push, sampled at face centroids and projected on the faces.
    fn swirl(m: &Mesh, amp: f64) -> Vec<[f64; 3]> {
        let axis = [0.2, -0.4, 1.0];
        let push = [0.6, 0.3, -0.2];
        (0..m.n_faces())
            .map(|f| {
                let x = m.face_centroid(f);
                let v = add(
                    scale(cross(axis, x), amp),
                    scale(sub(push, scale(x, dot(push, x))), amp),
                );
                let n = m.face_normal_scaled(f);
                let n = scale(n, 1.0 / norm(n));
                sub(v, scale(n, dot(v, n)))
            })
            .collect()
    }

    /// The flow of a smooth field maps the sphere's vertices without folding a face, at
    /// displacements of about ten edge lengths.
    #[test]
    fn the_interpolated_flow_does_not_fold() {
        let m = generate::icosphere(3);
        for amp in [0.5, 1.0] {
            let field = swirl(&m, amp);
            let lin = flipped_faces(&m, &m, &trace_from_vertices(&m, &field));
            assert!(lin.is_empty(), "amp {amp}: {} faces flipped", lin.len());
        }
    }

    /// The vertex field of a field sampled from a smooth one is close to that field at the
    /// vertices, and tangent there.
    #[test]
    fn vertex_field_is_tangent_and_close_to_the_smooth_field() {
        let m = generate::icosphere(4);
        let w = vertex_field(&m, &swirl(&m, 1.0));
        let axis = [0.2, -0.4, 1.0];
        let push = [0.6, 0.3, -0.2];
        let mut worst = 0.0f64;
        for (v, x) in m.vertices.iter().enumerate() {
            let exact = add(cross(axis, *x), sub(push, scale(*x, dot(push, *x))));
            assert!(dot(w[v], *x).abs() < 1e-2 * norm(exact).max(1e-3));
            worst = worst.max(norm(sub(w[v], exact)));
        }
        assert!(worst < 0.02, "worst vertex-field error {worst}");
    }

    #[test]
    fn step_radius_meets_its_bound() {
        for tol in [1e-15, 1e-12, 1e-9, 1e-6, 1e-3, 1.0] {
            let r = step_radius(tol);
            assert!(r > 0.0 && r <= 1.0);
            assert!(
                r.powi(9) / 362_880.0 / (1.0 - r / 10.0) <= tol,
                "tol {tol}: r {r}"
            );
            // and is not needlessly small: 10% more would break it unless capped at 1
            let r2 = 1.1 * r;
            assert!(r == 1.0 || r2.powi(9) / 362_880.0 / (1.0 - r2 / 10.0) > tol);
        }
        assert!((step_radius(1e-9) - 0.41).abs() < 0.01);
    }

    #[test]
    fn taylor_polynomial_matches_the_exponential_of_a_rotation() {
        // b' = M b with M a rotation generator: |b(t)| is kept, angle t.
        let m = [[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 0.0]];
        let u = taylor(&m, [1.0, 0.0, 0.5]);
        let b = eval(&u, 0.5);
        // truncation 0.5^9 / 9! ~ 5e-9
        assert!((b[0] - 0.5f64.cos()).abs() < 1e-8 && (b[1] - 0.5f64.sin()).abs() < 1e-8);
        assert_eq!(b[2], 0.5);
    }
}
