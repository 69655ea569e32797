//! The `holeplan` command line: a thin layer over the library.

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::{Parser, Subcommand};

use holeplan::geometry::parse_pose;
use holeplan::perception::io::read_cloud;
use holeplan::{DetectOptions, Intrinsics, Viewpoint, detect};

/// Prints a line on stdout; a reader that has gone (a closed pipe, as with `| head`) ends
/// the output quietly instead of panicking.
fn write_out(text: String) -> Result<()> {
    use std::io::Write;
    let mut out = std::io::stdout().lock();
    match writeln!(out, "{text}") {
        Err(e) if e.kind() == std::io::ErrorKind::BrokenPipe => std::process::exit(0),
        r => Ok(r?),
    }
}

macro_rules! out {
    ($($arg:tt)*) => {
        write_out(format!($($arg)*))?
    };
}

#[derive(Parser)]
#[command(
    name = "holeplan",
    version,
    about = "Through-hole detection and finger-insertion planning"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Run the planning service: gRPC (default 127.0.0.1:50051) and HTTP (127.0.0.1:8080).
    Serve(ServeArgs),
    /// Health probe for containers (no curl in the image): GET the URL, exit 0 on HTTP 200.
    Probe {
        /// http:// or https:// (with --ca, and --cert/--key for mutual TLS).
        #[arg(long, default_value = "http://127.0.0.1:8080/healthz")]
        url: String,
        #[arg(long, default_value_t = 3.0)]
        timeout_s: f64,
        #[command(flatten)]
        tls: TlsArgs,
    },
    /// Call a running server: `detect` prints the response, `plan` each streamed event, as
    /// JSON lines.
    Client(ClientArgs),
    /// Detect through-holes in one cloud (PCD, PLY, or 16-bit depth PNG with --intrinsics).
    Detect(DetectArgs),
    /// Run the chain on the built-in synthetic scene and print what it found.
    Demo {
        /// Also write the SVG picture.
        #[arg(long)]
        svg: Option<PathBuf>,
    },
    /// Plan the insertion of a finger through the best hole: JSON with the holes, the chosen hole
    /// and arm, the trajectory, its segments, the check report and timings.
    Plan(PlanArgs),
    /// Write synthetic scenes with ground truth: SEED.pcd (binary_compressed), SEED.ply and SEED.json.
    Synth(SynthArgs),
    /// Forward kinematics of an arm: link poses in the base frame, as JSON.
    Fk {
        #[arg(long, default_value = "left")]
        arm: String,
        /// Seven joint values s0,s1,e0,e1,w0,w1,w2 (radians).
        #[arg(long, allow_hyphen_values = true)]
        joints: String,
        /// Only this link (default: every link of the chain).
        #[arg(long)]
        link: Option<String>,
        /// Another URDF instead of the embedded Baxter.
        #[arg(long)]
        urdf: Option<PathBuf>,
    },
    /// Inverse kinematics of an arm for a tip pose in the base frame, as JSON.
    Ik {
        #[arg(long, default_value = "left")]
        arm: String,
        /// Target pose x,y,z,qx,qy,qz,qw of {arm}_gripper in the base frame.
        #[arg(long, allow_hyphen_values = true)]
        pose: String,
        /// Seed joint values (default: the middle of each range).
        #[arg(long, allow_hyphen_values = true)]
        seed: Option<String>,
        /// Time budget, milliseconds.
        #[arg(long, default_value_t = 5.0)]
        timeout_ms: f64,
        /// Leave the roll about the gripper's z axis free.
        #[arg(long)]
        free_roll: bool,
        #[arg(long)]
        urdf: Option<PathBuf>,
    },
    /// The gripper of an arm: passable cross-section and insertion tool frame, as JSON.
    Gripper {
        #[arg(long, default_value = "left")]
        arm: String,
        /// Each finger's travel from closed, metres (0 = closed, at most 0.0208).
        #[arg(long, default_value_t = 0.0)]
        opening_m: f64,
        /// Another URDF instead of the embedded Baxter.
        #[arg(long)]
        urdf: Option<PathBuf>,
    },
    /// Build Baxter's allowed-collision matrix from random samples and compare it with the
    /// hand-checked list of hpp-baxter's SRDF, as JSON.
    Acm {
        #[arg(long, default_value_t = 2000)]
        samples: usize,
    },
    /// Benchmarks (`perception`, `ik`, `plan`, `rrt`).
    Bench {
        #[command(subcommand)]
        what: BenchCommand,
    },
    /// Run the accuracy benchmark over synthetic scenes and the real scans; prints markdown.
    Eval(EvalArgs),
}

#[derive(Subcommand)]
enum BenchCommand {
    /// The TRAC-IK README protocol: random joint vectors within limits, FK, solve from the
    /// mid-range seed at 1e-5 with a 5 ms timeout; solve rate, mean and median microseconds.
    Ik {
        /// left, right or both.
        #[arg(long, default_value = "both")]
        arm: String,
        #[arg(long, default_value_t = 10_000)]
        samples: usize,
        #[arg(long, default_value_t = 5.0)]
        timeout_ms: f64,
        /// Solve for the insertion tool frame (closed fingers, 25 mm from the root) instead of
        /// `{arm}_gripper`.
        #[arg(long)]
        tool: bool,
        /// Another URDF instead of the embedded Baxter.
        #[arg(long)]
        urdf: Option<PathBuf>,
    },
    /// Load on a server: N concurrent clients for a duration with a 640x480 depth image;
    /// throughput, p50/p99 and outcomes by code, and the same work in-process, as JSON.
    Service {
        /// A running server; without it one is started in this process on loopback.
        #[arg(long)]
        server: Option<String>,
        #[arg(long, default_value_t = 1)]
        clients: usize,
        #[arg(long, default_value_t = 10.0)]
        duration_s: f64,
        /// PlanInsertion instead of DetectHoles.
        #[arg(long)]
        plan: bool,
        /// Per-request deadline, milliseconds.
        #[arg(long)]
        timeout_ms: Option<u64>,
        /// Skip the in-process comparison.
        #[arg(long)]
        no_in_process: bool,
        #[command(flatten)]
        tls: TlsArgs,
    },
    /// The soak: capacity measured first, then `--factor` x capacity offered open-loop for
    /// `--duration-s` with a deadline on every request; outcomes by code, p50/p99, the
    /// one-client p50 before and after, peak RSS; JSON, and a markdown table on stderr.
    Overload {
        /// A running server; without it one is started in this process on loopback.
        #[arg(long)]
        server: Option<String>,
        /// The server's pid, to read its peak RSS.
        #[arg(long)]
        server_pid: Option<u32>,
        #[arg(long, default_value_t = 2.0)]
        factor: f64,
        #[arg(long, default_value_t = 60.0)]
        duration_s: f64,
        #[arg(long, default_value_t = 500)]
        deadline_ms: u64,
        /// The server's HTTP address (host:port): during the open-loop phase, also send the
        /// hostile mix (unbounded plan options, compression bombs, slow headers and bodies,
        /// `--idle-connections` idle TCP connections per port) and report its outcomes.
        #[arg(long)]
        hostile_http: Option<String>,
        #[arg(long, default_value_t = 2000)]
        idle_connections: usize,
        #[command(flatten)]
        tls: TlsArgs,
    },
    /// Perception plus planning on the demo scene: per-stage median ms, as JSON.
    Plan {
        #[arg(long, default_value_t = 20)]
        reps: usize,
    },
    /// RRT-Connect on the 7-D problem shared with OMPL (range 2.485 rad, edges checked every
    /// 0.124 rad): solved count, median and p90 solve time, validity checks, per seed.
    Rrt {
        /// Problem JSON (default: the embedded copy of `data/bench/arm_problem.json`).
        #[arg(long)]
        problem: Option<PathBuf>,
        /// Number of seeds, from --first-seed on.
        #[arg(long, default_value_t = 5)]
        seeds: u64,
        #[arg(long, default_value_t = 1)]
        first_seed: u64,
        /// Per-query limit, seconds.
        #[arg(long, default_value_t = 10.0)]
        timeout_s: f64,
    },
    /// Per-stage median ms of detection over repeated runs, as JSON.
    Perception {
        /// Cloud file; without it, synthetic scene --seed (640x480) is used.
        #[arg(long)]
        cloud: Option<PathBuf>,
        /// Synthetic scene seed when no cloud is given.
        #[arg(long, default_value_t = holeplan::eval::BENCHMARK_FIRST_SEED)]
        seed: u64,
        /// Timed repetitions (after one warm-up).
        #[arg(long, default_value_t = 30)]
        reps: usize,
        /// Pinhole intrinsics fx,fy,cx,cy attached to the cloud (an unorganized cloud is
        /// organized through them instead of a fitted virtual camera).
        #[arg(long)]
        intrinsics: Option<String>,
    },
}

#[derive(clap::Args)]
struct SynthArgs {
    /// Output directory.
    #[arg(long, default_value = "synth_out")]
    out: PathBuf,
    /// Number of scenes.
    #[arg(long, default_value_t = 1)]
    count: u64,
    /// First seed.
    #[arg(long, default_value_t = holeplan::eval::BENCHMARK_FIRST_SEED)]
    first_seed: u64,
    /// Scenes of the insertion benchmark (`generate_insertion`) instead of the perception one.
    #[arg(long)]
    insertion: bool,
    /// Write the demo scene (as `demo.*`) instead.
    #[arg(long)]
    demo: bool,
    /// PCD encoding: ascii, binary or binary-compressed.
    #[arg(long, default_value = "binary-compressed")]
    pcd_encoding: String,
    /// The room of a perception scene: plain, floor, wall, higher-bench, platform or stacked
    /// (see `eval --variations`).
    #[arg(long, default_value = "plain")]
    variation: String,
}

#[derive(clap::Args)]
struct EvalArgs {
    /// Number of synthetic scenes.
    #[arg(long, default_value_t = 200)]
    scenes: usize,
    /// First seed (the benchmark set starts at 1000).
    #[arg(long, default_value_t = holeplan::eval::BENCHMARK_FIRST_SEED)]
    first_seed: u64,
    /// Directory of the real scans.
    #[arg(long, default_value = "data/scans")]
    scans: PathBuf,
    /// Write the per-hole outcomes as JSON (with `--variations`, every variation's report also
    /// goes to the same name with the extension `variations.json`).
    #[arg(long)]
    json: Option<PathBuf>,
    /// Also run the insertion benchmark over this many scenes (0: none).
    #[arg(long, default_value_t = 0)]
    insertion: usize,
    #[arg(long, default_value_t = holeplan::eval_insertion::INSERTION_FIRST_SEED)]
    insertion_first_seed: u64,
    /// Gripper opening of the insertion benchmark.
    #[arg(long, value_enum, default_value = "auto")]
    opening: holeplan::planning::plan::Opening,
    /// Write the insertion rows as JSON.
    #[arg(long)]
    insertion_json: Option<PathBuf>,
    /// For every hole of the insertion population the upper bound cannot reach, write
    /// SEED.why.ply (the scene and every candidate line tried, coloured by what became of it)
    /// and SEED.why.json into this directory.
    #[arg(long)]
    insertion_why: Option<PathBuf>,
    /// Also run the synthetic scenes in every room variation (floor, wall, higher table,
    /// platform, the holed object stacked on a box) and print one line per variation.
    #[arg(long)]
    variations: bool,
}

#[derive(clap::Args)]
struct DetectArgs {
    cloud: PathBuf,
    /// Pinhole intrinsics fx,fy,cx,cy in pixels.
    #[arg(long)]
    intrinsics: Option<String>,
    /// Camera pose in the robot base frame: x,y,z,qx,qy,qz,qw.
    #[arg(long, allow_hyphen_values = true)]
    base_from_camera: Option<String>,
    /// Write an SVG picture of the detection.
    #[arg(long)]
    svg: Option<PathBuf>,
    /// Print JSON (the default; kept for scripts that pass it).
    #[arg(long)]
    json: bool,
}

#[derive(clap::Args)]
struct ServeArgs {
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
}

#[derive(clap::Args)]
struct ClientArgs {
    #[command(flatten)]
    tls: TlsArgs,
    #[command(subcommand)]
    what: ClientCommand,
}

/// A cloud file sent to a server.
#[derive(clap::Args)]
struct CloudCall {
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
            .map_err(anyhow::Error::msg)?;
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
struct TlsArgs {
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
    fn load(&self) -> Result<Option<holeplan::service::tls::ClientTls>> {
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
enum ClientCommand {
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

#[derive(clap::Args)]
struct PlanArgs {
    cloud: PathBuf,
    /// Camera pose in the robot base frame: x,y,z,qx,qy,qz,qw.
    #[arg(long, allow_hyphen_values = true)]
    base_from_camera: String,
    /// Pinhole intrinsics fx,fy,cx,cy in pixels (depth PNG, or to organize a cloud).
    #[arg(long)]
    intrinsics: Option<String>,
    /// Joint positions NAME=VALUE,... over Baxter's untucked pose (extra joints are ignored).
    #[arg(long, allow_hyphen_values = true)]
    joints: Option<String>,
    #[arg(long, value_enum, default_value = "auto")]
    arm: holeplan::planning::plan::ArmChoice,
    #[arg(long, value_enum, default_value = "auto")]
    opening: holeplan::planning::plan::Opening,
    #[arg(long, value_enum, default_value = "pole")]
    reaching_point: holeplan::planning::plan::ReachingPoint,
    /// Plan only this hole id.
    #[arg(long)]
    hole: Option<usize>,
    #[arg(long, default_value_t = 1)]
    seed: u64,
    #[arg(long, default_value_t = 0.5)]
    velocity_scaling: f64,
    #[arg(long, default_value_t = 0.5)]
    acceleration_scaling: f64,
    #[arg(long, default_value_t = 0.10)]
    lift_height_m: f64,
    /// Write the detection picture.
    #[arg(long)]
    svg: Option<PathBuf>,
    /// Write the cloud (grey), the hole contour (red) and the tool path (green), base frame, as
    /// one coloured PLY.
    #[arg(long)]
    ply: Option<PathBuf>,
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

/// The server a bench talks to: the given URL, or one started in this process on loopback.
async fn bench_target(
    server: Option<String>,
) -> Result<(String, Option<holeplan::service::Running>)> {
    Ok(match server {
        Some(u) => (u, None),
        None => {
            let r = holeplan::service::start(holeplan::service::config::ServeConfig {
                grpc_addr: "127.0.0.1:0".into(),
                http_addr: "127.0.0.1:0".into(),
                ..Default::default()
            })
            .await
            .map_err(anyhow::Error::msg)?;
            (format!("http://{}", r.grpc_addr), Some(r))
        }
    })
}

/// Runs `bench` on a fresh multi-threaded runtime against the bench's server (see
/// [`bench_target`]), and stops the in-process server afterwards, whatever `bench` returned.
fn on_bench_target<T, F, Fut>(server: Option<String>, bench: F) -> Result<T>
where
    F: FnOnce(String) -> Fut,
    Fut: std::future::Future<Output = Result<T, String>>,
{
    let rt = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()?;
    rt.block_on(async {
        let (url, running) = bench_target(server).await?;
        let res = bench(url).await.map_err(anyhow::Error::msg);
        if let Some(r) = running {
            r.shutdown.cancel();
            let _ = r.done.await;
        }
        res
    })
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
    use holeplan::service::client::{connect, pose_msg, sensor_from_file, status_json};
    use holeplan::service::proto;
    match what {
        ClientCommand::Detect { input } => {
            let (sensor, b) = input.load()?;
            let mut c = connect(&input.server, tls.as_ref())
                .await
                .map_err(anyhow::Error::msg)?;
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
        }
        ClientCommand::Spread {
            cloud,
            servers,
            requests,
            concurrency,
        } => {
            let sensor = sensor_from_file(&cloud, None).map_err(anyhow::Error::msg)?;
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
                        for attempt in 0..(2 * clients.len()).max(3) {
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
                                    *tally.entry(format!("refused {:?}", s.code())).or_default() +=
                                        1;
                                    tokio::time::sleep(std::time::Duration::from_millis(50)).await;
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
        }
        ClientCommand::Plan {
            input,
            joints,
            timeout_ms,
        } => {
            let (sensor, b) = input.load()?;
            let b = b.unwrap_or_else(holeplan::geometry::default_base_from_camera);
            let state = match &joints {
                Some(t) => holeplan::planning::state::RobotState::parse(t)?
                    .over(&holeplan::planning::state::RobotState::baxter_untucked()),
                None => holeplan::planning::state::RobotState::baxter_untucked(),
            };
            let mut c = connect(&input.server, tls.as_ref())
                .await
                .map_err(anyhow::Error::msg)?;
            let mut req =
                tonic::Request::new(holeplan::service::client::plan_request(sensor, &state, &b));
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

fn load_model(urdf: Option<&std::path::Path>) -> Result<holeplan::robot::model::RobotModel> {
    Ok(match urdf {
        Some(p) => {
            let text =
                std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?;
            let meshes = holeplan::robot::urdf::MeshSource {
                directory: p.parent().map(|d| d.to_path_buf()),
            };
            holeplan::robot::urdf::model_from_urdf(&text, &meshes)?
        }
        None => holeplan::robot::urdf::baxter()?,
    })
}

fn arm_chain(
    model: &holeplan::robot::model::RobotModel,
    arm: &str,
) -> Result<holeplan::robot::fk::Kinematics> {
    if arm != "left" && arm != "right" {
        return Err(holeplan::robot::error::RobotError::UnknownArm(arm.to_string()).into());
    }
    Ok(holeplan::robot::fk::Kinematics::new(
        model,
        "base",
        &format!("{arm}_gripper"),
    )?)
}

fn parse_list(text: &str, what: &str) -> Result<Vec<f64>> {
    text.split(',')
        .map(|s| {
            s.trim()
                .parse::<f64>()
                .with_context(|| format!("{what}: {s:?} is not a number"))
        })
        .collect()
}

fn main() -> std::process::ExitCode {
    match run(Cli::parse()) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            // The message and its causes, without a backtrace: these are input errors.
            eprintln!("error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}

fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Command::Detect(a) => {
            let k = a.intrinsics.as_deref().map(Intrinsics::parse).transpose()?;
            let b = a.base_from_camera.as_deref().map(parse_pose).transpose()?;
            let opts = DetectOptions {
                keep_outlines: a.svg.is_some(),
                ..Default::default()
            };
            let cloud = read_cloud(&a.cloud, k, opts.max_points.0)
                .with_context(|| format!("reading {}", a.cloud.display()))?;
            let det = detect(
                &cloud,
                &opts,
                &Viewpoint {
                    base_from_camera: b,
                    hand_camera: None,
                },
            )?;
            if let Some(p) = a.svg {
                std::fs::write(&p, holeplan::perception::svg::render(&det))?;
            }
            let _ = a.json;
            out!("{}", serde_json::to_string_pretty(&det)?);
        }
        Command::Serve(a) => {
            let mut cfg = match &a.config {
                Some(p) => holeplan::service::config::ServeConfig::from_file(p)
                    .map_err(anyhow::Error::msg)?,
                None => Default::default(),
            };
            cfg.apply_env(|k| std::env::var(k).ok())
                .map_err(anyhow::Error::msg)?;
            if let Some(v) = a.grpc_addr {
                cfg.grpc_addr = v;
            }
            if let Some(v) = a.http_addr {
                cfg.http_addr = v;
            }
            if let Some(v) = a.workers {
                cfg.workers = v;
            }
            if let Some(v) = a.queue_capacity {
                cfg.queue_capacity = v;
            }
            if let Some(v) = a.log_format {
                cfg.log_format = v;
            }
            for (flag, field) in [
                (a.tls_cert, &mut cfg.tls_cert),
                (a.tls_key, &mut cfg.tls_key),
                (a.tls_client_ca, &mut cfg.tls_client_ca),
            ] {
                if flag.is_some() {
                    *field = flag;
                }
            }
            cfg.validate().map_err(anyhow::Error::msg)?;
            init_logging(&cfg.log_format);
            let rt = tokio::runtime::Builder::new_multi_thread()
                .enable_all()
                .build()?;
            rt.block_on(holeplan::service::serve(cfg))
                .map_err(anyhow::Error::msg)?;
        }
        Command::Probe {
            url,
            timeout_s,
            tls,
        } => {
            let code = probe(
                &url,
                std::time::Duration::from_secs_f64(timeout_s),
                tls.load()?,
            )?;
            if code != 200 {
                anyhow::bail!("{url} answered HTTP {code}");
            }
            out!("ok");
        }
        Command::Client(c) => {
            let rt = tokio::runtime::Builder::new_multi_thread()
                .enable_all()
                .build()?;
            rt.block_on(run_client(c.what, c.tls.load()?))?;
        }
        Command::Plan(a) => {
            use holeplan::planning::plan::{HoleChoice, PlanOptions, Planner};
            use holeplan::planning::state::RobotState;
            let k = a.intrinsics.as_deref().map(Intrinsics::parse).transpose()?;
            let base_from_camera = parse_pose(&a.base_from_camera).context("--base-from-camera")?;
            let state = match &a.joints {
                Some(t) => RobotState::parse(t)?.over(&RobotState::baxter_untucked()),
                None => RobotState::baxter_untucked(),
            };
            let dopts = DetectOptions {
                keep_outlines: a.svg.is_some(),
                ..Default::default()
            };
            let cloud = read_cloud(&a.cloud, k, dopts.max_points.0)
                .with_context(|| format!("reading {}", a.cloud.display()))?;
            let planner = Planner::new(std::sync::Arc::new(holeplan::robot::urdf::baxter()?));
            let opts = PlanOptions {
                arm: a.arm,
                opening: a.opening,
                reaching_point: a.reaching_point,
                hole: a.hole.map_or(HoleChoice::Best, HoleChoice::Index),
                seed: a.seed,
                velocity_scaling: a.velocity_scaling,
                acceleration_scaling: a.acceleration_scaling,
                lift_height_m: a.lift_height_m,
                ..Default::default()
            };
            let (det, result) = holeplan::pipeline::detect_and_plan(
                &planner,
                &cloud,
                base_from_camera,
                &state,
                &dopts,
                &opts,
            )?;
            if let Some(p) = &a.svg {
                std::fs::write(p, holeplan::perception::svg::render(&det))?;
            }
            if let (Some(p), Ok(o)) = (&a.ply, &result) {
                std::fs::write(
                    p,
                    holeplan::pipeline::scene_ply(
                        &planner,
                        &cloud,
                        &base_from_camera,
                        &det,
                        &o.plan,
                    ),
                )?;
            }
            let holes_json = serde_json::to_value(&det.holes)?;
            match result {
                Ok(o) => out!(
                    "{}",
                    serde_json::to_string_pretty(&serde_json::json!({
                        "ok": true,
                        "holes": holes_json,
                        "candidates": det.candidates.len(),
                        "perception_ms": det.timings_ms,
                        "plan": o.plan,
                        "alternatives": o.alternatives.len(),
                        "attempts": o.attempts,
                        "arm_reason": o.arm_reason,
                    }))?
                ),
                Err(e) => {
                    out!(
                        "{}",
                        serde_json::to_string_pretty(&serde_json::json!({
                            "ok": false,
                            "holes": holes_json,
                            "perception_ms": det.timings_ms,
                            "failure": e,
                        }))?
                    );
                    anyhow::bail!("no plan: {e}");
                }
            }
        }
        Command::Demo { svg } => {
            let (report, det) =
                holeplan::demo::run(svg.is_some()).map_err(|e| anyhow::anyhow!(e))?;
            if let Some(p) = svg {
                std::fs::write(&p, holeplan::perception::svg::render(&det))?;
            }
            out!("{}", serde_json::to_string_pretty(&report)?);
        }
        Command::Synth(a) => {
            std::fs::create_dir_all(&a.out)?;
            use holeplan::perception::io::pcd::PcdEncoding;
            let encoding = match a.pcd_encoding.as_str() {
                "ascii" => PcdEncoding::Ascii,
                "binary" => PcdEncoding::Binary,
                "binary-compressed" => PcdEncoding::BinaryCompressed,
                other => anyhow::bail!(
                    "--pcd-encoding {other:?}: expected ascii, binary or binary-compressed"
                ),
            };
            use holeplan::synth::scene::Variation;
            let variation = match a.variation.as_str() {
                "plain" => Variation::Plain,
                "floor" => Variation::Floor,
                "wall" => Variation::Wall,
                "higher-bench" => Variation::HigherBench,
                "platform" => Variation::Platform,
                "stacked" => Variation::Stacked,
                other => anyhow::bail!(
                    "--variation {other:?}: expected plain, floor, wall, higher-bench, platform or stacked"
                ),
            };
            let seeds: Vec<u64> = if a.demo {
                vec![0]
            } else {
                (a.first_seed..a.first_seed + a.count).collect()
            };
            for seed in seeds {
                let scene = if a.demo {
                    holeplan::synth::scene::demo_scene()
                } else if a.insertion {
                    holeplan::synth::scene::generate_insertion(seed)
                } else {
                    holeplan::synth::scene::generate_varied(seed, variation)
                };
                let cloud = scene.render(seed.max(1));
                let stem = if a.demo {
                    "demo".to_string()
                } else {
                    seed.to_string()
                };
                let pcd = holeplan::perception::io::pcd::write_pcd(&cloud, encoding);
                std::fs::write(a.out.join(format!("{stem}.pcd")), pcd)?;
                let pts: Vec<([f64; 3], [u8; 3])> = cloud
                    .points
                    .iter()
                    .filter(|p| holeplan::perception::cloud::is_finite(p))
                    .map(|p| ([p[0] as f64, p[1] as f64, p[2] as f64], [200, 200, 200]))
                    .collect();
                std::fs::write(
                    a.out.join(format!("{stem}.ply")),
                    holeplan::perception::io::ply::write_colored_ply(&pts),
                )?;
                std::fs::write(
                    a.out.join(format!("{stem}.json")),
                    serde_json::to_string_pretty(&scene)?,
                )?;
                eprintln!("wrote scene {seed} ({} objects)", scene.objects.len());
            }
        }
        Command::Fk {
            arm,
            joints,
            link,
            urdf,
        } => {
            let model = load_model(urdf.as_deref())?;
            let k = arm_chain(&model, &arm)?;
            let q = parse_list(&joints, "joints")?;
            let poses = k.link_poses(&q)?;
            let mut names = k.link_names.clone();
            names.push(format!("{arm}_gripper"));
            let out: Vec<serde_json::Value> = names
                .iter()
                .zip(&poses)
                .filter(|(n, _)| link.as_deref().is_none_or(|l| l == n.as_str()))
                .map(|(n, p)| serde_json::json!({"link": n, "base_from_link": holeplan::geometry::PoseJson::from(p)}))
                .collect();
            if out.is_empty() {
                anyhow::bail!(
                    "link {:?} is not on the {arm} arm's chain (links: {})",
                    link.unwrap_or_default(),
                    names.join(", ")
                );
            }
            out!(
                "{}",
                serde_json::to_string_pretty(
                    &serde_json::json!({"arm": arm, "joints": k.joint_names, "positions_rad": q, "links": out})
                )?
            );
        }
        Command::Ik {
            arm,
            pose,
            seed,
            timeout_ms,
            free_roll,
            urdf,
        } => {
            let model = load_model(urdf.as_deref())?;
            let k = arm_chain(&model, &arm)?;
            let target = parse_pose(&pose)?;
            let seed = match seed {
                Some(s) => parse_list(&s, "seed")?,
                None => k.mid_range(),
            };
            let opts = holeplan::robot::ik::IkOptions {
                timeout_s: timeout_ms / 1e3,
                free_axis_in_tool: free_roll.then(holeplan::geometry::Vec3::z),
                ..Default::default()
            };
            let sol = holeplan::robot::ik::solve(&k, &target, &seed, &opts)?;
            out!(
                "{}",
                serde_json::to_string_pretty(
                    &serde_json::json!({"arm": arm, "joints": k.joint_names, "solution": sol})
                )?
            );
        }
        Command::Gripper {
            arm,
            opening_m,
            urdf,
        } => {
            let model = load_model(urdf.as_deref())?;
            let cs = holeplan::robot::gripper::cross_section(&model, &arm, opening_m)?;
            let tool = holeplan::robot::gripper::tool_in_tip(
                &model,
                &arm,
                opening_m,
                holeplan::robot::gripper::DEFAULT_TOOL_DISTANCE_M,
            )?;
            out!(
                "{}",
                serde_json::to_string_pretty(
                    &serde_json::json!({"cross_section": cs, "gripper_from_tool": holeplan::geometry::PoseJson::from(&tool)})
                )?
            );
        }
        Command::Acm { samples } => {
            use holeplan::robot::collision::{
                AllowReason, BAXTER_SRDF, CollisionModel, srdf_disabled_pairs,
            };
            let model = holeplan::robot::urdf::baxter()?;
            let t = std::time::Instant::now();
            let cm = CollisionModel::new(&model, samples, 3);
            let build_ms = t.elapsed().as_secs_f64() * 1e3;
            let name = |l: usize| model.links[l].name.clone();
            let ours: std::collections::BTreeSet<(String, String)> = cm
                .allowed
                .iter()
                .map(|&(a, b, _)| {
                    let (x, y) = (name(a), name(b));
                    if x < y { (x, y) } else { (y, x) }
                })
                .collect();
            let geometric: std::collections::BTreeSet<String> = model
                .links
                .iter()
                .filter(|l| !l.collisions.is_empty())
                .map(|l| l.name.clone())
                .collect();
            let srdf: std::collections::BTreeSet<(String, String)> =
                srdf_disabled_pairs(BAXTER_SRDF)
                    .into_iter()
                    .filter(|p| geometric.contains(&p.0) && geometric.contains(&p.1))
                    .map(|p| if p.0 < p.1 { (p.0, p.1) } else { (p.1, p.0) })
                    .collect();
            let both = ours.intersection(&srdf).count();
            let count = |r: AllowReason| cm.allowed.iter().filter(|x| x.2 == r).count();
            out!(
                "{}",
                serde_json::to_string_pretty(&serde_json::json!({
                    "samples": samples,
                    "build_ms": build_ms,
                    "links_with_geometry": geometric.len(),
                    "allowed_pairs": ours.len(),
                    "by_reason": {"adjacent": count(AllowReason::Adjacent), "default": count(AllowReason::Default), "never": count(AllowReason::Never), "always": count(AllowReason::Always)},
                    "checked_shape_pairs": cm.checked_pairs(),
                    "srdf_pairs_between_links_with_geometry": srdf.len(),
                    "in_both": both,
                    "ours_not_in_srdf": ours.difference(&srdf).cloned().collect::<Vec<_>>(),
                    "srdf_not_in_ours": srdf.difference(&ours).cloned().collect::<Vec<_>>(),
                }))?
            );
        }
        Command::Bench { what } => match what {
            BenchCommand::Ik {
                arm,
                samples,
                timeout_ms,
                tool,
                urdf,
            } => {
                let model = load_model(urdf.as_deref())?;
                let arms: Vec<&str> = match arm.as_str() {
                    "both" => vec!["left", "right"],
                    a => vec![a],
                };
                let mut out = Vec::new();
                for a in arms {
                    let k = arm_chain(&model, a)?;
                    let (frame, tool_pose) = if tool {
                        let t = holeplan::robot::gripper::tool_in_tip(
                            &model,
                            a,
                            0.0,
                            holeplan::robot::gripper::DEFAULT_TOOL_DISTANCE_M,
                        )?;
                        (format!("base -> {a} insertion tool frame"), t)
                    } else {
                        (
                            format!("base -> {a}_gripper"),
                            holeplan::geometry::Iso3::identity(),
                        )
                    };
                    let opts = holeplan::robot::ik::IkOptions {
                        timeout_s: timeout_ms / 1e3,
                        tool: tool_pose,
                        ..Default::default()
                    };
                    out.push(holeplan::robot::ik::bench(&k, &frame, samples, &opts, 42));
                }
                out!("{}", serde_json::to_string_pretty(&out)?);
            }
            BenchCommand::Service {
                server,
                clients,
                duration_s,
                plan,
                timeout_ms,
                no_in_process,
                tls,
            } => {
                use holeplan::service::load;
                let tls = tls.load()?;
                let d = std::time::Duration::from_secs_f64(duration_s);
                let service = on_bench_target(server, |url| async move {
                    load::run_load(
                        &url,
                        tls.as_ref(),
                        clients,
                        d,
                        plan,
                        timeout_ms.map(std::time::Duration::from_millis),
                    )
                    .await
                })?;
                let threads =
                    clients.min(std::thread::available_parallelism().map_or(2, |n| n.get()));
                let in_process =
                    (!no_in_process && !plan).then(|| load::run_in_process(threads, d));
                let report = load::ServiceBench {
                    method: if plan { "PlanInsertion" } else { "DetectHoles" }.into(),
                    input: "demo scene, 640x480 u16 depth image".into(),
                    p50_ratio: in_process.as_ref().map(|l| service.p50_ms / l.p50_ms),
                    throughput_ratio: in_process
                        .as_ref()
                        .map(|l| service.throughput_per_s / l.throughput_per_s),
                    service,
                    in_process,
                };
                out!("{}", serde_json::to_string_pretty(&report)?);
            }
            BenchCommand::Overload {
                server,
                server_pid,
                factor,
                duration_s,
                deadline_ms,
                hostile_http,
                idle_connections,
                tls,
            } => {
                use holeplan::service::load;
                let tls = tls.load()?;
                anyhow::ensure!(
                    factor.is_finite() && factor > 0.0,
                    "--factor must be positive"
                );
                let duration = std::time::Duration::from_secs_f64(duration_s);
                let report = on_bench_target(server, |url| async move {
                    let hostile = hostile_http.map(|http_addr| load::HostileTargets {
                        http_addr,
                        grpc_addr: url.trim_start_matches("http://").to_string(),
                        idle_connections,
                    });
                    let (overload, hostile) = tokio::join!(
                        load::run_overload(
                            &url,
                            tls.as_ref(),
                            factor,
                            duration,
                            std::time::Duration::from_millis(deadline_ms),
                            server_pid,
                        ),
                        async {
                            let Some(h) = &hostile else { return Ok(None) };
                            // Warm-up, baseline and capacity come first (17 s).
                            tokio::time::sleep(std::time::Duration::from_secs(17)).await;
                            load::run_hostile(h, tls.as_ref(), duration).await.map(Some)
                        }
                    );
                    Ok::<_, String>((overload?, hostile?))
                })?;
                let (report, hostile) = report;
                eprintln!("{}", load::overload_table(&report));
                if let Some(h) = &hostile {
                    eprintln!("{}", serde_json::to_string_pretty(h)?);
                }
                out!(
                    "{}",
                    serde_json::to_string_pretty(
                        &serde_json::json!({"overload": report, "hostile": hostile})
                    )?
                );
            }
            BenchCommand::Plan { reps } => {
                let r = holeplan::bench::bench_plan(reps).map_err(anyhow::Error::msg)?;
                out!("{}", serde_json::to_string_pretty(&r)?);
            }
            BenchCommand::Rrt {
                problem,
                seeds,
                first_seed,
                timeout_s,
            } => {
                use holeplan::planning::arm_problem::{ARM_PROBLEM_JSON, ArmProblem, bench};
                let text = match problem {
                    Some(p) => std::fs::read_to_string(&p)
                        .with_context(|| format!("reading {}", p.display()))?,
                    None => ARM_PROBLEM_JSON.to_string(),
                };
                let p = ArmProblem::from_json(&text).map_err(anyhow::Error::msg)?;
                let seeds: Vec<u64> = (first_seed..first_seed + seeds).collect();
                let runs = bench(&p, &seeds, timeout_s);
                out!("{}", serde_json::to_string_pretty(&runs)?);
            }
            BenchCommand::Perception {
                cloud,
                seed,
                reps,
                intrinsics,
            } => {
                let k = intrinsics
                    .as_deref()
                    .map(holeplan::perception::cloud::Intrinsics::parse)
                    .transpose()?;
                let r = match cloud {
                    Some(p) => {
                        holeplan::bench::bench_file(&p, k, reps).map_err(anyhow::Error::msg)?
                    }
                    None => {
                        let scene = holeplan::synth::scene::generate(seed);
                        let c = scene.render(seed);
                        holeplan::bench::bench_cloud(
                            &format!("synthetic scene {seed} (640x480)"),
                            &c,
                            &Viewpoint::default(),
                            reps,
                            None,
                        )?
                    }
                };
                out!("{}", serde_json::to_string_pretty(&r)?);
            }
        },
        Command::Eval(a) => {
            let opts = DetectOptions::default();
            let r = holeplan::eval::evaluate_synthetic(a.scenes, a.first_seed, &opts);
            if a.scenes > 0 {
                out!("{}", holeplan::eval::synth_markdown(&r));
            }
            if a.variations && a.scenes > 0 {
                let mut reports = vec![r.clone()];
                for v in holeplan::synth::scene::Variation::ALL.into_iter().skip(1) {
                    reports.push(holeplan::eval::evaluate_synthetic_varied(
                        a.scenes,
                        a.first_seed,
                        &opts,
                        v,
                    ));
                }
                out!(
                    "Per room variation (the same seeds):\n\n{}",
                    holeplan::eval::variations_markdown(&reports)
                );
                if let Some(p) = &a.json {
                    std::fs::write(
                        p.with_extension("variations.json"),
                        serde_json::to_string_pretty(&reports)?,
                    )?;
                }
            }
            let rows: Vec<_> = holeplan::eval::SCANS
                .iter()
                .map(|c| holeplan::eval::evaluate_scan(&a.scans, c, &opts))
                .collect();
            out!("{}", holeplan::eval::scans_markdown(&rows));
            if let Some(p) = a.json {
                std::fs::write(p, serde_json::to_string_pretty(&r)?)?;
            }
            if a.insertion > 0 {
                let opts = holeplan::planning::plan::PlanOptions {
                    opening: a.opening,
                    ..Default::default()
                };
                let rows = holeplan::eval_insertion::evaluate_explained(
                    a.insertion,
                    a.insertion_first_seed,
                    &opts,
                    a.insertion_why.as_deref(),
                )?;
                out!("{}", holeplan::eval_insertion::markdown(&rows));
                if let Some(p) = a.insertion_json {
                    std::fs::write(p, serde_json::to_string_pretty(&rows)?)?;
                }
            }
            let failed: Vec<&str> = rows
                .iter()
                .filter(|r| !r.ok)
                .map(|r| r.file.as_str())
                .collect();
            if !failed.is_empty() {
                anyhow::bail!("scan checks failed: {}", failed.join(", "));
            }
        }
    }
    Ok(())
}
