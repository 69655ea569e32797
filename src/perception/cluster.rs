//! Objects above the table: points between a minimum and maximum height over the plane, on
//! none of the surfaces found beside it (walls, a bench beyond it), whose footprint lies inside
//! the table's extent, grouped by Euclidean clustering on the image grid
//! (neighbouring pixels closer than a tolerance in 3-D are joined, with one-pixel gaps bridged).
//!
//! The grid makes clustering linear in the number of pixels; it is the organized-cloud form of
//! PCL's Euclidean cluster extraction. Unorganized clouds are rasterized to a grid first.

use serde::Serialize;

use crate::geometry::Real;
use crate::perception::cloud::PointCloud;
use crate::perception::plane::Plane;
use crate::perception::raster::{PixelBox, UnionFind, UnionFindPart, on_two_threads, pixel_uv};
use crate::perception::support::Support;

/// Options of the object and cluster stages (metres).
#[derive(Debug, Clone, Serialize)]
pub struct ClusterOptions {
    /// Lowest height above the plane that belongs to an object (default 5 mm).
    pub min_height_m: Real,
    /// Highest (default 40 cm).
    pub max_height_m: Real,
    /// Euclidean clustering tolerance (default 1.5 cm).
    pub tolerance_m: Real,
    /// Smallest cluster kept, in points.
    pub min_points: usize,
    /// Fraction of a cluster's sampled footprint that must lie inside the table extent (or
    /// over a raised support found on it).
    pub min_inside_fraction: Real,
}

impl Default for ClusterOptions {
    fn default() -> Self {
        ClusterOptions {
            min_height_m: 0.005,
            max_height_m: 0.40,
            tolerance_m: 0.015,
            min_points: 50,
            min_inside_fraction: 0.5,
        }
    }
}

/// One object cluster.
#[derive(Debug, Clone, Serialize)]
pub struct Cluster {
    /// 0 for the largest cluster, then by decreasing size.
    pub id: usize,
    /// Number of points.
    pub size: usize,
    /// Axis-aligned bounding box in the camera frame (metres).
    pub bbox_min_camera: [Real; 3],
    pub bbox_max_camera: [Real; 3],
    /// Height range above the table (metres).
    pub height_range_m: [Real; 2],
    /// Pixel bounding box (u0, v0, u1, v1), inclusive.
    pub pixel_bbox: PixelBox,
    /// Grid indices of the points (row-major pixel index).
    #[serde(skip)]
    pub indices: Vec<u32>,
}

#[inline]
fn dist2(a: &[f32; 3], b: &[f32; 3]) -> f32 {
    let d = [a[0] - b[0], a[1] - b[1], a[2] - b[2]];
    d[0] * d[0] + d[1] * d[1] + d[2] * d[2]
}

/// Extracts the object clusters above `plane` from an organized cloud.
pub fn clusters_above(cloud: &PointCloud, plane: &Plane, opts: &ClusterOptions) -> Vec<Cluster> {
    clusters_and_labels(cloud, plane, opts).0
}

/// Like [`clusters_above`], and also returns the label image: the cluster id of every pixel,
/// `u32::MAX` elsewhere.
pub fn clusters_and_labels(
    cloud: &PointCloud,
    plane: &Plane,
    opts: &ClusterOptions,
) -> (Vec<Cluster>, Vec<u32>) {
    let (c, l, _) = clusters_labels_counts(cloud, plane, opts);
    (c, l)
}

/// What the candidate pass saw of the cloud's values, so that no separate pass is needed to
/// validate them: the number of finite points and whether any coordinate was infinite.
#[derive(Debug, Clone, Copy)]
pub struct ValueCounts {
    pub finite: usize,
    pub any_infinite: bool,
}

/// [`clusters_and_labels`], and the value counts of the same pass.
pub fn clusters_labels_counts(
    cloud: &PointCloud,
    plane: &Plane,
    opts: &ClusterOptions,
) -> (Vec<Cluster>, Vec<u32>, ValueCounts) {
    clusters_labels_counts_excluding(cloud, plane, opts, &[])
}

/// [`clusters_labels_counts`] without the points that belong to raised supports (see
/// [`crate::perception::support`]), from a pass of its own over every point.
/// [`Clustering::without_supports`] gives the same from a first clustering's groups.
pub fn clusters_labels_counts_excluding(
    cloud: &PointCloud,
    plane: &Plane,
    opts: &ClusterOptions,
    supports: &[Support],
) -> (Vec<Cluster>, Vec<u32>, ValueCounts) {
    let (groups, mut id, counts) = grouping_pass(cloud, plane, opts, supports);
    let out = clusters_of_groups(cloud, plane, opts, supports, groups, &mut id);
    (out, id, counts)
}

/// The pass over every point and the connected groups of its candidate pixels (outside
/// `supports`), with an image of `u32::MAX` the size of the cloud (for the label image) and the
/// value counts.
fn grouping_pass(
    cloud: &PointCloud,
    plane: &Plane,
    opts: &ClusterOptions,
    supports: &[Support],
) -> (Vec<Vec<u32>>, Vec<u32>, ValueCounts) {
    let mut id = vec![u32::MAX; cloud.points.len()];
    let (pixels, finite, infinite) = candidate_pixels(cloud, plane, opts, supports, &mut id);
    let groups = connected(cloud, &pixels, &id, opts.tolerance_m);
    for &p in &pixels {
        id[p as usize] = u32::MAX;
    }
    let counts = ValueCounts {
        finite,
        any_infinite: infinite,
    };
    (groups, id, counts)
}

/// One clustering pass (no raised supports) with what it found before the clusters were chosen:
/// every connected group of candidate pixels, so that the clustering without the supports'
/// points ([`Clustering::without_supports`]) regroups only the groups those points are in.
pub struct Clustering {
    pub clusters: Vec<Cluster>,
    /// The cluster id of every pixel, `u32::MAX` elsewhere.
    pub label: Vec<u32>,
    pub counts: ValueCounts,
    /// Every connected group of candidate pixels, each in increasing pixel order.
    groups: Vec<Vec<u32>>,
}

impl Clustering {
    /// The objects above `plane`: [`clusters_labels_counts`], keeping the groups.
    pub fn of(cloud: &PointCloud, plane: &Plane, opts: &ClusterOptions) -> Self {
        let (groups, mut id, counts) = grouping_pass(cloud, plane, opts, &[]);
        let clusters = clusters_of_groups(cloud, plane, opts, &[], groups.clone(), &mut id);
        Clustering {
            clusters,
            label: id,
            counts,
            groups,
        }
    }

    /// The clusters and label image without the points of `supports`: the same as
    /// [`clusters_labels_counts_excluding`] (test
    /// `regrouping_without_supports_is_clustering_without_them`), without a second pass over
    /// every point. Taking points out of a group can only split it (no pair of pixels in two
    /// groups was joined), so a group with none of them stays whole and only the others are
    /// connected again, over what is left of them.
    pub fn without_supports(
        self,
        cloud: &PointCloud,
        plane: &Plane,
        opts: &ClusterOptions,
        supports: &[Support],
    ) -> (Vec<Cluster>, Vec<u32>) {
        let mut label = self.label;
        for c in &self.clusters {
            for &p in &c.indices {
                label[p as usize] = u32::MAX;
            }
        }
        let excluded = support_exclusion(plane, supports);
        let mut groups = Vec::with_capacity(self.groups.len());
        // Which of a group's points are excluded, each decided once (on two threads for a
        // large group: a platform's face is most of one).
        let excluded_of = |g: &[u32], out: &mut [bool]| {
            for (o, &i) in out.iter_mut().zip(g) {
                *o = excluded(&cloud.points[i as usize]);
            }
        };
        let mut out = Vec::new();
        for g in self.groups {
            out.clear();
            out.resize(g.len(), false);
            if g.len() >= EXCLUSION_TWO_THREADS_MIN {
                let half = g.len() / 2;
                let (ga, gb) = g.split_at(half);
                let (oa, ob) = out.split_at_mut(half);
                on_two_threads(|| excluded_of(ga, oa), || excluded_of(gb, ob));
            } else {
                excluded_of(&g, &mut out);
            }
            if !out.contains(&true) {
                groups.push(g);
                continue;
            }
            let rest: Vec<u32> = g
                .iter()
                .zip(&out)
                .filter(|&(_, &o)| !o)
                .map(|(&i, _)| i)
                .collect();
            // The label image is all `u32::MAX` here: it serves as the compact ids of `rest`.
            for (k, &i) in rest.iter().enumerate() {
                label[i as usize] = k as u32;
            }
            let split = connected(cloud, &rest, &label, opts.tolerance_m);
            for &i in &rest {
                label[i as usize] = u32::MAX;
            }
            groups.extend(split);
        }
        let clusters = clusters_of_groups(cloud, plane, opts, supports, groups, &mut label);
        (clusters, label)
    }
}

/// The fewest points of a group whose exclusion by the supports
/// ([`Clustering::without_supports`]) is decided on two threads.
const EXCLUSION_TWO_THREADS_MIN: usize = 40_000;

/// Whether a candidate point (its height above `plane` in range) belongs to one of `supports`,
/// decided as the candidate pass decides it (the height in `f32`, as that pass computes it).
fn support_exclusion<'a>(
    plane: &'a Plane,
    supports: &'a [Support],
) -> impl Fn(&[f32; 3]) -> bool + 'a {
    let plane_from_camera = plane.camera_from_plane.inverse();
    let (nx, ny, nz, d) = plane_coefficients_f32(plane);
    let covers: Vec<_> = supports.iter().map(|s| (s, s.cover())).collect();
    move |p: &[f32; 3]| {
        let ht = (nx * p[0] + ny * p[1] + nz * p[2] + d) as Real;
        // The height first: most points are in no support's band, and need no transform.
        if !supports.iter().any(|s| s.in_band(ht)) {
            return false;
        }
        let q = plane_from_camera * crate::geometry::p3(*p);
        // `Support::excludes`, with each face's grown hull worked out once.
        covers
            .iter()
            .any(|(s, cover)| s.in_band(ht) && cover.contains([q.x, q.y]))
    }
}

/// The plane's normal and offset in `f32`, as the candidate pass computes heights.
fn plane_coefficients_f32(plane: &Plane) -> (f32, f32, f32, f32) {
    (
        plane.normal[0] as f32,
        plane.normal[1] as f32,
        plane.normal[2] as f32,
        plane.offset_m as f32,
    )
}

/// The clusters of a pass's connected groups: those large enough, over the table (or a
/// support), and not a strip of a support's face, by decreasing size; `id` (all `u32::MAX`)
/// becomes the label image.
fn clusters_of_groups(
    cloud: &PointCloud,
    plane: &Plane,
    opts: &ClusterOptions,
    supports: &[Support],
    groups: Vec<Vec<u32>>,
    id: &mut [u32],
) -> Vec<Cluster> {
    let plane_from_camera = plane.camera_from_plane.inverse();
    let mut out: Vec<Cluster> = groups
        .into_iter()
        .filter(|g| g.len() >= opts.min_points)
        .filter(|g| {
            let step = (g.len() / 64).max(1);
            let (mut inside, mut total) = (0usize, 0usize);
            for &i in g.iter().step_by(step) {
                let q = plane_from_camera * crate::geometry::p3(cloud.points[i as usize]);
                total += 1;
                // A raised support stands on the table and may hide the part of it under
                // its objects: over a support counts as over the table.
                if plane.extent_contains([q.x, q.y])
                    || supports.iter().any(|s| s.covers([q.x, q.y]))
                {
                    inside += 1;
                }
            }
            inside as Real >= opts.min_inside_fraction * total as Real
        })
        // A cluster wholly in a support's band just beyond its hull is a strip of the face
        // seen past the objects on it (the far edge of a box top through a handle).
        .filter(|g| {
            !supports.iter().any(|s| {
                s.holds_strip(g.iter().map(|&i| {
                    let p = cloud.points[i as usize];
                    let q = plane_from_camera * crate::geometry::p3(p);
                    (plane.height(&p), [q.x, q.y])
                }))
            })
        })
        .map(|indices| cluster_of(cloud, plane, indices))
        .collect();
    out.sort_by(|a, b| b.size.cmp(&a.size).then(a.indices[0].cmp(&b.indices[0])));
    for (k, c) in out.iter_mut().enumerate() {
        c.id = k;
        for &p in &c.indices {
            id[p as usize] = k as u32;
        }
    }
    out
}

/// The pass over every point: the pixels whose height above the plane is in range (outside the
/// supports), listed with compact ids in `id` (the union-find runs over them only); with the
/// count of finite points and whether any coordinate is infinite.
fn candidate_pixels(
    cloud: &PointCloud,
    plane: &Plane,
    opts: &ClusterOptions,
    supports: &[Support],
    id: &mut [u32],
) -> (Vec<u32>, usize, bool) {
    let excluded = support_exclusion(plane, supports);
    let surfaces: Vec<_> = plane.surfaces.iter().map(|w| w.cover(plane)).collect();
    let n = cloud.points.len();
    // One pass: candidate pixels get compact ids (the union-find runs over them only).
    let (nx, ny, nz, d) = plane_coefficients_f32(plane);
    let (lo, hi) = (opts.min_height_m as f32, opts.max_height_m as f32);
    const EXP: u32 = 0x7F80_0000;
    // The pass over every point, on two threads for large clouds (one half each: the pass is
    // bound by memory, and each core's cache takes half). Each half lists its candidate
    // pixels; ids are made global after.
    // The height is finite exactly when all three coordinates are (a NaN or infinite
    // coordinate makes it NaN or infinite), so it also counts finite points; only blocks with
    // a non-finite height are looked at for an infinite coordinate. The pass runs in blocks of
    // `BLOCK` points, each in loops without branches (heights, then the finite count and the
    // in-range flags), so that the compiler vectorizes them; a block's candidates are listed
    // only when it has one.
    const BLOCK: usize = 64;
    let scan = |points: &[[f32; 3]], ids: &mut [u32], offset: usize| -> (Vec<u32>, usize, bool) {
        let mut pixels = Vec::new();
        let (mut finite, mut infinite) = (0usize, false);
        let mut heights = [0.0f32; BLOCK];
        let mut in_range = [0u8; BLOCK];
        for (b, (block, block_ids)) in points.chunks(BLOCK).zip(ids.chunks_mut(BLOCK)).enumerate() {
            let m = block.len();
            for (ht, p) in heights.iter_mut().zip(block) {
                *ht = nx * p[0] + ny * p[1] + nz * p[2] + d;
            }
            let (mut finite_here, mut any_in_range) = (0u32, 0u8);
            for (flag, &ht) in in_range.iter_mut().zip(&heights[..m]) {
                finite_here += u32::from(ht.to_bits() & EXP != EXP);
                *flag = u8::from(ht >= lo) & u8::from(ht <= hi);
                any_in_range |= *flag;
            }
            finite += finite_here as usize;
            if (finite_here as usize) < m {
                infinite |= block
                    .iter()
                    .flatten()
                    .fold(false, |acc, v| acc | (v.to_bits() & 0x7FFF_FFFF == EXP));
            }
            if any_in_range != 0 {
                for (j, (&flag, slot)) in in_range[..m].iter().zip(block_ids.iter_mut()).enumerate()
                {
                    if flag != 0 {
                        if !supports.is_empty() && excluded(&block[j]) {
                            continue;
                        }
                        if !surfaces.is_empty() && surfaces.iter().any(|w| w.holds(&block[j])) {
                            continue;
                        }
                        *slot = pixels.len() as u32;
                        pixels.push((offset + b * BLOCK + j) as u32);
                    }
                }
            }
        }
        (pixels, finite, infinite)
    };
    let half = if n >= 100_000 { n / 2 } else { n };
    let (ids_a, ids_b) = id.split_at_mut(half);
    let (pts_a, pts_b) = cloud.points.split_at(half);
    let ((mut pixels, fa, ia), (pb, fb, ib)) = if pts_b.is_empty() {
        (scan(pts_a, ids_a, 0), (Vec::new(), 0, false))
    } else {
        on_two_threads(|| scan(pts_a, ids_a, 0), || scan(pts_b, ids_b, half))
    };
    let base = pixels.len() as u32;
    for &q in &pb {
        id[q as usize] += base;
    }
    pixels.extend_from_slice(&pb);
    (pixels, fa + fb, ia || ib)
}

/// The candidate pixels joined into groups of neighbours closer than `tolerance_m`, each group
/// its pixel indices, in the order of the first pixel. `pixels` is in increasing order and
/// `id` gives each its place in it (`u32::MAX` for other pixels).
///
/// Large lists are joined on two threads, the rows above and below a row near the middle,
/// each over its part of the forest; the joins across that row are made after, through the
/// whole forest. The groups are the connected sets whatever the order of the joins, and are
/// read out in pixel order, so the result is the same on one thread or two (test
/// `connected_groups_do_not_depend_on_the_split`).
fn connected(cloud: &PointCloud, pixels: &[u32], id: &[u32], tolerance_m: Real) -> Vec<Vec<u32>> {
    connected_split(cloud, pixels, id, tolerance_m, CONNECTED_TWO_THREADS_MIN)
}

/// The fewest candidate pixels that [`connected`] joins on two threads (below it the second
/// thread's start costs about what it saves).
const CONNECTED_TWO_THREADS_MIN: usize = 40_000;

/// [`connected`], on two threads from `two_threads_min` pixels.
fn connected_split(
    cloud: &PointCloud,
    pixels: &[u32],
    id: &[u32],
    tolerance_m: Real,
    two_threads_min: usize,
) -> Vec<Vec<u32>> {
    let (w, h) = (cloud.width, cloud.height);
    let tol2 = (tolerance_m * tolerance_m) as f32;
    let n = pixels.len();
    let mut uf = UnionFind::new(n);
    // The split: the first pixel of the row of the middle one (0 on one thread).
    let split = if n > 0 && n >= two_threads_min && w > 0 {
        let row_start = (pixels[n / 2] as usize / w * w) as u32;
        pixels.partition_point(|&p| p < row_start)
    } else {
        0
    };
    // Forward neighbours: right, down, down-right, down-left, and two-pixel steps that bridge a
    // single missing pixel. Each joins the pixel with one later in `pixels`: a pixel above the
    // split may join one below it (deferred), one below it only ones below it.
    let offsets: [(isize, isize); 6] = [(1, 0), (0, 1), (1, 1), (-1, 1), (2, 0), (0, 2)];
    let join =
        |ks: std::ops::Range<usize>, part: &mut UnionFindPart<'_>, across: &mut Vec<(u32, u32)>| {
            // The row is divided out only where it changes (the pixels come in increasing order).
            let mut v = 0usize;
            for k in ks {
                let i = pixels[k] as usize;
                if i < v * w || i >= (v + 1) * w {
                    v = i / w;
                }
                let u = i - v * w;
                // The pixel's root, found once for its six joins.
                let mut root = None;
                for &(du, dv) in &offsets {
                    let (uu, vv) = (u as isize + du, v as isize + dv);
                    if uu < 0 || uu >= w as isize || vv >= h as isize {
                        continue;
                    }
                    let j = vv as usize * w + uu as usize;
                    if id[j] != u32::MAX && dist2(&cloud.points[i], &cloud.points[j]) <= tol2 {
                        if split > 0 && k < split && id[j] as usize >= split {
                            across.push((k as u32, id[j]));
                        } else {
                            let r = *root.get_or_insert_with(|| part.find(k as u32));
                            root = Some(part.union_root(r, id[j]));
                        }
                    }
                }
            }
        };
    let mut across = Vec::new();
    {
        let (mut top, mut bottom) = uf.split_at(split);
        if split == 0 {
            join(0..n, &mut bottom, &mut across);
        } else {
            let (a, _) = on_two_threads(
                || {
                    let mut a = Vec::new();
                    join(0..split, &mut top, &mut a);
                    a
                },
                || join(split..n, &mut bottom, &mut Vec::new()),
            );
            across = a;
        }
    }
    for (a, b) in across {
        uf.union(a, b);
    }
    // Group by root.
    let mut slot = vec![u32::MAX; n];
    let mut groups: Vec<Vec<u32>> = Vec::new();
    for (k, &pi) in pixels.iter().enumerate() {
        let r = uf.find(k as u32) as usize;
        if slot[r] == u32::MAX {
            slot[r] = groups.len() as u32;
            groups.push(Vec::new());
        }
        groups[slot[r] as usize].push(pi);
    }
    groups
}

/// A group of pixels as a cluster: its camera-frame box, height range and pixel box.
fn cluster_of(cloud: &PointCloud, plane: &Plane, indices: Vec<u32>) -> Cluster {
    let mut bmin = [Real::MAX; 3];
    let mut bmax = [Real::MIN; 3];
    let mut hr = [Real::MAX, Real::MIN];
    let mut pb = PixelBox::EMPTY;
    for &i in &indices {
        let p = &cloud.points[i as usize];
        for k in 0..3 {
            bmin[k] = bmin[k].min(p[k] as Real);
            bmax[k] = bmax[k].max(p[k] as Real);
        }
        let ht = plane.height(p);
        hr = [hr[0].min(ht), hr[1].max(ht)];
        let (u, v) = pixel_uv(i as usize, cloud.width);
        pb.include(u, v);
    }
    Cluster {
        id: 0,
        size: indices.len(),
        bbox_min_camera: bmin,
        bbox_max_camera: bmax,
        height_range_m: hr,
        pixel_bbox: pb,
        indices,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::Iso3;
    use rand::{Rng, SeedableRng};
    use rand_pcg::Pcg64Mcg;

    fn flat_plane() -> Plane {
        // Plane z = 2 facing the camera: normal (0,0,-1), offset 2.
        Plane {
            normal: [0.0, 0.0, -1.0],
            offset_m: 2.0,
            inliers: 0,
            area_m2: 0.0,
            rms_m: 0.0,
            up_angle_rad: None,
            extent_hull_in_plane: vec![[-10.0, -10.0], [10.0, -10.0], [10.0, 10.0], [-10.0, 10.0]],
            surfaces: Vec::new(),
            camera_from_plane: Iso3::translation(0.0, 0.0, 2.0),
        }
    }

    /// An organized w x h cloud of points 4 mm apart at the depth `z(u, v)`.
    fn grid_cloud(w: usize, h: usize, z: impl Fn(usize, usize) -> f32) -> PointCloud {
        PointCloud {
            points: (0..w * h)
                .map(|i| {
                    let (u, v) = pixel_uv(i, w);
                    [u as f32 * 0.004, v as f32 * 0.004, z(u, v)]
                })
                .collect(),
            width: w,
            height: h,
            intrinsics: None,
        }
    }

    /// The groups are the same joined on one thread or two: on a noisy scene of a box and a
    /// ring that cross the middle row (where the list is split) and a strip broken every
    /// seventh row, forced onto two threads.
    #[test]
    fn connected_groups_do_not_depend_on_the_split() {
        let mut rng = Pcg64Mcg::seed_from_u64(7);
        let noise: Vec<f32> = (0..240 * 160)
            .map(|_| rng.random_range(-0.01..0.01))
            .collect();
        let c = grid_cloud(240, 160, |u, v| {
            let (x, y) = (u as f32 - 120.0, v as f32 - 80.0);
            let r = (x * x + y * y).sqrt();
            let raised = (20..60).contains(&u) && (10..150).contains(&v)
                || (40.0..48.0).contains(&r)
                || (200..230).contains(&u) && v % 7 != 0;
            if raised {
                1.9 + noise[v * 240 + u]
            } else {
                2.0
            }
        });
        let plane = flat_plane();
        let opts = small_clusters();
        let mut id = vec![u32::MAX; c.points.len()];
        let (pixels, _, _) = candidate_pixels(&c, &plane, &opts, &[], &mut id);
        assert!(pixels.len() > 5000);
        let one = connected_split(&c, &pixels, &id, opts.tolerance_m, usize::MAX);
        let two = connected_split(&c, &pixels, &id, opts.tolerance_m, 0);
        assert!(one.len() >= 3, "{} groups", one.len());
        assert_eq!(one, two);
        // The pixels of a group come in increasing order, the groups by their first pixel.
        assert!(one.iter().all(|g| g.windows(2).all(|p| p[0] < p[1])));
        assert!(one.windows(2).all(|g| g[0][0] < g[1][0]));
    }

    /// Default options, keeping clusters of 10 points or more.
    fn small_clusters() -> ClusterOptions {
        ClusterOptions {
            min_points: 10,
            ..Default::default()
        }
    }

    #[test]
    fn two_boxes_make_two_clusters_and_gaps_are_bridged() {
        let (w, h) = (40, 20);
        let mut c = grid_cloud(w, h, |u, v| {
            if (2..12).contains(&u) && (2..18).contains(&v) {
                1.9
            } else if (20..38).contains(&u) && (2..18).contains(&v) {
                1.85
            } else {
                2.0
            }
        });
        // A one-pixel column of missing depth through the second box.
        for v in 0..h {
            c.points[v * w + 28] = [f32::NAN; 3];
        }
        let cl = clusters_above(&c, &flat_plane(), &small_clusters());
        assert_eq!(
            cl.len(),
            2,
            "{:?}",
            cl.iter().map(|c| c.size).collect::<Vec<_>>()
        );
        assert_eq!(cl[0].size, 17 * 16);
        assert_eq!(cl[1].size, 10 * 16);
        assert!((cl[1].height_range_m[0] - 0.1).abs() < 1e-5);
    }

    #[test]
    fn the_pass_counts_values_and_labels_across_blocks_and_halves() {
        // Large enough for the two-thread pass; the box straddles the halves' border and block
        // borders, and an infinite coordinate sits far from the box.
        let (w, h) = (401, 300);
        let mut c = grid_cloud(w, h, |u, v| {
            let boxed = (100..163).contains(&u) && (140..161).contains(&v);
            if boxed { 1.9 } else { 2.0 }
        });
        for k in (0..w * h).step_by(7) {
            c.points[k] = [f32::NAN; 3];
        }
        let opts = small_clusters();
        let finite = c.points.iter().filter(|p| p[2].is_finite()).count();
        let boxed = (0..w * h).filter(|&k| c.points[k][2] == 1.9).count();
        let (cl, label, counts) = clusters_labels_counts(&c, &flat_plane(), &opts);
        assert_eq!((counts.finite, counts.any_infinite), (finite, false));
        assert_eq!(cl.len(), 1);
        assert_eq!(cl[0].size, boxed);
        assert_eq!(label.iter().filter(|&&l| l == 0).count(), boxed);
        assert_eq!(cl[0].pixel_bbox, [100, 140, 162, 160]);
        c.points[w * h - 5] = [0.0, f32::NEG_INFINITY, 2.0];
        let (_, _, counts) = clusters_labels_counts(&c, &flat_plane(), &opts);
        assert!(counts.any_infinite);
    }
}
