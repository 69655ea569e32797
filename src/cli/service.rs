//! `serve`, `probe` and `client`: the service, its container health probe and a client of it.

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Subcommand;

use holeplan::Intrinsics;
use holeplan::geometry::parse_pose;

use super::write_out;

#[derive(clap::Args)]
pub(crate) struct ServeArgs {
    /// gRPC address (also HOLEPLAN_GRPC_ADDR).
    #[arg(long)]
    grpc_addr: Option<String>,
    /// HTTP address (also HOLEPLAN_HTTP_ADDR).
    #[arg(long)]
    http_addr: Option<String>,
    /// JSON settings file (see the README); environment variables and flags override it.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Worker threads (0: one per core; also HOLEPLAN_WORKERS).
    #[arg(long)]
    workers: Option<usize>,
    /// Jobs that may wait for a worker (also HOLEPLAN_QUEUE_CAPACITY).
    #[arg(long)]
    queue_capacity: Option<usize>,
    /// text or json (also HOLEPLAN_LOG_FORMAT); the level comes from RUST_LOG (default info).
    #[arg(long)]
    log_format: Option<String>,
    /// Server certificate chain, PEM: with --tls-key both ports speak TLS only
    /// (also HOLEPLAN_TLS_CERT).
    #[arg(long)]
    tls_cert: Option<String>,
    /// Private key of --tls-cert, PEM (also HOLEPLAN_TLS_KEY).
    #[arg(long)]
    tls_key: Option<String>,
    /// CA bundle, PEM: clients must present a certificate it signed (mutual TLS; also
    /// HOLEPLAN_TLS_CLIENT_CA).
    #[arg(long)]
    tls_client_ca: Option<String>,
    /// Any setting, as `NAME=VALUE` (the config file's names; repeatable; applied last).
    #[arg(long, value_name = "NAME=VALUE")]
    set: Vec<String>,
}

#[derive(clap::Args)]
pub(crate) struct ProbeArgs {
    /// http:// or https:// (with --ca, and --cert/--key for mutual TLS).
    #[arg(long, default_value = "http://127.0.0.1:8080/healthz")]
    url: String,
    #[arg(long, default_value_t = 3.0)]
    timeout_s: f64,
    #[command(flatten)]
    tls: TlsArgs,
}

#[derive(clap::Args)]
pub(crate) struct ClientArgs {
    #[command(flatten)]
    tls: TlsArgs,
    #[command(subcommand)]
    what: ClientCommand,
}

/// A cloud file sent to a server.
#[derive(clap::Args)]
pub(crate) struct CloudCall {
    cloud: PathBuf,
    #[arg(long, default_value = "http://127.0.0.1:50051")]
    server: String,
    /// Pinhole intrinsics fx,fy,cx,cy in pixels.
    #[arg(long)]
    intrinsics: Option<String>,
    /// Camera pose in the robot base frame: x,y,z,qx,qy,qz,qw (`plan` without it: the
    /// default camera pose).
    #[arg(long, allow_hyphen_values = true)]
    base_from_camera: Option<String>,
}

impl CloudCall {
    /// The cloud file as a wire sensor input, and the camera pose if one was given.
    fn load(
        &self,
    ) -> Result<(
        holeplan::service::proto::SensorInput,
        Option<holeplan::geometry::Iso3>,
    )> {
        let k = self
            .intrinsics
            .as_deref()
            .map(Intrinsics::parse)
            .transpose()?;
        let sensor = holeplan::service::client::sensor_from_file(&self.cloud, k)
            .with_context(|| format!("reading {}", self.cloud.display()))?;
        let b = self
            .base_from_camera
            .as_deref()
            .map(parse_pose)
            .transpose()?;
        Ok((sensor, b))
    }
}

/// TLS material of a client (an `https://` URL without `--ca` trusts no server).
#[derive(clap::Args, Clone, Default)]
pub(crate) struct TlsArgs {
    /// CA certificate (PEM) that signed the server's certificate.
    #[arg(long, global = true)]
    ca: Option<PathBuf>,
    /// Client certificate (PEM), for servers that require mutual TLS.
    #[arg(long, global = true)]
    cert: Option<PathBuf>,
    /// Private key (PEM) of `--cert`.
    #[arg(long, global = true)]
    key: Option<PathBuf>,
}

impl TlsArgs {
    pub(crate) fn load(&self) -> Result<Option<holeplan::service::tls::ClientTls>> {
        let s = |p: &Option<PathBuf>| p.as_ref().map(|p| p.to_string_lossy().into_owned());
        holeplan::service::tls::ClientTls::from_paths(
            s(&self.ca).as_deref(),
            s(&self.cert).as_deref(),
            s(&self.key).as_deref(),
        )
        .map_err(anyhow::Error::msg)
    }
}

#[derive(Subcommand)]
pub(crate) enum ClientCommand {
    /// DetectHoles on a cloud file.
    Detect {
        #[command(flatten)]
        input: CloudCall,
    },
    /// DetectHoles N times spread over several servers, with retries on another server when
    /// one refuses (UNAVAILABLE while draining) or its connection closes, as a gRPC client with
    /// retries behind a Kubernetes Service would; prints the tally and exits non-zero if any
    /// request was lost.
    Spread {
        cloud: PathBuf,
        /// Comma-separated server URLs.
        #[arg(long)]
        servers: String,
        #[arg(long, default_value_t = 200)]
        requests: usize,
        #[arg(long, default_value_t = 4)]
        concurrency: usize,
    },
    /// PlanInsertion on a cloud file; one JSON line per event.
    Plan {
        #[command(flatten)]
        input: CloudCall,
        /// NAME=VALUE,... over Baxter's untucked pose.
        #[arg(long, allow_hyphen_values = true)]
        joints: Option<String>,
        /// Deadline, milliseconds.
        #[arg(long)]
        timeout_ms: Option<u64>,
    },
}

pub(crate) fn serve(a: ServeArgs) -> Result<()> {
    use holeplan::service::config::ServeConfig;
    let mut cfg = match &a.config {
        Some(p) => ServeConfig::from_file(p)?,
        None => Default::default(),
    };
    cfg.apply_env(|k| std::env::var(k).ok())?;
    // The named flags are shorthands for `--set NAME=VALUE`, applied before the `--set`s.
    let named: Vec<String> = [
        ("grpc_addr", a.grpc_addr),
        ("http_addr", a.http_addr),
        ("workers", a.workers.map(|v| v.to_string())),
        ("queue_capacity", a.queue_capacity.map(|v| v.to_string())),
        ("log_format", a.log_format),
        ("tls_cert", a.tls_cert),
        ("tls_key", a.tls_key),
        ("tls_client_ca", a.tls_client_ca),
    ]
    .into_iter()
    .filter_map(|(name, v)| v.map(|v| format!("{name}={v}")))
    .chain(a.set)
    .collect();
    cfg.apply_assignments(&named)?;
    init_logging(&cfg.log_format);
    let rt = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()?;
    rt.block_on(holeplan::service::serve(cfg))
        .map_err(anyhow::Error::msg)?;
    Ok(())
}

pub(crate) fn probe_command(a: ProbeArgs) -> Result<()> {
    let ProbeArgs {
        url,
        timeout_s,
        tls,
    } = a;
    let code = probe(
        &url,
        std::time::Duration::from_secs_f64(timeout_s),
        tls.load()?,
    )?;
    if code != 200 {
        anyhow::bail!("{url} answered HTTP {code}");
    }
    out!("ok");
    Ok(())
}

pub(crate) fn client(c: ClientArgs) -> Result<()> {
    let rt = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()?;
    rt.block_on(run_client(c.what, c.tls.load()?))?;
    Ok(())
}

/// A minimal HTTP/1.1 GET returning the status code (over TLS for `https://`).
fn probe(
    url: &str,
    timeout: std::time::Duration,
    tls: Option<holeplan::service::tls::ClientTls>,
) -> Result<u16> {
    use std::io::{Read, Write};
    let (secure, rest) = if let Some(r) = url.strip_prefix("https://") {
        (true, r)
    } else if let Some(r) = url.strip_prefix("http://") {
        (false, r)
    } else {
        anyhow::bail!("--url must start with http:// or https://");
    };
    let (host, path) = rest.split_once('/').unwrap_or((rest, ""));
    let addr = std::net::ToSocketAddrs::to_socket_addrs(host)?
        .next()
        .with_context(|| format!("cannot resolve {host}"))?;
    let request = format!("GET /{path} HTTP/1.1\r\nHost: {host}\r\nConnection: close\r\n\r\n");
    let head: Vec<u8> = if secure {
        use tokio::io::{AsyncReadExt, AsyncWriteExt};
        let name = host.rsplit_once(':').map_or(host, |(h, _)| h);
        let name = name.trim_start_matches('[').trim_end_matches(']');
        let tls = tls.unwrap_or_default();
        let rt = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()?;
        rt.block_on(async {
            tokio::time::timeout(timeout, async {
                let mut s = holeplan::service::tls::connect_tls(addr, name, &tls)
                    .await
                    .map_err(anyhow::Error::msg)?;
                s.write_all(request.as_bytes()).await?;
                let mut head = [0u8; 12];
                s.read_exact(&mut head).await?;
                anyhow::Ok(head.to_vec())
            })
            .await
            .with_context(|| format!("{url}: no answer within {timeout:?}"))?
        })?
    } else {
        let mut s = std::net::TcpStream::connect_timeout(&addr, timeout)
            .with_context(|| format!("connecting to {host}"))?;
        s.set_read_timeout(Some(timeout))?;
        s.write_all(request.as_bytes())?;
        let mut head = [0u8; 12];
        s.read_exact(&mut head)?;
        head.to_vec()
    };
    let text = String::from_utf8_lossy(&head);
    text.get(9..12)
        .and_then(|c| c.parse().ok())
        .with_context(|| format!("{url}: not an HTTP response"))
}

fn init_logging(format: &str) {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info"));
    let b = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr);
    if format == "json" {
        let _ = b.json().try_init();
    } else {
        let _ = b.try_init();
    }
}

async fn run_client(
    what: ClientCommand,
    tls: Option<holeplan::service::tls::ClientTls>,
) -> Result<()> {
    match what {
        ClientCommand::Detect { input } => client_detect(input, tls).await,
        ClientCommand::Spread {
            cloud,
            servers,
            requests,
            concurrency,
        } => client_spread(cloud, &servers, requests, concurrency, tls).await,
        ClientCommand::Plan {
            input,
            joints,
            timeout_ms,
        } => client_plan(input, joints, timeout_ms, tls).await,
    }
}

/// DetectHoles once; prints the response's summary.
async fn client_detect(
    input: CloudCall,
    tls: Option<holeplan::service::tls::ClientTls>,
) -> Result<()> {
    use holeplan::service::client::{connect, pose_msg, status_json};
    use holeplan::service::proto;
    let (sensor, b) = input.load()?;
    let mut c = connect(&input.server, tls.as_ref()).await?;
    let req = proto::DetectRequest {
        sensor: Some(sensor),
        base_from_camera: b.as_ref().map(pose_msg),
        options: None,
    };
    match c.detect_holes(req).await {
        Ok(r) => {
            let r = r.into_inner();
            out!(
                "{}",
                serde_json::json!({
                    "request_id": r.request_id,
                    "points": r.points,
                    "holes": r.holes.iter().map(|h| serde_json::json!({
                        "id": h.id, "width_m": h.width_m, "score": h.score,
                        "reaching_point_camera": h.camera.as_ref().and_then(|g| g.reaching_point_pole.as_ref()).map(|v| [v.x, v.y, v.z]),
                    })).collect::<Vec<_>>(),
                    "candidates": r.candidates.len(),
                    "timings": r.timings.iter().map(|t| (t.stage.clone(), t.ms)).collect::<std::collections::BTreeMap<_, _>>(),
                })
            );
        }
        Err(s) => {
            out!("{}", status_json(&s));
            anyhow::bail!("DetectHoles failed: {:?}: {}", s.code(), s.message());
        }
    }
    Ok(())
}

/// DetectHoles `requests` times over several servers with retries; prints the tally.
async fn client_spread(
    cloud: PathBuf,
    servers: &str,
    requests: usize,
    concurrency: usize,
    tls: Option<holeplan::service::tls::ClientTls>,
) -> Result<()> {
    use holeplan::service::client::sensor_from_file;
    use holeplan::service::proto;
    let sensor =
        sensor_from_file(&cloud, None).with_context(|| format!("reading {}", cloud.display()))?;
    let urls: Vec<String> = servers.split(',').map(|s| s.trim().to_string()).collect();
    let mut clients = Vec::new();
    for u in &urls {
        let mut ep = tonic::transport::Endpoint::from_shared(u.clone())?
            .connect_timeout(std::time::Duration::from_secs(2));
        if tls.is_some() || u.starts_with("https://") {
            ep = ep.tls_config(tls.clone().unwrap_or_default().grpc_config())?;
        }
        let ch = ep.connect_lazy();
        clients.push(
            proto::insertion_planner_client::InsertionPlannerClient::new(ch)
                .max_decoding_message_size(256 << 20)
                .max_encoding_message_size(256 << 20),
        );
    }
    let next = std::sync::Arc::new(std::sync::atomic::AtomicUsize::new(0));
    let mut tasks = Vec::new();
    for _ in 0..concurrency.max(1) {
        let clients = clients.clone();
        let next = next.clone();
        let sensor = sensor.clone();
        let urls = urls.clone();
        tasks.push(tokio::spawn(async move {
            let mut tally: std::collections::BTreeMap<String, usize> = Default::default();
            loop {
                let i = next.fetch_add(1, std::sync::atomic::Ordering::SeqCst);
                if i >= requests {
                    break;
                }
                let mut outcome = "lost".to_string();
                // Retries with a growing back-off (50 ms, 100 ms, ... up to 400 ms): a
                // replica that drains refuses at once, and the survivor may be at capacity
                // for a moment while every client moves to it.
                for attempt in 0..(4 * clients.len()).max(6) {
                    let k = (i + attempt) % clients.len();
                    let mut c = clients[k].clone();
                    let req = proto::DetectRequest {
                        sensor: Some(sensor.clone()),
                        base_from_camera: None,
                        options: None,
                    };
                    match c.detect_holes(req).await {
                        Ok(_) => {
                            outcome = if attempt == 0 {
                                format!("ok {}", urls[k])
                            } else {
                                format!("ok after retry {}", urls[k])
                            };
                            break;
                        }
                        Err(s)
                            if matches!(
                                s.code(),
                                tonic::Code::Unavailable
                                    | tonic::Code::Unknown
                                    | tonic::Code::Cancelled
                                    | tonic::Code::ResourceExhausted
                            ) =>
                        {
                            *tally.entry(format!("refused {:?}", s.code())).or_default() += 1;
                            let backoff_ms = 50 * (attempt as u64 + 1).min(8);
                            tokio::time::sleep(std::time::Duration::from_millis(backoff_ms)).await;
                            continue;
                        }
                        Err(s) => {
                            outcome = format!("error {:?}", s.code());
                            break;
                        }
                    }
                }
                *tally.entry(outcome).or_default() += 1;
            }
            tally
        }));
    }
    let mut tally: std::collections::BTreeMap<String, usize> = Default::default();
    for t in tasks {
        for (k, v) in t.await? {
            *tally.entry(k).or_default() += v;
        }
    }
    let answered: usize = tally
        .iter()
        .filter(|(k, _)| k.starts_with("ok"))
        .map(|(_, v)| v)
        .sum();
    out!(
        "{}",
        serde_json::json!({"requests": requests, "answered": answered, "tally": tally})
    );
    if answered != requests {
        anyhow::bail!(
            "{} of {requests} requests were not answered",
            requests - answered
        );
    }
    Ok(())
}

/// PlanInsertion; prints each streamed event.
async fn client_plan(
    input: CloudCall,
    joints: Option<String>,
    timeout_ms: Option<u64>,
    tls: Option<holeplan::service::tls::ClientTls>,
) -> Result<()> {
    use holeplan::service::client::{connect, status_json};
    let (sensor, b) = input.load()?;
    let b = b.unwrap_or_else(holeplan::geometry::default_base_from_camera);
    let state = match &joints {
        Some(t) => holeplan::planning::state::RobotState::parse(t)?
            .over(&holeplan::planning::state::RobotState::baxter_untucked()),
        None => holeplan::planning::state::RobotState::baxter_untucked(),
    };
    let mut c = connect(&input.server, tls.as_ref()).await?;
    let mut req = tonic::Request::new(holeplan::service::client::plan_request(sensor, &state, &b));
    if let Some(ms) = timeout_ms {
        req.set_timeout(std::time::Duration::from_millis(ms));
    }
    let mut stream = match c.plan_insertion(req).await {
        Ok(s) => s.into_inner(),
        Err(s) => {
            out!("{}", status_json(&s));
            anyhow::bail!("PlanInsertion failed: {:?}: {}", s.code(), s.message());
        }
    };
    loop {
        match stream.message().await {
            Ok(Some(ev)) => out!("{}", event_json(&ev)),
            Ok(None) => break,
            Err(s) => {
                out!("{}", status_json(&s));
                anyhow::bail!("PlanInsertion failed: {:?}: {}", s.code(), s.message());
            }
        }
    }
    Ok(())
}

fn event_json(ev: &holeplan::service::proto::PlanEvent) -> serde_json::Value {
    use holeplan::service::proto::plan_event::Event;
    match &ev.event {
        Some(Event::Progress(p)) => serde_json::json!({"progress": {
            "stage": p.stage, "phase": if p.phase == 0 { "started" } else { "finished" }, "elapsed_ms": p.elapsed_ms}}),
        Some(Event::Holes(h)) => serde_json::json!({"holes": {
            "accepted": h.holes.iter().map(|x| serde_json::json!({"id": x.id, "width_m": x.width_m, "score": x.score})).collect::<Vec<_>>(),
            "candidates": h.candidates.len()}}),
        Some(Event::Trajectory(t)) => serde_json::json!({"trajectory": {
            "arm": t.arm, "chosen": t.chosen, "hole_id": t.hole_id, "joint_names": t.joint_names,
            "points": t.points.len(), "duration_s": t.duration_s,
            "segments": t.segments.iter().map(|s| serde_json::json!({"name": s.name, "first_point": s.first_point, "last_point": s.last_point})).collect::<Vec<_>>(),
            "gripper": t.gripper.as_ref().map(|g| serde_json::json!({"opening_m": g.opening_m, "position_percent": g.position_percent})),
            "check_passed": t.check.iter().all(|c| c.passed)}}),
        Some(Event::Summary(s)) => serde_json::json!({"summary": {
            "chosen_arm": s.chosen_arm, "chosen_hole": s.chosen_hole, "arm_reason": s.arm_reason,
            "request_id": s.request_id,
            "timings": s.timings.iter().map(|t| (t.stage.clone(), t.ms)).collect::<std::collections::BTreeMap<_, _>>()}}),
        None => serde_json::json!({}),
    }
}
