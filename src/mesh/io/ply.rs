//! PLY reader (ASCII, binary little endian, binary big endian) and writer (ASCII, binary little
//! endian).
//!
//! Read: the `vertex` element's `x`, `y`, `z` properties (any numeric type) and the `face`
//! element's list property `vertex_indices` or `vertex_index` (any integer count and index type);
//! polygons are fan-triangulated. All other elements and properties, lists included, are read
//! and skipped (ASCII: one token per value; binary: by their declared types). Scalar types:
//! `char/int8 uchar/uint8 short/int16 ushort/uint16 int/int32 uint/uint32 float/float32
//! double/float64`. Errors in the body name the element and its index, and the line (ASCII) or
//! the byte offset (binary). Data after the last element is refused (the header lied about a
//! count), except trailing whitespace.

mod header;

use super::{Location, MeshIoError, PlyEncoding, ReadLimits, ReadMesh, capped_capacity, push_fan};
use crate::mesh::Mesh;
use header::{Enc, Header, Prop, Ty, parse_header};
use std::fmt::Write as _;

#[derive(Clone, Copy, Debug)]
enum Num {
    I(i64),
    F(f64),
}

impl Num {
    fn as_f64(self) -> f64 {
        match self {
            Num::I(i) => i as f64,
            Num::F(f) => f,
        }
    }
}

enum SrcErr {
    Eof,
    Bad(String),
}

/// A source of body values (ASCII tokens or binary scalars).
trait Src {
    fn scalar(&mut self, ty: Ty) -> Result<Num, SrcErr>;
    fn loc(&self) -> Location;
    /// Where the input ran out (binary: the byte offset of the value that could not be read).
    fn eof_loc(&self) -> Location;
    /// `None` when only whitespace remains; otherwise where the trailing data starts and what.
    fn trailing(&mut self) -> Option<(Location, String)>;
}

struct Ascii<'a> {
    b: &'a [u8],
    pos: usize,
    line: usize,
    tok_line: usize,
}

impl<'a> Ascii<'a> {
    fn next_tok(&mut self) -> Option<&'a [u8]> {
        while self.pos < self.b.len() && self.b[self.pos].is_ascii_whitespace() {
            if self.b[self.pos] == b'\n' {
                self.line += 1;
            }
            self.pos += 1;
        }
        if self.pos >= self.b.len() {
            return None;
        }
        let start = self.pos;
        while self.pos < self.b.len() && !self.b[self.pos].is_ascii_whitespace() {
            self.pos += 1;
        }
        self.tok_line = self.line;
        Some(&self.b[start..self.pos])
    }
}

impl Src for Ascii<'_> {
    fn scalar(&mut self, ty: Ty) -> Result<Num, SrcErr> {
        let t = self.next_tok().ok_or(SrcErr::Eof)?;
        let s = std::str::from_utf8(t)
            .map_err(|_| SrcErr::Bad("binary data in an ASCII PLY".into()))?;
        if ty.is_int() {
            s.parse::<i64>()
                .map(Num::I)
                .map_err(|_| SrcErr::Bad(format!("invalid integer {s:?}")))
        } else {
            s.parse::<f64>()
                .map(Num::F)
                .map_err(|_| SrcErr::Bad(format!("invalid number {s:?}")))
        }
    }
    fn loc(&self) -> Location {
        Location::Line(self.tok_line)
    }
    fn eof_loc(&self) -> Location {
        Location::End
    }
    fn trailing(&mut self) -> Option<(Location, String)> {
        let t = self.next_tok()?;
        Some((
            Location::Line(self.tok_line),
            format!("{:?}", String::from_utf8_lossy(&t[..t.len().min(40)])),
        ))
    }
}

struct Binary<'a> {
    b: &'a [u8],
    pos: usize,
    /// Offset of the start of the value being read (for messages).
    val_start: usize,
    big: bool,
}

impl Src for Binary<'_> {
    fn scalar(&mut self, ty: Ty) -> Result<Num, SrcErr> {
        let n = ty.size();
        self.val_start = self.pos;
        let s = self.b.get(self.pos..self.pos + n).ok_or(SrcErr::Eof)?;
        self.pos += n;
        let mut a = [0u8; 8];
        a[..n].copy_from_slice(s);
        if self.big {
            a[..n].reverse();
        }
        Ok(match ty {
            Ty::I8 => Num::I(a[0] as i8 as i64),
            Ty::U8 => Num::I(a[0] as i64),
            Ty::I16 => Num::I(i16::from_le_bytes([a[0], a[1]]) as i64),
            Ty::U16 => Num::I(u16::from_le_bytes([a[0], a[1]]) as i64),
            Ty::I32 => Num::I(i32::from_le_bytes([a[0], a[1], a[2], a[3]]) as i64),
            Ty::U32 => Num::I(u32::from_le_bytes([a[0], a[1], a[2], a[3]]) as i64),
            Ty::F32 => Num::F(f32::from_le_bytes([a[0], a[1], a[2], a[3]]) as f64),
            Ty::F64 => Num::F(f64::from_le_bytes(a)),
        })
    }
    fn loc(&self) -> Location {
        Location::Byte(self.val_start)
    }
    fn eof_loc(&self) -> Location {
        Location::Byte(self.val_start)
    }
    fn trailing(&mut self) -> Option<(Location, String)> {
        let rest = &self.b[self.pos.min(self.b.len())..];
        if rest.iter().all(|c| c.is_ascii_whitespace()) {
            return None;
        }
        Some((
            Location::Byte(self.pos),
            format!("{} bytes after the last element", rest.len()),
        ))
    }
}

/// Read a PLY file. See the module documentation.
pub fn read_ply(bytes: &[u8], name: &str) -> Result<ReadMesh, MeshIoError> {
    read_ply_with(bytes, name, &ReadLimits::default())
}

/// [`read_ply`] under `limits`: a header announcing more vertices or faces is refused before
/// the body is read, and polygons triangulating into more faces stop the reader.
pub fn read_ply_with(
    bytes: &[u8],
    name: &str,
    limits: &ReadLimits,
) -> Result<ReadMesh, MeshIoError> {
    let h = parse_header(bytes, name)?;
    let at_header = Location::Line(h.lines);
    for el in &h.elements {
        match el.name.as_str() {
            "vertex" => ReadLimits::check_announced(
                limits.max_vertices,
                el.count,
                "vertices",
                name,
                at_header,
            )?,
            "face" => {
                ReadLimits::check_announced(limits.max_faces, el.count, "faces", name, at_header)?
            }
            _ => {}
        }
    }
    let body = &bytes[h.body..];
    match h.enc {
        Enc::Ascii => {
            let mut s = Ascii {
                b: body,
                pos: 0,
                line: h.lines + 1,
                tok_line: h.lines + 1,
            };
            read_body(&h, &mut s, name, body.len(), limits)
        }
        Enc::Le | Enc::Be => {
            let mut s = Binary {
                b: bytes,
                pos: h.body,
                val_start: h.body,
                big: h.enc == Enc::Be,
            };
            read_body(&h, &mut s, name, body.len(), limits)
        }
    }
}

fn read_body(
    h: &Header,
    src: &mut dyn Src,
    name: &str,
    body_len: usize,
    limits: &ReadLimits,
) -> Result<ReadMesh, MeshIoError> {
    let nm = || name.to_string();
    let herr = |message: String| MeshIoError::Header {
        name: nm(),
        location: Location::Line(h.lines),
        message,
    };
    let vertex_el = h.elements.iter().position(|e| e.name == "vertex");
    let face_el = h.elements.iter().position(|e| e.name == "face");
    let mut xyz = [usize::MAX; 3];
    let n_vertices_announced = match vertex_el {
        Some(ve) => {
            let el = &h.elements[ve];
            for (d, c) in ["x", "y", "z"].iter().enumerate() {
                let p = el
                    .props
                    .iter()
                    .position(|p| p.name() == *c)
                    .ok_or_else(|| herr(format!("element vertex has no property {c}")))?;
                if matches!(el.props[p], Prop::List { .. }) {
                    return Err(herr(format!("vertex property {c} must be a scalar")));
                }
                xyz[d] = p;
            }
            el.count
        }
        None => {
            return Err(herr("no `vertex` element".into()));
        }
    };
    let mut face_prop = usize::MAX;
    if let Some(fe) = face_el {
        let el = &h.elements[fe];
        face_prop = el
            .props
            .iter()
            .position(|p| p.name() == "vertex_indices" || p.name() == "vertex_index")
            .ok_or_else(|| {
                herr("element face has no list property vertex_indices or vertex_index".into())
            })?;
        match el.props[face_prop] {
            Prop::List { item, .. } if item.is_int() => {}
            _ => {
                return Err(herr(
                    "face vertex_indices must be a list of an integer type".into(),
                ));
            }
        }
    }
    let mut vertices: Vec<[f64; 3]> = Vec::new();
    let mut faces: Vec<[u32; 3]> = Vec::new();
    let mut skipped: Vec<String> = Vec::new();
    let mut polygons = 0usize;
    let mut poly_tris = 0usize;
    let mut idx: Vec<u32> = Vec::new();
    for (ei, el) in h.elements.iter().enumerate() {
        let is_v = Some(ei) == vertex_el;
        let is_f = Some(ei) == face_el;
        if is_v {
            vertices.reserve(capped_capacity(el.count, body_len, 3));
        } else if is_f {
            faces.reserve(capped_capacity(el.count, body_len, 4));
        } else {
            skipped.push(format!("{} ({})", el.name, el.count));
        }
        if el.props.is_empty() {
            // Nothing to read: without this, `element x 18446744073709551615` and no
            // property would loop for ever over empty elements.
            continue;
        }
        for i in 0..el.count {
            let conv = |e: SrcErr, src: &dyn Src| match e {
                SrcErr::Eof => MeshIoError::Truncated {
                    name: nm(),
                    location: src.eof_loc(),
                    element: el.name.clone(),
                    index: i,
                    announced: el.count,
                },
                SrcErr::Bad(message) => MeshIoError::Syntax {
                    name: nm(),
                    location: src.loc(),
                    element: el.name.clone(),
                    index: i,
                    message,
                },
            };
            let mut p = [0.0f64; 3];
            idx.clear();
            let mut corners = 0usize;
            let mut face_loc = Location::End;
            for (pi, prop) in el.props.iter().enumerate() {
                match *prop {
                    Prop::Scalar { ty, .. } => {
                        let v = src.scalar(ty).map_err(|e| conv(e, src))?;
                        if is_v {
                            for d in 0..3 {
                                if xyz[d] == pi {
                                    let x = v.as_f64();
                                    if !x.is_finite() {
                                        return Err(MeshIoError::NonFinite {
                                            name: nm(),
                                            location: src.loc(),
                                            vertex: i as usize,
                                            value: x,
                                        });
                                    }
                                    p[d] = x;
                                }
                            }
                        }
                    }
                    Prop::List { count, item, .. } => {
                        let n = match src.scalar(count).map_err(|e| conv(e, src))? {
                            Num::I(n) if n >= 0 => n as u64,
                            v => {
                                return Err(conv(
                                    SrcErr::Bad(format!(
                                        "invalid list length {} for property {}",
                                        v.as_f64(),
                                        prop.name()
                                    )),
                                    src,
                                ));
                            }
                        };
                        let take = is_f && pi == face_prop;
                        if take {
                            face_loc = src.loc();
                            corners = n as usize;
                        }
                        for _ in 0..n {
                            let v = src.scalar(item).map_err(|e| conv(e, src))?;
                            if take {
                                let k = match v {
                                    Num::I(k) => k,
                                    Num::F(x) => {
                                        return Err(conv(
                                            SrcErr::Bad(format!("non-integer vertex index {x}")),
                                            src,
                                        ));
                                    }
                                };
                                if k < 0 {
                                    return Err(MeshIoError::NegativeIndex {
                                        name: nm(),
                                        location: src.loc(),
                                        face: i as usize,
                                        index: k,
                                        detail: String::new(),
                                    });
                                }
                                if k as u64 >= n_vertices_announced || k >= u32::MAX as i64 {
                                    return Err(MeshIoError::IndexOutOfRange {
                                        name: nm(),
                                        location: src.loc(),
                                        face: i as usize,
                                        index: k,
                                        n_vertices: n_vertices_announced as usize,
                                    });
                                }
                                idx.push(k as u32);
                            }
                        }
                    }
                }
            }
            if is_v {
                vertices.push(p);
            } else if is_f {
                if corners < 3 {
                    return Err(MeshIoError::TooFewCorners {
                        name: nm(),
                        location: face_loc,
                        face: i as usize,
                        count: corners,
                    });
                }
                if corners > 3 {
                    polygons += 1;
                    poly_tris += corners - 2;
                }
                push_fan(&mut faces, &idx);
                ReadLimits::check_count(limits.max_faces, faces.len(), "faces", name, face_loc)?;
            }
        }
    }
    if let Some((location, what)) = src.trailing() {
        return Err(MeshIoError::TrailingData {
            name: nm(),
            location,
            what,
        });
    }
    let mut warnings: Vec<String> = super::triangulation_warning(polygons, poly_tris)
        .into_iter()
        .collect();
    if face_el.is_none() {
        warnings.push("no `face` element: the file is a point cloud".into());
    }
    if !skipped.is_empty() {
        warnings.push(format!("skipped PLY elements: {}", skipped.join(", ")));
    }
    Ok(ReadMesh {
        mesh: Mesh::new(vertices, faces),
        warnings,
    })
}

/// Serialise `mesh` as PLY: `double x y z` vertices and `list uchar int vertex_indices` faces.
pub fn write_ply(mesh: &Mesh, encoding: PlyEncoding) -> Vec<u8> {
    let mut s = String::new();
    let fmt = match encoding {
        PlyEncoding::Ascii => "ascii",
        PlyEncoding::BinaryLittleEndian => "binary_little_endian",
    };
    let _ = write!(
        s,
        "ply\nformat {fmt} 1.0\ncomment written by flowmatch\nelement vertex {}\n\
         property double x\nproperty double y\nproperty double z\nelement face {}\n\
         property list uchar int vertex_indices\nend_header\n",
        mesh.n_vertices(),
        mesh.n_faces()
    );
    match encoding {
        PlyEncoding::Ascii => {
            for p in &mesh.vertices {
                let _ = writeln!(s, "{:?} {:?} {:?}", p[0], p[1], p[2]);
            }
            for f in &mesh.faces {
                let _ = writeln!(s, "3 {} {} {}", f[0], f[1], f[2]);
            }
            s.into_bytes()
        }
        PlyEncoding::BinaryLittleEndian => {
            let mut b = s.into_bytes();
            b.reserve(24 * mesh.n_vertices() + 13 * mesh.n_faces());
            for p in &mesh.vertices {
                for c in p {
                    b.extend_from_slice(&c.to_le_bytes());
                }
            }
            for f in &mesh.faces {
                b.push(3);
                for &c in f {
                    b.extend_from_slice(&(c as i32).to_le_bytes());
                }
            }
            b
        }
    }
}
