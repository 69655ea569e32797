//! The real scans under `data/scans` with default settings (issue 2 acceptance): the mug
//! handle hole is accepted where the labels put it, nothing is accepted on the negative scene,
//! and the hard scans run without error.

use std::path::Path;

use holeplan::eval::{SCANS, evaluate_scan};
use holeplan::perception::io::read_cloud;
use holeplan::{DetectOptions, Viewpoint, detect};

fn scans_dir() -> &'static Path {
    Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/data/scans"))
}

#[test]
fn every_labelled_scan_meets_its_expectation() {
    let opts = DetectOptions::default();
    for case in &SCANS {
        let r = evaluate_scan(scans_dir(), case, &opts);
        assert!(r.ok, "{}: {}", r.file, r.verdict);
    }
}

#[test]
fn the_handle_opening_of_test62_is_a_candidate_with_no_depth_inside() {
    // Its opening is NaN only: listed as interior_unmeasured, not accepted by default; the
    // option accepts it.
    let cloud = read_cloud(&scans_dir().join("mosd_test62.pcd"), None, 1 << 23).unwrap();
    let det = detect(&cloud, &DetectOptions::default(), &Viewpoint::default()).unwrap();
    let in_region = |c: &holeplan::perception::holes::Candidate| {
        let us: Vec<u32> = c.contour_px.iter().map(|p| p[0]).collect();
        let vs: Vec<u32> = c.contour_px.iter().map(|p| p[1]).collect();
        let (u0, u1) = (*us.iter().min().unwrap(), *us.iter().max().unwrap());
        let (v0, v1) = (*vs.iter().min().unwrap(), *vs.iter().max().unwrap());
        u0 <= 381 && u1 >= 369 && v0 <= 312 && v1 >= 292
    };
    let cand = det.candidates.iter().find(|c| {
        in_region(c) && c.reason == holeplan::perception::holes::RejectReason::InteriorUnmeasured
    });
    assert!(
        cand.is_some(),
        "no interior_unmeasured candidate at the handle"
    );
    // With the option, that loop is no longer turned down for lack of depth (it may still be
    // refused for another reason: this handle is seen almost edge-on).
    let mut opts = DetectOptions::default();
    opts.hole.accept_unmeasured = true;
    let det = detect(&cloud, &opts, &Viewpoint::default()).unwrap();
    assert!(!det.candidates.iter().any(|c| in_region(c)
        && c.reason == holeplan::perception::holes::RejectReason::InteriorUnmeasured));
}

#[test]
fn base_frame_output_follows_the_camera_pose() {
    let cloud = read_cloud(&scans_dir().join("mosd_test64.pcd"), None, 1 << 23).unwrap();
    let pose = holeplan::geometry::parse_pose("0.1,0.2,0.3,0,0,0.7071068,0.7071068").unwrap();
    let view = Viewpoint {
        base_from_camera: Some(pose),
        hand_camera: None,
    };
    let mut opts = DetectOptions::default();
    // The scan was not taken with this pose: no up prior, only the frame change is tested.
    opts.plane.up_tolerance_rad = std::f64::consts::PI;
    let det = detect(&cloud, &opts, &view).unwrap();
    let h = &det.holes[0];
    let b = h.base.as_ref().unwrap();
    let c = h.camera.reaching_point_pole;
    let expect = pose * nalgebra::Point3::new(c[0], c[1], c[2]);
    assert!((expect.x - b.reaching_point_pole[0]).abs() < 1e-9);
    assert!((expect.z - b.reaching_point_pole[2]).abs() < 1e-9);
}
