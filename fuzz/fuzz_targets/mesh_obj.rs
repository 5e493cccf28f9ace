//! The Obj reader as an upload uses it: `flowmatch::fuzzing::mesh` (read under caps, validate and
//! clean, and the written form read back identical).
#![no_main]
use flowmatch::mesh::io::MeshFormat;

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    flowmatch::fuzzing::mesh(data, MeshFormat::Obj);
});
