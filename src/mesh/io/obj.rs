//! Wavefront OBJ reader and writer (geometry only).
//!
//! Read: `v x y z [w]` or `v x y z r g b` (w divides the coordinates, colours are ignored) and
//! `f a b c ...` with corners `v`, `v/vt`, `v//vn` or `v/vt/vn`; indices are 1-based, negative
//! indices are relative (`-1` = the last vertex defined so far), forward references are resolved
//! at the end of the file. Polygons are fan-triangulated. `vt`, `vn`, `o`, `g`, `s`, `usemtl`,
//! `mtllib` and the other OBJ keywords are ignored (one mesh, one vertex array); `l`/`p` elements
//! and unknown keywords are ignored with a warning.
//!
//! Why not `tobj` for reading: `tobj` renumbers vertices in order of first reference, drops
//! unreferenced ones, and gives each `o`/`g`/`usemtl` group its own copy of the vertices it
//! uses. flowmatch needs the file's vertex ids unchanged (user vertex maps and ground-truth
//! correspondences index them) and one connected vertex array, and errors that name the line.
//! The tests check this reader against `tobj` on the same files (same triangles).

use super::text::{Lines, parse_f64};
use super::{Location, MeshFormat, MeshIoError, ReadLimits, ReadMesh, push_fan};
use crate::mesh::Mesh;
use std::fmt::Write as _;

/// Keywords of the OBJ format that carry nothing flowmatch uses.
const IGNORED: &[&str] = &[
    "vt",
    "vn",
    "vp",
    "o",
    "g",
    "s",
    "mg",
    "usemtl",
    "mtllib",
    "usemap",
    "maplib",
    "cstype",
    "deg",
    "bmat",
    "step",
    "curv",
    "curv2",
    "surf",
    "parm",
    "trim",
    "hole",
    "scrv",
    "sp",
    "end",
    "con",
    "bevel",
    "c_interp",
    "d_interp",
    "lod",
    "shadow_obj",
    "trace_obj",
    "ctech",
    "stech",
];

/// Read an OBJ file. See the module documentation.
pub fn read_obj(bytes: &[u8], name: &str) -> Result<ReadMesh, MeshIoError> {
    read_obj_with(bytes, name, &ReadLimits::default())
}

/// [`read_obj`] under `limits`: stops at the first vertex line, or the face line whose
/// triangles, over the limit.
pub fn read_obj_with(
    bytes: &[u8],
    name: &str,
    limits: &ReadLimits,
) -> Result<ReadMesh, MeshIoError> {
    let nm = || name.to_string();
    let syntax = |line: usize, element: &str, index: usize, message: String| MeshIoError::Syntax {
        name: nm(),
        location: Location::Line(line),
        element: element.to_string(),
        index: index as u64,
        message,
    };
    let mut vertices: Vec<[f64; 3]> = Vec::new();
    let mut faces: Vec<[u32; 3]> = Vec::new();
    let mut n_polys = 0usize; // source face lines
    let mut polygons = 0usize;
    let mut poly_tris = 0usize;
    let mut ignored_lp = 0usize;
    let mut unknown: Option<(usize, String)> = None;
    let mut n_unknown = 0usize;
    // Forward references: (face, line, index as written, resolved 0-based).
    let mut forward: Vec<(usize, usize, i64, u64)> = Vec::new();
    let mut idx: Vec<u32> = Vec::new();
    let mut any = false;
    for item in Lines::new(bytes) {
        let (l, s) = item.map_err(|l| MeshIoError::NotText {
            name: nm(),
            location: Location::Line(l),
        })?;
        any = true;
        let mut toks = s.split_whitespace();
        let kw = toks.next().unwrap_or("");
        match kw {
            "v" => {
                let i = vertices.len();
                let mut vals = [0.0f64; 7];
                let mut n = 0usize;
                for t in toks {
                    let x = parse_f64(t)
                        .ok_or_else(|| syntax(l, "vertex", i, format!("invalid number {t:?}")))?;
                    if n < 7 {
                        vals[n] = x;
                    }
                    n += 1;
                }
                if !(n == 3 || n == 4 || n == 6) {
                    return Err(syntax(
                        l,
                        "vertex",
                        i,
                        format!("expected `x y z`, `x y z w` or `x y z r g b`, found {n} numbers"),
                    ));
                }
                let mut p = [vals[0], vals[1], vals[2]];
                if let Some(&x) = p.iter().find(|x| !x.is_finite()) {
                    return Err(MeshIoError::NonFinite {
                        name: nm(),
                        location: Location::Line(l),
                        vertex: i,
                        value: x,
                    });
                }
                if n == 4 {
                    let w = vals[3];
                    if !w.is_finite() || w == 0.0 {
                        return Err(syntax(l, "vertex", i, format!("invalid weight w = {w}")));
                    }
                    p = [p[0] / w, p[1] / w, p[2] / w];
                }
                vertices.push(p);
                ReadLimits::check_count(
                    limits.max_vertices,
                    vertices.len(),
                    "vertices",
                    name,
                    Location::Line(l),
                )?;
            }
            "f" | "fo" => {
                let fi = n_polys;
                n_polys += 1;
                idx.clear();
                let mut count = 0usize;
                for t in toks {
                    count += 1;
                    let vs = t.split('/').next().unwrap_or("");
                    let x: i64 = vs.parse().map_err(|_| {
                        syntax(l, "face", fi, format!("invalid vertex reference {t:?}"))
                    })?;
                    let defined = vertices.len() as i64;
                    let resolved = if x < 0 {
                        let r = defined + x;
                        if r < 0 {
                            return Err(MeshIoError::NegativeIndex {
                                name: nm(),
                                location: Location::Line(l),
                                face: fi,
                                index: x,
                                detail: format!(
                                    " (a relative index before the first vertex: {defined} vertices defined so far)"
                                ),
                            });
                        }
                        r
                    } else if x == 0 {
                        return Err(MeshIoError::IndexOutOfRange {
                            name: nm(),
                            location: Location::Line(l),
                            face: fi,
                            index: 0,
                            n_vertices: vertices.len(),
                        });
                    } else {
                        x - 1
                    };
                    if resolved >= u32::MAX as i64 {
                        return Err(MeshIoError::IndexOutOfRange {
                            name: nm(),
                            location: Location::Line(l),
                            face: fi,
                            index: x,
                            n_vertices: vertices.len(),
                        });
                    }
                    if resolved >= defined {
                        forward.push((fi, l, x, resolved as u64));
                    }
                    idx.push(resolved as u32);
                }
                if count < 3 {
                    return Err(MeshIoError::TooFewCorners {
                        name: nm(),
                        location: Location::Line(l),
                        face: fi,
                        count,
                    });
                }
                if count > 3 {
                    polygons += 1;
                    poly_tris += count - 2;
                }
                push_fan(&mut faces, &idx);
                ReadLimits::check_count(
                    limits.max_faces,
                    faces.len(),
                    "faces",
                    name,
                    Location::Line(l),
                )?;
            }
            "l" | "p" => ignored_lp += 1,
            k if IGNORED.contains(&k) => {}
            k => {
                n_unknown += 1;
                if unknown.is_none() {
                    unknown = Some((l, k.chars().take(20).collect()));
                }
            }
        }
    }
    if !any || (vertices.is_empty() && faces.is_empty()) {
        return Err(MeshIoError::Empty {
            name: nm(),
            format: MeshFormat::Obj,
        });
    }
    if let Some(&(face, line, index, _)) = forward.iter().find(|f| f.3 >= vertices.len() as u64) {
        return Err(MeshIoError::IndexOutOfRange {
            name: nm(),
            location: Location::Line(line),
            face,
            index,
            n_vertices: vertices.len(),
        });
    }
    let mut warnings: Vec<String> = super::triangulation_warning(polygons, poly_tris)
        .into_iter()
        .collect();
    if ignored_lp > 0 {
        warnings.push(format!(
            "ignored {ignored_lp} line/point (`l`/`p`) elements"
        ));
    }
    if let Some((l, k)) = unknown {
        warnings.push(format!(
            "ignored {n_unknown} lines with unknown keywords (first: line {l}, {k:?})"
        ));
    }
    Ok(ReadMesh {
        mesh: Mesh::new(vertices, faces),
        warnings,
    })
}

/// Serialise `mesh` as OBJ (`v x y z` lines, then 1-based `f i j k` lines).
pub fn write_obj(mesh: &Mesh) -> Vec<u8> {
    let mut s = String::with_capacity(32 * mesh.n_vertices() + 16 * mesh.n_faces() + 64);
    let _ = writeln!(
        s,
        "# flowmatch: {} vertices, {} faces",
        mesh.n_vertices(),
        mesh.n_faces()
    );
    for p in &mesh.vertices {
        let _ = writeln!(s, "v {:?} {:?} {:?}", p[0], p[1], p[2]);
    }
    for f in &mesh.faces {
        let _ = writeln!(s, "f {} {} {}", f[0] + 1, f[1] + 1, f[2] + 1);
    }
    s.into_bytes()
}
