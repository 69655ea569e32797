//! A hole's normal: the contour estimators (the paper's corner cross products, Newell's vector
//! area, a plane fit, a robust fit), the thin band of material around the hole and its plane,
//! and the axis of the body a handle stands out from; chosen per hole.

use crate::geometry::{Point, Real, Vec3, centroid, p3, principal_axes, sym_eigen_ascending};
use crate::perception::cloud::is_finite;
use crate::perception::grid::Grid;
use crate::perception::mesh2d::{ClusterMesh, Loop};

use super::*;

/// Normals of a closed 3-D contour by the three estimators (unnormalised; may be zero).
pub fn contour_normals(pts: &[Point]) -> (Vec3, Vec3, Vec3) {
    let m = pts.len();
    let c = centroid(pts).coords;
    let mut corner = Vec3::zeros();
    let mut newell = Vec3::zeros();
    let mut cov = nalgebra::Matrix3::zeros();
    for i in 0..m {
        let prev = pts[(i + m - 1) % m];
        let cur = pts[i];
        let next = pts[(i + 1) % m];
        let vi = prev - cur;
        let vn = next - cur;
        corner += vi.cross(&vn);
        newell += (cur.coords - c).cross(&(next.coords - c));
        let d = cur.coords - c;
        cov += d * d.transpose();
    }
    let (_, vecs) = sym_eigen_ascending(&cov);
    let mut fit = vecs[0];
    if fit.dot(&newell) < 0.0 {
        fit = -fit;
    }
    (corner, newell * 0.5, fit)
}

pub(super) fn pca_normal(pts: &[Point]) -> Option<Vec3> {
    principal_axes(pts).map(|(_, _, axes)| axes[0])
}

/// Least-squares plane normal of `pts` that sheds outliers: after each fit, points farther from
/// the plane than `k` robust standard deviations (1.4826 median absolute residual, at least
/// `floor_m`) are dropped and the plane is refitted, a few times. A handle's band that also
/// catches a little of the mug body where the two meet keeps the handle's plane.
pub fn trimmed_plane_normal(pts: &[Point], k: Real, floor_m: Real) -> Option<Vec3> {
    let (mut c, _, axes) = principal_axes(pts)?;
    let mut n = axes[0];
    let mut kept = pts.len();
    for _ in 0..4 {
        let res: Vec<Real> = pts.iter().map(|p| (p - c).dot(&n).abs()).collect();
        let mut scratch = res.clone();
        let mid = scratch.len() / 2;
        let sigma = 1.4826 * *scratch.select_nth_unstable_by(mid, Real::total_cmp).1;
        let limit = (k * sigma).max(floor_m);
        let next: Vec<Point> = pts
            .iter()
            .zip(&res)
            .filter(|(_, r)| **r <= limit)
            .map(|(p, _)| *p)
            .collect();
        if next.len() < 3 || next.len() * 2 < pts.len() {
            break;
        }
        let same = next.len() == kept;
        kept = next.len();
        (c, n) = principal_axes(&next).map(|(c, _, axes)| (c, axes[0]))?;
        if same {
            break;
        }
    }
    Some(n)
}

/// RANSAC plane normal of a contour (deterministic: hypotheses from evenly spread triples),
/// refined by least squares on the inliers within `threshold_m`.
pub fn robust_contour_normal(pts: &[Point], threshold_m: Real) -> Option<Vec3> {
    let m = pts.len();
    if m < 6 {
        return pca_normal(pts);
    }
    let mut best: Option<(usize, Vec3, Point)> = None;
    let hyps = 120usize;
    for h in 0..hyps {
        // Triples spread around the loop with varying spans.
        let a = (h * 7919) % m;
        let span = 1 + (h * 31 % (m / 2).max(1));
        let b = (a + span) % m;
        let c = (a + 2 * span.min(m / 3).max(1)) % m;
        let n = (pts[b] - pts[a]).cross(&(pts[c] - pts[a]));
        if n.norm() < 1e-12 {
            continue;
        }
        let n = n.normalize();
        let count = pts
            .iter()
            .filter(|p| (*p - pts[a]).dot(&n).abs() < threshold_m)
            .count();
        if best.as_ref().is_none_or(|b| count > b.0) {
            best = Some((count, n, pts[a]));
        }
    }
    let (_, n, p0) = best?;
    let inl: Vec<Point> = pts
        .iter()
        .copied()
        .filter(|p| (p - p0).dot(&n).abs() < threshold_m)
        .collect();
    pca_normal(&inl).or(Some(n))
}

/// The axis direction of a body of revolution from its surface normals: every normal of a
/// cylinder is perpendicular to the axis (of a gently tapered body, nearly so), so the axis is
/// the direction of least spread of the normals. The normals are taken on the loop's mesh
/// component from the measured points `offset_px` pixels either side of each of `samples`
/// pixels (all in the component); `None` with fewer than 100 of them.
pub(super) fn axis_from_surface_normals(
    cloud: &Grid<'_>,
    mesh: &ClusterMesh,
    component: u32,
    samples: &[(usize, usize)],
    offset_px: usize,
) -> Option<Vec3> {
    let w = cloud.width;
    let usable = |x: usize, y: usize| {
        mesh.component_of(x, y) == Some(component)
            && !cloud.is_guessed(y * w + x)
            && is_finite(&cloud.point(y * w + x))
    };
    let at = |x: usize, y: usize| p3(cloud.point(y * w + x));
    let s = offset_px;
    let mut scatter = nalgebra::Matrix3::<Real>::zeros();
    let mut count = 0usize;
    for &(x, y) in samples {
        if x < s || y < s {
            continue;
        }
        let around = [(x + s, y), (x - s, y), (x, y + s), (x, y - s)];
        if !around.iter().all(|&(u, v)| usable(u, v)) {
            continue;
        }
        let n = (at(x + s, y) - at(x - s, y)).cross(&(at(x, y + s) - at(x, y - s)));
        let len = n.norm();
        if len > 1e-12 {
            let n = n / len;
            scatter += n * n.transpose();
            count += 1;
        }
    }
    (count >= 100).then(|| sym_eigen_ascending(&scatter).1[0])
}

/// The thin material around a hole (a handle's or ring's tube): points of the loop's mesh
/// component within `band_px` of the hole contour and within `thin_px` of the component's
/// outer boundary, and the tube radius estimated from the material's width (metres).
pub(super) fn thin_band(
    ctx: &HoleContext<'_>,
    mesh: &ClusterMesh,
    lp: &Loop,
    contour_px: &[[u32; 2]],
    band_px: f32,
    thin_px: f32,
) -> (Vec<Point>, Option<Real>, Vec<usize>) {
    let (mut u0, mut v0, mut u1, mut v1) = (usize::MAX, usize::MAX, 0usize, 0usize);
    for p in contour_px {
        u0 = u0.min(p[0] as usize);
        v0 = v0.min(p[1] as usize);
        u1 = u1.max(p[0] as usize);
        v1 = v1.max(p[1] as usize);
    }
    let pad = (band_px + thin_px) as usize + 1;
    let (bu0, bv0) = (
        u0.saturating_sub(pad).max(mesh.u0),
        v0.saturating_sub(pad).max(mesh.v0),
    );
    let bu1 = (u1 + pad).min(mesh.u0 + mesh.lw - 1);
    let bv1 = (v1 + pad).min(mesh.v0 + mesh.lh - 1);
    if bu1 < bu0 || bv1 < bv0 {
        return (Vec::new(), None, Vec::new());
    }
    let (w, h) = (bu1 - bu0 + 1, bv1 - bv0 + 1);
    let cw = ctx.cloud.width as u32;
    let outer_vertices = || {
        mesh.loops
            .iter()
            .filter(|l| l.signed_area_px > 0.0 && l.component == lp.component)
            .flat_map(|l| l.vertices.iter().copied())
            .map(|g| ((g % cw) as usize, (g / cw) as usize))
            .filter(|&(u, v)| u >= bu0 && v >= bv0 && u <= bu1 && v <= bv1)
            .map(|(u, v)| (u - bu0, v - bv0))
    };
    let d_outer = distance_transform(w, h, outer_vertices());
    // A loop closed across a neck is itself a run of the outer boundary, so every vertex of it
    // is 0 from "the outside": the bar's width is the distance to the rest of that boundary.
    // It gives the bar's thickness only; the band keeps the distance to the whole boundary
    // (a band found from the rest of it let a grazing box side's dropout pass as a hole, seed
    // 1009 of the benchmark).
    let d_bar = lp.neck.map(|_| {
        let mut own: Vec<(usize, usize)> = contour_px
            .iter()
            .map(|p| (p[0] as usize - bu0, p[1] as usize - bv0))
            .collect();
        own.sort_unstable();
        distance_transform(
            w,
            h,
            outer_vertices().filter(|q| own.binary_search(q).is_err()),
        )
    });
    // Material width at each contour vertex; the thin part of the contour (a handle or ring
    // tube, not a mug body) is the part near the lower widths.
    let widths_px: Vec<f32> = contour_px
        .iter()
        .map(|p| d_outer[(p[1] as usize - bv0) * w + p[0] as usize - bu0])
        .collect();
    let mut sorted = widths_px.clone();
    sorted.sort_by(f32::total_cmp);
    let q = sorted[sorted.len() * 3 / 10];
    if !(q.is_finite() && q <= thin_px) {
        return (Vec::new(), None, Vec::new());
    }
    let thin_limit = 1.5 * q + 1.0;
    let window = [bu0, bv0, bu1, bv1];
    let thin = thin_vertices(ctx, mesh, lp, contour_px, &widths_px, thin_limit, window);
    if thin.len() < 5 {
        return (Vec::new(), None, Vec::new());
    }
    // Seeds of the band: thin vertices whose neighbours four steps either way along the loop
    // are thin too, so that the band stays off the junctions where a handle meets a body.
    let m = contour_px.len();
    let mut is_thin = vec![false; m];
    for &k in &thin {
        is_thin[k] = true;
    }
    let core: Vec<usize> = thin
        .iter()
        .copied()
        .filter(|&k| (1..=4).all(|o| is_thin[(k + o) % m] && is_thin[(k + m - o) % m]))
        .collect();
    let seeds = if core.len() >= 5 { &core } else { &thin };
    let d_hole = distance_transform(
        w,
        h,
        seeds.iter().map(|&k| {
            (
                contour_px[k][0] as usize - bu0,
                contour_px[k][1] as usize - bv0,
            )
        }),
    );
    let reach = (q + 1.0).min(band_px);
    let pts = band_points(
        ctx,
        mesh,
        lp,
        (&d_hole, reach),
        (&d_outer, thin_limit),
        window,
    );
    let bar_px = |k: usize| match &d_bar {
        Some(d) => d[(contour_px[k][1] as usize - bv0) * w + contour_px[k][0] as usize - bu0],
        None => widths_px[k],
    };
    let mut widths: Vec<Real> = thin
        .iter()
        .map(|&k| {
            let z = ctx.cloud.point(lp.vertices[k] as usize)[2] as Real;
            (bar_px(k) as Real + 1.0) * z * ctx.pitch
        })
        .collect();
    widths.sort_by(Real::total_cmp);
    let radius = (widths.len() >= 5).then(|| 0.5 * widths[widths.len() / 2]);
    (pts, radius, thin)
}

/// The thin contour vertices: material width (`widths_px`, to the outer boundary) at most
/// `thin_limit`, measured depth, and about as far in 3-D from the nearest outer-boundary vertex
/// as in the image. A tube seen from any side shows its true width; a surface seen at a grazing
/// angle (a mug body near its silhouette) looks thin in the image but is wide in 3-D.
fn thin_vertices(
    ctx: &HoleContext<'_>,
    mesh: &ClusterMesh,
    lp: &Loop,
    contour_px: &[[u32; 2]],
    widths_px: &[f32],
    thin_limit: f32,
    [bu0, bv0, bu1, bv1]: [usize; 4],
) -> Vec<usize> {
    let cw = ctx.cloud.width as u32;
    let outer_pts: Vec<(i64, i64, Point)> = mesh
        .loops
        .iter()
        .filter(|l| l.signed_area_px > 0.0 && l.component == lp.component)
        .flat_map(|l| l.vertices.iter())
        .map(|&g| {
            (
                (g % cw) as i64,
                (g / cw) as i64,
                p3(ctx.cloud.point(g as usize)),
            )
        })
        .filter(|&(u, v, _)| {
            u >= bu0 as i64 && v >= bv0 as i64 && u <= bu1 as i64 && v <= bv1 as i64
        })
        .collect();
    (0..contour_px.len())
        .filter(|&k| {
            if widths_px[k] > thin_limit || ctx.cloud.is_guessed(lp.vertices[k] as usize) {
                return false;
            }
            let (u, v) = (contour_px[k][0] as i64, contour_px[k][1] as i64);
            let Some((d2, p)) = outer_pts
                .iter()
                .map(|(ou, ov, op)| ((ou - u) * (ou - u) + (ov - v) * (ov - v), op))
                .min_by_key(|x| x.0)
            else {
                return false;
            };
            let here = p3(ctx.cloud.point(lp.vertices[k] as usize));
            let pixel_m = here.z * ctx.pitch;
            let image_m = ((d2 as Real).sqrt() + 1.0) * pixel_m;
            (here - p).norm() <= 1.5 * image_m + 0.004
        })
        .collect()
}

/// The band's points: the loop's component within `reach` of the seeds (`d_hole`) and within
/// `thin_limit` of the outer boundary (`d_outer`), measured (not guessed), in the window.
fn band_points(
    ctx: &HoleContext<'_>,
    mesh: &ClusterMesh,
    lp: &Loop,
    (d_hole, reach): (&[f32], f32),
    (d_outer, thin_limit): (&[f32], f32),
    [bu0, bv0, bu1, bv1]: [usize; 4],
) -> Vec<Point> {
    let (w, h) = (bu1 - bu0 + 1, bv1 - bv0 + 1);
    let mut pts = Vec::new();
    for v in 0..h {
        for u in 0..w {
            let i = v * w + u;
            let g = (v + bv0) * ctx.cloud.width + u + bu0;
            if d_hole[i] <= reach
                && d_outer[i] <= thin_limit
                && mesh.component_of(u + bu0, v + bv0) == Some(lp.component)
                && !ctx.cloud.is_guessed(g)
            {
                pts.push(p3(ctx.cloud.point(g)));
            }
        }
    }
    pts
}

/// The loop's candidate normals, each oriented away from the hand camera (see
/// [`NormalMethod`]), with the thin band they came from.
pub(super) struct NormalEstimates {
    pub(super) corner: Vec3,
    pub(super) newell: Vec3,
    pub(super) fit: Vec3,
    pub(super) robust: Vec3,
    pub(super) band: Vec3,
    pub(super) body_axis: Vec3,
    pub(super) auto: Vec3,
    /// Centroid of the thin band, where there is one (at least 30 points).
    pub(super) band_centroid: Option<Point>,
    /// The bar's radius from the band's width.
    pub(super) tube_radius_m: Option<Real>,
    /// The thin part of the contour.
    pub(super) thin_pts: Vec<Point>,
    /// The body the band is a handle of.
    pub(super) body_cylinder: Option<BodyCylinder>,
}

/// Estimates the loop's normals from its contour, its thin band and the body beside it.
pub(super) fn estimate_normals(
    ctx: &HoleContext<'_>,
    bodies: &ComponentBodies<'_>,
    lp: &Loop,
    contour_px: &[[u32; 2]],
    pts: &[Point],
    geo_pts: &[Point],
    contour_mean: Point,
) -> NormalEstimates {
    let mesh = bodies.mesh;
    let (corner, newell, fit) = contour_normals(geo_pts);
    let p_h = ctx.hand_camera;
    let orient = |n: Vec3| -> Vec3 {
        let n = if n.norm() > 1e-12 {
            n.normalize()
        } else {
            Vec3::z()
        };
        if n.dot(&(contour_mean - p_h)) < 0.0 {
            -n
        } else {
            n
        }
    };
    let noise_m = 2.0 * crate::perception::mesh2d::kinect_sigma_m(contour_mean.z)
        + crate::perception::mesh2d::kinect_step_m(contour_mean.z);
    // Material up to 3 cm wide counts as thin (a ring's tube, a mug's or a pitcher's handle).
    let thin_px = (0.03 / (contour_mean.z.max(0.1) * ctx.pitch)).clamp(6.0, 40.0) as f32;
    let (band, tube_radius_m, thin) = thin_band(ctx, mesh, lp, contour_px, 6.0, thin_px);
    let thin_pts: Vec<Point> = thin.iter().map(|&k| pts[k]).collect();
    let robust = if thin_pts.len() >= 5 {
        pca_normal(&thin_pts).unwrap_or(fit)
    } else {
        robust_contour_normal(geo_pts, noise_m.max(0.003)).unwrap_or(fit)
    };
    let robust = orient(robust);
    let band_ok = band.len() >= 30;
    let band_n = orient(if band_ok {
        trimmed_plane_normal(&band, 2.5, noise_m.max(0.003)).unwrap_or(robust)
    } else {
        robust
    });
    // The rest of the object, for the body-axis normal (only where there is a band to use it):
    // its axis from the body's surface normals, else along the band's principal axis.
    let sampled = band_ok.then(|| bodies.body(ctx.cloud, lp.component));
    let body_cylinder = match sampled {
        None => None,
        Some(b) if b.pixels.is_empty() => None,
        Some(b) => {
            let body = &b.points;
            // The body's axis from its surface normals, with the least-squares circle, then
            // with the consensus circle where that fails (the rest of the handle pulled it off
            // the body: insertion seeds 43030 and 44022, whose band axis then gave a body axis
            // 45 and 63 degrees off the true one), and last the band's principal axis.
            let normals_axis = b.normals_axis;
            normals_axis
                .and_then(|axis| body_beside_bar(&band, body, &axis, 0.015, None))
                .or_else(|| {
                    normals_axis.and_then(|axis| {
                        body_beside_bar(&band, body, &axis, 0.015, Some(BODY_CIRCLE_LEAST_SHARE))
                    })
                })
                .or_else(|| {
                    let (_, _, axes) = principal_axes(&band)?;
                    body_beside_bar(&band, body, &axes[2], 0.015, None)
                })
        }
    };
    let body_n = body_cylinder.map(|c| orient(c.hole_normal));
    let band_centroid = band_ok.then(|| centroid(&band));
    // The handle on a body: the plane through the band and the body's axis, the band's plane
    // where there is no body (a ring). Measured on every loop near a true hole of seeds
    // 30000-30599 (median / p90 error, degrees): scanned mug 10.7 / 28.1 by the band plane,
    // 6.7 / 13.0 with the axis along the band, 4.5 / 7.2 with the axis from surface normals
    // first; scanned pitcher 5.8 / 42.8, 4.2 / 27.8, 3.8 / 13.4; procedural mug 1.6 / 8.6,
    // 1.9 / 4.2, 2.2 / 3.8.
    let body_axis_n = body_n.unwrap_or(band_n);
    // Auto: the body-axis plane for a handle on a body, else the band's plane, which has no
    // grazing-edge bias (trimmed, so the mug body that a handle's band catches where the two
    // meet does not tilt it), and the thin part of the contour where there is no band.
    let auto_n = body_axis_n;
    let (corner, newell, fit) = (orient(corner), orient(newell), orient(fit));
    NormalEstimates {
        corner,
        newell,
        fit,
        robust,
        band: band_n,
        body_axis: body_axis_n,
        auto: auto_n,
        band_centroid,
        tube_radius_m,
        thin_pts,
        body_cylinder,
    }
}
