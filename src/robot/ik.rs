//! Inverse kinematics for a full 6-D pose target (or 5-D, with the roll about a tool axis
//! free): Levenberg-Marquardt damped least squares on the geometric Jacobian, joint limits
//! enforced by clamping every step, and random restarts inside the limits until the time
//! budget runs out. The first attempt starts from the given seed; restarts are seeded, so a
//! solve is deterministic for a given RNG seed (apart from the time budget).

use std::time::Instant;

use nalgebra::{Matrix6, Vector6};
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;
use serde::Serialize;

use crate::geometry::{Iso3, Real, Vec3};
use crate::robot::error::RobotError;
use crate::robot::fk::{Kinematics, MAX_DOF};

/// Options of one solve.
#[derive(Debug, Clone)]
pub struct IkOptions {
    /// Wall-clock budget, seconds (TRAC-IK's default protocol: 5 ms).
    pub timeout_s: Real,
    /// Every component of the error twist (metres, radians) must be below this (1e-5).
    pub tolerance: Real,
    /// `tip_from_tool`: the frame that must reach the target.
    pub tool: Iso3,
    /// When set, rotation about this axis (in the tool frame) is free: only the axis direction
    /// must match the target's.
    pub free_axis_in_tool: Option<Vec3>,
    /// Seed of the restart generator.
    pub rng_seed: u64,
    /// Iterations per attempt before a restart.
    pub iterations_per_attempt: usize,
    /// Which solution to return: the first found, or the best by a criterion among those found
    /// within the time budget (the search then runs for the whole budget).
    pub prefer: Preference,
    /// Stop after this many restarts even if time is left (deterministic searches in tests).
    pub max_restarts: usize,
}

/// Solution preference (as TRAC-IK's Speed / Distance / Manipulation modes).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Preference {
    /// The first solution (fastest).
    #[default]
    First,
    /// The solution closest to the seed (sum of squared joint differences).
    NearSeed,
    /// The solution farthest from the joint limits (largest smallest normalised margin).
    FarFromLimits,
}

impl Default for IkOptions {
    fn default() -> Self {
        IkOptions {
            timeout_s: 0.005,
            tolerance: 1e-5,
            tool: Iso3::identity(),
            free_axis_in_tool: None,
            rng_seed: 1,
            iterations_per_attempt: 60,
            prefer: Preference::First,
            max_restarts: usize::MAX,
        }
    }
}

/// A solution.
#[derive(Debug, Clone, Serialize)]
pub struct IkSolution {
    pub q: Vec<Real>,
    pub iterations: usize,
    pub restarts: usize,
    pub elapsed_us: u64,
    pub residual_m: Real,
    pub residual_rad: Real,
}

/// Error twist (position, rotation) from `current` to `target`, base frame; with a free axis
/// the rotation about it is removed.
#[inline]
fn error(current: &Iso3, target: &Iso3, free: Option<Vec3>) -> Vector6<Real> {
    let dp = target.translation.vector - current.translation.vector;
    let mut dw = (target.rotation * current.rotation.inverse()).scaled_axis();
    if let Some(a) = free {
        // Only the axis direction matters: rotate the current axis onto the target's.
        let ca = current.rotation * a;
        let ta = target.rotation * a;
        dw = ca.cross(&ta);
        let s = dw.norm();
        if s > 1e-12 {
            dw *= s.clamp(-1.0, 1.0).asin().max(0.0) / s;
        }
        if ca.dot(&ta) < 0.0 {
            dw = crate::geometry::any_perpendicular(&ca) * std::f64::consts::PI;
        }
    }
    Vector6::new(dp.x, dp.y, dp.z, dw.x, dw.y, dw.z)
}

fn clamp_to_limits(kin: &Kinematics, q: &mut [Real]) {
    for (v, l) in q.iter_mut().zip(&kin.limits) {
        *v = v.clamp(l.lower, l.upper);
    }
}

/// What a solution costs under the preference (lower is better).
fn preference_cost(prefer: Preference, kin: &Kinematics, seed: &[Real], q: &[Real]) -> Real {
    match prefer {
        Preference::First => 0.0,
        Preference::NearSeed => q.iter().zip(seed).map(|(a, b)| (a - b) * (a - b)).sum(),
        Preference::FarFromLimits => -q
            .iter()
            .zip(&kin.limits)
            .filter(|(_, l)| l.lower.is_finite() && l.upper.is_finite())
            .map(|(v, l)| ((v - l.lower).min(l.upper - v) / (l.upper - l.lower)).max(0.0))
            .fold(Real::MAX, Real::min),
    }
}

/// A random configuration inside the limits (within +-pi for an unbounded joint).
fn random_within_limits(kin: &Kinematics, rng: &mut Pcg64Mcg, q: &mut [Real]) {
    for (v, l) in q.iter_mut().zip(&kin.limits) {
        let (lo, hi) = if l.lower.is_finite() && l.upper.is_finite() {
            (l.lower, l.upper)
        } else {
            (-std::f64::consts::PI, std::f64::consts::PI)
        };
        *v = rng.random_range(lo..=hi);
    }
}

/// One damped least-squares step from `q` towards removing the error `e`, with an active set
/// for the joint limits: joints that the step would push past a limit are put on the limit and
/// left out, and the others are solved again for what remains of the error, so they make up
/// for it (up to three passes). None when the damped system is singular.
fn constrained_step(
    kin: &Kinematics,
    jac: &[[Real; 6]],
    q: &[Real; MAX_DOF],
    e: Vector6<Real>,
    lambda: Real,
) -> Option<[Real; MAX_DOF]> {
    let mut free_mask = [true; MAX_DOF];
    let mut qn = *q;
    let mut e_rem = e;
    for _pass in 0..3 {
        let mut jjt = Matrix6::<Real>::zeros();
        for (i, c) in jac.iter().enumerate() {
            if free_mask[i] {
                let v = Vector6::from_column_slice(c);
                jjt += v * v.transpose();
            }
        }
        for d in 0..6 {
            jjt[(d, d)] += lambda;
        }
        let ch = jjt.cholesky()?;
        let y = ch.solve(&e_rem);
        let mut newly_clamped = false;
        let mut trial = qn;
        for (i, c) in jac.iter().enumerate() {
            if free_mask[i] {
                trial[i] += Vector6::from_column_slice(c).dot(&y);
            }
        }
        for (i, c) in jac.iter().enumerate() {
            let l = &kin.limits[i];
            if free_mask[i] && (trial[i] < l.lower || trial[i] > l.upper) {
                let to = trial[i].clamp(l.lower, l.upper);
                // Take this joint's motion up to the limit out of the error.
                let moved = to - qn[i];
                e_rem -= Vector6::from_column_slice(c) * moved;
                qn[i] = to;
                free_mask[i] = false;
                newly_clamped = true;
            }
        }
        if !newly_clamped {
            qn = trial;
            break;
        }
    }
    Some(qn)
}

/// Solves for joint values that put the tool frame at `target` (base frame).
///
/// # Errors
/// [`RobotError::WrongJointCount`] / [`RobotError::NonFiniteJoint`] for a bad seed,
/// [`RobotError::IkNotConverged`] when the budget runs out.
pub fn solve(
    kin: &Kinematics,
    target: &Iso3,
    seed: &[Real],
    opts: &IkOptions,
) -> Result<IkSolution, RobotError> {
    let n = kin.dof();
    if seed.len() != n {
        return Err(RobotError::WrongJointCount {
            expected: n,
            got: seed.len(),
        });
    }
    if let Some(i) = seed.iter().position(|v| !v.is_finite()) {
        return Err(RobotError::NonFiniteJoint { index: i });
    }
    let start = Instant::now();
    let mut rng = Pcg64Mcg::seed_from_u64(opts.rng_seed);
    let free = opts.free_axis_in_tool.map(|a| a.normalize());
    let mut q = [0.0; MAX_DOF];
    q[..n].copy_from_slice(seed);
    clamp_to_limits(kin, &mut q[..n]);
    let mut jac = [[0.0; 6]; MAX_DOF];
    let mut best = (Real::MAX, [0.0; MAX_DOF], 0.0, 0.0);
    let (mut iterations, mut restarts) = (0usize, 0usize);
    let tol = opts.tolerance;
    let cost = |q: &[Real]| preference_cost(opts.prefer, kin, seed, q);
    let mut found: Option<(Real, IkSolution)> = None;
    loop {
        let mut lambda = 1e-3;
        let mut pose = kin.jacobian_into(&q[..n], &opts.tool, &mut jac);
        let mut e = error(&pose, target, free);
        let mut enorm = e.norm_squared();
        for _ in 0..opts.iterations_per_attempt {
            iterations += 1;
            if e.iter().all(|v| v.abs() < tol) {
                let (rm, rr) = (e.fixed_rows::<3>(0).norm(), e.fixed_rows::<3>(3).norm());
                let sol = IkSolution {
                    q: q[..n].to_vec(),
                    iterations,
                    restarts,
                    elapsed_us: start.elapsed().as_micros() as u64,
                    residual_m: rm,
                    residual_rad: rr,
                };
                if opts.prefer == Preference::First {
                    return Ok(sol);
                }
                let c = cost(&sol.q);
                if found.as_ref().is_none_or(|f| c < f.0) {
                    found = Some((c, sol));
                }
                break;
            }
            if enorm < best.0 {
                best = (
                    enorm,
                    q,
                    e.fixed_rows::<3>(0).norm(),
                    e.fixed_rows::<3>(3).norm(),
                );
            }
            // Levenberg-Marquardt with the joint limits' active set (`constrained_step`).
            let mut accepted = false;
            for _ in 0..6 {
                let Some(mut qn) = constrained_step(kin, &jac[..n], &q, e, lambda) else {
                    lambda *= 10.0;
                    continue;
                };
                clamp_to_limits(kin, &mut qn[..n]);
                let pn = kin.tip_pose_unchecked(&qn[..n]) * opts.tool;
                let en = error(&pn, target, free);
                if en.norm_squared() < enorm {
                    q = qn;
                    lambda = (lambda * 0.25).max(1e-9);
                    accepted = true;
                    break;
                }
                lambda *= 8.0;
            }
            if !accepted || start.elapsed().as_secs_f64() > opts.timeout_s {
                break;
            }
            pose = kin.jacobian_into(&q[..n], &opts.tool, &mut jac);
            e = error(&pose, target, free);
            enorm = e.norm_squared();
        }
        if start.elapsed().as_secs_f64() > opts.timeout_s {
            break;
        }
        // Restart from a random configuration inside the limits.
        if restarts >= opts.max_restarts {
            break;
        }
        restarts += 1;
        random_within_limits(kin, &mut rng, &mut q[..n]);
    }
    if let Some((_, mut sol)) = found {
        sol.elapsed_us = start.elapsed().as_micros() as u64;
        sol.iterations = iterations;
        sol.restarts = restarts;
        return Ok(sol);
    }
    let _ = best.1;
    Err(RobotError::IkNotConverged {
        iterations,
        elapsed_us: start.elapsed().as_micros() as u64,
        residual_m: best.2,
        residual_rad: best.3,
    })
}

/// The result of [`bench`]: the TRAC-IK README protocol.
#[derive(Debug, Clone, Serialize)]
pub struct IkBench {
    pub chain: String,
    pub samples: usize,
    pub solved: usize,
    pub solve_rate: Real,
    pub mean_us: Real,
    pub median_us: Real,
    pub p99_us: Real,
    pub timeout_ms: Real,
    pub tolerance: Real,
}

/// Uniformly random joint vectors within limits, FK to a pose, solve from the mid-range seed.
/// Times include failures (at the full timeout), as TRAC-IK's table does.
pub fn bench(
    kin: &Kinematics,
    name: &str,
    samples: usize,
    opts: &IkOptions,
    rng_seed: u64,
) -> IkBench {
    let mut rng = Pcg64Mcg::seed_from_u64(rng_seed);
    let seed = kin.mid_range();
    let mut times = Vec::with_capacity(samples);
    let mut solved = 0;
    for s in 0..samples {
        let q: Vec<Real> = kin
            .limits
            .iter()
            .map(|l| rng.random_range(l.lower..=l.upper))
            .collect();
        let target = kin.tip_pose_unchecked(&q) * opts.tool;
        let o = IkOptions {
            rng_seed: s as u64 + 1,
            ..opts.clone()
        };
        let t = Instant::now();
        let r = solve(kin, &target, &seed, &o);
        times.push(t.elapsed().as_secs_f64() * 1e6);
        if r.is_ok() {
            solved += 1;
        }
    }
    let mean = times.iter().sum::<Real>() / times.len().max(1) as Real;
    times.sort_by(Real::total_cmp);
    let at = |p: Real| {
        times
            .get(((times.len() as Real - 1.0) * p).round() as usize)
            .copied()
            .unwrap_or(Real::NAN)
    };
    IkBench {
        chain: name.to_string(),
        samples,
        solved,
        solve_rate: solved as Real / samples.max(1) as Real,
        mean_us: mean,
        median_us: at(0.5),
        p99_us: at(0.99),
        timeout_ms: opts.timeout_s * 1e3,
        tolerance: opts.tolerance,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::robot::urdf::baxter;

    #[test]
    fn round_trips_random_reachable_poses_within_limits() {
        let m = baxter().unwrap();
        for arm in ["left", "right"] {
            let k = Kinematics::new(&m, "base", &format!("{arm}_gripper")).unwrap();
            let mut rng = Pcg64Mcg::seed_from_u64(9);
            let opts = IkOptions {
                timeout_s: 10.0,
                ..Default::default()
            };
            for _ in 0..40 {
                let q: Vec<Real> = k
                    .limits
                    .iter()
                    .map(|l| rng.random_range(l.lower..=l.upper))
                    .collect();
                let target = k.tip_pose(&q).unwrap();
                let s = solve(&k, &target, &k.mid_range(), &opts).unwrap();
                for (v, l) in s.q.iter().zip(&k.limits) {
                    assert!(*v >= l.lower && *v <= l.upper);
                }
                let got = k.tip_pose(&s.q).unwrap();
                assert!((got.translation.vector - target.translation.vector).norm() < 2e-5);
                assert!(got.rotation.angle_to(&target.rotation) < 2e-5);
            }
        }
    }

    #[test]
    fn preferences_pick_among_solutions() {
        let m = baxter().unwrap();
        let k = Kinematics::new(&m, "base", "left_gripper").unwrap();
        let q = [0.2, -0.4, 0.1, 1.2, 0.3, 0.9, -0.2];
        let target = k.tip_pose(&q).unwrap();
        let margin = |q: &[Real]| {
            q.iter()
                .zip(&k.limits)
                .map(|(v, l)| ((v - l.lower).min(l.upper - v)) / (l.upper - l.lower))
                .fold(Real::MAX, Real::min)
        };
        let first = solve(
            &k,
            &target,
            &k.mid_range(),
            &IkOptions {
                timeout_s: 10.0,
                max_restarts: 12,
                ..Default::default()
            },
        )
        .unwrap();
        let far = solve(
            &k,
            &target,
            &k.mid_range(),
            &IkOptions {
                timeout_s: 10.0,
                max_restarts: 12,
                prefer: Preference::FarFromLimits,
                ..Default::default()
            },
        )
        .unwrap();
        assert!(margin(&far.q) >= margin(&first.q) - 1e-12);
        let near = solve(
            &k,
            &target,
            &q,
            &IkOptions {
                timeout_s: 10.0,
                max_restarts: 12,
                prefer: Preference::NearSeed,
                ..Default::default()
            },
        )
        .unwrap();
        let d: Real = near.q.iter().zip(&q).map(|(a, b)| (a - b).abs()).sum();
        assert!(d < 1e-3, "{d}");
    }

    #[test]
    fn free_roll_matches_the_axis_only_and_bad_seeds_are_errors() {
        let m = baxter().unwrap();
        let k = Kinematics::new(&m, "base", "left_gripper").unwrap();
        let q = [0.2, -0.4, 0.1, 1.2, 0.3, 0.9, -0.2];
        let target = k.tip_pose(&q).unwrap();
        let twisted = Iso3::from_parts(
            target.translation,
            target.rotation * nalgebra::UnitQuaternion::from_axis_angle(&Vec3::z_axis(), 1.0),
        );
        let opts = IkOptions {
            free_axis_in_tool: Some(Vec3::z()),
            timeout_s: 10.0,
            ..Default::default()
        };
        let s = solve(&k, &twisted, &k.mid_range(), &opts).unwrap();
        let got = k.tip_pose(&s.q).unwrap();
        assert!((got.translation.vector - target.translation.vector).norm() < 2e-5);
        assert!(
            crate::geometry::angle_between(
                &(got.rotation * Vec3::z()),
                &(twisted.rotation * Vec3::z())
            ) < 2e-5
        );
        assert!(matches!(
            solve(&k, &target, &[0.0; 3], &opts),
            Err(RobotError::WrongJointCount { .. })
        ));
        assert!(matches!(
            solve(&k, &target, &[f64::NAN; 7], &opts),
            Err(RobotError::NonFiniteJoint { .. })
        ));
        // Out of reach: a named failure, not a hang.
        let far = Iso3::translation(5.0, 0.0, 0.0);
        let o = IkOptions {
            timeout_s: 0.002,
            ..Default::default()
        };
        assert!(matches!(
            solve(&k, &far, &k.mid_range(), &o),
            Err(RobotError::IkNotConverged { .. })
        ));
    }
}
