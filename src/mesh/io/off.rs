//! OFF reader and writer (ASCII).
//!
//! Accepted headers: `OFF`, `COFF`, `NOFF`, `NCOFF`, `STOFF` and combinations (`[ST][C][N]OFF`);
//! the counts `n_vertices n_faces [n_edges]` may follow on the header line or on the next
//! significant line; `#` starts a comment anywhere. Vertex lines carry `x y z`, then normals (N),
//! texture coordinates (ST) and up to four colour values, all ignored. Face lines are
//! `n i_1 .. i_n` (0-based) optionally followed by up to four colour values; polygons are
//! fan-triangulated. `4OFF`/`nOFF` (other dimensions) and `OFF BINARY` are refused.
//! One element per line (the common practice), which lets errors name the line.

use super::text::{Lines, parse_f64};
use super::{Location, MeshFormat, MeshIoError, ReadLimits, ReadMesh, capped_capacity, push_fan};
use crate::mesh::Mesh;
use std::fmt::Write as _;

/// Flags of an OFF keyword `[ST][C][N][4][n]OFF`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub(crate) struct OffKeyword {
    pub texcoords: bool,
    pub colors: bool,
    pub normals: bool,
    /// `4OFF` or `nOFF`: not three-dimensional.
    pub other_dimension: bool,
}

/// Parse an OFF keyword: `OFF` with the optional prefixes `ST`, `C`, `N`, `4`, `n`, each at most
/// once and in any order (`NCOFF` and `CNOFF` both occur in the wild); `None` when `kw` is not one.
pub(crate) fn parse_off_keyword(kw: &str) -> Option<OffKeyword> {
    let mut rest = kw.strip_suffix("OFF")?;
    let mut k = OffKeyword::default();
    let mut seen = [false; 4];
    while !rest.is_empty() {
        let (slot, len) = if rest.starts_with("ST") {
            (0, 2)
        } else {
            match rest.as_bytes()[0] {
                b'C' => (1, 1),
                b'N' => (2, 1),
                b'4' | b'n' => (3, 1),
                _ => return None,
            }
        };
        if seen[slot] {
            return None;
        }
        seen[slot] = true;
        rest = &rest[len..];
    }
    k.texcoords = seen[0];
    k.colors = seen[1];
    k.normals = seen[2];
    k.other_dimension = seen[3];
    Some(k)
}

/// Read an ASCII OFF file. See the module documentation for the accepted syntax.
pub fn read_off(bytes: &[u8], name: &str) -> Result<ReadMesh, MeshIoError> {
    read_off_with(bytes, name, &ReadLimits::default())
}

/// [`read_off`] under `limits`: a header announcing more vertices or faces is refused before
/// the body is read, and polygons triangulating into more faces stop the reader.
pub fn read_off_with(
    bytes: &[u8],
    name: &str,
    limits: &ReadLimits,
) -> Result<ReadMesh, MeshIoError> {
    let nm = || name.to_string();
    let header = |line: usize, message: String| MeshIoError::Header {
        name: nm(),
        location: Location::Line(line),
        message,
    };
    let syntax = |line: usize, element: &str, index: u64, message: String| MeshIoError::Syntax {
        name: nm(),
        location: Location::Line(line),
        element: element.to_string(),
        index,
        message,
    };
    let mut lines = Lines::new(bytes);
    let (ln, first) = match lines.next() {
        None => {
            return Err(MeshIoError::Empty {
                name: nm(),
                format: MeshFormat::Off,
            });
        }
        Some(Err(l)) => {
            return Err(MeshIoError::NotText {
                name: nm(),
                location: Location::Line(l),
            });
        }
        Some(Ok(x)) => x,
    };
    let mut toks = first.split_whitespace();
    let kw_tok = toks.next().unwrap_or("");
    let kw = parse_off_keyword(kw_tok).ok_or_else(|| {
        header(
            ln,
            format!("not an OFF file: expected an OFF/COFF/NOFF/NCOFF keyword, found {kw_tok:?}"),
        )
    })?;
    if kw.other_dimension {
        return Err(header(
            ln,
            format!("{kw_tok}: only 3-dimensional OFF is supported"),
        ));
    }
    let mut counts: Vec<&str> = toks.collect();
    if counts.first() == Some(&"BINARY") {
        return Err(header(ln, "binary OFF is not supported".into()));
    }
    let mut counts_line = ln;
    if counts.is_empty() {
        match lines.next() {
            None => {
                return Err(header(
                    ln,
                    "missing `n_vertices n_faces n_edges` counts".into(),
                ));
            }
            Some(Err(l)) => {
                return Err(MeshIoError::NotText {
                    name: nm(),
                    location: Location::Line(l),
                });
            }
            Some(Ok((l, c))) => {
                counts_line = l;
                counts = c.split_whitespace().collect();
            }
        }
    }
    if counts.len() < 2 || counts.len() > 3 {
        return Err(header(
            counts_line,
            format!(
                "expected `n_vertices n_faces [n_edges]`, found {:?}",
                counts.join(" ")
            ),
        ));
    }
    let parse_count = |s: &str, what: &str| -> Result<u64, MeshIoError> {
        s.parse::<u64>()
            .map_err(|_| header(counts_line, format!("invalid {what} count {s:?}")))
    };
    let nv = parse_count(counts[0], "vertex")?;
    let nf = parse_count(counts[1], "face")?;
    if let Some(e) = counts.get(2) {
        parse_count(e, "edge")?;
    }
    let at_counts = Location::Line(counts_line);
    ReadLimits::check_announced(limits.max_vertices, nv, "vertices", name, at_counts)?;
    ReadLimits::check_announced(limits.max_faces, nf, "faces", name, at_counts)?;
    let need = 3 + if kw.normals { 3 } else { 0 } + if kw.texcoords { 2 } else { 0 };
    let truncated = |element: &str, index: u64, announced: u64| MeshIoError::Truncated {
        name: nm(),
        location: Location::End,
        element: element.to_string(),
        index,
        announced,
    };

    let mut vertices: Vec<[f64; 3]> = Vec::with_capacity(capped_capacity(nv, bytes.len(), 6));
    for i in 0..nv {
        let (l, s) = match lines.next() {
            None => return Err(truncated("vertex", i, nv)),
            Some(Err(l)) => {
                return Err(MeshIoError::NotText {
                    name: nm(),
                    location: Location::Line(l),
                });
            }
            Some(Ok(x)) => x,
        };
        let mut p = [0.0; 3];
        let mut n = 0usize;
        for t in s.split_whitespace() {
            let x = parse_f64(t)
                .ok_or_else(|| syntax(l, "vertex", i, format!("invalid number {t:?}")))?;
            if n < 3 {
                if !x.is_finite() {
                    return Err(MeshIoError::NonFinite {
                        name: nm(),
                        location: Location::Line(l),
                        vertex: i as usize,
                        value: x,
                    });
                }
                p[n] = x;
            }
            n += 1;
        }
        if n < need || n > need + 4 {
            return Err(syntax(
                l,
                "vertex",
                i,
                format!("expected {need} to {} numbers, found {n}", need + 4),
            ));
        }
        vertices.push(p);
    }

    let mut faces: Vec<[u32; 3]> = Vec::with_capacity(capped_capacity(nf, bytes.len(), 8));
    let mut polygons = 0usize;
    let mut poly_tris = 0usize;
    let mut idx: Vec<u32> = Vec::new();
    for i in 0..nf {
        let (l, s) = match lines.next() {
            None => return Err(truncated("face", i, nf)),
            Some(Err(l)) => {
                return Err(MeshIoError::NotText {
                    name: nm(),
                    location: Location::Line(l),
                });
            }
            Some(Ok(x)) => x,
        };
        let toks: Vec<&str> = s.split_whitespace().collect();
        let n: usize = toks[0]
            .parse()
            .map_err(|_| syntax(l, "face", i, format!("invalid vertex count {:?}", toks[0])))?;
        if n < 3 {
            return Err(MeshIoError::TooFewCorners {
                name: nm(),
                location: Location::Line(l),
                face: i as usize,
                count: n,
            });
        }
        if toks.len() - 1 < n {
            return Err(syntax(
                l,
                "face",
                i,
                format!("announces {n} vertices but lists {}", toks.len() - 1),
            ));
        }
        let extra = toks.len() - 1 - n;
        if extra > 4 || toks[1 + n..].iter().any(|t| parse_f64(t).is_none()) {
            return Err(syntax(
                l,
                "face",
                i,
                format!(
                    "unexpected {extra} values after the {n} indices (at most 4 colour values allowed)"
                ),
            ));
        }
        idx.clear();
        for t in &toks[1..=n] {
            let v: i64 = t
                .parse()
                .map_err(|_| syntax(l, "face", i, format!("invalid vertex index {t:?}")))?;
            if v < 0 {
                return Err(MeshIoError::NegativeIndex {
                    name: nm(),
                    location: Location::Line(l),
                    face: i as usize,
                    index: v,
                    detail: String::new(),
                });
            }
            if v as u64 >= vertices.len() as u64 {
                return Err(MeshIoError::IndexOutOfRange {
                    name: nm(),
                    location: Location::Line(l),
                    face: i as usize,
                    index: v,
                    n_vertices: vertices.len(),
                });
            }
            idx.push(v as u32);
        }
        if n > 3 {
            polygons += 1;
            poly_tris += n - 2;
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
    match lines.next() {
        None => {}
        Some(Err(l)) => {
            return Err(MeshIoError::TrailingData {
                name: nm(),
                location: Location::Line(l),
                what: "binary data".into(),
            });
        }
        Some(Ok((l, s))) => {
            return Err(MeshIoError::TrailingData {
                name: nm(),
                location: Location::Line(l),
                what: format!(
                    "{:?} after the {nv} vertices and {nf} faces announced by the header",
                    s.chars().take(40).collect::<String>()
                ),
            });
        }
    }
    Ok(ReadMesh {
        mesh: Mesh::new(vertices, faces),
        warnings: super::triangulation_warning(polygons, poly_tris)
            .into_iter()
            .collect(),
    })
}

/// Serialise `mesh` as ASCII OFF (`OFF`, counts, `x y z` lines, `3 i j k` lines).
pub fn write_off(mesh: &Mesh) -> Vec<u8> {
    let mut s = String::with_capacity(32 * mesh.n_vertices() + 16 * mesh.n_faces() + 32);
    s.push_str("OFF\n");
    let _ = writeln!(s, "{} {} 0", mesh.n_vertices(), mesh.n_faces());
    for p in &mesh.vertices {
        let _ = writeln!(s, "{:?} {:?} {:?}", p[0], p[1], p[2]);
    }
    for f in &mesh.faces {
        let _ = writeln!(s, "3 {} {} {}", f[0], f[1], f[2]);
    }
    s.into_bytes()
}
