//! Plane polygons: bounds, area, the clearance of a point, the pole of inaccessibility (the
//! point farthest from the outline: the largest inscribed circle), the central pole, outward
//! offsets of a convex polygon, and decimation.

use crate::geometry::Real;

/// Signed distance from `q` to the boundary of a simple polygon (positive inside), but only
/// when it can beat `floor`: as soon as one edge is closer than `floor` the point is rejected
/// without visiting the others.
pub fn clearance_above(poly: &[[Real; 2]], q: [Real; 2], floor: Real) -> Option<Real> {
    let mut inside = false;
    let floor2 = if floor > 0.0 { floor * floor } else { 0.0 };
    let mut best = Real::MAX;
    let n = poly.len();
    for i in 0..n {
        let a = poly[i];
        let b = poly[(i + 1) % n];
        if (a[1] > q[1]) != (b[1] > q[1]) {
            let x = a[0] + (q[1] - a[1]) / (b[1] - a[1]) * (b[0] - a[0]);
            if q[0] < x {
                inside = !inside;
            }
        }
        let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
        let len2 = dx * dx + dy * dy;
        let t = if len2 > 0.0 {
            (((q[0] - a[0]) * dx + (q[1] - a[1]) * dy) / len2).clamp(0.0, 1.0)
        } else {
            0.0
        };
        let (ex, ey) = (a[0] + t * dx - q[0], a[1] + t * dy - q[1]);
        best = best.min(ex * ex + ey * ey);
        if best <= floor2 {
            return None;
        }
    }
    let d = best.sqrt();
    Some(if inside { d } else { -d })
}

/// Bounding box of a polygon: (x0, y0, x1, y1).
pub fn bounds(poly: &[[Real; 2]]) -> (Real, Real, Real, Real) {
    poly.iter().fold(
        (Real::MAX, Real::MAX, Real::MIN, Real::MIN),
        |(x0, y0, x1, y1), p| (x0.min(p[0]), y0.min(p[1]), x1.max(p[0]), y1.max(p[1])),
    )
}

/// Largest distance from a point inside a simple polygon to its boundary (pole of
/// inaccessibility), by a coarse-to-fine grid search. Returns (point, distance).
pub fn pole_of_inaccessibility(poly: &[[Real; 2]]) -> Option<([Real; 2], Real)> {
    if poly.len() < 3 {
        return None;
    }
    let (x0, y0, x1, y1) = bounds(poly);
    let steps = 10usize;
    let (mut cx, mut cy) = (0.5 * (x0 + x1), 0.5 * (y0 + y1));
    let (mut hx, mut hy) = (0.5 * (x1 - x0), 0.5 * (y1 - y0));
    let mut best = (
        [cx, cy],
        clearance_above(poly, [cx, cy], Real::MIN).unwrap_or(Real::MIN),
    );
    for _level in 0..4 {
        for i in 0..=steps {
            for j in 0..=steps {
                let q = [
                    cx - hx + 2.0 * hx * i as Real / steps as Real,
                    cy - hy + 2.0 * hy * j as Real / steps as Real,
                ];
                if let Some(d) = clearance_above(poly, q, best.1)
                    && d > best.1
                {
                    best = (q, d);
                }
            }
        }
        cx = best.0[0];
        cy = best.0[1];
        hx *= 2.5 / steps as Real;
        hy *= 2.5 / steps as Real;
    }
    (best.1 > 0.0).then_some(best)
}

/// The pole of inaccessibility taken at the middle of its plateau: along a slot the clearance
/// is nearly the same over the whole length, and where the noise of a contour known to a pixel
/// puts the largest value is arbitrary. The points whose clearance is within `tolerance` of the
/// largest form the plateau; their centroid, each weighted by how far its clearance exceeds
/// the plateau's floor (so a tapered slot's centre stays towards its wide end), is moved to the
/// nearest plateau point, which is returned with the largest clearance. A round hole's plateau
/// is a small disc about the pole; a gourd's larger lobe still wins when it is more than
/// `tolerance` wider.
pub fn central_pole(poly: &[[Real; 2]], tolerance: Real) -> Option<([Real; 2], Real)> {
    central_pole_blocks(poly, tolerance, true)
}

/// [`central_pole`], with the skip of blocks that cannot hold a plateau point on or off (off:
/// every cell visited, as the test compares).
fn central_pole_blocks(
    poly: &[[Real; 2]],
    tolerance: Real,
    skip_blocks: bool,
) -> Option<([Real; 2], Real)> {
    let (pole, r_max) = pole_of_inaccessibility(poly)?;
    if tolerance <= 0.0 {
        return Some((pole, r_max));
    }
    let (x0, y0, x1, y1) = bounds(poly);
    // Square cells of half the tolerance (across a slot the plateau is about twice the
    // tolerance wide), coarser only where that would make more than 128 x 128 of them.
    let cell = (0.5 * tolerance).max(((x1 - x0) * (y1 - y0)).sqrt() / 128.0);
    let floor = r_max - tolerance;
    let mut plateau = vec![(pole, tolerance)];
    let (nx, ny) = (((x1 - x0) / cell) as usize, ((y1 - y0) / cell) as usize);
    // Blocks of BLOCK x BLOCK cells that cannot hold a plateau point are skipped: the signed
    // clearance changes by at most the distance moved, so no cell of a block whose centre's
    // clearance plus the block's half-diagonal is at most the floor is on the plateau. The
    // cells left are visited in the same order as without the skip (the centroid's sums are
    // the same to the last bit).
    const BLOCK: usize = 8;
    let (bx, by) = (nx / BLOCK + 1, ny / BLOCK + 1);
    let half_diagonal = 0.5 * (BLOCK as Real) * cell * std::f64::consts::SQRT_2;
    let margin = 1e-9 * (r_max.abs() + 1.0);
    let mut live = vec![true; bx * by];
    for b in 0..by {
        for a in 0..bx {
            let c = [
                x0 + ((a * BLOCK) as Real + 0.5 * (BLOCK - 1) as Real) * cell,
                y0 + ((b * BLOCK) as Real + 0.5 * (BLOCK - 1) as Real) * cell,
            ];
            if skip_blocks && let Some(d) = clearance_above(poly, c, Real::MIN) {
                live[b * bx + a] = d + half_diagonal + margin > floor;
            }
        }
    }
    for j in 0..=ny {
        for i in 0..=nx {
            if !live[(j / BLOCK) * bx + i / BLOCK] {
                continue;
            }
            let q = [x0 + i as Real * cell, y0 + j as Real * cell];
            if let Some(d) = clearance_above(poly, q, floor).filter(|d| *d > floor) {
                plateau.push((q, d - floor));
            }
        }
    }
    let (sx, sy, k) = plateau.iter().fold((0.0, 0.0, 0.0), |(sx, sy, k), (q, w)| {
        (sx + w * q[0], sy + w * q[1], k + w)
    });
    let c = [sx / k, sy / k];
    let d2 = |q: &[Real; 2]| (q[0] - c[0]).powi(2) + (q[1] - c[1]).powi(2);
    let centre = plateau
        .iter()
        .map(|(q, _)| *q)
        .min_by(|a, b| d2(a).total_cmp(&d2(b)))
        .unwrap_or(pole);
    Some((centre, r_max))
}

/// Every k-th vertex of a polygon, so that at most about `max` remain (contours are dense at
/// one vertex per pixel; the pole search does not need them all).
pub fn decimate(poly: &[[Real; 2]], max: usize) -> Vec<[Real; 2]> {
    let k = poly.len().div_ceil(max.max(3)).max(1);
    poly.iter().step_by(k).copied().collect()
}

/// The signed area of a polygon (shoelace): positive when counter-clockwise.
pub fn signed_area(poly: &[[Real; 2]]) -> Real {
    let n = poly.len();
    let mut a = 0.0;
    for i in 0..n {
        let (p, q) = (poly[i], poly[(i + 1) % n]);
        a += p[0] * q[1] - q[0] * p[1];
    }
    0.5 * a
}

/// A convex polygon (counter-clockwise) with every edge moved out by `d`.
pub fn offset_convex(poly: &[[Real; 2]], d: Real) -> Vec<[Real; 2]> {
    let m = poly.len();
    if m < 3 {
        return poly.to_vec();
    }
    let normal = |k: usize| {
        let (a, b) = (poly[k], poly[(k + 1) % m]);
        let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
        let len = dx.hypot(dy).max(1e-12);
        [dy / len, -dx / len]
    };
    (0..m)
        .map(|k| {
            let (n0, n1) = (normal((k + m - 1) % m), normal(k));
            let s = d / (1.0 + n0[0] * n1[0] + n0[1] * n1[1]).max(0.1);
            [
                poly[k][0] + (n0[0] + n1[0]) * s,
                poly[k][1] + (n0[1] + n1[1]) * s,
            ]
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    #[test]
    fn the_central_pole_skips_no_plateau_cell_it_would_have_visited() {
        // Random star polygons (slots, lobes, jagged pixel-like outlines) at several
        // tolerances: the pole with the block skip is the pole without it, to the bit.
        let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(7);
        for _ in 0..60 {
            let n = rng.random_range(12..120);
            let (sx, sy) = (rng.random_range(0.5..3.0), rng.random_range(0.5..3.0));
            let poly: Vec<[Real; 2]> = (0..n)
                .map(|k| {
                    let t = k as Real / n as Real * std::f64::consts::TAU;
                    let r = 1.0 + 0.3 * (3.0 * t).sin() + rng.random_range(-0.05..0.05);
                    [sx * r * t.cos(), sy * r * t.sin()]
                })
                .collect();
            for tol in [0.01, 0.05, 0.2, 0.6] {
                assert_eq!(
                    central_pole_blocks(&poly, tol, true),
                    central_pole_blocks(&poly, tol, false),
                    "tolerance {tol}"
                );
            }
        }
    }
}
