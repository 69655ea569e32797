//! Entry points of the fuzz targets (`fuzz/`, cargo-fuzz) and of the regression test that
//! replays their corpora and crash inputs (`tests/it/fuzz_corpus.rs`): each feeds arbitrary
//! bytes to one parser or decoder and must return (a result or a named error), never panic.

use crate::perception::io::{depth_png, pcd, ply};
use crate::service::proto;

/// Point limit of the harnesses (small, so that a header cannot make them allocate much).
const MAX_POINTS: usize = 1 << 20;

/// PCD (every DATA kind) through the reader and, when it reads, the validation.
pub fn pcd(data: &[u8]) {
    if let Ok(c) = pcd::parse_pcd(data, MAX_POINTS) {
        let _ = c.validate(MAX_POINTS);
    }
}

/// PLY (ascii and binary_little_endian), vertices and faces.
pub fn ply(data: &[u8]) {
    let _ = ply::parse_ply(data, MAX_POINTS, true);
    let _ = ply::parse_ply_cloud(data, MAX_POINTS);
}

/// A 16-bit depth PNG with fixed intrinsics.
pub fn depth_png(data: &[u8]) {
    let k = crate::perception::cloud::Intrinsics {
        fx: 525.0,
        fy: 525.0,
        cx: 319.5,
        cy: 239.5,
    };
    let _ = depth_png::parse_depth_png(data, k, MAX_POINTS);
}

/// A URDF (as text when it is UTF-8) into a robot model, and its description.
pub fn urdf(data: &[u8]) {
    if let Ok(text) = std::str::from_utf8(data)
        && let Ok(m) =
            crate::robot::urdf::model_from_urdf(text, &crate::robot::urdf::MeshSource::default())
    {
        let _ = crate::service::state::robot_info(&m, &[]);
    }
}

/// Protobuf bytes decoded as each request type, then into domain types with every check.
pub fn proto_request(data: &[u8]) {
    use prost::Message;
    let limits = crate::service::convert::Limits {
        max_points: MAX_POINTS,
    };
    if let Ok(r) = proto::PlanRequest::decode(data) {
        let _ = crate::service::convert::sensor(r.sensor.as_ref(), limits);
        let _ = crate::service::convert::detect_options(r.detect.as_ref(), limits);
        let _ = crate::service::convert::plan_options(r.options.as_ref());
        if let Some(robot) = &r.robot {
            let _ = crate::service::convert::robot_state(robot);
            if let Some(p) = &robot.base_from_camera {
                let _ = crate::service::convert::pose("base_from_camera", p);
            }
        }
    }
    if let Ok(r) = proto::DetectRequest::decode(data) {
        let _ = crate::service::convert::sensor(r.sensor.as_ref(), limits);
        let _ = crate::service::convert::detect_options(r.options.as_ref(), limits);
    }
    if let Ok(r) = proto::RegisterRobotRequest::decode(data) {
        urdf(r.urdf.as_bytes());
    }
}
