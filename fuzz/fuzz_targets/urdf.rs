//! Fuzz target: `holeplan::fuzzing::urdf` on arbitrary bytes (a panic is a bug).
#![no_main]
libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    let _errors = holeplan::fuzzing::urdf(data);
});
