//! Missing pixels the projector's shadow explains: the Kinect's projector sits beside its
//! camera, so an edge nearer than what lies behind it leaves a strip the camera sees but the
//! projector does not light. Marked per row from the depths either side of each run.

use crate::geometry::Real;
use crate::perception::cloud::is_finite;
use crate::perception::raster::PixelBox;

/// Marks, in the window `win` (a mask of its pixels, row-major), each row's runs of missing
/// pixels between two measured ones for which `keep(run length, depth of the -u neighbour,
/// depth of the +u neighbour)` holds (metres, camera z).
fn mark_missing_runs(
    cloud: &crate::perception::cloud::PointCloud,
    win: PixelBox,
    keep: impl Fn(Real, Real, Real) -> bool,
) -> Vec<bool> {
    let w = cloud.width;
    let mut mask = vec![false; win.area()];
    for v in win.v0..=win.v1 {
        let row = &cloud.points[v * w..(v + 1) * w];
        let mut u = 0;
        while u < w {
            if is_finite(&row[u]) {
                u += 1;
                continue;
            }
            let a = u;
            while u < w && !is_finite(&row[u]) {
                u += 1;
            }
            // Missing pixels a..u, between the measured pixels a - 1 and u.
            if a == 0 || u == w || u <= win.u0 || a > win.u1 {
                continue;
            }
            let (z_l, z_r) = (row[a - 1][2] as Real, row[u][2] as Real);
            if z_l > 0.0 && z_r > 0.0 && keep((u - a) as Real, z_l, z_r) {
                let (lo, hi) = (a.max(win.u0), (u - 1).min(win.u1));
                mask[win.local(lo, v)..=win.local(hi, v)].fill(true);
            }
        }
    }
    mask
}

/// Missing pixels explained as the projector's shadow (see the module documentation): in each
/// row, a run of missing pixels whose +u neighbour is nearer than its -u neighbour, and no
/// longer than the shadow the nearer one casts on the farther (`fb_px_m` = focal length in
/// pixels times baseline in metres), plus one pixel for the occluder's grazing edge.
pub(super) fn projector_shadows(
    cloud: &crate::perception::cloud::PointCloud,
    fb_px_m: Real,
    win: PixelBox,
) -> Vec<bool> {
    if fb_px_m <= 0.0 {
        return vec![false; win.area()];
    }
    mark_missing_runs(cloud, win, |run, z_far, z_near| {
        z_near < z_far && run <= fb_px_m * (1.0 / z_near - 1.0 / z_far) + 1.0
    })
}

/// Missing pixels that the projector's shadow explains only on something far behind both of
/// their measured neighbours: in each row, a run of missing pixels longer (by more than one
/// pixel) than the shadow its +u neighbour casts at the depth of its -u neighbour, yet no
/// longer than the shadow it casts at infinity. Between a handle and its body, such a run is
/// the way through a slot too narrow for the projector to light what lies behind it: the +u
/// side shadows the background seen between the two, and bridging the run would close the
/// hole. A shadow that falls on the -u surface itself (a handle's on the body behind it) is no
/// longer than that surface's depth allows and is not marked.
pub(super) fn deep_shadows(
    cloud: &crate::perception::cloud::PointCloud,
    fb_px_m: Real,
    win: PixelBox,
) -> Vec<bool> {
    mark_missing_runs(cloud, win, |run, z_l, z_r| {
        run > fb_px_m * (1.0 / z_r - 1.0 / z_l) + 1.0 && run <= fb_px_m / z_r
    })
}
