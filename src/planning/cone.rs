//! The admissible insertion cone: the straight lines along which the finger's cross-section,
//! grown by the margin, passes through a hole's rim.
//!
//! The opening is modelled in its own plane as an ellipse (the hole's width across, its
//! length along the long axis) extruded through the rim's depth `d` along the axis n. A line
//! along u, tilted by theta from n towards the in-plane azimuth phi, enters the slab at one
//! face and leaves it at the other, shifted by d tan(theta) along phi: it passes when it lies
//! inside the ellipse at both faces. The cross-section (a rectangle in the plane normal to u,
//! the tool's x and y axes) is carried along the line, so its corners are projected along u
//! onto both faces; with the line through the ellipse's centre at mid-depth, the rectangle
//! passes when every corner, shifted by +-(d/2) tan(theta) along phi, is inside the ellipse
//! (the ellipse and the rectangle are convex, so the corners decide). The clearance of a
//! direction is the largest extra margin per side with which it still passes.
//!
//! Where the opening's outline is known (the detected contour, or the true outline in
//! evaluation), the section also passes when it lies inside that polygon at both faces: the
//! ellipse of a mug's D-shaped opening (centred on its largest circle) leaves out the corners
//! along the wall that a flat finger passes through. Inside a polygon means every corner inside
//! and no vertex of the polygon inside the section (the section is convex).

use crate::geometry::{Real, Vec3};

/// A hole as the cone sees it: its frame and size.
#[derive(Debug, Clone)]
pub struct Opening {
    /// Unit axis, pointing from the robot's side through the hole.
    pub axis: Vec3,
    /// Unit long axis, perpendicular to `axis`.
    pub long_axis: Vec3,
    /// Full extent along the long axis and across it, metres.
    pub length_m: Real,
    pub width_m: Real,
    /// Depth of the rim's material along the axis, metres.
    pub depth_m: Real,
    /// The outline in the opening's plane (long, across), metres from the line's point; empty
    /// where only the ellipse is known. See [`Opening::set_outline`].
    pub outline: Vec<[Real; 2]>,
}

/// Most vertices of an outline the cone tests (a contour is thinned to about this many).
const MAX_OUTLINE_VERTICES: usize = 64;

/// The finger's cross-section: a rectangle in the tool's x-y plane.
#[derive(Debug, Clone, Copy)]
pub struct Section {
    /// Unit tool axes in the base frame (x, y; z is the insertion direction).
    pub x: Vec3,
    pub y: Vec3,
    /// Extent in the tool frame: x from, x to, y from, y to, metres (the tool point need not be
    /// its centre: one open finger sits to one side).
    pub bounds_m: [Real; 4],
}

impl Section {
    /// A rectangle centred on the tool point.
    pub fn centred(x: Vec3, y: Vec3, size_x_m: Real, size_y_m: Real) -> Self {
        Section {
            x,
            y,
            bounds_m: [
                -0.5 * size_x_m,
                0.5 * size_x_m,
                -0.5 * size_y_m,
                0.5 * size_y_m,
            ],
        }
    }
}

impl Opening {
    /// In-plane axes (long, across).
    fn frame(&self) -> (Vec3, Vec3) {
        let e1 = (self.long_axis - self.axis * self.axis.dot(&self.long_axis)).normalize();
        let e2 = self.axis.cross(&e1);
        (e1, e2)
    }

    /// The direction tilted by `tilt_rad` from the axis towards azimuth `azimuth_rad`
    /// (measured from the long axis about the axis).
    pub fn direction(&self, tilt_rad: Real, azimuth_rad: Real) -> Vec3 {
        let (e1, e2) = self.frame();
        let side = e1 * azimuth_rad.cos() + e2 * azimuth_rad.sin();
        (self.axis * tilt_rad.cos() + side * tilt_rad.sin()).normalize()
    }

    /// Sets the outline from points around the opening (base-frame offsets from the line's
    /// point, in order along it), projected along the axis into the plane and thinned to at
    /// most [`MAX_OUTLINE_VERTICES`]. Fewer than three points leave the ellipse alone.
    pub fn set_outline(&mut self, offsets: &[Vec3]) {
        self.outline.clear();
        if offsets.len() < 3 {
            return;
        }
        let (e1, e2) = self.frame();
        let stride = offsets.len().div_ceil(MAX_OUTLINE_VERTICES);
        self.outline = offsets
            .iter()
            .step_by(stride)
            .map(|p| [p.dot(&e1), p.dot(&e2)])
            .collect();
        if self.outline.len() < 3 {
            self.outline.clear();
        }
    }

    /// The section's corners grown by `margin_m`, projected along `u` onto the two faces of
    /// the rim, in the plane's (long, across) coordinates, in order around the section;
    /// `None` when `u` runs along the plane.
    fn corners_at_faces(
        &self,
        u: &Vec3,
        section: &Section,
        margin_m: Real,
    ) -> Option<[[[Real; 2]; 4]; 2]> {
        let cos_t = u.dot(&self.axis);
        if cos_t <= 1e-3 {
            return None;
        }
        let (e1, e2) = self.frame();
        // The shift of the line between mid-depth and each face, in the plane.
        let lateral = u - self.axis * cos_t;
        let shift = lateral * (0.5 * self.depth_m / cos_t);
        let r = section.bounds_m;
        let (x0, x1, y0, y1) = (
            r[0] - margin_m,
            r[1] + margin_m,
            r[2] - margin_m,
            r[3] + margin_m,
        );
        let mut out = [[[0.0; 2]; 4]; 2];
        for (k, (cx, cy)) in [(x0, y0), (x0, y1), (x1, y1), (x1, y0)]
            .into_iter()
            .enumerate()
        {
            let p = section.x * cx + section.y * cy;
            // Projected along u onto the mid-plane.
            let p = p - u * (p.dot(&self.axis) / cos_t);
            for (f, face) in [1.0, -1.0].into_iter().enumerate() {
                let q = p + shift * face;
                out[f][k] = [q.dot(&e1), q.dot(&e2)];
            }
        }
        Some(out)
    }

    /// Whether the section grown by `margin_m` per side passes along `u` (through the centre).
    pub fn passes(&self, u: &Vec3, section: &Section, margin_m: Real) -> bool {
        let Some(faces) = self.corners_at_faces(u, section, margin_m) else {
            return false;
        };
        let (a, b) = (0.5 * self.length_m.max(self.width_m), 0.5 * self.width_m);
        let in_ellipse = b > 0.0
            && faces
                .iter()
                .flatten()
                .all(|[x, y]| (x / a).powi(2) + (y / b).powi(2) <= 1.0);
        in_ellipse || (self.outline.len() >= 3 && faces.iter().all(|q| self.holds_quad(q)))
    }

    /// Whether the outline holds the convex quadrilateral `q`: its corners inside, and no
    /// vertex of the outline inside it.
    fn holds_quad(&self, q: &[[Real; 2]; 4]) -> bool {
        if !q.iter().all(|c| inside_polygon(&self.outline, c)) {
            return false;
        }
        let cross = |a: &[Real; 2], b: &[Real; 2], p: &[Real; 2]| {
            (b[0] - a[0]) * (p[1] - a[1]) - (b[1] - a[1]) * (p[0] - a[0])
        };
        !self.outline.iter().any(|v| {
            let s: Vec<Real> = (0..4).map(|k| cross(&q[k], &q[(k + 1) % 4], v)).collect();
            s.iter().all(|&x| x > 0.0) || s.iter().all(|&x| x < 0.0)
        })
    }

    /// The largest extra margin per side (metres, up to `cap_m`) with which the section passes
    /// along `u`; `None` when it does not pass even with none.
    pub fn clearance(&self, u: &Vec3, section: &Section, cap_m: Real) -> Option<Real> {
        if !self.passes(u, section, 0.0) {
            return None;
        }
        if self.passes(u, section, cap_m) {
            return Some(cap_m);
        }
        let (mut lo, mut hi) = (0.0, cap_m);
        for _ in 0..20 {
            let mid = 0.5 * (lo + hi);
            if self.passes(u, section, mid) {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        Some(lo)
    }
}

/// Whether `p` is inside the closed polygon `poly` (even-odd rule).
fn inside_polygon(poly: &[[Real; 2]], p: &[Real; 2]) -> bool {
    let mut inside = false;
    let mut j = poly.len() - 1;
    for i in 0..poly.len() {
        let (a, b) = (poly[i], poly[j]);
        if (a[1] > p[1]) != (b[1] > p[1]) {
            let x = a[0] + (p[1] - a[1]) / (b[1] - a[1]) * (b[0] - a[0]);
            if p[0] < x {
                inside = !inside;
            }
        }
        j = i;
    }
    inside
}

/// The tool's x and y axes for insertion direction `u`, with the tool axis `long_in_tool` (y
/// when `long_is_y`) along the part of `long` perpendicular to `u`, turned by `roll` about `u`.
pub fn tool_axes(u: &Vec3, long: &Vec3, long_is_y: bool, roll_rad: Real) -> (Vec3, Vec3) {
    let mut l = long - u * u.dot(long);
    if l.norm() < 1e-6 {
        l = crate::geometry::any_perpendicular(u);
    }
    let l = l.normalize();
    let l =
        nalgebra::UnitQuaternion::from_axis_angle(&nalgebra::Unit::new_normalize(*u), roll_rad) * l;
    if long_is_y {
        (l.cross(u), l)
    } else {
        (l, u.cross(&l))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn disc(d_m: Real, depth_m: Real) -> Opening {
        Opening {
            axis: Vec3::x(),
            long_axis: Vec3::y(),
            length_m: d_m,
            width_m: d_m,
            depth_m,
            outline: Vec::new(),
        }
    }

    /// Largest tilt (degrees, 0.1-degree steps) at which `section` passes towards azimuth 0.
    fn max_tilt_deg(o: &Opening, size_x: Real, size_y: Real) -> Real {
        let mut best = -1.0;
        for k in 0..900 {
            let t = (k as Real * 0.1).to_radians();
            let u = o.direction(t, 0.0);
            // The thin side (x) in the plane of the tilt.
            let (x, y) = tool_axes(&u, &Vec3::y(), true, 0.0);
            let s = Section::centred(x, y, size_x, size_y);
            if o.passes(&u, &s, 0.0) {
                best = k as Real * 0.1;
            }
        }
        best
    }

    #[test]
    fn a_thin_finger_through_a_disc_matches_the_hand_bound() {
        // A disc of radius R and depth d, a finger of width w (in the tilt plane) and no
        // length: it passes while w + d sin(theta) <= 2 R cos(theta).
        let (r, d, w) = (0.03, 0.012, 0.02);
        let o = disc(2.0 * r, d);
        let got = max_tilt_deg(&o, 1e-6, w);
        // Solve w + d sin t = 2 r cos t by bisection.
        let f = |t: Real| w + d * t.sin() - 2.0 * r * t.cos();
        let (mut lo, mut hi) = (0.0, std::f64::consts::FRAC_PI_2);
        for _ in 0..60 {
            let m = 0.5 * (lo + hi);
            if f(m) <= 0.0 {
                lo = m;
            } else {
                hi = m;
            }
        }
        let want = lo.to_degrees();
        assert!(
            (got - want).abs() < 0.3,
            "max tilt {got:.2} deg, hand bound {want:.2} deg"
        );
        // At normal incidence the margin m grows both sides: the corner (m, w/2 + m) reaches
        // the circle when m^2 + (w/2 + m)^2 = R^2.
        let (x, y) = tool_axes(&Vec3::x(), &Vec3::y(), true, 0.0);
        let s = Section::centred(x, y, 0.0, w);
        let c = o.clearance(&Vec3::x(), &s, 0.05).unwrap();
        let h = 0.5 * w;
        let want = 0.5 * (-h + (2.0 * r * r - h * h).sqrt());
        assert!((c - want).abs() < 1e-5, "clearance {c}, hand {want}");
    }

    #[test]
    fn a_rectangle_needs_the_ellipse_and_depth_narrows_the_cone() {
        // 60 x 30 mm opening; a 20 x 40 mm section fits only with its long side along the
        // long axis, and a deeper rim admits less tilt.
        let mut o = Opening {
            axis: Vec3::x(),
            long_axis: Vec3::z(),
            length_m: 0.06,
            width_m: 0.03,
            depth_m: 0.0,
            outline: Vec::new(),
        };
        let sec = |u: &Vec3, long_is_y: bool| {
            let (x, y) = tool_axes(u, &Vec3::z(), long_is_y, 0.0);
            Section::centred(x, y, 0.02, 0.04)
        };
        let u = Vec3::x();
        assert!(!o.passes(&u, &sec(&u, false), 0.0));
        // Corners at (20, 10) mm of a (30, 15) mm ellipse: 0.44 + 0.44 < 1.
        assert!(o.passes(&u, &sec(&u, true), 0.0));
        let tilt_at = |o: &Opening| {
            (0..80)
                .rev()
                .find(|&k| {
                    let u = o.direction((k as Real).to_radians(), std::f64::consts::FRAC_PI_2);
                    o.passes(&u, &sec(&u, true), 0.0)
                })
                .unwrap_or(0)
        };
        let shallow = tilt_at(&o);
        o.depth_m = 0.02;
        let deep = tilt_at(&o);
        assert!(shallow > deep && deep > 0, "{shallow} vs {deep}");
    }

    /// A mug's D-shaped opening: a disc of radius 42 mm cut by the wall 1 mm behind its centre.
    /// Its ellipse (as the generator computes it: 43 mm across, 60 mm tall, centred on the
    /// largest circle, 21.5 mm from the wall) refuses a 24.5 x 52 mm flat finger whose corners
    /// reach 1.07 of its radius; the outline, which runs 84 mm along the wall, admits it
    /// (corners at 32.75 and 26 mm from the disc's centre: 41.8 mm < 42).
    #[test]
    fn a_flat_finger_passes_a_d_shaped_outline_that_its_ellipse_refuses() {
        let (big_r, d): (Real, Real) = (0.042, 0.001);
        // Plane coordinates: long = z (along the wall), across = y (away from the wall); the
        // line's point is the largest circle's centre, 21.5 mm from the wall.
        let centre_across = 0.5 * (big_r + d) - d;
        let a_max = (-d / big_r).acos();
        let outline: Vec<Vec3> = (0..48)
            .map(|k| {
                let a = -a_max + 2.0 * a_max * k as Real / 47.0;
                Vec3::new(0.0, big_r * a.cos() - centre_across, big_r * a.sin())
            })
            .collect();
        let mut o = Opening {
            axis: Vec3::x(),
            long_axis: Vec3::z(),
            length_m: 0.060,
            width_m: big_r + d,
            depth_m: 0.0,
            outline: Vec::new(),
        };
        let u = Vec3::x();
        let sec = |long_m: Real| {
            let (x, y) = tool_axes(&u, &Vec3::z(), false, 0.0);
            Section::centred(x, y, long_m, 0.0245)
        };
        assert!(!o.passes(&u, &sec(0.052), 0.0), "the ellipse refuses");
        o.set_outline(&outline);
        assert_eq!(o.outline.len(), 48);
        assert!(o.passes(&u, &sec(0.052), 0.0), "the outline admits");
        // Its clearance: the corner (12.25 + m, 26 + m) from the line's point reaches the circle.
        let c = o.clearance(&u, &sec(0.052), 0.01).unwrap();
        let f = |m: Real| (centre_across + 0.01225 + m).hypot(0.026 + m) - big_r;
        assert!(f(c) <= 1e-4 && f(c + 0.001) > 0.0, "clearance {c}");
        // Longer than the chord along the wall: refused by both.
        assert!(!o.passes(&u, &sec(0.086), 0.0));
        // A deep rim, the line tilted along the wall: the faces' corners shift out, refused.
        o.depth_m = 0.04;
        let t = o.direction(30f64.to_radians(), 0.0);
        let (x, y) = tool_axes(&t, &Vec3::z(), false, 0.0);
        assert!(!o.passes(&t, &Section::centred(x, y, 0.052, 0.0245), 0.0));
    }

    #[test]
    fn an_outline_vertex_inside_the_section_refuses_it() {
        // A square of side 60 mm with a spike reaching in to the centre: every corner of a
        // 20 x 20 mm section is inside, but the spike's tip is inside the section.
        let square = [
            [-0.03, -0.03],
            [0.03, -0.03],
            [0.03, 0.03],
            [0.001, 0.03],
            [0.0, 0.0],
            [-0.001, 0.03],
            [-0.03, 0.03],
        ];
        let mut o = Opening {
            axis: Vec3::x(),
            long_axis: Vec3::y(),
            length_m: 0.0,
            width_m: 0.0,
            depth_m: 0.0,
            outline: Vec::new(),
        };
        let pts: Vec<Vec3> = square.iter().map(|p| Vec3::new(0.0, p[0], p[1])).collect();
        o.set_outline(&pts);
        let u = Vec3::x();
        let (x, y) = tool_axes(&u, &Vec3::y(), false, 0.0);
        assert!(!o.passes(&u, &Section::centred(x, y, 0.02, 0.02), 0.0));
        // Off the spike (a section left of it) passes.
        let off = Section {
            x,
            y,
            bounds_m: [-0.025, -0.005, -0.01, 0.01],
        };
        assert!(o.passes(&u, &off, 0.0));
        assert!(inside_polygon(&o.outline, &[-0.02, 0.0]));
        assert!(!inside_polygon(&o.outline, &[0.0, 0.02]));
    }
}
