//! Synthetic tabletop scenes with ground truth, in Baxter's base frame (z up).
//!
//! Default set-up (jittered per scene): table top at z = -0.15 m, objects at x 0.6-0.85 m,
//! y -0.25-0.25 m, camera near (0.043, 0, 0.557) looking forward and about 45 degrees down.
//! Each scene holds one object with a through-hole (a torus ring, a mug made of a cylinder
//! shell and a torus-arc handle, or a real scanned YCB mug or pitcher) and 1-3 hole-free
//! objects (boxes, cans, spheres, open cups). Everything is seeded.
//!
//! Ground truth per hole: its centre, axis and width (largest inscribed circle).
//! - ring: the torus centre and axis; width 2 (R - r).
//! - procedural mug: axis perpendicular to the handle plane; the hole is the region between
//!   the body wall and the handle's inner circle in that plane, whose pole of inaccessibility
//!   is the centre and twice its radius the width.
//! - scanned meshes: derived from the mesh by [`derive_handle_hole`]: the handle is the vertex
//!   farthest from the body axis, the hole axis is horizontal and perpendicular to it, lines
//!   are cast along that axis through a 0.5 mm grid in the handle's mid-plane, and the largest
//!   enclosed region of lines that miss the mesh is the hole; its pole of inaccessibility
//!   (in the mid-plane) is the centre.

use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;
use serde::Serialize;

use crate::geometry::{Iso3, Point, Real, Vec3};
use crate::synth::bvh::Bvh;
use crate::synth::kinect::RayTarget;
use crate::synth::mesh::{self, TriMesh, triangle_normal};

/// The embedded real scanned meshes (YCB, CC BY 4.0; see `data/meshes/NOTICE.md`).
pub const YCB_MUG_PLY: &[u8] = include_bytes!("../../data/meshes/ycb_025_mug_google16k.ply");
pub const YCB_PITCHER_PLY: &[u8] =
    include_bytes!("../../data/meshes/ycb_019_pitcher_base_google16k.ply");

/// Object kinds.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum ObjectKind {
    Ring,
    Mug,
    YcbMug,
    YcbPitcher,
    Cup,
    Can,
    Box,
    Sphere,
}

/// A ground-truth hole, base frame.
#[derive(Debug, Clone, Serialize)]
pub struct GtHole {
    pub center_base: [Real; 3],
    /// Unit axis (sign arbitrary).
    pub axis_base: [Real; 3],
    /// Diameter of the largest circle inside the opening.
    pub width_m: Real,
    /// The opening as an ellipse inside it, centred on that circle, `width_m` across: its
    /// extent along `long_axis_base` (the width itself for a round opening, and where the
    /// shape is not known in closed form).
    pub length_m: Real,
    pub long_axis_base: [Real; 3],
    /// Depth of the bar around the hole along the axis (a torus tube's diameter), metres;
    /// `None` for the scanned meshes.
    pub rim_depth_m: Option<Real>,
    /// The opening's outline in its mid-plane, in order, base frame, where it is known in
    /// closed form (the procedural mug's D); empty otherwise.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub outline_base: Vec<[Real; 3]>,
}

impl GtHole {
    /// A round opening (or one of unknown shape): the ellipse is the circle.
    fn round(center: Point, axis: Vec3, width_m: Real) -> GtHole {
        let long = crate::geometry::any_perpendicular(&axis.normalize());
        GtHole {
            center_base: [center.x, center.y, center.z],
            axis_base: [axis.x, axis.y, axis.z],
            width_m,
            length_m: width_m,
            long_axis_base: [long.x, long.y, long.z],
            rim_depth_m: None,
            outline_base: Vec::new(),
        }
    }

    /// With the opening's outline (base frame).
    fn with_outline(mut self, outline: &[Point]) -> GtHole {
        self.outline_base = outline.iter().map(|p| [p.x, p.y, p.z]).collect();
        self
    }

    /// With the bar's depth along the axis.
    fn with_rim_depth(mut self, depth_m: Real) -> GtHole {
        self.rim_depth_m = Some(depth_m);
        self
    }

    /// With a known long axis and length (base frame).
    fn with_length(mut self, long_axis: Vec3, length_m: Real) -> GtHole {
        let long = long_axis.normalize();
        self.long_axis_base = [long.x, long.y, long.z];
        self.length_m = length_m.max(self.width_m);
        self
    }
}

/// A ground-truth object.
#[derive(Debug, Clone, Serialize)]
pub struct GtObject {
    pub kind: ObjectKind,
    pub base_from_object: [Real; 7],
    /// Centre and radius of a bounding sphere, base frame.
    pub bound_center_base: [Real; 3],
    pub bound_radius_m: Real,
    pub holes: Vec<GtHole>,
    /// For open containers: the cavity as (bottom centre, axis, radius, height), base frame.
    pub cavity: Option<([Real; 3], [Real; 3], Real, Real)>,
    /// The object's triangles in the scene's mesh.
    #[serde(skip)]
    pub triangles: std::ops::Range<usize>,
}

/// One scene.
#[derive(Debug, Clone, Serialize)]
pub struct Scene {
    pub seed: u64,
    pub base_from_camera: [Real; 7],
    pub table_z_m: Real,
    /// Table top extent in x and y, base frame.
    pub table_extent_m: [Real; 4],
    pub objects: Vec<GtObject>,
    /// A floor seen beyond the table's edges, at this height (base frame), when there is one.
    #[serde(default)]
    pub floor_z_m: Option<Real>,
    /// The box the target stands on, when it is raised: its pose (bottom centre, base frame)
    /// and its size, metres.
    #[serde(default)]
    pub support_box: Option<([Real; 7], [Real; 3])>,
    #[serde(skip)]
    pub mesh: TriMesh,
}

fn pose7(p: &Iso3) -> [Real; 7] {
    let q = p.rotation.quaternion();
    [
        p.translation.x,
        p.translation.y,
        p.translation.z,
        q.i,
        q.j,
        q.k,
        q.w,
    ]
}

impl Scene {
    /// The box the target stands on, when it is raised: its centre's pose and its size,
    /// metres (`support_box` keeps its bottom centre).
    pub fn support_box_centred(&self) -> Option<(Iso3, [Real; 3])> {
        self.support_box.map(|(b, size)| {
            let bottom =
                crate::geometry::pose_from_xyz_quat([b[0], b[1], b[2]], [b[3], b[4], b[5], b[6]])
                    .unwrap_or_else(|_| Iso3::identity());
            (bottom * Iso3::translation(0.0, 0.0, 0.5 * size[2]), size)
        })
    }

    /// The camera pose.
    pub fn camera(&self) -> Iso3 {
        let b = self.base_from_camera;
        crate::geometry::pose_from_xyz_quat([b[0], b[1], b[2]], [b[3], b[4], b[5], b[6]])
            .unwrap_or_else(|_| crate::geometry::default_base_from_camera())
    }

    /// The scene as the default Kinect v1 sees it from the scene's camera (`noise_seed` seeds
    /// the sensor noise).
    pub fn render(&self, noise_seed: u64) -> crate::perception::cloud::PointCloud {
        crate::synth::kinect::render(
            &self.target(),
            &self.camera(),
            &crate::synth::kinect::KinectModel::default(),
            noise_seed,
        )
    }

    /// The ray target for rendering.
    pub fn target(&self) -> SceneTarget {
        SceneTarget {
            bvh: Bvh::new(&self.mesh),
            mesh: self.mesh.clone(),
            table_z: self.table_z_m,
            extent: self.table_extent_m,
            floor_z: self.floor_z_m,
        }
    }
}

/// Objects (BVH) + table top. Beyond the table nothing returns (as in a cropped scan).
pub struct SceneTarget {
    bvh: Bvh,
    mesh: TriMesh,
    table_z: Real,
    extent: [Real; 4],
    floor_z: Option<Real>,
}

impl RayTarget for SceneTarget {
    fn cast(&self, o: &Point, d: &Vec3, t_min: Real, t_max: Real) -> Option<(Real, Vec3)> {
        let mut best: Option<(Real, Vec3)> = None;
        let mut t_hi = t_max;
        if d.z.abs() > 1e-12 {
            let t = (self.table_z - o.z) / d.z;
            if t > t_min && t < t_hi {
                let p = o + d * t;
                let e = self.extent;
                if p.x >= e[0] && p.x <= e[1] && p.y >= e[2] && p.y <= e[3] {
                    best = Some((t, Vec3::z()));
                    t_hi = t;
                }
            }
            // The floor, wherever the table is not above it (the table is a slab).
            if let Some(fz) = self.floor_z {
                let t = (fz - o.z) / d.z;
                if t > t_min && t < t_hi {
                    let p = o + d * t;
                    let e = self.extent;
                    if !(p.x >= e[0] && p.x <= e[1] && p.y >= e[2] && p.y <= e[3]) {
                        best = Some((t, Vec3::z()));
                        t_hi = t;
                    }
                }
            }
        }
        if let Some(h) = self.bvh.cast(o, d, t_min, t_hi) {
            best = Some((h.t, triangle_normal(&self.mesh, h.triangle)));
        }
        best
    }
}

impl SceneTarget {
    /// True when the ray meets an object (not the table) with `t` in (t_min, t_max).
    pub fn hits_object(&self, o: &Point, d: &Vec3, t_min: Real, t_max: Real) -> bool {
        self.bvh.cast(o, d, t_min, t_max).is_some()
    }
}

/// A mesh moved to `pose`, with the centre and radius of a sphere around it.
fn place(m: &TriMesh, pose: &Iso3) -> (TriMesh, Point, Real) {
    let t = m.transformed(pose);
    let n = t.vertices.len() as Real;
    let c = Point::from(t.vertices.iter().fold(Vec3::zeros(), |a, p| a + p.coords) / n);
    let r = t
        .vertices
        .iter()
        .map(|p| (p - c).norm())
        .fold(0.0, Real::max);
    (t, c, r)
}

/// An object mesh (object frame) placed at `pose`: added to the scene mesh and, with its hole
/// (centre, axis and width in the object frame) and cavity, to the objects.
fn push_object(
    mesh: &mut TriMesh,
    objects: &mut Vec<GtObject>,
    kind: ObjectKind,
    m: &TriMesh,
    pose: &Iso3,
    hole: Option<(Point, Vec3, Real)>,
    cavity: Option<([Real; 3], [Real; 3], Real, Real)>,
) {
    let (t, c, r) = place(m, pose);
    let first_triangle = mesh.triangles.len();
    mesh.append(&t);
    let holes = hole
        .map(|(centre, axis, width)| {
            let cb = pose * centre;
            let ab = pose.rotation * axis;
            vec![GtHole::round(cb, ab, width)]
        })
        .unwrap_or_default();
    objects.push(GtObject {
        triangles: first_triangle..mesh.triangles.len(),
        kind,
        base_from_object: pose7(pose),
        bound_center_base: [c.x, c.y, c.z],
        bound_radius_m: r,
        holes,
        cavity,
    });
}

/// Rotation taking the z axis to `a`.
/// A torus ring (tube radius `small_r`, centre-line radius `big_r`) at `pose`, whose hole's
/// axis is `axis` (base frame): added to the mesh and, with its ground truth, to the objects.
fn push_ring(
    mesh: &mut TriMesh,
    objects: &mut Vec<GtObject>,
    pose: &Iso3,
    axis: &Vec3,
    big_r: Real,
    small_r: Real,
) {
    let (t, c, r) = place(&mesh::torus(big_r, small_r, None, 96, 28), pose);
    let first_triangle = mesh.triangles.len();
    mesh.append(&t);
    let centre = pose.translation.vector;
    objects.push(GtObject {
        triangles: first_triangle..mesh.triangles.len(),
        kind: ObjectKind::Ring,
        base_from_object: pose7(pose),
        bound_center_base: [c.x, c.y, c.z],
        bound_radius_m: r,
        holes: vec![
            GtHole::round(Point::from(centre), *axis, 2.0 * (big_r - small_r))
                .with_rim_depth(2.0 * small_r),
        ],
        cavity: None,
    });
}

fn rot_z_to(a: &Vec3) -> nalgebra::UnitQuaternion<Real> {
    nalgebra::UnitQuaternion::rotation_between(&Vec3::z(), a).unwrap_or_else(|| {
        nalgebra::UnitQuaternion::from_axis_angle(&Vec3::x_axis(), std::f64::consts::PI)
    })
}

/// A random unit vector within `max_angle` of `dir`, uniform in solid angle.
fn cone_sample(rng: &mut Pcg64Mcg, dir: &Vec3, max_angle: Real) -> Vec3 {
    let cos_max = max_angle.cos();
    let c = 1.0 - rng.random::<Real>() * (1.0 - cos_max);
    let s = (1.0 - c * c).max(0.0).sqrt();
    let phi = rng.random::<Real>() * std::f64::consts::TAU;
    let e1 = crate::geometry::any_perpendicular(dir);
    let e2 = dir.cross(&e1);
    (dir * c + e1 * (s * phi.cos()) + e2 * (s * phi.sin())).normalize()
}

/// The hole of a scanned mug-like mesh (z up, base near z = 0), in the mesh frame:
/// (centre, axis, width). See the module documentation for the derivation: the horizontal
/// axis is the one along which the largest enclosed through-region is seen (searched in 10
/// degree steps, then refined in 1 degree steps).
pub fn derive_handle_hole(m: &TriMesh) -> Option<(Point, Vec3, Real)> {
    let zmax = m.vertices.iter().map(|p| p.z).fold(Real::MIN, Real::max);
    let zmin = m.min_z();
    let (mut x0, mut x1, mut y0, mut y1) = (Real::MAX, Real::MIN, Real::MAX, Real::MIN);
    for p in &m.vertices {
        x0 = x0.min(p.x);
        x1 = x1.max(p.x);
        y0 = y0.min(p.y);
        y1 = y1.max(p.y);
    }
    let centre = Point::new(0.5 * (x0 + x1), 0.5 * (y0 + y1), zmin - 0.005);
    let half = 0.5 * (x1 - x0).max(y1 - y0) + 0.01;
    let bvh = Bvh::new(m);
    let region = |yaw: Real, cell: Real| -> Option<(usize, Point, Real, Vec3)> {
        let axis = Vec3::new(yaw.cos(), yaw.sin(), 0.0);
        let across = Vec3::z().cross(&axis);
        through_region(
            &bvh,
            &(centre - across * half),
            &across,
            &axis,
            2.0 * half,
            zmax - zmin + 0.01,
            cell,
        )
        .map(|(n, c, w)| (n, c, w, axis))
    };
    let mut best: Option<(usize, Real)> = None;
    for k in 0..18 {
        let yaw = (k as Real * 10.0).to_radians();
        if let Some((n, ..)) = region(yaw, 0.001)
            && best.is_none_or(|b| n > b.0)
        {
            best = Some((n, yaw));
        }
    }
    let (_, yaw0) = best?;
    let mut fine: Option<(usize, Real)> = None;
    for k in -10..=10 {
        let yaw = yaw0 + (k as Real).to_radians();
        if let Some((n, ..)) = region(yaw, 0.0005)
            && fine.is_none_or(|b| n > b.0)
        {
            fine = Some((n, yaw));
        }
    }
    let (_, yaw) = fine?;
    region(yaw, 0.0005).map(|(_, c, w, a)| (c, a, w))
}

/// Casts lines along `axis` through a grid (cell size `cell`) on the plane spanned by `across`
/// and z from `origin`; returns the largest enclosed region of lines that miss the mesh:
/// (cell count, pole of inaccessibility on the grid plane, inscribed diameter).
fn through_region(
    bvh: &Bvh,
    origin: &Point,
    across: &Vec3,
    axis: &Vec3,
    width: Real,
    height: Real,
    cell: Real,
) -> Option<(usize, Point, Real)> {
    let nr = (width / cell) as usize;
    let nz = (height / cell) as usize;
    let at = |i: usize, j: usize| {
        origin + across * ((i as Real + 0.25) * cell) + Vec3::z() * ((j as Real + 0.25) * cell)
    };
    let mut miss = vec![false; nr * nz];
    for j in 0..nz {
        for i in 0..nr {
            let o = at(i, j) - axis * 0.5;
            miss[j * nr + i] = bvh.cast(&o, axis, 0.0, 1.0).is_none();
        }
    }
    let mut seen = vec![false; nr * nz];
    let mut best: Option<Vec<usize>> = None;
    for s in 0..nr * nz {
        if !miss[s] || seen[s] {
            continue;
        }
        let mut stack = vec![s];
        seen[s] = true;
        let mut cells = Vec::new();
        let mut border = false;
        while let Some(q) = stack.pop() {
            cells.push(q);
            let (i, j) = (q % nr, q / nr);
            if i == 0 || j == 0 || i == nr - 1 || j == nz - 1 {
                border = true;
            }
            let mut nb = [usize::MAX; 4];
            if i > 0 {
                nb[0] = q - 1;
            }
            if i + 1 < nr {
                nb[1] = q + 1;
            }
            if j > 0 {
                nb[2] = q - nr;
            }
            if j + 1 < nz {
                nb[3] = q + nr;
            }
            for n in nb {
                if n != usize::MAX && miss[n] && !seen[n] {
                    seen[n] = true;
                    stack.push(n);
                }
            }
        }
        if !border && best.as_ref().is_none_or(|b| cells.len() > b.len()) {
            best = Some(cells);
        }
    }
    let cells = best?;
    let (mut i0, mut i1, mut j0, mut j1) = (usize::MAX, 0, usize::MAX, 0);
    for &q in &cells {
        i0 = i0.min(q % nr);
        i1 = i1.max(q % nr);
        j0 = j0.min(q / nr);
        j1 = j1.max(q / nr);
    }
    let hits: Vec<(usize, usize)> = (j0.saturating_sub(1)..=(j1 + 1).min(nz - 1))
        .flat_map(|j| (i0.saturating_sub(1)..=(i1 + 1).min(nr - 1)).map(move |i| (i, j)))
        .filter(|&(i, j)| !miss[j * nr + i])
        .collect();
    let dist: Vec<Real> = cells
        .iter()
        .map(|&q| {
            let (i, j) = (q % nr, q / nr);
            hits.iter()
                .map(|&(a, b)| {
                    let (di, dj) = (a as Real - i as Real, b as Real - j as Real);
                    di * di + dj * dj
                })
                .fold(Real::MAX, Real::min)
                .sqrt()
        })
        .collect();
    let dmax = dist.iter().copied().fold(0.0, Real::max);
    // The distance function is flat along a hole's long axis: take the middle of its plateau
    // (cells within half a cell of the maximum).
    let (mut sum, mut n) = (Vec3::zeros(), 0.0);
    for (k, &q) in cells.iter().enumerate() {
        if dist[k] >= dmax - 0.5 {
            sum += at(q % nr, q / nr).coords;
            n += 1.0;
        }
    }
    // Distances run between cell centres; the free gap is half a cell less on each side.
    Some((cells.len(), Point::from(sum / n), 2.0 * (dmax - 0.5) * cell))
}

/// Ground truth of the two scanned meshes, derived once per process.
/// A scanned mesh and the hole derived from it: (centre, axis, width).
type MeshTruth = Option<(TriMesh, Option<(Point, Vec3, Real)>)>;

fn ycb_truth(kind: ObjectKind) -> MeshTruth {
    use std::sync::OnceLock;
    static MUG: OnceLock<MeshTruth> = OnceLock::new();
    static PITCHER: OnceLock<MeshTruth> = OnceLock::new();
    let (cell, bytes) = match kind {
        ObjectKind::YcbMug => (&MUG, YCB_MUG_PLY),
        _ => (&PITCHER, YCB_PITCHER_PLY),
    };
    cell.get_or_init(|| {
        let m = mesh::from_ply(bytes).ok()?;
        let gt = derive_handle_hole(&m);
        Some((m, gt))
    })
    .clone()
}

/// The handle of the procedural mug: a torus arc a little longer than a half ring, so that
/// its ends (centred 1 mm outside the body wall) sink 2 mm into the wall.
fn mug_handle(big_r: Real, tube: Real) -> TriMesh {
    let half = std::f64::consts::FRAC_PI_2 + (0.003 / big_r).asin();
    mesh::torus(big_r, tube, Some((-half, half)), 64, 20)
}

/// The procedural mug: an open cylinder shell (radius `rb`, 5 mm wall, 6 mm bottom) with a
/// torus-arc handle (major radius `big_r`, tube `tube`) centred 1 mm outside the wall at height
/// `hc`, in the mug's x-z plane. Returns the mesh and the handle's centre.
fn procedural_mug(rb: Real, height: Real, tube: Real, big_r: Real, hc: Real) -> (TriMesh, Point) {
    let handle_c = Point::new(rb + 0.001, 0.0, hc);
    let mut m = mesh::cup(rb, height, 0.005, 0.006, 96);
    let to_mug = Iso3::from_parts(
        nalgebra::Translation3::from(handle_c.coords),
        nalgebra::UnitQuaternion::from_axis_angle(&Vec3::x_axis(), std::f64::consts::FRAC_PI_2),
    );
    m.append(&mug_handle(big_r, tube).transformed(&to_mug));
    (m, handle_c)
}

/// GT of the procedural mug's handle hole in the mug frame, computed in closed form (not by
/// the detector's pole search): the region inside the circle (centre `handle_c` in the x-z
/// plane, radius `inner_r`) with x > rb, a disc cut by the wall at distance d = handle_c.x - rb
/// behind its centre. Its largest inscribed circle lies on the axis at t from the centre with
/// radius min(t + d, R - t): largest at t = (R - d) / 2, radius (R + d) / 2.
///
/// Also the length of the tallest ellipse inside the region centred on that circle with the
/// circle's radius r across (along x), its long axis along z (the wall's chord): the ellipse
/// (t + r cos s, b sin s) stays in the disc while (t + r cos s)^2 + b^2 sin^2 s <= R^2 for
/// every s, so b^2 is the smallest (R^2 - (t + r cos s)^2) / sin^2 s (taken over 2000 values of
/// s; it touches the wall at s = pi by construction). Returns (centre, width, length).
fn mug_hole(rb: Real, handle_c: Point, inner_r: Real) -> (Point, Real, Real) {
    let d = (handle_c.x - rb).clamp(-inner_r, inner_r);
    let t = 0.5 * (inner_r - d);
    let radius = 0.5 * (inner_r + d);
    let b2 = (1..2000)
        .map(|k| {
            let s = std::f64::consts::PI * k as Real / 2000.0;
            let x = t + radius * s.cos();
            (inner_r * inner_r - x * x) / (s.sin() * s.sin())
        })
        .fold(Real::MAX, Real::min);
    let b = b2.max(0.0).sqrt().max(radius);
    (
        Point::new(handle_c.x + t, 0.0, handle_c.z),
        2.0 * radius,
        2.0 * b,
    )
}

/// The outline of [`mug_hole`]'s region in the mug frame: 48 points along the handle's inner
/// circle (centre `handle_c` in the x-z plane, radius `inner_r`) where it is outside the wall
/// (x >= rb), from the lower meeting with the wall to the upper one; the wall closes it.
fn mug_outline(rb: Real, handle_c: Point, inner_r: Real) -> Vec<Point> {
    let d = (handle_c.x - rb).clamp(-inner_r, inner_r);
    let a_max = (-d / inner_r).acos();
    (0..48)
        .map(|k| {
            let a = -a_max + 2.0 * a_max * k as Real / 47.0;
            Point::new(
                handle_c.x + inner_r * a.cos(),
                0.0,
                handle_c.z + inner_r * a.sin(),
            )
        })
        .collect()
}

/// A pose for a mug-like object: half of the time upright with a random yaw, otherwise tipped
/// so that its handle axis (`local_axis`) points within 55 degrees of the camera, with a random
/// roll about that axis. Either way its lowest point rests on the table at (x, y).
fn mug_pose(
    rng: &mut Pcg64Mcg,
    m: &TriMesh,
    local_axis: &Vec3,
    at: [Real; 3],
    cam: &Point,
) -> Iso3 {
    let rot = if rng.random_bool(0.5) {
        nalgebra::UnitQuaternion::from_axis_angle(
            &Vec3::z_axis(),
            rng.random_range(0.0..std::f64::consts::TAU),
        )
    } else {
        let to_cam = (cam - Point::new(at[0], at[1], at[2])).normalize();
        let a = cone_sample(rng, &to_cam, 55f64.to_radians());
        let r1 = nalgebra::UnitQuaternion::rotation_between(local_axis, &a)
            .unwrap_or_else(nalgebra::UnitQuaternion::identity);
        let roll = nalgebra::UnitQuaternion::from_axis_angle(
            &nalgebra::Unit::new_normalize(a),
            rng.random_range(0.0..std::f64::consts::TAU),
        );
        roll * r1
    };
    let z0 = m
        .vertices
        .iter()
        .map(|p| (rot * p).z)
        .fold(Real::MAX, Real::min);
    Iso3::from_parts(
        nalgebra::Translation3::new(at[0], at[1], at[2] - z0 + 0.0005),
        rot,
    )
}

/// Generates scene `seed`.
pub fn generate(seed: u64) -> Scene {
    generate_stacked(seed, false)
}

/// Scene `seed` of [`generate`]; with `stacked`, the object with the hole stands on a box
/// 6-12 cm tall whose top is its footprint grown by 1.5 cm a side (drawn from a generator of
/// its own, so that the camera and the object are those of the plain scene; the clutter is
/// placed around the box).
fn generate_stacked(seed: u64, stacked: bool) -> Scene {
    let mut rng = Pcg64Mcg::seed_from_u64(seed.wrapping_mul(0x2545_F491_4F6C_DD1D) ^ 0xB0A7);
    let table_z = -0.15;
    let stack_h = stacked.then(|| {
        Pcg64Mcg::seed_from_u64(seed.wrapping_mul(0x5851_F42D_4C95_7F2D) ^ 0x57AC)
            .random_range(0.06..0.12)
    });
    let target_z = table_z + stack_h.unwrap_or(0.0);
    // Camera: jitter around the default set-up.
    let camera = jittered_head_camera(&mut rng);
    let cam_p = Point::from(camera.translation.vector);

    let mut mesh = TriMesh::default();
    let mut objects: Vec<GtObject> = Vec::new();
    let kind = match rng.random_range(0..20) {
        0..=8 => ObjectKind::Ring,
        9..=14 => ObjectKind::Mug,
        15..=17 => ObjectKind::YcbMug,
        _ => ObjectKind::YcbPitcher,
    };
    let tx = rng.random_range(0.6..0.85);
    let ty = rng.random_range(-0.25..0.25);
    let target_center = Point::new(tx, ty, target_z);
    match kind {
        ObjectKind::Ring => {
            let big_r = rng.random_range(0.022..0.045);
            let small_r = rng.random_range(0.004..0.009f64).min(big_r - 0.011);
            let to_cam = (cam_p - target_center).normalize();
            let axis = cone_sample(&mut rng, &to_cam, 55f64.to_radians());
            let rot = rot_z_to(&axis);
            let lift = big_r * (1.0 - axis.z * axis.z).max(0.0).sqrt() + small_r + 0.001;
            let pose = Iso3::from_parts(nalgebra::Translation3::new(tx, ty, target_z + lift), rot);
            push_ring(&mut mesh, &mut objects, &pose, &axis, big_r, small_r);
        }
        ObjectKind::Mug => {
            let rb = rng.random_range(0.035..0.045);
            let height = rng.random_range(0.08..0.11);
            let rh_tube = rng.random_range(0.004..0.006);
            let big_r = rng.random_range(0.026..0.036f64);
            let hc = height * rng.random_range(0.45..0.6);
            let (m, handle_c) = procedural_mug(rb, height, rh_tube, big_r, hc);
            let pose = mug_pose(&mut rng, &m, &Vec3::y(), [tx, ty, target_z], &cam_p);
            let (t, c, r) = place(&m, &pose);
            let first_triangle = mesh.triangles.len();
            mesh.append(&t);
            let (centre, width, length) = mug_hole(rb, handle_c, big_r - rh_tube);
            let cb = pose * centre;
            let ab = pose.rotation * Vec3::y();
            let bottom = pose * Point::origin();
            let up = pose.rotation * Vec3::z();
            objects.push(GtObject {
                triangles: first_triangle..mesh.triangles.len(),
                kind,
                base_from_object: pose7(&pose),
                bound_center_base: [c.x, c.y, c.z],
                bound_radius_m: r,
                holes: vec![
                    GtHole::round(cb, ab, width)
                        .with_length(up, length)
                        .with_rim_depth(2.0 * rh_tube),
                ],
                cavity: Some((
                    [bottom.x, bottom.y, bottom.z],
                    [up.x, up.y, up.z],
                    rb,
                    height,
                )),
            });
        }
        ObjectKind::YcbMug | ObjectKind::YcbPitcher => {
            let (m, gt) = ycb_truth(kind).unwrap_or_default();
            let local_axis = gt.map(|g| g.1).unwrap_or_else(Vec3::y);
            let pose = mug_pose(&mut rng, &m, &local_axis, [tx, ty, target_z], &cam_p);
            push_object(&mut mesh, &mut objects, kind, &m, &pose, gt, None);
        }
        _ => {}
    }
    let mut support_box = None;
    if let Some(h) = stack_h {
        // The box under the object's footprint (every vertex placed so far is the object's).
        let (mut lo, mut hi) = ([Real::MAX; 2], [Real::MIN; 2]);
        for v in &mesh.vertices {
            for k in 0..2 {
                lo[k] = lo[k].min(v[k]);
                hi[k] = hi[k].max(v[k]);
            }
        }
        if lo[0] <= hi[0] {
            let margin = 0.015;
            let pose = Iso3::translation(0.5 * (lo[0] + hi[0]), 0.5 * (lo[1] + hi[1]), table_z);
            support_box = Some(push_support_box(
                &mut mesh,
                &mut objects,
                &pose,
                [
                    hi[0] - lo[0] + 2.0 * margin,
                    hi[1] - lo[1] + 2.0 * margin,
                    h,
                ],
            ));
        }
    }
    let placed = objects.len();
    add_clutter(&mut rng, &mut mesh, &mut objects, &cam_p, table_z, placed);
    Scene {
        seed,
        base_from_camera: pose7(&camera),
        table_z_m: table_z,
        table_extent_m: [0.3, 1.6, -0.8, 0.8],
        objects,
        floor_z_m: None,
        support_box,
        mesh,
    }
}

/// The head camera of Baxter's default set-up with the jitter of [`generate`] (position
/// +-5 cm, +8 cm up; pitch 38-52 degrees; yaw +-8 degrees).
fn jittered_head_camera(rng: &mut Pcg64Mcg) -> Iso3 {
    let pos = Vec3::new(
        0.043 + rng.random_range(-0.05..0.05),
        rng.random_range(-0.05..0.05),
        0.557 + rng.random_range(-0.05..0.08),
    );
    let pitch: Real = rng.random_range(38.0f64..52.0).to_radians();
    let yaw: Real = rng.random_range(-8.0f64..8.0).to_radians();
    let fwd = Vec3::new(
        pitch.cos() * yaw.cos(),
        pitch.cos() * yaw.sin(),
        -pitch.sin(),
    );
    let right = Vec3::new(yaw.sin(), -yaw.cos(), 0.0);
    let down = fwd.cross(&right);
    let rot = nalgebra::Rotation3::from_basis_unchecked(&[right, down, fwd]);
    Iso3::from_parts(
        nalgebra::Translation3::from(pos),
        nalgebra::UnitQuaternion::from_rotation_matrix(&rot),
    )
}

/// A box the target stands on (`m`, `size` x, y, height, posed at its bottom centre): added to
/// the mesh and the objects; returns the scene's `support_box`.
fn push_support_box(
    mesh: &mut TriMesh,
    objects: &mut Vec<GtObject>,
    pose: &Iso3,
    size: [Real; 3],
) -> ([Real; 7], [Real; 3]) {
    let (t, c, r) = place(&mesh::cuboid(size[0], size[1], size[2]), pose);
    let first_triangle = mesh.triangles.len();
    mesh.append(&t);
    objects.push(GtObject {
        triangles: first_triangle..mesh.triangles.len(),
        kind: ObjectKind::Box,
        base_from_object: pose7(pose),
        bound_center_base: [c.x, c.y, c.z],
        bound_radius_m: r,
        holes: vec![],
        cavity: None,
    });
    (pose7(pose), size)
}

/// A layout variation of a perception-benchmark scene (`holeplan eval --variations`): the
/// same objects, in a room that has more planes than the table.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Variation {
    /// The scene of [`generate`]: a table 1.3 m deep, nothing beyond it.
    Plain,
    /// The table cut to 80 x 120 cm, with a floor 75 cm below seen beyond its edges.
    Floor,
    /// The table cut at x = 1.25 m, with a wall just behind it (2 cm thick, 3 m wide, from the
    /// floor's height to 85 cm above the table).
    Wall,
    /// The table cut at x = 1.1 m, with a second, higher table behind it (its top 15 cm above
    /// the table, 60 x 160 cm).
    HigherBench,
    /// Every object raised 8 cm onto a 70 x 100 cm platform on the table: the objects stand on
    /// another object, which stands on the table.
    Platform,
    /// The object with the hole stacked on a box of its own footprint (6-12 cm tall), the
    /// clutter around it on the table.
    Stacked,
}

impl Variation {
    /// Every variation, in the order `eval --variations` reports them.
    pub const ALL: [Variation; 6] = [
        Variation::Plain,
        Variation::Floor,
        Variation::Wall,
        Variation::HigherBench,
        Variation::Platform,
        Variation::Stacked,
    ];

    /// The name the report uses.
    pub fn name(self) -> &'static str {
        match self {
            Variation::Plain => "plain (benchmark)",
            Variation::Floor => "floor beyond the table",
            Variation::Wall => "wall behind the table",
            Variation::HigherBench => "higher table behind",
            Variation::Platform => "objects on an 8 cm platform",
            Variation::Stacked => "the holed object on a box",
        }
    }

    /// Height above the table of the surface the objects stand on.
    pub fn support_height_m(self) -> Real {
        match self {
            Variation::Platform => PLATFORM_HEIGHT_M,
            _ => 0.0,
        }
    }
}

const PLATFORM_HEIGHT_M: Real = 0.08;

/// Scene `seed` of [`generate`] in the room of `variation`. The ground truth moves with the
/// objects (raised by the platform's height) and is otherwise that of [`generate`].
pub fn generate_varied(seed: u64, variation: Variation) -> Scene {
    let mut scene = generate_stacked(seed, variation == Variation::Stacked);
    let tz = scene.table_z_m;
    let slab = |mesh: &mut TriMesh, size: [Real; 3], bottom_centre: [Real; 3]| {
        mesh.append(
            &mesh::cuboid(size[0], size[1], size[2]).transformed(&Iso3::translation(
                bottom_centre[0],
                bottom_centre[1],
                bottom_centre[2],
            )),
        );
    };
    match variation {
        Variation::Plain | Variation::Stacked => {}
        Variation::Floor => {
            scene.table_extent_m = [0.3, 1.1, -0.6, 0.6];
            scene.floor_z_m = Some(tz - 0.75);
        }
        Variation::Wall => {
            scene.table_extent_m[1] = 1.25;
            slab(&mut scene.mesh, [0.02, 3.0, 1.6], [1.27, 0.0, tz - 0.75]);
        }
        Variation::HigherBench => {
            scene.table_extent_m[1] = 1.1;
            slab(&mut scene.mesh, [0.6, 1.6, 0.45], [1.42, 0.0, tz - 0.3]);
        }
        Variation::Platform => {
            let h = PLATFORM_HEIGHT_M;
            for v in &mut scene.mesh.vertices {
                if v.z > tz + 1e-6 {
                    v.z += h;
                }
            }
            for o in &mut scene.objects {
                o.base_from_object[2] += h;
                o.bound_center_base[2] += h;
                for hole in &mut o.holes {
                    hole.center_base[2] += h;
                }
                if let Some(c) = &mut o.cavity {
                    c.0[2] += h;
                }
            }
            slab(&mut scene.mesh, [0.7, 1.0, h], [0.775, 0.0, tz]);
        }
    }
    scene
}

/// A scene of the insertion benchmark (`holeplan eval --insertion`): Baxter's head camera
/// with jitter, and one target within reach for a hook, standing upright: a hoop (a ring, bag
/// handle or coiled cable: major radius 3.5-7 cm, tube 5-9 mm) with its axis 0-40 degrees
/// above horizontal and turned up to 60 degrees from facing the camera (4 in 10), a procedural
/// mug or kettle with a handle loop of 4-5.5 cm radius (3 in 10), the scanned YCB mug or
/// pitcher (3 in 10), each turned about the vertical at random. Variations, drawn independently: the target stands on a box 8-20 cm tall (half of
/// the scenes), and a floor 75 cm below the table is seen beyond a table 80 cm deep (half).
/// Clutter as in [`generate`]. Seeds give the same scene.
pub fn generate_insertion(seed: u64) -> Scene {
    let mut rng = Pcg64Mcg::seed_from_u64(seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ 0x2B5E);
    let table_z = -0.15;
    let camera = jittered_head_camera(&mut rng);
    let cam_p = Point::from(camera.translation.vector);
    let mut mesh = TriMesh::default();
    let mut objects: Vec<GtObject> = Vec::new();
    let raised = rng.random_bool(0.5).then(|| rng.random_range(0.08..0.20));
    // A raised target stands farther out, where the depth camera (0.8 m minimum range) still
    // sees it.
    let tx = if raised.is_some() {
        rng.random_range(0.75..0.9)
    } else {
        rng.random_range(0.6..0.85)
    };
    let ty = rng.random_range(-0.3..0.3);
    let with_floor = rng.random_bool(0.5);
    let mut support_z = table_z;
    let mut support_box = None;
    if let Some(h) = raised {
        let (bx, by) = (rng.random_range(0.14..0.22), rng.random_range(0.14..0.22));
        let pose = Iso3::from_parts(
            nalgebra::Translation3::new(tx, ty, table_z),
            nalgebra::UnitQuaternion::from_axis_angle(&Vec3::z_axis(), rng.random_range(-0.4..0.4)),
        );
        support_box = Some(push_support_box(
            &mut mesh,
            &mut objects,
            &pose,
            [bx, by, h],
        ));
        support_z = table_z + h;
    }
    let kind = match rng.random_range(0..10) {
        0..=3 => ObjectKind::Ring,
        4..=6 => ObjectKind::Mug,
        7..=8 => ObjectKind::YcbMug,
        _ => ObjectKind::YcbPitcher,
    };
    let upright = |rng: &mut Pcg64Mcg| {
        nalgebra::UnitQuaternion::from_axis_angle(
            &Vec3::z_axis(),
            rng.random_range(0.0..std::f64::consts::TAU),
        )
    };
    let stand = |m: &TriMesh, rot: nalgebra::UnitQuaternion<Real>| {
        let z0 = m
            .vertices
            .iter()
            .map(|p| (rot * p).z)
            .fold(Real::MAX, Real::min);
        Iso3::from_parts(
            nalgebra::Translation3::new(tx, ty, support_z - z0 + 0.0005),
            rot,
        )
    };
    let mut mug_long = None;
    let target = match kind {
        ObjectKind::Ring => {
            let big_r = rng.random_range(0.035..0.07);
            let small_r = rng.random_range(0.005..0.009);
            let to_cam = cam_p - Point::new(tx, ty, support_z);
            let flat = Vec3::new(to_cam.x, to_cam.y, 0.0).normalize();
            let yaw: Real = rng.random_range(-60.0f64..60.0).to_radians();
            let elev: Real = rng.random_range(0.0f64..40.0).to_radians();
            let flat = nalgebra::UnitQuaternion::from_axis_angle(&Vec3::z_axis(), yaw) * flat;
            let axis = (flat * elev.cos() + Vec3::z() * elev.sin()).normalize();
            let lift = big_r * elev.cos() + small_r + 0.001;
            let pose = Iso3::from_parts(
                nalgebra::Translation3::new(tx, ty, support_z + lift),
                rot_z_to(&axis),
            );
            push_ring(&mut mesh, &mut objects, &pose, &axis, big_r, small_r);
            None
        }
        ObjectKind::Mug => {
            let rb = rng.random_range(0.035..0.045);
            let height = rng.random_range(0.08..0.11);
            let tube = rng.random_range(0.004..0.006);
            // Mugs and kettles with handles a finger can pass (4-5.5 cm loop radius).
            let big_r = rng.random_range(0.04..0.055f64);
            let hc = height * rng.random_range(0.5..0.6);
            let (m, handle_c) = procedural_mug(rb, height, tube, big_r, hc);
            let rot = upright(&mut rng);
            let pose = stand(&m, rot);
            let (centre, width, length) = mug_hole(rb, handle_c, big_r - tube);
            let up = pose.rotation * Vec3::z();
            let outline: Vec<Point> = mug_outline(rb, handle_c, big_r - tube)
                .iter()
                .map(|p| pose * p)
                .collect();
            mug_long = Some((up, length, 2.0 * tube, outline));
            let bottom = pose * Point::origin();
            Some((
                m,
                pose,
                Some((centre, Vec3::y(), width)),
                Some((
                    [bottom.x, bottom.y, bottom.z],
                    [up.x, up.y, up.z],
                    rb,
                    height,
                )),
            ))
        }
        _ => {
            let (m, gt) = ycb_truth(kind).unwrap_or_default();
            let rot = upright(&mut rng);
            let pose = stand(&m, rot);
            Some((m, pose, gt, None))
        }
    };
    if let Some((m, pose, gt, cavity)) = target {
        push_object(&mut mesh, &mut objects, kind, &m, &pose, gt, cavity);
        if let (Some((long, length, rim_depth_m, outline)), Some(h)) = (
            mug_long,
            objects.last_mut().and_then(|o| o.holes.first_mut()),
        ) {
            *h = h
                .clone()
                .with_length(long, length)
                .with_rim_depth(rim_depth_m)
                .with_outline(&outline);
        }
    }
    // The target first; its box (when raised) after it, as an obstacle.
    if raised.is_some() {
        objects.rotate_left(1);
    }
    // The support box counts among the clutter here (the benchmark's scenes as they were drawn).
    add_clutter(&mut rng, &mut mesh, &mut objects, &cam_p, table_z, 1);
    Scene {
        seed,
        base_from_camera: pose7(&camera),
        table_z_m: table_z,
        table_extent_m: if with_floor {
            [0.3, 1.1, -0.6, 0.6]
        } else {
            [0.3, 1.6, -0.8, 0.8]
        },
        objects,
        floor_z_m: with_floor.then_some(table_z - 0.75),
        support_box,
        mesh,
    }
}

/// A ring (centre-line radius `big_r`, tube `small_r`) standing on the default table at
/// (`x`, `y`), or on an 18 x 18 cm box `raised_on_box_m` tall there, its hole's axis
/// horizontal along `axis_xy` (normalized), seen from the default camera: nothing else in the
/// scene. For tests of reach and of raised supports.
pub fn standing_ring_scene(
    x: Real,
    y: Real,
    big_r: Real,
    small_r: Real,
    axis_xy: [Real; 2],
    raised_on_box_m: Option<Real>,
) -> Scene {
    let table_z = -0.15;
    let axis = Vec3::new(axis_xy[0], axis_xy[1], 0.0).normalize();
    let mut mesh = TriMesh::default();
    let mut objects = Vec::new();
    let mut support_box = None;
    let mut support_z = table_z;
    if let Some(h) = raised_on_box_m {
        let (bx, by) = (0.18, 0.18);
        let box_pose = Iso3::translation(x, y, table_z);
        support_box = Some(push_support_box(
            &mut mesh,
            &mut objects,
            &box_pose,
            [bx, by, h],
        ));
        support_z = table_z + h;
    }
    let pose = Iso3::from_parts(
        nalgebra::Translation3::new(x, y, support_z + big_r + small_r + 0.001),
        rot_z_to(&axis),
    );
    push_ring(&mut mesh, &mut objects, &pose, &axis, big_r, small_r);
    // The ring first, as the benchmark's scenes have their target first.
    objects.rotate_right(1);
    Scene {
        seed: 0,
        base_from_camera: pose7(&crate::geometry::default_base_from_camera()),
        table_z_m: table_z,
        table_extent_m: [0.3, 1.6, -0.8, 0.8],
        objects,
        floor_z_m: None,
        support_box,
        mesh,
    }
}

/// Hole-free clutter (1 to 3 boxes, cans, spheres, cups, counted from the `first`-th object)
/// that neither overlaps the objects already placed nor hides them from the camera at `cam_p`.
fn add_clutter(
    rng: &mut Pcg64Mcg,
    mesh: &mut TriMesh,
    objects: &mut Vec<GtObject>,
    cam_p: &Point,
    table_z: Real,
    first: usize,
) {
    let n_clutter = rng.random_range(1..=3);
    let mut tries = 0;
    while objects.len() < first + n_clutter && tries < 200 {
        tries += 1;
        let ck = match rng.random_range(0..4) {
            0 => ObjectKind::Box,
            1 => ObjectKind::Can,
            2 => ObjectKind::Sphere,
            _ => ObjectKind::Cup,
        };
        let (m, cavity_rh) = match ck {
            ObjectKind::Box => (
                mesh::cuboid(
                    rng.random_range(0.04..0.12),
                    rng.random_range(0.04..0.12),
                    rng.random_range(0.03..0.15),
                ),
                None,
            ),
            ObjectKind::Can => {
                let r = rng.random_range(0.025..0.045);
                (mesh::cylinder(r, rng.random_range(0.06..0.15), 64), None)
            }
            ObjectKind::Sphere => (mesh::sphere(rng.random_range(0.025..0.05), 24), None),
            _ => {
                let r = rng.random_range(0.03..0.05);
                let h = rng.random_range(0.06..0.12);
                (mesh::cup(r, h, 0.004, 0.005, 72), Some((r, h)))
            }
        };
        let pose = Iso3::from_parts(
            nalgebra::Translation3::new(
                rng.random_range(0.5..1.0),
                rng.random_range(-0.4..0.4),
                table_z,
            ),
            nalgebra::UnitQuaternion::from_axis_angle(
                &Vec3::z_axis(),
                rng.random_range(0.0..std::f64::consts::TAU),
            ),
        );
        let (t, c, r) = place(&m, &pose);
        let clash = objects.iter().any(|o| {
            let oc = Point::new(
                o.bound_center_base[0],
                o.bound_center_base[1],
                o.bound_center_base[2],
            );
            let gap = ((c.x - oc.x).powi(2) + (c.y - oc.y).powi(2)).sqrt();
            if gap < r + o.bound_radius_m + 0.02 {
                return true;
            }
            // Angular separation seen from the camera.
            let a = crate::geometry::angle_between(&(c - cam_p), &(oc - cam_p));
            let need =
                (r / (c - cam_p).norm()).asin() + (o.bound_radius_m / (oc - cam_p).norm()).asin();
            a < need + 0.02
        });
        if clash {
            continue;
        }
        let first_triangle = mesh.triangles.len();
        mesh.append(&t);
        let bottom = pose * Point::origin();
        objects.push(GtObject {
            triangles: first_triangle..mesh.triangles.len(),
            kind: ck,
            base_from_object: pose7(&pose),
            bound_center_base: [c.x, c.y, c.z],
            bound_radius_m: r,
            holes: vec![],
            cavity: cavity_rh.map(|(r, h)| ([bottom.x, bottom.y, bottom.z], [0.0, 0.0, 1.0], r, h)),
        });
    }
}

/// The built-in scene of `holeplan demo`: the default camera pose exactly (camera at
/// (0.043, 0, 0.557) looking forward and 45 degrees down), a 12 cm hoop standing on the table,
/// its axis 25 degrees above horizontal, an upright mug with its handle to the side, facing the camera, and a box.
pub fn demo_scene() -> Scene {
    let table_z = -0.15;
    let camera = crate::geometry::default_base_from_camera();
    let cam_p = Point::from(camera.translation.vector);
    let mut mesh = TriMesh::default();
    let mut objects = Vec::new();
    // Ring (a hoop such as a bag handle): R = 6 cm, tube 8 mm, standing on the table with its
    // axis 25 degrees above horizontal, towards the camera turned 15 degrees sideways: a finger
    // can pass it sloping down without reaching the table.
    let (big_r, small_r) = (0.06, 0.008);
    let at = Point::new(0.70, 0.12, table_z);
    let to_cam = cam_p - at;
    let flat = Vec3::new(to_cam.x, to_cam.y, 0.0).normalize();
    let flat =
        nalgebra::UnitQuaternion::from_axis_angle(&Vec3::z_axis(), 15f64.to_radians()) * flat;
    let tilt = 25f64.to_radians();
    let axis = (flat * tilt.cos() + Vec3::z() * tilt.sin()).normalize();
    let lift = big_r * (1.0 - axis.z * axis.z).max(0.0).sqrt() + small_r + 0.001;
    let pose = Iso3::from_parts(
        nalgebra::Translation3::new(at.x, at.y, table_z + lift),
        rot_z_to(&axis),
    );
    let ring = mesh::torus(big_r, small_r, None, 96, 28).transformed(&pose);
    let first_triangle = mesh.triangles.len();
    mesh.append(&ring);
    objects.push(GtObject {
        triangles: first_triangle..mesh.triangles.len(),
        kind: ObjectKind::Ring,
        base_from_object: pose7(&pose),
        bound_center_base: [at.x, at.y, table_z + lift],
        bound_radius_m: big_r + small_r,
        holes: vec![
            GtHole::round(
                Point::new(at.x, at.y, table_z + lift),
                axis,
                2.0 * (big_r - small_r),
            )
            .with_rim_depth(2.0 * small_r),
        ],
        cavity: None,
    });
    // Mug: body 4 cm radius, 10 cm tall, handle (R 3 cm, tube 5 mm) to the right, its hole facing the camera.
    let (rb, height, tube, hr) = (0.04, 0.10, 0.005, 0.03);
    let (m, handle_c) = procedural_mug(rb, height, tube, hr, 0.05);
    let pose = Iso3::from_parts(
        nalgebra::Translation3::new(0.72, -0.10, table_z),
        nalgebra::UnitQuaternion::from_axis_angle(&Vec3::z_axis(), -75f64.to_radians()),
    );
    let first_triangle = mesh.triangles.len();
    mesh.append(&m.transformed(&pose));
    let (centre, width, length) = mug_hole(rb, handle_c, hr - tube);
    let cb = pose * centre;
    let ab = pose.rotation * Vec3::y();
    let bottom = pose * Point::origin();
    objects.push(GtObject {
        triangles: first_triangle..mesh.triangles.len(),
        kind: ObjectKind::Mug,
        base_from_object: pose7(&pose),
        bound_center_base: [0.72, -0.10, table_z + 0.05],
        bound_radius_m: 0.09,
        holes: vec![
            GtHole::round(cb, ab, width)
                .with_length(pose.rotation * Vec3::z(), length)
                .with_rim_depth(2.0 * tube),
        ],
        cavity: Some(([bottom.x, bottom.y, bottom.z], [0.0, 0.0, 1.0], rb, height)),
    });
    // A box behind, between them.
    let pose = Iso3::from_parts(
        nalgebra::Translation3::new(0.95, 0.0, table_z),
        nalgebra::UnitQuaternion::from_axis_angle(&Vec3::z_axis(), 0.3),
    );
    let first_triangle = mesh.triangles.len();
    mesh.append(&mesh::cuboid(0.10, 0.07, 0.12).transformed(&pose));
    objects.push(GtObject {
        triangles: first_triangle..mesh.triangles.len(),
        kind: ObjectKind::Box,
        base_from_object: pose7(&pose),
        bound_center_base: [0.95, 0.0, table_z + 0.06],
        bound_radius_m: 0.09,
        holes: vec![],
        cavity: None,
    });
    Scene {
        seed: 0,
        base_from_camera: pose7(&camera),
        table_z_m: table_z,
        table_extent_m: [0.3, 1.6, -0.8, 0.8],
        objects,
        floor_z_m: None,
        support_box: None,
        mesh,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mesh_derivation_agrees_with_the_procedural_mug() {
        let (rb, height, tube, big_r, hc) = (0.04, 0.1, 0.005, 0.032, 0.05);
        let (m, handle_c) = procedural_mug(rb, height, tube, big_r, hc);
        let (c_an, w_an, l_an) = mug_hole(rb, handle_c, big_r - tube);
        // The tallest ellipse r across inside a half disc of radius R (r = R / 2) is R / sqrt 2
        // high on each side.
        let inner = big_r - tube;
        assert!(
            (l_an - (2.0 as Real).sqrt() * inner).abs() < 0.002,
            "{l_an} vs {}",
            (2.0 as Real).sqrt() * inner
        );
        let (c, axis, w) = derive_handle_hole(&m).unwrap();
        assert!((c - c_an).norm() < 0.0015, "{c} vs {c_an}");
        assert!((w - w_an).abs() < 0.0015, "{w} vs {w_an}");
        assert!(axis.y.abs() > 0.999, "{axis}");
        // The half-disc of radius a has an inscribed circle of diameter a.
        assert!((w_an - (big_r - tube)).abs() < 0.002, "{w_an}");
    }

    #[test]
    fn the_mug_outline_bounds_the_mesh_opening() {
        // Rays along the handle's axis (y) through the outline pulled 1 mm towards the
        // opening's centre pass the mesh; through the arc pushed 2 mm out they hit the handle.
        let (rb, height, tube, big_r, hc) = (0.04, 0.1, 0.005, 0.045, 0.055);
        let (m, handle_c) = procedural_mug(rb, height, tube, big_r, hc);
        let outline = mug_outline(rb, handle_c, big_r - tube);
        let (centre, ..) = mug_hole(rb, handle_c, big_r - tube);
        let bvh = Bvh::new(&m);
        let cast = |p: Point| {
            bvh.cast(&(p - Vec3::y() * 0.05), &Vec3::y(), 0.0, 0.1)
                .is_some()
        };
        assert_eq!(outline.len(), 48);
        for p in [outline[0], outline[47]] {
            assert!((p.x - rb).abs() < 1e-9, "an end on the wall: {p}");
        }
        for p in &outline {
            let inward = (centre - p).normalize();
            assert!(!cast(p + inward * 0.001), "blocked inside at {p}");
        }
        for p in &outline[4..44] {
            let out = (p - handle_c).normalize();
            assert!(cast(p + out * 0.002), "open outside at {p}");
        }
    }

    #[test]
    fn scenes_are_reproducible() {
        let a = generate(3);
        let b = generate(3);
        assert_eq!(a.base_from_camera, b.base_from_camera);
        assert_eq!(a.mesh.vertices.len(), b.mesh.vertices.len());
        assert!(!a.objects.is_empty() && !a.objects[0].holes.is_empty());
    }

    #[test]
    fn each_insertion_scene_triangle_belongs_to_one_object() {
        for seed in 40000..40012 {
            let s = generate_insertion(seed);
            let mut ranges: Vec<_> = s.objects.iter().map(|o| o.triangles.clone()).collect();
            ranges.sort_by_key(|r| r.start);
            let mut next = 0;
            for r in &ranges {
                assert_eq!(r.start, next, "seed {seed}: a gap or an overlap at {next}");
                assert!(r.end > r.start, "seed {seed}: an object without triangles");
                next = r.end;
            }
            assert_eq!(next, s.mesh.triangles.len(), "seed {seed}");
            // The target is first, and its triangles lie within its bounding sphere.
            let o = &s.objects[0];
            let c = Point::from(Vec3::from(o.bound_center_base));
            for t in &s.mesh.triangles[o.triangles.clone()] {
                for &i in t {
                    assert!((s.mesh.vertices[i as usize] - c).norm() <= o.bound_radius_m + 1e-9);
                }
            }
        }
    }
}
