//! OFF reader (ASCII; `OFF`, `COFF`, `NOFF` headers; `#` comments).

use super::{MeshIoError, ReadMesh};
use crate::mesh::Mesh;

pub fn read_off(bytes: &[u8], name: &str) -> Result<ReadMesh, MeshIoError> {
    let text = std::str::from_utf8(bytes).map_err(|e| MeshIoError::Invalid {
        name: name.to_string(),
        message: format!("not UTF-8 text: {e}"),
    })?;
    let perr = |line: usize, message: String| MeshIoError::Parse {
        name: name.to_string(),
        line,
        message,
    };
    let mut lines = text
        .lines()
        .enumerate()
        .map(|(i, l)| (i + 1, l.split('#').next().unwrap_or("").trim()))
        .filter(|(_, l)| !l.is_empty());
    let (ln, header) = lines.next().ok_or_else(|| perr(1, "empty file".into()))?;
    let mut toks: Vec<&str> = header.split_whitespace().collect();
    let kw = toks.remove(0);
    if !kw.ends_with("OFF") {
        return Err(perr(ln, format!("expected OFF header, found {kw:?}")));
    }
    let has_normals = kw.contains('N');
    let has_colors = kw.contains('C');
    let counts_line;
    if toks.is_empty() {
        let (l, c) = lines
            .next()
            .ok_or_else(|| perr(ln, "missing vertex/face counts".into()))?;
        counts_line = l;
        toks = c.split_whitespace().collect();
    } else {
        counts_line = ln;
    }
    if toks.len() < 2 {
        return Err(perr(
            counts_line,
            "expected `n_vertices n_faces n_edges`".into(),
        ));
    }
    let parse_count = |s: &str| -> Result<usize, MeshIoError> {
        s.parse::<usize>()
            .map_err(|_| perr(counts_line, format!("invalid count {s:?}")))
    };
    let nv = parse_count(toks[0])?;
    let nf = parse_count(toks[1])?;
    let mut vertices = Vec::new();
    let mut faces = Vec::new();
    for _ in 0..nv {
        let (l, s) = lines.next().ok_or_else(|| {
            perr(
                0,
                format!(
                    "truncated: header announces {nv} vertices, found {}",
                    vertices.len()
                ),
            )
        })?;
        let vals: Vec<&str> = s.split_whitespace().collect();
        let need = 3 + if has_normals { 3 } else { 0 };
        if vals.len() < need {
            return Err(perr(
                l,
                format!("vertex {} needs {need} numbers", vertices.len()),
            ));
        }
        let mut p = [0.0; 3];
        for d in 0..3 {
            p[d] = vals[d].parse::<f64>().map_err(|_| {
                perr(
                    l,
                    format!("vertex {}: invalid number {:?}", vertices.len(), vals[d]),
                )
            })?;
        }
        let _ = has_colors;
        vertices.push(p);
    }
    let mut warnings = Vec::new();
    let mut triangulated = 0usize;
    for _ in 0..nf {
        let (l, s) = lines.next().ok_or_else(|| {
            perr(
                0,
                format!(
                    "truncated: header announces {nf} faces, found {}",
                    faces.len()
                ),
            )
        })?;
        let vals: Vec<&str> = s.split_whitespace().collect();
        let n: usize = vals
            .first()
            .and_then(|x| x.parse().ok())
            .ok_or_else(|| perr(l, format!("face {}: missing vertex count", faces.len())))?;
        if n < 3 || vals.len() < 1 + n {
            return Err(perr(
                l,
                format!("face {}: expected {n} >= 3 vertex indices", faces.len()),
            ));
        }
        let mut idx = Vec::with_capacity(n);
        for t in &vals[1..=n] {
            let i: i64 = t
                .parse()
                .map_err(|_| perr(l, format!("face {}: invalid index {t:?}", faces.len())))?;
            if i < 0 || i as u64 >= nv as u64 {
                return Err(perr(
                    l,
                    format!(
                        "face {}: vertex index {i} out of range 0..{nv}",
                        faces.len()
                    ),
                ));
            }
            idx.push(i as u32);
        }
        if n > 3 {
            triangulated += 1;
        }
        for k in 1..n - 1 {
            faces.push([idx[0], idx[k], idx[k + 1]]);
        }
    }
    if triangulated > 0 {
        warnings.push(format!(
            "{triangulated} polygons with more than 3 vertices were fan-triangulated"
        ));
    }
    Ok(ReadMesh {
        mesh: Mesh::new(vertices, faces),
        warnings,
    })
}
