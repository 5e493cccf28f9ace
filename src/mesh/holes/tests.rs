use super::*;
use crate::mesh::generate;
use crate::mesh::topology::NO_FACE;

/// A unit icosphere (subdivision 3, 642 vertices) with `n` holes of radius 0.35 punched at
/// distinct spots (about 6-9 faces each).
fn holed_sphere(n: usize) -> Mesh {
    let centres = [[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [-0.6, -0.8, 0.0]];
    generate::punch_holes(&generate::icosphere(3), &centres[..n], 0.35).0
}

fn mean_edge(m: &Mesh) -> f64 {
    let t = Topology::new(m);
    t.edges
        .iter()
        .map(|&[i, j]| norm(sub(m.vertices[i as usize], m.vertices[j as usize])))
        .sum::<f64>()
        / t.n_edges() as f64
}

/// Closed, edge-manifold, consistently oriented (every directed edge once) and Euler
/// characteristic 2: a closed genus-0 surface.
fn assert_closed_genus_zero(m: &Mesh) {
    let t = Topology::new(m);
    assert!(
        t.edge_faces.iter().all(|f| f[1] != NO_FACE),
        "a boundary edge is left"
    );
    let mut directed = std::collections::HashSet::new();
    for f in &m.faces {
        for c in 0..3 {
            assert!(
                directed.insert((f[c], f[(c + 1) % 3])),
                "edge {f:?} twice in one direction"
            );
        }
    }
    let chi = m.n_vertices() as i64 - t.n_edges() as i64 + m.n_faces() as i64;
    assert_eq!(chi, 2);
}

#[test]
fn loops_follow_the_faces_and_cover_the_boundary() {
    let m = generate::rectangle(1.0, 1.0, 4, 4);
    let t = Topology::new(&m);
    let loops = boundary_loops(&m, &t);
    assert_eq!(loops.len(), 1);
    assert_eq!(loops[0].vertices.len(), 16);
    for (i, (&f, &c)) in loops[0].faces.iter().zip(&loops[0].local_edges).enumerate() {
        let tri = m.faces[f as usize];
        let n = loops[0].vertices.len();
        assert_eq!(tri[(c as usize + 1) % 3], loops[0].vertices[i]);
        assert_eq!(tri[(c as usize + 2) % 3], loops[0].vertices[(i + 1) % n]);
    }
    for k in 1..=3 {
        let h = holed_sphere(k);
        assert_eq!(boundary_loops(&h, &Topology::new(&h)).len(), k);
    }
}

#[test]
fn caps_close_holed_spheres_and_a_disc_keeping_ids() {
    let opts = CapOptions::default();
    for m in [
        holed_sphere(1),
        holed_sphere(2),
        holed_sphere(3),
        generate::rectangle(1.0, 0.7, 8, 6),
    ] {
        let c = close_boundary_loops(&m, &opts);
        assert_eq!(c.real_vertices, m.n_vertices());
        assert_eq!(c.real_faces, m.n_faces());
        assert_eq!(&c.mesh.vertices[..m.n_vertices()], &m.vertices[..]);
        assert_eq!(&c.mesh.faces[..m.n_faces()], &m.faces[..]);
        assert_eq!(c.cap_loop.len(), c.mesh.n_faces() - m.n_faces());
        assert_closed_genus_zero(&c.mesh);
        // caps are not degenerate and their edges are like the mesh's
        let h = mean_edge(&m);
        for f in m.n_faces()..c.mesh.n_faces() {
            let [a, b, d] = c.mesh.face_points(f);
            for (p, q) in [(a, b), (b, d), (d, a)] {
                let l = norm(sub(p, q));
                assert!(l > 0.2 * h && l < 2.5 * h, "cap edge {l} vs mean edge {h}");
            }
            let area = 0.5 * norm(c.mesh.face_normal_scaled(f));
            assert!(area > 0.02 * h * h, "cap face area {area}, h = {h}");
        }
    }
    // the rectangle (35 interior vertices) gets a cap of comparable resolution
    let r = generate::rectangle(1.0, 0.7, 8, 6);
    let c = close_boundary_loops(&r, &opts);
    assert!(
        (15..=160).contains(&c.cap_vertices()),
        "{}",
        c.cap_vertices()
    );
    // a closed mesh is unchanged
    let s = generate::icosphere(2);
    let c = close_boundary_loops(&s, &opts);
    assert_eq!(c.mesh, s);
    assert!(c.loops.is_empty());
}

#[test]
fn sphere_caps_face_outwards() {
    let m = holed_sphere(3);
    let c = close_boundary_loops(&m, &CapOptions::default());
    for f in m.n_faces()..c.mesh.n_faces() {
        let n = c.mesh.face_normal_scaled(f);
        assert!(
            dot(n, c.mesh.face_centroid(f)) > 0.0,
            "cap face {f} faces inwards"
        );
    }
}

#[test]
fn points_on_caps_go_to_their_loop_on_real_faces() {
    let m = holed_sphere(2);
    let c = close_boundary_loops(&m, &CapOptions::default());
    let h = mean_edge(&m);
    let mut moved = 0;
    for f in 0..c.mesh.n_faces() as u32 {
        let p = SurfacePoint {
            face: f,
            bary: [0.2, 0.3, 0.5],
        };
        let q = c.to_real(p);
        assert!((q.face as usize) < m.n_faces());
        assert!((q.bary.iter().sum::<f64>() - 1.0).abs() < 1e-12);
        assert!(q.bary.iter().all(|&b| b >= 0.0));
        if c.is_cap_face(f) {
            moved += 1;
            // on the loop: one weight is zero, and the point is within the hole's size
            assert!(q.bary.contains(&0.0));
            let d = norm(sub(q.position(&m), p.position(&c.mesh)));
            assert!(d < 0.5, "moved by {d}");
            // no other loop point is closer
            let x = p.position(&c.mesh);
            let lp = &c.loops[c.cap_loop[f as usize - m.n_faces()] as usize];
            for &v in &lp.vertices {
                assert!(norm(sub(m.vertices[v as usize], x)) >= d - 1e-12);
            }
        } else {
            assert_eq!(q, p);
        }
    }
    assert!(moved > 0);
    let _ = h;
}
