//! `.npy` bytes (`flowmatch::fuzzing::npy`).
#![no_main]
libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    flowmatch::fuzzing::npy(data);
});
