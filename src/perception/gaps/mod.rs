//! Joining loose ends (the paper's smoothing step), done on the image grid before meshing.
//!
//! A handle is often cut from its body by a strip of missing depth (the Kinect's projector
//! shadow along an edge), or the body's silhouette hides where the handle joins it, so the
//! handle and the body fall into different Euclidean clusters and the loop around the hole is
//! open. Three things close it again:
//! - clusters whose pixels meet in the image, directly or across at most `max_gap_px` pixels of
//!   missing depth, and whose depths there differ by less than `max_depth_step_m`, form one
//!   *object group* whose mesh is searched for holes;
//! - each such run of missing pixels between two pixels of one group is filled with points
//!   interpolated between its ends ("bridge" pixels). Bridges only ever replace NaN: a gap
//!   across measured background is never closed, so a real hole stays open to what is seen
//!   through it. Bridges go into the [`Grid`] overlay; the cloud is not written;
//! - missing depth that is an object's own material nearer than the sensor's minimum range (a
//!   mug's body in front of its handle when the camera is near 0.8 m) is filled from the pixels
//!   measured just beyond the range, and joins the groups it touches ([`fill_near_range`]).
//!   These points are *guessed* ([`Grid::is_guessed`]): hole geometry leaves them out.

use crate::geometry::Real;
use crate::perception::cloud::is_finite;
use crate::perception::cluster::Cluster;
use crate::perception::grid::Grid;
use crate::perception::raster::{PixelBox, UnionFind, on_two_threads, pixel_uv};

mod near_range;
mod shadow;

pub use near_range::fill_near_range;
use shadow::deep_shadows;
#[cfg(test)]
use shadow::projector_shadows;

/// Options of gap joining.
#[derive(Debug, Clone, serde::Serialize)]
pub struct GapOptions {
    /// Longest run of missing pixels that is bridged.
    pub max_gap_px: usize,
    /// Largest depth difference between two clusters that may be grouped (metres).
    pub max_depth_step_m: Real,
    /// Nearest depth the sensor measures (metres; the Kinect v1's default mode: 0.8 m); 0 turns
    /// the near-range fill off.
    pub min_range_m: Real,
    /// An above-table pixel this close to the minimum range (metres) marks the missing depth
    /// next to it as material nearer than the range.
    pub near_range_margin_m: Real,
    /// How far (pixels, through missing depth) that material is filled in from such a pixel.
    pub near_range_fill_px: usize,
    /// Distance of the sensor's projector (or second camera) along the camera's +x axis
    /// (metres): missing pixels explained as its shadow are not filled as near material.
    pub projector_baseline_m: Real,
    /// Leave unbridged the missing pixels that only the projector's shadow on something far
    /// behind explains (see [`deep_shadows`]): the way through a narrow hole.
    pub keep_deep_shadows_open: bool,
}

impl Default for GapOptions {
    fn default() -> Self {
        GapOptions {
            max_gap_px: 5,
            max_depth_step_m: 0.08,
            min_range_m: 0.8,
            near_range_margin_m: 0.03,
            near_range_fill_px: 80,
            projector_baseline_m: 0.075,
            keep_deep_shadows_open: true,
        }
    }
}

/// A group of clusters meshed together, with the bridge pixels that join them.
#[derive(Debug, Clone)]
pub struct ObjectGroup {
    /// Cluster ids in the group, ascending.
    pub cluster_ids: Vec<usize>,
    /// Pixel indices: the clusters' points followed by bridge pixels.
    pub indices: Vec<u32>,
    pub pixel_bbox: PixelBox,
    /// Number of bridge pixels at the end of `indices`.
    pub bridges: usize,
    /// Nearest depth of the group's clusters (camera z, metres).
    pub nearest_m: Real,
}

/// A bridge across missing pixels of a deep shadow ([`deep_shadows`]) is left out when it
/// would be at least this long: a one-pixel line of grazing dropout along a silhouette (a mug's
/// rim, where its row runs are long) is still bridged across.
const DEEP_SHADOW_MIN_GAP_PX: usize = 2;

const FORWARD: [(isize, isize); 4] = [(1, 0), (0, 1), (1, 1), (-1, 1)];

/// Walks from pixel `i` = (`u`, `v`) along `d` over at most `max_gap` NaN pixels; returns the
/// first labelled pixel reached and the number of NaN pixels crossed.
fn walk(
    cloud: &Grid<'_>,
    label: &[u32],
    (i, u, v): (usize, isize, isize),
    d: (isize, isize),
    max_gap: usize,
) -> Option<(usize, usize)> {
    let (w, h) = (cloud.width as isize, cloud.height as isize);
    let di = d.1 * w + d.0;
    for k in 1..=(max_gap as isize + 1) {
        let (uu, vv) = (u + d.0 * k, v + d.1 * k);
        if uu < 0 || vv < 0 || uu >= w || vv >= h {
            return None;
        }
        let j = (i as isize + di * k) as usize;
        if label[j] != u32::MAX {
            return Some((j, (k - 1) as usize));
        }
        if is_finite(&cloud.point(j)) {
            return None;
        }
    }
    None
}

/// Whether the first pixel from `at` along `d` is inside the image, unlabelled and missing.
fn first_step_missing(
    cloud: &Grid<'_>,
    label: &[u32],
    (i, u, v): (usize, isize, isize),
    d: (isize, isize),
) -> bool {
    let (uu, vv) = (u + d.0, v + d.1);
    if uu < 0 || vv < 0 || uu >= cloud.width as isize || vv >= cloud.height as isize {
        return false;
    }
    let j = (i as isize + d.1 * cloud.width as isize + d.0) as usize;
    label[j] == u32::MAX && !is_finite(&cloud.point(j))
}

/// The fewest cluster pixels whose walks [`group_and_bridge`] makes on two threads.
const WALKS_TWO_THREADS_MIN: usize = 40_000;

/// The walks from each pixel of `clusters` along [`FORWARD`]: the pairs of cluster labels they
/// join (pixels met directly or across missing depth, at depths within the step), and the walks
/// whose first step is a missing pixel (pixel, direction), in the clusters' order: the only
/// walks that bridges can change, so the only ones walked again (labels and points are only
/// ever added).
fn first_walks(
    cloud: &Grid<'_>,
    label: &[u32],
    clusters: &[Cluster],
    opts: &GapOptions,
) -> FirstWalks {
    let step = opts.max_depth_step_m as f32;
    let width = cloud.width;
    let (mut joins, mut over_missing) = (Vec::new(), Vec::new());
    for c in clusters {
        for &i in &c.indices {
            let i = i as usize;
            let (u, v) = pixel_uv(i, width);
            let at = (i, u as isize, v as isize);
            for (n, d) in FORWARD.into_iter().enumerate() {
                let r = walk(cloud, label, at, d, opts.max_gap_px);
                if r.is_none_or(|(_, gap)| gap > 0) && first_step_missing(cloud, label, at, d) {
                    over_missing.push((i as u32, n as u8));
                }
                if let Some((j, _)) = r {
                    let (a, b) = (label[i], label[j]);
                    if a != b && (cloud.point(i)[2] - cloud.point(j)[2]).abs() < step {
                        joins.push((a, b));
                    }
                }
            }
        }
    }
    FirstWalks {
        joins,
        over_missing,
    }
}

/// What [`first_walks`] found: label pairs to join, and walks over missing pixels (pixel,
/// [`FORWARD`] index).
struct FirstWalks {
    joins: Vec<(u32, u32)>,
    over_missing: Vec<(u32, u8)>,
}

/// Groups clusters and fills bridge pixels into `points` (a working copy of the grid).
/// `label` is the cluster label image (see `cluster::clusters_and_labels`); bridge pixels
/// take the label of the pixel they were filled from.
pub fn group_and_bridge(
    cloud: &mut Grid<'_>,
    clusters: &[Cluster],
    label: &mut [u32],
    k: &crate::perception::cloud::Intrinsics,
    opts: &GapOptions,
) -> Vec<ObjectGroup> {
    group_and_bridge_split(cloud, clusters, label, k, opts, WALKS_TWO_THREADS_MIN)
}

/// [`group_and_bridge`], with the first walks on two threads from `two_threads_min` cluster
/// pixels.
fn group_and_bridge_split(
    cloud: &mut Grid<'_>,
    clusters: &[Cluster],
    label: &mut [u32],
    k: &crate::perception::cloud::Intrinsics,
    opts: &GapOptions,
    two_threads_min: usize,
) -> Vec<ObjectGroup> {
    let mut sets = UnionFind::new(clusters.len());
    let width = cloud.width;
    // The walks from every cluster pixel, on two threads for large scenes (the clusters split
    // in two runs of about equal size; the second run's walks follow the first's, as on one
    // thread).
    let view: &Grid<'_> = cloud;
    let pixels: usize = clusters.iter().map(|c| c.indices.len()).sum();
    let walks = if pixels >= two_threads_min {
        let mut split = 0;
        let mut before = 0;
        while split < clusters.len() && 2 * (before + clusters[split].indices.len()) <= pixels {
            before += clusters[split].indices.len();
            split += 1;
        }
        // A first cluster of more than half the pixels is a run of its own.
        let (a, b) = clusters.split_at(split.max(1).min(clusters.len()));
        let (mut first, second) = on_two_threads(
            || first_walks(view, label, a, opts),
            || first_walks(view, label, b, opts),
        );
        first.joins.extend(second.joins);
        first.over_missing.extend(second.over_missing);
        first
    } else {
        first_walks(view, label, clusters, opts)
    };
    for &(a, b) in &walks.joins {
        sets.union(a, b);
    }
    let mut groups: Vec<ObjectGroup> = Vec::new();
    let mut group_of = vec![usize::MAX; clusters.len()];
    for c in clusters {
        let r = sets.find(c.id as u32) as usize;
        if group_of[r] == usize::MAX {
            group_of[r] = groups.len();
            groups.push(ObjectGroup {
                cluster_ids: Vec::new(),
                indices: Vec::new(),
                pixel_bbox: c.pixel_bbox,
                bridges: 0,
                nearest_m: c.bbox_min_camera[2],
            });
        }
        let g = &mut groups[group_of[r]];
        g.nearest_m = g.nearest_m.min(c.bbox_min_camera[2]);
        g.cluster_ids.push(c.id);
        g.indices.extend_from_slice(&c.indices);
        g.pixel_bbox = g.pixel_bbox.union(c.pixel_bbox);
    }
    let gid = |sets: &mut UnionFind, l: u32| group_of[sets.find(l) as usize];
    let w = cloud.width as isize;
    // The deep-shadow mask over the groups' window: every bridge lies inside it.
    let fb_px_m = k.fx * opts.projector_baseline_m;
    let deep = groups
        .iter()
        .map(|g| g.pixel_bbox)
        .reduce(PixelBox::union)
        .filter(|_| opts.keep_deep_shadows_open && fb_px_m > 0.0)
        .map(|win| (win, deep_shadows(cloud.cloud(), fb_px_m, win)));
    let is_deep = |q: usize| {
        deep.as_ref().is_some_and(|(win, mask)| {
            let (u, v) = pixel_uv(q, width);
            win.contains(u, v) && mask[win.local(u, v)]
        })
    };
    let mut bridge: Vec<(usize, u32)> = Vec::new();
    for &(i, n) in &walks.over_missing {
        let i = i as usize;
        let d = FORWARD[n as usize];
        let (u, v) = pixel_uv(i, width);
        let at = (i, u as isize, v as isize);
        let Some((j, gap)) = walk(cloud, label, at, d, opts.max_gap_px) else {
            continue;
        };
        if gap == 0 {
            continue;
        }
        let g = gid(&mut sets, label[i]);
        if g != gid(&mut sets, label[j]) {
            continue;
        }
        let q_of = |k: usize| (i as isize + (d.1 * w + d.0) * k as isize) as usize;
        if gap >= DEEP_SHADOW_MIN_GAP_PX && (1..=gap).any(|k| is_deep(q_of(k))) {
            continue;
        }
        let (pi, pj) = (cloud.point(i), cloud.point(j));
        for k in 1..=gap {
            let t = k as f32 / (gap + 1) as f32;
            let q = (i as isize + (d.1 * w + d.0) * k as isize) as usize;
            if is_finite(&cloud.point(q)) {
                continue;
            }
            cloud.add_bridge(
                q,
                [
                    pi[0] + t * (pj[0] - pi[0]),
                    pi[1] + t * (pj[1] - pi[1]),
                    pi[2] + t * (pj[2] - pi[2]),
                ],
            );
            label[q] = label[i];
            bridge.push((q, g as u32));
        }
    }
    for (q, g) in bridge {
        let grp = &mut groups[g as usize];
        grp.indices.push(q as u32);
        grp.bridges += 1;
    }
    groups
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A cluster of the given pixels of a `w`-wide grid (only what grouping reads is set).
    fn cluster(id: usize, indices: Vec<u32>, w: usize) -> Cluster {
        let mut bb = PixelBox::EMPTY;
        for &i in &indices {
            let (u, v) = pixel_uv(i as usize, w);
            bb.include(u, v);
        }
        Cluster {
            id,
            size: indices.len(),
            bbox_min_camera: [0.0; 3],
            bbox_max_camera: [0.0; 3],
            height_range_m: [0.0; 2],
            pixel_bbox: bb,
            indices,
        }
    }

    /// Row-major 12x3: cluster 0 at u 0..4 (1.0 m), NaN at u 4..7, cluster 1 at u 7..12 (at
    /// `z_right`) in rows 0-1; row 2 has background (1.3 m, measured, not clustered) between
    /// the two. Returns the groups and each pixel's point after bridging.
    fn bridge_strip(z_right: f32) -> (Vec<ObjectGroup>, Vec<[f32; 3]>) {
        let (w, h) = (12, 3);
        let mut pts = vec![[0.0f32, 0.0, 1.0]; w * h];
        let mut c0 = Vec::new();
        let mut c1 = Vec::new();
        for v in 0..h {
            for u in 0..w {
                let i = v * w + u;
                pts[i] = [u as f32 * 0.002, v as f32 * 0.002, 1.0];
                if (4..7).contains(&u) {
                    if v < 2 {
                        pts[i] = [f32::NAN; 3];
                    } else {
                        pts[i][2] = 1.3;
                    }
                } else if u < 4 {
                    c0.push(i as u32);
                } else {
                    pts[i][2] = z_right;
                    c1.push(i as u32);
                }
            }
        }
        let clusters = vec![cluster(0, c0, w), cluster(1, c1, w)];
        assert_eq!(clusters[0].pixel_bbox, [0, 0, 3, 2]);
        assert_eq!(clusters[1].pixel_bbox, [7, 0, 11, 2]);
        let base = crate::perception::cloud::PointCloud {
            points: pts,
            width: w,
            height: h,
            intrinsics: None,
        };
        let mut cloud = Grid::new(&base);
        let mut label = vec![u32::MAX; w * h];
        for c in &clusters {
            for &i in &c.indices {
                label[i as usize] = c.id as u32;
            }
        }
        let g = group_and_bridge(
            &mut cloud,
            &clusters,
            &mut label,
            &crate::perception::cloud::Intrinsics::KINECT_V1,
            &GapOptions::default(),
        );
        let seen = (0..w * h).map(|i| cloud.point(i)).collect();
        (g, seen)
    }

    /// The walks split between two threads group and bridge as one thread does, group for
    /// group, bridge for bridge and label for label: on two scenes whose objects stand on a box
    /// (shadows cut their handles from their bodies), forced onto two threads.
    #[test]
    #[cfg(feature = "harness")]
    fn grouping_does_not_depend_on_the_walks_split() {
        use crate::perception::cluster::{ClusterOptions, Clustering};
        use crate::perception::plane::{PlaneOptions, find_table};
        use crate::synth::scene::{Variation, generate_varied};
        let k = crate::perception::cloud::Intrinsics::KINECT_V1;
        let opts = GapOptions::default();
        let mut bridged = 0;
        for seed in [1074, 1090] {
            let cloud = generate_varied(seed, Variation::Stacked).render(seed);
            let plane = find_table(&cloud, &PlaneOptions::default()).unwrap().table;
            let first = Clustering::of(&cloud, &plane, &ClusterOptions::default());
            assert!(first.clusters.len() >= 2, "seed {seed}");
            let run = |two_threads_min: usize| {
                let mut grid = Grid::new(&cloud);
                let mut label = first.label.clone();
                let groups = group_and_bridge_split(
                    &mut grid,
                    &first.clusters,
                    &mut label,
                    &k,
                    &opts,
                    two_threads_min,
                );
                let points: Vec<[f32; 3]> =
                    (0..cloud.points.len()).map(|i| grid.point(i)).collect();
                let bridges: usize = groups.iter().map(|g| g.bridges).sum();
                (format!("{groups:?}"), format!("{points:?}"), label, bridges)
            };
            let (one, two) = (run(usize::MAX), run(0));
            assert_eq!(one.0, two.0, "seed {seed}: groups");
            assert!(one.1 == two.1, "seed {seed}: bridged points");
            assert!(one.2 == two.2, "seed {seed}: labels");
            bridged += one.3;
        }
        assert!(bridged > 0, "no bridge to compare");
    }

    #[test]
    fn a_nan_strip_between_two_clusters_is_bridged_and_background_is_not() {
        // Cluster 1 at 0.95 m casts a shadow of 525 * 0.075 * (1 / 0.95 - 1) = 2.1 pixels (+1
        // for its edge) on cluster 0: the strip is that shadow, and is bridged.
        let (g, seen) = bridge_strip(0.95);
        assert_eq!(g.len(), 1);
        assert_eq!(g[0].cluster_ids, vec![0, 1]);
        // Rows 0 and 1 are bridged (3 pixels each); row 2's background stays as it is.
        assert_eq!(g[0].bridges, 6);
        assert_eq!(seen[2 * 12 + 5][2], 1.3);
        assert!((seen[5][0] - 0.010).abs() < 1e-6);
    }

    #[test]
    fn a_strip_longer_than_any_shadow_on_its_sides_stays_open() {
        // At the same depth on both sides, three missing pixels are no shadow on either side:
        // only something far behind, seen between them, can lie in cluster 1's shadow (the way
        // through a narrow slot). The clusters are still grouped; the strip is not bridged.
        let (g, seen) = bridge_strip(1.0);
        assert_eq!(g.len(), 1);
        assert_eq!(g[0].cluster_ids, vec![0, 1]);
        assert_eq!(g[0].bridges, 0);
        assert!(seen[5][2].is_nan());
    }

    #[test]
    fn deep_shadow_runs_are_those_no_shadow_on_their_sides_explains() {
        // One row, f = 525, baseline 7.5 cm: a handle at 0.85 m beside a body at 0.95 m casts
        // 4.9 pixels of shadow on it.
        let row = |left: &[f32], gap: usize, right: &[f32]| {
            let mut pts: Vec<[f32; 3]> = left.iter().map(|&z| [0.0, 0.0, z]).collect();
            pts.extend(std::iter::repeat_n([f32::NAN; 3], gap));
            pts.extend(right.iter().map(|&z| [0.0, 0.0, z]));
            let w = pts.len();
            let cloud = crate::perception::cloud::PointCloud {
                points: pts,
                width: w,
                height: 1,
                intrinsics: None,
            };
            let deep = deep_shadows(&cloud, 525.0 * 0.075, [0, 0, w - 1, 0].into());
            deep.iter().filter(|&&d| d).count()
        };
        // The handle's (+u) shadow on the body (-u): explained, not deep.
        assert_eq!(row(&[0.95, 0.95], 4, &[0.85, 0.85]), 0);
        // Longer than that shadow: something behind the body's edge is in it.
        assert_eq!(row(&[0.95, 0.95], 8, &[0.85, 0.85]), 8);
        // The farther side on +u: no shadow falls on the nearer -u side at all.
        assert_eq!(row(&[0.85, 0.85], 3, &[0.88, 0.88]), 3);
        // One pixel is marked too; bridging still crosses gaps under DEEP_SHADOW_MIN_GAP_PX.
        assert_eq!(row(&[0.85, 0.85], 1, &[0.88, 0.88]), 1);
        // Longer than the +u side's shadow at infinity (525 * 0.075 / 0.88 = 45 pixels): not
        // a shadow at all.
        assert_eq!(row(&[0.85, 0.85], 50, &[0.88, 0.88]), 0);
    }

    /// A 60x40 scene over a table at 1.2 m (intrinsics f = 525, c = (30, 20)): bar A (cluster
    /// 0, 0.85 m) at u 10..15, v 5..20; missing depth at u 15..30 (a body nearer than the
    /// range); bar B (cluster 1, 0.805 m, just beyond the range) at u 30..34; in rows 25..30
    /// a block C (cluster 2, 0.805 m) at u 42..46 with two missing pixels on its -u side over
    /// the table (its projector shadow). `too_near` puts ten table pixels at 0.7 m.
    fn near_range_scene(too_near: bool) -> (crate::perception::cloud::PointCloud, Vec<Cluster>) {
        let (w, h) = (60usize, 40usize);
        let k = crate::perception::cloud::Intrinsics {
            fx: 525.0,
            fy: 525.0,
            cx: 30.0,
            cy: 20.0,
        };
        let at = |u: usize, v: usize, z: f32| {
            [
                ((u as f64 - k.cx) / k.fx) as f32 * z,
                ((v as f64 - k.cy) / k.fy) as f32 * z,
                z,
            ]
        };
        let mut pts = vec![[0.0f32; 3]; w * h];
        let mut members = vec![Vec::new(); 3];
        for v in 0..h {
            for u in 0..w {
                let i = v * w + u;
                pts[i] = at(u, v, 1.2);
                let body = (5..20).contains(&v);
                let block = (25..30).contains(&v);
                if body && (10..15).contains(&u) {
                    pts[i] = at(u, v, 0.85);
                    members[0].push(i as u32);
                } else if body && (15..30).contains(&u) || block && (40..42).contains(&u) {
                    pts[i] = [f32::NAN; 3];
                } else if body && (30..34).contains(&u) {
                    pts[i] = at(u, v, 0.805);
                    members[1].push(i as u32);
                } else if block && (42..46).contains(&u) {
                    pts[i] = at(u, v, 0.805);
                    members[2].push(i as u32);
                } else if too_near && v == 35 && (10..20).contains(&u) {
                    pts[i] = at(u, v, 0.7);
                }
            }
        }
        let clusters = members
            .into_iter()
            .enumerate()
            .map(|(id, indices)| cluster(id, indices, w))
            .collect();
        let cloud = crate::perception::cloud::PointCloud {
            points: pts,
            width: w,
            height: h,
            intrinsics: Some(k),
        };
        (cloud, clusters)
    }

    fn table_at_1_2_m() -> crate::perception::plane::Plane {
        crate::perception::plane::Plane {
            normal: [0.0, 0.0, -1.0],
            offset_m: 1.2,
            inliers: 0,
            area_m2: 0.0,
            rms_m: 0.0,
            up_angle_rad: None,
            extent_hull_in_plane: vec![[-9.0, -9.0], [9.0, -9.0], [9.0, 9.0], [-9.0, 9.0]],
            surfaces: Vec::new(),
            camera_from_plane: crate::geometry::Iso3::translation(0.0, 0.0, 1.2),
        }
    }

    /// Each pixel after the fill: (index, point, guessed).
    type Filled = Vec<(usize, [f32; 3], bool)>;

    fn run_near_range(
        too_near: bool,
    ) -> (
        crate::perception::cloud::PointCloud,
        Vec<ObjectGroup>,
        Filled,
    ) {
        let (cloud, clusters) = near_range_scene(too_near);
        let mut grid = Grid::new(&cloud);
        let mut label = vec![u32::MAX; cloud.points.len()];
        for c in &clusters {
            for &i in &c.indices {
                label[i as usize] = c.id as u32;
            }
        }
        let opts = GapOptions::default();
        let k = cloud.intrinsics.expect("set above");
        let groups = group_and_bridge(&mut grid, &clusters, &mut label, &k, &opts);
        assert_eq!(groups.len(), 3, "the bars are too far apart to be bridged");
        let groups = fill_near_range(
            &mut grid,
            groups,
            &mut label,
            &table_at_1_2_m(),
            [0.005, 0.4],
            &k,
            &opts,
        );
        let seen = (0..cloud.points.len())
            .map(|i| (i, grid.point(i), grid.is_guessed(i)))
            .collect();
        (cloud.clone(), groups, seen)
    }

    #[test]
    fn missing_depth_next_to_material_at_the_minimum_range_is_filled_and_joins_its_groups() {
        let (cloud, groups, seen) = run_near_range(false);
        let w = cloud.width;
        // Bars A and B are joined by the filled body; block C stays apart.
        assert_eq!(groups.len(), 2);
        assert_eq!(groups[0].cluster_ids, vec![0, 1]);
        assert_eq!(groups[1].cluster_ids, vec![2]);
        assert_eq!(groups[0].bridges, 15 * 15);
        assert_eq!(groups[0].pixel_bbox, [10, 5, 33, 19]);
        for v in 5..20 {
            for u in 15..30 {
                let (_, p, guessed) = seen[v * w + u];
                assert!(guessed, "({u}, {v}) filled");
                // At the seed's depth, on the pixel's ray.
                assert!((p[2] - 0.805).abs() < 1e-6);
                assert!((p[0] as f64 - (u as f64 - 30.0) / 525.0 * 0.805).abs() < 1e-6);
            }
        }
        // The projector shadow beside C is not filled, and no measured pixel changed.
        for v in 25..30 {
            for u in 40..42 {
                assert!(seen[v * w + u].1[2].is_nan() && !seen[v * w + u].2);
            }
        }
        for (i, p, guessed) in &seen {
            if cloud.points[*i][2].is_finite() {
                assert!(!guessed && *p == cloud.points[*i]);
            }
        }
    }

    #[test]
    fn nothing_is_filled_for_a_sensor_that_measures_nearer_than_the_range() {
        let (_, groups, seen) = run_near_range(true);
        assert_eq!(groups.len(), 3);
        assert!(seen.iter().all(|(_, _, guessed)| !guessed));
    }

    #[test]
    fn only_shadow_shaped_runs_are_taken_for_projector_shadows() {
        // One row: far (1.2 m), 2 missing, near (0.8 m): a shadow (about 16 pixels could be);
        // then near (0.8 m), 3 missing, far: not (the shadow falls on the -u side only).
        let row_shadows = |z: &[f32]| {
            let cloud = crate::perception::cloud::PointCloud {
                points: z.iter().map(|&z| [0.0, 0.0, z]).collect(),
                width: z.len(),
                height: 1,
                intrinsics: None,
            };
            projector_shadows(&cloud, 525.0 * 0.075, [0, 0, z.len() - 1, 0].into())
        };
        let nan = f32::NAN;
        assert_eq!(
            row_shadows(&[1.2, nan, nan, 0.8, 0.8, nan, nan, nan, 1.2]),
            vec![false, true, true, false, false, false, false, false, false]
        );
        // A run longer than the shadow the near end casts is not a shadow either.
        let s = row_shadows(&[0.85, nan, nan, nan, nan, 0.805]);
        assert!(s.iter().all(|&x| !x));
    }
}
