//! What a plan aims at: the goal (a detected hole or, in evaluation, a true one), whether a
//! finger's cross-section fits its opening, and the rim depth the cone and the insertion assume.

use serde::Serialize;

use crate::geometry::{Real, Vec3};
use crate::planning::plan::PlanOptions;
use crate::robot::gripper::CrossSection;

pub(super) fn v3(a: [Real; 3]) -> Vec3 {
    Vec3::new(a[0], a[1], a[2])
}

/// What the plan aims at, base frame: a detected hole, or (for evaluation) a true one.
#[derive(Debug, Clone, Serialize)]
pub struct Goal {
    pub id: usize,
    /// Reaching point p_l, metres.
    pub reaching_point: [Real; 3],
    /// Hole axis n_r (either sign; equation 1 picks it).
    pub normal: [Real; 3],
    /// Unit long axis of the hole.
    pub long_axis: [Real; 3],
    /// Inscribed circle diameter and extent along the long axis, metres.
    pub width_m: Real,
    pub length_m: Real,
    /// Depth of the rim's material along the axis, metres, when measured.
    pub depth_m: Option<Real>,
    /// Points around the opening, in order (the detected contour, or the true outline),
    /// metres; empty where only the ellipse of `width_m` x `length_m` is known.
    #[serde(skip)]
    pub outline_m: Vec<[Real; 3]>,
}

/// Why a cross-section does not fit a hole's opening at normal incidence, in metres.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DoesNotFit {
    #[error(
        "{:.1} mm wide, narrower than {:.1} mm ({:.1} mm + {:.1} mm on each side)",
        .hole_width_m * 1e3, .needed_width_m * 1e3, .section_width_m * 1e3, .margin_m * 1e3
    )]
    Narrower {
        hole_width_m: Real,
        needed_width_m: Real,
        section_width_m: Real,
        margin_m: Real,
    },
    #[error(
        "the {:.1} x {:.1} mm cross-section ({:.1} x {:.1} mm + {:.1} mm on each side) does not fit inside the {:.1} x {:.1} mm opening taken as an ellipse: its corners reach {:.2} of the ellipse's radius",
        .grown_m[0] * 1e3, .grown_m[1] * 1e3, .section_m[0] * 1e3, .section_m[1] * 1e3,
        .margin_m * 1e3, .opening_m[0] * 1e3, .opening_m[1] * 1e3, .corner_reach
    )]
    CornersOutside {
        /// Width and length of the grown section, of the section, and of the opening.
        grown_m: [Real; 2],
        section_m: [Real; 2],
        opening_m: [Real; 2],
        margin_m: Real,
        /// How far the grown rectangle's corners reach, in the ellipse's radius.
        corner_reach: Real,
    },
}

/// Whether the passable cross-section (w x l) grown by `margin_m` on every side fits the hole,
/// modelled as the ellipse of its long extent and its width (inscribed circle): the hole must
/// be at least w + 2 margin wide, and the grown rectangle, long sides along the long axis (the
/// roll aligns them), must lie inside the ellipse: (l/L)^2 + (w/W)^2 <= 1. For a round hole this
/// is "the diagonal fits the diameter"; for a half-disc it is exact.
///
/// # Errors
/// Why not, with the numbers.
pub fn cross_section_fits(
    goal: &Goal,
    cross: &CrossSection,
    margin_m: Real,
) -> Result<(), DoesNotFit> {
    let w = cross.width_m + 2.0 * margin_m;
    let l = cross.length_m + 2.0 * margin_m;
    let big_w = goal.width_m;
    let big_l = goal.length_m.max(big_w);
    if big_w < w {
        return Err(DoesNotFit::Narrower {
            hole_width_m: big_w,
            needed_width_m: w,
            section_width_m: cross.width_m,
            margin_m,
        });
    }
    let fill = (l / big_l).powi(2) + (w / big_w).powi(2);
    if fill <= 1.0 {
        return Ok(());
    }
    Err(DoesNotFit::CornersOutside {
        grown_m: [w, l],
        section_m: [cross.width_m, cross.length_m],
        opening_m: [big_w, big_l],
        margin_m,
        corner_reach: fill.sqrt(),
    })
}

/// Depth of the hole's rim along its axis: the measured one, else `rim_depth_m`.
pub(super) fn hole_depth_m(hole: &Goal, opts: &PlanOptions) -> Real {
    hole.depth_m
        .map_or(opts.rim_depth_m, |d| d.max(MIN_MEASURED_RIM_DEPTH_M))
}

/// A measured rim depth is taken as at least this (metres): about three pixels of a Kinect at
/// 1 m, below which the band's width is not resolved.
const MIN_MEASURED_RIM_DEPTH_M: Real = 0.006;
