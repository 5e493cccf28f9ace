//! The persisted eigenbasis codec, raw and behind a valid header and checksum
//! (`flowmatch::fuzzing::basis_codec`).
#![no_main]
libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    flowmatch::fuzzing::basis_codec(data);
});
