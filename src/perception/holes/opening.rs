//! The opening's measures on the hole's plane: the frame (normal, long axis), the
//! circumscribed cuboid and reaching point, the inscribed width and the length, and whether
//! the size passes the detector's limits.

use nalgebra::Matrix2;

use crate::geometry::{Point, Real, Vec3, any_perpendicular, centroid};

use super::*;

/// A loop's contour points: all of them, which are guessed (nearer than the sensor's range),
/// those that place it (the measured ones, or all when too few are), their mean, and the
/// farthest depth.
pub(super) struct ContourPoints<'a> {
    pub(super) pts: &'a [Point],
    pub(super) guessed: &'a [bool],
    pub(super) geo: &'a [Point],
    pub(super) mean: Point,
    pub(super) z_ref_m: Real,
}

/// The hole's frame and its opening measured on its plane.
pub(super) struct Opening {
    pub(super) long: Vec3,
    pub(super) short: Vec3,
    /// The contour in 3-D: measured points as they are, guessed ones on the plane.
    pub(super) contour_3d: Vec<Point>,
    pub(super) cuboid_center: Point,
    pub(super) cuboid_extents_m: [Real; 3],
    pub(super) area_m2: Real,
    pub(super) pole: Point,
    pub(super) width_m: Real,
    /// Where the opening is a handle's whole opening ([`handle_opening`]): the fraction of
    /// the measured pixels seen through it that lie behind its plane.
    pub(super) whole_seen: Option<Real>,
}

/// The point the hole's plane passes through: the thin band moved back by the tube's visible
/// depth (the visible surface of a tube of radius r lies on average pi/4 r in front of its
/// centre line), else the thin part of the contour, else the whole contour's mean.
pub(super) fn hole_plane_point(est: &NormalEstimates, contour_mean: Point) -> Point {
    match (est.band_centroid, est.tube_radius_m) {
        (Some(bc), Some(r)) => {
            bc + (bc - Point::origin()).normalize() * (std::f64::consts::FRAC_PI_4 * r)
        }
        _ if !est.thin_pts.is_empty() => centroid(&est.thin_pts),
        _ => contour_mean,
    }
}

/// How far outside a body's surface a handle's material must lie at depth `z_m`: twice the
/// sensor's noise plus a quantisation step, at least 4 mm.
pub(super) fn off_body_m(z_m: Real) -> Real {
    (2.0 * crate::perception::mesh2d::kinect_sigma_m(z_m)
        + crate::perception::mesh2d::kinect_step_m(z_m))
    .max(0.004)
}

/// Measures the opening of a loop on the plane of normal `n_hat` through `plane_point`
/// ([`hole_plane_point`]; see [`Opening`]); `enclosure` is the handle beside the loop's body
/// drawn for its whole opening ([`HandleEnclosure::find`]), where there is one.
pub(super) fn measure_opening(
    ctx: &HoleContext<'_>,
    (bodies, component): (&ComponentBodies<'_>, u32),
    (n_hat, est, c): (Vec3, &NormalEstimates, &ContourPoints<'_>),
    (plane_point, off_body_m): (Point, Real),
    enclosure: Option<HandleEnclosure>,
) -> Opening {
    let o = ctx.opts;
    // Long axis: PCA of the contour in the plane perpendicular to n_hat.
    let e0 = any_perpendicular(&n_hat);
    let e1 = n_hat.cross(&e0);
    let mut m2 = Matrix2::zeros();
    for p in c.geo {
        let d = p - c.mean;
        let q = nalgebra::Vector2::new(d.dot(&e0), d.dot(&e1));
        m2 += q * q.transpose();
    }
    let eig = nalgebra::SymmetricEigen::new(m2);
    let k = if eig.eigenvalues[0] >= eig.eigenvalues[1] {
        0
    } else {
        1
    };
    let a = eig.eigenvectors.column(k);
    let long = (e0 * a[0] + e1 * a[1]).normalize();
    let short = n_hat.cross(&long);
    let axes = [long, short, n_hat];
    // The contour as the camera sees it on that plane: each contour pixel's ray meets the plane.
    // Where the hole is bounded by a body seen edge-on (a mug handle viewed obliquely), this is
    // the opening the camera looks through, not the body's silhouette far in front of it.
    let on_plane: Vec<Point> = c
        .pts
        .iter()
        .map(|p| {
            let dir = (p - Point::origin()).normalize();
            let den = n_hat.dot(&dir);
            if den.abs() > 0.15 {
                Point::origin() + dir * (n_hat.dot(&plane_point.coords) / den)
            } else {
                p - n_hat * n_hat.dot(&(p - plane_point))
            }
        })
        .collect();
    // The 3-D contour: measured points as they are, guessed ones where their ray meets the
    // hole's plane.
    let contour_3d: Vec<Point> = c
        .pts
        .iter()
        .zip(&on_plane)
        .zip(c.guessed)
        .map(|((p, q), g)| if *g { *q } else { *p })
        .collect();
    let mut lo = [Real::MAX; 3];
    let mut hi = [Real::MIN; 3];
    for p in &contour_3d {
        let d = p - c.mean;
        for j in 0..3 {
            let c = d.dot(&axes[j]);
            lo[j] = lo[j].min(c);
            hi[j] = hi[j].max(c);
        }
    }
    let mid: Vec<Real> = (0..3).map(|j| 0.5 * (lo[j] + hi[j])).collect();
    let cuboid_center = c.mean + axes[0] * mid[0] + axes[1] * mid[1] + axes[2] * mid[2];
    // The opening is measured in the body's own handle plane only.
    let in_body_plane = matches!(o.normal_method, NormalMethod::Auto | NormalMethod::BodyAxis);
    let pixel_m = c.z_ref_m * ctx.pitch;
    let plateau_m = o.pole_plateau_px * pixel_m;
    let measure = |opening: &[Point], long: Vec3, short: Vec3, edge_m: Real| {
        measure_outline(opening, long, short, edge_m, plateau_m)
    };
    let seen = |opening: &[Point]| {
        // Contour pixels lie on the material; the true edge is half a pixel farther out.
        let (area_m2, pole, width_m) = measure(opening, long, short, pixel_m);
        Opening {
            long,
            short,
            contour_3d: contour_3d.clone(),
            cuboid_center,
            cuboid_extents_m: [hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2]],
            area_m2,
            pole,
            width_m,
            whole_seen: None,
        }
    };
    let Some(body) = est.body_cylinder.filter(|_| in_body_plane) else {
        return seen(&on_plane);
    };
    let widened = seen(&body_bounded_opening(c.pts, &on_plane, &body));
    let whole = enclosure.and_then(|e| {
        handle_opening(
            ctx,
            bodies,
            component,
            (&body, &plane_point),
            &widened.pole,
            off_body_m,
            &e,
        )
    });
    whole
        .and_then(|w| whole_opening(w, n_hat, &widened, &contour_3d, o, plateau_m))
        .unwrap_or(widened)
}

/// Area, pole and width of an opening's outline on its plane, in the frame (long, short);
/// `edge_m` is how far the true edge lies beyond the outline, `plateau_m` the pole's plateau
/// (see [`central_pole`]).
pub(super) fn measure_outline(
    opening: &[Point],
    long: Vec3,
    short: Vec3,
    edge_m: Real,
    plateau_m: Real,
) -> (Real, Point, Real) {
    let plane_centre = centroid(opening);
    let poly: Vec<[Real; 2]> = opening
        .iter()
        .map(|p| {
            let d = p - plane_centre;
            [d.dot(&long), d.dot(&short)]
        })
        .collect();
    let area_m2 = signed_area(&poly).abs();
    let (pole, width_m) = match central_pole(&decimate(&poly, 96), plateau_m) {
        Some((q, r)) => (plane_centre + long * q[0] + short * q[1], 2.0 * r + edge_m),
        None => (plane_centre, 0.0),
    };
    (area_m2, pole, width_m)
}

/// The size and view tests of a loop that is seen through, and its score (`Ok`): `seen` is its
/// seen-through fraction, `None` where nothing inside it was measured.
pub(super) fn size_verdict(
    o: &HoleOptions,
    tilt: Real,
    width_m: Real,
    apparent_width_m: Real,
    seen: Option<Real>,
) -> Result<Real, (RejectReason, String)> {
    if tilt > o.max_tilt_rad {
        return Err((
            RejectReason::TooSmall,
            format!(
                "seen edge-on: tilt {:.0} degrees > {:.0}",
                tilt.to_degrees(),
                o.max_tilt_rad.to_degrees()
            ),
        ));
    }
    if apparent_width_m < o.min_apparent_width_m {
        return Err((
            RejectReason::TooSmall,
            format!(
                "seen width {:.1} mm < {:.1} mm",
                apparent_width_m * 1e3,
                o.min_apparent_width_m * 1e3
            ),
        ));
    }
    if width_m < o.min_width_m {
        return Err((
            RejectReason::TooSmall,
            format!(
                "width {:.1} mm < {:.1} mm",
                width_m * 1e3,
                o.min_width_m * 1e3
            ),
        ));
    }
    let seen_score = seen.unwrap_or(0.5);
    let score = seen_score * (width_m / 0.02).min(1.0) * (0.5 + 0.5 * tilt.cos());
    if score < o.min_score {
        return Err((
            RejectReason::LowScore,
            format!("score {score:.2} < {:.2}", o.min_score),
        ));
    }
    Ok(score)
}
