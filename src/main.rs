//! The `holeplan` command line: a thin layer over the library.

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::{Parser, Subcommand};

use holeplan::geometry::parse_pose;
use holeplan::perception::io::read_cloud;
use holeplan::{DetectOptions, Intrinsics, Viewpoint, detect};

#[derive(Parser)]
#[command(name = "holeplan", version, about = "Through-hole detection and finger-insertion planning")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Detect through-holes in one cloud (PCD, PLY, or 16-bit depth PNG with --intrinsics).
    Detect(DetectArgs),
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
            let det = detect(&cloud, &opts, &Viewpoint { base_from_camera: b, hand_camera: None })?;
            if let Some(p) = a.svg {
                std::fs::write(&p, holeplan::perception::svg::render(&det))?;
            }
            let _ = a.json;
            println!("{}", serde_json::to_string_pretty(&det)?);
        }
    }
    Ok(())
}
