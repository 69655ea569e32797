//! Planning on the real scan fixtures: with the documented default camera pose (camera at
//! (0.043, 0, 0.557) in Baxter's base frame, looking forward and 45 degrees down) and Baxter
//! untucked, each scan either gives a checked plan or fails with a reason code and a message.

use std::path::Path;
use std::sync::Arc;

use holeplan::geometry::default_base_from_camera;
use holeplan::perception::io::read_cloud;
use holeplan::pipeline::{PlanInput, plan};
use holeplan::planning::plan::{FailureCode, PlanOptions, Planner};
use holeplan::planning::state::RobotState;
use holeplan::{DetectOptions, Viewpoint, detect};

#[test]
fn every_scan_plans_or_fails_with_a_reason() {
    let planner = Planner::new(Arc::new(holeplan::robot::urdf::baxter().unwrap()));
    let camera = default_base_from_camera();
    let state = RobotState::baxter_untucked();
    let dir = Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/data/scans"));
    let mut seen = 0;
    for entry in std::fs::read_dir(dir).unwrap() {
        let path = entry.unwrap().path();
        if path.extension().and_then(|e| e.to_str()) != Some("pcd") {
            continue;
        }
        seen += 1;
        let cloud = read_cloud(&path, None, 2_000_000).unwrap();
        let det = detect(
            &cloud,
            &DetectOptions::default(),
            &Viewpoint::from_camera(camera),
        )
        .unwrap();
        let input = PlanInput {
            detection: &det,
            cloud: &cloud,
            base_from_camera: camera,
            state: &state,
        };
        let name = path.display();
        match plan(&planner, &input, &PlanOptions::default(), None) {
            Ok(o) => {
                assert!(o.plan.check.passed, "{name}");
                assert!(det.holes.iter().any(|h| h.id == o.plan.hole.id), "{name}");
            }
            Err(e) if det.holes.is_empty() => {
                // Nothing to plan for: said so, with the count of rejected candidates.
                assert_eq!(e.code, FailureCode::NoHole, "{name}: {e:?}");
                assert!(e.attempts.is_empty(), "{name}");
                let rejected = format!("{} candidates rejected", det.candidates.len());
                assert!(e.message.contains(&rejected), "{name}: {}", e.message);
            }
            Err(e) => {
                // Every hole tried is listed with its reason, and the failure carries the
                // code of the last attempt.
                assert!(!e.attempts.is_empty(), "{name}");
                assert!(e.attempts.iter().all(|a| a.code.is_some()), "{name}");
                assert_eq!(
                    Some(e.code),
                    e.attempts.last().and_then(|a| a.code),
                    "{name}"
                );
                assert!(
                    e.attempts
                        .iter()
                        .all(|a| det.holes.iter().any(|h| h.id == a.hole_id)),
                    "{name}"
                );
            }
        }
    }
    assert_eq!(seen, 5);
}

#[test]
fn a_handle_meshed_with_its_body_keeps_the_body_off_its_own_opening() {
    // Insertion scene 40069: the mug's handle and body are separate clusters that the gap stage
    // meshed together. The planner's environment takes every cluster of the hole's object as
    // the target's points; the body as a padded bounding box (what other objects get) covered
    // the handle's opening, and every insertion was blocked.
    use holeplan::geometry::{Point, Vec3};
    use holeplan::robot::collision::EnvPaddings;
    let seed = 40069;
    let scene = holeplan::synth::scene::generate_insertion(seed);
    let cloud = scene.render(seed);
    let camera = scene.camera();
    let det = detect(
        &cloud,
        &DetectOptions::default(),
        &Viewpoint::from_camera(camera),
    )
    .unwrap();
    let truth = Point::from(Vec3::from(scene.objects[0].holes[0].center_base));
    let hole = det
        .holes
        .iter()
        .find(|h| {
            (Point::from(Vec3::from(h.base.as_ref().unwrap().reaching_point_pole)) - truth).norm()
                < 0.02
        })
        .expect("the handle's hole is found");
    assert!(
        hole.object_cluster_ids.len() >= 2 && hole.object_cluster_ids.contains(&hole.cluster_id),
        "{:?}",
        hole.object_cluster_ids
    );
    let pads = EnvPaddings {
        table_m: 0.004,
        objects_m: 0.02,
        target_m: Some(0.003),
    };
    let centre = Point::from(Vec3::from(hole.base.as_ref().unwrap().reaching_point_pole));
    let env =
        |target: &[usize]| holeplan::pipeline::environment(&det, &cloud, &camera, target, &pads);
    assert_eq!(env(&hole.object_cluster_ids).boxes_containing(&centre), 0);
    assert!(env(&[hole.cluster_id]).boxes_containing(&centre) > 0);
}

/// Insertion seed 40003: a procedural mug on a box, its handle entered by the left arm's open
/// finger. Replayed in physics, the lift raises the mug off the box and it hangs on the finger.
/// (With rapier's contact recycling on, the finger kept the pair's stale contacts and passed
/// through the handle: the mug stayed on the box.) Asked to cage, the plan closes the gripper
/// on the handle first, certified linked.
#[test]
fn a_mug_entered_by_one_finger_is_lifted_off_its_box_in_physics() {
    let rows = holeplan::eval_insertion::evaluate_explained(
        1,
        40003,
        &PlanOptions {
            grasp: holeplan::planning::plan::Grasp::Cage,
            ..Default::default()
        },
        None,
        Some(&holeplan::physics::PhysicsOptions::default()),
    )
    .unwrap();
    let row = &rows[0];
    assert!(row.success, "{row:?}");
    let p = row.physics.as_ref().expect("a verified plan is replayed");
    assert!(
        p.hooked,
        "not hooked: {:.3} m above the box, on the finger {}",
        p.above_support_m, p.on_finger
    );
}
