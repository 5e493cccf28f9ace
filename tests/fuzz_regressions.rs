//! Replays the inputs kept under `tests/fuzz_regressions/TARGET/` (each a crash found by
//! `cargo +nightly fuzz run TARGET`, fixed since, or a seed) through the fuzz target's body in
//! `flowmatch::fuzzing`: every input must be handled without a panic.

use flowmatch::mesh::io::MeshFormat;
use std::path::Path;

/// The body of a fuzz target.
type Body = fn(&[u8]);

/// The targets of `fuzz/Cargo.toml` and the function each runs.
const TARGETS: &[(&str, Body)] = &[
    ("mesh_off", |d| flowmatch::fuzzing::mesh(d, MeshFormat::Off)),
    ("mesh_obj", |d| flowmatch::fuzzing::mesh(d, MeshFormat::Obj)),
    ("mesh_ply", |d| flowmatch::fuzzing::mesh(d, MeshFormat::Ply)),
    ("initial_map", flowmatch::fuzzing::initial_map),
    ("ground_truth", flowmatch::fuzzing::ground_truth),
    ("npy", flowmatch::fuzzing::npy),
    ("basis_codec", flowmatch::fuzzing::basis_codec),
];

#[test]
fn kept_fuzz_inputs_are_handled_without_a_panic() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fuzz_regressions");
    let mut replayed = 0;
    for (target, run) in TARGETS {
        let dir = root.join(target);
        let Ok(entries) = std::fs::read_dir(&dir) else {
            continue;
        };
        let mut files: Vec<_> = entries.flatten().map(|e| e.path()).collect();
        files.sort();
        for f in files {
            let bytes = std::fs::read(&f).unwrap();
            let r = std::panic::catch_unwind(|| run(&bytes));
            assert!(r.is_ok(), "{target}: {} panics", f.display());
            replayed += 1;
        }
    }
    assert!(replayed > 0, "no kept input under {}", root.display());
}

/// Every target of `fuzz/Cargo.toml` is replayed here, and only those.
#[test]
fn every_fuzz_target_is_replayed() {
    let manifest =
        std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("fuzz/Cargo.toml"))
            .unwrap();
    let mut bins: Vec<&str> = manifest
        .lines()
        .filter_map(|l| l.strip_prefix("name = \""))
        .filter_map(|l| l.strip_suffix('"'))
        .filter(|n| *n != "flowmatch-fuzz")
        .collect();
    bins.sort();
    let mut ours: Vec<&str> = TARGETS.iter().map(|t| t.0).collect();
    ours.sort();
    assert_eq!(bins, ours);
}
