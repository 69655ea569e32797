//! The goal search (paper section 3.2.3, widened): for each candidate line and roll of the
//! cone, cheapest first, collision-free IK solutions of the pre-insertion pose (restarts and
//! the seven-joint arm's other branches), then the straight insertion and the hooking lift;
//! the first candidate whose three pass wins. A direction whose first rolls all fail is not
//! tried at its other rolls in the quick pass.

use std::collections::HashMap;
use std::time::Instant;

use nalgebra::UnitQuaternion;
use serde::Serialize;

use crate::geometry::{Iso3, Real, Vec3};
use crate::planning::plan::cartesian::{StraightStop, cartesian, tool_path};
use crate::planning::plan::direction::{
    Candidate, lift_direction, lift_turn, pitch_deg, tool_rotation,
};
use crate::planning::plan::refusal::{Refusal, SearchSummary};
use crate::planning::plan::{
    ArmSetup, DROOP_SEARCH_CANDIDATES, Entry, Envs, LineOutcome, Search, TriedLine, is_cancelled,
    lift_droops, tool_pitch_deg,
};
use crate::robot::collision::Environment;
use crate::robot::fk::Kinematics;
use crate::robot::ik::{self, IkOptions};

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
pub(super) struct RollPlan {
    pub(super) candidate: Candidate,
    pub(super) rot: UnitQuaternion<Real>,
    pub(super) p_w: Vec3,
    /// Where the tool point stops: on the line, with the fingertip `tip_past_rim_deep_m`
    /// beyond the rim's far face where the line is free, at least `tip_past_rim_m`.
    pub(super) p_e: Vec3,
    pub(super) lift_dir: Option<Vec3>,
    /// The tool pose at the end of the lift (turned tip up when the turn was free).
    pub(super) lift_end: Option<Iso3>,
    pub(super) q_w: Vec<Real>,
    pub(super) insert: Vec<Vec<Real>>,
    pub(super) lift: Option<Vec<Vec<Real>>>,
}

impl RollPlan {
    /// The finger's lowest pitch above the horizontal over the lift, degrees: where it enters
    /// or where the lift ends, whichever is lower (the lift's turn only raises the tip; the
    /// finger takes the load early in the lift); `None` without a lift.
    pub(super) fn lift_lowest_pitch_deg(&self) -> Option<Real> {
        let entry_deg = pitch_deg(&self.candidate.u);
        self.lift_end
            .as_ref()
            .map(|e| tool_pitch_deg(e).min(entry_deg))
    }
}

/// The IK search from the current joints for a pre-insertion pose: 10 restarts within 5 ms.
pub(super) fn first_ik_options(arm: &ArmSetup, seed: u64) -> IkOptions {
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
pub(super) fn free_ik(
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

pub(super) fn limit_margin(kin: &Kinematics, q: &[Real]) -> Real {
    q.iter()
        .zip(&kin.limits)
        .map(|(v, l)| ((v - l.lower).min(l.upper - v) / (l.upper - l.lower)).max(0.0))
        .fold(Real::MAX, Real::min)
}

/// A direction: which side it enters from, its tilt and its azimuth (degrees, rounded).
type DirectionKey = (bool, i64, i64);

/// The best a failed search got: an insertion blocked part way, or a lift blocked after a
/// full insertion (which outranks every blocked insertion).
enum Partial {
    Insertion {
        fraction: Real,
        why: Option<StraightStop>,
    },
    Lift {
        fraction: Real,
        why: Option<StraightStop>,
    },
}

/// The state of one arm's goal search over the cone's candidates.
struct GoalSearch<'a, 'c> {
    ctx: &'a Search<'c>,
    envs: &'a Envs,
    entry: &'a Entry,
    q_full: &'a [Real],
    lines: &'a mut Vec<TriedLine>,
    stats: SearchStats,
    collision_example: String,
    best_partial: Option<Partial>,
    /// The first plan whose lift droops (`PlanOptions::max_lift_droop_deg`), and its line's
    /// index in `lines` when lines are recorded.
    droop_fallback: Option<(RollPlan, Option<usize>)>,
    hopeless: Vec<DirectionKey>,
    unreachable_of: HashMap<DirectionKey, usize>,
    blocked_of: HashMap<DirectionKey, usize>,
}

/// Searches the candidates in order for the first line whose pre-insertion pose, insertion
/// and lift all pass; within `search_time_s` of `t_start`.
///
/// # Errors
/// [`Refusal::Cancelled`], or why no candidate passed (the best partial result and what the
/// search did).
pub(super) fn search_goal(
    ctx: &Search<'_>,
    envs: &Envs,
    entry: &Entry,
    q_full: &[Real],
    candidates: &[Candidate],
    t_start: Instant,
    lines: &mut Vec<TriedLine>,
) -> Result<(RollPlan, SearchStats), Refusal> {
    let deadline = t_start + std::time::Duration::from_secs_f64(ctx.opts.search_time_s);
    let mut s = GoalSearch {
        ctx,
        envs,
        entry,
        q_full,
        lines,
        stats: SearchStats {
            candidates: candidates.len(),
            ..Default::default()
        },
        collision_example: String::new(),
        best_partial: None,
        droop_fallback: None,
        hopeless: Vec::new(),
        unreachable_of: HashMap::new(),
        blocked_of: HashMap::new(),
    };
    let mut budget_spent = false;
    let mut past_fallback = 0;
    for c in candidates {
        if is_cancelled(ctx.cancel) {
            return Err(Refusal::Cancelled {
                during: "goal search",
            });
        }
        if Instant::now() >= deadline {
            budget_spent = true;
            break;
        }
        if s.droop_fallback.is_some() {
            past_fallback += 1;
            if past_fallback > DROOP_SEARCH_CANDIDATES {
                break;
            }
        }
        if let Some(roll) = s.try_candidate(c) {
            return Ok((roll, s.stats));
        }
    }
    if let Some((roll, line)) = s.droop_fallback.take() {
        if let Some(l) = line.and_then(|i| s.lines.get_mut(i)) {
            l.outcome = LineOutcome::Planned;
        }
        return Ok((roll, s.stats));
    }
    let search = Box::new(SearchSummary {
        stats: s.stats,
        elapsed_ms: t_start.elapsed().as_secs_f64() * 1e3,
        budget_spent_s: budget_spent.then_some(ctx.opts.search_time_s),
        collision_example: s.collision_example,
    });
    Err(match s.best_partial {
        Some(Partial::Insertion { fraction, why }) => Refusal::InsertionBlocked {
            best_fraction: fraction,
            why,
            search,
        },
        Some(Partial::Lift { fraction, why }) => Refusal::LiftBlocked {
            fraction,
            why,
            search,
        },
        None => Refusal::Unreachable {
            arm: ctx.arm.name.clone(),
            standoff_m: entry.standoff_m,
            reaching_point_base: [entry.p_l.x, entry.p_l.y, entry.p_l.z],
            search,
        },
    })
}

impl GoalSearch<'_, '_> {
    /// The arm's full joint vector with `q_arm` in the arm's joints.
    fn full(&self, q_arm: &[Real]) -> Vec<Real> {
        self.ctx.arm.full_joints(self.q_full, q_arm)
    }

    /// Counts one more failure of a direction; after three it is not tried again.
    fn count_failure(&mut self, key: DirectionKey, blocked: bool) {
        let of = if blocked {
            &mut self.blocked_of
        } else {
            &mut self.unreachable_of
        };
        let k = of.entry(key).or_default();
        *k += 1;
        if *k >= 3 {
            self.hopeless.push(key);
        }
    }

    /// Records a tried line, when the options ask for them.
    fn record(
        &mut self,
        line: &Line,
        outcome: LineOutcome,
        fraction: Option<Real>,
        q: Option<&[Real]>,
    ) {
        if !self.ctx.opts.record_lines {
            return;
        }
        let (p_w, p_e) = (line.p_w, line.p_e);
        let arm_base = q
            .and_then(|q| self.ctx.arm.kin.link_poses(q).ok())
            .map(|poses| {
                poses
                    .iter()
                    .map(|p| [p.translation.x, p.translation.y, p.translation.z])
                    .chain(std::iter::once([p_w.x, p_w.y, p_w.z]))
                    .collect()
            })
            .unwrap_or_default();
        let c = &line.candidate;
        self.lines.push(TriedLine {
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
    }

    /// Tries one candidate line and roll: its pre-insertion solutions (the best two, four in
    /// the wider pass), each with the insertion and then the lift.
    fn try_candidate(&mut self, c: &Candidate) -> Option<RollPlan> {
        let (arm, wider) = (self.ctx.arm, self.ctx.wider);
        let key = (
            c.flipped,
            c.tilt_deg.round() as i64,
            c.azimuth_deg.round() as i64,
        );
        if !wider && self.hopeless.contains(&key) {
            return None;
        }
        self.stats.tried += 1;
        let line = Line::new(self.entry, c);
        let target_w = Iso3::from_parts(nalgebra::Translation3::from(line.p_w), line.rot);
        let in_collision_before = self.stats.in_collision;
        let full = |q: &[Real]| arm.full_joints(self.q_full, q);
        let sols = free_ik(
            self.ctx,
            &full,
            &self.envs.approach,
            &target_w,
            &self.entry.q0,
            &mut self.stats,
            &mut self.collision_example,
        );
        if sols.is_empty() {
            let outcome = if self.stats.in_collision > in_collision_before {
                LineOutcome::InCollision
            } else {
                LineOutcome::Unreachable
            };
            self.record(&line, outcome, None, None);
            self.count_failure(key, false);
            return None;
        }
        let lift_dir = self
            .entry
            .lift_wanted
            .then(|| lift_direction(&c.u, &self.entry.n_r))
            .flatten();
        for q_w in sols.iter().take(if wider { 4 } else { 2 }) {
            let (insert, p_e, frac, why) = self.insert(q_w, &line);
            if frac < 1.0 {
                self.record(&line, LineOutcome::InsertionBlocked, Some(frac), Some(q_w));
                self.stats.insertion_blocked += 1;
                self.count_failure(key, true);
                let better = match &self.best_partial {
                    None => true,
                    Some(Partial::Insertion { fraction, .. }) => frac > *fraction,
                    // (As the search has always done: a blocked insertion that got farther than
                    // the best blocked lift's fraction takes its place.)
                    Some(Partial::Lift { fraction, .. }) => frac > *fraction,
                };
                if better {
                    self.best_partial = Some(Partial::Insertion {
                        fraction: frac,
                        why,
                    });
                }
                continue;
            }
            let (lift, lift_end) = match lift_dir {
                None => (None, None),
                Some(d) => match self.hooking_lift(&insert, &line, &p_e, &d, q_w) {
                    Some((l, e)) => (Some(l), Some(e)),
                    None => continue,
                },
            };
            let roll = RollPlan {
                candidate: *c,
                rot: line.rot,
                p_w: line.p_w,
                p_e,
                lift_dir,
                lift_end,
                q_w: q_w.clone(),
                insert,
                lift,
            };
            if lift_droops(
                roll.lift_lowest_pitch_deg(),
                self.ctx.opts.max_lift_droop_deg,
            ) {
                // Another solution of this line may turn where this one could not.
                self.record(&line, LineOutcome::PlannedLiftDroops, None, Some(q_w));
                if self.droop_fallback.is_none() {
                    let at = self.ctx.opts.record_lines.then(|| self.lines.len() - 1);
                    self.droop_fallback = Some((roll, at));
                }
                continue;
            }
            self.record(&line, LineOutcome::Planned, None, Some(q_w));
            return Some(roll);
        }
        None
    }

    /// The insertion from `q_w` along the line: to the standard end, checked against the
    /// insertion's environment; then on towards the deep end where what goes through the hole
    /// (the inserted finger or fingers) keeps the insertion's clearance and the rest (the other
    /// finger, the gripper's base, the arm) the approach's (the target padded 1 cm, not 3 mm:
    /// they near the rim only on this part, and the perceived rim is off the true one by a few
    /// millimetres), stopping a step short of whatever blocks it.
    /// Returns the path, where it ends, the fraction of the standard insertion achieved (1
    /// when it is reached) and why it stopped short of that.
    fn insert(
        &self,
        q_w: &[Real],
        line: &Line,
    ) -> (Vec<Vec<Real>>, Vec3, Real, Option<StraightStop>) {
        let (mut path, frac, why) =
            self.straight(q_w, &line.rot, &line.p_w, &line.p_e, &self.envs.insert);
        if frac < 1.0 {
            return (path, line.p_e, frac, why);
        }
        if (line.p_e_deep - line.p_e).norm() < 1e-6 {
            return (path, line.p_e, 1.0, None);
        }
        let (planner, arm) = (self.ctx.planner, self.ctx.arm);
        let mut valid = |a: &[Real], b: &[Real]| {
            let (fa, fb) = (self.full(a), self.full(b));
            let free = |links: &[usize], env: &Environment| {
                planner
                    .collision
                    .segment_free(&planner.model, &fa, &fb, 0.01, links, env)
                    .map_err(|e| e.1)
            };
            free(&arm.inserted_links, &self.envs.insert)?;
            free(&arm.other_links, &self.envs.approach)
        };
        let q_e = path.last().expect("path starts with q_w").clone();
        let (deeper, deep_frac, _) = cartesian(
            arm,
            &q_e,
            &line.rot,
            &line.p_e,
            &line.p_e_deep,
            self.ctx.opts,
            &mut valid,
        );
        if deep_frac >= 1.0 {
            path.extend(deeper.into_iter().skip(1));
            return (path, line.p_e_deep, 1.0, None);
        }
        // Blocked: the last point before the block is dropped, for a step's margin.
        let beyond = deeper.len().saturating_sub(2);
        path.extend(deeper.into_iter().skip(1).take(beyond));
        let q_end = path.last().expect("path starts with q_w");
        let p_e = (arm.kin.tip_pose_unchecked(q_end) * arm.tool)
            .translation
            .vector;
        let p_e = if beyond == 0 { line.p_e } else { p_e };
        (path, p_e, 1.0, None)
    }

    /// The hooking lift after `insert`: turned tip up ([`lift_turn`]), then half that turn,
    /// then straight, the first that is free. When none is, the line is recorded as
    /// lift-blocked once, with the straight lift's fraction.
    fn hooking_lift(
        &mut self,
        insert: &[Vec<Real>],
        line: &Line,
        p_e: &Vec3,
        d: &Vec3,
        q_w: &[Real],
    ) -> Option<(Vec<Vec<Real>>, Iso3)> {
        let q_l = insert.last().expect("insertion has points");
        let turns = match lift_turn(&line.candidate.u, self.ctx.opts.lift_tip_up_deg) {
            Some(t) => vec![
                Some(t),
                Some(UnitQuaternion::identity().slerp(&t, 0.5)),
                None,
            ],
            None => vec![None],
        };
        let mut blocked = (0.0, None);
        for turn in turns {
            let (path, frac, why, end) = self.lift(q_l, line, p_e, d, turn);
            if frac >= 1.0 {
                return Some((path, end));
            }
            blocked = (frac, why);
        }
        let (fraction, why) = blocked;
        self.record(line, LineOutcome::LiftBlocked, Some(fraction), Some(q_w));
        self.stats.lift_blocked += 1;
        if !matches!(self.best_partial, Some(Partial::Lift { .. })) {
            self.best_partial = Some(Partial::Lift { fraction, why });
        }
        None
    }

    /// The hooking lift from the insertion's end (`q_l`, the tool at `p_e`): the tool point
    /// rises `lift_height_m` along `d` while the finger turns by `turn` (tip up) about the
    /// gripper's base (carried along by the lift: where the gripper mounts on the wrist, so that
    /// the forearm does not swing down into the table as it would about the rim, and what hangs
    /// at the finger's root rises the whole lift), both in proportion; steps of at most `cartesian_step_m` and 2 degrees, each checked against
    /// the lift's environment. Returns the path, the fraction achieved, why it stopped short
    /// and the tool pose it ends at.
    fn lift(
        &self,
        q_l: &[Real],
        line: &Line,
        p_e: &Vec3,
        d: &Vec3,
        turn: Option<UnitQuaternion<Real>>,
    ) -> (Vec<Vec<Real>>, Real, Option<StraightStop>, Iso3) {
        let (arm, opts) = (self.ctx.arm, self.ctx.opts);
        let turn = turn.unwrap_or_else(UnitQuaternion::identity);
        // The gripper base (where the gripper mounts on the wrist) at the insertion's end.
        let pivot = p_e - line.rot * arm.tool_in_gripper_base;
        let rise = d * opts.lift_height_m;
        let (rot, arm_m) = (line.rot, p_e - pivot);
        let pose_at = move |t: Real| {
            let r = UnitQuaternion::identity().slerp(&turn, t);
            let p = pivot + rise * t + r * arm_m;
            Iso3::from_parts(nalgebra::Translation3::from(p), r * rot)
        };
        let steps = ((opts.lift_height_m / opts.cartesian_step_m).ceil() as usize)
            .max((turn.angle().to_degrees() / 2.0).ceil() as usize)
            .max(1);
        let mut valid = self.step_check(&self.envs.lift);
        let (path, frac, why) = tool_path(arm, q_l, steps, &pose_at, opts, &mut valid);
        (path, frac, why, pose_at(1.0))
    }

    /// A straight motion from `q` at `from` to `to`, each step checked against `env`.
    fn straight(
        &self,
        q: &[Real],
        rot: &UnitQuaternion<Real>,
        from: &Vec3,
        to: &Vec3,
        env: &Environment,
    ) -> (Vec<Vec<Real>>, Real, Option<StraightStop>) {
        let mut valid = self.step_check(env);
        cartesian(self.ctx.arm, q, rot, from, to, self.ctx.opts, &mut valid)
    }

    /// Checks one Cartesian step of the arm's links against `env`: what collides, if anything.
    fn step_check<'s>(
        &'s self,
        env: &'s Environment,
    ) -> impl FnMut(&[Real], &[Real]) -> Result<(), Vec<String>> + 's {
        let (planner, arm) = (self.ctx.planner, self.ctx.arm);
        move |a: &[Real], b: &[Real]| {
            planner
                .collision
                .segment_free(
                    &planner.model,
                    &self.full(a),
                    &self.full(b),
                    0.01,
                    &arm.links,
                    env,
                )
                .map_err(|e| e.1)
        }
    }
}

/// One candidate's line: the tool's orientation, the tool point at the pre-insertion pose
/// (the section's centre, not the tool point, travels along the line through p_l), where the
/// insertion stops at least, and how far it may go on where the line is free.
struct Line {
    candidate: Candidate,
    rot: UnitQuaternion<Real>,
    p_w: Vec3,
    p_e: Vec3,
    p_e_deep: Vec3,
}

impl Line {
    fn new(entry: &Entry, c: &Candidate) -> Line {
        let rot = tool_rotation(&c.u, &entry.long_axis, c.long_is_y, c.roll_rad);
        let centre_off = rot * Vec3::new(entry.section_centre[0], entry.section_centre[1], 0.0);
        Line {
            candidate: *c,
            rot,
            p_w: entry.p_l - c.u * entry.standoff_m - centre_off,
            p_e: entry.p_l + c.u * entry.insert_past_centre_m - centre_off,
            p_e_deep: entry.p_l + c.u * entry.deep_insert_past_centre_m - centre_off,
        }
    }
}
