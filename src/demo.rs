//! `holeplan demo`: the whole chain on the built-in synthetic scene (see
//! `synth::scene::demo_scene`): detection, with the found holes compared to the scene's ground
//! truth, then the insertion plan from Baxter's untucked pose, summarised.

use serde::Serialize;

use crate::geometry::{Point, Real, Vec3, angle_between};
use crate::perception::detect::{DetectOptions, Detection, Viewpoint, detect};
use crate::pipeline::{PlanInput, plan};
use crate::planning::plan::{PlanOptions, Planner};
use crate::planning::state::RobotState;
use crate::synth::scene::demo_scene;

/// One true hole of the demo scene and what was found for it.
#[derive(Debug, Clone, Serialize)]
pub struct DemoHole {
    pub object: String,
    pub true_center_base: [Real; 3],
    pub found: bool,
    pub center_error_mm: Option<Real>,
    pub normal_error_deg: Option<Real>,
    pub width_mm: Option<Real>,
}

/// The demo's result.
#[derive(Debug, Clone, Serialize)]
pub struct DemoReport {
    pub points: usize,
    pub clusters: usize,
    pub holes_accepted: usize,
    pub candidates: usize,
    pub holes: Vec<DemoHole>,
    pub timings_ms: crate::perception::detect::Timings,
    pub plan: DemoPlan,
}

/// The plan's summary.
#[derive(Debug, Clone, Serialize)]
pub struct DemoPlan {
    pub ok: bool,
    pub arm: Option<String>,
    pub hole_id: Option<usize>,
    pub duration_s: Option<Real>,
    pub points: Option<usize>,
    pub segments: Vec<(String, usize, usize)>,
    pub check_passed: Option<bool>,
    pub insertion_clearance_mm: Option<Real>,
    pub arm_reason: Option<String>,
    pub failure: Option<String>,
    pub timings_ms: Option<crate::planning::plan::PlanTimings>,
    /// Planner set-up (collision model and its allowed-collision matrix), once per robot model.
    pub planner_setup_ms: Real,
}

/// Renders the demo scene, detects, and compares with the ground truth; `keep_outlines` keeps
/// what the SVG picture needs.
///
/// # Errors
/// Only if detection fails on the built-in scene or the embedded robot does not load.
pub fn run(
    keep_outlines: bool,
) -> Result<(DemoReport, Detection), Box<dyn std::error::Error + Send + Sync>> {
    let scene = demo_scene();
    let camera = scene.camera();
    let cloud = scene.render(1);
    let view = Viewpoint::from_camera(camera);
    let opts = DetectOptions {
        keep_outlines,
        ..Default::default()
    };
    let det = detect(&cloud, &opts, &view)?;
    let mut holes = Vec::new();
    for o in &scene.objects {
        for gt in &o.holes {
            let c = Point::from(Vec3::from(gt.center_base));
            let a = Vec3::from(gt.axis_base);
            let best = det
                .holes
                .iter()
                .filter_map(|h| h.base.as_ref().map(|b| (h, b)))
                .map(|(h, b)| {
                    (
                        h,
                        b,
                        (Point::from(Vec3::from(b.reaching_point_pole)) - c).norm(),
                    )
                })
                .filter(|x| x.2 < crate::eval::MATCH_RADIUS_M)
                .min_by(|x, y| x.2.total_cmp(&y.2));
            holes.push(DemoHole {
                object: format!("{:?}", o.kind).to_lowercase(),
                true_center_base: gt.center_base,
                found: best.is_some(),
                center_error_mm: best.map(|x| x.2 * 1e3),
                normal_error_deg: best.map(|(_, b, _)| {
                    let n = Vec3::from(b.normal);
                    angle_between(&n, &a)
                        .min(angle_between(&-n, &a))
                        .to_degrees()
                }),
                width_mm: best.map(|(h, _, _)| h.width_m * 1e3),
            });
        }
    }
    let t = std::time::Instant::now();
    let model = crate::robot::urdf::baxter()?;
    let planner = Planner::new(std::sync::Arc::new(model));
    let planner_setup_ms = t.elapsed().as_secs_f64() * 1e3;
    let state = RobotState::baxter_untucked();
    let input = PlanInput {
        detection: &det,
        cloud: &cloud,
        base_from_camera: camera,
        state: &state,
    };
    let plan = match plan(&planner, &input, &PlanOptions::default(), None) {
        Ok(o) => DemoPlan {
            ok: true,
            arm: Some(o.plan.arm.clone()),
            hole_id: Some(o.plan.hole.id),
            duration_s: Some(o.plan.duration_s),
            points: Some(o.plan.trajectory.points.len()),
            segments: o
                .plan
                .segments
                .iter()
                .map(|s| (s.name.to_string(), s.first_point, s.last_point))
                .collect(),
            check_passed: Some(o.plan.check.passed),
            insertion_clearance_mm: Some(o.plan.insertion.min_clearance_m * 1e3),
            arm_reason: Some(o.arm_reason),
            failure: None,
            timings_ms: Some(o.plan.timings_ms),
            planner_setup_ms,
        },
        Err(e) => DemoPlan {
            ok: false,
            arm: None,
            hole_id: None,
            duration_s: None,
            points: None,
            segments: vec![],
            check_passed: None,
            insertion_clearance_mm: None,
            arm_reason: None,
            failure: Some(e.to_string()),
            timings_ms: None,
            planner_setup_ms,
        },
    };
    Ok((
        DemoReport {
            plan,
            points: det.cloud.points,
            clusters: det.clusters.len(),
            holes_accepted: det.holes.len(),
            candidates: det.candidates.len(),
            holes,
            timings_ms: det.timings_ms.clone(),
        },
        det,
    ))
}
