//! The insertion's direction and roll: the cone's candidate lines through the rim ranked by
//! cost, the tool orientation of a line and roll, and the hooking lift's direction.

use nalgebra::{Rotation3, UnitQuaternion};

use crate::geometry::{Real, Vec3};
use crate::planning::cone;
use crate::planning::plan::PlanOptions;
use crate::planning::plan::goal::{Goal, hole_depth_m, v3};

/// Tool orientation with z along `n` and the tool axis `long_in_tool` (x or y) along the part
/// of `long` perpendicular to `n`, turned by `roll` about `n`.
pub(super) fn tool_rotation(
    n: &Vec3,
    long: &Vec3,
    long_is_y: bool,
    roll: Real,
) -> UnitQuaternion<Real> {
    let mut l = long - n * n.dot(long);
    if l.norm() < 1e-6 {
        l = crate::geometry::any_perpendicular(n);
    }
    let l = l.normalize();
    let l = UnitQuaternion::from_axis_angle(&nalgebra::Unit::new_normalize(*n), roll) * l;
    let (x, y) = if long_is_y {
        (l.cross(n), l)
    } else {
        (l, n.cross(&l))
    };
    UnitQuaternion::from_rotation_matrix(&Rotation3::from_basis_unchecked(&[x, y, *n]))
}

/// One insertion line and roll the search may try: the direction u (from the robot's side
/// through the hole), its tilt from the hole's axis and azimuth about it, the roll, and the
/// cone's clearance for the cross-section along it.
#[derive(Debug, Clone, Copy)]
pub(super) struct Candidate {
    pub(super) u: Vec3,
    /// Entered from the side opposite to equation 1's.
    pub(super) flipped: bool,
    pub(super) tilt_deg: Real,
    pub(super) azimuth_deg: Real,
    pub(super) roll_offset_deg: Real,
    pub(super) roll_rad: Real,
    pub(super) long_is_y: bool,
    /// Extra margin per side beyond `width_margin_m` with which the section passes, metres.
    pub(super) clearance_m: Real,
    pub(super) cost: Real,
}

/// The cone's candidates, cheapest first. Directions: the axis, then tilts of
/// `tilt_step_deg` up to `max_tilt_deg` at azimuths every `azimuth_step_deg`, on equation 1's
/// side and (with `both_sides`) the other; rolls as before (the wide side along the hole's
/// long axis, `roll_samples_each_side` offsets of `roll_step_deg` each way, and each turned by
/// 180 degrees). A candidate is kept when the cross-section grown by `width_margin_m` passes
/// the rim along it. Cost (lower first): tilt / 10 deg + |roll offset| / 60 deg + 4 for the
/// other side - extra clearance / 2 mm (capped at 5 mm) + the finger's slope below the
/// horizontal / 5 deg (a finger that points down lets what it lifts slide off its tip: the
/// physics replay showed rings doing so).
pub(super) fn insertion_candidates(
    hole: &Goal,
    n_eq1: &Vec3,
    section_in_tool: &[Real; 4],
    opts: &PlanOptions,
) -> Vec<Candidate> {
    let b = *section_in_tool;
    let long_is_y = (b[3] - b[2]) >= (b[1] - b[0]);
    let long = v3(hole.long_axis);
    let mut offsets = vec![0.0];
    for k in 1..=opts.roll_samples_each_side {
        let d = k as Real * opts.roll_step_deg;
        offsets.push(d);
        offsets.push(-d);
    }
    let offsets: Vec<Real> = offsets
        .iter()
        .copied()
        .chain(offsets.iter().map(|o| o + 180.0))
        .collect();
    let mut out = Vec::new();
    let sides: &[bool] = if opts.both_sides {
        &[false, true]
    } else {
        &[false]
    };
    for &flipped in sides {
        let axis = if flipped { -n_eq1 } else { *n_eq1 };
        let mut opening = cone::Opening {
            axis,
            long_axis: long,
            length_m: hole.length_m.max(hole.width_m),
            width_m: hole.width_m,
            depth_m: hole_depth_m(hole, opts),
            outline: Vec::new(),
        };
        let p_l = v3(hole.reaching_point);
        let outline: Vec<Vec3> = hole.outline_m.iter().map(|p| v3(*p) - p_l).collect();
        opening.set_outline(&outline);
        let n_tilts = (opts.max_tilt_deg / opts.tilt_step_deg).floor() as usize;
        for it in 0..=n_tilts {
            let tilt_deg = it as Real * opts.tilt_step_deg;
            let azimuths: Vec<Real> = if it == 0 {
                vec![0.0]
            } else {
                let n_az = (360.0_f64 / opts.azimuth_step_deg).round().max(1.0) as usize;
                (0..n_az)
                    .map(|k| k as Real * 360.0 / n_az as Real)
                    .collect()
            };
            for az in azimuths {
                let u = opening.direction(tilt_deg.to_radians(), az.to_radians());
                for &off in &offsets {
                    let roll_rad = off.to_radians();
                    let (x, y) = cone::tool_axes(&u, &long, long_is_y, roll_rad);
                    let section = cone::Section { x, y, bounds_m: b };
                    let Some(clear) = opening.clearance(&u, &section, opts.width_margin_m + 0.005)
                    else {
                        continue;
                    };
                    if clear < opts.width_margin_m {
                        continue;
                    }
                    let extra = clear - opts.width_margin_m;
                    let roll_from_aligned = {
                        let r = off.rem_euclid(180.0);
                        r.min(180.0 - r)
                    };
                    let droop_deg = (-u.z).clamp(0.0, 1.0).asin().to_degrees();
                    let cost = tilt_deg / 10.0
                        + roll_from_aligned / 60.0
                        + if flipped { 4.0 } else { 0.0 }
                        - extra.min(0.005) * 1e3 / 2.0
                        + droop_deg / 5.0;
                    out.push(Candidate {
                        u,
                        flipped,
                        tilt_deg,
                        azimuth_deg: az,
                        roll_offset_deg: off,
                        roll_rad,
                        long_is_y,
                        clearance_m: clear,
                        cost,
                    });
                }
            }
        }
    }
    out.sort_by(|x, y| x.cost.total_cmp(&y.cost));
    out
}

/// The hooking lift's direction: up, with the part along the hole's axis removed, so the
/// finger rises against the upper rim (the paper's lift); when the finger is tilted so that
/// this would also draw it back out along its own axis, that part is removed too (the lift is
/// then perpendicular to the finger). `None` when nothing of "up" is left.
pub(super) fn lift_direction(u: &Vec3, axis: &Vec3) -> Option<Vec3> {
    let up = Vec3::z();
    let mut d = up - axis * axis.dot(&up);
    if d.norm() < 1e-6 {
        return None;
    }
    d = d.normalize();
    if d.dot(u) < 0.0 {
        d -= u * d.dot(u);
        if d.norm() < 1e-6 {
            return None;
        }
        d = d.normalize();
    }
    Some(d)
}

/// The pitch of a unit direction above the horizontal, degrees (negative: pointing down).
pub(super) fn pitch_deg(dir: &Vec3) -> Real {
    dir.z.clamp(-1.0, 1.0).asin().to_degrees()
}

/// Most the hooking lift turns the finger tip up, degrees.
pub(super) const MAX_LIFT_TURN_DEG: Real = 45.0;

/// The hooking lift's turn: about the horizontal axis across the finger (u x up), by what
/// raises the finger from its pitch to `tip_up_deg` above the horizontal, at most
/// [`MAX_LIFT_TURN_DEG`], so that what the lift takes on the finger slides towards the palm,
/// not off the tip. `None` when the finger already points that high, when `tip_up_deg` is 0,
/// or when the finger is within a degree of vertical (no axis across it is horizontal).
pub(super) fn lift_turn(u: &Vec3, tip_up_deg: Real) -> Option<UnitQuaternion<Real>> {
    if tip_up_deg <= 0.0 {
        return None;
    }
    let across = u.cross(&Vec3::z());
    if across.norm() < 1f64.to_radians().sin() {
        return None;
    }
    let turn_deg = (tip_up_deg - pitch_deg(u)).min(MAX_LIFT_TURN_DEG);
    (turn_deg > 0.5).then(|| {
        UnitQuaternion::from_axis_angle(
            &nalgebra::Unit::new_normalize(across),
            turn_deg.to_radians(),
        )
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A level finger turns tip up by the asked pitch; one pointing down 30 degrees by at most
    /// the cap; one already pointing up, or vertical, does not turn.
    #[test]
    fn the_lift_turns_a_level_or_lowered_finger_tip_up() {
        let level = Vec3::new(0.6, 0.8, 0.0);
        let t = lift_turn(&level, 20.0).expect("a level finger turns");
        let turned = t * level;
        assert!(
            (turned.z.asin().to_degrees() - 20.0).abs() < 1e-9,
            "{turned:?}"
        );
        // The turn keeps the finger's heading (it is about a horizontal axis across it).
        assert!((turned.x.atan2(turned.y) - level.x.atan2(level.y)).abs() < 1e-9);
        let a = 30f64.to_radians();
        let down = Vec3::new(a.cos(), 0.0, -a.sin());
        let t = lift_turn(&down, 20.0).expect("a lowered finger turns");
        assert!(((t * down).z.asin().to_degrees() - (MAX_LIFT_TURN_DEG - 30.0)).abs() < 1e-9);
        let up = Vec3::new(0.0, a.cos(), a.sin());
        assert!(lift_turn(&up, 20.0).is_none());
        assert!(lift_turn(&Vec3::z(), 20.0).is_none());
        assert!(lift_turn(&level, 0.0).is_none());
    }

    /// A 90 mm round hole whose axis rises 20 degrees towards the robot: entering along the
    /// axis points the finger 20 degrees down, and the cheapest candidate is a tilted entry
    /// that keeps the finger level or above.
    #[test]
    fn the_cheapest_entry_does_not_point_the_finger_down_when_the_cone_allows() {
        let a = 20f64.to_radians();
        // The hole's axis from the robot's side through the hole: away (+x) and down.
        let n_eq1 = Vec3::new(a.cos(), 0.0, -a.sin());
        let hole = Goal {
            id: 0,
            reaching_point: [0.8, 0.0, 0.0],
            normal: [n_eq1.x, n_eq1.y, n_eq1.z],
            long_axis: [0.0, 1.0, 0.0],
            width_m: 0.09,
            length_m: 0.09,
            depth_m: Some(0.008),
            outline_m: Vec::new(),
        };
        // A finger's section, 16 x 20 mm.
        let section = [-0.008, 0.008, -0.01, 0.01];
        let c = insertion_candidates(&hole, &n_eq1, &section, &PlanOptions::default());
        let along_axis = c
            .iter()
            .find(|c| c.tilt_deg == 0.0)
            .expect("the axis passes");
        assert!(along_axis.u.z < -0.3);
        let best = &c[0];
        assert!(best.tilt_deg >= 20.0, "{best:?}");
        assert!(best.u.z >= -1e-9, "the finger points down: {:?}", best.u);
        assert!(best.cost < along_axis.cost);
    }
}
