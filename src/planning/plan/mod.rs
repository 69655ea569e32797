//! The insertion plan (paper section 3.2.3): for the best hole (then the next ones) and an arm
//! (or both), the goal frames p_l, n_hat (sign by the paper's equation 1 from the real hand) and
//! p_w = p_l - a n_hat; the roll about n_hat (wide side of the fingers along the hole's long axis,
//! sampled around it; reachable, collision free, farthest from the joint limits); the approach
//! by RRT-Connect; the straight Cartesian insertion; the hooking lift; time parameterisation; and
//! the checker. Every failure is a typed [`Refusal`] with its numbers, reported under a
//! [`FailureCode`] and its message.

//!
//! The rooms, in the order a plan passes through them:
//! - `goal`: what a plan aims at, and whether a cross-section fits its opening.
//! - `direction`: the cone's candidate lines and rolls, the tool orientation, the lift.
//! - `search`: the goal search: IK solutions of each pre-insertion pose, insertion, lift.
//! - `cartesian`: the straight insertion and lift motions.
//! - `approach`: RRT-Connect to the chosen pre-insertion pose.
//! - `assembly`: time parameterisation, segments, the checker, the plan's report.
//! - `refusal`: why an arm did not plan a hole, typed, with its numbers.

mod approach;
mod assembly;
mod cartesian;
mod direction;
mod goal;
mod refusal;
mod search;

use std::sync::Arc;
use std::sync::atomic::AtomicBool;
use std::time::Instant;

use serde::Serialize;

use crate::geometry::{Iso3, PoseJson, Real, Vec3};
use crate::planning::check::CheckReport;
use crate::planning::state::{Clamped, RobotState, StateError, full_joint_vector};
use crate::planning::timing;
use crate::planning::trajectory::JointTrajectory;
use crate::robot::collision::{
    AllowReason, BAXTER_SRDF, CollisionModel, Environment, srdf_disabled_pairs,
};
use crate::robot::fk::Kinematics;
use crate::robot::gripper::{self, CrossSection, Inserted};
use crate::robot::model::RobotModel;

use approach::plan_approach;
use assembly::{Found, assemble};
pub use cartesian::StraightStop;
use direction::insertion_candidates;
pub use goal::{DoesNotFit, Goal, cross_section_fits};
use goal::{hole_depth_m, v3};
pub use refusal::{Refusal, SearchSummary};
pub use search::SearchStats;
use search::search_goal;

/// Which arm plans.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum ArmChoice {
    Left,
    Right,
    /// Both are tried; the plan of shorter duration is kept.
    #[default]
    Auto,
}

/// The gripper opening during insertion.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Default)]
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

/// What follows the insertion.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum Grasp {
    /// The hooking lift (the paper's).
    #[default]
    Hook,
    /// After a one-finger insertion, close the gripper round the rim, then lift; the plan
    /// carries the caging certificate. A plan whose fingers went through together hooks.
    Cage,
}

/// Which reaching point of the hole.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum ReachingPoint {
    /// Pole of inaccessibility: the point of the hole farthest from its rim.
    #[default]
    Pole,
    /// Centre of the circumscribed cuboid (the paper's choice).
    Cuboid,
}

/// `FromStr` for the option enums, by the names their JSON uses (`-` read as `_`, so the
/// CLI's `one-finger` is `one_finger`); an unknown name is an error that lists the choices.
macro_rules! by_name {
    ($t:ident { $($v:ident => $n:literal),+ $(,)? }) => {
        impl $t {
            /// The names, as the CLI and the JSON spell them.
            pub const NAMES: &'static [&'static str] = &[$($n),+];
        }
        impl std::str::FromStr for $t {
            type Err = String;
            fn from_str(s: &str) -> Result<Self, String> {
                match s.replace('-', "_").as_str() {
                    $($n => Ok($t::$v),)+
                    _ => Err(format!("{s:?} is not one of {}", $t::NAMES.join(", "))),
                }
            }
        }
    };
}
by_name!(ArmChoice { Left => "left", Right => "right", Auto => "auto" });
by_name!(Opening { Closed => "closed", OneFinger => "one_finger", Auto => "auto" });
by_name!(ReachingPoint { Pole => "pole", Cuboid => "cuboid" });
by_name!(Grasp { Hook => "hook", Cage => "cage" });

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
    pub grasp: Grasp,
    /// How long the arm waits at the end of the insertion while the gripper closes (caging),
    /// seconds (Baxter's electric gripper closes its full travel in about half a second).
    pub close_s: Real,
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
    /// The finger's least pitch above the horizontal at the end of the lift, degrees: a finger
    /// pointing lower turns tip up by the difference (at most 45 degrees) about where it
    /// crosses the rim as it lifts, so that what it takes slides towards the palm, not off the
    /// tip; where that turned lift is blocked the lift is straight. 0: always straight.
    pub lift_tip_up_deg: Real,
    /// The finger's steepest downward pitch over the lift, degrees (its entry pitch or its pitch
    /// at the lift's end, whichever is lower). A plan whose finger points lower (where
    /// friction 0.5 lets a hooked ring slide off the tip beyond 26.6 degrees) does not end the
    /// goal search: it goes on, over at most [`DROOP_SEARCH_CANDIDATES`] more candidates
    /// within its budget, for one that stays higher, and keeps the first only when none does;
    /// between arms, a plan that stays higher is preferred to a shorter one that does not.
    /// 90: the first plan found, as before; negative: the finger must point at least that far
    /// up.
    pub max_lift_droop_deg: Real,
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
    /// How far the fingertip goes past the rim's far face at least, metres (the tool point
    /// stops there, at most at the reaching point).
    pub tip_past_rim_m: Real,
    /// How far past the rim's far face the insertion goes on from `tip_past_rim_m` where the
    /// line is free, metres (all but the inserted finger or fingers kept at the approach's
    /// clearance on that part); where it is blocked, it stops one step short of the block. A
    /// deeper finger keeps a ring or handle on it when the object swings or tips on the lift.
    pub tip_past_rim_deep_m: Real,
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
            grasp: Grasp::Hook,
            close_s: 0.6,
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
            lift_tip_up_deg: 20.0,
            max_lift_droop_deg: 20.0,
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
            tip_past_rim_deep_m: 0.07,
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
    /// Planned, but over the lift the finger points down more than
    /// `PlanOptions::max_lift_droop_deg`: kept in case no other candidate plans (then recorded
    /// as `Planned`).
    PlannedLiftDroops,
}

/// The goal search goes on past a plan whose lift droops ([`PlanOptions::max_lift_droop_deg`])
/// for at most this many more candidates.
pub const DROOP_SEARCH_CANDIDATES: usize = 32;

/// The pitch above the horizontal of a tool pose's z axis (the finger's direction), degrees.
fn tool_pitch_deg(tool: &Iso3) -> Real {
    direction::pitch_deg(&(tool.rotation * Vec3::z()))
}

/// Whether a plan's finger points down more than `max_droop_deg` over the lift, from its
/// lowest pitch there.
fn lift_droops(lift_lowest_pitch_deg: Option<Real>, max_droop_deg: Real) -> bool {
    lift_lowest_pitch_deg.is_some_and(|p| p < -max_droop_deg)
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

/// What the plan does after the insertion: the grasp asked for, the one done, and for a cage
/// the gripper's closing command and its certificate.
#[derive(Debug, Clone, Serialize)]
pub struct GraspReport {
    pub requested: Grasp,
    /// `cage` only after a one-finger insertion; otherwise `hook`.
    pub done: Grasp,
    /// Why a requested cage was not done.
    pub not_caged_because: Option<String>,
    /// The command sent at the start of the `close` segment: Baxter's position 0 (close until
    /// the rim stops the fingers).
    pub close_position_percent: Option<Real>,
    pub certificate: Option<crate::planning::cage::CageCertificate>,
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
    pub grasp: GraspReport,
    pub trajectory: JointTrajectory,
    pub segments: Vec<SegmentInfo>,
    pub insertion: InsertionReport,
    /// Why the lift is missing, when it is.
    pub lift_skipped: Option<String>,
    /// The finger's lowest pitch above the horizontal over the lift (as it enters, or at the
    /// lift's end, whichever is lower), degrees (negative: pointing down); `None` without a
    /// lift.
    pub lift_lowest_pitch_deg: Option<Real>,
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
    /// The tool point in the gripper base's frame (where the gripper mounts on the wrist).
    tool_in_gripper_base: Vec3,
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
    /// `links` split into what goes through the hole (both fingers' links closed, the first
    /// finger's open) and the rest, for the deeper part of the insertion.
    inserted_links: Vec<usize>,
    other_links: Vec<usize>,
    finger_length_m: Real,
    velocity: Vec<Real>,
    acceleration: Vec<Real>,
}

impl ArmSetup {
    /// The full joint vector: `q_full` with the arm's joints set to `q_arm`.
    fn full_joints(&self, q_full: &[Real], q_arm: &[Real]) -> Vec<Real> {
        let mut q = q_full.to_vec();
        for (k, &j) in self.joint_index.iter().enumerate() {
            q[j] = q_arm[k];
        }
        q
    }
}

fn arm_setup(
    model: &RobotModel,
    arm: &str,
    one_finger: bool,
    opts: &PlanOptions,
) -> Result<ArmSetup, OptionsError> {
    let e = |source: crate::robot::error::RobotError| OptionsError::Robot {
        arm: arm.to_string(),
        source,
    };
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
            return Err(OptionsError::AccelerationLimits {
                given: a.len(),
                arm: arm.to_string(),
                joints: kin.dof(),
            });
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
    let inserted = gripper::inserted_links(model, arm, cross.inserted).map_err(e)?;
    let (inserted_links, other_links): (Vec<usize>, Vec<usize>) =
        links.iter().partition(|l| inserted.contains(l));
    Ok(ArmSetup {
        name: arm.to_string(),
        finger_length_m: gripper::finger_length_m(model, arm).map_err(e)?,
        kin,
        tool,
        tool_in_gripper_base: t.vector,
        cross,
        section_in_tool,
        opening_m,
        joint_index,
        inserted_links,
        other_links,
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
    ("close_s", 0.0, 5.0),
    ("width_margin_m", 0.0, 0.05),
    ("table_padding_m", 0.0, 0.1),
    ("insert_table_padding_m", 0.0, 0.1),
    ("object_padding_m", 0.0, 0.1),
    ("approach_target_padding_m", 0.0, 0.1),
    ("insert_target_padding_m", 0.0, 0.1),
    ("joint_tolerance_rad", 0.0, 0.2),
    ("approach_distance_m", 0.01, 1.0),
    ("min_lift_axis_angle_deg", 0.0, 90.0),
    ("lift_tip_up_deg", 0.0, 60.0),
    ("max_lift_droop_deg", -90.0, 90.0),
    ("velocity_scaling", 0.01, 1.0),
    ("acceleration_scaling", 0.01, 1.0),
    ("acceleration_limits", 0.01, 100.0),
    ("rim_depth_m", 0.0, 0.1),
    ("tip_past_rim_m", 0.0, 0.5),
    ("tip_past_rim_deep_m", 0.0, 0.5),
    ("max_tilt_deg", 0.0, 80.0),
    ("tilt_step_deg", 1.0, 80.0),
    ("azimuth_step_deg", 5.0, 360.0),
    ("search_time_s", 0.01, 30.0),
];

/// Most rolls sampled on each side of the aligned one, and most holes tried.
pub const MAX_ROLL_SAMPLES_EACH_SIDE: usize = 18;
pub const MAX_HOLES: usize = 16;

/// Checks one option against [`OPTION_RANGES`].
/// A plan option that cannot be used, by name, with the value given.
#[derive(Debug, thiserror::Error)]
pub enum OptionsError {
    #[error("{name} must be between {min} and {max}, got {value}")]
    OutOfRange {
        name: &'static str,
        value: Real,
        min: Real,
        max: Real,
    },
    #[error(
        "ik_solutions must be between 1 and 32 and ik_seeds at most 256, got {ik_solutions} and {ik_seeds}"
    )]
    IkSearch {
        ik_solutions: usize,
        ik_seeds: usize,
    },
    #[error("max_holes must be between 1 and {MAX_HOLES}, got {0}")]
    MaxHoles(usize),
    #[error("roll_samples_each_side must be at most {MAX_ROLL_SAMPLES_EACH_SIDE}, got {0}")]
    RollSamples(usize),
    #[error("acceleration_limits has {given} values, the {arm} arm {joints} joints")]
    AccelerationLimits {
        given: usize,
        arm: String,
        joints: usize,
    },
    /// The robot model lacks what the arm needs (its chain, gripper or fingers).
    #[error("{arm} arm: {source}")]
    Robot {
        arm: String,
        source: crate::robot::error::RobotError,
    },
}

fn in_range(name: &'static str, v: Real) -> Result<(), OptionsError> {
    let &(_, min, max) = OPTION_RANGES
        .iter()
        .find(|r| r.0 == name)
        .expect("every validated option has a range");
    if v.is_finite() && v >= min && v <= max {
        Ok(())
    } else {
        Err(OptionsError::OutOfRange {
            name,
            value: v,
            min,
            max,
        })
    }
}

/// Validates the options.
///
/// # Errors
/// The first option out of its physical range ([`OPTION_RANGES`]), by name.
pub fn validate_options(o: &PlanOptions) -> Result<(), OptionsError> {
    for (name, v) in [
        ("cartesian_step_m", o.cartesian_step_m),
        ("max_joint_jump_rad", o.max_joint_jump_rad),
        ("approach_time_s", o.approach_time_s),
        ("collision_resolution_rad", o.collision_resolution_rad),
        ("roll_step_deg", o.roll_step_deg),
        ("lift_height_m", o.lift_height_m),
        ("close_s", o.close_s),
        ("width_margin_m", o.width_margin_m),
        ("table_padding_m", o.table_padding_m),
        ("insert_table_padding_m", o.insert_table_padding_m),
        ("object_padding_m", o.object_padding_m),
        ("approach_target_padding_m", o.approach_target_padding_m),
        ("insert_target_padding_m", o.insert_target_padding_m),
        ("joint_tolerance_rad", o.joint_tolerance_rad),
        ("min_lift_axis_angle_deg", o.min_lift_axis_angle_deg),
        ("lift_tip_up_deg", o.lift_tip_up_deg),
        ("max_lift_droop_deg", o.max_lift_droop_deg),
        ("velocity_scaling", o.velocity_scaling),
        ("acceleration_scaling", o.acceleration_scaling),
        ("rim_depth_m", o.rim_depth_m),
        ("tip_past_rim_m", o.tip_past_rim_m),
        ("tip_past_rim_deep_m", o.tip_past_rim_deep_m),
        ("max_tilt_deg", o.max_tilt_deg),
        ("tilt_step_deg", o.tilt_step_deg),
        ("azimuth_step_deg", o.azimuth_step_deg),
        ("search_time_s", o.search_time_s),
    ] {
        in_range(name, v)?;
    }
    if o.ik_solutions == 0 || o.ik_solutions > 32 || o.ik_seeds > 256 {
        return Err(OptionsError::IkSearch {
            ik_solutions: o.ik_solutions,
            ik_seeds: o.ik_seeds,
        });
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
        return Err(OptionsError::MaxHoles(o.max_holes));
    }
    if o.roll_samples_each_side > MAX_ROLL_SAMPLES_EACH_SIDE {
        return Err(OptionsError::RollSamples(o.roll_samples_each_side));
    }
    Ok(())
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

/// Where one arm enters one hole, before any line is chosen: the arm's current joints, the
/// reaching point p_l, the hole's axis n_r and equation 1's side of it, the standoff of the
/// pre-insertion pose, where the insertion stops, and whether a lift is wanted.
pub(super) struct Entry {
    /// The arm's joints in the current state.
    pub(super) q0: Vec<Real>,
    pub(super) p_l: Vec3,
    pub(super) n_r: Vec3,
    /// Equation 1: the side the hand is on enters first; the other side is searched after.
    pub(super) n_eq1: Vec3,
    pub(super) long_axis: Vec3,
    /// p_w = p_l - a u: the standoff a of the pre-insertion pose along the line, metres.
    pub(super) standoff_m: Real,
    /// Where the tool point stops past p_l along the line at least, and how far it may go on
    /// where the line is free (at most 0: never past the reaching point), metres.
    pub(super) insert_past_centre_m: Real,
    pub(super) deep_insert_past_centre_m: Real,
    /// The cross-section's centre in the tool frame (x, y), metres: the cone is taken by the
    /// section centred on the line, and the tool point is offset so.
    pub(super) section_centre: [Real; 2],
    pub(super) axis_from_vertical_deg: Real,
    pub(super) lift_wanted: bool,
}

impl Entry {
    /// # Errors
    /// [`Refusal::HoleTooVertical`] when a lift is required and the axis is too near vertical.
    fn new(
        arm: &ArmSetup,
        hole: &Goal,
        q_full: &[Real],
        opts: &PlanOptions,
    ) -> Result<Entry, Refusal> {
        let q0: Vec<Real> = arm.joint_index.iter().map(|&j| q_full[j]).collect();
        let p_h = (arm.kin.tip_pose_unchecked(&q0) * arm.tool)
            .translation
            .vector;
        let p_l = v3(hole.reaching_point);
        let n_r = v3(hole.normal).normalize();
        let n_eq1 = if (p_l - p_h).dot(&n_r) >= 0.0 {
            n_r
        } else {
            -n_r
        };
        let standoff_m = opts
            .approach_distance_m
            .unwrap_or(arm.finger_length_m + 0.05);
        let up = Vec3::z();
        let axis_from_vertical_deg = n_r.dot(&up).abs().min(1.0).acos().to_degrees();
        let lift_wanted = axis_from_vertical_deg >= opts.min_lift_axis_angle_deg;
        if !lift_wanted && opts.require_lift {
            return Err(Refusal::HoleTooVertical {
                axis_from_vertical_deg,
                min_lift_axis_angle_deg: opts.min_lift_axis_angle_deg,
            });
        }
        // The finger need not bury its whole length: the tool point stops where the
        // fingertip is `tip_past_rim_deep_m` beyond the rim's far face where the line is free,
        // and at least `tip_past_rim_m` (never past the reaching point), so a tilted finger
        // does not reach down into the table behind a low hole.
        let tip_beyond_tool = arm.finger_length_m - gripper::DEFAULT_TOOL_DISTANCE_M;
        let past_centre = |tip_past_rim_m: Real| {
            (0.5 * hole_depth_m(hole, opts) + tip_past_rim_m - tip_beyond_tool).min(0.0)
        };
        let insert_past_centre_m = past_centre(opts.tip_past_rim_m);
        let deep_insert_past_centre_m =
            past_centre(opts.tip_past_rim_deep_m).max(insert_past_centre_m);
        let b = arm.section_in_tool;
        Ok(Entry {
            q0,
            p_l,
            n_r,
            n_eq1,
            long_axis: v3(hole.long_axis),
            standoff_m,
            insert_past_centre_m,
            deep_insert_past_centre_m,
            section_centre: [0.5 * (b[0] + b[1]), 0.5 * (b[2] + b[3])],
            axis_from_vertical_deg,
            lift_wanted,
        })
    }
}

/// Plans one hole with one arm: where it enters, the start's check, the goal search over the
/// cone, the approach, and the checked plan.
///
/// # Errors
/// The [`Refusal`] of the first stage that fails.
fn plan_one(
    ctx: &Search<'_>,
    hole: &Goal,
    envs: &Envs,
    q_full: &[Real],
    clamped: &[Clamped],
    lines: &mut Vec<TriedLine>,
) -> Result<Plan, Refusal> {
    let (arm, opts) = (ctx.arm, ctx.opts);
    let t_start = Instant::now();
    let mut timings = PlanTimings::default();
    let entry = Entry::new(arm, hole, q_full, opts)?;
    start_is_free(ctx, envs, q_full, &entry.q0)?;
    // The admissible directions (the cone) and rolls, ranked by cost.
    let b = arm.section_in_tool;
    let c = entry.section_centre;
    let centred = [b[0] - c[0], b[1] - c[0], b[2] - c[1], b[3] - c[1]];
    let candidates = insertion_candidates(hole, &entry.n_eq1, &centred, opts);
    if candidates.is_empty() {
        return Err(Refusal::HoleTooNarrow {
            hole_id: hole.id,
            why: cross_section_fits(hole, &arm.cross, opts.width_margin_m).err(),
            arm: arm.name.clone(),
            inserted: arm.cross.inserted,
            max_tilt_deg: opts.max_tilt_deg,
            rim_depth_m: hole_depth_m(hole, opts),
        });
    }
    let (roll, search) = search_goal(ctx, envs, &entry, q_full, &candidates, t_start, lines)?;
    timings.goals_ms = t_start.elapsed().as_secs_f64() * 1e3;
    timings.insertion_ms = 0.0;
    let t_app = Instant::now();
    let (approach, approach_checks) = plan_approach(ctx, envs, q_full, &entry.q0, &roll.q_w)?;
    timings.approach_ms = t_app.elapsed().as_secs_f64() * 1e3;
    let found = Found {
        roll,
        search,
        approach,
        approach_checks,
        timings,
        t_start,
    };
    assemble(ctx, hole, envs, &entry, q_full, clamped, found)
}

/// The start must be free: the arm's current state against itself and the approach's
/// obstacles.
///
/// # Errors
/// [`Refusal::StartInCollision`] with the contacts.
fn start_is_free(
    ctx: &Search<'_>,
    envs: &Envs,
    q_full: &[Real],
    q0: &[Real],
) -> Result<(), Refusal> {
    let (model, cm, arm) = (&*ctx.planner.model, &*ctx.planner.collision, ctx.arm);
    let start_full = arm.full_joints(q_full, q0);
    let self_hits = cm.self_collisions(model, &start_full);
    let env_hits = cm.environment_collisions(model, &start_full, &arm.links, &envs.approach);
    if self_hits.is_empty() && env_hits.is_empty() {
        return Ok(());
    }
    let mut contacts: Vec<String> = self_hits.iter().map(|(a, b)| format!("{a}-{b}")).collect();
    contacts.extend(env_hits.iter().map(|l| format!("{l}-environment")));
    Err(Refusal::StartInCollision {
        arm: arm.name.clone(),
        contacts,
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
    validate_options(opts).map_err(|m| fail(FailureCode::InvalidOptions, m.to_string(), vec![]))?;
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
                    .map_err(|m| fail(FailureCode::InvalidOptions, m.to_string(), vec![]))?,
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
            // Each arm on its own thread (two cores plan both arms in the time of the slower).
            let per_arm: Vec<Vec<(Attempt, Option<Plan>)>> = std::thread::scope(|scope| {
                let handles: Vec<_> = setups
                    .iter()
                    .map(|arm_setups| {
                        let (q_full, clamped) = (&q_full, &clamped);
                        scope.spawn(move || {
                            let pass = Pass {
                                planner,
                                opts,
                                wider,
                                cancel,
                            };
                            try_openings(&pass, arm_setups, hole, envs, q_full, clamped)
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
                // Certified caged first (a cage asked for), then not drooping, then shorter.
                let rank = |p: &Plan| {
                    let caged = p.grasp.certificate.as_ref().is_some_and(|c| c.caged);
                    (
                        !caged,
                        lift_droops(p.lift_lowest_pitch_deg, opts.max_lift_droop_deg),
                    )
                };
                plans.sort_by(|a, b| {
                    rank(a)
                        .cmp(&rank(b))
                        .then(a.duration_s.total_cmp(&b.duration_s))
                });
                let best = plans.remove(0);
                let arm_reason = match (opts.arm, plans.first()) {
                    (ArmChoice::Auto, Some(other)) if rank(&best).0 != rank(other).0 => format!(
                        "both arms planned; only the {} arm's cage is certified (the other's: {})",
                        best.arm,
                        other
                            .grasp
                            .certificate
                            .as_ref()
                            .map_or("none".to_string(), |c| c.verdict.clone())
                    ),
                    (ArmChoice::Auto, Some(other)) if rank(&best).1 != rank(other).1 => format!(
                        "both arms planned; the {} arm's finger points at most {:.0} deg down over \
                         the lift, the other's {:.0} deg down",
                        best.arm,
                        opts.max_lift_droop_deg,
                        -other.lift_lowest_pitch_deg.unwrap_or(0.0)
                    ),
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

/// The planner, the options, the pass (quick or wider) and the cancel flag of one search over
/// the goals.
#[derive(Clone, Copy)]
struct Pass<'a> {
    planner: &'a Planner,
    opts: &'a PlanOptions,
    wider: bool,
    cancel: Option<&'a AtomicBool>,
}

impl<'a> Pass<'a> {
    /// This pass's search with one arm.
    fn with_arm(&self, arm: &'a ArmSetup) -> Search<'a> {
        Search {
            planner: self.planner,
            arm,
            opts: self.opts,
            wider: self.wider,
            cancel: self.cancel,
        }
    }
}

/// One arm's openings on one goal, in order (closed fingers first under `auto`, one finger if
/// they fail), the fingers set to each opening: every attempt, with its plan where one passed.
fn try_openings(
    pass: &Pass<'_>,
    arm_setups: &[ArmSetup],
    hole: &Goal,
    envs: &Envs,
    q_full: &[Real],
    clamped: &[Clamped],
) -> Vec<(Attempt, Option<Plan>)> {
    let mut q_arm = q_full.to_vec();
    let mut out = Vec::new();
    for s in arm_setups {
        // Fingers at the insertion opening.
        if let Ok(fv) = gripper::finger_joint_values(&pass.planner.model, &s.name, s.opening_m) {
            for (j, v) in fv {
                q_arm[j] = v;
            }
        }
        let mut lines = Vec::new();
        let ctx = pass.with_arm(s);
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
            Err(refusal) => {
                let (code, message) = (refusal.code(), refusal.to_string());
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
}

// The tests plan on the synthetic demo scene (the harness feature).
#[cfg(all(test, feature = "harness"))]
mod tests;
