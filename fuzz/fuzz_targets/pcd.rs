//! Fuzz target: `holeplan::fuzzing::pcd` on arbitrary bytes (a panic is a bug).
#![no_main]
libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    holeplan::fuzzing::pcd(data);
});
