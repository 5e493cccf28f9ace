//! The bodies of the fuzz targets (`fuzz/`, `cargo +nightly fuzz run TARGET`), kept in the
//! library so that `cargo test` replays the kept inputs through exactly the same code
//! (`tests/fuzz_regressions.rs` over `tests/fuzz_regressions/TARGET/*`). Each function takes
//! arbitrary bytes and must return without panicking, whatever they are; a property that
//! must hold on valid input is asserted (a failed assertion is a crash to the fuzzer).

use crate::formats::eigenbasis::{BASIS_FORMAT_VERSION, BASIS_MAGIC, decode};
use crate::formats::npy::parse_npy;
use crate::mesh::io::{
    MeshFormat, ReadLimits, read_mesh_bytes_with, sniff_format, write_mesh_bytes,
};
use crate::mesh::validate::{ValidationOptions, validate_and_clean};
use crate::pipeline::MeshCounts;
use crate::service::config::JobLimits;
use crate::service::request::{JobRequest, TrainRequest};

/// Caps of the fuzzed readers (an input cannot make them allocate more than this many
/// elements).
pub const LIMITS: ReadLimits = ReadLimits {
    max_vertices: 1 << 16,
    max_faces: 1 << 17,
};

/// The counts the fuzzed job bodies are checked against.
const COUNTS: MeshCounts = MeshCounts {
    vertices: 64,
    faces: 124,
};

/// A mesh upload: sniff, read `format` under [`LIMITS`], validate and clean; a mesh read is
/// written back and must read back to the same vertices and faces.
pub fn mesh(data: &[u8], format: MeshFormat) {
    let _ = sniff_format(data);
    let Ok(read) = read_mesh_bytes_with(data, format, "fuzz", &LIMITS) else {
        return;
    };
    let again = read_mesh_bytes_with(&write_mesh_bytes(&read.mesh, format), format, "w", &LIMITS)
        .expect("a mesh that was read is written in a form that reads back");
    assert_eq!(again.mesh.vertices, read.mesh.vertices);
    assert_eq!(again.mesh.faces, read.mesh.faces);
    let _ = validate_and_clean(&read.mesh, &ValidationOptions::default());
}

/// `data` as the JSON value of `field` in a job body on two meshes of [`COUNTS`].
fn job_body_with(field: &str, data: &[u8]) -> Option<JobRequest> {
    let mut body = format!("{{\"source\":\"a\",\"target\":\"b\",\"{field}\":").into_bytes();
    body.extend_from_slice(data);
    body.push(b'}');
    serde_json::from_slice(&body).ok()
}

fn check_job(req: &JobRequest) {
    let _ = req.validate(COUNTS, COUNTS);
    let _ = req.check_limits(COUNTS, COUNTS, &JobLimits::default());
}

/// An initial map: the file of `match --init` (text or JSON), a job body's `initial_map`, and
/// a whole job body.
pub fn initial_map(data: &[u8]) {
    if let Ok(text) = std::str::from_utf8(data) {
        let _ = crate::eval::inputs::parse_initial_map(text, "fuzz");
    }
    if let Some(req) = job_body_with("initial_map", data) {
        check_job(&req);
    }
    if let Ok(req) = serde_json::from_slice::<JobRequest>(data) {
        check_job(&req);
    }
}

/// A ground truth: a job body's `ground_truth`, and a training body's (`{"template": ...}` or
/// `"identity"`) on two meshes of [`COUNTS`].
pub fn ground_truth(data: &[u8]) {
    if let Some(req) = job_body_with("ground_truth", data) {
        check_job(&req);
    }
    let mut body = b"{\"meshes\":[\"a\",\"b\"],\"k\":10,\"p\":5,\"ground_truth\":".to_vec();
    body.extend_from_slice(data);
    body.push(b'}');
    if let Ok(req) = serde_json::from_slice::<TrainRequest>(&body) {
        let _ = req.validate(&[COUNTS, COUNTS], &JobLimits::default());
    }
}

/// `.npy` bytes; a parsed array's shape accounts for its values.
pub fn npy(data: &[u8]) {
    if let Ok((shape, values)) = parse_npy(data) {
        assert_eq!(shape.iter().product::<usize>(), values.len());
    }
}

/// The eigenbasis codec: the bytes as they are, and behind a valid magic, version and
/// checksum (so that the decoder's size checks, not its checksum, meet them).
pub fn basis_codec(data: &[u8]) {
    let _ = decode(data);
    let mut b = BASIS_MAGIC.to_vec();
    b.extend_from_slice(&BASIS_FORMAT_VERSION.to_le_bytes());
    b.extend_from_slice(data);
    let sum = blake3::hash(&b);
    b.extend_from_slice(sum.as_bytes());
    if let Ok(d) = decode(&b) {
        assert_eq!(d.evecs.nrows(), d.mass.len());
        assert_eq!(d.evecs.ncols(), d.evals.len());
    }
}
