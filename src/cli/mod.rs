//! The `holeplan` command line: argument parsing and one module per command group, each a
//! thin layer over the library (`chain`: detect and plan; `service`: serve, probe, client;
//! `robot`: fk, ik, gripper, acm; `bench`; `harness`: demo, synth, eval).

use anyhow::Result;
use clap::{Parser, Subcommand};

/// Prints a line on stdout; a reader that has gone (a closed pipe, as with `| head`) ends
/// the output quietly instead of panicking.
pub(crate) fn write_out(text: String) -> Result<()> {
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

mod bag;
mod bench;
mod chain;
mod harness;
mod progress;
mod robot;
mod service;

#[derive(Parser)]
#[command(
    name = "holeplan",
    version,
    about = "Through-hole detection and finger-insertion planning"
)]
pub(crate) struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Run the planning service: gRPC (default 127.0.0.1:50051) and HTTP (127.0.0.1:8080).
    Serve(service::ServeArgs),
    /// Health probe for containers (no curl in the image): GET the URL, exit 0 on HTTP 200.
    Probe(service::ProbeArgs),
    /// Call a running server: `detect` prints the response, `plan` each streamed event, as
    /// JSON lines.
    Client(service::ClientArgs),
    /// Detect through-holes in one cloud (PCD, PLY, or 16-bit depth PNG with --intrinsics).
    Detect(chain::DetectArgs),
    /// Run the chain on the built-in synthetic scene and print what it found.
    Demo(harness::DemoArgs),
    /// Plan the insertion of a finger through the best hole: JSON with the holes, the chosen hole
    /// and arm, the trajectory, its segments, the check report and timings.
    Plan(chain::PlanArgs),
    /// Write synthetic scenes with ground truth: SEED.pcd (binary_compressed), SEED.ply and SEED.json.
    Synth(harness::SynthArgs),
    /// Forward kinematics of an arm: link poses in the base frame, as JSON.
    Fk(robot::FkArgs),
    /// Inverse kinematics of an arm for a tip pose in the base frame, as JSON.
    Ik(robot::IkArgs),
    /// The gripper of an arm: passable cross-section and insertion tool frame, as JSON.
    Gripper(robot::GripperArgs),
    /// Build Baxter's allowed-collision matrix from random samples and compare it with the
    /// hand-checked list of hpp-baxter's SRDF, as JSON.
    Acm(robot::AcmArgs),
    /// Benchmarks (`perception`, `ik`, `plan`, `rrt`).
    Bench {
        #[command(subcommand)]
        what: bench::BenchCommand,
    },
    /// Run the accuracy benchmark over synthetic scenes and the real scans; prints markdown.
    Eval(harness::EvalArgs),
}

/// Runs one parsed command.
pub(crate) fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Command::Serve(a) => service::serve(a),
        Command::Probe(a) => service::probe_command(a),
        Command::Client(a) => service::client(a),
        Command::Detect(a) => chain::detect_command(a),
        Command::Demo(a) => harness::demo(a),
        Command::Plan(a) => chain::plan(a),
        Command::Synth(a) => harness::synth(a),
        Command::Fk(a) => robot::fk(a),
        Command::Ik(a) => robot::ik(a),
        Command::Gripper(a) => robot::gripper(a),
        Command::Acm(a) => robot::acm(a),
        Command::Bench { what } => bench::run(what),
        Command::Eval(a) => harness::eval(a),
    }
}
