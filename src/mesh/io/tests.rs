//! Reader/writer tests on tiny inline fixtures and generated meshes.

use super::*;
use crate::mesh::generate;

const TETRA_OFF: &[u8] =
    b"OFF\n4 4 6\n0 0 0\n1 0 0\n0 1 0\n0 0 1\n3 0 2 1\n3 0 1 3\n3 0 3 2\n3 1 2 3\n";

fn tetra() -> Mesh {
    Mesh::new(
        vec![
            [0.0, 0.0, 0.0],
            [1.0, 0.0, 0.0],
            [0.0, 1.0, 0.0],
            [0.0, 0.0, 1.0],
        ],
        vec![[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]],
    )
}

fn off(s: &str) -> Result<ReadMesh, MeshIoError> {
    read_mesh_bytes(s.as_bytes(), MeshFormat::Off, "t.off")
}
fn obj(s: &str) -> Result<ReadMesh, MeshIoError> {
    read_mesh_bytes(s.as_bytes(), MeshFormat::Obj, "t.obj")
}
fn ply(b: &[u8]) -> Result<ReadMesh, MeshIoError> {
    read_mesh_bytes(b, MeshFormat::Ply, "t.ply")
}

/// Deterministic pseudo-random bytes (the top byte of each LCG output).
fn garbage(n: usize, seed: u64) -> Vec<u8> {
    let mut rng = crate::linalg::Rng::lcg(seed);
    (0..n).map(|_| (rng.next_u64() >> 56) as u8).collect()
}

/// A binary PLY with `double x y z` vertices and `uchar int` faces, little or big endian.
fn ply_binary(mesh: &Mesh, big: bool, nv_header: u64, nf_header: u64) -> Vec<u8> {
    let fmt = if big {
        "binary_big_endian"
    } else {
        "binary_little_endian"
    };
    let mut b = format!(
        "ply\nformat {fmt} 1.0\nelement vertex {nv_header}\nproperty double x\nproperty double y\n\
         property double z\nelement face {nf_header}\nproperty list uchar int vertex_indices\nend_header\n"
    )
    .into_bytes();
    for p in &mesh.vertices {
        for c in p {
            b.extend_from_slice(&if big {
                c.to_be_bytes()
            } else {
                c.to_le_bytes()
            });
        }
    }
    for f in &mesh.faces {
        b.push(3);
        for &c in f {
            let c = c as i32;
            b.extend_from_slice(&if big {
                c.to_be_bytes()
            } else {
                c.to_le_bytes()
            });
        }
    }
    b
}

// ---------------------------------------------------------------- format detection

#[test]
fn format_from_extension_and_name() {
    assert_eq!(
        MeshFormat::from_path(Path::new("a/B.OFF")),
        Some(MeshFormat::Off)
    );
    assert_eq!(
        MeshFormat::from_path(Path::new("x.ply")),
        Some(MeshFormat::Ply)
    );
    assert_eq!(
        MeshFormat::from_path(Path::new("x.obj")),
        Some(MeshFormat::Obj)
    );
    assert_eq!(MeshFormat::from_path(Path::new("x.stl")), None);
    assert_eq!(MeshFormat::from_name("PLY"), Some(MeshFormat::Ply));
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("x.stl");
    std::fs::write(&p, b"solid x\nendsolid x\n").unwrap();
    let e = read_mesh(&p, None).unwrap_err();
    assert!(matches!(e, MeshIoError::UnknownFormat { .. }), "{e}");
    // No usable extension: the content decides; an explicit format wins over both.
    let p = dir.path().join("mesh.dat");
    std::fs::write(&p, TETRA_OFF).unwrap();
    assert_eq!(read_mesh(&p, None).unwrap().mesh, tetra());
    let e = read_mesh(&p, Some(MeshFormat::Ply)).unwrap_err();
    assert!(matches!(e, MeshIoError::Header { .. }), "{e}");
    let e = read_mesh(Path::new("/nonexistent/x.off"), None).unwrap_err();
    assert!(matches!(e, MeshIoError::Io { .. }), "{e}");
    assert!(e.to_string().contains("/nonexistent/x.off"), "{e}");
}

#[test]
fn sniff_detects_each_format() {
    assert_eq!(sniff_format(TETRA_OFF), Some(MeshFormat::Off));
    assert_eq!(
        sniff_format(b"# made by hand\n\nCOFF 3 1 0\n"),
        Some(MeshFormat::Off)
    );
    assert_eq!(sniff_format(b"NCOFF\n"), Some(MeshFormat::Off));
    assert_eq!(
        sniff_format(b"ply\r\nformat ascii 1.0\r\n"),
        Some(MeshFormat::Ply)
    );
    assert_eq!(
        sniff_format(&ply_binary(&tetra(), false, 4, 4)),
        Some(MeshFormat::Ply)
    );
    assert_eq!(
        sniff_format(b"# blender\nmtllib a.mtl\no cube\nv 0 0 0\n"),
        Some(MeshFormat::Obj)
    );
    assert_eq!(sniff_format(b"f 1 2 3\n"), Some(MeshFormat::Obj));
    assert_eq!(sniff_format(b""), None);
    assert_eq!(sniff_format(b"solid cube\nfacet normal 0 0 1\n"), None);
    assert_eq!(sniff_format(&garbage(4096, 7)), None);
    // Sniffed bytes read back with the sniffed format.
    for fmt in [MeshFormat::Off, MeshFormat::Obj, MeshFormat::Ply] {
        let b = write_mesh_bytes(&tetra(), fmt);
        assert_eq!(sniff_format(&b), Some(fmt));
        let m = read_mesh_bytes(&b, sniff_format(&b).unwrap(), "x")
            .unwrap()
            .mesh;
        assert_eq!(m, tetra());
    }
}

// ---------------------------------------------------------------- writers: round trips

#[test]
fn round_trip_every_format_exactly() {
    let dir = tempfile::tempdir().unwrap();
    // Coordinates with awkward decimal expansions and magnitudes.
    let mut torus = generate::torus(2.0, 0.7, 12, 8);
    torus.vertices[0] = [1e-300, -3.0e17, 0.1 + 0.2];
    let meshes = [
        generate::icosphere(1),
        torus,
        generate::rectangle(1.5, 0.3, 4, 3),
    ];
    for (k, m) in meshes.iter().enumerate() {
        for fmt in [MeshFormat::Off, MeshFormat::Obj, MeshFormat::Ply] {
            let p = dir.path().join(format!("m{k}.{}", fmt.extension()));
            write_mesh(&p, m, None).unwrap();
            let r = read_mesh(&p, None).unwrap();
            assert_eq!(&r.mesh, m, "{fmt} round trip of mesh {k}");
            assert!(r.warnings.is_empty(), "{:?}", r.warnings);
        }
        let b = ply::write_ply(m, PlyEncoding::BinaryLittleEndian);
        assert_eq!(
            &ply(&b).unwrap().mesh,
            m,
            "binary PLY round trip of mesh {k}"
        );
        assert_eq!(
            b.len() - header_len(&b),
            24 * m.n_vertices() + 13 * m.n_faces()
        );
    }
}

fn header_len(b: &[u8]) -> usize {
    let h = b"end_header\n";
    b.windows(h.len()).position(|w| w == h).unwrap() + h.len()
}

// ---------------------------------------------------------------- OFF

#[test]
fn off_variants() {
    let r = read_mesh_bytes(TETRA_OFF, MeshFormat::Off, "t.off").unwrap();
    assert_eq!(r.mesh, tetra());
    // Counts on the header line, comments everywhere, CRLF, colours on vertices and faces.
    let s = "# a tetrahedron\r\nCOFF 4 4 6 # counts here\r\n\
             0 0 0 255 0 0 255\r\n1 0 0 0 255 0 255\r\n0 1 0 0 0 255 255\r\n0 0 1 9 9 9 9\r\n\
             # faces\r\n3 0 2 1 255 0 0\r\n3 0 1 3 0.5 0.5 0.5 1\r\n3 0 3 2\r\n3 1 2 3 7\r\n";
    assert_eq!(off(s).unwrap().mesh, tetra());
    // NOFF: normals after the position.
    let s = "NOFF\n4 4 0\n0 0 0 0 0 1\n1 0 0 0 0 1\n0 1 0 0 0 1\n0 0 1 0 0 1\n\
             3 0 2 1\n3 0 1 3\n3 0 3 2\n3 1 2 3\n";
    assert_eq!(off(s).unwrap().mesh, tetra());
    // NCOFF: normals then colours.
    let s = "NCOFF\n4 4 0\n0 0 0 0 0 1 1 0 0 1\n1 0 0 0 0 1 1 0 0 1\n0 1 0 0 0 1 1 0 0 1\n\
             0 0 1 0 0 1 1 0 0 1\n3 0 2 1\n3 0 1 3\n3 0 3 2\n3 1 2 3\n";
    assert_eq!(off(s).unwrap().mesh, tetra());
    // NOFF with a missing normal component is refused.
    let e = off("NOFF\n3 1 0\n0 0 0 0 0\n1 0 0 0 0 1\n0 1 0 0 0 1\n3 0 1 2\n").unwrap_err();
    assert!(
        matches!(e, MeshIoError::Syntax { ref element, index: 0, location: Location::Line(3), .. } if element == "vertex"),
        "{e}"
    );
}

#[test]
fn off_polygons_are_fan_triangulated_with_warning() {
    let s = "OFF\n5 2 0\n0 0 0\n1 0 0\n1 1 0\n0 1 0\n0.5 1.5 0\n4 0 1 2 3\n3 3 2 4\n";
    let r = off(s).unwrap();
    assert_eq!(r.mesh.faces, vec![[0, 1, 2], [0, 2, 3], [3, 2, 4]]);
    assert_eq!(r.warnings.len(), 1);
    assert!(r.warnings[0].starts_with("1 polygons"), "{:?}", r.warnings);
    assert!(r.warnings[0].contains("2 triangles"), "{:?}", r.warnings);
}

#[test]
fn off_empty_and_comment_only() {
    for s in ["", "   \n\n", "# nothing\n# here\n"] {
        let e = off(s).unwrap_err();
        assert!(
            matches!(
                e,
                MeshIoError::Empty {
                    format: MeshFormat::Off,
                    ..
                }
            ),
            "{e}"
        );
        assert!(e.to_string().contains("t.off"), "{e}");
    }
}

#[test]
fn off_truncated() {
    let full = std::str::from_utf8(TETRA_OFF).unwrap();
    // Cut after the second face line.
    let cut: String = full.lines().take(8).map(|l| format!("{l}\n")).collect();
    let e = off(&cut).unwrap_err();
    match &e {
        MeshIoError::Truncated {
            element,
            index,
            announced,
            ..
        } => {
            assert_eq!((element.as_str(), *index, *announced), ("face", 2, 4));
        }
        _ => panic!("{e}"),
    }
    assert!(e.to_string().contains("face 2"), "{e}");
    // Cut in the middle of a face line: "3 0 1" announces 3 indices but lists 2.
    let cut = &full[..full.len() - 4];
    let e = off(cut).unwrap_err();
    assert!(
        matches!(e, MeshIoError::Syntax { ref element, index: 3, location: Location::Line(10), .. } if element == "face"),
        "{e}"
    );
    // Cut among the vertices.
    let e = off("OFF\n4 4 6\n0 0 0\n1 0 0\n").unwrap_err();
    assert!(
        matches!(e, MeshIoError::Truncated { ref element, index: 2, announced: 4, .. } if element == "vertex"),
        "{e}"
    );
    // Header only.
    let e = off("OFF\n").unwrap_err();
    assert!(matches!(e, MeshIoError::Header { .. }), "{e}");
}

#[test]
fn off_non_finite_coordinates() {
    for bad in ["nan", "NaN", "inf", "-inf", "infinity"] {
        let s = format!("OFF\n3 1 0\n0 0 0\n1 {bad} 0\n0 1 0\n3 0 1 2\n");
        let e = off(&s).unwrap_err();
        assert!(
            matches!(
                e,
                MeshIoError::NonFinite {
                    vertex: 1,
                    location: Location::Line(4),
                    ..
                }
            ),
            "{bad}: {e}"
        );
        assert!(e.to_string().contains("vertex 1"), "{e}");
        assert!(e.to_string().contains("line 4"), "{e}");
    }
    let e = off("OFF\n3 1 0\n0 0 0\n1 x 0\n0 1 0\n3 0 1 2\n").unwrap_err();
    assert!(matches!(e, MeshIoError::Syntax { index: 1, .. }), "{e}");
}

#[test]
fn off_index_out_of_range_and_negative() {
    let e = off("OFF\n3 2 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n3 0 1 3\n").unwrap_err();
    assert!(
        matches!(
            e,
            MeshIoError::IndexOutOfRange {
                face: 1,
                index: 3,
                n_vertices: 3,
                location: Location::Line(7),
                ..
            }
        ),
        "{e}"
    );
    assert!(e.to_string().contains("face 1"), "{e}");
    let e = off("OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 -1 2\n").unwrap_err();
    assert!(
        matches!(
            e,
            MeshIoError::NegativeIndex {
                face: 0,
                index: -1,
                location: Location::Line(6),
                ..
            }
        ),
        "{e}"
    );
    assert!(e.to_string().contains("face 0"), "{e}");
    let e = off("OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n2 0 1\n").unwrap_err();
    assert!(
        matches!(
            e,
            MeshIoError::TooFewCorners {
                face: 0,
                count: 2,
                ..
            }
        ),
        "{e}"
    );
}

#[test]
fn off_header_lying_about_counts() {
    // Too many vertices announced, astronomically: must fail as truncated, not allocate.
    // (The face line "3 0 1 2" is a valid vertex line with one colour value.)
    let e = off("OFF\n1000000000000 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n").unwrap_err();
    assert!(
        matches!(e, MeshIoError::Truncated { ref element, index: 4, announced: 1_000_000_000_000, .. } if element == "vertex"),
        "{e}"
    );
    let e = off("OFF\n3 1000000000000 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n").unwrap_err();
    assert!(
        matches!(e, MeshIoError::Truncated { ref element, index: 1, announced: 1_000_000_000_000, .. } if element == "face"),
        "{e}"
    );
    // Too many faces by one.
    let e = off("OFF\n3 2 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n").unwrap_err();
    assert!(
        matches!(
            e,
            MeshIoError::Truncated {
                index: 1,
                announced: 2,
                ..
            }
        ),
        "{e}"
    );
    // Too few faces: the rest is trailing data.
    let e = off("OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n3 0 2 1\n").unwrap_err();
    assert!(
        matches!(
            e,
            MeshIoError::TrailingData {
                location: Location::Line(7),
                ..
            }
        ),
        "{e}"
    );
    // Too few vertices: a vertex line is read as a face.
    let e = off("OFF\n2 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n").unwrap_err();
    assert!(
        matches!(
            e,
            MeshIoError::TooFewCorners {
                face: 0,
                count: 0,
                location: Location::Line(5),
                ..
            }
        ),
        "{e}"
    );
    // Counts that are not numbers.
    let e = off("OFF\n3 -1 0\n").unwrap_err();
    assert!(
        matches!(
            e,
            MeshIoError::Header {
                location: Location::Line(2),
                ..
            }
        ),
        "{e}"
    );
}

#[test]
fn off_binary_garbage_and_wrong_headers() {
    let mut g = vec![0xFFu8, 0xD8, 0xFF, 0xE0];
    g.extend(garbage(2000, 1));
    let e = read_mesh_bytes(&g, MeshFormat::Off, "g.off").unwrap_err();
    assert!(
        matches!(
            e,
            MeshIoError::NotText {
                location: Location::Line(1),
                ..
            }
        ),
        "{e}"
    );
    let e = off("PLY\n").unwrap_err();
    assert!(matches!(e, MeshIoError::Header { .. }), "{e}");
    let e = off("4OFF\n1 0 0\n0 0 0 0\n").unwrap_err();
    assert!(matches!(e, MeshIoError::Header { .. }), "{e}");
    let e = off("OFF BINARY\n").unwrap_err();
    assert!(
        matches!(e, MeshIoError::Header { ref message, .. } if message.contains("binary")),
        "{e}"
    );
    // Binary bytes inside the body.
    let mut b = b"OFF\n3 1 0\n0 0 0\n".to_vec();
    b.extend_from_slice(&[0x80, 0x81, 0xfe, b'\n']);
    let e = read_mesh_bytes(&b, MeshFormat::Off, "g.off").unwrap_err();
    assert!(
        matches!(
            e,
            MeshIoError::NotText {
                location: Location::Line(4),
                ..
            }
        ),
        "{e}"
    );
}

// ---------------------------------------------------------------- OBJ

const QUAD_OBJ: &str = "# two groups sharing vertices, a quad, texcoords/normals, relative indices\n\
mtllib none.mtl\n\
v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nv 5 5 5\nv 2 0 0 1\n\
vt 0 0\nvt 1 0\nvn 0 0 1\n\
o first\ng a\nusemtl red\n\
f 1/1/1 2/2/1 3//1 4\n\
g b\ns off\n\
f 2 -4 -3\n";

#[test]
fn obj_reads_and_keeps_vertex_ids() {
    let r = obj(QUAD_OBJ).unwrap();
    // All six file vertices kept in file order (vertex 5 is unreferenced; validation removes it).
    assert_eq!(r.mesh.n_vertices(), 6);
    assert_eq!(r.mesh.vertices[4], [5.0, 5.0, 5.0]);
    assert_eq!(r.mesh.vertices[5], [2.0, 0.0, 0.0]);
    // Quad fan-triangulated; the second group's face uses relative indices -4 = vertex 2, -3 = 3.
    assert_eq!(r.mesh.faces, vec![[0, 1, 2], [0, 2, 3], [1, 2, 3]]);
    assert!(r.warnings[0].starts_with("1 polygons"), "{:?}", r.warnings);
    // The homogeneous weight divides.
    let r = obj("v 2 4 6 2\nv 0 0 0\nv 1 0 0\nf 1 2 3\n").unwrap();
    assert_eq!(r.mesh.vertices[0], [1.0, 2.0, 3.0]);
    // Vertex colours are ignored; forward references resolve at the end.
    let r = obj("f 1 2 3\nv 0 0 0 1 0 0\nv 1 0 0 0 1 0\nv 0 1 0 0 0 1\n").unwrap();
    assert_eq!(r.mesh.faces, vec![[0, 1, 2]]);
}

#[test]
fn obj_agrees_with_tobj() {
    // The same triangles (as coordinate triples) as tobj with triangulation, on a file with
    // groups, polygons, texcoords and relative indices.
    let src = "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nv 0.5 0.5 1\nvt 0 0\n\
               g base\nf 1/1 4/1 3/1 2/1\ng sides\nf 1 2 5\nf -4 -3 -1\nf 3 4 5\nf 4 1 5\n";
    let ours = obj(src).unwrap().mesh;
    let opts = tobj::LoadOptions {
        triangulate: true,
        single_index: false,
        ..Default::default()
    };
    let (models, _) = tobj::load_obj_buf(&mut src.as_bytes(), &opts, |_| {
        Err(tobj::LoadError::OpenFileFailed)
    })
    .unwrap();
    let key = |p: [f64; 3]| p.map(|c| (c * 1e6).round() as i64);
    let mut theirs: Vec<[[i64; 3]; 3]> = Vec::new();
    for m in &models {
        let pos = &m.mesh.positions;
        for t in m.mesh.indices.chunks(3) {
            let q = |i: u32| {
                let i = i as usize;
                key([
                    pos[3 * i] as f64,
                    pos[3 * i + 1] as f64,
                    pos[3 * i + 2] as f64,
                ])
            };
            theirs.push([q(t[0]), q(t[1]), q(t[2])]);
        }
    }
    let mine: Vec<[[i64; 3]; 3]> = ours
        .faces
        .iter()
        .map(|f| f.map(|v| key(ours.vertices[v as usize])))
        .collect();
    assert_eq!(mine, theirs);
    assert_eq!(mine.len(), 6);
    // ... but tobj gave each group its own vertices: 4 + 5 = 9, where the file has 5.
    let tobj_vertices: usize = models.iter().map(|m| m.mesh.positions.len() / 3).sum();
    assert_eq!(tobj_vertices, 9);
    assert_eq!(ours.n_vertices(), 5);
}

#[test]
fn obj_empty() {
    for s in ["", "\n\n", "# only a comment\n", "o nothing\ng empty\n"] {
        let e = obj(s).unwrap_err();
        assert!(
            matches!(
                e,
                MeshIoError::Empty {
                    format: MeshFormat::Obj,
                    ..
                }
            ),
            "{s:?}: {e}"
        );
    }
}

#[test]
fn obj_truncated() {
    let full = "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n";
    // Cut inside the face: two corners left.
    let e = obj(&full[..full.len() - 3]).unwrap_err();
    assert!(
        matches!(
            e,
            MeshIoError::TooFewCorners {
                face: 0,
                count: 2,
                location: Location::Line(4),
                ..
            }
        ),
        "{e}"
    );
    // Cut inside a vertex line.
    let e = obj(&full[..13]).unwrap_err();
    assert!(
        matches!(e, MeshIoError::Syntax { ref element, index: 1, location: Location::Line(2), .. } if element == "vertex"),
        "{e}"
    );
}

#[test]
fn obj_non_finite() {
    let e = obj("v 0 0 0\nv 1 0 0\nv 0 NaN 0\nf 1 2 3\n").unwrap_err();
    assert!(
        matches!(
            e,
            MeshIoError::NonFinite {
                vertex: 2,
                location: Location::Line(3),
                ..
            }
        ),
        "{e}"
    );
    let e = obj("v 0 0 0\nv inf 0 0\nv 0 1 0\nf 1 2 3\n").unwrap_err();
    assert!(
        matches!(e, MeshIoError::NonFinite { vertex: 1, value, .. } if value == f64::INFINITY),
        "{e}"
    );
}

#[test]
fn obj_index_out_of_range_zero_and_negative() {
    let e = obj("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\nf 1 2 4\n").unwrap_err();
    assert!(
        matches!(
            e,
            MeshIoError::IndexOutOfRange {
                face: 1,
                index: 4,
                n_vertices: 3,
                location: Location::Line(5),
                ..
            }
        ),
        "{e}"
    );
    assert!(e.to_string().contains("face 1"), "{e}");
    // 0 is not an OBJ index (1-based).
    let e = obj("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 0 1 2\n").unwrap_err();
    assert!(
        matches!(
            e,
            MeshIoError::IndexOutOfRange {
                face: 0,
                index: 0,
                ..
            }
        ),
        "{e}"
    );
    // A relative index before the first vertex.
    let e = obj("v 0 0 0\nv 1 0 0\nv 0 1 0\nf -1 -2 -4\n").unwrap_err();
    assert!(
        matches!(
            e,
            MeshIoError::NegativeIndex {
                face: 0,
                index: -4,
                location: Location::Line(4),
                ..
            }
        ),
        "{e}"
    );
    assert!(e.to_string().contains("relative"), "{e}");
    let e = obj("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 x\n").unwrap_err();
    assert!(matches!(e, MeshIoError::Syntax { index: 0, .. }), "{e}");
}

#[test]
fn obj_binary_garbage() {
    let mut g = vec![0x89u8, b'P', b'N', b'G', 0x0d, 0x0a, 0x1a, 0x0a];
    g.extend(garbage(1000, 3));
    let e = read_mesh_bytes(&g, MeshFormat::Obj, "g.obj").unwrap_err();
    assert!(matches!(e, MeshIoError::NotText { .. }), "{e}");
    // Text that is not OBJ: nothing recognised.
    let e = obj("hello world\nthis is not a mesh\n").unwrap_err();
    assert!(matches!(e, MeshIoError::Empty { .. }), "{e}");
    // Unknown keywords among real data are ignored with a warning.
    let r = obj("v 0 0 0\nv 1 0 0\nv 0 1 0\nfoo bar\nf 1 2 3\nl 1 2\n").unwrap();
    assert_eq!(r.mesh.faces.len(), 1);
    assert_eq!(r.warnings.len(), 2, "{:?}", r.warnings);
    assert!(r.warnings[1].contains("line 4"), "{:?}", r.warnings);
}

// ---------------------------------------------------------------- PLY

const TETRA_PLY_ASCII: &str = "ply\nformat ascii 1.0\ncomment a tetrahedron\n\
element vertex 4\nproperty float x\nproperty float y\nproperty float z\n\
element face 4\nproperty list uchar int vertex_indices\nend_header\n\
0 0 0\n1 0 0\n0 1 0\n0 0 1\n3 0 2 1\n3 0 1 3\n3 0 3 2\n3 1 2 3\n";

#[test]
fn ply_ascii_and_binary_both_endians() {
    assert_eq!(ply(TETRA_PLY_ASCII.as_bytes()).unwrap().mesh, tetra());
    let crlf = TETRA_PLY_ASCII.replace('\n', "\r\n");
    assert_eq!(ply(crlf.as_bytes()).unwrap().mesh, tetra());
    let m = generate::icosphere(1);
    assert_eq!(ply(&ply_binary(&m, false, 42, 80)).unwrap().mesh, m);
    assert_eq!(ply(&ply_binary(&m, true, 42, 80)).unwrap().mesh, m);
}

/// Every numeric type for x/y/z and for the list count/index, with extra properties and elements
/// (including list properties) to skip, in both binary encodings and ASCII.
#[test]
fn ply_any_types_and_skipped_elements() {
    let types = [
        ("char", 1usize),
        ("uchar", 1),
        ("short", 2),
        ("ushort", 2),
        ("int", 4),
        ("uint", 4),
        ("float", 4),
        ("double", 8),
        ("int8", 1),
        ("uint16", 2),
        ("float32", 4),
        ("float64", 8),
    ];
    fn enc(ty: &str, v: f64, big: bool) -> Vec<u8> {
        macro_rules! e {
            ($t:ty) => {
                if big {
                    (v as $t).to_be_bytes().to_vec()
                } else {
                    (v as $t).to_le_bytes().to_vec()
                }
            };
        }
        match ty {
            "char" | "int8" => e!(i8),
            "uchar" | "uint8" => e!(u8),
            "short" | "int16" => e!(i16),
            "ushort" | "uint16" => e!(u16),
            "int" | "int32" => e!(i32),
            "uint" | "uint32" => e!(u32),
            "float" | "float32" => e!(f32),
            _ => e!(f64),
        }
    }
    let m = tetra();
    let int_types: Vec<&str> = types
        .iter()
        .map(|t| t.0)
        .filter(|t| !t.starts_with("float") && *t != "double")
        .collect();
    for (ci, &(cty, _)) in types.iter().enumerate() {
        let count_ty = int_types[ci % int_types.len()];
        let index_ty = int_types[(ci + 3) % int_types.len()];
        let face_prop = if ci % 2 == 0 {
            "vertex_indices"
        } else {
            "vertex_index"
        };
        for mode in 0..3 {
            let fmt = ["ascii", "binary_little_endian", "binary_big_endian"][mode];
            let big = mode == 2;
            let header = format!(
                "ply\nformat {fmt} 1.0\nobj_info generated\nelement camera 1\nproperty list uchar float view\n\
                 property int id\nelement vertex 4\nproperty {cty} nx\nproperty {cty} x\n\
                 property list uchar short junk\nproperty {cty} y\nproperty {cty} z\nproperty uchar red\n\
                 element face 4\nproperty uchar flags\nproperty list {count_ty} {index_ty} {face_prop}\n\
                 property list uchar double uv\nelement edge 2\nproperty int vertex1\nproperty int vertex2\n\
                 end_header\n"
            );
            let mut b = header.into_bytes();
            let push = |b: &mut Vec<u8>, ty: &str, v: f64| {
                if mode == 0 {
                    b.extend_from_slice(format!("{v} ").as_bytes());
                } else {
                    b.extend(enc(ty, v, big));
                }
            };
            // camera: list of 2 floats, then id
            push(&mut b, "uchar", 2.0);
            push(&mut b, "float", 0.5);
            push(&mut b, "float", -1.5);
            push(&mut b, "int", 7.0);
            if mode == 0 {
                b.push(b'\n');
            }
            for (k, p) in m.vertices.iter().enumerate() {
                push(&mut b, cty, 1.0);
                push(&mut b, cty, p[0]);
                push(&mut b, "uchar", k as f64); // junk list of k shorts
                for j in 0..k {
                    push(&mut b, "short", -(j as f64));
                }
                push(&mut b, cty, p[1]);
                push(&mut b, cty, p[2]);
                push(&mut b, "uchar", 200.0);
                if mode == 0 {
                    b.push(b'\n');
                }
            }
            for f in &m.faces {
                push(&mut b, "uchar", 1.0);
                push(&mut b, count_ty, 3.0);
                for &c in f {
                    push(&mut b, index_ty, c as f64);
                }
                push(&mut b, "uchar", 1.0);
                push(&mut b, "double", 0.25);
                if mode == 0 {
                    b.push(b'\n');
                }
            }
            for k in 0..2 {
                push(&mut b, "int", k as f64);
                push(&mut b, "int", 3.0);
            }
            let r = ply(&b).unwrap_or_else(|e| panic!("{cty}/{count_ty}/{index_ty}/{fmt}: {e}"));
            assert_eq!(r.mesh, m, "{cty}/{count_ty}/{index_ty}/{fmt}");
            assert!(
                r.warnings
                    .iter()
                    .any(|w| w.contains("camera (1)") && w.contains("edge (2)")),
                "{:?}",
                r.warnings
            );
        }
    }
}

#[test]
fn ply_quads_and_face_before_vertex() {
    let s = "ply\nformat ascii 1.0\nelement face 1\nproperty list uchar uint vertex_index\n\
             element vertex 4\nproperty double x\nproperty double y\nproperty double z\nend_header\n\
             4 0 1 2 3\n0 0 0\n1 0 0\n1 1 0\n0 1 0\n";
    let r = ply(s.as_bytes()).unwrap();
    assert_eq!(r.mesh.faces, vec![[0, 1, 2], [0, 2, 3]]);
    assert!(r.warnings[0].starts_with("1 polygons"), "{:?}", r.warnings);
}

#[test]
fn ply_empty_and_truncated() {
    for b in [&b""[..], b"\n \n"] {
        let e = ply(b).unwrap_err();
        assert!(
            matches!(
                e,
                MeshIoError::Empty {
                    format: MeshFormat::Ply,
                    ..
                }
            ),
            "{e}"
        );
    }
    // Truncated inside the header.
    let e = ply(&TETRA_PLY_ASCII.as_bytes()[..60]).unwrap_err();
    assert!(
        matches!(
            e,
            MeshIoError::Header {
                location: Location::End,
                ..
            }
        ),
        "{e}"
    );
    // Truncated ASCII body: the last face lost its last index.
    let s = &TETRA_PLY_ASCII[..TETRA_PLY_ASCII.len() - 2];
    let e = ply(s.as_bytes()).unwrap_err();
    assert!(
        matches!(e, MeshIoError::Truncated { ref element, index: 3, announced: 4, .. } if element == "face"),
        "{e}"
    );
    // Truncated binary body, in the vertices and in the faces.
    let m = tetra();
    let b = ply_binary(&m, false, 4, 4);
    let h = header_len(&b);
    let e = ply(&b[..h + 24 * 2 + 5]).unwrap_err();
    assert!(
        matches!(e, MeshIoError::Truncated { ref element, index: 2, .. } if element == "vertex"),
        "{e}"
    );
    let e = ply(&b[..b.len() - 1]).unwrap_err();
    assert!(
        matches!(e, MeshIoError::Truncated { ref element, index: 3, location: Location::Byte(o), .. }
            if element == "face" && o == b.len() - 4),
        "{e}"
    );
    assert!(e.to_string().contains("face 3"), "{e}");
}

#[test]
fn ply_non_finite() {
    let s = TETRA_PLY_ASCII.replace("0 0 1\n3", "0 nan 1\n3");
    let e = ply(s.as_bytes()).unwrap_err();
    assert!(
        matches!(
            e,
            MeshIoError::NonFinite {
                vertex: 3,
                location: Location::Line(14),
                ..
            }
        ),
        "{e}"
    );
    let mut m = tetra();
    m.vertices[2][2] = f64::NEG_INFINITY;
    for big in [false, true] {
        let b = ply_binary(&m, big, 4, 4);
        let h = header_len(&b);
        let e = ply(&b).unwrap_err();
        match e {
            MeshIoError::NonFinite {
                vertex: 2,
                location: Location::Byte(o),
                value,
                ..
            } => {
                assert_eq!(o, h + 24 * 2 + 16);
                assert_eq!(value, f64::NEG_INFINITY);
            }
            _ => panic!("{e}"),
        }
    }
}

#[test]
fn ply_index_out_of_range_and_negative() {
    let s = TETRA_PLY_ASCII.replace("3 1 2 3\n", "3 1 2 4\n");
    let e = ply(s.as_bytes()).unwrap_err();
    assert!(
        matches!(
            e,
            MeshIoError::IndexOutOfRange {
                face: 3,
                index: 4,
                n_vertices: 4,
                location: Location::Line(18),
                ..
            }
        ),
        "{e}"
    );
    let s = TETRA_PLY_ASCII.replace("3 0 1 3\n", "3 0 -1 3\n");
    let e = ply(s.as_bytes()).unwrap_err();
    assert!(
        matches!(
            e,
            MeshIoError::NegativeIndex {
                face: 1,
                index: -1,
                ..
            }
        ),
        "{e}"
    );
    let mut m = tetra();
    m.faces[2][1] = u32::MAX; // written as int -1
    let b = ply_binary(&m, true, 4, 4);
    let h = header_len(&b);
    let e = ply(&b).unwrap_err();
    match e {
        MeshIoError::NegativeIndex {
            face: 2,
            index: -1,
            location: Location::Byte(o),
            ..
        } => assert_eq!(o, h + 96 + 2 * 13 + 1 + 4),
        _ => panic!("{e}"),
    }
    m.faces[2][1] = 9;
    let e = ply(&ply_binary(&m, false, 4, 4)).unwrap_err();
    assert!(
        matches!(
            e,
            MeshIoError::IndexOutOfRange {
                face: 2,
                index: 9,
                ..
            }
        ),
        "{e}"
    );
    assert!(e.to_string().contains("face 2"), "{e}");
}

#[test]
fn ply_header_lying_about_counts() {
    let m = tetra();
    // 10^12 vertices announced: truncated, without allocating.
    let e = ply(&ply_binary(&m, false, 1_000_000_000_000, 4)).unwrap_err();
    assert!(
        matches!(e, MeshIoError::Truncated { ref element, announced: 1_000_000_000_000, .. } if element == "vertex"),
        "{e}"
    );
    let e = ply(&ply_binary(&m, false, 4, 1_000_000_000_000)).unwrap_err();
    assert!(
        matches!(e, MeshIoError::Truncated { ref element, index: 4, .. } if element == "face"),
        "{e}"
    );
    let s = TETRA_PLY_ASCII.replace("element vertex 4", "element vertex 1000000000000");
    let e = ply(s.as_bytes()).unwrap_err();
    assert!(matches!(e, MeshIoError::Truncated { .. }), "{e}");
    // Too few faces announced: trailing data.
    let b = ply_binary(&m, false, 4, 3);
    let e = ply(&b).unwrap_err();
    match e {
        MeshIoError::TrailingData {
            location: Location::Byte(o),
            ..
        } => assert_eq!(o, b.len() - 13),
        _ => panic!("{e}"),
    }
    let s = TETRA_PLY_ASCII.replace("element face 4", "element face 3");
    let e = ply(s.as_bytes()).unwrap_err();
    assert!(
        matches!(
            e,
            MeshIoError::TrailingData {
                location: Location::Line(18),
                ..
            }
        ),
        "{e}"
    );
    // A list length larger than the file (binary uint count).
    let mut b = b"ply\nformat binary_little_endian 1.0\nelement vertex 0\nproperty float x\n\
                  property float y\nproperty float z\nelement face 1\n\
                  property list uint int vertex_indices\nend_header\n"
        .to_vec();
    b.extend_from_slice(&u32::MAX.to_le_bytes());
    let e = ply(&b).unwrap_err();
    assert!(
        matches!(e, MeshIoError::Truncated { ref element, index: 0, .. } if element == "face"),
        "{e}"
    );
    assert_eq!(capped_capacity(1_000_000_000_000, 1000, 12), 83);
}

#[test]
fn ply_bad_headers_and_binary_garbage() {
    let mut g = vec![0xFFu8, 0xD8];
    g.extend(garbage(3000, 5));
    let e = ply(&g).unwrap_err();
    assert!(
        matches!(
            e,
            MeshIoError::Header {
                location: Location::Line(1),
                ..
            }
        ),
        "{e}"
    );
    let cases = [
        ("ply\nelement vertex 1\nend_header\n", 3usize),
        ("ply\nformat xml 1.0\n", 2),
        ("ply\nformat ascii 1.0\nproperty float x\n", 3),
        (
            "ply\nformat ascii 1.0\nelement vertex 1\nproperty quad x\n",
            4,
        ),
        (
            "ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nend_header\n0\n",
            5,
        ),
        ("ply\nformat ascii 1.0\nelement vertex x\n", 3),
        ("ply\nformat ascii 1.0\nbogus\n", 3),
        (
            "ply\nformat ascii 1.0\nelement vertex 0\nproperty float x\nproperty float y\n\
             property float z\nelement face 0\nproperty list float int vertex_indices\nend_header\n",
            8,
        ),
        (
            "ply\nformat ascii 1.0\nelement vertex 0\nproperty float x\nproperty float y\n\
             property float z\nelement face 0\nproperty list uchar float vertex_indices\nend_header\n",
            9,
        ),
    ];
    for (s, line) in cases {
        let e = ply(s.as_bytes()).unwrap_err();
        assert!(
            matches!(e, MeshIoError::Header { location: Location::Line(l), .. } if l == line),
            "{s:?}: {e}"
        );
    }
    // A valid header followed by random bytes: never a panic, and any mesh returned indexes
    // only its own vertices.
    let m = tetra();
    let b = ply_binary(&m, false, 4, 4);
    let h = header_len(&b);
    for seed in 0..200u64 {
        let mut x = b[..h].to_vec();
        x.extend(garbage(96 + 52 + (seed as usize % 7), seed));
        if let Ok(r) = ply(&x) {
            let n = r.mesh.n_vertices() as u32;
            assert!(r.mesh.faces.iter().flatten().all(|&i| i < n));
            assert_eq!(r.mesh.n_vertices(), 4);
        }
    }
    // Garbage body in ASCII mode.
    let mut x = TETRA_PLY_ASCII.as_bytes()[..header_len(TETRA_PLY_ASCII.as_bytes())].to_vec();
    x.extend_from_slice(&[0x80, 0xfe, 0xff, b' ', b'1']);
    let e = ply(&x).unwrap_err();
    assert!(
        matches!(e, MeshIoError::Syntax { ref element, index: 0, .. } if element == "vertex"),
        "{e}"
    );
}

/// Mutated valid files (byte flips, insertions, truncations) in every format: a reader either
/// refuses or returns a mesh whose indices are in range and coordinates finite; it never panics.
#[test]
fn mutated_files_are_refused_or_valid() {
    let m = generate::icosphere(1);
    let inputs = [
        (MeshFormat::Off, write_mesh_bytes(&m, MeshFormat::Off)),
        (MeshFormat::Obj, write_mesh_bytes(&m, MeshFormat::Obj)),
        (MeshFormat::Ply, write_mesh_bytes(&m, MeshFormat::Ply)),
        (
            MeshFormat::Ply,
            ply::write_ply(&m, PlyEncoding::BinaryLittleEndian),
        ),
    ];
    let mut refused = 0usize;
    for (fmt, base) in &inputs {
        for seed in 0..150u64 {
            let r = garbage(8, seed * 7 + 1);
            let mut b = base.clone();
            let pos = |k: usize| (r[k] as usize * 257 + r[k + 1] as usize * 13) % b.len();
            match seed % 4 {
                0 => {
                    let p = pos(0);
                    b[p] ^= 1 << (r[2] % 8);
                }
                1 => {
                    let p = pos(0);
                    b[p] = [b'-', b'9', b' ', b'\n', 0xff, b'e', b'.', b'#'][r[2] as usize % 8];
                }
                2 => {
                    let p = pos(0);
                    b.truncate(p);
                }
                _ => {
                    let p = pos(0);
                    b.insert(p, [b'-', b'1', b' ', b'\n', 0x00, b'n'][r[2] as usize % 6]);
                }
            }
            match read_mesh_bytes(&b, *fmt, "fuzz") {
                Ok(rm) => {
                    let n = rm.mesh.n_vertices() as u32;
                    assert!(rm.mesh.faces.iter().flatten().all(|&i| i < n));
                    assert!(rm.mesh.vertices.iter().flatten().all(|c| c.is_finite()));
                }
                Err(e) => {
                    refused += 1;
                    assert!(e.to_string().starts_with("fuzz: "), "{e}");
                }
            }
        }
    }
    // Most mutations of a consistent file are detected.
    assert!(refused > 300, "{refused} of 600 refused");
}

/// [`ReadLimits`]: every reader stops at the first vertex or face over a cap (OFF and PLY at a
/// header announcing more), naming the count, the limit and the place; at the caps exactly the
/// mesh is read.
#[test]
fn read_limits_stop_each_reader_early() {
    let mesh = generate::icosphere(1); // 42 vertices, 80 faces
    let at = |v: usize, f: usize| ReadLimits {
        max_vertices: v,
        max_faces: f,
    };
    for format in [MeshFormat::Off, MeshFormat::Obj, MeshFormat::Ply] {
        let bytes = write_mesh_bytes(&mesh, format);
        let ok = read_mesh_bytes_with(&bytes, format, "m", &at(42, 80)).unwrap();
        assert_eq!(ok.mesh.n_vertices(), 42);
        assert_eq!(ok.mesh.n_faces(), 80);
        for (limits, what, limit) in [(at(41, 80), "vertices", 41), (at(42, 79), "faces", 79)] {
            let e = read_mesh_bytes_with(&bytes, format, "m", &limits).unwrap_err();
            let MeshIoError::OverLimit {
                what: w,
                limit: l,
                location,
                ..
            } = &e
            else {
                panic!("{format}: {e}");
            };
            assert_eq!((*w, *l), (what, limit), "{format}: {e}");
            assert_eq!(e.code(), "over_limit");
            let text = e.to_string();
            assert!(
                text.ends_with(&format!("the limit is {limit} {what}")),
                "{text}"
            );
            match format {
                // Refused at the header (line 2: the counts; the PLY header ends at line 10).
                MeshFormat::Off => {
                    assert_eq!(*location, Location::Line(2), "{text}");
                    assert!(text.contains("the header announces"), "{text}");
                }
                MeshFormat::Ply => {
                    assert_eq!(*location, Location::Line(10), "{text}");
                    assert!(text.contains("the header announces"), "{text}");
                }
                // OBJ: the 42nd vertex is on line 43 (after a comment), the 80th face on 123.
                MeshFormat::Obj => {
                    let line = if what == "vertices" { 43 } else { 123 };
                    assert_eq!(*location, Location::Line(line), "{text}");
                    assert!(
                        text.contains(&format!("more than {limit} {what}")),
                        "{text}"
                    );
                }
            }
        }
    }
    // A polygon counts as its triangles: one quad is 2 faces, over a cap of 1 although the
    // header announces 1 face.
    let quad = "OFF\n4 1 0\n0 0 0\n1 0 0\n1 1 0\n0 1 0\n4 0 1 2 3\n";
    let e = read_mesh_bytes_with(quad.as_bytes(), MeshFormat::Off, "q", &at(4, 1)).unwrap_err();
    assert_eq!(
        e.to_string(),
        "q: line 7: more than 1 faces; the limit is 1 faces"
    );
    let quad_ply = b"ply\nformat ascii 1.0\nelement vertex 4\nproperty float x\n\
        property float y\nproperty float z\nelement face 1\n\
        property list uchar int vertex_indices\nend_header\n\
        0 0 0\n1 0 0\n1 1 0\n0 1 0\n4 0 1 2 3\n";
    let e = read_mesh_bytes_with(quad_ply, MeshFormat::Ply, "q", &at(4, 1)).unwrap_err();
    assert!(
        matches!(e, MeshIoError::OverLimit { what: "faces", .. }),
        "{e}"
    );
    // A header announcing 10^12 vertices is refused at the header under a cap, before the
    // body (which does not exist) is looked at.
    let e = read_mesh_bytes_with(
        b"OFF\n1000000000000 1 0\n",
        MeshFormat::Off,
        "h",
        &at(500_000, 1_000_000),
    )
    .unwrap_err();
    assert_eq!(
        e.to_string(),
        "h: line 2: the header announces 1000000000000 vertices; the limit is 500000 vertices"
    );
}

/// A PLY element without properties and an enormous count has nothing to read: it is skipped
/// at once (it used to loop over 2^64 empty elements).
#[test]
fn ply_element_without_properties_is_skipped_at_once() {
    let b = b"ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\n\
        property float z\nelement nothing 18446744073709551615\nelement face 1\n\
        property list uchar int vertex_indices\nend_header\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n";
    let t0 = std::time::Instant::now();
    let r = ply(b).unwrap();
    assert!(t0.elapsed() < std::time::Duration::from_secs(1));
    assert_eq!((r.mesh.n_vertices(), r.mesh.n_faces()), (3, 1));
    assert!(
        r.warnings
            .iter()
            .any(|w| w.contains("nothing (18446744073709551615)")),
        "{:?}",
        r.warnings
    );
}
