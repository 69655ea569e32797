//! RRT-Connect (Kuffner and LaValle 2000) in a box-bounded joint space, with the conventions
//! of OMPL's `RRTConnect` so that the two can be compared on one problem: Euclidean metric,
//! a maximum extension `range_rad`, edges checked at states no farther apart than
//! `resolution_rad`, two trees grown alternately, each new state of one tree pulled by the
//! other (the "connect" step). Then shortcut smoothing. Seeded and deterministic: for a given
//! seed and problem, the same path (a deadline or a cancel only cut it short).

use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;
use serde::Serialize;

use crate::geometry::Real;

/// Settings of one query.
#[derive(Debug, Clone, Serialize)]
pub struct RrtOptions {
    /// Longest extension of a tree towards a sample (L2, radians). OMPL's default is 20 % of the
    /// space's maximum extent (2.485 rad for a Baxter arm).
    pub range_rad: Real,
    /// Edges are checked at states no farther apart than this (L2, radians; OMPL: 1 % of the
    /// maximum extent, 0.124 rad for a Baxter arm).
    pub resolution_rad: Real,
    pub seed: u64,
    /// Wall-clock budget of the search, seconds.
    pub timeout_s: Real,
    /// Shortcut attempts after a path is found (0: none).
    pub shortcut_attempts: usize,
}

impl RrtOptions {
    /// OMPL's defaults for a box of these bounds: range 20 % and resolution 1 % of its diagonal.
    pub fn ompl_defaults(lower: &[Real], upper: &[Real]) -> Self {
        let extent = lower
            .iter()
            .zip(upper)
            .map(|(a, b)| (b - a) * (b - a))
            .sum::<Real>()
            .sqrt();
        RrtOptions {
            range_rad: 0.2 * extent,
            resolution_rad: 0.01 * extent,
            seed: 1,
            timeout_s: 10.0,
            shortcut_attempts: 100,
        }
    }
}

/// Why a query ended without a path.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, thiserror::Error)]
#[serde(rename_all = "snake_case")]
pub enum RrtFailure {
    #[error("the start state is in collision")]
    StartInvalid,
    #[error("the goal state is in collision")]
    GoalInvalid,
    #[error("no path within the time budget")]
    Timeout,
    #[error("cancelled")]
    Cancelled,
    #[error("start, goal and bounds differ in dimension or are not finite")]
    BadInput,
}

/// What a query produced.
#[derive(Debug, Clone, Serialize)]
pub struct RrtResult {
    /// Waypoints from start to goal (after smoothing), each a joint vector.
    pub path: Vec<Vec<Real>>,
    /// Waypoints before smoothing.
    pub raw_waypoints: usize,
    pub tree_states: usize,
    /// State validity checks during the search and during smoothing.
    pub search_checks: u64,
    pub smooth_checks: u64,
    pub search_ms: Real,
    pub smooth_ms: Real,
}

struct Tree {
    states: Vec<Real>,
    parents: Vec<usize>,
    dim: usize,
    /// Incremental k-d tree over the states (split axis = depth mod dim): children per state.
    kd_children: Vec<[u32; 2]>,
}

const NONE: u32 = u32::MAX;

impl Tree {
    fn new(root: &[Real]) -> Self {
        Tree {
            states: root.to_vec(),
            parents: vec![usize::MAX],
            dim: root.len(),
            kd_children: vec![[NONE, NONE]],
        }
    }
    fn len(&self) -> usize {
        self.parents.len()
    }
    fn state(&self, i: usize) -> &[Real] {
        &self.states[i * self.dim..(i + 1) * self.dim]
    }
    fn push(&mut self, q: &[Real], parent: usize) -> usize {
        self.states.extend_from_slice(q);
        self.parents.push(parent);
        let id = self.parents.len() - 1;
        self.kd_children.push([NONE, NONE]);
        // Insert into the k-d tree: RRT states arrive in random order, so the tree stays
        // close to balanced without rebuilding.
        let mut node = 0usize;
        let mut depth = 0usize;
        loop {
            let axis = depth % self.dim;
            let side = usize::from(q[axis] >= self.states[node * self.dim + axis]);
            let child = self.kd_children[node][side];
            if child == NONE {
                self.kd_children[node][side] = id as u32;
                break;
            }
            node = child as usize;
            depth += 1;
        }
        id
    }
    /// Nearest state (squared L2), by branch and bound in the k-d tree.
    fn nearest(&self, q: &[Real]) -> usize {
        let mut best = (Real::MAX, 0usize);
        // Explicit stack: (node, depth, squared distance from q to the node's half-space).
        let mut stack: Vec<(u32, u32, Real)> = Vec::with_capacity(64);
        stack.push((0, 0, 0.0));
        while let Some((node, depth, bound)) = stack.pop() {
            if bound >= best.0 {
                continue;
            }
            let n = node as usize;
            let s = &self.states[n * self.dim..(n + 1) * self.dim];
            let mut d = 0.0;
            for k in 0..self.dim {
                let e = s[k] - q[k];
                d += e * e;
            }
            if d < best.0 {
                best = (d, n);
            }
            let axis = depth as usize % self.dim;
            let diff = q[axis] - s[axis];
            let (near, far) = if diff >= 0.0 {
                (self.kd_children[n][1], self.kd_children[n][0])
            } else {
                (self.kd_children[n][0], self.kd_children[n][1])
            };
            if far != NONE {
                stack.push((far, depth + 1, diff * diff));
            }
            if near != NONE {
                stack.push((near, depth + 1, bound));
            }
        }
        best.1
    }

    fn path_to_root(&self, mut i: usize) -> Vec<Vec<Real>> {
        let mut out = Vec::new();
        while i != usize::MAX {
            out.push(self.state(i).to_vec());
            i = self.parents[i];
        }
        out
    }
}

fn dist(a: &[Real], b: &[Real]) -> Real {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y) * (x - y))
        .sum::<Real>()
        .sqrt()
}

/// Checks the motion from `a` (assumed valid) to `b`: `b` first, then the interior states at
/// most `resolution` apart, bisection order (the likeliest collisions, mid-edge, come first).
pub fn motion_valid(
    a: &[Real],
    b: &[Real],
    resolution: Real,
    valid: &mut dyn FnMut(&[Real]) -> bool,
    checks: &mut u64,
) -> bool {
    *checks += 1;
    if !valid(b) {
        return false;
    }
    let n = (dist(a, b) / resolution.max(1e-9)).ceil() as usize;
    if n <= 1 {
        return true;
    }
    let mut q = [0.0; 16];
    let q = &mut q[..a.len().min(16)];
    if a.len() > 16 {
        // Beyond the stack buffer (never for arms): plain order on the heap.
        let mut h = vec![0.0; a.len()];
        for k in 1..n {
            let t = k as Real / n as Real;
            for (i, v) in h.iter_mut().enumerate() {
                *v = a[i] + t * (b[i] - a[i]);
            }
            *checks += 1;
            if !valid(&h) {
                return false;
            }
        }
        return true;
    }
    // Interior states 1..n-1 in bisection order: odd multiples of s, for s = 2^m .. 1.
    let mut s = (n - 1).next_power_of_two();
    while s >= 1 {
        let mut k = s;
        while k < n {
            let t = k as Real / n as Real;
            for i in 0..q.len() {
                q[i] = a[i] + t * (b[i] - a[i]);
            }
            *checks += 1;
            if !valid(q) {
                return false;
            }
            k += 2 * s;
        }
        s /= 2;
    }
    true
}

enum Extend {
    Trapped,
    Advanced(usize),
    Reached(usize),
}

/// Plans from `start` to `goal` inside `[lower, upper]` with the validity test `valid`.
///
/// # Errors
/// [`RrtFailure`]: invalid start or goal, time budget spent, cancelled, or bad input.
pub fn plan(
    start: &[Real],
    goal: &[Real],
    lower: &[Real],
    upper: &[Real],
    opts: &RrtOptions,
    valid: &mut dyn FnMut(&[Real]) -> bool,
    cancel: Option<&AtomicBool>,
) -> Result<RrtResult, (RrtFailure, u64)> {
    let dim = start.len();
    if goal.len() != dim
        || lower.len() != dim
        || upper.len() != dim
        || start.iter().chain(goal).any(|v| !v.is_finite())
        || !(opts.range_rad > 0.0 && opts.resolution_rad > 0.0)
    {
        return Err((RrtFailure::BadInput, 0));
    }
    let t0 = Instant::now();
    let mut checks = 0u64;
    checks += 1;
    if !valid(start) {
        return Err((RrtFailure::StartInvalid, checks));
    }
    checks += 1;
    if !valid(goal) {
        return Err((RrtFailure::GoalInvalid, checks));
    }
    let mut rng = Pcg64Mcg::seed_from_u64(opts.seed);
    let mut trees = [Tree::new(start), Tree::new(goal)];
    let mut sample = vec![0.0; dim];
    let mut new_state = vec![0.0; dim];
    let mut a = 0usize; // the tree that extends towards the sample
    let mut iterations = 0u64;
    let solution = loop {
        iterations += 1;
        if iterations.is_multiple_of(16) {
            if t0.elapsed().as_secs_f64() > opts.timeout_s {
                return Err((RrtFailure::Timeout, checks));
            }
            if cancel.is_some_and(|c| c.load(Ordering::Relaxed)) {
                return Err((RrtFailure::Cancelled, checks));
            }
        }
        for k in 0..dim {
            sample[k] = rng.random_range(lower[k]..=upper[k]);
        }
        let ext = extend(
            &mut trees[a],
            &sample,
            opts,
            valid,
            &mut checks,
            &mut new_state,
        );
        let added = match ext {
            Extend::Trapped => None,
            Extend::Advanced(i) | Extend::Reached(i) => Some(i),
        };
        if let Some(ia) = added {
            let target = trees[a].state(ia).to_vec();
            let b = 1 - a;
            // Connect: the other tree grows towards the new state until it arrives or is stopped.
            let mut met = None;
            loop {
                match extend(
                    &mut trees[b],
                    &target,
                    opts,
                    valid,
                    &mut checks,
                    &mut new_state,
                ) {
                    Extend::Advanced(_) => continue,
                    Extend::Trapped => break,
                    Extend::Reached(ib) => {
                        met = Some(ib);
                        break;
                    }
                }
            }
            if let Some(ib) = met {
                break join(&trees, a, ia, ib);
            }
        }
        a = 1 - a;
    };
    let search_ms = t0.elapsed().as_secs_f64() * 1e3;
    let tree_states = trees[0].len() + trees[1].len();
    let raw = solution.len();
    let t1 = Instant::now();
    let mut smooth_checks = 0;
    let path = shortcut(
        solution,
        opts.resolution_rad,
        opts.shortcut_attempts,
        opts.seed ^ 0x5EED,
        valid,
        &mut smooth_checks,
    );
    Ok(RrtResult {
        path,
        raw_waypoints: raw,
        tree_states,
        search_checks: checks,
        smooth_checks,
        search_ms,
        smooth_ms: t1.elapsed().as_secs_f64() * 1e3,
    })
}

/// The path through the meeting state: `ia` in tree `a`, `ib` (the same state) in the other.
fn join(trees: &[Tree; 2], a: usize, ia: usize, ib: usize) -> Vec<Vec<Real>> {
    let (i0, i1) = if a == 0 { (ia, ib) } else { (ib, ia) };
    let mut path = trees[0].path_to_root(i0);
    path.reverse();
    let mut tail = trees[1].path_to_root(i1);
    tail.remove(0);
    path.extend(tail);
    path
}

fn extend(
    tree: &mut Tree,
    target: &[Real],
    opts: &RrtOptions,
    valid: &mut dyn FnMut(&[Real]) -> bool,
    checks: &mut u64,
    new_state: &mut [Real],
) -> Extend {
    let near = tree.nearest(target);
    let from = tree.state(near).to_vec();
    let d = dist(&from, target);
    let reached = d <= opts.range_rad;
    if reached {
        new_state.copy_from_slice(target);
    } else {
        let s = opts.range_rad / d;
        for k in 0..from.len() {
            new_state[k] = from[k] + s * (target[k] - from[k]);
        }
    }
    if !motion_valid(&from, new_state, opts.resolution_rad, valid, checks) {
        return Extend::Trapped;
    }
    let i = tree.push(new_state, near);
    if reached {
        Extend::Reached(i)
    } else {
        Extend::Advanced(i)
    }
}

/// Shortcut smoothing: `attempts` times, two random waypoints are joined directly when that
/// motion is valid (dropping those between); then, in order, every waypoint whose neighbours
/// see each other is dropped. Only waypoints are joined, so every edge of the result is one that
/// was checked whole at `resolution` (a joint inside an edge would leave sub-edges checked at
/// other states than their own).
pub fn shortcut(
    mut path: Vec<Vec<Real>>,
    resolution: Real,
    attempts: usize,
    seed: u64,
    valid: &mut dyn FnMut(&[Real]) -> bool,
    checks: &mut u64,
) -> Vec<Vec<Real>> {
    let mut rng = Pcg64Mcg::seed_from_u64(seed);
    for _ in 0..attempts {
        if path.len() < 3 {
            break;
        }
        let mut i = rng.random_range(0..path.len());
        let mut j = rng.random_range(0..path.len());
        if i > j {
            std::mem::swap(&mut i, &mut j);
        }
        if j < i + 2 {
            continue;
        }
        if motion_valid(&path[i], &path[j], resolution, valid, checks) {
            path.drain(i + 1..j);
        }
    }
    let mut k = 1;
    while path.len() > 2 && k + 1 < path.len() {
        if motion_valid(&path[k - 1], &path[k + 1], resolution, valid, checks) {
            path.remove(k);
        } else {
            k += 1;
        }
    }
    path.dedup_by(|b, a| dist(a, b) < 1e-12);
    path
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A 2-D wall at x in [-0.1, 0.1] with a window at |y| < 0.1.
    fn wall(q: &[Real]) -> bool {
        !(q[0].abs() <= 0.1 && q[1].abs() >= 0.1)
    }

    #[test]
    fn finds_a_valid_path_through_a_window_and_is_deterministic() {
        let opts = RrtOptions {
            range_rad: 0.3,
            resolution_rad: 0.01,
            seed: 7,
            timeout_s: 5.0,
            shortcut_attempts: 50,
        };
        let lo = [-1.0, -1.0];
        let hi = [1.0, 1.0];
        let run = || {
            plan(
                &[-0.8, 0.8],
                &[0.8, -0.8],
                &lo,
                &hi,
                &opts,
                &mut |q: &[Real]| wall(q),
                None,
            )
            .unwrap()
        };
        let r = run();
        assert_eq!(r.path.first().unwrap(), &vec![-0.8, 0.8]);
        assert_eq!(r.path.last().unwrap(), &vec![0.8, -0.8]);
        // Every edge is valid at the planner's resolution (smoothing and joining left no
        // unchecked edge).
        for w in r.path.windows(2) {
            let mut c = 0;
            assert!(motion_valid(
                &w[0],
                &w[1],
                0.01,
                &mut |q: &[Real]| wall(q),
                &mut c
            ));
        }
        // Same seed, same path.
        assert_eq!(run().path, r.path);
    }

    #[test]
    fn reports_invalid_start_goal_and_timeout() {
        let opts = RrtOptions {
            timeout_s: 0.05,
            ..RrtOptions::ompl_defaults(&[-1.0, -1.0], &[1.0, 1.0])
        };
        let lo = [-1.0, -1.0];
        let hi = [1.0, 1.0];
        let blocked = |q: &[Real]| q[0] < 0.0; // the right half is unreachable
        let e = plan(
            &[-0.5, 0.0],
            &[0.5, 0.0],
            &lo,
            &hi,
            &opts,
            &mut |q: &[Real]| blocked(q),
            None,
        )
        .unwrap_err();
        assert_eq!(e.0, RrtFailure::GoalInvalid);
        let e = plan(
            &[-0.5, 0.0],
            &[-0.5, 0.5],
            &lo,
            &hi,
            &opts,
            &mut |q: &[Real]| q[1] < 0.2 || q[1] > 0.3 || q[0] > 0.9,
            None,
        );
        // A wall across the whole box: no path.
        let e2 = plan(
            &[-0.5, 0.0],
            &[-0.5, 0.5],
            &lo,
            &hi,
            &opts,
            &mut |q: &[Real]| q[1] < 0.2 || q[1] > 0.3,
            None,
        )
        .unwrap_err();
        assert_eq!(e2.0, RrtFailure::Timeout);
        assert!(e.is_ok());
        let cancel = AtomicBool::new(true);
        let e3 = plan(
            &[-0.5, 0.0],
            &[-0.5, 0.5],
            &lo,
            &hi,
            &opts,
            &mut |q: &[Real]| q[1] < 0.2 || q[1] > 0.3,
            Some(&cancel),
        )
        .unwrap_err();
        assert_eq!(e3.0, RrtFailure::Cancelled);
        let e4 = plan(&[0.0], &[0.0, 0.0], &lo, &hi, &opts, &mut |_| true, None).unwrap_err();
        assert_eq!(e4.0, RrtFailure::BadInput);
    }
}
