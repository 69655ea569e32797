//! The Cartesian motions of a plan (the insertion and the lift): a tool pose path (a straight
//! line at constant orientation, or the lift's line with the finger turning tip up), small
//! steps, each solved by IK from the previous one and checked.

use nalgebra::UnitQuaternion;

use crate::geometry::{Iso3, Real, Vec3};
use crate::planning::plan::{ArmSetup, PlanOptions};
use crate::robot::ik::{self, IkOptions};

/// Checks one Cartesian step (previous joints, next joints): what collides, if anything.
pub(super) type StepCheck<'a> = dyn FnMut(&[Real], &[Real]) -> Result<(), Vec<String>> + 'a;

/// Why a straight motion stopped short, at `at_percent` of its length.
#[derive(Debug, thiserror::Error)]
pub enum StraightStop {
    #[error("IK failed at {at_percent:.0} %: {error}")]
    Ik {
        at_percent: Real,
        error: crate::robot::error::RobotError,
    },
    #[error("joint jump of {jump_rad:.3} rad at {at_percent:.0} % (limit {limit_rad} rad)")]
    JointJump {
        jump_rad: Real,
        at_percent: Real,
        limit_rad: Real,
    },
    /// The step's contacts: link pairs, or links against the environment.
    #[error("collision at {at_percent:.0} %: {}", .contacts.join(", "))]
    Collision {
        at_percent: Real,
        contacts: Vec<String>,
    },
}

/// Straight-line Cartesian path at constant orientation from the pose of `q0` (tool frame) to
/// `target` position, in steps of at most `step_m`, each by IK from the previous solution.
/// Returns the joint path (starting at q0), the fraction achieved, and why it stopped short.
pub(super) fn cartesian(
    arm: &ArmSetup,
    q0: &[Real],
    rot: &UnitQuaternion<Real>,
    from: &Vec3,
    to: &Vec3,
    opts: &PlanOptions,
    valid: &mut StepCheck,
) -> (Vec<Vec<Real>>, Real, Option<StraightStop>) {
    let dist = (to - from).norm();
    let steps = ((dist / opts.cartesian_step_m).ceil() as usize).max(1);
    let pose_at =
        |t: Real| Iso3::from_parts(nalgebra::Translation3::from(from + (to - from) * t), *rot);
    tool_path(arm, q0, steps, &pose_at, opts, valid)
}

/// The tool pose path `pose_at(t)`, t in \[0, 1\], followed from the pose of `q0` in `steps`
/// equal steps of t, each by IK from the previous solution. Returns the joint path (starting
/// at q0), the fraction achieved, and why it stopped short.
pub(super) fn tool_path(
    arm: &ArmSetup,
    q0: &[Real],
    steps: usize,
    pose_at: &dyn Fn(Real) -> Iso3,
    opts: &PlanOptions,
    valid: &mut StepCheck,
) -> (Vec<Vec<Real>>, Real, Option<StraightStop>) {
    let steps = steps.max(1);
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
        let target = pose_at(t);
        let prev = path.last().expect("path starts with q0").clone();
        let done = (k - 1) as Real / steps as Real;
        let sol = match ik::solve(&arm.kin, &target, &prev, &ik_opts) {
            Ok(s) => s,
            Err(error) => {
                let stop = StraightStop::Ik {
                    at_percent: 100.0 * t,
                    error,
                };
                return (path, done, Some(stop));
            }
        };
        let jump = sol
            .q
            .iter()
            .zip(&prev)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, Real::max);
        if jump > opts.max_joint_jump_rad {
            let stop = StraightStop::JointJump {
                jump_rad: jump,
                at_percent: 100.0 * t,
                limit_rad: opts.max_joint_jump_rad,
            };
            return (path, done, Some(stop));
        }
        if let Err(contacts) = valid(&prev, &sol.q) {
            let stop = StraightStop::Collision {
                at_percent: 100.0 * t,
                contacts,
            };
            return (path, done, Some(stop));
        }
        path.push(sol.q);
    }
    (path, 1.0, None)
}
