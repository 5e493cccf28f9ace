//! Initial maps: the text/JSON file of `flowmatch match --init`, and a job body's `initial_map`
//! checked against mesh counts (`flowmatch::fuzzing::initial_map`).
#![no_main]
libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    flowmatch::fuzzing::initial_map(data);
});
