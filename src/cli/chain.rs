//! `detect` and `plan`: the chain on a cloud file or a recorded bag, printed as JSON.

use std::path::PathBuf;

use anyhow::{Context, Result};

use holeplan::geometry::parse_pose;
use holeplan::perception::io::read_cloud;
use holeplan::{DetectOptions, Intrinsics, Viewpoint, detect};

use super::bag::{BagArgs, is_bag};
use super::write_out;

#[derive(clap::Args)]
pub(crate) struct DetectArgs {
    /// A cloud file (PCD, PLY, depth PNG, .pc2, .rosimg) or a bag (.bag, .mcap) with --topic.
    cloud: PathBuf,
    #[command(flatten)]
    bag: BagArgs,
    /// Frames of a bag detected side by side, while the next are read (each detection already
    /// meshes on two threads, so 1 is fastest on 2 cores).
    #[arg(long, default_value_t = 1)]
    threads: usize,
    /// Count missing pixels inside a loop that the projector's shadow puts behind it as seen
    /// through (`HoleOptions::depth_from_shadows`; off by default).
    #[arg(long)]
    depth_from_shadows: bool,
    /// Pinhole intrinsics fx,fy,cx,cy in pixels.
    #[arg(long)]
    intrinsics: Option<String>,
    /// A ROS 1 serialized sensor_msgs/CameraInfo file: its K as the intrinsics.
    #[arg(long, conflicts_with = "intrinsics")]
    camera_info: Option<PathBuf>,
    /// Camera pose in the robot base frame: x,y,z,qx,qy,qz,qw.
    #[arg(long, allow_hyphen_values = true)]
    base_from_camera: Option<String>,
    /// Write an SVG picture of the detection.
    #[arg(long)]
    svg: Option<PathBuf>,
    /// Print JSON (the default; kept for scripts that pass it).
    #[arg(long)]
    json: bool,
}

#[derive(clap::Args)]
pub(crate) struct PlanArgs {
    /// A cloud file, or a bag (.bag, .mcap) with --topic and --frame.
    cloud: PathBuf,
    #[command(flatten)]
    bag: BagArgs,
    /// The bag's frame to plan on (its place among the topic's messages).
    #[arg(long, default_value_t = 0)]
    frame: usize,
    /// Camera pose in the robot base frame: x,y,z,qx,qy,qz,qw (a bag's /tf when not given).
    #[arg(long, allow_hyphen_values = true)]
    base_from_camera: Option<String>,
    /// Pinhole intrinsics fx,fy,cx,cy in pixels (depth PNG, or to organize a cloud).
    #[arg(long)]
    intrinsics: Option<String>,
    /// A ROS 1 serialized sensor_msgs/CameraInfo file: its K as the intrinsics.
    #[arg(long, conflicts_with = "intrinsics")]
    camera_info: Option<PathBuf>,
    /// Joint positions NAME=VALUE,... over Baxter's untucked pose (extra joints are ignored).
    #[arg(long, allow_hyphen_values = true)]
    joints: Option<String>,
    /// One of: left, right, auto.
    #[arg(long, default_value = "auto")]
    arm: holeplan::planning::plan::ArmChoice,
    /// One of: closed, one-finger, auto.
    #[arg(long, default_value = "auto")]
    opening: holeplan::planning::plan::Opening,
    /// What follows the insertion: hook (the lift) or cage (after a one-finger insertion, close
    /// the gripper round the rim, then lift; the plan carries the caging certificate).
    /// One of: hook, cage.
    #[arg(long, default_value = "hook")]
    grasp: holeplan::planning::plan::Grasp,
    /// One of: pole, cuboid.
    #[arg(long, default_value = "pole")]
    reaching_point: holeplan::planning::plan::ReachingPoint,
    /// Plan only this hole id.
    #[arg(long)]
    hole: Option<usize>,
    #[arg(long, default_value_t = 1)]
    seed: u64,
    #[arg(long, default_value_t = 0.5)]
    velocity_scaling: f64,
    #[arg(long, default_value_t = 0.5)]
    acceleration_scaling: f64,
    #[arg(long, default_value_t = 0.10)]
    lift_height_m: f64,
    /// The finger's least pitch above the horizontal at the end of the lift, degrees (a lower
    /// finger turns tip up about the gripper's base as it lifts; 0: a straight lift).
    #[arg(long, default_value_t = holeplan::planning::plan::PlanOptions::default().lift_tip_up_deg)]
    lift_tip_up_deg: f64,
    /// The finger's steepest downward pitch over the lift (its entry or the lift's end), degrees:
    /// the goal search goes on past a plan whose finger points lower for one that does not (90:
    /// the first plan).
    #[arg(long, default_value_t = holeplan::planning::plan::PlanOptions::default().max_lift_droop_deg)]
    max_lift_droop_deg: f64,
    /// Write the detection picture.
    #[arg(long)]
    svg: Option<PathBuf>,
    /// Write the plan's picture (top and side views of the tool path through the hole and the
    /// arm at its key poses; the failure and what collided when there is no plan).
    #[arg(long)]
    plan_svg: Option<PathBuf>,
    /// Write the cloud (grey), the hole contour (red) and the tool path (green), base frame, as
    /// one coloured PLY.
    #[arg(long)]
    ply: Option<PathBuf>,
}

/// The intrinsics of `--intrinsics` or of a `--camera-info` file.
fn intrinsics_of(
    text: Option<&str>,
    camera_info: Option<&std::path::Path>,
) -> Result<Option<Intrinsics>> {
    if let Some(p) = camera_info {
        let bytes = std::fs::read(p).with_context(|| format!("reading {}", p.display()))?;
        let info = holeplan::perception::io::ros::CameraInfo::from_ros1(&bytes)
            .with_context(|| format!("{}: not a ROS 1 sensor_msgs/CameraInfo", p.display()))?;
        return Ok(Some(
            info.intrinsics()
                .with_context(|| format!("{}: K", p.display()))?,
        ));
    }
    Ok(text.map(Intrinsics::parse).transpose()?)
}

pub(crate) fn detect_command(a: DetectArgs) -> Result<()> {
    let k = intrinsics_of(a.intrinsics.as_deref(), a.camera_info.as_deref())?;
    let b = a.base_from_camera.as_deref().map(parse_pose).transpose()?;
    if is_bag(&a.cloud) {
        if a.svg.is_some() {
            anyhow::bail!("--svg draws one detection; for a bag, plan or detect one frame's PCD");
        }
        if a.depth_from_shadows {
            anyhow::bail!("--depth-from-shadows is for one cloud; a bag's frames use the defaults");
        }
        return super::bag::detect_bag(&a.cloud, &a.bag, k, b, a.threads);
    }
    let mut opts = DetectOptions {
        keep_outlines: a.svg.is_some(),
        ..Default::default()
    };
    opts.hole.depth_from_shadows = a.depth_from_shadows;
    let cloud = read_cloud(&a.cloud, k, opts.max_points.0)
        .with_context(|| format!("reading {}", a.cloud.display()))?;
    let det = detect(
        &cloud,
        &opts,
        &Viewpoint {
            base_from_camera: b,
            hand_camera: None,
        },
    )?;
    if let Some(p) = a.svg {
        std::fs::write(&p, holeplan::perception::svg::render(&det, Some(&cloud)))?;
    }
    let _ = a.json;
    out!("{}", serde_json::to_string_pretty(&det)?);
    Ok(())
}

pub(crate) fn plan(a: PlanArgs) -> Result<()> {
    use holeplan::planning::plan::{HoleChoice, PlanOptions, Planner};
    use holeplan::planning::state::RobotState;
    let k = intrinsics_of(a.intrinsics.as_deref(), a.camera_info.as_deref())?;
    let given_pose = a
        .base_from_camera
        .as_deref()
        .map(parse_pose)
        .transpose()
        .context("--base-from-camera")?;
    let dopts = DetectOptions {
        keep_outlines: a.svg.is_some(),
        ..Default::default()
    };
    let mut state = RobotState::baxter_untucked();
    let mut frame_json = None;
    let (cloud, base_from_camera) = if is_bag(&a.cloud) {
        let f = super::bag::one_frame(&a.cloud, &a.bag, k, dopts.max_points.0, a.frame)?;
        let Some(pose) = given_pose.or(f.base_from_camera) else {
            anyhow::bail!(
                "frame {}: /tf does not connect {:?} to the camera's frame {:?}; give \
                 --base-from-camera or --base-frame",
                a.frame,
                a.bag.base_frame(),
                f.header.frame_id
            );
        };
        if let Some(js) = &f.joint_state {
            let pairs: Vec<(&str, f64)> = js
                .name
                .iter()
                .map(String::as_str)
                .zip(js.position.iter().copied())
                .collect();
            state = RobotState::from_pairs(&pairs).over(&state);
        }
        frame_json = Some(super::bag::frame_json(&f, a.bag.topic(), &pose));
        (f.cloud, pose)
    } else {
        let Some(pose) = given_pose else {
            anyhow::bail!("plan needs --base-from-camera x,y,z,qx,qy,qz,qw");
        };
        let cloud = read_cloud(&a.cloud, k, dopts.max_points.0)
            .with_context(|| format!("reading {}", a.cloud.display()))?;
        (cloud, pose)
    };
    if let Some(t) = &a.joints {
        state = RobotState::parse(t)?.over(&state);
    }
    let planner = Planner::new(std::sync::Arc::new(holeplan::robot::urdf::baxter()?));
    let opts = PlanOptions {
        arm: a.arm,
        opening: a.opening,
        grasp: a.grasp,
        reaching_point: a.reaching_point,
        hole: a.hole.map_or(HoleChoice::Best, HoleChoice::Index),
        seed: a.seed,
        velocity_scaling: a.velocity_scaling,
        acceleration_scaling: a.acceleration_scaling,
        lift_height_m: a.lift_height_m,
        lift_tip_up_deg: a.lift_tip_up_deg,
        max_lift_droop_deg: a.max_lift_droop_deg,
        ..Default::default()
    };
    let (det, result) = holeplan::pipeline::detect_and_plan(
        &planner,
        &cloud,
        base_from_camera,
        &state,
        &dopts,
        &opts,
    )?;
    if let Some(p) = &a.svg {
        std::fs::write(p, holeplan::perception::svg::render(&det, Some(&cloud)))?;
    }
    if let Some(p) = &a.plan_svg {
        let picture = holeplan::pipeline::picture::render(
            &planner,
            &cloud,
            &base_from_camera,
            &det,
            (&result).into(),
        );
        std::fs::write(p, picture)?;
    }
    if let (Some(p), Ok(o)) = (&a.ply, &result) {
        std::fs::write(
            p,
            holeplan::pipeline::scene_ply(&planner, &cloud, &base_from_camera, &det, &o.plan),
        )?;
    }
    let holes_json = serde_json::to_value(&det.holes)?;
    match result {
        Ok(o) => out!(
            "{}",
            serde_json::to_string_pretty(&serde_json::json!({
                "ok": true,
                "frame": frame_json,
                "holes": holes_json,
                "candidates": det.candidates.len(),
                "perception_ms": det.timings_ms,
                "plan": o.plan,
                "alternatives": o.alternatives.len(),
                "attempts": o.attempts,
                "arm_reason": o.arm_reason,
            }))?
        ),
        Err(e) => {
            out!(
                "{}",
                serde_json::to_string_pretty(&serde_json::json!({
                    "ok": false,
                    "frame": frame_json,
                    "holes": holes_json,
                    "perception_ms": det.timings_ms,
                    "failure": e,
                }))?
            );
            anyhow::bail!("no plan: {e}");
        }
    }
    Ok(())
}
