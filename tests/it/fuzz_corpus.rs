//! Replays the fuzz corpora (`fuzz/corpus/<target>/`) and every saved crash input
//! (`fuzz/regressions/<target>/`) through the same entry points the fuzz targets call: each
//! must return without a panic.

use std::path::Path;

fn replay(target: &str, f: fn(&[u8])) -> usize {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("fuzz");
    let mut n = 0;
    for dir in ["corpus", "regressions"] {
        let Ok(entries) = std::fs::read_dir(root.join(dir).join(target)) else {
            continue;
        };
        for e in entries.flatten() {
            let data = std::fs::read(e.path()).unwrap();
            f(&data);
            n += 1;
        }
    }
    n
}

#[test]
fn every_corpus_and_crash_input_is_handled() {
    use holeplan::fuzzing;
    let counts = [
        ("pcd", replay("pcd", fuzzing::pcd)),
        ("ply", replay("ply", fuzzing::ply)),
        ("depth_png", replay("depth_png", fuzzing::depth_png)),
        ("urdf", replay("urdf", fuzzing::urdf)),
        (
            "proto_request",
            replay("proto_request", fuzzing::proto_request),
        ),
    ];
    for (t, n) in counts {
        assert!(n >= 1, "no inputs for {t}");
    }
}
