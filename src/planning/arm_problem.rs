//! The 7-D benchmark problem on which our RRT-Connect and OMPL's are compared
//! (`data/bench/arm_problem.json`, see its NOTICE): hyper-sphere obstacles and a wall with a
//! narrow window in a Baxter arm's joint box, 50 queries across the wall; and the benchmark
//! run over several seeds with OMPL's settings.

use serde::{Deserialize, Serialize};

use crate::geometry::Real;
use crate::planning::rrt::{RrtOptions, plan};

/// The embedded copy of the problem.
pub const ARM_PROBLEM_JSON: &str = include_str!("../../data/bench/arm_problem.json");

#[derive(Debug, Clone, Deserialize)]
pub struct Wall {
    pub joint: usize,
    pub half_thickness: Real,
    pub window_half_width_frac_of_range: Real,
    pub window_centre: Vec<Real>,
}

#[derive(Debug, Clone, Deserialize)]
pub struct Sphere {
    pub centre: Vec<Real>,
    pub radius: Real,
}

#[derive(Debug, Clone, Deserialize)]
pub struct Query {
    pub start: Vec<Real>,
    pub goal: Vec<Real>,
}

/// The problem as the JSON file states it.
#[derive(Debug, Clone, Deserialize)]
pub struct ArmProblem {
    pub wall: Wall,
    pub lo: Vec<Real>,
    pub hi: Vec<Real>,
    pub obstacles: Vec<Sphere>,
    pub queries: Vec<Query>,
}

/// An arm problem file that cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum ArmProblemError {
    #[error("arm problem: {0}")]
    Json(#[from] serde_json::Error),
    #[error("arm problem: {what} does not have {dof} values")]
    Dimensions { what: &'static str, dof: usize },
}

impl ArmProblem {
    /// Parses and checks the problem.
    ///
    /// # Errors
    /// Malformed JSON, or dimensions that do not agree.
    pub fn from_json(text: &str) -> Result<Self, ArmProblemError> {
        let p: ArmProblem = serde_json::from_str(text)?;
        let d = p.lo.len();
        let bad = |what: &'static str| Err(ArmProblemError::Dimensions { what, dof: d });
        if p.hi.len() != d || p.wall.window_centre.len() != d || p.wall.joint >= d || d == 0 {
            return bad("the box or the wall");
        }
        if p.obstacles.iter().any(|o| o.centre.len() != d) {
            return bad("an obstacle centre");
        }
        if p.queries
            .iter()
            .any(|q| q.start.len() != d || q.goal.len() != d)
        {
            return bad("a query");
        }
        Ok(p)
    }

    /// The same test as the C++ peer's checker.
    pub fn valid(&self, q: &[Real]) -> bool {
        let w = &self.wall;
        if q[w.joint].abs() <= w.half_thickness {
            for (i, v) in q.iter().enumerate() {
                if i == w.joint {
                    continue;
                }
                let half = w.window_half_width_frac_of_range * (self.hi[i] - self.lo[i]);
                let mid = 0.5 * (self.lo[i] + self.hi[i]);
                if (v - mid).abs() >= half {
                    return false;
                }
            }
        }
        for o in &self.obstacles {
            let d2: Real = q
                .iter()
                .zip(&o.centre)
                .map(|(a, c)| (a - c) * (a - c))
                .sum();
            if d2 <= o.radius * o.radius {
                return false;
            }
        }
        true
    }
}

/// One seed's run over every query.
#[derive(Debug, Clone, Serialize)]
pub struct SeedRun {
    pub seed: u64,
    pub queries: usize,
    pub solved: usize,
    pub solve_ms_median: Real,
    pub solve_ms_p90: Real,
    pub checks_median: Real,
    pub simplify_ms_median: Real,
    /// Mean wall time per validity check, including the planner's own work (microseconds).
    pub us_per_check: Real,
    /// Every query's solve time (ms), in query order.
    pub solve_ms: Vec<Real>,
}

/// Median of a sample (mean of the two middle values for an even count).
pub fn median(v: &[Real]) -> Real {
    if v.is_empty() {
        return Real::NAN;
    }
    let mut s = v.to_vec();
    s.sort_by(Real::total_cmp);
    let m = s.len() / 2;
    if s.len() % 2 == 1 {
        s[m]
    } else {
        0.5 * (s[m - 1] + s[m])
    }
}

/// Linear-interpolated quantile (as numpy's default), `q` in [0, 1].
pub fn quantile(v: &[Real], q: Real) -> Real {
    if v.is_empty() {
        return Real::NAN;
    }
    let mut s = v.to_vec();
    s.sort_by(Real::total_cmp);
    let k = q * (s.len() - 1) as Real;
    let a = k.floor() as usize;
    let f = k - a as Real;
    if a + 1 < s.len() {
        s[a] * (1.0 - f) + s[a + 1] * f
    } else {
        s[a]
    }
}

/// Runs every query with OMPL's default range and resolution for the box, one seed per run
/// (query `i` of seed `s` uses the generator seed `s * 1000 + i`).
pub fn bench(problem: &ArmProblem, seeds: &[u64], timeout_s: Real) -> Vec<SeedRun> {
    let mut runs = Vec::new();
    for &seed in seeds {
        let (mut times, mut checks, mut simplify) = (Vec::new(), Vec::new(), Vec::new());
        let mut solved = 0;
        let (mut total_ms, mut total_checks) = (0.0, 0.0);
        for (i, q) in problem.queries.iter().enumerate() {
            let opts = RrtOptions {
                seed: seed * 1000 + i as u64,
                timeout_s,
                ..RrtOptions::ompl_defaults(&problem.lo, &problem.hi)
            };
            let mut valid = |s: &[Real]| problem.valid(s);
            let t = std::time::Instant::now();
            let r = plan(
                &q.start,
                &q.goal,
                &problem.lo,
                &problem.hi,
                &opts,
                &mut valid,
                None,
            );
            let ms = t.elapsed().as_secs_f64() * 1e3;
            match r {
                Ok(r) => {
                    solved += 1;
                    times.push(r.search_ms);
                    checks.push(r.search_checks as Real);
                    simplify.push(r.smooth_ms);
                    total_ms += r.search_ms;
                    total_checks += r.search_checks as Real;
                }
                Err((_, c)) => {
                    times.push(ms);
                    checks.push(c as Real);
                    total_ms += ms;
                    total_checks += c as Real;
                }
            }
        }
        runs.push(SeedRun {
            seed,
            queries: problem.queries.len(),
            solved,
            solve_ms_median: median(&times),
            solve_ms_p90: quantile(&times, 0.9),
            checks_median: median(&checks),
            simplify_ms_median: median(&simplify),
            us_per_check: 1e3 * total_ms / total_checks.max(1.0),
            solve_ms: times,
        });
    }
    runs
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn embedded_problem_loads_and_its_queries_cross_the_wall() {
        let p = ArmProblem::from_json(ARM_PROBLEM_JSON).unwrap();
        assert_eq!(p.queries.len(), 50);
        assert_eq!(p.obstacles.len(), 20);
        for q in &p.queries {
            assert!(p.valid(&q.start) && p.valid(&q.goal));
            assert!(q.start[0] < -0.15 && q.goal[0] > 0.15);
            // The straight segment is blocked.
            let blocked = (1..1000).any(|k| {
                let t = k as Real / 1000.0;
                let s: Vec<Real> = q
                    .start
                    .iter()
                    .zip(&q.goal)
                    .map(|(a, b)| a + t * (b - a))
                    .collect();
                !p.valid(&s)
            });
            assert!(blocked);
        }
        assert!(ArmProblem::from_json("{}").is_err());
    }

    #[test]
    fn first_queries_solve_with_valid_paths() {
        let p = ArmProblem::from_json(ARM_PROBLEM_JSON).unwrap();
        for (i, q) in p.queries.iter().take(3).enumerate() {
            let opts = RrtOptions {
                seed: i as u64,
                ..RrtOptions::ompl_defaults(&p.lo, &p.hi)
            };
            let r = plan(
                &q.start,
                &q.goal,
                &p.lo,
                &p.hi,
                &opts,
                &mut |s: &[Real]| p.valid(s),
                None,
            )
            .unwrap();
            for w in r.path.windows(2) {
                let mut c = 0;
                assert!(crate::planning::rrt::motion_valid(
                    &w[0],
                    &w[1],
                    opts.resolution_rad,
                    &mut |s: &[Real]| p.valid(s),
                    &mut c
                ));
            }
        }
    }
}
