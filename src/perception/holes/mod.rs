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
//!
//! The rooms: `interior` (the seen-through test), `normals` (the estimators and the band),
//! `handle` (a handle on a body: its cylinder and whole opening), `opening` (frame, cuboid,
//! reaching point, size); this module holds the types and [`analyse_loop`], which runs them in
//! order on one loop. The polygon helpers are in [`crate::geometry::polygon`].

use serde::Serialize;

use crate::geometry::{Iso3, Point, Real, Vec3, angle_between, centroid, p3};
use crate::perception::grid::Grid;
use crate::perception::mesh2d::Loop;

pub use handle::ComponentBodies;

mod handle;
mod interior;
mod normals;
mod opening;

use crate::geometry::polygon::*;
use handle::*;
use interior::*;
use normals::*;
use opening::*;

/// How the insertion direction is computed from the contour.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, serde::Deserialize)]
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
    /// A missing pixel inside a loop counts as behind it when its row's run of missing pixels
    /// is the projector's shadow of something at least that deep (the run's length bounds the
    /// depth: see `GapOptions::projector_baseline_m`); off, such pixels are unmeasured. Off by
    /// default: on the synthetic scenes it finds handles wholly in their own shadow, but on the
    /// real scans it also takes islands of missing depth on an object's face (a label, a
    /// reflection) for holes, which the simulated sensor never makes.
    pub depth_from_shadows: bool,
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
            depth_from_shadows: false,
            min_width_m: 0.008,
            min_apparent_width_m: 0.006,
            max_tilt_rad: 75f64.to_radians(),
            min_score: 0.15,
            normal_method: NormalMethod::Auto,
            pole_plateau_px: 1.5,
        }
    }
}

/// The narrowest hole taken when only the depth its projector's shadow implies shows it seen
/// through (see `HoleOptions::depth_from_shadows`; metres): Baxter's narrowest finger, 16 mm
/// across. That evidence is weaker than measured depth (grazing dropout on a steep surface
/// or a shadow at an object's foot can look the same): the spurious loops it opened that we
/// looked at (seeds 40236, 50157, 60273, 70015, 80114, 100131) were 8-10 mm wide, while the
/// handles it found are 20.5 mm wide and more (their true widths).
pub const SHADOW_SEEN_LEAST_WIDTH_M: Real = 0.016;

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
    /// Focal length in pixels times the projector's baseline along +u (metres; 0 when
    /// unknown): the length of a row's missing run in the projector's shadow bounds how far
    /// behind the loop the unlit surface is (see `view_inside`).
    pub projector_fb_px_m: Real,
}

fn arr(v: &Vec3) -> [Real; 3] {
    [v.x, v.y, v.z]
}

/// Analyses one inner loop of a cluster mesh.
///
/// # Errors
/// The candidate with its reject reason when the loop is not an accepted hole.
pub fn analyse_loop(
    ctx: &HoleContext<'_>,
    bodies: &ComponentBodies<'_>,
    lp: &Loop,
    cluster_id: usize,
) -> Result<Hole, Box<Candidate>> {
    let mesh = bodies.mesh;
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
    let lc = LoopContour::of(ctx, lp);
    let (pts, guessed, measured_pts) = (&lc.pts, &lc.guessed, &lc.measured);
    let few_measured = lc.few_measured();
    let geo_pts = lc.geometry_points();
    let contour_mean = centroid(geo_pts);
    let contour_centre = Some([contour_mean.x, contour_mean.y, contour_mean.z]);
    let z_ref = pts.iter().map(|p| p.z).fold(Real::MIN, Real::max);
    let contour_uvz = lc.samples_uvz(&contour_px);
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
    // Seen through only by the shadows' depth (without them the verdict would refuse it).
    let only_by_shadows = match &verdict {
        Ok(_) if view.shadowed > 0 => seen_through_verdict(&view.measured_only(), o).err(),
        _ => None,
    };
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
    let est = estimate_normals(ctx, bodies, lp, &contour_px, pts, geo_pts, contour_mean);
    // A loop refused as it stands is only kept for the handle's whole opening, which is looked
    // for beside a body: without a body it stays refused, as `measure_opening` would leave it
    // (on a real scan, half of the folds with nothing inside them).
    if let Err((reason, detail)) = &verdict
        && est.body_cylinder.is_none()
    {
        return Err(reject(*reason, detail.clone(), None, contour_centre));
    }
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
        pts,
        guessed,
        geo: geo_pts,
        mean: contour_mean,
        z_ref_m: z_ref,
    };
    // The handle beside the body, drawn for its whole opening; a loop refused as it stands is
    // refused now when that drawing encloses no opening at all.
    let plane_point = hole_plane_point(&est, contour_mean);
    let off_body_m = off_body_m(contour_mean.z);
    let enclosure = est
        .body_cylinder
        .filter(|_| in_body_plane)
        .and_then(|body| {
            HandleEnclosure::find(ctx, bodies, lp.component, (&body, &plane_point), off_body_m)
        });
    if let Err((reason, detail)) = &verdict
        && enclosure.is_none()
    {
        return Err(reject(*reason, detail.clone(), None, contour_centre));
    }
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
    } = measure_opening(
        ctx,
        (bodies, lp.component),
        (n_hat, &est, &contour),
        (plane_point, off_body_m),
        enclosure,
    );
    let seen = match (verdict, whole_seen) {
        (Ok(seen), _) => seen,
        (Err(_), Some(seen)) => seen,
        (Err((reason, detail)), None) => {
            return Err(reject(reason, detail, None, contour_centre));
        }
    };
    if let Some((reason, detail)) = only_by_shadows
        && whole_seen.is_none()
        && width_m < SHADOW_SEEN_LEAST_WIDTH_M
    {
        return Err(reject(
            reason,
            format!(
                "{detail}; seen through only by the projector's shadow, which is not taken for a hole {:.1} mm wide (< {:.0} mm)",
                width_m * 1e3,
                SHADOW_SEEN_LEAST_WIDTH_M * 1e3
            ),
            Some(width_m),
            contour_centre,
        ));
    }
    let pixel_m = z_ref * ctx.pitch;
    let ray = pole - Point::origin();
    let tilt = angle_between(&n_hat, &ray);
    let centre_arr = [pole.x, pole.y, pole.z];
    let apparent_width_m =
        apparent_width_m(ctx, &contour_px, &contour_3d, pixel_m, whole_seen.is_some());
    let score = size_verdict(
        o,
        tilt,
        width_m,
        apparent_width_m,
        (measured > 0 || whole_seen.is_some()).then_some(seen),
    )
    .map_err(|(reason, detail)| reject(reason, detail, Some(width_m), Some(centre_arr)))?;
    let cam = camera_geometry(
        &est,
        n_hat,
        [long, short],
        cuboid_center,
        cuboid_extents_m,
        pole,
        &contour_3d,
    );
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

/// A loop's contour points, which of them are guessed (material nearer than the sensor's range
/// has no measured depth), and the measured ones the normal, the plane and the cuboid are
/// estimated from.
struct LoopContour {
    pts: Vec<Point>,
    guessed: Vec<bool>,
    measured: Vec<Point>,
}

impl LoopContour {
    fn of(ctx: &HoleContext<'_>, lp: &Loop) -> Self {
        let pts: Vec<Point> = lp
            .vertices
            .iter()
            .map(|&g| p3(ctx.cloud.point(g as usize)))
            .collect();
        let guessed: Vec<bool> = lp
            .vertices
            .iter()
            .map(|&g| ctx.cloud.is_guessed(g as usize))
            .collect();
        let measured = pts
            .iter()
            .zip(&guessed)
            .filter(|(_, g)| !**g)
            .map(|(p, _)| *p)
            .collect();
        LoopContour {
            pts,
            guessed,
            measured,
        }
    }

    /// Too few measured points to place the loop by: it is rejected as `contour_unmeasured`;
    /// until then its guessed points stand in.
    fn few_measured(&self) -> bool {
        self.measured.len() < MIN_MEASURED_CONTOUR_POINTS
    }

    /// The points the geometry is estimated from.
    fn geometry_points(&self) -> &[Point] {
        if self.few_measured() {
            &self.pts
        } else {
            &self.measured
        }
    }

    /// About 64 of those points as (u, v, camera z), for the interior test.
    fn samples_uvz(&self, contour_px: &[[u32; 2]]) -> Vec<(Real, Real, Real)> {
        let few = self.few_measured();
        let keep = (self.geometry_points().len() / 64).max(1);
        contour_px
            .iter()
            .zip(&self.pts)
            .zip(&self.guessed)
            .filter(|(_, g)| few || !**g)
            .step_by(keep)
            .map(|((px, p), _)| (px[0] as Real, px[1] as Real, p.z))
            .collect()
    }
}

/// The width the opening shows the camera (metres at the contour's depth): the inscribed
/// circle of the contour in the image (plus a pixel for the rim's own), or, for a handle's
/// whole opening, of its outline projected into the image.
fn apparent_width_m(
    ctx: &HoleContext<'_>,
    contour_px: &[[u32; 2]],
    contour_3d: &[Point],
    pixel_m: Real,
    whole: bool,
) -> Real {
    if whole {
        let projected: Vec<[Real; 2]> = contour_3d
            .iter()
            .map(|p| [p.x / (p.z * ctx.pitch), p.y / (p.z * ctx.pitch)])
            .collect();
        pole_of_inaccessibility(&projected).map(|(_, r)| 2.0 * r * pixel_m)
    } else {
        let poly_img: Vec<[Real; 2]> = contour_px
            .iter()
            .map(|p| [p[0] as Real, p[1] as Real])
            .collect();
        pole_of_inaccessibility(&decimate(&poly_img, 96)).map(|(_, r)| (2.0 * r + 1.0) * pixel_m)
    }
    .unwrap_or(0.0)
}

/// The hole's geometry in the camera frame: both reaching points, the chosen normal and every
/// estimator's, the frame's long axis, the circumscribed cuboid (axes long, short, normal) and
/// the contour.
fn camera_geometry(
    est: &NormalEstimates,
    n_hat: Vec3,
    [long, short]: [Vec3; 2],
    cuboid_center: Point,
    cuboid_extents_m: [Real; 3],
    pole: Point,
    contour_3d: &[Point],
) -> HoleGeometry {
    HoleGeometry {
        reaching_point_pole: [pole.x, pole.y, pole.z],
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
    }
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
    use crate::geometry::principal_axes;
    use crate::perception::cloud::PointCloud;
    use crate::perception::mesh2d::ClusterMesh;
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
        let n = body_beside_bar(&bar, &all, &along, 0.015, None)
            .map(|c| c.hole_normal)
            .expect("a bar on a body");
        let err = n.angle(&side).min(std::f64::consts::PI - n.angle(&side));
        assert!(err.to_degrees() < 2.0, "{}", err.to_degrees());
        // A ring's band has no body beside it: no answer.
        assert!(body_beside_bar(&bar, &bar, &along, 0.015, None).is_none());
        // The bar inside the body's circle is not a handle on that body.
        let inner: Vec<Point> = bar.iter().map(|p| p - radial * 0.045).collect();
        assert!(body_beside_bar(&inner, &body, &along, 0.015, None).is_none());
    }

    #[test]
    fn the_body_circle_holds_against_the_rest_of_the_handle_far_out() {
        // An upright mug seen from above (axis along y, camera along +z): the outer wall's
        // camera half (radius 4 cm), the inner wall's far half seen over the rim (3.7 cm), a
        // handle bar 6 cm out and the rest of the handle 8.5 cm out on the bar's side, which
        // the body's points take in because it lies more than 1.5 cm from the bar's line
        // (benchmark seeds 43030 and 44022 of the insertion benchmark). A least-squares
        // circle through all of them is pulled toward the handle; the consensus circle is the
        // outer wall's.
        let axis = Vec3::y();
        let radial = Vec3::new(-0.6, 0.0, 0.8);
        let side = axis.cross(&radial);
        let centre = Point::new(0.0, 0.0, 1.0);
        let mut rng = Pcg64Mcg::seed_from_u64(7);
        let mut noise = || Vec3::from_fn(|_, _| rng.random_range(-0.001..0.001));
        let ring_point = |a: Real, r: Real, h: Real| {
            centre + axis * h + (Vec3::x() * a.cos() + Vec3::z() * a.sin()) * r
        };
        let mut body = Vec::new();
        for i in 0..60 {
            let a = std::f64::consts::PI * (1.0 + i as Real / 59.0);
            for j in 0..40 {
                body.push(ring_point(a, 0.04, 0.002 * j as Real - 0.04) + noise());
            }
            for j in 0..20 {
                body.push(ring_point(a + std::f64::consts::PI, 0.037, 0.002 * j as Real) + noise());
            }
        }
        for k in 0..700 {
            let h = 0.0001 * k as Real - 0.035;
            body.push(
                centre + radial * 0.085 + side * (0.004 * (k % 5) as Real) + axis * h + noise(),
            );
        }
        let bar: Vec<Point> = (0..80)
            .map(|k| centre + radial * 0.06 + axis * (0.0006 * k as Real - 0.024) + noise())
            .collect();
        let off_axis_m = |c: &BodyCylinder| {
            let d = centre - c.centre;
            (d - c.axis * d.dot(&c.axis)).norm()
        };
        let pulled = body_beside_bar(&bar, &body, &axis, 0.015, None);
        assert!(
            pulled.is_none_or(|c| off_axis_m(&c) > 0.005),
            "the least-squares circle was expected off the body: {:?}",
            pulled.map(|c| (off_axis_m(&c), c.radius_m))
        );
        let held = body_beside_bar(&bar, &body, &axis, 0.015, Some(BODY_CIRCLE_LEAST_SHARE))
            .expect("the outer wall");
        assert!(off_axis_m(&held) < 0.002, "{}", off_axis_m(&held));
        assert!((held.radius_m - 0.04).abs() < 0.002, "{}", held.radius_m);
        let err = held.hole_normal.angle(&side);
        assert!(err.min(std::f64::consts::PI - err).to_degrees() < 2.0);
        let (c3, r3) = circle_through(
            nalgebra::Vector2::new(0.05, 0.0),
            nalgebra::Vector2::new(0.0, 0.05),
            nalgebra::Vector2::new(-0.03, -0.04),
        )
        .expect("three points of a circle");
        assert!(c3.norm() < 1e-12 && (r3 - 0.05).abs() < 1e-12);
        // Points a third each on three circles (3, 4 and 5 cm) are no one body.
        let spread: Vec<Point> = (0..1800)
            .map(|k| {
                let a = std::f64::consts::PI * (1.0 + (k / 3) as Real / 599.0);
                ring_point(a, 0.03 + 0.01 * (k % 3) as Real, 0.0001 * (k % 400) as Real)
            })
            .collect();
        assert!(
            body_beside_bar(&bar, &spread, &axis, 0.015, Some(BODY_CIRCLE_LEAST_SHARE)).is_none()
        );
        assert!(body_beside_bar(&bar, &spread, &axis, 0.015, Some(0.3)).is_some());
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
