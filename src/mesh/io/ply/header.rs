//! The PLY header: format line, elements with their scalar and list properties, and where the
//! body starts ([`parse_header`]).

use super::super::{Location, MeshFormat, MeshIoError};

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(super) enum Ty {
    I8,
    U8,
    I16,
    U16,
    I32,
    U32,
    F32,
    F64,
}

impl Ty {
    pub(super) fn parse(s: &str) -> Option<Ty> {
        Some(match s {
            "char" | "int8" => Ty::I8,
            "uchar" | "uint8" => Ty::U8,
            "short" | "int16" => Ty::I16,
            "ushort" | "uint16" => Ty::U16,
            "int" | "int32" => Ty::I32,
            "uint" | "uint32" => Ty::U32,
            "float" | "float32" => Ty::F32,
            "double" | "float64" => Ty::F64,
            _ => return None,
        })
    }
    pub(super) fn size(self) -> usize {
        match self {
            Ty::I8 | Ty::U8 => 1,
            Ty::I16 | Ty::U16 => 2,
            Ty::I32 | Ty::U32 | Ty::F32 => 4,
            Ty::F64 => 8,
        }
    }
    pub(super) fn is_int(self) -> bool {
        !matches!(self, Ty::F32 | Ty::F64)
    }
}

#[derive(Clone, Debug)]
pub(super) enum Prop {
    Scalar { name: String, ty: Ty },
    List { name: String, count: Ty, item: Ty },
}

impl Prop {
    pub(super) fn name(&self) -> &str {
        match self {
            Prop::Scalar { name, .. } | Prop::List { name, .. } => name,
        }
    }
}

#[derive(Clone, Debug)]
pub(super) struct Element {
    pub(super) name: String,
    pub(super) count: u64,
    pub(super) props: Vec<Prop>,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(super) enum Enc {
    Ascii,
    Le,
    Be,
}

pub(super) struct Header {
    pub(super) enc: Enc,
    pub(super) elements: Vec<Element>,
    /// Offset of the first body byte.
    pub(super) body: usize,
    /// Number of header lines (the body starts on the next line).
    pub(super) lines: usize,
}

pub(super) fn parse_header(bytes: &[u8], name: &str) -> Result<Header, MeshIoError> {
    let nm = || name.to_string();
    let herr = |line: usize, message: String| MeshIoError::Header {
        name: nm(),
        location: Location::Line(line),
        message,
    };
    if bytes.iter().all(|c| c.is_ascii_whitespace()) {
        return Err(MeshIoError::Empty {
            name: nm(),
            format: MeshFormat::Ply,
        });
    }
    let mut pos = 0usize;
    let mut line = 0usize;
    let mut enc = None;
    let mut elements: Vec<Element> = Vec::new();
    loop {
        if pos >= bytes.len() {
            return Err(MeshIoError::Header {
                name: nm(),
                location: Location::End,
                message: "file ends inside the header (no `end_header`)".into(),
            });
        }
        let end = bytes[pos..]
            .iter()
            .position(|&c| c == b'\n')
            .map_or(bytes.len(), |p| pos + p);
        let raw = &bytes[pos..end];
        pos = (end + 1).min(bytes.len().max(end + 1));
        line += 1;
        let text = std::str::from_utf8(raw).map_err(|_| {
            if line == 1 {
                herr(
                    1,
                    "not a PLY file: missing `ply` magic (binary data)".into(),
                )
            } else {
                MeshIoError::NotText {
                    name: nm(),
                    location: Location::Line(line),
                }
            }
        })?;
        let text = text.trim_end_matches('\r');
        if line == 1 {
            if text.trim() != "ply" {
                return Err(herr(
                    1,
                    format!(
                        "not a PLY file: first line must be `ply`, found {:?}",
                        text.chars().take(40).collect::<String>()
                    ),
                ));
            }
            continue;
        }
        let toks: Vec<&str> = text.split_whitespace().collect();
        match toks.first().copied() {
            None => continue,
            Some("comment") | Some("obj_info") => continue,
            Some("format") => {
                if toks.len() != 3 {
                    return Err(herr(line, format!("malformed format line {text:?}")));
                }
                enc = Some(match toks[1] {
                    "ascii" => Enc::Ascii,
                    "binary_little_endian" => Enc::Le,
                    "binary_big_endian" => Enc::Be,
                    f => return Err(herr(line, format!("unknown format {f:?}"))),
                });
            }
            Some("element") => {
                if toks.len() != 3 {
                    return Err(herr(line, format!("malformed element line {text:?}")));
                }
                let count = toks[2].parse::<u64>().map_err(|_| {
                    herr(
                        line,
                        format!("invalid count {:?} for element {}", toks[2], toks[1]),
                    )
                })?;
                elements.push(Element {
                    name: toks[1].to_string(),
                    count,
                    props: Vec::new(),
                });
            }
            Some("property") => {
                let el = elements
                    .last_mut()
                    .ok_or_else(|| herr(line, "property before any element".into()))?;
                let ty = |s: &str| {
                    Ty::parse(s).ok_or_else(|| herr(line, format!("unknown property type {s:?}")))
                };
                let prop = if toks.get(1) == Some(&"list") {
                    if toks.len() != 5 {
                        return Err(herr(line, format!("malformed list property {text:?}")));
                    }
                    let count = ty(toks[2])?;
                    let item = ty(toks[3])?;
                    if !count.is_int() {
                        return Err(herr(
                            line,
                            format!("list count type of {} must be an integer type", toks[4]),
                        ));
                    }
                    Prop::List {
                        name: toks[4].to_string(),
                        count,
                        item,
                    }
                } else {
                    if toks.len() != 3 {
                        return Err(herr(line, format!("malformed property {text:?}")));
                    }
                    Prop::Scalar {
                        name: toks[2].to_string(),
                        ty: ty(toks[1])?,
                    }
                };
                el.props.push(prop);
            }
            Some("end_header") => break,
            Some(k) => return Err(herr(line, format!("unknown header keyword {k:?}"))),
        }
    }
    let enc = enc.ok_or_else(|| herr(line, "missing `format` line".into()))?;
    Ok(Header {
        enc,
        elements,
        body: pos.min(bytes.len()),
        lines: line,
    })
}
