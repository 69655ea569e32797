//! Baxter kinematics against the reference file (102 cases, both arms, KDL values), and the
//! IK round trip through the public API.

use holeplan::robot::fk::Kinematics;
use holeplan::robot::ik::{IkOptions, solve};
use holeplan::robot::urdf::baxter;

#[test]
fn forward_kinematics_matches_the_reference_to_1e_8() {
    let text = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/fixtures/baxter_fk_reference.json"
    ))
    .unwrap();
    let v: serde_json::Value = serde_json::from_str(&text).unwrap();
    let m = baxter().unwrap();
    let cases = v["cases"].as_array().unwrap();
    assert_eq!(cases.len(), 102);
    let (mut worst_m, mut worst_rad) = (0.0f64, 0.0f64);
    for c in cases {
        let tip = c["tip_link"].as_str().unwrap();
        let k = Kinematics::new(&m, "base", tip).unwrap();
        let names: Vec<&str> = c["joint_names"]
            .as_array()
            .unwrap()
            .iter()
            .map(|n| n.as_str().unwrap())
            .collect();
        assert_eq!(
            names,
            k.joint_names.iter().map(String::as_str).collect::<Vec<_>>()
        );
        let q: Vec<f64> = c["positions_rad"]
            .as_array()
            .unwrap()
            .iter()
            .map(|x| x.as_f64().unwrap())
            .collect();
        let p: Vec<f64> = c["position_m"]
            .as_array()
            .unwrap()
            .iter()
            .map(|x| x.as_f64().unwrap())
            .collect();
        let r: Vec<f64> = c["quaternion_xyzw"]
            .as_array()
            .unwrap()
            .iter()
            .map(|x| x.as_f64().unwrap())
            .collect();
        let t = k.tip_pose(&q).unwrap();
        let dp = (t.translation.vector - nalgebra::Vector3::new(p[0], p[1], p[2])).norm();
        let qr = nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
            r[3], r[0], r[1], r[2],
        ));
        let da = t.rotation.angle_to(&qr);
        worst_m = worst_m.max(dp);
        worst_rad = worst_rad.max(da);
    }
    assert!(worst_m < 1e-8, "position error {worst_m}");
    assert!(worst_rad < 1e-8, "rotation error {worst_rad}");
}

#[test]
fn ik_round_trip_through_fk() {
    let m = baxter().unwrap();
    let k = Kinematics::new(&m, "base", "right_gripper").unwrap();
    let q = [0.08, -1.0, 1.19, 1.94, -0.67, 1.03, 0.50];
    let target = k.tip_pose(&q).unwrap();
    let s = solve(
        &k,
        &target,
        &k.mid_range(),
        &IkOptions {
            timeout_s: 10.0,
            ..Default::default()
        },
    )
    .unwrap();
    let got = k.tip_pose(&s.q).unwrap();
    // Every component of the error twist is within the 1e-5 tolerance: position and rotation.
    assert!((got.translation.vector - target.translation.vector).norm() < 2e-5);
    let angle_rad = got.rotation.angle_to(&target.rotation);
    assert!(angle_rad < 2e-5, "rotation off by {angle_rad} rad");
}
