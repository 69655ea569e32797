//! Fuzz target: `holeplan::fuzzing::depth_png` on arbitrary bytes (a panic is a bug).
#![no_main]
libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    holeplan::fuzzing::depth_png(data);
});
