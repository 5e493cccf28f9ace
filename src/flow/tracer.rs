//! Flow tracer (paper §6, issue 13 item 4): integrates `d/dt p = V(p)` for time `t_end` (1 for
//! the map T_C) on a triangle mesh, from a per-face field V made continuous by interpolating
//! vertex vectors ([`interpolated`]: the field, the exact per-face integrator with its step
//! control, the edge crossings).
//!
//! A point is inside a face, on an edge, or at a vertex:
//! - **face**: integrate the linear in-face ODE until the time runs out or the point reaches the
//!   face's border (the crossing is located by bisection; the point lands on the edge);
//! - **edge**: move into whichever incident face carries the point furthest (linearised), which
//!   is the face we did not come from when the field crosses the edge; if neither does, slide
//!   along the edge with the interpolated field projected on the edge;
//! - **vertex**: try every incident face and take the one that goes furthest; if none moves the
//!   point, slide along the incident interior edge with the largest interpolated speed.
//!
//! The point stops when the time runs out, when no direction moves it (a sink of the field), when
//! it meets a boundary edge it cannot leave through a face (no sliding along boundaries), or after
//! `max_steps` segments (counted in [`TraceStats`]). Every source point is traced independently, in
//! parallel (rayon), in chunks that poll a cancellation flag.
//!
//! The paper's tracer (straight segments through the per-face constant field) was the
//! alternative until issue 13; it folded 2.8% of the SCAPE faces against 1.2% for this one and
//! was removed with its copy of the edge and vertex handling.

use crate::cancel::{CancelToken, Canceled};
use crate::mesh::{FaceFrames, Mesh, MeshGeometry, SurfacePoint, Topology};
use rayon::prelude::*;

mod interpolated;
pub use interpolated::vertex_field;

/// Options of the tracer.
#[derive(Clone, Debug)]
pub struct TraceOptions {
    /// Integration time.
    pub time: f64,
    /// Local error bound per integration step, in barycentric units (module doc of
    /// [`interpolated`]): the step length adapts to the field's variation in each face.
    pub tolerance: f64,
    /// Segment cap per point.
    pub max_steps: usize,
    /// Points per parallel chunk (cancellation is polled between chunks).
    pub chunk: usize,
}

impl Default for TraceOptions {
    fn default() -> Self {
        TraceOptions {
            time: 1.0,
            tolerance: 1e-9,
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

/// The target mesh's geometry (topology and face frames, borrowed) and vertex-edge stars for
/// tracing.
pub struct Tracer<'a> {
    mesh: &'a Mesh,
    topo: &'a Topology,
    frames: &'a FaceFrames,
    /// Incident edges of each vertex.
    vertex_edges: Vec<Vec<u32>>,
}

enum Outcome {
    Done,
    Boundary,
    Stationary,
}

impl<'a> Tracer<'a> {
    /// Uses (and computes if needed) the topology and face frames of `geometry`.
    pub fn new(geometry: &'a MeshGeometry<'a>) -> Tracer<'a> {
        let mesh = geometry.mesh();
        let topo = geometry.topology();
        let frames = geometry.face_frames();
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
        self.topo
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
        let w = vertex_field(self.mesh, field);
        let parts: Vec<Result<(Vec<SurfacePoint>, TraceStats), Canceled>> = starts
            .par_chunks(chunk)
            .map(|c| {
                cancel.check()?;
                let mut st = TraceStats::default();
                let pts = c
                    .iter()
                    .map(|&p| self.trace_one(&w, p, opts, &mut st))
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

/// Test helper: the images under the flow of `field` (one vector per face) of every vertex of `m`,
/// each started as a one-hot point on a face holding it, with the default trace options.
#[cfg(test)]
pub(crate) fn trace_from_vertices(m: &Mesh, field: &[[f64; 3]]) -> Vec<SurfacePoint> {
    let g = MeshGeometry::new(m);
    let tr = Tracer::new(&g);
    let starts: Vec<SurfacePoint> = (0..m.n_vertices() as u32)
        .map(|v| SurfacePoint::at_vertex(m, &tr.topology().vertex_faces, v).unwrap())
        .collect();
    tr.trace(
        field,
        &starts,
        &TraceOptions::default(),
        &CancelToken::never(),
    )
    .unwrap()
    .0
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::{cross, dot, generate, norm, scale, sub};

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
        let g = MeshGeometry::new(&m);
        let tr = Tracer::new(&g);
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
    fn rotation_error(sub_: usize, t: f64, tolerance: f64) -> (f64, f64, usize) {
        let m = generate::icosphere(sub_);
        let g = MeshGeometry::new(&m);
        let tr = Tracer::new(&g);
        let axis = [0.3f64, -0.2, 1.0];
        let an = norm(axis);
        let axis = scale(axis, 1.0 / an);
        let field = rotation_field(&m, axis);
        let starts = vertex_starts(&m, tr.topology());
        let opts = TraceOptions {
            time: t,
            tolerance,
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
        (sum / cnt as f64, mx, st.segments)
    }

    #[test]
    fn rotation_field_rotates_by_angle_t_with_error_shrinking_under_refinement() {
        let t = 0.8;
        let tol = TraceOptions::default().tolerance;
        let (e2, _, _) = rotation_error(2, t, tol);
        let (e3, _, _) = rotation_error(3, t, tol);
        let (e4, m4, _) = rotation_error(4, t, tol);
        eprintln!("mean errors {e2} {e3} {e4}, max {m4}");
        assert!(e2 < 0.05, "mean err {e2} at subdivision 2");
        assert!(e3 < 0.7 * e2 && e4 < 0.7 * e3, "errors {e2} {e3} {e4}");
        assert!(m4 < 0.03, "max err {m4} at subdivision 4");
    }

    /// The step adapts to the tolerance: a tighter one takes more steps for the same flow (the
    /// error left is the field's discretisation, far above both tolerances).
    #[test]
    fn step_length_follows_the_tolerance() {
        let (e_tight, _, n_tight) = rotation_error(3, 0.8, 1e-13);
        let (e_loose, _, n_loose) = rotation_error(3, 0.8, 1e-4);
        eprintln!(
            "tolerance 1e-13: {n_tight} segments, error {e_tight}; 1e-4: {n_loose}, {e_loose}"
        );
        assert!(n_tight > n_loose + n_loose / 2, "{n_tight} vs {n_loose}");
        assert!(
            (e_tight - e_loose).abs() < 0.05 * e_tight,
            "{e_tight} vs {e_loose}"
        );
    }

    #[test]
    fn flow_stops_at_boundary_and_terminates() {
        let m = generate::rectangle(1.0, 1.0, 6, 6);
        let g = MeshGeometry::new(&m);
        let tr = Tracer::new(&g);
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
        let g = MeshGeometry::new(&m);
        let tr = Tracer::new(&g);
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
