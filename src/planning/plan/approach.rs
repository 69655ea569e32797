//! The approach: from the arm's current joints to the chosen pre-insertion solution, the
//! straight joint-space motion when it is free, else RRT-Connect with shortcutting, against
//! the approach's obstacles.

use crate::geometry::Real;
use crate::planning::plan::refusal::Refusal;
use crate::planning::plan::{Envs, Search};
use crate::planning::rrt::{self, RrtFailure, RrtOptions};

/// The approach path from `q0` to `q_w` (arm joints; the other joints as in `q_full`), and
/// the collision checks it took.
///
/// # Errors
/// [`Refusal::Cancelled`] or [`Refusal::ApproachNotFound`].
pub(super) fn plan_approach(
    ctx: &Search<'_>,
    envs: &Envs,
    q_full: &[Real],
    q0: &[Real],
    q_w: &[Real],
) -> Result<(Vec<Vec<Real>>, u64), Refusal> {
    let (planner, arm, opts) = (ctx.planner, ctx.arm, ctx.opts);
    let lower: Vec<Real> = arm.kin.limits.iter().map(|l| l.lower).collect();
    let upper: Vec<Real> = arm.kin.limits.iter().map(|l| l.upper).collect();
    let mut checks = 0u64;
    let mut valid = |q: &[Real]| {
        planner
            .collision
            .moving_hits(
                &planner.model,
                &arm.full_joints(q_full, q),
                &arm.links,
                &envs.approach,
            )
            .is_none()
    };
    if rrt::motion_valid(
        q0,
        q_w,
        opts.collision_resolution_rad,
        &mut valid,
        &mut checks,
    ) {
        return Ok((vec![q0.to_vec(), q_w.to_vec()], checks));
    }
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
    match rrt::plan(q0, q_w, &lower, &upper, &ropts, &mut valid, ctx.cancel) {
        Ok(r) => Ok((r.path, checks + r.search_checks + r.smooth_checks)),
        Err((RrtFailure::Cancelled, _)) => Err(Refusal::Cancelled { during: "approach" }),
        Err((failure, c)) => Err(Refusal::ApproachNotFound {
            arm: arm.name.clone(),
            time_s: opts.approach_time_s,
            failure,
            checks: c,
        }),
    }
}
