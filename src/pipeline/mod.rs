//! Detection turned into planning: the one place that knows both perception and planning.
//! A detected hole becomes a planning [`Goal`], a detection's table, supports and clusters an
//! [`Environment`], and [`plan`] runs the planner over the holes in the order the options ask.
//! [`detect_and_plan`] is the whole chain, for the CLI, the demo, the benchmarks and the tests;
//! the service calls [`crate::perception::detect::detect`] and [`plan`] itself, to report
//! between them.

pub mod picture;

use std::sync::atomic::AtomicBool;

use crate::geometry::{Iso3, Point, Real, Vec3};
use crate::perception::cloud::PointCloud;
use crate::perception::detect::{DetectOptions, Detection, Viewpoint, detect};
use crate::perception::error::DetectError;
use crate::perception::holes::{Hole, HoleGeometry};
use crate::planning::plan::{
    Envs, FailureCode, Goal, HoleChoice, Plan, PlanFailure, PlanOptions, PlanOutcome, Planner,
    ReachingPoint, plan_goals, validate_options,
};
use crate::planning::state::RobotState;
use crate::robot::collision::{EnvPaddings, Environment, NEAR_TABLE_FROM_X_M};
use crate::robot::fk::Kinematics;
use crate::robot::gripper;

/// The planning goal of a detected hole (`None` without base-frame geometry).
pub fn goal(hole: &Hole, rule: ReachingPoint) -> Option<Goal> {
    let g = hole.base.as_ref()?;
    Some(Goal {
        id: hole.id,
        reaching_point: match rule {
            ReachingPoint::Pole => g.reaching_point_pole,
            ReachingPoint::Cuboid => g.reaching_point_cuboid,
        },
        normal: g.normal,
        long_axis: g.long_axis,
        width_m: hole.width_m,
        length_m: hole.camera.cuboid.extents_m[0].max(hole.width_m),
        depth_m: bar_depth_m(hole),
        outline_m: g.contour.clone(),
    })
}

/// The depth of a hole's bar along its axis: the thickness the thin band measures (the
/// contour's own extent along the normal measures a mug body's silhouette, not the bar), at
/// most 6 cm.
fn bar_depth_m(hole: &Hole) -> Option<Real> {
    hole.rim_depth_m.map(|d| d.clamp(0.0, 0.06))
}

/// The planning scene of a detection in the base frame: the table as a 2 cm slab under the plane over
/// the plane's extent, each raised support and each surface beside the table (a wall, a bench
/// beyond it) as the same slab behind its face, every cluster not in `target` as its base-frame bounding box, and the
/// target clusters' points (at most about 2000 of them: the target object, whose clusters'
/// boxes would cover its own hole), each grown by its padding.
/// Also a box for the table between the robot and the part the camera sees (see
/// [`NEAR_TABLE_FROM_X_M`]).
pub fn environment(
    det: &Detection,
    cloud: &PointCloud,
    base_from_camera: &Iso3,
    target: &[usize],
    pad: &EnvPaddings,
) -> Environment {
    let mut env = Environment::default();
    let plane = &det.plane;
    // A slab 2 cm thick under a face of a frame (`camera_from_frame`) at `height_m`, over the
    // extent of its hull (x, y): the table, each raised support (a box top the target stands
    // on, which left the clusters), and each surface beside the table (a wall behind it, a
    // bench beyond it, which are not clusters either).
    let mut slab_under = |camera_from_frame: Iso3, hull: &[[Real; 2]], height_m: Real| {
        if hull.is_empty() {
            return;
        }
        let (mut x0, mut x1, mut y0, mut y1) = (Real::MAX, Real::MIN, Real::MAX, Real::MIN);
        for p in hull {
            x0 = x0.min(p[0]);
            x1 = x1.max(p[0]);
            y0 = y0.min(p[1]);
            y1 = y1.max(p[1]);
        }
        let centre = Iso3::translation(0.5 * (x0 + x1), 0.5 * (y0 + y1), height_m - 0.01);
        env.add_box(
            base_from_camera * camera_from_frame * centre,
            [x1 - x0, y1 - y0, 0.02],
            pad.table_m,
        );
    };
    slab_under(plane.camera_from_plane, &plane.extent_hull_in_plane, 0.0);
    for s in &det.supports {
        slab_under(plane.camera_from_plane, &s.hull_in_plane, s.height_m);
    }
    for s in &plane.surfaces {
        slab_under(s.camera_from_surface(), &s.extent_hull, 0.0);
    }
    // The table's near part, which the head camera does not see (it looks past the arms):
    // a level table is taken to continue towards the robot, to `NEAR_TABLE_FROM_X_M`.
    let base_from_plane = base_from_camera * plane.camera_from_plane;
    let up = base_from_plane.rotation * Vec3::z();
    if !plane.extent_hull_in_plane.is_empty() && up.z.abs() > 15f64.to_radians().cos() {
        let hull: Vec<Point> = plane
            .extent_hull_in_plane
            .iter()
            .map(|p| base_from_plane * Point::new(p[0], p[1], 0.0))
            .collect();
        let near_x = hull.iter().map(|p| p.x).fold(Real::MAX, Real::min);
        let (y0, y1) = hull
            .iter()
            .fold((Real::MAX, Real::MIN), |(a, b), p| (a.min(p.y), b.max(p.y)));
        let z = hull.iter().map(|p| p.z).sum::<Real>() / hull.len() as Real;
        if near_x > NEAR_TABLE_FROM_X_M {
            // Overlapping the seen slab by 5 cm, 5 cm thick.
            let len = near_x - NEAR_TABLE_FROM_X_M + 0.05;
            env.add_box(
                Iso3::translation(NEAR_TABLE_FROM_X_M + 0.5 * len, 0.5 * (y0 + y1), z - 0.025),
                [len, y1 - y0, 0.05],
                pad.table_m,
            );
        }
    }
    let mut target_points = Vec::new();
    let target_size: usize = det
        .clusters
        .iter()
        .filter(|c| target.contains(&c.id))
        .map(|c| c.indices.len())
        .sum();
    let stride = (target_size / 2000).max(1);
    for c in &det.clusters {
        let pts = c
            .indices
            .iter()
            .map(|&i| base_from_camera * crate::geometry::p3(cloud.points[i as usize]));
        if target.contains(&c.id) {
            if pad.target_m.is_some() {
                target_points.extend(pts.step_by(stride));
            }
            continue;
        }
        let (mut lo, mut hi) = ([Real::MAX; 3], [Real::MIN; 3]);
        for p in pts {
            for k in 0..3 {
                lo[k] = lo[k].min(p[k]);
                hi[k] = hi[k].max(p[k]);
            }
        }
        let centre = Iso3::translation(
            0.5 * (lo[0] + hi[0]),
            0.5 * (lo[1] + hi[1]),
            0.5 * (lo[2] + hi[2]),
        );
        env.add_box(
            centre,
            [hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2]],
            pad.objects_m,
        );
    }
    env.set_points(target_points, pad.target_m.unwrap_or(0.0));
    env
}

/// Points along the bar around a hole, base frame: the contour carried out of the opening (away
/// from its centroid, in the hole's plane) by half the rim's depth, the bar taken as round
/// (as thick across as it is deep). A sample every 4 mm along the contour; where the bar is
/// thicker than `padding_m` can cover from its centre line, four more around it, so that the
/// points grown by the padding hold the whole bar.
pub fn rim_tube_points(g: &HoleGeometry, rim_depth_m: Real, padding_m: Real) -> Vec<Point> {
    let n = Vec3::from(g.normal);
    if g.contour.len() < 3 || n.norm() < 1e-9 {
        return Vec::new();
    }
    let n = n.normalize();
    let contour: Vec<Point> = g
        .contour
        .iter()
        .map(|p| Point::from(Vec3::from(*p)))
        .collect();
    let centroid =
        Point::from(contour.iter().map(|p| p.coords).sum::<Vec3>() / contour.len() as Real);
    let r = 0.5 * rim_depth_m.max(0.0);
    let around = r > 0.5 * padding_m;
    let mut out = Vec::new();
    for (k, a) in contour.iter().enumerate() {
        let b = contour[(k + 1) % contour.len()];
        let steps = (((b - a).norm() / 0.004).ceil() as usize).max(1);
        for s in 0..steps {
            let q = a + (b - a) * (s as Real / steps as Real);
            let in_plane = q - n * (q - centroid).dot(&n);
            let out_dir = in_plane - centroid;
            if out_dir.norm() < 1e-6 {
                continue;
            }
            let out_dir = out_dir.normalize();
            let centre = in_plane + out_dir * r;
            out.push(centre);
            if around {
                for d in [n, -n, out_dir, -out_dir] {
                    out.push(centre + d * (0.6 * r));
                }
            }
        }
    }
    out
}

/// The inputs of a plan besides the options.
pub struct PlanInput<'a> {
    pub detection: &'a Detection,
    pub cloud: &'a PointCloud,
    pub base_from_camera: Iso3,
    pub state: &'a RobotState,
}

/// Plans the insertion: holes in the order the options say (at most `max_holes`), each with the
/// chosen arm or both; the first hole that gives a plan wins.
///
/// # Errors
/// [`PlanFailure`] with the code of the last failure and every attempt.
pub fn plan(
    planner: &Planner,
    input: &PlanInput,
    opts: &PlanOptions,
    cancel: Option<&AtomicBool>,
) -> Result<PlanOutcome, PlanFailure> {
    let fail = |code, message: String| PlanFailure {
        code,
        message,
        attempts: vec![],
    };
    validate_options(opts).map_err(|m| fail(FailureCode::InvalidOptions, m.to_string()))?;
    let det = input.detection;
    if det.holes.is_empty() {
        return Err(fail(
            FailureCode::NoHole,
            format!(
                "no accepted hole ({} candidates rejected)",
                det.candidates.len()
            ),
        ));
    }
    // Hole order.
    let mut order: Vec<&Hole> = det.holes.iter().collect();
    match opts.hole {
        HoleChoice::Best => {}
        HoleChoice::Index(i) => {
            order.retain(|h| h.id == i);
            if order.is_empty() {
                return Err(fail(
                    FailureCode::NoHole,
                    format!("no hole with id {i} ({} accepted)", det.holes.len()),
                ));
            }
        }
        HoleChoice::Nearest(p) => {
            let p = Point::new(p[0], p[1], p[2]);
            let d = |h: &Hole| {
                h.base
                    .as_ref()
                    .map(|g| (Point::from(Vec3::from(g.reaching_point_pole)) - p).norm())
                    .unwrap_or(Real::MAX)
            };
            order.sort_by(|a, b| d(a).total_cmp(&d(b)));
        }
    }
    order.truncate(opts.max_holes);
    let mut targets = Vec::new();
    for hole in order {
        let Some(goal) = goal(hole, opts.reaching_point) else {
            return Err(fail(
                FailureCode::InvalidOptions,
                "holes have no base-frame geometry (base_from_camera missing)".into(),
            ));
        };
        let env = |table_m, target_m| {
            environment(
                det,
                input.cloud,
                &input.base_from_camera,
                &hole.object_cluster_ids,
                &EnvPaddings {
                    table_m,
                    objects_m: opts.object_padding_m,
                    target_m,
                },
            )
        };
        // The approach also keeps clear of the rim all around the contour, and around every
        // other hole of the same object: parts of a rim the camera does not measure (nearer
        // than the sensor's least range, or behind the seen face) are not in the cloud, and
        // one opening split in two by a false divider has its far rim on the other part's
        // contour only (insertion seed 45167: the outer finger met a ring's unmeasured top).
        // The insertion keeps clear of the other holes' rims (the finger left outside one
        // passes it during the insertion); its own opening is the cone's to judge (see
        // `planning::cone`), which a tube grown by the padding would narrow.
        let rims = |padding_m: Real, own: bool| -> Vec<Point> {
            det.holes
                .iter()
                .filter(|h| {
                    if h.id == hole.id {
                        own
                    } else {
                        h.object_cluster_ids
                            .iter()
                            .any(|c| hole.object_cluster_ids.contains(c))
                    }
                })
                .filter_map(|h| {
                    Some(rim_tube_points(
                        h.base.as_ref()?,
                        bar_depth_m(h).unwrap_or(opts.rim_depth_m),
                        padding_m,
                    ))
                })
                .flatten()
                .collect()
        };
        let mut approach = env(opts.table_padding_m, Some(opts.approach_target_padding_m));
        approach.extend_points(rims(opts.approach_target_padding_m, true));
        let mut insert = env(
            opts.insert_table_padding_m,
            Some(opts.insert_target_padding_m),
        );
        insert.extend_points(rims(opts.insert_target_padding_m, false));
        let envs = Envs {
            approach,
            insert,
            lift: env(opts.insert_table_padding_m, None),
        };
        targets.push((goal, envs));
    }
    plan_goals(planner, &targets, input.state, opts, cancel)
}

/// One coloured ASCII PLY in the base frame: the cloud (grey), the planned hole's contour (red)
/// and the tool path of the plan (green, sampled densely along each interval).
pub fn scene_ply(
    planner: &Planner,
    cloud: &PointCloud,
    base_from_camera: &Iso3,
    det: &Detection,
    plan: &Plan,
) -> String {
    let mut pts: Vec<(Point, [u8; 3])> = Vec::new();
    for p in &cloud.points {
        if crate::perception::cloud::is_finite(p) {
            pts.push((base_from_camera * crate::geometry::p3(*p), [170, 170, 170]));
        }
    }
    if let Some(h) = det.holes.iter().find(|h| h.id == plan.hole.id)
        && let Some(g) = &h.base
    {
        for c in &g.contour {
            pts.push((Point::new(c[0], c[1], c[2]), [230, 30, 30]));
        }
    }
    for p in tool_path(planner, plan, 10) {
        pts.push((p, [30, 200, 30]));
    }
    let mut out = format!(
        "ply\nformat ascii 1.0\ncomment holeplan plan, base frame, metres\nelement vertex {}\nproperty float x\nproperty float y\nproperty float z\nproperty uchar red\nproperty uchar green\nproperty uchar blue\nend_header\n",
        pts.len()
    );
    for (p, c) in pts {
        out.push_str(&format!(
            "{:.5} {:.5} {:.5} {} {} {}\n",
            p.x, p.y, p.z, c[0], c[1], c[2]
        ));
    }
    out
}

/// The planned arm's kinematics (base to `{arm}_gripper`) and the insertion tool in its tip
/// frame at the plan's opening.
pub fn arm_and_tool(planner: &Planner, plan: &Plan) -> Option<(Kinematics, Iso3)> {
    let kin = Kinematics::new(&planner.model, "base", &format!("{}_gripper", plan.arm)).ok()?;
    let tool = gripper::tool_in_tip(
        &planner.model,
        &plan.arm,
        plan.gripper.opening_m,
        gripper::DEFAULT_TOOL_DISTANCE_M,
    )
    .ok()?;
    Some((kin, tool))
}

/// The tool point (base frame) along a plan's trajectory, `steps` points per trajectory
/// segment, joint positions interpolated linearly; empty when the arm's chain or tool is not
/// in the model.
pub fn tool_path(planner: &Planner, plan: &Plan, steps: usize) -> Vec<Point> {
    let Some((kin, tool)) = arm_and_tool(planner, plan) else {
        return Vec::new();
    };
    let mut out = Vec::new();
    for w in plan.trajectory.points.windows(2) {
        for k in 0..steps {
            let t = k as Real / steps as Real;
            let q: Vec<Real> = w[0]
                .positions
                .iter()
                .zip(&w[1].positions)
                .map(|(a, b)| a + t * (b - a))
                .collect();
            out.push(Point::from(
                (kin.tip_pose_unchecked(&q) * tool).translation.vector,
            ));
        }
    }
    out
}

/// Detection, then the plan for its holes, with the camera at `base_from_camera` and the
/// robot in `state`.
///
/// # Errors
/// The detection's error; a plan's failure is in the second value.
pub fn detect_and_plan(
    planner: &Planner,
    cloud: &PointCloud,
    base_from_camera: Iso3,
    state: &RobotState,
    detect_opts: &DetectOptions,
    plan_opts: &PlanOptions,
) -> Result<(Detection, Result<PlanOutcome, PlanFailure>), DetectError> {
    let det = detect(
        cloud,
        detect_opts,
        &Viewpoint::from_camera(base_from_camera),
    )?;
    let input = PlanInput {
        detection: &det,
        cloud,
        base_from_camera,
        state,
    };
    let outcome = plan(planner, &input, plan_opts, None);
    Ok((det, outcome))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::perception::holes::{Cuboid, Normals};

    fn ring_geometry(radius_m: Real, n: usize) -> HoleGeometry {
        let contour = (0..n)
            .map(|k| {
                let a = std::f64::consts::TAU * k as Real / n as Real;
                [0.7, radius_m * a.cos(), 0.1 + radius_m * a.sin()]
            })
            .collect();
        HoleGeometry {
            reaching_point_pole: [0.7, 0.0, 0.1],
            reaching_point_cuboid: [0.7, 0.0, 0.1],
            normal: [1.0, 0.0, 0.0],
            normals: Normals::default(),
            long_axis: [0.0, 0.0, 1.0],
            cuboid: Cuboid::default(),
            contour,
        }
    }

    #[test]
    fn the_rim_tube_follows_the_contour_outside_the_opening() {
        // A 60 mm opening with a 16 mm bar: the tube's centre line is 8 mm outside the
        // contour, and four more points sit 4.8 mm around it (the bar is thicker than a 1 cm
        // padding covers from its centre line alone).
        let g = ring_geometry(0.03, 90);
        let pts = rim_tube_points(&g, 0.016, 0.01);
        // 90 edges of 2.1 mm: one sample each, five points per sample.
        assert_eq!(pts.len(), 90 * 5);
        for p in &pts {
            let radial = (p.y * p.y + (p.z - 0.1).powi(2)).sqrt();
            let axial = p.x - 0.7;
            let from_centre_line = (radial - 0.038).hypot(axial);
            assert!(from_centre_line <= 0.0048 + 1e-9, "{p}: {from_centre_line}");
            assert!(radial >= 0.0332 - 1e-9, "inside the opening: {p}");
        }
        // A thin bar: the centre line only.
        assert_eq!(rim_tube_points(&g, 0.008, 0.01).len(), 90);
        // No contour, or no normal: nothing.
        let mut g2 = g.clone();
        g2.contour.truncate(2);
        assert!(rim_tube_points(&g2, 0.016, 0.01).is_empty());
        let mut g3 = g;
        g3.normal = [0.0; 3];
        assert!(rim_tube_points(&g3, 0.016, 0.01).is_empty());
    }
}
