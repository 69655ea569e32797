//! `holeplan bench service`: a load generator. N concurrent gRPC clients send `DetectHoles`
//! (or `PlanInsertion`) with a 640x480 depth image of the demo scene for a duration; it reports
//! throughput, p50/p99 latency and outcomes by status code, and the same work run in-process
//! (decode and detection on N threads) for the service's overhead. `run_overload` is the soak:
//! an open-loop load at a multiple of the measured capacity, with the latency before and after.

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

/// The bench's DetectHoles request, with a deadline when given.
fn detect_request(
    sensor: proto::SensorInput,
    camera: &crate::geometry::Iso3,
    timeout: Option<Duration>,
) -> tonic::Request<proto::DetectRequest> {
    let mut req = tonic::Request::new(proto::DetectRequest {
        sensor: Some(sensor),
        base_from_camera: Some(pose_msg(camera)),
        options: None,
    });
    if let Some(d) = timeout {
        req.set_timeout(d);
    }
    req
}

/// Runs `clients` concurrent clients against `server` for `duration`.
///
/// # Errors
/// The server cannot be reached.
pub async fn run_load(
    server: &str,
    tls: Option<&crate::service::tls::ClientTls>,
    clients: usize,
    duration: Duration,
    plan: bool,
    timeout: Option<Duration>,
) -> Result<LoadResult, String> {
    let (sensor, camera) = demo_depth();
    let base = crate::service::client::connect(server, tls)
        .await
        .map_err(|e| e.to_string())?;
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
                    let mut req = tonic::Request::new(crate::service::client::plan_request(
                        sensor.clone(),
                        &st,
                        &camera,
                    ));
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
                    let req = detect_request(sensor.clone(), &camera, timeout);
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

/// The overload run's report.
#[derive(Debug, Clone, Serialize)]
pub struct OverloadReport {
    /// Closed-loop throughput with `capacity_clients` clients, requests/s.
    pub capacity_per_s: Real,
    pub capacity_clients: usize,
    /// Open-loop arrival rate: `factor` x capacity.
    pub offered_per_s: Real,
    pub factor: Real,
    pub deadline_ms: Real,
    /// One client, closed loop, before the overload.
    pub before: LoadResult,
    /// The open-loop phase: outcomes by code (`Hung` if no answer within deadline + 5 s),
    /// p50/p99 over every answer.
    pub overload: LoadResult,
    /// p50/p99 of the successful answers during the overload.
    pub overload_ok_p50_ms: Real,
    pub overload_ok_p99_ms: Real,
    /// One client, closed loop, after the overload.
    pub after: LoadResult,
    /// after.p50 / before.p50.
    pub p50_recovery_ratio: Real,
    /// Answers other than OK, RESOURCE_EXHAUSTED and DEADLINE_EXCEEDED (should be 0).
    pub unexpected: usize,
    /// The server process's peak resident set (VmHWM), MB, when it could be read.
    pub peak_rss_mb: Option<Real>,
    pub peak_rss_of: String,
}

/// Peak resident set (VmHWM) of a process, MB (`None` off Linux or for an unknown pid).
pub fn peak_rss_mb(pid: Option<u32>) -> Option<Real> {
    let path = match pid {
        Some(p) => format!("/proc/{p}/status"),
        None => "/proc/self/status".to_string(),
    };
    let text = std::fs::read_to_string(path).ok()?;
    let line = text.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kb: Real = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb / 1024.0)
}

/// One DetectHoles call with a deadline; its outcome code name and latency in ms.
async fn detect_once(
    mut c: crate::service::proto::insertion_planner_client::InsertionPlannerClient<
        tonic::transport::Channel,
    >,
    sensor: proto::SensorInput,
    camera: crate::geometry::Iso3,
    deadline: Duration,
) -> (String, Real) {
    let t = Instant::now();
    let req = detect_request(sensor, &camera, Some(deadline));
    let code =
        match tokio::time::timeout(deadline + Duration::from_secs(5), c.detect_holes(req)).await {
            Ok(Ok(_)) => "Ok".to_string(),
            Ok(Err(e)) => format!("{:?}", e.code()),
            Err(_) => "Hung".to_string(),
        };
    (code, t.elapsed().as_secs_f64() * 1e3)
}

/// The soak: measures capacity (closed loop, `capacity_clients` clients, 5 s), the one-client
/// latency, then offers `factor` x capacity open-loop (arrivals on a fixed clock, whatever the
/// answers do) for `duration` with `deadline` on every request, then the one-client latency
/// again.
///
/// # Errors
/// The server cannot be reached.
pub async fn run_overload(
    server: &str,
    tls: Option<&crate::service::tls::ClientTls>,
    factor: Real,
    duration: Duration,
    deadline: Duration,
    server_pid: Option<u32>,
) -> Result<OverloadReport, String> {
    let calm = Duration::from_secs(10);
    // Warm-up, then the baseline.
    run_load(
        server,
        tls,
        1,
        Duration::from_secs(2),
        false,
        Some(deadline),
    )
    .await?;
    let before = run_load(server, tls, 1, calm, false, Some(deadline)).await?;
    let capacity_clients = 8;
    let cap = run_load(
        server,
        tls,
        capacity_clients,
        Duration::from_secs(5),
        false,
        Some(deadline),
    )
    .await?;
    let capacity_per_s = cap.throughput_per_s.max(1.0);
    let offered_per_s = factor * capacity_per_s;
    let (sensor, camera) = demo_depth();
    let base = crate::service::client::connect(server, tls)
        .await
        .map_err(|e| e.to_string())?;
    let mut tick = tokio::time::interval(Duration::from_secs_f64(1.0 / offered_per_s));
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Burst);
    let t0 = Instant::now();
    let mut tasks = tokio::task::JoinSet::new();
    while t0.elapsed() < duration {
        tick.tick().await;
        tasks.spawn(detect_once(base.clone(), sensor.clone(), camera, deadline));
    }
    let mut all = Vec::new();
    let mut ok = Vec::new();
    let mut outcomes: BTreeMap<String, usize> = BTreeMap::new();
    while let Some(r) = tasks.join_next().await {
        let (code, ms) = r.map_err(|e| e.to_string())?;
        all.push(ms);
        if code == "Ok" {
            ok.push(ms);
        }
        *outcomes.entry(code).or_default() += 1;
    }
    let secs = t0.elapsed().as_secs_f64();
    let unexpected = outcomes
        .iter()
        .filter(|(k, _)| !matches!(k.as_str(), "Ok" | "ResourceExhausted" | "DeadlineExceeded"))
        .map(|(_, v)| v)
        .sum();
    let overload = LoadResult {
        what: "DetectHoles over gRPC, open loop".into(),
        clients: 0,
        duration_s: secs,
        requests: all.len(),
        throughput_per_s: ok.len() as Real / secs,
        p50_ms: quantile(&mut all, 0.5),
        p99_ms: quantile(&mut all, 0.99),
        outcomes,
    };
    tokio::time::sleep(Duration::from_secs(2)).await;
    let after = run_load(server, tls, 1, calm, false, Some(deadline)).await?;
    Ok(OverloadReport {
        capacity_per_s,
        capacity_clients,
        offered_per_s,
        factor,
        deadline_ms: deadline.as_secs_f64() * 1e3,
        p50_recovery_ratio: after.p50_ms / before.p50_ms,
        before,
        overload_ok_p50_ms: quantile(&mut ok, 0.5),
        overload_ok_p99_ms: quantile(&mut ok, 0.99),
        overload,
        after,
        unexpected,
        peak_rss_mb: peak_rss_mb(server_pid),
        peak_rss_of: match server_pid {
            Some(p) => format!("server process {p}"),
            None => "this process (server and load generator together)".into(),
        },
    })
}

/// The report as the README's markdown table.
pub fn overload_table(r: &OverloadReport) -> String {
    let outcomes = |l: &LoadResult| {
        l.outcomes
            .iter()
            .map(|(k, v)| format!("{k} {v}"))
            .collect::<Vec<_>>()
            .join(", ")
    };
    let rss = r
        .peak_rss_mb
        .map_or("n/a".to_string(), |m| format!("{m:.0} MB"));
    let mut t = String::from(
        "| phase | offered | requests | outcomes | p50 ms | p99 ms |\n|---|---|---|---|---|---|\n",
    );
    let closed = |name: &str, l: &LoadResult| {
        format!(
            "| {name}, 1 client closed loop | - | {} | {} | {:.1} | {:.1} |\n",
            l.requests,
            outcomes(l),
            l.p50_ms,
            l.p99_ms
        )
    };
    t += &closed("before", &r.before);
    t += &format!(
        "| {:.0}x capacity ({:.0}/s) open loop, {:.0} s | {:.0}/s | {} | {} | {:.1} (OK {:.1}) | {:.1} (OK {:.1}) |\n",
        r.factor,
        r.capacity_per_s,
        r.overload.duration_s,
        r.offered_per_s,
        r.overload.requests,
        outcomes(&r.overload),
        r.overload.p50_ms,
        r.overload_ok_p50_ms,
        r.overload.p99_ms,
        r.overload_ok_p99_ms
    );
    t += &closed("after", &r.after);
    t += &format!(
        "\np50 after / before: {:.2}; unexpected answers: {}; peak RSS: {rss} ({}); deadline {:.0} ms.",
        r.p50_recovery_ratio, r.unexpected, r.peak_rss_of, r.deadline_ms
    );
    t
}

/// Where the hostile mix of `holeplan bench overload --hostile-http` is sent, and how much.
#[derive(Debug, Clone)]
pub struct HostileTargets {
    /// The server's HTTP address (host:port) and gRPC address.
    pub http_addr: String,
    pub grpc_addr: String,
    /// Plain TCP connections opened (and held, sending nothing) on each port.
    pub idle_connections: usize,
}

/// What the hostile mix sent and how each kind was answered.
#[derive(Debug, Clone, Default, Serialize)]
pub struct HostileReport {
    /// Kind of hostile request -> outcome -> count.
    pub outcomes: BTreeMap<String, BTreeMap<String, usize>>,
    /// Idle connections the server had closed by the end (of those opened).
    pub idle_opened: usize,
    pub idle_closed_by_server: usize,
    /// Workers busy and jobs queued on `/v1/status` 3 s after the run.
    pub busy_after: Option<u64>,
    pub queued_after: Option<u64>,
}

/// A `binary_compressed` PCD declaring `points * (4 * extra + 12)` bytes (a field of COUNT
/// `extra` before x y z) in a body of runs of zeros: a compression bomb.
pub fn compression_bomb(points: usize, extra: usize) -> Vec<u8> {
    let declared = points * (4 * extra + 12);
    let mut body = vec![0u8, 0u8];
    let mut made = 1usize;
    while made + 264 <= declared {
        body.extend_from_slice(&[0xE0, 255, 0]);
        made += 264;
    }
    let mut f = format!(
        "# .PCD v0.7\nVERSION 0.7\nFIELDS pad x y z\nSIZE 4 4 4 4\nTYPE F F F F\nCOUNT {extra} 1 1 1\nWIDTH {points}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {points}\nDATA binary_compressed\n"
    )
    .into_bytes();
    f.extend_from_slice(&(body.len() as u32).to_le_bytes());
    f.extend_from_slice(&(declared.min(u32::MAX as usize) as u32).to_le_bytes());
    f.extend_from_slice(&body);
    f
}

/// One raw HTTP/1.1 exchange; the status code, or what went wrong.
async fn raw_http(addr: &str, request: &[u8], within: Duration) -> String {
    use tokio::io::{AsyncReadExt, AsyncWriteExt};
    let go = async {
        let mut s = tokio::net::TcpStream::connect(addr).await.ok()?;
        s.write_all(request).await.ok()?;
        let mut buf = Vec::new();
        s.read_to_end(&mut buf).await.ok()?;
        String::from_utf8_lossy(buf.get(9..12)?).parse::<u16>().ok()
    };
    match tokio::time::timeout(within, go).await {
        Ok(Some(code)) => format!("http {code}"),
        Ok(None) => "closed".into(),
        Err(_) => "no answer".into(),
    }
}

/// The hostile mix for `duration`: plans whose options would once have run without bound
/// (velocity scaling 1e-300, insert padding 100 m), full-size compression bombs (1 M points,
/// a field of COUNT 1000: 4 GB declared in 45 MB), slow headers and slow bodies (a byte a
/// second), and `idle_connections` plain TCP connections held open on each port.
pub async fn run_hostile(
    t: &HostileTargets,
    tls: Option<&crate::service::tls::ClientTls>,
    duration: Duration,
) -> Result<HostileReport, String> {
    let server = format!("http://{}", t.grpc_addr);
    let base = crate::service::client::connect(&server, tls)
        .await
        .map_err(|e| e.to_string())?;
    let bomb = std::sync::Arc::new({
        let b = compression_bomb(1_000_000, 1000);
        let mut req = format!(
            "POST /v1/detect HTTP/1.1\r\nHost: x\r\nConnection: close\r\nContent-Length: {}\r\n\r\n",
            b.len()
        )
        .into_bytes();
        req.extend_from_slice(&b);
        req
    });
    let t0 = Instant::now();
    // Idle connections, held to the end.
    let mut idle = Vec::new();
    for addr in [&t.http_addr, &t.grpc_addr] {
        for _ in 0..t.idle_connections {
            match tokio::net::TcpStream::connect(addr.as_str()).await {
                Ok(s) => idle.push(s),
                Err(_) => break,
            }
        }
    }
    let mut tasks: tokio::task::JoinSet<(String, String)> = tokio::task::JoinSet::new();
    let (sensor, camera) = demo_depth();
    let mut tick = tokio::time::interval(Duration::from_millis(500));
    let mut k = 0u64;
    while t0.elapsed() < duration {
        tick.tick().await;
        k += 1;
        // Two hostile plans every half second.
        for (kind, opts) in [
            (
                "plan velocity_scaling=1e-300",
                proto::PlanOptions {
                    velocity_scaling: 1e-300,
                    ..Default::default()
                },
            ),
            (
                "plan insert_padding_m=100",
                proto::PlanOptions {
                    insert_padding_m: 100.0,
                    ..Default::default()
                },
            ),
        ] {
            let c = base.clone();
            let mut req = crate::service::client::plan_request(
                sensor.clone(),
                &crate::planning::state::RobotState::baxter_untucked(),
                &camera,
            );
            req.options = Some(opts);
            let mut req = tonic::Request::new(req);
            req.set_timeout(Duration::from_secs(5));
            tasks.spawn(streamed_plan(c, req, kind));
        }
        // A bomb every 2 s.
        if k.is_multiple_of(4) {
            let bomb = bomb.clone();
            let addr = t.http_addr.clone();
            tasks.spawn(async move {
                (
                    "POST /v1/detect compression bomb".to_string(),
                    raw_http(&addr, &bomb, Duration::from_secs(30)).await,
                )
            });
        }
        // A slow header and a slow body every second.
        if k.is_multiple_of(2) {
            for (kind, head) in [
                (
                    "slow header (a byte a second)",
                    "GET /v1/status HTTP/1.1\r\nHost: x\r\nX-Slow: ".to_string(),
                ),
                (
                    "slow body (a byte a second)",
                    "POST /v1/detect HTTP/1.1\r\nHost: x\r\nContent-Length: 100000\r\n\r\n"
                        .to_string(),
                ),
            ] {
                tasks.spawn(trickle(t.http_addr.clone(), kind, head));
            }
        }
    }
    let mut report = HostileReport::default();
    while let Some(r) = tasks.join_next().await {
        let (kind, outcome) = r.map_err(|e| e.to_string())?;
        *report
            .outcomes
            .entry(kind)
            .or_default()
            .entry(outcome)
            .or_default() += 1;
    }
    report.idle_opened = idle.len();
    for s in &mut idle {
        report.idle_closed_by_server += usize::from(closed_by_server(s).await);
    }
    drop(idle);
    tokio::time::sleep(Duration::from_secs(3)).await;
    let status = status_json(&t.http_addr);
    if let Ok(Some(v)) = tokio::time::timeout(Duration::from_secs(10), status).await {
        report.busy_after = v["workers"]["busy"].as_u64();
        report.queued_after = v["queue"]["depth"].as_u64();
    }
    Ok(report)
}

/// A streamed plan to its end: its outcome is the status code, or `Ok`.
async fn streamed_plan(
    mut c: proto::insertion_planner_client::InsertionPlannerClient<tonic::transport::Channel>,
    req: tonic::Request<proto::PlanRequest>,
    kind: &'static str,
) -> (String, String) {
    let outcome = match c.plan_insertion(req).await {
        Err(e) => format!("{:?}", e.code()),
        Ok(resp) => {
            let mut s = resp.into_inner();
            loop {
                match s.message().await {
                    Err(e) => break format!("{:?}", e.code()),
                    Ok(Some(_)) => continue,
                    Ok(None) => break "Ok".to_string(),
                }
            }
        }
    };
    (kind.to_string(), outcome)
}

/// `head` (for a slow body, after it the body) sent a byte a second until the server cuts the
/// connection off, or 300 s.
async fn trickle(addr: String, kind: &'static str, head: String) -> (String, String) {
    use tokio::io::AsyncWriteExt;
    let Ok(mut s) = tokio::net::TcpStream::connect(addr.as_str()).await else {
        return (kind.to_string(), "refused".to_string());
    };
    if kind.starts_with("slow body") {
        let _ = s.write_all(head.as_bytes()).await;
    }
    let start = Instant::now();
    let mut bytes = head.bytes().cycle();
    let outcome = loop {
        if start.elapsed() > Duration::from_secs(300) {
            break "still open after 300 s".to_string();
        }
        let b = bytes.next().unwrap_or(b'a');
        if s.write_all(&[b]).await.is_err() {
            break format!("cut off after {:.0} s", start.elapsed().as_secs_f64());
        }
        tokio::time::sleep(Duration::from_secs(1)).await;
    };
    (kind.to_string(), outcome)
}

/// Whether the server closed an idle connection: what it sent (an HTTP/2 preface's SETTINGS, a
/// GOAWAY) read to the end of the stream, or until nothing comes for 20 ms (still open).
async fn closed_by_server(s: &mut tokio::net::TcpStream) -> bool {
    let mut buf = [0u8; 256];
    loop {
        match tokio::time::timeout(
            Duration::from_millis(20),
            tokio::io::AsyncReadExt::read(s, &mut buf),
        )
        .await
        {
            Ok(Ok(0)) | Ok(Err(_)) => break true,
            Ok(Ok(_)) => continue,
            Err(_) => break false,
        }
    }
}

/// `GET /v1/status` as JSON.
async fn status_json(addr: &str) -> Option<serde_json::Value> {
    use tokio::io::{AsyncReadExt, AsyncWriteExt};
    let mut s = tokio::net::TcpStream::connect(addr).await.ok()?;
    s.write_all(b"GET /v1/status HTTP/1.1\r\nHost: x\r\nConnection: close\r\n\r\n")
        .await
        .ok()?;
    let mut buf = Vec::new();
    s.read_to_end(&mut buf).await.ok()?;
    let text = String::from_utf8_lossy(&buf).to_string();
    let body = text.split_once("\r\n\r\n")?.1.to_string();
    serde_json::from_str::<serde_json::Value>(&body).ok()
}
