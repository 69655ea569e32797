//! The accuracy benchmark: detection over seeded synthetic scenes with ground truth, and over
//! the real scans with their hand-labelled hole regions, summarised as markdown tables.
//!
//! The synthetic set is fixed by [`BENCHMARK_FIRST_SEED`] and the scene distribution in
//! `synth::scene`; a ground-truth hole is *in spec* (counted for the acceptance numbers) when it
//! is at least 20 mm wide, its axis is within 45 degrees of the camera ray, and the camera is
//! 0.8-1.2 m away.

use std::path::Path;

use serde::Serialize;

use crate::geometry::{Point, Real, Vec3, angle_between};
use crate::perception::detect::{DetectOptions, Viewpoint, detect};
use crate::synth::kinect::{KinectModel, RayTarget, render};
use crate::synth::scene::{ObjectKind, Variation, generate_varied};

/// The first seed of the benchmark set (fixed before tuning).
pub const BENCHMARK_FIRST_SEED: u64 = 1000;

/// A detection within this distance of a true hole centre counts as finding it.
pub const MATCH_RADIUS_M: Real = 0.025;

/// How far behind a hole's disc a ray must stay clear of every object for the hole to count as
/// seen clear through (metres): past the far edge of the deepest handle of the benchmark.
pub const CLEAR_BEYOND_M: Real = 0.03;

/// Per ground-truth hole.
#[derive(Debug, Clone, Serialize)]
pub struct HoleOutcome {
    pub seed: u64,
    pub kind: ObjectKind,
    pub in_spec: bool,
    pub width_m: Real,
    pub facing_deg: Real,
    pub distance_m: Real,
    /// Depth of the true centre along the optical axis (camera z, metres): the Kinect model
    /// measures nothing nearer than 0.8 m, whatever the distance along the ray.
    pub depth_m: Real,
    /// Fraction of the true hole's inscribed disc through which the camera sees past the
    /// object (nothing hit up to 1 cm behind the disc).
    pub seen_through_fraction: Real,
    /// Fraction of that disc through which the camera sees clear past the whole handle: the
    /// ray meets no object (the table does not count) up to `CLEAR_BEYOND_M` behind the disc.
    /// A scanned handle is a strap 12-25 mm deep along its axis; seen obliquely, its far edge
    /// hides what its near edge leaves open.
    pub seen_clear_through_fraction: Real,
    pub detected: bool,
    pub center_error_m: Option<Real>,
    pub cuboid_center_error_m: Option<Real>,
    /// Centre error along the true axis and across it (metres).
    pub center_error_axial_m: Option<Real>,
    pub center_error_lateral_m: Option<Real>,
    /// Normal errors by the chosen method and by each estimator (degrees).
    pub normal_error_deg: Option<Real>,
    pub normal_error_by_method_deg: Option<[Real; 7]>,
    /// For a missed hole: the reason of the nearest rejected candidate, if one was near.
    pub miss_reason: Option<String>,
}

/// Summary of a synthetic run.
#[derive(Debug, Clone, Serialize)]
pub struct SynthReport {
    pub scenes: usize,
    /// The room the scenes were in.
    pub variation: Variation,
    /// Per detected scene, which surface the support plane is.
    pub support_planes: Vec<PlaneChoice>,
    pub holes: Vec<HoleOutcome>,
    pub hole_free_objects: usize,
    pub hole_free_objects_with_false_holes: usize,
    pub false_holes_inside_open_containers: usize,
    pub other_false_holes: usize,
    /// (seed, object kind) of every unmatched detection.
    pub false_holes: Vec<(u64, ObjectKind)>,
    pub failures: Vec<String>,
    pub median_stage_ms: std::collections::BTreeMap<String, Real>,
}

/// The base-frame height of a detected plane straight under (or over) the camera: which
/// horizontal surface of the scene it is. NaN for a vertical plane.
pub fn plane_height_under_camera(
    plane: &crate::perception::plane::Plane,
    base_from_camera: &crate::geometry::Iso3,
) -> Real {
    let n = base_from_camera.rotation * plane.normal_vec();
    let p0 = base_from_camera * Point::from(plane.camera_from_plane.translation.vector);
    let cam = Point::from(base_from_camera.translation.vector);
    if n.z.abs() > 1e-6 {
        p0.z - (n.x * (cam.x - p0.x) + n.y * (cam.y - p0.y)) / n.z
    } else {
        Real::NAN
    }
}

/// Which surface a scene's support plane is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum PlaneChoice {
    /// The surface the objects stand on (the table, or the platform of
    /// [`Variation::Platform`]).
    Standing,
    /// The table under the platform (the platform is then a raised support).
    Table,
    /// Anything else: a floor, a wall, another table.
    Other,
}

fn percentile(v: &mut [Real], p: Real) -> Real {
    if v.is_empty() {
        return Real::NAN;
    }
    v.sort_by(Real::total_cmp);
    let i = ((v.len() - 1) as Real * p).round() as usize;
    v[i]
}

fn axis_error_deg(n: &[Real; 3], axis: &Vec3) -> Real {
    let n = Vec3::new(n[0], n[1], n[2]);
    angle_between(&n, axis)
        .min(angle_between(&-n, axis))
        .to_degrees()
}

/// Fraction of sample points on the disc (centre `c`, normal `axis`, radius `r`) whose camera
/// ray is not `blocked`. `blocked(origin, direction, t_max)` says whether the ray from the
/// camera to the sample point (`t` = 1 at the point) meets something before `t_max`, which
/// lies `beyond_m` metres past the point.
pub(crate) fn disc_visibility(
    blocked: impl Fn(&Point, &Vec3, Real) -> bool,
    cam: &Point,
    c: &Point,
    axis: &Vec3,
    r: Real,
    beyond_m: Real,
) -> Real {
    let e1 = crate::geometry::any_perpendicular(axis);
    let e2 = axis.cross(&e1);
    let mut samples = vec![*c];
    for ring in [0.3, 0.6, 0.9] {
        for k in 0..16 {
            let a = k as Real / 16.0 * std::f64::consts::TAU;
            samples.push(c + (e1 * a.cos() + e2 * a.sin()) * (ring * r));
        }
    }
    let open = samples
        .iter()
        .filter(|q| {
            let d = *q - cam;
            let len = d.norm();
            !blocked(cam, &d, 1.0 + beyond_m / len)
        })
        .count();
    open as Real / samples.len() as Real
}

/// Scenes evaluated so far by this process (synthetic, varied and insertion), for a progress
/// display; only ever counted up.
pub static SCENES_DONE: std::sync::atomic::AtomicUsize = std::sync::atomic::AtomicUsize::new(0);

/// Counts one scene in [`SCENES_DONE`].
pub(crate) fn scene_done() {
    SCENES_DONE.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
}

/// Runs detection on `scenes` synthetic scenes starting at `first_seed`.
pub fn evaluate_synthetic(scenes: usize, first_seed: u64, opts: &DetectOptions) -> SynthReport {
    evaluate_synthetic_varied(scenes, first_seed, opts, Variation::Plain)
}

/// [`evaluate_synthetic`] on the same seeds in the room of `variation`.
pub fn evaluate_synthetic_varied(
    scenes: usize,
    first_seed: u64,
    opts: &DetectOptions,
    variation: Variation,
) -> SynthReport {
    let model = KinectModel::default();
    let mut holes = Vec::new();
    let (mut free, mut free_false, mut cavity_false, mut other_false) = (0, 0, 0, 0);
    let mut failures = Vec::new();
    let mut false_list = Vec::new();
    let mut stage: std::collections::BTreeMap<String, Vec<Real>> = Default::default();
    let mut planes = Vec::new();
    for seed in first_seed..first_seed + scenes as u64 {
        scene_done();
        let scene = generate_varied(seed, variation);
        let camera = scene.camera();
        let target = scene.target();
        let cloud = render(&target, &camera, &model, seed);
        let det = match detect(&cloud, opts, &Viewpoint::from_camera(camera)) {
            Ok(d) => d,
            Err(e) => {
                failures.push(format!("seed {seed}: {e}"));
                continue;
            }
        };
        for (k, v) in det.timings_ms.named() {
            stage.entry(k.to_string()).or_default().push(v);
        }
        // Which surface the support plane is: its height (base frame) at the point under the
        // camera, against the table's and the surface the objects stand on.
        {
            let z_here = plane_height_under_camera(&det.plane, &camera);
            let table = scene.table_z_m;
            let standing = table + variation.support_height_m();
            let which = if (z_here - standing).abs() < 0.02 {
                PlaneChoice::Standing
            } else if (z_here - table).abs() < 0.02 {
                PlaneChoice::Table
            } else {
                PlaneChoice::Other
            };
            planes.push(which);
        }
        let found: Vec<(Point, &crate::perception::holes::Hole)> = det
            .holes
            .iter()
            .filter_map(|h| {
                h.base
                    .as_ref()
                    .map(|b| (Point::from(Vec3::from(b.reaching_point_pole)), h))
            })
            .collect();
        let mut used = vec![false; found.len()];
        let seen = SceneSeen {
            seed,
            target: &target,
            camera: &camera,
            det: &det,
            found: &found,
        };
        for obj in &scene.objects {
            for gt in &obj.holes {
                let (out, matched) = hole_outcome(&seen, obj.kind, gt, &used);
                if let Some(i) = matched {
                    used[i] = true;
                }
                holes.push(out);
            }
        }
        // Unmatched detections: attribute each to the nearest object.
        let mut false_on = vec![false; scene.objects.len()];
        for (i, (p, _)) in found.iter().enumerate() {
            if used[i] {
                continue;
            }
            let near = scene
                .objects
                .iter()
                .enumerate()
                .map(|(k, o)| {
                    (
                        k,
                        (p - Point::from(Vec3::from(o.bound_center_base))).norm()
                            - o.bound_radius_m,
                    )
                })
                .min_by(|a, b| a.1.total_cmp(&b.1));
            let Some((k, _)) = near else { continue };
            let o = &scene.objects[k];
            false_list.push((seed, o.kind));
            if let Some((bottom, axis, r, h)) = o.cavity {
                let d = p - Point::from(Vec3::from(bottom));
                let a = Vec3::from(axis);
                let along = d.dot(&a);
                if (d - a * along).norm() < r && along > 0.0 && along < h {
                    cavity_false += 1;
                }
            }
            if o.holes.is_empty() {
                false_on[k] = true;
            } else {
                other_false += 1;
            }
        }
        for (k, o) in scene.objects.iter().enumerate() {
            if o.holes.is_empty() {
                free += 1;
                if false_on[k] {
                    free_false += 1;
                }
            }
        }
    }
    SynthReport {
        scenes,
        variation,
        support_planes: planes,
        holes,
        hole_free_objects: free,
        hole_free_objects_with_false_holes: free_false,
        false_holes_inside_open_containers: cavity_false,
        other_false_holes: other_false,
        false_holes: false_list,
        failures,
        median_stage_ms: stage
            .into_iter()
            .map(|(k, mut v)| (k, percentile(&mut v, 0.5)))
            .collect(),
    }
}

/// One synthetic scene as the detector saw it.
#[derive(Clone, Copy)]
struct SceneSeen<'a> {
    seed: u64,
    target: &'a crate::synth::scene::SceneTarget,
    camera: &'a crate::geometry::Iso3,
    det: &'a crate::perception::detect::Detection,
    /// The detected holes' reaching points (base frame).
    found: &'a [(Point, &'a crate::perception::holes::Hole)],
}

/// How one true hole was detected: matched to the nearest unused detection within
/// `MATCH_RADIUS_M` (returned with the index of the detection it took), with its errors; or,
/// when missed, the nearest candidate's rejection.
fn hole_outcome(
    scene: &SceneSeen,
    kind: ObjectKind,
    gt: &crate::synth::scene::GtHole,
    used: &[bool],
) -> (HoleOutcome, Option<usize>) {
    let SceneSeen {
        seed,
        target,
        camera,
        det,
        found,
    } = *scene;
    let cam_p = Point::from(camera.translation.vector);
    let cam_from_base = camera.inverse();
    let c = Point::from(Vec3::from(gt.center_base));
    let axis = Vec3::from(gt.axis_base);
    let ray = c - cam_p;
    let facing = angle_between(&axis, &ray)
        .min(angle_between(&-axis, &ray))
        .to_degrees();
    let dist = ray.norm();
    let in_spec = gt.width_m >= 0.02 && facing <= 45.0 && (0.8..=1.2).contains(&dist);
    let best = found
        .iter()
        .enumerate()
        .filter(|(i, _)| !used[*i])
        .map(|(i, (p, h))| (i, (p - c).norm(), *h))
        .filter(|(_, d, _)| *d < MATCH_RADIUS_M)
        .min_by(|a, b| a.1.total_cmp(&b.1));
    let mut matched = None;
    let mut out = HoleOutcome {
        seed,
        kind,
        in_spec,
        width_m: gt.width_m,
        facing_deg: facing,
        distance_m: dist,
        depth_m: (cam_from_base * c).z,
        seen_through_fraction: disc_visibility(
            |o, d, t| target.cast(o, d, 1e-6, t).is_some(),
            &cam_p,
            &c,
            &axis,
            0.5 * gt.width_m,
            0.01,
        ),
        seen_clear_through_fraction: disc_visibility(
            |o, d, t| target.hits_object(o, d, 1e-6, t),
            &cam_p,
            &c,
            &axis,
            0.5 * gt.width_m,
            CLEAR_BEYOND_M,
        ),
        detected: false,
        center_error_m: None,
        cuboid_center_error_m: None,
        center_error_axial_m: None,
        center_error_lateral_m: None,
        normal_error_deg: None,
        normal_error_by_method_deg: None,
        miss_reason: None,
    };
    if let Some((i, d, h)) = best {
        matched = Some(i);
        let b = h.base.as_ref().expect("filtered above");
        out.detected = true;
        out.center_error_m = Some(d);
        let e = Point::from(Vec3::from(b.reaching_point_pole)) - c;
        let ax = if axis.dot(&ray) < 0.0 { -axis } else { axis };
        out.center_error_axial_m = Some(e.dot(&ax));
        out.center_error_lateral_m = Some((e - ax * e.dot(&ax)).norm());
        out.cuboid_center_error_m =
            Some((Point::from(Vec3::from(b.reaching_point_cuboid)) - c).norm());
        out.normal_error_deg = Some(axis_error_deg(&b.normal, &axis));
        out.normal_error_by_method_deg = Some([
            axis_error_deg(&b.normals.corner_sum, &axis),
            axis_error_deg(&b.normals.newell, &axis),
            axis_error_deg(&b.normals.plane_fit, &axis),
            axis_error_deg(&b.normals.robust_fit, &axis),
            axis_error_deg(&b.normals.band_fit, &axis),
            axis_error_deg(&b.normals.body_axis, &axis),
            axis_error_deg(&b.normals.auto, &axis),
        ]);
    }
    if !out.detected {
        let c_cam = cam_from_base * c;
        out.miss_reason = det
            .candidates
            .iter()
            .filter_map(|k| {
                k.center_camera
                    .map(|p| ((Point::from(Vec3::from(p)) - c_cam).norm(), k))
            })
            .filter(|(d, _)| *d < 0.05)
            .min_by(|a, b| a.0.total_cmp(&b.0))
            .map(|(_, k)| format!("{:?}: {}", k.reason, k.detail));
    }
    (out, matched)
}

/// One line per variation: detection of the in-spec holes at least half seen through, the
/// centre error, false holes, and which surface the support plane was.
pub fn variations_markdown(reports: &[SynthReport]) -> String {
    let mut s = String::from(
        "| variation | in-spec holes, half seen through | detected | of them at least 0.8 m deep (the sensor's range): detected | centre err median / p90 (mm) | false holes on hole-free objects | support plane: standing surface / table under it / other | scenes failed |\n|---|---:|---:|---:|---:|---:|---:|---:|\n",
    );
    for r in reports {
        let sel: Vec<&HoleOutcome> = r
            .holes
            .iter()
            .filter(|h| h.in_spec && h.seen_through_fraction >= 0.5)
            .collect();
        let det = sel.iter().filter(|h| h.detected).count();
        let deep: Vec<&&HoleOutcome> = sel.iter().filter(|h| h.depth_m >= 0.8).collect();
        let deep_det = deep.iter().filter(|h| h.detected).count();
        let mut ce: Vec<Real> = sel
            .iter()
            .filter_map(|h| h.center_error_m.map(|e| e * 1e3))
            .collect();
        let count = |c: PlaneChoice| r.support_planes.iter().filter(|p| **p == c).count();
        s += &format!(
            "| {} | {} | {:.1} % | {} of {} ({:.1} %) | {:.1} / {:.1} | {} of {} | {} / {} / {} | {} |\n",
            r.variation.name(),
            sel.len(),
            100.0 * det as Real / sel.len().max(1) as Real,
            deep_det,
            deep.len(),
            100.0 * deep_det as Real / deep.len().max(1) as Real,
            percentile(&mut ce.clone(), 0.5),
            percentile(&mut ce, 0.9),
            r.hole_free_objects_with_false_holes,
            r.hole_free_objects,
            count(PlaneChoice::Standing),
            count(PlaneChoice::Table),
            count(PlaneChoice::Other),
            r.failures.len()
        );
    }
    s
}

/// Markdown summary of a synthetic report.
pub fn synth_markdown(r: &SynthReport) -> String {
    let mut s = String::new();
    type Filter = Box<dyn Fn(&HoleOutcome) -> bool>;
    let clear_row = format!(
        "in spec and at least half seen clear through (no object up to {:.0} cm behind)",
        CLEAR_BEYOND_M * 100.0
    );
    let rows: Vec<(&str, Filter)> = vec![
        ("all in-spec holes", Box::new(|h: &HoleOutcome| h.in_spec)),
        (
            "in spec and at least half seen through",
            Box::new(|h: &HoleOutcome| h.in_spec && h.seen_through_fraction >= 0.5),
        ),
        (
            &clear_row,
            Box::new(|h: &HoleOutcome| h.in_spec && h.seen_clear_through_fraction >= 0.5),
        ),
        (
            "in spec and at least 0.8 m deep (the sensor's minimum range)",
            Box::new(|h: &HoleOutcome| h.in_spec && h.depth_m >= 0.8),
        ),
        (
            "ring (in spec)",
            Box::new(|h: &HoleOutcome| h.in_spec && h.kind == ObjectKind::Ring),
        ),
        (
            "mug (in spec)",
            Box::new(|h: &HoleOutcome| h.in_spec && h.kind == ObjectKind::Mug),
        ),
        (
            "YCB mug (in spec)",
            Box::new(|h: &HoleOutcome| h.in_spec && h.kind == ObjectKind::YcbMug),
        ),
        (
            "YCB pitcher (in spec)",
            Box::new(|h: &HoleOutcome| h.in_spec && h.kind == ObjectKind::YcbPitcher),
        ),
        (
            "out of spec (for reference)",
            Box::new(|h: &HoleOutcome| !h.in_spec),
        ),
    ];
    s.push_str(&format!(
        "Synthetic benchmark: {} scenes (seeds {}..), Kinect v1 model.\n\n",
        r.scenes,
        r.holes.first().map(|h| h.seed).unwrap_or(0)
    ));
    s.push_str("| holes | n | detected | centre err median / p90 (mm) | cuboid-centre err median (mm) | normal err median / p90 (deg) | corner-sum / Newell / plane-fit / thin-contour-fit / band-fit / body-axis / auto median (deg) |\n|---|---:|---:|---:|---:|---:|---:|\n");
    for (name, f) in &rows {
        let sel: Vec<&HoleOutcome> = r.holes.iter().filter(|h| f(h)).collect();
        if sel.is_empty() {
            continue;
        }
        let det: Vec<&&HoleOutcome> = sel.iter().filter(|h| h.detected).collect();
        let mut ce: Vec<Real> = det
            .iter()
            .filter_map(|h| h.center_error_m)
            .map(|e| e * 1e3)
            .collect();
        let mut cc: Vec<Real> = det
            .iter()
            .filter_map(|h| h.cuboid_center_error_m)
            .map(|e| e * 1e3)
            .collect();
        let mut ne: Vec<Real> = det.iter().filter_map(|h| h.normal_error_deg).collect();
        let by = |k: usize| {
            let mut v: Vec<Real> = det
                .iter()
                .filter_map(|h| h.normal_error_by_method_deg.map(|m| m[k]))
                .collect();
            percentile(&mut v, 0.5)
        };
        s.push_str(&format!(
            "| {name} | {} | {:.1} % | {:.1} / {:.1} | {:.1} | {:.1} / {:.1} | {:.1} / {:.1} / {:.1} / {:.1} / {:.1} / {:.1} / {:.1} |\n",
            sel.len(),
            100.0 * det.len() as Real / sel.len() as Real,
            percentile(&mut ce, 0.5),
            percentile(&mut ce, 0.9),
            percentile(&mut cc, 0.5),
            percentile(&mut ne, 0.5),
            percentile(&mut ne, 0.9),
            by(0),
            by(1),
            by(2),
            by(3),
            by(4),
            by(5),
            by(6)
        ));
    }
    s.push_str(&format!(
        "\nFalse holes: {} of {} hole-free objects ({:.1} %); inside open mugs and cups: {}; other unmatched detections on holed objects: {}. Scenes that failed: {}.\n",
        r.hole_free_objects_with_false_holes,
        r.hole_free_objects,
        100.0 * r.hole_free_objects_with_false_holes as Real / r.hole_free_objects.max(1) as Real,
        r.false_holes_inside_open_containers,
        r.other_false_holes,
        r.failures.len()
    ));
    s.push_str("\nMedian stage times (ms): ");
    s.push_str(
        &r.median_stage_ms
            .iter()
            .map(|(k, v)| format!("{k} {v:.2}"))
            .collect::<Vec<_>>()
            .join(", "),
    );
    s.push('\n');
    s
}

/// A real scan and what is known about its handle hole.
pub struct ScanCase {
    pub file: &'static str,
    /// Pixel region (u0, u1, v0, v1) inside the handle hole, and the handle's depth range (m),
    /// read off the data; `None` when no accepted hole is expected (or either is acceptable).
    pub hole_region: Option<([usize; 4], [Real; 2])>,
    /// True when the accepted-hole list must be empty.
    pub expect_none: bool,
}

/// The real scans shipped in `data/scans`, with the labels from their SOURCES notes.
pub const SCANS: [ScanCase; 5] = [
    ScanCase {
        file: "pcl_table_scene_mug_stereo_textured.pcd",
        hole_region: Some(([444, 472, 300, 350], [0.72, 0.82])),
        expect_none: false,
    },
    ScanCase {
        file: "mosd_test64.pcd",
        hole_region: Some(([244, 262, 341, 360], [0.65, 0.74])),
        expect_none: false,
    },
    ScanCase {
        file: "mosd_learn33.pcd",
        hole_region: None,
        expect_none: true,
    },
    ScanCase {
        file: "mosd_test62.pcd",
        hole_region: None,
        expect_none: false,
    },
    ScanCase {
        file: "pcl_milk_cartoon_all_small_clorox.pcd",
        hole_region: None,
        expect_none: false,
    },
];

/// One scan's outcome.
#[derive(Debug, Clone, Serialize)]
pub struct ScanOutcome {
    pub file: String,
    pub ok: bool,
    pub accepted_holes: usize,
    pub candidates: usize,
    pub verdict: String,
    pub total_ms: Real,
    /// The plane chosen as the support, in words: its distance from the camera, its normal's
    /// angle to the image's up axis (a table seen from above tilts toward the camera; a wall
    /// faces it), its inliers and sampled resting points, and which of the extracted planes.
    pub support_plane: String,
}

/// Checks one scan against its labels.
pub fn evaluate_scan(dir: &Path, case: &ScanCase, opts: &DetectOptions) -> ScanOutcome {
    let path = dir.join(case.file);
    let mut out = ScanOutcome {
        file: case.file.to_string(),
        ok: false,
        accepted_holes: 0,
        candidates: 0,
        verdict: String::new(),
        total_ms: 0.0,
        support_plane: String::new(),
    };
    let cloud = match crate::perception::io::read_cloud(&path, None, opts.max_points.0) {
        Ok(c) => c,
        Err(e) => {
            out.verdict = format!("read error: {e}");
            return out;
        }
    };
    let det = match detect(&cloud, opts, &Viewpoint::default()) {
        Ok(d) => d,
        Err(e) => {
            out.verdict = format!("detection error: {e}");
            return out;
        }
    };
    out.accepted_holes = det.holes.len();
    out.candidates = det.candidates.len();
    out.total_ms = det.timings_ms.total_ms;
    let n = Vec3::from(det.plane.normal);
    let chosen = det.planes.iter().position(|p| p.chosen);
    out.support_plane = format!(
        "{:.2} m, normal {:.0} deg from image up, {} inliers, {} resting; plane {} of {}",
        det.plane.offset_m,
        angle_between(&n, &-Vec3::y()).to_degrees(),
        det.plane.inliers,
        chosen.map_or(0, |i| det.planes[i].resting_points),
        chosen.map_or(0, |i| i + 1),
        det.planes.len()
    );
    let k = det
        .cloud
        .intrinsics
        .unwrap_or(crate::perception::cloud::Intrinsics::KINECT_V1);
    if case.expect_none {
        out.ok = det.holes.is_empty();
        out.verdict = if out.ok {
            "no hole accepted, as expected".into()
        } else {
            format!("{} false hole(s)", det.holes.len())
        };
    } else if let Some((r, z)) = case.hole_region {
        let hit = det.holes.iter().find(|h| {
            let p = h.camera.reaching_point_pole;
            let u = k.fx * p[0] / p[2] + k.cx;
            let v = k.fy * p[1] / p[2] + k.cy;
            u >= r[0] as Real
                && u <= r[1] as Real
                && v >= r[2] as Real
                && v <= r[3] as Real
                && p[2] >= z[0]
                && p[2] <= z[1]
        });
        out.ok = hit.is_some();
        out.verdict = match hit {
            Some(h) => format!(
                "handle hole accepted (rank {}, width {:.0} mm)",
                h.id,
                h.width_m * 1e3
            ),
            None => "handle hole not found".into(),
        };
    } else {
        out.ok = true;
        out.verdict = format!(
            "ran: {} accepted, {} candidates",
            det.holes.len(),
            det.candidates.len()
        );
    }
    out
}

/// Markdown table over the scans.
pub fn scans_markdown(rows: &[ScanOutcome]) -> String {
    let mut s = String::from(
        "| scan | result | accepted holes | candidates | total ms | support plane (distance from the camera, normal, inliers, sampled points resting on it, rank among the extracted planes) |\n|---|---|---:|---:|---:|---|\n",
    );
    for r in rows {
        s.push_str(&format!(
            "| {} | {} {} | {} | {} | {:.1} | {} |\n",
            r.file,
            if r.ok { "pass:" } else { "FAIL:" },
            r.verdict,
            r.accepted_holes,
            r.candidates,
            r.total_ms,
            r.support_plane
        ));
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_wall_close_behind_the_disc_spoils_clear_through_but_not_seen_through() {
        // Camera at the origin, a disc of radius 1 cm facing it at 1 m, a wall 2 cm behind.
        let cam = Point::origin();
        let c = Point::new(0.0, 0.0, 1.0);
        let wall_z = 1.02;
        let blocked = |o: &Point, d: &Vec3, t_max: Real| (o + d * t_max).z > wall_z;
        let seen = disc_visibility(blocked, &cam, &c, &Vec3::z(), 0.01, 0.01);
        let clear = disc_visibility(blocked, &cam, &c, &Vec3::z(), 0.01, CLEAR_BEYOND_M);
        assert_eq!(seen, 1.0);
        assert_eq!(clear, 0.0);
        // Half the disc behind an edge: the fraction follows the samples on the open side.
        let half = |_: &Point, d: &Vec3, _: Real| d.x < -1e-9;
        let f = disc_visibility(half, &cam, &c, &Vec3::z(), 0.01, 0.01);
        assert!((0.4..0.6).contains(&f), "{f}");
    }
}
