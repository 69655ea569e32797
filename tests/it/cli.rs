//! The command line: `detect` prints JSON with the documented top-level keys, `--svg` writes a
//! picture, and a bad file is a clear error with a non-zero exit.

use std::process::Command;

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_holeplan"))
}

/// `holeplan detect ARGS`: it succeeds, and its stdout is JSON.
fn detect_json(args: &[&str]) -> serde_json::Value {
    let out = bin().arg("detect").args(args).output().unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}

#[test]
fn detect_prints_the_schema_and_draws_an_svg() {
    let dir = std::env::temp_dir().join(format!("holeplan-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let svg = dir.join("out.svg");
    let v = detect_json(&[
        concat!(env!("CARGO_MANIFEST_DIR"), "/data/scans/mosd_test64.pcd"),
        "--svg",
        svg.to_str().unwrap(),
    ]);
    for key in [
        "cloud",
        "plane",
        "clusters",
        "holes",
        "candidates",
        "timings_ms",
    ] {
        assert!(v.get(key).is_some(), "missing {key}");
    }
    let hole = &v["holes"][0];
    for key in [
        "id",
        "cluster_id",
        "width_m",
        "area_m2",
        "edge_count",
        "score",
        "camera",
    ] {
        assert!(hole.get(key).is_some(), "hole missing {key}");
    }
    for key in [
        "reaching_point_pole",
        "reaching_point_cuboid",
        "normal",
        "cuboid",
        "contour",
    ] {
        assert!(hole["camera"].get(key).is_some(), "geometry missing {key}");
    }
    let picture = std::fs::read_to_string(&svg).unwrap();
    assert!(picture.starts_with("<svg") && picture.contains("hole 0"));
    // Well-formed XML (a browser shows nothing otherwise), whose titles read back each
    // candidate's reason and detail exactly as the JSON gives them.
    let doc = roxmltree::Document::parse(&picture).unwrap_or_else(|e| panic!("svg: {e}"));
    let titles: Vec<&str> = doc
        .descendants()
        .filter(|n| n.has_tag_name("title"))
        .filter_map(|n| n.text())
        .collect();
    for c in v["candidates"].as_array().unwrap() {
        let t = format!(
            "{}: {}",
            c["reason"].as_str().unwrap(),
            c["detail"].as_str().unwrap()
        );
        assert!(titles.contains(&t.as_str()), "no title {t:?} in {titles:?}");
    }
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn a_truncated_file_is_a_named_error() {
    let dir = std::env::temp_dir().join(format!("holeplan-cli-bad-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let bytes = std::fs::read(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/data/scans/mosd_learn33.pcd"
    ))
    .unwrap();
    let bad = dir.join("cut.pcd");
    std::fs::write(&bad, &bytes[..bytes.len() / 2]).unwrap();
    let out = bin().arg("detect").arg(&bad).output().unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("truncated") || err.contains("Truncated"),
        "{err}"
    );
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn plan_prints_a_failure_code_and_exits_non_zero_on_a_scan_without_hole() {
    let scan = concat!(env!("CARGO_MANIFEST_DIR"), "/data/scans/mosd_learn33.pcd");
    let out = Command::new(env!("CARGO_BIN_EXE_holeplan"))
        .args([
            "plan",
            scan,
            "--base-from-camera",
            "0.043,0,0.557,-0.653281,0.653281,-0.270598,0.270598",
        ])
        .output()
        .unwrap();
    assert!(!out.status.success());
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["ok"], false);
    assert_eq!(v["failure"]["code"], "no_hole");
    assert!(String::from_utf8_lossy(&out.stderr).contains("no plan"));
}

#[test]
fn bench_rrt_solves_the_first_seed() {
    let out = Command::new(env!("CARGO_BIN_EXE_holeplan"))
        .args(["bench", "rrt", "--seeds", "1"])
        .output()
        .unwrap();
    assert!(out.status.success());
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v[0]["queries"], 50);
    assert_eq!(v[0]["solved"], 50);
}

#[test]
fn detect_takes_a_camera_pose_that_starts_with_a_minus_sign() {
    // A pose as a script prints it (x = -0.0) is a value, not an unknown flag.
    let scan = concat!(env!("CARGO_MANIFEST_DIR"), "/data/scans/mosd_learn33.pcd");
    let pose = "-0.0,0,0.557,-0.653281,0.653281,-0.270598,0.270598";
    let v = detect_json(&[scan, "--base-from-camera", pose]);
    assert!(v["plane"].is_object());
}
