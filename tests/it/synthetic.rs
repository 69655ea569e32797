//! Synthetic scenes with ground truth: the false-hole trap inside open mugs, a ring found
//! accurately, reproducibility.

use holeplan::geometry::{Iso3, Point, Vec3, angle_between, default_base_from_camera};
use holeplan::synth::mesh;
use holeplan::synth::scene::{GtObject, ObjectKind, Scene, demo_scene, generate};
use holeplan::{DetectOptions, Viewpoint, detect};

/// Benchmark scene `seed` as the default Kinect sees it, and detection with default options.
fn detect_benchmark_scene(seed: u64) -> (Scene, Iso3, holeplan::perception::detect::Detection) {
    let scene = generate(seed);
    let camera = scene.camera();
    let det = detect(
        &scene.render(seed),
        &DetectOptions::default(),
        &Viewpoint::from_camera(camera),
    )
    .unwrap();
    (scene, camera, det)
}

/// The accepted hole of `det` whose reaching point (base frame) lies within 1 cm of `c`.
fn accepted_hole_near<'a>(
    det: &'a holeplan::perception::detect::Detection,
    c: &Point,
) -> Option<&'a holeplan::perception::holes::Hole> {
    det.holes.iter().find(|h| {
        (Point::from(Vec3::from(h.base.as_ref().unwrap().reaching_point_pole)) - c).norm() < 0.01
    })
}

/// The accepted hole whose reaching point (base frame) lies within 1 cm of `c`.
fn hole_near(
    cloud: &holeplan::PointCloud,
    camera: Iso3,
    c: &Point,
    opts: &DetectOptions,
) -> Option<holeplan::perception::holes::Hole> {
    let det = detect(cloud, opts, &Viewpoint::from_camera(camera)).unwrap();
    accepted_hole_near(&det, c).cloned()
}

fn scene_of(objects: Vec<(mesh::TriMesh, Iso3)>) -> Scene {
    let camera = default_base_from_camera();
    let mut all = mesh::TriMesh::default();
    let mut gt = Vec::new();
    for (m, pose) in objects {
        let first_triangle = all.triangles.len();
        all.append(&m.transformed(&pose));
        gt.push(GtObject {
            triangles: first_triangle..all.triangles.len(),
            kind: ObjectKind::Cup,
            base_from_object: [0.0; 7],
            bound_center_base: [pose.translation.x, pose.translation.y, pose.translation.z],
            bound_radius_m: 0.1,
            holes: vec![],
            cavity: None,
        });
    }
    let q = camera.rotation.quaternion();
    Scene {
        seed: 0,
        base_from_camera: [
            camera.translation.x,
            camera.translation.y,
            camera.translation.z,
            q.i,
            q.j,
            q.k,
            q.w,
        ],
        table_z_m: -0.15,
        table_extent_m: [0.3, 1.6, -0.8, 0.8],
        objects: gt,
        floor_z_m: None,
        support_box: None,
        mesh: all,
    }
}

#[test]
fn no_false_hole_inside_open_mugs_and_cups() {
    // Open cups of several sizes seen from 45 degrees above: dropping z would open a false
    // hole between the front rim and the inner wall; perspective projection and the
    // seen-through test must not.
    let mut objects = Vec::new();
    for (k, (r, h)) in [(0.035, 0.09), (0.045, 0.11), (0.05, 0.07)]
        .iter()
        .enumerate()
    {
        let pose = Iso3::translation(0.65 + 0.08 * k as f64, -0.2 + 0.2 * k as f64, -0.15);
        objects.push((mesh::cup(*r, *h, 0.004, 0.006, 96), pose));
    }
    let scene = scene_of(objects);
    let camera = scene.camera();
    for seed in 1..4 {
        let cloud = scene.render(seed);
        let det = detect(
            &cloud,
            &DetectOptions::default(),
            &Viewpoint::from_camera(camera),
        )
        .unwrap();
        assert_eq!(det.clusters.len(), 3, "seed {seed}");
        assert!(
            det.holes.is_empty(),
            "seed {seed}: {} false holes",
            det.holes.len()
        );
    }
}

#[test]
fn the_demo_ring_is_found_within_millimetres() {
    let scene = demo_scene();
    let camera = scene.camera();
    let cloud = scene.render(1);
    let det = detect(
        &cloud,
        &DetectOptions::default(),
        &Viewpoint::from_camera(camera),
    )
    .unwrap();
    let gt = &scene.objects[0].holes[0];
    let c = Point::from(Vec3::from(gt.center_base));
    let a = Vec3::from(gt.axis_base);
    let h = accepted_hole_near(&det, &c).expect("ring hole found");
    let n = Vec3::from(h.base.as_ref().unwrap().normal);
    assert!(
        angle_between(&n, &a)
            .min(angle_between(&-n, &a))
            .to_degrees()
            < 3.0
    );
    assert!(
        (h.width_m - gt.width_m).abs() < 0.005,
        "{} vs {}",
        h.width_m,
        gt.width_m
    );
    // Equation 1: the normal points away from the camera (p_h = camera origin).
    let cam_p = Point::from(camera.translation.vector);
    assert!(n.dot(&(c - cam_p)) > 0.0);
}

#[test]
fn the_bar_around_a_ring_and_a_mug_handle_is_measured_as_thick_as_it_is() {
    // The demo scene's ring (tube radius from the generator) and mug handle (5 mm tube): the
    // rim depth the planner's cone uses is twice the tube radius the thin band gives.
    let scene = demo_scene();
    let camera = scene.camera();
    let cloud = scene.render(1);
    let opts = DetectOptions::default();
    let mut checked = 0;
    for o in scene.objects.iter().filter(|o| !o.holes.is_empty()) {
        let gt = &o.holes[0];
        let truth_m = gt.rim_depth_m.expect("generated bars have a depth");
        let c = Point::from(Vec3::from(gt.center_base));
        let h = hole_near(&cloud, camera, &c, &opts)
            .unwrap_or_else(|| panic!("{:?} hole found", o.kind));
        let got_m = h.rim_depth_m.expect("a thin band is seen");
        assert!(
            (got_m - truth_m).abs() < 0.002,
            "{:?}: rim depth {:.1} mm, truth {:.1} mm",
            o.kind,
            got_m * 1e3,
            truth_m * 1e3
        );
        checked += 1;
    }
    assert_eq!(checked, 2, "the ring and the mug");
}

#[test]
fn synthetic_scenes_and_detections_are_reproducible() {
    let a = generate(1003);
    let b = generate(1003);
    let ca = a.render(1003);
    let cb = b.render(1003);
    assert!(
        ca.points
            .iter()
            .zip(&cb.points)
            .all(|(p, q)| p.iter().zip(q).all(|(x, y)| x.to_bits() == y.to_bits()))
    );
    let da = detect(&ca, &DetectOptions::default(), &Viewpoint::default()).unwrap();
    let db = detect(&cb, &DetectOptions::default(), &Viewpoint::default()).unwrap();
    assert_eq!(da.holes.len(), db.holes.len());
    for (x, y) in da.holes.iter().zip(&db.holes) {
        assert_eq!(x.camera.reaching_point_pole, y.camera.reaching_point_pole);
    }
}

#[test]
fn a_handle_whose_mug_body_is_nearer_than_the_sensor_range_is_found() {
    // Benchmark scene 1072: a procedural mug 0.83 m away, tipped towards the camera; its body
    // comes nearer than the Kinect's 0.8 m and has no depth, so only the near-range fill closes
    // the loop around the handle hole.
    let scene = generate(1072);
    let camera = scene.camera();
    let cloud = scene.render(1072);
    let gt = &scene.objects[0].holes[0];
    let c = Point::from(Vec3::from(gt.center_base));
    let a = Vec3::from(gt.axis_base);
    let found = |opts: &DetectOptions| hole_near(&cloud, camera, &c, opts);
    let h = found(&DetectOptions::default()).expect("handle hole found");
    let n = Vec3::from(h.base.as_ref().unwrap().normal);
    let err = angle_between(&n, &a)
        .min(angle_between(&-n, &a))
        .to_degrees();
    // Poorer than on a fully measured rim (about 17 degrees here): the body side of the
    // contour is guessed and left out of the plane.
    assert!(err < 25.0, "normal error {err} degrees");
    let mut off = DetectOptions::default();
    off.gaps.min_range_m = 0.0;
    assert!(
        found(&off).is_none(),
        "without the fill the loop stays open"
    );
}

#[test]
fn a_pitcher_whose_near_half_is_unmeasured_is_closed_by_the_80_pixel_fill() {
    // Scene 30313: a YCB pitcher with its slot 0.80 m deep; the handle and most of the body
    // are nearer than the range, and the measured part that seeds the fill lies 40-80 pixels
    // from the slot's far end.
    let scene = generate(30313);
    let camera = scene.camera();
    let cloud = scene.render(30313);
    let c = Point::from(Vec3::from(scene.objects[0].holes[0].center_base));
    let found = |opts: &DetectOptions| hole_near(&cloud, camera, &c, opts).is_some();
    assert!(found(&DetectOptions::default()), "slot found");
    let mut short = DetectOptions::default();
    short.gaps.near_range_fill_px = 40;
    assert!(!found(&short), "a 40-pixel fill leaves the loop open");
}

#[test]
fn a_loop_of_unmeasured_material_only_is_a_candidate_not_a_hole() {
    // Scene 9060: a YCB mug whose handle and the body next to it are all nearer than the
    // range; the filled loop has no measured point, so its depth and direction are guesses.
    let (scene, camera, det) = detect_benchmark_scene(9060);
    let c_cam = camera.inverse() * Point::from(Vec3::from(scene.objects[0].holes[0].center_base));
    let cand = det
        .candidates
        .iter()
        .find(|k| k.reason == holeplan::perception::holes::RejectReason::ContourUnmeasured)
        .expect("a contour_unmeasured candidate");
    let at = Point::from(Vec3::from(cand.center_camera.unwrap()));
    assert!((at - c_cam).norm() < 0.05, "{at} vs {c_cam}");
    assert!(
        cand.detail.contains("contour points have depth"),
        "{}",
        cand.detail
    );
    assert!(det.holes.iter().all(|h| {
        (Point::from(Vec3::from(h.camera.reaching_point_pole)) - c_cam).norm() > 0.05
    }));
}

#[test]
fn no_false_hole_inside_a_cup_whose_rim_is_nearer_than_the_range() {
    // Scene 90032: an open cup whose rim and outer wall are nearer than 0.8 m; the near-range
    // fill makes them material, and a sliver between that guessed rim and the measured inner
    // wall was taken as seen through, since every measured depth lies behind a guessed one.
    assert_no_hole_inside_a_cup(90032);
}

#[test]
fn a_cups_rim_seen_steeply_is_no_handles_whole_opening() {
    // Scenes 40255, 90278 and 90281: a cup seen steeply, its body found, and a scatter of its
    // rim beside it drawn as a handle whose "whole opening" is 12-17 mm wide with 6-14 pixels
    // seen through it. Whole openings narrower than 18 mm are not taken.
    for seed in [40255, 90278, 90281] {
        assert_no_hole_inside_a_cup(seed);
    }
}

/// No accepted hole of benchmark scene `seed` (which must have an open cup) lies inside a cup.
fn assert_no_hole_inside_a_cup(seed: u64) {
    let (scene, camera, det) = detect_benchmark_scene(seed);
    let cam_from_base = camera.inverse();
    let cups: Vec<_> = scene.objects.iter().filter_map(|o| o.cavity).collect();
    assert!(!cups.is_empty(), "seed {seed}: the scene has an open cup");
    for hole in &det.holes {
        let p = Point::from(Vec3::from(hole.base.as_ref().unwrap().reaching_point_pole));
        for (bottom, axis, r, h) in &cups {
            let d = p - Point::from(Vec3::from(*bottom));
            let a = Vec3::from(*axis);
            let along = d.dot(&a);
            assert!(
                (d - a * along).norm() >= *r || along <= 0.0 || along >= *h,
                "seed {seed}: false hole inside the cup at {:?} (camera {:?})",
                p,
                cam_from_base * p
            );
        }
    }
}

/// Detection on a scene rendered by the Kinect model (noise seed `seed`), from its camera.
fn detect_rendered(scene: &Scene, seed: u64) -> holeplan::perception::detect::Detection {
    detect_from(&scene.render(seed), scene.camera())
}

/// Detection with default options on `cloud`, seen from `camera`.
fn detect_from(
    cloud: &holeplan::PointCloud,
    camera: Iso3,
) -> holeplan::perception::detect::Detection {
    detect(
        cloud,
        &DetectOptions::default(),
        &Viewpoint::from_camera(camera),
    )
    .unwrap()
}

#[test]
fn a_floor_a_wall_or_a_higher_table_is_never_taken_for_the_table() {
    use holeplan::synth::scene::{Variation, generate_varied};
    for v in [Variation::Floor, Variation::Wall, Variation::HigherBench] {
        let scene = generate_varied(1001, v);
        let camera = scene.camera();
        let det = detect_rendered(&scene, 1001);
        let z = holeplan::eval::plane_height_under_camera(&det.plane, &camera);
        assert!(
            (z - scene.table_z_m).abs() < 0.02,
            "{v:?}: the support plane is at z = {z:.3}, the table at {}",
            scene.table_z_m
        );
        assert!(det.planes.len() >= 2, "{v:?}: {:?}", det.planes);
    }
}

/// Scene `seed` of room `variation`, its camera, its rendered cloud and its detection.
fn room_detected(
    variation: holeplan::synth::scene::Variation,
    seed: u64,
) -> (
    Iso3,
    holeplan::PointCloud,
    holeplan::perception::detect::Detection,
) {
    let scene = holeplan::synth::scene::generate_varied(seed, variation);
    let cloud = scene.render(seed);
    let det = detect_from(&cloud, scene.camera());
    (scene.camera(), cloud, det)
}

/// Fewer than 50 points (the smallest cluster) of the detection's clusters lie beyond `x_m`
/// along the base frame's x, where the `what` stands.
fn assert_no_cluster_beyond(
    det: &holeplan::perception::detect::Detection,
    cloud: &holeplan::PointCloud,
    camera: Iso3,
    x_m: f64,
    what: &str,
) {
    let beyond = det
        .clusters
        .iter()
        .flat_map(|c| &c.indices)
        .filter(|&&i| (camera * Point::from(cloud.points[i as usize].map(f64::from))).x > x_m)
        .count();
    assert!(beyond < 50, "{beyond} cluster points on the {what}");
}

#[test]
fn a_wall_behind_the_table_is_neither_an_object_nor_a_support() {
    // The wall variation: a wall whose face is at x = 1.26 m in the base frame, just behind
    // the table's far edge (x = 1.25 m), rising 85 cm above it. The plane stage finds it as a
    // wall, and no cluster takes its points (before, it was the largest cluster, 80,000 points,
    // cut in two by a horizontal band of it taken for a raised support).
    use holeplan::perception::plane::SurfaceKind;
    use holeplan::synth::scene::Variation;
    let (camera, cloud, det) = room_detected(Variation::Wall, 1000);
    let surfaces = &det.plane.surfaces;
    assert_eq!(surfaces.len(), 1, "{:?}", det.planes);
    assert_eq!(surfaces[0].kind, SurfaceKind::Wall);
    assert!(surfaces[0].tilt_deg > 85.0, "{:?}", surfaces[0]);
    assert!(det.supports.is_empty(), "{:?}", det.supports);
    assert_no_cluster_beyond(&det, &cloud, camera, 1.24, "wall");
}

#[test]
fn a_wall_that_left_the_clusters_is_still_an_obstacle() {
    // The wall of the wall variation (base frame x 1.26-1.28 m) is no cluster, so the planning
    // scene must hold it as the slab behind its face; before, it was there as its cluster's box.
    use holeplan::robot::collision::EnvPaddings;
    use holeplan::synth::scene::{Variation, generate_varied};
    let (camera, cloud, det) = room_detected(Variation::Wall, 1000);
    let table_z = generate_varied(1000, Variation::Wall).table_z_m;
    let pads = EnvPaddings {
        table_m: 0.004,
        objects_m: 0.02,
        target_m: None,
    };
    let env = holeplan::pipeline::environment(&det, &cloud, &camera, &[], &pads);
    for (y, up) in [(0.0, 0.2), (0.2, 0.1), (-0.2, 0.3)] {
        let on_the_wall = Point::new(1.27, y, table_z + up);
        assert!(env.boxes_containing(&on_the_wall) > 0, "{on_the_wall}");
    }
    // In front of it, over the table, nothing.
    assert_eq!(
        env.boxes_containing(&Point::new(1.2, 0.0, table_z + 0.3)),
        0
    );
}

#[test]
fn a_higher_table_behind_is_a_surface_beyond_the_table() {
    // The higher-bench variation: the table ends at x = 1.1 m (base frame), a bench 15 cm
    // higher stands behind it from x = 1.12 m. Its top is found as a plane beyond the table,
    // its front as a wall, and no cluster takes their points.
    use holeplan::perception::plane::SurfaceKind;
    use holeplan::synth::scene::Variation;
    let (camera, cloud, det) = room_detected(Variation::HigherBench, 1000);
    let kinds: Vec<_> = det
        .plane
        .surfaces
        .iter()
        .map(|s| (s.kind, s.tilt_deg))
        .collect();
    let has =
        |kind: SurfaceKind, tilt: fn(f64) -> bool| kinds.iter().any(|&(k, t)| k == kind && tilt(t));
    assert!(has(SurfaceKind::BeyondTheTable, |t| t < 5.0), "{kinds:?}");
    assert!(has(SurfaceKind::Wall, |t| t > 85.0), "{kinds:?}");
    assert_no_cluster_beyond(&det, &cloud, camera, 1.11, "bench");
}

#[test]
fn a_horizontal_band_of_a_wall_is_no_raised_support() {
    // The same scene with the wall left among the objects (as when the plane stage does not
    // extract it): a band of the wall at one height covers its thin hull more than once over
    // (its points' footprints are reckoned as if on a horizontal face) and has wall points
    // above it, but the wall's surface is steep there.
    use holeplan::perception::cluster::Clustering;
    use holeplan::perception::plane::find_table;
    use holeplan::perception::support::{SupportOptions, find_raised_supports};
    use holeplan::synth::scene::{Variation, generate_varied};
    let seed = 1000;
    let scene = generate_varied(seed, Variation::Wall);
    let cloud = scene.render(seed);
    let opts = DetectOptions::default();
    let mut table = find_table(&cloud, &opts.plane).unwrap().table;
    table.surfaces.clear();
    let first = Clustering::of(&cloud, &table, &opts.cluster);
    let k = cloud.intrinsics.unwrap();
    let pitch = 1.0 / (k.fx * k.fy).sqrt();
    let supports = |support: &SupportOptions| {
        find_raised_supports(&cloud, &table, &first.clusters, pitch, 0.005, support)
    };
    assert!(supports(&opts.support).is_empty());
    // The rule that refuses it: without the bound on the face's slope, the band passes.
    let steep = supports(&SupportOptions {
        max_tilt_deg: 90.0,
        ..opts.support.clone()
    });
    assert_eq!(steep.len(), 1, "{steep:?}");
    assert!(steep[0].tilt_deg > 60.0 && steep[0].fill > 1.0, "{steep:?}");
}

#[test]
fn a_ring_on_a_platform_that_hides_the_table_under_it_is_still_an_object() {
    // Seed 1132 on the 8 cm platform: the platform covers the table in front of the ring, so
    // the ring's footprint lies outside the hull of the table's visible points; it counts as
    // on the table because it lies over the platform, a raised support found on it.
    use holeplan::synth::scene::{Variation, generate_varied};
    let scene = generate_varied(1132, Variation::Platform);
    let det = detect_rendered(&scene, 1132);
    assert_eq!(det.supports.len(), 1, "{:?}", det.supports);
    let ring = scene
        .objects
        .iter()
        .find(|o| !o.holes.is_empty())
        .expect("a holed object");
    let truth = Point::from(Vec3::from(ring.holes[0].center_base));
    assert_a_hole_within_1cm(&det, truth);
}

#[test]
fn a_ring_stacked_on_a_box_stands_on_it_and_is_found_there() {
    use holeplan::synth::scene::{Variation, generate, generate_varied};
    let seed = 1000;
    let plain = generate(seed);
    let scene = generate_varied(seed, Variation::Stacked);
    let ring = &scene.objects[0];
    assert!(!ring.holes.is_empty(), "{:?}", ring.kind);
    // Stacked: the object raised onto a hole-free box under it, which stands on the table.
    let (pose, size) = scene.support_box.expect("the box under the ring");
    let top_z = pose[2] + size[2];
    assert!((pose[2] - scene.table_z_m).abs() < 1e-9);
    assert!((0.06..0.12).contains(&size[2]), "{size:?}");
    // Where the plain scene's ring stands, raised by the box (its axis, drawn towards the
    // camera from the raised centre, tilts a little differently).
    let (a, b) = (
        ring.holes[0].center_base,
        plain.objects[0].holes[0].center_base,
    );
    assert!((a[0] - b[0]).abs() < 1e-9 && (a[1] - b[1]).abs() < 1e-9);
    let raise = a[2] - b[2];
    assert!(
        (raise - size[2]).abs() < 0.005,
        "raised {raise} m on a {size:?} box"
    );
    let (lowest, _) = ring_extent_z(&scene, ring);
    assert!(
        (lowest - top_z).abs() < 0.002,
        "the ring's lowest point {lowest:.4} against the box top {top_z:.4}"
    );
    assert!(
        scene
            .objects
            .iter()
            .any(|o| o.holes.is_empty() && (o.bound_center_base[0] - pose[0]).abs() < 1e-9)
    );
    let det = detect_rendered(&scene, seed);
    let truth = Point::from(Vec3::from(ring.holes[0].center_base));
    assert_a_hole_within_1cm(&det, truth);
}

#[test]
fn a_ring_on_a_box_of_its_own_footprint_is_found_on_the_small_box_top() {
    // Stacked seed 1045: a 49 mm ring on a box only as large as its footprint (plus 1.5 cm a
    // side); what the camera sees of the top is about 78 cm2. Under the support rule's old
    // 80 cm2 bound the top stayed in the ring's cluster, filled its opening (0 pixels inside
    // the loop) and no hole was found.
    let (scene, det) = stacked_ring_detected(1045);
    let top = det.supports.iter().map(|s| s.area_m2).fold(0.0, f64::max);
    assert!((0.006..0.008).contains(&top), "box top {top} m2");
    assert_ring_found(&scene, &det);
}

#[test]
fn a_box_top_half_hidden_by_its_ring_takes_in_the_strip_seen_past_it() {
    // Stacked seed 5000: a 72 mm ring on a 11 x 13 cm box. The ring hides the middle of the
    // top, so the near part's points cover 0.49 of their hull and the far strip, seen past the
    // ring, is a cluster of its own: judged alone, the top is no support, it stays in the
    // ring's cluster and fills its opening. Taken together they are one face.
    let (scene, det) = stacked_ring_detected(5000);
    assert_eq!(det.supports.len(), 1);
    let top = &det.supports[0];
    let (pose, size) = scene.support_box.expect("the box");
    let true_height_m = pose[2] + size[2] - scene.table_z_m;
    assert!((top.height_m - true_height_m).abs() < 0.004, "{top:?}");
    assert!(top.fill > 0.6, "{top:?}");
    assert_ring_found(&scene, &det);
}

#[test]
fn a_handle_wholly_in_its_projectors_shadow_is_seen_through_by_the_shadows_length() {
    // Stacked seed 1074: a YCB mug on its box, its handle's opening seen against the table far
    // below. The projector's shadow of the handle covers all 64 pixels inside the loop, so
    // none has depth; each row's run of missing pixels is longer than the handle's shadow on
    // anything within 5 mm of it, which puts what lies behind deeper than the loop.
    use holeplan::perception::holes::RejectReason;
    use holeplan::synth::scene::{Variation, generate_varied};
    let seed = 1074;
    let scene = generate_varied(seed, Variation::Stacked);
    assert_eq!(scene.objects[0].kind, ObjectKind::YcbMug);
    let truth = Point::from(Vec3::from(scene.objects[0].holes[0].center_base));
    assert_a_hole_within_1cm(&detect_rendered_with_shadow_depth(&scene, seed), truth);
    // Without the shadow's depth (the default), nothing inside the loop has depth: the hole
    // is refused.
    let det = detect_rendered(&scene, seed);
    let truth_camera = scene.camera().inverse() * truth;
    assert!(det.holes.iter().all(|h| {
        (Point::from(Vec3::from(h.camera.reaching_point_pole)) - truth_camera).norm() > 0.01
    }));
    assert!(det.candidates.iter().any(|c| {
        c.reason == RejectReason::InteriorUnmeasured
            && c.center_camera
                .is_some_and(|p| (Point::from(Vec3::from(p)) - truth_camera).norm() < 0.02)
    }));
}

#[test]
fn a_loop_seen_through_only_by_shadows_must_be_as_wide_as_a_finger() {
    // Scenes 40236, 50157 and 70015: the shadows' depth opened 8-10 mm loops on a box's edge
    // (grazing dropout on its steep side) and inside a mug. Every hole found lies within
    // 25 mm of a true one.
    for seed in [40236, 50157, 70015] {
        let scene = generate(seed);
        let det = detect_rendered_with_shadow_depth(&scene, seed);
        for hole in &det.holes {
            let p = Point::from(Vec3::from(hole.base.as_ref().unwrap().reaching_point_pole));
            let near_truth = scene
                .objects
                .iter()
                .flat_map(|o| &o.holes)
                .any(|h| (Point::from(Vec3::from(h.center_base)) - p).norm() < 0.025);
            assert!(
                near_truth,
                "seed {seed}: a {:.1} mm hole at {p:?} is no true hole",
                hole.width_m * 1e3
            );
        }
    }
}

/// Detection on a scene rendered by the Kinect model (noise seed `seed`), from its camera,
/// with `depth_from_shadows` on.
fn detect_rendered_with_shadow_depth(
    scene: &Scene,
    seed: u64,
) -> holeplan::perception::detect::Detection {
    let mut opts = DetectOptions::default();
    opts.hole.depth_from_shadows = true;
    detect(
        &scene.render(seed),
        &opts,
        &Viewpoint::from_camera(scene.camera()),
    )
    .unwrap()
}

/// Stacked scene `seed` (a ring on its box) and its detection.
fn stacked_ring_detected(seed: u64) -> (Scene, holeplan::perception::detect::Detection) {
    use holeplan::synth::scene::{Variation, generate_varied};
    let scene = generate_varied(seed, Variation::Stacked);
    assert_eq!(scene.objects[0].kind, ObjectKind::Ring);
    let det = detect_rendered(&scene, seed);
    (scene, det)
}

/// The detection has a hole within 1 cm of the scene's first object's first hole.
fn assert_ring_found(scene: &Scene, det: &holeplan::perception::detect::Detection) {
    let truth = Point::from(Vec3::from(scene.objects[0].holes[0].center_base));
    assert_a_hole_within_1cm(det, truth);
}

/// The lowest and highest z of the scene's vertices within `o`'s bounding sphere and above
/// the top of the box under it (the object's own vertices: nothing else is that close).
fn ring_extent_z(scene: &Scene, o: &GtObject) -> (f64, f64) {
    let c = Point::from(Vec3::from(o.bound_center_base));
    let (pose, size) = scene.support_box.expect("a box");
    scene
        .mesh
        .vertices
        .iter()
        .filter(|v| (**v - c).norm() <= o.bound_radius_m + 1e-6 && v.z > pose[2] + size[2] + 1e-4)
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
            (lo.min(v.z), hi.max(v.z))
        })
}

/// Some hole's reaching point (base frame) lies within 1 cm of the true centre.
fn assert_a_hole_within_1cm(det: &holeplan::perception::detect::Detection, truth: Point) {
    let found = det
        .holes
        .iter()
        .filter_map(|h| h.base.as_ref())
        .map(|b| (Point::from(Vec3::from(b.reaching_point_pole)) - truth).norm())
        .fold(f64::INFINITY, f64::min);
    assert!(
        found < 0.01,
        "nearest hole {found:.3} m from the ring's centre"
    );
}

#[test]
fn a_box_top_seen_through_a_handle_stays_out_of_the_handles_loop() {
    // Insertion scene 42010: a mug on a box, its handle facing the robot, seen 36 degrees off
    // the handle's axis. Through the handle the camera sees the far edge of the box top, 2-2.5
    // cm beyond the hull of the rest of the top (the mug's body hides what lies between).
    // That strip, a cluster wholly in the top's height band, is part of the support; kept as
    // an object, it closed the handle's loop along the box edge and tilted its normal 36
    // degrees off the axis. The handle's opening reaches the outside through a neck,
    // and its bar, 11.8 mm thick, is measured from the rest of the outer boundary, not from
    // the loop's own vertices (which gave 1.7 mm).
    use holeplan::synth::scene::generate_insertion;
    let scene = generate_insertion(42010);
    let mug = &scene.objects[0];
    let truth = &mug.holes[0];
    let det = detect_rendered(&scene, 42010);
    assert_eq!(det.supports.len(), 1, "{:?}", det.supports);
    let centre = Point::from(Vec3::from(truth.center_base));
    let hole =
        accepted_hole_near(&det, &centre).expect("the handle's hole within 1 cm of the truth");
    let normal = Vec3::from(hole.base.as_ref().unwrap().normal);
    let axis = Vec3::from(truth.axis_base);
    let err_deg = angle_between(&normal, &axis)
        .min(angle_between(&(-normal), &axis))
        .to_degrees();
    // 11.4 degrees (the benchmark's p90 bar is 12); 36 with the strip in the loop.
    assert!(err_deg < 15.0, "normal {err_deg:.1} degrees off the axis");
    let rim_m = hole.rim_depth_m.expect("a measured bar");
    let true_rim_m = truth.rim_depth_m.expect("a procedural mug's bar");
    assert!(
        (rim_m - true_rim_m).abs() < 0.004,
        "bar {rim_m:.4} m for {true_rim_m:.4} m"
    );
}
