//! The `holeplan` command line: a thin layer over the library.

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::{Parser, Subcommand};

use holeplan::geometry::parse_pose;
use holeplan::perception::io::read_cloud;
use holeplan::{DetectOptions, Intrinsics, Viewpoint, detect};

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
    /// Detect through-holes in one cloud (PCD, PLY, or 16-bit depth PNG with --intrinsics).
    Detect(DetectArgs),
    /// Run the chain on the built-in synthetic scene and print what it found.
    Demo {
        /// Also write the SVG picture.
        #[arg(long)]
        svg: Option<PathBuf>,
    },
    /// Write synthetic scenes with ground truth: SEED.pcd (binary_compressed), SEED.ply and SEED.json.
    Synth(SynthArgs),
    /// Benchmarks (`perception`).
    Bench {
        #[command(subcommand)]
        what: BenchCommand,
    },
    /// Run the accuracy benchmark over synthetic scenes and the real scans; prints markdown.
    Eval(EvalArgs),
}

#[derive(Subcommand)]
enum BenchCommand {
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
    /// Write the per-hole outcomes as JSON.
    #[arg(long)]
    json: Option<PathBuf>,
}

#[derive(clap::Args)]
struct DetectArgs {
    cloud: PathBuf,
    /// Pinhole intrinsics fx,fy,cx,cy in pixels.
    #[arg(long)]
    intrinsics: Option<String>,
    /// Camera pose in the robot base frame: x,y,z,qx,qy,qz,qw.
    #[arg(long)]
    base_from_camera: Option<String>,
    /// Write an SVG picture of the detection.
    #[arg(long)]
    svg: Option<PathBuf>,
    /// Print JSON (the default; kept for scripts that pass it).
    #[arg(long)]
    json: bool,
}

fn main() -> Result<()> {
    let cli = Cli::parse();
    match cli.command {
        Command::Detect(a) => {
            let k = a.intrinsics.as_deref().map(Intrinsics::parse).transpose()?;
            let b = a.base_from_camera.as_deref().map(parse_pose).transpose()?;
            let opts = DetectOptions::default();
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
            println!("{}", serde_json::to_string_pretty(&det)?);
        }
        Command::Demo { svg } => {
            let (report, det) = holeplan::demo::run()?;
            if let Some(p) = svg {
                std::fs::write(&p, holeplan::perception::svg::render(&det))?;
            }
            println!("{}", serde_json::to_string_pretty(&report)?);
        }
        Command::Synth(a) => {
            std::fs::create_dir_all(&a.out)?;
            for seed in a.first_seed..a.first_seed + a.count {
                let scene = holeplan::synth::scene::generate(seed);
                let cloud = holeplan::synth::kinect::render(
                    &scene.target(),
                    &scene.camera(),
                    &holeplan::synth::kinect::KinectModel::default(),
                    seed,
                );
                let pcd = holeplan::perception::io::pcd::write_pcd(
                    &cloud,
                    holeplan::perception::io::pcd::PcdEncoding::BinaryCompressed,
                );
                std::fs::write(a.out.join(format!("{seed}.pcd")), pcd)?;
                let pts: Vec<([f64; 3], [u8; 3])> = cloud
                    .points
                    .iter()
                    .filter(|p| holeplan::perception::cloud::is_finite(p))
                    .map(|p| ([p[0] as f64, p[1] as f64, p[2] as f64], [200, 200, 200]))
                    .collect();
                std::fs::write(
                    a.out.join(format!("{seed}.ply")),
                    holeplan::perception::io::ply::write_colored_ply(&pts),
                )?;
                std::fs::write(
                    a.out.join(format!("{seed}.json")),
                    serde_json::to_string_pretty(&scene)?,
                )?;
                eprintln!("wrote scene {seed} ({} objects)", scene.objects.len());
            }
        }
        Command::Bench { what } => match what {
            BenchCommand::Perception { cloud, seed, reps } => {
                let r = match cloud {
                    Some(p) => holeplan::bench::bench_file(&p, reps).map_err(anyhow::Error::msg)?,
                    None => {
                        let scene = holeplan::synth::scene::generate(seed);
                        let c = holeplan::synth::kinect::render(
                            &scene.target(),
                            &scene.camera(),
                            &holeplan::synth::kinect::KinectModel::default(),
                            seed,
                        );
                        holeplan::bench::bench_cloud(
                            &format!("synthetic scene {seed} (640x480)"),
                            &c,
                            &Viewpoint::default(),
                            reps,
                            None,
                        )?
                    }
                };
                println!("{}", serde_json::to_string_pretty(&r)?);
            }
        },
        Command::Eval(a) => {
            let opts = DetectOptions::default();
            let r = holeplan::eval::evaluate_synthetic(a.scenes, a.first_seed, &opts);
            if a.scenes > 0 {
                println!("{}", holeplan::eval::synth_markdown(&r));
            }
            let rows: Vec<_> = holeplan::eval::SCANS
                .iter()
                .map(|c| holeplan::eval::evaluate_scan(&a.scans, c, &opts))
                .collect();
            println!("{}", holeplan::eval::scans_markdown(&rows));
            if let Some(p) = a.json {
                std::fs::write(p, serde_json::to_string_pretty(&r)?)?;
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
