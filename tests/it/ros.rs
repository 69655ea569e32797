//! ROS messages as drivers send them: a Kinect driver's `PointCloud2` (x y z rgb, point_step
//! 32, organized 640x480), the same bytes big-endian, and depth `Image`s (32FC1, 16UC1) with
//! CameraInfo's K give the holes of the PCD of the same points; each layout error names its
//! field, in the library and over gRPC; `.pc2` and `.rosimg` files read like the cloud.

use holeplan::PointCloud;
use holeplan::geometry::Iso3;
use holeplan::perception::cloud::Intrinsics;
use holeplan::perception::detect::{DetectOptions, Viewpoint, detect};
use holeplan::perception::io::pcd::{PcdEncoding, parse_pcd, write_pcd};
use holeplan::perception::io::read_cloud;
use holeplan::perception::io::ros::{self, Image, PointCloud2, datatype, kinect_layout};
use holeplan::service::proto;
use tonic::Code;
use tonic_types::StatusExt;

const KINECT: Intrinsics = Intrinsics::KINECT_V1;

fn demo() -> (PointCloud, Iso3) {
    let s = holeplan::synth::scene::demo_scene();
    (s.render(1), s.camera())
}

/// Each hole's centre (camera frame) and width.
fn holes(cloud: &PointCloud, camera: &Iso3) -> Vec<([f64; 3], f64)> {
    let d = detect(
        cloud,
        &DetectOptions::default(),
        &Viewpoint::from_camera(*camera),
    )
    .unwrap();
    d.holes
        .iter()
        .map(|h| (h.camera.reaching_point_pole, h.width_m))
        .collect()
}

/// The cloud as a PCD reads it back (no intrinsics, like a PointCloud2).
fn via_pcd(cloud: &PointCloud) -> PointCloud {
    parse_pcd(&write_pcd(cloud, PcdEncoding::Binary), usize::MAX).unwrap()
}

fn same_points(a: &PointCloud, b: &PointCloud) {
    assert_eq!((a.width, a.height), (b.width, b.height));
    for (i, (p, q)) in a.points.iter().zip(&b.points).enumerate() {
        let same = p
            .iter()
            .zip(q)
            .all(|(x, y)| x.to_bits() == y.to_bits() || (x.is_nan() && y.is_nan()));
        assert!(same, "point {i}: {p:?} against {q:?}");
    }
}

fn depth_image(cloud: &PointCloud, encoding: &str, big_endian: bool) -> Image {
    let bpp = if encoding == "32FC1" { 4 } else { 2 };
    // Rows padded by 8 bytes, as some drivers align them.
    let step = cloud.width * bpp + 8;
    let mut data = vec![0u8; step * cloud.height];
    for (i, p) in cloud.points.iter().enumerate() {
        let at = (i / cloud.width) * step + (i % cloud.width) * bpp;
        let bytes: Vec<u8> = match (bpp, big_endian) {
            (4, false) => p[2].to_le_bytes().to_vec(),
            (4, true) => p[2].to_be_bytes().to_vec(),
            (_, be) => {
                let mm = if p[2].is_finite() {
                    (p[2] * 1000.0).round() as u16
                } else {
                    0
                };
                if be {
                    mm.to_be_bytes().to_vec()
                } else {
                    mm.to_le_bytes().to_vec()
                }
            }
        };
        data[at..at + bpp].copy_from_slice(&bytes);
    }
    Image {
        height: cloud.height as u32,
        width: cloud.width as u32,
        encoding: encoding.into(),
        is_bigendian: big_endian,
        step: step as u32,
        data,
    }
}

#[test]
fn a_kinect_pointcloud2_either_endian_gives_the_holes_of_the_pcd_of_its_points() {
    let (cloud, camera) = demo();
    let pcd = via_pcd(&cloud);
    let want = holes(&pcd, &camera);
    assert!(want.len() >= 2, "the demo scene has two holes: {want:?}");
    for big_endian in [false, true] {
        let msg = kinect_layout(&cloud, big_endian);
        assert_eq!((msg.point_step, msg.fields.len()), (32, 4));
        let got = msg.to_cloud(None, usize::MAX).unwrap();
        same_points(&got, &pcd);
        assert_eq!(holes(&got, &camera), want, "big-endian {big_endian}");
    }
}

#[test]
fn depth_images_give_the_holes_of_the_cloud_they_were_taken_from() {
    let (cloud, camera) = demo();
    let want = holes(&cloud, &camera);
    for (encoding, big_endian, tol_m) in [
        ("32FC1", false, 1e-4),
        ("32FC1", true, 1e-4),
        ("16UC1", false, 4e-3),
    ] {
        let img = depth_image(&cloud, encoding, big_endian);
        let got = holes(&img.to_cloud(KINECT, usize::MAX).unwrap(), &camera);
        assert_eq!(
            got.len(),
            want.len(),
            "{encoding}: {got:?} against {want:?}"
        );
        for ((c, w), (c0, w0)) in got.iter().zip(&want) {
            let d =
                ((c[0] - c0[0]).powi(2) + (c[1] - c0[1]).powi(2) + (c[2] - c0[2]).powi(2)).sqrt();
            assert!(
                d < tol_m && (w - w0).abs() < tol_m,
                "{encoding}: {d} m, {w} against {w0}"
            );
        }
    }
}

/// A PointCloud2 of two points, x y z FLOAT32 at 0 4 8, point_step 16.
fn tiny() -> PointCloud2 {
    let cloud = PointCloud::unorganized(vec![[0.0, 0.0, 1.0], [0.1, 0.0, 1.0]]);
    let mut m = kinect_layout(&cloud, false);
    m.fields.truncate(3);
    m.point_step = 16;
    m.row_step = 32;
    m.data = m
        .data
        .chunks_exact(32)
        .flat_map(|c| c[..16].to_vec())
        .collect();
    m
}

/// A change that breaks one field of a message.
type Breaker = Box<dyn Fn(&mut PointCloud2)>;

#[test]
fn each_layout_error_names_its_field() {
    assert!(tiny().to_cloud(None, usize::MAX).is_ok());
    let cases: Vec<(&str, Breaker)> = vec![
        ("fields", Box::new(|m| m.fields[2].name = "depth".into())),
        ("fields[2].offset", Box::new(|m| m.fields[2].offset = 14)),
        (
            "fields[0].datatype",
            Box::new(|m| m.fields[0].datatype = datatype::UINT16),
        ),
        ("fields[1].count", Box::new(|m| m.fields[1].count = 0)),
        ("row_step", Box::new(|m| m.row_step = 31)),
        ("data", Box::new(|m| m.data.pop().map(|_| ()).unwrap_or(()))),
        ("point_step", Box::new(|m| m.point_step = 0)),
        ("width", Box::new(|m| m.width = 0)),
    ];
    for (field, break_it) in cases {
        let mut m = tiny();
        break_it(&mut m);
        let e = m.to_cloud(None, usize::MAX).unwrap_err();
        assert_eq!(e.field, field, "{e}");
    }
    let (cloud, _) = demo();
    let img = depth_image(&cloud, "16UC1", false);
    let mut rgb = img.clone();
    rgb.encoding = "rgb8".into();
    assert_eq!(
        rgb.to_cloud(KINECT, usize::MAX).unwrap_err().field,
        "encoding"
    );
    let mut short = img.clone();
    short.step = 100;
    assert_eq!(
        short.to_cloud(KINECT, usize::MAX).unwrap_err().field,
        "step"
    );
    let mut cut = img.clone();
    cut.data.truncate(1000);
    assert_eq!(cut.to_cloud(KINECT, usize::MAX).unwrap_err().field, "data");
    assert_eq!(
        ros::intrinsics_from_k(&[0.0; 9], "k").unwrap_err().field,
        "k"
    );
}

#[test]
fn ros1_files_read_like_the_cloud() {
    let (cloud, _) = demo();
    let dir = std::env::temp_dir().join(format!("holeplan-ros-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let pc2 = dir.join("cloud.pc2");
    std::fs::write(&pc2, kinect_layout(&cloud, true).to_ros1()).unwrap();
    same_points(
        &read_cloud(&pc2, None, usize::MAX).unwrap(),
        &via_pcd(&cloud),
    );
    let img = dir.join("depth.rosimg");
    let depth = depth_image(&cloud, "32FC1", false);
    std::fs::write(&img, depth.to_ros1()).unwrap();
    let read = read_cloud(&img, Some(KINECT), usize::MAX).unwrap();
    same_points(&read, &depth.to_cloud(KINECT, usize::MAX).unwrap());
    // Without intrinsics a depth image is refused, and a truncated message names what ran out.
    assert!(read_cloud(&img, None, usize::MAX).is_err());
    let bytes = kinect_layout(&cloud, false).to_ros1();
    let e = PointCloud2::from_ros1(&bytes[..bytes.len() / 2]).unwrap_err();
    assert_eq!(e.field, "data", "{e}");
    std::fs::remove_dir_all(&dir).ok();
}

fn ros_cloud_msg(m: &PointCloud2) -> proto::SensorInput {
    proto::SensorInput {
        input: Some(proto::sensor_input::Input::RosCloud(
            proto::RosPointCloud2 {
                height: m.height,
                width: m.width,
                fields: m
                    .fields
                    .iter()
                    .map(|f| proto::PointField {
                        name: f.name.clone(),
                        offset: f.offset,
                        datatype: f.datatype as u32,
                        count: f.count,
                    })
                    .collect(),
                is_bigendian: m.is_bigendian,
                point_step: m.point_step,
                row_step: m.row_step,
                data: m.data.clone(),
                is_dense: m.is_dense,
                intrinsics: None,
            },
        )),
    }
}

#[tokio::test]
async fn the_service_takes_ros_messages_and_names_their_layout_errors() {
    let r = holeplan::service::start(crate::service::config())
        .await
        .unwrap();
    let mut c = crate::service::client(&r).await;
    let (cloud, camera) = demo();
    let req = |sensor| proto::DetectRequest {
        sensor: Some(sensor),
        base_from_camera: Some(holeplan::service::client::pose_msg(&camera)),
        options: None,
    };
    let plain = c
        .detect_holes(req(holeplan::service::client::sensor_from_cloud(&via_pcd(
            &cloud,
        ))))
        .await
        .unwrap()
        .into_inner();
    let from_ros = c
        .detect_holes(req(ros_cloud_msg(&kinect_layout(&cloud, false))))
        .await
        .unwrap()
        .into_inner();
    assert!(plain.holes.len() >= 2);
    assert_eq!(from_ros.holes, plain.holes);

    let mut bad = tiny();
    bad.fields[2].offset = 14;
    let depth = depth_image(&cloud, "16UC1", false);
    let ros_depth = |encoding: &str, k: Vec<f64>| proto::SensorInput {
        input: Some(proto::sensor_input::Input::RosDepth(proto::RosDepthImage {
            height: depth.height,
            width: depth.width,
            encoding: encoding.into(),
            is_bigendian: false,
            step: depth.step,
            data: depth.data.clone(),
            camera_info_k: k,
        })),
    };
    let k = vec![525.0, 0.0, 319.5, 0.0, 525.0, 239.5, 0.0, 0.0, 1.0];
    let ok = c
        .detect_holes(req(ros_depth("16UC1", k.clone())))
        .await
        .unwrap()
        .into_inner();
    assert_eq!(ok.holes.len(), plain.holes.len());
    for (sensor, field) in [
        (ros_cloud_msg(&bad), "sensor.ros_cloud.fields[2].offset"),
        (ros_depth("bgr8", k.clone()), "sensor.ros_depth.encoding"),
        (
            ros_depth("16UC1", vec![0.0; 9]),
            "sensor.ros_depth.camera_info_k",
        ),
    ] {
        let e = c.detect_holes(req(sensor)).await.unwrap_err();
        assert_eq!(e.code(), Code::InvalidArgument, "{field}: {e:?}");
        let v = e.get_details_bad_request().expect("a bad-request detail");
        assert_eq!(v.field_violations[0].field, field, "{e:?}");
    }
    r.shutdown.cancel();
    r.done.await.unwrap().unwrap();
}

/// A ROS 1 serialized `sensor_msgs/CameraInfo` written field by field (header, height, width,
/// distortion model, D, K, R, P, binning, ROI), as `rosbag` records it.
fn camera_info_ros1(k: &Intrinsics, w: u32, h: u32) -> Vec<u8> {
    let mut b = Vec::new();
    let u32s = |b: &mut Vec<u8>, v: u32| b.extend(v.to_le_bytes());
    let f64s = |b: &mut Vec<u8>, v: &[f64]| v.iter().for_each(|x| b.extend(x.to_le_bytes()));
    u32s(&mut b, 7); // seq
    u32s(&mut b, 1);
    u32s(&mut b, 2); // stamp
    u32s(&mut b, 6);
    b.extend(b"camera");
    u32s(&mut b, h);
    u32s(&mut b, w);
    u32s(&mut b, 9);
    b.extend(b"plumb_bob");
    u32s(&mut b, 5);
    f64s(&mut b, &[0.0; 5]);
    f64s(&mut b, &[k.fx, 0.0, k.cx, 0.0, k.fy, k.cy, 0.0, 0.0, 1.0]);
    f64s(&mut b, &[1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]);
    f64s(
        &mut b,
        &[
            k.fx, 0.0, k.cx, 0.0, 0.0, k.fy, k.cy, 0.0, 0.0, 0.0, 1.0, 0.0,
        ],
    );
    b.extend([0u8; 8 + 17]);
    b
}

#[test]
fn detect_takes_a_depth_images_intrinsics_from_a_camera_info_file() {
    let (cloud, _) = demo();
    let dir = std::env::temp_dir().join(format!("holeplan-ci-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let img = dir.join("depth.rosimg");
    std::fs::write(&img, depth_image(&cloud, "32FC1", false).to_ros1()).unwrap();
    let info = dir.join("info.caminfo");
    std::fs::write(&info, camera_info_ros1(&KINECT, 640, 480)).unwrap();
    let run = |args: &[&str]| {
        let out = std::process::Command::new(env!("CARGO_BIN_EXE_holeplan"))
            .arg("detect")
            .arg(&img)
            .args(args)
            .output()
            .unwrap();
        (
            out.status.success(),
            out.stdout,
            String::from_utf8_lossy(&out.stderr).to_string(),
        )
    };
    let k = format!("{},{},{},{}", KINECT.fx, KINECT.fy, KINECT.cx, KINECT.cy);
    let (ok_k, by_k, _) = run(&["--intrinsics", &k]);
    let (ok_info, by_info, err) = run(&["--camera-info", info.to_str().unwrap()]);
    assert!(ok_k && ok_info, "{err}");
    let holes = |out: &[u8]| {
        let v: serde_json::Value = serde_json::from_slice(out).unwrap();
        v["holes"].clone()
    };
    assert_eq!(holes(&by_k), holes(&by_info));
    assert!(!holes(&by_k).as_array().unwrap().is_empty());
    // An uncalibrated camera (K all zeros) is named.
    std::fs::write(
        &info,
        camera_info_ros1(
            &Intrinsics {
                fx: 0.0,
                fy: 0.0,
                cx: 0.0,
                cy: 0.0,
            },
            640,
            480,
        ),
    )
    .unwrap();
    let (ok, _, err) = run(&["--camera-info", info.to_str().unwrap()]);
    assert!(!ok && err.contains("K"), "{err}");
    std::fs::remove_dir_all(&dir).ok();
}
