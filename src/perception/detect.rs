//! The perception pipeline: one cloud in, the table plane, object clusters and ranked
//! through-holes out, with per-stage timings. Pure and synchronous: no I/O, no globals.

use std::time::Instant;

use serde::Serialize;

use crate::geometry::{Iso3, Point, Real, Vec3};
use crate::perception::cloud::{DEFAULT_MAX_POINTS, Intrinsics, PointCloud};
use crate::perception::cluster::{Cluster, ClusterOptions, Clustering};
use crate::perception::error::DetectError;
use crate::perception::gaps::{GapOptions, ObjectGroup, fill_near_range, group_and_bridge};
use crate::perception::grid::Grid;
use crate::perception::holes::{
    Candidate, ComponentBodies, Hole, HoleContext, HoleOptions, RejectReason, analyse_loop,
};
use crate::perception::mesh2d::{ClusterMesh, Loop, MeshOptions, mesh_cluster};
use crate::perception::plane::{Plane, PlaneOptions, find_table};
use crate::perception::raster::on_two_threads;
use crate::perception::support::{Support, SupportOptions, find_raised_supports};

/// Every option of detection. `Default` gives the documented defaults.
#[derive(Debug, Clone, Serialize, Default)]
pub struct DetectOptions {
    pub max_points: MaxPoints,
    pub plane: PlaneOptions,
    pub cluster: ClusterOptions,
    pub support: SupportOptions,
    pub gaps: GapOptions,
    pub mesh: MeshOptions,
    pub hole: HoleOptions,
    /// Keep each cluster's outer outline in the result (for the SVG picture); off by default,
    /// since most callers do not draw.
    pub keep_outlines: bool,
}

/// Point limit of one cloud (default [`DEFAULT_MAX_POINTS`]).
#[derive(Debug, Clone, Copy, Serialize)]
pub struct MaxPoints(pub usize);

impl Default for MaxPoints {
    fn default() -> Self {
        MaxPoints(DEFAULT_MAX_POINTS)
    }
}

/// Where the scene is seen from and where the hand starts.
#[derive(Debug, Clone, Copy, Default)]
pub struct Viewpoint {
    /// Camera pose in the robot base frame, when known: gives the up prior and base-frame output.
    pub base_from_camera: Option<Iso3>,
    /// p_h of the paper's equation 1 in the camera frame; the camera origin when `None`.
    pub hand_camera: Option<Point>,
}

impl Viewpoint {
    /// A known camera pose; the hand start is the camera origin.
    pub fn from_camera(base_from_camera: Iso3) -> Self {
        Viewpoint {
            base_from_camera: Some(base_from_camera),
            hand_camera: None,
        }
    }
}

/// Per-stage wall time, milliseconds.
#[derive(Debug, Clone, Default, Serialize)]
pub struct Timings {
    /// Input checks (finite and infinite values, sizes).
    pub validate_ms: Real,
    pub organize_ms: Real,
    pub plane_ms: Real,
    pub clusters_ms: Real,
    /// Bridging, the near-range fill and the meshing (wall time; on two threads, the longer
    /// thread's meshing).
    pub mesh_ms: Real,
    /// The loops' analysis (on two threads, the rest of the wall time of meshing and loops).
    pub holes_ms: Real,
    pub total_ms: Real,
}

impl Timings {
    /// The stages by name, in pipeline order (`total` last).
    pub fn named(&self) -> [(&'static str, Real); 7] {
        [
            ("validate", self.validate_ms),
            ("organize", self.organize_ms),
            ("plane", self.plane_ms),
            ("clusters", self.clusters_ms),
            ("mesh", self.mesh_ms),
            ("holes", self.holes_ms),
            ("total", self.total_ms),
        ]
    }
}

/// A cloud's vital statistics.
#[derive(Debug, Clone, Serialize)]
pub struct CloudSummary {
    pub points: usize,
    pub finite_points: usize,
    pub width: usize,
    pub height: usize,
    pub organized_input: bool,
    pub intrinsics: Option<Intrinsics>,
}

/// Outer outlines of one object group in pixel coordinates, kept for drawing (see
/// [`DetectOptions::keep_outlines`]; holes and candidates carry their own contours).
#[derive(Debug, Clone, Serialize)]
pub struct ClusterLoops {
    pub cluster_id: usize,
    pub outer: Vec<Vec<[u32; 2]>>,
}

/// What detection found.
#[derive(Debug, Clone, Serialize)]
pub struct Detection {
    pub cloud: CloudSummary,
    /// The support plane the objects stand on (see [`crate::perception::plane`]).
    pub plane: Plane,
    /// Every plane extracted, with the numbers of the support-plane rule.
    pub planes: Vec<crate::perception::plane::PlaneFound>,
    /// Raised support surfaces (box tops with objects on them), taken out of the clusters
    /// like the table (see [`crate::perception::support`]).
    pub supports: Vec<Support>,
    pub clusters: Vec<Cluster>,
    /// Accepted holes, best first.
    pub holes: Vec<Hole>,
    /// Loops that were not accepted, each with its reason.
    pub candidates: Vec<Candidate>,
    pub timings_ms: Timings,
    #[serde(skip)]
    pub loops: Vec<ClusterLoops>,
}

fn ms(t: Instant) -> Real {
    t.elapsed().as_secs_f64() * 1e3
}

/// Runs detection on a cloud in the camera optical frame. The cloud is only read; an
/// unorganized cloud is first rasterized into a grid (see [`PointCloud::to_organized`]).
///
/// # Errors
/// [`DetectError::Cloud`] for invalid clouds, [`DetectError::NoPlane`] when no table is found,
/// [`DetectError::BadOption`] for out-of-range options.
pub fn detect(
    cloud: &PointCloud,
    opts: &DetectOptions,
    view: &Viewpoint,
) -> Result<Detection, DetectError> {
    detect_on_threads(cloud, opts, view, 2)
}

/// [`detect`], with the object groups meshed and their loops analysed on at most `mesh_threads`
/// threads (1 or 2).
fn detect_on_threads(
    cloud: &PointCloud,
    opts: &DetectOptions,
    view: &Viewpoint,
    mesh_threads: usize,
) -> Result<Detection, DetectError> {
    validate_options(opts)?;
    let t_all = Instant::now();
    // Values are checked without a pass of their own where possible: an organized cloud is
    // checked on a coarse sample first and fully in the cluster pass below; anything
    // suspicious falls back to the full check for its precise error.
    cloud.validate_shape(opts.max_points.0)?;
    // An unorganized cloud's values are checked where it is organized below.
    if cloud.is_organized() && !sample_looks_valid(cloud) {
        cloud.validate_values()?;
    }
    let validate_ms = ms(t_all);
    let (points_in, organized_input) = (cloud.points.len(), cloud.is_organized());
    let t = Instant::now();
    let owned;
    let grid: &PointCloud = if cloud.is_organized() {
        cloud
    } else {
        owned = cloud.validated_to_organized(opts.max_points.0)?;
        &owned
    };
    let intrinsics = grid.effective_intrinsics();

    let k = intrinsics.unwrap_or(Intrinsics::KINECT_V1);
    let pitch = 1.0 / (k.fx * k.fy).sqrt();
    let organize_ms = ms(t);

    let t = Instant::now();
    let mut popts = opts.plane.clone();
    if let (Some(b), None) = (view.base_from_camera, popts.up_in_camera) {
        popts.up_in_camera = Some(b.rotation.inverse() * crate::geometry::Vec3::z());
    }
    let search = find_table(grid, &popts).map_err(DetectError::NoPlane)?;
    let plane = search.table;
    let planes = search.extracted;
    let plane_ms = ms(t);

    let t = Instant::now();
    let first = Clustering::of(grid, &plane, &opts.cluster);
    let counts = first.counts;
    if counts.any_infinite {
        grid.validate_values()?;
    }
    let supports = find_raised_supports(
        grid,
        &plane,
        &first.clusters,
        pitch,
        opts.cluster.min_height_m,
        &opts.support,
    );
    let (clusters, mut label) = if supports.is_empty() {
        (first.clusters, first.label)
    } else {
        first.without_supports(grid, &plane, &opts.cluster, &supports)
    };
    let finite_points = counts.finite;
    let clusters_ms = ms(t);

    let t = Instant::now();
    let mut view_grid = Grid::new(grid);
    let groups = group_and_bridge(&mut view_grid, &clusters, &mut label, &k, &opts.gaps);
    let groups = fill_near_range(
        &mut view_grid,
        groups,
        &mut label,
        &plane,
        [opts.cluster.min_height_m, opts.cluster.max_height_m],
        &k,
        &opts.gaps,
    );
    let bridged = &view_grid;
    let mut mesh_ms = ms(t);

    let hand_camera = view.hand_camera.unwrap_or_else(Point::origin);
    let ctx = HoleContext {
        cloud: bridged,
        pitch,
        hand_camera,
        base_from_camera: view.base_from_camera,
        opts: &opts.hole,
        projector_fb_px_m: if opts.hole.depth_from_shadows {
            k.fx * opts.gaps.projector_baseline_m
        } else {
            0.0
        },
    };
    let (results, groups_mesh_ms, holes_ms) =
        analyse_groups(&ctx, &groups, &label, opts, mesh_threads);
    mesh_ms += groups_mesh_ms;
    let mut holes = Vec::new();
    let mut candidates = Vec::new();
    let mut loops = Vec::new();
    for r in results {
        holes.extend(r.holes);
        candidates.extend(r.candidates);
        loops.extend(r.loops);
    }
    holes.sort_by(|a, b| b.score.total_cmp(&a.score));
    for (i, h) in holes.iter_mut().enumerate() {
        h.id = i;
    }
    let total_ms = ms(t_all);
    Ok(Detection {
        cloud: CloudSummary {
            points: points_in,
            finite_points,
            width: grid.width,
            height: grid.height,
            organized_input,
            intrinsics,
        },
        plane,
        planes,
        supports,
        clusters,
        holes,
        candidates,
        timings_ms: Timings {
            validate_ms,
            organize_ms,
            plane_ms,
            clusters_ms,
            mesh_ms,
            holes_ms,
            total_ms,
        },
        loops,
    })
}

/// Each group meshed and its loops analysed, in group order, with the wall time of the meshing
/// and of the loops (ms). With two threads the groups are shared between them (the larger
/// first, each to the thread with less pixel area so far); each thread meshes its groups, then
/// analyses their inner loops (the longest first), then takes the loops of the other thread's
/// groups that it has not reached: one object often holds most of a scene's loops and its mesh
/// most of the meshing, and the other thread works through the rest meanwhile. Each loop's
/// outcome is put back in its group's loop order, so the output does not depend on the split.
fn analyse_groups(
    ctx: &HoleContext,
    groups: &[ObjectGroup],
    label: &[u32],
    opts: &DetectOptions,
    mesh_threads: usize,
) -> (Vec<GroupResult>, Real, Real) {
    use std::sync::OnceLock;
    use std::sync::atomic::{AtomicUsize, Ordering};
    let area = |g: &ObjectGroup| g.pixel_bbox.area();
    let total_area: usize = groups.iter().map(area).sum();
    let t = Instant::now();
    let mesh_of =
        |g: &ObjectGroup| mesh_cluster(ctx.cloud, &g.indices, g.pixel_bbox, ctx.pitch, &opts.mesh);
    let mut lists: [Vec<usize>; 2] = [Vec::new(), Vec::new()];
    if mesh_threads >= 2 && total_area >= PARALLEL_MESH_MIN_PX {
        let mut order: Vec<usize> = (0..groups.len()).collect();
        order.sort_by_key(|&i| std::cmp::Reverse(area(&groups[i])));
        let mut areas = [0, 0];
        for i in order {
            let k = usize::from(areas[0] > areas[1]);
            areas[k] += area(&groups[i]);
            lists[k].push(i);
        }
    } else {
        lists[0] = (0..groups.len()).collect();
    }
    let meshes: Vec<OnceLock<ClusterMesh>> = groups.iter().map(|_| OnceLock::new()).collect();
    let bodies: Vec<OnceLock<ComponentBodies>> = groups.iter().map(|_| OnceLock::new()).collect();
    let shares: [OnceLock<Vec<(usize, usize)>>; 2] = [OnceLock::new(), OnceLock::new()];
    let next = [AtomicUsize::new(0), AtomicUsize::new(0)];
    // Thread `k`: its groups meshed, then the loops of both shares, its own first. Its share
    // is published even if it unwinds, so that the other thread never waits for it in vain.
    let work = |k: usize| -> (Vec<LoopDone>, Real) {
        struct Publish<'a>(&'a OnceLock<Vec<(usize, usize)>>);
        impl Drop for Publish<'_> {
            fn drop(&mut self) {
                let _ = self.0.set(Vec::new());
            }
        }
        let publish = Publish(&shares[k]);
        let t = Instant::now();
        for &gi in &lists[k] {
            let mesh = meshes[gi].get_or_init(|| mesh_of(&groups[gi]));
            bodies[gi].get_or_init(|| ComponentBodies::new(mesh));
        }
        let meshed_ms = ms(t);
        let mut tasks: Vec<(usize, usize)> = Vec::new();
        for &gi in &lists[k] {
            if let Some(m) = meshes[gi].get() {
                let inner = m.loops.iter().enumerate();
                tasks.extend(
                    inner
                        .filter(|(_, l)| l.signed_area_px <= 0.0)
                        .map(|(li, _)| (gi, li)),
                );
            }
        }
        let len =
            |&(gi, li): &(usize, usize)| meshes[gi].get().map_or(0, |m| m.loops[li].vertices.len());
        tasks.sort_by_key(|task| std::cmp::Reverse(len(task)));
        let _ = publish.0.set(tasks);
        drop(publish);
        let mut done = Vec::new();
        for j in [k, 1 - k] {
            let share = shares[j].wait();
            loop {
                let i = next[j].fetch_add(1, Ordering::Relaxed);
                let Some(&(gi, li)) = share.get(i) else {
                    break;
                };
                let (Some(mesh), Some(b)) = (meshes[gi].get(), bodies[gi].get()) else {
                    continue;
                };
                done.push((
                    (gi, li),
                    inner_loop(ctx, b, &groups[gi], &mesh.loops[li], label),
                ));
            }
        }
        (done, meshed_ms)
    };
    let ((ra, ma), (rb, mb)) = if lists[1].is_empty() {
        // One thread: the second share is empty.
        let _ = shares[1].set(Vec::new());
        (work(0), (Vec::new(), 0.0))
    } else {
        on_two_threads(|| work(0), || work(1))
    };
    let mut outcomes: Vec<Vec<Option<LoopOutcome>>> = meshes
        .iter()
        .map(|m| m.get().map_or(0, |m| m.loops.len()))
        .map(|n| (0..n).map(|_| None).collect())
        .collect();
    for ((gi, li), r) in ra.into_iter().chain(rb) {
        outcomes[gi][li] = Some(r);
    }
    let results = groups
        .iter()
        .zip(&meshes)
        .zip(outcomes)
        .filter_map(|((g, mesh), out)| Some(group_result(ctx.cloud, g, mesh.get()?, out, opts)))
        .collect();
    let mesh_ms = ma.max(mb);
    (results, mesh_ms, ms(t) - mesh_ms)
}

/// Total pixel area of the groups' bounding boxes from which they are meshed and their loops
/// analysed on two threads (below it a thread costs more than it saves).
const PARALLEL_MESH_MIN_PX: usize = 20_000;

/// What one object group gave: its holes, the loops that were not, and its outlines.
struct GroupResult {
    holes: Vec<Hole>,
    candidates: Vec<Candidate>,
    loops: Option<ClusterLoops>,
}

/// An inner loop analysed: the hole it is, or the candidate it stays.
type LoopOutcome = Result<Hole, Box<Candidate>>;

/// A loop's outcome with its place: (group, index among the group's loops).
type LoopDone = ((usize, usize), LoopOutcome);

/// Analyses one inner loop of a group's mesh; the hole belongs to the cluster that holds most
/// of its contour.
fn inner_loop(
    ctx: &HoleContext<'_>,
    bodies: &ComponentBodies<'_>,
    g: &ObjectGroup,
    lp: &Loop,
    label: &[u32],
) -> LoopOutcome {
    let mut votes = std::collections::BTreeMap::new();
    for &v in &lp.vertices {
        let l = label[v as usize];
        if l != u32::MAX {
            *votes.entry(l).or_insert(0usize) += 1;
        }
    }
    let owner = votes
        .iter()
        .max_by_key(|(_, n)| **n)
        .map(|(l, _)| *l as usize)
        .unwrap_or(g.cluster_ids[0]);
    analyse_loop(ctx, bodies, lp, owner).map(|mut h| {
        h.object_cluster_ids.clone_from(&g.cluster_ids);
        h
    })
}

/// A group's holes and candidates from its loops' outcomes (`outcomes[k]` for inner loop `k`
/// of `mesh`), with its outer outlines when they are kept.
fn group_result(
    grid: &Grid<'_>,
    g: &ObjectGroup,
    mesh: &ClusterMesh,
    outcomes: Vec<Option<LoopOutcome>>,
    opts: &DetectOptions,
) -> GroupResult {
    let to_px = |l: &Loop| -> Vec<[u32; 2]> {
        l.vertices
            .iter()
            .map(|&g| [g % grid.width as u32, g / grid.width as u32])
            .collect()
    };
    let mut cl = ClusterLoops {
        cluster_id: g.cluster_ids[0],
        outer: Vec::new(),
    };
    let (mut holes, mut candidates) = (Vec::new(), Vec::new());
    for (lp, outcome) in mesh.loops.iter().zip(outcomes) {
        if lp.signed_area_px > 0.0 {
            if opts.keep_outlines && lp.vertices.len() >= opts.hole.min_loop_edges {
                cl.outer.push(to_px(lp));
            }
            continue;
        }
        match outcome {
            Some(Ok(h)) => holes.push(h),
            // Tiny loops are everywhere on noisy surfaces; list only those with a size.
            Some(Err(cand)) if lp.vertices.len() >= opts.hole.min_loop_edges => {
                candidates.push(*cand)
            }
            _ => {}
        }
    }
    // Two loops can give one opening (parts of a handle's opening seen through on either side
    // of something in front of it, each reconstructed to the whole): of holes whose poles lie
    // within a quarter of the narrower one's width and whose normals agree within 20 degrees,
    // the best scored is kept and the others listed as candidates.
    holes.sort_by(|a, b| b.score.total_cmp(&a.score));
    let mut kept: Vec<Hole> = Vec::with_capacity(holes.len());
    for h in holes {
        let pole = Vec3::from(h.camera.reaching_point_pole);
        let n = Vec3::from(h.camera.normal);
        let same = kept.iter().find(|k| {
            (Vec3::from(k.camera.reaching_point_pole) - pole).norm()
                < 0.25 * k.width_m.min(h.width_m)
                && Vec3::from(k.camera.normal).dot(&n) > (20.0 as Real).to_radians().cos()
        });
        match same {
            Some(k) => candidates.push(Candidate {
                cluster_id: h.cluster_id,
                reason: RejectReason::SameOpening,
                detail: format!(
                    "the opening of a better-scored loop ({:.2} against {:.2}), {:.1} mm wide",
                    k.score,
                    h.score,
                    k.width_m * 1e3
                ),
                edge_count: h.edge_count,
                width_m: Some(h.width_m),
                center_camera: Some(h.camera.reaching_point_pole),
                contour_px: h.contour_px,
            }),
            None => kept.push(h),
        }
    }
    let holes = kept;
    GroupResult {
        holes,
        candidates,
        loops: (!cl.outer.is_empty()).then_some(cl),
    }
}

/// True when the points on a coarse grid (every 8th row and column) hold at least one finite
/// point and no infinite coordinate.
fn sample_looks_valid(cloud: &PointCloud) -> bool {
    let mut finite = false;
    for row in cloud.points.chunks(cloud.width.max(1)).step_by(8) {
        for p in row.iter().step_by(8) {
            if p.iter().any(|v| v.is_infinite()) {
                return false;
            }
            finite |= crate::perception::cloud::is_finite(p);
        }
    }
    finite
}

fn bad(name: &'static str, message: String) -> DetectError {
    DetectError::BadOption { name, message }
}

/// Checks option ranges once, before any work.
///
/// # Errors
/// [`DetectError::BadOption`] naming the option.
pub fn validate_options(o: &DetectOptions) -> Result<(), DetectError> {
    let pos = |name: &'static str, v: Real| {
        if v.is_finite() && v > 0.0 {
            Ok(())
        } else {
            Err(bad(name, format!("must be a positive number, got {v}")))
        }
    };
    pos("plane.threshold_m", o.plane.threshold_m)?;
    pos("cluster.tolerance_m", o.cluster.tolerance_m)?;
    pos("mesh.edge_spacing_factor", o.mesh.edge_spacing_factor)?;
    if !(o.cluster.min_height_m.is_finite()
        && o.cluster.max_height_m.is_finite()
        && o.cluster.min_height_m < o.cluster.max_height_m)
    {
        return Err(bad(
            "cluster.min_height_m",
            format!(
                "must be below max_height_m ({} >= {})",
                o.cluster.min_height_m, o.cluster.max_height_m
            ),
        ));
    }
    if !(0.0..=1.0).contains(&o.hole.min_seen_through_fraction) {
        return Err(bad(
            "hole.min_seen_through_fraction",
            "must lie in [0, 1]".into(),
        ));
    }
    if !(0.0..=1.0).contains(&o.hole.min_seen_through_lower_bound) {
        return Err(bad(
            "hole.min_seen_through_lower_bound",
            "must lie in [0, 1]".into(),
        ));
    }
    if !(o.hole.pole_plateau_px.is_finite() && o.hole.pole_plateau_px >= 0.0) {
        return Err(bad(
            "hole.pole_plateau_px",
            format!(
                "must be a non-negative number, got {}",
                o.hole.pole_plateau_px
            ),
        ));
    }
    if o.max_points.0 == 0 {
        return Err(bad("max_points", "must be at least 1".into()));
    }
    if let Some(u) = o.plane.up_in_camera
        && !(u.norm().is_finite() && u.norm() > 1e-9)
    {
        return Err(bad(
            "plane.up_in_camera",
            "must be a non-zero vector".into(),
        ));
    }
    Ok(())
}

#[cfg(all(test, feature = "harness"))]
mod tests {
    use super::*;
    use crate::synth::scene::{Variation, generate_varied};

    /// Regrouping the first clustering without the raised supports' points gives what a
    /// clustering pass of its own without them gives, cluster for cluster and pixel for
    /// pixel: on the real scan whose short box is a support and on box and platform scenes.
    #[test]
    fn regrouping_without_supports_is_clustering_without_them() {
        use crate::perception::cluster::clusters_labels_counts_excluding;
        use crate::perception::support::find_raised_supports;
        let scan = concat!(env!("CARGO_MANIFEST_DIR"), "/data/scans/mosd_test64.pcd");
        let mut clouds = vec![
            crate::perception::io::read_cloud(std::path::Path::new(scan), None, 1 << 23).unwrap(),
        ];
        for (seed, variation) in [
            (1000, Variation::Stacked),
            (1001, Variation::Stacked),
            (1002, Variation::Platform),
        ] {
            clouds.push(generate_varied(seed, variation).render(seed));
        }
        let opts = DetectOptions::default();
        let mut with_supports = 0;
        for (k, cloud) in clouds.iter().enumerate() {
            let plane = find_table(cloud, &opts.plane).unwrap().table;
            let pitch = 1.0 / (Intrinsics::KINECT_V1.fx * Intrinsics::KINECT_V1.fy).sqrt();
            let first = Clustering::of(cloud, &plane, &opts.cluster);
            let supports = find_raised_supports(
                cloud,
                &plane,
                &first.clusters,
                pitch,
                opts.cluster.min_height_m,
                &opts.support,
            );
            if supports.is_empty() {
                continue;
            }
            with_supports += 1;
            let (regrouped, label) =
                first.without_supports(cloud, &plane, &opts.cluster, &supports);
            let (fresh, fresh_label, _) =
                clusters_labels_counts_excluding(cloud, &plane, &opts.cluster, &supports);
            let text = |c: &[Cluster]| {
                format!(
                    "{:?}",
                    c.iter().map(|c| (c.id, &c.indices)).collect::<Vec<_>>()
                )
            };
            assert_eq!(text(&regrouped), text(&fresh), "cloud {k}");
            assert!(label == fresh_label, "cloud {k}: the label images differ");
        }
        assert!(
            with_supports >= 2,
            "only {with_supports} clouds have a support"
        );
    }

    /// The groups shared between two threads give what one thread gives, hole for hole and
    /// loop for loop: on a real scan with a dozen objects and on two platform scenes (all
    /// large enough to be shared; the wall scenes were until their walls left the clusters).
    #[test]
    fn two_mesh_threads_find_what_one_finds() {
        let scan = concat!(env!("CARGO_MANIFEST_DIR"), "/data/scans/mosd_test64.pcd");
        let mut clouds = vec![(
            crate::perception::io::read_cloud(std::path::Path::new(scan), None, 1 << 23).unwrap(),
            Viewpoint::default(),
        )];
        for seed in [1000, 1007] {
            let scene = generate_varied(seed, Variation::Platform);
            clouds.push((scene.render(seed), Viewpoint::from_camera(scene.camera())));
        }
        let opts = DetectOptions {
            keep_outlines: true,
            ..DetectOptions::default()
        };
        for (k, (cloud, view)) in clouds.iter().enumerate() {
            let one = detect_on_threads(cloud, &opts, view, 1).unwrap();
            let two = detect_on_threads(cloud, &opts, view, 2).unwrap();
            let text = |d: &Detection| format!("{:?} {:?} {:?}", d.holes, d.candidates, d.loops);
            assert_eq!(text(&one), text(&two), "cloud {k}");
            let area: usize = one.clusters.iter().map(|c| c.pixel_bbox.area()).sum();
            assert!(
                one.clusters.len() >= 2 && area >= PARALLEL_MESH_MIN_PX,
                "cloud {k} is not shared: {} clusters, {area} px",
                one.clusters.len()
            );
            assert!(!one.loops.is_empty() && !one.holes.is_empty(), "cloud {k}");
        }
    }
}
