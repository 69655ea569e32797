//! Entry points of the fuzz targets (`fuzz/`, cargo-fuzz) and of the regression test that
//! replays their corpora and crash inputs (`tests/it/fuzz_corpus.rs`): each feeds arbitrary
//! bytes to one parser or decoder and must return, never panic. Each returns the errors its
//! steps named (empty when everything read), so that a saved crash input can be held to the
//! error it must now give.

use crate::perception::io::{depth_png, pcd, ply};
use crate::service::proto;

/// Point limit of the harnesses (small, so that a header cannot make them allocate much).
const MAX_POINTS: usize = 1 << 20;

/// The errors a harness's steps named, in order.
pub type Errors = Vec<String>;

fn note<T, E: std::fmt::Display>(errors: &mut Errors, r: Result<T, E>) -> Option<T> {
    r.map_err(|e| errors.push(e.to_string())).ok()
}

/// PCD (every DATA kind) through the reader and, when it reads, the validation.
pub fn pcd(data: &[u8]) -> Errors {
    let mut e = Errors::new();
    if let Some(c) = note(&mut e, pcd::parse_pcd(data, MAX_POINTS)) {
        note(&mut e, c.validate(MAX_POINTS));
    }
    e
}

/// PLY (ascii and binary_little_endian), vertices and faces.
pub fn ply(data: &[u8]) -> Errors {
    let mut e = Errors::new();
    note(&mut e, ply::parse_ply(data, MAX_POINTS, true));
    note(&mut e, ply::parse_ply_cloud(data, MAX_POINTS));
    e
}

/// A 16-bit depth PNG with fixed intrinsics.
pub fn depth_png(data: &[u8]) -> Errors {
    let k = crate::perception::cloud::Intrinsics {
        fx: 525.0,
        fy: 525.0,
        cx: 319.5,
        cy: 239.5,
    };
    let mut e = Errors::new();
    note(&mut e, depth_png::parse_depth_png(data, k, MAX_POINTS));
    e
}

/// A URDF (as text when it is UTF-8) into a robot model, and its description.
pub fn urdf(data: &[u8]) -> Errors {
    let mut e = Errors::new();
    if let Some(text) = note(&mut e, std::str::from_utf8(data))
        && let Some(m) = note(
            &mut e,
            crate::robot::urdf::model_from_urdf(text, &crate::robot::urdf::MeshSource::default()),
        )
    {
        note(
            &mut e,
            crate::service::convert::robot_info(&m, &[]).map_err(|x| x.message),
        );
    }
    e
}

/// Protobuf bytes decoded as each request type, then into domain types with every check.
pub fn proto_request(data: &[u8]) -> Errors {
    use prost::Message;
    let mut e = Errors::new();
    let limits = crate::service::convert::Limits {
        max_points: MAX_POINTS,
    };
    use crate::service::convert;
    let msg = |x: crate::service::error::ServiceError| x.message;
    if let Some(r) = note(&mut e, proto::PlanRequest::decode(data)) {
        note(
            &mut e,
            convert::sensor(r.sensor.as_ref(), limits).map_err(msg),
        );
        note(
            &mut e,
            convert::detect_options(r.detect.as_ref(), limits).map_err(msg),
        );
        note(
            &mut e,
            convert::plan_options(r.options.as_ref()).map_err(msg),
        );
        if let Some(robot) = &r.robot {
            note(&mut e, convert::robot_state(robot).map_err(msg));
            if let Some(p) = &robot.base_from_camera {
                note(&mut e, convert::pose("base_from_camera", p).map_err(msg));
            }
        }
    }
    if let Some(r) = note(&mut e, proto::DetectRequest::decode(data)) {
        note(
            &mut e,
            convert::sensor(r.sensor.as_ref(), limits).map_err(msg),
        );
        note(
            &mut e,
            convert::detect_options(r.options.as_ref(), limits).map_err(msg),
        );
    }
    if let Some(r) = note(&mut e, proto::RegisterRobotRequest::decode(data)) {
        e.extend(urdf(r.urdf.as_bytes()));
    }
    e
}
