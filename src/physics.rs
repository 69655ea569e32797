//! The physics check of a planned insertion (harness; `holeplan eval --insertion --physics`):
//! the planned trajectory replayed in a rigid-body simulator (rapier, on the same parry as the
//! collision model) on the true scene. The target object is dynamic (its mesh decomposed into
//! convex parts, a stated mass, friction; by default the gripper touches its true mesh,
//! simplified to a stated tolerance, instead of the parts; the table and the support box
//! touch small balls at its convex hull's vertices); the table, the support box and the other
//! objects are fixed; the gripper's fingers and base follow the trajectory
//! kinematically. The object counts as **hooked** when, at the end of the lift and a hold, it
//! is off its support and hanging on the finger.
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
    /// The shake after the hold: the gripper moved sinusoidally along x, then y, then z of the
    /// base frame, `shake_cycles` cycles of `shake_amplitude_m` at `shake_hz` each (peak
    /// acceleration (2 pi f)^2 A: 3.2 m/s^2 by default), then `settle_s` of rest.
    pub shake_amplitude_m: Real,
    pub shake_hz: Real,
    pub shake_cycles: usize,
    /// The gripper's closing speed (each finger's travel per second) and how far past the first
    /// touch of both fingers it squeezes (each finger), metres.
    pub close_speed_m_s: Real,
    pub squeeze_m: Real,
    /// The gripper touches the object's true mesh (a massless triangle-mesh collider on the
    /// object's body that collides with the gripper only, simplified to within
    /// `true_mesh_tolerance_m`); the convex decomposition, which carries the mass, touches the
    /// table and the fixed objects only. On by default. Off, the gripper touches the
    /// decomposition, whose parts bulge past the surface by up to a voxel (about 2.5 mm on a
    /// 12 cm mug) and shove objects the finger does not reach.
    pub gripper_touches_true_mesh: bool,
    /// With `gripper_touches_true_mesh`: the true mesh is simplified to within this distance
    /// of its faces' planes (`synth::simplify`; 0 keeps every triangle, and the replay costs
    /// about five times as much), metres.
    pub true_mesh_tolerance_m: Real,
}

impl Default for PhysicsOptions {
    fn default() -> Self {
        PhysicsOptions {
            dt_s: 1.0 / 240.0,
            settle_s: 0.3,
            hold_s: 1.0,
            friction: 0.5,
            off_support_m: 0.01,
            shake_amplitude_m: 0.02,
            shake_hz: 2.0,
            shake_cycles: 2,
            close_speed_m_s: 0.05,
            squeeze_m: 0.0005,
            gripper_touches_true_mesh: true,
            true_mesh_tolerance_m: TRUE_MESH_TOLERANCE_M,
        }
    }
}

/// The default [`PhysicsOptions::true_mesh_tolerance_m`], metres: an eighth of the
/// decomposition's bulge; it keeps about a quarter of a ring's or a procedural mug's
/// triangles and half of the scanned YCB mug's, and the replay costs about twice the
/// decomposition's (at 0, about seven times).
pub const TRUE_MESH_TOLERANCE_M: Real = 3e-4;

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
    /// For a cage: where the closing fingers stopped (each finger's travel from closed, metres).
    pub closed_opening_m: Option<Real>,
    /// After the shake: still off its support and touching the gripper.
    pub held_after_shake: bool,
    pub above_support_after_shake_m: Real,
    /// For a cage: hooked, and held through the shake. `None` for a hook.
    pub caged: Option<bool>,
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
    /// The smallest distance from what of the object the gripper touches (its decomposition by
    /// default, its true mesh with `PhysicsOptions::gripper_touches_true_mesh`) to the gripper,
    /// metres.
    pub gap_m: Real,
    /// The same from the object's true mesh: where `gap_m` is 0 and this is not, the
    /// decomposition's convex parts reach past the surface and the gripper touches them there
    /// (equal to `gap_m` when the gripper touches the true mesh).
    pub true_gap_m: Real,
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
    /// What the gripper touches: the true mesh's collider, or the decomposition.
    touch_collider: ColliderHandle,
    /// Whether `touch_collider` is the true mesh.
    touches_true_mesh: bool,
    /// Object vertices in its body frame (for its lowest point).
    object_points: Vec<Vector>,
    /// The object's true mesh in its body frame (for the gap to the true surface).
    object_mesh: Option<SharedShape>,
    kinematic: Vec<(RigidBodyHandle, Vec<ColliderHandle>)>,
    steps: usize,
}

impl HookWorld {
    /// `object` is the object's mesh in the world frame (vertices, triangles); `supports` are
    /// the convex surfaces it can stand on (the table top, a box) and `fixed` the other
    /// obstacles, with their poses; `kinematic` the moving bodies' shapes (each body its shapes
    /// with their poses in the body's frame), placed at `kinematic_poses`.
    ///
    /// The object touches a support through small balls at its convex hull's vertices
    /// ([`FOOT_BALL_RADIUS_M`], thinned to one per [`FOOT_SPACING_M`]), each its own
    /// collider, and the obstacles through its convex decomposition. A rigid body touches a
    /// plane only at its hull's vertices, so this is exact for a support below the object, up
    /// to the balls' radius and the thinning (a 45 mm circle sampled every 5 mm sags 0.07 mm
    /// between samples).
    ///
    /// Why not the decomposition, or one compound of balls: through a convex polyhedron with a
    /// many-sided base (one of the decomposition's parts, or the hull itself), a cylinder or a
    /// cup standing on a cuboid rocked at up to 2 rad/s and walked 15-24 mm in 3 s untouched
    /// (test `an_object_standing_on_its_support_stays_put`), and in the replays procedural
    /// mugs walked 2-9 mm before the finger arrived and met it out of place (insertion seeds
    /// 40111, 43111). Through one compound of balls, rapier's contact clustering solved at
    /// most 4 of its manifolds' points per contact plane, picked afresh each step, and a mug
    /// crept at about 1.5 mm/s (40063, 40069). A collider per ball is a pair per ball, one
    /// point each, and nothing to cluster.
    pub fn new(
        object: (&[Point], &[[u32; 3]]),
        mass_kg: Real,
        supports: Vec<(Iso3, SharedShape)>,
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
        // seed 40003; test `a_finger_moving_into_a_resting_ring_drags_it`).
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
        // Collision groups: the fixed obstacles, the decomposition, the true mesh, the gripper,
        // the supports and the object's feet (balls at its convex hull's vertices).
        let (g_world, g_hulls, g_mesh, g_gripper, g_support, g_feet) = (
            Group::GROUP_1,
            Group::GROUP_2,
            Group::GROUP_3,
            Group::GROUP_4,
            Group::GROUP_5,
            Group::GROUP_6,
        );
        let groups = |member: Group, filter: Group| {
            InteractionGroups::new(member, filter, InteractionTestMode::And)
        };
        let true_mesh = opts
            .gripper_touches_true_mesh
            .then(|| {
                let (v, t) = if opts.true_mesh_tolerance_m > 0.0 {
                    let points: Vec<Point> =
                        local.iter().map(|v| Point::new(v.x, v.y, v.z)).collect();
                    let (v, t) = crate::synth::simplify::simplify(
                        &points,
                        object.1,
                        opts.true_mesh_tolerance_m,
                    );
                    (v.iter().map(|p| Vector::new(p.x, p.y, p.z)).collect(), t)
                } else {
                    (local.clone(), object.1.to_vec())
                };
                SharedShape::trimesh(v, t).ok()
            })
            .flatten();
        let hull_filter = if true_mesh.is_some() {
            g_world
        } else {
            g_world | g_gripper
        };
        let oc = world.insert_collider(
            ColliderBuilder::new(shape)
                .mass(mass_kg)
                .friction(opts.friction)
                .collision_groups(groups(g_hulls, hull_filter)),
            Some(object_body),
        );
        let touch = match true_mesh {
            Some(mesh) => world.insert_collider(
                ColliderBuilder::new(mesh)
                    .density(0.0)
                    .friction(opts.friction)
                    .collision_groups(groups(g_mesh, g_gripper)),
                Some(object_body),
            ),
            None => oc,
        };
        // The feet are massless, like the true mesh: the decomposition carries the mass.
        let (hull_vertices, _) = parry3d_f64::transformation::convex_hull(&local);
        let mut feet: Vec<Vector> = Vec::new();
        for v in &hull_vertices {
            if feet.iter().all(|f| (*f - *v).length() >= FOOT_SPACING_M) {
                feet.push(*v);
            }
        }
        for v in &feet {
            world.insert_collider(
                ColliderBuilder::ball(FOOT_BALL_RADIUS_M)
                    .translation(*v)
                    .density(0.0)
                    .friction(opts.friction)
                    .collision_groups(groups(g_feet, g_support)),
                Some(object_body),
            );
        }
        let ground = world.insert_body(RigidBodyBuilder::fixed());
        // The supports touch the feet; the other obstacles, the decomposition.
        let fixed_groups = supports
            .into_iter()
            .map(|f| (f, groups(g_support, g_feet)))
            .chain(fixed.into_iter().map(|f| (f, groups(g_world, g_hulls))));
        for ((pose, shape), touches) in fixed_groups {
            world.insert_collider(
                ColliderBuilder::new(shape)
                    .position(to_pose(&pose))
                    .friction(opts.friction)
                    .collision_groups(touches),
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
                            .friction(opts.friction)
                            .collision_groups(groups(g_gripper, g_hulls | g_mesh)),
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
                touch_collider: touch,
                touches_true_mesh: touch != oc,
                object_mesh: SharedShape::trimesh(local.clone(), object.1.to_vec()).ok(),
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
        (0..self.kinematic.len())
            .map(|i| self.gap_to_body_m(i))
            .fold(Real::MAX, Real::min)
    }

    /// The smallest distance between what of the object the gripper touches (its true mesh,
    /// or its decomposition) and kinematic body `i`'s shapes, metres.
    pub fn gap_to_body_m(&self, i: usize) -> Real {
        let oc = &self.world.colliders[self.touch_collider];
        self.gap_from_shape_m(oc.position(), oc.shape(), i)
    }

    /// The smallest distance between the object's true mesh (at the object's pose) and a
    /// kinematic body's shape, metres; `object_gap_m` when the mesh could not be built.
    pub fn object_true_gap_m(&self) -> Real {
        let Some(mesh) = &self.object_mesh else {
            return self.object_gap_m();
        };
        let pose = self.world.bodies[self.object].position();
        (0..self.kinematic.len())
            .map(|i| self.gap_from_shape_m(pose, mesh.as_ref(), i))
            .fold(Real::MAX, Real::min)
    }

    fn gap_from_shape_m(&self, pose: &Pose, shape: &dyn Shape, i: usize) -> Real {
        self.kinematic[i]
            .1
            .iter()
            .filter_map(|&c| {
                let k = &self.world.colliders[c];
                parry3d_f64::query::distance(pose, shape, k.position(), k.shape())
                    .ok()
                    .map(|d| d.distance)
            })
            .fold(Real::MAX, Real::min)
    }

    /// Whether what of the object the gripper touches lies within `max_m` of any kinematic
    /// body's shape.
    pub fn gripper_within(&self, max_m: Real) -> bool {
        (0..self.kinematic.len()).any(|i| self.body_within(i, max_m))
    }

    /// Whether what of the object the gripper touches lies within `max_m` of kinematic body
    /// `i`'s shapes: a query that stops at `max_m`, much cheaper on a mesh than
    /// [`Self::gap_to_body_m`].
    pub fn body_within(&self, i: usize, max_m: Real) -> bool {
        let oc = &self.world.colliders[self.touch_collider];
        self.kinematic[i].1.iter().any(|&c| {
            let k = &self.world.colliders[c];
            match parry3d_f64::query::closest_points(
                oc.position(),
                oc.shape(),
                k.position(),
                k.shape(),
                max_m,
            ) {
                Ok(parry3d_f64::query::ClosestPoints::Disjoint) => false,
                Ok(_) => true,
                Err(_) => {
                    parry3d_f64::query::distance(oc.position(), oc.shape(), k.position(), k.shape())
                        .is_ok_and(|d| d.distance <= max_m)
                }
            }
        })
    }

    /// Whether the object touches any kinematic body.
    pub fn object_on_kinematic(&self) -> bool {
        self.kinematic.iter().any(|(_, cs)| {
            cs.iter().any(|&c| {
                self.world
                    .narrow_phase
                    .contact_pair(self.touch_collider, c)
                    .is_some_and(|p| p.has_any_active_contact())
            })
        })
    }
}

/// The radius of the balls at the object's convex hull's vertices that touch its supports
/// (the table, the support box), metres: the object stands this much higher than its mesh.
const FOOT_BALL_RADIUS_M: Real = 2e-4;

/// The hull's vertices are thinned to one ball per this distance (each kept vertex at least
/// this far from those kept before it), metres.
const FOOT_SPACING_M: Real = 0.005;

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

/// The gripper of a plan's arm as the replay moves it: the arm's joints in the model, the
/// gripper's links (one kinematic body each), and which of them are each finger.
struct Rig<'a> {
    planner: &'a Planner,
    plan: &'a Plan,
    arm_joints: Vec<usize>,
    /// The whole joint vector, the arm's joints and fingers rewritten at each pose.
    q_full: Vec<Real>,
    moving: Vec<usize>,
    /// Each finger's bodies (the finger and its tip): `_l_finger*` and `_r_finger*`.
    finger_sides: [Vec<usize>; 2],
    /// The opening the finger joints of `q_full` were last set to.
    fingers_at_m: Option<Real>,
}

impl<'a> Rig<'a> {
    fn new(planner: &'a Planner, plan: &'a Plan) -> Result<Self, String> {
        let model = &*planner.model;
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
        let first = *arm_joints.first().ok_or("the plan has no joints")?;
        let moving = gripper_links(model, first);
        let side = |name: &str| -> Vec<usize> {
            (0..moving.len())
                .filter(|&i| model.links[moving[i]].name.contains(name))
                .collect()
        };
        let finger_sides = [side("_l_finger"), side("_r_finger")];
        Ok(Rig {
            planner,
            plan,
            q_full: resting_joints(model, &plan.arm, plan.gripper.opening_m),
            arm_joints,
            moving,
            finger_sides,
            fingers_at_m: None,
        })
    }

    /// The gripper bodies' poses at `t_s` along the trajectory with the fingers at `opening_m`.
    fn poses(&mut self, t_s: Real, opening_m: Real) -> Vec<Iso3> {
        let model = &*self.planner.model;
        for (&j, v) in self.arm_joints.iter().zip(joints_at(self.plan, t_s)) {
            self.q_full[j] = v;
        }
        if self.fingers_at_m != Some(opening_m) {
            if let Ok(fv) = gripper::finger_joint_values(model, &self.plan.arm, opening_m) {
                for (j, v) in fv {
                    self.q_full[j] = v;
                }
            }
            self.fingers_at_m = Some(opening_m);
        }
        let all = self.planner.collision.link_poses(model, &self.q_full);
        self.moving.iter().map(|&l| all[l]).collect()
    }

    /// Each gripper body's collision shapes in its frame.
    fn shapes(&self) -> Vec<Vec<(Iso3, SharedShape)>> {
        self.moving
            .iter()
            .map(|&l| {
                self.planner
                    .collision
                    .link_shapes(l)
                    .into_iter()
                    .map(|(p, s, _)| (p, s))
                    .collect()
            })
            .collect()
    }

    /// Whether both fingers touch the object (within half a millimetre).
    fn both_fingers_touch(&self, w: &HookWorld) -> bool {
        self.finger_sides
            .iter()
            .all(|side| side.iter().any(|&i| w.body_within(i, 5e-4)))
    }
}

/// The start and end times of a plan's segment, seconds.
fn segment_times(plan: &Plan, name: &str) -> Option<(Real, Real)> {
    plan.segments.iter().find(|s| s.name == name).map(|s| {
        (
            plan.trajectory.points[s.first_point].time_from_start_s,
            plan.trajectory.points[s.last_point].time_from_start_s,
        )
    })
}

/// Steps the world with the gripper at `poses`, and samples the trace every 0.1 s.
struct Tracer {
    every: usize,
    support_z: Real,
    k: usize,
    samples: Vec<TraceSample>,
}

impl Tracer {
    fn step(&mut self, w: &mut HookWorld, poses: &[Iso3], t_s: Real, phase: &'static str) {
        w.step(poses);
        self.k += 1;
        if self.k.is_multiple_of(self.every) {
            let c = w.object_centre();
            let gap_m = w.object_gap_m();
            self.samples.push(TraceSample {
                t_s,
                phase,
                object_centre: [c.x, c.y, c.z],
                above_support_m: w.object_bottom_z() - self.support_z,
                gap_m,
                true_gap_m: if w.touches_true_mesh {
                    gap_m
                } else {
                    w.object_true_gap_m()
                },
            });
        }
    }
}

/// The trajectory from `t0` to its end `t1`: the insertion, for a cage the gripper's guarded close
/// (until both fingers touch, then a squeeze), the lift; a held ring let go when the lifting
/// finger reaches it. Returns the fingers' final opening.
fn run_trajectory(
    rig: &mut Rig<'_>,
    w: &mut HookWorld,
    tr: &mut Tracer,
    (t0, t1): (Real, Real),
    held_ring: bool,
    opts: &PhysicsOptions,
) -> Real {
    let plan = rig.plan;
    let lift_from_s = segment_times(plan, "lift").map_or(t1, |s| s.0);
    let close = segment_times(plan, "close");
    let mut opening_m = plan.gripper.opening_m;
    let mut closing = close.is_some();
    let mut held = held_ring;
    let mut t = t0;
    while t < t1 {
        t = (t + opts.dt_s).min(t1);
        if closing && close.is_some_and(|c| t >= c.0) {
            if rig.both_fingers_touch(w) || opening_m <= 0.0 {
                opening_m = (opening_m - opts.squeeze_m).max(0.0);
                closing = false;
            } else {
                opening_m = (opening_m - opts.close_speed_m_s * opts.dt_s).max(0.0);
            }
        }
        let poses = rig.poses(t, opening_m);
        let phase = if t >= lift_from_s {
            "lift"
        } else if close.is_some_and(|c| t >= c.0) {
            "close"
        } else {
            "insert"
        };
        tr.step(w, &poses, t - t0, phase);
        if held && t >= lift_from_s && w.gripper_within(RELEASE_GAP_M) {
            held = false;
            w.hold_object(false);
        }
    }
    opening_m
}

/// The shake: the gripper at `end` moved sinusoidally along x, y and z in turn, then a rest of
/// `settle_s`; the trace's time goes on from `t_s`.
fn shake(w: &mut HookWorld, tr: &mut Tracer, end: &[Iso3], mut t_s: Real, opts: &PhysicsOptions) {
    let period_steps = (1.0 / (opts.shake_hz * opts.dt_s)).round().max(1.0) as usize;
    for axis in 0..3 {
        for i in 1..=period_steps * opts.shake_cycles {
            let phase = std::f64::consts::TAU * i as Real / period_steps as Real;
            let mut d = [0.0; 3];
            d[axis] = opts.shake_amplitude_m * phase.sin();
            let shaken: Vec<Iso3> = end
                .iter()
                .map(|p| Iso3::translation(d[0], d[1], d[2]) * p)
                .collect();
            t_s += opts.dt_s;
            tr.step(w, &shaken, t_s, "shake");
        }
    }
    for _ in 0..(opts.settle_s / opts.dt_s).round() as usize {
        t_s += opts.dt_s;
        tr.step(w, end, t_s, "after shake");
    }
}

/// Replays `plan` on `scene` (its target `objects[0]`) and judges whether the object is hooked,
/// held through the shake, and for a cage plan caged.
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
    let mut rig = Rig::new(planner, plan)?;
    let (t0, _) = segment_times(plan, "insert").ok_or("the plan has no insertion")?;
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
    let start = rig.poses(t0, plan.gripper.opening_m);
    let (mut w, parts) = HookWorld::new(
        (&points, &triangles),
        mass_kg(target.kind),
        support_shapes(scene),
        obstacle_shapes(scene),
        rig.shapes(),
        &start,
        opts,
    );
    // A ring stands on its edge, tilted, as no real ring does unsupported: it is held where
    // it stands (as on a stand) until, in the lift, the finger reaches it.
    let held_ring = target.kind == ObjectKind::Ring;
    w.hold_object(held_ring);
    for _ in 0..(opts.settle_s / opts.dt_s).round() as usize {
        w.step(&start);
    }
    let rest_z = w.object_bottom_z();
    let mut tr = Tracer {
        every: (0.1 / opts.dt_s).round().max(1.0) as usize,
        support_z,
        k: 0,
        samples: Vec::new(),
    };
    let opening_m = run_trajectory(&mut rig, &mut w, &mut tr, (t0, t1), held_ring, opts);
    let end = rig.poses(t1, opening_m);
    let mut t_s = t1 - t0;
    for _ in 0..(opts.hold_s / opts.dt_s).round() as usize {
        t_s += opts.dt_s;
        tr.step(&mut w, &end, t_s, "hold");
    }
    let bottom = w.object_bottom_z();
    let on_finger = w.object_on_kinematic();
    let above_support_m = bottom - support_z;
    shake(&mut w, &mut tr, &end, t_s, opts);
    let above_after = w.object_bottom_z() - support_z;
    let held_after_shake = w.object_on_kinematic() && above_after > opts.off_support_m;
    let hooked = on_finger && above_support_m > opts.off_support_m;
    let cage = segment_times(plan, "close").is_some();
    Ok(HookOutcome {
        hooked,
        lifted_m: bottom - rest_z,
        above_support_m,
        on_finger,
        convex_parts: parts,
        steps: w.steps,
        sim_ms: started.elapsed().as_secs_f64() * 1e3,
        closed_opening_m: cage.then_some(opening_m),
        held_after_shake,
        above_support_after_shake_m: above_after,
        caged: cage.then_some(hooked && held_after_shake),
        trace: tr.samples,
    })
}

/// Object `k`'s triangles of the scene mesh, its vertices welded (the generator's parts each
/// have their own).
fn object_mesh(scene: &Scene, k: usize) -> (Vec<Point>, Vec<[u32; 3]>) {
    crate::synth::mesh::weld(
        &scene.mesh.vertices,
        &scene.mesh.triangles[scene.objects[k].triangles.clone()],
    )
}

/// What the target can stand on: the table top (2 cm thick, over its extent), and the box it
/// is raised on (the scene's `objects[1]` then) as a cuboid.
fn support_shapes(scene: &Scene) -> Vec<(Iso3, SharedShape)> {
    let e = scene.table_extent_m;
    let mut out = vec![(
        Iso3::translation(
            0.5 * (e[0] + e[1]),
            0.5 * (e[2] + e[3]),
            scene.table_z_m - 0.01,
        ),
        SharedShape::cuboid(0.5 * (e[1] - e[0]), 0.5 * (e[3] - e[2]), 0.01),
    )];
    if let Some((centre, size)) = scene.support_box_centred() {
        out.push((
            centre,
            SharedShape::cuboid(0.5 * size[0], 0.5 * size[1], 0.5 * size[2]),
        ));
    }
    out
}

/// Every other object but the target, as its triangle mesh (the support box is in
/// [`support_shapes`]).
fn obstacle_shapes(scene: &Scene) -> Vec<(Iso3, SharedShape)> {
    let first = 1 + usize::from(scene.support_box.is_some());
    let mut out = Vec::new();
    for k in first..scene.objects.len() {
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
        ring_on_pitched_bar(0.0, &PhysicsOptions::default())
    }

    /// [`ring_on_bar`] with the bar and the ring turned together about the bar's centre, the
    /// bar's +x end `pitch_down_rad` below the horizontal (negative: above).
    fn ring_on_pitched_bar(pitch_down_rad: Real, opts: &PhysicsOptions) -> (HookWorld, Iso3) {
        let ring = crate::synth::mesh::torus(0.04, 0.006, None, 48, 16);
        let bar_z = 0.30 + 0.04 - 0.006 - 0.0101;
        let pitch = Iso3::translation(0.0, 0.0, bar_z)
            * Iso3::rotation(nalgebra::Vector3::y() * pitch_down_rad)
            * Iso3::translation(0.0, 0.0, -bar_z);
        // The ring's axis along x (the bar's), its centre 4 cm below the bar's top.
        let pose = pitch
            * Iso3::from_parts(
                nalgebra::Translation3::new(0.0, 0.0, 0.30),
                nalgebra::UnitQuaternion::from_axis_angle(
                    &nalgebra::Vector3::y_axis(),
                    std::f64::consts::FRAC_PI_2,
                ),
            );
        let placed = ring.transformed(&pose);
        let bar_pose = pitch * Iso3::translation(0.0, 0.0, bar_z);
        let bar = vec![(Iso3::identity(), SharedShape::cuboid(0.10, 0.0075, 0.01))];
        let (w, parts) = HookWorld::new(
            (&placed.vertices, &placed.triangles),
            0.08,
            vec![],
            vec![],
            vec![bar],
            &[bar_pose],
            opts,
        );
        assert!(parts > 4, "a torus needs several convex parts, got {parts}");
        (w, bar_pose)
    }

    /// Why the lift turns the finger tip up: a ring hung on a fixed bar that points 30 degrees
    /// down (steeper than friction 0.5 holds, 26.6 degrees) slides off its tip within 2 s;
    /// on the same bar pointing 20 degrees up it stays on, no nearer the tip than it started
    /// (it settles from the turned pose it is placed in towards the bar's root).
    #[test]
    fn a_ring_slides_off_a_finger_pointing_down_and_stays_on_one_pointing_up() {
        let hang = |pitch_down_deg: Real| {
            let (mut w, bar) =
                ring_on_pitched_bar(pitch_down_deg.to_radians(), &PhysicsOptions::default());
            let start = w.object_centre();
            for _ in 0..480 {
                w.step(&[bar]);
            }
            (start, w.object_centre(), w.object_on_kinematic())
        };
        let (start, end, on) = hang(30.0);
        assert!(
            !on && end.z < start.z - 0.2,
            "down: from {start:?} to {end:?}"
        );
        let (start, end, on) = hang(-20.0);
        assert!(on, "up: the ring left the bar");
        assert!(end.x < start.x + 0.005, "up: from {start:?} to {end:?}");
        assert!(end.z > start.z - 0.02, "up: from {start:?} to {end:?}");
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

    /// A cylinder (one convex part) and a cup (20-odd parts) standing on a floor, nothing
    /// touching them, stay where they stand for 3 s. Touching the floor through a convex
    /// polyhedron (a 24- or 48-sided base), they rocked at up to 2 rad/s and walked 15-24 mm.
    #[test]
    fn an_object_standing_on_its_support_stays_put() {
        let floor = (
            Iso3::translation(0.0, 0.0, -0.01),
            SharedShape::cuboid(0.5, 0.5, 0.01),
        );
        let far = Iso3::translation(5.0, 0.0, 0.0);
        for (name, m) in [
            ("cylinder", crate::synth::mesh::cylinder(0.042, 0.1, 48)),
            ("cup", crate::synth::mesh::cup(0.045, 0.1, 0.004, 0.006, 48)),
        ] {
            let (mut w, _) = HookWorld::new(
                (&m.vertices, &m.triangles),
                0.3,
                vec![floor.clone()],
                vec![],
                vec![vec![(
                    Iso3::identity(),
                    SharedShape::cuboid(0.01, 0.01, 0.01),
                )]],
                &[far],
                &PhysicsOptions::default(),
            );
            let start = w.object_centre();
            for _ in 0..720 {
                w.step(&[far]);
            }
            let moved_m = (w.object_centre() - start).norm();
            assert!(moved_m < 1e-3, "the {name} moved {:.1} mm", moved_m * 1e3);
        }
    }

    /// A ring lying flat on a fixed floor, a kinematic peg standing in its hole 1 mm from the
    /// inner rim and then moved 3 cm into it in 0.5 s: the peg drags the ring along. With
    /// rapier's contact recycling on, a pair with a contact within the prediction distance keeps
    /// its contacts until the pose drifts 5 cm, and the peg passes through the rim (as a finger
    /// passed through a mug's handle, insertion seed 40003).
    #[test]
    fn a_finger_moving_into_a_resting_ring_drags_it() {
        let ring = crate::synth::mesh::torus(0.04, 0.006, None, 48, 16)
            .transformed(&Iso3::translation(0.0, 0.0, 0.0061));
        let floor = (
            Iso3::translation(0.0, 0.0, -0.01),
            SharedShape::cuboid(0.5, 0.5, 0.01),
        );
        let peg = vec![(Iso3::identity(), SharedShape::cuboid(0.0075, 0.0075, 0.03))];
        // The inner rim at x = 0.034; the peg's face 1 mm short of it.
        let x_start = 0.034 - 0.0075 - 0.001;
        let peg_at = |x: Real| Iso3::translation(x, 0.0, 0.035);
        let (mut w, _) = HookWorld::new(
            (&ring.vertices, &ring.triangles),
            0.08,
            vec![floor],
            vec![],
            vec![peg],
            &[peg_at(x_start)],
            &PhysicsOptions::default(),
        );
        for _ in 0..60 {
            w.step(&[peg_at(x_start)]);
        }
        let x0 = w.object_centre().x;
        for i in 1..=120 {
            w.step(&[peg_at(x_start + 0.03 * i as Real / 120.0)]);
        }
        let moved = w.object_centre().x - x0;
        assert!(
            moved > 0.02,
            "the ring moved {moved:.3} m with a peg moved 0.03 m into its rim"
        );
    }

    /// The true mesh is posed with the object: with the bar touching the decomposition and
    /// the ring hanging on it, both gaps are about 0; with the bar lowered 2 cm inside the held
    /// ring's hole, both are 1.5-2 cm (the bar's corners nearest the inner rim), the
    /// decomposition's within its voxels (resolution 48 over the 9 cm ring: 2 mm) of the mesh's.
    #[test]
    fn the_gap_to_the_true_mesh_follows_the_object() {
        let touch_hulls = PhysicsOptions {
            gripper_touches_true_mesh: false,
            ..Default::default()
        };
        let (mut w, bar) = ring_on_pitched_bar(0.0, &touch_hulls);
        for _ in 0..240 {
            w.step(&[bar]);
        }
        assert!(w.object_gap_m() < 1e-3, "{}", w.object_gap_m());
        assert!(w.object_true_gap_m() < 2e-3, "{}", w.object_true_gap_m());
        w.hold_object(true);
        for i in 1..=24 {
            w.step(&[Iso3::translation(0.0, 0.0, -0.02 * i as Real / 24.0) * bar]);
        }
        let (gap, true_gap) = (w.object_gap_m(), w.object_true_gap_m());
        assert!((0.012..0.022).contains(&gap), "{gap}");
        assert!((true_gap - gap).abs() < 2e-3, "{true_gap} against {gap}");
    }

    /// A thin peg held in a resting ring's hole, 0.5 mm from its true inner rim, at 8 places
    /// round it: touching the decomposition, the peg overlaps a convex part, which spans the
    /// concave inner rim by a chord, at some of them (gap 0); touching the true mesh, the gap
    /// is the half millimetre and the ring does not move across the floor at any of them (the
    /// mesh kept whole: simplified, the rim may come up to the tolerance nearer).
    #[test]
    fn the_gripper_touches_the_true_surface_not_the_decompositions_bulge() {
        let ring = crate::synth::mesh::torus(0.04, 0.006, None, 48, 16)
            .transformed(&Iso3::translation(0.0, 0.0, 0.0061));
        let floor = (
            Iso3::translation(0.0, 0.0, -0.01),
            SharedShape::cuboid(0.5, 0.5, 0.01),
        );
        // Radial, across and vertical half extents: 2 mm across, so that its face's corners
        // keep the half millimetre from the curved rim too.
        let half_m = [0.0075, 0.002, 0.005];
        let inner_m = 0.034;
        let run = |azimuth_rad: Real, opts: &PhysicsOptions| {
            // The peg's face 0.5 mm inside the inner rim, facing it.
            let r = inner_m - 0.0005 - half_m[0];
            let peg_pose = Iso3::from_parts(
                nalgebra::Translation3::new(r * azimuth_rad.cos(), r * azimuth_rad.sin(), 0.0061),
                nalgebra::UnitQuaternion::from_axis_angle(
                    &nalgebra::Vector3::z_axis(),
                    azimuth_rad,
                ),
            );
            let peg = vec![(
                Iso3::identity(),
                SharedShape::cuboid(half_m[0], half_m[1], half_m[2]),
            )];
            let (mut w, _) = HookWorld::new(
                (&ring.vertices, &ring.triangles),
                0.08,
                vec![floor.clone()],
                vec![],
                vec![peg],
                &[peg_pose],
                opts,
            );
            let gap = w.object_gap_m();
            let start = w.object_centre();
            for _ in 0..120 {
                w.step(&[peg_pose]);
            }
            let d = w.object_centre() - start;
            (gap, d.x.hypot(d.y))
        };
        let touch_hulls = PhysicsOptions {
            gripper_touches_true_mesh: false,
            ..Default::default()
        };
        let azimuths: Vec<Real> = (0..8)
            .map(|k| k as Real * std::f64::consts::TAU / 8.0 + 0.1)
            .collect();
        let overlapped = azimuths
            .iter()
            .filter(|&&a| run(a, &touch_hulls).0 < 1e-4)
            .count();
        assert!(overlapped > 0, "no part of the decomposition bulges 0.5 mm");
        // Every triangle: the default simplification may move the rim up to its tolerance
        // (0.3 mm) towards the peg.
        let touch_mesh = PhysicsOptions {
            gripper_touches_true_mesh: true,
            true_mesh_tolerance_m: 0.0,
            ..Default::default()
        };
        for &a in &azimuths {
            let (gap, moved) = run(a, &touch_mesh);
            assert!((gap - 0.0005).abs() < 3e-4, "gap {gap} at {a}");
            assert!(moved < 1e-4, "the ring moved {moved} m at {a}");
        }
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
