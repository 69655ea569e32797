//! Table-plane detection: RANSAC plane hypotheses with least-squares refinement, extracted one
//! after another, and the choice of the support plane (the paper's "largest plane", read as the
//! surface the objects stand on): of the planes meeting the up prior, the one with the most
//! points resting on it, then the most inliers. The other planes that no object is (a wall
//! behind the table, a bench beyond it) are kept with the table as its [`Surface`]s, whose
//! points the object stage leaves out.
//!
//! Hypotheses are found and scored on a strided subsample of the grid, which keeps the cost
//! independent of the resolution; the chosen plane is then refined once on every point.

use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;
use serde::Serialize;

use crate::geometry::{Iso3, Point, Real, Vec3, angle_between, any_perpendicular, principal_axes};
use crate::perception::cloud::{PointCloud, is_finite};

/// Options of the plane stage. Distances in metres, angles in radians.
#[derive(Debug, Clone, Serialize)]
pub struct PlaneOptions {
    /// RANSAC inlier distance (default 1 cm, as the paper).
    pub threshold_m: Real,
    /// Upper bound on RANSAC iterations per plane (adaptive stopping usually ends far sooner).
    pub max_iterations: usize,
    /// How many planes to extract one after another before choosing the table.
    pub max_planes: usize,
    /// A plane needs at least this fraction of the sampled points.
    pub min_fraction: Real,
    /// Expected up direction in the camera frame, when the camera pose is known.
    pub up_in_camera: Option<Vec3>,
    /// Planes whose normal is within this angle of `up_in_camera` are preferred.
    pub up_tolerance_rad: Real,
    /// Target number of sample points for hypothesis search.
    pub sample_points: usize,
    /// RNG seed (the result is deterministic for a seed).
    pub seed: u64,
}

impl Default for PlaneOptions {
    fn default() -> Self {
        PlaneOptions {
            threshold_m: 0.01,
            max_iterations: 400,
            max_planes: 4,
            min_fraction: 0.05,
            up_in_camera: None,
            up_tolerance_rad: 25f64.to_radians(),
            sample_points: 4_000,
            seed: 7,
        }
    }
}

/// Without a known camera pose, a table seen by a camera is usually below it: planes within
/// this angle of the camera's -y axis are preferred over walls (only a ranking preference).
const DEFAULT_UP_TOLERANCE_RAD: Real = 70.0 * std::f64::consts::PI / 180.0;

/// A fitted plane `normal . p + offset_m = 0`, normal towards the camera (offset_m > 0).
#[derive(Debug, Clone, Serialize)]
pub struct Plane {
    /// Unit normal in the camera frame, pointing to the camera side.
    pub normal: [Real; 3],
    /// Offset in metres: the camera's height above the plane.
    pub offset_m: Real,
    /// Number of inliers, estimated from the sample for the whole cloud.
    pub inliers: usize,
    /// Area covered by inliers, m^2 (sum of pixel footprints).
    pub area_m2: Real,
    /// RMS distance of inliers to the plane, metres.
    pub rms_m: Real,
    /// Angle between the normal and the up prior, when one was used.
    pub up_angle_rad: Option<Real>,
    /// Convex hull of the inliers in the plane frame (x, y metres): the table's extent.
    pub extent_hull_in_plane: Vec<[Real; 2]>,
    /// The extracted planes beside the table that no object is (walls, surfaces beyond the
    /// table; see [`Surface`]): their points are not objects.
    pub surfaces: Vec<Surface>,
    /// Pose of the plane frame in the camera frame (z = normal).
    #[serde(skip)]
    pub camera_from_plane: Iso3,
}

impl Plane {
    /// Signed height of a camera-frame point above the plane, metres.
    #[inline]
    pub fn height(&self, p: &[f32; 3]) -> Real {
        self.normal[0] * p[0] as Real
            + self.normal[1] * p[1] as Real
            + self.normal[2] * p[2] as Real
            + self.offset_m
    }

    /// Unit normal as a vector.
    pub fn normal_vec(&self) -> Vec3 {
        Vec3::new(self.normal[0], self.normal[1], self.normal[2])
    }

    /// True when the plane-frame point (x, y) lies inside the table's extent hull.
    pub fn extent_contains(&self, xy: [Real; 2]) -> bool {
        convex_contains(&self.extent_hull_in_plane, xy)
    }
}

/// Result of the plane stage: the table and every plane extracted on the way.
#[derive(Debug, Clone, Serialize)]
pub struct PlaneSearch {
    pub table: Plane,
    /// Every extracted plane, in extraction order, with what decided the choice.
    pub extracted: Vec<PlaneFound>,
}

/// One extracted plane and the numbers of the support-plane rule.
#[derive(Debug, Clone, Serialize)]
pub struct PlaneFound {
    /// Unit normal (camera frame, towards the camera) and offset: the camera's height above it.
    pub normal: [Real; 3],
    pub offset_m: Real,
    /// Inliers among the sampled points, and the area they cover (pixel footprints), m^2.
    pub sample_inliers: usize,
    pub area_m2: Real,
    /// Whether the normal is within the up prior's tolerance.
    pub meets_up: bool,
    /// Sampled points standing on it: from `resting_floor_m` to `RESTING_BAND_M` above it, over its
    /// extent (the objects it carries).
    pub resting_points: usize,
    pub chosen: bool,
}

/// Points up to this height above a plane, over its extent, count as resting on it.
pub const RESTING_BAND_M: Real = 0.35;

struct Hypothesis {
    n: Vec3,
    d: Real,
}

fn fit_ls(points: &[Point]) -> Option<(Vec3, Real, Point)> {
    let (c, vals, vecs) = principal_axes(points)?;
    if vals[1] <= 1e-12 {
        return None;
    }
    let n = vecs[0];
    Some((n, -n.dot(&c.coords), c))
}

fn orient(n: Vec3, d: Real) -> (Vec3, Real) {
    if d < 0.0 { (-n, -d) } else { (n, d) }
}

/// Why no support plane was found.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum NoPlane {
    #[error("only {finite} finite sample points")]
    TooFewPoints { finite: usize },
    #[error(
        "no plane with at least {min_support} of {sampled} sampled points within {threshold_m} m"
    )]
    NoSupport {
        min_support: usize,
        sampled: usize,
        threshold_m: Real,
    },
    #[error(
        "no plane within {tolerance_deg:.1} degrees of the expected up direction (largest plane is {best_off_deg:.1} degrees off)"
    )]
    NotUp {
        tolerance_deg: Real,
        best_off_deg: Real,
    },
}

/// Finds the table plane: planes extracted one after another by RANSAC on a sample of the
/// cloud, the support plane chosen among them (see [`choose_support`]), and its frame, extent
/// and noise.
///
/// # Errors
/// [`NoPlane`] when no plane with enough support exists.
pub fn find_table(cloud: &PointCloud, opts: &PlaneOptions) -> Result<PlaneSearch, NoPlane> {
    let (sample, stride) = sample_points(cloud, opts);
    if sample.len() < 50 {
        return Err(NoPlane::TooFewPoints {
            finite: sample.len(),
        });
    }
    let pitch = cloud
        .effective_intrinsics()
        .map(|k| 1.0 / (k.fx * k.fy).sqrt())
        .unwrap_or(1.0 / 525.0);
    let (up, up_tol) = match opts.up_in_camera {
        Some(u) => (u.normalize(), opts.up_tolerance_rad),
        None => (Vec3::new(0.0, -1.0, 0.0), DEFAULT_UP_TOLERANCE_RAD),
    };
    let mut rng = Pcg64Mcg::seed_from_u64(opts.seed);
    let mut alive = vec![true; sample.len()];
    let min_support = ((sample.len() as Real * opts.min_fraction) as usize).max(30);
    let mut found: Vec<Found> = Vec::new();
    for _ in 0..opts.max_planes {
        let Some(f) = extract_plane(&sample, &alive, &mut rng, opts, min_support) else {
            break;
        };
        let (n, d, inl) = f;
        let mut area = 0.0;
        for &i in &inl {
            let p = sample[i].coords;
            let r = p.norm().max(1e-6);
            let cos = (n.dot(&p) / r).abs().max(0.2);
            let foot = p.z.max(1e-3) * pitch * stride as Real;
            area += foot * foot / cos;
            alive[i] = false;
        }
        let meets = angle_between(&n, &up) <= up_tol;
        found.push((Hypothesis { n, d }, area, meets, inl));
    }
    if found.is_empty() {
        return Err(NoPlane::NoSupport {
            min_support,
            sampled: sample.len(),
            threshold_m: opts.threshold_m,
        });
    }
    let (best, extracted) = choose_support(&sample, &found, opts.threshold_m);
    if opts.up_in_camera.is_some() && !found[best].2 {
        return Err(NoPlane::NotUp {
            tolerance_deg: opts.up_tolerance_rad.to_degrees(),
            best_off_deg: angle_between(&found[best].0.n, &up).to_degrees(),
        });
    }
    let mut table = table_plane(&sample, stride, &found[best], opts, up);
    table.surfaces = (0..found.len())
        .filter(|&i| i != best)
        .filter_map(|i| surface_beside(&table, &sample, &found[i], opts))
        .collect();
    Ok(PlaneSearch { table, extracted })
}

/// A plane extracted: its hypothesis, its area (metres squared, from the pixel footprints),
/// whether it meets the up prior, and its sampled inliers.
type Found = (Hypothesis, Real, bool, Vec<usize>);

/// Every `stride`-th pixel of every `stride`-th row of an organized cloud (every
/// `stride * stride`-th point of an unorganized one), finite ones only, with `stride` chosen
/// for about `sample_points` of them.
fn sample_points(cloud: &PointCloud, opts: &PlaneOptions) -> (Vec<Point>, usize) {
    let n_all = cloud.points.len();
    let stride = ((n_all as Real / opts.sample_points.max(100) as Real)
        .sqrt()
        .floor() as usize)
        .max(1);
    let (w, h) = if cloud.is_organized() {
        (cloud.width, cloud.height)
    } else {
        (n_all, 1)
    };
    let mut sample: Vec<Point> = Vec::new();
    if h > 1 {
        for v in (0..h).step_by(stride) {
            for u in (0..w).step_by(stride) {
                let p = &cloud.points[v * w + u];
                if is_finite(p) {
                    sample.push(crate::geometry::p3(*p));
                }
            }
        }
    } else {
        for p in cloud.points.iter().step_by(stride * stride) {
            if is_finite(p) {
                sample.push(crate::geometry::p3(*p));
            }
        }
    }
    (sample, stride)
}

/// One plane by RANSAC over the alive sample points (scored on at most 2000 of them, with the
/// adaptive iteration count of a 99.9 % chance of an all-inlier triple), refined twice by
/// least squares on its inliers; its oriented normal and offset and its inliers. `None` when
/// too few points are left or the plane has too little support.
fn extract_plane(
    sample: &[Point],
    alive: &[bool],
    rng: &mut Pcg64Mcg,
    opts: &PlaneOptions,
    min_support: usize,
) -> Option<(Vec3, Real, Vec<usize>)> {
    let idx: Vec<usize> = (0..sample.len()).filter(|&i| alive[i]).collect();
    if idx.len() < min_support {
        return None;
    }
    // The scoring points, copied out contiguously so that the count per hypothesis is a
    // straight (vectorizable) pass.
    let score_set: Vec<Point> = if idx.len() > 2000 {
        (0..2000)
            .map(|_| sample[idx[rng.random_range(0..idx.len())]])
            .collect()
    } else {
        idx.iter().map(|&i| sample[i]).collect()
    };
    let thr = opts.threshold_m;
    let mut best: Option<(Hypothesis, usize)> = None;
    let mut needed = opts.max_iterations;
    let mut it = 0;
    while it < needed.min(opts.max_iterations) {
        it += 1;
        let a = sample[idx[rng.random_range(0..idx.len())]];
        let b = sample[idx[rng.random_range(0..idx.len())]];
        let c = sample[idx[rng.random_range(0..idx.len())]];
        let n = (b - a).cross(&(c - a));
        let nn = n.norm();
        if nn < 1e-9 {
            continue;
        }
        let n = n / nn;
        let d = -n.dot(&a.coords);
        let count: usize = score_set
            .iter()
            .map(|p| usize::from((n.dot(&p.coords) + d).abs() < thr))
            .sum();
        if best.as_ref().is_none_or(|(_, c)| count > *c) {
            best = Some((Hypothesis { n, d }, count));
            let w_in = (count as Real / score_set.len() as Real).clamp(1e-3, 0.999);
            let k = (1.0 - 0.999f64).ln() / (1.0 - w_in.powi(3)).ln();
            needed = (k.ceil() as usize).max(30);
        }
    }
    let (mut hyp, _) = best?;
    // Least-squares refinement on the sampled inliers, twice.
    let mut inl: Vec<usize> = Vec::new();
    for _ in 0..2 {
        inl = idx
            .iter()
            .copied()
            .filter(|&i| (hyp.n.dot(&sample[i].coords) + hyp.d).abs() < thr)
            .collect();
        let pts: Vec<Point> = inl.iter().map(|&i| sample[i]).collect();
        if let Some((n, d, _)) = fit_ls(&pts) {
            hyp = Hypothesis { n, d };
        }
    }
    if inl.len() < min_support {
        return None;
    }
    let (n, d) = orient(hyp.n, hyp.d);
    Some((n, d, inl))
}

/// The support plane: of the planes that meet the up prior, the one with the most points
/// resting on it (the objects stand on the table, not on the floor 75 cm below or on a wall
/// behind), then the most inliers; never the largest by metric area alone, which a far floor
/// wins (its pixels cover more area each). Its index, and every plane as reported.
fn choose_support(
    sample: &[Point],
    found: &[Found],
    threshold_m: Real,
) -> (usize, Vec<PlaneFound>) {
    // Points of any extracted plane are surfaces, not objects: a floor seen beyond the table
    // must not count as resting on a plane tilted through it.
    let on_a_plane: Vec<bool> = sample
        .iter()
        .map(|p| {
            found
                .iter()
                .any(|(h, _, _, _)| (h.n.dot(&p.coords) + h.d).abs() < threshold_m)
        })
        .collect();
    let resting: Vec<usize> = found
        .iter()
        .map(|(h, _, _, _)| resting_points(sample, &on_a_plane, h, threshold_m))
        .collect();
    let best = (0..found.len())
        .max_by_key(|&i| (found[i].2, resting[i], found[i].3.len()))
        .unwrap_or(0);
    let extracted: Vec<PlaneFound> = found
        .iter()
        .enumerate()
        .map(|(i, (h, area, meets, inl))| {
            let (n, d) = orient(h.n, h.d);
            PlaneFound {
                normal: [n.x, n.y, n.z],
                offset_m: d,
                sample_inliers: inl.len(),
                area_m2: *area,
                meets_up: *meets,
                resting_points: resting[i],
                chosen: i == best,
            }
        })
        .collect();
    (best, extracted)
}

/// The chosen plane as the table: its least-squares fit on the sample's inliers (refined
/// twice in [`extract_plane`]: with thousands of points its normal is good to a few
/// thousandths of a degree, so a pass over the whole cloud would only cost time), inlier count
/// scaled to the whole cloud, its frame, the convex hull of its extent and its RMS.
fn table_plane(
    sample: &[Point],
    stride: usize,
    best: &Found,
    opts: &PlaneOptions,
    up: Vec3,
) -> Plane {
    let (n, d) = (best.0.n, best.0.d);
    let area = best.1;
    let sample_inliers = sample
        .iter()
        .filter(|p| (n.dot(&p.coords) + d).abs() < opts.threshold_m)
        .count();
    // Each sample point stands for a stride x stride block of pixels.
    let cnt_scaled = sample_inliers * stride * stride;
    let (n, d) = orient(n, d);
    // Plane frame: z = normal, x = the camera x axis projected on the plane.
    let x_axis = {
        let x = Vec3::x() - n * n.x;
        if x.norm() > 1e-6 {
            x.normalize()
        } else {
            any_perpendicular(&n)
        }
    };
    let y_axis = n.cross(&x_axis);
    let origin = Point::from(-n * d);
    let rot = nalgebra::Rotation3::from_basis_unchecked(&[x_axis, y_axis, n]);
    let camera_from_plane = Iso3::from_parts(
        nalgebra::Translation3::from(origin.coords),
        nalgebra::UnitQuaternion::from_rotation_matrix(&rot),
    );
    // Extent: convex hull of sampled inliers in the plane frame; RMS on the same sample.
    let plane_from_camera = camera_from_plane.inverse();
    let mut xy = Vec::new();
    let mut sq = 0.0;
    for p in sample {
        let dist = n.dot(&p.coords) + d;
        if dist.abs() < opts.threshold_m {
            let q = plane_from_camera * p;
            xy.push([q.x, q.y]);
            sq += dist * dist;
        }
    }
    // The hull needs the extent, not every point: at most about 600 of them.
    let keep = (xy.len() / 600).max(1);
    let mut xy: Vec<[Real; 2]> = xy.into_iter().step_by(keep).collect();
    let rms_m = if xy.is_empty() {
        0.0
    } else {
        (sq / xy.len() as Real).sqrt()
    };
    let hull = convex_hull(&mut xy);
    Plane {
        normal: [n.x, n.y, n.z],
        offset_m: d,
        inliers: cnt_scaled,
        area_m2: area,
        rms_m,
        up_angle_rad: opts.up_in_camera.map(|_| angle_between(&n, &up)),
        extent_hull_in_plane: hull,
        surfaces: Vec::new(),
        camera_from_plane,
    }
}

/// The least angle between a wall's normal and the table's (degrees): a wall is steep.
pub const WALL_MIN_TILT_DEG: Real = 60.0;

/// The least area of a wall (its sampled inliers' pixel footprints, m^2): more than any face of
/// an object we hook shows (objects are at most 40 cm tall; the side of a milk carton in
/// `pcl_milk_cartoon_all_small_clorox.pcd`, extracted as a plane, covers 0.03 m^2), less than
/// the wall behind `pcl_table_scene_mug_stereo_textured.pcd` (0.27 m^2) or the generator's wall
/// and higher bench's front (0.19-0.73 m^2).
pub const WALL_MIN_AREA_M2: Real = 0.1;

/// The largest fraction of a plane's sampled inliers over the table's extent for it to lie
/// beyond the table ([`SurfaceKind::BeyondTheTable`]); a cluster needs half of its footprint
/// over the extent to be an object.
pub const BEYOND_MAX_INSIDE_FRACTION: Real = 0.1;

/// How far beyond the hull of its sampled inliers a point near a surface's plane is still on
/// it (metres): a little more than the sample's spacing there (every 8th pixel, about 2 cm
/// at 1.3 m).
pub const SURFACE_EXTENT_MARGIN_M: Real = 0.05;

/// Why an extracted plane is a [`Surface`] that no object is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum SurfaceKind {
    /// Steep and too large for any object: a wall behind the table, a shelf's back, the front
    /// of a higher bench ([`WALL_MIN_TILT_DEG`], [`WALL_MIN_AREA_M2`]).
    Wall,
    /// Its inliers lie beyond the table's extent ([`BEYOND_MAX_INSIDE_FRACTION`]): a higher
    /// bench or a shelf behind the table, a floor beside it. Only its points beyond the
    /// table's extent are taken out.
    BeyondTheTable,
}

/// An extracted plane other than the table that no object is: points within `band_m` of it,
/// over its extent, are not objects (they are not clustered).
#[derive(Debug, Clone, Serialize)]
pub struct Surface {
    pub kind: SurfaceKind,
    /// Unit normal in the camera frame, towards the camera, and offset (metres).
    pub normal: [Real; 3],
    pub offset_m: Real,
    /// Angle between its normal and the table's, degrees.
    pub tilt_deg: Real,
    /// Area its sampled inliers cover (pixel footprints), m^2.
    pub area_m2: Real,
    /// Fraction of its sampled inliers over the table's extent.
    pub inside_table_fraction: Real,
    /// Half thickness of its band: the plane stage's inlier distance (metres).
    pub band_m: Real,
    /// Convex hull of its sampled inliers in its own frame (metres; axes in `axes_camera`).
    pub extent_hull: Vec<[Real; 2]>,
    /// The frame's x and y axes in the camera frame (perpendicular to the normal).
    #[serde(skip)]
    axes_camera: [Vec3; 2],
}

impl Surface {
    /// Pose of the surface's frame in the camera frame: z its normal, x and y the axes of
    /// `extent_hull`, the origin the plane's point nearest the camera.
    pub fn camera_from_surface(&self) -> Iso3 {
        let n = Vec3::new(self.normal[0], self.normal[1], self.normal[2]);
        let [x_axis, y_axis] = self.axes_camera;
        let rot = nalgebra::Rotation3::from_basis_unchecked(&[x_axis, y_axis, n]);
        Iso3::from_parts(
            nalgebra::Translation3::from(-n * self.offset_m),
            nalgebra::UnitQuaternion::from_rotation_matrix(&rot),
        )
    }

    /// The surface with its extent grown by [`SURFACE_EXTENT_MARGIN_M`], for testing many
    /// points; `table` is the plane it was found beside.
    pub fn cover<'a>(&'a self, table: &'a Plane) -> SurfaceCover<'a> {
        SurfaceCover {
            plane: [
                self.normal[0] as f32,
                self.normal[1] as f32,
                self.normal[2] as f32,
                self.offset_m as f32,
            ],
            band_m: self.band_m as f32,
            axes_camera: self.axes_camera,
            extent: GrownConvex::new(&self.extent_hull, SURFACE_EXTENT_MARGIN_M),
            beyond: (self.kind == SurfaceKind::BeyondTheTable).then(|| {
                (
                    table.camera_from_plane.inverse(),
                    GrownConvex::new(&table.extent_hull_in_plane, 0.0),
                )
            }),
        }
    }
}

/// A [`Surface`] prepared for testing points ([`Surface::cover`]).
pub struct SurfaceCover<'a> {
    plane: [f32; 4],
    band_m: f32,
    axes_camera: [Vec3; 2],
    extent: GrownConvex<'a>,
    /// For a surface beyond the table: the table's plane frame from the camera's, and its
    /// extent (as [`Plane::extent_contains`] tests it).
    beyond: Option<(Iso3, GrownConvex<'a>)>,
}

impl SurfaceCover<'_> {
    /// True when a camera-frame point lies on the surface: within its band and over its grown
    /// extent, and for a surface beyond the table, not over the table's extent (an object on
    /// the table by its edge keeps the points at the height of a bench behind).
    #[inline]
    pub fn holds(&self, p: &[f32; 3]) -> bool {
        let [nx, ny, nz, d] = self.plane;
        let dist = nx * p[0] + ny * p[1] + nz * p[2] + d;
        if dist.abs() > self.band_m {
            return false;
        }
        let q = crate::geometry::p3(*p);
        let [x_axis, y_axis] = &self.axes_camera;
        if !self
            .extent
            .contains([x_axis.dot(&q.coords), y_axis.dot(&q.coords)])
        {
            return false;
        }
        match &self.beyond {
            Some((plane_from_camera, table_extent)) => {
                let f = plane_from_camera * q;
                !table_extent.contains([f.x, f.y])
            }
            None => true,
        }
    }
}

/// The angle between the lines along `a` and `b` (whichever way each points), degrees, in
/// 0-90: how far a surface with normal `a` tilts from one with normal `b`.
pub fn tilt_from_deg(a: &Vec3, b: &Vec3) -> Real {
    let tilt = angle_between(a, b).to_degrees();
    tilt.min(180.0 - tilt)
}

/// An extracted plane other than the table as a [`Surface`], when it is a wall or lies beyond
/// the table; its extent from its sampled inliers.
fn surface_beside(
    table: &Plane,
    sample: &[Point],
    found: &Found,
    opts: &PlaneOptions,
) -> Option<Surface> {
    let inliers = &found.3;
    let (n, d) = orient(found.0.n, found.0.d);
    let tilt_deg = tilt_from_deg(&n, &table.normal_vec());
    let keep = (inliers.len() / 600).max(1);
    let kept = || inliers.iter().step_by(keep).map(|&i| sample[i]);
    let plane_from_camera = table.camera_from_plane.inverse();
    let (inside, total) = kept().fold((0usize, 0usize), |(inside, total), p| {
        let q = plane_from_camera * p;
        (
            inside + usize::from(table.extent_contains([q.x, q.y])),
            total + 1,
        )
    });
    let inside_table_fraction = inside as Real / total.max(1) as Real;
    let kind = if tilt_deg >= WALL_MIN_TILT_DEG && found.1 >= WALL_MIN_AREA_M2 {
        SurfaceKind::Wall
    } else if inside_table_fraction <= BEYOND_MAX_INSIDE_FRACTION {
        SurfaceKind::BeyondTheTable
    } else {
        return None;
    };
    let x_axis = any_perpendicular(&n);
    let y_axis = n.cross(&x_axis);
    let mut xy: Vec<[Real; 2]> = kept()
        .map(|p| [x_axis.dot(&p.coords), y_axis.dot(&p.coords)])
        .collect();
    let hull = convex_hull(&mut xy);
    (hull.len() >= 3).then(|| Surface {
        kind,
        normal: [n.x, n.y, n.z],
        offset_m: d,
        tilt_deg,
        area_m2: found.1,
        inside_table_fraction,
        band_m: opts.threshold_m,
        extent_hull: hull,
        axes_camera: [x_axis, y_axis],
    })
}

/// The lowest height above a plane at which a point at `range_m` from the camera stands on
/// it rather than being the plane's own noise: two thresholds, and three standard deviations
/// of a structured-light sensor's depth noise (1.5 mm at 1 m, growing with the square of the
/// range), so that a noisy floor 2-3 m away does not count its own points as objects.
pub fn resting_floor_m(threshold_m: Real, range_m: Real) -> Real {
    2.0 * threshold_m + 3.0 * 0.0015 * range_m * range_m
}

/// Sampled points standing on the plane: from [`resting_floor_m`] to [`RESTING_BAND_M`] above
/// it (on the camera's side), inside the convex hull of its inliers, and on no extracted plane.
fn resting_points(
    sample: &[Point],
    on_a_plane: &[bool],
    h: &Hypothesis,
    threshold_m: Real,
) -> usize {
    let (n, d) = orient(h.n, h.d);
    let e1 = any_perpendicular(&n);
    let e2 = n.cross(&e1);
    let mut inl: Vec<[Real; 2]> = sample
        .iter()
        .filter(|p| (n.dot(&p.coords) + d).abs() < threshold_m)
        .map(|p| [e1.dot(&p.coords), e2.dot(&p.coords)])
        .collect();
    let keep = (inl.len() / 600).max(1);
    let mut inl: Vec<[Real; 2]> = inl.drain(..).step_by(keep).collect();
    let hull = convex_hull(&mut inl);
    if hull.len() < 3 {
        return 0;
    }
    sample
        .iter()
        .zip(on_a_plane)
        .filter(|(_, surface)| !**surface)
        .filter(|(p, _)| {
            let z = n.dot(&p.coords) + d;
            z > resting_floor_m(threshold_m, p.coords.norm())
                && z < RESTING_BAND_M
                && convex_contains(&hull, [e1.dot(&p.coords), e2.dot(&p.coords)])
        })
        .count()
}

/// Convex hull (Andrew's monotone chain), counter-clockwise, no collinear points.
pub fn convex_hull(pts: &mut [[Real; 2]]) -> Vec<[Real; 2]> {
    pts.sort_by(|a, b| a[0].total_cmp(&b[0]).then(a[1].total_cmp(&b[1])));
    if pts.len() < 3 {
        return pts.to_vec();
    }
    let cross = |o: [Real; 2], a: [Real; 2], b: [Real; 2]| {
        (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])
    };
    let mut hull: Vec<[Real; 2]> = Vec::with_capacity(2 * pts.len());
    for &p in pts.iter() {
        while hull.len() >= 2 && cross(hull[hull.len() - 2], hull[hull.len() - 1], p) <= 0.0 {
            hull.pop();
        }
        hull.push(p);
    }
    let lower = hull.len() + 1;
    for &p in pts.iter().rev().skip(1) {
        while hull.len() >= lower && cross(hull[hull.len() - 2], hull[hull.len() - 1], p) <= 0.0 {
            hull.pop();
        }
        hull.push(p);
    }
    hull.pop();
    hull
}

/// Point in a counter-clockwise convex polygon (boundary counts as inside).
pub fn convex_contains(hull: &[[Real; 2]], p: [Real; 2]) -> bool {
    convex_contains_within(hull, p, 0.0)
}

/// True when `p` is inside the counter-clockwise convex polygon `hull` grown by `margin_m`
/// (each edge moved out by it; the corners stay sharp).
pub fn convex_contains_within(hull: &[[Real; 2]], p: [Real; 2], margin_m: Real) -> bool {
    hull.len() >= 3
        && (0..hull.len()).all(|i| within_edge(hull, i, p, edge_bound(hull, i, margin_m)))
}

/// The least cross product of a point inside edge `i` of `hull` (`hull[i]` to the next vertex)
/// moved out by `margin_m`: `-margin_m` times the edge's length (no length needed for none).
#[inline]
fn edge_bound(hull: &[[Real; 2]], i: usize, margin_m: Real) -> Real {
    if margin_m == 0.0 {
        return -0.0;
    }
    let (a, b) = (hull[i], hull[(i + 1) % hull.len()]);
    -margin_m * (b[0] - a[0]).hypot(b[1] - a[1])
}

/// Whether `p` lies on the inner side of edge `i` of `hull`, moved out to `least` (see
/// [`edge_bound`]).
#[inline]
fn within_edge(hull: &[[Real; 2]], i: usize, p: [Real; 2], least: Real) -> bool {
    let (a, b) = (hull[i], hull[(i + 1) % hull.len()]);
    let cross = (b[0] - a[0]) * (p[1] - a[1]) - (b[1] - a[1]) * (p[0] - a[0]);
    // Not below the bound (a NaN cross product, as before, does not put the point outside).
    cross.partial_cmp(&least) != Some(std::cmp::Ordering::Less)
}

/// A counter-clockwise convex polygon grown by a margin (see [`convex_contains_within`]), with
/// each edge's bound worked out once, for testing many points against it.
#[derive(Debug, Clone)]
pub struct GrownConvex<'a> {
    hull: &'a [[Real; 2]],
    /// Per edge, [`edge_bound`].
    least_cross: Vec<Real>,
    /// An axis-aligned box `[x0, y0, x1, y1]` inside the grown polygon by
    /// [`INNER_BOX_CLEARANCE_M`] on every edge: a point in it is inside without a test per edge
    /// (most of a face's own points, on a platform's 120,000).
    inner: Option<[Real; 4]>,
    /// For a polygon not grown (margin 0): its bounding box grown by [`INNER_BOX_CLEARANCE_M`],
    /// `[x0, y0, x1, y1]`. A point outside it is outside without a test per edge (most of a
    /// higher bench's points against the table's extent).
    outer: Option<[Real; 4]>,
}

/// How far inside every grown edge the corners of [`GrownConvex`]'s inner box lie: far more than
/// the rounding of an edge test (about 1e-16 of the coordinates), so that every point of the box
/// passes the edge tests as computed, and the box changes no answer.
const INNER_BOX_CLEARANCE_M: Real = 1e-6;

impl<'a> GrownConvex<'a> {
    /// `hull` grown by `margin_m`.
    pub fn new(hull: &'a [[Real; 2]], margin_m: Real) -> Self {
        let least_cross: Vec<Real> = (0..hull.len())
            .map(|i| edge_bound(hull, i, margin_m))
            .collect();
        let inner = inner_box(hull, &least_cross);
        let outer = (margin_m == 0.0 && hull.len() >= 3).then(|| {
            let (x0, y0, x1, y1) = crate::geometry::polygon::bounds(hull);
            let c = INNER_BOX_CLEARANCE_M;
            [x0 - c, y0 - c, x1 + c, y1 + c]
        });
        GrownConvex {
            hull,
            least_cross,
            inner,
            outer,
        }
    }

    /// True when `p` is inside (false for a hull of fewer than 3 vertices).
    pub fn contains(&self, p: [Real; 2]) -> bool {
        if let Some([x0, y0, x1, y1]) = self.inner
            && (x0..=x1).contains(&p[0])
            && (y0..=y1).contains(&p[1])
        {
            return true;
        }
        // Plain comparisons: a NaN coordinate is left to the edge tests, as before.
        if let Some([x0, y0, x1, y1]) = self.outer
            && (p[0] < x0 || p[0] > x1 || p[1] < y0 || p[1] > y1)
        {
            return false;
        }
        self.hull.len() >= 3
            && self
                .least_cross
                .iter()
                .enumerate()
                .all(|(i, &least)| within_edge(self.hull, i, p, least))
    }
}

/// The largest box about the mean of `hull`'s vertices, with the proportions of the hull's
/// bounding box, whose corners all lie [`INNER_BOX_CLEARANCE_M`] inside every edge moved out to
/// its bound (`least_cross`, see [`edge_bound`]); found by bisection on its scale. A box whose
/// corners are inside a convex polygon lies wholly inside it. `None` for fewer than 3 vertices,
/// or when even the mean is not that far inside.
fn inner_box(hull: &[[Real; 2]], least_cross: &[Real]) -> Option<[Real; 4]> {
    if hull.len() < 3 {
        return None;
    }
    let n = hull.len() as Real;
    let c = hull
        .iter()
        .fold([0.0, 0.0], |s, q| [s[0] + q[0] / n, s[1] + q[1] / n]);
    let (x0, y0, x1, y1) = crate::geometry::polygon::bounds(hull);
    let half = [0.5 * (x1 - x0), 0.5 * (y1 - y0)];
    // Each edge's bound moved in by the clearance, worked out once for every corner tested.
    let clear_cross: Vec<Real> = (0..hull.len())
        .map(|i| least_cross[i] - edge_bound(hull, i, INNER_BOX_CLEARANCE_M))
        .collect();
    let clear = |p: [Real; 2]| (0..hull.len()).all(|i| within_edge(hull, i, p, clear_cross[i]));
    let corners = |s: Real| {
        let (dx, dy) = (s * half[0], s * half[1]);
        [c[0] - dx, c[1] - dy, c[0] + dx, c[1] + dy]
    };
    let fits = |s: Real| {
        let [x0, y0, x1, y1] = corners(s);
        [[x0, y0], [x1, y0], [x1, y1], [x0, y1]]
            .into_iter()
            .all(clear)
    };
    if !(half[0].is_finite() && half[1].is_finite() && fits(0.0)) {
        return None;
    }
    let (mut inside, mut outside) = (0.0, 2.0);
    for _ in 0..30 {
        let mid = 0.5 * (inside + outside);
        if fits(mid) {
            inside = mid;
        } else {
            outside = mid;
        }
    }
    Some(corners(inside))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::perception::cloud::Intrinsics;
    use rand_distr::{Distribution, Normal};

    /// A 160x120 organized view of a floor plane 1 m below a camera looking 45 degrees down,
    /// plus a wall, with Gaussian noise.
    fn scene(with_wall: bool) -> PointCloud {
        let k = Intrinsics {
            fx: 130.0,
            fy: 130.0,
            cx: 79.5,
            cy: 59.5,
        };
        let mut rng = Pcg64Mcg::seed_from_u64(1);
        let noise = Normal::new(0.0, 0.002).unwrap();
        let up = Vec3::new(0.0, -1.0, -1.0).normalize();
        let mut pts = Vec::new();
        for v in 0..120 {
            for u in 0..160 {
                let ray = Vec3::new((u as Real - k.cx) / k.fx, (v as Real - k.cy) / k.fy, 1.0);
                // floor: up . p = -1
                let t_floor = -1.0 / up.dot(&ray);
                // wall: z = 2.5
                let t_wall = 2.5;
                let t = if t_floor > 0.0 && (!with_wall || t_floor < t_wall) {
                    t_floor
                } else if with_wall {
                    t_wall
                } else {
                    pts.push([f32::NAN; 3]);
                    continue;
                };
                let p = ray * t * (1.0 + noise.sample(&mut rng));
                pts.push([p.x as f32, p.y as f32, p.z as f32]);
            }
        }
        PointCloud {
            points: pts,
            width: 160,
            height: 120,
            intrinsics: Some(k),
        }
    }

    #[test]
    fn finds_the_floor_with_ls_refinement() {
        let c = scene(false);
        let r = find_table(&c, &PlaneOptions::default()).unwrap();
        let n = r.table.normal_vec();
        let up = Vec3::new(0.0, -1.0, -1.0).normalize();
        assert!(angle_between(&n, &up) < 0.5f64.to_radians(), "{n}");
        assert!(
            (r.table.offset_m - 1.0).abs() < 0.01,
            "{}",
            r.table.offset_m
        );
        assert!(r.table.rms_m < 0.006);
    }

    #[test]
    fn up_prior_prefers_the_horizontal_plane() {
        let c = scene(true);
        let up = Vec3::new(0.0, -1.0, -1.0).normalize();
        let opts = PlaneOptions {
            up_in_camera: Some(up),
            ..Default::default()
        };
        let r = find_table(&c, &opts).unwrap();
        assert!(angle_between(&r.table.normal_vec(), &up) < 2f64.to_radians());
        // Asking for an up direction no plane has is a named error.
        let opts = PlaneOptions {
            up_in_camera: Some(Vec3::x()),
            ..Default::default()
        };
        assert!(matches!(
            find_table(&c, &opts).unwrap_err(),
            NoPlane::NotUp { .. }
        ));
    }

    #[test]
    fn hull_and_containment() {
        let mut pts = vec![[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0], [0.5, 0.5]];
        let h = convex_hull(&mut pts);
        assert_eq!(h.len(), 4);
        assert!(convex_contains(&h, [0.5, 0.2]));
        assert!(!convex_contains(&h, [1.5, 0.2]));
        // Grown by a margin: each edge moves out by it, whatever the edge's length.
        assert!(convex_contains_within(&h, [1.01, 0.2], 0.015));
        assert!(!convex_contains_within(&h, [1.02, 0.2], 0.015));
        assert!(convex_contains_within(&h, [0.5, -0.014], 0.015));
        assert!(!convex_contains_within(&h, [0.5, 0.2], -0.4));
    }

    /// The grown hull's inner box changes no answer: on a rotated, irregular hull grown by 0,
    /// 1.5 cm and -1 cm, points on a fine grid over it, on its edges and a hair either side of
    /// them, and NaN, are inside exactly when every edge test says so; and the box takes in over
    /// a third of the grid's inside points (about half on this rounded hull). At margin 0 the
    /// same probes, many outside the hull's bounding box, check the outer box too.
    #[test]
    fn the_inner_box_of_a_grown_hull_changes_no_answer() {
        let mut pts: Vec<[Real; 2]> = (0..9)
            .map(|k| {
                let a = k as Real * 0.7 + 0.3;
                let r = 0.3 + 0.05 * (k % 3) as Real;
                [0.2 + r * a.cos(), -0.1 + 0.6 * r * a.sin()]
            })
            .collect();
        let h = convex_hull(&mut pts);
        assert!(h.len() >= 5);
        let mut probes = vec![[Real::NAN, 0.0], [0.0, Real::NAN]];
        for i in 0..=120 {
            for j in 0..=120 {
                probes.push([-0.3 + i as Real * 0.01, -0.4 + j as Real * 0.0075]);
            }
        }
        for i in 0..h.len() {
            let (a, b) = (h[i], h[(i + 1) % h.len()]);
            for t in [0.0, 0.25, 0.5, 1.0] {
                let q = [a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1])];
                for e in [-1e-12, 0.0, 1e-12] {
                    probes.push([q[0] + e, q[1] - e]);
                }
            }
        }
        for margin_m in [0.0, 0.015, -0.01] {
            let grown = GrownConvex::new(&h, margin_m);
            assert!(grown.inner.is_some(), "margin {margin_m}");
            let (mut inside, mut by_box) = (0, 0);
            for &p in &probes {
                let edges = convex_contains_within(&h, p, margin_m);
                assert_eq!(grown.contains(p), edges, "margin {margin_m}, point {p:?}");
                if edges {
                    inside += 1;
                    let [x0, y0, x1, y1] = grown.inner.unwrap();
                    by_box += usize::from((x0..=x1).contains(&p[0]) && (y0..=y1).contains(&p[1]));
                }
            }
            assert!(
                3 * by_box > inside,
                "margin {margin_m}: {by_box} of {inside} in the box"
            );
        }
    }
}
