//! Raised support surfaces: the horizontal face of a box (or of any object) that another
//! object stands on, found inside the clusters above the table.
//!
//! An object standing on a box is one cluster with the box (they touch), and the box top seen
//! through a ring or handle fills its opening in the image, so no loop is found. The table
//! has the same effect on objects standing on it and is taken out by height (points within
//! `min_height_m` of it are not objects). A raised support is taken out the same way: a face
//! parallel to the table, filled (its points cover most of their convex hull), level (its
//! local normals near the table's: a horizontal band through a wall seen obliquely passes the
//! fill test, its points' footprints being reckoned as if on a horizontal face), large enough
//! (`min_area_m2`) and with object points
//! standing on it inside its hull. Its points, and those within `min_height_m` above it,
//! leave the clusters; the objects on it become clusters of their own and their openings
//! empty, exactly as on the table. A box with nothing on it is left alone. A face is judged
//! with the strips at its height that lie within `strip_margin_m` of it (clusters wholly in a
//! thin band: the far part of a box top, seen past a ring standing on it, is cut off from the
//! near part by the ring and clusters apart); without them a top half hidden by its object
//! covers less than half of its own hull.

use serde::Serialize;

use crate::geometry::Real;
use crate::perception::cloud::{PointCloud, is_finite};
use crate::perception::cluster::Cluster;
use crate::perception::plane::{
    GrownConvex, Plane, convex_contains, convex_contains_within, convex_hull, tilt_from_deg,
};

/// Options of the raised-support stage.
#[derive(Debug, Clone, Serialize)]
pub struct SupportOptions {
    /// Look for raised supports at all (default on).
    pub enabled: bool,
    /// Half thickness of the face's height band (default 4 mm: Kinect noise on a face seen
    /// at about 1 m).
    pub band_m: Real,
    /// Fewest points on a face (default 300).
    pub min_points: usize,
    /// Smallest face, convex-hull area (default 60 cm2: the largest curved patch of a mug that
    /// passes the other tests, seen with the bound at 25 cm2, is 41 cm2 (seed 1180; 30 cm2 on
    /// 1148), and the visible top of a box only as large as a standing ring's footprint is
    /// 73-78 cm2 (stacked seeds 1079, 1045); 80 cm2 left those rings one cluster with their box).
    pub min_area_m2: Real,
    /// Smallest fraction of the hull its points cover (default 0.5; a filled face is near 1,
    /// a horizontal slice through a wall far below).
    pub min_fill: Real,
    /// Steepest face, as the median angle between the table's normal and the surface's local
    /// normals at the face's points, degrees (default 45). Faces of boxes and platforms in
    /// the generator's scenes and in the real scans are at 9-24 degrees (the normals of
    /// neighbouring Kinect points are noisy); the horizontal band of a wall behind the table,
    /// which passes the fill test because its points' footprints are reckoned as if they lay
    /// on a horizontal face, is at 74-81.
    pub max_tilt_deg: Real,
    /// Fewest points of the cluster standing on the face: more than `resting_above_m` above
    /// it, inside its hull (default 40).
    pub min_resting_points: usize,
    /// Height above the face from which a point stands on it (default 2 cm).
    pub resting_above_m: Real,
    /// Lowest face above the table (default 3 cm; below that the table's own band applies).
    pub min_height_m: Real,
    /// How far beyond the face's hull points in its band still belong to it (default 1.5 cm:
    /// a face's edge seen only through an object standing on it, such as the strip of a box
    /// top behind a ring, lies just outside the hull of the rest of the face).
    pub hull_margin_m: Real,
    /// How far beyond the face's hull a cluster lying wholly in its band is still a piece of
    /// the face (default 10 cm): the far edge of a box top seen only through a handle or ring
    /// standing on it lies up to 8 cm beyond the hull of the rest of the top (insertion seeds
    /// 42010: 1.8-2.5 cm, 42065: 1.5-5.8, 42156: 3.0-6.1, 43195: 2.9-7.9), the object's body
    /// hiding what lies between. A cluster with any point above or below the band (an object
    /// beside the box) is never taken.
    pub strip_margin_m: Real,
}

impl Default for SupportOptions {
    fn default() -> Self {
        SupportOptions {
            enabled: true,
            band_m: 0.004,
            min_points: 300,
            min_area_m2: 0.006,
            min_fill: 0.5,
            max_tilt_deg: 45.0,
            min_resting_points: 40,
            resting_above_m: 0.02,
            min_height_m: 0.03,
            hull_margin_m: 0.015,
            strip_margin_m: 0.10,
        }
    }
}

/// A raised support surface, in the table's plane frame.
#[derive(Debug, Clone, Serialize)]
pub struct Support {
    /// The cluster (of the first clustering) it was found in.
    pub cluster_id: usize,
    /// Height of the face above the table (median of its points).
    pub height_m: Real,
    /// Points on the face (within `band_m`).
    pub points: usize,
    /// Convex hull of the face in the table's plane frame (x, y), counter-clockwise.
    pub hull_in_plane: Vec<[Real; 2]>,
    pub area_m2: Real,
    /// Fraction of the hull the face's points cover.
    pub fill: Real,
    /// Median angle between the table's normal and the face's local surface normals, degrees.
    pub tilt_deg: Real,
    /// Points of the cluster standing on it.
    pub resting_points: usize,
    /// Heights above the table that leave the clusters inside the hull: the face's band and
    /// the objects' lowest `min_height_m` above it.
    pub excluded_heights_m: [Real; 2],
    /// Margin beyond the hull within which points in that band still belong to the face.
    pub hull_margin_m: Real,
    /// Margin beyond the hull within which a cluster wholly in that band is a piece of the
    /// face (see [`Support::holds_strip`]).
    pub strip_margin_m: Real,
}

impl Support {
    /// True when a point at `height_m` above the table, at `xy` in the table's plane frame,
    /// belongs to this support (and not to an object).
    pub fn excludes(&self, height_m: Real, xy: [Real; 2]) -> bool {
        self.in_band(height_m) && self.covers(xy)
    }

    /// True when `height_m` above the table is in the face's band (`excluded_heights_m`).
    pub fn in_band(&self, height_m: Real) -> bool {
        height_m >= self.excluded_heights_m[0] && height_m <= self.excluded_heights_m[1]
    }

    /// True when `xy` (the table's plane frame) lies over the face: inside its hull grown by
    /// `hull_margin_m`.
    pub fn covers(&self, xy: [Real; 2]) -> bool {
        convex_contains_within(&self.hull_in_plane, xy, self.hull_margin_m)
    }

    /// The face's hull grown by `hull_margin_m`, for testing many points ([`Support::covers`]).
    pub fn cover(&self) -> GrownConvex<'_> {
        GrownConvex::new(&self.hull_in_plane, self.hull_margin_m)
    }

    /// True when a cluster, given as its points' heights above the table and positions in
    /// the table's plane frame, is a strip of this face seen past the objects standing on
    /// it: every point in the face's band and within `strip_margin_m` of its hull.
    pub fn holds_strip(&self, points: impl IntoIterator<Item = (Real, [Real; 2])>) -> bool {
        let [lo, hi] = self.excluded_heights_m;
        let mut any = false;
        for (height_m, xy) in points {
            if height_m < lo
                || height_m > hi
                || !convex_contains_within(&self.hull_in_plane, xy, self.strip_margin_m)
            {
                return false;
            }
            any = true;
        }
        any
    }
}

/// The height bins of a face's histogram.
const BIN_M: Real = 0.002;

/// The height of a cluster's face: the densest band of `2 band_m` above the lowest face height
/// (in bins of 2 mm), then the median of the heights within it; None when the band holds fewer
/// than `min_points`.
fn face_height(heights: &[Real], top_m: Real, opts: &SupportOptions) -> Option<Real> {
    let top = top_m.max(0.0);
    let bins = ((top / BIN_M).ceil() as usize + 1).min(1000);
    let mut hist = vec![0usize; bins];
    for &h in heights {
        if h >= 0.0 {
            hist[((h / BIN_M) as usize).min(bins - 1)] += 1;
        }
    }
    // The densest band of `2 band_m` above the lowest face height.
    let half = ((opts.band_m / BIN_M).round() as usize).max(1);
    let first = (opts.min_height_m / BIN_M).ceil() as usize;
    let (centre, count) = (first..bins)
        .map(|b| {
            let lo = b.saturating_sub(half);
            let hi = (b + half).min(bins - 1);
            (b, hist[lo..=hi].iter().sum::<usize>())
        })
        .max_by_key(|&(b, n)| (n, std::cmp::Reverse(b)))?;
    if count < opts.min_points {
        return None;
    }
    let rough = (centre as Real + 0.5) * BIN_M;
    let mut band: Vec<Real> = heights
        .iter()
        .copied()
        .filter(|h| (h - rough).abs() <= opts.band_m + BIN_M)
        .collect();
    // The median: the element a sort would put in the middle, without sorting them all.
    let mid = band.len() / 2;
    Some(*band.select_nth_unstable_by(mid, Real::total_cmp).1)
}

/// The grid step of the local normals of [`face_tilt_deg`], pixels.
const TILT_STEP_PX: usize = 3;

/// The median angle between the table's normal `n` and the surface's local normal at the
/// given pixels (at most about 400 of them), degrees; the local normal is the cross product of
/// the steps between the pixels `TILT_STEP_PX` to either side in the grid, along u and along v.
/// None when fewer than 20 pixels have all four neighbours.
fn face_tilt_deg(cloud: &PointCloud, n: &crate::geometry::Vec3, pixels: &[u32]) -> Option<Real> {
    let (w, h) = (cloud.width, cloud.height);
    let k = TILT_STEP_PX;
    let at = |u: usize, v: usize| {
        let p = cloud.points[v * w + u];
        is_finite(&p).then(|| crate::geometry::p3(p).coords)
    };
    let mut tilts: Vec<Real> = pixels
        .iter()
        .step_by((pixels.len() / 400).max(1))
        .filter_map(|&i| {
            let (u, v) = (i as usize % w, i as usize / w);
            if u < k || v < k || u + k >= w || v + k >= h {
                return None;
            }
            let along_u = at(u + k, v)? - at(u - k, v)?;
            let along_v = at(u, v + k)? - at(u, v - k)?;
            let normal = along_u.cross(&along_v);
            (normal.norm() > 0.0).then(|| tilt_from_deg(&normal, n))
        })
        .collect();
    if tilts.len() < 20 {
        return None;
    }
    let mid = tilts.len() / 2;
    Some(*tilts.select_nth_unstable_by(mid, Real::total_cmp).1)
}

/// Finds the raised supports in the clusters of a first clustering: at most one per cluster
/// (the face with the most points). `pitch` is the angle of one pixel (1 / focal length).
pub fn find_raised_supports(
    cloud: &PointCloud,
    table: &Plane,
    clusters: &[Cluster],
    pitch: Real,
    object_min_height_m: Real,
    opts: &SupportOptions,
) -> Vec<Support> {
    if !opts.enabled {
        return Vec::new();
    }
    let plane_from_camera = table.camera_from_plane.inverse();
    let n = table.normal_vec();
    // A point's place in the table's plane frame and its pixel's footprint on a horizontal
    // face.
    let on_face = |i: u32| {
        let p = crate::geometry::p3(cloud.points[i as usize]);
        let q = plane_from_camera * p;
        let range_m = p.coords.norm();
        let cos = (n.dot(&p.coords) / range_m.max(1e-6)).abs().max(0.2);
        let side = range_m * pitch;
        ([q.x, q.y], side * side / cos)
    };
    // Clusters lying wholly in one thin height band above the table: pieces of a face seen
    // past what stands on it (the far strip of a box top behind a ring), which a face may take
    // in before its fill is judged. (cluster id, mid height, points in the plane frame,
    // footprint)
    let strips: Vec<(usize, Real, Vec<[Real; 2]>, Real)> = clusters
        .iter()
        .filter(|c| {
            c.height_range_m[0] >= opts.min_height_m
                && c.height_range_m[1] - c.height_range_m[0] <= 2.0 * opts.band_m + BIN_M
        })
        .map(|c| {
            let mut xy = Vec::with_capacity(c.indices.len());
            let mut footprint_m2 = 0.0;
            for &i in &c.indices {
                let (q, f) = on_face(i);
                xy.push(q);
                footprint_m2 += f;
            }
            (
                c.id,
                0.5 * (c.height_range_m[0] + c.height_range_m[1]),
                xy,
                footprint_m2,
            )
        })
        .collect();
    let mut out = Vec::new();
    for c in clusters {
        if c.indices.len() < opts.min_points || c.height_range_m[1] < opts.min_height_m {
            continue;
        }
        let heights: Vec<Real> = c
            .indices
            .iter()
            .map(|&i| table.height(&cloud.points[i as usize]))
            .collect();
        let Some(face_h) = face_height(&heights, c.height_range_m[1], opts) else {
            continue;
        };
        let mut xy = Vec::new();
        let mut band_pixels = Vec::new();
        let mut footprint_m2 = 0.0;
        for (&i, &h) in c.indices.iter().zip(&heights) {
            if (h - face_h).abs() > opts.band_m {
                continue;
            }
            let (q, f) = on_face(i);
            xy.push(q);
            band_pixels.push(i);
            footprint_m2 += f;
        }
        if xy.len() < opts.min_points {
            continue;
        }
        // A horizontal band through a wall or a box's side passes the fill test when it is
        // seen obliquely (its points' footprints are reckoned as if on a horizontal face), but
        // its surface is steep.
        let Some(tilt_deg) = face_tilt_deg(cloud, &n, &band_pixels) else {
            continue;
        };
        if tilt_deg > opts.max_tilt_deg {
            continue;
        }
        let keep = (xy.len() / 800).max(1);
        let mut sample: Vec<[Real; 2]> = xy.iter().copied().step_by(keep).collect();
        let mut hull = convex_hull(&mut sample);
        if hull.len() < 3 {
            continue;
        }
        // The strips at the face's height within `strip_margin_m` of its hull are the same
        // face, seen past the objects on it: without them a box top half hidden by a ring
        // covers less than half of its own hull.
        let own_hull = hull.clone();
        let mut merged = false;
        for (id, h, pts, f) in &strips {
            if *id == c.id
                || (h - face_h).abs() > opts.band_m
                || !pts
                    .iter()
                    .step_by((pts.len() / 50).max(1))
                    .all(|q| convex_contains_within(&own_hull, *q, opts.strip_margin_m))
            {
                continue;
            }
            let keep = (pts.len() / 200).max(1);
            sample.extend(pts.iter().copied().step_by(keep));
            xy.extend_from_slice(pts);
            footprint_m2 += f;
            merged = true;
        }
        if merged {
            hull = convex_hull(&mut sample);
        }
        let points = xy.len();
        let area_m2 = crate::geometry::polygon::signed_area(&hull).abs();
        let fill = footprint_m2 / area_m2.max(1e-12);
        if area_m2 < opts.min_area_m2 || fill < opts.min_fill {
            continue;
        }
        let resting_points = c
            .indices
            .iter()
            .zip(&heights)
            .filter(|&(_, &h)| h > face_h + opts.resting_above_m)
            .filter(|&(&i, _)| {
                let q = plane_from_camera * crate::geometry::p3(cloud.points[i as usize]);
                convex_contains(&hull, [q.x, q.y])
            })
            .count();
        if resting_points < opts.min_resting_points {
            continue;
        }
        out.push(Support {
            cluster_id: c.id,
            height_m: face_h,
            points,
            hull_in_plane: hull,
            area_m2,
            fill,
            tilt_deg,
            resting_points,
            excluded_heights_m: [
                face_h - 2.0 * opts.band_m,
                face_h + object_min_height_m.max(opts.band_m),
            ],
            hull_margin_m: opts.hull_margin_m,
            strip_margin_m: opts.strip_margin_m,
        });
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn box_top() -> Support {
        Support {
            cluster_id: 0,
            height_m: 0.10,
            points: 1000,
            hull_in_plane: vec![[0.0, 0.0], [0.1, 0.0], [0.1, 0.1], [0.0, 0.1]],
            area_m2: 0.01,
            fill: 0.9,
            tilt_deg: 10.0,
            resting_points: 500,
            excluded_heights_m: [0.092, 0.105],
            hull_margin_m: 0.015,
            strip_margin_m: 0.04,
        }
    }

    #[test]
    fn a_strip_in_the_band_just_beyond_the_hull_is_part_of_the_face() {
        let s = box_top();
        // 2-3 cm beyond the far edge, at the top's height: the strip seen through a handle.
        let strip: Vec<(Real, [Real; 2])> = (0..10)
            .map(|i| {
                (
                    0.099 + 0.0005 * (i % 3) as Real,
                    [0.01 * i as Real, 0.12 + 0.001 * i as Real],
                )
            })
            .collect();
        assert!(s.holds_strip(strip.iter().copied()));
        // Not covered by the 1.5 cm margin that takes single points out.
        assert!(!s.covers(strip[5].1));
        // One point above the band (an object beside the box reaching up): not a strip.
        let mut tall = strip.clone();
        tall.push((0.13, [0.05, 0.12]));
        assert!(!s.holds_strip(tall));
        // Beyond the strip margin.
        assert!(!s.holds_strip([(0.10, [0.05, 0.15])]));
        // Nothing is not a strip.
        assert!(!s.holds_strip(std::iter::empty()));
    }
}
