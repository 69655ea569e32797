//! Caging after a one-finger insertion: with the open finger through the hole and the other
//! outside the rim, the gripper closes until the rim stops the fingers, and fingers and palm
//! form a closed curve around the rim. The certificate is topological, as Pokorny, Stork and
//! Kragic compute it for grasping objects with holes (ICRA 2013): the Gauss linking number of
//! that curve and the rim's loop is +-1 when the rim threads the gripper. The one part of the
//! curve that is not material is the gap between the fingertips; the rim slips out only through
//! it, so the certificate also compares that gap with the rim's thickness.
//!
//! Baxter's fingers are parallel: closed on a bar, the gap between them is the bar's own extent
//! across them, never less than its thickness. A one-finger cage of this gripper is therefore
//! linked and *pinched*: the rim leaves only by sliding along the fingers past their tips,
//! against the grip's friction, and the certificate says so (`caged` false, `pinched` true).

use serde::Serialize;

use crate::geometry::{Iso3, Point, Real, Vec3};
use crate::robot::gripper::FingerPair;

/// The Gauss linking number of two closed polygons (each point joined to the next and the last
/// to the first), computed exactly for polygons as the sum over segment pairs of the signed
/// solid angle their quadrilateral subtends, over 4 pi. An integer up to rounding when the
/// polygons do not meet.
pub fn linking_number(a: &[Vec3], b: &[Vec3]) -> Real {
    if a.len() < 2 || b.len() < 2 {
        return 0.0;
    }
    let mut sum = 0.0;
    for i in 0..a.len() {
        let (p1, p2) = (a[i], a[(i + 1) % a.len()]);
        for j in 0..b.len() {
            let (p3, p4) = (b[j], b[(j + 1) % b.len()]);
            sum += segment_pair_solid_angle(&p1, &p2, &p3, &p4);
        }
    }
    sum / (4.0 * std::f64::consts::PI)
}

/// The signed solid angle of segment p1-p2 against segment p3-p4: the area on the unit sphere
/// swept by the directions from a point of the first to a point of the second (the spherical
/// quadrilateral of the four corner directions), signed by the segments' handedness.
fn segment_pair_solid_angle(p1: &Vec3, p2: &Vec3, p3: &Vec3, p4: &Vec3) -> Real {
    let r13 = p3 - p1;
    let r14 = p4 - p1;
    let r23 = p3 - p2;
    let r24 = p4 - p2;
    let unit = |v: Vec3| -> Option<Vec3> {
        let n = v.norm();
        (n > 1e-15).then(|| v / n)
    };
    let (Some(n1), Some(n2), Some(n3), Some(n4)) = (
        unit(r13.cross(&r14)),
        unit(r14.cross(&r24)),
        unit(r24.cross(&r23)),
        unit(r23.cross(&r13)),
    ) else {
        return 0.0; // degenerate (coplanar or touching): contributes nothing
    };
    let asin = |x: Real| x.clamp(-1.0, 1.0).asin();
    let omega = asin(n1.dot(&n2)) + asin(n2.dot(&n3)) + asin(n3.dot(&n4)) + asin(n4.dot(&n1));
    let sign = (p4 - p3).cross(&(p2 - p1)).dot(&r13);
    if sign > 0.0 {
        omega
    } else if sign < 0.0 {
        -omega
    } else {
        0.0
    }
}

/// What closing the gripper after the insertion gives, and whether it cages the rim.
#[derive(Debug, Clone, Serialize)]
pub struct CageCertificate {
    /// The linking number of the fingers-and-palm curve at the closed pose with the rim's loop,
    /// rounded, and as computed.
    pub linking_number: i32,
    pub linking_raw: Real,
    /// Where the rim stops the fingers: each finger's travel from closed, metres (0 when nothing
    /// lies between them).
    pub closed_opening_m: Real,
    /// The gap between the fingertips at the closed pose, the one way out, metres.
    pub escape_gap_m: Real,
    /// The rim's thickness (the bar's measured depth along the hole's axis), metres.
    pub rim_thickness_m: Real,
    /// Material points seen between the fingers (what the fingers close on).
    pub points_between: usize,
    /// Linked (|Lk| = 1) and the escape gap under the rim's thickness: the rim cannot leave.
    pub caged: bool,
    /// Linked, and the fingers stopped on the rim (the gap is its own extent across them): it
    /// leaves only by sliding along them past the tips, against the grip's friction. Linked
    /// and neither caged nor pinched is loose: the closed fingers' own gap is wider than the
    /// rim (the left arm's paddles close to 16 mm).
    pub pinched: bool,
    /// How far the rim must slide along the fingers to pass their tips, metres.
    pub escape_slide_m: Real,
    pub verdict: String,
}

/// The material between the fingers, in the gripper-base frame: the y range of the target's
/// points within the fingers' x range and their length, between their inner faces.
fn between(points_gb: &[Point], open: &FingerPair) -> Option<(Real, Real, Real, usize)> {
    let (y0, y1) = {
        let [a, b] = open.inner_face_y_m;
        (a.min(b), a.max(b))
    };
    let mut lo = Real::MAX;
    let mut hi = Real::MIN;
    let mut z_lo = Real::MAX;
    let mut n = 0;
    for p in points_gb {
        if p.x < open.x_range_m[0]
            || p.x > open.x_range_m[1]
            || p.z < open.root_z_m
            || p.z > open.tip_z_m
            || p.y <= y0
            || p.y >= y1
        {
            continue;
        }
        lo = lo.min(p.y);
        hi = hi.max(p.y);
        z_lo = z_lo.min(p.z);
        n += 1;
    }
    (n > 0).then_some((lo, hi, z_lo, n))
}

/// Closes the gripper at `base_from_gripper_base` (the pose where the insertion ends) on the
/// target's points and certifies the result against `rim_loop` (the opening's outline, base
/// frame). `pair_at` gives the finger pair at an opening; `opening_m` is the open one.
pub fn certify(
    pair_at: &dyn Fn(Real) -> Option<FingerPair>,
    opening_m: Real,
    base_from_gripper_base: &Iso3,
    target_points: &[Point],
    rim_loop: &[Vec3],
    rim_thickness_m: Real,
) -> Option<CageCertificate> {
    let open = pair_at(opening_m)?;
    let closed0 = pair_at(0.0)?;
    let inv = base_from_gripper_base.inverse();
    let local: Vec<Point> = target_points.iter().map(|p| inv * p).collect();
    let found = between(&local, &open);
    // The fingers close symmetrically; the first to touch pushes the rim until the other
    // touches, so at the end the material is centred between them and its extent across them is
    // the gap. In the gripper's frame that is the loop moved by the material's offset.
    let (closed, closed_opening_m, offset_y, slide_m, n) = match found {
        Some((lo, hi, z_lo, n)) => {
            let extent = hi - lo;
            let o = (0.5 * (extent - closed0.gap_m())).clamp(0.0, opening_m);
            let c = pair_at(o)?;
            let mid_fingers = 0.5 * (c.inner_face_y_m[0] + c.inner_face_y_m[1]);
            let slide_m = c.tip_z_m - z_lo;
            (c, o, 0.5 * (lo + hi) - mid_fingers, slide_m, n)
        }
        None => (closed0, 0.0, 0.0, 0.0, 0),
    };
    let gap_m = closed.gap_m();
    let curve: Vec<Vec3> = closed
        .loop_points()
        .iter()
        .map(|p| (base_from_gripper_base * Point::new(p[0], p[1] + offset_y, p[2])).coords)
        .collect();
    let lk = linking_number(&curve, rim_loop);
    let linked = (lk.abs() - 1.0).abs() < 0.1;
    let caged = linked && gap_m < rim_thickness_m;
    // Stopped by the rim before the fingers' own closed gap: they grip it.
    let pinched = linked && !caged && closed_opening_m > 0.0;
    let verdict = if caged {
        format!(
            "caged: the rim threads the gripper (linking number {lk:+.0}) and the {:.1} mm gap between the fingertips is under its {:.1} mm thickness",
            gap_m * 1e3,
            rim_thickness_m * 1e3
        )
    } else if pinched {
        format!(
            "linked and pinched: the rim threads the gripper (linking number {lk:+.0}); the fingers close on it at a {:.1} mm gap (its thickness {:.1} mm), so it leaves only by sliding {:.0} mm along the fingers past their tips, against the grip's friction",
            gap_m * 1e3,
            rim_thickness_m * 1e3,
            slide_m * 1e3
        )
    } else if linked {
        format!(
            "linked, loose: the rim threads the gripper (linking number {lk:+.0}) but the closed fingers leave a {:.1} mm gap on a rim {:.1} mm thick, so it can slide {:.0} mm along the fingers and out past their tips",
            gap_m * 1e3,
            rim_thickness_m * 1e3,
            slide_m * 1e3
        )
    } else if n == 0 {
        format!(
            "not caged: nothing of the target lies between the fingers (linking number {lk:.2})"
        )
    } else {
        format!("not caged: the rim does not thread the gripper (linking number {lk:.2})")
    };
    Some(CageCertificate {
        linking_number: lk.round() as i32,
        linking_raw: lk,
        closed_opening_m,
        escape_gap_m: gap_m,
        rim_thickness_m,
        points_between: n,
        caged,
        pinched,
        escape_slide_m: slide_m,
        verdict,
    })
}

/// A closed loop of `n` points on the ellipse of a hole: centre, unit axis, unit long axis,
/// full width and length, metres.
pub fn ellipse_loop(
    centre: &Vec3,
    axis: &Vec3,
    long_axis: &Vec3,
    width_m: Real,
    length_m: Real,
    n: usize,
) -> Vec<Vec3> {
    let u = (long_axis - axis * axis.dot(long_axis)).normalize();
    let v = axis.cross(&u).normalize();
    (0..n)
        .map(|k| {
            let a = std::f64::consts::TAU * k as Real / n as Real;
            centre + u * (0.5 * length_m * a.cos()) + v * (0.5 * width_m * a.sin())
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn circle(centre: Vec3, u: Vec3, v: Vec3, r: Real, n: usize) -> Vec<Vec3> {
        (0..n)
            .map(|k| {
                let a = std::f64::consts::TAU * k as Real / n as Real;
                centre + u * (r * a.cos()) + v * (r * a.sin())
            })
            .collect()
    }

    #[test]
    fn hopf_linked_circles_link_once_and_apart_circles_not_at_all() {
        let (x, y, z) = (Vec3::x(), Vec3::y(), Vec3::z());
        for n in [8, 24, 96] {
            let a = circle(Vec3::zeros(), x, y, 1.0, n);
            // Through the first's disc: centred on its rim, in the x-z plane.
            let b = circle(Vec3::new(1.0, 0.0, 0.0), x, z, 1.0, n);
            let lk = linking_number(&a, &b);
            assert!((lk.abs() - 1.0).abs() < 1e-9, "n {n}: {lk}");
            // Reversing one loop flips the sign.
            let rev: Vec<Vec3> = b.iter().rev().copied().collect();
            assert!((linking_number(&a, &rev) + lk).abs() < 1e-9);
            // Moved apart: unlinked.
            let c = circle(Vec3::new(3.0, 0.0, 0.0), x, z, 1.0, n);
            assert!(linking_number(&a, &c).abs() < 1e-9, "n {n}");
            // Side by side in one plane: unlinked.
            let d = circle(Vec3::new(0.5, 0.0, 0.0), x, y, 0.3, n);
            assert!(linking_number(&a, &d).abs() < 1e-9, "n {n}");
        }
    }

    /// A gripper of two 10 x 10 mm fingers 60 mm long, their inner faces `gap` apart about
    /// y = 0 (each finger's travel `o` from a closed gap of 2 mm).
    fn pair(o: Real) -> Option<FingerPair> {
        let half = 0.001 + o;
        Some(FingerPair {
            centre_xy_m: [[0.0, -half - 0.005], [0.0, half + 0.005]],
            root_z_m: 0.0,
            tip_z_m: 0.06,
            inner_face_y_m: [-half, half],
            x_range_m: [-0.005, 0.005],
        })
    }

    /// A torus of 40 mm centre-line radius and 6 mm tube in the x-z plane (axis y) centred at
    /// `c`: its inner rim (radius 34 mm) and surface points.
    fn torus_at(c: Vec3) -> (Vec<Vec3>, Vec<Point>) {
        let (x, z) = (Vec3::x(), Vec3::z());
        let rim = circle(c, x, z, 0.034, 64);
        let mut pts = Vec::new();
        for i in 0..96 {
            let a = std::f64::consts::TAU * i as Real / 96.0;
            let radial = x * a.cos() + z * a.sin();
            for j in 0..24 {
                let b = std::f64::consts::TAU * j as Real / 24.0;
                let p = c + radial * (0.04 + 0.006 * b.cos()) + Vec3::y() * (0.006 * b.sin());
                pts.push(Point::from(p));
            }
        }
        (rim, pts)
    }

    #[test]
    fn a_gripper_closed_around_a_torus_tube_is_linked_and_one_beside_it_is_not() {
        // The gripper's fingers along z, closing along y. The torus stands in the x-z plane
        // (its axis y), its lowest stretch of tube running along x between the fingers at their
        // middle height: the fingers straddle the tube.
        let gb = Iso3::identity();
        // The tube's lowest point (x = 0, z = c.z - 0.04) at z = 0.03, y = 0, running along x.
        let c = Vec3::new(0.0, 0.0, 0.07);
        let (rim, pts) = torus_at(c);
        // Open 10 mm a finger: the 12 mm tube lies between the 22 mm apart inner faces.
        let cert = certify(&pair, 0.010, &gb, &pts, &rim, 0.012).unwrap();
        assert_eq!(cert.linking_number.abs(), 1, "{cert:?}");
        // The fingers stop on the tube: a 12 mm gap.
        assert!((cert.escape_gap_m - 0.012).abs() < 0.001, "{cert:?}");
        assert!(cert.pinched && !cert.caged, "{cert:?}");
        // The same rim with a gap under its thickness would be caged.
        let narrower = certify(&pair, 0.010, &gb, &pts, &rim, 0.02).unwrap();
        assert!(narrower.caged, "{narrower:?}");
        // Beside it: the torus 10 cm away along x, nothing between the fingers, unlinked.
        let (rim_b, pts_b) = torus_at(Vec3::new(0.1, 0.0, 0.07));
        let beside = certify(&pair, 0.010, &gb, &pts_b, &rim_b, 0.012).unwrap();
        assert_eq!(beside.linking_number, 0, "{beside:?}");
        assert!(!beside.caged && !beside.pinched);
        // Both fingers inside the hole (the torus lifted so the tube is above the tips'
        // height band): not linked either.
        let (rim_c, pts_c) = torus_at(Vec3::new(0.0, 0.0, 0.12));
        let inside = certify(&pair, 0.010, &gb, &pts_c, &rim_c, 0.012).unwrap();
        assert_eq!(inside.linking_number, 0, "{inside:?}");
    }
}
