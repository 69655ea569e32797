//! Through-hole candidates from the inner loops of a cluster mesh, and everything the planner
//! needs to know about each accepted hole: reaching points, insertion direction, size.
//!
//! A candidate is accepted when its inside is *seen through*: the pixels inside the loop are
//! background (farther than the loop) rather than surface in front of it or nothing at all. A
//! fold of one connected surface (an open mug's rim against its inner wall) leaves no pixel
//! inside; an occluded patch has pixels in front; a dropout has only NaN (`interior_unmeasured`,
//! accepted only on request, since a shiny handle and a dark spot look the same).
//!
//! Geometry per hole (paper section 3.2.1-3.2.2, on the loop's 3-D points):
//! - normal: the paper's sum of corner cross products, Newell's vector area, or a plane fit;
//!   the sign follows the paper's equation 1, `n_hat . (p_l - p_h) > 0`.
//! - frame: `n_hat`, the long axis (PCA of the contour seen along `n_hat`) and their cross product;
//!   the circumscribed cuboid is the contour's bounding box in that frame, and its centre is
//!   the paper's reaching point.
//! - pole of inaccessibility: the point of the hole (seen along `n_hat`) farthest from its contour,
//!   at the cuboid's mid-depth; its distance to the contour is the largest inscribed circle's
//!   radius, which gives `width_m`.

use nalgebra::Matrix2;
use serde::Serialize;

use crate::geometry::{
    Iso3, Point, Real, Vec3, angle_between, any_perpendicular, centroid, p3, principal_axes,
    sym_eigen_ascending,
};
use crate::perception::cloud::is_finite;
use crate::perception::grid::Grid;
use crate::perception::mesh2d::{ClusterMesh, Loop};
use crate::perception::plane::convex_contains;

/// How the insertion direction is computed from the contour.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, serde::Deserialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum NormalMethod {
    /// The paper's sum of `v_i x v_(i+1)` over contour corners.
    CornerSum,
    /// Newell's vector area of the contour polygon.
    Newell,
    /// Least-squares plane through the contour points.
    PlaneFit,
    /// Least-squares plane through the thin part of the contour (where the material around the
    /// hole is a tube, not a mug body seen edge-on).
    RobustFit,
    /// Least-squares plane through the material around the hole (the mesh component's points
    /// within a band of the contour), refitted without the points far off it (see
    /// [`trimmed_plane_normal`]).
    BandFit,
    /// For a handle on a body of revolution (a mug, a pitcher, a kettle): the plane through
    /// the handle's band and the body's axis (its direction from the body's surface normals,
    /// else along the band; see `body_beside_bar`); the band fit where no body is seen (a
    /// ring).
    BodyAxis,
    /// Body axis for a handle on a body, band fit where thin material runs along the hole,
    /// thin-contour fit otherwise: the default.
    Auto,
}

/// Options of the hole stage.
#[derive(Debug, Clone, Serialize)]
pub struct HoleOptions {
    /// Loops with fewer edges are dropped (the paper: 10).
    pub min_loop_edges: usize,
    /// Fewer pixels strictly inside the loop means nothing is seen through it.
    pub min_interior_pixels: usize,
    /// A pixel inside the loop is background when it lies this much deeper than the contour
    /// next to it (metres).
    pub behind_margin_m: Real,
    /// Fraction of measured interior pixels that must be background.
    pub min_seen_through_fraction: Real,
    /// A loop with a lower background fraction is still seen through when the evidence is
    /// strong: the lower end of the 95 % one-sided Wilson interval of the fraction (which
    /// needs many measured pixels) is at least this. A few pixels must meet the fraction itself.
    pub min_seen_through_lower_bound: Real,
    /// Accept loops whose inside has no depth at all, or too little to tell (fewer measured
    /// pixels than `min_interior_pixels`, and those not seen through).
    pub accept_unmeasured: bool,
    /// Narrowest accepted hole (inscribed circle diameter seen along the normal, metres).
    pub min_width_m: Real,
    /// Narrowest accepted hole as the camera sees it (inscribed circle in the image, converted
    /// to metres at the hole's depth): a hole must be seen through, not only guessed edge-on.
    pub min_apparent_width_m: Real,
    /// Holes tilted more than this from the camera ray are not accepted (radians).
    pub max_tilt_rad: Real,
    /// Lowest accepted score.
    pub min_score: Real,
    /// Normal estimator used for `normal_camera`.
    pub normal_method: NormalMethod,
    /// The pole is the middle of the region whose clearance is within this many pixels (at the
    /// hole's depth) of the largest (see [`central_pole`]); 0 takes the largest.
    pub pole_plateau_px: Real,
}

impl Default for HoleOptions {
    fn default() -> Self {
        HoleOptions {
            min_loop_edges: 10,
            min_interior_pixels: 5,
            behind_margin_m: 0.005,
            min_seen_through_fraction: 0.8,
            min_seen_through_lower_bound: 0.65,
            accept_unmeasured: false,
            min_width_m: 0.008,
            min_apparent_width_m: 0.006,
            max_tilt_rad: 75f64.to_radians(),
            min_score: 0.15,
            normal_method: NormalMethod::Auto,
            pole_plateau_px: 1.5,
        }
    }
}

/// A hole's plane and position are estimated from its measured contour points; with fewer,
/// the loop is a candidate (`contour_unmeasured`).
pub const MIN_MEASURED_CONTOUR_POINTS: usize = 5;

/// Why a loop is not an accepted hole.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum RejectReason {
    TooFewEdges,
    TooSmall,
    NotSeenThrough,
    InteriorUnmeasured,
    ContourUnmeasured,
    LowScore,
    /// Another loop of the same object gave the same opening with a higher score (two parts
    /// of one handle's opening seen through, each reconstructed to the whole).
    SameOpening,
}

impl RejectReason {
    /// The name the JSON output uses (`too_small`, `not_seen_through`, ...).
    pub fn as_str(self) -> &'static str {
        match self {
            Self::TooFewEdges => "too_few_edges",
            Self::TooSmall => "too_small",
            Self::NotSeenThrough => "not_seen_through",
            Self::InteriorUnmeasured => "interior_unmeasured",
            Self::ContourUnmeasured => "contour_unmeasured",
            Self::LowScore => "low_score",
            Self::SameOpening => "same_opening",
        }
    }
}

/// The circumscribed cuboid of a hole contour, aligned with the hole frame.
#[derive(Debug, Clone, Default, Serialize)]
pub struct Cuboid {
    pub center: [Real; 3],
    /// Columns: long axis, short axis, normal (unit vectors).
    pub axes: [[Real; 3]; 3],
    /// Full side lengths along the axes, metres.
    pub extents_m: [Real; 3],
}

/// The hole's normal by every estimator, sign-corrected by equation 1.
#[derive(Debug, Clone, Default, Serialize)]
pub struct Normals {
    pub corner_sum: [Real; 3],
    pub newell: [Real; 3],
    pub plane_fit: [Real; 3],
    pub robust_fit: [Real; 3],
    pub band_fit: [Real; 3],
    pub body_axis: [Real; 3],
    pub auto: [Real; 3],
}

/// Hole geometry expressed in one frame.
#[derive(Debug, Clone, Serialize)]
pub struct HoleGeometry {
    /// Pole of inaccessibility (planner default), metres.
    pub reaching_point_pole: [Real; 3],
    /// Centre of the circumscribed cuboid (the paper's reaching point), metres.
    pub reaching_point_cuboid: [Real; 3],
    /// Insertion direction n_hat (unit, pointing away from p_h through the hole).
    pub normal: [Real; 3],
    pub normals: Normals,
    /// Unit long axis of the hole.
    pub long_axis: [Real; 3],
    pub cuboid: Cuboid,
    /// 3-D contour, metres.
    pub contour: Vec<[Real; 3]>,
}

/// An accepted through-hole.
#[derive(Debug, Clone, Serialize)]
pub struct Hole {
    /// Rank among accepted holes (0 = best).
    pub id: usize,
    /// The cluster that holds most of the contour.
    pub cluster_id: usize,
    /// Every cluster meshed together with it (its object group: a handle and the mug body it
    /// was bridged to), ascending; the planner takes them all as the target object.
    pub object_cluster_ids: Vec<usize>,
    /// In [0, 1]: seen-through fraction x width factor x facing factor.
    pub score: Real,
    /// Largest inscribed circle diameter seen along the normal, metres.
    pub width_m: Real,
    /// Inscribed circle diameter of the hole as seen by the camera, metres at its depth.
    pub apparent_width_m: Real,
    /// Area of the hole seen along the normal, m^2.
    pub area_m2: Real,
    /// Angle between the normal and the camera ray to the hole, radians.
    pub tilt_rad: Real,
    pub edge_count: usize,
    pub normal_method: NormalMethod,
    pub seen_through_fraction: Real,
    pub interior_pixels: usize,
    /// Thickness of the bar around the hole, metres: twice the tube radius that the thin band's
    /// width gives (a bar taken as round, so as deep along the axis as it is wide); `None`
    /// where no thin band is seen (the planner then assumes its default rim depth).
    pub rim_depth_m: Option<Real>,
    /// Everything in the camera optical frame.
    pub camera: HoleGeometry,
    /// The same in the robot base frame, when `base_from_camera` was given.
    pub base: Option<HoleGeometry>,
    /// Contour pixels (u, v), for drawing.
    pub contour_px: Vec<[u32; 2]>,
}

/// A loop that was not accepted, with its reason.
#[derive(Debug, Clone, Serialize)]
pub struct Candidate {
    pub cluster_id: usize,
    pub reason: RejectReason,
    pub detail: String,
    pub edge_count: usize,
    pub width_m: Option<Real>,
    pub center_camera: Option<[Real; 3]>,
    pub contour_px: Vec<[u32; 2]>,
}

/// Inputs shared by every loop of one detection.
pub struct HoleContext<'a> {
    pub cloud: &'a Grid<'a>,
    pub pitch: Real,
    /// p_h, the hand start in the camera frame (the camera origin when unknown).
    pub hand_camera: Point,
    pub base_from_camera: Option<Iso3>,
    pub opts: &'a HoleOptions,
}

fn arr(v: &Vec3) -> [Real; 3] {
    [v.x, v.y, v.z]
}

/// Normals of a closed 3-D contour by the three estimators (unnormalised; may be zero).
pub fn contour_normals(pts: &[Point]) -> (Vec3, Vec3, Vec3) {
    let m = pts.len();
    let c = centroid(pts).coords;
    let mut corner = Vec3::zeros();
    let mut newell = Vec3::zeros();
    let mut cov = nalgebra::Matrix3::zeros();
    for i in 0..m {
        let prev = pts[(i + m - 1) % m];
        let cur = pts[i];
        let next = pts[(i + 1) % m];
        let vi = prev - cur;
        let vn = next - cur;
        corner += vi.cross(&vn);
        newell += (cur.coords - c).cross(&(next.coords - c));
        let d = cur.coords - c;
        cov += d * d.transpose();
    }
    let (_, vecs) = sym_eigen_ascending(&cov);
    let mut fit = vecs[0];
    if fit.dot(&newell) < 0.0 {
        fit = -fit;
    }
    (corner, newell * 0.5, fit)
}

/// Lower end of the one-sided 95 % Wilson score interval of a fraction `k / n` (0 when `n` is 0).
pub fn wilson_lower_bound(k: usize, n: usize) -> Real {
    if n == 0 {
        return 0.0;
    }
    let z: Real = 1.645;
    let (n, p) = (n as Real, k as Real / n as Real);
    let z2n = z * z / n;
    let centre = p + 0.5 * z2n;
    let spread = z * (p * (1.0 - p) / n + 0.25 * z2n / n).sqrt();
    ((centre - spread) / (1.0 + z2n)).max(0.0)
}

fn pca_normal(pts: &[Point]) -> Option<Vec3> {
    principal_axes(pts).map(|(_, _, axes)| axes[0])
}

/// Least-squares plane normal of `pts` that sheds outliers: after each fit, points farther from
/// the plane than `k` robust standard deviations (1.4826 median absolute residual, at least
/// `floor_m`) are dropped and the plane is refitted, a few times. A handle's band that also
/// catches a little of the mug body where the two meet keeps the handle's plane.
pub fn trimmed_plane_normal(pts: &[Point], k: Real, floor_m: Real) -> Option<Vec3> {
    let (mut c, _, axes) = principal_axes(pts)?;
    let mut n = axes[0];
    let mut kept = pts.len();
    for _ in 0..4 {
        let res: Vec<Real> = pts.iter().map(|p| (p - c).dot(&n).abs()).collect();
        let mut scratch = res.clone();
        let mid = scratch.len() / 2;
        let sigma = 1.4826 * *scratch.select_nth_unstable_by(mid, Real::total_cmp).1;
        let limit = (k * sigma).max(floor_m);
        let next: Vec<Point> = pts
            .iter()
            .zip(&res)
            .filter(|(_, r)| **r <= limit)
            .map(|(p, _)| *p)
            .collect();
        if next.len() < 3 || next.len() * 2 < pts.len() {
            break;
        }
        let same = next.len() == kept;
        kept = next.len();
        (c, n) = principal_axes(&next).map(|(c, _, axes)| (c, axes[0]))?;
        if same {
            break;
        }
    }
    Some(n)
}

/// RANSAC plane normal of a contour (deterministic: hypotheses from evenly spread triples),
/// refined by least squares on the inliers within `threshold_m`.
pub fn robust_contour_normal(pts: &[Point], threshold_m: Real) -> Option<Vec3> {
    let m = pts.len();
    if m < 6 {
        return pca_normal(pts);
    }
    let mut best: Option<(usize, Vec3, Point)> = None;
    let hyps = 120usize;
    for h in 0..hyps {
        // Triples spread around the loop with varying spans.
        let a = (h * 7919) % m;
        let span = 1 + (h * 31 % (m / 2).max(1));
        let b = (a + span) % m;
        let c = (a + 2 * span.min(m / 3).max(1)) % m;
        let n = (pts[b] - pts[a]).cross(&(pts[c] - pts[a]));
        if n.norm() < 1e-12 {
            continue;
        }
        let n = n.normalize();
        let count = pts
            .iter()
            .filter(|p| (*p - pts[a]).dot(&n).abs() < threshold_m)
            .count();
        if best.as_ref().is_none_or(|b| count > b.0) {
            best = Some((count, n, pts[a]));
        }
    }
    let (_, n, p0) = best?;
    let inl: Vec<Point> = pts
        .iter()
        .copied()
        .filter(|p| (p - p0).dot(&n).abs() < threshold_m)
        .collect();
    pca_normal(&inl).or(Some(n))
}

/// Signed distance from `q` to the boundary of a simple polygon (positive inside), but only
/// when it can beat `floor`: as soon as one edge is closer than `floor` the point is rejected
/// without visiting the others.
fn clearance_above(poly: &[[Real; 2]], q: [Real; 2], floor: Real) -> Option<Real> {
    let mut inside = false;
    let floor2 = if floor > 0.0 { floor * floor } else { 0.0 };
    let mut best = Real::MAX;
    let n = poly.len();
    for i in 0..n {
        let a = poly[i];
        let b = poly[(i + 1) % n];
        if (a[1] > q[1]) != (b[1] > q[1]) {
            let x = a[0] + (q[1] - a[1]) / (b[1] - a[1]) * (b[0] - a[0]);
            if q[0] < x {
                inside = !inside;
            }
        }
        let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
        let len2 = dx * dx + dy * dy;
        let t = if len2 > 0.0 {
            (((q[0] - a[0]) * dx + (q[1] - a[1]) * dy) / len2).clamp(0.0, 1.0)
        } else {
            0.0
        };
        let (ex, ey) = (a[0] + t * dx - q[0], a[1] + t * dy - q[1]);
        best = best.min(ex * ex + ey * ey);
        if best <= floor2 {
            return None;
        }
    }
    let d = best.sqrt();
    Some(if inside { d } else { -d })
}

/// Bounding box of a polygon: (x0, y0, x1, y1).
fn bounds(poly: &[[Real; 2]]) -> (Real, Real, Real, Real) {
    poly.iter().fold(
        (Real::MAX, Real::MAX, Real::MIN, Real::MIN),
        |(x0, y0, x1, y1), p| (x0.min(p[0]), y0.min(p[1]), x1.max(p[0]), y1.max(p[1])),
    )
}

/// Largest distance from a point inside a simple polygon to its boundary (pole of
/// inaccessibility), by a coarse-to-fine grid search. Returns (point, distance).
pub fn pole_of_inaccessibility(poly: &[[Real; 2]]) -> Option<([Real; 2], Real)> {
    if poly.len() < 3 {
        return None;
    }
    let (x0, y0, x1, y1) = bounds(poly);
    let steps = 10usize;
    let (mut cx, mut cy) = (0.5 * (x0 + x1), 0.5 * (y0 + y1));
    let (mut hx, mut hy) = (0.5 * (x1 - x0), 0.5 * (y1 - y0));
    let mut best = (
        [cx, cy],
        clearance_above(poly, [cx, cy], Real::MIN).unwrap_or(Real::MIN),
    );
    for _level in 0..4 {
        for i in 0..=steps {
            for j in 0..=steps {
                let q = [
                    cx - hx + 2.0 * hx * i as Real / steps as Real,
                    cy - hy + 2.0 * hy * j as Real / steps as Real,
                ];
                if let Some(d) = clearance_above(poly, q, best.1)
                    && d > best.1
                {
                    best = (q, d);
                }
            }
        }
        cx = best.0[0];
        cy = best.0[1];
        hx *= 2.5 / steps as Real;
        hy *= 2.5 / steps as Real;
    }
    (best.1 > 0.0).then_some(best)
}

/// The pole of inaccessibility taken at the middle of its plateau: along a slot the clearance
/// is nearly the same over the whole length, and where the noise of a contour known to a pixel
/// puts the largest value is arbitrary. The points whose clearance is within `tolerance` of the
/// largest form the plateau; their centroid, each weighted by how far its clearance exceeds
/// the plateau's floor (so a tapered slot's centre stays towards its wide end), is moved to the
/// nearest plateau point, which is returned with the largest clearance. A round hole's plateau
/// is a small disc about the pole; a gourd's larger lobe still wins when it is more than
/// `tolerance` wider.
pub fn central_pole(poly: &[[Real; 2]], tolerance: Real) -> Option<([Real; 2], Real)> {
    let (pole, r_max) = pole_of_inaccessibility(poly)?;
    if tolerance <= 0.0 {
        return Some((pole, r_max));
    }
    let (x0, y0, x1, y1) = bounds(poly);
    // Square cells of half the tolerance (across a slot the plateau is about twice the
    // tolerance wide), coarser only where that would make more than 128 x 128 of them.
    let cell = (0.5 * tolerance).max(((x1 - x0) * (y1 - y0)).sqrt() / 128.0);
    let floor = r_max - tolerance;
    let mut plateau = vec![(pole, tolerance)];
    let (nx, ny) = (((x1 - x0) / cell) as usize, ((y1 - y0) / cell) as usize);
    for j in 0..=ny {
        for i in 0..=nx {
            let q = [x0 + i as Real * cell, y0 + j as Real * cell];
            if let Some(d) = clearance_above(poly, q, floor).filter(|d| *d > floor) {
                plateau.push((q, d - floor));
            }
        }
    }
    let (sx, sy, k) = plateau.iter().fold((0.0, 0.0, 0.0), |(sx, sy, k), (q, w)| {
        (sx + w * q[0], sy + w * q[1], k + w)
    });
    let c = [sx / k, sy / k];
    let d2 = |q: &[Real; 2]| (q[0] - c[0]).powi(2) + (q[1] - c[1]).powi(2);
    let centre = plateau
        .iter()
        .map(|(q, _)| *q)
        .min_by(|a, b| d2(a).total_cmp(&d2(b)))
        .unwrap_or(pole);
    Some((centre, r_max))
}

/// Every k-th vertex of a polygon, so that at most about `max` remain (contours are dense at
/// one vertex per pixel; the pole search does not need them all).
fn decimate(poly: &[[Real; 2]], max: usize) -> Vec<[Real; 2]> {
    let k = poly.len().div_ceil(max.max(3)).max(1);
    poly.iter().step_by(k).copied().collect()
}

fn polygon_area(poly: &[[Real; 2]]) -> Real {
    let n = poly.len();
    let mut a = 0.0;
    for i in 0..n {
        let (p, q) = (poly[i], poly[(i + 1) % n]);
        a += p[0] * q[1] - q[0] * p[1];
    }
    0.5 * a
}

/// Pixels strictly inside a pixel-coordinate polygon (even-odd rule at pixel centres).
pub fn interior_pixels(poly_px: &[[i64; 2]], mut visit: impl FnMut(usize, usize)) {
    let (mut vmin, mut vmax) = (i64::MAX, i64::MIN);
    for p in poly_px {
        vmin = vmin.min(p[1]);
        vmax = vmax.max(p[1]);
    }
    let n = poly_px.len();
    let mut xs: Vec<Real> = Vec::new();
    for v in (vmin + 1)..vmax {
        xs.clear();
        let y = v as Real;
        for i in 0..n {
            let a = poly_px[i];
            let b = poly_px[(i + 1) % n];
            let (ay, by) = (a[1] as Real, b[1] as Real);
            if (ay <= y) != (by <= y) {
                let t = (y - ay) / (by - ay);
                xs.push(a[0] as Real + t * (b[0] - a[0]) as Real);
            }
        }
        xs.sort_by(Real::total_cmp);
        for pair in xs.chunks_exact(2) {
            let u_start = (pair[0] + 1e-9).floor() as i64 + 1;
            let u_end = (pair[1] - 1e-9).ceil() as i64 - 1;
            for u in u_start.max(0)..=u_end {
                visit(u as usize, v as usize);
            }
        }
    }
}

/// Chamfer (3-4) distance transform in pixels from `seeds` on a `w` x `h` grid.
fn distance_transform(w: usize, h: usize, seeds: impl Iterator<Item = (usize, usize)>) -> Vec<f32> {
    let mut d = vec![f32::MAX; w * h];
    for (u, v) in seeds {
        if u < w && v < h {
            d[v * w + u] = 0.0;
        }
    }
    let (a, b) = (1.0f32, std::f32::consts::SQRT_2);
    for v in 0..h {
        for u in 0..w {
            let i = v * w + u;
            let mut m = d[i];
            if u > 0 {
                m = m.min(d[i - 1] + a);
            }
            if v > 0 {
                m = m.min(d[i - w] + a);
                if u > 0 {
                    m = m.min(d[i - w - 1] + b);
                }
                if u + 1 < w {
                    m = m.min(d[i - w + 1] + b);
                }
            }
            d[i] = m;
        }
    }
    for v in (0..h).rev() {
        for u in (0..w).rev() {
            let i = v * w + u;
            let mut m = d[i];
            if u + 1 < w {
                m = m.min(d[i + 1] + a);
            }
            if v + 1 < h {
                m = m.min(d[i + w] + a);
                if u + 1 < w {
                    m = m.min(d[i + w + 1] + b);
                }
                if u > 0 {
                    m = m.min(d[i + w - 1] + b);
                }
            }
            d[i] = m;
        }
    }
    d
}

/// The body of revolution a handle's band stands out from, as [`body_beside_bar`] fits it.
#[derive(Debug, Clone, Copy)]
struct BodyCylinder {
    /// Unit axis direction.
    axis: Vec3,
    /// A point of the axis, level with the band's centroid.
    centre: Point,
    radius_m: Real,
    /// Unit direction from the axis toward the band, perpendicular to the axis.
    toward_band: Vec3,
    /// The handle plane's normal: through the band and the axis.
    hole_normal: Vec3,
}

/// The hole normal of a handle on a body of revolution (a mug, a pitcher, a kettle). A handle's
/// visible band can be nearly a straight bar (a scanned mug's upright handle), which pins its
/// plane about one axis only; but the body's axis lies in the handle's plane, so the plane is
/// the one through the band and the body's axis. `axis` is the axis direction (from the body's
/// surface normals, [`axis_from_surface_normals`], or the band's principal axis); the body is
/// the rest of the loop's mesh component (at least `min_offset_m` from the line through the
/// band's centroid along `axis`); projected along the axis it is an arc of a circle, whose
/// centre (algebraic circle fit, refitted twice without the points far off the circle) is the
/// axis line. `None` when too little body is seen, or when the fit does not put the band outside
/// a body of plausible radius (1.5-25 cm, the band within 10 cm of it): a ring has no body.
fn body_beside_bar(
    band: &[Point],
    body: &[Point],
    axis: &Vec3,
    min_offset_m: Real,
) -> Option<BodyCylinder> {
    if band.len() < 30 {
        return None;
    }
    let cb = centroid(band).coords;
    let bar = axis.normalize();
    let a = any_perpendicular(&bar);
    let b = bar.cross(&a);
    let flat = |p: &Vec3| nalgebra::Vector2::new(p.dot(&a), p.dot(&b));
    let bar_2d = flat(&cb);
    let mut pts: Vec<nalgebra::Vector2<Real>> = body
        .iter()
        .map(|p| flat(&p.coords))
        .filter(|q| (q - bar_2d).norm() >= min_offset_m)
        .collect();
    if pts.len() < 100 {
        return None;
    }
    let mut circle = None;
    for _ in 0..3 {
        // Kasa fit: x^2 + y^2 + D x + E y + F = 0 in least squares, about the mean.
        let m = pts.iter().fold(nalgebra::Vector2::zeros(), |s, q| s + q) / pts.len() as Real;
        let mut ata = nalgebra::Matrix3::<Real>::zeros();
        let mut atb = nalgebra::Vector3::<Real>::zeros();
        for q in &pts {
            let d = q - m;
            let row = nalgebra::Vector3::new(d.x, d.y, 1.0);
            ata += row * row.transpose();
            atb -= row * d.norm_squared();
        }
        let sol = ata.lu().solve(&atb)?;
        let c = m + nalgebra::Vector2::new(-0.5 * sol[0], -0.5 * sol[1]);
        let r2 = 0.25 * (sol[0] * sol[0] + sol[1] * sol[1]) - sol[2];
        if r2 <= 0.0 {
            return None;
        }
        let r = r2.sqrt();
        circle = Some((c, r));
        let mut res: Vec<Real> = pts.iter().map(|q| ((q - c).norm() - r).abs()).collect();
        let mid = res.len() / 2;
        let sigma = 1.4826 * *res.select_nth_unstable_by(mid, Real::total_cmp).1;
        let limit = (2.5 * sigma).max(0.003);
        pts.retain(|q| ((q - c).norm() - r).abs() <= limit);
        if pts.len() < 100 {
            return None;
        }
    }
    let (c, r) = circle?;
    let out = bar_2d - c;
    let reach = out.norm();
    if !(0.015..=0.25).contains(&r) || reach <= r || reach > r + 0.1 {
        return None;
    }
    let toward_band = (a * out.x + b * out.y).normalize();
    Some(BodyCylinder {
        axis: bar,
        centre: Point::from(a * c.x + b * c.y + bar * cb.dot(&bar)),
        radius_m: r,
        toward_band,
        hole_normal: bar.cross(&toward_band).normalize(),
    })
}

/// The opening of a handle's hole on its plane where the contour runs along the body: a body
/// of revolution seen obliquely hides its own side, so the camera's rays that graze its
/// silhouette meet the handle's plane in front of the body, farther from the axis than its
/// surface (at `r / sin` of the angle between the ray and the plane), and the opening looks
/// narrower than it is. Each contour point that lies on the body's surface (within 5 mm of
/// the fitted radius) is moved, on the plane, to the body's radius at its height along the
/// axis; every other point (the handle's own band) keeps its place on the plane.
fn body_bounded_opening(pts: &[Point], on_plane: &[Point], body: &BodyCylinder) -> Vec<Point> {
    const ON_SURFACE_M: Real = 0.005;
    let radial_distance = |p: &Point| {
        let d = p - body.centre;
        (d - body.axis * d.dot(&body.axis)).norm()
    };
    pts.iter()
        .zip(on_plane)
        .map(|(p, q)| {
            if (radial_distance(p) - body.radius_m).abs() > ON_SURFACE_M {
                return *q;
            }
            let out = (q - body.centre).dot(&body.toward_band);
            if out > body.radius_m {
                q - body.toward_band * (out - body.radius_m)
            } else {
                *q
            }
        })
        .collect()
}

/// A convex polygon (counter-clockwise) with every edge moved out by `d`.
fn offset_convex(poly: &[[Real; 2]], d: Real) -> Vec<[Real; 2]> {
    let m = poly.len();
    if m < 3 {
        return poly.to_vec();
    }
    let normal = |k: usize| {
        let (a, b) = (poly[k], poly[(k + 1) % m]);
        let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
        let len = dx.hypot(dy).max(1e-12);
        [dy / len, -dx / len]
    };
    (0..m)
        .map(|k| {
            let (n0, n1) = (normal((k + m - 1) % m), normal(k));
            let s = d / (1.0 + n0[0] * n1[0] + n0[1] * n1[1]).max(0.1);
            [
                poly[k][0] + (n0[0] + n1[0]) * s,
                poly[k][1] + (n0[1] + n1[1]) * s,
            ]
        })
        .collect()
}

/// Cell size of the raster [`handle_opening`] draws a handle on (metres).
const HANDLE_CELL_M: Real = 0.002;

/// How far from the handle's plane its material is looked for (metres).
const HANDLE_SLAB_M: Real = 0.025;
/// Gaps between a handle's samples on its raster up to twice this many cells are closed.
const HANDLE_CLOSE_CELLS: usize = 2;

/// The whole opening of a handle on a body of revolution, on the handle's plane: a handle seen
/// steeply shows the camera only part of its opening past its own bar (the rest has the body
/// behind it, or the bar in front), so the loop the camera sees through can be a fraction of
/// the hole. The handle itself is seen all the same ([`handle_points`]), drawn on a 2 mm
/// raster of (height along the axis, distance from it) together with the body (every cell at
/// or inside its radius). The opening is the empty part of that raster the drawing encloses
/// (closed over gaps of up to 8 mm between samples), taken where it holds `seed` (the
/// seen-through loop's centre, or within 6 cells of it); returned as the convex hull of its
/// cells moved out by the closing's reach, on the plane, with what is seen through it
/// ([`seen_through_outline`]). `None` when the handle does not enclose the seed (its bar
/// leaves the picture, or part of it is hidden), or the hull takes in material or is more than
/// 15 cm tall or 8 cm deep.
fn handle_opening(
    ctx: &HoleContext<'_>,
    mesh: &ClusterMesh,
    component: u32,
    body: &BodyCylinder,
    plane_point: &Point,
    seed: &Point,
    off_body_m: Real,
) -> Option<WholeOpening> {
    let handle = handle_points(ctx, mesh, component, body, plane_point, off_body_m);
    if handle.len() < 30 {
        return None;
    }
    let raster = HandleRaster::draw(&handle, body.radius_m)?;
    let closed = raster.grown(HANDLE_CLOSE_CELLS);
    let region = raster.enclosed_at(&closed, body.coords(seed))?;
    let mut flat: Vec<[Real; 2]> = (0..region.len())
        .filter(|&k| region[k])
        .map(|k| {
            let (h, o) = raster.centre(k);
            [h, o]
        })
        .collect();
    if flat.len() < 3 {
        return None;
    }
    // The enclosed cells keep at least the closing's reach (plus one cell) from every
    // material cell: their hull is moved out by the closing's reach, which stays inside the
    // opening by about one cell.
    let hull = offset_convex(
        &crate::perception::plane::convex_hull(&mut flat),
        HANDLE_CLOSE_CELLS as Real * HANDLE_CELL_M,
    );
    if hull.len() < 3 {
        return None;
    }
    // A hull that takes in material is not this handle's opening (a leak past a gap, or a
    // bar the raster drew bent back into the opening); nor is one taller than 15 cm or
    // reaching out more than 8 cm.
    let (lo, hi) = hull
        .iter()
        .fold(([Real::MAX; 2], [Real::MIN; 2]), |(lo, hi), q| {
            (
                [lo[0].min(q[0]), lo[1].min(q[1])],
                [hi[0].max(q[0]), hi[1].max(q[1])],
            )
        });
    if hi[0] - lo[0] > 0.15 || hi[1] - body.radius_m > 0.08 {
        return None;
    }
    let material_inside = (0..raster.solid.len())
        .filter(|&k| raster.solid[k] && convex_contains(&hull, raster.centre(k).into()))
        .count();
    if material_inside > 2 {
        return None;
    }
    let (behind, front) =
        seen_through_outline(ctx, mesh, component, body, plane_point, &hull, off_body_m);
    let lift = body.hole_normal * body.hole_normal.dot(&(plane_point - body.centre));
    Some(WholeOpening {
        outline: hull
            .iter()
            .map(|q| body.centre + body.axis * q[0] + body.toward_band * q[1] + lift)
            .collect(),
        behind,
        front,
    })
}

/// A handle's material in (height along the body's axis, distance from it along the handle's
/// side): the mesh component's measured points (bridges left out) farther from the axis than
/// the body's surface by `off_body_m`, on the handle's side and within [`HANDLE_SLAB_M`] of
/// the plane through `plane_point`.
fn handle_points(
    ctx: &HoleContext<'_>,
    mesh: &ClusterMesh,
    component: u32,
    body: &BodyCylinder,
    plane_point: &Point,
    off_body_m: Real,
) -> Vec<(Real, Real)> {
    let w = ctx.cloud.width;
    let mut handle = Vec::new();
    for y in mesh.v0..mesh.v0 + mesh.lh {
        for x in mesh.u0..mesh.u0 + mesh.lw {
            let g = y * w + x;
            if mesh.component_of(x, y) != Some(component) || ctx.cloud.is_bridge(g) {
                continue;
            }
            let p = p3(ctx.cloud.point(g));
            if body.holds_as_handle(&p, plane_point, off_body_m)
                && (p - body.centre).dot(&body.toward_band) > 0.0
            {
                handle.push(body.coords(&p));
            }
        }
    }
    handle
}

/// What the camera sees through a handle's opening (`hull`, in the body's coordinates, on the
/// plane through `plane_point`): of the measured pixels of the object's box whose rays cross
/// the plane inside it, other than the handle's own material, how many end more than the
/// behind margin past the crossing on the body's outside (its outer wall or the background
/// seen through), and how many do not: before the crossing (something in front of the
/// opening), or past it inside the body's radius (the inside of a cup seen over its rim:
/// real scan `mosd_test62.pcd`, where a fold on a mug's rim next to its handle once gave a
/// 44 mm "opening" into the mug).
fn seen_through_outline(
    ctx: &HoleContext<'_>,
    mesh: &ClusterMesh,
    component: u32,
    body: &BodyCylinder,
    plane_point: &Point,
    hull: &[[Real; 2]],
    off_body_m: Real,
) -> (usize, usize) {
    let w = ctx.cloud.width;
    let n = body.hole_normal;
    let offset_m = n.dot(&(plane_point - Point::origin()));
    let (mut behind, mut front, mut inside) = (0usize, 0usize, 0usize);
    for y in mesh.v0..mesh.v0 + mesh.lh {
        for x in mesh.u0..mesh.u0 + mesh.lw {
            let g = y * w + x;
            if ctx.cloud.is_bridge(g) || !is_finite(&ctx.cloud.point(g)) {
                continue;
            }
            let p = p3(ctx.cloud.point(g));
            let ray = p.coords.normalize();
            let den = n.dot(&ray);
            if den.abs() < 1e-6 {
                continue;
            }
            let t = offset_m / den;
            if t <= 0.0 || !convex_contains(hull, body.coords(&Point::from(ray * t)).into()) {
                continue;
            }
            if mesh.component_of(x, y) == Some(component)
                && body.holds_as_handle(&p, plane_point, off_body_m)
            {
                continue;
            }
            let beyond_m = p.coords.norm() - t;
            if beyond_m > ctx.opts.behind_margin_m && body.off_surface(&p) < -off_body_m {
                // Inside the body: the opening looks into a cup, not through a handle.
                inside += 1;
            } else if beyond_m > ctx.opts.behind_margin_m {
                behind += 1;
            } else if beyond_m < -ctx.opts.behind_margin_m {
                front += 1;
            }
        }
    }
    (behind, front + inside)
}

impl BodyCylinder {
    /// A point's (height along the axis, distance from it along the handle's side).
    fn coords(&self, p: &Point) -> (Real, Real) {
        let d = p - self.centre;
        (d.dot(&self.axis), d.dot(&self.toward_band))
    }

    /// How far a point lies outside the body's surface (radially; negative inside).
    fn off_surface(&self, p: &Point) -> Real {
        let d = p - self.centre;
        (d - self.axis * d.dot(&self.axis)).norm() - self.radius_m
    }

    /// Whether a point can be the handle's material: farther out than the body's surface by
    /// `off_body_m` and within [`HANDLE_SLAB_M`] of the handle's plane through `plane_point`.
    fn holds_as_handle(&self, p: &Point, plane_point: &Point, off_body_m: Real) -> bool {
        self.off_surface(p) > off_body_m
            && (p - plane_point).dot(&self.hole_normal).abs() <= HANDLE_SLAB_M
    }
}

/// A handle drawn on a raster of [`HANDLE_CELL_M`] cells over (height along the body's axis,
/// distance from it): `solid` holds the handle's cells and the body's (every cell whose
/// centre is at or inside its radius).
struct HandleRaster {
    h0: Real,
    o0: Real,
    gw: usize,
    gh: usize,
    solid: Vec<bool>,
}

impl HandleRaster {
    /// The raster of `handle` (see [`handle_points`]) beside a body of `radius_m`, padded by
    /// the closing's reach and two cells; `None` past 200,000 cells.
    fn draw(handle: &[(Real, Real)], radius_m: Real) -> Option<Self> {
        let cell = HANDLE_CELL_M;
        let pad = (HANDLE_CLOSE_CELLS + 2) as Real * cell;
        let (h_lo, h_hi) = handle
            .iter()
            .fold((Real::MAX, Real::MIN), |(a, b), q| (a.min(q.0), b.max(q.0)));
        let o_hi = handle.iter().fold(Real::MIN, |b, q| b.max(q.1));
        let (h0, o0) = (h_lo - pad, radius_m - pad);
        let gw = ((h_hi + pad - h0) / cell).ceil() as usize + 1;
        let gh = ((o_hi + pad - o0) / cell).ceil() as usize + 1;
        if gw * gh > 200_000 {
            return None;
        }
        let mut raster = HandleRaster {
            h0,
            o0,
            gw,
            gh,
            solid: vec![false; gw * gh],
        };
        for &(h, o) in handle {
            if let Some(k) = raster.cell_of(h, o) {
                raster.solid[k] = true;
            }
        }
        for j in 0..gh {
            if o0 + (j as Real + 0.5) * cell <= radius_m {
                raster.solid[j * gw..(j + 1) * gw].fill(true);
            }
        }
        Some(raster)
    }

    fn cell_of(&self, h: Real, o: Real) -> Option<usize> {
        let (i, j) = ((h - self.h0) / HANDLE_CELL_M, (o - self.o0) / HANDLE_CELL_M);
        (i >= 0.0 && j >= 0.0 && (i as usize) < self.gw && (j as usize) < self.gh)
            .then(|| j as usize * self.gw + i as usize)
    }

    /// The centre of cell `k`, (height, distance).
    fn centre(&self, k: usize) -> (Real, Real) {
        (
            self.h0 + ((k % self.gw) as Real + 0.5) * HANDLE_CELL_M,
            self.o0 + ((k / self.gw) as Real + 0.5) * HANDLE_CELL_M,
        )
    }

    fn neighbours(&self, k: usize) -> [Option<usize>; 4] {
        let (i, j, gw) = (k % self.gw, k / self.gw, self.gw);
        [
            (i > 0).then(|| k - 1),
            (i + 1 < gw).then(|| k + 1),
            (j > 0).then(|| k - gw),
            (j + 1 < self.gh).then(|| k + gw),
        ]
    }

    /// The solid cells grown by `by` cells (a square of side 2 by + 1 about each).
    fn grown(&self, by: usize) -> Vec<bool> {
        let (gw, gh) = (self.gw, self.gh);
        let mut out = self.solid.clone();
        for k in (0..gw * gh).filter(|&k| self.solid[k]) {
            let (i, j) = (k % gw, k / gw);
            for jj in j.saturating_sub(by)..=(j + by).min(gh - 1) {
                out[jj * gw + i.saturating_sub(by)..=jj * gw + (i + by).min(gw - 1)].fill(true);
            }
        }
        out
    }

    /// Cells reached from `from` through cells that are not `closed` and not yet `seen`
    /// (marked in `seen` as they are reached).
    fn flood(&self, closed: &[bool], seen: &mut [bool], from: Vec<usize>) {
        let mut stack = from;
        for &k in &stack {
            seen[k] = true;
        }
        while let Some(k) = stack.pop() {
            for q in self.neighbours(k).into_iter().flatten() {
                if !closed[q] && !seen[q] {
                    seen[q] = true;
                    stack.push(q);
                }
            }
        }
    }

    /// The empty cells `closed` encloses (not reached from the raster's border) that are
    /// connected to the cell of `seed`, or to the nearest enclosed cell within 6 of it (the
    /// seed of a loop with nothing inside lies on the bar).
    fn enclosed_at(&self, closed: &[bool], seed: (Real, Real)) -> Option<Vec<bool>> {
        let (gw, gh) = (self.gw, self.gh);
        let mut outside = vec![false; gw * gh];
        let border: Vec<usize> = (0..gw * gh)
            .filter(|&k| {
                let (i, j) = (k % gw, k / gw);
                (i == 0 || j == 0 || i == gw - 1 || j == gh - 1) && !closed[k]
            })
            .collect();
        self.flood(closed, &mut outside, border);
        let k0 = self.cell_of(seed.0, seed.1)?;
        let (i0, j0) = ((k0 % gw) as i64, (k0 / gw) as i64);
        let mut best: Option<(i64, usize)> = None;
        for dj in -6i64..=6 {
            for di in -6i64..=6 {
                let (i, j) = (i0 + di, j0 + dj);
                if i < 0 || j < 0 || i >= gw as i64 || j >= gh as i64 {
                    continue;
                }
                let k = j as usize * gw + i as usize;
                let d2 = di * di + dj * dj;
                if !closed[k] && !outside[k] && best.is_none_or(|b| d2 < b.0) {
                    best = Some((d2, k));
                }
            }
        }
        let start = best?.1;
        // The region grows through enclosed cells only: the outside counts as closed.
        let walls: Vec<bool> = closed.iter().zip(&outside).map(|(c, o)| *c || *o).collect();
        let mut region = vec![false; gw * gh];
        self.flood(&walls, &mut region, vec![start]);
        Some(region)
    }
}

/// A handle's whole opening ([`handle_opening`]): its outline on the handle's plane, and how
/// many measured pixels seen through it lie behind the plane and in front of it (past the
/// handle's own material).
struct WholeOpening {
    outline: Vec<Point>,
    behind: usize,
    front: usize,
}

/// The axis direction of a body of revolution from its surface normals: every normal of a
/// cylinder is perpendicular to the axis (of a gently tapered body, nearly so), so the axis is
/// the direction of least spread of the normals. The normals are taken on the loop's mesh
/// component from the measured points `offset_px` pixels either side of each of `samples`
/// pixels (all in the component); `None` with fewer than 100 of them.
fn axis_from_surface_normals(
    cloud: &Grid<'_>,
    mesh: &ClusterMesh,
    component: u32,
    samples: &[(usize, usize)],
    offset_px: usize,
) -> Option<Vec3> {
    let w = cloud.width;
    let usable = |x: usize, y: usize| {
        mesh.component_of(x, y) == Some(component)
            && !cloud.is_guessed(y * w + x)
            && is_finite(&cloud.point(y * w + x))
    };
    let at = |x: usize, y: usize| p3(cloud.point(y * w + x));
    let s = offset_px;
    let mut scatter = nalgebra::Matrix3::<Real>::zeros();
    let mut count = 0usize;
    for &(x, y) in samples {
        if x < s || y < s {
            continue;
        }
        let around = [(x + s, y), (x - s, y), (x, y + s), (x, y - s)];
        if !around.iter().all(|&(u, v)| usable(u, v)) {
            continue;
        }
        let n = (at(x + s, y) - at(x - s, y)).cross(&(at(x, y + s) - at(x, y - s)));
        let len = n.norm();
        if len > 1e-12 {
            let n = n / len;
            scatter += n * n.transpose();
            count += 1;
        }
    }
    (count >= 100).then(|| sym_eigen_ascending(&scatter).1[0])
}

/// The thin material around a hole (a handle's or ring's tube): points of the loop's mesh
/// component within `band_px` of the hole contour and within `thin_px` of the component's
/// outer boundary, and the tube radius estimated from the material's width (metres).
fn thin_band(
    ctx: &HoleContext<'_>,
    mesh: &ClusterMesh,
    lp: &Loop,
    contour_px: &[[u32; 2]],
    band_px: f32,
    thin_px: f32,
) -> (Vec<Point>, Option<Real>, Vec<usize>) {
    let (mut u0, mut v0, mut u1, mut v1) = (usize::MAX, usize::MAX, 0usize, 0usize);
    for p in contour_px {
        u0 = u0.min(p[0] as usize);
        v0 = v0.min(p[1] as usize);
        u1 = u1.max(p[0] as usize);
        v1 = v1.max(p[1] as usize);
    }
    let pad = (band_px + thin_px) as usize + 1;
    let (bu0, bv0) = (
        u0.saturating_sub(pad).max(mesh.u0),
        v0.saturating_sub(pad).max(mesh.v0),
    );
    let bu1 = (u1 + pad).min(mesh.u0 + mesh.lw - 1);
    let bv1 = (v1 + pad).min(mesh.v0 + mesh.lh - 1);
    if bu1 < bu0 || bv1 < bv0 {
        return (Vec::new(), None, Vec::new());
    }
    let (w, h) = (bu1 - bu0 + 1, bv1 - bv0 + 1);
    let cw = ctx.cloud.width as u32;
    let outer_vertices = || {
        mesh.loops
            .iter()
            .filter(|l| l.signed_area_px > 0.0 && l.component == lp.component)
            .flat_map(|l| l.vertices.iter().copied())
            .map(|g| ((g % cw) as usize, (g / cw) as usize))
            .filter(|&(u, v)| u >= bu0 && v >= bv0 && u <= bu1 && v <= bv1)
            .map(|(u, v)| (u - bu0, v - bv0))
    };
    let d_outer = distance_transform(w, h, outer_vertices());
    // A loop closed across a neck is itself a run of the outer boundary, so every vertex of it
    // is 0 from "the outside": the bar's width is the distance to the rest of that boundary.
    // It gives the bar's thickness only; the band keeps the distance to the whole boundary
    // (a band found from the rest of it let a grazing box side's dropout pass as a hole, seed
    // 1009 of the benchmark).
    let d_bar = lp.neck.map(|_| {
        let mut own: Vec<(usize, usize)> = contour_px
            .iter()
            .map(|p| (p[0] as usize - bu0, p[1] as usize - bv0))
            .collect();
        own.sort_unstable();
        distance_transform(
            w,
            h,
            outer_vertices().filter(|q| own.binary_search(q).is_err()),
        )
    });
    // Material width at each contour vertex; the thin part of the contour (a handle or ring
    // tube, not a mug body) is the part near the lower widths.
    let widths_px: Vec<f32> = contour_px
        .iter()
        .map(|p| d_outer[(p[1] as usize - bv0) * w + p[0] as usize - bu0])
        .collect();
    let mut sorted = widths_px.clone();
    sorted.sort_by(f32::total_cmp);
    let q = sorted[sorted.len() * 3 / 10];
    if !(q.is_finite() && q <= thin_px) {
        return (Vec::new(), None, Vec::new());
    }
    let thin_limit = 1.5 * q + 1.0;
    // A tube seen from any side shows its true width; a surface seen at a grazing angle (a mug
    // body near its silhouette) looks thin in the image but is wide in 3-D. Keep contour
    // vertices whose nearest outer-boundary vertex is about as far in 3-D as in the image.
    let outer_pts: Vec<(i64, i64, Point)> = mesh
        .loops
        .iter()
        .filter(|l| l.signed_area_px > 0.0 && l.component == lp.component)
        .flat_map(|l| l.vertices.iter())
        .map(|&g| {
            (
                (g % cw) as i64,
                (g / cw) as i64,
                p3(ctx.cloud.point(g as usize)),
            )
        })
        .filter(|&(u, v, _)| {
            u >= bu0 as i64 && v >= bv0 as i64 && u <= bu1 as i64 && v <= bv1 as i64
        })
        .collect();
    let thin: Vec<usize> = (0..contour_px.len())
        .filter(|&k| {
            if widths_px[k] > thin_limit || ctx.cloud.is_guessed(lp.vertices[k] as usize) {
                return false;
            }
            let (u, v) = (contour_px[k][0] as i64, contour_px[k][1] as i64);
            let Some((d2, p)) = outer_pts
                .iter()
                .map(|(ou, ov, op)| ((ou - u) * (ou - u) + (ov - v) * (ov - v), op))
                .min_by_key(|x| x.0)
            else {
                return false;
            };
            let here = p3(ctx.cloud.point(lp.vertices[k] as usize));
            let pixel_m = here.z * ctx.pitch;
            let image_m = ((d2 as Real).sqrt() + 1.0) * pixel_m;
            (here - p).norm() <= 1.5 * image_m + 0.004
        })
        .collect();
    if thin.len() < 5 {
        return (Vec::new(), None, Vec::new());
    }
    // Seeds of the band: thin vertices whose neighbours four steps either way along the loop
    // are thin too, so that the band stays off the junctions where a handle meets a body.
    let m = contour_px.len();
    let mut is_thin = vec![false; m];
    for &k in &thin {
        is_thin[k] = true;
    }
    let core: Vec<usize> = thin
        .iter()
        .copied()
        .filter(|&k| (1..=4).all(|o| is_thin[(k + o) % m] && is_thin[(k + m - o) % m]))
        .collect();
    let seeds = if core.len() >= 5 { &core } else { &thin };
    let d_hole = distance_transform(
        w,
        h,
        seeds.iter().map(|&k| {
            (
                contour_px[k][0] as usize - bu0,
                contour_px[k][1] as usize - bv0,
            )
        }),
    );
    let reach = (q + 1.0).min(band_px);
    let mut pts = Vec::new();
    for v in 0..h {
        for u in 0..w {
            let i = v * w + u;
            let g = (v + bv0) * ctx.cloud.width + u + bu0;
            if d_hole[i] <= reach
                && d_outer[i] <= thin_limit
                && mesh.component_of(u + bu0, v + bv0) == Some(lp.component)
                && !ctx.cloud.is_guessed(g)
            {
                pts.push(p3(ctx.cloud.point(g)));
            }
        }
    }
    let bar_px = |k: usize| match &d_bar {
        Some(d) => d[(contour_px[k][1] as usize - bv0) * w + contour_px[k][0] as usize - bu0],
        None => widths_px[k],
    };
    let mut widths: Vec<Real> = thin
        .iter()
        .map(|&k| {
            let z = ctx.cloud.point(lp.vertices[k] as usize)[2] as Real;
            (bar_px(k) as Real + 1.0) * z * ctx.pitch
        })
        .collect();
    widths.sort_by(Real::total_cmp);
    let radius = (widths.len() >= 5).then(|| 0.5 * widths[widths.len() / 2]);
    (pts, radius, thin)
}

/// What the camera sees inside a loop: every pixel inside it that is not the loop's own
/// material (`total`), and on a regular subsample of them, how many lie behind the loop or in
/// front of it (the others have no depth).
#[derive(Debug, Clone, Copy)]
struct InteriorView {
    total: usize,
    behind: usize,
    front: usize,
}

/// Classifies the pixels inside a loop against the depth of the contour near each of them
/// (see [`InteriorView`]): `contour_uvz`, a sample of the contour's pixels and depths.
fn view_inside(
    ctx: &HoleContext<'_>,
    mesh: &ClusterMesh,
    lp: &Loop,
    contour_px: &[[u32; 2]],
    contour_uvz: &[(Real, Real, Real)],
) -> InteriorView {
    let o = ctx.opts;
    let w = ctx.cloud.width;
    // Seen through means behind the nearby contour: each interior pixel is compared with the
    // mean depth of its three nearest measured contour vertices (in the image), so a tilted
    // hole or a ring standing on the table is judged locally, and a cup's bottom (level with
    // its own contour) is not taken for the table behind a hole. Guessed vertices only say
    // "nearer than the range", so anything measured is behind them (a cup's inner wall next to
    // its rim, too near to be measured): they count only when too few are measured.
    let local_depth = |u: usize, v: usize| -> Real {
        let mut best = [(Real::MAX, 0.0); 3];
        for &(cu, cv, cz) in contour_uvz {
            let d = (cu - u as Real).powi(2) + (cv - v as Real).powi(2);
            // Keep the three nearest, in order, by insertion.
            if d < best[2].0 {
                if d < best[1].0 {
                    best[2] = best[1];
                    if d < best[0].0 {
                        best[1] = best[0];
                        best[0] = (d, cz);
                    } else {
                        best[1] = (d, cz);
                    }
                } else {
                    best[2] = (d, cz);
                }
            }
        }
        best.iter().map(|b| b.1).sum::<Real>() / 3.0
    };
    // The local depth lies between the sampled contour's nearest and farthest depth: a pixel
    // clear of that range (by a hair more than rounding) is classified without the search.
    let (z_near, z_far) = contour_uvz
        .iter()
        .fold((Real::MAX, Real::MIN), |(a, b), c| (a.min(c.2), b.max(c.2)));
    let hair = 1e-9;
    // Classify what is seen inside the loop.
    let poly_px: Vec<[i64; 2]> = contour_px
        .iter()
        .map(|p| [p[0] as i64, p[1] as i64])
        .collect();
    let (mut total, mut behind, mut front) = (0usize, 0usize, 0usize);
    // Large holes are classified on a regular subsample of their pixels (every `stride`-th
    // row and column), enough for the fractions; `total` counts every pixel.
    let span = {
        let (mut lo, mut hi) = ([u32::MAX; 2], [0u32; 2]);
        for p in contour_px {
            lo = [lo[0].min(p[0]), lo[1].min(p[1])];
            hi = [hi[0].max(p[0]), hi[1].max(p[1])];
        }
        ((hi[0] - lo[0]) as usize + 1) * ((hi[1] - lo[1]) as usize + 1)
    };
    let stride = ((span as Real / 400.0).sqrt().floor() as usize).max(1);
    interior_pixels(&poly_px, |u, v| {
        if u >= w || v >= ctx.cloud.height {
            return;
        }
        if mesh.component_of(u, v) == Some(lp.component) {
            return;
        }
        total += 1;
        if u % stride != 0 || v % stride != 0 {
            return;
        }
        let p = &ctx.cloud.point(v * w + u);
        if is_finite(p) {
            let z = p[2] as Real;
            let is_behind = if z > z_far + o.behind_margin_m + hair {
                true
            } else if z < z_near + o.behind_margin_m - hair {
                false
            } else {
                z > local_depth(u, v) + o.behind_margin_m
            };
            if is_behind {
                behind += 1;
            } else {
                front += 1;
            }
        }
    });
    InteriorView {
        total,
        behind,
        front,
    }
}

/// The seen-through test on what is seen inside a loop: the fraction of its measured interior
/// pixels that lie behind it (`Ok`), or why the loop is not a hole.
fn seen_through_verdict(
    view: &InteriorView,
    o: &HoleOptions,
) -> Result<Real, (RejectReason, String)> {
    let InteriorView {
        total,
        behind,
        front,
        ..
    } = *view;
    let measured = behind + front;
    let lower = wilson_lower_bound(behind, measured);
    let seen = if measured > 0 {
        behind as Real / measured as Real
    } else {
        0.0
    };
    if total < o.min_interior_pixels {
        return Err((
            RejectReason::TooSmall,
            format!(
                "{total} pixels inside the loop, need {} (a fold of one surface, not a hole)",
                o.min_interior_pixels
            ),
        ));
    }
    let seen_through =
        seen >= o.min_seen_through_fraction || lower >= o.min_seen_through_lower_bound;
    if measured == 0 || (measured < o.min_interior_pixels && !seen_through) {
        // No depth inside, or too few pixels with depth to tell (a speck of the handle's own
        // surface among the missing depth of an opening in the projector's shadow).
        if !o.accept_unmeasured {
            let detail = if measured == 0 {
                format!("all {total} pixels inside the loop have no depth")
            } else {
                format!(
                    "only {measured} of {total} pixels inside the loop have depth, fewer than {} ({behind} behind the loop)",
                    o.min_interior_pixels
                )
            };
            return Err((RejectReason::InteriorUnmeasured, detail));
        }
    } else if !seen_through {
        return Err((
            RejectReason::NotSeenThrough,
            format!(
                "{behind} of {measured} measured pixels inside are behind the loop (fraction {seen:.2} < {:.2}, lower bound {:.2} < {:.2})",
                o.min_seen_through_fraction, lower, o.min_seen_through_lower_bound
            ),
        ));
    }
    Ok(seen)
}

/// The loop's candidate normals, each oriented away from the hand camera (see
/// [`NormalMethod`]), with the thin band they came from.
struct NormalEstimates {
    corner: Vec3,
    newell: Vec3,
    fit: Vec3,
    robust: Vec3,
    band: Vec3,
    body_axis: Vec3,
    auto: Vec3,
    /// Centroid of the thin band, where there is one (at least 30 points).
    band_centroid: Option<Point>,
    /// The bar's radius from the band's width.
    tube_radius_m: Option<Real>,
    /// The thin part of the contour.
    thin_pts: Vec<Point>,
    /// The body the band is a handle of.
    body_cylinder: Option<BodyCylinder>,
}

/// Estimates the loop's normals from its contour, its thin band and the body beside it.
fn estimate_normals(
    ctx: &HoleContext<'_>,
    mesh: &ClusterMesh,
    lp: &Loop,
    contour_px: &[[u32; 2]],
    pts: &[Point],
    geo_pts: &[Point],
    contour_mean: Point,
) -> NormalEstimates {
    let w = ctx.cloud.width;
    let (corner, newell, fit) = contour_normals(geo_pts);
    let p_h = ctx.hand_camera;
    let orient = |n: Vec3| -> Vec3 {
        let n = if n.norm() > 1e-12 {
            n.normalize()
        } else {
            Vec3::z()
        };
        if n.dot(&(contour_mean - p_h)) < 0.0 {
            -n
        } else {
            n
        }
    };
    let noise_m = 2.0 * crate::perception::mesh2d::kinect_sigma_m(contour_mean.z)
        + crate::perception::mesh2d::kinect_step_m(contour_mean.z);
    // Material up to 3 cm wide counts as thin (a ring's tube, a mug's or a pitcher's handle).
    let thin_px = (0.03 / (contour_mean.z.max(0.1) * ctx.pitch)).clamp(6.0, 40.0) as f32;
    let (band, tube_radius_m, thin) = thin_band(ctx, mesh, lp, contour_px, 6.0, thin_px);
    let thin_pts: Vec<Point> = thin.iter().map(|&k| pts[k]).collect();
    let robust = if thin_pts.len() >= 5 {
        pca_normal(&thin_pts).unwrap_or(fit)
    } else {
        robust_contour_normal(geo_pts, noise_m.max(0.003)).unwrap_or(fit)
    };
    let robust = orient(robust);
    let band_ok = band.len() >= 30;
    let band_n = orient(if band_ok {
        trimmed_plane_normal(&band, 2.5, noise_m.max(0.003)).unwrap_or(robust)
    } else {
        robust
    });
    // The rest of the object, for the body-axis normal (only where there is a band to use it):
    // its axis from the body's surface normals, else along the band's principal axis.
    let body_px: Vec<(usize, usize)> = if !band_ok {
        Vec::new()
    } else {
        let step = ((mesh.lw * mesh.lh) as Real / 6000.0)
            .sqrt()
            .ceil()
            .max(1.0) as usize;
        let mut v = Vec::new();
        for y in (mesh.v0..mesh.v0 + mesh.lh).step_by(step) {
            for x in (mesh.u0..mesh.u0 + mesh.lw).step_by(step) {
                if mesh.component_of(x, y) == Some(lp.component) && !ctx.cloud.is_guessed(y * w + x)
                {
                    v.push((x, y));
                }
            }
        }
        v
    };
    let body_cylinder = if body_px.is_empty() {
        None
    } else {
        let body: Vec<Point> = body_px
            .iter()
            .map(|&(x, y)| p3(ctx.cloud.point(y * w + x)))
            .collect();
        axis_from_surface_normals(ctx.cloud, mesh, lp.component, &body_px, 3)
            .and_then(|axis| body_beside_bar(&band, &body, &axis, 0.015))
            .or_else(|| {
                let (_, _, axes) = principal_axes(&band)?;
                body_beside_bar(&band, &body, &axes[2], 0.015)
            })
    };
    let body_n = body_cylinder.map(|c| orient(c.hole_normal));
    let band_centroid = band_ok.then(|| centroid(&band));
    // The handle on a body: the plane through the band and the body's axis, the band's plane
    // where there is no body (a ring). Measured on every loop near a true hole of seeds
    // 30000-30599 (median / p90 error, degrees): scanned mug 10.7 / 28.1 by the band plane,
    // 6.7 / 13.0 with the axis along the band, 4.5 / 7.2 with the axis from surface normals
    // first; scanned pitcher 5.8 / 42.8, 4.2 / 27.8, 3.8 / 13.4; procedural mug 1.6 / 8.6,
    // 1.9 / 4.2, 2.2 / 3.8.
    let body_axis_n = body_n.unwrap_or(band_n);
    // Auto: the body-axis plane for a handle on a body, else the band's plane, which has no
    // grazing-edge bias (trimmed, so the mug body that a handle's band catches where the two
    // meet does not tilt it), and the thin part of the contour where there is no band.
    let auto_n = body_axis_n;
    let (corner, newell, fit) = (orient(corner), orient(newell), orient(fit));
    NormalEstimates {
        corner,
        newell,
        fit,
        robust,
        band: band_n,
        body_axis: body_axis_n,
        auto: auto_n,
        band_centroid,
        tube_radius_m,
        thin_pts,
        body_cylinder,
    }
}

/// A loop's contour points: all of them, which are guessed (nearer than the sensor's range),
/// those that place it (the measured ones, or all when too few are), their mean, and the
/// farthest depth.
struct ContourPoints<'a> {
    pts: &'a [Point],
    guessed: &'a [bool],
    geo: &'a [Point],
    mean: Point,
    z_ref_m: Real,
}

/// The hole's frame and its opening measured on its plane.
struct Opening {
    long: Vec3,
    short: Vec3,
    /// The contour in 3-D: measured points as they are, guessed ones on the plane.
    contour_3d: Vec<Point>,
    cuboid_center: Point,
    cuboid_extents_m: [Real; 3],
    area_m2: Real,
    pole: Point,
    width_m: Real,
    /// Where the opening is a handle's whole opening ([`handle_opening`]): the fraction of
    /// the measured pixels seen through it that lie behind its plane.
    whole_seen: Option<Real>,
}

/// Measures the opening of a loop on the plane of normal `n_hat` (see [`Opening`]).
fn measure_opening(
    ctx: &HoleContext<'_>,
    (handle_mesh, component): (&ClusterMesh, u32),
    n_hat: Vec3,
    est: &NormalEstimates,
    c: &ContourPoints<'_>,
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
    // The hole's plane: through the thin band moved back by the tube's visible depth (the
    // visible surface of a tube of radius r lies on average pi/4 r in front of its centre
    // line), else through the thin part of the contour, else through the whole contour.
    let plane_point = match (est.band_centroid, est.tube_radius_m) {
        (Some(bc), Some(r)) => {
            bc + (bc - Point::origin()).normalize() * (std::f64::consts::FRAC_PI_4 * r)
        }
        _ if !est.thin_pts.is_empty() => centroid(&est.thin_pts),
        _ => c.mean,
    };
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
    let whole = handle_opening(
        ctx,
        handle_mesh,
        component,
        &body,
        &plane_point,
        &widened.pole,
        (2.0 * crate::perception::mesh2d::kinect_sigma_m(c.mean.z)
            + crate::perception::mesh2d::kinect_step_m(c.mean.z))
        .max(0.004),
    );
    whole
        .and_then(|w| whole_opening(w, n_hat, &widened, &contour_3d, o, plateau_m))
        .unwrap_or(widened)
}

/// Area, pole and width of an opening's outline on its plane, in the frame (long, short);
/// `edge_m` is how far the true edge lies beyond the outline, `plateau_m` the pole's plateau
/// (see [`central_pole`]).
fn measure_outline(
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
    let area_m2 = polygon_area(&poly).abs();
    let (pole, width_m) = match central_pole(&decimate(&poly, 96), plateau_m) {
        Some((q, r)) => (plane_centre + long * q[0] + short * q[1], 2.0 * r + edge_m),
        None => (plane_centre, 0.0),
    };
    (area_m2, pole, width_m)
}

/// A handle's whole opening ([`handle_opening`]) as the hole's opening, in its own frame (its
/// outline is the contour; across the plane the cuboid keeps the seen contour's depth): where
/// it is seen through as a loop must be (see `seen_through_verdict`) and is wider than the
/// opening the loop gives (`seen`).
fn whole_opening(
    whole: WholeOpening,
    n_hat: Vec3,
    seen: &Opening,
    contour_3d: &[Point],
    o: &HoleOptions,
    plateau_m: Real,
) -> Option<Opening> {
    let measured = whole.behind + whole.front;
    let whole_seen = whole.behind as Real / measured.max(1) as Real;
    if whole.behind < o.min_interior_pixels || whole_seen < o.min_seen_through_fraction {
        return None;
    }
    let outline = whole.outline;
    let (_, _, axes) = principal_axes(&outline)?;
    let long = (axes[2] - n_hat * axes[2].dot(&n_hat)).normalize();
    let short = n_hat.cross(&long);
    let (area_m2, pole, width_m) = measure_outline(&outline, long, short, 0.0, plateau_m);
    if width_m <= seen.width_m {
        return None;
    }
    let mean = centroid(&outline);
    let frame = [long, short, n_hat];
    let (mut lo, mut hi) = ([Real::MAX; 3], [Real::MIN; 3]);
    for p in outline.iter().chain(contour_3d) {
        for j in 0..3 {
            let v = (p - mean).dot(&frame[j]);
            lo[j] = lo[j].min(v);
            hi[j] = hi[j].max(v);
        }
    }
    let mid: Vec<Real> = (0..3).map(|j| 0.5 * (lo[j] + hi[j])).collect();
    Some(Opening {
        long,
        short,
        contour_3d: outline,
        cuboid_center: mean + long * mid[0] + short * mid[1] + n_hat * mid[2],
        cuboid_extents_m: [hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2]],
        area_m2,
        pole,
        width_m,
        whole_seen: Some(whole_seen),
    })
}

/// The size and view tests of a loop that is seen through, and its score (`Ok`): `seen` is its
/// seen-through fraction, `None` where nothing inside it was measured.
fn size_verdict(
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

/// Analyses one inner loop of a cluster mesh.
///
/// # Errors
/// The candidate with its reject reason when the loop is not an accepted hole.
pub fn analyse_loop(
    ctx: &HoleContext<'_>,
    mesh: &ClusterMesh,
    lp: &Loop,
    cluster_id: usize,
) -> Result<Hole, Box<Candidate>> {
    let o = ctx.opts;
    let w = ctx.cloud.width;
    let contour_px: Vec<[u32; 2]> = lp
        .vertices
        .iter()
        .map(|&g| [g % w as u32, g / w as u32])
        .collect();
    let reject = |reason, detail: String, width: Option<Real>, centre: Option<[Real; 3]>| {
        Box::new(Candidate {
            cluster_id,
            reason,
            detail,
            edge_count: lp.vertices.len(),
            width_m: width,
            center_camera: centre,
            contour_px: contour_px.clone(),
        })
    };
    if lp.vertices.len() < o.min_loop_edges {
        return Err(reject(
            RejectReason::TooFewEdges,
            format!("{} edges, need {}", lp.vertices.len(), o.min_loop_edges),
            None,
            None,
        ));
    }
    let pts: Vec<Point> = lp
        .vertices
        .iter()
        .map(|&g| p3(ctx.cloud.point(g as usize)))
        .collect();
    // Guessed contour points (material nearer than the sensor's range) have no measured depth:
    // the normal, the plane and the cuboid are estimated from the measured ones.
    let guessed: Vec<bool> = lp
        .vertices
        .iter()
        .map(|&g| ctx.cloud.is_guessed(g as usize))
        .collect();
    let measured_pts: Vec<Point> = pts
        .iter()
        .zip(&guessed)
        .filter(|(_, g)| !**g)
        .map(|(p, _)| *p)
        .collect();
    // Too few measured points to place the loop by: it is rejected below as
    // `contour_unmeasured`; until then its guessed points stand in.
    let few_measured = measured_pts.len() < MIN_MEASURED_CONTOUR_POINTS;
    let geo_pts: &[Point] = if few_measured { &pts } else { &measured_pts };
    let contour_mean = centroid(geo_pts);
    let contour_centre = Some([contour_mean.x, contour_mean.y, contour_mean.z]);
    let z_ref = pts.iter().map(|p| p.z).fold(Real::MIN, Real::max);
    let keep = (geo_pts.len() / 64).max(1);
    let contour_uvz: Vec<(Real, Real, Real)> = contour_px
        .iter()
        .zip(&pts)
        .zip(&guessed)
        .filter(|(_, g)| few_measured || !**g)
        .step_by(keep)
        .map(|((px, p), _)| (px[0] as Real, px[1] as Real, p.z))
        .collect();
    let view = view_inside(ctx, mesh, lp, &contour_px, &contour_uvz);
    let InteriorView {
        total,
        behind,
        front,
        ..
    } = view;
    let measured = behind + front;
    // A loop with too little inside it can still run round part of a handle's opening seen
    // steeply, the rest hidden behind the bar or showing the body behind it: it is kept while
    // the handle's whole opening is looked for (see `handle_opening`), and stands rejected
    // unless that opening is found and seen through.
    let verdict = seen_through_verdict(&view, o);
    let in_body_plane = matches!(o.normal_method, NormalMethod::Auto | NormalMethod::BodyAxis);
    if let Err((reason, detail)) = &verdict
        && !(*reason == RejectReason::TooSmall && in_body_plane && !few_measured)
    {
        return Err(reject(*reason, detail.clone(), None, contour_centre));
    }
    // A loop of material that is all (or all but a few pixels) nearer than the sensor's range
    // has no measured point to place it by: its plane, depth and direction would be guesses.
    if few_measured {
        return Err(reject(
            RejectReason::ContourUnmeasured,
            format!(
                "only {} of {} contour points have depth, need {MIN_MEASURED_CONTOUR_POINTS} (the rest is material nearer than the sensor's range)",
                measured_pts.len(),
                pts.len()
            ),
            None,
            contour_centre,
        ));
    }
    let est = estimate_normals(ctx, mesh, lp, &contour_px, &pts, geo_pts, contour_mean);
    let n_hat = match o.normal_method {
        NormalMethod::CornerSum => est.corner,
        NormalMethod::Newell => est.newell,
        NormalMethod::PlaneFit => est.fit,
        NormalMethod::RobustFit => est.robust,
        NormalMethod::BandFit => est.band,
        NormalMethod::BodyAxis => est.body_axis,
        NormalMethod::Auto => est.auto,
    };
    let contour = ContourPoints {
        pts: &pts,
        guessed: &guessed,
        geo: geo_pts,
        mean: contour_mean,
        z_ref_m: z_ref,
    };
    let Opening {
        long,
        short,
        contour_3d,
        cuboid_center,
        cuboid_extents_m,
        area_m2,
        pole,
        width_m,
        whole_seen,
    } = measure_opening(ctx, (mesh, lp.component), n_hat, &est, &contour);
    let seen = match (verdict, whole_seen) {
        (Ok(seen), _) => seen,
        (Err(_), Some(seen)) => seen,
        (Err((reason, detail)), None) => {
            return Err(reject(reason, detail, None, contour_centre));
        }
    };
    let pixel_m = z_ref * ctx.pitch;
    let ray = pole - Point::origin();
    let tilt = angle_between(&n_hat, &ray);
    let centre_arr = [pole.x, pole.y, pole.z];
    let poly_img: Vec<[Real; 2]> = contour_px
        .iter()
        .map(|p| [p[0] as Real, p[1] as Real])
        .collect();
    // A handle's whole opening is seen as its outline projects into the image.
    let apparent_width_m = if whole_seen.is_some() {
        let projected: Vec<[Real; 2]> = contour_3d
            .iter()
            .map(|p| [p.x / (p.z * ctx.pitch), p.y / (p.z * ctx.pitch)])
            .collect();
        pole_of_inaccessibility(&projected).map(|(_, r)| 2.0 * r * pixel_m)
    } else {
        pole_of_inaccessibility(&decimate(&poly_img, 96)).map(|(_, r)| (2.0 * r + 1.0) * pixel_m)
    }
    .unwrap_or(0.0);
    let score = size_verdict(
        o,
        tilt,
        width_m,
        apparent_width_m,
        (measured > 0 || whole_seen.is_some()).then_some(seen),
    )
    .map_err(|(reason, detail)| reject(reason, detail, Some(width_m), Some(centre_arr)))?;
    let cam = HoleGeometry {
        reaching_point_pole: centre_arr,
        reaching_point_cuboid: [cuboid_center.x, cuboid_center.y, cuboid_center.z],
        normal: arr(&n_hat),
        normals: Normals {
            corner_sum: arr(&est.corner),
            newell: arr(&est.newell),
            plane_fit: arr(&est.fit),
            robust_fit: arr(&est.robust),
            band_fit: arr(&est.band),
            body_axis: arr(&est.body_axis),
            auto: arr(&est.auto),
        },
        long_axis: arr(&long),
        cuboid: Cuboid {
            center: [cuboid_center.x, cuboid_center.y, cuboid_center.z],
            axes: [arr(&long), arr(&short), arr(&n_hat)],
            extents_m: cuboid_extents_m,
        },
        contour: contour_3d.iter().map(|p| [p.x, p.y, p.z]).collect(),
    };
    let base = ctx.base_from_camera.map(|t| transform_geometry(&cam, &t));
    Ok(Hole {
        id: 0,
        cluster_id,
        object_cluster_ids: vec![cluster_id],
        score,
        width_m,
        apparent_width_m,
        area_m2,
        tilt_rad: tilt,
        edge_count: lp.vertices.len(),
        normal_method: o.normal_method,
        seen_through_fraction: seen,
        interior_pixels: total,
        rim_depth_m: est.tube_radius_m.map(|r| 2.0 * r),
        camera: cam,
        base,
        contour_px,
    })
}

/// Expresses hole geometry in another frame (`to_from_camera`).
pub fn transform_geometry(g: &HoleGeometry, t: &Iso3) -> HoleGeometry {
    let tp = |a: &[Real; 3]| {
        let q = t * Point::new(a[0], a[1], a[2]);
        [q.x, q.y, q.z]
    };
    let tv = |a: &[Real; 3]| {
        let q = t.rotation * Vec3::new(a[0], a[1], a[2]);
        [q.x, q.y, q.z]
    };
    HoleGeometry {
        reaching_point_pole: tp(&g.reaching_point_pole),
        reaching_point_cuboid: tp(&g.reaching_point_cuboid),
        normal: tv(&g.normal),
        normals: Normals {
            corner_sum: tv(&g.normals.corner_sum),
            newell: tv(&g.normals.newell),
            plane_fit: tv(&g.normals.plane_fit),
            robust_fit: tv(&g.normals.robust_fit),
            band_fit: tv(&g.normals.band_fit),
            body_axis: tv(&g.normals.body_axis),
            auto: tv(&g.normals.auto),
        },
        long_axis: tv(&g.long_axis),
        cuboid: Cuboid {
            center: tp(&g.cuboid.center),
            axes: [
                tv(&g.cuboid.axes[0]),
                tv(&g.cuboid.axes[1]),
                tv(&g.cuboid.axes[2]),
            ],
            extents_m: g.cuboid.extents_m,
        },
        contour: g.contour.iter().map(tp).collect(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::perception::cloud::PointCloud;
    use rand::{Rng, SeedableRng};
    use rand_pcg::Pcg64Mcg;

    #[test]
    fn a_body_seen_obliquely_bounds_the_opening_at_its_surface_not_its_silhouette() {
        // A vertical mug body of radius 4 cm about the z axis; the handle's plane is y = 0,
        // the handle toward +x. A camera ray grazing the body at 33 degrees to that plane
        // touches it at t and meets the plane 4 cm / sin(33 deg) from the axis.
        let r = 0.04;
        let body = BodyCylinder {
            axis: Vec3::z(),
            centre: Point::origin(),
            radius_m: r,
            toward_band: Vec3::x(),
            hole_normal: Vec3::y(),
        };
        let ray_angle = 33.0_f64.to_radians();
        let ray = Vec3::new(ray_angle.cos(), ray_angle.sin(), 0.0);
        let touch = Point::new(r * ray_angle.sin(), -r * ray_angle.cos(), 0.01);
        let on_plane_at = touch + ray * (-touch.y / ray.y);
        assert!((on_plane_at.x - r / ray_angle.sin()).abs() < 1e-9);
        // A point of the handle's band, 3 cm off the body, where the contour meets the plane.
        let band = Point::new(0.075, 0.0, 0.01);
        let out = body_bounded_opening(&[touch, band], &[on_plane_at, band], &body);
        assert!(
            (out[0] - Point::new(r, 0.0, 0.01)).norm() < 1e-9,
            "{:?}",
            out[0]
        );
        assert_eq!(out[1], band);
        // A contour point of the body that the plane already meets at the surface stays.
        let level = Point::new(r, 0.0, -0.02);
        assert_eq!(body_bounded_opening(&[level], &[level], &body)[0], level);
    }

    #[test]
    fn reject_reason_names_are_the_json_names() {
        for r in [
            RejectReason::TooFewEdges,
            RejectReason::TooSmall,
            RejectReason::NotSeenThrough,
            RejectReason::InteriorUnmeasured,
            RejectReason::ContourUnmeasured,
            RejectReason::LowScore,
            RejectReason::SameOpening,
        ] {
            assert_eq!(serde_json::to_value(r).unwrap(), r.as_str());
        }
    }

    fn circle(n: usize, r: Real, tilt: Real) -> Vec<Point> {
        (0..n)
            .map(|i| {
                let a = i as Real / n as Real * std::f64::consts::TAU;
                let (x, y) = (r * a.cos(), r * a.sin());
                // Tilt about the x axis, then place 1 m in front of the camera.
                Point::new(x, y * tilt.cos(), 1.0 + y * tilt.sin())
            })
            .collect()
    }

    #[test]
    fn all_normal_estimators_agree_on_a_clean_circle() {
        let pts = circle(64, 0.02, 0.5);
        let (c, n, f) = contour_normals(&pts);
        let truth = Vec3::new(0.0, -(0.5f64).sin(), 0.5f64.cos());
        for v in [c, n, f] {
            let a = angle_between(&v, &truth).min(angle_between(&-v, &truth));
            assert!(a < 1e-6, "{v}");
        }
    }

    #[test]
    fn the_trimmed_plane_sheds_a_body_caught_at_the_band_ends() {
        // A C-shaped band of a handle in the plane z = 1 m (tilted 30 degrees about x), with
        // a few millimetres of tube relief, and at one end a patch of mug body 15-25 mm off it.
        let tilt: Real = 0.5;
        let truth = Vec3::new(0.0, -tilt.sin(), tilt.cos());
        let place = |x: Real, y: Real, off: Real| {
            Point::new(x, y * tilt.cos(), 1.0 + y * tilt.sin()) + truth * off
        };
        let mut pts = Vec::new();
        for i in 0..200 {
            let a = -1.4 + 2.8 * i as Real / 199.0;
            for k in 0..3 {
                let r = 0.025 + 0.004 * k as Real;
                pts.push(place(r * a.cos(), r * a.sin(), 0.002 * (k % 2) as Real));
            }
        }
        for i in 0..60 {
            let y = 0.024 + 0.008 * (i % 6) as Real / 5.0;
            let x = -0.004 + 0.008 * (i / 6) as Real / 9.0;
            pts.push(place(x, y, 0.015 + 0.01 * (i % 3) as Real / 2.0));
        }
        let err = |n: Vec3| angle_between(&n, &truth).min(angle_between(&-n, &truth));
        let plain = err(pca_normal(&pts).unwrap());
        let trimmed = err(trimmed_plane_normal(&pts, 2.5, 0.003).unwrap());
        assert!(plain > 5f64.to_radians(), "plain fit {plain}");
        assert!(trimmed < 1f64.to_radians(), "trimmed fit {trimmed}");
    }

    #[test]
    fn the_wilson_bound_needs_many_pixels_to_vouch_for_a_lower_fraction() {
        // 129 of 172 (0.75) is strong evidence of a fraction above 0.65; 7 of 10 (0.70) is not.
        assert!(wilson_lower_bound(129, 172) > 0.68 && wilson_lower_bound(129, 172) < 0.70);
        assert!(wilson_lower_bound(7, 10) < 0.5);
        assert!(wilson_lower_bound(10, 10) > 0.75 && wilson_lower_bound(10, 10) < 1.0);
        assert_eq!(wilson_lower_bound(0, 0), 0.0);
        assert_eq!(wilson_lower_bound(0, 50), 0.0);
    }

    #[test]
    fn a_bar_beside_a_body_gives_the_plane_through_the_body_axis() {
        // A mug body (radius 4 cm, axis tipped 20 degrees) seen on its camera side, and a
        // straight handle bar 6.5 cm from the axis, noisy by 2 mm. The hole's normal is
        // perpendicular to the bar and to the radial direction from the axis to the bar.
        let axis = Vec3::new(0.0, 20f64.to_radians().cos(), 20f64.to_radians().sin());
        let radial = Vec3::new(0.8, 0.0, 0.6)
            .cross(&axis)
            .cross(&axis)
            .normalize();
        let side = axis.cross(&radial);
        let centre = Point::new(0.05, -0.02, 1.0);
        let mut rng = Pcg64Mcg::seed_from_u64(4);
        let mut noise = || Vec3::from_fn(|_, _| rng.random_range(-0.002..0.002));
        let mut body = Vec::new();
        for i in 0..60 {
            for j in 0..40 {
                // The half of the cylinder facing the camera (-z), 8 cm tall.
                let a = std::f64::consts::PI * (i as Real / 59.0 - 0.5);
                let dir = radial * a.sin() - side * a.cos();
                let q = centre + axis * (0.002 * j as Real - 0.04) + dir * 0.04;
                body.push(q + noise());
            }
        }
        let bar: Vec<Point> = (0..80)
            .map(|k| centre + radial * 0.065 + axis * (0.0006 * k as Real - 0.024) + noise())
            .collect();
        // The bar itself is body to the test: it sits inside `min_offset_m` and is skipped.
        let mut all = body.clone();
        all.extend_from_slice(&bar);
        let along = principal_axes(&bar).unwrap().2[2];
        let n = body_beside_bar(&bar, &all, &along, 0.015)
            .map(|c| c.hole_normal)
            .expect("a bar on a body");
        let err = n.angle(&side).min(std::f64::consts::PI - n.angle(&side));
        assert!(err.to_degrees() < 2.0, "{}", err.to_degrees());
        // A ring's band has no body beside it: no answer.
        assert!(body_beside_bar(&bar, &bar, &along, 0.015).is_none());
        // The bar inside the body's circle is not a handle on that body.
        let inner: Vec<Point> = bar.iter().map(|p| p - radial * 0.045).collect();
        assert!(body_beside_bar(&inner, &body, &along, 0.015).is_none());
    }

    #[test]
    fn surface_normals_of_a_cylinder_give_its_axis() {
        // A cylinder (radius 4 cm, 10 cm long) 1 m in front of the camera, its axis tipped 35
        // degrees out of the image plane, ray-cast into a 160 x 160 grid with 1 mm noise.
        let axis = Vec3::new(0.2, 35f64.to_radians().cos(), 35f64.to_radians().sin()).normalize();
        let c = Vec3::new(0.0, 0.0, 1.0);
        let (w, h, f) = (160usize, 160usize, 525.0);
        let mut rng = Pcg64Mcg::seed_from_u64(9);
        let perp = |v: Vec3| v - axis * v.dot(&axis);
        let points: Vec<[f32; 3]> = (0..w * h)
            .map(|i| {
                let d = Vec3::new((i % w) as Real - 80.0, (i / w) as Real - 80.0, f).normalize();
                let (dd, cc) = (perp(d), perp(c));
                let (qa, qb, qc) = (dd.dot(&dd), dd.dot(&cc), cc.dot(&cc) - 0.04 * 0.04);
                let disc = qb * qb - qa * qc;
                let t = (qb - disc.max(0.0).sqrt()) / qa;
                let p = d * (t + rng.random_range(-0.001..0.001));
                if disc < 0.0 || (p - c).dot(&axis).abs() > 0.05 {
                    [f32::NAN; 3]
                } else {
                    [p.x as f32, p.y as f32, p.z as f32]
                }
            })
            .collect();
        let component: Vec<u32> = points
            .iter()
            .map(|p| if p[0].is_finite() { 0 } else { u32::MAX })
            .collect();
        let cloud = PointCloud {
            points,
            width: w,
            height: h,
            intrinsics: None,
        };
        let grid = Grid::new(&cloud);
        let mesh = ClusterMesh {
            u0: 0,
            v0: 0,
            lw: w,
            lh: h,
            component_sizes: vec![component.iter().filter(|&&k| k == 0).count()],
            component,
            triangles: 0,
            loops: Vec::new(),
        };
        let samples: Vec<(usize, usize)> = (0..w * h).map(|i| (i % w, i / w)).collect();
        let found = axis_from_surface_normals(&grid, &mesh, 0, &samples, 3).expect("an axis");
        let err = found
            .angle(&axis)
            .min(std::f64::consts::PI - found.angle(&axis));
        assert!(err.to_degrees() < 3.0, "{}", err.to_degrees());
        // Too few normals: no axis.
        assert!(axis_from_surface_normals(&grid, &mesh, 0, &samples[..200], 3).is_none());
    }

    #[test]
    fn pole_of_a_square_and_a_half_disc() {
        let sq = [[0.0, 0.0], [2.0, 0.0], [2.0, 2.0], [0.0, 2.0]];
        let (p, r) = pole_of_inaccessibility(&sq).unwrap();
        assert!((p[0] - 1.0).abs() < 1e-3 && (p[1] - 1.0).abs() < 1e-3 && (r - 1.0).abs() < 1e-3);
        // Half disc of radius 1 on the x axis: inscribed circle radius 1/2 centred at (0, 1/2).
        let mut hd: Vec<[Real; 2]> = (0..=64)
            .map(|i| {
                let a = i as Real / 64.0 * std::f64::consts::PI;
                [a.cos(), a.sin()]
            })
            .collect();
        hd.push([0.0, 0.0]);
        let (p, r) = pole_of_inaccessibility(&hd).unwrap();
        assert!(
            (r - 0.5).abs() < 2e-3 && (p[1] - 0.5).abs() < 5e-3,
            "{p:?} {r}"
        );
    }

    /// A 200 x 26 slot widened by 0.3 between x = 60 and x = 80: the largest clearance is
    /// there, the plateau within 1 of it spans nearly the whole slot.
    fn slot_with_a_wider_stretch() -> Vec<[Real; 2]> {
        let mut outline: Vec<[Real; 2]> = (0..=200)
            .map(|i| {
                let x = -100.0 + i as Real;
                [
                    x,
                    if (60.0..=80.0).contains(&x) {
                        13.3
                    } else {
                        13.0
                    },
                ]
            })
            .collect();
        let bottom: Vec<[Real; 2]> = outline.iter().rev().map(|p| [p[0], -p[1]]).collect();
        outline.extend(bottom);
        outline
    }

    #[test]
    fn central_pole_takes_the_middle_of_a_slot() {
        let slot = slot_with_a_wider_stretch();
        let (p, r) = pole_of_inaccessibility(&slot).unwrap();
        assert!(
            (55.0..=85.0).contains(&p[0]) && (r - 13.3).abs() < 0.05,
            "{p:?} {r}"
        );
        let (c, rc) = central_pole(&slot, 1.0).unwrap();
        assert_eq!(rc, r, "the width stays the largest clearance");
        assert!(c[0].abs() < 20.0 && c[1].abs() < 0.5, "{c:?}");
        // On the plateau, as a reaching point must be.
        assert!(clearance_above(&slot, c, Real::MIN).unwrap() > r - 1.0);
        // Tolerance 0 is the plain pole; one below the stretch's excess keeps the stretch.
        assert_eq!(central_pole(&slot, 0.0).unwrap().0, p);
        let narrow = central_pole(&slot, 0.2).unwrap().0;
        assert!((55.0..=85.0).contains(&narrow[0]), "{narrow:?}");
    }

    #[test]
    fn central_pole_keeps_a_gourds_larger_lobe() {
        // The union of two discs, radius 10 at x = 0 and radius 7 at x = 14 (a gourd), walked
        // by angle about (5, 0), a point inside both: the cuboid centre falls in the waist; the
        // central pole stays in the big lobe.
        let reach = |dir: [Real; 2], cx: Real, rad: Real| {
            let ox = 5.0 - cx;
            let b = ox * dir[0];
            let disc = b * b - (ox * ox - rad * rad);
            if disc < 0.0 { 0.0 } else { -b + disc.sqrt() }
        };
        let gourd: Vec<[Real; 2]> = (0..720)
            .map(|k| {
                let a = k as Real / 720.0 * std::f64::consts::TAU;
                let dir = [a.cos(), a.sin()];
                let t = reach(dir, 0.0, 10.0).max(reach(dir, 14.0, 7.0));
                [5.0 + t * dir[0], t * dir[1]]
            })
            .collect();
        let (c, r) = central_pole(&gourd, 1.0).unwrap();
        assert!(
            (r - 10.0).abs() < 0.1 && c[0].abs() < 1.0 && c[1].abs() < 1.0,
            "{c:?} {r}"
        );
    }

    #[test]
    fn interior_rasterisation_excludes_the_boundary() {
        let sq = [[0, 0], [4, 0], [4, 4], [0, 4]];
        let mut n = 0;
        interior_pixels(&sq, |u, v| {
            assert!((1..=3).contains(&u) && (1..=3).contains(&v));
            n += 1;
        });
        assert_eq!(n, 9);
    }
}
