//! Why one arm could not plan one hole: a typed refusal whose variants carry their numbers.
//! Its text is the message an attempt and a failed plan report; [`Refusal::code`] is the
//! [`FailureCode`] the service and the benchmark group by.

use std::fmt;

use crate::geometry::Real;
use crate::planning::plan::FailureCode;
use crate::planning::plan::cartesian::StraightStop;
use crate::planning::plan::goal::DoesNotFit;
use crate::planning::plan::search::SearchStats;
use crate::planning::rrt::RrtFailure;
use crate::robot::gripper::Inserted;

/// What the goal search did before it gave up, as every search failure reports it.
#[derive(Debug, Clone)]
pub struct SearchSummary {
    pub stats: SearchStats,
    /// Wall time of the plan so far, milliseconds.
    pub elapsed_ms: Real,
    /// The search budget (`search_time_s`) when it ran out before every candidate was tried.
    pub budget_spent_s: Option<Real>,
    /// The contacts of the first colliding IK solution ("a-b" pairs, "link-environment").
    pub collision_example: String,
}

impl fmt::Display for SearchSummary {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let s = &self.stats;
        write!(
            f,
            "{} of {} candidate directions x rolls tried in {:.0} ms",
            s.tried, s.candidates, self.elapsed_ms
        )?;
        if let Some(budget) = self.budget_spent_s {
            write!(f, " (search_time_s {budget} spent)")?;
        }
        write!(
            f,
            ": {} IK solves, {} pre-insertion poses unreachable, {} in collision",
            s.ik_solves, s.unreachable, s.in_collision
        )?;
        if !self.collision_example.is_empty() {
            write!(f, " (e.g. {})", self.collision_example)?;
        }
        write!(
            f,
            ", {} insertions and {} lifts blocked",
            s.insertion_blocked, s.lift_blocked
        )
    }
}

/// Why one arm did not plan one hole.
#[derive(Debug)]
pub enum Refusal {
    /// The arm's current state collides with itself or the approach's obstacles.
    StartInCollision { arm: String, contacts: Vec<String> },
    /// The hole's axis is too near vertical for a hooking lift, and a lift is required.
    HoleTooVertical {
        axis_from_vertical_deg: Real,
        min_lift_axis_angle_deg: Real,
    },
    /// No direction of the cone passes the cross-section through the rim.
    HoleTooNarrow {
        hole_id: usize,
        /// Why the section does not fit at normal incidence (`None`: it fits there, and
        /// passes at no roll).
        why: Option<DoesNotFit>,
        arm: String,
        inserted: Inserted,
        max_tilt_deg: Real,
        rim_depth_m: Real,
    },
    /// The job was cancelled during a stage.
    Cancelled { during: &'static str },
    /// Every reachable line's insertion is blocked; the best got this far.
    InsertionBlocked {
        best_fraction: Real,
        why: Option<StraightStop>,
        search: Box<SearchSummary>,
    },
    /// A line's insertion passed and its lift was blocked at `fraction`.
    LiftBlocked {
        fraction: Real,
        why: Option<StraightStop>,
        search: Box<SearchSummary>,
    },
    /// No line's pre-insertion pose has a collision-free IK solution.
    Unreachable {
        arm: String,
        standoff_m: Real,
        reaching_point_base: [Real; 3],
        search: Box<SearchSummary>,
    },
    /// RRT-Connect found no approach within its budget.
    ApproachNotFound {
        arm: String,
        time_s: Real,
        failure: RrtFailure,
        checks: u64,
    },
    /// The assembled plan failed its own check.
    CheckFailed { failures: String },
}

impl Refusal {
    /// The failure code this refusal is reported under.
    pub fn code(&self) -> FailureCode {
        match self {
            Refusal::StartInCollision { .. } => FailureCode::StartInCollision,
            Refusal::HoleTooVertical { .. } => FailureCode::HoleTooVertical,
            Refusal::HoleTooNarrow { .. } => FailureCode::HoleTooNarrow,
            Refusal::Cancelled { .. } => FailureCode::Cancelled,
            Refusal::InsertionBlocked { .. } => FailureCode::InsertionBlocked,
            Refusal::LiftBlocked { .. } => FailureCode::LiftBlocked,
            Refusal::Unreachable { .. } => FailureCode::Unreachable,
            Refusal::ApproachNotFound { .. } => FailureCode::ApproachNotFound,
            Refusal::CheckFailed { .. } => FailureCode::CheckFailed,
        }
    }
}

impl fmt::Display for Refusal {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Refusal::StartInCollision { arm, contacts } => write!(
                f,
                "the {arm} arm's current state is in collision: {}",
                contacts.join(", ")
            ),
            Refusal::HoleTooVertical {
                axis_from_vertical_deg,
                min_lift_axis_angle_deg,
            } => write!(
                f,
                "hole axis is {axis_from_vertical_deg:.1} deg from vertical (a lift needs at least {min_lift_axis_angle_deg} deg)"
            ),
            Refusal::HoleTooNarrow {
                hole_id,
                why,
                arm,
                inserted,
                max_tilt_deg,
                rim_depth_m,
            } => write!(
                f,
                "hole {hole_id}: {} for the {arm} arm's {}, and no direction tilted up to {max_tilt_deg} deg passes the rim ({:.0} mm deep)",
                match why {
                    Some(why) => why.to_string(),
                    None => "the cross-section passes at no roll".to_string(),
                },
                match inserted {
                    Inserted::Pair => "closed fingers",
                    Inserted::OneFinger => "open finger",
                },
                rim_depth_m * 1e3
            ),
            Refusal::Cancelled { during } => write!(f, "cancelled during the {during}"),
            Refusal::InsertionBlocked {
                best_fraction,
                why,
                search,
            } => write!(
                f,
                "insertion blocked at fraction {best_fraction:.2} at best ({}); {search}",
                text(why)
            ),
            Refusal::LiftBlocked {
                fraction,
                why,
                search,
            } => write!(
                f,
                "lift blocked at {:.0} %: {}; {search}",
                100.0 * fraction,
                text(why)
            ),
            Refusal::Unreachable {
                arm,
                standoff_m,
                reaching_point_base: p,
                search,
            } => write!(
                f,
                "the {arm} arm reaches no candidate pre-insertion pose {standoff_m:.3} m out from ({:.3}, {:.3}, {:.3}) m: {search}",
                p[0], p[1], p[2]
            ),
            Refusal::ApproachNotFound {
                arm,
                time_s,
                failure,
                checks,
            } => write!(
                f,
                "no collision-free approach for the {arm} arm within {time_s} s ({failure}, {checks} checks)"
            ),
            Refusal::CheckFailed { failures } => {
                write!(f, "the plan failed its check: {failures}")
            }
        }
    }
}

impl std::error::Error for Refusal {}

/// A stop's text, empty where the motion did not stop.
fn text(stop: &Option<StraightStop>) -> String {
    stop.as_ref().map(ToString::to_string).unwrap_or_default()
}
