//! The pictures a person reads: the detection drawn over the depth image (a PNG of the
//! picture's size behind it, labels inside the picture even for a hole at its right edge, a
//! legend naming the chosen support plane among the planes found) and the plan's picture of a
//! failure (the failure's code and numbers written under the views). Both parse as XML.

use holeplan::perception::detect::{DetectOptions, Viewpoint, detect};
use holeplan::perception::svg;

fn texts(doc: &roxmltree::Document) -> Vec<(f64, f64, f64, String)> {
    doc.descendants()
        .filter(|n| n.has_tag_name("text"))
        .map(|n| {
            let num = |a: &str| n.attribute(a).unwrap().parse::<f64>().unwrap();
            (
                num("x"),
                num("y"),
                num("font-size"),
                n.text().unwrap_or_default().to_string(),
            )
        })
        .collect()
}

#[test]
fn the_detection_is_drawn_over_the_depth_image_with_its_labels_inside() {
    let scene = holeplan::synth::scene::demo_scene();
    let cloud = scene.render(1);
    let opts = DetectOptions {
        keep_outlines: true,
        ..Default::default()
    };
    let mut det = detect(&cloud, &opts, &Viewpoint::from_camera(scene.camera())).unwrap();
    assert!(!det.holes.is_empty());
    // Move the first hole's reaching point to the picture's right edge: its label must be
    // moved back inside.
    let k = det.cloud.intrinsics.unwrap();
    let z = det.holes[0].camera.reaching_point_pole[2];
    det.holes[0].camera.reaching_point_pole = [(639.0 - k.cx) * z / k.fx, 0.0, z];
    let text = svg::render(&det, Some(&cloud));
    let doc = roxmltree::Document::parse(&text).expect("XML");
    let root = doc.root_element();
    let view: Vec<f64> = root
        .attribute("viewBox")
        .unwrap()
        .split(' ')
        .map(|v| v.parse().unwrap())
        .collect();
    assert_eq!(view[2], 640.0, "the whole picture's width");
    let labels = texts(&doc);
    let hole_label = labels
        .iter()
        .find(|t| t.3.starts_with("hole 0 w="))
        .expect("the hole's label");
    for (x, y, size, t) in &labels {
        let end = x + 0.58 * size * t.chars().count() as f64;
        assert!(
            *x >= 0.0 && end <= view[2] + 0.01 && *y <= view[3],
            "{t:?} at {x:.1}..{end:.1}"
        );
    }
    assert!(hole_label.0 < 639.0 - 10.0, "moved left: {hole_label:?}");
    let chosen = det.planes.iter().position(|p| p.chosen).unwrap() + 1;
    let want = format!("plane {chosen} of {} found", det.planes.len());
    assert!(labels.iter().any(|t| t.3.contains(&want)), "{want}");
    // The depth image behind it: a PNG of the picture's size.
    let href = doc
        .descendants()
        .find(|n| n.has_tag_name("image"))
        .and_then(|n| n.attribute("href"))
        .expect("the depth image");
    let b64 = href.strip_prefix("data:image/png;base64,").unwrap();
    let bytes = decode_base64(b64);
    let png = png::Decoder::new(std::io::Cursor::new(bytes))
        .read_info()
        .unwrap();
    assert_eq!((png.info().width, png.info().height), (640, 480));
}

#[test]
fn a_failed_plan_is_drawn_with_its_failure() {
    use holeplan::planning::plan::{PlanOptions, Planner};
    use holeplan::planning::state::RobotState;
    let root = std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    let cloud = holeplan::perception::io::read_cloud(
        &root.join("data/scans/mosd_test64.pcd"),
        None,
        usize::MAX,
    )
    .unwrap();
    let pose =
        holeplan::geometry::parse_pose("0.043,0,0.557,-0.653281,0.653281,-0.270598,0.270598")
            .unwrap();
    let planner = Planner::new(std::sync::Arc::new(
        holeplan::robot::urdf::baxter().unwrap(),
    ));
    let (det, result) = holeplan::pipeline::detect_and_plan(
        &planner,
        &cloud,
        pose,
        &RobotState::baxter_untucked(),
        &DetectOptions::default(),
        &PlanOptions::default(),
    )
    .unwrap();
    let failure = result
        .as_ref()
        .expect_err("the scan's 28 mm handle is too narrow");
    let text = holeplan::pipeline::picture::render(&planner, &cloud, &pose, &det, (&result).into());
    let doc = roxmltree::Document::parse(&text).expect("XML");
    let labels = texts(&doc);
    let line = labels
        .iter()
        .find(|t| t.3.starts_with("no plan: "))
        .expect("the failure");
    assert!(
        line.3.contains(&format!("{:?}", failure.code)),
        "{}",
        line.3
    );
    assert!(line.3.contains("mm"), "its numbers: {}", line.3);
}

fn decode_base64(s: &str) -> Vec<u8> {
    let val = |c: u8| match c {
        b'A'..=b'Z' => c - b'A',
        b'a'..=b'z' => c - b'a' + 26,
        b'0'..=b'9' => c - b'0' + 52,
        b'+' => 62,
        b'/' => 63,
        _ => panic!("not base64: {c}"),
    } as u32;
    let mut out = Vec::new();
    for chunk in s.as_bytes().chunks(4) {
        let n = chunk.iter().filter(|&&c| c != b'=').count();
        let mut v = 0u32;
        for (i, &c) in chunk.iter().enumerate() {
            if c != b'=' {
                v |= val(c) << (18 - 6 * i);
            }
        }
        out.extend(&v.to_be_bytes()[1..n]);
    }
    out
}
