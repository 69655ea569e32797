//! The insertion benchmark in simulation (`holeplan eval --insertion N`): scenes of
//! [`generate_insertion`], perceived through the Kinect model, planned from Baxter's untucked
//! pose with the default options, and judged against the ground truth.
//!
//! A scene counts (is *eligible*) when its true hole is within 45 degrees of horizontal, admits
//! an arm's passable cross-section grown by 10 mm (5 mm a side; the hole as the ellipse of its
//! width and length, see [`cross_section_fits`]), and is *reachable*: the same planner, given the
//! true hole (centre, axis, size) and the true obstacles (table, the clutter's bounding boxes,
//! the target's mesh vertices as points), finds a plan. A plan on the perceived scene then
//! *succeeds* when, judged on the true geometry:
//! - the tool point (the finger's centre line) crosses the true hole's plane inside the disc of
//!   half its width around the true centre during the insertion;
//! - over the approach and the insertion, sampled at 0.01 rad, no gripper shape (gripper base,
//!   fingers, tips) penetrates the true scene mesh by more than 1 mm (mesh vertices inside a
//!   shape, and points of a shape's surface layer inside the mesh, by the mesh's pseudo-normals),
//!   and no point of any arm shape is more than 1 mm below the table top;
//! - the lift moves the finger into the handle: its travel across the true axis is more than the
//!   hole's half width, while its travel along the axis stays shorter than the finger beyond
//!   the tool point (the finger does not slide out).

use std::collections::HashMap;
use std::sync::Arc;
use std::time::Instant;

use parry3d_f64::math::Vector;
use parry3d_f64::query::PointQuery;
use parry3d_f64::shape::{TriMesh as ParryMesh, TriMeshFlags};
use serde::Serialize;

use crate::geometry::{Iso3, Point, Real, Vec3};
use crate::perception::detect::{DetectOptions, Viewpoint, detect};
use crate::planning::plan::{
    Envs, FailureCode, Goal, Plan, PlanOptions, Planner, cross_section_fits, plan, plan_goals,
};
use crate::planning::state::RobotState;
use crate::robot::collision::{Environment, to_pose};
use crate::robot::gripper;
use crate::synth::scene::{Scene, generate_insertion};

/// First seed of the insertion benchmark (fixed before any tuning on it).
pub const INSERTION_FIRST_SEED: u64 = 20_000;

/// Largest accepted penetration, metres.
pub const MAX_PENETRATION_M: Real = 0.001;

/// One scene's outcome.
#[derive(Debug, Clone, Serialize)]
pub struct InsertionRow {
    pub seed: u64,
    pub kind: String,
    pub true_width_mm: Real,
    pub axis_from_horizontal_deg: Real,
    /// Why the scene does not count, when it does not.
    pub ineligible: Option<String>,
    pub planned: bool,
    pub failure: Option<FailureCode>,
    pub failure_message: Option<String>,
    pub arm: Option<String>,
    pub crossing_offset_mm: Option<Real>,
    pub through_hole: bool,
    pub max_penetration_mm: Option<Real>,
    pub lift_into_handle: Option<bool>,
    pub success: bool,
    pub perception_ms: Real,
    pub plan_ms: Real,
}

/// The table, the clutter as bounding boxes, and the target's vertices as points: the true
/// obstacles, base frame.
fn true_envs(scene: &Scene, opts: &PlanOptions) -> Envs {
    let target = &scene.objects[0];
    let c = Point::from(Vec3::from(target.bound_center_base));
    let target_pts: Vec<Point> = scene
        .mesh
        .vertices
        .iter()
        .copied()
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
        for o in &scene.objects[1..] {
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
        let v: Vec<Vector> = scene
            .mesh
            .vertices
            .iter()
            .map(|p| Vector::new(p.x, p.y, p.z))
            .collect();
        let mesh =
            ParryMesh::with_flags(v, scene.mesh.triangles.clone(), TriMeshFlags::ORIENTED).ok()?;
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
            samples: HashMap::new(),
        })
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
    ) -> Real {
        let samples = self
            .samples
            .entry(key)
            .or_insert_with(|| surface_samples(shape, 0.002));
        let pp = to_pose(pose);
        let mut worst: Real = 0.0;
        // Below the table.
        let low = pose.translation.z - radius;
        if low < self.table_z {
            for s in samples.iter() {
                let w = pp * *s;
                worst = worst.max(self.table_z - w.z);
            }
        }
        if !check_mesh {
            return worst;
        }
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
                if proj.is_inside {
                    // A point inside a closed mesh: its depth is the distance to the surface.
                    worst = worst.max((proj.point - w).length());
                }
            }
        }
        worst
    }
}

/// The judged outcome of one plan against the true hole.
struct Verdict {
    crossing_offset_m: Option<Real>,
    max_penetration_m: Real,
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
    let state = RobotState::baxter_untucked();
    let mut q_full = vec![0.0; model.joints.len()];
    for (n, v) in state.names.iter().zip(&state.positions) {
        if let Some(j) = model.joint(n) {
            q_full[j] = *v;
        }
    }
    if let Ok(fv) = gripper::finger_joint_values(model, &p.arm, p.gripper.opening_m) {
        for (j, v) in fv {
            q_full[j] = v;
        }
    }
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
    let gripper_links: Vec<usize> = arm_links
        .iter()
        .copied()
        .filter(|&l| {
            let n = &model.links[l].name;
            n.contains("finger") || n.ends_with("gripper_base")
        })
        .collect();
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
                worst = worst.max(judge.penetration((*l, *k2), &pose, sh.as_ref(), *r, check_mesh));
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
        lift_into_handle,
    }
}

/// Runs the benchmark over `count` scenes from `first_seed`.
pub fn evaluate(count: usize, first_seed: u64, opts: &PlanOptions) -> Vec<InsertionRow> {
    let planner = Planner::new(Arc::new(
        crate::robot::urdf::baxter().expect("the embedded Baxter loads"),
    ));
    let state = RobotState::baxter_untucked();
    let mut rows = Vec::new();
    for seed in first_seed..first_seed + count as u64 {
        let scene = generate_insertion(seed);
        let Some(gt) = scene.objects.first().and_then(|o| o.holes.first()) else {
            continue;
        };
        let axis = Vec3::from(gt.axis_base).normalize();
        let axis_from_horizontal_deg = axis.z.abs().min(1.0).asin().to_degrees();
        let mut row = InsertionRow {
            seed,
            kind: format!("{:?}", scene.objects[0].kind).to_lowercase(),
            true_width_mm: gt.width_m * 1e3,
            axis_from_horizontal_deg,
            ineligible: None,
            planned: false,
            failure: None,
            failure_message: None,
            arm: None,
            crossing_offset_mm: None,
            through_hole: false,
            max_penetration_mm: None,
            lift_into_handle: None,
            success: false,
            perception_ms: 0.0,
            plan_ms: 0.0,
        };
        // Eligibility from the truth.
        let perp = crate::geometry::any_perpendicular(&axis);
        let goal = Goal {
            id: 0,
            reaching_point: gt.center_base,
            normal: gt.axis_base,
            long_axis: [perp.x, perp.y, perp.z],
            width_m: gt.width_m,
            length_m: gt.width_m,
        };
        let fits = ["left", "right"].iter().any(|arm| {
            let opening = match opts.opening {
                crate::planning::plan::Opening::Closed => 0.0,
                crate::planning::plan::Opening::OneFinger => {
                    gripper::max_opening_m(&planner.model, arm).unwrap_or(0.0)
                }
            };
            gripper::cross_section(&planner.model, arm, opening)
                .map(|cs| cross_section_fits(&goal, &cs, 0.005).is_ok())
                .unwrap_or(false)
        });
        if axis_from_horizontal_deg > 45.0 {
            row.ineligible = Some("axis more than 45 deg from horizontal".into());
        } else if !fits {
            row.ineligible = Some("narrower than the cross-section + 10 mm".into());
        } else if let Err(e) = plan_goals(
            &planner,
            &[(goal, true_envs(&scene, opts))],
            &state,
            opts,
            None,
        ) {
            row.ineligible = Some(format!("unreachable with the true hole: {:?}", e.code));
            row.failure_message = Some(
                e.attempts
                    .iter()
                    .map(|a| format!("{}: {}", a.arm, a.message))
                    .collect::<Vec<_>>()
                    .join(" | "),
            );
        }
        if row.ineligible.is_some() {
            rows.push(row);
            continue;
        }
        let camera = scene.camera();
        let cloud = scene.render(seed);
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
        let input = crate::planning::plan::PlanInput {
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
                let Some(mut j) = Judge::new(&scene) else {
                    row.failure_message = Some("scene mesh could not be judged".into());
                    rows.push(row);
                    continue;
                };
                let v = judge(&planner, &scene, &mut j, &o.plan);
                row.crossing_offset_mm = v.crossing_offset_m.map(|x| x * 1e3);
                row.through_hole = v.crossing_offset_m.is_some_and(|x| x <= 0.5 * gt.width_m);
                row.max_penetration_mm = Some(v.max_penetration_m * 1e3);
                row.lift_into_handle = v.lift_into_handle;
                row.success = row.through_hole
                    && v.max_penetration_m <= MAX_PENETRATION_M
                    && v.lift_into_handle != Some(false);
            }
        }
        rows.push(row);
    }
    rows
}

/// The markdown summary.
pub fn markdown(rows: &[InsertionRow]) -> String {
    let eligible: Vec<&InsertionRow> = rows.iter().filter(|r| r.ineligible.is_none()).collect();
    let n = eligible.len();
    let ok = eligible.iter().filter(|r| r.success).count();
    let planned = eligible.iter().filter(|r| r.planned).count();
    let bad_checked = eligible
        .iter()
        .filter(|r| {
            r.planned
                && r.max_penetration_mm
                    .is_some_and(|p| p > MAX_PENETRATION_M * 1e3)
        })
        .count();
    let pct = |a: usize, b: usize| {
        if b == 0 {
            0.0
        } else {
            100.0 * a as Real / b as Real
        }
    };
    let mut out = format!(
        "Insertion benchmark: {} scenes (seeds {}..), {} eligible.

| | count | share of eligible |
|---|---:|---:|
",
        rows.len(),
        rows.first().map_or(0, |r| r.seed),
        n
    );
    out += &format!(
        "| planned and passed the checker | {planned} | {:.1} % |
",
        pct(planned, n)
    );
    out += &format!("| **success** (through the true hole, no penetration > 1 mm, lift into the handle) | {ok} | **{:.1} %** |
", pct(ok, n));
    out += &format!(
        "| planned but missing the true hole | {} | {:.1} % |
",
        eligible
            .iter()
            .filter(|r| r.planned && !r.through_hole)
            .count(),
        pct(
            eligible
                .iter()
                .filter(|r| r.planned && !r.through_hole)
                .count(),
            n
        )
    );
    out += &format!(
        "| planned, passed the checker, yet penetrating > 1 mm | {bad_checked} | {:.1} % |
",
        pct(bad_checked, n)
    );
    out += &format!(
        "| planned but the lift slides out | {} | {:.1} % |
",
        eligible
            .iter()
            .filter(|r| r.lift_into_handle == Some(false))
            .count(),
        pct(
            eligible
                .iter()
                .filter(|r| r.lift_into_handle == Some(false))
                .count(),
            n
        )
    );
    let mut codes: std::collections::BTreeMap<String, usize> = Default::default();
    for r in &eligible {
        if let Some(c) = r.failure {
            *codes.entry(format!("{c:?}")).or_default() += 1;
        } else if !r.planned {
            *codes.entry("perception error".into()).or_default() += 1;
        }
    }
    for (c, k) in codes {
        out += &format!(
            "| failed: {c} | {k} | {:.1} % |
",
            pct(k, n)
        );
    }
    let mut why: std::collections::BTreeMap<String, usize> = Default::default();
    for r in rows.iter().filter_map(|r| r.ineligible.as_ref()) {
        *why.entry(r.clone()).or_default() += 1;
    }
    out += "
Not counted:
";
    for (w, k) in why {
        out += &format!(
            "- {w}: {k}
"
        );
    }
    let med = |mut v: Vec<Real>| -> Real {
        if v.is_empty() {
            return Real::NAN;
        }
        v.sort_by(Real::total_cmp);
        v[v.len() / 2]
    };
    out += &format!(
        "
Median crossing offset from the true centre {:.1} mm; median perception {:.1} ms, planning {:.1} ms per scene.
",
        med(eligible.iter().filter_map(|r| r.crossing_offset_mm).collect()),
        med(eligible.iter().map(|r| r.perception_ms).collect()),
        med(eligible.iter().filter(|r| r.planned).map(|r| r.plan_ms).collect())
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
            mesh: m,
        }
    }

    #[test]
    fn penetration_is_measured_into_the_mesh_and_the_table() {
        let scene = cube_scene();
        let mut j = Judge::new(&scene).unwrap();
        assert!(j.oriented);
        let ball = parry3d_f64::shape::Ball::new(0.01);
        // Far above: nothing.
        let d = j.penetration((0, 0), &Iso3::translation(0.8, 0.0, 0.2), &ball, 0.01, true);
        assert_eq!(d, 0.0);
        // 4 mm into the cube's top face (at z = -0.05): the ball's lowest 4 mm is inside.
        let d = j.penetration(
            (0, 0),
            &Iso3::translation(0.8, 0.0, -0.044),
            &ball,
            0.01,
            true,
        );
        assert!((d - 0.004).abs() < 0.0025, "{d}");
        // Into a face away from any vertex (the face's middle) is still seen.
        let d = j.penetration(
            (0, 0),
            &Iso3::translation(0.8, 0.0, -0.058),
            &ball,
            0.01,
            true,
        );
        assert!(d > 0.015, "{d}");
        // 3 mm below the table top, away from the cube.
        let d = j.penetration(
            (0, 0),
            &Iso3::translation(0.5, 0.3, -0.143),
            &ball,
            0.01,
            false,
        );
        assert!((d - 0.003).abs() < 0.0025, "{d}");
    }
}
