//! Mesh readers and writers: OBJ (through `tobj`), OFF, PLY. The format comes from the file
//! extension or an explicit [`MeshFormat`]. Readers never trust a header count to allocate.
//!
//! This is the only part of `mesh` that touches files.

use super::Mesh;
use super::validate::{CleanMesh, ValidationError, ValidationOptions, validate_and_clean};
use std::path::{Path, PathBuf};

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
            "off" | "coff" | "noff" => Some(MeshFormat::Off),
            "ply" => Some(MeshFormat::Ply),
            _ => None,
        }
    }
}

/// Why a mesh file could not be read. Messages name the file, the line or element, and why.
#[derive(Debug, thiserror::Error)]
pub enum MeshIoError {
    #[error("{path}: cannot read file: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error(
        "{path}: unknown mesh format (expected extension .obj, .off or .ply, or an explicit format)"
    )]
    UnknownFormat { path: PathBuf },
    #[error("{name}: line {line}: {message}")]
    Parse {
        name: String,
        line: usize,
        message: String,
    },
    #[error("{name}: {message}")]
    Invalid { name: String, message: String },
}

/// A mesh as read from a file, before validation, with reader warnings (e.g. triangulated polygons).
#[derive(Clone, Debug)]
pub struct ReadMesh {
    pub mesh: Mesh,
    pub warnings: Vec<String>,
}

/// Read a mesh from `path`; the format comes from `format` or the extension.
pub fn read_mesh(path: &Path, format: Option<MeshFormat>) -> Result<ReadMesh, MeshIoError> {
    let format = format
        .or_else(|| MeshFormat::from_path(path))
        .ok_or_else(|| MeshIoError::UnknownFormat {
            path: path.to_path_buf(),
        })?;
    let bytes = std::fs::read(path).map_err(|source| MeshIoError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    read_mesh_bytes(&bytes, format, &path.display().to_string())
}

/// Read a mesh from memory; `name` is used in error messages.
pub fn read_mesh_bytes(
    bytes: &[u8],
    format: MeshFormat,
    name: &str,
) -> Result<ReadMesh, MeshIoError> {
    match format {
        MeshFormat::Off => off::read_off(bytes, name),
        MeshFormat::Obj | MeshFormat::Ply => Err(MeshIoError::Invalid {
            name: name.to_string(),
            message: format!("{format:?} reader not available yet"),
        }),
    }
}

/// Error of [`load_mesh`]: reading or validation.
#[derive(Debug, thiserror::Error)]
pub enum LoadError {
    #[error(transparent)]
    Io(#[from] MeshIoError),
    #[error("{name}: {source}")]
    Invalid {
        name: String,
        #[source]
        source: ValidationError,
    },
}

/// Read, validate and clean a mesh file with default validation options. Reader warnings are
/// prepended to the report's warnings.
pub fn load_mesh(path: &Path, format: Option<MeshFormat>) -> Result<CleanMesh, LoadError> {
    let read = read_mesh(path, format)?;
    let mut clean =
        validate_and_clean(&read.mesh, &ValidationOptions::default()).map_err(|source| {
            LoadError::Invalid {
                name: path.display().to_string(),
                source,
            }
        })?;
    let mut w = read.warnings;
    w.append(&mut clean.report.warnings);
    clean.report.warnings = w;
    Ok(clean)
}

pub mod off;
