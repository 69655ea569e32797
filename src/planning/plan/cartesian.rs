//! The straight Cartesian motions of a plan (the insertion and the lift): constant
//! orientation, small steps, each solved by IK from the previous one and checked.

use nalgebra::UnitQuaternion;

use crate::geometry::{Iso3, Real, Vec3};
use crate::planning::plan::{ArmSetup, PlanOptions};
use crate::robot::ik::{self, IkOptions};

/// Checks one Cartesian step (previous joints, next joints): what collides, if anything.
pub(super) type StepCheck<'a> = dyn FnMut(&[Real], &[Real]) -> Result<(), String> + 'a;

/// Straight-line Cartesian path at constant orientation from the pose of `q0` (tool frame) to
/// `target` position, in steps of at most `step_m`, each by IK from the previous solution.
/// Returns the joint path (starting at q0) and the fraction achieved.
pub(super) fn cartesian(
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
