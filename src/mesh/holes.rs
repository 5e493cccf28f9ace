//! Closing the holes of a mesh: every boundary loop gets a cap, on a copy (issue 13, item 1).
//!
//! Blended Intrinsic Maps needs a closed genus-0 surface; scans have small holes. A cap is
//! built per loop as a fan from the loop's centroid, then remeshed inside the loop only
//! (Botsch-Kobbelt style): interior cap edges longer than 4/3 of the loop's mean edge length
//! are split at their midpoints, edges are flipped towards the Delaunay condition (sum of the
//! opposite angles <= pi), and cap vertices are moved to the average of their neighbours
//! (uniform Laplacian with the loop fixed, a discrete membrane: the cap tends to a minimal
//! surface spanning the loop). Loop edges are never split, so the real faces are untouched.
//!
//! Ids: the real vertices keep their ids and the real faces their ids and corner order; cap
//! vertices come after `real_vertices`, cap faces after `real_faces`. A cap face contains the
//! loop's half-edge reversed, so caps are oriented like the mesh. No flip creates an edge
//! between two real vertices (it could already exist elsewhere in the mesh).
//!
//! [`CappedMesh::to_real`] brings a surface point of the capped mesh back to the real surface:
//! points on a cap go to the nearest point (3-D) of that cap's boundary loop, which lies on the
//! real face of the loop edge.

use super::{Mesh, SurfacePoint, Topology, add, cross, dot, norm, scale, sub};
use std::collections::HashMap;

/// Parameters of the cap construction.
#[derive(Clone, Debug, PartialEq)]
pub struct CapOptions {
    /// Target edge length as a multiple of the loop's mean edge length.
    pub edge_factor: f64,
    /// Split / flip / smooth rounds.
    pub rounds: usize,
    /// Jacobi iterations of the uniform Laplacian per round (and twice that at the end).
    pub smoothing_iters: usize,
}

impl Default for CapOptions {
    fn default() -> Self {
        CapOptions {
            edge_factor: 1.0,
            rounds: 4,
            smoothing_iters: 10,
        }
    }
}

/// One boundary loop: its vertices in the direction of the real faces' edges, and for the edge
/// `vertices[i] -> vertices[i + 1]` the real face holding it and that edge's local index
/// (opposite corner, as in [`Topology`]).
#[derive(Clone, Debug, PartialEq)]
pub struct BoundaryLoop {
    pub vertices: Vec<u32>,
    pub faces: Vec<u32>,
    pub local_edges: Vec<u8>,
}

/// The boundary loops of `mesh`. Every boundary edge belongs to exactly one loop; the loop runs
/// along the edge's direction in its face. At a vertex with several outgoing boundary edges
/// (two holes touching at a pinched vertex) the first unused one is taken.
pub fn boundary_loops(mesh: &Mesh, topo: &Topology) -> Vec<BoundaryLoop> {
    // half-edges a -> b of boundary edges, by start vertex
    let mut out: HashMap<u32, Vec<(u32, u32, u8)>> = HashMap::new();
    let mut n_half = 0;
    for e in 0..topo.n_edges() {
        if !topo.is_boundary_edge(e) {
            continue;
        }
        let f = topo.edge_faces[e][0];
        let Some(c) = (0..3).find(|&c| topo.face_edges[f as usize][c] == e as u32) else {
            continue;
        };
        let t = mesh.faces[f as usize];
        let (a, b) = (t[(c + 1) % 3], t[(c + 2) % 3]);
        out.entry(a).or_default().push((b, f, c as u8));
        n_half += 1;
    }
    let mut starts: Vec<u32> = out.keys().copied().collect();
    starts.sort_unstable();
    let mut used = 0;
    let mut loops = Vec::new();
    for s in starts {
        while let Some((b, f, c)) = out.get_mut(&s).and_then(|l| l.pop()) {
            let mut lp = BoundaryLoop {
                vertices: vec![s],
                faces: vec![f],
                local_edges: vec![c],
            };
            used += 1;
            let mut cur = b;
            while cur != s && used <= n_half {
                let Some((nb, nf, nc)) = out.get_mut(&cur).and_then(|l| l.pop()) else {
                    break;
                };
                used += 1;
                lp.vertices.push(cur);
                lp.faces.push(nf);
                lp.local_edges.push(nc);
                cur = nb;
            }
            loops.push(lp);
        }
    }
    loops
}

/// A closed copy of a mesh (see the module doc).
#[derive(Clone, Debug)]
pub struct CappedMesh {
    pub mesh: Mesh,
    pub real_vertices: usize,
    pub real_faces: usize,
    pub loops: Vec<BoundaryLoop>,
    /// The loop of every cap face (`mesh.faces[real_faces + i]` closes `loops[cap_loop[i]]`).
    pub cap_loop: Vec<u32>,
}

impl CappedMesh {
    pub fn cap_vertices(&self) -> usize {
        self.mesh.n_vertices() - self.real_vertices
    }

    /// Whether face `f` of the capped mesh is a cap face.
    pub fn is_cap_face(&self, f: u32) -> bool {
        f as usize >= self.real_faces
    }

    /// `p` (on the capped mesh) as a point of the real surface: unchanged on a real face, else
    /// the nearest point (3-D) of its cap's boundary loop, in the real face of that loop edge.
    pub fn to_real(&self, p: SurfacePoint) -> SurfacePoint {
        if !self.is_cap_face(p.face) {
            return p;
        }
        let lp = &self.loops[self.cap_loop[p.face as usize - self.real_faces] as usize];
        let x = p.position(&self.mesh);
        let m = lp.vertices.len();
        let (mut best, mut bi, mut bs) = (f64::INFINITY, 0, 0.0);
        for i in 0..m {
            let a = self.mesh.vertices[lp.vertices[i] as usize];
            let b = self.mesh.vertices[lp.vertices[(i + 1) % m] as usize];
            let d = sub(b, a);
            let l2 = dot(d, d);
            let s = if l2 > 0.0 {
                (dot(sub(x, a), d) / l2).clamp(0.0, 1.0)
            } else {
                0.0
            };
            let dist = norm(sub(x, add(a, scale(d, s))));
            if dist < best {
                (best, bi, bs) = (dist, i, s);
            }
        }
        let f = lp.faces[bi];
        let c = lp.local_edges[bi] as usize;
        let mut bary = [0.0; 3];
        bary[(c + 1) % 3] = 1.0 - bs;
        bary[(c + 2) % 3] = bs;
        SurfacePoint { face: f, bary }
    }
}

/// Close every boundary loop of `mesh` with a cap (module doc). A closed mesh comes back as is.
pub fn close_boundary_loops(mesh: &Mesh, opts: &CapOptions) -> CappedMesh {
    let topo = Topology::new(mesh);
    let loops = boundary_loops(mesh, &topo);
    let mut out = mesh.clone();
    let mut cap_loop = Vec::new();
    let real_vertices = mesh.n_vertices();
    let real_faces = mesh.n_faces();
    for (li, lp) in loops.iter().enumerate() {
        let faces = cap_loop_faces(&mut out.vertices, &lp.vertices, real_vertices, opts);
        cap_loop.extend(std::iter::repeat_n(li as u32, faces.len()));
        out.faces.extend(faces);
    }
    CappedMesh {
        mesh: out,
        real_vertices,
        real_faces,
        loops,
        cap_loop,
    }
}

fn key(a: u32, b: u32) -> (u32, u32) {
    (a.min(b), a.max(b))
}

/// Cap faces sharing each undirected edge.
fn edge_faces(faces: &[[u32; 3]]) -> HashMap<(u32, u32), Vec<usize>> {
    let mut m: HashMap<(u32, u32), Vec<usize>> = HashMap::new();
    for (i, t) in faces.iter().enumerate() {
        for c in 0..3 {
            m.entry(key(t[c], t[(c + 1) % 3])).or_default().push(i);
        }
    }
    m
}

/// Rotate face `t` so that it starts with the directed edge `a -> b` (it must contain it).
fn rotate_to(t: [u32; 3], a: u32) -> [u32; 3] {
    let c = (0..3).find(|&c| t[c] == a).unwrap_or(0);
    [t[c], t[(c + 1) % 3], t[(c + 2) % 3]]
}

/// The faces `f0`, `f1` on the edge `{p, q}` as `[a, b, r, s]`: `f0 = (a, b, r)` runs `a -> b`
/// and `f1 = (b, a, s)` (`{a, b} = {p, q}`).
fn edge_pair(faces: &[[u32; 3]], f0: usize, f1: usize, p: u32, q: u32) -> [u32; 4] {
    let t0 = faces[f0];
    let a = if (0..3).any(|c| t0[c] == p && t0[(c + 1) % 3] == q) {
        p
    } else {
        q
    };
    let b = if a == p { q } else { p };
    let [_, _, r] = rotate_to(t0, a);
    let [_, _, s] = rotate_to(faces[f1], b);
    [a, b, r, s]
}

fn angle_at(p: [f64; 3], a: [f64; 3], b: [f64; 3]) -> f64 {
    let (u, v) = (sub(a, p), sub(b, p));
    norm(cross(u, v)).atan2(dot(u, v))
}

/// The cap of one loop (`lp` runs along the real faces' edges); appends its vertices to `v`.
fn cap_loop_faces(
    v: &mut Vec<[f64; 3]>,
    lp: &[u32],
    real_vertices: usize,
    opts: &CapOptions,
) -> Vec<[u32; 3]> {
    let m = lp.len();
    if m < 3 {
        return Vec::new();
    }
    let pos = |v: &Vec<[f64; 3]>, i: u32| v[i as usize];
    let mut h = 0.0;
    let mut c = [0.0; 3];
    for i in 0..m {
        h += norm(sub(pos(v, lp[(i + 1) % m]), pos(v, lp[i])));
        c = add(c, pos(v, lp[i]));
    }
    let h = opts.edge_factor * h / m as f64;
    if m == 3 {
        return vec![[lp[2], lp[1], lp[0]]];
    }
    let centre = v.len() as u32;
    v.push(scale(c, 1.0 / m as f64));
    // the loop's half-edge a -> b is b -> a in the cap
    let mut faces: Vec<[u32; 3]> = (0..m).map(|i| [lp[(i + 1) % m], lp[i], centre]).collect();
    let is_real = |i: u32| (i as usize) < real_vertices;
    for round in 0..opts.rounds.max(1) {
        // split long interior edges (a few passes; each face split at most once per pass)
        for _ in 0..8 {
            let ef = edge_faces(&faces);
            let mut long: Vec<((u32, u32), f64)> = ef
                .iter()
                .filter(|(_, fs)| fs.len() == 2)
                .map(|(&k, _)| (k, norm(sub(pos(v, k.0), pos(v, k.1)))))
                .filter(|&(_, l)| l > 4.0 / 3.0 * h)
                .collect();
            if long.is_empty() {
                break;
            }
            long.sort_by(|a, b| b.1.total_cmp(&a.1).then(a.0.cmp(&b.0)));
            let mut touched = vec![false; faces.len()];
            for ((p, q), _) in long {
                let fs = &ef[&(p, q)];
                let (f0, f1) = (fs[0], fs[1]);
                if touched[f0] || touched[f1] {
                    continue;
                }
                touched[f0] = true;
                touched[f1] = true;
                let mid = v.len() as u32;
                v.push(scale(add(pos(v, p), pos(v, q)), 0.5));
                let [a, b, r, s] = edge_pair(&faces, f0, f1, p, q);
                faces[f0] = [a, mid, r];
                faces.push([mid, b, r]);
                faces[f1] = [b, mid, s];
                faces.push([mid, a, s]);
                touched.push(true);
                touched.push(true);
            }
        }
        // Delaunay flips
        for _ in 0..10 {
            let ef = edge_faces(&faces);
            let mut keys: Vec<(u32, u32)> = ef
                .iter()
                .filter(|(_, fs)| fs.len() == 2)
                .map(|(&k, _)| k)
                .collect();
            keys.sort_unstable();
            let mut existing: std::collections::HashSet<(u32, u32)> = ef.keys().copied().collect();
            let mut touched = vec![false; faces.len()];
            let mut flips = 0;
            for (p, q) in keys {
                let fs = &ef[&(p, q)];
                let (f0, f1) = (fs[0], fs[1]);
                if touched[f0] || touched[f1] {
                    continue;
                }
                let [a, b, r, s] = edge_pair(&faces, f0, f1, p, q);
                if r == s || (is_real(r) && is_real(s)) || existing.contains(&key(r, s)) {
                    continue;
                }
                let (pa, pb, pr, ps) = (pos(v, a), pos(v, b), pos(v, r), pos(v, s));
                if angle_at(pr, pa, pb) + angle_at(ps, pa, pb) <= std::f64::consts::PI + 1e-9 {
                    continue;
                }
                // new faces (a, s, r) and (s, b, r) must face like the old pair
                let n_old = add(
                    cross(sub(pb, pa), sub(pr, pa)),
                    cross(sub(pa, pb), sub(ps, pb)),
                );
                let n1 = cross(sub(ps, pa), sub(pr, pa));
                let n2 = cross(sub(pb, ps), sub(pr, ps));
                if dot(n1, n_old) <= 0.0 || dot(n2, n_old) <= 0.0 {
                    continue;
                }
                faces[f0] = [a, s, r];
                faces[f1] = [s, b, r];
                touched[f0] = true;
                touched[f1] = true;
                existing.remove(&key(a, b));
                existing.insert(key(r, s));
                flips += 1;
            }
            if flips == 0 {
                break;
            }
        }
        // uniform Laplacian smoothing of the cap's own vertices
        let iters = if round + 1 == opts.rounds.max(1) {
            2 * opts.smoothing_iters
        } else {
            opts.smoothing_iters
        };
        smooth(v, &faces, real_vertices, iters);
    }
    faces
}

/// Jacobi iterations of `x_i <- mean of neighbours` for the vertices `>= first_free`.
fn smooth(v: &mut [[f64; 3]], faces: &[[u32; 3]], first_free: usize, iters: usize) {
    let mut nbrs: HashMap<u32, Vec<u32>> = HashMap::new();
    for t in faces {
        for c in 0..3 {
            let (a, b) = (t[c], t[(c + 1) % 3]);
            for (x, y) in [(a, b), (b, a)] {
                if x as usize >= first_free {
                    let l = nbrs.entry(x).or_default();
                    if !l.contains(&y) {
                        l.push(y);
                    }
                }
            }
        }
    }
    let mut ids: Vec<u32> = nbrs.keys().copied().collect();
    ids.sort_unstable();
    for _ in 0..iters {
        let new: Vec<[f64; 3]> = ids
            .iter()
            .map(|i| {
                let l = &nbrs[i];
                let s = l.iter().fold([0.0; 3], |s, &j| add(s, v[j as usize]));
                scale(s, 1.0 / l.len() as f64)
            })
            .collect();
        for (i, p) in ids.iter().zip(new) {
            v[*i as usize] = p;
        }
    }
}

#[cfg(test)]
mod tests;
