//! `bench`: perception, IK, planning, RRT and service benchmarks, as JSON.

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Subcommand;

use holeplan::Viewpoint;

use super::robot::{arm_chain, load_model};
use super::service::TlsArgs;
use super::write_out;

#[derive(Subcommand)]
pub(crate) enum BenchCommand {
    /// The TRAC-IK README protocol: random joint vectors within limits, FK, solve from the
    /// mid-range seed at 1e-5 with a 5 ms timeout; solve rate, mean and median microseconds.
    Ik(IkBench),
    /// Load on a server: N concurrent clients for a duration with a 640x480 depth image;
    /// throughput, p50/p99 and outcomes by code, and the same work in-process, as JSON.
    Service(ServiceBench),
    /// The soak: capacity measured first, then `--factor` x capacity offered open-loop for
    /// `--duration-s` with a deadline on every request; outcomes by code, p50/p99, the
    /// one-client p50 before and after, peak RSS; JSON, and a markdown table on stderr.
    Overload(OverloadBench),
    /// Perception plus planning on the demo scene: per-stage median ms, as JSON.
    Plan(PlanBench),
    /// RRT-Connect on the 7-D problem shared with OMPL (range 2.485 rad, edges checked every
    /// 0.124 rad): solved count, median and p90 solve time, validity checks, per seed.
    Rrt(RrtBench),
    /// Per-stage median ms of detection over repeated runs, as JSON.
    Perception(PerceptionBench),
    /// A bag's frames one after another: per-frame median and total ms of reading and
    /// decoding, detection and the JSON line, as JSON.
    Bag(BagBench),
}

#[derive(clap::Args)]
pub(crate) struct BagBench {
    /// A .bag or .mcap file.
    bag: PathBuf,
    #[command(flatten)]
    frames: super::bag::BagArgs,
    /// Pinhole intrinsics fx,fy,cx,cy (else the bag's CameraInfo).
    #[arg(long)]
    intrinsics: Option<String>,
}

#[derive(clap::Args)]
pub(crate) struct IkBench {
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
}

#[derive(clap::Args)]
pub(crate) struct ServiceBench {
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
}

#[derive(clap::Args)]
pub(crate) struct OverloadBench {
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
}

#[derive(clap::Args)]
pub(crate) struct PlanBench {
    #[arg(long, default_value_t = 20)]
    reps: usize,
}

#[derive(clap::Args)]
pub(crate) struct RrtBench {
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
}

#[derive(clap::Args)]
pub(crate) struct PerceptionBench {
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
}

pub(crate) fn run(what: BenchCommand) -> Result<()> {
    match what {
        BenchCommand::Ik(a) => ik(a),
        BenchCommand::Service(a) => service(a),
        BenchCommand::Overload(a) => overload(a),
        BenchCommand::Plan(a) => plan(a),
        BenchCommand::Rrt(a) => rrt(a),
        BenchCommand::Perception(a) => perception(a),
        BenchCommand::Bag(a) => {
            let k = a
                .intrinsics
                .as_deref()
                .map(holeplan::Intrinsics::parse)
                .transpose()?;
            super::bag::bench(&a.bag, &a.frames, k)
        }
    }
}

fn ik(a: IkBench) -> Result<()> {
    let IkBench {
        arm,
        samples,
        timeout_ms,
        tool,
        urdf,
    } = a;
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
    Ok(())
}

fn service(a: ServiceBench) -> Result<()> {
    let ServiceBench {
        server,
        clients,
        duration_s,
        plan,
        timeout_ms,
        no_in_process,
        tls,
    } = a;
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
    let threads = clients.min(std::thread::available_parallelism().map_or(2, |n| n.get()));
    let in_process = (!no_in_process && !plan).then(|| load::run_in_process(threads, d));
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
    Ok(())
}

fn overload(a: OverloadBench) -> Result<()> {
    let OverloadBench {
        server,
        server_pid,
        factor,
        duration_s,
        deadline_ms,
        hostile_http,
        idle_connections,
        tls,
    } = a;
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
        serde_json::to_string_pretty(&serde_json::json!({"overload": report, "hostile": hostile}))?
    );
    Ok(())
}

fn plan(a: PlanBench) -> Result<()> {
    let PlanBench { reps } = a;
    let r = holeplan::bench::bench_plan(reps).map_err(anyhow::Error::msg)?;
    out!("{}", serde_json::to_string_pretty(&r)?);
    Ok(())
}

fn rrt(a: RrtBench) -> Result<()> {
    let RrtBench {
        problem,
        seeds,
        first_seed,
        timeout_s,
    } = a;
    use holeplan::planning::arm_problem::{ARM_PROBLEM_JSON, ArmProblem, bench};
    let text = match problem {
        Some(p) => {
            std::fs::read_to_string(&p).with_context(|| format!("reading {}", p.display()))?
        }
        None => ARM_PROBLEM_JSON.to_string(),
    };
    let p = ArmProblem::from_json(&text)?;
    let seeds: Vec<u64> = (first_seed..first_seed + seeds).collect();
    let runs = bench(&p, &seeds, timeout_s);
    out!("{}", serde_json::to_string_pretty(&runs)?);
    Ok(())
}

fn perception(a: PerceptionBench) -> Result<()> {
    let PerceptionBench {
        cloud,
        seed,
        reps,
        intrinsics,
    } = a;
    let k = intrinsics
        .as_deref()
        .map(holeplan::perception::cloud::Intrinsics::parse)
        .transpose()?;
    let r = match cloud {
        Some(p) => holeplan::bench::bench_file(&p, k, reps).map_err(anyhow::Error::msg)?,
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
    Ok(())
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
