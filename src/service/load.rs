//! `holeplan bench service`: a load generator. N concurrent gRPC clients send `DetectHoles`
//! (or `PlanInsertion`) with a 640x480 depth image of the demo scene for a duration; it reports
//! throughput, p50/p99 latency and outcomes by status code, and the same work run in-process
//! (decode and detection on N threads) for the service's overhead.

use std::collections::BTreeMap;
use std::sync::Arc;
use std::time::{Duration, Instant};

use serde::Serialize;

use crate::geometry::Real;
use crate::service::client::pose_msg;
use crate::service::proto;

/// One side of the comparison.
#[derive(Debug, Clone, Serialize)]
pub struct LoadResult {
    pub what: String,
    pub clients: usize,
    pub duration_s: Real,
    pub requests: usize,
    pub throughput_per_s: Real,
    pub p50_ms: Real,
    pub p99_ms: Real,
    /// Outcomes by gRPC code name.
    pub outcomes: BTreeMap<String, usize>,
}

/// The report.
#[derive(Debug, Clone, Serialize)]
pub struct ServiceBench {
    pub method: String,
    pub input: String,
    pub service: LoadResult,
    pub in_process: Option<LoadResult>,
    /// Service p50 over in-process p50 (the overhead of the service, 1 client), or in-process
    /// throughput over service throughput (N clients).
    pub p50_ratio: Option<Real>,
    pub throughput_ratio: Option<Real>,
}

fn quantile(v: &mut [Real], q: Real) -> Real {
    if v.is_empty() {
        return Real::NAN;
    }
    v.sort_by(Real::total_cmp);
    v[((v.len() - 1) as Real * q).round() as usize]
}

/// The demo scene's depth image (u16 millimetres) and its camera pose.
pub fn demo_depth() -> (proto::SensorInput, crate::geometry::Iso3) {
    let s = crate::synth::scene::demo_scene();
    let cloud = s.render(1);
    let k = cloud
        .intrinsics
        .unwrap_or(crate::perception::cloud::Intrinsics {
            fx: 525.0,
            fy: 525.0,
            cx: 319.5,
            cy: 239.5,
        });
    let mm: Vec<u8> = cloud
        .points
        .iter()
        .flat_map(|p| {
            let v = if p[2].is_finite() {
                (p[2] * 1000.0).round().clamp(0.0, 65535.0) as u16
            } else {
                0
            };
            v.to_le_bytes()
        })
        .collect();
    (
        proto::SensorInput {
            input: Some(proto::sensor_input::Input::Depth(proto::DepthImage {
                width: cloud.width as u32,
                height: cloud.height as u32,
                data: Some(proto::depth_image::Data::DepthU16MmLe(mm)),
                intrinsics: Some(proto::Intrinsics {
                    fx: k.fx,
                    fy: k.fy,
                    cx: k.cx,
                    cy: k.cy,
                }),
            })),
        },
        s.camera(),
    )
}

/// Runs `clients` concurrent clients against `server` for `duration`.
///
/// # Errors
/// The server cannot be reached.
pub async fn run_load(
    server: &str,
    clients: usize,
    duration: Duration,
    plan: bool,
    timeout: Option<Duration>,
) -> Result<LoadResult, String> {
    let (sensor, camera) = demo_depth();
    let base = crate::service::client::connect(server).await?;
    let end = Instant::now() + duration;
    let mut tasks = Vec::new();
    for _ in 0..clients {
        let mut c = base.clone();
        let sensor = sensor.clone();
        tasks.push(tokio::spawn(async move {
            let mut lat = Vec::new();
            let mut outcomes: BTreeMap<String, usize> = BTreeMap::new();
            while Instant::now() < end {
                let t = Instant::now();
                let code = if plan {
                    let st = crate::planning::state::RobotState::baxter_untucked();
                    let mut req = tonic::Request::new(proto::PlanRequest {
                        sensor: Some(sensor.clone()),
                        robot: Some(proto::RobotState {
                            joint_names: st.names,
                            positions: st.positions,
                            base_from_camera: Some(pose_msg(&camera)),
                            robot_id: String::new(),
                            urdf: String::new(),
                        }),
                        detect: None,
                        options: None,
                    });
                    if let Some(d) = timeout {
                        req.set_timeout(d);
                    }
                    match c.plan_insertion(req).await {
                        Ok(s) => {
                            let mut s = s.into_inner();
                            loop {
                                match s.message().await {
                                    Ok(Some(_)) => continue,
                                    Ok(None) => break "Ok".to_string(),
                                    Err(e) => break format!("{:?}", e.code()),
                                }
                            }
                        }
                        Err(e) => format!("{:?}", e.code()),
                    }
                } else {
                    let mut req = tonic::Request::new(proto::DetectRequest {
                        sensor: Some(sensor.clone()),
                        base_from_camera: Some(pose_msg(&camera)),
                        options: None,
                    });
                    if let Some(d) = timeout {
                        req.set_timeout(d);
                    }
                    match c.detect_holes(req).await {
                        Ok(_) => "Ok".to_string(),
                        Err(e) => format!("{:?}", e.code()),
                    }
                };
                lat.push(t.elapsed().as_secs_f64() * 1e3);
                *outcomes.entry(code).or_default() += 1;
            }
            (lat, outcomes)
        }));
    }
    let t0 = Instant::now();
    let mut lat = Vec::new();
    let mut outcomes: BTreeMap<String, usize> = BTreeMap::new();
    for t in tasks {
        let (l, o) = t.await.map_err(|e| e.to_string())?;
        lat.extend(l);
        for (k, v) in o {
            *outcomes.entry(k).or_default() += v;
        }
    }
    let secs = t0.elapsed().as_secs_f64().max(duration.as_secs_f64());
    let n = lat.len();
    let ok = outcomes.get("Ok").copied().unwrap_or(0);
    Ok(LoadResult {
        what: format!(
            "{} over gRPC",
            if plan { "PlanInsertion" } else { "DetectHoles" }
        ),
        clients,
        duration_s: secs,
        requests: n,
        throughput_per_s: ok as Real / secs,
        p50_ms: quantile(&mut lat, 0.5),
        p99_ms: quantile(&mut lat, 0.99),
        outcomes,
    })
}

/// The same detection work in-process on `threads` threads (decode the depth image, detect).
pub fn run_in_process(threads: usize, duration: Duration) -> LoadResult {
    let (sensor, camera) = demo_depth();
    let sensor = Arc::new(sensor);
    let end = Instant::now() + duration;
    let t0 = Instant::now();
    let handles: Vec<_> = (0..threads)
        .map(|_| {
            let sensor = sensor.clone();
            std::thread::spawn(move || {
                let mut lat = Vec::new();
                let limits = crate::service::convert::Limits {
                    max_points: 4_000_000,
                };
                while Instant::now() < end {
                    let t = Instant::now();
                    if let Ok(c) = crate::service::convert::sensor(Some(&sensor), limits) {
                        let _ = crate::perception::detect::detect(
                            &c,
                            &crate::perception::detect::DetectOptions::default(),
                            &crate::perception::detect::Viewpoint::from_camera(camera),
                        );
                    }
                    lat.push(t.elapsed().as_secs_f64() * 1e3);
                }
                lat
            })
        })
        .collect();
    let mut lat: Vec<Real> = handles
        .into_iter()
        .flat_map(|h| h.join().unwrap_or_default())
        .collect();
    let secs = t0.elapsed().as_secs_f64();
    let n = lat.len();
    LoadResult {
        what: "decode + detect in-process".into(),
        clients: threads,
        duration_s: secs,
        requests: n,
        throughput_per_s: n as Real / secs,
        p50_ms: quantile(&mut lat, 0.5),
        p99_ms: quantile(&mut lat, 0.99),
        outcomes: BTreeMap::from([("Ok".to_string(), n)]),
    }
}
