//! Mesh readers and writers: OBJ, OFF, PLY (ASCII and binary). The format comes from the file
//! extension, an explicit [`MeshFormat`], or [`sniff_format`] on the bytes.
//!
//! Readers never trust a count in a header to allocate: vectors grow as elements are actually
//! parsed (reservations are capped by what the remaining bytes could hold), so a header claiming
//! 10^12 vertices fails with [`MeshIoError::Truncated`] instead of allocating. Every error names
//! the input (`name`), the place ([`Location`]: a line for text, an element index and byte offset
//! for binary) and the reason.
//!
//! Readers keep the file's vertex ids (vertex `i` of the [`Mesh`] is the `i`-th vertex of the
//! file), so that user-supplied vertex maps and ground-truth correspondences keep their meaning;
//! polygons are fan-triangulated `(p0, p_k, p_k+1)` with a warning saying how many.
//! Reader-level checks: syntax, counts, finite coordinates, indices in range; negative indices are
//! errors (except OBJ relative indices `-1` = last vertex, which the OBJ format defines).
//! Topological checks are [`super::validate`]'s job.
//!
//! [`ReadLimits`] caps the vertices and faces (triangles, after fan triangulation) a reader
//! accepts: OFF and PLY refuse a header that announces more before reading the body, OBJ (whose
//! counts are not announced) and polygons that triangulate into more stop at the first element
//! over the limit, with [`MeshIoError::OverLimit`].
//!
//! This is the only part of `mesh` that touches files.

use super::Mesh;
use super::validate::{CleanMesh, ValidationError, ValidationOptions, validate_and_clean};
use std::fmt;
use std::path::{Path, PathBuf};

pub mod obj;
pub mod off;
pub mod ply;
mod text;

/// A supported mesh file format.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum MeshFormat {
    Obj,
    Off,
    Ply,
}

impl MeshFormat {
    /// From a file extension (case-insensitive).
    pub fn from_path(path: &Path) -> Option<MeshFormat> {
        let ext = path.extension()?.to_str()?.to_ascii_lowercase();
        MeshFormat::from_name(&ext)
    }
    /// From a name such as `"off"`, `"obj"`, `"ply"` (case-insensitive).
    pub fn from_name(name: &str) -> Option<MeshFormat> {
        match name.to_ascii_lowercase().as_str() {
            "obj" => Some(MeshFormat::Obj),
            "off" | "coff" | "noff" | "ncoff" => Some(MeshFormat::Off),
            "ply" => Some(MeshFormat::Ply),
            _ => None,
        }
    }
    /// The usual file extension (`"obj"`, `"off"`, `"ply"`).
    pub fn extension(self) -> &'static str {
        match self {
            MeshFormat::Obj => "obj",
            MeshFormat::Off => "off",
            MeshFormat::Ply => "ply",
        }
    }
}

impl fmt::Display for MeshFormat {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.extension())
    }
}

/// Guess the format of a mesh from its first bytes: PLY by its `ply` magic line, OFF by a first
/// keyword ending in `OFF` (`OFF`, `COFF`, `NOFF`, `NCOFF`, `STOFF`, ...; comments and blank lines
/// before it are skipped), OBJ by a `v ` or `f ` line among the first 64 KiB of text.
/// `None` when nothing matches.
pub fn sniff_format(bytes: &[u8]) -> Option<MeshFormat> {
    let b = bytes.strip_prefix(b"\xEF\xBB\xBF").unwrap_or(bytes);
    if b.starts_with(b"ply\n") || b.starts_with(b"ply\r\n") || b == b"ply" {
        return Some(MeshFormat::Ply);
    }
    let head = &b[..b.len().min(64 * 1024)];
    // First significant line for OFF.
    for line in head.split(|&c| c == b'\n') {
        let line = String::from_utf8_lossy(line);
        let t = line.split('#').next().unwrap_or("").trim();
        if t.is_empty() {
            continue;
        }
        let kw = t.split_whitespace().next().unwrap_or("");
        if off::parse_off_keyword(kw).is_some() {
            return Some(MeshFormat::Off);
        }
        break;
    }
    for line in head.split(|&c| c == b'\n') {
        let t = line.trim_ascii_start();
        if t.starts_with(b"v ") || t.starts_with(b"f ") || t.starts_with(b"v\t") {
            return Some(MeshFormat::Obj);
        }
    }
    None
}

/// Where in the input an error was found.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Location {
    /// 1-based line of a text file.
    Line(usize),
    /// Byte offset in a binary file (0-based).
    Byte(usize),
    /// The end of the input.
    End,
}

impl fmt::Display for Location {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Location::Line(l) => write!(f, "line {l}"),
            Location::Byte(b) => write!(f, "byte offset {b}"),
            Location::End => write!(f, "end of file"),
        }
    }
}

/// Why a mesh file could not be read. Messages name the input, the place and the reason.
#[derive(Debug, thiserror::Error)]
pub enum MeshIoError {
    // The Display carries the whole message; no `#[source]`, so that printing the error chain
    // (as `main` does) does not repeat the reason.
    #[error("{path}: cannot read file: {error}")]
    Io {
        path: PathBuf,
        error: std::io::Error,
    },
    #[error(
        "{path}: unknown mesh format (not recognised from the extension or the content; expected OBJ, OFF or PLY, or give the format explicitly)"
    )]
    UnknownFormat { path: PathBuf },
    #[error("{name}: empty file (no {format} content)")]
    Empty { name: String, format: MeshFormat },
    #[error("{name}: {location}: binary data where text was expected")]
    NotText { name: String, location: Location },
    #[error("{name}: {location}: bad header: {message}")]
    Header {
        name: String,
        location: Location,
        message: String,
    },
    #[error(
        "{name}: {location}: file ends while reading {element} {index} (header announces {announced})"
    )]
    Truncated {
        name: String,
        location: Location,
        element: String,
        index: u64,
        announced: u64,
    },
    #[error("{name}: {location}: {element} {index}: {message}")]
    Syntax {
        name: String,
        location: Location,
        element: String,
        index: u64,
        message: String,
    },
    #[error("{name}: {location}: vertex {vertex} has a non-finite coordinate {value}")]
    NonFinite {
        name: String,
        location: Location,
        vertex: usize,
        value: f64,
    },
    #[error(
        "{name}: {location}: face {face} refers to vertex {index}, out of range (the file has {n_vertices} vertices)"
    )]
    IndexOutOfRange {
        name: String,
        location: Location,
        face: usize,
        index: i64,
        n_vertices: usize,
    },
    #[error("{name}: {location}: face {face} has a negative vertex index {index}{detail}")]
    NegativeIndex {
        name: String,
        location: Location,
        face: usize,
        index: i64,
        /// Format-specific explanation (OBJ: a relative index reaching before the first vertex).
        detail: String,
    },
    #[error("{name}: {location}: face {face} has {count} vertices (at least 3 needed)")]
    TooFewCorners {
        name: String,
        location: Location,
        face: usize,
        count: usize,
    },
    #[error("{name}: {location}: unexpected data after the last element ({what})")]
    TrailingData {
        name: String,
        location: Location,
        what: String,
    },
    /// More vertices or faces than [`ReadLimits`] allows; the reader stopped there.
    #[error("{name}: {location}: {found}; the limit is {limit} {what}")]
    OverLimit {
        name: String,
        location: Location,
        /// `"vertices"` or `"faces"`.
        what: &'static str,
        /// What was found, e.g. `the header announces 1000 vertices`.
        found: String,
        limit: usize,
    },
}

impl MeshIoError {
    /// A short stable code for the kind of error (used by the service's JSON errors).
    pub fn code(&self) -> &'static str {
        match self {
            MeshIoError::Io { .. } => "io",
            MeshIoError::UnknownFormat { .. } => "unknown_format",
            MeshIoError::Empty { .. } => "empty",
            MeshIoError::NotText { .. } => "not_text",
            MeshIoError::Header { .. } => "bad_header",
            MeshIoError::Truncated { .. } => "truncated",
            MeshIoError::Syntax { .. } => "syntax",
            MeshIoError::NonFinite { .. } => "non_finite",
            MeshIoError::IndexOutOfRange { .. } => "index_out_of_range",
            MeshIoError::NegativeIndex { .. } => "negative_index",
            MeshIoError::TooFewCorners { .. } => "too_few_corners",
            MeshIoError::TrailingData { .. } => "trailing_data",
            MeshIoError::OverLimit { .. } => "over_limit",
        }
    }
}

/// Most vertices and faces (triangles, after fan triangulation) a reader accepts; the default
/// is no limit.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ReadLimits {
    pub max_vertices: usize,
    pub max_faces: usize,
}

impl Default for ReadLimits {
    fn default() -> Self {
        ReadLimits {
            max_vertices: usize::MAX,
            max_faces: usize::MAX,
        }
    }
}

impl ReadLimits {
    /// `Err` when a header announces more than `limit` elements (`what`: `"vertices"` or
    /// `"faces"`); faces are polygons there, each at least one triangle.
    pub(crate) fn check_announced(
        limit: usize,
        announced: u64,
        what: &'static str,
        name: &str,
        location: Location,
    ) -> Result<(), MeshIoError> {
        if announced > limit as u64 {
            return Err(MeshIoError::OverLimit {
                name: name.to_string(),
                location,
                what,
                found: format!("the header announces {announced} {what}"),
                limit,
            });
        }
        Ok(())
    }

    /// `Err` when `count` elements read so far exceed `limit`.
    pub(crate) fn check_count(
        limit: usize,
        count: usize,
        what: &'static str,
        name: &str,
        location: Location,
    ) -> Result<(), MeshIoError> {
        if count > limit {
            return Err(MeshIoError::OverLimit {
                name: name.to_string(),
                location,
                what,
                found: format!("more than {limit} {what}"),
                limit,
            });
        }
        Ok(())
    }
}

/// A mesh as read from a file, before validation, with reader warnings (e.g. triangulated polygons).
#[derive(Clone, Debug)]
pub struct ReadMesh {
    pub mesh: Mesh,
    pub warnings: Vec<String>,
}

/// Read a mesh from `path`; the format comes from `format`, else the extension, else
/// [`sniff_format`] on the content.
pub fn read_mesh(path: &Path, format: Option<MeshFormat>) -> Result<ReadMesh, MeshIoError> {
    let bytes = std::fs::read(path).map_err(|error| MeshIoError::Io {
        path: path.to_path_buf(),
        error,
    })?;
    let format = format
        .or_else(|| MeshFormat::from_path(path))
        .or_else(|| sniff_format(&bytes))
        .ok_or_else(|| MeshIoError::UnknownFormat {
            path: path.to_path_buf(),
        })?;
    read_mesh_bytes(&bytes, format, &path.display().to_string())
}

/// Read a mesh from memory; `name` is used in error messages (e.g. the upload's file name).
pub fn read_mesh_bytes(
    bytes: &[u8],
    format: MeshFormat,
    name: &str,
) -> Result<ReadMesh, MeshIoError> {
    read_mesh_bytes_with(bytes, format, name, &ReadLimits::default())
}

/// [`read_mesh_bytes`] that stops at the first vertex or face over `limits`.
pub fn read_mesh_bytes_with(
    bytes: &[u8],
    format: MeshFormat,
    name: &str,
    limits: &ReadLimits,
) -> Result<ReadMesh, MeshIoError> {
    match format {
        MeshFormat::Off => off::read_off_with(bytes, name, limits),
        MeshFormat::Obj => obj::read_obj_with(bytes, name, limits),
        MeshFormat::Ply => ply::read_ply_with(bytes, name, limits),
    }
}

/// Encoding of a PLY file written by [`write_mesh_bytes`] / [`ply::write_ply`].
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum PlyEncoding {
    #[default]
    Ascii,
    BinaryLittleEndian,
}

/// Serialise `mesh` in `format` (PLY as ASCII). Coordinates are written with Rust's shortest
/// round-trip representation, so reading the bytes back gives the same `f64`s exactly.
pub fn write_mesh_bytes(mesh: &Mesh, format: MeshFormat) -> Vec<u8> {
    match format {
        MeshFormat::Off => off::write_off(mesh),
        MeshFormat::Obj => obj::write_obj(mesh),
        MeshFormat::Ply => ply::write_ply(mesh, PlyEncoding::Ascii),
    }
}

/// Write `mesh` to `path`; the format comes from `format` or the extension.
pub fn write_mesh(path: &Path, mesh: &Mesh, format: Option<MeshFormat>) -> Result<(), MeshIoError> {
    let format = format
        .or_else(|| MeshFormat::from_path(path))
        .ok_or_else(|| MeshIoError::UnknownFormat {
            path: path.to_path_buf(),
        })?;
    std::fs::write(path, write_mesh_bytes(mesh, format)).map_err(|error| MeshIoError::Io {
        path: path.to_path_buf(),
        error,
    })
}

/// Error of [`load_mesh`]: reading or validation.
#[derive(Debug, thiserror::Error)]
pub enum LoadError {
    #[error(transparent)]
    Io(#[from] MeshIoError),
    /// (No `#[source]`: the Display already carries the reason, see [`MeshIoError::Io`].)
    #[error("{name}: {error}")]
    Invalid {
        name: String,
        error: ValidationError,
    },
}

/// Read, validate and clean a mesh file with default validation options. Reader warnings are
/// prepended to the report's warnings.
pub fn load_mesh(path: &Path, format: Option<MeshFormat>) -> Result<CleanMesh, LoadError> {
    load_mesh_with(path, format, &ValidationOptions::default())
}

/// [`load_mesh`] with explicit validation options.
pub fn load_mesh_with(
    path: &Path,
    format: Option<MeshFormat>,
    opts: &ValidationOptions,
) -> Result<CleanMesh, LoadError> {
    let read = read_mesh(path, format)?;
    clean_read(read, &path.display().to_string(), opts)
}

/// Read, validate and clean a mesh held in memory (`name` appears in messages).
pub fn load_mesh_bytes(
    bytes: &[u8],
    format: MeshFormat,
    name: &str,
    opts: &ValidationOptions,
) -> Result<CleanMesh, LoadError> {
    let read = read_mesh_bytes(bytes, format, name)?;
    clean_read(read, name, opts)
}

fn clean_read(
    read: ReadMesh,
    name: &str,
    opts: &ValidationOptions,
) -> Result<CleanMesh, LoadError> {
    let mut clean = validate_and_clean(&read.mesh, opts).map_err(|error| LoadError::Invalid {
        name: name.to_string(),
        error,
    })?;
    let mut w = read.warnings;
    w.append(&mut clean.report.warnings);
    clean.report.warnings = w;
    Ok(clean)
}

/// Capacity to reserve for `announced` elements of at least `min_bytes` bytes each when
/// `remaining` bytes are left: never more than the input could hold.
pub(crate) fn capped_capacity(announced: u64, remaining: usize, min_bytes: usize) -> usize {
    let cap = (remaining / min_bytes.max(1)) as u64;
    announced.min(cap).min(1 << 24) as usize
}

/// Fan-triangulate polygon `idx` (at least 3 corners) into `faces`: `(p0, p_k, p_k+1)`.
pub(crate) fn push_fan(faces: &mut Vec<[u32; 3]>, idx: &[u32]) {
    for k in 1..idx.len() - 1 {
        faces.push([idx[0], idx[k], idx[k + 1]]);
    }
}

/// The warning for `n` fan-triangulated polygons producing `tris` triangles.
pub(crate) fn triangulation_warning(n: usize, tris: usize) -> Option<String> {
    (n > 0).then(|| {
        format!(
            "{n} polygons with more than 3 vertices were fan-triangulated into {tris} triangles"
        )
    })
}

#[cfg(test)]
mod tests;
