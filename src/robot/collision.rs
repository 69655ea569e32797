//! The collision model: every link's collision shapes (primitives as they are, meshes as their
//! convex hulls) posed by forward kinematics over the whole tree, with parry; self-collision
//! filtered by an allowed-collision matrix built the way MoveIt's setup assistant builds one
//! (adjacent links, and pairs never or always in contact over many random configurations); and
//! an environment of boxes (table, objects) and padded points (the target object).
//!
//! parry works on glam types: every conversion from our nalgebra poses is in [`to_pose`].

use std::collections::HashSet;

use parry3d_f64::math::{Pose, Rotation, Vector};
use parry3d_f64::shape::{Ball, ConvexPolyhedron, Cuboid, Cylinder, SharedShape};
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;

use crate::geometry::{Iso3, Point, Real};
use crate::robot::model::{JointKind, RobotModel, Shape};

/// nalgebra pose to parry pose.
pub fn to_pose(p: &Iso3) -> Pose {
    let t = p.translation.vector;
    let q = p.rotation.quaternion();
    Pose::from_parts(
        Vector::new(t.x, t.y, t.z),
        Rotation::from_xyzw(q.i, q.j, q.k, q.w),
    )
}

struct LinkShape {
    link: usize,
    link_from_shape: Iso3,
    shape: SharedShape,
    /// Radius of a sphere around the shape's origin that contains it (for quick rejection).
    radius_m: Real,
}

/// A robot's collision model with its allowed-collision matrix.
pub struct CollisionModel {
    shapes: Vec<LinkShape>,
    /// Joints in an order where every parent comes before its children.
    order: Vec<usize>,
    root: usize,
    /// Shape pairs that are checked for self-collision.
    pairs: Vec<(usize, usize)>,
    /// Link pairs allowed to touch (sorted indices), with the reason.
    pub allowed: Vec<(usize, usize, AllowReason)>,
}

/// Why a link pair is not checked.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum AllowReason {
    Adjacent,
    /// In contact in the default (all-zero) configuration.
    Default,
    Never,
    Always,
    /// Listed by hand in an SRDF (reason "User").
    User,
}

/// hpp-baxter's SRDF (BSD 2-clause, `data/baxter/srdf/LICENSE.hpp-baxter`): its hand-made
/// ("User") disabled pairs complete the sampled matrix, as a user of MoveIt's assistant would.
pub const BAXTER_SRDF: &str = include_str!("../../data/baxter/srdf/baxter_hpp.srdf");

/// The `disable_collisions` entries of an SRDF: (link1, link2, reason), with hpp-baxter's link
/// renames (`left_hand_link` and so on) mapped back to the URDF's names.
pub fn srdf_disabled_pairs(srdf: &str) -> Vec<(String, String, String)> {
    let attr = |line: &str, key: &str| -> Option<String> {
        let k = format!("{key}=\"");
        let start = line.find(&k)? + k.len();
        let end = line[start..].find('"')? + start;
        Some(line[start..end].to_string())
    };
    let rename = |n: String| -> String {
        for suffix in [
            "_hand_link",
            "_gripper_base_link",
            "_hand_camera_link",
            "_hand_range_link",
            "_hand_accelerometer_link",
        ] {
            if let Some(stem) = n.strip_suffix(suffix) {
                return format!("{stem}{}", suffix.trim_end_matches("_link"));
            }
        }
        n
    };
    srdf.lines()
        .filter(|l| l.contains("<disable_collisions"))
        .filter_map(|l| {
            Some((
                rename(attr(l, "link1")?),
                rename(attr(l, "link2")?),
                attr(l, "reason").unwrap_or_default(),
            ))
        })
        .collect()
}

/// A full joint vector: one value per joint of the model (fixed joints ignored).
pub type JointValues = Vec<Real>;

impl CollisionModel {
    /// Builds the shapes and the allowed-collision matrix from `samples` random configurations.
    pub fn new(model: &RobotModel, samples: usize, seed: u64) -> Self {
        let mut shapes = Vec::new();
        for (li, link) in model.links.iter().enumerate() {
            for c in &link.collisions {
                let (shape, local, radius) = match &c.shape {
                    Shape::Box { size_m } => {
                        let h = [size_m[0] / 2.0, size_m[1] / 2.0, size_m[2] / 2.0];
                        (
                            SharedShape::new(Cuboid::new(Vector::new(h[0], h[1], h[2]))),
                            Iso3::identity(),
                            (h[0] * h[0] + h[1] * h[1] + h[2] * h[2]).sqrt(),
                        )
                    }
                    Shape::Cylinder { radius_m, length_m } => {
                        // parry's cylinders run along y, URDF's along z.
                        let turn =
                            Iso3::rotation(nalgebra::Vector3::x() * std::f64::consts::FRAC_PI_2);
                        (
                            SharedShape::new(Cylinder::new(length_m / 2.0, *radius_m)),
                            turn,
                            (radius_m * radius_m + length_m * length_m / 4.0).sqrt(),
                        )
                    }
                    Shape::Sphere { radius_m } => (
                        SharedShape::new(Ball::new(*radius_m)),
                        Iso3::identity(),
                        *radius_m,
                    ),
                    Shape::Mesh { .. } => {
                        let pts: Vec<Vector> = c
                            .mesh_vertices
                            .iter()
                            .map(|v| Vector::new(v[0] as Real, v[1] as Real, v[2] as Real))
                            .collect();
                        let Some(hull) = ConvexPolyhedron::from_convex_hull(&pts) else {
                            continue;
                        };
                        let r = pts.iter().map(|p| p.length()).fold(0.0, Real::max);
                        (SharedShape::new(hull), Iso3::identity(), r)
                    }
                };
                shapes.push(LinkShape {
                    link: li,
                    link_from_shape: c.link_from_shape * local,
                    shape,
                    radius_m: radius,
                });
            }
        }
        // Topological order of joints from the root.
        let root = model
            .links
            .iter()
            .position(|l| l.parent_joint.is_none())
            .unwrap_or(0);
        let mut order = Vec::with_capacity(model.joints.len());
        let mut frontier = vec![root];
        while let Some(l) = frontier.pop() {
            for (ji, j) in model.joints.iter().enumerate() {
                if j.parent == l {
                    order.push(ji);
                    frontier.push(j.child);
                }
            }
        }
        let mut cm = CollisionModel {
            shapes,
            order,
            root,
            pairs: Vec::new(),
            allowed: Vec::new(),
        };
        cm.build_acm(model, samples, seed);
        cm
    }

    /// Poses of every link for the joint values (`q[j]` for joint `j`).
    pub fn link_poses(&self, model: &RobotModel, q: &[Real]) -> Vec<Iso3> {
        let mut poses = vec![Iso3::identity(); model.links.len()];
        poses[self.root] = Iso3::identity();
        for &ji in &self.order {
            let j = &model.joints[ji];
            let v = q.get(ji).copied().unwrap_or(0.0);
            let motion = match j.kind {
                JointKind::Fixed => Iso3::identity(),
                JointKind::Prismatic => {
                    Iso3::translation(j.axis[0] * v, j.axis[1] * v, j.axis[2] * v)
                }
                _ => Iso3::rotation(nalgebra::Vector3::from(j.axis) * v),
            };
            poses[j.child] = poses[j.parent] * j.parent_from_joint * motion;
        }
        poses
    }

    fn shape_pose(&self, s: usize, poses: &[Iso3]) -> Iso3 {
        poses[self.shapes[s].link] * self.shapes[s].link_from_shape
    }

    fn pair_hits(&self, a: usize, b: usize, poses: &[Iso3]) -> bool {
        let (pa, pb) = (self.shape_pose(a, poses), self.shape_pose(b, poses));
        let d = (pa.translation.vector - pb.translation.vector).norm();
        if d > self.shapes[a].radius_m + self.shapes[b].radius_m {
            return false;
        }
        parry3d_f64::query::intersection_test(
            &to_pose(&pa),
            self.shapes[a].shape.as_ref(),
            &to_pose(&pb),
            self.shapes[b].shape.as_ref(),
        )
        .map(|r| r.intersecting)
        .unwrap_or(false)
    }

    fn build_acm(&mut self, model: &RobotModel, samples: usize, seed: u64) {
        let n = self.shapes.len();
        let mut allowed: HashSet<(usize, usize)> = HashSet::new();
        let mut reasons = Vec::new();
        // Adjacent: a link and the nearest ancestor that has geometry.
        let has_geom: HashSet<usize> = self.shapes.iter().map(|s| s.link).collect();
        for &l in &has_geom {
            let mut cur = l;
            while let Some(j) = model.links[cur].parent_joint {
                cur = model.joints[j].parent;
                if has_geom.contains(&cur) {
                    let key = (l.min(cur), l.max(cur));
                    if allowed.insert(key) {
                        reasons.push((key.0, key.1, AllowReason::Adjacent));
                    }
                    break;
                }
            }
        }
        // Shapes of each link, listed once (the sampling loop asks for them for every pair).
        let mut by_link: Vec<Vec<usize>> = vec![Vec::new(); model.links.len()];
        for s in 0..n {
            by_link[self.shapes[s].link].push(s);
        }
        let shapes_of = |l: usize| -> &[usize] { &by_link[l] };
        // Candidate link pairs, then sampling.
        let mut link_pairs: Vec<(usize, usize)> = Vec::new();
        let links: Vec<usize> = {
            let mut v: Vec<usize> = has_geom.iter().copied().collect();
            v.sort_unstable();
            v
        };
        for (i, &a) in links.iter().enumerate() {
            for &b in &links[i + 1..] {
                if !allowed.contains(&(a, b)) {
                    link_pairs.push((a, b));
                }
            }
        }
        // In contact in the default configuration (closed fingers, a shoulder against the
        // torso's hull): allowed, as MoveIt's assistant does.
        let zero = self.link_poses(model, &vec![0.0; model.joints.len()]);
        link_pairs.retain(|&(a, b)| {
            let hit = shapes_of(a)
                .iter()
                .any(|&sa| shapes_of(b).iter().any(|&sb| self.pair_hits(sa, sb, &zero)));
            if hit {
                reasons.push((a, b, AllowReason::Default));
            }
            !hit
        });
        let mut hits = vec![0usize; link_pairs.len()];
        let mut rng = Pcg64Mcg::seed_from_u64(seed);
        for _ in 0..samples {
            let q: Vec<Real> = model
                .joints
                .iter()
                .map(|j| match j.kind {
                    JointKind::Fixed => 0.0,
                    JointKind::Continuous => {
                        rng.random_range(-std::f64::consts::PI..std::f64::consts::PI)
                    }
                    _ => rng.random_range(j.limits.lower..=j.limits.upper),
                })
                .collect();
            let poses = self.link_poses(model, &q);
            for (k, &(a, b)) in link_pairs.iter().enumerate() {
                let hit = shapes_of(a).iter().any(|&sa| {
                    shapes_of(b)
                        .iter()
                        .any(|&sb| self.pair_hits(sa, sb, &poses))
                });
                hits[k] += hit as usize;
            }
        }
        for (k, &(a, b)) in link_pairs.iter().enumerate() {
            if samples > 0 && hits[k] == 0 {
                reasons.push((a, b, AllowReason::Never));
            } else if samples > 0 && hits[k] == samples {
                reasons.push((a, b, AllowReason::Always));
            } else {
                for &sa in shapes_of(a) {
                    for &sb in shapes_of(b) {
                        self.pairs.push((sa, sb));
                    }
                }
            }
        }
        reasons.sort_by_key(|r| (r.0, r.1));
        self.allowed = reasons;
    }

    /// Allows the listed link pairs (by name; unknown names are skipped), removing them from the
    /// checked pairs. Returns how many pairs were newly allowed.
    pub fn allow_pairs(
        &mut self,
        model: &RobotModel,
        pairs: &[(String, String)],
        reason: AllowReason,
    ) -> usize {
        let mut added = 0;
        for (a, b) in pairs {
            let (Some(la), Some(lb)) = (model.link(a), model.link(b)) else {
                continue;
            };
            let key = (la.min(lb), la.max(lb));
            if self.allowed.iter().any(|r| (r.0, r.1) == key) {
                continue;
            }
            let before = self.pairs.len();
            let shapes = &self.shapes;
            self.pairs.retain(|&(x, y)| {
                let (lx, ly) = (shapes[x].link, shapes[y].link);
                (lx.min(ly), lx.max(ly)) != key
            });
            if self.pairs.len() != before {
                self.allowed.push((key.0, key.1, reason));
                added += 1;
            }
        }
        added
    }

    /// Link pairs in self-collision for joint values `q` (names sorted within each pair).
    pub fn self_collisions(&self, model: &RobotModel, q: &[Real]) -> Vec<(String, String)> {
        let poses = self.link_poses(model, q);
        let mut out: Vec<(String, String)> = self
            .pairs
            .iter()
            .filter(|&&(a, b)| self.pair_hits(a, b, &poses))
            .map(|&(a, b)| {
                let (x, y) = (
                    &model.links[self.shapes[a].link].name,
                    &model.links[self.shapes[b].link].name,
                );
                if x < y {
                    (x.clone(), y.clone())
                } else {
                    (y.clone(), x.clone())
                }
            })
            .collect();
        out.sort();
        out.dedup();
        out
    }

    /// Number of shape pairs checked for self-collision.
    pub fn checked_pairs(&self) -> usize {
        self.pairs.len()
    }

    /// Links (names) that collide with the environment for joint values `q`, checking only
    /// the links in `links` (for example one arm's).
    pub fn environment_collisions(
        &self,
        model: &RobotModel,
        q: &[Real],
        links: &[usize],
        env: &Environment,
    ) -> Vec<String> {
        let poses = self.link_poses(model, q);
        let mut out = Vec::new();
        for (s, ls) in self.shapes.iter().enumerate() {
            if !links.contains(&ls.link) {
                continue;
            }
            let pose = self.shape_pose(s, &poses);
            if env.hits(&pose, ls.shape.as_ref(), ls.radius_m) {
                out.push(model.links[ls.link].name.clone());
            }
        }
        out.sort();
        out.dedup();
        out
    }

    /// True when `q` has no self-collision and none of `links` touches the environment.
    pub fn is_free(
        &self,
        model: &RobotModel,
        q: &[Real],
        links: &[usize],
        env: &Environment,
    ) -> bool {
        self.self_collisions(model, q).is_empty()
            && self.environment_collisions(model, q, links, env).is_empty()
    }

    /// Smallest distance (metres, 0 when touching) between the shapes of `links` and the
    /// environment's boxes and padded points, with the link's name.
    pub fn min_environment_distance(
        &self,
        model: &RobotModel,
        q: &[Real],
        links: &[usize],
        env: &Environment,
    ) -> Option<(Real, String)> {
        let poses = self.link_poses(model, q);
        let mut best: Option<(Real, String)> = None;
        for (s, ls) in self.shapes.iter().enumerate() {
            if !links.contains(&ls.link) {
                continue;
            }
            let pose = self.shape_pose(s, &poses);
            let d = env.distance(&pose, ls.shape.as_ref(), ls.radius_m);
            if best.as_ref().is_none_or(|b| d < b.0) {
                best = Some((d, model.links[ls.link].name.clone()));
            }
        }
        best
    }

    /// What collides at `q` for a motion of `links` only: self-collision pairs with at least one
    /// shape on a moving link (pairs between still links cannot change), and the moving links
    /// against the environment. Link poses are computed once. `None` when free.
    pub fn moving_hits(
        &self,
        model: &RobotModel,
        q: &[Real],
        links: &[usize],
        env: &Environment,
    ) -> Option<Vec<String>> {
        let poses = self.link_poses(model, q);
        let mut moving = vec![false; model.links.len()];
        for &l in links {
            if let Some(m) = moving.get_mut(l) {
                *m = true;
            }
        }
        let mut hit: Vec<String> = Vec::new();
        for &(a, b) in &self.pairs {
            let (la, lb) = (self.shapes[a].link, self.shapes[b].link);
            if !(moving[la] || moving[lb]) {
                continue;
            }
            if self.pair_hits(a, b, &poses) {
                hit.push(model.links[la].name.clone());
                hit.push(model.links[lb].name.clone());
                break;
            }
        }
        if hit.is_empty() {
            for (s, ls) in self.shapes.iter().enumerate() {
                if !moving[ls.link] {
                    continue;
                }
                let pose = self.shape_pose(s, &poses);
                if env.hits(&pose, ls.shape.as_ref(), ls.radius_m) {
                    hit.push(model.links[ls.link].name.clone());
                    hit.push("environment".into());
                    break;
                }
            }
        }
        if hit.is_empty() { None } else { Some(hit) }
    }

    /// Checks the straight joint-space segment from `q0` to `q1` at steps of at most
    /// `resolution_rad` (largest joint change per step), for a motion of `links` (see
    /// [`CollisionModel::moving_hits`]). Returns the fraction of the segment before the first
    /// colliding state and what collides there, or `Ok` when all are free.
    ///
    /// # Errors
    /// `(fraction, colliding link names)` at the first colliding state.
    pub fn segment_free(
        &self,
        model: &RobotModel,
        q0: &[Real],
        q1: &[Real],
        resolution_rad: Real,
        links: &[usize],
        env: &Environment,
    ) -> Result<(), (Real, Vec<String>)> {
        let span = q0
            .iter()
            .zip(q1)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, Real::max);
        let steps = ((span / resolution_rad.max(1e-6)).ceil() as usize).max(1);
        let mut q = q0.to_vec();
        for k in 0..=steps {
            let t = k as Real / steps as Real;
            for (v, (a, b)) in q.iter_mut().zip(q0.iter().zip(q1)) {
                *v = a + t * (b - a);
            }
            if let Some(mut hit) = self.moving_hits(model, &q, links, env) {
                hit.sort();
                hit.dedup();
                return Err((t, hit));
            }
        }
        Ok(())
    }

    /// The collision shapes of a link: (link_from_shape, shape, bounding radius).
    pub fn link_shapes(&self, link: usize) -> Vec<(Iso3, SharedShape, Real)> {
        self.shapes
            .iter()
            .filter(|s| s.link == link)
            .map(|s| (s.link_from_shape, s.shape.clone(), s.radius_m))
            .collect()
    }

    /// Number of collision shapes.
    pub fn shape_count(&self) -> usize {
        self.shapes.len()
    }
}

/// Obstacles around the robot, base frame: boxes (the table, other objects) and points with a
/// padding (the target object, so that a finger may pass close to it).
#[derive(Default)]
pub struct Environment {
    boxes: Vec<(Iso3, Cuboid, Real)>,
    points: Vec<Point>,
    point_padding_m: Real,
    /// Grid of the points for quick lookups.
    grid: PointGrid,
}

/// The points' cells, dense over their bounding box: cell `k`'s points are
/// `order[starts[k]..starts[k + 1]]` (a lookup is an index, not a hash: a shape's query visits
/// up to a few hundred cells, and hashing them was half the planner's time).
#[derive(Default)]
struct PointGrid {
    /// Base-frame corner of cell (0, 0, 0), metres.
    origin_m: [Real; 3],
    /// Cell edge, metres.
    cell_m: Real,
    dims: [usize; 3],
    starts: Vec<u32>,
    order: Vec<u32>,
}

/// The grid's cell edge, metres (grown for clouds so wide that cells would number more than
/// [`MAX_GRID_CELLS`]).
const GRID_M: Real = 0.05;
const MAX_GRID_CELLS: usize = 1 << 20;

impl PointGrid {
    fn new(points: &[Point]) -> Self {
        if points.is_empty() {
            return Self::default();
        }
        let mut lo = [Real::MAX; 3];
        let mut hi = [Real::MIN; 3];
        for p in points {
            for k in 0..3 {
                lo[k] = lo[k].min(p[k]);
                hi[k] = hi[k].max(p[k]);
            }
        }
        let mut cell_m = GRID_M;
        let dims = loop {
            let d = [0, 1, 2].map(|k| ((hi[k] - lo[k]) / cell_m).floor() as usize + 1);
            if d[0].saturating_mul(d[1]).saturating_mul(d[2]) <= MAX_GRID_CELLS {
                break d;
            }
            cell_m *= 2.0;
        };
        let cell_of = |p: &Point| {
            let c = [0, 1, 2].map(|k| (((p[k] - lo[k]) / cell_m) as usize).min(dims[k] - 1));
            (c[2] * dims[1] + c[1]) * dims[0] + c[0]
        };
        let n = dims[0] * dims[1] * dims[2];
        let mut starts = vec![0u32; n + 1];
        for p in points {
            starts[cell_of(p) + 1] += 1;
        }
        for k in 0..n {
            starts[k + 1] += starts[k];
        }
        let mut fill = starts.clone();
        let mut order = vec![0u32; points.len()];
        for (i, p) in points.iter().enumerate() {
            let c = cell_of(p);
            order[fill[c] as usize] = i as u32;
            fill[c] += 1;
        }
        Self {
            origin_m: lo,
            cell_m,
            dims,
            starts,
            order,
        }
    }

    /// Indices of the points in the cells that the axis-aligned cube of half-side `reach`
    /// around `c` touches, cell by cell, until `f` returns true; returns whether it did.
    fn any_near(
        &self,
        c: &nalgebra::Vector3<Real>,
        reach: Real,
        mut f: impl FnMut(u32) -> bool,
    ) -> bool {
        if self.order.is_empty() {
            return false;
        }
        let mut range = [(0usize, 0usize); 3];
        for k in 0..3 {
            let a = ((c[k] - reach - self.origin_m[k]) / self.cell_m).floor();
            let b = ((c[k] + reach - self.origin_m[k]) / self.cell_m).floor();
            if b < 0.0 || a >= self.dims[k] as Real {
                return false;
            }
            range[k] = (a.max(0.0) as usize, (b as usize).min(self.dims[k] - 1));
        }
        for iz in range[2].0..=range[2].1 {
            for iy in range[1].0..=range[1].1 {
                let row = (iz * self.dims[1] + iy) * self.dims[0];
                let from = self.starts[row + range[0].0] as usize;
                let to = self.starts[row + range[0].1 + 1] as usize;
                if self.order[from..to].iter().any(|&i| f(i)) {
                    return true;
                }
            }
        }
        false
    }
}

/// How far beyond a shape's bounding sphere distances to points are looked for, metres.
pub const POINT_REACH_M: Real = 0.05;

/// Base-frame x (metres) to which a level support plane is taken to continue towards the
/// robot: Baxter stands at the table, and its head camera, looking past the arms, does not see
/// the table's near edge, so a path that dips below the table's height there would otherwise
/// pass through it. 0.15 m is in front of the pedestal and behind every arm pose that reaches
/// the table.
pub const NEAR_TABLE_FROM_X_M: Real = 0.15;

impl Environment {
    /// Adds a box with its centre pose and full extents, grown by `padding_m` on every side.
    pub fn add_box(&mut self, base_from_box: Iso3, size_m: [Real; 3], padding_m: Real) {
        let h = [
            size_m[0] / 2.0 + padding_m,
            size_m[1] / 2.0 + padding_m,
            size_m[2] / 2.0 + padding_m,
        ];
        let r = (h[0] * h[0] + h[1] * h[1] + h[2] * h[2]).sqrt();
        self.boxes
            .push((base_from_box, Cuboid::new(Vector::new(h[0], h[1], h[2])), r));
    }

    /// The points (the target's, base frame).
    pub fn points(&self) -> &[Point] {
        &self.points
    }

    /// Sets the padded points (replacing earlier ones).
    pub fn set_points(&mut self, points: Vec<Point>, padding_m: Real) {
        self.grid = PointGrid::new(&points);
        self.points = points;
        self.point_padding_m = padding_m;
    }

    /// Adds padded points to those there are (with the same padding).
    pub fn extend_points(&mut self, more: impl IntoIterator<Item = Point>) {
        let before = self.points.len();
        self.points.extend(more);
        if self.points.len() > before {
            self.grid = PointGrid::new(&self.points);
        }
    }

    /// Number of shapes (boxes, and points as one shape each).
    pub fn shape_count(&self) -> usize {
        self.boxes.len() + self.points.len()
    }

    /// How many (padded) boxes contain the point `p` (base frame).
    pub fn boxes_containing(&self, p: &Point) -> usize {
        self.boxes
            .iter()
            .filter(|(pose, cub, _)| {
                let q = pose.inverse_transform_point(p);
                (0..3).all(|k| q[k].abs() <= cub.half_extents[k])
            })
            .count()
    }

    /// Distance from a posed shape (within `radius` of its origin) to the nearest box or padded
    /// point (0 when touching). Points farther than [`POINT_REACH_M`] beyond the radius are not
    /// looked at: the answer is then at most that.
    fn distance(&self, pose: &Iso3, shape: &dyn parry3d_f64::shape::Shape, radius: Real) -> Real {
        let pp = to_pose(pose);
        let mut best = Real::MAX;
        for (bp, cub, _) in &self.boxes {
            if let Ok(d) = parry3d_f64::query::distance(&pp, shape, &to_pose(bp), cub) {
                best = best.min(d.distance.max(0.0));
            }
        }
        if self.points.is_empty() {
            return best;
        }
        best = best.min(POINT_REACH_M);
        let c = pose.translation.vector;
        let reach = radius + self.point_padding_m + POINT_REACH_M;
        self.points_near(&c, reach, |p| {
            if (p.coords - c).norm() - radius - self.point_padding_m < best {
                let d = shape.distance_to_point(&pp, Vector::new(p.x, p.y, p.z), true)
                    - self.point_padding_m;
                best = best.min(d.max(0.0));
            }
            false
        });
        best
    }

    fn hits(&self, pose: &Iso3, shape: &dyn parry3d_f64::shape::Shape, radius: Real) -> bool {
        let pp = to_pose(pose);
        for (bp, cub, r) in &self.boxes {
            if (bp.translation.vector - pose.translation.vector).norm() > r + radius {
                continue;
            }
            // The shape's bounding sphere against the box itself (the table's bounding sphere
            // is a metre across and rejects nothing).
            let local = bp.inverse_transform_point(&Point::from(pose.translation.vector));
            let h = cub.half_extents;
            let out = nalgebra::Vector3::new(
                (local.x.abs() - h.x).max(0.0),
                (local.y.abs() - h.y).max(0.0),
                (local.z.abs() - h.z).max(0.0),
            );
            if out.norm() > radius {
                continue;
            }
            if parry3d_f64::query::intersection_test(&pp, shape, &to_pose(bp), cub)
                .map(|x| x.intersecting)
                .unwrap_or(false)
            {
                return true;
            }
        }
        if self.points.is_empty() {
            return false;
        }
        // Points within the shape's bounding sphere (grown by the padding), via the grid.
        let c = pose.translation.vector;
        let reach = radius + self.point_padding_m;
        self.points_near(&c, reach, |p| {
            (p.coords - c).norm() <= reach
                && shape.distance_to_point(&pp, Vector::new(p.x, p.y, p.z), true)
                    <= self.point_padding_m
        })
    }

    /// Calls `f` on every point in the grid cells that a sphere of `reach` around `c` touches,
    /// until `f` returns true; returns whether it did.
    fn points_near(
        &self,
        c: &nalgebra::Vector3<Real>,
        reach: Real,
        mut f: impl FnMut(&Point) -> bool,
    ) -> bool {
        self.grid
            .any_near(c, reach, |i| f(&self.points[i as usize]))
    }
}

/// Paddings of the obstacles taken from a detection, metres.
#[derive(Debug, Clone, Copy, serde::Serialize)]
pub struct EnvPaddings {
    /// Added to the table slab on every side.
    pub table_m: Real,
    /// Added to every other object's bounding box.
    pub objects_m: Real,
    /// Radius of the target object's points; `None` leaves the target out (the lift, which
    /// carries it).
    pub target_m: Option<Real>,
}

/// A full joint vector for the model with the given named values (others zero).
pub fn joint_values(model: &RobotModel, named: &[(&str, Real)]) -> JointValues {
    let mut q = vec![0.0; model.joints.len()];
    for (name, v) in named {
        if let Some(j) = model.joint(name) {
            q[j] = *v;
        }
    }
    q
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::robot::urdf::baxter;

    fn arm(prefix: &str, v: [Real; 7]) -> Vec<(String, Real)> {
        ["s0", "s1", "e0", "e1", "w0", "w1", "w2"]
            .iter()
            .zip(v)
            .map(|(j, x)| (format!("{prefix}_{j}"), x))
            .collect()
    }

    /// The matrix from 300 samples plus the SRDF's hand-made pairs.
    fn baxter_collision_model(m: &RobotModel) -> CollisionModel {
        let mut cm = CollisionModel::new(m, 300, 3);
        let user: Vec<(String, String)> = srdf_disabled_pairs(BAXTER_SRDF)
            .into_iter()
            .filter(|p| p.2 == "User")
            .map(|p| (p.0, p.1))
            .collect();
        cm.allow_pairs(m, &user, AllowReason::User);
        cm
    }

    #[test]
    fn baxter_self_collision_zero_untucked_and_crossed_forearms() {
        let m = baxter().unwrap();
        let cm = baxter_collision_model(&m);
        let named = |a: Vec<(String, Real)>| -> JointValues {
            let v: Vec<(&str, Real)> = a.iter().map(|(n, x)| (n.as_str(), *x)).collect();
            joint_values(&m, &v)
        };
        assert_eq!(
            cm.self_collisions(&m, &vec![0.0; m.joints.len()]),
            Vec::<(String, String)>::new()
        );
        let mut untucked = arm("left", [-0.08, -1.0, -1.19, 1.94, 0.67, 1.03, -0.50]);
        untucked.extend(arm("right", [0.08, -1.0, 1.19, 1.94, -0.67, 1.03, 0.50]));
        assert_eq!(
            cm.self_collisions(&m, &named(untucked)),
            Vec::<(String, String)>::new()
        );
        // Both arms swung in front of the body, forearms pushed through each other.
        let mut crossed = arm("left", [-1.2, -0.4, 0.0, 1.2, 0.0, 0.0, 0.0]);
        crossed.extend(arm("right", [1.2, -0.4, 0.0, 1.2, 0.0, 0.0, 0.0]));
        let hits = cm.self_collisions(&m, &named(crossed));
        assert!(
            hits.contains(&(
                "left_upper_forearm".to_string(),
                "right_upper_forearm".to_string()
            )),
            "{hits:?}"
        );
    }

    #[test]
    fn environment_boxes_and_padded_points() {
        let m = baxter().unwrap();
        let cm = baxter_collision_model(&m);
        let left: Vec<usize> = (0..m.links.len())
            .filter(|&l| {
                m.links[l].name.starts_with("left_") || m.links[l].name.starts_with("l_gripper")
            })
            .collect();
        let q = vec![0.0; m.joints.len()];
        let poses = cm.link_poses(&m, &q);
        let g = poses[m.link("l_gripper_l_finger").unwrap()]
            .translation
            .vector;
        let mut env = Environment::default();
        env.add_box(Iso3::translation(0.8, 0.0, -0.5), [0.6, 1.2, 0.05], 0.0);
        assert!(cm.environment_collisions(&m, &q, &left, &env).is_empty());
        let (d, _) = cm.min_environment_distance(&m, &q, &left, &env).unwrap();
        assert!(d > 0.05, "{d}");
        env.set_points(vec![Point::new(g.x, g.y, g.z)], 0.003);
        assert!(!cm.environment_collisions(&m, &q, &left, &env).is_empty());
        assert!(!cm.is_free(&m, &q, &left, &env));
        assert_eq!(
            cm.min_environment_distance(&m, &q, &left, &env).unwrap().0,
            0.0
        );
        // A segment that swings the arm into the point is caught part way, naming the link.
        let mut q0 = q.clone();
        q0[m.joint("left_s0").unwrap()] = 0.8;
        let err = cm.segment_free(&m, &q0, &q, 0.02, &left, &env).unwrap_err();
        assert!(err.0 > 0.0 && err.0 <= 1.0 && !err.1.is_empty(), "{err:?}");
    }

    #[test]
    fn the_point_grid_visits_every_point_within_reach_of_a_query() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_pcg::Pcg64::seed_from_u64(7);
        // A spread cloud (cells beyond the cap double their edge) and a compact one.
        for spread_m in [0.3, 400.0] {
            let points: Vec<Point> = (0..2000)
                .map(|_| {
                    Point::new(
                        rng.random_range(-spread_m..spread_m),
                        rng.random_range(-0.2 * spread_m..0.2 * spread_m),
                        rng.random_range(0.0..0.1),
                    )
                })
                .collect();
            let grid = PointGrid::new(&points);
            assert_eq!(grid.cell_m > GRID_M, spread_m > 1.0);
            for _ in 0..200 {
                let c = nalgebra::Vector3::new(
                    rng.random_range(-1.2 * spread_m..1.2 * spread_m),
                    rng.random_range(-0.3 * spread_m..0.3 * spread_m),
                    rng.random_range(-0.1..0.2),
                );
                let reach = rng.random_range(0.0..0.2 * spread_m.sqrt());
                let mut seen = vec![false; points.len()];
                assert!(!grid.any_near(&c, reach, |i| {
                    seen[i as usize] = true;
                    false
                }));
                for (i, p) in points.iter().enumerate() {
                    if (p.coords - c).norm() <= reach {
                        assert!(
                            seen[i],
                            "point {i} at {p} within {reach} m of {c} not visited"
                        );
                    }
                }
            }
        }
        assert!(!PointGrid::new(&[]).any_near(&nalgebra::Vector3::zeros(), 1.0, |_| true));
    }
}
