//! The service over real TCP on port 0: detect and plan on fixtures (a cloud and a depth
//! image), the streaming order, every bad input answered with its code while the server keeps
//! serving, a full queue, a deadline, cancellation freeing the worker, an injected worker panic,
//! and a graceful shutdown that finishes the running job.

use std::sync::atomic::Ordering;
use std::time::Duration;

use holeplan::service::client::{pose_msg, sensor_from_cloud};
use holeplan::service::config::ServeConfig;
use holeplan::service::proto;
use holeplan::service::proto::insertion_planner_client::InsertionPlannerClient;
use holeplan::service::{Running, start};
use tonic::Code;
use tonic_types::StatusExt;

pub(crate) fn config() -> ServeConfig {
    ServeConfig {
        grpc_addr: "127.0.0.1:0".into(),
        http_addr: "127.0.0.1:0".into(),
        workers: 2,
        queue_capacity: 4,
        max_points: 1_000_000,
        max_message_bytes: 16 << 20,
        ..Default::default()
    }
}

/// A server with these workers and queue, its state, and a client.
async fn start_small(
    workers: usize,
    queue_capacity: usize,
) -> (
    Running,
    std::sync::Arc<holeplan::service::state::AppState>,
    InsertionPlannerClient<tonic::transport::Channel>,
) {
    let r = start(ServeConfig {
        workers,
        queue_capacity,
        ..config()
    })
    .await
    .unwrap();
    let st = r.state.clone();
    let c = client(&r).await;
    (r, st, c)
}

/// Slows every job by `ms` at each stage boundary (less when it is cancelled meanwhile); 0 stops
/// slowing them.
fn slow_stages(st: &holeplan::service::state::AppState, ms: u64) {
    if ms == 0 {
        st.set_stage_hook(None);
        return;
    }
    st.set_stage_hook(Some(std::sync::Arc::new(
        move |stage: &str, ctx: &holeplan::service::state::JobCtx| {
            if stage == "start" {
                return;
            }
            let end = std::time::Instant::now() + Duration::from_millis(ms);
            while std::time::Instant::now() < end && !ctx.cancel.load(Ordering::Relaxed) {
                std::thread::sleep(Duration::from_millis(2));
            }
        },
    )));
}

/// Makes the next job panic as its worker takes it.
fn panic_next_job(st: &holeplan::service::state::AppState) {
    let armed = std::sync::atomic::AtomicBool::new(true);
    st.set_stage_hook(Some(std::sync::Arc::new(
        move |stage: &str, _: &holeplan::service::state::JobCtx| {
            if stage == "start" && armed.swap(false, Ordering::SeqCst) {
                panic!("injected worker panic (test)");
            }
        },
    )));
}

/// Graceful shutdown; the server must exit cleanly.
async fn stop(r: Running) {
    r.shutdown.cancel();
    r.done.await.unwrap().unwrap();
}

pub(crate) async fn client(r: &Running) -> InsertionPlannerClient<tonic::transport::Channel> {
    InsertionPlannerClient::connect(format!("http://{}", r.grpc_addr))
        .await
        .unwrap()
        .max_decoding_message_size(64 << 20)
        .max_encoding_message_size(64 << 20)
}

fn scan(name: &str) -> holeplan::PointCloud {
    let p = format!("{}/data/scans/{name}", env!("CARGO_MANIFEST_DIR"));
    holeplan::perception::io::read_cloud(std::path::Path::new(&p), None, usize::MAX).unwrap()
}

fn cloud_bytes(points: &[[f32; 3]]) -> Vec<u8> {
    points
        .iter()
        .flat_map(|p| p.iter().flat_map(|v| v.to_le_bytes()))
        .collect()
}

fn raw_cloud(width: u32, height: u32, points: &[[f32; 3]]) -> proto::SensorInput {
    proto::SensorInput {
        input: Some(proto::sensor_input::Input::Cloud(proto::PointCloud {
            width,
            height,
            xyz_f32_le: cloud_bytes(points),
            intrinsics: None,
        })),
    }
}

fn detect_req(sensor: proto::SensorInput) -> proto::DetectRequest {
    proto::DetectRequest {
        sensor: Some(sensor),
        base_from_camera: None,
        options: None,
    }
}

fn reason(s: &tonic::Status) -> String {
    s.get_details_error_info()
        .map(|i| i.reason)
        .unwrap_or_default()
}

/// The demo scene as a 640x480 cloud and the default camera pose.
fn demo() -> (holeplan::PointCloud, holeplan::geometry::Iso3) {
    let s = holeplan::synth::scene::demo_scene();
    (s.render(1), s.camera())
}

fn plan_req(cloud: &holeplan::PointCloud, camera: &holeplan::geometry::Iso3) -> proto::PlanRequest {
    holeplan::service::client::plan_request(
        sensor_from_cloud(cloud),
        &holeplan::planning::state::RobotState::baxter_untucked(),
        camera,
    )
}

async fn still_serves(c: &mut InsertionPlannerClient<tonic::transport::Channel>) {
    let r = c
        .detect_holes(detect_req(sensor_from_cloud(&scan(
            "pcl_table_scene_mug_stereo_textured.pcd",
        ))))
        .await
        .unwrap()
        .into_inner();
    assert!(!r.holes.is_empty());
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn detect_plan_stream_and_bad_inputs() {
    let r = start(config()).await.unwrap();
    let mut c = client(&r).await;

    // A real scan as a cloud.
    let resp = c
        .detect_holes(detect_req(sensor_from_cloud(&scan("mosd_test64.pcd"))))
        .await
        .unwrap();
    assert!(resp.metadata().get("x-request-id").is_some());
    let d = resp.into_inner();
    assert!(!d.holes.is_empty() && d.points == 307_200);

    // The demo scene as a u16 depth image (what a Kinect driver gives).
    let (cloud, camera) = demo();
    let (depth, _) = holeplan::service::load::demo_depth();
    let d = c
        .detect_holes(proto::DetectRequest {
            sensor: Some(depth.clone()),
            base_from_camera: Some(pose_msg(&camera)),
            options: None,
        })
        .await
        .unwrap()
        .into_inner();
    assert!(d.holes.len() >= 2, "{}", d.holes.len());
    assert!(d.holes[0].base.is_some());

    // The streamed plan, in order.
    let mut s = c
        .plan_insertion(plan_req(&cloud, &camera))
        .await
        .unwrap()
        .into_inner();
    let mut kinds = Vec::new();
    while let Some(ev) = s.message().await.unwrap() {
        use proto::plan_event::Event;
        kinds.push(match ev.event.unwrap() {
            Event::Progress(p) => format!("{}:{}", p.stage, p.phase),
            Event::Holes(h) => {
                assert!(!h.holes.is_empty());
                "holes".into()
            }
            Event::Trajectory(t) => {
                assert_eq!(t.joint_names.len(), 7);
                assert!(t.check.iter().all(|c| c.passed));
                if t.chosen {
                    "trajectory".into()
                } else {
                    "alternative".into()
                }
            }
            Event::Summary(_) => "summary".into(),
        });
    }
    kinds.retain(|k| k != "alternative");
    assert_eq!(
        kinds,
        [
            "queue:1",
            "perception:0",
            "perception:1",
            "holes",
            "planning:0",
            "planning:1",
            "trajectory",
            "summary"
        ]
    );

    // Bad inputs: each answers its code and names the field; the server goes on.
    let nan = [f32::NAN; 3];
    let cases: Vec<(&str, proto::DetectRequest, Code)> = vec![
        (
            "empty",
            detect_req(raw_cloud(0, 0, &[])),
            Code::InvalidArgument,
        ),
        (
            "not a multiple of 12",
            detect_req(proto::SensorInput {
                input: Some(proto::sensor_input::Input::Cloud(proto::PointCloud {
                    width: 1,
                    height: 1,
                    xyz_f32_le: vec![0; 13],
                    intrinsics: None,
                })),
            }),
            Code::InvalidArgument,
        ),
        (
            "width x height",
            detect_req(raw_cloud(3, 2, &[[0.0, 0.0, 1.0]; 5])),
            Code::InvalidArgument,
        ),
        (
            "all NaN",
            detect_req(raw_cloud(4, 1, &[nan; 4])),
            Code::InvalidArgument,
        ),
        (
            "infinite",
            detect_req(raw_cloud(
                2,
                1,
                &[[0.0, 0.0, 1.0], [f32::INFINITY, 0.0, 1.0]],
            )),
            Code::InvalidArgument,
        ),
        (
            "over the point limit",
            detect_req(raw_cloud(1001, 1000, &vec![[0.0, 0.0, 1.0]; 1_001_000])),
            Code::InvalidArgument,
        ),
        (
            "depth of the wrong size",
            detect_req(proto::SensorInput {
                input: Some(proto::sensor_input::Input::Depth(proto::DepthImage {
                    width: 640,
                    height: 480,
                    data: Some(proto::depth_image::Data::DepthU16MmLe(vec![0; 100])),
                    intrinsics: Some(proto::Intrinsics {
                        fx: 525.0,
                        fy: 525.0,
                        cx: 319.5,
                        cy: 239.5,
                    }),
                })),
            }),
            Code::InvalidArgument,
        ),
        (
            "zero intrinsics",
            detect_req(proto::SensorInput {
                input: Some(proto::sensor_input::Input::Depth(proto::DepthImage {
                    width: 2,
                    height: 1,
                    data: Some(proto::depth_image::Data::DepthU16MmLe(vec![0; 4])),
                    intrinsics: Some(proto::Intrinsics {
                        fx: 0.0,
                        fy: -1.0,
                        cx: 1.0,
                        cy: 1.0,
                    }),
                })),
            }),
            Code::InvalidArgument,
        ),
        (
            "non-unit quaternion",
            proto::DetectRequest {
                sensor: Some(sensor_from_cloud(&scan("mosd_learn33.pcd"))),
                base_from_camera: Some(proto::Pose {
                    qw: 2.0,
                    ..Default::default()
                }),
                options: None,
            },
            Code::InvalidArgument,
        ),
        (
            "options out of range",
            proto::DetectRequest {
                sensor: Some(sensor_from_cloud(&scan("mosd_learn33.pcd"))),
                base_from_camera: None,
                options: Some(proto::DetectOptions {
                    plane_threshold_m: -1.0,
                    ..Default::default()
                }),
            },
            Code::InvalidArgument,
        ),
    ];
    for (name, req, code) in cases {
        let e = c.detect_holes(req).await.unwrap_err();
        assert_eq!(e.code(), code, "{name}: {e:?}");
        assert!(!reason(&e).is_empty(), "{name}: no reason in the details");
        assert!(e.get_details_bad_request().is_some(), "{name}: no field");
    }
    // Over the message limit (16 MiB here).
    let big = detect_req(raw_cloud(1, 1_500_000, &vec![[0.0, 0.0, 1.0]; 1_500_000]));
    let e = c.detect_holes(big).await.unwrap_err();
    assert_ne!(e.code(), Code::Ok);
    still_serves(&mut c).await;

    // Robot state and robot model problems.
    let (cloud, camera) = demo();
    let with = |f: &dyn Fn(&mut proto::PlanRequest)| {
        let mut r = plan_req(&cloud, &camera);
        f(&mut r);
        r
    };
    let plan_cases: Vec<(&str, proto::PlanRequest, Code, &str)> = vec![
        (
            "repeated joint",
            with(&|r| {
                let rs = r.robot.as_mut().unwrap();
                rs.joint_names.push("left_s0".into());
                rs.positions.push(0.0);
            }),
            Code::InvalidArgument,
            "INVALID_INPUT",
        ),
        (
            "NaN position",
            with(&|r| r.robot.as_mut().unwrap().positions[0] = f64::NAN),
            Code::InvalidArgument,
            "INVALID_INPUT",
        ),
        (
            "outside limits",
            with(&|r| r.robot.as_mut().unwrap().positions[3] = 3.5),
            Code::InvalidArgument,
            "INVALID_ROBOT_STATE",
        ),
        (
            "missing arm joint",
            with(&|r| {
                let rs = r.robot.as_mut().unwrap();
                rs.joint_names.truncate(3);
                rs.positions.truncate(3);
            }),
            Code::InvalidArgument,
            "INVALID_ROBOT_STATE",
        ),
        (
            "malformed URDF",
            with(&|r| r.robot.as_mut().unwrap().urdf = "<robot name='x'><link".into()),
            Code::InvalidArgument,
            "INVALID_INPUT",
        ),
        (
            "unknown robot id",
            with(&|r| r.robot.as_mut().unwrap().robot_id = "deadbeef".into()),
            Code::NotFound,
            "UNKNOWN_ROBOT",
        ),
        (
            "options out of range",
            with(&|r| {
                r.options = Some(proto::PlanOptions {
                    velocity_scaling: 3.0,
                    ..Default::default()
                })
            }),
            Code::InvalidArgument,
            "INVALID_INPUT",
        ),
    ];
    for (name, req, code, why) in plan_cases {
        let mut s = c.plan_insertion(req).await.unwrap().into_inner();
        let err = loop {
            match s.message().await {
                Ok(Some(_)) => continue,
                Ok(None) => panic!("{name}: the stream ended without an error"),
                Err(e) => break e,
            }
        };
        assert_eq!(err.code(), code, "{name}: {err:?}");
        assert_eq!(reason(&err), why, "{name}: {err:?}");
    }
    let e = c
        .get_robot(proto::GetRobotRequest { id: "nope".into() })
        .await
        .unwrap_err();
    assert_eq!(e.code(), Code::NotFound);
    let e = c
        .register_robot(proto::RegisterRobotRequest {
            urdf: "not xml".into(),
            arms: vec![],
        })
        .await
        .unwrap_err();
    assert_eq!(e.code(), Code::InvalidArgument);
    let info = c
        .get_robot(proto::GetRobotRequest { id: String::new() })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(info.arms.len(), 2);
    still_serves(&mut c).await;

    // REST.
    let base = format!("http://{}", r.http_addr);
    let get = |path: &str| {
        let url = format!("{base}{path}");
        async move { http_get(&url).await }
    };
    assert_eq!(get("/healthz").await.0, 200);
    assert_eq!(get("/readyz").await.0, 200);
    let (code, body) = get("/v1/status").await;
    assert_eq!(code, 200);
    assert!(body.contains("\"workers\""), "{body}");
    let (code, body) = get("/metrics").await;
    assert_eq!(code, 200);
    assert!(body.contains("holeplan_requests_total"), "{body}");
    let (_, recent) = get("/v1/jobs/recent").await;
    let v: serde_json::Value = serde_json::from_str(&recent).unwrap();
    let with_overlay = v["jobs"]
        .as_array()
        .unwrap()
        .iter()
        .find_map(|j| j["overlay"].as_str().map(str::to_string))
        .unwrap();
    let (code, svg) = get(&with_overlay).await;
    assert_eq!(code, 200);
    assert!(
        svg.starts_with("<svg") || svg.starts_with("<?xml"),
        "{}",
        &svg[..60.min(svg.len())]
    );
    // The plan job's picture: the tool path through the hole and the arm's key poses (a plan
    // made now: only the newest jobs keep theirs).
    let mut events = c
        .plan_insertion(plan_req(&cloud, &camera))
        .await
        .unwrap()
        .into_inner();
    while events.message().await.unwrap().is_some() {}
    let (_, recent) = get("/v1/jobs/recent").await;
    let v: serde_json::Value = serde_json::from_str(&recent).unwrap();
    let plan_picture = v["jobs"]
        .as_array()
        .unwrap()
        .iter()
        .find(|j| j["method"] == "PlanInsertion" && j["outcome"] == "OK")
        .and_then(|j| j["plan"].as_str().map(str::to_string))
        .expect("a planned job with its picture");
    let (code, svg) = get(&plan_picture).await;
    assert_eq!(code, 200);
    let doc = roxmltree::Document::parse(&svg).expect("the plan picture is XML");
    let texts: Vec<&str> = doc
        .descendants()
        .filter(|n| n.has_tag_name("text"))
        .filter_map(|n| n.text())
        .collect();
    assert!(
        texts.iter().any(|t| t.contains("checker passed")),
        "{texts:?}"
    );
    assert!(texts.contains(&"arm: end of insert"), "{texts:?}");
    assert_eq!(get("/v1/jobs/nope/plan.svg").await.0, 404);

    stop(r).await;
}

/// A minimal HTTP/1.1 GET (status, body) without another client crate.
async fn http_get(url: &str) -> (u16, String) {
    use tokio::io::{AsyncReadExt, AsyncWriteExt};
    let rest = url.strip_prefix("http://").unwrap();
    let (host, path) = rest.split_once('/').unwrap();
    let mut s = tokio::net::TcpStream::connect(host).await.unwrap();
    s.write_all(
        format!("GET /{path} HTTP/1.1\r\nHost: {host}\r\nConnection: close\r\n\r\n").as_bytes(),
    )
    .await
    .unwrap();
    let mut buf = Vec::new();
    s.read_to_end(&mut buf).await.unwrap();
    let text = String::from_utf8_lossy(&buf).to_string();
    let code = text[9..12].parse().unwrap();
    let body = text
        .split_once("\r\n\r\n")
        .map(|x| x.1.to_string())
        .unwrap_or_default();
    (code, body)
}

/// Waits until no job runs: with no queue, a request that arrives in the moment between a
/// worker's answer and its return to the queue is refused, so each step starts from idle.
async fn idle(st: &holeplan::service::state::AppState) {
    while st.pool.stats.busy.load(Ordering::SeqCst) > 0 {
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn overload_deadline_cancel_panic_and_graceful_shutdown() {
    let (r, st, mut c) = start_small(1, 0).await;
    let small = || detect_req(sensor_from_cloud(&scan("mosd_learn33.pcd")));

    // A worker panic is answered INTERNAL with the request id; the pool keeps its worker.
    panic_next_job(&st);
    let e = c.detect_holes(small()).await.unwrap_err();
    assert_eq!(e.code(), Code::Internal);
    assert!(e.message().contains("request id"), "{}", e.message());
    idle(&st).await;
    c.detect_holes(small()).await.unwrap();

    // Full: one job holds the only worker (slowed at each stage boundary), the next is refused.
    // The refused request is one point, so that it arrives while the first still runs.
    slow_stages(&st, 1000);
    idle(&st).await;
    let mut c2 = c.clone();
    let first = tokio::spawn(async move { c2.detect_holes(small()).await });
    while st.pool.stats.busy.load(Ordering::SeqCst) == 0 {
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
    let e = c
        .detect_holes(detect_req(raw_cloud(1, 1, &[[0.0, 0.0, 1.0]])))
        .await
        .unwrap_err();
    assert_eq!(e.code(), Code::ResourceExhausted);
    assert!(e.get_details_retry_info().is_some());
    assert!(e.message().contains("queue_capacity 0"), "{}", e.message());
    first.await.unwrap().unwrap();
    idle(&st).await;

    // A deadline shorter than the work, as the server sees it (the header alone, so that the
    // client's own timer does not answer first).
    // A one-point request, so that its transfer does not eat into the budget.
    let mut req = tonic::Request::new(detect_req(raw_cloud(1, 1, &[[0.0, 0.0, 1.0]])));
    req.metadata_mut()
        .insert("grpc-timeout", "200m".parse().unwrap());
    let e = c.detect_holes(req).await.unwrap_err();
    assert_eq!(e.code(), Code::DeadlineExceeded, "{e:?}");
    idle(&st).await;

    // Cancellation: a client that goes away in the middle of a stream frees the worker at the
    // next stage boundary; the job is recorded as cancelled, not finished.
    slow_stages(&st, 1500);
    let (cloud, camera) = demo();
    let mut s = c
        .plan_insertion(plan_req(&cloud, &camera))
        .await
        .unwrap()
        .into_inner();
    let _first = s.message().await.unwrap();
    drop(s);
    for _ in 0..1000 {
        if st.pool.stats.busy.load(Ordering::SeqCst) == 0 {
            break;
        }
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    assert_eq!(st.pool.stats.busy.load(Ordering::SeqCst), 0);
    let last = st.recent.lock().unwrap().back().cloned().unwrap();
    assert_eq!(last.method, "PlanInsertion");
    assert_eq!(last.outcome, "Cancelled", "{}", last.message);

    // Graceful shutdown: the running job finishes; then the server stops and exits cleanly.
    slow_stages(&st, 300);
    idle(&st).await;
    let mut c3 = c.clone();
    let running = tokio::spawn(async move { c3.detect_holes(small()).await });
    while st.pool.stats.busy.load(Ordering::SeqCst) == 0 {
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
    r.shutdown.cancel();
    while !st.draining.load(Ordering::SeqCst) {
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
    let e = c.detect_holes(small()).await.unwrap_err();
    assert!(
        e.code() == Code::Unavailable || e.code() == Code::Unknown,
        "{e:?}"
    );
    let ok = running.await.unwrap().unwrap().into_inner();
    assert_eq!(ok.holes.len(), 0);
    r.done.await.unwrap().unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bearer_tokens_guard_everything_but_health_and_registration_can_be_off() {
    let token = "a-test-token-of-32-characters-ok";
    let r = start(ServeConfig {
        auth_tokens: vec![token.to_string()],
        register_robot: false,
        workers: 1,
        ..config()
    })
    .await
    .unwrap();
    let mut c = client(&r).await;
    let small = || detect_req(sensor_from_cloud(&scan("mosd_learn33.pcd")));
    // No token, a wrong one, a truncated one: UNAUTHENTICATED, the same words each time.
    let e1 = c.detect_holes(small()).await.unwrap_err();
    let mut req = tonic::Request::new(small());
    req.metadata_mut().insert(
        "authorization",
        "Bearer a-test-token-of-32-characters-no".parse().unwrap(),
    );
    let e2 = c.detect_holes(req).await.unwrap_err();
    let mut req = tonic::Request::new(small());
    req.metadata_mut()
        .insert("authorization", "Bearer a-test-token".parse().unwrap());
    let e3 = c.detect_holes(req).await.unwrap_err();
    for e in [&e1, &e2, &e3] {
        assert_eq!(e.code(), Code::Unauthenticated);
        assert_eq!(e.message(), e1.message());
    }
    let with_token = |m: proto::RegisterRobotRequest| {
        let mut req = tonic::Request::new(m);
        req.metadata_mut()
            .insert("authorization", format!("Bearer {token}").parse().unwrap());
        req
    };
    let mut req = tonic::Request::new(small());
    req.metadata_mut()
        .insert("authorization", format!("Bearer {token}").parse().unwrap());
    c.detect_holes(req).await.unwrap();
    // Registration is off.
    let e = c
        .register_robot(with_token(proto::RegisterRobotRequest {
            urdf: holeplan::robot::urdf::BAXTER_URDF.into(),
            arms: vec![],
        }))
        .await
        .unwrap_err();
    assert_eq!(e.code(), Code::FailedPrecondition, "{e:?}");
    // The health service needs no token.
    let ch = tonic::transport::Endpoint::from_shared(format!("http://{}", r.grpc_addr))
        .unwrap()
        .connect()
        .await
        .unwrap();
    let mut h = tonic_health::pb::health_client::HealthClient::new(ch);
    let s = h
        .check(tonic_health::pb::HealthCheckRequest {
            service: String::new(),
        })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(s.status, 1);
    // REST: health open, status guarded.
    let base = format!("http://{}", r.http_addr);
    assert_eq!(http_get(&format!("{base}/healthz")).await.0, 200);
    assert_eq!(http_get(&format!("{base}/readyz")).await.0, 200);
    assert_eq!(http_get(&format!("{base}/v1/status")).await.0, 401);
    stop(r).await;
}

/// Waits (up to 30 s) for the newest job record of `method`, newer than `after` records.
async fn record_after(
    st: &holeplan::service::state::AppState,
    after: usize,
    method: &str,
) -> holeplan::service::state::JobRecord {
    for _ in 0..3000 {
        {
            let recent = st.recent.lock().unwrap();
            if recent.len() > after
                && let Some(r) = recent.iter().skip(after).find(|r| r.method == method)
            {
                return r.clone();
            }
        }
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    panic!("no {method} record appeared");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_reader_that_never_reads_is_given_up_and_its_worker_freed() {
    let r = start(ServeConfig {
        workers: 1,
        slow_reader_timeout_s: 0.3,
        stream_buffer_events: 1,
        ..config()
    })
    .await
    .unwrap();
    let st = r.state.clone();
    // A client whose HTTP/2 stream window is 64 bytes and that never reads: the server can
    // send one frame's worth, then the stream's buffer fills.
    let ch = tonic::transport::Endpoint::from_shared(format!("http://{}", r.grpc_addr))
        .unwrap()
        .initial_stream_window_size(Some(64))
        .connect()
        .await
        .unwrap();
    let mut slow = InsertionPlannerClient::new(ch).max_encoding_message_size(64 << 20);
    let (cloud, camera) = demo();
    let before = st.recent.lock().unwrap().len();
    let stream = slow
        .plan_insertion(plan_req(&cloud, &camera))
        .await
        .unwrap()
        .into_inner();
    let rec = record_after(&st, before, "PlanInsertion").await;
    assert_eq!(rec.outcome, "Cancelled", "{}", rec.message);
    assert!(rec.message.contains("slow reader"), "{}", rec.message);
    idle(&st).await;
    assert_eq!(st.pool.stats.busy.load(Ordering::SeqCst), 0);
    // The worker serves others while the stalled stream is still open.
    still_serves(&mut client(&r).await).await;
    drop(stream);
    stop(r).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_deadline_that_passes_in_the_queue_is_answered_there_and_the_job_skipped() {
    let (r, st, mut c) = start_small(1, 2).await;
    let small = || detect_req(sensor_from_cloud(&scan("mosd_learn33.pcd")));
    slow_stages(&st, 800);
    let mut c2 = c.clone();
    let first = tokio::spawn(async move { c2.detect_holes(small()).await });
    while st.pool.stats.busy.load(Ordering::SeqCst) == 0 {
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
    let mut req = tonic::Request::new(detect_req(raw_cloud(1, 1, &[[0.0, 0.0, 1.0]])));
    req.metadata_mut()
        .insert("grpc-timeout", "300m".parse().unwrap());
    let e = c.detect_holes(req).await.unwrap_err();
    assert_eq!(e.code(), Code::DeadlineExceeded, "{e:?}");
    // Answered while the first job still holds the only worker: it waited in the queue.
    assert!(!first.is_finished());
    assert_eq!(st.pool.stats.busy.load(Ordering::SeqCst), 1);
    let before = st.recent.lock().unwrap().len();
    first.await.unwrap().unwrap();
    // When the worker reaches the expired job it stops at the queue boundary.
    slow_stages(&st, 0);
    let rec = record_after(&st, before, "DetectHoles").await;
    let rec = if rec.outcome == "OK" {
        record_after(&st, before + 1, "DetectHoles").await
    } else {
        rec
    };
    assert_eq!(rec.outcome, "DeadlineExceeded", "{}", rec.message);
    assert!(rec.message.contains("queue"), "{}", rec.message);
    stop(r).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn shutdown_under_load_answers_every_request_and_finishes_accepted_jobs() {
    let (r, st, c) = start_small(2, 6).await;
    slow_stages(&st, 40);
    let completed_before = st.pool.stats.completed.load(Ordering::SeqCst);
    // A streamed plan in flight too: it must end with its summary (or be refused whole).
    let (cloud, camera) = demo();
    let mut cp = c.clone();
    let plan = tokio::spawn(async move {
        let mut s = cp
            .plan_insertion(plan_req(&cloud, &camera))
            .await?
            .into_inner();
        let mut last = None;
        while let Some(ev) = s.message().await? {
            last = Some(ev);
        }
        Ok::<_, tonic::Status>(last)
    });
    let request = detect_req(sensor_from_cloud(&scan("mosd_learn33.pcd")));
    let mut tasks = Vec::new();
    for i in 0..24 {
        let mut c = c.clone();
        let request = request.clone();
        tasks.push(tokio::spawn(async move {
            tokio::time::sleep(Duration::from_millis(10 * i)).await;
            c.detect_holes(request).await.map(|_| ())
        }));
    }
    // Shut down once both workers are busy and jobs wait in the queue.
    let mut waited = 0;
    let accepted = loop {
        let busy = st.pool.stats.busy.load(Ordering::SeqCst);
        let queued = st.pool.stats.queued.load(Ordering::SeqCst);
        if busy == 2 && queued >= 2 {
            break busy + queued;
        }
        waited += 1;
        assert!(waited < 30_000, "the queue never filled");
        tokio::time::sleep(Duration::from_millis(1)).await;
    };
    r.shutdown.cancel();
    let mut by_code = std::collections::BTreeMap::new();
    for t in tasks {
        let code = match t.await.unwrap() {
            Ok(()) => Code::Ok,
            Err(e) => {
                assert!(
                    matches!(e.code(), Code::Unavailable | Code::ResourceExhausted),
                    "cut off: {e:?}"
                );
                e.code()
            }
        };
        *by_code.entry(format!("{code:?}")).or_insert(0usize) += 1;
    }
    let plan_ok = match plan.await.unwrap() {
        Ok(last) => {
            assert!(matches!(
                last.and_then(|e| e.event),
                Some(proto::plan_event::Event::Summary(_))
            ));
            1
        }
        Err(e) => {
            assert!(
                matches!(e.code(), Code::Unavailable | Code::ResourceExhausted),
                "{e:?}"
            );
            0
        }
    };
    stop(r).await;
    // Every job accepted before the shutdown finished and was answered, and every job the pool
    // ran to the end was answered OK (none finished into a closed stream).
    let ran = (st.pool.stats.completed.load(Ordering::SeqCst) - completed_before) as usize;
    let answered = by_code.get("Ok").copied().unwrap_or(0) + plan_ok;
    assert!(answered >= accepted, "{by_code:?}, accepted {accepted}");
    assert_eq!(ran, answered, "{by_code:?}");
}
