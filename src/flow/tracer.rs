//! Flow tracer of paper §6: integrates `d/dt p = V(p)` for time `t_end` (1 for the map T_C) on a
//! triangle mesh with a per-face constant field V.
//!
//! A point is inside a face, on an edge, or at a vertex:
//! - **face**: follow V_f in a straight line (barycentric velocity `<grad lambda_c, V_f>`) to the
//!   face's border or until the time runs out;
//! - **edge**: move into whichever incident face carries the point (the one that goes furthest,
//!   which is the face we did not come from when the field crosses the edge); if neither does, slide
//!   along the edge with the average of the two faces' fields projected on the edge, up to a vertex;
//! - **vertex**: try every incident face and take the one that goes furthest; if none moves the
//!   point, slide along the incident interior edge with the largest interpolated speed.
//!
//! The point stops when the time runs out, when no direction moves it (a sink of the field), when
//! it meets a boundary edge it cannot leave through a face (no sliding along boundaries), or after
//! `max_steps` segments (counted in [`TraceStats`]). Every source point is traced independently, in
//! parallel (rayon), in chunks that poll a cancellation flag.

use crate::cancel::{CancelToken, Canceled};
use crate::mesh::topology::NO_FACE;
use crate::mesh::{Mesh, SurfacePoint, Topology, dot, norm, sub};
use crate::vectorfield::FaceFrames;
use rayon::prelude::*;

mod interpolated;
pub use interpolated::vertex_field;

/// How the per-face field is read by the tracer.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum FieldInterpolation {
    /// Vertex vectors interpolated linearly inside each face, integrated exactly
    /// ([`interpolated`] module doc). Default: the flow of a continuous field does not fold.
    #[default]
    Vertex,
    /// The per-face constant field, straight segments (paper §6).
    PerFace,
}

/// Options of the tracer.
#[derive(Clone, Debug)]
pub struct TraceOptions {
    /// Integration time.
    pub time: f64,
    pub interpolation: FieldInterpolation,
    /// Segment cap per point.
    pub max_steps: usize,
    /// Points per parallel chunk (cancellation is polled between chunks).
    pub chunk: usize,
}

impl Default for TraceOptions {
    fn default() -> Self {
        TraceOptions {
            time: 1.0,
            interpolation: FieldInterpolation::Vertex,
            max_steps: 10_000,
            chunk: 512,
        }
    }
}

/// Counters over all traced points.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct TraceStats {
    /// Points that reached the segment cap before the time ran out.
    pub step_capped: usize,
    /// Points stopped early at a boundary edge.
    pub stopped_at_boundary: usize,
    /// Points stopped early where no direction moves them (sinks).
    pub stopped_stationary: usize,
    /// Total segments.
    pub segments: usize,
}

/// Where a point is.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Loc {
    Face(u32, [f64; 3]),
    /// Edge id, parameter s in (0, 1) from `edges[e][0]` to `edges[e][1]`.
    Edge(u32, f64),
    Vertex(u32),
}

const BTOL: f64 = 1e-12;

/// A candidate straight move: face, start barycentrics, barycentric velocity, exit time, distance.
type FaceMove = (usize, [f64; 3], [f64; 3], f64, f64);

/// Precomputed geometry of the target mesh for tracing.
pub struct Tracer<'a> {
    mesh: &'a Mesh,
    topo: Topology,
    frames: FaceFrames,
    /// Incident edges of each vertex.
    vertex_edges: Vec<Vec<u32>>,
}

enum Outcome {
    Done,
    Boundary,
    Stationary,
}

impl<'a> Tracer<'a> {
    pub fn new(mesh: &'a Mesh) -> Tracer<'a> {
        let topo = Topology::new(mesh);
        let frames = FaceFrames::new(mesh);
        let mut vertex_edges = vec![Vec::new(); mesh.n_vertices()];
        for (e, [i, j]) in topo.edges.iter().enumerate() {
            vertex_edges[*i as usize].push(e as u32);
            vertex_edges[*j as usize].push(e as u32);
        }
        Tracer {
            mesh,
            topo,
            frames,
            vertex_edges,
        }
    }

    pub fn topology(&self) -> &Topology {
        &self.topo
    }

    fn classify(&self, p: SurfacePoint) -> Loc {
        let f = p.face as usize;
        let mut b = p.bary;
        for x in &mut b {
            if *x < BTOL {
                *x = 0.0;
            }
        }
        let s: f64 = b.iter().sum();
        for x in &mut b {
            *x /= s;
        }
        self.loc_from_bary(f, b)
    }

    fn loc_from_bary(&self, f: usize, b: [f64; 3]) -> Loc {
        let tri = self.mesh.faces[f];
        let zeros: Vec<usize> = (0..3).filter(|&c| b[c] <= BTOL).collect();
        match zeros.len() {
            0 => Loc::Face(f as u32, b),
            1 => {
                let c = zeros[0];
                let e = self.topo.face_edges[f][c];
                let [_, j] = self.topo.edges[e as usize];
                let cj = (0..3).find(|&q| tri[q] == j).unwrap_or((c + 2) % 3);
                let s = b[cj] / (b[(c + 1) % 3] + b[(c + 2) % 3]);
                Loc::Edge(e, s)
            }
            _ => {
                let c = (0..3).fold(0, |m, q| if b[q] > b[m] { q } else { m });
                Loc::Vertex(tri[c])
            }
        }
    }

    /// Barycentric coordinates of `loc` in face `f` (which must contain it).
    fn bary_in(&self, loc: Loc, f: usize) -> [f64; 3] {
        let tri = self.mesh.faces[f];
        match loc {
            Loc::Face(_, b) => b,
            Loc::Edge(e, s) => {
                let [i, j] = self.topo.edges[e as usize];
                let mut b = [0.0; 3];
                for c in 0..3 {
                    if tri[c] == i {
                        b[c] = 1.0 - s;
                    } else if tri[c] == j {
                        b[c] = s;
                    }
                }
                b
            }
            Loc::Vertex(v) => {
                let mut b = [0.0; 3];
                for c in 0..3 {
                    if tri[c] == v {
                        b[c] = 1.0;
                    }
                }
                b
            }
        }
    }

    fn to_point(&self, loc: Loc) -> SurfacePoint {
        let face = match loc {
            Loc::Face(f, _) => f,
            Loc::Edge(e, _) => self.topo.edge_faces[e as usize][0],
            Loc::Vertex(v) => self.topo.vertex_faces[v as usize][0],
        };
        SurfacePoint {
            face,
            bary: self.bary_in(loc, face as usize),
        }
    }

    /// Exit time of the straight motion from `b` with barycentric velocity `db` (inf if none).
    fn exit_time(b: &[f64; 3], db: &[f64; 3]) -> f64 {
        let mut t = f64::INFINITY;
        for c in 0..3 {
            if db[c] < 0.0 {
                t = t.min((b[c].max(0.0)) / -db[c]);
            }
        }
        t
    }

    /// Trace one point for time `opts.time`; returns the end point and its outcome.
    fn trace_one(
        &self,
        field: &[[f64; 3]],
        start: SurfacePoint,
        opts: &TraceOptions,
        stats: &mut TraceStats,
    ) -> SurfacePoint {
        let mut loc = self.classify(start);
        let mut tau = opts.time;
        let mut steps = 0;
        let outcome = loop {
            if tau <= 0.0 {
                break Outcome::Done;
            }
            if steps >= opts.max_steps {
                stats.step_capped += 1;
                break Outcome::Done;
            }
            steps += 1;
            // candidate faces
            let faces: &[u32] = match &loc {
                Loc::Face(f, _) => std::slice::from_ref(f),
                Loc::Edge(e, _) => {
                    let ef = &self.topo.edge_faces[*e as usize];
                    if ef[1] == NO_FACE { &ef[..1] } else { &ef[..] }
                }
                Loc::Vertex(v) => &self.topo.vertex_faces[*v as usize],
            };
            let mut best: Option<FaceMove> = None;
            for &f in faces {
                let f = f as usize;
                let v = field[f];
                let speed = norm(v);
                if speed == 0.0 || !speed.is_finite() {
                    continue;
                }
                let g = &self.frames.hat_grads[f];
                let db = [dot(g[0], v), dot(g[1], v), dot(g[2], v)];
                let b = self.bary_in(loc, f);
                let t = Self::exit_time(&b, &db);
                if t <= 1e-14 * tau.max(1e-300) {
                    continue;
                }
                let dist = t.min(tau) * speed;
                if best.as_ref().is_none_or(|x| dist > x.4) {
                    best = Some((f, b, db, t, dist));
                }
            }
            if let Some((f, b, db, t, _)) = best {
                stats.segments += 1;
                let dt = t.min(tau);
                let mut nb = [b[0] + dt * db[0], b[1] + dt * db[1], b[2] + dt * db[2]];
                if t <= tau {
                    // exit: snap the components that reached zero
                    for c in 0..3 {
                        if db[c] < 0.0 && (b[c] / -db[c] - t).abs() <= 1e-12 * t.max(1.0) {
                            nb[c] = 0.0;
                        }
                    }
                }
                for x in &mut nb {
                    if *x < BTOL {
                        *x = 0.0;
                    }
                }
                let s: f64 = nb.iter().sum();
                for x in &mut nb {
                    *x /= s;
                }
                tau -= dt;
                loc = self.loc_from_bary(f, nb);
                continue;
            }
            // no face carries the point: slide along an edge
            let mut best_edge: Option<(u32, u32, f64, f64)> = None; // edge, from-vertex end s0, speed, length
            let cands: Vec<(u32, f64)> = match &loc {
                Loc::Face(..) => break Outcome::Stationary,
                Loc::Edge(e, s) => vec![(*e, *s)],
                Loc::Vertex(v) => self.vertex_edges[*v as usize]
                    .iter()
                    .map(|&e| {
                        let s = if self.topo.edges[e as usize][0] == *v {
                            0.0
                        } else {
                            1.0
                        };
                        (e, s)
                    })
                    .collect(),
            };
            let mut boundary_blocked = false;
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
                let [f0, f1] = self.topo.edge_faces[eu];
                let (v0, v1) = (field[f0 as usize], field[f1 as usize]);
                let sp = 0.5 * (dot(v0, d) + dot(v1, d)) / len; // speed towards j
                if !sp.is_finite() {
                    continue;
                }
                // moving towards j needs s < 1, towards i needs s > 0
                let (speed, dir) = if sp > 0.0 && s < 1.0 {
                    (sp, 1.0)
                } else if sp < 0.0 && s > 0.0 {
                    (-sp, -1.0)
                } else {
                    continue;
                };
                if best_edge.as_ref().is_none_or(|x| speed > x.2) {
                    best_edge = Some((e, if dir > 0.0 { 1 } else { 0 }, speed, len));
                }
                let _ = s;
            }
            let Some((e, towards, speed, len)) = best_edge else {
                break if boundary_blocked {
                    Outcome::Boundary
                } else {
                    Outcome::Stationary
                };
            };
            stats.segments += 1;
            let s0 = match loc {
                Loc::Edge(_, s) => s,
                Loc::Vertex(v) => {
                    if self.topo.edges[e as usize][0] == v {
                        0.0
                    } else {
                        1.0
                    }
                }
                Loc::Face(..) => unreachable!("faces break out above"),
            };
            let remaining = if towards == 1 { 1.0 - s0 } else { s0 } * len;
            let t = remaining / speed;
            if t <= tau {
                tau -= t;
                loc = Loc::Vertex(self.topo.edges[e as usize][towards as usize]);
            } else {
                let ds = tau * speed / len;
                let s = if towards == 1 { s0 + ds } else { s0 - ds };
                tau = 0.0;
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

    /// Trace every start point along `field` (one vector per face of the mesh) for `opts.time`.
    /// `Err(Canceled)` if `cancel` was raised.
    pub fn trace(
        &self,
        field: &[[f64; 3]],
        starts: &[SurfacePoint],
        opts: &TraceOptions,
        cancel: &CancelToken,
    ) -> Result<(Vec<SurfacePoint>, TraceStats), Canceled> {
        let chunk = opts.chunk.max(1);
        let w = match opts.interpolation {
            FieldInterpolation::Vertex => Some(vertex_field(self.mesh, field)),
            FieldInterpolation::PerFace => None,
        };
        let parts: Vec<Result<(Vec<SurfacePoint>, TraceStats), Canceled>> = starts
            .par_chunks(chunk)
            .map(|c| {
                cancel.check()?;
                let mut st = TraceStats::default();
                let pts = c
                    .iter()
                    .map(|&p| match &w {
                        Some(w) => self.trace_one_interpolated(w, p, opts, &mut st),
                        None => self.trace_one(field, p, opts, &mut st),
                    })
                    .collect();
                Ok((pts, st))
            })
            .collect();
        let mut out = Vec::with_capacity(starts.len());
        let mut stats = TraceStats::default();
        for p in parts {
            let (pts, st) = p?;
            out.extend(pts);
            stats.step_capped += st.step_capped;
            stats.stopped_at_boundary += st.stopped_at_boundary;
            stats.stopped_stationary += st.stopped_stationary;
            stats.segments += st.segments;
        }
        Ok((out, stats))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::{cross, generate, scale};

    fn rotation_field(m: &Mesh, axis: [f64; 3]) -> Vec<[f64; 3]> {
        let fr = FaceFrames::new(m);
        (0..m.n_faces())
            .map(|f| {
                let c = m.face_centroid(f);
                let v = cross(axis, c);
                let n = fr.normals[f];
                sub(v, scale(n, dot(v, n)))
            })
            .collect()
    }

    fn vertex_starts(m: &Mesh, topo: &Topology) -> Vec<SurfacePoint> {
        (0..m.n_vertices() as u32)
            .map(|v| SurfacePoint::at_vertex(m, &topo.vertex_faces, v).unwrap())
            .collect()
    }

    #[test]
    fn zero_field_is_the_identity() {
        let m = generate::icosphere(2);
        let tr = Tracer::new(&m);
        let starts: Vec<SurfacePoint> = (0..m.n_faces() as u32)
            .map(|f| SurfacePoint {
                face: f,
                bary: [0.2, 0.3, 0.5],
            })
            .chain(vertex_starts(&m, tr.topology()))
            .collect();
        let zero = vec![[0.0; 3]; m.n_faces()];
        let (out, _) = tr
            .trace(
                &zero,
                &starts,
                &TraceOptions::default(),
                &CancelToken::never(),
            )
            .unwrap();
        for (a, b) in starts.iter().zip(&out) {
            assert!(norm(sub(a.position(&m), b.position(&m))) < 1e-14);
        }
    }

    /// Mean and max angular error of the flow of the rotation field about z for time t.
    fn rotation_error(sub_: usize, t: f64, how: FieldInterpolation) -> (f64, f64) {
        let m = generate::icosphere(sub_);
        let tr = Tracer::new(&m);
        let axis = [0.3f64, -0.2, 1.0];
        let an = norm(axis);
        let axis = scale(axis, 1.0 / an);
        let field = rotation_field(&m, axis);
        let starts = vertex_starts(&m, tr.topology());
        let opts = TraceOptions {
            time: t,
            interpolation: how,
            ..Default::default()
        };
        let (out, st) = tr
            .trace(&field, &starts, &opts, &CancelToken::never())
            .unwrap();
        assert_eq!(st.step_capped, 0);
        let rot = generate::rotation(axis, t);
        let (mut sum, mut mx, mut cnt) = (0.0, 0.0f64, 0);
        for (s, e) in starts.iter().zip(&out) {
            let p = s.position(&m);
            // skip points near the poles of the axis (the field vanishes there)
            if dot(p, axis).abs() > 0.9 {
                continue;
            }
            let q = [
                rot[0][0] * p[0] + rot[0][1] * p[1] + rot[0][2] * p[2],
                rot[1][0] * p[0] + rot[1][1] * p[1] + rot[1][2] * p[2],
                rot[2][0] * p[0] + rot[2][1] * p[1] + rot[2][2] * p[2],
            ];
            let x = e.position(&m);
            let err = norm(sub(x, q));
            sum += err;
            mx = mx.max(err);
            cnt += 1;
        }
        (sum / cnt as f64, mx)
    }

    #[test]
    fn rotation_field_rotates_by_angle_t_with_error_shrinking_under_refinement() {
        let t = 0.8;
        for how in [FieldInterpolation::Vertex, FieldInterpolation::PerFace] {
            let (e2, _) = rotation_error(2, t, how);
            let (e3, _) = rotation_error(3, t, how);
            let (e4, m4) = rotation_error(4, t, how);
            eprintln!("{how:?}: mean errors {e2} {e3} {e4}, max {m4}");
            assert!(e2 < 0.05, "mean err {e2} at subdivision 2");
            assert!(e3 < 0.7 * e2 && e4 < 0.7 * e3, "errors {e2} {e3} {e4}");
            assert!(m4 < 0.03, "max err {m4} at subdivision 4");
        }
    }

    #[test]
    fn flow_stops_at_boundary_and_terminates() {
        let m = generate::rectangle(1.0, 1.0, 6, 6);
        let tr = Tracer::new(&m);
        // constant field pushing along +x: points end on the right boundary or move by 0.3
        let field = vec![[1.0, 0.0, 0.0]; m.n_faces()];
        let starts = vertex_starts(&m, tr.topology());
        let opts = TraceOptions {
            time: 0.3,
            ..Default::default()
        };
        let (out, st) = tr
            .trace(&field, &starts, &opts, &CancelToken::never())
            .unwrap();
        let (lo, hi) = m.bounding_box().unwrap();
        for (s, e) in starts.iter().zip(&out) {
            let p = s.position(&m);
            let q = e.position(&m);
            let expect = (p[0] + 0.3).min(hi[0]);
            assert!((q[0] - expect).abs() < 1e-9, "{p:?} -> {q:?}");
            assert!((q[1] - p[1]).abs() < 1e-9);
            assert!(q[0] >= lo[0] - 1e-12);
        }
        assert!(st.stopped_at_boundary > 0);
    }

    #[test]
    fn cancellation_is_an_error() {
        let m = generate::icosphere(1);
        let tr = Tracer::new(&m);
        let starts = vertex_starts(&m, tr.topology());
        let field = vec![[0.0; 3]; m.n_faces()];
        let stop = CancelToken::new();
        stop.cancel();
        assert_eq!(
            tr.trace(&field, &starts, &TraceOptions::default(), &stop)
                .err(),
            Some(Canceled)
        );
    }
}
