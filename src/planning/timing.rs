//! Time parameterisation of joint-space paths into a trajectory a Baxter can execute, and the
//! ROS `trajectory_msgs/JointTrajectory` it maps onto field for field.
//!
//! A path is a list of runs, each a polyline of joint vectors that starts and ends at rest. Along
//! a run the path parameter s (Euclidean arc length in joint space) follows a trapezoidal
//! profile whose peak speed and acceleration keep every joint within its scaled velocity and
//! acceleration limits: the speed bound per edge is min_j v_j / |t_j| for the edge tangent t; at
//! an interior vertex the turn of the tangent over the neighbouring half-edges bounds the speed
//! too (the centripetal part of the acceleration), with half of each joint's acceleration budget
//! given to the tangential part and half to the turns. Runs of the approach are single edges
//! (RRT-Connect's corners are stopped at); the insertion and the lift are dense polylines from
//! Cartesian steps, run through without stopping.

use serde::Serialize;

use crate::geometry::Real;
use crate::planning::trajectory::{RosDuration, TrajectoryPoint};

/// Velocity and acceleration limits of each joint (rad/s, rad/s^2) and their scaling.
#[derive(Debug, Clone, Serialize)]
pub struct Limits {
    pub velocity: Vec<Real>,
    pub acceleration: Vec<Real>,
    pub velocity_scaling: Real,
    pub acceleration_scaling: Real,
}

/// Default acceleration limit for a joint the URDF gives none for: 1 rad/s^2 for Baxter's
/// shoulder and elbow joints (s0, s1, e0, e1), 2 rad/s^2 for the wrist (w0, w1, w2) and any
/// other joint name.
pub fn default_acceleration(joint_name: &str) -> Real {
    let short = joint_name.rsplit('_').next().unwrap_or(joint_name);
    match short {
        "s0" | "s1" | "e0" | "e1" => 1.0,
        _ => 2.0,
    }
}

/// A rest-to-rest trapezoid on s: (peak speed, acceleration, total length).
#[derive(Debug, Clone, Copy)]
struct Trapezoid {
    v: Real,
    a: Real,
    t_acc: Real,
    t_cruise: Real,
    length: Real,
}

impl Trapezoid {
    fn new(length: Real, v_max: Real, a_max: Real) -> Self {
        let t_full = v_max / a_max;
        let d_full = v_max * t_full; // accelerate and decelerate fully
        if d_full >= length {
            // Triangle: never reaches v_max.
            let t_acc = (length / a_max).sqrt();
            Trapezoid {
                v: a_max * t_acc,
                a: a_max,
                t_acc,
                t_cruise: 0.0,
                length,
            }
        } else {
            Trapezoid {
                v: v_max,
                a: a_max,
                t_acc: t_full,
                t_cruise: (length - d_full) / v_max,
                length,
            }
        }
    }
    fn duration(&self) -> Real {
        2.0 * self.t_acc + self.t_cruise
    }
    /// (s, s_dot, s_ddot) at time t.
    fn at(&self, t: Real) -> (Real, Real, Real) {
        let t = t.clamp(0.0, self.duration());
        let d_acc = 0.5 * self.a * self.t_acc * self.t_acc;
        if t <= self.t_acc {
            (0.5 * self.a * t * t, self.a * t, self.a)
        } else if t <= self.t_acc + self.t_cruise {
            (d_acc + self.v * (t - self.t_acc), self.v, 0.0)
        } else {
            let td = t - self.t_acc - self.t_cruise;
            let s = d_acc + self.v * self.t_cruise + self.v * td - 0.5 * self.a * td * td;
            (s.min(self.length), (self.v - self.a * td).max(0.0), -self.a)
        }
    }
    /// Time at which s is reached.
    fn time_of(&self, s: Real) -> Real {
        let d_acc = 0.5 * self.a * self.t_acc * self.t_acc;
        if s <= d_acc {
            (2.0 * s / self.a).sqrt()
        } else if s <= d_acc + self.v * self.t_cruise {
            self.t_acc + (s - d_acc) / self.v
        } else {
            let rem = (self.length - s).max(0.0);
            self.duration() - (2.0 * rem / self.a).sqrt()
        }
    }
}

fn sub(a: &[Real], b: &[Real]) -> Vec<Real> {
    a.iter().zip(b).map(|(x, y)| x - y).collect()
}

fn norm(a: &[Real]) -> Real {
    a.iter().map(|x| x * x).sum::<Real>().sqrt()
}

/// Where runs start in the output: the index of each run's first point.
pub type RunStarts = Vec<usize>;

/// Times a path of runs. `max_dt_s` bounds the spacing of the points of single-edge runs (a
/// controller interpolates between points). Returns the points and the index of each run's
/// first point. Runs shorter than 1e-9 rad add nothing.
pub fn parameterize(
    runs: &[Vec<Vec<Real>>],
    limits: &Limits,
    max_dt_s: Real,
) -> (Vec<TrajectoryPoint>, RunStarts) {
    let dof = limits.velocity.len();
    let vmax: Vec<Real> = limits
        .velocity
        .iter()
        .map(|v| v * limits.velocity_scaling)
        .collect();
    let amax: Vec<Real> = limits
        .acceleration
        .iter()
        .map(|a| a * limits.acceleration_scaling)
        .collect();
    let mut points: Vec<TrajectoryPoint> = Vec::new();
    let mut starts = Vec::new();
    let mut t0 = 0.0;
    let push = |points: &mut Vec<TrajectoryPoint>, q: Vec<Real>, v: Vec<Real>, a: Vec<Real>, t| {
        points.push(TrajectoryPoint {
            positions: q,
            velocities: v,
            accelerations: a,
            effort: Vec::new(),
            time_from_start: RosDuration::from_secs(t),
            time_from_start_s: t,
        })
    };
    for run in runs {
        starts.push(points.len());
        // Drop repeated waypoints.
        let mut w: Vec<Vec<Real>> = Vec::new();
        for q in run {
            if w.last().is_none_or(|p| norm(&sub(q, p)) > 1e-9) {
                w.push(q.clone());
            }
        }
        if w.len() < 2 {
            if points.is_empty()
                && let Some(q) = run.first()
            {
                push(&mut points, q.clone(), vec![0.0; dof], vec![0.0; dof], t0);
            }
            continue;
        }
        // Pieces rest to rest: a run is split at a vertex where the velocity, averaged over the
        // turn, would not account for the motion to the next point.
        let mut pieces = std::collections::VecDeque::from([w]);
        while let Some(piece) = pieces.pop_front() {
            let (samples, duration) = time_piece(&piece, &vmax, &amax, max_dt_s);
            if let Some(k) = inconsistent_vertex(&samples, &amax) {
                let (head, tail) = (piece[..=k].to_vec(), piece[k..].to_vec());
                pieces.push_front(tail);
                pieces.push_front(head);
                continue;
            }
            for (i, smp) in samples.into_iter().enumerate() {
                if i == 0 && !points.is_empty() {
                    continue; // the previous piece's last point is this one's start, at rest
                }
                push(&mut points, smp.q, smp.v, smp.a, t0 + smp.t);
            }
            t0 += duration;
        }
    }
    (points, starts)
}

/// One sample of a piece: position, velocity, acceleration, time from the piece's start, and
/// the waypoint it sits on, if any.
struct Sample {
    q: Vec<Real>,
    v: Vec<Real>,
    a: Vec<Real>,
    t: Real,
    vertex: Option<usize>,
}

/// Largest mismatch between the motion over an interval and the mean of its end velocities
/// that a piece may have before it is split (rad): three quarters of what the checker allows.
/// Vertex velocities follow the averaged tangent, so a gentle curve shows a mismatch of the
/// order of the step times the turn; a kink (an IK branch change) shows much more.
const SPLIT_MISMATCH_RAD: Real = 0.75 * crate::planning::check::tol::CONTINUITY_RAD;

/// The interior waypoint next to the first interval whose motion its velocities do not explain,
/// or whose velocity changes by more than three quarters of what the checker allows for its
/// duration (a vertex's averaged tangent against the edge's own a few milliseconds away, at a
/// phase boundary of the profile).
fn inconsistent_vertex(samples: &[Sample], amax: &[Real]) -> Option<usize> {
    use crate::planning::check::tol;
    let last_vertex = samples.iter().filter_map(|s| s.vertex).max().unwrap_or(0);
    for w in samples.windows(2) {
        let dt = w[1].t - w[0].t;
        let bad = (0..w[0].q.len()).any(|j| {
            let dq = w[1].q[j] - w[0].q[j];
            let dv = (w[1].v[j] - w[0].v[j]).abs();
            (dq - 0.5 * (w[0].v[j] + w[1].v[j]) * dt).abs() > SPLIT_MISMATCH_RAD
                || dv > 0.75 * (tol::DV_REL * amax[j] * dt + tol::DV_ABS)
        });
        if bad {
            let interior = |v: Option<usize>| v.filter(|&k| k > 0 && k < last_vertex);
            return interior(w[0].vertex).or(interior(w[1].vertex));
        }
    }
    None
}

/// Most uniform samples of one single-edge run (points spread further apart beyond).
pub const MAX_EDGE_SAMPLES: usize = 2000;

/// Times one rest-to-rest piece (a polyline of at least two distinct waypoints).
fn time_piece(
    w: &[Vec<Real>],
    vmax: &[Real],
    amax: &[Real],
    max_dt_s: Real,
) -> (Vec<Sample>, Real) {
    let dof = vmax.len();
    let m = w.len() - 1;
    let lens: Vec<Real> = (0..m).map(|i| norm(&sub(&w[i + 1], &w[i]))).collect();
    let tangents: Vec<Vec<Real>> = (0..m)
        .map(|i| sub(&w[i + 1], &w[i]).iter().map(|d| d / lens[i]).collect())
        .collect();
    let mut s_cum = vec![0.0; m + 1];
    for i in 0..m {
        s_cum[i + 1] = s_cum[i] + lens[i];
    }
    let mut v_s = Real::MAX;
    let mut a_s = Real::MAX;
    for t in &tangents {
        for j in 0..dof {
            if t[j].abs() > 1e-12 {
                v_s = v_s.min(vmax[j] / t[j].abs());
                a_s = a_s.min(0.5 * amax[j] / t[j].abs());
            }
        }
    }
    // Turns at interior vertices.
    let mut turn: Vec<Vec<Real>> = vec![vec![0.0; dof]; m + 1];
    for i in 1..m {
        let ds = 0.5 * (lens[i - 1] + lens[i]);
        for j in 0..dof {
            let de = tangents[i][j] - tangents[i - 1][j];
            turn[i][j] = de / ds;
            if de.abs() > 1e-12 {
                v_s = v_s.min((0.5 * amax[j] * ds / de.abs()).sqrt());
            }
        }
    }
    let prof = Trapezoid::new(s_cum[m], v_s, a_s);
    // Sample times: every vertex, the profile's phase boundaries, and for single edges
    // uniform steps of at most max_dt_s.
    let mut times: Vec<Real> = s_cum.iter().map(|&s| prof.time_of(s)).collect();
    times.push(prof.t_acc);
    times.push(prof.t_acc + prof.t_cruise);
    if m == 1 {
        // Bounded whatever the limits: a controller interpolates between points anyway.
        let n = ((prof.duration() / max_dt_s).ceil() as usize).min(MAX_EDGE_SAMPLES);
        for k in 1..n {
            times.push(prof.duration() * k as Real / n as Real);
        }
    }
    times.sort_by(Real::total_cmp);
    times.dedup_by(|b, a| (*b - *a).abs() < 1e-6);
    if let Some(last) = times.last_mut() {
        *last = prof.duration();
    }
    let mut out = Vec::with_capacity(times.len());
    for &t in &times {
        let (s, sd, sdd) = prof.at(t);
        let vertex = s_cum.iter().position(|&x| (x - s).abs() < 1e-9);
        let smp = if let Some(i) = vertex {
            let tan: Vec<Real> = if i == 0 {
                tangents[0].clone()
            } else if i == m {
                tangents[m - 1].clone()
            } else {
                (0..dof)
                    .map(|j| 0.5 * (tangents[i - 1][j] + tangents[i][j]))
                    .collect()
            };
            Sample {
                q: w[i].clone(),
                v: tan.iter().map(|x| x * sd).collect(),
                a: (0..dof)
                    .map(|j| tan[j] * sdd + turn[i][j] * sd * sd)
                    .collect(),
                t,
                vertex: Some(i),
            }
        } else {
            let i = s_cum.partition_point(|&x| x <= s).clamp(1, m) - 1;
            let u = s - s_cum[i];
            Sample {
                q: (0..dof).map(|j| w[i][j] + u * tangents[i][j]).collect(),
                v: tangents[i].iter().map(|x| x * sd).collect(),
                a: tangents[i].iter().map(|x| x * sdd).collect(),
                t,
                vertex: None,
            }
        };
        out.push(smp);
    }
    // End of a piece: exactly at rest on its last waypoint.
    if let Some(p) = out.last_mut() {
        p.q = w[m].clone();
        p.v = vec![0.0; dof];
        p.a = vec![0.0; dof];
    }
    (out, prof.duration())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn limits() -> Limits {
        Limits {
            velocity: vec![1.0, 2.0],
            acceleration: vec![1.0, 2.0],
            velocity_scaling: 1.0,
            acceleration_scaling: 1.0,
        }
    }

    #[test]
    fn tiny_scaling_keeps_the_sample_count_bounded() {
        let l = Limits {
            velocity_scaling: 1e-300,
            acceleration_scaling: 1e-300,
            ..limits()
        };
        let runs = vec![vec![vec![0.0, 0.0], vec![2.0, 0.5]]];
        let (pts, _) = parameterize(&runs, &l, 0.1);
        assert!(pts.len() <= MAX_EDGE_SAMPLES + 4, "{} points", pts.len());
        assert_eq!(pts.last().unwrap().positions, vec![2.0, 0.5]);
    }

    #[test]
    fn trapezoid_respects_limits_and_lands_at_rest() {
        let runs = vec![vec![vec![0.0, 0.0], vec![2.0, 0.5]]];
        let (pts, starts) = parameterize(&runs, &limits(), 0.05);
        assert_eq!(starts, vec![0]);
        assert_eq!(pts[0].positions, vec![0.0, 0.0]);
        assert_eq!(pts.last().unwrap().positions, vec![2.0, 0.5]);
        assert!(pts[0].velocities.iter().all(|v| *v == 0.0));
        assert!(pts.last().unwrap().velocities.iter().all(|v| *v == 0.0));
        for p in &pts {
            assert!(p.velocities[0].abs() <= 1.0 + 1e-9 && p.velocities[1].abs() <= 2.0 + 1e-9);
            assert!(p.accelerations[0].abs() <= 1.0 + 1e-9);
        }
        for w in pts.windows(2) {
            let dt = w[1].time_from_start_s - w[0].time_from_start_s;
            assert!(dt > 0.0 && dt <= 0.05 + 1e-9);
            // Positions follow the velocities (exact inside a constant-acceleration phase).
            let mean = 0.5 * (w[0].velocities[0] + w[1].velocities[0]);
            assert!((w[1].positions[0] - w[0].positions[0] - mean * dt).abs() < 1e-9);
        }
        // Joint 0 needs 2 rad at 1 rad/s^2 (half budget: 0.5): a triangle of 2 * sqrt(2/0.5) s.
        let t = pts.last().unwrap().time_from_start_s;
        assert!((t - 4.0).abs() < 1e-6, "{t}");
        assert_eq!(
            RosDuration::from_secs(4.25),
            RosDuration {
                secs: 4,
                nsecs: 250_000_000
            }
        );
    }

    #[test]
    fn dense_runs_pass_through_every_vertex_without_stopping() {
        let arc: Vec<Vec<Real>> = (0..=20)
            .map(|k| {
                let a = k as Real * 0.05;
                vec![a.cos(), a.sin()]
            })
            .collect();
        let runs = vec![vec![vec![1.0, -0.5], vec![1.0, 0.0]], arc.clone()];
        let (pts, starts) = parameterize(&runs, &limits(), 0.1);
        assert_eq!(starts.len(), 2);
        for q in &arc {
            assert!(pts.iter().any(|p| p.positions == *q));
        }
        // Moving through the middle of the arc.
        let mid = pts.iter().find(|p| p.positions == arc[10]).unwrap();
        assert!(mid.velocities.iter().any(|v| v.abs() > 1e-3));
        let times: Vec<Real> = pts.iter().map(|p| p.time_from_start_s).collect();
        assert!(times.windows(2).all(|w| w[1] > w[0]));
    }

    #[test]
    fn every_interval_of_a_turning_dense_run_passes_the_checkers_continuity_tests() {
        // Random dense polylines with turns of up to 50 degrees: between any two consecutive
        // points (vertices and the profile's phase boundaries, which can fall milliseconds from
        // a vertex) the motion follows the mean velocity and the velocity changes no more than
        // the acceleration limit allows, as `check` demands.
        use crate::planning::check::tol;
        use rand::{Rng, SeedableRng};
        let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(7);
        let l = limits();
        for _ in 0..200 {
            let mut q = vec![0.0, 0.0];
            let mut heading: Real = rng.random_range(0.0..std::f64::consts::TAU);
            let mut run = vec![q.clone()];
            for _ in 0..rng.random_range(3..12) {
                heading += rng.random_range(-50.0f64..50.0).to_radians();
                let step = rng.random_range(0.005..0.2);
                q = vec![q[0] + step * heading.cos(), q[1] + step * heading.sin()];
                run.push(q.clone());
            }
            let (pts, _) = parameterize(&[run], &l, 0.1);
            for w in pts.windows(2) {
                let dt = w[1].time_from_start_s - w[0].time_from_start_s;
                for j in 0..2 {
                    let dq = w[1].positions[j] - w[0].positions[j];
                    let mean = 0.5 * (w[0].velocities[j] + w[1].velocities[j]);
                    assert!((dq - mean * dt).abs() <= tol::CONTINUITY_RAD);
                    let dv = (w[1].velocities[j] - w[0].velocities[j]).abs();
                    let allowed = tol::DV_REL * l.acceleration[j] * dt + tol::DV_ABS;
                    assert!(dv <= allowed, "joint {j}: dv {dv:.4} in {dt:.4} s");
                }
            }
        }
    }

    #[test]
    fn a_sharp_turn_in_a_dense_run_is_stopped_at() {
        // Ten 2 cm steps along joint 0, then ten along joint 1: a right angle.
        let mut run: Vec<Vec<Real>> = (0..=10).map(|k| vec![0.02 * k as Real, 0.0]).collect();
        run.extend((1..=10).map(|k| vec![0.2, 0.02 * k as Real]));
        let (pts, _) = parameterize(&[run], &limits(), 0.1);
        let corner = pts.iter().find(|p| p.positions == vec![0.2, 0.0]).unwrap();
        assert!(corner.velocities.iter().all(|v| *v == 0.0));
        for w in pts.windows(2) {
            let dt = w[1].time_from_start_s - w[0].time_from_start_s;
            for j in 0..2 {
                let dq = w[1].positions[j] - w[0].positions[j];
                let mean = 0.5 * (w[0].velocities[j] + w[1].velocities[j]);
                assert!((dq - mean * dt).abs() <= SPLIT_MISMATCH_RAD + 1e-12);
            }
        }
    }
}
