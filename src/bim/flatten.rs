//! Mid-edge (Crouzeix-Raviart) conformal flattening of a closed genus-0 mesh to the plane
//! (NOTES-algorithms §1.2; Polthier's discrete conjugate, as used by Möbius Voting and BIM).
//!
//! 1. Remove a cut face (a, b, c); solve the cotangent Laplace equation `L u = 0` on the full
//!    mesh with Dirichlet `u(a) = -1`, `u(b) = +1` (n - 2 unknowns, sparse Cholesky).
//! 2. Conjugate `u*` on edge midpoints by a breadth-first walk over faces that never enters the
//!    cut face: `u*(m') = u*(m) + <n_t x grad u|_t, m' - m>`. Path-independent because u is
//!    cot-harmonic at every vertex the walk can turn around.
//! 3. Mid-edge coordinates `z_e = (u_i + u_j)/2 + i u*(m_e)`: each mid-edge triangle is mapped by
//!    a similarity (exactly conformal); CCW faces give positively oriented images.
//! 4. Flat mesh (Kim's variant): every face except the cut face and its three neighbours is split
//!    1-to-4 (three corner triangles + the central mid-edge triangle); a vertex is placed at the
//!    plain average of the mid-edges around it. The cut face is the neighbourhood of infinity.
//!    Corner triangles at the three cut-face vertices are also left out (they fold: u is not
//!    harmonic at the Dirichlet vertices); the exact central triangles there are kept.
//!
//! Coordinates are translated so that a chosen "far" vertex sits at 0 (the far side of the
//! surface collapses into a small cluster; keeping it near 0 keeps full relative precision).

use super::BimError;
use super::mobius::C64;
use crate::mesh::{Mesh, Topology, add, cross, dot, norm, scale, sub};
use crate::spectral::operators::cotangent_stiffness_triplets;
use sprs::TriMat;
use std::collections::VecDeque;

/// Kind of a flat triangle of the 1-to-4 subdivision: corner at local vertex 0, 1, 2, or the
/// central mid-edge triangle.
pub const CENTRAL: u8 = 3;

/// A flattened mesh. Flat nodes are the original vertices `0..n` followed by the edge midpoints
/// `n..n+E` (edge ids of [`Topology`]).
#[derive(Clone, Debug)]
pub struct Flattening {
    pub cut_face: usize,
    /// Flat position of every node (vertices then edge midpoints).
    pub nodes: Vec<C64>,
    /// Flat triangles (CCW node ids) with their original face and kind (corner 0..2 or CENTRAL).
    pub tris: Vec<[u32; 3]>,
    pub origin: Vec<(u32, u8)>,
    /// Faces left out of the flat mesh (cut face and its edge-neighbours).
    pub dropped: Vec<u32>,
    /// log of the area scale `flat area / surface area` per original vertex (log-mean over
    /// incident faces of the exactly conformal mid-edge triangles).
    pub log_rho: Vec<f64>,
    /// Flat triangles with non-positive signed area.
    pub foldovers: usize,
    /// Largest disagreement of u* between two walk paths (0 up to round-off when u is harmonic).
    pub conjugate_residual: f64,
    pub n_vertices: usize,
}

/// Signed area of the flat triangle (p, q, r).
#[inline]
pub fn signed_area(p: C64, q: C64, r: C64) -> f64 {
    0.5 * ((q.re - p.re) * (r.im - p.im) - (q.im - p.im) * (r.re - p.re))
}

/// Barycentric weights on the original face of a point with weights `g` in a flat triangle of
/// `kind` (NOTES §1.2, step 7).
pub fn sub_to_face_bary(kind: u8, g: [f64; 3]) -> [f64; 3] {
    if kind == CENTRAL {
        // central triangle (m12, m20, m01)
        [
            0.5 * (g[1] + g[2]),
            0.5 * (g[0] + g[2]),
            0.5 * (g[0] + g[1]),
        ]
    } else {
        // corner c: (v_c, mid(v_c, v_c+1), mid(v_c, v_c+2))
        let c = kind as usize;
        let mut b = [0.0; 3];
        b[c] = g[0] + 0.5 * (g[1] + g[2]);
        b[(c + 1) % 3] = 0.5 * g[1];
        b[(c + 2) % 3] = 0.5 * g[2];
        b
    }
}

/// Inverse of [`sub_to_face_bary`]: which flat triangle of face holds `b`, and its weights.
pub fn face_bary_to_sub(b: [f64; 3]) -> (u8, [f64; 3]) {
    for c in 0..3 {
        let (i, j) = ((c + 1) % 3, (c + 2) % 3);
        if b[c] >= b[i] + b[j] {
            return (c as u8, [b[c] - b[i] - b[j], 2.0 * b[i], 2.0 * b[j]]);
        }
    }
    (
        CENTRAL,
        [1.0 - 2.0 * b[0], 1.0 - 2.0 * b[1], 1.0 - 2.0 * b[2]],
    )
}

/// The face incident to `v` whose smallest angle is largest (best-conditioned cut face).
pub fn best_face_at(mesh: &Mesh, topo: &Topology, v: usize) -> Option<usize> {
    let mut best: Option<(usize, f64)> = None;
    for &f in topo.vertex_faces.get(v)? {
        let p = mesh.face_points(f as usize);
        let mut min_angle = f64::INFINITY;
        for c in 0..3 {
            let u = sub(p[(c + 1) % 3], p[c]);
            let w = sub(p[(c + 2) % 3], p[c]);
            let a = norm(cross(u, w)).atan2(dot(u, w));
            min_angle = min_angle.min(a);
        }
        if best.is_none_or(|(_, m)| min_angle > m) {
            best = Some((f as usize, min_angle));
        }
    }
    best.map(|b| b.0)
}

/// Flatten a closed, connected, genus-0 mesh (validated: edge-manifold, consistently oriented,
/// no zero-area faces). `far_vertex` is placed at the origin.
pub fn flatten(
    mesh: &Mesh,
    topo: &Topology,
    cut_face: usize,
    far_vertex: usize,
) -> Result<Flattening, BimError> {
    let n = mesh.n_vertices();
    let ne = topo.n_edges();
    if cut_face >= mesh.n_faces() {
        return Err(BimError::Numerical(format!(
            "cut face {cut_face} out of range"
        )));
    }
    let [a, b, _c] = mesh.faces[cut_face].map(|v| v as usize);

    // 1. harmonic u with u(a) = -1, u(b) = +1.
    let mut u = vec![0.0; n];
    u[a] = -1.0;
    u[b] = 1.0;
    let mut index = vec![usize::MAX; n];
    let mut m = 0;
    for (v, slot) in index.iter_mut().enumerate() {
        if v != a && v != b {
            *slot = m;
            m += 1;
        }
    }
    let mut trip = TriMat::new((m, m));
    let mut rhs = faer::Mat::<f64>::zeros(m, 1);
    for (&val, (i, j)) in cotangent_stiffness_triplets(mesh).triplet_iter() {
        if index[i] == usize::MAX {
            continue;
        }
        if index[j] == usize::MAX {
            rhs[(index[i], 0)] -= val * u[j];
        } else {
            trip.add_triplet(index[i], index[j], val);
        }
    }
    let lap = crate::linalg::assemble(&trip);
    let llt = crate::linalg::SparseLlt::new(&lap).map_err(|e| {
        BimError::Numerical(format!(
            "Cholesky of the Dirichlet Laplacian failed ({e}); is the mesh connected?"
        ))
    })?;
    let mut sol = rhs;
    llt.solve_in_place(sol.as_mut());
    for v in 0..n {
        if index[v] != usize::MAX {
            u[v] = sol[(index[v], 0)];
        }
    }
    if u.iter().any(|x| !x.is_finite()) {
        return Err(BimError::Numerical(
            "harmonic solve produced non-finite values".into(),
        ));
    }

    // 2. conjugate u* on edge midpoints.
    let mid = |e: usize| {
        let [i, j] = topo.edges[e];
        scale(
            add(mesh.vertices[i as usize], mesh.vertices[j as usize]),
            0.5,
        )
    };
    // rotated gradient n x grad u, constant per face
    let rot_grad = |f: usize| {
        let p = mesh.face_points(f);
        let t = mesh.faces[f];
        let nrm = cross(sub(p[1], p[0]), sub(p[2], p[0]));
        let a2 = norm(nrm);
        let nu = scale(nrm, 1.0 / a2);
        let mut g = [0.0; 3];
        for c in 0..3 {
            let e = sub(p[(c + 2) % 3], p[(c + 1) % 3]);
            g = add(g, scale(cross(nu, e), u[t[c] as usize] / a2));
        }
        cross(nu, g)
    };
    let mut ustar = vec![f64::NAN; ne];
    let mut visited = vec![false; mesh.n_faces()];
    visited[cut_face] = true;
    let seed_edge = topo.face_edges[cut_face][0] as usize;
    ustar[seed_edge] = 0.0;
    let mut queue = VecDeque::new();
    if let Some(g) = topo.neighbour(cut_face, 0) {
        visited[g as usize] = true;
        queue.push_back(g as usize);
    }
    let mut residual: f64 = 0.0;
    while let Some(f) = queue.pop_front() {
        let fe = topo.face_edges[f].map(|e| e as usize);
        let Some(k0) = (0..3).find(|&c| !ustar[fe[c]].is_nan()) else {
            continue;
        };
        let jg = rot_grad(f);
        let m0 = mid(fe[k0]);
        let s0 = ustar[fe[k0]];
        for c in 0..3 {
            if c == k0 {
                continue;
            }
            let val = s0 + dot(jg, sub(mid(fe[c]), m0));
            if ustar[fe[c]].is_nan() {
                ustar[fe[c]] = val;
            } else {
                residual = residual.max((ustar[fe[c]] - val).abs());
            }
        }
        for c in 0..3 {
            if let Some(g) = topo.neighbour(f, c) {
                let g = g as usize;
                if !visited[g] {
                    visited[g] = true;
                    queue.push_back(g);
                }
            }
        }
    }
    if let Some(f) = visited.iter().position(|v| !v) {
        return Err(BimError::Numerical(format!(
            "face {f} is not reachable from the cut face (mesh not connected)"
        )));
    }
    if let Some(e) = ustar.iter().position(|x| !x.is_finite()) {
        return Err(BimError::Numerical(format!(
            "conjugate undefined on edge {e}"
        )));
    }

    // 3. mid-edge coordinates and vertex placement.
    let mut nodes = vec![C64::ZERO; n + ne];
    let mut count = vec![0usize; n];
    for (e, &[i, j]) in topo.edges.iter().enumerate() {
        let z = C64::new(0.5 * (u[i as usize] + u[j as usize]), ustar[e]);
        nodes[n + e] = z;
        for v in [i as usize, j as usize] {
            nodes[v] = nodes[v] + z;
            count[v] += 1;
        }
    }
    for v in 0..n {
        if count[v] > 0 {
            nodes[v] = nodes[v] * (1.0 / count[v] as f64);
        }
    }
    let origin_z = nodes[far_vertex.min(n - 1)];
    for z in nodes.iter_mut() {
        *z = *z - origin_z;
    }

    // 4. flat 1-to-4 mesh without the cut face and its neighbours.
    let mut dropped = vec![cut_face as u32];
    for c in 0..3 {
        if let Some(g) = topo.neighbour(cut_face, c) {
            dropped.push(g);
        }
    }
    let mut is_dropped = vec![false; mesh.n_faces()];
    for &f in &dropped {
        is_dropped[f as usize] = true;
    }
    // Corner triangles at the cut face's vertices are dropped too: u is not harmonic at a and b,
    // so the averaged vertex positions there fold over.
    let cut_vertices = mesh.faces[cut_face];
    let mut tris = Vec::with_capacity(4 * mesh.n_faces());
    let mut origin = Vec::with_capacity(4 * mesh.n_faces());
    for (f, t) in mesh.faces.iter().enumerate() {
        if is_dropped[f] {
            continue;
        }
        let en = topo.face_edges[f].map(|e| n as u32 + e);
        for c in 0..3 {
            if cut_vertices.contains(&t[c]) {
                continue;
            }
            tris.push([t[c], en[(c + 2) % 3], en[(c + 1) % 3]]);
            origin.push((f as u32, c as u8));
        }
        tris.push(en);
        origin.push((f as u32, CENTRAL));
    }
    let foldovers = tris
        .iter()
        .filter(|t| {
            signed_area(
                nodes[t[0] as usize],
                nodes[t[1] as usize],
                nodes[t[2] as usize],
            ) <= 0.0
        })
        .count();

    // conformal area factor per face from the (exactly similar) mid-edge triangle
    let areas = mesh.face_areas();
    let mut log_rho = vec![0.0; n];
    let mut nf = vec![0usize; n];
    for (f, t) in mesh.faces.iter().enumerate() {
        if f == cut_face {
            continue;
        }
        let en = topo.face_edges[f].map(|e| nodes[n + e as usize]);
        let flat = signed_area(en[0], en[1], en[2]).abs();
        let lr = (flat / (0.25 * areas[f])).ln();
        if lr.is_finite() {
            for &v in t {
                log_rho[v as usize] += lr;
                nf[v as usize] += 1;
            }
        }
    }
    for v in 0..n {
        if nf[v] > 0 {
            log_rho[v] /= nf[v] as f64;
        }
    }

    Ok(Flattening {
        cut_face,
        nodes,
        tris,
        origin,
        dropped,
        log_rho,
        foldovers,
        conjugate_residual: residual,
        n_vertices: n,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::bim::mobius::Mobius;
    use crate::mesh::generate;

    fn angles(p: [[f64; 3]; 3]) -> [f64; 3] {
        let mut out = [0.0; 3];
        for c in 0..3 {
            let u = sub(p[(c + 1) % 3], p[c]);
            let w = sub(p[(c + 2) % 3], p[c]);
            out[c] = norm(cross(u, w)).atan2(dot(u, w));
        }
        out
    }

    #[test]
    fn bary_bookkeeping_round_trips() {
        for b in [
            [0.7, 0.2, 0.1],
            [0.2, 0.3, 0.5],
            [0.1, 0.1, 0.8],
            [0.34, 0.33, 0.33],
        ] {
            let (k, g) = face_bary_to_sub(b);
            assert!(g.iter().all(|&x| x >= -1e-12));
            let back = sub_to_face_bary(k, g);
            for c in 0..3 {
                assert!((back[c] - b[c]).abs() < 1e-14);
            }
        }
    }

    /// On a refined sphere the flattening is, up to a Möbius transform, the stereographic
    /// projection from the cut; angles of the flat vertex mesh match the surface's.
    #[test]
    fn sphere_flattening_is_conformal() {
        let mesh = generate::icosphere(4); // 2562 vertices
        let topo = Topology::new(&mesh);
        let cut = best_face_at(&mesh, &topo, 0).unwrap();
        let fl = flatten(&mesh, &topo, cut, 3).unwrap();
        let n = mesh.n_vertices();
        assert!(
            fl.conjugate_residual < 1e-9,
            "residual {}",
            fl.conjugate_residual
        );
        assert_eq!(fl.foldovers, 0);
        let corners_at_cut: usize = mesh.faces[cut]
            .iter()
            .map(|&v| {
                topo.vertex_faces[v as usize]
                    .iter()
                    .filter(|&&f| f as usize != cut && !fl.dropped.contains(&f))
                    .count()
            })
            .sum();
        assert_eq!(fl.tris.len(), 4 * (mesh.n_faces() - 4) - corners_at_cut);
        // Mid-edge triangles are similar to the surface ones (exact conformality per face).
        let mut worst_mid: f64 = 0.0;
        for (f, fe) in topo.face_edges.iter().enumerate() {
            if f == cut {
                continue;
            }
            let z = fe.map(|e| fl.nodes[n + e as usize]);
            let p3 = fe.map(|e| {
                let [i, j] = topo.edges[e as usize];
                scale(
                    add(mesh.vertices[i as usize], mesh.vertices[j as usize]),
                    0.5,
                )
            });
            let a3 = angles(p3);
            let a2 = angles(z.map(|w| [w.re, w.im, 0.0]));
            for c in 0..3 {
                worst_mid = worst_mid.max((a3[c] - a2[c]).abs());
            }
        }
        assert!(worst_mid < 1e-6, "mid-edge angle error {worst_mid}");
        // Vertex mesh (original connectivity) angle distortion away from the cut.
        let cut_c = scale(
            add(
                add(mesh.face_points(cut)[0], mesh.face_points(cut)[1]),
                mesh.face_points(cut)[2],
            ),
            1.0 / 3.0,
        );
        let mut sum = 0.0;
        let mut cnt = 0.0;
        for f in 0..mesh.n_faces() {
            let p = mesh.face_points(f);
            if norm(sub(p[0], cut_c)) < 0.3 {
                continue;
            }
            let a3 = angles(p);
            let a2 = angles(
                mesh.faces[f].map(|v| [fl.nodes[v as usize].re, fl.nodes[v as usize].im, 0.0]),
            );
            for c in 0..3 {
                sum += (a3[c] - a2[c]).abs();
                cnt += 1.0;
            }
        }
        let mean = sum / cnt;
        assert!(mean < 0.05, "mean angle distortion {mean} rad");
        // Compare with the stereographic projection from the antipode of the cut, up to a
        // Möbius map fitted on three vertices: chordal distances on the Riemann sphere.
        let c = scale(cut_c, 1.0 / norm(cut_c));
        // orthonormal frame with c as north pole
        let t1 = {
            let h = if c[0].abs() < 0.9 {
                [1.0, 0.0, 0.0]
            } else {
                [0.0, 1.0, 0.0]
            };
            let x = cross(c, h);
            scale(x, 1.0 / norm(x))
        };
        let t2 = cross(c, t1);
        let stereo = |p: [f64; 3]| {
            let s = 1.0 - dot(p, c);
            // conjugated: orientation-preserving w.r.t. the outward normal
            C64::new(dot(p, t1) / s, -dot(p, t2) / s)
        };
        let pick = [100usize, 900, 2000];
        let m = Mobius::exact_fit(
            pick.map(|v| fl.nodes[v]),
            pick.map(|v| stereo(mesh.vertices[v])),
        )
        .unwrap();
        let chordal = |z: C64, w: C64| {
            2.0 * (z - w).abs() / ((1.0 + z.norm_sqr()).sqrt() * (1.0 + w.norm_sqr()).sqrt())
        };
        let mut worst: f64 = 0.0;
        for v in 0..n {
            if norm(sub(mesh.vertices[v], cut_c)) < 0.3 {
                continue;
            }
            let z = m.apply(fl.nodes[v]).unwrap();
            worst = worst.max(chordal(z, stereo(mesh.vertices[v])));
        }
        assert!(
            worst < 0.03,
            "chordal deviation from stereographic projection {worst}"
        );
    }
}
