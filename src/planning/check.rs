//! The checker every plan passes before it is returned (and the one the tests use): joint
//! limits, velocity and acceleration limits, continuity between points, collisions along every
//! interval against its segment's environment, and the tool pose at the end of each segment.
//! A failed check is an error, never a silently bad plan.

use serde::Serialize;

use crate::geometry::{Iso3, Real};
use crate::planning::trajectory::TrajectoryPoint;
use crate::robot::collision::{CollisionModel, Environment};
use crate::robot::fk::Kinematics;
use crate::robot::model::RobotModel;

/// Tolerances of the checker.
pub mod tol {
    use crate::geometry::Real;
    /// Relative slack on velocity and acceleration limits (rounding only).
    pub const LIMIT_REL: Real = 1e-6;
    /// Positions between two points must follow the mean of their velocities times the interval
    /// to within this (rad): a jump or a stale velocity shows here.
    pub const CONTINUITY_RAD: Real = 2e-3;
    /// The velocity change over an interval may exceed the acceleration limit times the interval
    /// by this factor plus [`DV_ABS`] (vertices of a dense path turn the velocity a little).
    pub const DV_REL: Real = 1.1;
    pub const DV_ABS: Real = 2e-3;
    /// Collision checks along an interval at most this far apart (largest joint change, rad).
    pub const COLLISION_STEP_RAD: Real = 0.01;
    /// Final tool pose of each segment.
    pub const GOAL_M: Real = 0.002;
    pub const GOAL_DEG: Real = 1.0;
}

/// One check and its outcome.
#[derive(Debug, Clone, Serialize)]
pub struct CheckItem {
    pub name: &'static str,
    pub passed: bool,
    pub detail: String,
}

/// Every check of a trajectory.
#[derive(Debug, Clone, Serialize)]
pub struct CheckReport {
    pub passed: bool,
    pub items: Vec<CheckItem>,
}

impl CheckReport {
    /// The failed checks, `name: detail`, joined.
    pub fn failures(&self) -> String {
        self.items
            .iter()
            .filter(|i| !i.passed)
            .map(|i| format!("{}: {}", i.name, i.detail))
            .collect::<Vec<_>>()
            .join("; ")
    }
}

/// A segment as the checker sees it: its points, its obstacles, and where the tool must end.
pub struct CheckSegment<'a> {
    pub name: &'static str,
    /// Index range of its points (inclusive).
    pub first: usize,
    pub last: usize,
    pub env: &'a Environment,
    pub tool_target: Option<Iso3>,
}

/// What the checker needs of the arm.
pub struct CheckArm<'a> {
    pub model: &'a RobotModel,
    pub collision: &'a CollisionModel,
    pub kin: &'a Kinematics,
    /// `tip_from_tool`.
    pub tool: Iso3,
    /// Model joint index of each trajectory joint.
    pub joint_index: &'a [usize],
    /// The full model vector the arm's joints are written into (other arm, fingers).
    pub base_q: &'a [Real],
    /// Links checked against the environment.
    pub links: &'a [usize],
    pub velocity_limits: &'a [Real],
    pub acceleration_limits: &'a [Real],
}

/// Checks a trajectory whose first point must be `start` at rest: its shape, its start, time,
/// the limits at every point, the continuity between points, collisions along every segment,
/// and the tool's pose at each segment's end.
pub fn check(
    arm: &CheckArm,
    start: &[Real],
    points: &[TrajectoryPoint],
    segments: &[CheckSegment],
) -> CheckReport {
    let mut items = Vec::new();
    let mut add = |name: &'static str, failure: Option<String>, ok_detail: String| {
        items.push(CheckItem {
            name,
            passed: failure.is_none(),
            detail: failure.unwrap_or(ok_detail),
        });
    };
    let dof = arm.kin.dof();
    if points.is_empty() {
        add(
            "points",
            Some("the trajectory has no points".into()),
            String::new(),
        );
        return CheckReport {
            passed: false,
            items,
        };
    }
    let shape_bad = points.iter().position(|p| {
        p.positions.len() != dof || p.velocities.len() != dof || p.accelerations.len() != dof
    });
    add(
        "shape",
        shape_bad.map(|i| {
            format!("point {i} does not have {dof} positions, velocities and accelerations")
        }),
        format!("{} points of {dof} joints", points.len()),
    );
    if shape_bad.is_some() {
        return CheckReport {
            passed: false,
            items,
        };
    }
    let first = &points[0];
    let start_err = first
        .positions
        .iter()
        .zip(start)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0, Real::max);
    add(
        "starts_at_current_state",
        (start_err > 1e-9 || first.time_from_start_s != 0.0).then(|| {
            format!("first point is {start_err:.2e} rad from the current state or not at t = 0")
        }),
        "first point = current joints at t = 0".into(),
    );
    let at_rest = |p: &TrajectoryPoint| p.velocities.iter().all(|v| v.abs() < 1e-9);
    add(
        "starts_and_ends_at_rest",
        (!at_rest(first) || !at_rest(points.last().unwrap_or(first)))
            .then(|| "first or last point has a non-zero velocity".to_string()),
        "zero velocity at both ends".into(),
    );
    let time_bad = points.windows(2).position(|w| {
        w[1].time_from_start_s.partial_cmp(&w[0].time_from_start_s)
            != Some(std::cmp::Ordering::Greater)
    });
    add(
        "time_increases",
        time_bad.map(|i| format!("time does not increase from point {i} to {}", i + 1)),
        format!(
            "duration {:.3} s",
            points.last().map_or(0.0, |p| p.time_from_start_s)
        ),
    );
    let (limit_fail, vel_fail, acc_fail) = limit_failures(arm, points);
    add(
        "joint_limits",
        limit_fail,
        "every point within the URDF limits".into(),
    );
    add(
        "velocity_limits",
        vel_fail,
        "every point within the URDF velocity limits".into(),
    );
    add(
        "acceleration_limits",
        acc_fail,
        "every point within the acceleration limits".into(),
    );
    let (cont_fail, worst) = continuity_failure(arm, points);
    add(
        "continuity",
        cont_fail,
        format!("largest position/velocity mismatch {worst:.2e} rad"),
    );
    let (col_fail, intervals) = collision_failure(arm, points, segments);
    add(
        "collision_free",
        col_fail,
        format!(
            "{intervals} intervals checked every {} rad",
            tol::COLLISION_STEP_RAD
        ),
    );
    let (goal_fail, goal_detail) = goal_failure(arm, points, segments);
    add("goal_pose", goal_fail, goal_detail);
    let passed = items.iter().all(|i| i.passed);
    CheckReport { passed, items }
}

/// The first point outside the joint limits, over the velocity limits and over the
/// acceleration limits (each `None` where every point is within).
fn limit_failures(
    arm: &CheckArm,
    points: &[TrajectoryPoint],
) -> (Option<String>, Option<String>, Option<String>) {
    let dof = arm.kin.dof();
    let mut limit_fail = None;
    let mut vel_fail = None;
    let mut acc_fail = None;
    for (i, p) in points.iter().enumerate() {
        for j in 0..dof {
            let l = &arm.kin.limits[j];
            let q = p.positions[j];
            if limit_fail.is_none() && (q < l.lower - 1e-9 || q > l.upper + 1e-9 || !q.is_finite())
            {
                limit_fail = Some(format!(
                    "point {i}: {} = {q:.4} outside [{:.4}, {:.4}]",
                    arm.kin.joint_names[j], l.lower, l.upper
                ));
            }
            let vmax = arm.velocity_limits[j] * (1.0 + tol::LIMIT_REL);
            if vel_fail.is_none() && (p.velocities[j].abs() > vmax || !p.velocities[j].is_finite())
            {
                vel_fail = Some(format!(
                    "point {i}: {} at {:.4} rad/s, limit {:.4}",
                    arm.kin.joint_names[j], p.velocities[j], arm.velocity_limits[j]
                ));
            }
            let amax = arm.acceleration_limits[j] * (1.0 + tol::LIMIT_REL);
            if acc_fail.is_none()
                && (p.accelerations[j].abs() > amax || !p.accelerations[j].is_finite())
            {
                acc_fail = Some(format!(
                    "point {i}: {} at {:.4} rad/s^2, limit {:.4}",
                    arm.kin.joint_names[j], p.accelerations[j], arm.acceleration_limits[j]
                ));
            }
        }
    }
    (limit_fail, vel_fail, acc_fail)
}

/// The first pair of consecutive points whose motion its velocities do not explain (or whose
/// velocity jumps, or whose average speed is over the limit), and the largest mismatch.
fn continuity_failure(arm: &CheckArm, points: &[TrajectoryPoint]) -> (Option<String>, Real) {
    let dof = arm.kin.dof();
    let mut cont_fail = None;
    let mut worst: Real = 0.0;
    for (i, w) in points.windows(2).enumerate() {
        let dt = w[1].time_from_start_s - w[0].time_from_start_s;
        if dt <= 0.0 {
            continue;
        }
        for j in 0..dof {
            let dq = w[1].positions[j] - w[0].positions[j];
            let mean_v = 0.5 * (w[0].velocities[j] + w[1].velocities[j]);
            let mismatch = (dq - mean_v * dt).abs();
            worst = worst.max(mismatch);
            let dv = (w[1].velocities[j] - w[0].velocities[j]).abs();
            let dv_max = tol::DV_REL * arm.acceleration_limits[j] * dt + tol::DV_ABS;
            let avg_speed = dq.abs() / dt;
            if cont_fail.is_none() {
                if mismatch > tol::CONTINUITY_RAD {
                    cont_fail = Some(format!(
                        "points {i}-{}: {} moves {dq:.4} rad but its velocities give {:.4}",
                        i + 1,
                        arm.kin.joint_names[j],
                        mean_v * dt
                    ));
                } else if dv > dv_max {
                    cont_fail = Some(format!(
                        "points {i}-{}: {} velocity changes by {dv:.4} rad/s in {dt:.4} s",
                        i + 1,
                        arm.kin.joint_names[j]
                    ));
                } else if avg_speed > arm.velocity_limits[j] * (1.0 + 1e-3) {
                    cont_fail = Some(format!(
                        "points {i}-{}: {} averages {avg_speed:.4} rad/s, limit {:.4}",
                        i + 1,
                        arm.kin.joint_names[j],
                        arm.velocity_limits[j]
                    ));
                }
            }
        }
    }
    (cont_fail, worst)
}

/// The first collision along the segments (each checked against its own obstacles), and the
/// intervals checked.
fn collision_failure(
    arm: &CheckArm,
    points: &[TrajectoryPoint],
    segments: &[CheckSegment],
) -> (Option<String>, usize) {
    let full = |q_arm: &[Real]| -> Vec<Real> {
        let mut q = arm.base_q.to_vec();
        for (k, &j) in arm.joint_index.iter().enumerate() {
            q[j] = q_arm[k];
        }
        q
    };
    let mut col_fail = None;
    let mut intervals = 0;
    for s in segments {
        if s.last >= points.len() || s.first > s.last {
            col_fail.get_or_insert(format!("segment {} has a bad point range", s.name));
            continue;
        }
        if s.first == s.last {
            let q = full(&points[s.first].positions);
            if arm
                .collision
                .moving_hits(arm.model, &q, arm.links, s.env)
                .is_some()
            {
                col_fail.get_or_insert(format!("{}: point {} in collision", s.name, s.first));
            }
        }
        for i in s.first..s.last {
            intervals += 1;
            let (a, b) = (full(&points[i].positions), full(&points[i + 1].positions));
            if let Err((f, links)) = arm.collision.segment_free(
                arm.model,
                &a,
                &b,
                tol::COLLISION_STEP_RAD,
                arm.links,
                s.env,
            ) {
                col_fail.get_or_insert(format!(
                    "{}: points {i}-{} collide at {:.0} % ({})",
                    s.name,
                    i + 1,
                    100.0 * f,
                    links.join(", ")
                ));
                break;
            }
        }
    }
    (col_fail, intervals)
}

/// The first segment whose end is off its tool target, and every segment's distance to it.
fn goal_failure(
    arm: &CheckArm,
    points: &[TrajectoryPoint],
    segments: &[CheckSegment],
) -> (Option<String>, String) {
    let mut goal_fail = None;
    let mut goal_detail = Vec::new();
    for s in segments {
        let Some(target) = s.tool_target else {
            continue;
        };
        let Some(p) = points.get(s.last) else {
            continue;
        };
        let pose = arm.kin.tip_pose_unchecked(&p.positions) * arm.tool;
        let dm = (pose.translation.vector - target.translation.vector).norm();
        let ddeg = pose.rotation.angle_to(&target.rotation).to_degrees();
        goal_detail.push(format!("{}: {:.2} mm, {:.3} deg", s.name, dm * 1e3, ddeg));
        if (dm > tol::GOAL_M || ddeg > tol::GOAL_DEG) && goal_fail.is_none() {
            goal_fail = Some(format!(
                "{} ends {:.2} mm and {:.3} deg from its target (limits {} mm, {} deg)",
                s.name,
                dm * 1e3,
                ddeg,
                tol::GOAL_M * 1e3,
                tol::GOAL_DEG
            ));
        }
    }
    (goal_fail, goal_detail.join("; "))
}
