//! Regression tests of the second hardening pass, one per way a single client could take the
//! service down, at a small scale: plan options that would make planning unbounded, a
//! compression bomb (1/100 of the reported one, with the budget scaled down alike), idle and
//! slow connections, the connection cap with health still answering, and a token source that
//! yields no token. Also the `authorization` and `x-request-id` rules.

use std::time::Duration;

use holeplan::service::client::{plan_request, sensor_from_cloud};
use holeplan::service::config::ServeConfig;
use holeplan::service::proto;
use holeplan::service::start;
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tonic::Code;

use crate::service::{client, config};

/// One HTTP/1.1 exchange on a fresh connection: (status, headers and body as text).
async fn http(addr: std::net::SocketAddr, request: &[u8]) -> (u16, String) {
    let mut s = tokio::net::TcpStream::connect(addr).await.unwrap();
    s.write_all(request).await.unwrap();
    let mut buf = Vec::new();
    let _ = tokio::time::timeout(Duration::from_secs(20), s.read_to_end(&mut buf)).await;
    let text = String::from_utf8_lossy(&buf).to_string();
    let code = text.get(9..12).and_then(|c| c.parse().ok()).unwrap_or(0);
    (code, text)
}

fn get(path: &str) -> Vec<u8> {
    format!("GET {path} HTTP/1.1\r\nHost: x\r\nConnection: close\r\n\r\n").into_bytes()
}

/// Whether the server closes this connection within `within` (reads end or fail).
async fn closed_within(s: &mut tokio::net::TcpStream, within: Duration) -> bool {
    let mut buf = [0u8; 4096];
    let t = tokio::time::Instant::now();
    while t.elapsed() < within {
        match tokio::time::timeout(within - t.elapsed(), s.read(&mut buf)).await {
            Ok(Ok(0)) | Ok(Err(_)) => return true,
            Ok(Ok(_)) => continue,
            Err(_) => return false,
        }
    }
    false
}

/// DetectHoles on the demo scene's cloud (3.7 MB on the wire).
fn demo_detect_request() -> proto::DetectRequest {
    let s = holeplan::synth::scene::demo_scene();
    proto::DetectRequest {
        sensor: Some(sensor_from_cloud(&s.render(1))),
        base_from_camera: None,
        options: None,
    }
}

fn demo_plan_request() -> proto::PlanRequest {
    let s = holeplan::synth::scene::demo_scene();
    plan_request(
        sensor_from_cloud(&s.render(1)),
        &holeplan::planning::state::RobotState::baxter_untucked(),
        &s.camera(),
    )
}

#[tokio::test]
async fn plan_options_that_would_run_unbounded_are_refused_by_name() {
    let r = start(config()).await.unwrap();
    let mut c = client(&r).await;
    let cases: Vec<(proto::PlanOptions, &str)> = vec![
        (
            proto::PlanOptions {
                velocity_scaling: 1e-300,
                ..Default::default()
            },
            "velocity_scaling",
        ),
        (
            proto::PlanOptions {
                acceleration_scaling: 1e-5,
                ..Default::default()
            },
            "acceleration_scaling",
        ),
        (
            proto::PlanOptions {
                insert_padding_m: 100.0,
                ..Default::default()
            },
            "insert_target_padding_m",
        ),
        (
            proto::PlanOptions {
                approach_time_s: 1e308,
                ..Default::default()
            },
            "approach_time_s",
        ),
        (
            proto::PlanOptions {
                grasp: 7,
                ..Default::default()
            },
            "options.grasp",
        ),
    ];
    for (o, name) in cases {
        let mut req = demo_plan_request();
        req.options = Some(o);
        let e = match c.plan_insertion(req).await {
            Err(e) => e,
            Ok(resp) => {
                let mut s = resp.into_inner();
                loop {
                    match s.message().await {
                        Err(e) => break e,
                        Ok(Some(_)) => continue,
                        Ok(None) => panic!("{name}: the plan stream ended without an error"),
                    }
                }
            }
        };
        assert_eq!(e.code(), Code::InvalidArgument, "{name}: {e:?}");
        assert!(e.message().contains(name), "{name}: {}", e.message());
    }
    // Nobody is left busy (a worker may still be handing back its refusal: wait for it, up
    // to 10 s), and detection still answers.
    let busy = || {
        r.state
            .pool
            .stats
            .busy
            .load(std::sync::atomic::Ordering::SeqCst)
    };
    let t = std::time::Instant::now();
    while busy() > 0 && t.elapsed() < Duration::from_secs(10) {
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
    assert_eq!(busy(), 0, "a worker stayed busy after refused plans");
    let d = c.detect_holes(demo_detect_request()).await.unwrap();
    assert!(!d.into_inner().holes.is_empty());
    r.shutdown.cancel();
    r.done.await.unwrap().unwrap();
}

/// A cage asked for with one open finger: the chosen trajectory holds still for a `close`
/// segment between the insertion and the lift, commands the gripper closed, and carries the
/// certificate (the demo ring threads the gripper: linking number +-1); the summary repeats it.
#[tokio::test]
async fn a_cage_request_gets_a_close_segment_and_its_certificate() {
    let r = start(config()).await.unwrap();
    let mut c = client(&r).await;
    let mut req = demo_plan_request();
    req.options = Some(proto::PlanOptions {
        grasp: proto::Grasp::Cage as i32,
        opening: proto::Opening::OneFinger as i32,
        ..Default::default()
    });
    let mut s = c.plan_insertion(req).await.unwrap().into_inner();
    let (mut chosen, mut summary) = (None, None);
    while let Some(ev) = s.message().await.unwrap() {
        match ev.event {
            Some(proto::plan_event::Event::Trajectory(t)) if t.chosen => chosen = Some(t),
            Some(proto::plan_event::Event::Summary(x)) => summary = Some(x),
            _ => {}
        }
    }
    let t = chosen.expect("a chosen trajectory");
    let names: Vec<&str> = t.segments.iter().map(|s| s.name.as_str()).collect();
    assert_eq!(names, ["approach", "insert", "close", "lift"], "{names:?}");
    let close = &t.segments[2];
    let (a, b) = (
        &t.points[close.first_point as usize],
        &t.points[close.last_point as usize],
    );
    assert_eq!(
        a.positions, b.positions,
        "the arm moves while the gripper closes"
    );
    assert_eq!(t.grasp, proto::Grasp::Cage as i32);
    assert_eq!(t.close_command.as_ref().unwrap().position_percent, 0.0);
    let cert = t.cage.as_ref().expect("a certificate");
    assert_eq!(cert.linking_number.abs(), 1, "{cert:?}");
    assert!(
        cert.points_between > 0 && cert.escape_gap_m > 0.0,
        "{cert:?}"
    );
    let sm = summary.expect("a summary");
    assert_eq!(sm.grasp, proto::Grasp::Cage as i32);
    assert_eq!(sm.linking_number, cert.linking_number);
    assert_eq!(sm.cage_verdict, cert.verdict);
    r.shutdown.cancel();
    r.done.await.unwrap().unwrap();
}

#[test]
fn a_cancelled_plan_stops_inside_its_stages() {
    let s = holeplan::synth::scene::demo_scene();
    let cloud = s.render(1);
    let det = holeplan::detect(
        &cloud,
        &holeplan::DetectOptions::default(),
        &holeplan::Viewpoint::from_camera(s.camera()),
    )
    .unwrap();
    let planner = holeplan::planning::plan::Planner::new(std::sync::Arc::new(
        holeplan::robot::urdf::baxter().unwrap(),
    ));
    let cancel = std::sync::atomic::AtomicBool::new(true);
    let state = holeplan::planning::state::RobotState::baxter_untucked();
    let input = holeplan::pipeline::PlanInput {
        detection: &det,
        cloud: &cloud,
        base_from_camera: s.camera(),
        state: &state,
    };
    let e = holeplan::pipeline::plan(
        &planner,
        &input,
        &holeplan::planning::plan::PlanOptions::default(),
        Some(&cancel),
    )
    .unwrap_err();
    assert_eq!(e.code, holeplan::planning::plan::FailureCode::Cancelled);
}

/// A POST of `body` to `/v1/detect`.
fn post_detect(body: &[u8]) -> Vec<u8> {
    let mut req = format!(
        "POST /v1/detect HTTP/1.1\r\nHost: x\r\nConnection: close\r\nContent-Length: {}\r\n\r\n",
        body.len()
    )
    .into_bytes();
    req.extend_from_slice(body);
    req
}

#[tokio::test]
async fn a_compression_bomb_is_refused_before_it_is_decoded() {
    // 1/100 of the reported bomb: 10k points, a field of COUNT 1000 before x y z: 40 MB
    // declared in a body of about 450 kB; the budget scaled down to 1 MiB.
    let file = holeplan::service::load::compression_bomb(10_000, 1000);
    assert!(file.len() < 1 << 20, "{}", file.len());
    let e = holeplan::perception::io::pcd::parse_pcd_limited(&file, 1_000_000, 1 << 20)
        .unwrap_err()
        .to_string();
    assert!(e.contains("budget"), "{e}");
    let r = start(ServeConfig {
        max_decoded_bytes: 1 << 20,
        ..config()
    })
    .await
    .unwrap();
    let (code, text) = http(r.http_addr, &post_detect(&file)).await;
    assert_eq!(code, 400, "{text}");
    assert!(text.contains("max_decoded_bytes"), "{text}");
    // An over-limit body gets the JSON error too.
    let r2 = start(ServeConfig {
        max_message_bytes: 4096,
        ..config()
    })
    .await
    .unwrap();
    let (code, text) = http(r2.http_addr, &post_detect(&file)).await;
    assert_eq!(code, 413, "{text}");
    assert!(text.contains("\"field\": \"body\""), "{text}");
    for r in [r, r2] {
        r.shutdown.cancel();
        r.done.await.unwrap().unwrap();
    }
}

#[tokio::test]
async fn bodies_in_receipt_are_held_to_the_byte_budget_on_both_servers() {
    // A 64 KiB budget: a 200 kB REST body and the demo cloud over gRPC (3.7 MB) each fail
    // naming the setting; the budget is given back and the server keeps serving.
    let r = start(ServeConfig {
        max_inflight_body_bytes: 64 << 10,
        ..config()
    })
    .await
    .unwrap();
    let (code, text) = http(r.http_addr, &post_detect(&vec![b'x'; 200_000])).await;
    assert_eq!(code, 400, "{text}");
    assert!(text.contains("max_inflight_body_bytes"), "{text}");
    let mut c = client(&r).await;
    let e = c.detect_holes(demo_detect_request()).await.unwrap_err();
    assert!(e.message().contains("max_inflight_body_bytes"), "{e:?}");
    let (code, text) = http(r.http_addr, &get("/v1/status")).await;
    assert_eq!(code, 200, "{text}");
    let body = &text[text.find("\r\n\r\n").unwrap() + 4..];
    let v: serde_json::Value = serde_json::from_str(body).unwrap();
    assert_eq!(v["bodies_in_receipt"]["bytes"], 0, "{v}");
    assert_eq!(v["bodies_in_receipt"]["max_inflight_body_bytes"], 64 << 10);
    assert_eq!(http(r.http_addr, &get("/healthz")).await.0, 200);
    r.shutdown.cancel();
    r.done.await.unwrap().unwrap();
}

#[tokio::test]
async fn idle_slow_and_surplus_connections_are_closed_and_health_answers() {
    let r = start(ServeConfig {
        idle_timeout_s: 0.3,
        header_read_timeout_s: 0.5,
        request_timeout_s: 1.0,
        max_connections: 4,
        ..config()
    })
    .await
    .unwrap();
    // A plain TCP connection that never sends anything, on each port.
    for addr in [r.http_addr, r.grpc_addr] {
        let mut s = tokio::net::TcpStream::connect(addr).await.unwrap();
        assert!(
            closed_within(&mut s, Duration::from_secs(10)).await,
            "{addr}: an idle connection stayed open"
        );
    }
    // A header sent a byte at a time, slower than the header-read timeout allows.
    let mut s = tokio::net::TcpStream::connect(r.http_addr).await.unwrap();
    let header =
        b"GET /v1/status HTTP/1.1\r\nHost: x\r\nX-Slow: aaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaa\r\n";
    let mut cut = false;
    for b in header {
        if s.write_all(&[*b]).await.is_err() {
            cut = true;
            break;
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    assert!(cut || closed_within(&mut s, Duration::from_secs(10)).await);
    // A body sent too slowly: cut off by the request timeout with the JSON error.
    let mut s = tokio::net::TcpStream::connect(r.http_addr).await.unwrap();
    s.write_all(b"POST /v1/detect HTTP/1.1\r\nHost: x\r\nContent-Length: 100000\r\n\r\n")
        .await
        .unwrap();
    let mut got = Vec::new();
    for _ in 0..40 {
        if s.write_all(b"x").await.is_err() {
            break;
        }
        let mut buf = [0u8; 4096];
        if let Ok(Ok(n)) = tokio::time::timeout(Duration::from_millis(100), s.read(&mut buf)).await
        {
            if n == 0 {
                break;
            }
            got.extend_from_slice(&buf[..n]);
            if got.windows(4).any(|w| w == b"\r\n\r\n") && got.ends_with(b"}\n") {
                break;
            }
        }
    }
    let text = String::from_utf8_lossy(&got);
    assert!(text.starts_with("HTTP/1.1 408"), "{text}");
    // Fill the cap with idle connections that keep sending nothing: health still answers on
    // the reserve, the rest of the API says why it does not.
    let mut held = Vec::new();
    for _ in 0..4 {
        held.push(tokio::net::TcpStream::connect(r.http_addr).await.unwrap());
    }
    tokio::time::sleep(Duration::from_millis(50)).await;
    let (code, text) = http(r.http_addr, &get("/healthz")).await;
    assert_eq!(code, 200, "{text}");
    let (code, text) = http(r.http_addr, &get("/v1/status")).await;
    assert_eq!(code, 503, "{text}");
    assert!(text.contains("max_connections"), "{text}");
    // Once they are closed by the idle timeout, the full API is back.
    for s in &mut held {
        assert!(closed_within(s, Duration::from_secs(10)).await);
    }
    drop(held);
    tokio::time::sleep(Duration::from_millis(50)).await;
    let (code, text) = http(r.http_addr, &get("/v1/status")).await;
    assert_eq!(code, 200, "{text}");
    assert!(
        r.state
            .http_conns
            .closed_idle
            .load(std::sync::atomic::Ordering::Relaxed)
            >= 4
    );
    r.shutdown.cancel();
    r.done.await.unwrap().unwrap();
}

#[tokio::test]
async fn a_token_source_without_tokens_stops_the_start_and_auth_rules_hold() {
    let path = std::env::temp_dir().join(format!("holeplan-blank-{}", std::process::id()));
    std::fs::write(&path, "\n# nothing here\n   \n").unwrap();
    let e = match start(ServeConfig {
        auth_tokens_file: Some(path.display().to_string()),
        ..config()
    })
    .await
    {
        Err(e) => e.to_string(),
        Ok(_) => panic!("started without a token"),
    };
    assert!(e.contains("auth_tokens_file"), "{e}");
    let _ = std::fs::remove_file(&path);
    let token = "0123456789abcdef0123";
    let r = start(ServeConfig {
        auth_tokens: vec![token.to_string()],
        ..config()
    })
    .await
    .unwrap();
    let req = |auth: &[&str], id: Option<&str>| {
        let mut h = String::from("GET /v1/status HTTP/1.1\r\nHost: x\r\nConnection: close\r\n");
        for a in auth {
            h.push_str(&format!("Authorization: {a}\r\n"));
        }
        if let Some(id) = id {
            h.push_str(&format!("X-Request-Id: {id}\r\n"));
        }
        h.push_str("\r\n");
        h.into_bytes()
    };
    let right = format!("Bearer {token}");
    let lower = format!("bearer {token}");
    assert_eq!(http(r.http_addr, &req(&[&right], None)).await.0, 200);
    assert_eq!(http(r.http_addr, &req(&[&lower], None)).await.0, 200);
    assert_eq!(
        http(r.http_addr, &req(&[&right, "Bearer wrong"], None))
            .await
            .0,
        401
    );
    let (_, metrics) = http(r.http_addr, &get("/metrics")).await;
    assert!(metrics.contains("Unauthenticated"), "{metrics}");
    // A client's request id is echoed by the REST detect.
    let mut det =
        b"POST /v1/detect HTTP/1.1\r\nHost: x\r\nConnection: close\r\nContent-Length: 3\r\n"
            .to_vec();
    det.extend_from_slice(
        format!("Authorization: {right}\r\nX-Request-Id: trace-42\r\n\r\nxyz").as_bytes(),
    );
    let (code, text) = http(r.http_addr, &det).await;
    assert_eq!(code, 400, "{text}");
    assert!(
        text.to_lowercase().contains("x-request-id: trace-42"),
        "{text}"
    );
    r.shutdown.cancel();
    r.done.await.unwrap().unwrap();
}
