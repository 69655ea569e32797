//! The insertion benchmark in simulation (`holeplan eval --insertion N`): scenes of
//! [`generate_insertion`] (rings, procedural mugs, the scanned YCB mug and pitcher; on the table
//! or raised on a box; with or without a floor seen beyond the table), perceived through the
//! Kinect model, planned from Baxter's untucked pose with the default options, and judged
//! against the ground truth.
//!
//! The population is decided from the truth alone, never by a planner: every true hole that
//! is seen through (its centre within the depth camera's range, and half of its disc seen past,
//! up to 1 cm behind it), admits the narrowest
//! passable cross-section of either arm (one open finger) grown by 5 mm a side at normal
//! incidence (the grown rectangle's diagonal within the hole's width), has its axis within 45
//! degrees of horizontal, and has its centre within x 0.5-0.9 m, |y| <= 0.4 m of the base. A
//! plan on the perceived scene *succeeds* when, judged on the true geometry:
//! - the tool point (the finger's centre line) crosses the true hole's plane inside the disc of
//!   half its width around the true centre during the insertion;
//! - over the approach and the insertion, sampled at 0.01 rad, no gripper shape (gripper base,
//!   fingers, tips) penetrates the true scene mesh by more than 1 mm (mesh vertices inside a
//!   shape, and points of a shape's surface layer inside the mesh, by the mesh's pseudo-normals),
//!   and no point of any arm shape is more than 1 mm below the table top;
//! - the lift moves the finger into the handle: its travel across the true axis is more than the
//!   hole's half width, while its travel along the axis stays shorter than the finger beyond
//!   the tool point (the finger does not slide out).
//!
//! The upper bound: the same planner given the exact hole (centre, axis, width) and the true
//! obstacles, with a long search budget, judged the same way. Where it fails, no direction the
//! planner searches reaches the hole; where it succeeds and the perceived plan does not, the
//! difference is perception's.

use std::collections::HashMap;
use std::sync::Arc;
use std::time::Instant;

use parry3d_f64::math::Vector;
use parry3d_f64::query::PointQuery;
use parry3d_f64::shape::{TriMesh as ParryMesh, TriMeshFlags};
use serde::Serialize;

use crate::geometry::{Iso3, Point, Real, Vec3};
use crate::perception::cloud::PointCloud;
use crate::perception::detect::{DetectOptions, Viewpoint, detect};
use crate::pipeline::plan;
use crate::planning::plan::{Envs, FailureCode, Goal, Plan, PlanOptions, Planner, plan_goals};
use crate::planning::state::RobotState;
use crate::robot::collision::{Environment, to_pose};
use crate::robot::gripper;
use crate::synth::scene::{GtHole, Scene, generate_insertion};

/// First seed of the insertion benchmark (fixed before any tuning on it).
pub const INSERTION_FIRST_SEED: u64 = 40_000;

/// Largest accepted penetration, metres.
pub const MAX_PENETRATION_M: Real = 0.001;

/// One scene's outcome.
#[derive(Debug, Clone, Serialize)]
pub struct InsertionRow {
    pub seed: u64,
    pub kind: String,
    /// The target stands on a box; a floor is seen beyond the table.
    pub raised: bool,
    pub floor: bool,
    pub true_width_mm: Real,
    pub axis_from_horizontal_deg: Real,
    /// Angle between the hole's axis (as a line) and the camera's ray to its centre: 0 facing
    /// the camera, 90 edge-on.
    pub view_from_axis_deg: Real,
    /// Why the hole is not in the population (decided from the truth), when it is not.
    pub ineligible: Option<String>,
    /// Pixels of the rendered depth image whose ray crosses the true opening (the disc of half
    /// the width around the centre) and that measure a surface behind the rim: what the depth
    /// camera, its projector's shadow included, sees through the hole. Truth and sensor model
    /// only. It counts the object's own far side seen through the opening too (a mug's body),
    /// which the detector cannot use, so it over-counts: below the detector's least interior
    /// (5 pixels) the opening is surely closed to the sensor, above it not surely open.
    pub through_view_px: Option<usize>,
    /// Of the rays from the camera through the true opening (the disc samples of the
    /// population's visibility test), the fraction that meet no surface of the target itself,
    /// in front of the opening or behind it (the table or box it stands on and other objects do
    /// not count). Truth only. Below a half, what the opening shows is mostly the object's own
    /// body (a mug's wall seen through its handle from the side): no depth step says "hole"
    /// there, and the detector, which needs a surface seen through the loop, cannot find it.
    pub clear_past_object: Option<Real>,
    pub planned: bool,
    pub failure: Option<FailureCode>,
    pub failure_message: Option<String>,
    pub arm: Option<String>,
    /// `pair` (closed fingers) or `one_finger`, and the entry's tilt from the hole's axis.
    pub opening: Option<String>,
    pub tilt_deg: Option<Real>,
    pub crossing_offset_mm: Option<Real>,
    pub through_hole: bool,
    pub max_penetration_mm: Option<Real>,
    /// Where the deepest penetration happened: the link, into what, and the segment.
    pub max_penetration_at: Option<String>,
    pub lift_into_handle: Option<bool>,
    pub success: bool,
    /// The same planner on the exact hole and obstacles with a long budget, judged alike.
    pub upper_bound_success: Option<bool>,
    pub upper_bound_failure: Option<String>,
    /// The plan replayed in the rigid-body simulator on the true scene (`--physics`; planned
    /// rows only).
    pub physics: Option<crate::physics::HookOutcome>,
    /// With `--grasp cage`, a one-finger plan's caging certificate.
    pub cage: Option<crate::planning::cage::CageCertificate>,
    pub perception_ms: Real,
    pub plan_ms: Real,
}

/// The table, the clutter as bounding boxes, and the target's vertices as points: the true
/// obstacles, base frame.
fn true_envs(scene: &Scene, opts: &PlanOptions) -> Envs {
    let target = &scene.objects[0];
    let c = Point::from(Vec3::from(target.bound_center_base));
    // The target's surface, sampled every 4 mm over its triangles (its vertices alone leave
    // a cylinder's wall empty between its rims).
    let target_pts: Vec<Point> = triangle_samples(&scene.mesh, 0.004)
        .into_iter()
        .filter(|p| (p - c).norm() <= target.bound_radius_m + 1e-6)
        .collect();
    let e = scene.table_extent_m;
    let build = |table_pad: Real, target_pad: Option<Real>| {
        let mut env = Environment::default();
        env.add_box(
            Iso3::translation(
                0.5 * (e[0] + e[1]),
                0.5 * (e[2] + e[3]),
                scene.table_z_m - 0.01,
            ),
            [e[1] - e[0], e[3] - e[2], 0.02],
            table_pad,
        );
        if let Some((centre, size)) = scene.support_box_centred() {
            env.add_box(centre, size, table_pad);
        }
        let skip_support = usize::from(scene.support_box.is_some());
        for o in scene.objects.iter().skip(1).skip(skip_support) {
            let r = o.bound_radius_m;
            env.add_box(
                Iso3::translation(
                    o.bound_center_base[0],
                    o.bound_center_base[1],
                    o.bound_center_base[2],
                ),
                [2.0 * r, 2.0 * r, 2.0 * r],
                opts.object_padding_m,
            );
        }
        if let Some(p) = target_pad {
            env.set_points(target_pts.clone(), p);
        }
        env
    };
    Envs {
        approach: build(opts.table_padding_m, Some(opts.approach_target_padding_m)),
        insert: build(
            opts.insert_table_padding_m,
            Some(opts.insert_target_padding_m),
        ),
        lift: build(opts.insert_table_padding_m, None),
    }
}

/// Points of a shape's surface layer (within `spacing` inside its boundary), shape frame.
/// Points on every triangle of a mesh, at most `spacing_m` apart along its edges (a
/// barycentric grid).
fn triangle_samples(mesh: &crate::synth::mesh::TriMesh, spacing_m: Real) -> Vec<Point> {
    let mut out = Vec::new();
    for t in &mesh.triangles {
        let [a, b, c] = t.map(|i| mesh.vertices[i as usize]);
        let longest = (b - a).norm().max((c - b).norm()).max((a - c).norm());
        let n = ((longest / spacing_m).ceil() as usize).clamp(1, 200);
        for i in 0..=n {
            for j in 0..=n - i {
                let (u, v) = (i as Real / n as Real, j as Real / n as Real);
                out.push(a + (b - a) * u + (c - a) * v);
            }
        }
    }
    out
}

fn surface_samples(shape: &dyn parry3d_f64::shape::Shape, spacing: Real) -> Vec<Vector> {
    let aabb = shape.compute_local_aabb();
    let (lo, hi) = (aabb.mins, aabb.maxs);
    let n = |a: Real, b: Real| ((b - a) / spacing).ceil() as usize + 1;
    let (nx, ny, nz) = (n(lo.x, hi.x), n(lo.y, hi.y), n(lo.z, hi.z));
    let mut out = Vec::new();
    for i in 0..nx {
        for j in 0..ny {
            for k in 0..nz {
                let p = Vector::new(
                    (lo.x + i as Real * spacing).min(hi.x),
                    (lo.y + j as Real * spacing).min(hi.y),
                    (lo.z + k as Real * spacing).min(hi.z),
                );
                // Inside points have a negative distance to the boundary.
                if shape.contains_local_point(p)
                    && shape.distance_to_local_point(p, false) >= -spacing
                {
                    out.push(p);
                }
            }
        }
    }
    out
}

struct Judge {
    mesh: ParryMesh,
    oriented: bool,
    vertex_grid: HashMap<(i64, i64, i64), Vec<u32>>,
    vertices: Vec<Point>,
    table_z: Real,
    /// The table top's extent (x0, x1, y0, y1): beyond its edges nothing is below it.
    table_extent: [Real; 4],
    /// Per gripper shape: its surface samples (shape frame).
    samples: HashMap<(usize, usize), Vec<Vector>>,
}

const CELL_M: Real = 0.02;

fn cell(p: &Point) -> (i64, i64, i64) {
    (
        (p.x / CELL_M).floor() as i64,
        (p.y / CELL_M).floor() as i64,
        (p.z / CELL_M).floor() as i64,
    )
}

impl Judge {
    fn new(scene: &Scene) -> Option<Judge> {
        // Vertices at the same place are welded first: the generator's parts (a cup's walls,
        // rim and bottom) each have their own, and an edge between two parts would otherwise
        // be a border, whose pseudo-normal misjudges inside from outside near it.
        let mut index: HashMap<[i64; 3], u32> = HashMap::new();
        let mut v: Vec<Vector> = Vec::new();
        let remap: Vec<u32> = scene
            .mesh
            .vertices
            .iter()
            .map(|p| {
                let key = [p.x, p.y, p.z].map(|c| (c * 1e7).round() as i64);
                *index.entry(key).or_insert_with(|| {
                    v.push(Vector::new(p.x, p.y, p.z));
                    (v.len() - 1) as u32
                })
            })
            .collect();
        let triangles: Vec<[u32; 3]> = scene
            .mesh
            .triangles
            .iter()
            .map(|t| t.map(|i| remap[i as usize]))
            .filter(|t| t[0] != t[1] && t[1] != t[2] && t[0] != t[2])
            .collect();
        let mesh = ParryMesh::with_flags(v, triangles, TriMeshFlags::ORIENTED).ok()?;
        let oriented = mesh.pseudo_normals().is_some();
        let mut grid: HashMap<(i64, i64, i64), Vec<u32>> = HashMap::new();
        for (i, p) in scene.mesh.vertices.iter().enumerate() {
            grid.entry(cell(p)).or_default().push(i as u32);
        }
        Some(Judge {
            mesh,
            oriented,
            vertex_grid: grid,
            vertices: scene.mesh.vertices.clone(),
            table_z: scene.table_z_m,
            table_extent: scene.table_extent_m,
            samples: HashMap::new(),
        })
    }

    /// Winding number of the mesh about `w` along one ray: the mesh's faces are wound with their
    /// normals out of the material, so each exit through a face counts +1 and each entry -1;
    /// a point inside k overlapping closed parts (a handle sunk into a wall) counts k.
    fn winding_along(&self, w: Vector, dir: Vector) -> i32 {
        use parry3d_f64::query::{Ray, RayCast};
        let mut winding = 0;
        let mut from = w;
        // A ray leaves the scene after a few dozen faces at most; the bound only guards the loop.
        for _ in 0..256 {
            let Some(hit) =
                self.mesh
                    .cast_local_ray_and_get_normal(&Ray::new(from, dir), Real::MAX, false)
            else {
                break;
            };
            let t = self.mesh.triangle(hit.subshape);
            let face_normal = (t.b - t.a).cross(t.c - t.a);
            winding += if face_normal.dot(dir) > 0.0 { 1 } else { -1 };
            from += dir * (hit.time_of_impact + 1e-7);
        }
        winding
    }

    /// Whether `w` is inside the material, by the winding number along three fixed rays, two
    /// of which must agree. It confirms the pseudo-normal test, which trusts the one face or
    /// vertex nearest the point: a single face wound the wrong way (a handle's end cap, before
    /// `mesh::torus` was fixed) made points 2 cm above a mug's mouth "45 mm deep" (seeds 42074,
    /// 42173), and where two closed parts overlap (a handle sunk into a wall) the nearest face
    /// can belong to the part that does not hold the point.
    fn inside_by_rays(&self, w: Vector) -> bool {
        const DIRS: [[Real; 3]; 3] = [
            [0.267_261, 0.534_522, 0.801_784],
            [-std::f64::consts::FRAC_1_SQRT_2, 0.408_248, -0.577_350],
            [0.169_031, -0.845_154, -0.507_093],
        ];
        DIRS.iter()
            .filter(|d| self.winding_along(w, Vector::new(d[0], d[1], d[2])) > 0)
            .count()
            >= 2
    }

    /// Deepest penetration (metres) of the shape posed at `pose` into the scene: mesh vertices
    /// inside it, its surface samples inside the mesh, its samples below the table top.
    fn penetration(
        &mut self,
        key: (usize, usize),
        pose: &Iso3,
        shape: &dyn parry3d_f64::shape::Shape,
        radius: Real,
        check_mesh: bool,
    ) -> (Real, &'static str) {
        self.samples
            .entry(key)
            .or_insert_with(|| surface_samples(shape, 0.002));
        let samples = &self.samples[&key];
        let pp = to_pose(pose);
        let mut worst: Real = 0.0;
        // Below the table.
        let low = pose.translation.z - radius;
        if low < self.table_z {
            let e = self.table_extent;
            for s in samples.iter() {
                let w = pp * *s;
                if (e[0]..=e[1]).contains(&w.x) && (e[2]..=e[3]).contains(&w.y) {
                    worst = worst.max(self.table_z - w.z);
                }
            }
        }
        if !check_mesh {
            return (worst, "the table");
        }
        let table = worst;
        // Mesh vertices inside the shape.
        let c = Point::from(pose.translation.vector);
        let reach = radius + 1e-3;
        let lo = cell(&Point::new(c.x - reach, c.y - reach, c.z - reach));
        let hi = cell(&Point::new(c.x + reach, c.y + reach, c.z + reach));
        for ix in lo.0..=hi.0 {
            for iy in lo.1..=hi.1 {
                for iz in lo.2..=hi.2 {
                    let Some(list) = self.vertex_grid.get(&(ix, iy, iz)) else {
                        continue;
                    };
                    for &i in list {
                        let v = self.vertices[i as usize];
                        if (v - c).norm() > reach {
                            continue;
                        }
                        let q = Vector::new(v.x, v.y, v.z);
                        if shape.contains_point(&pp, q) {
                            // Depth of the vertex below the shape's surface.
                            let proj = shape.project_point(&pp, q, false);
                            worst = worst.max((proj.point - q).length());
                        }
                    }
                }
            }
        }
        // Surface samples inside the mesh (only when the shape's bounding sphere reaches the
        // mesh, and only with pseudo-normals to tell inside from outside).
        let cq = Vector::new(c.x, c.y, c.z);
        let cp = self.mesh.project_local_point(cq, true);
        let reaches = cp.is_inside || (cp.point - cq).length() <= radius;
        if reaches && self.oriented {
            for s in samples.iter() {
                let w = pp * *s;
                let proj = self.mesh.project_local_point(w, true);
                if proj.is_inside && self.inside_by_rays(w) {
                    // A point inside a closed mesh: its depth is the distance to the surface.
                    worst = worst.max((proj.point - w).length());
                }
            }
        }
        let into = if worst > table {
            "the mesh"
        } else {
            "the table"
        };
        (worst, into)
    }
}

/// The judged outcome of one plan against the true hole.
struct Verdict {
    crossing_offset_m: Option<Real>,
    max_penetration_m: Real,
    max_penetration_at: Option<String>,
    lift_into_handle: Option<bool>,
}

fn judge(planner: &Planner, scene: &Scene, judge: &mut Judge, p: &Plan) -> Verdict {
    let model = &*planner.model;
    let cm = &*planner.collision;
    let gt = &scene.objects[0].holes[0];
    let c = Vec3::from(gt.center_base);
    let axis = Vec3::from(gt.axis_base).normalize();
    let kin = crate::robot::fk::Kinematics::new(model, "base", &format!("{}_gripper", p.arm))
        .expect("the planned arm has a chain");
    let tool = gripper::tool_in_tip(
        model,
        &p.arm,
        p.gripper.opening_m,
        gripper::DEFAULT_TOOL_DISTANCE_M,
    )
    .expect("the planned arm has a gripper");
    let joint_index: Vec<usize> = kin
        .joint_names
        .iter()
        .map(|n| model.joint(n).expect("chain joints exist"))
        .collect();
    let q_full = crate::physics::resting_joints(model, &p.arm, p.gripper.opening_m);
    let tool_at = |q: &[Real]| (kin.tip_pose_unchecked(q) * tool).translation.vector;
    let pts = &p.trajectory.points;
    let seg = |name: &str| p.segments.iter().find(|s| s.name == name);
    // Where the finger's centre line (from 2 cm behind the tool point to the fingertip) crosses
    // the true hole plane at the end of the insertion.
    let beyond =
        gripper::finger_length_m(model, &p.arm).unwrap_or(0.1) - gripper::DEFAULT_TOOL_DISTANCE_M;
    let mut crossing = None;
    if let Some(s) = seg("insert") {
        let pose = kin.tip_pose_unchecked(&pts[s.last_point].positions) * tool;
        let z = pose.rotation * Vec3::z();
        let a = pose.translation.vector - z * 0.02;
        let b = pose.translation.vector + z * beyond;
        let (da, db) = ((a - c).dot(&axis), (b - c).dot(&axis));
        if da * db <= 0.0 && (da - db).abs() > 1e-12 {
            let t = da / (da - db);
            crossing = Some((a + (b - a) * t - c).norm());
        }
    }
    // Penetration over the approach and the insertion.
    let arm_links = model.links_below(joint_index[0]);
    let gripper_links = crate::physics::gripper_links(model, joint_index[0]);
    let shapes: Vec<(usize, usize, Iso3, parry3d_f64::shape::SharedShape, Real)> = arm_links
        .iter()
        .flat_map(|&l| {
            cm.link_shapes(l)
                .into_iter()
                .enumerate()
                .map(move |(k, (ls, sh, r))| (l, k, ls, sh, r))
        })
        .collect();
    let target = &scene.objects[0];
    let tc = Vec3::from(target.bound_center_base);
    let mut worst: Real = 0.0;
    let mut worst_at: Option<String> = None;
    let last = seg("insert").map_or(pts.len() - 1, |s| s.last_point);
    for i in 0..last {
        let (a, b) = (&pts[i].positions, &pts[i + 1].positions);
        let span = a
            .iter()
            .zip(b)
            .map(|(x, y)| (x - y).abs())
            .fold(0.0, Real::max);
        let steps = ((span / 0.01).ceil() as usize).max(1);
        for k in 0..=steps {
            let t = k as Real / steps as Real;
            let mut q = q_full.clone();
            for (m, &j) in joint_index.iter().enumerate() {
                q[j] = a[m] + t * (b[m] - a[m]);
            }
            let poses = cm.link_poses(model, &q);
            for (l, k2, ls, sh, r) in &shapes {
                let pose = poses[*l] * ls;
                let near_target =
                    (pose.translation.vector - tc).norm() < r + target.bound_radius_m + 0.01;
                let check_mesh = gripper_links.contains(l) && near_target;
                let low = pose.translation.z - r < scene.table_z_m;
                if !check_mesh && !low {
                    continue;
                }
                let (depth, into) =
                    judge.penetration((*l, *k2), &pose, sh.as_ref(), *r, check_mesh);
                if depth > worst {
                    worst = depth;
                    let segment = p
                        .segments
                        .iter()
                        .find(|s| (s.first_point..s.last_point.max(s.first_point + 1)).contains(&i))
                        .map_or("?", |s| s.name);
                    // Where the shape is, against the true hole: along its axis and off it.
                    let off = pose.translation.vector - Vec3::from(gt.center_base);
                    let along_mm = off.dot(&axis) * 1e3;
                    let from_axis_mm = (off - axis * off.dot(&axis)).norm() * 1e3;
                    worst_at = Some(format!(
                        "{} into {into} during {segment} (point {i} + {t:.2}; the shape's \
                         centre {along_mm:.0} mm along the true axis, {from_axis_mm:.0} mm \
                         from it)",
                        model.links[*l].name
                    ));
                }
            }
        }
    }
    // The lift: across the axis by more than the half width, along it by less than the finger.
    let lift_into_handle = seg("lift").map(|s| {
        let a = tool_at(&pts[s.first_point].positions);
        let b = tool_at(&pts[s.last_point].positions);
        let d = b - a;
        let along = d.dot(&axis).abs();
        let across = (d - axis * d.dot(&axis)).norm();
        across > 0.5 * gt.width_m && along < beyond
    });
    Verdict {
        crossing_offset_m: crossing,
        max_penetration_m: worst,
        max_penetration_at: worst_at,
        lift_into_handle,
    }
}

/// Why a true hole is not in the population, decided from the truth alone; `None` when it is.
fn population_exclusion(scene: &Scene, planner: &Planner) -> Result<(), String> {
    let Some(gt) = scene.objects.first().and_then(|o| o.holes.first()) else {
        return Err("the target has no true hole".into());
    };
    let axis = Vec3::from(gt.axis_base).normalize();
    let c = Point::from(Vec3::from(gt.center_base));
    let from_horizontal = axis.z.abs().min(1.0).asin().to_degrees();
    if from_horizontal > 45.0 {
        return Err("axis more than 45 deg from horizontal".into());
    }
    if !(0.5..=0.9).contains(&c.x) || c.y.abs() > 0.4 {
        return Err("centre outside x 0.5-0.9 m, |y| <= 0.4 m".into());
    }
    // The narrowest passable cross-section of either arm (one open finger), grown by 5 mm a
    // side, at normal incidence: its diagonal within the hole's width (a disc).
    let narrowest = ["left", "right"]
        .iter()
        .filter_map(|arm| {
            let open = gripper::max_opening_m(&planner.model, arm).ok()?;
            let cs = gripper::cross_section(&planner.model, arm, open).ok()?;
            Some((cs.width_m + 0.01).hypot(cs.length_m + 0.01))
        })
        .fold(Real::MAX, Real::min);
    if narrowest > gt.width_m {
        return Err("narrower than one finger's cross-section + 5 mm a side".into());
    }
    // Seen: within the depth camera's range (the Kinect model's 0.8-4 m of depth).
    let kinect = crate::synth::kinect::KinectModel::default();
    let depth = (scene.camera().inverse() * c).z;
    if depth < kinect.min_range_m + 0.02 || depth > kinect.max_range_m {
        return Err("outside the depth camera's range".into());
    }
    // Seen whole: the opening's rim (its true outline, else the disc of its width) projects
    // inside the picture; a hole cut by the picture's edge is not seen through.
    let camera_from_base = scene.camera().inverse();
    let rim: Vec<Point> = match &gt.outline_base {
        o if o.len() >= 3 => o.iter().map(|p| Point::from(*p)).collect(),
        _ => {
            let e1 = crate::geometry::any_perpendicular(&axis);
            let e2 = axis.cross(&e1);
            (0..32)
                .map(|k| {
                    let a = k as Real / 32.0 * std::f64::consts::TAU;
                    c + (e1 * a.cos() + e2 * a.sin()) * (0.5 * gt.width_m)
                })
                .collect()
        }
    };
    let k = &kinect.intrinsics;
    let in_picture = |p: &Point| {
        let q = camera_from_base * p;
        let (u, v) = (k.fx * q.x / q.z + k.cx, k.fy * q.y / q.z + k.cy);
        q.z > 0.0
            && (0.0..kinect.width as Real).contains(&u)
            && (0.0..kinect.height as Real).contains(&v)
    };
    if !rim.iter().all(in_picture) {
        return Err("opening cut by the picture's edge".into());
    }
    let target = scene.target();
    let cam = Point::from(scene.camera().translation.vector);
    let seen = crate::eval::disc_visibility(
        |o, d, t| {
            use crate::synth::kinect::RayTarget;
            target.cast(o, d, 1e-6, t).is_some()
        },
        &cam,
        &c,
        &axis,
        0.5 * gt.width_m,
        0.01,
    );
    if seen < 0.5 {
        return Err("not seen through".into());
    }
    Ok(())
}

/// How many points of `cloud` (camera frame) lie on rays that cross the disc of half `gt`'s
/// width around its centre and end behind the rim: more than half the rim's depth (1 cm where
/// it is not known) plus 5 mm past the hole's plane.
fn through_view_px(cloud: &PointCloud, base_from_camera: &Iso3, gt: &GtHole) -> usize {
    let c = base_from_camera.inverse_transform_point(&Point::from(gt.center_base));
    let n = base_from_camera
        .inverse_transform_vector(&Vec3::from(gt.axis_base))
        .normalize();
    let behind_m = 0.5 * gt.rim_depth_m.unwrap_or(0.02) + 0.005;
    let r = 0.5 * gt.width_m;
    cloud
        .points
        .iter()
        .filter(|p| {
            if !crate::perception::cloud::is_finite(p) {
                return false;
            }
            let q = Vec3::new(p[0] as Real, p[1] as Real, p[2] as Real);
            let range = q.norm();
            let ray = q / range;
            let cos = n.dot(&ray);
            if cos.abs() < 1e-9 {
                return false;
            }
            // Distance along the ray to the plane, the crossing point, and how far behind the
            // plane the measured point is (along the normal).
            let t = n.dot(&c.coords) / cos;
            t > 0.0 && (ray * t - c.coords).norm() <= r && (range - t) * cos.abs() > behind_m
        })
        .count()
}

/// See [`InsertionRow::clear_past_object`]: the target is the part of the scene's mesh inside
/// its bounding sphere and above its lowest point (the surface it stands on is not the target).
fn clear_past_object(scene: &Scene, gt: &GtHole) -> Real {
    use crate::synth::kinect::RayTarget;
    let object = &scene.objects[0];
    let centre = Point::from(Vec3::from(object.bound_center_base));
    let radius_m = object.bound_radius_m;
    let bottom_z_m = object.base_from_object[2];
    let target = scene.target();
    let cam = Point::from(scene.camera().translation.vector);
    let of_target = |o: &Point, d: &Vec3, t_max: Real| {
        let mut t_min = 1e-6;
        // Every surface along the ray up to `t_max`, nearest first.
        while let Some((t, _)) = target.cast(o, d, t_min, t_max) {
            let q = o + d * t;
            if (q - centre).norm() <= radius_m && q.z > bottom_z_m + 0.003 {
                return true;
            }
            t_min = t + 1e-6;
        }
        false
    };
    crate::eval::disc_visibility(
        of_target,
        &cam,
        &Point::from(Vec3::from(gt.center_base)),
        &Vec3::from(gt.axis_base).normalize(),
        0.5 * gt.width_m,
        2.0 * radius_m,
    )
}

/// A plan judged against the truth.
struct Judged {
    /// Through the true opening, not penetrating, and the lift (when there is one) into the
    /// handle.
    ok: bool,
    /// The finger's line crosses the true opening.
    through: bool,
    verdict: Verdict,
}

fn judged(planner: &Planner, scene: &Scene, p: &Plan) -> Option<Judged> {
    let gt = &scene.objects[0].holes[0];
    let mut j = Judge::new(scene)?;
    let verdict = judge(planner, scene, &mut j, p);
    let through = verdict
        .crossing_offset_m
        .is_some_and(|x| x <= 0.5 * gt.width_m);
    let ok = through
        && verdict.max_penetration_m <= MAX_PENETRATION_M
        && verdict.lift_into_handle != Some(false);
    Some(Judged {
        ok,
        through,
        verdict,
    })
}

/// The planning goal of a true hole: its centre, axis, width, length and the bar's true depth
/// (the planner's default where the truth has none: the scanned meshes).
fn true_goal(gt: &crate::synth::scene::GtHole) -> Goal {
    Goal {
        id: 0,
        reaching_point: gt.center_base,
        normal: gt.axis_base,
        long_axis: gt.long_axis_base,
        width_m: gt.width_m,
        length_m: gt.length_m,
        depth_m: gt.rim_depth_m,
        outline_m: gt.outline_base.clone(),
    }
}

/// A scene's row before anything is planned: what the object and its hole are, and whether
/// the hole is in the population.
fn new_row(seed: u64, scene: &Scene, planner: &Planner) -> InsertionRow {
    let target = &scene.objects[0];
    let gt = target.holes.first();
    let axis_from_horizontal_deg = gt.map_or(Real::NAN, |g| {
        Vec3::from(g.axis_base)
            .normalize()
            .z
            .abs()
            .min(1.0)
            .asin()
            .to_degrees()
    });
    InsertionRow {
        seed,
        kind: format!("{:?}", target.kind).to_lowercase(),
        raised: scene.support_box.is_some(),
        floor: scene.floor_z_m.is_some(),
        true_width_mm: gt.map_or(Real::NAN, |g| g.width_m * 1e3),
        axis_from_horizontal_deg,
        view_from_axis_deg: gt.map_or(Real::NAN, |g| {
            let ray = Vec3::from(g.center_base) - scene.camera().translation.vector;
            let a = crate::geometry::angle_between(&ray, &Vec3::from(g.axis_base)).to_degrees();
            a.min(180.0 - a)
        }),
        ineligible: population_exclusion(scene, planner).err(),
        through_view_px: None,
        clear_past_object: None,
        planned: false,
        failure: None,
        failure_message: None,
        arm: None,
        opening: None,
        tilt_deg: None,
        crossing_offset_mm: None,
        through_hole: false,
        max_penetration_mm: None,
        max_penetration_at: None,
        lift_into_handle: None,
        success: false,
        upper_bound_success: None,
        upper_bound_failure: None,
        physics: None,
        cage: None,
        perception_ms: 0.0,
        plan_ms: 0.0,
    }
}

/// Runs the benchmark over `count` scenes from `first_seed`.
pub fn evaluate(count: usize, first_seed: u64, opts: &PlanOptions) -> Vec<InsertionRow> {
    evaluate_explained(count, first_seed, opts, None, None).expect("no pictures are written")
}

/// [`evaluate`], and for every hole of the population that the upper bound cannot reach, a
/// picture of why in `why_dir`: `SEED.why.ply` (base frame; the scene's cloud grey, every third
/// point, the true
/// opening green, every candidate line the search tried from its pre-insertion point to where
/// its insertion stops, coloured by what became of it: red unreachable, orange in collision at
/// the pre-insertion pose, magenta insertion blocked, purple lift blocked; and dark grey the
/// arm's links at the pre-insertion pose of each blocked line) and `SEED.why.json` (the
/// attempts with those lines and their numbers).
pub fn evaluate_explained(
    count: usize,
    first_seed: u64,
    opts: &PlanOptions,
    why_dir: Option<&std::path::Path>,
    physics: Option<&crate::physics::PhysicsOptions>,
) -> std::io::Result<Vec<InsertionRow>> {
    let planner = Planner::new(Arc::new(
        crate::robot::urdf::baxter().expect("the embedded Baxter loads"),
    ));
    let state = RobotState::baxter_untucked();
    let mut rows = Vec::new();
    let mut to_replay = Vec::new();
    for seed in first_seed..first_seed + count as u64 {
        crate::eval::scene_done();
        let scene = generate_insertion(seed);
        let mut row = new_row(seed, &scene, &planner);
        let gt = scene.objects[0].holes.first();
        let Some(gt) = gt.filter(|_| row.ineligible.is_none()) else {
            rows.push(row);
            continue;
        };
        // The upper bound: the exact hole and obstacles, a long budget.
        let goal = true_goal(gt);
        let ub_opts = PlanOptions {
            search_time_s: 5.0,
            record_lines: why_dir.is_some(),
            ..opts.clone()
        };
        let camera = scene.camera();
        let cloud = scene.render(seed);
        row.through_view_px = Some(through_view_px(&cloud, &camera, gt));
        row.clear_past_object = Some(clear_past_object(&scene, gt));
        match plan_goals(
            &planner,
            &[(goal, true_envs(&scene, &ub_opts))],
            &state,
            &ub_opts,
            None,
        ) {
            Ok(o) => {
                let v = judged(&planner, &scene, &o.plan);
                row.upper_bound_success = Some(v.as_ref().is_some_and(|v| v.ok));
                if let Some(Judged {
                    ok: false,
                    through,
                    verdict:
                        Verdict {
                            crossing_offset_m: cross,
                            max_penetration_m: pen,
                            lift_into_handle: lift,
                            ..
                        },
                }) = v
                {
                    row.upper_bound_failure = Some(format!(
                        "planned, but judged: {} (crossing {} mm from the centre, half width {:.1} mm), penetration {:.1} mm, lift into the handle {lift:?}",
                        if through {
                            "through"
                        } else {
                            "missing the hole"
                        },
                        cross.map_or("-".into(), |c| format!("{:.1}", c * 1e3)),
                        0.5 * gt.width_m * 1e3,
                        pen * 1e3
                    ));
                }
            }
            Err(e) => {
                if let Some(dir) = why_dir {
                    write_why(dir, seed, &cloud, &camera, gt, &e)?;
                }
                row.upper_bound_success = Some(false);
                row.upper_bound_failure = Some(format!(
                    "{:?}: {}",
                    e.code,
                    e.attempts
                        .iter()
                        .map(|a| format!("{}: {}", a.arm, a.message))
                        .collect::<Vec<_>>()
                        .join(" | ")
                ));
            }
        }
        let t = Instant::now();
        let det = detect(
            &cloud,
            &DetectOptions::default(),
            &Viewpoint::from_camera(camera),
        );
        row.perception_ms = t.elapsed().as_secs_f64() * 1e3;
        let det = match det {
            Ok(d) => d,
            Err(e) => {
                row.failure_message = Some(e.to_string());
                rows.push(row);
                continue;
            }
        };
        let t = Instant::now();
        let input = crate::pipeline::PlanInput {
            detection: &det,
            cloud: &cloud,
            base_from_camera: camera,
            state: &state,
        };
        let result = plan(&planner, &input, opts, None);
        row.plan_ms = t.elapsed().as_secs_f64() * 1e3;
        match result {
            Err(e) => {
                row.failure = Some(e.code);
                row.failure_message = Some(
                    e.attempts
                        .iter()
                        .map(|a| format!("{}: {}", a.arm, a.message))
                        .collect::<Vec<_>>()
                        .join(" | "),
                );
            }
            Ok(o) => {
                row.planned = true;
                row.arm = Some(o.plan.arm.clone());
                row.opening = Some(format!("{:?}", o.plan.gripper.inserted).to_lowercase());
                row.tilt_deg = Some(o.plan.hole.tilt_deg);
                let Some(j) = judged(&planner, &scene, &o.plan) else {
                    row.failure_message = Some("scene mesh could not be judged".into());
                    rows.push(row);
                    continue;
                };
                row.crossing_offset_mm = j.verdict.crossing_offset_m.map(|x| x * 1e3);
                row.through_hole = j.through;
                row.max_penetration_mm = Some(j.verdict.max_penetration_m * 1e3);
                row.max_penetration_at = j.verdict.max_penetration_at;
                row.lift_into_handle = j.verdict.lift_into_handle;
                row.success = j.ok;
                row.cage = o.plan.grasp.certificate.clone();
                if physics.is_some() {
                    to_replay.push((rows.len(), seed, o.plan));
                }
            }
        }
        rows.push(row);
    }
    if let Some(p) = physics {
        for (k, outcome) in replay_all(&planner, &to_replay, p) {
            rows[k].physics = outcome;
        }
    }
    Ok(rows)
}

/// Replays each `(row, seed, plan)` in physics on its seed's scene, on every core (after the
/// planning, so that the replays take no time from the planner's search budget; each replay
/// is single-threaded and deterministic for its seed). Returns each row's outcome.
fn replay_all(
    planner: &Planner,
    jobs: &[(usize, u64, crate::planning::plan::Plan)],
    opts: &crate::physics::PhysicsOptions,
) -> Vec<(usize, Option<crate::physics::HookOutcome>)> {
    let next = std::sync::atomic::AtomicUsize::new(0);
    let workers = std::thread::available_parallelism()
        .map_or(2, |n| n.get())
        .min(jobs.len().max(1));
    let mut out: Vec<(usize, Option<crate::physics::HookOutcome>)> = std::thread::scope(|s| {
        let handles: Vec<_> = (0..workers)
            .map(|_| {
                s.spawn(|| {
                    let mut done = Vec::new();
                    loop {
                        let i = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                        let Some((k, seed, plan)) = jobs.get(i) else {
                            break;
                        };
                        // Generated again from its seed (deterministic) rather than every
                        // scene's mesh kept through the planning loop for the replays.
                        let scene = generate_insertion(*seed);
                        done.push((
                            *k,
                            crate::physics::replay_hook(planner, &scene, plan, opts).ok(),
                        ));
                    }
                    done
                })
            })
            .collect();
        handles
            .into_iter()
            .flat_map(|h| h.join().unwrap_or_else(|e| std::panic::resume_unwind(e)))
            .collect()
    });
    out.sort_by_key(|(k, _)| *k);
    out
}

/// The picture of why the upper bound found no insertion (see [`evaluate_explained`]).
fn write_why(
    dir: &std::path::Path,
    seed: u64,
    cloud: &crate::perception::cloud::PointCloud,
    base_from_camera: &Iso3,
    gt: &crate::synth::scene::GtHole,
    failure: &crate::planning::plan::PlanFailure,
) -> std::io::Result<()> {
    use crate::planning::plan::LineOutcome;
    std::fs::create_dir_all(dir)?;
    let mut pts: Vec<([f64; 3], [u8; 3])> = cloud
        .points
        .iter()
        .filter(|p| crate::perception::cloud::is_finite(p))
        .step_by(3)
        .map(|p| {
            let q = base_from_camera * Point::new(p[0] as Real, p[1] as Real, p[2] as Real);
            ([q.x, q.y, q.z], [170, 170, 170])
        })
        .collect();
    let mut segment = |a: [Real; 3], b: [Real; 3], colour: [u8; 3], step_m: Real| {
        let (a, b) = (Vec3::from(a), Vec3::from(b));
        let k = ((b - a).norm() / step_m).ceil().max(1.0) as usize;
        for i in 0..=k {
            let p = a + (b - a) * (i as Real / k as Real);
            pts.push(([p.x, p.y, p.z], colour));
        }
    };
    // The true opening: its ellipse and its axis, 4 cm either side.
    let (c, n, long) = (
        Vec3::from(gt.center_base),
        Vec3::from(gt.axis_base).normalize(),
        Vec3::from(gt.long_axis_base).normalize(),
    );
    let short = n.cross(&long);
    let rim =
        |t: Real| c + long * (0.5 * gt.length_m * t.cos()) + short * (0.5 * gt.width_m * t.sin());
    for i in 0..72 {
        let (t0, t1) = (
            i as Real * 5f64.to_radians(),
            (i + 1) as Real * 5f64.to_radians(),
        );
        segment(rim(t0).into(), rim(t1).into(), [0, 190, 0], 0.002);
    }
    segment(
        (c - n * 0.04).into(),
        (c + n * 0.04).into(),
        [0, 190, 0],
        0.002,
    );
    for a in &failure.attempts {
        for l in &a.lines {
            let colour = match l.outcome {
                LineOutcome::Unreachable => [220, 40, 40],
                LineOutcome::InCollision => [240, 150, 0],
                LineOutcome::InsertionBlocked => [200, 0, 200],
                LineOutcome::LiftBlocked => [120, 0, 200],
                LineOutcome::Planned => [0, 90, 255],
                LineOutcome::PlannedLiftDroops => [0, 170, 200],
            };
            segment(l.pre_insertion_base, l.insertion_end_base, colour, 0.005);
            for w in l.arm_base.windows(2) {
                segment(w[0], w[1], [60, 60, 60], 0.01);
            }
        }
    }
    std::fs::write(
        dir.join(format!("{seed}.why.ply")),
        crate::perception::io::ply::write_colored_ply(&pts),
    )?;
    let json = serde_json::json!({
        "seed": seed,
        "code": failure.code,
        "message": failure.message,
        "attempts": failure.attempts,
    });
    std::fs::write(
        dir.join(format!("{seed}.why.json")),
        serde_json::to_string_pretty(&json).map_err(std::io::Error::other)?,
    )
}

/// The population's failures counted by what went wrong, one list item each.
fn failure_counts(pop: &[&InsertionRow]) -> String {
    let mut codes: std::collections::BTreeMap<String, usize> = Default::default();
    for r in pop {
        if r.success {
            continue;
        }
        let c = if let Some(c) = r.failure {
            format!("{c:?}")
        } else if !r.planned {
            "perception error".into()
        } else if !r.through_hole {
            "planned but missing the true hole".into()
        } else if r.lift_into_handle == Some(false) {
            "planned but the lift slides out".into()
        } else {
            "planned but penetrating > 1 mm".into()
        };
        *codes.entry(c).or_default() += 1;
    }
    let mut out = "\nFailures:\n".to_string();
    for (c, k) in codes {
        out += &format!("- {c}: {k}\n");
    }
    out
}

/// The markdown summary: success over the population, by kind and by on the table / raised
/// and floor / no floor, the upper bound, the failure codes, and who is not in the population.
pub fn markdown(rows: &[InsertionRow]) -> String {
    let pop: Vec<&InsertionRow> = rows.iter().filter(|r| r.ineligible.is_none()).collect();
    let mut out = group_table(rows, &pop);
    out += &failure_counts(&pop);
    out += &population_notes(rows, &pop);
    out
}

/// The table of success per group (kind, on the table or raised, floor, what the opening
/// shows), with the physics columns when the rows were replayed.
fn group_table(rows: &[InsertionRow], pop: &[&InsertionRow]) -> String {
    let pct = |a: usize, b: usize| {
        if b == 0 {
            0.0
        } else {
            100.0 * a as Real / b as Real
        }
    };
    let physics = pop.iter().any(|r| r.physics.is_some());
    let mut out = format!(
        "Insertion benchmark: {} scenes (seeds {}..), {} true holes in the population.\n\n| group | holes | success | upper bound (exact hole) | planned | penetrating > 1 mm |{}\n|---|---:|---:|---:|---:|---:|{}\n",
        rows.len(),
        rows.first().map_or(0, |r| r.seed),
        pop.len(),
        if physics {
            " hooked in physics, of the successful | held through the shake, of the successful | one-finger cage plans: linked (certificate) | of them caged in physics |"
        } else {
            ""
        },
        if physics { "---:|---:|---:|---:|" } else { "" },
    );
    let line = |name: &str, f: &dyn Fn(&InsertionRow) -> bool| -> String {
        let g: Vec<&&InsertionRow> = pop.iter().filter(|r| f(r)).collect();
        let n = g.len();
        let ok = g.iter().filter(|r| r.success).count();
        let ub = g
            .iter()
            .filter(|r| r.upper_bound_success == Some(true))
            .count();
        let planned = g.iter().filter(|r| r.planned).count();
        let bad = g
            .iter()
            .filter(|r| {
                r.planned
                    && r.max_penetration_mm
                        .is_some_and(|p| p > MAX_PENETRATION_M * 1e3)
            })
            .count();
        let hooked = if physics {
            let verified: Vec<_> = g.iter().filter(|r| r.success).collect();
            let h = verified
                .iter()
                .filter(|r| r.physics.as_ref().is_some_and(|p| p.hooked))
                .count();
            let shaken = verified
                .iter()
                .filter(|r| {
                    r.physics
                        .as_ref()
                        .is_some_and(|p| p.hooked && p.held_after_shake)
                })
                .count();
            // The cage plans among the verified ones: their certificates and their physics.
            let cages: Vec<_> = verified.iter().filter(|r| r.cage.is_some()).collect();
            let linked = cages
                .iter()
                .filter(|r| r.cage.as_ref().is_some_and(|c| c.linking_number.abs() == 1))
                .count();
            let caged = cages
                .iter()
                .filter(|r| r.physics.as_ref().is_some_and(|p| p.caged == Some(true)))
                .count();
            format!(
                " {h} of {} ({:.1} %) | {shaken} ({:.1} %) | {linked} of {} | {caged} of {} ({:.1} %) |",
                verified.len(),
                pct(h, verified.len()),
                pct(shaken, verified.len()),
                cages.len(),
                cages.len(),
                pct(caged, cages.len())
            )
        } else {
            String::new()
        };
        format!(
            "| {name} | {n} | {ok} ({:.1} %) | {ub} ({:.1} %) | {planned} | {bad} |{hooked}\n",
            pct(ok, n),
            pct(ub, n)
        )
    };
    out += &line("**all**", &|_| true);
    for k in ["ring", "mug", "ycbmug", "ycbpitcher"] {
        out += &line(k, &|r| r.kind == k);
    }
    out += &line("on the table", &|r| !r.raised);
    out += &line("raised on a box", &|r| r.raised);
    out += &line("no floor seen", &|r| !r.floor);
    out += &line("floor seen beyond the table", &|r| r.floor);
    out += &line("opening seen clear past the object (truth)", &|r| {
        r.clear_past_object.is_some_and(|f| f >= 0.5)
    });
    out += &line("the object's own body behind the opening", &|r| {
        r.clear_past_object.is_some_and(|f| f < 0.5)
    });
    out
}

/// What follows the table: the upper bound's failures, who is not in the population and why,
/// the holes seen edge-on or blind to the sensor, and the medians.
fn population_notes(rows: &[InsertionRow], pop: &[&InsertionRow]) -> String {
    let mut out = String::new();
    let ub_fail: Vec<String> = pop
        .iter()
        .filter(|r| r.upper_bound_success == Some(false))
        .map(|r| {
            format!(
                "{} ({}, {})",
                r.seed,
                r.kind,
                r.upper_bound_failure
                    .as_deref()
                    .unwrap_or_default()
                    .split(':')
                    .next()
                    .unwrap_or_default()
            )
        })
        .collect();
    out += &format!(
        "\nUpper bound failures (no searched direction reaches the exact hole): {}\n",
        if ub_fail.is_empty() {
            "none".to_string()
        } else {
            ub_fail.join(", ")
        }
    );
    let mut why: std::collections::BTreeMap<String, usize> = Default::default();
    for r in rows.iter().filter_map(|r| r.ineligible.as_ref()) {
        *why.entry(r.clone()).or_default() += 1;
    }
    out += "\nNot in the population (decided from the truth):\n";
    for (w, k) in why {
        out += &format!("- {w}: {k}\n");
    }
    let med = |mut v: Vec<Real>| -> Real {
        if v.is_empty() {
            return Real::NAN;
        }
        v.sort_by(Real::total_cmp);
        v[v.len() / 2]
    };
    let failed: Vec<&&InsertionRow> = pop.iter().filter(|r| !r.success).collect();
    let oblique = failed
        .iter()
        .filter(|r| r.view_from_axis_deg > 75.0)
        .count();
    let oblique_pop = pop.iter().filter(|r| r.view_from_axis_deg > 75.0).count();
    out += &format!(
        "\nSeen within 15 degrees of edge-on (the axis more than 75 degrees from the camera's ray, where the detector's tilt limit refuses a loop): {oblique_pop} of the population's holes, {oblique} of its {} failures.\n",
        failed.len()
    );
    // What the sensor itself sees through the opening (truth and the Kinect model only).
    let min_px = DetectOptions::default().hole.min_interior_pixels;
    let blind = |r: &&&InsertionRow| r.through_view_px.is_some_and(|n| n < min_px);
    let blind_pop = pop.iter().filter(blind).count();
    let blind_failed: Vec<String> = failed
        .iter()
        .filter(|r| blind(r))
        .map(|r| {
            format!(
                "{} ({}, {} px, {:.0} deg)",
                r.seed,
                r.failure.map_or("planned".into(), |c| format!("{c:?}")),
                r.through_view_px.unwrap_or(0),
                r.view_from_axis_deg
            )
        })
        .collect();
    out += &format!(
        "\nThe depth camera measures a surface through the true opening at fewer than {min_px} pixels (the detector's least interior; the projector's shadow and the bar's own depth close a steeply seen opening; a count that includes the object's own far side, so these are surely closed to the sensor): {blind_pop} of the population's holes, {} of its {} failures{}.\n",
        blind_failed.len(),
        failed.len(),
        if blind_failed.is_empty() {
            String::new()
        } else {
            format!(": {}", blind_failed.join(", "))
        }
    );
    let tilted = pop
        .iter()
        .filter(|r| r.success && r.tilt_deg.is_some_and(|t| t > 0.0))
        .count();
    out += &format!(
        "\nSuccessful plans entering tilted from the axis: {tilted}. Median crossing offset from the true centre {:.1} mm; median perception {:.1} ms, planning {:.1} ms per scene.\n",
        med(pop.iter().filter_map(|r| r.crossing_offset_mm).collect()),
        med(pop.iter().map(|r| r.perception_ms).collect()),
        med(pop
            .iter()
            .filter(|r| r.planned)
            .map(|r| r.plan_ms)
            .collect())
    );
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::synth::mesh;

    /// A scene of one 10 cm cube centred at (0.8, 0, -0.1) over the default table.
    fn cube_scene() -> Scene {
        let m = mesh::cuboid(0.1, 0.1, 0.1).transformed(&Iso3::translation(0.8, 0.0, -0.15));
        Scene {
            seed: 0,
            base_from_camera: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0],
            table_z_m: -0.15,
            table_extent_m: [0.3, 1.6, -0.8, 0.8],
            objects: vec![],
            floor_z_m: None,
            support_box: None,
            mesh: m,
        }
    }

    #[test]
    fn a_ring_standing_low_on_the_table_gets_a_tilted_plan_through_its_opening() {
        // Centre 5 cm above the table, facing the robot: along the axis the wrist would sit in
        // the table, so the plan enters tilted; it passes the checker, and the finger's line
        // crosses the true opening without penetrating the ring.
        let scene =
            crate::synth::scene::standing_ring_scene(0.7, 0.1, 0.04, 0.008, [-1.0, 0.0], None);
        let gt = &scene.objects[0].holes[0];
        assert!((gt.center_base[2] - scene.table_z_m - 0.049).abs() < 0.002);
        let planner = Planner::new(Arc::new(crate::robot::urdf::baxter().unwrap()));
        let opts = PlanOptions::default();
        let goal = true_goal(gt);
        let o = plan_goals(
            &planner,
            &[(goal, true_envs(&scene, &opts))],
            &RobotState::baxter_untucked(),
            &opts,
            None,
        )
        .unwrap();
        assert!(o.plan.check.passed);
        assert!(o.plan.hole.tilt_deg > 0.0, "{:?}", o.plan.hole);
        assert_judged_ok(&judged(&planner, &scene, &o.plan).unwrap(), gt.width_m);
    }

    /// Through the true opening (of `width_m`), not penetrating, and the lift into the handle.
    fn assert_judged_ok(j: &Judged, width_m: Real) {
        let v = &j.verdict;
        assert!(
            j.through,
            "crossing {:?}, width {width_m}",
            v.crossing_offset_m
        );
        assert!(
            v.max_penetration_m <= MAX_PENETRATION_M,
            "penetration {} ({:?})",
            v.max_penetration_m,
            v.max_penetration_at
        );
        assert_ne!(v.lift_into_handle, Some(false));
        assert!(j.ok);
    }

    /// Plans the perceived scene with the default options and judges the plan.
    fn perceived_and_judged(scene: &Scene, seed: u64) -> (Plan, Judged) {
        let camera = scene.camera();
        let cloud = scene.render(seed);
        let det = detect(
            &cloud,
            &DetectOptions::default(),
            &Viewpoint::from_camera(camera),
        )
        .unwrap();
        planned_and_judged(scene, &cloud, &det)
    }

    /// Plans a detection of the scene's cloud with the default options (a long budget: a
    /// debug build searches slower than the benchmark's release build) and judges the plan.
    fn planned_and_judged(
        scene: &Scene,
        cloud: &PointCloud,
        det: &crate::perception::detect::Detection,
    ) -> (Plan, Judged) {
        let planner = Planner::new(Arc::new(crate::robot::urdf::baxter().unwrap()));
        let state = RobotState::baxter_untucked();
        let input = crate::pipeline::PlanInput {
            detection: det,
            cloud,
            base_from_camera: scene.camera(),
            state: &state,
        };
        let opts = PlanOptions {
            search_time_s: 5.0,
            ..PlanOptions::default()
        };
        let o = plan(&planner, &input, &opts, None).unwrap();
        let j = judged(&planner, scene, &o.plan).unwrap();
        (o.plan, j)
    }

    #[test]
    fn an_approach_keeps_clear_of_a_rim_the_camera_is_too_near_to_measure() {
        // Benchmark seed 44090: a 92 mm ring leaning on the table, whose upper part is nearer
        // than the depth camera's 0.8 m least range and so missing from the cloud. The
        // approach once swept the fingertip 4.8 mm into that part; the rim carried around the
        // whole contour keeps it out.
        let scene = generate_insertion(44090);
        let (plan, j) = perceived_and_judged(&scene, 44090);
        assert!(plan.check.passed);
        let v = &j.verdict;
        assert!(
            v.max_penetration_m <= MAX_PENETRATION_M,
            "penetration {} ({:?})",
            v.max_penetration_m,
            v.max_penetration_at
        );
        assert!(j.ok, "crossing {:?}", v.crossing_offset_m);
    }

    /// Detects the benchmark scene `seed` and asserts that the detected hole nearest the
    /// target's true hole lies within `max_off_m` of its centre and `width_tol_m` of its width,
    /// and that the plan from the detection passes the checker and the judge. Returns the
    /// detection.
    fn assert_found_and_planned(
        seed: u64,
        max_off_m: Real,
        width_tol_m: Real,
    ) -> crate::perception::detect::Detection {
        let scene = generate_insertion(seed);
        let cloud = scene.render(seed);
        let det = detect(
            &cloud,
            &DetectOptions::default(),
            &Viewpoint::from_camera(scene.camera()),
        )
        .unwrap();
        let gt = &scene.objects[0].holes[0];
        let (width_m, off_m) = det
            .holes
            .iter()
            .map(|h| {
                let c = Vec3::from(h.base.as_ref().unwrap().reaching_point_pole);
                (h.width_m, (c - Vec3::from(gt.center_base)).norm())
            })
            .min_by(|a, b| a.1.total_cmp(&b.1))
            .expect("a hole");
        assert!(off_m < max_off_m, "centre {off_m} m off");
        assert!(
            (width_m - gt.width_m).abs() < width_tol_m,
            "{width_m} against {}",
            gt.width_m
        );
        let (plan, j) = planned_and_judged(&scene, &cloud, &det);
        assert!(plan.check.passed);
        assert_judged_ok(&j, gt.width_m);
        det
    }

    #[test]
    fn a_finger_left_outside_keeps_clear_of_the_rim_of_the_opening_split_off() {
        // Benchmark seed 45167: a 103 mm ring raised on a box, its top nearer than the depth
        // camera's least range. The near-range fill draws a false divider across its opening,
        // which is found as two holes; planning the lower one, the finger left outside met
        // the top of the ring (6.6 mm deep), which lies on the upper hole's contour only.
        let scene = generate_insertion(45167);
        let (plan, j) = perceived_and_judged(&scene, 45167);
        assert!(plan.check.passed);
        assert_judged_ok(&j, scene.objects[0].holes[0].width_m);
    }

    #[test]
    fn a_hole_cut_by_the_pictures_edge_is_not_in_the_population() {
        // Benchmark seed 41160: a 119 mm ring raised on a box, whose opening's top runs 13
        // pixels above the picture's top edge (the detector never sees its loop close). Seed
        // 41093's raised mug handle lies wholly in the picture.
        let planner = Planner::new(Arc::new(crate::robot::urdf::baxter().unwrap()));
        let cut = population_exclusion(&generate_insertion(41160), &planner);
        assert_eq!(cut, Err("opening cut by the picture's edge".to_string()));
        assert_eq!(
            population_exclusion(&generate_insertion(41093), &planner),
            Ok(())
        );
    }

    #[test]
    fn a_handle_seen_through_in_part_is_measured_to_its_whole_opening() {
        // Benchmark seed 41093: a raised mug's 41 mm handle seen 59 degrees off its axis. The
        // camera sees through the lower part of its opening only (the projector's shadow of
        // the bar on the body, bridged, closes the rest): that loop alone was a 21 mm hole
        // 3 cm too low, refused as too narrow. The handle's bar and the body enclose the whole
        // opening on the handle's plane.
        let det = assert_found_and_planned(41093, 0.008, 0.004);
        // Each part of the opening seen through gave the same whole: one hole is kept.
        assert_eq!(det.holes.len(), 1);
        assert!(
            det.candidates
                .iter()
                .any(|c| c.reason == crate::perception::holes::RejectReason::SameOpening)
        );
    }

    #[test]
    fn a_raised_mug_whose_handle_pulls_the_body_fit_off_is_measured_on_its_own_body() {
        // Benchmark seed 44022: a raised mug's 40 mm handle seen 41 degrees off its axis, the
        // inside of the mug seen over its rim. The far part of the handle pulled the
        // least-squares circle of the body 23 mm toward the handle, the band's axis then gave
        // a body axis 63 degrees off the true one, and the opening was measured 31 mm wide: too
        // narrow for any finger. The consensus circle holds the mug's wall.
        assert_found_and_planned(44022, 0.006, 0.003);
    }

    #[test]
    fn a_mug_wall_in_front_of_its_handles_opening_does_not_close_it() {
        // Benchmark seed 43032: a raised mug's 44 mm handle seen 44 degrees off its axis. The
        // handle and the body enclose the whole opening, but the mug's own wall, nearer than
        // the handle's plane, hides half of it (57 of the 110 pixels through it), which once
        // counted as something in front and refused the whole opening (0.48 seen through):
        // the 24 mm seen part was too narrow for a finger. Now 42 mm, its centre 9.5 mm off.
        assert_found_and_planned(43032, 0.012, 0.005);
    }

    #[test]
    fn a_handle_seen_steeply_with_nothing_inside_its_loop_is_found_by_its_whole_opening() {
        // Benchmark seed 46155: a 44 mm mug handle seen 72 degrees off its axis with the mug's
        // own body behind it. Every loop round it is a fold with no pixel inside; the handle's
        // bar and the body enclose its opening, through which the camera sees the body.
        assert_found_and_planned(46155, 0.01, 0.005);
    }

    #[test]
    fn a_handle_seen_steeply_shows_its_own_mug_through_its_opening() {
        // Benchmark seeds 45133 and 45036: mug handles seen 48 and 81 degrees off their axis.
        // Through the first the camera sees past the mug (0.98 of the disc's rays meet none of
        // it); through the second, the mug's own body (0.02).
        let clear = |seed| {
            let scene = generate_insertion(seed);
            assert_eq!(scene.objects[0].kind, crate::synth::scene::ObjectKind::Mug);
            clear_past_object(&scene, &scene.objects[0].holes[0])
        };
        let open = clear(45133);
        let body = clear(45036);
        assert!(open > 0.9, "{open}");
        assert!(body < 0.1, "{body}");
    }

    #[test]
    fn a_ring_on_a_box_is_perceived_apart_from_the_box_and_planned_through_its_opening() {
        // A 9 cm ring on a 12 cm box: the box top seen through the ring is one cluster with
        // it unless the raised support is taken out; with it taken out the hole is found at
        // its true size and place, and the plan from perception goes through the true opening.
        let scene = crate::synth::scene::standing_ring_scene(
            0.8,
            -0.1,
            0.045,
            0.007,
            [-1.0, 0.3],
            Some(0.12),
        );
        let gt = &scene.objects[0].holes[0];
        let camera = scene.camera();
        let cloud = scene.render(7);
        let view = Viewpoint::from_camera(camera);
        let det = detect(&cloud, &DetectOptions::default(), &view).unwrap();
        assert_eq!(det.supports.len(), 1, "{:?}", det.supports);
        assert!((det.supports[0].height_m - 0.12).abs() < 0.005);
        let near_truth = |h: &crate::perception::holes::Hole| {
            let c = Vec3::from(h.base.as_ref().unwrap().reaching_point_pole);
            (c - Vec3::from(gt.center_base)).norm() < 0.006
                && (h.width_m - gt.width_m).abs() < 0.006
        };
        assert!(
            det.holes.iter().any(near_truth),
            "{:?} vs {gt:?}",
            det.holes
        );
        let without = DetectOptions {
            support: crate::perception::support::SupportOptions {
                enabled: false,
                ..Default::default()
            },
            ..Default::default()
        };
        let det_without = detect(&cloud, &without, &view).unwrap();
        assert!(!det_without.holes.iter().any(near_truth));

        let (plan, j) = planned_and_judged(&scene, &cloud, &det);
        assert!(plan.check.passed);
        assert_judged_ok(&j, gt.width_m);
    }

    #[test]
    fn penetration_is_measured_into_the_mesh_and_the_table() {
        let scene = cube_scene();
        let mut j = Judge::new(&scene).unwrap();
        assert!(j.oriented);
        let ball = parry3d_f64::shape::Ball::new(0.01);
        // Far above: nothing.
        let (d, _) = j.penetration((0, 0), &Iso3::translation(0.8, 0.0, 0.2), &ball, 0.01, true);
        assert_eq!(d, 0.0);
        // 4 mm into the cube's top face (at z = -0.05): the ball's lowest 4 mm is inside.
        let (d, into) = j.penetration(
            (0, 0),
            &Iso3::translation(0.8, 0.0, -0.044),
            &ball,
            0.01,
            true,
        );
        assert!((d - 0.004).abs() < 0.0025, "{d}");
        assert_eq!(into, "the mesh");
        // Into a face away from any vertex (the face's middle) is still seen.
        let (d, _) = j.penetration(
            (0, 0),
            &Iso3::translation(0.8, 0.0, -0.058),
            &ball,
            0.01,
            true,
        );
        assert!(d > 0.015, "{d}");
        // 3 mm below the table top, away from the cube.
        let (d, into) = j.penetration(
            (0, 0),
            &Iso3::translation(0.5, 0.3, -0.143),
            &ball,
            0.01,
            false,
        );
        assert!((d - 0.003).abs() < 0.0025, "{d}");
        assert_eq!(into, "the table");
    }

    /// A mug like seed 42074's: a cup (radius 42 mm, 82.5 mm tall) whose handle arc (loop radius
    /// 45.5 mm, centre 45 mm up, tube 5.6 mm) rises above the rim, its upper end cap in the air.
    fn tall_handled_mug_scene() -> Scene {
        let (rb, height, big_r, tube, hc): (Real, Real, Real, Real, Real) =
            (0.042, 0.0825, 0.0455, 0.0056, 0.045);
        let mut m = mesh::cup(rb, height, 0.005, 0.006, 96);
        let half = std::f64::consts::FRAC_PI_2 + (0.003 / big_r).asin();
        let to_mug = Iso3::from_parts(
            nalgebra::Translation3::new(rb + 0.001, 0.0, hc),
            nalgebra::UnitQuaternion::from_axis_angle(&Vec3::x_axis(), std::f64::consts::FRAC_PI_2),
        );
        m.append(&mesh::torus(big_r, tube, Some((-half, half)), 64, 20).transformed(&to_mug));
        Scene {
            mesh: m.transformed(&Iso3::translation(0.8, 0.0, -0.15)),
            ..cube_scene()
        }
    }

    #[test]
    fn air_over_a_mugs_mouth_is_not_inside_its_handle_and_the_handle_and_wall_are() {
        let scene = tall_handled_mug_scene();
        let mut j = Judge::new(&scene).unwrap();
        let ball = parry3d_f64::shape::Ball::new(0.004);
        let at = |x: Real, y: Real, z: Real| Iso3::translation(0.8 + x, y, -0.15 + z);
        // Over the mouth and beside the handle's upper end (rim at 82.5 mm, end at 90.5 mm).
        for (x, y, z) in [
            (0.0, 0.0, 0.105),
            (0.02, 0.0, 0.1),
            (0.025, -0.015, 0.1),
            (0.03, 0.0, 0.096),
            (0.043, 0.0, 0.104),
        ] {
            let (d, _) = j.penetration((0, 0), &at(x, y, z), &ball, 0.004, true);
            assert_eq!(d, 0.0, "at ({x}, {y}, {z})");
        }
        // A 2 mm ball on the handle's centre line near its upper end and at the loop's outer
        // apex, and in the middle of the 5 mm wall: its samples there are 2.5 mm deep or more.
        let small = parry3d_f64::shape::Ball::new(0.002);
        for (x, y, z, what) in [
            (0.043, 0.0, 0.0905, "handle's upper end"),
            (0.0885, 0.0, 0.045, "handle's apex"),
            (-0.0395, 0.0, 0.04, "wall"),
        ] {
            let (d, _) = j.penetration((1, 0), &at(x, y, z), &small, 0.002, true);
            assert!(d > 0.0015, "{what}: {d}");
        }
    }
}
