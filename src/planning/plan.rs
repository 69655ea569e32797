//! The insertion plan (paper section 3.2.3): for the best hole (then the next ones) and an arm
//! (or both), the goal frames p_l, n_hat (sign by the paper's equation 1 from the real hand) and
//! p_w = p_l - a n_hat; the roll about n_hat (wide side of the fingers along the hole's long axis,
//! sampled around it; reachable, collision free, farthest from the joint limits); the approach
//! by RRT-Connect; the straight Cartesian insertion; the hooking lift; time parameterisation; and
//! the checker. Every failure carries a [`FailureCode`] and a message with the numbers.

use std::sync::Arc;
use std::sync::atomic::AtomicBool;
use std::time::Instant;

use nalgebra::{Rotation3, UnitQuaternion};
use serde::Serialize;

use crate::geometry::{Iso3, PoseJson, Real, Vec3};
use crate::planning::check::{CheckArm, CheckReport, CheckSegment, check};
use crate::planning::cone;
use crate::planning::rrt::{self, RrtFailure, RrtOptions};
use crate::planning::state::{Clamped, RobotState, StateError, full_joint_vector};
use crate::planning::timing::{self, Limits};
use crate::planning::trajectory::{Header, JointTrajectory};
use crate::robot::collision::{
    AllowReason, BAXTER_SRDF, CollisionModel, Environment, srdf_disabled_pairs,
};
use crate::robot::fk::Kinematics;
use crate::robot::gripper::{self, CrossSection, Inserted};
use crate::robot::ik::{self, IkOptions};
use crate::robot::model::RobotModel;

/// Which arm plans.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Default, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum ArmChoice {
    Left,
    Right,
    /// Both are tried; the plan of shorter duration is kept.
    #[default]
    Auto,
}

/// The gripper opening during insertion.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Default, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum Opening {
    /// Fingers closed, acting as one hook.
    Closed,
    /// Fully open; the first finger (`*_l_finger`) goes through, the other stays outside.
    OneFinger,
    /// Closed where the closed fingers pass, one finger otherwise (closed is tried first).
    #[default]
    Auto,
}

/// Which reaching point of the hole.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Default, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum ReachingPoint {
    /// Pole of inaccessibility: the point of the hole farthest from its rim.
    #[default]
    Pole,
    /// Centre of the circumscribed cuboid (the paper's choice).
    Cuboid,
}

/// Which hole is tried first.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum HoleChoice {
    /// Best-ranked first, then the next ones.
    #[default]
    Best,
    /// Only this hole id.
    Index(usize),
    /// The hole whose reaching point is nearest this base-frame point first.
    Nearest([Real; 3]),
}

/// Every option of planning; `Default` gives the documented defaults.
#[derive(Debug, Clone, Serialize)]
pub struct PlanOptions {
    pub arm: ArmChoice,
    pub opening: Opening,
    pub reaching_point: ReachingPoint,
    pub hole: HoleChoice,
    /// Holes tried at most.
    pub max_holes: usize,
    /// p_w = p_l - a n_hat; `None`: finger length + 5 cm.
    pub approach_distance_m: Option<Real>,
    pub lift_height_m: Real,
    /// The hole must be wider than the cross-section by this on each side.
    pub width_margin_m: Real,
    /// Paddings: the table, other objects (boxes), the target's points during the approach and
    /// during the insertion.
    pub table_padding_m: Real,
    /// The table's padding during the insertion and the lift (the fingertips may pass close to
    /// a table whose plane is measured to a millimetre or two).
    pub insert_table_padding_m: Real,
    pub object_padding_m: Real,
    pub approach_target_padding_m: Real,
    pub insert_target_padding_m: Real,
    /// Cartesian step of insertion and lift, metres.
    pub cartesian_step_m: Real,
    /// Largest change of any joint between two Cartesian steps (MoveIt's jump threshold).
    pub max_joint_jump_rad: Real,
    /// Rolls sampled on each side of the aligned one, and their spacing.
    pub roll_samples_each_side: usize,
    pub roll_step_deg: Real,
    /// A hole axis within this of vertical is not lifted.
    pub min_lift_axis_angle_deg: Real,
    /// Make a hole too vertical to lift a failure instead of an insertion-only plan.
    pub require_lift: bool,
    pub velocity_scaling: Real,
    pub acceleration_scaling: Real,
    /// Acceleration limits per arm joint (s0..w2), rad/s^2; `None`: 1 for s0-e1, 2 for w0-w2.
    pub acceleration_limits: Option<Vec<Real>>,
    pub seed: u64,
    /// Budget of the approach search per attempt, seconds.
    pub approach_time_s: Real,
    /// Robot state joints may be this far past a limit (then clamped), radians.
    pub joint_tolerance_rad: Real,
    /// Edges of the approach are checked at this resolution (L2, radians).
    pub collision_resolution_rad: Real,
    /// Depth of a hole's rim along its axis where it is not measured, metres (a mug or kettle
    /// handle's bar is 8-15 mm thick).
    pub rim_depth_m: Real,
    /// How far the fingertip goes past the rim's far face, metres (the tool point stops
    /// there, at most at the reaching point).
    pub tip_past_rim_m: Real,
    /// The insertion cone searched: tilts from the hole's axis up to this, in steps of
    /// `tilt_step_deg`, at azimuths every `azimuth_step_deg`.
    pub max_tilt_deg: Real,
    pub tilt_step_deg: Real,
    pub azimuth_step_deg: Real,
    /// Also enter from the side opposite to equation 1's (after every candidate of its side).
    pub both_sides: bool,
    /// Collision-free IK solutions sought per pre-insertion pose when the first collides, and
    /// the random seeds tried for them.
    pub ik_solutions: usize,
    pub ik_seeds: usize,
    /// Budget of the goal search (directions, rolls, IK, insertion, lift) per hole and arm,
    /// seconds.
    pub search_time_s: Real,
    /// Record every candidate line of the goal search in the failure's attempts
    /// ([`Attempt::lines`]), for pictures of why a hole was refused (default off).
    pub record_lines: bool,
}

impl Default for PlanOptions {
    fn default() -> Self {
        PlanOptions {
            arm: ArmChoice::Auto,
            opening: Opening::Auto,
            reaching_point: ReachingPoint::Pole,
            hole: HoleChoice::Best,
            max_holes: 3,
            approach_distance_m: None,
            lift_height_m: 0.10,
            width_margin_m: 0.005,
            table_padding_m: 0.01,
            insert_table_padding_m: 0.004,
            object_padding_m: 0.02,
            approach_target_padding_m: 0.01,
            insert_target_padding_m: 0.003,
            cartesian_step_m: 0.005,
            max_joint_jump_rad: 0.15,
            roll_samples_each_side: 4,
            roll_step_deg: 20.0,
            min_lift_axis_angle_deg: 30.0,
            require_lift: false,
            velocity_scaling: 0.5,
            acceleration_scaling: 0.5,
            acceleration_limits: None,
            seed: 1,
            approach_time_s: 2.0,
            joint_tolerance_rad: 0.01,
            collision_resolution_rad: 0.02,
            rim_depth_m: 0.02,
            tip_past_rim_m: 0.04,
            max_tilt_deg: 50.0,
            tilt_step_deg: 10.0,
            azimuth_step_deg: 45.0,
            both_sides: true,
            ik_solutions: 3,
            ik_seeds: 8,
            search_time_s: 0.5,
            record_lines: false,
        }
    }
}

/// Machine-readable failure reasons.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum FailureCode {
    InvalidRobotState,
    InvalidOptions,
    NoHole,
    HoleTooNarrow,
    Unreachable,
    StartInCollision,
    ApproachNotFound,
    InsertionBlocked,
    LiftBlocked,
    HoleTooVertical,
    CheckFailed,
    Cancelled,
}

/// One (hole, arm) tried, and why it failed.
#[derive(Debug, Clone, Serialize)]
pub struct Attempt {
    pub hole_id: usize,
    pub arm: String,
    pub code: Option<FailureCode>,
    pub message: String,
    /// The candidate lines tried, when `PlanOptions::record_lines` is set.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub lines: Vec<TriedLine>,
}

/// What became of one candidate line of the goal search.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum LineOutcome {
    /// No IK solution reaches the pre-insertion pose.
    Unreachable,
    /// Every IK solution of the pre-insertion pose collides.
    InCollision,
    InsertionBlocked,
    LiftBlocked,
    Planned,
}

/// One candidate line of the goal search: where the tool point starts and stops, and what
/// became of it (recorded with `PlanOptions::record_lines`).
#[derive(Debug, Clone, Serialize)]
pub struct TriedLine {
    pub tilt_deg: Real,
    pub azimuth_deg: Real,
    pub roll_offset_deg: Real,
    pub entered_from_far_side: bool,
    /// The tool point at the pre-insertion pose and where the insertion stops, base frame.
    pub pre_insertion_base: [Real; 3],
    pub insertion_end_base: [Real; 3],
    pub outcome: LineOutcome,
    /// For a blocked insertion or lift, the fraction achieved.
    pub fraction: Option<Real>,
    /// The arm's link origins, shoulder to tool, at the pre-insertion solution where there is
    /// one (base frame).
    pub arm_base: Vec<[Real; 3]>,
}

/// A failed plan.
#[derive(Debug, Clone, Serialize, thiserror::Error)]
#[error("{code:?}: {message}")]
pub struct PlanFailure {
    pub code: FailureCode,
    pub message: String,
    pub attempts: Vec<Attempt>,
}

/// One labelled part of the trajectory.
#[derive(Debug, Clone, Serialize)]
pub struct SegmentInfo {
    pub name: &'static str,
    /// Point index range, inclusive.
    pub first_point: usize,
    pub last_point: usize,
    /// Tool pose at the segment's end, base frame.
    pub tool_pose_end: PoseJson,
}

/// The gripper command that goes with the plan (before the approach).
#[derive(Debug, Clone, Serialize)]
pub struct GripperCommand {
    pub arm: String,
    /// Each finger's travel from closed, metres.
    pub opening_m: Real,
    /// Baxter's gripper position: 0 closed to 100 open.
    pub position_percent: Real,
    pub inserted: Inserted,
}

/// The insertion's numbers.
#[derive(Debug, Clone, Serialize)]
pub struct InsertionReport {
    pub fraction_achieved: Real,
    /// Smallest distance from the fingers and gripper base to the insertion's obstacles (the
    /// target's points grown by their padding, the table, other objects) along the insertion,
    /// metres; 0 means the padding is touched, 0.05 or more is reported as 0.05.
    pub min_clearance_m: Real,
    pub steps: usize,
}

/// The hole as planned.
#[derive(Debug, Clone, Serialize)]
pub struct PlannedHole {
    pub id: usize,
    pub reaching_point_base: [Real; 3],
    /// The hole's axis as entered (the side of the chosen direction).
    pub normal_base: [Real; 3],
    pub waypoint_base: [Real; 3],
    /// Where the tool point stops on the insertion line (the fingertip `tip_past_rim_m` past
    /// the rim's far face; at most the reaching point), base frame.
    pub insertion_end_base: [Real; 3],
    pub width_m: Real,
    /// Roll of the tool about the insertion direction relative to the aligned roll, degrees.
    pub roll_offset_deg: Real,
    /// The insertion direction (the finger's line), base frame, and its tilt from n_hat and
    /// azimuth about it (from the hole's long axis), degrees.
    pub direction_base: [Real; 3],
    pub tilt_deg: Real,
    pub azimuth_deg: Real,
    /// Entered from the side opposite to equation 1's.
    pub entered_from_far_side: bool,
    /// Margin per side with which the cross-section passes the rim along the direction
    /// (the cone's clearance), metres; and the rim depth it assumed.
    pub clearance_m: Real,
    pub rim_depth_m: Real,
    /// What the goal search tried.
    pub search: SearchStats,
}

/// A successful plan.
#[derive(Debug, Clone, Serialize)]
pub struct Plan {
    pub arm: String,
    pub hole: PlannedHole,
    pub gripper: GripperCommand,
    pub trajectory: JointTrajectory,
    pub segments: Vec<SegmentInfo>,
    pub insertion: InsertionReport,
    /// Why the lift is missing, when it is.
    pub lift_skipped: Option<String>,
    pub check: CheckReport,
    pub clamped: Vec<Clamped>,
    pub duration_s: Real,
    pub approach_waypoints: usize,
    pub approach_checks: u64,
    pub timings_ms: PlanTimings,
}

/// Wall time of the planning stages, milliseconds.
#[derive(Debug, Clone, Default, Serialize)]
pub struct PlanTimings {
    pub goals_ms: Real,
    pub insertion_ms: Real,
    pub approach_ms: Real,
    pub timing_ms: Real,
    pub check_ms: Real,
    pub total_ms: Real,
}

/// What `plan` returns on success: the chosen plan, every attempt, and the reason for the arm.
#[derive(Debug, Clone, Serialize)]
pub struct PlanOutcome {
    pub plan: Plan,
    /// Other successful plans (with `auto`, the other arm's).
    pub alternatives: Vec<Plan>,
    pub attempts: Vec<Attempt>,
    pub arm_reason: String,
}

/// The robot side of planning, built once per model and shared (the collision model's
/// allowed-collision matrix takes about 0.1 s to sample).
pub struct Planner {
    pub model: Arc<RobotModel>,
    pub collision: Arc<CollisionModel>,
}

impl Planner {
    /// Builds the collision model (2000 samples, seed 7) plus the hand-made pairs of Baxter's
    /// SRDF (applied where the link names exist).
    pub fn new(model: Arc<RobotModel>) -> Self {
        let mut cm = CollisionModel::new(&model, 2000, 7);
        let user: Vec<(String, String)> = srdf_disabled_pairs(BAXTER_SRDF)
            .into_iter()
            .filter(|p| p.2 == "User")
            .map(|p| (p.0, p.1))
            .collect();
        cm.allow_pairs(&model, &user, AllowReason::User);
        Planner {
            model,
            collision: Arc::new(cm),
        }
    }
}

/// Everything about one arm for one plan.
struct ArmSetup {
    name: String,
    kin: Kinematics,
    tool: Iso3,
    cross: CrossSection,
    /// The cross-section's bounds in the tool frame (x from, x to, y from, y to), metres.
    section_in_tool: [Real; 4],
    opening_m: Real,
    /// Model joint index of each arm joint.
    joint_index: Vec<usize>,
    /// Links moved by the arm (checked against the environment).
    links: Vec<usize>,
    /// Finger links (clearance).
    finger_links: Vec<usize>,
    finger_length_m: Real,
    velocity: Vec<Real>,
    acceleration: Vec<Real>,
}

fn arm_setup(
    model: &RobotModel,
    arm: &str,
    one_finger: bool,
    opts: &PlanOptions,
) -> Result<ArmSetup, String> {
    let e = |x: crate::robot::error::RobotError| format!("{arm} arm: {x}");
    let kin = Kinematics::new(model, "base", &format!("{arm}_gripper")).map_err(e)?;
    let opening_m = if one_finger {
        gripper::max_opening_m(model, arm).map_err(e)?
    } else {
        0.0
    };
    let tool =
        gripper::tool_in_tip(model, arm, opening_m, gripper::DEFAULT_TOOL_DISTANCE_M).map_err(e)?;
    let cross = gripper::cross_section(model, arm, opening_m).map_err(e)?;
    let joint_index: Vec<usize> = kin
        .joint_names
        .iter()
        .map(|n| model.joint(n).expect("chain joints exist"))
        .collect();
    let links = model.links_below(joint_index[0]);
    let gripper_base = model.link(&format!("{arm}_gripper_base"));
    let finger_links: Vec<usize> = links
        .iter()
        .copied()
        .filter(|&l| {
            let n = &model.links[l].name;
            n.contains("finger") || Some(l) == gripper_base
        })
        .collect();
    let acceleration = match &opts.acceleration_limits {
        Some(a) if a.len() == kin.dof() => a.clone(),
        Some(a) => {
            return Err(format!(
                "acceleration_limits has {} values, the {arm} arm {} joints",
                a.len(),
                kin.dof()
            ));
        }
        None => kin
            .joint_names
            .iter()
            .map(|n| timing::default_acceleration(n))
            .collect(),
    };
    let velocity = kin.limits.iter().map(|l| l.velocity).collect();
    // The cross-section is measured in the gripper base's frame; the tool frame is the same
    // frame moved to the tool point.
    let t = gripper::tool_in_gripper_base(model, arm, opening_m, gripper::DEFAULT_TOOL_DISTANCE_M)
        .map_err(e)?
        .translation;
    let b = cross.bounds_m;
    let section_in_tool = [b[0] - t.x, b[1] - t.x, b[2] - t.y, b[3] - t.y];
    Ok(ArmSetup {
        name: arm.to_string(),
        finger_length_m: gripper::finger_length_m(model, arm).map_err(e)?,
        kin,
        tool,
        cross,
        section_in_tool,
        opening_m,
        joint_index,
        links,
        finger_links,
        velocity,
        acceleration,
    })
}

/// Physical ranges of the planning options: every accepted value keeps every loop and
/// allocation of planning bounded (sample counts, IK and RRT work), so no accepted request
/// runs past its deadline by more than one stage's bound. `(name, lowest, highest)`.
pub const OPTION_RANGES: &[(&str, Real, Real)] = &[
    ("cartesian_step_m", 0.001, 0.05),
    ("max_joint_jump_rad", 0.01, 1.0),
    ("approach_time_s", 0.01, 30.0),
    ("collision_resolution_rad", 0.002, 0.5),
    ("roll_step_deg", 1.0, 180.0),
    ("lift_height_m", 0.0, 0.5),
    ("width_margin_m", 0.0, 0.05),
    ("table_padding_m", 0.0, 0.1),
    ("insert_table_padding_m", 0.0, 0.1),
    ("object_padding_m", 0.0, 0.1),
    ("approach_target_padding_m", 0.0, 0.1),
    ("insert_target_padding_m", 0.0, 0.1),
    ("joint_tolerance_rad", 0.0, 0.2),
    ("approach_distance_m", 0.01, 1.0),
    ("min_lift_axis_angle_deg", 0.0, 90.0),
    ("velocity_scaling", 0.01, 1.0),
    ("acceleration_scaling", 0.01, 1.0),
    ("acceleration_limits", 0.01, 100.0),
    ("rim_depth_m", 0.0, 0.1),
    ("tip_past_rim_m", 0.0, 0.5),
    ("max_tilt_deg", 0.0, 80.0),
    ("tilt_step_deg", 1.0, 80.0),
    ("azimuth_step_deg", 5.0, 360.0),
    ("search_time_s", 0.01, 30.0),
];

/// Most rolls sampled on each side of the aligned one, and most holes tried.
pub const MAX_ROLL_SAMPLES_EACH_SIDE: usize = 18;
pub const MAX_HOLES: usize = 16;

/// Checks one option against [`OPTION_RANGES`].
fn in_range(name: &str, v: Real) -> Result<(), String> {
    let &(_, lo, hi) = OPTION_RANGES
        .iter()
        .find(|r| r.0 == name)
        .expect("every validated option has a range");
    if v.is_finite() && v >= lo && v <= hi {
        Ok(())
    } else {
        Err(format!("{name} must be between {lo} and {hi}, got {v}"))
    }
}

/// Validates the options.
///
/// # Errors
/// The first option out of its physical range ([`OPTION_RANGES`]), by name.
pub fn validate_options(o: &PlanOptions) -> Result<(), String> {
    for (name, v) in [
        ("cartesian_step_m", o.cartesian_step_m),
        ("max_joint_jump_rad", o.max_joint_jump_rad),
        ("approach_time_s", o.approach_time_s),
        ("collision_resolution_rad", o.collision_resolution_rad),
        ("roll_step_deg", o.roll_step_deg),
        ("lift_height_m", o.lift_height_m),
        ("width_margin_m", o.width_margin_m),
        ("table_padding_m", o.table_padding_m),
        ("insert_table_padding_m", o.insert_table_padding_m),
        ("object_padding_m", o.object_padding_m),
        ("approach_target_padding_m", o.approach_target_padding_m),
        ("insert_target_padding_m", o.insert_target_padding_m),
        ("joint_tolerance_rad", o.joint_tolerance_rad),
        ("min_lift_axis_angle_deg", o.min_lift_axis_angle_deg),
        ("velocity_scaling", o.velocity_scaling),
        ("acceleration_scaling", o.acceleration_scaling),
        ("rim_depth_m", o.rim_depth_m),
        ("tip_past_rim_m", o.tip_past_rim_m),
        ("max_tilt_deg", o.max_tilt_deg),
        ("tilt_step_deg", o.tilt_step_deg),
        ("azimuth_step_deg", o.azimuth_step_deg),
        ("search_time_s", o.search_time_s),
    ] {
        in_range(name, v)?;
    }
    if o.ik_solutions == 0 || o.ik_solutions > 32 || o.ik_seeds > 256 {
        return Err(format!(
            "ik_solutions must be between 1 and 32 and ik_seeds at most 256, got {} and {}",
            o.ik_solutions, o.ik_seeds
        ));
    }
    if let Some(a) = o.approach_distance_m {
        in_range("approach_distance_m", a)?;
    }
    if let Some(a) = &o.acceleration_limits {
        for &v in a {
            in_range("acceleration_limits", v)?;
        }
    }
    if o.max_holes == 0 || o.max_holes > MAX_HOLES {
        return Err(format!(
            "max_holes must be between 1 and {MAX_HOLES}, got {}",
            o.max_holes
        ));
    }
    if o.roll_samples_each_side > MAX_ROLL_SAMPLES_EACH_SIDE {
        return Err(format!(
            "roll_samples_each_side must be at most {MAX_ROLL_SAMPLES_EACH_SIDE}, got {}",
            o.roll_samples_each_side
        ));
    }
    Ok(())
}

fn v3(a: [Real; 3]) -> Vec3 {
    Vec3::new(a[0], a[1], a[2])
}

/// Tool orientation with z along `n` and the tool axis `long_in_tool` (x or y) along the part
/// of `long` perpendicular to `n`, turned by `roll` about `n`.
fn tool_rotation(n: &Vec3, long: &Vec3, long_is_y: bool, roll: Real) -> UnitQuaternion<Real> {
    let mut l = long - n * n.dot(long);
    if l.norm() < 1e-6 {
        l = crate::geometry::any_perpendicular(n);
    }
    let l = l.normalize();
    let l = UnitQuaternion::from_axis_angle(&nalgebra::Unit::new_normalize(*n), roll) * l;
    let (x, y) = if long_is_y {
        (l.cross(n), l)
    } else {
        (l, n.cross(&l))
    };
    UnitQuaternion::from_rotation_matrix(&Rotation3::from_basis_unchecked(&[x, y, *n]))
}

/// Checks one Cartesian step (previous joints, next joints): what collides, if anything.
type StepCheck<'a> = dyn FnMut(&[Real], &[Real]) -> Result<(), String> + 'a;

/// Straight-line Cartesian path at constant orientation from the pose of `q0` (tool frame) to
/// `target` position, in steps of at most `step_m`, each by IK from the previous solution.
/// Returns the joint path (starting at q0) and the fraction achieved.
fn cartesian(
    arm: &ArmSetup,
    q0: &[Real],
    rot: &UnitQuaternion<Real>,
    from: &Vec3,
    to: &Vec3,
    opts: &PlanOptions,
    valid: &mut StepCheck,
) -> (Vec<Vec<Real>>, Real, String) {
    let dist = (to - from).norm();
    let steps = ((dist / opts.cartesian_step_m).ceil() as usize).max(1);
    let mut path = vec![q0.to_vec()];
    let ik_opts = IkOptions {
        timeout_s: 0.02,
        tool: arm.tool,
        max_restarts: 0,
        iterations_per_attempt: 100,
        ..Default::default()
    };
    for k in 1..=steps {
        let t = k as Real / steps as Real;
        let p = from + (to - from) * t;
        let target = Iso3::from_parts(nalgebra::Translation3::from(p), *rot);
        let prev = path.last().expect("path starts with q0").clone();
        let done = (k - 1) as Real / steps as Real;
        let sol = match ik::solve(&arm.kin, &target, &prev, &ik_opts) {
            Ok(s) => s,
            Err(e) => return (path, done, format!("IK failed at {:.0} %: {e}", 100.0 * t)),
        };
        let jump = sol
            .q
            .iter()
            .zip(&prev)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, Real::max);
        if jump > opts.max_joint_jump_rad {
            return (
                path,
                done,
                format!(
                    "joint jump of {jump:.3} rad at {:.0} % (limit {} rad)",
                    100.0 * t,
                    opts.max_joint_jump_rad
                ),
            );
        }
        if let Err(what) = valid(&prev, &sol.q) {
            return (
                path,
                done,
                format!("collision at {:.0} %: {what}", 100.0 * t),
            );
        }
        path.push(sol.q);
    }
    (path, 1.0, String::new())
}

/// What the plan aims at, base frame: a detected hole, or (for evaluation) a true one.
#[derive(Debug, Clone, Serialize)]
pub struct Goal {
    pub id: usize,
    /// Reaching point p_l, metres.
    pub reaching_point: [Real; 3],
    /// Hole axis n_r (either sign; equation 1 picks it).
    pub normal: [Real; 3],
    /// Unit long axis of the hole.
    pub long_axis: [Real; 3],
    /// Inscribed circle diameter and extent along the long axis, metres.
    pub width_m: Real,
    pub length_m: Real,
    /// Depth of the rim's material along the axis, metres, when measured.
    pub depth_m: Option<Real>,
    /// Points around the opening, in order (the detected contour, or the true outline),
    /// metres; empty where only the ellipse of `width_m` x `length_m` is known.
    #[serde(skip)]
    pub outline_m: Vec<[Real; 3]>,
}

/// Whether the passable cross-section (w x l) grown by `margin_m` on every side fits the hole,
/// modelled as the ellipse of its long extent and its width (inscribed circle): the hole must
/// be at least w + 2 margin wide, and the grown rectangle, long sides along the long axis (the
/// roll aligns them), must lie inside the ellipse: (l/L)^2 + (w/W)^2 <= 1. For a round hole this
/// is "the diagonal fits the diameter"; for a half-disc it is exact.
///
/// # Errors
/// Why not, with the numbers.
pub fn cross_section_fits(goal: &Goal, cross: &CrossSection, margin_m: Real) -> Result<(), String> {
    let w = cross.width_m + 2.0 * margin_m;
    let l = cross.length_m + 2.0 * margin_m;
    let big_w = goal.width_m;
    let big_l = goal.length_m.max(big_w);
    if big_w < w {
        return Err(format!(
            "{:.1} mm wide, narrower than {:.1} mm ({:.1} mm + {:.1} mm on each side)",
            big_w * 1e3,
            w * 1e3,
            cross.width_m * 1e3,
            margin_m * 1e3
        ));
    }
    let fill = (l / big_l).powi(2) + (w / big_w).powi(2);
    if fill <= 1.0 {
        return Ok(());
    }
    Err(format!(
        "the {:.1} x {:.1} mm cross-section ({:.1} x {:.1} mm + {:.1} mm on each side) does not fit inside the {:.1} x {:.1} mm opening taken as an ellipse: its corners reach {:.2} of the ellipse's radius",
        w * 1e3,
        l * 1e3,
        cross.width_m * 1e3,
        cross.length_m * 1e3,
        margin_m * 1e3,
        big_w * 1e3,
        big_l * 1e3,
        fill.sqrt()
    ))
}

/// One insertion line and roll the search may try: the direction u (from the robot's side
/// through the hole), its tilt from the hole's axis and azimuth about it, the roll, and the
/// cone's clearance for the cross-section along it.
#[derive(Debug, Clone, Copy)]
struct Candidate {
    u: Vec3,
    /// Entered from the side opposite to equation 1's.
    flipped: bool,
    tilt_deg: Real,
    azimuth_deg: Real,
    roll_offset_deg: Real,
    roll_rad: Real,
    long_is_y: bool,
    /// Extra margin per side beyond `width_margin_m` with which the section passes, metres.
    clearance_m: Real,
    cost: Real,
}

/// What the goal search did (reported with the plan and in failures).
#[derive(Debug, Clone, Copy, Default, Serialize)]
pub struct SearchStats {
    /// Candidate directions x rolls in the cone, and how many were tried.
    pub candidates: usize,
    pub tried: usize,
    /// IK solves run, and the collision-free pre-insertion solutions they gave.
    pub ik_solves: usize,
    pub ik_free_solutions: usize,
    pub unreachable: usize,
    pub in_collision: usize,
    pub insertion_blocked: usize,
    pub lift_blocked: usize,
}

/// A fully evaluated candidate: joints at p_w, the insertion and lift paths.
struct RollPlan {
    candidate: Candidate,
    rot: UnitQuaternion<Real>,
    p_w: Vec3,
    /// Where the tool point stops: on the line, with the fingertip `tip_past_rim_m` beyond the
    /// rim's far face.
    p_e: Vec3,
    lift_dir: Option<Vec3>,
    q_w: Vec<Real>,
    insert: Vec<Vec<Real>>,
    lift: Option<Vec<Vec<Real>>>,
}

/// Depth of the hole's rim along its axis: the measured one, else `rim_depth_m`.
fn hole_depth_m(hole: &Goal, opts: &PlanOptions) -> Real {
    hole.depth_m
        .map_or(opts.rim_depth_m, |d| d.max(MIN_MEASURED_RIM_DEPTH_M))
}

/// A measured rim depth is taken as at least this (metres): about three pixels of a Kinect at
/// 1 m, below which the band's width is not resolved.
const MIN_MEASURED_RIM_DEPTH_M: Real = 0.006;

/// The cone's candidates, cheapest first. Directions: the axis, then tilts of
/// `tilt_step_deg` up to `max_tilt_deg` at azimuths every `azimuth_step_deg`, on equation 1's
/// side and (with `both_sides`) the other; rolls as before (the wide side along the hole's
/// long axis, `roll_samples_each_side` offsets of `roll_step_deg` each way, and each turned by
/// 180 degrees). A candidate is kept when the cross-section grown by `width_margin_m` passes
/// the rim along it. Cost (lower first): tilt / 10 deg + |roll offset| / 60 deg + 4 for the
/// other side - extra clearance / 2 mm (capped at 5 mm).
fn insertion_candidates(
    hole: &Goal,
    n_eq1: &Vec3,
    section_in_tool: &[Real; 4],
    opts: &PlanOptions,
) -> Vec<Candidate> {
    let b = *section_in_tool;
    let long_is_y = (b[3] - b[2]) >= (b[1] - b[0]);
    let long = v3(hole.long_axis);
    let mut offsets = vec![0.0];
    for k in 1..=opts.roll_samples_each_side {
        let d = k as Real * opts.roll_step_deg;
        offsets.push(d);
        offsets.push(-d);
    }
    let offsets: Vec<Real> = offsets
        .iter()
        .copied()
        .chain(offsets.iter().map(|o| o + 180.0))
        .collect();
    let mut out = Vec::new();
    let sides: &[bool] = if opts.both_sides {
        &[false, true]
    } else {
        &[false]
    };
    for &flipped in sides {
        let axis = if flipped { -n_eq1 } else { *n_eq1 };
        let mut opening = cone::Opening {
            axis,
            long_axis: long,
            length_m: hole.length_m.max(hole.width_m),
            width_m: hole.width_m,
            depth_m: hole_depth_m(hole, opts),
            outline: Vec::new(),
        };
        let p_l = v3(hole.reaching_point);
        let outline: Vec<Vec3> = hole.outline_m.iter().map(|p| v3(*p) - p_l).collect();
        opening.set_outline(&outline);
        let n_tilts = (opts.max_tilt_deg / opts.tilt_step_deg).floor() as usize;
        for it in 0..=n_tilts {
            let tilt_deg = it as Real * opts.tilt_step_deg;
            let azimuths: Vec<Real> = if it == 0 {
                vec![0.0]
            } else {
                let n_az = (360.0_f64 / opts.azimuth_step_deg).round().max(1.0) as usize;
                (0..n_az)
                    .map(|k| k as Real * 360.0 / n_az as Real)
                    .collect()
            };
            for az in azimuths {
                let u = opening.direction(tilt_deg.to_radians(), az.to_radians());
                for &off in &offsets {
                    let roll_rad = off.to_radians();
                    let (x, y) = cone::tool_axes(&u, &long, long_is_y, roll_rad);
                    let section = cone::Section { x, y, bounds_m: b };
                    let Some(clear) = opening.clearance(&u, &section, opts.width_margin_m + 0.005)
                    else {
                        continue;
                    };
                    if clear < opts.width_margin_m {
                        continue;
                    }
                    let extra = clear - opts.width_margin_m;
                    let roll_from_aligned = {
                        let r = off.rem_euclid(180.0);
                        r.min(180.0 - r)
                    };
                    let cost = tilt_deg / 10.0
                        + roll_from_aligned / 60.0
                        + if flipped { 4.0 } else { 0.0 }
                        - extra.min(0.005) * 1e3 / 2.0;
                    out.push(Candidate {
                        u,
                        flipped,
                        tilt_deg,
                        azimuth_deg: az,
                        roll_offset_deg: off,
                        roll_rad,
                        long_is_y,
                        clearance_m: clear,
                        cost,
                    });
                }
            }
        }
    }
    out.sort_by(|x, y| x.cost.total_cmp(&y.cost));
    out
}

/// The IK search from the current joints for a pre-insertion pose: 10 restarts within 5 ms.
fn first_ik_options(arm: &ArmSetup, seed: u64) -> IkOptions {
    IkOptions {
        timeout_s: 0.005,
        tool: arm.tool,
        max_restarts: 10,
        rng_seed: seed,
        ..Default::default()
    }
}

/// Collision-free IK solutions of the pre-insertion pose: first from the current state (with
/// restarts); when that one collides, more from random seeds across the joint box (other
/// branches and other elbow positions of the seven-joint arm's self-motion), up to
/// `ik_solutions` free ones from `ik_seeds` seeds. Ranked by limit margin and closeness to the
/// current state. Empty when the pose has no solution at all.
fn free_ik(
    ctx: &Search<'_>,
    full: &dyn Fn(&[Real]) -> Vec<Real>,
    env: &Environment,
    target: &Iso3,
    q0: &[Real],
    stats: &mut SearchStats,
    collision_example: &mut String,
) -> Vec<Vec<Real>> {
    let Search {
        planner,
        arm,
        opts,
        wider,
        ..
    } = *ctx;
    let (cm, model) = (&*planner.collision, &*planner.model);
    use rand::{Rng, SeedableRng};
    let first_opts = first_ik_options(arm, opts.seed);
    stats.ik_solves += 1;
    let first = ik::solve(&arm.kin, target, q0, &first_opts);
    if first.is_err() && !wider {
        stats.unreachable += 1;
        return Vec::new();
    }
    let mut free: Vec<Vec<Real>> = Vec::new();
    let mut seen: Vec<Vec<Real>> = Vec::new();
    let mut consider = |q: Vec<Real>, stats: &mut SearchStats, free: &mut Vec<Vec<Real>>| {
        if seen
            .iter()
            .any(|s| s.iter().zip(&q).all(|(a, b)| (a - b).abs() < 0.05))
        {
            return;
        }
        seen.push(q.clone());
        let fq = full(&q);
        let self_hits = cm.self_collisions(model, &fq);
        let env_hits = cm.environment_collisions(model, &fq, &arm.links, env);
        if self_hits.is_empty() && env_hits.is_empty() {
            stats.ik_free_solutions += 1;
            free.push(q);
        } else {
            stats.in_collision += 1;
            if collision_example.is_empty() {
                let mut names: Vec<String> =
                    self_hits.iter().map(|(a, b)| format!("{a}-{b}")).collect();
                names.extend(env_hits.iter().map(|l| format!("{l}-environment")));
                *collision_example = names.join(", ");
            }
        }
    };
    let first_failed = first.is_err();
    if let Ok(first) = first {
        consider(first.q, stats, &mut free);
    }
    if free.is_empty() {
        // The wider search (the second pass over the cone) takes four times the seeds, other
        // ones, and goes on when the solve from the current state failed.
        let (salt, seeds) = if wider {
            (0x71de_5eed, (4 * opts.ik_seeds).clamp(16, 256))
        } else {
            (0x5eed_1c0de, opts.ik_seeds)
        };
        let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(opts.seed ^ salt);
        let seed_opts = IkOptions {
            timeout_s: 0.003,
            max_restarts: 1,
            ..first_opts
        };
        for k in 0..seeds {
            if free.len() >= opts.ik_solutions {
                break;
            }
            let seed: Vec<Real> = arm
                .kin
                .limits
                .iter()
                .map(|l| rng.random_range(l.lower..=l.upper))
                .collect();
            stats.ik_solves += 1;
            let o = IkOptions {
                rng_seed: opts.seed.wrapping_add(k as u64 + 1) ^ if wider { salt } else { 0 },
                ..seed_opts
            };
            if let Ok(s) = ik::solve(&arm.kin, target, &seed, &o) {
                consider(s.q, stats, &mut free);
            }
        }
    }
    if first_failed && seen.is_empty() {
        stats.unreachable += 1;
    }
    let dist = |q: &Vec<Real>| {
        q.iter()
            .zip(q0)
            .map(|(a, b)| (a - b) * (a - b))
            .sum::<Real>()
            .sqrt()
    };
    free.sort_by(|x, y| {
        let cx = dist(x) - 2.0 * limit_margin(&arm.kin, x);
        let cy = dist(y) - 2.0 * limit_margin(&arm.kin, y);
        cx.total_cmp(&cy)
    });
    free
}

/// The hooking lift's direction: up, with the part along the hole's axis removed, so the
/// finger rises against the upper rim (the paper's lift); when the finger is tilted so that
/// this would also draw it back out along its own axis, that part is removed too (the lift is
/// then perpendicular to the finger). `None` when nothing of "up" is left.
fn lift_direction(u: &Vec3, axis: &Vec3) -> Option<Vec3> {
    let up = Vec3::z();
    let mut d = up - axis * axis.dot(&up);
    if d.norm() < 1e-6 {
        return None;
    }
    d = d.normalize();
    if d.dot(u) < 0.0 {
        d -= u * d.dot(u);
        if d.norm() < 1e-6 {
            return None;
        }
        d = d.normalize();
    }
    Some(d)
}

fn limit_margin(kin: &Kinematics, q: &[Real]) -> Real {
    q.iter()
        .zip(&kin.limits)
        .map(|(v, l)| ((v - l.lower).min(l.upper - v) / (l.upper - l.lower)).max(0.0))
        .fold(Real::MAX, Real::min)
}

/// Whether the job was cancelled (the client went away or its deadline passed).
fn is_cancelled(cancel: Option<&AtomicBool>) -> bool {
    cancel.is_some_and(|c| c.load(std::sync::atomic::Ordering::Relaxed))
}

/// The obstacles of each segment.
pub struct Envs {
    pub approach: Environment,
    pub insert: Environment,
    pub lift: Environment,
}

/// One arm's search for one pass: the planner, the arm, the options, whether this is the
/// wider pass (more IK seeds and solutions per candidate), and the cancel flag.
#[derive(Clone, Copy)]
struct Search<'a> {
    planner: &'a Planner,
    arm: &'a ArmSetup,
    opts: &'a PlanOptions,
    wider: bool,
    cancel: Option<&'a AtomicBool>,
}

/// Plans one hole with one arm.
fn plan_one(
    ctx: &Search<'_>,
    hole: &Goal,
    envs: &Envs,
    q_full: &[Real],
    clamped: &[Clamped],
    lines: &mut Vec<TriedLine>,
) -> Result<Plan, (FailureCode, String)> {
    let Search {
        planner,
        arm,
        opts,
        wider,
        cancel,
    } = *ctx;
    let t_start = Instant::now();
    let model = &*planner.model;
    let cm = &*planner.collision;
    let mut timings = PlanTimings::default();
    let q0: Vec<Real> = arm.joint_index.iter().map(|&j| q_full[j]).collect();
    let p_h = (arm.kin.tip_pose_unchecked(&q0) * arm.tool)
        .translation
        .vector;
    let p_l = v3(hole.reaching_point);
    let n_r = v3(hole.normal).normalize();
    // Equation 1: the side the hand is on enters first; the other side is searched after.
    let n_eq1 = if (p_l - p_h).dot(&n_r) >= 0.0 {
        n_r
    } else {
        -n_r
    };
    let a = opts
        .approach_distance_m
        .unwrap_or(arm.finger_length_m + 0.05);
    let up = Vec3::z();
    let axis_from_vertical = n_r.dot(&up).abs().min(1.0).acos().to_degrees();
    let lift_wanted = axis_from_vertical >= opts.min_lift_axis_angle_deg;
    if !lift_wanted && opts.require_lift {
        return Err((
            FailureCode::HoleTooVertical,
            format!(
                "hole axis is {axis_from_vertical:.1} deg from vertical (a lift needs at least {} deg)",
                opts.min_lift_axis_angle_deg
            ),
        ));
    }
    let full = |q_arm: &[Real]| -> Vec<Real> {
        let mut q = q_full.to_vec();
        for (k, &j) in arm.joint_index.iter().enumerate() {
            q[j] = q_arm[k];
        }
        q
    };
    // The start must be free.
    let start_full = full(&q0);
    let self_hits = cm.self_collisions(model, &start_full);
    let env_hits = cm.environment_collisions(model, &start_full, &arm.links, &envs.approach);
    if !self_hits.is_empty() || !env_hits.is_empty() {
        let mut names: Vec<String> = self_hits.iter().map(|(a, b)| format!("{a}-{b}")).collect();
        names.extend(env_hits.iter().map(|l| format!("{l}-environment")));
        return Err((
            FailureCode::StartInCollision,
            format!(
                "the {} arm's current state is in collision: {}",
                arm.name,
                names.join(", ")
            ),
        ));
    }
    // The admissible directions (the cone) and rolls, ranked by cost.
    // The cone is taken by the section centred on the line; the tool point is offset so.
    let b = arm.section_in_tool;
    let section_centre = [0.5 * (b[0] + b[1]), 0.5 * (b[2] + b[3])];
    let centred = [
        b[0] - section_centre[0],
        b[1] - section_centre[0],
        b[2] - section_centre[1],
        b[3] - section_centre[1],
    ];
    let candidates = insertion_candidates(hole, &n_eq1, &centred, opts);
    if candidates.is_empty() {
        let why = cross_section_fits(hole, &arm.cross, opts.width_margin_m)
            .err()
            .unwrap_or_else(|| "the cross-section passes at no roll".into());
        return Err((
            FailureCode::HoleTooNarrow,
            format!(
                "hole {}: {why} for the {} arm's {}, and no direction tilted up to {} deg passes the rim ({:.0} mm deep)",
                hole.id,
                arm.name,
                match arm.cross.inserted {
                    Inserted::Pair => "closed fingers",
                    Inserted::OneFinger => "open finger",
                },
                opts.max_tilt_deg,
                hole_depth_m(hole, opts) * 1e3
            ),
        ));
    }
    // The finger need not bury its whole length: the tool point stops where the fingertip is
    // `tip_past_rim_m` beyond the rim's far face (never past the reaching point), so a
    // tilted finger does not reach down into the table behind a low hole.
    let tip_beyond_tool = arm.finger_length_m - gripper::DEFAULT_TOOL_DISTANCE_M;
    let insert_past_centre =
        (0.5 * hole_depth_m(hole, opts) + opts.tip_past_rim_m - tip_beyond_tool).min(0.0);
    let deadline = t_start + std::time::Duration::from_secs_f64(opts.search_time_s);
    let mut search = SearchStats {
        candidates: candidates.len(),
        ..Default::default()
    };
    let mut collision_example = String::new();
    let mut best_partial: Option<(Real, String, FailureCode)> = None;
    let mut chosen: Option<RollPlan> = None;
    let mut hopeless: Vec<(bool, i64, i64)> = Vec::new();
    let mut unreachable_of: std::collections::HashMap<(bool, i64, i64), usize> =
        std::collections::HashMap::new();
    let mut blocked_of: std::collections::HashMap<(bool, i64, i64), usize> =
        std::collections::HashMap::new();
    let mut budget_spent = false;
    // The quick pass drops a direction whose first rolls are unreachable or blocked; the
    // wider pass (`plan_goals` runs it when no arm planned in the quick one) tries every
    // candidate with the wider IK search and more of its solutions.
    for c in &candidates {
        if is_cancelled(cancel) {
            return Err((
                FailureCode::Cancelled,
                "cancelled during the goal search".into(),
            ));
        }
        if Instant::now() >= deadline {
            budget_spent = true;
            break;
        }
        let dir_key = (
            c.flipped,
            c.tilt_deg.round() as i64,
            c.azimuth_deg.round() as i64,
        );
        if !wider && hopeless.contains(&dir_key) {
            continue;
        }
        search.tried += 1;
        let rot = tool_rotation(&c.u, &v3(hole.long_axis), c.long_is_y, c.roll_rad);
        // The section's centre (not the tool point) travels along the line through p_l.
        let centre_off = rot * Vec3::new(section_centre[0], section_centre[1], 0.0);
        let p_w = p_l - c.u * a - centre_off;
        let p_e = p_l + c.u * insert_past_centre - centre_off;
        let target_w = Iso3::from_parts(nalgebra::Translation3::from(p_w), rot);
        let in_collision_before = search.in_collision;
        let mut record = |outcome: LineOutcome, fraction: Option<Real>, q: Option<&[Real]>| {
            if !opts.record_lines {
                return;
            }
            let arm_base = q
                .and_then(|q| arm.kin.link_poses(q).ok())
                .map(|poses| {
                    poses
                        .iter()
                        .map(|p| [p.translation.x, p.translation.y, p.translation.z])
                        .chain(std::iter::once([p_w.x, p_w.y, p_w.z]))
                        .collect()
                })
                .unwrap_or_default();
            lines.push(TriedLine {
                tilt_deg: c.tilt_deg,
                azimuth_deg: c.azimuth_deg,
                roll_offset_deg: c.roll_offset_deg,
                entered_from_far_side: c.flipped,
                pre_insertion_base: [p_w.x, p_w.y, p_w.z],
                insertion_end_base: [p_e.x, p_e.y, p_e.z],
                outcome,
                fraction,
                arm_base,
            });
        };
        let sols = free_ik(
            ctx,
            &full,
            &envs.approach,
            &target_w,
            &q0,
            &mut search,
            &mut collision_example,
        );
        if sols.is_empty() {
            if search.in_collision > in_collision_before {
                record(LineOutcome::InCollision, None, None);
            } else {
                record(LineOutcome::Unreachable, None, None);
            }
            let k = unreachable_of.entry(dir_key).or_default();
            *k += 1;
            // A direction whose first rolls all fail is not tried at its other rolls.
            if *k >= 3 {
                hopeless.push(dir_key);
            }
            continue;
        }
        let lift_dir = lift_wanted.then(|| lift_direction(&c.u, &n_r)).flatten();
        for q_w in sols.iter().take(if wider { 4 } else { 2 }) {
            let mut valid_insert = |a: &[Real], b: &[Real]| {
                cm.segment_free(model, &full(a), &full(b), 0.01, &arm.links, &envs.insert)
                    .map_err(|e| e.1.join(", "))
            };
            let (insert, frac, why) =
                cartesian(arm, q_w, &rot, &p_w, &p_e, opts, &mut valid_insert);
            if frac < 1.0 {
                record(LineOutcome::InsertionBlocked, Some(frac), Some(q_w));
                search.insertion_blocked += 1;
                let k = blocked_of.entry(dir_key).or_default();
                *k += 1;
                if *k >= 3 {
                    hopeless.push(dir_key);
                }
                if best_partial.as_ref().is_none_or(|b| frac > b.0) {
                    best_partial = Some((frac, why, FailureCode::InsertionBlocked));
                }
                continue;
            }
            let lift = match lift_dir {
                None => None,
                Some(d) => {
                    let q_l = insert.last().expect("insertion has points").clone();
                    let mut valid_lift = |a: &[Real], b: &[Real]| {
                        cm.segment_free(model, &full(a), &full(b), 0.01, &arm.links, &envs.lift)
                            .map_err(|e| e.1.join(", "))
                    };
                    let to = p_e + d * opts.lift_height_m;
                    let (lp, lf, lwhy) =
                        cartesian(arm, &q_l, &rot, &p_e, &to, opts, &mut valid_lift);
                    if lf < 1.0 {
                        record(LineOutcome::LiftBlocked, Some(lf), Some(q_w));
                        search.lift_blocked += 1;
                        if best_partial
                            .as_ref()
                            .is_none_or(|b| b.2 == FailureCode::InsertionBlocked)
                        {
                            best_partial = Some((
                                lf,
                                format!("lift blocked at {:.0} %: {lwhy}", 100.0 * lf),
                                FailureCode::LiftBlocked,
                            ));
                        }
                        continue;
                    }
                    Some(lp)
                }
            };
            record(LineOutcome::Planned, None, Some(q_w));
            chosen = Some(RollPlan {
                candidate: *c,
                rot,
                p_w,
                p_e,
                lift_dir,
                q_w: q_w.clone(),
                insert,
                lift,
            });
            break;
        }
        if chosen.is_some() {
            break;
        }
    }
    timings.goals_ms = t_start.elapsed().as_secs_f64() * 1e3;
    timings.insertion_ms = 0.0;
    let Some(roll) = chosen else {
        let summary = format!(
            "{} of {} candidate directions x rolls tried in {:.0} ms{}: {} IK solves, {} pre-insertion poses unreachable, {} in collision{}, {} insertions and {} lifts blocked",
            search.tried,
            search.candidates,
            t_start.elapsed().as_secs_f64() * 1e3,
            if budget_spent {
                format!(" (search_time_s {} spent)", opts.search_time_s)
            } else {
                String::new()
            },
            search.ik_solves,
            search.unreachable,
            search.in_collision,
            if collision_example.is_empty() {
                String::new()
            } else {
                format!(" (e.g. {collision_example})")
            },
            search.insertion_blocked,
            search.lift_blocked,
        );
        return Err(match best_partial {
            Some((frac, why, FailureCode::InsertionBlocked)) => (
                FailureCode::InsertionBlocked,
                format!("insertion blocked at fraction {frac:.2} at best ({why}); {summary}"),
            ),
            Some((_, why, code)) => (code, format!("{why}; {summary}")),
            None => (
                FailureCode::Unreachable,
                format!(
                    "the {} arm reaches no candidate pre-insertion pose {:.3} m out from ({:.3}, {:.3}, {:.3}) m: {summary}",
                    arm.name, a, p_l.x, p_l.y, p_l.z
                ),
            ),
        });
    };
    let (n, p_w, p_e, lift_dir) = (roll.candidate.u, roll.p_w, roll.p_e, roll.lift_dir);
    // Approach: direct if free, else RRT-Connect, then shortcut.
    let t_app = Instant::now();
    let lower: Vec<Real> = arm.kin.limits.iter().map(|l| l.lower).collect();
    let upper: Vec<Real> = arm.kin.limits.iter().map(|l| l.upper).collect();
    let mut checks = 0u64;
    let mut valid = |q: &[Real]| {
        cm.moving_hits(model, &full(q), &arm.links, &envs.approach)
            .is_none()
    };
    let approach: Vec<Vec<Real>> = if rrt::motion_valid(
        &q0,
        &roll.q_w,
        opts.collision_resolution_rad,
        &mut valid,
        &mut checks,
    ) {
        vec![q0.clone(), roll.q_w.clone()]
    } else {
        let ropts = RrtOptions {
            range_rad: 0.2
                * lower
                    .iter()
                    .zip(&upper)
                    .map(|(a, b)| (b - a) * (b - a))
                    .sum::<Real>()
                    .sqrt(),
            resolution_rad: opts.collision_resolution_rad,
            seed: opts.seed,
            timeout_s: opts.approach_time_s,
            shortcut_attempts: 100,
        };
        match rrt::plan(&q0, &roll.q_w, &lower, &upper, &ropts, &mut valid, cancel) {
            Ok(r) => {
                checks += r.search_checks + r.smooth_checks;
                r.path
            }
            Err((RrtFailure::Cancelled, _)) => {
                return Err((
                    FailureCode::Cancelled,
                    "cancelled during the approach".into(),
                ));
            }
            Err((f, c)) => {
                return Err((
                    FailureCode::ApproachNotFound,
                    format!(
                        "no collision-free approach for the {} arm within {} s ({f}, {c} checks)",
                        arm.name, opts.approach_time_s
                    ),
                ));
            }
        }
    };
    timings.approach_ms = t_app.elapsed().as_secs_f64() * 1e3;
    // Time parameterisation: each approach edge rest to rest, insertion and lift run through.
    let t_time = Instant::now();
    let mut runs: Vec<Vec<Vec<Real>>> = approach.windows(2).map(|w| w.to_vec()).collect();
    let n_approach_runs = runs.len();
    runs.push(roll.insert.clone());
    if let Some(l) = &roll.lift {
        runs.push(l.clone());
    }
    let limits = Limits {
        velocity: arm.velocity.clone(),
        acceleration: arm.acceleration.clone(),
        velocity_scaling: opts.velocity_scaling,
        acceleration_scaling: opts.acceleration_scaling,
    };
    let (points, starts) = timing::parameterize(&runs, &limits, 0.1);
    timings.timing_ms = t_time.elapsed().as_secs_f64() * 1e3;
    // Segment ranges: the approach ends where the insertion's run starts.
    let insert_first = starts[n_approach_runs].saturating_sub(1);
    let approach_last = insert_first;
    let (insert_last, lift_range) = if roll.lift.is_some() {
        let lift_first = starts[n_approach_runs + 1].saturating_sub(1);
        (lift_first, Some((lift_first, points.len() - 1)))
    } else {
        (points.len() - 1, None)
    };
    let target_l = Iso3::from_parts(nalgebra::Translation3::from(p_e), roll.rot);
    let target_w = Iso3::from_parts(nalgebra::Translation3::from(p_w), roll.rot);
    let mut segs = vec![
        CheckSegment {
            name: "approach",
            first: 0,
            last: approach_last,
            env: &envs.approach,
            tool_target: Some(target_w),
        },
        CheckSegment {
            name: "insert",
            first: insert_first,
            last: insert_last,
            env: &envs.insert,
            tool_target: Some(target_l),
        },
    ];
    if let (Some((f, l)), Some(d)) = (lift_range, lift_dir) {
        segs.push(CheckSegment {
            name: "lift",
            first: f,
            last: l,
            env: &envs.lift,
            tool_target: Some(Iso3::from_parts(
                nalgebra::Translation3::from(p_e + d * opts.lift_height_m),
                roll.rot,
            )),
        });
    }
    let t_check = Instant::now();
    let arm_check = CheckArm {
        model,
        collision: cm,
        kin: &arm.kin,
        tool: arm.tool,
        joint_index: &arm.joint_index,
        base_q: q_full,
        links: &arm.links,
        velocity_limits: &arm.velocity,
        acceleration_limits: &arm.acceleration,
    };
    let report = check(&arm_check, &q0, &points, &segs);
    timings.check_ms = t_check.elapsed().as_secs_f64() * 1e3;
    if !report.passed {
        return Err((
            FailureCode::CheckFailed,
            format!("the plan failed its check: {}", report.failures()),
        ));
    }
    // Clearance along the insertion.
    let mut min_clear = Real::MAX;
    for q in &roll.insert {
        if let Some((d, _)) =
            cm.min_environment_distance(model, &full(q), &arm.finger_links, &envs.insert)
        {
            min_clear = min_clear.min(d);
        }
    }
    let segments: Vec<SegmentInfo> = segs
        .iter()
        .map(|s| SegmentInfo {
            name: s.name,
            first_point: s.first,
            last_point: s.last,
            tool_pose_end: PoseJson::from(
                &(arm.kin.tip_pose_unchecked(&points[s.last].positions) * arm.tool),
            ),
        })
        .collect();
    let duration_s = points.last().map_or(0.0, |p| p.time_from_start_s);
    let max_open = gripper::max_opening_m(model, &arm.name).unwrap_or(1.0);
    timings.total_ms = t_start.elapsed().as_secs_f64() * 1e3;
    Ok(Plan {
        arm: arm.name.clone(),
        hole: PlannedHole {
            id: hole.id,
            reaching_point_base: [p_l.x, p_l.y, p_l.z],
            insertion_end_base: [p_e.x, p_e.y, p_e.z],
            normal_base: {
                let side = if roll.candidate.flipped { -n_eq1 } else { n_eq1 };
                [side.x, side.y, side.z]
            },
            waypoint_base: [p_w.x, p_w.y, p_w.z],
            width_m: hole.width_m,
            roll_offset_deg: roll.candidate.roll_offset_deg,
            direction_base: [n.x, n.y, n.z],
            tilt_deg: roll.candidate.tilt_deg,
            azimuth_deg: roll.candidate.azimuth_deg,
            entered_from_far_side: roll.candidate.flipped,
            clearance_m: roll.candidate.clearance_m,
            rim_depth_m: hole_depth_m(hole, opts),
            search,
        },
        gripper: GripperCommand {
            arm: arm.name.clone(),
            opening_m: arm.opening_m,
            position_percent: 100.0 * arm.opening_m / max_open,
            inserted: arm.cross.inserted,
        },
        trajectory: JointTrajectory {
            header: Header {
                frame_id: "base".into(),
            },
            joint_names: arm.kin.joint_names.clone(),
            points,
        },
        segments,
        insertion: InsertionReport {
            fraction_achieved: 1.0,
            min_clearance_m: min_clear,
            steps: roll.insert.len() - 1,
        },
        lift_skipped: lift_dir.is_none().then(|| {
            format!(
                "hole axis {axis_from_vertical:.1} deg from vertical (< {} deg): cannot be hooked by a lift",
                opts.min_lift_axis_angle_deg
            )
        }),
        check: report,
        clamped: clamped.to_vec(),
        duration_s,
        approach_waypoints: approach.len(),
        approach_checks: checks,
        timings_ms: timings,
    })
}

/// Plans towards goals in order, each with its obstacles, with the chosen arm or both; the
/// first goal that gives a plan wins. (The evaluation calls this with true holes too.)
///
/// # Errors
/// [`PlanFailure`] with the code of the last failure and every attempt.
pub fn plan_goals(
    planner: &Planner,
    targets: &[(Goal, Envs)],
    state: &RobotState,
    opts: &PlanOptions,
    cancel: Option<&AtomicBool>,
) -> Result<PlanOutcome, PlanFailure> {
    let fail = |code, message: String, attempts: Vec<Attempt>| PlanFailure {
        code,
        message,
        attempts,
    };
    validate_options(opts).map_err(|m| fail(FailureCode::InvalidOptions, m, vec![]))?;
    let model = &*planner.model;
    let arms: Vec<&str> = match opts.arm {
        ArmChoice::Left => vec!["left"],
        ArmChoice::Right => vec!["right"],
        ArmChoice::Auto => vec!["left", "right"],
    };
    // Per arm, the openings to try in order: `auto` is closed fingers first, then one finger.
    let openings: &[bool] = match opts.opening {
        Opening::Closed => &[false],
        Opening::OneFinger => &[true],
        Opening::Auto => &[false, true],
    };
    let mut setups: Vec<Vec<ArmSetup>> = Vec::new();
    for a in &arms {
        let mut per_arm = Vec::new();
        for &one in openings {
            per_arm.push(
                arm_setup(model, a, one, opts)
                    .map_err(|m| fail(FailureCode::InvalidOptions, m, vec![]))?,
            );
        }
        setups.push(per_arm);
    }
    // Every planned arm's joints are required; the others take what the state gives.
    let required: Vec<String> = setups
        .iter()
        .flat_map(|s| s[0].kin.joint_names.clone())
        .collect();
    let (q_full, clamped) = full_joint_vector(model, state, &required, opts.joint_tolerance_rad)
        .map_err(|e: StateError| fail(FailureCode::InvalidRobotState, e.to_string(), vec![]))?;
    if targets.is_empty() {
        return Err(fail(
            FailureCode::NoHole,
            "no hole to plan for".into(),
            vec![],
        ));
    }
    let mut attempts = Vec::new();
    let mut last = (FailureCode::NoHole, String::new());
    for (hole, envs) in targets {
        // The quick search first for every arm; only when no arm planned, the wider one.
        for wider in [false, true] {
            // Each arm on its own thread (two cores plan both arms in the time of the slower),
            // its openings in order: closed fingers first under `auto`, one finger if they fail.
            let per_arm: Vec<Vec<(Attempt, Option<Plan>)>> = std::thread::scope(|scope| {
                let handles: Vec<_> = setups
                    .iter()
                    .map(|arm_setups| {
                        let mut q_arm = q_full.clone();
                        let clamped = &clamped;
                        scope.spawn(move || {
                            let mut out = Vec::new();
                            for s in arm_setups {
                                // Fingers at the insertion opening.
                                if let Ok(fv) =
                                    gripper::finger_joint_values(model, &s.name, s.opening_m)
                                {
                                    for (j, v) in fv {
                                        q_arm[j] = v;
                                    }
                                }
                                let mut lines = Vec::new();
                                let ctx = Search {
                                    planner,
                                    arm: s,
                                    opts,
                                    wider,
                                    cancel,
                                };
                                match plan_one(&ctx, hole, envs, &q_arm, clamped, &mut lines) {
                                    Ok(p) => {
                                        let a = Attempt {
                                            hole_id: hole.id,
                                            arm: s.name.clone(),
                                            code: None,
                                            message: format!(
                                                "planned with {}: {:.2} s, tilt {:.0} deg",
                                                match s.cross.inserted {
                                                    Inserted::Pair => "closed fingers",
                                                    Inserted::OneFinger => "one finger",
                                                },
                                                p.duration_s,
                                                p.hole.tilt_deg
                                            ),
                                            lines,
                                        };
                                        out.push((a, Some(p)));
                                        break;
                                    }
                                    Err((code, message)) => {
                                        let stop = code == FailureCode::Cancelled;
                                        out.push((
                                            Attempt {
                                                hole_id: hole.id,
                                                arm: s.name.clone(),
                                                code: Some(code),
                                                message,
                                                lines,
                                            },
                                            None,
                                        ));
                                        if stop {
                                            break;
                                        }
                                    }
                                }
                            }
                            out
                        })
                    })
                    .collect();
                handles
                    .into_iter()
                    .map(|h| h.join().unwrap_or_default())
                    .collect()
            });
            let mut plans = Vec::new();
            for (a, p) in per_arm.into_iter().flatten() {
                if a.code == Some(FailureCode::Cancelled) {
                    let m = a.message.clone();
                    attempts.push(a);
                    return Err(fail(FailureCode::Cancelled, m, attempts));
                }
                if let Some(code) = a.code {
                    last = (
                        code,
                        format!("hole {}, {} arm: {}", hole.id, a.arm, a.message),
                    );
                }
                attempts.push(a);
                if let Some(p) = p {
                    plans.push(p);
                }
            }
            if !plans.is_empty() {
                plans.sort_by(|a, b| a.duration_s.total_cmp(&b.duration_s));
                let best = plans.remove(0);
                let arm_reason = match (opts.arm, plans.first()) {
                    (ArmChoice::Auto, Some(other)) => format!(
                        "both arms planned; the {} arm's plan is shorter ({:.2} s against {:.2} s)",
                        best.arm, best.duration_s, other.duration_s
                    ),
                    (ArmChoice::Auto, None) => format!(
                        "only the {} arm planned (the other: {})",
                        best.arm,
                        attempts
                            .iter()
                            .rev()
                            .find(|a| a.hole_id == hole.id && a.code.is_some())
                            .map_or("not tried".to_string(), |a| a.message.clone())
                    ),
                    _ => format!("the {} arm was requested", best.arm),
                };
                return Ok(PlanOutcome {
                    plan: best,
                    alternatives: plans,
                    attempts,
                    arm_reason,
                });
            }
        }
    }
    Err(fail(last.0, last.1, attempts))
}

// The tests plan on the synthetic demo scene (the harness feature).
#[cfg(all(test, feature = "harness"))]
mod tests {
    use super::*;
    use crate::perception::cloud::PointCloud;
    use crate::perception::detect::{DetectOptions, Detection, Viewpoint, detect};
    use crate::pipeline::{PlanInput, plan};
    use crate::planning::check::CheckReport;
    use std::sync::OnceLock;

    struct Fixture {
        planner: Planner,
        cloud: PointCloud,
        det: Detection,
        camera: Iso3,
    }

    fn fixture() -> &'static Fixture {
        static F: OnceLock<Fixture> = OnceLock::new();
        F.get_or_init(|| {
            let scene = crate::synth::scene::demo_scene();
            let camera = scene.camera();
            let cloud = scene.render(1);
            let det = detect(
                &cloud,
                &DetectOptions::default(),
                &Viewpoint::from_camera(camera),
            )
            .unwrap();
            let planner = Planner::new(Arc::new(crate::robot::urdf::baxter().unwrap()));
            Fixture {
                planner,
                cloud,
                det,
                camera,
            }
        })
    }

    #[test]
    fn a_pose_whose_first_ik_solution_collides_gets_a_free_one() {
        // Right-arm hand poses across the body, in front of the torso: the solution nearest
        // the untucked start often puts the elbow into the torso; the seeded search must find
        // a free one for such a pose.
        let f = fixture();
        let model = &*f.planner.model;
        let cm = &*f.planner.collision;
        let opts = PlanOptions::default();
        let arm = arm_setup(model, "right", false, &opts).unwrap();
        let state = RobotState::baxter_untucked();
        let (q_full, _) = full_joint_vector(model, &state, &arm.kin.joint_names, 0.01).unwrap();
        let q0: Vec<Real> = arm.joint_index.iter().map(|&j| q_full[j]).collect();
        let full = |q_arm: &[Real]| -> Vec<Real> {
            let mut q = q_full.clone();
            for (k, &j) in arm.joint_index.iter().enumerate() {
                q[j] = q_arm[k];
            }
            q
        };
        let env = Environment::default();
        let wide_opts = PlanOptions {
            ik_seeds: 64,
            ..opts.clone()
        };
        let mut found = 0;
        'poses: for x in [0.45, 0.55, 0.65] {
            for y in [0.0, 0.1, 0.2] {
                for z in [-0.1, 0.05, 0.2] {
                    for roll in [0.0f64, 90.0, 180.0, 270.0] {
                        let rot = tool_rotation(&Vec3::x(), &Vec3::z(), true, roll.to_radians());
                        let target = Iso3::from_parts(nalgebra::Translation3::new(x, y, z), rot);
                        let first_opts = first_ik_options(&arm, opts.seed);
                        let Ok(first) = ik::solve(&arm.kin, &target, &q0, &first_opts) else {
                            continue;
                        };
                        if cm.self_collisions(model, &full(&first.q)).is_empty() {
                            continue;
                        }
                        let mut stats = SearchStats::default();
                        let mut example = String::new();
                        let ctx = Search {
                            planner: &f.planner,
                            arm: &arm,
                            opts: &wide_opts,
                            wider: false,
                            cancel: None,
                        };
                        let free =
                            free_ik(&ctx, &full, &env, &target, &q0, &mut stats, &mut example);
                        if let Some(q) = free.first() {
                            assert!(cm.self_collisions(model, &full(q)).is_empty());
                            let tip = arm.kin.tip_pose_unchecked(q) * arm.tool;
                            assert!(
                                (tip.translation.vector - target.translation.vector).norm() < 1e-4
                            );
                            assert!(tip.rotation.angle_to(&target.rotation) < 1e-3);
                            assert!(stats.in_collision >= 1, "{stats:?}");
                            found += 1;
                            if found >= 2 {
                                break 'poses;
                            }
                        }
                    }
                }
            }
        }
        assert!(
            found >= 1,
            "no pose whose first solution collides got a free one"
        );
    }

    fn demo_plan(opts: &PlanOptions) -> Result<PlanOutcome, PlanFailure> {
        let f = fixture();
        let state = RobotState::baxter_untucked();
        plan(
            &f.planner,
            &PlanInput {
                detection: &f.det,
                cloud: &f.cloud,
                base_from_camera: f.camera,
                state: &state,
            },
            opts,
            None,
        )
    }

    /// Re-checks a plan's trajectory after `mutate`.
    fn recheck(
        p: &Plan,
        mutate: impl Fn(&mut Vec<crate::planning::trajectory::TrajectoryPoint>),
        env_box: Option<(Iso3, [Real; 3])>,
        shift_goal_m: Real,
    ) -> CheckReport {
        let f = fixture();
        let opts = PlanOptions::default();
        let arm = arm_setup(
            &f.planner.model,
            &p.arm,
            p.gripper.inserted == Inserted::OneFinger,
            &opts,
        )
        .unwrap();
        let state = RobotState::baxter_untucked();
        let (mut q_full, _) =
            full_joint_vector(&f.planner.model, &state, &arm.kin.joint_names, 0.01).unwrap();
        for (j, v) in gripper::finger_joint_values(&f.planner.model, &p.arm, 0.0).unwrap() {
            q_full[j] = v;
        }
        let mut env = Environment::default();
        if let Some((pose, size)) = env_box {
            env.add_box(pose, size, 0.0);
        }
        let mut pts = p.trajectory.points.clone();
        let start = pts[0].positions.clone();
        mutate(&mut pts);
        let last = pts.len() - 1;
        let end = arm
            .kin
            .tip_pose_unchecked(&p.trajectory.points[last].positions)
            * arm.tool;
        let target = Iso3::translation(shift_goal_m, 0.0, 0.0) * end;
        let segs = [CheckSegment {
            name: "all",
            first: 0,
            last,
            env: &env,
            tool_target: Some(target),
        }];
        let ca = CheckArm {
            model: &f.planner.model,
            collision: &f.planner.collision,
            kin: &arm.kin,
            tool: arm.tool,
            joint_index: &arm.joint_index,
            base_q: &q_full,
            links: &arm.links,
            velocity_limits: &arm.velocity,
            acceleration_limits: &arm.acceleration,
        };
        check(&ca, &start, &pts, &segs)
    }

    fn failed(r: &CheckReport) -> Vec<&'static str> {
        r.items
            .iter()
            .filter(|i| !i.passed)
            .map(|i| i.name)
            .collect()
    }

    #[test]
    fn demo_plan_is_checked_labelled_and_deterministic() {
        let o = demo_plan(&PlanOptions::default()).unwrap();
        let p = &o.plan;
        assert!(p.check.passed, "{}", p.check.failures());
        let names: Vec<&str> = p.segments.iter().map(|s| s.name).collect();
        assert_eq!(names, ["approach", "insert", "lift"]);
        assert_eq!(
            p.trajectory.joint_names,
            ["s0", "s1", "e0", "e1", "w0", "w1", "w2"].map(|j| format!("{}_{j}", p.arm))
        );
        // Segments join end to end over every point.
        assert_eq!(p.segments[0].first_point, 0);
        for w in p.segments.windows(2) {
            assert_eq!(w[0].last_point, w[1].first_point);
        }
        assert_eq!(
            p.segments.last().unwrap().last_point,
            p.trajectory.points.len() - 1
        );
        // The lift pulls up across the hole's axis (or, where that would draw the finger back
        // out, perpendicular to the finger), never back along the finger.
        let lift = &p.segments[2];
        let ins = &p.segments[1];
        let a = Vec3::from(ins.tool_pose_end.translation_m);
        let b = Vec3::from(lift.tool_pose_end.translation_m);
        let n = Vec3::from(p.hole.normal_base);
        let u = Vec3::from(p.hole.direction_base);
        let d = b - a;
        assert!(d.z > 0.05, "{d}");
        assert!(d.dot(&u) > -1e-3, "{d} against the finger {u}");
        assert!(d.dot(&n).abs() < 1e-3 || d.dot(&u).abs() < 1e-3, "{d}");
        // Same seed, same plan.
        let o2 = demo_plan(&PlanOptions::default()).unwrap();
        let q = |o: &PlanOutcome| -> Vec<Vec<Real>> {
            o.plan
                .trajectory
                .points
                .iter()
                .map(|p| p.positions.clone())
                .collect()
        };
        assert_eq!(q(&o), q(&o2));
        // The untouched trajectory passes the re-check too.
        let r = recheck(p, |_| {}, None, 0.0);
        assert!(r.passed, "{}", r.failures());
    }

    #[test]
    fn checker_catches_each_violation() {
        let o = demo_plan(&PlanOptions::default()).unwrap();
        let p = &o.plan;
        let mid = p.trajectory.points.len() / 2;
        let r = recheck(p, |pts| pts[mid].positions[3] = 3.5, None, 0.0);
        assert!(failed(&r).contains(&"joint_limits"), "{:?}", failed(&r));
        let r = recheck(p, |pts| pts[mid].velocities[0] = 5.0, None, 0.0);
        assert!(failed(&r).contains(&"velocity_limits"), "{:?}", failed(&r));
        let r = recheck(p, |pts| pts[mid].accelerations[6] = 9.0, None, 0.0);
        assert!(
            failed(&r).contains(&"acceleration_limits"),
            "{:?}",
            failed(&r)
        );
        let r = recheck(p, |pts| pts[mid].positions[0] += 0.05, None, 0.0);
        assert!(failed(&r).contains(&"continuity"), "{:?}", failed(&r));
        let r = recheck(
            p,
            |pts| {
                let t = pts[mid].time_from_start_s;
                pts[mid + 1].time_from_start_s = t;
            },
            None,
            0.0,
        );
        assert!(failed(&r).contains(&"time_increases"), "{:?}", failed(&r));
        let r = recheck(p, |pts| pts[0].positions[1] += 0.01, None, 0.0);
        assert!(
            failed(&r).contains(&"starts_at_current_state"),
            "{:?}",
            failed(&r)
        );
        let r = recheck(
            p,
            |pts| pts.last_mut().unwrap().velocities[2] = 0.1,
            None,
            0.0,
        );
        assert!(
            failed(&r).contains(&"starts_and_ends_at_rest"),
            "{:?}",
            failed(&r)
        );
        // A box where the tool ends.
        let end = Vec3::from(p.segments[2].tool_pose_end.translation_m);
        let r = recheck(
            p,
            |_| {},
            Some((Iso3::translation(end.x, end.y, end.z), [0.1, 0.1, 0.1])),
            0.0,
        );
        assert!(failed(&r).contains(&"collision_free"), "{:?}", failed(&r));
        let r = recheck(p, |_| {}, None, 0.003);
        assert_eq!(failed(&r), ["goal_pose"]);
    }

    #[test]
    fn refusals_carry_codes_and_numbers() {
        // Every hole too narrow for a 5 cm margin.
        let e = demo_plan(&PlanOptions {
            width_margin_m: 0.05,
            ..Default::default()
        })
        .unwrap_err();
        assert_eq!(e.code, FailureCode::HoleTooNarrow);
        assert!(e.message.contains("mm"), "{}", e.message);
        assert!(e.attempts.len() >= 2);
        // A bad robot state.
        let f = fixture();
        let state = RobotState::parse("left_s0=0.0").unwrap();
        let e = plan(
            &f.planner,
            &PlanInput {
                detection: &f.det,
                cloud: &f.cloud,
                base_from_camera: f.camera,
                state: &state,
            },
            &PlanOptions::default(),
            None,
        )
        .unwrap_err();
        assert_eq!(e.code, FailureCode::InvalidRobotState);
        assert!(e.message.contains("left_s1"), "{}", e.message);
        // Bad options.
        let e = demo_plan(&PlanOptions {
            velocity_scaling: 0.0,
            ..Default::default()
        })
        .unwrap_err();
        assert_eq!(e.code, FailureCode::InvalidOptions);
        // Values that pass a plain positivity check but would make planning unbounded.
        let with = |f: &dyn Fn(&mut PlanOptions)| {
            let mut o = PlanOptions::default();
            f(&mut o);
            o
        };
        for (o, name) in [
            (with(&|o| o.velocity_scaling = 1e-300), "velocity_scaling"),
            (
                with(&|o| o.acceleration_scaling = 1e-5),
                "acceleration_scaling",
            ),
            (
                with(&|o| o.insert_target_padding_m = 100.0),
                "insert_target_padding_m",
            ),
            (with(&|o| o.approach_time_s = 1e308), "approach_time_s"),
            (
                with(&|o| o.roll_samples_each_side = 1_000_000),
                "roll_samples_each_side",
            ),
        ] {
            let e = validate_options(&o).unwrap_err();
            assert!(e.contains(name), "{e}");
        }
        assert!(validate_options(&PlanOptions::default()).is_ok());
        // Too vertical to lift when a lift is required.
        let e = demo_plan(&PlanOptions {
            min_lift_axis_angle_deg: 89.0,
            require_lift: true,
            ..Default::default()
        })
        .unwrap_err();
        assert!(
            e.attempts
                .iter()
                .any(|a| a.hole_id == 0 && a.code == Some(FailureCode::HoleTooVertical)),
            "{:?}",
            e.attempts
        );
        // Without the requirement, the plan ends after the insertion and says why.
        let o = demo_plan(&PlanOptions {
            min_lift_axis_angle_deg: 89.0,
            ..Default::default()
        })
        .unwrap();
        assert!(o.plan.lift_skipped.is_some());
        assert_eq!(o.plan.segments.len(), 2);
    }

    #[test]
    fn recorded_lines_say_what_became_of_each_candidate() {
        // Off by default: nothing recorded.
        let o = demo_plan(&PlanOptions::default()).unwrap();
        assert!(o.attempts.iter().all(|a| a.lines.is_empty()));
        // With the target grown by 10 cm, no insertion gets through: every line tried is
        // recorded with what stopped it, the blocked ones with their fraction and the arm.
        let e = demo_plan(&PlanOptions {
            insert_target_padding_m: 0.1,
            record_lines: true,
            ..Default::default()
        })
        .unwrap_err();
        let lines: Vec<&TriedLine> = e.attempts.iter().flat_map(|a| &a.lines).collect();
        assert!(!lines.is_empty(), "{}", e.message);
        assert!(lines.iter().all(|l| l.outcome != LineOutcome::Planned));
        let blocked: Vec<&&TriedLine> = lines
            .iter()
            .filter(|l| l.outcome == LineOutcome::InsertionBlocked)
            .collect();
        assert!(!blocked.is_empty(), "{}", e.message);
        for l in blocked {
            assert!(l.fraction.is_some_and(|f| (0.0..1.0).contains(&f)));
            assert_eq!(l.arm_base.last(), Some(&l.pre_insertion_base));
        }
        // The planned demo records its chosen line, with the arm at its pre-insertion pose
        // ending at the line's start.
        let o = demo_plan(&PlanOptions {
            record_lines: true,
            ..Default::default()
        })
        .unwrap();
        let planned: Vec<&TriedLine> = o
            .attempts
            .iter()
            .filter(|a| a.arm == o.plan.arm)
            .flat_map(|a| &a.lines)
            .filter(|l| l.outcome == LineOutcome::Planned)
            .collect();
        assert_eq!(planned.len(), 1);
        let l = planned[0];
        assert_eq!(l.arm_base.last(), Some(&l.pre_insertion_base));
        assert!((l.tilt_deg - o.plan.hole.tilt_deg).abs() < 1e-9);
    }
}
