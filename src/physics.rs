//! The physics check of a planned insertion (harness; `holeplan eval --insertion --physics`):
//! the planned trajectory replayed in a rigid-body simulator (rapier, on the same parry as the
//! collision model) on the true scene. The target object is dynamic (its mesh decomposed into
//! convex parts, a stated mass, friction); the table, the support box and the other objects are
//! fixed; the gripper's fingers and base follow the trajectory kinematically. The object counts
//! as **hooked** when, at the end of the lift and a hold, it is off its support and hanging on
//! the finger.
//!
//! The replay starts where the insertion starts (the approach keeps clear of the scene, checked
//! by the planner and by the geometric judge), after the object has settled on its support. A
//! ring (which the scene generator stands on its edge, tilted, as no real ring stands
//! unsupported) is held where it stands until, in the lift, the finger reaches it.

use std::time::Instant;

use rapier3d_f64::prelude::*;
use serde::Serialize;

use crate::geometry::{Iso3, Point, Real};
use crate::planning::plan::{Plan, Planner};
use crate::planning::state::RobotState;
use crate::robot::collision::to_pose;
use crate::robot::gripper;
use crate::robot::model::RobotModel;
use crate::synth::scene::{ObjectKind, Scene};

/// How the replay runs and judges.
#[derive(Debug, Clone)]
pub struct PhysicsOptions {
    /// Simulation step, seconds.
    pub dt_s: Real,
    /// Time the object is left to settle on its support before the insertion, seconds.
    pub settle_s: Real,
    /// Time the end of the lift is held before the verdict, seconds.
    pub hold_s: Real,
    /// Friction coefficient of every contact (object, fingers, table, box).
    pub friction: Real,
    /// How far above its support the object's lowest point must be to be off it, metres.
    pub off_support_m: Real,
}

impl Default for PhysicsOptions {
    fn default() -> Self {
        PhysicsOptions {
            dt_s: 1.0 / 240.0,
            settle_s: 0.3,
            hold_s: 1.0,
            friction: 0.5,
            off_support_m: 0.01,
        }
    }
}

/// What the replay found.
#[derive(Debug, Clone, Serialize)]
pub struct HookOutcome {
    /// Off its support and touching the finger at the end.
    pub hooked: bool,
    /// How far the object's lowest point rose from where it settled, metres.
    pub lifted_m: Real,
    /// Its lowest point's height above its support at the end, metres.
    pub above_support_m: Real,
    /// Whether it touches the gripper at the end.
    pub on_finger: bool,
    /// Convex parts of the object's decomposition.
    pub convex_parts: usize,
    pub steps: usize,
    pub sim_ms: Real,
    /// Every 0.1 s of the replay: what the object and the finger did.
    pub trace: Vec<TraceSample>,
}

/// One sample of a replay's trace.
#[derive(Debug, Clone, Serialize)]
pub struct TraceSample {
    /// Since the insertion began (the settling before it is not traced), seconds.
    pub t_s: Real,
    /// Which part of the motion: insert, lift, hold.
    pub phase: &'static str,
    /// The object's centre (its vertices' mean at rest, carried), world frame.
    pub object_centre: [Real; 3],
    /// Its lowest point's height above its support, metres.
    pub above_support_m: Real,
    /// The smallest distance from the object to the gripper, metres.
    pub gap_m: Real,
}

/// The mass of an object, kilograms: the YCB objects' stated masses (mug 118 g, pitcher base
/// 178 g); a procedural ceramic mug 300 g; a ring 80 g.
pub fn mass_kg(kind: ObjectKind) -> Real {
    match kind {
        ObjectKind::Ring => 0.08,
        ObjectKind::YcbMug => 0.118,
        ObjectKind::YcbPitcher => 0.178,
        _ => 0.3,
    }
}

/// A world with one dynamic object, fixed obstacles and kinematic bodies that the caller moves.
pub struct HookWorld {
    world: PhysicsWorld,
    object: RigidBodyHandle,
    object_collider: ColliderHandle,
    /// Object vertices in its body frame (for its lowest point).
    object_points: Vec<Vector>,
    kinematic: Vec<(RigidBodyHandle, Vec<ColliderHandle>)>,
    steps: usize,
}

impl HookWorld {
    /// `object` is the object's mesh in the world frame (vertices, triangles); `fixed` are the
    /// obstacles' shapes with their poses; `kinematic` the moving bodies' shapes (each body its
    /// shapes with their poses in the body's frame), placed at `kinematic_poses`.
    pub fn new(
        object: (&[Point], &[[u32; 3]]),
        mass_kg: Real,
        fixed: Vec<(Iso3, SharedShape)>,
        kinematic: Vec<Vec<(Iso3, SharedShape)>>,
        kinematic_poses: &[Iso3],
        opts: &PhysicsOptions,
    ) -> (Self, usize) {
        let mut world = PhysicsWorld::new();
        world.gravity = Vector::new(0.0, 0.0, -9.81);
        world.integration_parameters.dt = opts.dt_s;
        world.integration_parameters.num_solver_iterations = 8;
        // Contact recycling (rapier's default) keeps a pair's contacts while the pair's relative
        // pose drifts less than its window; with a kinematic finger moving against a resting
        // object the pair stayed stale and the finger passed through a mug's handle (insertion
        // seed 40003; test `a_moving_finger_drags_a_resting_ring`).
        world.integration_parameters.contact_recycling = false;
        let vertices: Vec<Vector> = object
            .0
            .iter()
            .map(|p| Vector::new(p.x, p.y, p.z))
            .collect();
        // The object's body frame sits at its vertices' mean; its parts are decomposed there.
        let n = vertices.len().max(1) as Real;
        let centre = vertices.iter().fold(Vector::ZERO, |a, v| a + *v) / n;
        let local: Vec<Vector> = vertices.iter().map(|v| *v - centre).collect();
        let params = parry3d_f64::transformation::vhacd::VHACDParameters {
            resolution: 48,
            concavity: 0.005,
            max_convex_hulls: 48,
            ..Default::default()
        };
        let shape = SharedShape::convex_decomposition_with_params(&local, object.1, &params);
        let parts = shape.as_compound().map_or(1, |c| c.shapes().len());
        let object_body = world.insert_body(
            RigidBodyBuilder::dynamic()
                .translation(centre)
                .can_sleep(false)
                .ccd_enabled(true),
        );
        let oc = world.insert_collider(
            ColliderBuilder::new(shape)
                .mass(mass_kg)
                .friction(opts.friction),
            Some(object_body),
        );
        let ground = world.insert_body(RigidBodyBuilder::fixed());
        for (pose, shape) in fixed {
            world.insert_collider(
                ColliderBuilder::new(shape)
                    .position(to_pose(&pose))
                    .friction(opts.friction),
                Some(ground),
            );
        }
        let mut moving = Vec::new();
        for (shapes, pose) in kinematic.into_iter().zip(kinematic_poses) {
            let b =
                world.insert_body(RigidBodyBuilder::kinematic_position_based().pose(to_pose(pose)));
            let cs = shapes
                .into_iter()
                .map(|(p, s)| {
                    world.insert_collider(
                        ColliderBuilder::new(s)
                            .position(to_pose(&p))
                            .friction(opts.friction),
                        Some(b),
                    )
                })
                .collect();
            moving.push((b, cs));
        }
        (
            HookWorld {
                world,
                object: object_body,
                object_collider: oc,
                object_points: local,
                kinematic: moving,
                steps: 0,
            },
            parts,
        )
    }

    /// Holds the object where it is (fixed) or lets it move (dynamic).
    pub fn hold_object(&mut self, held: bool) {
        let kind = if held {
            RigidBodyType::Fixed
        } else {
            RigidBodyType::Dynamic
        };
        if let Some(b) = self.world.bodies.get_mut(self.object) {
            b.set_body_type(kind, true);
        }
    }

    /// One step, the kinematic bodies moved to `poses` by its end.
    pub fn step(&mut self, poses: &[Iso3]) {
        for ((b, _), pose) in self.kinematic.iter().zip(poses) {
            if let Some(body) = self.world.bodies.get_mut(*b) {
                body.set_next_kinematic_position(to_pose(pose));
            }
        }
        self.world.step();
        self.steps += 1;
    }

    /// The object's lowest point's height, metres.
    pub fn object_bottom_z(&self) -> Real {
        let pose = *self.world.bodies[self.object].position();
        self.object_points
            .iter()
            .map(|p| pose.transform_point(*p).z)
            .fold(Real::MAX, Real::min)
    }

    /// The object's centre, world frame.
    pub fn object_centre(&self) -> Point {
        let t = self.world.bodies[self.object].translation();
        Point::new(t.x, t.y, t.z)
    }

    /// The smallest distance between the object and a kinematic body's shape, metres (computed
    /// from the shapes, so that it holds for a held object too, whose contacts with kinematic
    /// bodies the engine does not track).
    pub fn object_gap_m(&self) -> Real {
        let oc = &self.world.colliders[self.object_collider];
        let mut best = Real::MAX;
        for (_, cs) in &self.kinematic {
            for &c in cs {
                let k = &self.world.colliders[c];
                if let Ok(d) =
                    parry3d_f64::query::distance(oc.position(), oc.shape(), k.position(), k.shape())
                {
                    best = best.min(d.distance);
                }
            }
        }
        best
    }

    /// Whether the object touches any kinematic body.
    pub fn object_on_kinematic(&self) -> bool {
        self.kinematic.iter().any(|(_, cs)| {
            cs.iter().any(|&c| {
                self.world
                    .narrow_phase
                    .contact_pair(self.object_collider, c)
                    .is_some_and(|p| p.has_any_active_contact())
            })
        })
    }
}

/// A held ring is let go when the lifting finger comes this near it, metres.
const RELEASE_GAP_M: Real = 0.001;

/// The model's whole joint vector at rest: Baxter's untucked state, the fingers at
/// `opening_m` (when the model has them).
pub fn resting_joints(model: &RobotModel, arm: &str, opening_m: Real) -> Vec<Real> {
    let mut q_full = vec![0.0; model.joints.len()];
    let state = RobotState::baxter_untucked();
    for (n, v) in state.names.iter().zip(&state.positions) {
        if let Some(j) = model.joint(n) {
            q_full[j] = *v;
        }
    }
    if let Ok(fv) = gripper::finger_joint_values(model, arm, opening_m) {
        for (j, v) in fv {
            q_full[j] = v;
        }
    }
    q_full
}

/// The gripper's links (its base and fingers) below an arm's first joint.
pub fn gripper_links(model: &RobotModel, first_joint: usize) -> Vec<usize> {
    model
        .links_below(first_joint)
        .into_iter()
        .filter(|&l| {
            let n = &model.links[l].name;
            n.contains("finger") || n.ends_with("gripper_base")
        })
        .collect()
}

/// The arm's joints at time `t_s` along the trajectory (linear between its points).
fn joints_at(plan: &Plan, t_s: Real) -> Vec<Real> {
    let pts = &plan.trajectory.points;
    let k = pts.partition_point(|p| p.time_from_start_s <= t_s);
    if k == 0 {
        return pts[0].positions.clone();
    }
    if k >= pts.len() {
        return pts[pts.len() - 1].positions.clone();
    }
    let (a, b) = (&pts[k - 1], &pts[k]);
    let span = (b.time_from_start_s - a.time_from_start_s).max(1e-12);
    let f = ((t_s - a.time_from_start_s) / span).clamp(0.0, 1.0);
    a.positions
        .iter()
        .zip(&b.positions)
        .map(|(x, y)| x + (y - x) * f)
        .collect()
}

/// Replays `plan` on `scene` (its target `objects[0]`) and judges whether the object is hooked.
///
/// # Errors
/// The plan's arm or gripper is not in the planner's model, or the plan has no insertion.
pub fn replay_hook(
    planner: &Planner,
    scene: &Scene,
    plan: &Plan,
    opts: &PhysicsOptions,
) -> Result<HookOutcome, String> {
    let started = Instant::now();
    let model = &*planner.model;
    let cm = &*planner.collision;
    let arm_joints: Vec<usize> = plan
        .trajectory
        .joint_names
        .iter()
        .map(|n| {
            model
                .joint(n)
                .ok_or_else(|| format!("joint {n} not in the model"))
        })
        .collect::<Result<_, _>>()?;
    let mut q_full = resting_joints(model, &plan.arm, plan.gripper.opening_m);
    let moving = gripper_links(model, arm_joints[0]);
    let poses_at = |t_s: Real, q_full: &mut Vec<Real>| -> Vec<Iso3> {
        for (&j, v) in arm_joints.iter().zip(joints_at(plan, t_s)) {
            q_full[j] = v;
        }
        let all = cm.link_poses(model, q_full);
        moving.iter().map(|&l| all[l]).collect()
    };
    let insert = plan
        .segments
        .iter()
        .find(|s| s.name == "insert")
        .ok_or("the plan has no insertion")?;
    let t0 = plan.trajectory.points[insert.first_point].time_from_start_s;
    let t1 = plan
        .trajectory
        .points
        .last()
        .map_or(t0, |p| p.time_from_start_s);
    let target = &scene.objects[0];
    let (points, triangles) = object_mesh(scene, 0);
    let support_z = scene
        .support_box
        .map_or(scene.table_z_m, |(p, size)| p[2] + size[2]);
    let fixed = fixed_shapes(scene);
    let kinematic: Vec<Vec<(Iso3, SharedShape)>> = moving
        .iter()
        .map(|&l| {
            cm.link_shapes(l)
                .into_iter()
                .map(|(p, s, _)| (p, s))
                .collect()
        })
        .collect();
    let start = poses_at(t0, &mut q_full);
    let (mut w, parts) = HookWorld::new(
        (&points, &triangles),
        mass_kg(target.kind),
        fixed,
        kinematic,
        &start,
        opts,
    );
    // A ring stands on its edge, tilted, as no real ring does unsupported: it is held where
    // it stands (as on a stand) until, in the lift, the finger reaches it.
    let lift_from_s = plan
        .segments
        .iter()
        .find(|s| s.name == "lift")
        .map_or(t1, |s| {
            plan.trajectory.points[s.first_point].time_from_start_s
        });
    let mut held = target.kind == ObjectKind::Ring;
    w.hold_object(held);
    let settle_steps = (opts.settle_s / opts.dt_s).round() as usize;
    for _ in 0..settle_steps {
        w.step(&start);
    }
    let rest_z = w.object_bottom_z();
    let mut trace = Vec::new();
    let sample_every = (0.1 / opts.dt_s).round().max(1.0) as usize;
    let mut sample = |w: &HookWorld, k: usize, t_s: Real, phase: &'static str| {
        if k % sample_every == 0 {
            let c = w.object_centre();
            trace.push(TraceSample {
                t_s,
                phase,
                object_centre: [c.x, c.y, c.z],
                above_support_m: w.object_bottom_z() - support_z,
                gap_m: w.object_gap_m(),
            });
        }
    };
    let mut t = t0;
    let mut k = 0;
    while t < t1 {
        t = (t + opts.dt_s).min(t1);
        let poses = poses_at(t, &mut q_full);
        w.step(&poses);
        if held && t >= lift_from_s && w.object_gap_m() < RELEASE_GAP_M {
            held = false;
            w.hold_object(false);
        }
        k += 1;
        sample(&w, k, t - t0, if t < lift_from_s { "insert" } else { "lift" });
    }
    let end = poses_at(t1, &mut q_full);
    let hold_steps = (opts.hold_s / opts.dt_s).round() as usize;
    for i in 0..hold_steps {
        w.step(&end);
        k += 1;
        sample(&w, k, t1 - t0 + (i + 1) as Real * opts.dt_s, "hold");
    }
    let bottom = w.object_bottom_z();
    let on_finger = w.object_on_kinematic();
    let above_support_m = bottom - support_z;
    Ok(HookOutcome {
        hooked: on_finger && above_support_m > opts.off_support_m,
        lifted_m: bottom - rest_z,
        above_support_m,
        on_finger,
        convex_parts: parts,
        steps: w.steps,
        sim_ms: started.elapsed().as_secs_f64() * 1e3,
        trace,
    })
}

/// Object `k`'s triangles of the scene mesh, its vertices welded (the generator's parts each
/// have their own).
fn object_mesh(scene: &Scene, k: usize) -> (Vec<Point>, Vec<[u32; 3]>) {
    let mut index: std::collections::HashMap<[i64; 3], u32> = Default::default();
    let mut points = Vec::new();
    let mut triangles = Vec::new();
    for t in &scene.mesh.triangles[scene.objects[k].triangles.clone()] {
        let tri = t.map(|i| {
            let p = scene.mesh.vertices[i as usize];
            let key = [p.x, p.y, p.z].map(|c| (c * 1e7).round() as i64);
            *index.entry(key).or_insert_with(|| {
                points.push(p);
                (points.len() - 1) as u32
            })
        });
        if tri[0] != tri[1] && tri[1] != tri[2] && tri[0] != tri[2] {
            triangles.push(tri);
        }
    }
    (points, triangles)
}

/// The fixed world: the table top (2 cm thick, over its extent) and every object but the
/// target as its triangle mesh.
fn fixed_shapes(scene: &Scene) -> Vec<(Iso3, SharedShape)> {
    let e = scene.table_extent_m;
    let mut out = vec![(
        Iso3::translation(
            0.5 * (e[0] + e[1]),
            0.5 * (e[2] + e[3]),
            scene.table_z_m - 0.01,
        ),
        SharedShape::cuboid(0.5 * (e[1] - e[0]), 0.5 * (e[3] - e[2]), 0.01),
    )];
    for k in 1..scene.objects.len() {
        let (points, triangles) = object_mesh(scene, k);
        let v: Vec<Vector> = points.iter().map(|p| Vector::new(p.x, p.y, p.z)).collect();
        if let Ok(m) = SharedShape::trimesh(v, triangles) {
            out.push((Iso3::identity(), m));
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A ring (4 cm centre-line radius, 6 mm tube) hung on a horizontal 1.5 x 2 cm bar through
    /// its hole.
    fn ring_on_bar() -> (HookWorld, Iso3) {
        let ring = crate::synth::mesh::torus(0.04, 0.006, None, 48, 16);
        // The ring's axis along x (the bar's), its centre 4 cm below the bar's top.
        let pose = Iso3::from_parts(
            nalgebra::Translation3::new(0.0, 0.0, 0.30),
            nalgebra::UnitQuaternion::from_axis_angle(
                &nalgebra::Vector3::y_axis(),
                std::f64::consts::FRAC_PI_2,
            ),
        );
        let placed = ring.transformed(&pose);
        let bar_pose = Iso3::translation(0.0, 0.0, 0.30 + 0.04 - 0.006 - 0.0101);
        let bar = vec![(Iso3::identity(), SharedShape::cuboid(0.10, 0.0075, 0.01))];
        let (w, parts) = HookWorld::new(
            (&placed.vertices, &placed.triangles),
            0.08,
            vec![],
            vec![bar],
            &[bar_pose],
            &PhysicsOptions::default(),
        );
        assert!(parts > 4, "a torus needs several convex parts, got {parts}");
        (w, bar_pose)
    }

    #[test]
    fn a_ring_hangs_on_a_fixed_finger_and_drops_when_it_is_withdrawn() {
        let (mut w, bar) = ring_on_bar();
        let z0 = w.object_centre().z;
        for _ in 0..240 {
            w.step(&[bar]);
        }
        let hanging = w.object_centre().z;
        assert!(
            (hanging - z0).abs() < 0.01,
            "the ring sinks {:.3} m while it hangs",
            z0 - hanging
        );
        assert!(w.object_on_kinematic());
        // The bar pulled out 30 cm along its length in 0.1 s (faster than the friction can
        // drag the ring along), then a second to fall.
        for i in 1..=264 {
            let x = if i <= 24 { 0.3 * i as Real / 24.0 } else { 0.3 };
            w.step(&[Iso3::translation(x, 0.0, 0.0) * bar]);
        }
        let after = w.object_centre().z;
        assert!(after < hanging - 0.5, "the ring is still at {after:.3} m");
        assert!(!w.object_on_kinematic());
    }

    /// A ring lying flat on a fixed floor, a kinematic peg standing in its hole and then moved
    /// sideways 10 cm in 1 s: the peg meets the inner rim and drags the ring along (with rapier's
    /// contact recycling on, the pair's contacts stayed stale and the peg passed through).
    #[test]
    fn a_moving_finger_drags_a_resting_ring() {
        let ring = crate::synth::mesh::torus(0.04, 0.006, None, 48, 16)
            .transformed(&Iso3::translation(0.0, 0.0, 0.0061));
        let floor = (
            Iso3::translation(0.0, 0.0, -0.01),
            SharedShape::cuboid(0.5, 0.5, 0.01),
        );
        let peg = vec![(Iso3::identity(), SharedShape::cuboid(0.0075, 0.0075, 0.03))];
        let peg_at = |x: Real| Iso3::translation(x, 0.0, 0.035);
        let (mut w, _) = HookWorld::new(
            (&ring.vertices, &ring.triangles),
            0.08,
            vec![floor],
            vec![peg],
            &[peg_at(0.0)],
            &PhysicsOptions::default(),
        );
        for _ in 0..60 {
            w.step(&[peg_at(0.0)]);
        }
        let x0 = w.object_centre().x;
        for i in 1..=240 {
            w.step(&[peg_at(0.1 * i as Real / 240.0)]);
        }
        let moved = w.object_centre().x - x0;
        assert!(
            moved > 0.05,
            "the ring moved {moved:.3} m with a peg moved 0.1 m through its hole"
        );
    }

    #[test]
    fn the_replay_is_deterministic() {
        let run = || {
            let (mut w, bar) = ring_on_bar();
            for _ in 0..120 {
                w.step(&[bar]);
            }
            w.object_centre()
        };
        assert_eq!(run(), run());
    }
}
