//! Validation tests on generated shapes: topology facts and each refusal.

use super::*;
use crate::mesh::generate;

fn ok(m: &Mesh) -> CleanMesh {
    validate_and_clean(m, &ValidationOptions::default()).unwrap()
}
fn err(m: &Mesh) -> ValidationError {
    validate_and_clean(m, &ValidationOptions::default()).unwrap_err()
}
fn with(f: impl FnOnce(&mut ValidationOptions)) -> ValidationOptions {
    let mut o = ValidationOptions::default();
    f(&mut o);
    o
}

/// Disjoint union; the second mesh's ids are shifted.
fn union(a: &Mesh, b: &Mesh) -> Mesh {
    let n = a.n_vertices() as u32;
    let mut m = a.clone();
    m.vertices.extend_from_slice(&b.vertices);
    m.faces
        .extend(b.faces.iter().map(|f| [f[0] + n, f[1] + n, f[2] + n]));
    m
}

/// A Möbius strip: `n` quads around a circle, the last one glued to the first with a half twist.
fn moebius(n: usize) -> Mesh {
    let mut v = Vec::new();
    for i in 0..n {
        let t = std::f64::consts::PI * 2.0 * i as f64 / n as f64;
        let (c, s) = ((t / 2.0).cos(), (t / 2.0).sin());
        for w in [-0.3, 0.3] {
            let r = 1.0 + w * c;
            v.push([r * t.cos(), r * t.sin(), w * s]);
        }
    }
    let mut f = Vec::new();
    for i in 0..n {
        let (a, b) = (2 * i as u32, 2 * i as u32 + 1);
        let (c, d) = if i + 1 < n {
            (2 * (i as u32 + 1), 2 * (i as u32 + 1) + 1)
        } else {
            (1, 0) // the half twist swaps the sides
        };
        f.push([a, c, d]);
        f.push([a, d, b]);
    }
    Mesh::new(v, f)
}

#[test]
fn sphere_torus_rectangle_topology() {
    for s in 0..3 {
        let r = ok(&generate::icosphere(s)).report;
        assert_eq!(
            (
                r.components,
                r.boundary_loops,
                r.euler_characteristic,
                r.genus
            ),
            (1, 0, 2, 0),
            "icosphere({s})"
        );
        assert!(r.closed);
        assert_eq!(r.edges, 3 * r.faces / 2);
        assert!(r.warnings.is_empty(), "{:?}", r.warnings);
    }
    let r = ok(&generate::torus(2.0, 0.5, 16, 8)).report;
    assert_eq!(
        (
            r.components,
            r.boundary_loops,
            r.euler_characteristic,
            r.genus
        ),
        (1, 0, 0, 1)
    );
    let r = ok(&generate::rectangle(2.0, 3.0, 5, 4)).report;
    assert_eq!(
        (
            r.components,
            r.boundary_loops,
            r.euler_characteristic,
            r.genus
        ),
        (1, 1, 1, 0)
    );
    assert_eq!(r.boundary_edges, 2 * (5 + 4));
    assert!(!r.closed);
    // Area and bounding box of the rectangle are exact facts.
    assert!((r.area - 6.0).abs() < 1e-12, "{}", r.area);
    assert_eq!(r.bounding_box, [[0.0, 0.0, 0.0], [2.0, 3.0, 0.0]]);
    // Mean edge length: 5x4 cells of 0.4 x 0.75 with one diagonal each.
    let (h, v, d) = (0.4, 0.75, (0.4f64 * 0.4 + 0.75 * 0.75).sqrt());
    let expect = (h * (5 * 5) as f64 + v * (6 * 4) as f64 + d * 20.0) / (25 + 24 + 20) as f64;
    assert!((r.mean_edge_length - expect).abs() < 1e-12);
    // Icosphere area converges to 4 pi from below.
    let a3 = ok(&generate::icosphere(3)).report.area;
    let a4 = ok(&generate::icosphere(4)).report.area;
    let fp = 4.0 * std::f64::consts::PI;
    assert!(a3 < a4 && a4 < fp && fp - a4 < 0.3 * (fp - a3), "{a3} {a4}");
    // The sphere's bounding box is symmetric and inside [-1, 1]^3.
    let bb = ok(&generate::icosphere(2)).report.bounding_box;
    for (lo, hi) in bb[0].iter().zip(&bb[1]) {
        assert!((lo + hi).abs() < 1e-12 && *hi <= 1.0 + 1e-12);
    }
}

#[test]
fn open_cylinder_has_two_loops_and_capsule_is_a_sphere() {
    let t = generate::torus(2.0, 0.5, 12, 6);
    // Drop the faces of the first ring around the axis: a tube with two boundary circles.
    let mut m = t.clone();
    m.faces.drain(0..2 * 6);
    let r = ok(&m).report;
    assert_eq!(
        (
            r.boundary_loops,
            r.boundary_edges,
            r.genus,
            r.euler_characteristic
        ),
        (2, 12, 0, 0)
    );
    let r = ok(&generate::capsule(0.5, 1.0, 12, 4, 4)).report;
    assert_eq!((r.genus, r.boundary_loops, r.components), (0, 0, 1));
}

#[test]
fn components_policies() {
    let big = generate::icosphere(2);
    let small = generate::icosphere(1).transformed(
        generate::rotation([0.0, 0.0, 1.0], 0.0),
        0.5,
        [5.0, 0.0, 0.0],
    );
    // The small sphere first, so that keeping the largest must drop a prefix of the ids.
    let m = union(&small, &big);
    let o = with(|o| o.components = ComponentPolicy::KeepAll);
    let r = validate_and_clean(&m, &o).unwrap().report;
    assert_eq!(
        (
            r.components,
            r.input_components,
            r.genus,
            r.euler_characteristic
        ),
        (2, 2, 0, 4)
    );
    let c = ok(&m);
    assert_eq!((c.report.components, c.report.input_components), (1, 2));
    assert_eq!(c.mesh, big);
    assert_eq!(c.report.removed_component_faces, small.n_faces());
    assert_eq!(c.report.removed_vertices, small.n_vertices());
    let ns = small.n_vertices();
    for i in 0..m.n_vertices() {
        let expect = (i >= ns).then(|| (i - ns) as u32);
        assert_eq!(c.old_to_new[i], expect, "vertex {i}");
    }
    assert_eq!(c.new_to_old[0] as usize, ns);
    // The topology of what is kept is that of the big sphere alone.
    let alone = ok(&big).report;
    let r = &c.report;
    assert_eq!(
        (
            r.edges,
            r.euler_characteristic,
            r.genus,
            r.boundary_loops,
            r.area
        ),
        (
            alone.edges,
            alone.euler_characteristic,
            alone.genus,
            alone.boundary_loops,
            alone.area
        )
    );
    assert_eq!(r.mean_edge_length, alone.mean_edge_length);
    assert!(c.report.warnings[0].contains("2 connected components"));
    let o = with(|o| o.components = ComponentPolicy::Refuse);
    let e = validate_and_clean(&m, &o).unwrap_err();
    assert_eq!(
        e,
        ValidationError::Disconnected {
            components: 2,
            faces: vec![big.n_faces(), small.n_faces()]
        }
    );
    assert!(e.to_string().contains("2 connected components"), "{e}");
}

#[test]
fn non_manifold_edge_three_faces() {
    // A fin: a third triangle on edge (0, 1) of a tetrahedron-like fan.
    let mut m = generate::icosphere(0);
    let [a, b, _] = m.faces[3];
    m.vertices.push([3.0, 3.0, 3.0]);
    let n = m.n_vertices() as u32 - 1;
    m.faces.push([a, b, n]);
    let e = err(&m);
    match &e {
        ValidationError::NonManifoldEdge {
            a: ea,
            b: eb,
            count,
            faces,
        } => {
            assert_eq!((*ea, *eb), (a.min(b), a.max(b)));
            assert_eq!(*count, 3);
            assert!(faces.contains(&3) && faces.contains(&20), "{faces:?}");
        }
        _ => panic!("{e}"),
    }
    let msg = e.to_string();
    assert!(
        msg.contains(&format!("edge ({}, {})", a.min(b), a.max(b))),
        "{msg}"
    );
    assert!(msg.contains("20"), "{msg}");
    // Ids in the error are input ids even when vertices get removed before: prepend an
    // isolated vertex.
    let mut m2 = m.clone();
    m2.vertices.insert(0, [9.0, 9.0, 9.0]);
    for f in &mut m2.faces {
        *f = f.map(|i| i + 1);
    }
    match err(&m2) {
        ValidationError::NonManifoldEdge { a: ea, b: eb, .. } => {
            assert_eq!((ea, eb), (a.min(b) + 1, a.max(b) + 1))
        }
        e => panic!("{e}"),
    }
}

#[test]
fn inconsistent_orientation_names_faces_and_edge() {
    let mut m = generate::icosphere(1);
    let f = 17;
    m.faces[f].swap(1, 2);
    let e = err(&m);
    match &e {
        ValidationError::InconsistentOrientation {
            a,
            b,
            face_a,
            face_b,
        } => {
            assert!(*face_a == f || *face_b == f, "{e}");
            let t = m.faces[f];
            assert!(t.contains(a) && t.contains(b), "{e}");
            let other = if *face_a == f { *face_b } else { *face_a };
            let u = m.faces[other];
            assert!(u.contains(a) && u.contains(b), "{e}");
        }
        _ => panic!("{e}"),
    }
    assert!(e.to_string().contains(&format!("{f}")), "{e}");
    // A Möbius strip cannot be oriented: refused the same way.
    assert!(
        matches!(
            err(&moebius(12)),
            ValidationError::InconsistentOrientation { .. }
        ),
        "{}",
        err(&moebius(12))
    );
}

#[test]
fn isolated_vertex_removed_with_maps() {
    let rect = generate::rectangle(1.0, 1.0, 3, 3);
    let mut m = rect.clone();
    m.vertices.insert(5, [0.5, 0.5, 7.0]);
    m.vertices.push([-1.0, -1.0, -1.0]);
    for f in &mut m.faces {
        *f = f.map(|i| if i >= 5 { i + 1 } else { i });
    }
    let c = ok(&m);
    assert_eq!(c.mesh, rect);
    assert_eq!(c.report.removed_unreferenced_vertices, 2);
    assert_eq!(c.report.removed_vertices, 2);
    assert_eq!(c.old_to_new.len(), m.n_vertices());
    for i in 0..m.n_vertices() {
        let expect = match i {
            5 => None,
            i if i == m.n_vertices() - 1 => None,
            i if i > 5 => Some(i as u32 - 1),
            i => Some(i as u32),
        };
        assert_eq!(c.old_to_new[i], expect, "vertex {i}");
    }
    for (n, &o) in c.new_to_old.iter().enumerate() {
        assert_eq!(c.old_to_new[o as usize], Some(n as u32));
        assert_eq!(c.mesh.vertices[n], m.vertices[o as usize]);
    }
    assert!(
        c.report
            .warnings
            .iter()
            .any(|w| w.contains("2 unreferenced") && w.contains("vertex 5")),
        "{:?}",
        c.report.warnings
    );
}

#[test]
fn duplicate_faces_removed() {
    let s = generate::icosphere(1);
    let mut m = s.clone();
    m.faces.push(s.faces[4]);
    let f = s.faces[9];
    m.faces.push([f[0], f[2], f[1]]); // opposite orientation: same vertex set
    m.faces.push([f[1], f[2], f[0]]); // rotated copy
    let c = ok(&m);
    assert_eq!(c.mesh, s);
    assert_eq!(c.report.removed_duplicate_faces, 3);
    assert_eq!(
        c.face_new_to_old,
        (0..s.n_faces() as u32).collect::<Vec<_>>()
    );
    assert!(
        c.report.warnings[0].contains("face 80"),
        "{:?}",
        c.report.warnings
    );
}

#[test]
fn degenerate_faces_removed_or_refused() {
    let rect = generate::rectangle(1.0, 1.0, 2, 2);
    // Boundary edge (0, 1) runs 0 -> 1 in its face; a zero-area face on its other side through
    // its midpoint, and a face with a repeated vertex.
    let mut m = rect.clone();
    m.vertices.push([0.25, 0.0, 0.0]);
    let mid = m.n_vertices() as u32 - 1;
    m.faces.push([1, 0, mid]);
    m.faces.push([2, 2, 4]);
    let c = ok(&m);
    assert_eq!(c.mesh, rect);
    assert_eq!(c.report.removed_degenerate_faces, 2);
    assert_eq!(c.report.boundary_loops, 1);
    assert!(
        c.report.warnings[0].contains("face 8"),
        "{:?}",
        c.report.warnings
    );
    let o = with(|o| o.degenerate = DegeneratePolicy::Refuse);
    let e = validate_and_clean(&m, &o).unwrap_err();
    match &e {
        ValidationError::DegenerateFace {
            face: 8, vertices, ..
        } => {
            assert_eq!(*vertices, [1, 0, mid])
        }
        _ => panic!("{e}"),
    }
    assert!(e.to_string().contains("face 8"), "{e}");
    // The threshold is relative to the face's own size: a needle of relative height 1e-14 is
    // degenerate at any scale, one of 1e-6 is not.
    for scale in [1e-6, 1.0, 1e6] {
        for (h, degenerate) in [(1e-14, true), (1e-6, false)] {
            let m = Mesh::new(
                vec![
                    [0.0, 0.0, 0.0],
                    [scale, 0.0, 0.0],
                    [0.5 * scale, h * scale, 0.0],
                ],
                vec![[0, 1, 2]],
            );
            let r = validate_and_clean(&m, &o);
            assert_eq!(
                matches!(r, Err(ValidationError::DegenerateFace { face: 0, .. })),
                degenerate,
                "scale {scale} height {h}"
            );
        }
    }
    let m = Mesh::new(vec![[0.0; 3]; 3], vec![[0, 1, 2], [0, 0, 1]]);
    assert_eq!(err(&m), ValidationError::AllFacesDegenerate { faces: 2 });
}

#[test]
fn bow_tie_vertex_kept_or_refused() {
    // Glue the two bottom corners of a strip: one component whose vertex 0 has two fans.
    let nx = 6;
    let mut m = generate::rectangle(6.0, 1.0, nx, 1);
    for f in &mut m.faces {
        *f = f.map(|i| if i == nx as u32 { 0 } else { i });
    }
    let c = ok(&m);
    let r = &c.report;
    assert_eq!(r.nonmanifold_vertices, 1);
    assert_eq!(r.components, 1);
    // The fan-split surface is the strip: a disk.
    assert_eq!((r.boundary_loops, r.genus), (1, 0));
    assert_eq!(r.euler_characteristic, 0);
    assert!(
        r.warnings.iter().any(|w| w.contains("non-manifold")),
        "{:?}",
        r.warnings
    );
    let o = with(|o| o.nonmanifold_vertices = VertexPolicy::Refuse);
    let e = validate_and_clean(&m, &o).unwrap_err();
    match &e {
        ValidationError::NonManifoldVertex {
            vertex: 0,
            fans: 2,
            faces,
        } => {
            assert_eq!(faces.len(), 2)
        }
        _ => panic!("{e}"),
    }
    assert!(e.to_string().contains("vertex 0"), "{e}");
    // Two triangles touching at a vertex are two components; keeping the largest leaves a
    // manifold triangle.
    let m = Mesh::new(
        vec![
            [0.0, 0.0, 0.0],
            [1.0, 0.0, 0.0],
            [0.0, 1.0, 0.0],
            [-2.0, 0.0, 0.0],
            [0.0, -2.0, 0.0],
        ],
        vec![[0, 1, 2], [0, 3, 4]],
    );
    let o = with(|o| o.components = ComponentPolicy::KeepAll);
    let r = validate_and_clean(&m, &o).unwrap().report;
    assert_eq!(
        (r.components, r.nonmanifold_vertices, r.boundary_loops),
        (2, 1, 2)
    );
    let c = ok(&m);
    assert_eq!(c.report.nonmanifold_vertices, 0);
    assert_eq!(c.new_to_old, vec![0, 3, 4]);
}

#[test]
fn basic_refusals_name_the_element() {
    assert_eq!(err(&Mesh::default()), ValidationError::Empty);
    let mut m = generate::icosphere(0);
    m.vertices[7][1] = f64::NAN;
    let e = err(&m);
    assert!(
        matches!(
            e,
            ValidationError::NonFinite {
                vertex: 7,
                axis: 'y',
                ..
            }
        ),
        "{e}"
    );
    assert!(e.to_string().contains("vertex 7"), "{e}");
    let mut m = generate::icosphere(0);
    m.faces[5][2] = 12;
    let e = err(&m);
    assert_eq!(
        e,
        ValidationError::IndexOutOfRange {
            face: 5,
            corner: 2,
            index: 12,
            n_vertices: 12
        }
    );
    assert!(e.to_string().contains("face 5"), "{e}");
    assert_eq!(e.code(), "index_out_of_range");
}

#[test]
fn load_combines_reader_and_validation() {
    use crate::mesh::io::{LoadError, MeshFormat, load_mesh_bytes};
    // A quad (triangulated), an isolated vertex.
    let s = "OFF\n5 1 0\n0 0 0\n1 0 0\n1 1 0\n0 1 0\n9 9 9\n4 0 1 2 3\n";
    let c = load_mesh_bytes(s.as_bytes(), MeshFormat::Off, "q.off", &Default::default()).unwrap();
    assert_eq!((c.report.vertices, c.report.faces), (4, 2));
    assert_eq!(c.report.warnings.len(), 2, "{:?}", c.report.warnings);
    assert!(c.report.warnings[0].contains("fan-triangulated"));
    assert_eq!(c.old_to_new[4], None);
    // A validation error is reported with the input's name.
    let s = "OFF\n5 3 0\n0 0 0\n1 0 0\n0 1 0\n0 -1 0\n0 0 1\n3 0 1 2\n3 1 0 3\n3 0 1 4\n";
    let e =
        load_mesh_bytes(s.as_bytes(), MeshFormat::Off, "q.off", &Default::default()).unwrap_err();
    let LoadError::Invalid { name, error } = &e else {
        panic!("{e}")
    };
    assert_eq!(name, "q.off");
    assert!(
        std::error::Error::source(&e).is_none(),
        "reason not repeated by chains"
    );
    assert!(matches!(
        error,
        ValidationError::NonManifoldEdge {
            a: 0,
            b: 1,
            count: 3,
            ..
        }
    ));
    assert!(e.to_string().starts_with("q.off: edge (0, 1)"), "{e}");
}

/// Random triangle soups over few vertices (so edges collide): whatever validation accepts is an
/// oriented edge-manifold with consistent maps, non-negative genus and `chi = 2c - 2g - b` up to
/// the extra fans of kept bow-tie vertices.
#[test]
fn random_soups_accepted_only_when_consistent() {
    let mut rng = crate::linalg::Rng::lcg(12345);
    let mut rnd = |n: u64| (rng.next_u64() >> 33) % n;
    let mut accepted = 0;
    for trial in 0..400 {
        let nv = 4 + rnd(6) as usize;
        let nf = 1 + rnd(8) as usize;
        let vertices: Vec<[f64; 3]> = (0..nv)
            .map(|_| [rnd(1000) as f64, rnd(1000) as f64, rnd(1000) as f64])
            .collect();
        let faces: Vec<[u32; 3]> = (0..nf)
            .map(|_| {
                [
                    rnd(nv as u64) as u32,
                    rnd(nv as u64) as u32,
                    rnd(nv as u64) as u32,
                ]
            })
            .collect();
        let m = Mesh::new(vertices, faces);
        let o = with(|o| o.components = ComponentPolicy::KeepAll);
        let Ok(c) = validate_and_clean(&m, &o) else {
            continue;
        };
        accepted += 1;
        let r = &c.report;
        let mut dirs = std::collections::HashMap::new();
        for t in &c.mesh.faces {
            for k in 0..3 {
                let (a, b) = (t[k], t[(k + 1) % 3]);
                assert!(
                    dirs.insert((a, b), ()).is_none(),
                    "trial {trial}: repeated half-edge"
                );
            }
        }
        let edges: HashSet<(u32, u32)> = dirs.keys().map(|&(a, b)| (a.min(b), a.max(b))).collect();
        assert_eq!(edges.len(), r.edges);
        let boundary = dirs
            .keys()
            .filter(|&&(a, b)| !dirs.contains_key(&(b, a)))
            .count();
        assert_eq!(boundary, r.boundary_edges);
        for (n, &o) in c.new_to_old.iter().enumerate() {
            assert_eq!(c.old_to_new[o as usize], Some(n as u32));
            assert_eq!(c.mesh.vertices[n], m.vertices[o as usize]);
        }
        for (f, &o) in c.face_new_to_old.iter().enumerate() {
            let t = m.faces[o as usize].map(|i| c.old_to_new[i as usize].unwrap());
            assert_eq!(t, c.mesh.faces[f]);
        }
        assert!(r.genus >= 0);
        assert_eq!(
            r.euler_characteristic,
            2 * r.components as i64
                - 2 * r.genus
                - r.boundary_loops as i64
                - extra_fans(&c.mesh) as i64,
            "trial {trial}"
        );
    }
    assert!(accepted > 50, "{accepted}");
}

/// Number of fans beyond the first over all vertices (brute force through shared edges).
fn extra_fans(m: &Mesh) -> usize {
    let mut total = 0;
    for v in 0..m.n_vertices() as u32 {
        let star: Vec<usize> = (0..m.n_faces())
            .filter(|&f| m.faces[f].contains(&v))
            .collect();
        let mut fan = vec![usize::MAX; star.len()];
        let mut n = 0;
        for s in 0..star.len() {
            if fan[s] != usize::MAX {
                continue;
            }
            fan[s] = n;
            let mut stack = vec![s];
            while let Some(a) = stack.pop() {
                for b in 0..star.len() {
                    let shared = m.faces[star[a]]
                        .iter()
                        .filter(|&&x| x != v && m.faces[star[b]].contains(&x))
                        .count();
                    if fan[b] == usize::MAX && shared > 0 {
                        fan[b] = n;
                        stack.push(b);
                    }
                }
            }
            n += 1;
        }
        total += n.saturating_sub(1);
    }
    total
}
