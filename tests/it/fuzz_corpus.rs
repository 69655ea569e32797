//! Replays the fuzz corpora (`fuzz/corpus/<target>/`) and every saved crash input
//! (`fuzz/regressions/<target>/`) through the same entry points the fuzz targets call: each
//! must return without a panic, and each saved crash input must now give the error that
//! `fuzz/regressions/expected.txt` names for it (every one of them has a line there).

use std::collections::BTreeMap;
use std::path::Path;

type Harness = fn(&[u8]) -> Vec<String>;

/// `target/name` -> the text one of the input's errors must contain.
fn expected() -> BTreeMap<String, String> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("fuzz/regressions/expected.txt");
    std::fs::read_to_string(root)
        .unwrap()
        .lines()
        .filter(|l| !l.trim().is_empty() && !l.starts_with('#'))
        .map(|l| {
            let (k, v) = l.split_once(": ").expect("`target/name: text`");
            (k.trim().to_string(), v.trim().to_string())
        })
        .collect()
}

fn replay(target: &str, f: Harness, want: &BTreeMap<String, String>) -> usize {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("fuzz");
    let mut n = 0;
    for dir in ["corpus", "regressions"] {
        let Ok(entries) = std::fs::read_dir(root.join(dir).join(target)) else {
            continue;
        };
        for e in entries.flatten() {
            let data = std::fs::read(e.path()).unwrap();
            let errors = f(&data);
            if dir == "regressions" {
                let key = format!("{target}/{}", e.file_name().to_string_lossy());
                let text = want
                    .get(&key)
                    .unwrap_or_else(|| panic!("{key}: no line in expected.txt"));
                assert!(
                    errors.iter().any(|m| m.contains(text.as_str())),
                    "{key}: expected an error with {text:?}, got {errors:?}"
                );
            }
            n += 1;
        }
    }
    n
}

#[test]
fn every_corpus_and_crash_input_is_handled() {
    use holeplan::fuzzing;
    let want = expected();
    let targets: [(&str, Harness); 5] = [
        ("pcd", fuzzing::pcd),
        ("ply", fuzzing::ply),
        ("depth_png", fuzzing::depth_png),
        ("urdf", fuzzing::urdf),
        ("proto_request", fuzzing::proto_request),
    ];
    for (t, f) in targets {
        assert!(replay(t, f, &want) >= 1, "no inputs for {t}");
    }
    // Every expectation names an input that exists.
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("fuzz/regressions");
    for key in want.keys() {
        assert!(
            root.join(key).is_file(),
            "expected.txt names {key}, not a file"
        );
    }
}
