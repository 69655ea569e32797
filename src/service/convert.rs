//! Conversions between the wire messages and the library's types, with every check a request
//! needs: sizes against the limits, byte lengths, intrinsics, quaternions, joint names and
//! values, option ranges. Each failure names the field.

use crate::geometry::{Iso3, Real, pose_from_xyz_quat};
use crate::perception::cloud::{Intrinsics, PointCloud};
use crate::perception::detect::{DetectOptions, Detection};
use crate::perception::holes::{Candidate, Hole, HoleGeometry};
use crate::perception::io::depth_png::depth_to_cloud;
use crate::perception::io::ros;
use crate::planning::plan::{
    ArmChoice, HoleChoice, Opening, Plan, PlanOptions, PlanOutcome, ReachingPoint,
};
use crate::planning::state::RobotState;
use crate::service::error::{Reason, ServiceError, from_cloud};
use crate::service::proto;

/// Server limits that apply to every request.
#[derive(Debug, Clone, Copy)]
pub struct Limits {
    pub max_points: usize,
}

fn intrinsics(field: &str, k: &proto::Intrinsics) -> Result<Intrinsics, ServiceError> {
    let v = Intrinsics {
        fx: k.fx,
        fy: k.fy,
        cx: k.cx,
        cy: k.cy,
    };
    v.validate()
        .map_err(|e| ServiceError::invalid(field, e.to_string()))?;
    Ok(v)
}

fn dims(field: &str, w: u32, h: u32, max_points: usize) -> Result<usize, ServiceError> {
    if w == 0 || h == 0 {
        return Err(ServiceError::invalid(
            field,
            format!("width {w} x height {h}: the image is empty"),
        ));
    }
    let n = w as usize * h as usize;
    if n > max_points {
        return Err(ServiceError::invalid(
            field,
            format!("{n} points, over the max_points limit of {max_points}"),
        ));
    }
    Ok(n)
}

/// The sensor input as a cloud in the camera frame.
///
/// # Errors
/// INVALID_ARGUMENT naming the field.
pub fn sensor(s: Option<&proto::SensorInput>, limits: Limits) -> Result<PointCloud, ServiceError> {
    use proto::sensor_input::Input;
    let Some(input) = s.and_then(|s| s.input.as_ref()) else {
        return Err(ServiceError::invalid(
            "sensor",
            "missing: send a cloud, a depth image, a ROS PointCloud2 or a ROS depth Image",
        ));
    };
    let cloud = match input {
        Input::Cloud(c) => xyz_cloud(c, limits)?,
        Input::Depth(d) => depth_image(d, limits)?,
        Input::RosCloud(c) => ros_cloud(c, limits)?,
        Input::RosDepth(d) => ros_depth(d, limits)?,
    };
    cloud
        .validate(limits.max_points)
        .map_err(|e| from_cloud("sensor", &e))?;
    Ok(cloud)
}

/// Packed little-endian XYZ floats with their grid and optional intrinsics.
fn xyz_cloud(c: &proto::PointCloud, limits: Limits) -> Result<PointCloud, ServiceError> {
    let f = "sensor.cloud";
    if c.xyz_f32_le.is_empty() {
        return Err(ServiceError::invalid(f, "the cloud is empty"));
    }
    if !c.xyz_f32_le.len().is_multiple_of(12) {
        return Err(ServiceError::invalid(
            &format!("{f}.xyz_f32_le"),
            format!(
                "{} bytes is not a multiple of 12 (three little-endian f32 per point)",
                c.xyz_f32_le.len()
            ),
        ));
    }
    let n_bytes = c.xyz_f32_le.len() / 12;
    if n_bytes > limits.max_points {
        return Err(ServiceError::invalid(
            f,
            format!(
                "{n_bytes} points, over the max_points limit of {}",
                limits.max_points
            ),
        ));
    }
    let n = dims(f, c.width, c.height.max(1), limits.max_points)?;
    if n != n_bytes {
        return Err(ServiceError::invalid(
            f,
            format!(
                "width {} x height {} = {n} points, but the bytes hold {n_bytes}",
                c.width,
                c.height.max(1)
            ),
        ));
    }
    let points: Vec<[f32; 3]> = c
        .xyz_f32_le
        .chunks_exact(12)
        .map(|b| {
            let g = |i: usize| f32::from_le_bytes([b[i], b[i + 1], b[i + 2], b[i + 3]]);
            [g(0), g(4), g(8)]
        })
        .collect();
    let k = c
        .intrinsics
        .as_ref()
        .map(|k| intrinsics(&format!("{f}.intrinsics"), k))
        .transpose()?;
    Ok(PointCloud {
        points,
        width: c.width as usize,
        height: c.height.max(1) as usize,
        intrinsics: k,
    })
}

/// A u16-millimetre or f32-metre depth image, back-projected with its intrinsics.
fn depth_image(d: &proto::DepthImage, limits: Limits) -> Result<PointCloud, ServiceError> {
    let f = "sensor.depth";
    let n = dims(f, d.width, d.height, limits.max_points)?;
    let Some(k) = d.intrinsics.as_ref() else {
        return Err(ServiceError::invalid(
            &format!("{f}.intrinsics"),
            "required for a depth image",
        ));
    };
    let k = intrinsics(&format!("{f}.intrinsics"), k)?;
    use proto::depth_image::Data;
    let depth_m: Vec<f32> = match &d.data {
        Some(Data::DepthU16MmLe(b)) => {
            if b.len() != 2 * n {
                return Err(ServiceError::invalid(
                    &format!("{f}.depth_u16_mm_le"),
                    format!(
                        "{} bytes, but width {} x height {} needs {}",
                        b.len(),
                        d.width,
                        d.height,
                        2 * n
                    ),
                ));
            }
            b.chunks_exact(2)
                .map(|x| {
                    let mm = u16::from_le_bytes([x[0], x[1]]);
                    if mm == 0 { f32::NAN } else { mm as f32 * 1e-3 }
                })
                .collect()
        }
        Some(Data::DepthF32MLe(b)) => {
            if b.len() != 4 * n {
                return Err(ServiceError::invalid(
                    &format!("{f}.depth_f32_m_le"),
                    format!(
                        "{} bytes, but width {} x height {} needs {}",
                        b.len(),
                        d.width,
                        d.height,
                        4 * n
                    ),
                ));
            }
            b.chunks_exact(4)
                .map(|x| {
                    let v = f32::from_le_bytes([x[0], x[1], x[2], x[3]]);
                    if v == 0.0 { f32::NAN } else { v }
                })
                .collect()
        }
        None => {
            return Err(ServiceError::invalid(
                f,
                "no depth data: send depth_u16_mm_le or depth_f32_m_le",
            ));
        }
    };
    depth_to_cloud(&depth_m, d.width as usize, d.height as usize, k).map_err(|e| from_cloud(f, &e))
}

/// A ROS `sensor_msgs/PointCloud2` as its fields describe it.
fn ros_cloud(c: &proto::RosPointCloud2, limits: Limits) -> Result<PointCloud, ServiceError> {
    let f = "sensor.ros_cloud";
    let k = c
        .intrinsics
        .as_ref()
        .map(|k| intrinsics(&format!("{f}.intrinsics"), k))
        .transpose()?;
    let fields: Vec<ros::PointField> = c
        .fields
        .iter()
        .enumerate()
        .map(|(i, p)| {
            let datatype = u8::try_from(p.datatype).map_err(|_| {
                ServiceError::invalid(
                    &format!("{f}.fields[{i}].datatype"),
                    format!("{} is not a PointField datatype (1-8)", p.datatype),
                )
            })?;
            Ok(ros::PointField {
                name: p.name.clone(),
                offset: p.offset,
                datatype,
                count: p.count,
            })
        })
        .collect::<Result<_, ServiceError>>()?;
    let msg = ros::PointCloud2View {
        height: c.height,
        width: c.width,
        fields: &fields,
        is_bigendian: c.is_bigendian,
        point_step: c.point_step,
        row_step: c.row_step,
        data: &c.data,
    };
    msg.to_cloud(k, limits.max_points)
        .map_err(|e| ServiceError::invalid(&format!("{f}.{}", e.field), e.to_string()))
}

/// A ROS depth `sensor_msgs/Image` with its `camera_info` K.
fn ros_depth(d: &proto::RosDepthImage, limits: Limits) -> Result<PointCloud, ServiceError> {
    let f = "sensor.ros_depth";
    let k = ros::intrinsics_from_k(&d.camera_info_k, "camera_info_k")
        .map_err(|e| ServiceError::invalid(&format!("{f}.{}", e.field), e.to_string()))?;
    let img = ros::ImageView {
        height: d.height,
        width: d.width,
        encoding: &d.encoding,
        is_bigendian: d.is_bigendian,
        step: d.step,
        data: &d.data,
    };
    img.to_cloud(k, limits.max_points)
        .map_err(|e| ServiceError::invalid(&format!("{f}.{}", e.field), e.to_string()))
}

/// A pose; the quaternion must be finite and unit (within 1e-3).
///
/// # Errors
/// INVALID_ARGUMENT naming the field.
pub fn pose(field: &str, p: &proto::Pose) -> Result<Iso3, ServiceError> {
    pose_from_xyz_quat([p.x, p.y, p.z], [p.qx, p.qy, p.qz, p.qw])
        .map_err(|e| ServiceError::invalid(field, e.to_string()))
}

fn positive_or_default(field: &str, v: Real, default: Real) -> Result<Real, ServiceError> {
    if v == 0.0 {
        Ok(default)
    } else if v.is_finite() && v > 0.0 {
        Ok(v)
    } else {
        Err(ServiceError::invalid(
            field,
            format!("{v} is not a positive number (0 means the default {default})"),
        ))
    }
}

/// Detection options over the defaults.
///
/// # Errors
/// INVALID_ARGUMENT naming the option.
pub fn detect_options(
    o: Option<&proto::DetectOptions>,
    limits: Limits,
) -> Result<DetectOptions, ServiceError> {
    let mut d = DetectOptions::default();
    d.max_points.0 = limits.max_points;
    let Some(o) = o else {
        return Ok(d);
    };
    if o.max_points > 0 {
        d.max_points.0 = (o.max_points as usize).min(limits.max_points);
    }
    d.plane.threshold_m = positive_or_default(
        "options.plane_threshold_m",
        o.plane_threshold_m,
        d.plane.threshold_m,
    )?;
    d.cluster.tolerance_m = positive_or_default(
        "options.cluster_tolerance_m",
        o.cluster_tolerance_m,
        d.cluster.tolerance_m,
    )?;
    d.hole.min_width_m = positive_or_default(
        "options.min_hole_width_m",
        o.min_hole_width_m,
        d.hole.min_width_m,
    )?;
    d.hole.accept_unmeasured = o.accept_unmeasured;
    crate::perception::detect::validate_options(&d)
        .map_err(|e| crate::service::error::from_detect(&e))?;
    Ok(d)
}

/// Planning options over the defaults.
///
/// # Errors
/// INVALID_ARGUMENT naming the option.
pub fn plan_options(o: Option<&proto::PlanOptions>) -> Result<PlanOptions, ServiceError> {
    let mut p = PlanOptions::default();
    let Some(o) = o else {
        return Ok(p);
    };
    p.arm = match proto::Arm::try_from(o.arm) {
        Ok(proto::Arm::Auto) => ArmChoice::Auto,
        Ok(proto::Arm::Left) => ArmChoice::Left,
        Ok(proto::Arm::Right) => ArmChoice::Right,
        Err(_) => {
            return Err(ServiceError::invalid(
                "options.arm",
                format!("unknown value {}", o.arm),
            ));
        }
    };
    p.opening = match proto::Opening::try_from(o.opening) {
        Ok(proto::Opening::Closed) => Opening::Closed,
        Ok(proto::Opening::OneFinger) => Opening::OneFinger,
        Ok(proto::Opening::Auto) => Opening::Auto,
        Err(_) => {
            return Err(ServiceError::invalid(
                "options.opening",
                format!("unknown value {}", o.opening),
            ));
        }
    };
    p.grasp = match proto::Grasp::try_from(o.grasp) {
        Ok(proto::Grasp::Hook) => crate::planning::plan::Grasp::Hook,
        Ok(proto::Grasp::Cage) => crate::planning::plan::Grasp::Cage,
        Err(_) => {
            return Err(ServiceError::invalid(
                "options.grasp",
                format!("unknown value {}", o.grasp),
            ));
        }
    };
    p.reaching_point = match proto::ReachingPointRule::try_from(o.reaching_point) {
        Ok(proto::ReachingPointRule::ReachingPointPole) => ReachingPoint::Pole,
        Ok(proto::ReachingPointRule::ReachingPointCuboid) => ReachingPoint::Cuboid,
        Err(_) => {
            return Err(ServiceError::invalid(
                "options.reaching_point",
                format!("unknown value {}", o.reaching_point),
            ));
        }
    };
    use proto::hole_selection::Rule;
    p.hole = match o.hole.as_ref().and_then(|h| h.rule.as_ref()) {
        None | Some(Rule::Best(_)) => HoleChoice::Best,
        Some(Rule::Index(i)) => HoleChoice::Index(*i as usize),
        Some(Rule::NearestToBase(v)) => {
            if !(v.x.is_finite() && v.y.is_finite() && v.z.is_finite()) {
                return Err(ServiceError::invalid(
                    "options.hole.nearest_to_base",
                    "not finite",
                ));
            }
            HoleChoice::Nearest([v.x, v.y, v.z])
        }
    };
    if o.approach_distance_m != 0.0 {
        p.approach_distance_m = Some(positive_or_default(
            "options.approach_distance_m",
            o.approach_distance_m,
            0.0,
        )?);
    }
    p.lift_height_m =
        positive_or_default("options.lift_height_m", o.lift_height_m, p.lift_height_m)?;
    p.width_margin_m =
        positive_or_default("options.width_margin_m", o.width_margin_m, p.width_margin_m)?;
    p.insert_target_padding_m = positive_or_default(
        "options.insert_padding_m",
        o.insert_padding_m,
        p.insert_target_padding_m,
    )?;
    p.object_padding_m = positive_or_default(
        "options.object_padding_m",
        o.object_padding_m,
        p.object_padding_m,
    )?;
    for (v, name, slot) in [
        (
            o.velocity_scaling,
            "options.velocity_scaling",
            &mut p.velocity_scaling,
        ),
        (
            o.acceleration_scaling,
            "options.acceleration_scaling",
            &mut p.acceleration_scaling,
        ),
    ] {
        if v != 0.0 {
            if !(v > 0.0 && v <= 1.0) {
                return Err(ServiceError::invalid(name, format!("{v} is not in (0, 1]")));
            }
            *slot = v;
        }
    }
    if o.seed != 0 {
        p.seed = o.seed;
    }
    p.approach_time_s = positive_or_default(
        "options.approach_time_s",
        o.approach_time_s,
        p.approach_time_s,
    )?;
    if o.max_holes != 0 {
        p.max_holes = o.max_holes as usize;
    }
    crate::planning::plan::validate_options(&p)
        .map_err(|m| ServiceError::invalid("options", m.to_string()))?;
    Ok(p)
}

/// Joint names and positions: the same length, no name twice, every value finite.
///
/// # Errors
/// INVALID_ARGUMENT naming the field.
pub fn robot_state(r: &proto::RobotState) -> Result<RobotState, ServiceError> {
    if r.joint_names.len() != r.positions.len() {
        return Err(ServiceError::invalid(
            "robot.positions",
            format!(
                "{} joint names but {} positions",
                r.joint_names.len(),
                r.positions.len()
            ),
        ));
    }
    let mut seen = std::collections::HashSet::new();
    for (n, v) in r.joint_names.iter().zip(&r.positions) {
        if !seen.insert(n.as_str()) {
            return Err(ServiceError::invalid(
                "robot.joint_names",
                format!("joint {n:?} appears twice"),
            ));
        }
        if !v.is_finite() {
            return Err(ServiceError::invalid(
                "robot.positions",
                format!("joint {n:?} is {v}"),
            ));
        }
    }
    Ok(RobotState {
        names: r.joint_names.clone(),
        positions: r.positions.clone(),
    })
}

fn v3(a: [Real; 3]) -> proto::Vec3 {
    proto::Vec3 {
        x: a[0],
        y: a[1],
        z: a[2],
    }
}

fn geometry(g: &HoleGeometry) -> proto::HoleGeometry {
    proto::HoleGeometry {
        reaching_point_pole: Some(v3(g.reaching_point_pole)),
        reaching_point_cuboid: Some(v3(g.reaching_point_cuboid)),
        normal: Some(v3(g.normal)),
        long_axis: Some(v3(g.long_axis)),
        cuboid_extents_m: g.cuboid.extents_m.to_vec(),
        contour: g.contour.iter().map(|c| v3(*c)).collect(),
    }
}

/// A hole on the wire.
pub fn hole(h: &Hole) -> proto::Hole {
    proto::Hole {
        id: h.id as u32,
        cluster_id: h.cluster_id as u32,
        score: h.score,
        width_m: h.width_m,
        apparent_width_m: h.apparent_width_m,
        area_m2: h.area_m2,
        tilt_rad: h.tilt_rad,
        edge_count: h.edge_count as u32,
        normal_method: serde_json::to_value(h.normal_method)
            .ok()
            .and_then(|v| v.as_str().map(str::to_string))
            .unwrap_or_default(),
        seen_through_fraction: h.seen_through_fraction,
        rim_depth_m: h.rim_depth_m,
        camera: Some(geometry(&h.camera)),
        base: h.base.as_ref().map(geometry),
    }
}

/// A rejected loop on the wire.
pub fn candidate(c: &Candidate) -> proto::Candidate {
    proto::Candidate {
        cluster_id: c.cluster_id as u32,
        reason: c.reason.as_str().to_string(),
        detail: c.detail.clone(),
    }
}

/// Stage timings on the wire.
pub fn timings(det: &Detection) -> Vec<proto::StageTiming> {
    det.timings_ms
        .named()
        .iter()
        .map(|(k, v)| proto::StageTiming {
            stage: format!("perception.{k}"),
            ms: *v,
        })
        .collect()
}

/// A detection on the wire.
pub fn detect_response(det: &Detection, request_id: &str) -> proto::DetectResponse {
    let p = &det.plane;
    proto::DetectResponse {
        plane: Some(proto::Plane {
            normal_camera: Some(v3(p.normal)),
            offset_m: p.offset_m,
            inliers: p.inliers as u64,
            area_m2: p.area_m2,
            rms_m: p.rms_m,
        }),
        clusters: det
            .clusters
            .iter()
            .map(|c| proto::Cluster {
                id: c.id as u32,
                size: c.size as u64,
                bbox_min_camera: Some(v3(c.bbox_min_camera)),
                bbox_max_camera: Some(v3(c.bbox_max_camera)),
            })
            .collect(),
        holes: det.holes.iter().map(hole).collect(),
        candidates: det.candidates.iter().map(candidate).collect(),
        timings: timings(det),
        points: det.cloud.points as u64,
        finite_points: det.cloud.finite_points as u64,
        request_id: request_id.to_string(),
    }
}

fn pose_msg(p: &crate::geometry::PoseJson) -> proto::Pose {
    proto::Pose {
        x: p.translation_m[0],
        y: p.translation_m[1],
        z: p.translation_m[2],
        qx: p.quaternion_xyzw[0],
        qy: p.quaternion_xyzw[1],
        qz: p.quaternion_xyzw[2],
        qw: p.quaternion_xyzw[3],
    }
}

/// A plan on the wire.
pub fn trajectory(p: &Plan, chosen: bool) -> proto::Trajectory {
    proto::Trajectory {
        arm: p.arm.clone(),
        hole_id: p.hole.id as u32,
        joint_names: p.trajectory.joint_names.clone(),
        points: p
            .trajectory
            .points
            .iter()
            .map(|q| proto::JointTrajectoryPoint {
                positions: q.positions.clone(),
                velocities: q.velocities.clone(),
                accelerations: q.accelerations.clone(),
                time_from_start: Some(prost_types::Duration {
                    seconds: q.time_from_start.secs as i64,
                    nanos: q.time_from_start.nsecs,
                }),
            })
            .collect(),
        segments: p
            .segments
            .iter()
            .map(|s| proto::Segment {
                name: s.name.to_string(),
                first_point: s.first_point as u32,
                last_point: s.last_point as u32,
                tool_pose_end: Some(pose_msg(&s.tool_pose_end)),
            })
            .collect(),
        gripper: Some(proto::GripperCommand {
            arm: p.gripper.arm.clone(),
            opening_m: p.gripper.opening_m,
            position_percent: p.gripper.position_percent,
        }),
        chosen,
        duration_s: p.duration_s,
        reaching_point_base: Some(v3(p.hole.reaching_point_base)),
        normal_base: Some(v3(p.hole.normal_base)),
        insertion_clearance_m: p.insertion.min_clearance_m,
        lift_skipped: p.lift_skipped.clone().unwrap_or_default(),
        direction_base: Some(v3(p.hole.direction_base)),
        tilt_deg: p.hole.tilt_deg,
        azimuth_deg: p.hole.azimuth_deg,
        entered_from_far_side: p.hole.entered_from_far_side,
        cone_clearance_m: p.hole.clearance_m,
        rim_depth_m: p.hole.rim_depth_m,
        candidates: p.hole.search.candidates as u32,
        candidates_tried: p.hole.search.tried as u32,
        ik_solves: p.hole.search.ik_solves as u32,
        ik_free_solutions: p.hole.search.ik_free_solutions as u32,
        opening: match p.gripper.inserted {
            crate::robot::gripper::Inserted::Pair => proto::Opening::Closed,
            crate::robot::gripper::Inserted::OneFinger => proto::Opening::OneFinger,
        } as i32,
        grasp: grasp_code(p.grasp.done) as i32,
        not_caged_because: p.grasp.not_caged_because.clone().unwrap_or_default(),
        close_command: p
            .grasp
            .close_position_percent
            .map(|pc| proto::GripperCommand {
                arm: p.gripper.arm.clone(),
                opening_m: p
                    .grasp
                    .certificate
                    .as_ref()
                    .map_or(0.0, |c| c.closed_opening_m),
                position_percent: pc,
            }),
        cage: p.grasp.certificate.as_ref().map(cage_certificate),
        check: p
            .check
            .items
            .iter()
            .map(|i| proto::CheckItem {
                name: i.name.to_string(),
                passed: i.passed,
                detail: i.detail.clone(),
            })
            .collect(),
    }
}

/// The proto enum of a grasp.
fn grasp_code(g: crate::planning::plan::Grasp) -> proto::Grasp {
    match g {
        crate::planning::plan::Grasp::Hook => proto::Grasp::Hook,
        crate::planning::plan::Grasp::Cage => proto::Grasp::Cage,
    }
}

fn cage_certificate(c: &crate::planning::cage::CageCertificate) -> proto::CageCertificate {
    proto::CageCertificate {
        linking_number: c.linking_number,
        linking_raw: c.linking_raw,
        closed_opening_m: c.closed_opening_m,
        escape_gap_m: c.escape_gap_m,
        rim_thickness_m: c.rim_thickness_m,
        points_between: c.points_between as u32,
        caged: c.caged,
        pinched: c.pinched,
        escape_slide_m: c.escape_slide_m,
        verdict: c.verdict.clone(),
    }
}

/// A plan request's phase of a stage, as its progress events say.
#[derive(Debug, Clone, Copy)]
pub enum Phase {
    Started,
    Finished,
}

/// The progress event of a stage's phase, `elapsed_ms` into the job.
pub fn progress(stage: &str, phase: Phase, elapsed_ms: Real) -> proto::PlanEvent {
    let phase = match phase {
        Phase::Started => proto::progress::Phase::Started,
        Phase::Finished => proto::progress::Phase::Finished,
    };
    proto::PlanEvent {
        event: Some(proto::plan_event::Event::Progress(proto::Progress {
            stage: stage.to_string(),
            phase: phase as i32,
            elapsed_ms,
        })),
    }
}

/// The event with the detection's holes, candidates and stage timings.
pub fn holes_event(det: &Detection) -> proto::PlanEvent {
    proto::PlanEvent {
        event: Some(proto::plan_event::Event::Holes(proto::HoleEstimates {
            holes: det.holes.iter().map(hole).collect(),
            candidates: det.candidates.iter().map(candidate).collect(),
            timings: timings(det),
        })),
    }
}

/// The event with a plan's trajectory (`chosen`: the plan the summary names).
pub fn trajectory_event(p: &Plan, chosen: bool) -> proto::PlanEvent {
    proto::PlanEvent {
        event: Some(proto::plan_event::Event::Trajectory(trajectory(p, chosen))),
    }
}

/// The closing summary of a planned job: every stage's time (perception's, planning's, the
/// job's), the chosen arm and hole and why, and every attempt.
pub fn summary_event(
    det: &Detection,
    outcome: &PlanOutcome,
    plan_ms: Real,
    total_ms: Real,
    request_id: &str,
) -> proto::PlanEvent {
    let mut timings = timings(det);
    let pt = &outcome.plan.timings_ms;
    for (k, v) in [
        ("planning.goals", pt.goals_ms),
        ("planning.insertion", pt.insertion_ms),
        ("planning.approach", pt.approach_ms),
        ("planning.timing", pt.timing_ms),
        ("planning.check", pt.check_ms),
        ("planning.total", plan_ms),
        ("total", total_ms),
    ] {
        timings.push(proto::StageTiming {
            stage: k.to_string(),
            ms: v,
        });
    }
    let cert = outcome.plan.grasp.certificate.as_ref();
    let summary = proto::Summary {
        timings,
        chosen_arm: outcome.plan.arm.clone(),
        chosen_hole: outcome.plan.hole.id as u32,
        arm_reason: outcome.arm_reason.clone(),
        attempts: outcome
            .attempts
            .iter()
            .map(|a| proto::Attempt {
                hole_id: a.hole_id as u32,
                arm: a.arm.clone(),
                code: a.code.map_or(0, |c| plan_code(c) as i32),
                message: a.message.clone(),
            })
            .collect(),
        request_id: request_id.to_string(),
        grasp: grasp_code(outcome.plan.grasp.done) as i32,
        linking_number: cert.map_or(0, |c| c.linking_number),
        escape_gap_m: cert.map_or(0.0, |c| c.escape_gap_m),
        caged: cert.is_some_and(|c| c.caged),
        pinched: cert.is_some_and(|c| c.pinched),
        cage_verdict: cert.map(|c| c.verdict.clone()).unwrap_or_default(),
    };
    proto::PlanEvent {
        event: Some(proto::plan_event::Event::Summary(summary)),
    }
}

/// The proto enum of a planning failure code.
pub fn plan_code(c: crate::planning::plan::FailureCode) -> proto::FailureCode {
    use crate::planning::plan::FailureCode as F;
    use proto::FailureCode as P;
    match c {
        F::InvalidRobotState => P::InvalidRobotState,
        F::InvalidOptions => P::InvalidOptions,
        F::NoHole => P::NoHole,
        F::HoleTooNarrow => P::HoleTooNarrow,
        F::Unreachable => P::Unreachable,
        F::StartInCollision => P::StartInCollision,
        F::ApproachNotFound => P::ApproachNotFound,
        F::InsertionBlocked => P::InsertionBlocked,
        F::LiftBlocked => P::LiftBlocked,
        F::HoleTooVertical => P::HoleTooVertical,
        F::CheckFailed => P::CheckFailed,
        F::Cancelled => P::Cancelled,
    }
}

/// The proto enum of a service error's reason.
pub fn failure_code(r: Reason) -> proto::FailureCode {
    use proto::FailureCode as P;
    match r {
        Reason::InvalidInput => P::InvalidInput,
        Reason::Overloaded => P::Overloaded,
        Reason::UnknownRobot => P::UnknownRobot,
        Reason::NoPlane => P::NoPlane,
        Reason::Internal => P::InternalError,
        Reason::Cancelled => P::Cancelled,
        Reason::Plan(c) => plan_code(c),
    }
}

/// The robot's description: its arms (as given, or Baxter's `left` / `right` when its links are
/// there) with their joints.
///
/// # Errors
/// INVALID_ARGUMENT when an arm's links do not form a chain, or no arm can be found.
pub fn robot_info(
    model: &crate::robot::model::RobotModel,
    arms: &[proto::ArmSpec],
) -> Result<proto::RobotInfo, ServiceError> {
    let mut out = Vec::new();
    let specs: Vec<(String, String, String)> = if arms.is_empty() {
        ["left", "right"]
            .iter()
            .filter(|a| {
                model.link(&format!("{a}_gripper")).is_some() && model.link("base").is_some()
            })
            .map(|a| (a.to_string(), "base".to_string(), format!("{a}_gripper")))
            .collect()
    } else {
        arms.iter()
            .map(|a| (a.name.clone(), a.base_link.clone(), a.tip_link.clone()))
            .collect()
    };
    if specs.is_empty() {
        return Err(ServiceError::invalid(
            "arms",
            "this URDF has no Baxter arms (base -> left_gripper / right_gripper): name each arm (base link, tip link, tool frame, finger joints)",
        ));
    }
    for (i, (name, base, tip)) in specs.iter().enumerate() {
        let kin = crate::robot::fk::Kinematics::new(model, base, tip)
            .map_err(|e| ServiceError::invalid(&format!("arms[{i}]"), e.to_string()))?;
        out.push(proto::ArmInfo {
            name: name.clone(),
            base_link: base.clone(),
            tip_link: tip.clone(),
            joints: kin.joint_names.clone(),
        });
    }
    Ok(proto::RobotInfo {
        id: model.id.clone(),
        name: model.name.clone(),
        arms: out,
        links: model.links.len() as u32,
        joints: model.joints.len() as u32,
    })
}
