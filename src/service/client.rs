//! The reference client (`holeplan client detect|plan`): reads a cloud file, sends it, and
//! prints the response or each streamed event as one JSON line.

use std::path::Path;

use crate::service::proto;
use crate::service::proto::insertion_planner_client::InsertionPlannerClient;

/// The cloud file as a wire sensor input (organized clouds keep their grid).
///
/// # Errors
/// The file cannot be read.
pub fn sensor_from_file(
    path: &Path,
    intrinsics: Option<crate::perception::cloud::Intrinsics>,
) -> Result<proto::SensorInput, crate::perception::error::CloudError> {
    let cloud = crate::perception::io::read_cloud(path, intrinsics, usize::MAX)?;
    Ok(sensor_from_cloud(&cloud))
}

/// A cloud as a wire sensor input.
pub fn sensor_from_cloud(cloud: &crate::perception::cloud::PointCloud) -> proto::SensorInput {
    let mut bytes = Vec::with_capacity(cloud.points.len() * 12);
    for p in &cloud.points {
        for v in p {
            bytes.extend_from_slice(&v.to_le_bytes());
        }
    }
    proto::SensorInput {
        input: Some(proto::sensor_input::Input::Cloud(proto::PointCloud {
            width: cloud.width as u32,
            height: cloud.height as u32,
            xyz_f32_le: bytes,
            intrinsics: cloud.intrinsics.map(|k| proto::Intrinsics {
                fx: k.fx,
                fy: k.fy,
                cx: k.cx,
                cy: k.cy,
            }),
        })),
    }
}

/// A pose message.
pub fn pose_msg(p: &crate::geometry::Iso3) -> proto::Pose {
    let q = p.rotation.quaternion();
    proto::Pose {
        x: p.translation.x,
        y: p.translation.y,
        z: p.translation.z,
        qx: q.i,
        qy: q.j,
        qz: q.k,
        qw: q.w,
    }
}

/// A PlanInsertion request for the embedded robot in `state`, seen by a camera at
/// `base_from_camera`, with default detection and planning options.
pub fn plan_request(
    sensor: proto::SensorInput,
    state: &crate::planning::state::RobotState,
    base_from_camera: &crate::geometry::Iso3,
) -> proto::PlanRequest {
    proto::PlanRequest {
        sensor: Some(sensor),
        robot: Some(proto::RobotState {
            joint_names: state.names.clone(),
            positions: state.positions.clone(),
            base_from_camera: Some(pose_msg(base_from_camera)),
            robot_id: String::new(),
            urdf: String::new(),
        }),
        detect: None,
        options: None,
    }
}

/// Connects with a message limit large enough for big clouds; `https://` URLs (or any TLS
/// material) use TLS.
///
/// # Errors
/// The server cannot be reached, or the TLS handshake fails.
pub async fn connect(
    server: &str,
    tls: Option<&crate::service::tls::ClientTls>,
) -> Result<InsertionPlannerClient<tonic::transport::Channel>, ConnectError> {
    let failed = |what: &'static str| {
        move |source| ConnectError {
            what,
            server: server.to_string(),
            source,
        }
    };
    let mut ep = tonic::transport::Endpoint::from_shared(server.to_string())
        .map_err(failed("the address of"))?;
    if tls.is_some() || server.starts_with("https://") {
        ep = ep
            .tls_config(tls.cloned().unwrap_or_default().grpc_config())
            .map_err(failed("TLS for"))?;
    }
    let ch = ep.connect().await.map_err(failed("connecting to"))?;
    Ok(InsertionPlannerClient::new(ch)
        .max_decoding_message_size(256 << 20)
        .max_encoding_message_size(256 << 20))
}

/// A server the client could not reach.
#[derive(Debug, thiserror::Error)]
#[error("{what} {server}: {source}")]
pub struct ConnectError {
    /// What failed: "the address of", "TLS for", "connecting to".
    pub what: &'static str,
    pub server: String,
    pub source: tonic::transport::Error,
}

/// A status as one JSON object (code, message, reason from the details).
pub fn status_json(s: &tonic::Status) -> serde_json::Value {
    use tonic_types::StatusExt;
    let reason = s
        .get_details_error_info()
        .map(|i| i.reason)
        .unwrap_or_default();
    serde_json::json!({
        "error": {"code": format!("{:?}", s.code()), "message": s.message(), "reason": reason}
    })
}
