//! `holeplan demo`: the whole chain on the built-in synthetic scene (see
//! `synth::scene::demo_scene`), with the found holes compared to the scene's ground truth.

use serde::Serialize;

use crate::geometry::{Point, Real, Vec3, angle_between};
use crate::perception::detect::{DetectOptions, Detection, Viewpoint, detect};
use crate::perception::error::DetectError;
use crate::synth::scene::demo_scene;

/// One true hole of the demo scene and what was found for it.
#[derive(Debug, Clone, Serialize)]
pub struct DemoHole {
    pub object: String,
    pub true_center_base: [Real; 3],
    pub found: bool,
    pub center_error_mm: Option<Real>,
    pub normal_error_deg: Option<Real>,
    pub width_mm: Option<Real>,
}

/// The demo's result.
#[derive(Debug, Clone, Serialize)]
pub struct DemoReport {
    pub points: usize,
    pub clusters: usize,
    pub holes_accepted: usize,
    pub candidates: usize,
    pub holes: Vec<DemoHole>,
    pub timings_ms: crate::perception::detect::Timings,
}

/// Renders the demo scene, detects, and compares with the ground truth; `keep_outlines` keeps
/// what the SVG picture needs.
///
/// # Errors
/// Only if detection fails on the built-in scene.
pub fn run(keep_outlines: bool) -> Result<(DemoReport, Detection), DetectError> {
    let scene = demo_scene();
    let camera = scene.camera();
    let cloud = scene.render(1);
    let view = Viewpoint::from_camera(camera);
    let opts = DetectOptions {
        keep_outlines,
        ..Default::default()
    };
    let det = detect(&cloud, &opts, &view)?;
    let mut holes = Vec::new();
    for o in &scene.objects {
        for gt in &o.holes {
            let c = Point::from(Vec3::from(gt.center_base));
            let a = Vec3::from(gt.axis_base);
            let best = det
                .holes
                .iter()
                .filter_map(|h| h.base.as_ref().map(|b| (h, b)))
                .map(|(h, b)| {
                    (
                        h,
                        b,
                        (Point::from(Vec3::from(b.reaching_point_pole)) - c).norm(),
                    )
                })
                .filter(|x| x.2 < crate::eval::MATCH_RADIUS_M)
                .min_by(|x, y| x.2.total_cmp(&y.2));
            holes.push(DemoHole {
                object: format!("{:?}", o.kind).to_lowercase(),
                true_center_base: gt.center_base,
                found: best.is_some(),
                center_error_mm: best.map(|x| x.2 * 1e3),
                normal_error_deg: best.map(|(_, b, _)| {
                    let n = Vec3::from(b.normal);
                    angle_between(&n, &a)
                        .min(angle_between(&-n, &a))
                        .to_degrees()
                }),
                width_mm: best.map(|(h, _, _)| h.width_m * 1e3),
            });
        }
    }
    Ok((
        DemoReport {
            points: det.cloud.points,
            clusters: det.clusters.len(),
            holes_accepted: det.holes.len(),
            candidates: det.candidates.len(),
            holes,
            timings_ms: det.timings_ms.clone(),
        },
        det,
    ))
}
