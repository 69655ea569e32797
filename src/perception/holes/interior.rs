//! Whether a loop is seen through: the pixels inside its contour against the loop's depth
//! (background behind it, surface in front, or nothing measured), with the distance transform
//! that keeps the interior off the rim and the Wilson bound on the seen-through fraction.

use crate::geometry::Real;
use crate::perception::cloud::is_finite;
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

/// Chamfer (3-4) distance transform in pixels from `seeds` on a `w` x `h` grid.
pub(super) fn distance_transform(
    w: usize,
    h: usize,
    seeds: impl Iterator<Item = (usize, usize)>,
) -> Vec<f32> {
    let mut d = vec![f32::MAX; w * h];
    for (u, v) in seeds {
        if u < w && v < h {
            d[v * w + u] = 0.0;
        }
    }
    let (a, b) = (1.0f32, std::f32::consts::SQRT_2);
    for v in 0..h {
        for u in 0..w {
            let i = v * w + u;
            let mut m = d[i];
            if u > 0 {
                m = m.min(d[i - 1] + a);
            }
            if v > 0 {
                m = m.min(d[i - w] + a);
                if u > 0 {
                    m = m.min(d[i - w - 1] + b);
                }
                if u + 1 < w {
                    m = m.min(d[i - w + 1] + b);
                }
            }
            d[i] = m;
        }
    }
    for v in (0..h).rev() {
        for u in (0..w).rev() {
            let i = v * w + u;
            let mut m = d[i];
            if u + 1 < w {
                m = m.min(d[i + 1] + a);
            }
            if v + 1 < h {
                m = m.min(d[i + w] + a);
                if u + 1 < w {
                    m = m.min(d[i + w + 1] + b);
                }
                if u > 0 {
                    m = m.min(d[i + w - 1] + b);
                }
            }
            d[i] = m;
        }
    }
    d
}

/// What the camera sees inside a loop: every pixel inside it that is not the loop's own
/// material (`total`), and on a regular subsample of them, how many lie behind the loop or in
/// front of it (the others have no depth).
#[derive(Debug, Clone, Copy)]
pub(super) struct InteriorView {
    pub(super) total: usize,
    pub(super) behind: usize,
    pub(super) front: usize,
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
        if is_finite(p) {
            let z = p[2] as Real;
            let is_behind = if z > z_far + o.behind_margin_m + hair {
                true
            } else if z < z_near + o.behind_margin_m - hair {
                false
            } else {
                z > local_depth(u, v) + o.behind_margin_m
            };
            if is_behind {
                behind += 1;
            } else {
                front += 1;
            }
        }
    });
    InteriorView {
        total,
        behind,
        front,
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
        ..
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
                "{behind} of {measured} measured pixels inside are behind the loop (fraction {seen:.2} < {:.2}, lower bound {:.2} < {:.2})",
                o.min_seen_through_fraction, lower, o.min_seen_through_lower_bound
            ),
        ));
    }
    Ok(seen)
}
