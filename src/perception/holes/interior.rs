//! Whether a loop is seen through: the pixels inside its contour against the loop's depth
//! (background behind it, surface in front, or nothing measured), with the distance transform
//! that keeps the interior off the rim and the Wilson bound on the seen-through fraction.

use crate::geometry::Real;
use crate::perception::cloud::is_finite;
use crate::perception::grid::Grid;
use crate::perception::mesh2d::{ClusterMesh, Loop};

use super::*;

/// Lower end of the one-sided 95 % Wilson score interval of a fraction `k / n` (0 when `n` is 0).
pub fn wilson_lower_bound(k: usize, n: usize) -> Real {
    if n == 0 {
        return 0.0;
    }
    let z: Real = 1.645;
    let (n, p) = (n as Real, k as Real / n as Real);
    let z2n = z * z / n;
    let centre = p + 0.5 * z2n;
    let spread = z * (p * (1.0 - p) / n + 0.25 * z2n / n).sqrt();
    ((centre - spread) / (1.0 + z2n)).max(0.0)
}

/// Pixels strictly inside a pixel-coordinate polygon (even-odd rule at pixel centres).
pub fn interior_pixels(poly_px: &[[i64; 2]], mut visit: impl FnMut(usize, usize)) {
    let (mut vmin, mut vmax) = (i64::MAX, i64::MIN);
    for p in poly_px {
        vmin = vmin.min(p[1]);
        vmax = vmax.max(p[1]);
    }
    let n = poly_px.len();
    let mut xs: Vec<Real> = Vec::new();
    for v in (vmin + 1)..vmax {
        xs.clear();
        let y = v as Real;
        for i in 0..n {
            let a = poly_px[i];
            let b = poly_px[(i + 1) % n];
            let (ay, by) = (a[1] as Real, b[1] as Real);
            if (ay <= y) != (by <= y) {
                let t = (y - ay) / (by - ay);
                xs.push(a[0] as Real + t * (b[0] - a[0]) as Real);
            }
        }
        xs.sort_by(Real::total_cmp);
        for pair in xs.chunks_exact(2) {
            let u_start = (pair[0] + 1e-9).floor() as i64 + 1;
            let u_end = (pair[1] - 1e-9).ceil() as i64 - 1;
            for u in u_start.max(0)..=u_end {
                visit(u as usize, v as usize);
            }
        }
    }
}

/// Chamfer distance transform in pixels from `seeds` on a `w` x `h` grid: steps of 1 along a
/// row or column and sqrt(2) across, `f32::MAX` where no seed is reached.
///
/// Two raster passes over a grid padded by one pixel of `f32::MAX` on every side (the sum of
/// `f32::MAX` and a step rounds to `f32::MAX`, so the border changes no minimum): each row's
/// terms from the row already swept are taken for the whole row first, in a loop without
/// branches, and only the step from the pixel before is carried along the row.
pub(super) fn distance_transform(
    w: usize,
    h: usize,
    seeds: impl Iterator<Item = (usize, usize)>,
) -> Vec<f32> {
    let pw = w + 2;
    let mut d = vec![f32::MAX; pw * (h + 2)];
    for (u, v) in seeds {
        if u < w && v < h {
            d[(v + 1) * pw + u + 1] = 0.0;
        }
    }
    let (a, b) = (1.0f32, std::f32::consts::SQRT_2);
    let mut across = vec![0.0f32; w];
    // Forward: from the row above and the pixel to the left.
    for v in 1..=h {
        let (done, rest) = d.split_at_mut(v * pw);
        let above = &done[(v - 1) * pw..];
        let row = &mut rest[..pw];
        for (u, t) in across.iter_mut().enumerate() {
            *t = (above[u + 1] + a).min(above[u] + b).min(above[u + 2] + b);
        }
        let mut prev = f32::MAX;
        for (x, t) in row[1..=w].iter_mut().zip(&across) {
            prev = x.min(*t).min(prev + a);
            *x = prev;
        }
    }
    // Backward: from the row below and the pixel to the right.
    for v in (1..=h).rev() {
        let (head, done) = d.split_at_mut((v + 1) * pw);
        let below = &done[..pw];
        let row = &mut head[v * pw..];
        for (u, t) in across.iter_mut().enumerate() {
            *t = (below[u + 1] + a).min(below[u] + b).min(below[u + 2] + b);
        }
        let mut prev = f32::MAX;
        for (x, t) in row[1..=w].iter_mut().zip(&across).rev() {
            prev = x.min(*t).min(prev + a);
            *x = prev;
        }
    }
    let mut out = Vec::with_capacity(w * h);
    for v in 1..=h {
        out.extend_from_slice(&d[v * pw + 1..v * pw + 1 + w]);
    }
    out
}

/// What the camera sees inside a loop: every pixel inside it that is not the loop's own
/// material (`total`), and on a regular subsample of them, how many lie behind the loop or in
/// front of it (the others have no depth).
#[derive(Debug, Clone, Copy)]
pub(super) struct InteriorView {
    pub(super) total: usize,
    pub(super) behind: usize,
    pub(super) front: usize,
    /// Of `behind`, the missing pixels that the projector's shadow puts behind the loop
    /// (see `MissingRun::least_shadowed_depth_m`).
    pub(super) shadowed: usize,
}

impl InteriorView {
    /// The view without the pixels only the projector's shadow puts behind the loop.
    pub(super) fn measured_only(&self) -> Self {
        InteriorView {
            behind: self.behind - self.shadowed,
            shadowed: 0,
            ..*self
        }
    }
}

/// Classifies the pixels inside a loop against the depth of the contour near each of them
/// (see [`InteriorView`]): `contour_uvz`, a sample of the contour's pixels and depths.
pub(super) fn view_inside(
    ctx: &HoleContext<'_>,
    mesh: &ClusterMesh,
    lp: &Loop,
    contour_px: &[[u32; 2]],
    contour_uvz: &[(Real, Real, Real)],
) -> InteriorView {
    let o = ctx.opts;
    let w = ctx.cloud.width;
    // Seen through means behind the nearby contour: each interior pixel is compared with the
    // mean depth of its three nearest measured contour vertices (in the image), so a tilted
    // hole or a ring standing on the table is judged locally, and a cup's bottom (level with
    // its own contour) is not taken for the table behind a hole. Guessed vertices only say
    // "nearer than the range", so anything measured is behind them (a cup's inner wall next to
    // its rim, too near to be measured): they count only when too few are measured.
    let local_depth = |u: usize, v: usize| -> Real {
        let mut best = [(Real::MAX, 0.0); 3];
        for &(cu, cv, cz) in contour_uvz {
            let d = (cu - u as Real).powi(2) + (cv - v as Real).powi(2);
            // Keep the three nearest, in order, by insertion.
            if d < best[2].0 {
                if d < best[1].0 {
                    best[2] = best[1];
                    if d < best[0].0 {
                        best[1] = best[0];
                        best[0] = (d, cz);
                    } else {
                        best[1] = (d, cz);
                    }
                } else {
                    best[2] = (d, cz);
                }
            }
        }
        best.iter().map(|b| b.1).sum::<Real>() / 3.0
    };
    // The local depth lies between the sampled contour's nearest and farthest depth: a pixel
    // clear of that range (by a hair more than rounding) is classified without the search.
    let (z_near, z_far) = contour_uvz
        .iter()
        .fold((Real::MAX, Real::MIN), |(a, b), c| (a.min(c.2), b.max(c.2)));
    let hair = 1e-9;
    // Classify what is seen inside the loop.
    let poly_px: Vec<[i64; 2]> = contour_px
        .iter()
        .map(|p| [p[0] as i64, p[1] as i64])
        .collect();
    let (mut total, mut behind, mut front) = (0usize, 0usize, 0usize);
    // Large holes are classified on a regular subsample of their pixels (every `stride`-th
    // row and column), enough for the fractions; `total` counts every pixel.
    let span = {
        let (mut lo, mut hi) = ([u32::MAX; 2], [0u32; 2]);
        for p in contour_px {
            lo = [lo[0].min(p[0]), lo[1].min(p[1])];
            hi = [hi[0].max(p[0]), hi[1].max(p[1])];
        }
        ((hi[0] - lo[0]) as usize + 1) * ((hi[1] - lo[1]) as usize + 1)
    };
    let stride = ((span as Real / 400.0).sqrt().floor() as usize).max(1);
    let mut run = MissingRun::default();
    let mut shadowed = 0usize;
    interior_pixels(&poly_px, |u, v| {
        if u >= w || v >= ctx.cloud.height {
            return;
        }
        if mesh.component_of(u, v) == Some(lp.component) {
            return;
        }
        total += 1;
        if u % stride != 0 || v % stride != 0 {
            return;
        }
        let p = &ctx.cloud.point(v * w + u);
        let is_behind = |z: Real| {
            if z > z_far + o.behind_margin_m + hair {
                true
            } else if z < z_near + o.behind_margin_m - hair {
                false
            } else {
                z > local_depth(u, v) + o.behind_margin_m
            }
        };
        if is_finite(p) {
            if is_behind(p[2] as Real) {
                behind += 1;
            } else {
                front += 1;
            }
        } else if ctx.projector_fb_px_m > 0.0 {
            if run.v != v || u < run.a || u >= run.b {
                run = MissingRun::around(ctx.cloud, u, v);
            }
            // A lower bound only: behind when even it is, else unknown.
            if run
                .least_shadowed_depth_m(ctx.projector_fb_px_m)
                .is_some_and(is_behind)
            {
                behind += 1;
                shadowed += 1;
            }
        }
    });
    InteriorView {
        total,
        behind,
        front,
        shadowed,
    }
}

/// A row's run of missing pixels `a..b` on row `v`, with the depths (camera z, metres) of the
/// measured pixels either side of it (`None` at the image's edge).
#[derive(Debug, Clone, Copy, Default)]
struct MissingRun {
    v: usize,
    a: usize,
    b: usize,
    z_minus_u: Option<Real>,
    z_plus_u: Option<Real>,
}

impl MissingRun {
    /// The run of missing pixels that (`u`, `v`), itself missing, lies in.
    fn around(cloud: &Grid<'_>, u: usize, v: usize) -> Self {
        let w = cloud.width;
        let depth = |i: usize| {
            let p = cloud.point(v * w + i);
            is_finite(&p).then_some(p[2] as Real)
        };
        let (mut a, mut b) = (u, u + 1);
        while a > 0 && depth(a - 1).is_none() {
            a -= 1;
        }
        while b < w && depth(b).is_none() {
            b += 1;
        }
        MissingRun {
            v,
            a,
            b,
            z_minus_u: a.checked_sub(1).and_then(depth),
            z_plus_u: (b < w).then(|| depth(b)).flatten(),
        }
    }

    /// The least depth (camera z, metres) of what the run's pixels see, if the projector's
    /// shadow explains the run (`fb_px_m`, focal length in pixels times the projector's
    /// baseline along +u in metres): the measured pixel on its +u side, at depth z, casts a
    /// shadow fb (1 / z - 1 / z_behind) pixels long on a surface at z_behind, and the run is at
    /// most that long (shorter where nearer material ends it on its -u side), less one pixel
    /// for the occluder's grazing edge. `None` when the run is not bounded by measured pixels
    /// on both sides, when that depth is not beyond its -u side (the shadow may then fall on
    /// the -u surface itself: a box's edge on the table, a handle's on its body), or when the
    /// run is longer than the shadow its +u side casts at infinity (then the shadow does not
    /// explain it: dropout, a dark surface). The first test is that of the deep shadows which
    /// bridging leaves open (`gaps::shadow::deep_shadows`); the longest run kept here is one
    /// pixel longer than there (L - 1 < fb / z against L <= fb / z).
    ///
    /// A handle seen against a background far behind it (a mug on a box, the table below) can
    /// lie wholly in its own shadow: no pixel inside the loop has depth, yet the length of each
    /// row's run says how far behind the loop the unlit surface is.
    fn least_shadowed_depth_m(&self, fb_px_m: Real) -> Option<Real> {
        let (z_minus_u, z_plus_u) = (self.z_minus_u?, self.z_plus_u?);
        let len_px = (self.b - self.a) as Real;
        let inverse = 1.0 / z_plus_u - (len_px - 1.0).max(0.0) / fb_px_m;
        (inverse > 0.0 && 1.0 / inverse > z_minus_u).then(|| 1.0 / inverse)
    }
}

/// The seen-through test on what is seen inside a loop: the fraction of its measured interior
/// pixels that lie behind it (`Ok`), or why the loop is not a hole.
pub(super) fn seen_through_verdict(
    view: &InteriorView,
    o: &HoleOptions,
) -> Result<Real, (RejectReason, String)> {
    let InteriorView {
        total,
        behind,
        front,
        shadowed,
    } = *view;
    let measured = behind + front;
    let lower = wilson_lower_bound(behind, measured);
    let seen = if measured > 0 {
        behind as Real / measured as Real
    } else {
        0.0
    };
    if total < o.min_interior_pixels {
        return Err((
            RejectReason::TooSmall,
            format!(
                "{total} pixels inside the loop, need {} (a fold of one surface, not a hole)",
                o.min_interior_pixels
            ),
        ));
    }
    let seen_through =
        seen >= o.min_seen_through_fraction || lower >= o.min_seen_through_lower_bound;
    if measured == 0 || (measured < o.min_interior_pixels && !seen_through) {
        // No depth inside, or too few pixels with depth to tell (a speck of the handle's own
        // surface among the missing depth of an opening in the projector's shadow).
        if !o.accept_unmeasured {
            let detail = if measured == 0 {
                format!("all {total} pixels inside the loop have no depth")
            } else {
                format!(
                    "only {measured} of {total} pixels inside the loop have depth, fewer than {} ({behind} behind the loop)",
                    o.min_interior_pixels
                )
            };
            return Err((RejectReason::InteriorUnmeasured, detail));
        }
    } else if !seen_through {
        return Err((
            RejectReason::NotSeenThrough,
            format!(
                "{behind} of {measured} measured pixels inside are behind the loop{} (fraction {seen:.2} < {:.2}, lower bound {:.2} < {:.2})",
                if shadowed > 0 {
                    format!(" ({shadowed} of them missing, put behind by the projector's shadow)")
                } else {
                    String::new()
                },
                o.min_seen_through_fraction,
                lower,
                o.min_seen_through_lower_bound
            ),
        ));
    }
    Ok(seen)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::perception::cloud::PointCloud;

    /// The run around pixel `at` of one row: `left` depths, `gap` missing pixels, `right`.
    fn run_in_row(left: &[f32], gap: usize, right: &[f32], at: usize) -> MissingRun {
        let mut pts: Vec<[f32; 3]> = left.iter().map(|&z| [0.0, 0.0, z]).collect();
        pts.extend(std::iter::repeat_n([f32::NAN; 3], gap));
        pts.extend(right.iter().map(|&z| [0.0, 0.0, z]));
        let cloud = PointCloud {
            width: pts.len(),
            points: pts,
            height: 1,
            intrinsics: None,
        };
        MissingRun::around(&Grid::new(&cloud), at, 0)
    }

    #[test]
    fn the_distance_transform_is_the_octile_distance_to_the_nearest_seed() {
        // On a grid without obstacles the two passes give the shortest 8-connected path with
        // steps 1 and sqrt(2): max(du, dv) + (sqrt(2) - 1) min(du, dv) to the nearest seed.
        let (w, h) = (37, 23);
        let seeds = [(0, 0), (36, 22), (12, 7), (30, 3), (5, 20)];
        let d = distance_transform(w, h, seeds.iter().copied());
        for v in 0..h {
            for u in 0..w {
                let want = seeds
                    .iter()
                    .map(|&(su, sv): &(usize, usize)| {
                        let (du, dv) = (u.abs_diff(su) as f32, v.abs_diff(sv) as f32);
                        du.max(dv) + (std::f32::consts::SQRT_2 - 1.0) * du.min(dv)
                    })
                    .fold(f32::MAX, f32::min);
                assert!(
                    (d[v * w + u] - want).abs() < 1e-4,
                    "({u}, {v}): {} != {want}",
                    d[v * w + u]
                );
            }
        }
        // No seed (or only seeds outside the grid): nothing is reached.
        let none = distance_transform(4, 3, [(4, 0), (0, 3)].into_iter());
        assert!(none.iter().all(|&x| x == f32::MAX));
        // One row and one column.
        assert_eq!(
            distance_transform(5, 1, [(2, 0)].into_iter()),
            vec![2.0, 1.0, 0.0, 1.0, 2.0]
        );
        assert_eq!(
            distance_transform(1, 3, [(0, 2)].into_iter()),
            vec![2.0, 1.0, 0.0]
        );
    }

    #[test]
    fn a_shadows_length_bounds_the_depth_of_what_lies_in_it() {
        // f = 525, baseline 7.5 cm: fb = 39.375 pixel metres.
        let fb = 525.0 * 0.075;
        // A handle's two sides at 0.94 (-u) and 0.90 m (+u), 10 missing pixels between them:
        // the +u side's shadow is 9 pixels or more long on what lies behind, so that is at
        // least 1 / (1 / 0.90 - 9 / fb) = 1.133 m deep.
        let r = run_in_row(&[0.94, 0.94], 10, &[0.90, 0.90], 5);
        assert_eq!((r.a, r.b), (2, 12));
        let z = r.least_shadowed_depth_m(fb).expect("bounded");
        assert!((z - 1.0 / (1.0 / 0.90 - 9.0 / fb)).abs() < 1e-6, "{z}");
        // The same run found from its last pixel.
        let r = run_in_row(&[0.94, 0.94], 10, &[0.90, 0.90], 11);
        assert_eq!((r.a, r.b), (2, 12));
        // The bound of a run, found from its first missing pixel.
        let bound = |left: &[f32], gap: usize, right: &[f32]| {
            run_in_row(left, gap, right, left.len()).least_shadowed_depth_m(fb)
        };
        // One pixel says nothing beyond the +u side itself (the grazing edge).
        assert!(bound(&[0.94], 1, &[0.90]).is_none());
        // A box's edge at 0.90 m on the table at 1.00 m: its 4.4-pixel shadow falls on the
        // table (-u) and says nothing deeper than that: no bound.
        assert!(bound(&[1.0], 4, &[0.90]).is_none());
        // Longer than that shadow: something behind the table's edge lies in it.
        let z = bound(&[1.0], 7, &[0.90]).unwrap();
        assert!(z > 1.0, "{z}");
        // Open at the image's edge: no bound.
        assert!(bound(&[], 10, &[0.90]).is_none());
        assert!(bound(&[0.9], 10, &[]).is_none());
        // Longer than the shadow at infinity (fb / 0.90 = 43.75 pixels): not the shadow.
        assert!(bound(&[0.94], 50, &[0.90]).is_none());
    }
}
