//! Ingest of an uploaded mesh (`POST /v1/meshes`), in steps with typed errors:
//!
//! 1. [`declared_format`]: the format named by the `format` query parameter or the Content-Type;
//! 2. [`receive`]: stream the body to a temporary file under a size limit and an idle timeout,
//!    hashing it (BLAKE3 of the bytes: the file's content address);
//! 3. [`parse`] (blocking, under the service's parse semaphore): recognise the format, read
//!    with the vertex and face caps (the reader stops at the first element over a cap, OFF and
//!    PLY at a header announcing more), validate and clean (DESIGN.md §2.1), and hash the
//!    cleaned mesh ([`Mesh::content_hash`]);
//! 4. [`Received::commit`]: move the file into the blob store (content-addressed).
//!
//! The handler inserts the row. [`read_clean`] (read + validate) is also how a job loads a
//! stored mesh, so a job sees exactly the mesh whose counts the upload reported.

use super::blobs::{BlobError, Blobs, mesh_key};
use super::errors::{ApiError, Code};
use super::files::Files;
use crate::mesh::Mesh;
use crate::mesh::io::{
    MeshFormat, MeshIoError, ReadLimits, ReadMesh, read_mesh_bytes, read_mesh_bytes_with,
    sniff_format,
};
use crate::mesh::validate::{
    CleanMesh, ValidationError, ValidationOptions, ValidationReport, validate_and_clean,
};
use axum::body::Body;
use axum::http::{HeaderMap, header};
use http_body_util::BodyExt;
use std::path::PathBuf;
use std::time::Duration;
use tokio::io::AsyncWriteExt;

/// Why an upload was refused. [`IngestError::code`] maps each to the catalogue; the `Display` is
/// the problem's `detail`.
#[derive(Debug, thiserror::Error)]
pub enum IngestError {
    #[error("format = {0:?}: expected obj, off or ply")]
    UnknownFormatName(String),
    #[error(
        "Content-Type {0:?} is not a mesh type (use model/obj, model/x-off, model/x-ply, \
         application/octet-stream, or the `format` query parameter)"
    )]
    NotAMeshType(String),
    #[error("the upload exceeds the limit of {max} bytes")]
    TooLarge { max: u64 },
    #[error("no upload data received for {0} s")]
    Idle(u64),
    #[error("the upload took longer than {0} s (--upload-timeout-s)")]
    Deadline(u64),
    #[error("cannot read the body: {0}")]
    Body(String),
    #[error(
        "cannot recognise the mesh format; give it with the `format` query parameter or Content-Type"
    )]
    UnrecognisedFormat,
    #[error("{0}")]
    Parse(MeshIoError),
    /// Over `--max-vertices` or `--max-faces`: the reader stopped there.
    #[error("{0} (--max-{what})", what = over_limit_what(.0))]
    OverLimit(MeshIoError),
    #[error("{0}")]
    Invalid(ValidationError),
    /// A failure of the data directory (an internal error).
    #[error("upload file: {0}")]
    Io(#[from] std::io::Error),
    /// A failure of the blob store (an internal error).
    #[error("{0}")]
    Blob(#[from] BlobError),
    /// The blocking parse task did not finish (an internal error).
    #[error("parse task: {0}")]
    Task(#[from] tokio::task::JoinError),
    /// The parse panicked on its [`ParseThreads`] thread, or the threads are gone (an internal
    /// error).
    #[error("the upload's parse did not finish (it panicked)")]
    ParseThread,
}

/// A job of [`ParseThreads`].
type ParseTask = Box<dyn FnOnce() + Send>;

/// The threads that read and parse uploads, `--max-concurrent-parses` of them, started with
/// the service and kept for its life (step 3 runs on them, holding a parse slot).
///
/// Why threads of their own rather than tokio's blocking pool: the system allocator (glibc)
/// gives a thread an arena and keeps what that thread freed in its arena for later; tokio's
/// blocking threads come and go, so successive large parses on ever other threads left a
/// parse's worth of freed memory in each of several arenas (20 concurrent 97 MB uploads with 2
/// slots: 1383 MiB peak RSS, against 888 MiB with `MALLOC_ARENA_MAX=2`; see
/// `scripts/hardening_demo.py`). N fixed threads reuse their own arenas, so peak memory stays
/// about N parses.
pub struct ParseThreads {
    tx: std::sync::mpsc::Sender<ParseTask>,
}

impl ParseThreads {
    /// Start `n` (at least one) threads.
    pub fn start(n: usize) -> std::io::Result<ParseThreads> {
        let (tx, rx) = std::sync::mpsc::channel::<ParseTask>();
        let rx = std::sync::Arc::new(std::sync::Mutex::new(rx));
        for i in 0..n.max(1) {
            let rx = rx.clone();
            std::thread::Builder::new()
                .name(format!("flowmatch-parse-{i}"))
                .spawn(move || {
                    loop {
                        let task = rx.lock().unwrap_or_else(|p| p.into_inner()).recv();
                        match task {
                            // A panic ends the task (its answer is dropped), not the thread.
                            Ok(t) => {
                                let _ = std::panic::catch_unwind(std::panic::AssertUnwindSafe(t));
                            }
                            Err(_) => return,
                        }
                    }
                })?;
        }
        Ok(ParseThreads { tx })
    }

    /// `f` run on one of the threads (the next free one).
    pub async fn run<T: Send + 'static>(
        &self,
        f: impl FnOnce() -> T + Send + 'static,
    ) -> Result<T, IngestError> {
        let (otx, orx) = tokio::sync::oneshot::channel();
        let task: ParseTask = Box::new(move || {
            let _ = otx.send(f());
        });
        self.tx.send(task).map_err(|_| IngestError::ParseThread)?;
        orx.await.map_err(|_| IngestError::ParseThread)
    }
}

impl IngestError {
    pub fn code(&self) -> Code {
        match self {
            IngestError::UnknownFormatName(_) => Code::InvalidQuery,
            IngestError::NotAMeshType(_) => Code::UnsupportedMediaType,
            IngestError::TooLarge { .. } => Code::PayloadTooLarge,
            IngestError::Idle(_) | IngestError::Deadline(_) => Code::RequestTimeout,
            IngestError::Body(_) => Code::InvalidRequest,
            IngestError::UnrecognisedFormat | IngestError::Parse(_) => Code::MeshParseError,
            IngestError::OverLimit(_) => Code::MeshTooLarge,
            IngestError::Invalid(_) => Code::InvalidMesh,
            IngestError::Io(_)
            | IngestError::Blob(_)
            | IngestError::Task(_)
            | IngestError::ParseThread => Code::Internal,
        }
    }
}

impl From<IngestError> for ApiError {
    fn from(e: IngestError) -> ApiError {
        match e.code() {
            Code::Internal => ApiError::internal(e),
            code => ApiError::new(code, e.to_string()),
        }
    }
}

fn over_limit_what(e: &MeshIoError) -> &'static str {
    match e {
        MeshIoError::OverLimit { what, .. } => what,
        _ => "vertices",
    }
}

/// Limits of one upload (from the service's `Config`).
#[derive(Clone, Copy, Debug)]
pub struct Limits {
    /// Bytes of the body.
    pub max_bytes: u64,
    /// Longest wait for the next chunk of the body.
    pub idle: Duration,
    /// Longest time for the whole body (a client trickling bytes is cut off here).
    pub total: Duration,
    /// Vertices and faces (triangles) of the mesh as read (before cleaning).
    pub read: ReadLimits,
}

/// Step 1: the format given by the `format` query parameter, else by a mesh Content-Type;
/// `None` when neither names one (the bytes are sniffed in [`parse`]). A Content-Type that is
/// neither a mesh type nor generic (`application/octet-stream`, `text/plain`) is refused even
/// when `format` is given.
pub fn declared_format(
    query: Option<&str>,
    headers: &HeaderMap,
) -> Result<Option<MeshFormat>, IngestError> {
    let from_query = match query {
        Some(f) => {
            Some(MeshFormat::from_name(f).ok_or_else(|| IngestError::UnknownFormatName(f.into()))?)
        }
        None => None,
    };
    let from_type = content_type_format(headers)?;
    Ok(from_query.or(from_type))
}

/// Mesh format named by a Content-Type; `Ok(None)` for none or a generic type.
fn content_type_format(headers: &HeaderMap) -> Result<Option<MeshFormat>, IngestError> {
    let Some(ct) = headers.get(header::CONTENT_TYPE) else {
        return Ok(None);
    };
    let mime = ct
        .to_str()
        .unwrap_or("")
        .split(';')
        .next()
        .unwrap_or("")
        .trim()
        .to_ascii_lowercase();
    match mime.as_str() {
        "" | "application/octet-stream" | "text/plain" => Ok(None),
        "model/obj" | "application/x-obj" | "text/x-obj" => Ok(Some(MeshFormat::Obj)),
        "model/off" | "model/x-off" | "application/x-off" | "text/x-off" => {
            Ok(Some(MeshFormat::Off))
        }
        "model/ply" | "model/x-ply" | "application/ply" | "application/x-ply" | "text/x-ply" => {
            Ok(Some(MeshFormat::Ply))
        }
        _ => Err(IngestError::NotAMeshType(mime)),
    }
}

/// The lower-case name of a format (`format` of a mesh row).
pub fn format_name(f: MeshFormat) -> &'static str {
    match f {
        MeshFormat::Obj => "obj",
        MeshFormat::Off => "off",
        MeshFormat::Ply => "ply",
    }
}

/// A body received into a temporary file, removed on drop unless committed.
pub struct Received {
    tmp: Option<PathBuf>,
    /// BLAKE3 of the bytes (hex).
    pub file_hash: String,
    /// Bytes received.
    pub size: u64,
}

impl Received {
    pub fn path(&self) -> Option<&std::path::Path> {
        self.tmp.as_deref()
    }

    /// Step 4: move the file to the blob store's `meshes/<file_hash>` (the same content is
    /// only written again), before the row that refers to it.
    pub async fn commit(mut self, blobs: &Blobs) -> Result<(), IngestError> {
        if let Some(tmp) = self.tmp.take()
            && let Err(e) = blobs.put_file(&mesh_key(&self.file_hash), &tmp).await
        {
            let _ = tokio::fs::remove_file(&tmp).await;
            return Err(e.into());
        }
        Ok(())
    }
}

impl Drop for Received {
    fn drop(&mut self) {
        if let Some(p) = self.tmp.take() {
            let _ = std::fs::remove_file(p);
        }
    }
}

/// Step 2: stream `body` into a temporary file of `files`, hashing it. A `Content-Length` over
/// the limit is refused before reading; a body that grows over it is refused when it does.
pub async fn receive(
    files: &Files,
    headers: &HeaderMap,
    body: Body,
    limits: &Limits,
) -> Result<Received, IngestError> {
    let max = limits.max_bytes;
    if let Some(len) = headers
        .get(header::CONTENT_LENGTH)
        .and_then(|v| v.to_str().ok())
        .and_then(|s| s.parse::<u64>().ok())
        && len > max
    {
        return Err(IngestError::TooLarge { max });
    }
    let tmp = files.tmp_path();
    let mut received = Received {
        tmp: Some(tmp.clone()),
        file_hash: String::new(),
        size: 0,
    };
    let mut file = tokio::fs::File::create(&tmp).await?;
    let mut hasher = blake3::Hasher::new();
    let mut body = body;
    let deadline = tokio::time::Instant::now() + limits.total;
    loop {
        let left = deadline.saturating_duration_since(tokio::time::Instant::now());
        let frame = match tokio::time::timeout(limits.idle.min(left), body.frame()).await {
            Err(_) if left <= limits.idle => {
                return Err(IngestError::Deadline(limits.total.as_secs()));
            }
            Err(_) => return Err(IngestError::Idle(limits.idle.as_secs())),
            Ok(None) => break,
            Ok(Some(Err(e))) => return Err(IngestError::Body(e.to_string())),
            Ok(Some(Ok(frame))) => frame,
        };
        if let Ok(data) = frame.into_data() {
            received.size += data.len() as u64;
            if received.size > max {
                return Err(IngestError::TooLarge { max });
            }
            hasher.update(&data);
            file.write_all(&data).await?;
        }
    }
    file.flush().await?;
    drop(file);
    received.file_hash = hasher.finalize().to_hex().to_string();
    Ok(received)
}

/// What [`parse`] learnt about an upload.
#[derive(Debug)]
pub struct Parsed {
    pub format: MeshFormat,
    /// Validation report of the cleaned mesh, reader warnings first.
    pub report: ValidationReport,
    /// [`Mesh::content_hash`] of the cleaned mesh (the eigenbasis cache key).
    pub content_hash: String,
}

/// Step 3 (blocking): format (declared, else sniffed), read under the vertex and face caps,
/// validate and clean.
pub fn parse(
    bytes: Vec<u8>,
    declared: Option<MeshFormat>,
    limits: &ReadLimits,
) -> Result<Parsed, IngestError> {
    let format = declared
        .or_else(|| sniff_format(&bytes))
        .ok_or(IngestError::UnrecognisedFormat)?;
    let read = read_mesh_bytes_with(&bytes, format, "upload", limits).map_err(|e| match e {
        MeshIoError::OverLimit { .. } => IngestError::OverLimit(e),
        e => IngestError::Parse(e),
    })?;
    // The file's bytes are not needed to validate and clean: freed before (a large upload's
    // file is a fifth of its parse's peak memory).
    drop(bytes);
    let clean = clean(read)?;
    Ok(Parsed {
        format,
        content_hash: clean.mesh.content_hash(),
        report: clean.report,
    })
}

/// Bytes of an upload's file read first by [`over_limit_in_head`].
pub const HEAD_BYTES: u64 = 64 << 10;

/// The refusal of an upload over `--max-vertices` / `--max-faces` found in the first
/// [`HEAD_BYTES`] of its file, before the whole file is read into memory: OFF and PLY announce
/// their counts in the header, and an OBJ's prefix has no more elements than the file. Any
/// other outcome of reading the head (it is cut mid-body) is left to [`parse`]; `None` then.
pub fn over_limit_in_head(
    head: &[u8],
    declared: Option<MeshFormat>,
    limits: &ReadLimits,
) -> Option<IngestError> {
    let format = declared.or_else(|| sniff_format(head))?;
    match read_mesh_bytes_with(head, format, "upload", limits) {
        Err(e @ MeshIoError::OverLimit { .. }) => Some(IngestError::OverLimit(e)),
        _ => None,
    }
}

/// Validate and clean a mesh as read; the reader's warnings come first in the report.
fn clean(read: ReadMesh) -> Result<CleanMesh, IngestError> {
    let mut clean = validate_and_clean(&read.mesh, &ValidationOptions::default())
        .map_err(IngestError::Invalid)?;
    let mut w = read.warnings;
    w.append(&mut clean.report.warnings);
    clean.report.warnings = w;
    Ok(clean)
}

/// Read and clean stored bytes (`name` for messages): the mesh a job computes on.
pub fn read_clean(bytes: &[u8], format: MeshFormat, name: &str) -> Result<Mesh, IngestError> {
    let read = read_mesh_bytes(bytes, format, name).map_err(IngestError::Parse)?;
    Ok(clean(read)?.mesh)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::generate::icosphere;
    use crate::mesh::io::write_mesh_bytes;
    use axum::http::HeaderValue;

    fn with_type(t: &'static str) -> HeaderMap {
        let mut h = HeaderMap::new();
        h.insert(header::CONTENT_TYPE, HeaderValue::from_static(t));
        h
    }

    #[test]
    fn format_comes_from_the_query_then_the_content_type() {
        let none = HeaderMap::new();
        assert_eq!(declared_format(None, &none).unwrap(), None);
        let ply = with_type("model/x-ply; charset=binary");
        assert_eq!(declared_format(None, &ply).unwrap(), Some(MeshFormat::Ply));
        assert_eq!(
            declared_format(Some("off"), &ply).unwrap(),
            Some(MeshFormat::Off)
        );
        let e = declared_format(Some("stl"), &none).unwrap_err();
        assert_eq!(e.code(), Code::InvalidQuery);
        assert_eq!(e.to_string(), "format = \"stl\": expected obj, off or ply");
        let e = declared_format(Some("off"), &with_type("image/png")).unwrap_err();
        assert_eq!(e.code(), Code::UnsupportedMediaType);
        assert!(
            e.to_string().starts_with("Content-Type \"image/png\""),
            "{e}"
        );
    }

    #[test]
    fn parse_names_each_refusal_and_hashes_the_cleaned_mesh() {
        let mesh = icosphere(1);
        let off = write_mesh_bytes(&mesh, MeshFormat::Off);
        let caps = |v: usize, f: usize| ReadLimits {
            max_vertices: v,
            max_faces: f,
        };
        let p = parse(off.clone(), None, &caps(1000, 1000)).unwrap();
        assert_eq!(p.format, MeshFormat::Off);
        assert_eq!(p.report.vertices, 42);
        assert_eq!(p.content_hash, mesh.content_hash());
        let stored = read_clean(&off, MeshFormat::Off, "m").unwrap();
        assert_eq!(stored.content_hash(), p.content_hash);
        let e = parse(b"\x00\x01 not a mesh".to_vec(), None, &caps(1000, 1000)).unwrap_err();
        assert!(matches!(e, IngestError::UnrecognisedFormat));
        assert_eq!(e.code(), Code::MeshParseError);
        let e = parse(
            b"OFF\n3 1 0\n0 0 0\n".to_vec(),
            Some(MeshFormat::Off),
            &caps(1000, 1000),
        )
        .unwrap_err();
        assert!(matches!(e, IngestError::Parse(_)), "{e:?}");
        let e = parse(off.clone(), None, &caps(41, 1000)).unwrap_err();
        assert_eq!(e.code(), Code::MeshTooLarge);
        assert_eq!(
            e.to_string(),
            "upload: line 2: the header announces 42 vertices; the limit is 41 vertices \
             (--max-vertices)"
        );
        let e = parse(off.clone(), None, &caps(1000, 79)).unwrap_err();
        assert_eq!(e.code(), Code::MeshTooLarge);
        assert_eq!(
            e.to_string(),
            "upload: line 2: the header announces 80 faces; the limit is 79 faces (--max-faces)"
        );
        let obj = write_mesh_bytes(&mesh, MeshFormat::Obj);
        let e = parse(obj.clone(), None, &caps(41, 1000)).unwrap_err();
        // The OBJ reader stops at the 42nd vertex (line 43, after the comment line).
        assert_eq!(
            e.to_string(),
            "upload: line 43: more than 41 vertices; the limit is 41 vertices (--max-vertices)"
        );
        // Two triangles sharing an edge with opposite orientation: not orientable.
        let bad = b"OFF\n4 2 0\n0 0 0\n1 0 0\n0 1 0\n1 1 0\n3 0 1 2\n3 1 2 3\n";
        let e = parse(bad.to_vec(), None, &caps(1000, 1000)).unwrap_err();
        assert_eq!(e.code(), Code::InvalidMesh, "{e}");
    }

    /// The head of a file over a cap is refused with the full parse's message; the head of a
    /// file within the caps (cut mid-body) is left to the full parse.
    #[test]
    fn a_header_over_a_cap_is_refused_from_the_head_of_the_file() {
        let mesh = icosphere(3); // 642 vertices, 1280 faces: files larger than their 4 KiB head
        let caps = |v: usize, f: usize| ReadLimits {
            max_vertices: v,
            max_faces: f,
        };
        for format in [MeshFormat::Off, MeshFormat::Obj, MeshFormat::Ply] {
            let bytes = write_mesh_bytes(&mesh, format);
            let head = &bytes[..bytes.len().min(4096)];
            assert!(head.len() < bytes.len(), "{format:?}: the head is a prefix");
            let tight = caps(50, 100_000);
            let early = over_limit_in_head(head, None, &tight)
                .unwrap_or_else(|| panic!("{format:?}: not refused from the head"));
            let full = parse(bytes.clone(), None, &tight).unwrap_err();
            assert_eq!(early.code(), Code::MeshTooLarge);
            assert_eq!(early.to_string(), full.to_string(), "{format:?}");
            assert!(over_limit_in_head(head, None, &caps(1000, 100_000)).is_none());
            assert!(parse(bytes, None, &caps(1000, 100_000)).is_ok());
        }
    }

    #[tokio::test]
    async fn receive_enforces_the_limit_and_removes_its_file() {
        let dir = tempfile::tempdir().unwrap();
        let files = Files::open(dir.path()).unwrap();
        let limits = Limits {
            max_bytes: 8,
            idle: Duration::from_secs(5),
            total: Duration::from_secs(60),
            read: ReadLimits::default(),
        };
        let tmp_count = || std::fs::read_dir(dir.path().join("tmp")).unwrap().count();
        let r = receive(&files, &HeaderMap::new(), Body::from("12345678"), &limits)
            .await
            .unwrap();
        assert_eq!(r.size, 8);
        assert_eq!(r.file_hash, super::super::files::hash_bytes(b"12345678"));
        assert_eq!(tmp_count(), 1);
        drop(r);
        assert_eq!(tmp_count(), 0, "an uncommitted upload leaves no file");
        let e = receive(&files, &HeaderMap::new(), Body::from("123456789"), &limits)
            .await
            .err()
            .unwrap();
        assert_eq!(e.code(), Code::PayloadTooLarge);
        assert_eq!(tmp_count(), 0);
        let r = receive(&files, &HeaderMap::new(), Body::from("abc"), &limits)
            .await
            .unwrap();
        let hash = r.file_hash.clone();
        let blobs = Blobs::open(None, &files).unwrap();
        r.commit(&blobs).await.unwrap();
        assert_eq!(std::fs::read(files.mesh_path(&hash)).unwrap(), b"abc");
        assert_eq!(tmp_count(), 0);
    }
}
