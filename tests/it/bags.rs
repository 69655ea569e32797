//! Recorded bags as a ROS robot writes them: the fixtures `tests/fixtures/bags/frames.bag` (ROS
//! 1, lz4 chunks) and `frames.mcap` (ROS 2 CDR, zstd chunks), written by `scripts/make_bags.py`
//! with the `rosbags` package (a writer that shares no code with ours) from windows of the
//! repository's scans. Each frame's cloud is the PCD's window point for point, `holeplan detect
//! BAG --topic T` prints per frame the JSON that the PCD's window gives, the depth Image topic
//! gives the same holes, and the joint states and /tf recorded before each frame come with it.

use std::ops::ControlFlow;
use std::path::{Path, PathBuf};
use std::process::Command;

use holeplan::PointCloud;
use holeplan::perception::cloud::Intrinsics;
use holeplan::perception::detect::{DetectOptions, Viewpoint, detect};
use holeplan::perception::io::bag::{BagError, Frame, FrameOptions, for_each_frame};
use holeplan::perception::io::pcd::parse_pcd;

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn fixtures() -> PathBuf {
    root().join("tests/fixtures/bags")
}

fn meta() -> serde_json::Value {
    serde_json::from_slice(&std::fs::read(fixtures().join("frames.json")).unwrap()).unwrap()
}

/// The PCD window a fixture frame was cut from, with the intrinsics its CameraInfo carries.
fn window_of(frame: &serde_json::Value) -> PointCloud {
    let pcd = root().join(frame["pcd"].as_str().unwrap());
    let full = parse_pcd(&std::fs::read(pcd).unwrap(), usize::MAX).unwrap();
    let w: Vec<usize> = frame["window"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_u64().unwrap() as usize)
        .collect();
    let (u0, v0, width, height) = (w[0], w[1], w[2], w[3]);
    let mut points = Vec::with_capacity(width * height);
    for v in v0..v0 + height {
        points.extend_from_slice(&full.points[v * full.width + u0..v * full.width + u0 + width]);
    }
    let k: Vec<f64> = frame["intrinsics"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    PointCloud {
        points,
        width,
        height,
        intrinsics: Some(Intrinsics {
            fx: k[0],
            fy: k[1],
            cx: k[2],
            cy: k[3],
        }),
    }
}

fn frames(path: &Path, opts: &FrameOptions) -> Result<Vec<Frame>, BagError> {
    let mut out = Vec::new();
    for_each_frame(path, opts, |f| {
        out.push(f.expect("a good frame"));
        ControlFlow::Continue(())
    })?;
    Ok(out)
}

fn bags() -> [PathBuf; 2] {
    [
        fixtures().join("frames.bag"),
        fixtures().join("frames.mcap"),
    ]
}

fn cloud_topic() -> String {
    meta()["topics"]["cloud"].as_str().unwrap().to_string()
}

/// A detection's JSON without its timings.
fn untimed(mut v: serde_json::Value) -> serde_json::Value {
    v.as_object_mut().unwrap().remove("timings_ms");
    v
}

#[test]
fn each_bag_frame_is_its_pcd_window_point_for_point_with_the_state_recorded_before_it() {
    let m = meta();
    let want_pose: Vec<f64> = m["base_from_camera"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    for bag in bags() {
        let got = frames(&bag, &FrameOptions::new(&cloud_topic())).unwrap();
        let want = m["frames"].as_array().unwrap();
        assert_eq!(got.len(), want.len(), "{}", bag.display());
        for (f, w) in got.iter().zip(want) {
            let pcd = window_of(w);
            assert_eq!((f.cloud.width, f.cloud.height), (pcd.width, pcd.height));
            assert_eq!(f.cloud.intrinsics, pcd.intrinsics, "CameraInfo's K");
            for (i, (p, q)) in f.cloud.points.iter().zip(&pcd.points).enumerate() {
                let same = p
                    .iter()
                    .zip(q)
                    .all(|(a, b)| a.to_bits() == b.to_bits() || (a.is_nan() && b.is_nan()));
                assert!(same, "{} point {i}: {p:?} against {q:?}", bag.display());
            }
            assert_eq!(f.header.frame_id, "camera_rgb_optical_frame");
            // base -> head on /tf_static, head -> camera on /tf.
            let pose = f.base_from_camera.expect("the camera's pose from /tf");
            let t = pose.translation.vector;
            let q = pose.rotation.quaternion();
            let got_pose = [t.x, t.y, t.z, q.i, q.j, q.k, q.w];
            // The fixture's quaternion is given to 6 decimals, the pose normalizes it.
            for (a, b) in got_pose.iter().zip(&want_pose) {
                assert!((a - b).abs() < 2e-6, "{got_pose:?} against {want_pose:?}");
            }
            let js = f
                .joint_state
                .as_ref()
                .expect("joint states before the frame");
            assert_eq!(js.name.len(), 14);
            for (n, p) in js.name.iter().zip(&js.position) {
                assert_eq!(m["joints"][n].as_f64(), Some(*p), "{n}");
            }
        }
    }
}

#[test]
fn detect_on_a_bag_prints_per_frame_the_json_of_each_frames_pcd() {
    let m = meta();
    for bag in bags() {
        // No pose from /tf (a base frame the bag does not have), as for the PCD.
        let out = Command::new(env!("CARGO_BIN_EXE_holeplan"))
            .args(["detect", bag.to_str().unwrap(), "--topic", &cloud_topic()])
            .args(["--base-frame", "no_such_frame"])
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        let lines: Vec<serde_json::Value> = String::from_utf8(out.stdout)
            .unwrap()
            .lines()
            .map(|l| serde_json::from_str(l).unwrap())
            .collect();
        let want = m["frames"].as_array().unwrap();
        assert_eq!(lines.len(), want.len());
        let mut holes = 0;
        for (k, (line, w)) in lines.iter().zip(want).enumerate() {
            assert_eq!(line["frame"], k);
            assert!(line["base_from_camera"].is_null());
            let det = detect(
                &window_of(w),
                &DetectOptions::default(),
                &Viewpoint::default(),
            )
            .unwrap();
            holes += det.holes.len();
            assert_eq!(
                untimed(line["detection"].clone()),
                untimed(serde_json::to_value(&det).unwrap()),
                "{} frame {k}",
                bag.display()
            );
        }
        assert!(holes >= 2, "the fixture's mug handles are found: {holes}");
    }
}

#[test]
fn the_depth_image_topic_gives_the_clouds_holes() {
    let m = meta();
    let image = m["topics"]["image"].as_str().unwrap();
    for bag in bags() {
        let from_image = frames(&bag, &FrameOptions::new(image)).unwrap();
        let from_cloud = frames(&bag, &FrameOptions::new(&cloud_topic())).unwrap();
        assert_eq!(from_image.len(), from_cloud.len());
        for (a, b) in from_image.iter().zip(&from_cloud) {
            let holes = |f: &Frame| {
                detect(&f.cloud, &DetectOptions::default(), &Viewpoint::default())
                    .unwrap()
                    .holes
                    .iter()
                    .map(|h| (h.camera.reaching_point_pole, h.width_m))
                    .collect::<Vec<_>>()
            };
            let (ha, hb) = (holes(a), holes(b));
            assert_eq!(ha.len(), hb.len(), "frame {}", a.index);
            for ((ca, wa), (cb, wb)) in ha.iter().zip(&hb) {
                let d = (0..3).map(|i| (ca[i] - cb[i]).powi(2)).sum::<f64>().sqrt();
                assert!(
                    d < 1e-3 && (wa - wb).abs() < 1e-3,
                    "{ca:?} {wa} / {cb:?} {wb}"
                );
            }
        }
    }
}

#[test]
fn frames_are_thinned_and_cut_to_a_time_range() {
    for bag in bags() {
        let idx = |opts: &FrameOptions| -> Vec<usize> {
            frames(&bag, opts)
                .unwrap()
                .iter()
                .map(|f| f.index)
                .collect()
        };
        let mut o = FrameOptions::new(&cloud_topic());
        o.every = 2;
        assert_eq!(idx(&o), [0, 2]);
        // Frames are 0.1, 0.2 and 0.3 s after the first message (the static transform).
        let mut o = FrameOptions::new(&cloud_topic());
        o.from_s = Some(0.15);
        assert_eq!(idx(&o), [1, 2]);
        o.from_s = None;
        o.to_s = Some(0.25);
        assert_eq!(idx(&o), [0, 1]);
    }
}

#[test]
fn a_wrong_topic_or_a_broken_bag_is_named_never_a_panic() {
    for bag in bags() {
        let e = frames(&bag, &FrameOptions::new("/camera/nothing")).unwrap_err();
        let text = e.to_string();
        assert!(
            matches!(e, BagError::NoTopic { .. }) && text.contains(&cloud_topic()),
            "{text}"
        );
        let e = frames(&bag, &FrameOptions::new("/robot/joint_states")).unwrap_err();
        assert!(matches!(e, BagError::Type { .. }), "{e}");
        // Cut short: the frames before the cut may come, then an error.
        let bytes = std::fs::read(&bag).unwrap();
        let dir = std::env::temp_dir().join(format!("holeplan-bags-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join(format!(
            "cut.{}",
            bag.extension().unwrap().to_str().unwrap()
        ));
        std::fs::write(&p, &bytes[..bytes.len() / 3]).unwrap();
        let mut n = 0;
        let r = for_each_frame(&p, &FrameOptions::new(&cloud_topic()), |_| {
            n += 1;
            ControlFlow::Continue(())
        });
        let e = r.expect_err("a third of the file read without an error");
        assert!(matches!(e, BagError::Format { .. }), "{e}");
        assert!(n < 3, "{n} frames from a third of the file");
        std::fs::remove_dir_all(&dir).ok();
    }
}

#[test]
fn plan_on_a_bag_frame_takes_the_camera_pose_from_tf_and_names_a_missing_frame() {
    let m = meta();
    let bag = fixtures().join("frames.bag");
    let run = |frame: &str| {
        Command::new(env!("CARGO_BIN_EXE_holeplan"))
            .args(["plan", bag.to_str().unwrap(), "--topic", &cloud_topic()])
            .args(["--frame", frame])
            .output()
            .unwrap()
    };
    // Frame 1: the PCL scan's 27 mm mug handle, too narrow for Baxter's finger.
    let out = run("1");
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["frame"]["frame"], 1);
    let pose: Vec<f64> = v["frame"]["base_from_camera"]
        .as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect();
    for (a, b) in pose.iter().zip(m["base_from_camera"].as_array().unwrap()) {
        assert!((a - b.as_f64().unwrap()).abs() < 2e-6, "{pose:?}");
    }
    assert_eq!(v["ok"], false);
    assert_eq!(v["failure"]["code"], "hole_too_narrow", "{}", v["failure"]);
    assert!(!out.status.success());
    let out = run("7");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && err.contains("no frame 7"), "{err}");
}

#[test]
fn every_cut_of_every_recorded_message_is_an_error_never_a_panic() {
    use holeplan::perception::io::bag::for_each_message;
    use holeplan::perception::io::ros::{CameraInfo, Image, JointState, PointCloud2, decode_tf};
    for bag in bags() {
        let mut kinds = std::collections::BTreeSet::new();
        for_each_message(&bag, |m| {
            let enc = m.encoding.unwrap();
            let decode = |b: &[u8]| -> bool {
                match m.type_name {
                    "sensor_msgs/PointCloud2" => PointCloud2::decode(b, enc).is_ok(),
                    "sensor_msgs/Image" => Image::decode(b, enc).is_ok(),
                    "sensor_msgs/CameraInfo" => CameraInfo::decode(b, enc).is_ok(),
                    "sensor_msgs/JointState" => JointState::decode(b, enc).is_ok(),
                    "tf2_msgs/TFMessage" => decode_tf(b, enc).is_ok(),
                    other => panic!("unexpected type {other}"),
                }
            };
            if kinds.insert(m.type_name.to_string()) {
                assert!(decode(m.data), "{} decodes whole", m.type_name);
                // Every cut within the first 400 bytes (the header and layout), then 50 more
                // spread over the rest; a cut message never decodes.
                let n = m.data.len();
                let cuts = (0..n.min(400)).chain((1..=50).map(|k| n * k / 51));
                // CameraInfo is read up to K and JointState up to its positions, so a cut past
                // those still decodes; every other message is read to its last field.
                let partial = ["sensor_msgs/CameraInfo", "sensor_msgs/JointState"];
                let read_to = if partial.contains(&m.type_name) {
                    n.min(100)
                } else {
                    n
                };
                for cut in cuts.filter(|&c| c < read_to) {
                    assert!(
                        !decode(&m.data[..cut]),
                        "{} cut at {cut} of {n} decoded",
                        m.type_name
                    );
                }
            }
            Ok(ControlFlow::Continue(()))
        })
        .unwrap();
        assert_eq!(kinds.len(), 5, "{kinds:?}");
    }
}
