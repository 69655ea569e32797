//! The plan assembled from the chosen line: the time parameterisation (each approach edge
//! rest to rest, the insertion and the lift run through), the labelled segments, the checker
//! every plan passes, the insertion's clearance, and the plan's report.

use std::time::Instant;

use crate::geometry::{Iso3, PoseJson, Real, Vec3};
use crate::planning::cage;
use crate::planning::check::{CheckArm, CheckSegment, check};
use crate::planning::plan::goal::{Goal, hole_depth_m, v3};
use crate::planning::plan::refusal::Refusal;
use crate::planning::plan::search::{RollPlan, SearchStats};
use crate::planning::plan::{
    Entry, Envs, Grasp, GraspReport, GripperCommand, InsertionReport, Plan, PlanTimings,
    PlannedHole, Search, SegmentInfo,
};
use crate::planning::state::Clamped;
use crate::planning::timing::{self, Limits};
use crate::planning::trajectory::{Header, JointTrajectory, TrajectoryPoint};
use crate::robot::gripper;
use crate::robot::gripper::Inserted;

/// What the search and the approach found, for [`assemble`].
pub(super) struct Found {
    pub(super) roll: RollPlan,
    pub(super) search: SearchStats,
    pub(super) approach: Vec<Vec<Real>>,
    pub(super) approach_checks: u64,
    pub(super) timings: PlanTimings,
    /// When the plan's work began.
    pub(super) t_start: Instant,
}

/// The checked plan of `found`.
///
/// # Errors
/// [`Refusal::CheckFailed`] with the checker's failures.
pub(super) fn assemble(
    ctx: &Search<'_>,
    hole: &Goal,
    envs: &Envs,
    entry: &Entry,
    q_full: &[Real],
    clamped: &[Clamped],
    found: Found,
) -> Result<Plan, Refusal> {
    let (planner, arm, opts) = (ctx.planner, ctx.arm, ctx.opts);
    let (model, cm) = (&*planner.model, &*planner.collision);
    let full = |q: &[Real]| arm.full_joints(q_full, q);
    let Found {
        roll,
        search,
        approach,
        approach_checks: checks,
        mut timings,
        t_start,
    } = found;
    let (n, p_w, p_e, lift_dir) = (roll.candidate.u, roll.p_w, roll.p_e, roll.lift_dir);
    let (p_l, n_eq1) = (entry.p_l, entry.n_eq1);
    let axis_from_vertical = entry.axis_from_vertical_deg;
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
    let (mut points, mut starts) = timing::parameterize(&runs, &limits, 0.1);
    timings.timing_ms = t_time.elapsed().as_secs_f64() * 1e3;
    let grasp = grasp_report(ctx, hole, envs, &roll, opts);
    let close_at = (grasp.done == Grasp::Cage)
        .then(|| hold_for_close(&mut points, &mut starts, n_approach_runs, opts.close_s));
    let segs = check_segments(envs, &roll, &points, &starts, n_approach_runs, close_at);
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
    let report = check(&arm_check, &entry.q0, &points, &segs);
    timings.check_ms = t_check.elapsed().as_secs_f64() * 1e3;
    if !report.passed {
        return Err(Refusal::CheckFailed {
            failures: report.failures(),
        });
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
        grasp,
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
        lift_lowest_pitch_deg: roll.lift_lowest_pitch_deg(),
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

/// A cage waits at the end of the insertion (at rest there) while the gripper closes: the
/// insertion's last point is held for `close_s`, the later points and runs move on by one point
/// and that time. Returns the index of the held point (where the close begins).
fn hold_for_close(
    points: &mut Vec<TrajectoryPoint>,
    starts: &mut [usize],
    n_approach_runs: usize,
    close_s: Real,
) -> usize {
    let at = starts[n_approach_runs + 1] - 1;
    let mut hold = points[at].clone();
    hold.time_from_start_s += close_s;
    for p in &mut points[at + 1..] {
        p.time_from_start_s += close_s;
    }
    points.insert(at + 1, hold);
    for s in &mut starts[n_approach_runs + 1..] {
        *s += 1;
    }
    at
}

/// What follows the insertion: a cage where one finger went through and a lift follows (the
/// gripper closed on the target's points at the insertion's end, certified against the hole's
/// outline), else the hook.
fn grasp_report(
    ctx: &Search<'_>,
    hole: &Goal,
    envs: &Envs,
    roll: &RollPlan,
    opts: &crate::planning::plan::PlanOptions,
) -> GraspReport {
    let (planner, arm) = (ctx.planner, ctx.arm);
    let hook = |why: &str| GraspReport {
        requested: opts.grasp,
        done: Grasp::Hook,
        not_caged_because: (opts.grasp == Grasp::Cage).then(|| why.to_string()),
        close_position_percent: None,
        certificate: None,
    };
    if opts.grasp == Grasp::Hook {
        return hook("");
    }
    if arm.cross.inserted != Inserted::OneFinger {
        return hook("both fingers went through the hole together: closing them cages nothing");
    }
    if roll.lift.is_none() {
        return hook("no lift (the hole's axis is too near vertical)");
    }
    let model = &*planner.model;
    let Ok(gb_in_tip) = gripper::gripper_base_in_tip(model, &arm.name) else {
        return hook("the model has no gripper base");
    };
    let q_end = roll.insert.last().map_or(&roll.q_w, |q| q);
    let base_from_gb = arm.kin.tip_pose_unchecked(q_end) * gb_in_tip;
    let rim: Vec<Vec3> = if hole.outline_m.len() >= 3 {
        hole.outline_m.iter().map(|p| v3(*p)).collect()
    } else {
        cage::ellipse_loop(
            &v3(hole.reaching_point),
            &v3(hole.normal),
            &v3(hole.long_axis),
            hole.width_m,
            hole.length_m.max(hole.width_m),
            48,
        )
    };
    let pair_at = |o: Real| gripper::finger_pair(model, &arm.name, o).ok();
    let cert = cage::certify(
        &pair_at,
        arm.opening_m,
        &base_from_gb,
        envs.insert.points(),
        &rim,
        hole_depth_m(hole, opts),
    );
    match cert {
        Some(c) => GraspReport {
            requested: opts.grasp,
            done: Grasp::Cage,
            not_caged_because: None,
            close_position_percent: Some(0.0),
            certificate: Some(c),
        },
        None => hook("the gripper's fingers could not be placed"),
    }
}

/// The plan's labelled segments for the checker: the approach ends where the insertion's run
/// starts (`starts[n_approach_runs]`), the insertion where the lift's does (or, for a cage,
/// where the gripper's closing begins: `close_at`, one point held for the close); each with its
/// obstacles and the tool pose it must end at.
fn check_segments<'e>(
    envs: &'e Envs,
    roll: &RollPlan,
    points: &[TrajectoryPoint],
    starts: &[usize],
    n_approach_runs: usize,
    close_at: Option<usize>,
) -> Vec<CheckSegment<'e>> {
    let insert_first = starts[n_approach_runs].saturating_sub(1);
    let (insert_last, lift_range) = if roll.lift.is_some() {
        let lift_first = starts[n_approach_runs + 1].saturating_sub(1);
        (
            close_at.unwrap_or(lift_first),
            Some((lift_first, points.len() - 1)),
        )
    } else {
        (points.len() - 1, None)
    };
    let at = |p: Vec3| Some(Iso3::from_parts(nalgebra::Translation3::from(p), roll.rot));
    let mut segs = vec![
        CheckSegment {
            name: "approach",
            first: 0,
            last: insert_first,
            env: &envs.approach,
            tool_target: at(roll.p_w),
        },
        CheckSegment {
            name: "insert",
            first: insert_first,
            last: insert_last,
            env: &envs.insert,
            tool_target: at(roll.p_e),
        },
    ];
    if let Some(c) = close_at {
        segs.push(CheckSegment {
            name: "close",
            first: c,
            last: c + 1,
            env: &envs.lift,
            tool_target: at(roll.p_e),
        });
    }
    if let (Some((f, l)), Some(end)) = (lift_range, roll.lift_end) {
        segs.push(CheckSegment {
            name: "lift",
            first: f,
            last: l,
            env: &envs.lift,
            tool_target: Some(end),
        });
    }
    segs
}
