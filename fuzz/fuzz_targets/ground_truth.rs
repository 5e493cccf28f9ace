//! Ground truths of a job body and of a training body, checked against mesh counts
//! (`flowmatch::fuzzing::ground_truth`).
#![no_main]
libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    flowmatch::fuzzing::ground_truth(data);
});
