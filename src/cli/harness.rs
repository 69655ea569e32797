//! `demo`, `synth` and `eval`: the built-in scene, the scene generator and the benchmarks of
//! accuracy and insertion success.

use std::path::PathBuf;

use anyhow::Result;

use holeplan::DetectOptions;

use super::write_out;

#[derive(clap::Args)]
pub(crate) struct DemoArgs {
    /// Also write the SVG picture.
    #[arg(long)]
    svg: Option<PathBuf>,
}

#[derive(clap::Args)]
pub(crate) struct SynthArgs {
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
pub(crate) struct EvalArgs {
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
    /// One of: closed, one-finger, auto.
    #[arg(long, default_value = "auto")]
    opening: holeplan::planning::plan::Opening,
    /// What follows the insertion: hook (the lift) or cage (after a one-finger insertion, close
    /// the gripper round the rim, then lift; the plan carries the caging certificate).
    /// One of: hook, cage.
    #[arg(long, default_value = "hook")]
    grasp: holeplan::planning::plan::Grasp,
    /// The finger's least pitch above the horizontal at the end of the lift, degrees (a lower
    /// finger turns tip up about the gripper's base as it lifts; 0: a straight lift).
    #[arg(long, default_value_t = holeplan::planning::plan::PlanOptions::default().lift_tip_up_deg)]
    lift_tip_up_deg: f64,
    /// The finger's steepest downward pitch over the lift (its entry or the lift's end), degrees:
    /// the goal search goes on past a plan whose finger points lower for one that does not (90:
    /// the first plan).
    #[arg(long, default_value_t = holeplan::planning::plan::PlanOptions::default().max_lift_droop_deg)]
    max_lift_droop_deg: f64,
    /// Write the insertion rows as JSON.
    #[arg(long)]
    insertion_json: Option<PathBuf>,
    /// For every hole of the insertion population the upper bound cannot reach, write
    /// SEED.why.ply (the scene and every candidate line tried, coloured by what became of it)
    /// and SEED.why.json into this directory.
    #[arg(long)]
    insertion_why: Option<PathBuf>,
    /// Also replay every plan of the insertion benchmark in the rigid-body simulator on the
    /// true scene and report whether the object is hooked (a few seconds per plan).
    #[arg(long)]
    physics: bool,
    /// With --physics: the gripper touches the object's convex decomposition (which bulges
    /// past the surface by up to a voxel) instead of its true mesh.
    #[arg(long)]
    physics_touch_decomposition: bool,
    /// With --physics: the true mesh the gripper touches is simplified to within this distance
    /// of its faces' planes before the replay, millimetres (0: every triangle kept, at several
    /// times the cost).
    #[arg(long, default_value_t = holeplan::physics::TRUE_MESH_TOLERANCE_M * 1e3)]
    physics_mesh_tolerance_mm: f64,
    /// Also run the synthetic scenes in every room variation (floor, wall, higher table,
    /// platform, the holed object stacked on a box) and print one line per variation.
    #[arg(long)]
    variations: bool,
    /// Perceive with `HoleOptions::depth_from_shadows` on: missing pixels inside a loop that
    /// the projector's shadow puts behind it count as seen through (off by default; the
    /// insertion benchmark always runs with the defaults).
    #[arg(long)]
    depth_from_shadows: bool,
}

pub(crate) fn demo(a: DemoArgs) -> Result<()> {
    let DemoArgs { svg } = a;
    let (report, det) = holeplan::demo::run(svg.is_some()).map_err(|e| anyhow::anyhow!(e))?;
    if let Some(p) = svg {
        std::fs::write(&p, holeplan::perception::svg::render(&det, None))?;
    }
    out!("{}", serde_json::to_string_pretty(&report)?);
    Ok(())
}

pub(crate) fn synth(a: SynthArgs) -> Result<()> {
    std::fs::create_dir_all(&a.out)?;
    use holeplan::perception::io::pcd::PcdEncoding;
    let encoding = match a.pcd_encoding.as_str() {
        "ascii" => PcdEncoding::Ascii,
        "binary" => PcdEncoding::Binary,
        "binary-compressed" => PcdEncoding::BinaryCompressed,
        other => {
            anyhow::bail!("--pcd-encoding {other:?}: expected ascii, binary or binary-compressed")
        }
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
    let mut progress = super::progress::Progress::new("scenes", Some(seeds.len()));
    let quiet = progress.is_on();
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
        if quiet {
            progress.step();
        } else {
            eprintln!("wrote scene {seed} ({} objects)", scene.objects.len());
        }
    }
    Ok(())
}

pub(crate) fn eval(a: EvalArgs) -> Result<()> {
    let mut opts = DetectOptions::default();
    opts.hole.depth_from_shadows = a.depth_from_shadows;
    let rooms = if a.variations {
        holeplan::synth::scene::Variation::ALL.len()
    } else {
        1
    };
    let _progress = super::progress::Watch::counter(
        "scenes",
        a.scenes * rooms + a.insertion,
        &holeplan::eval::SCENES_DONE,
    );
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
        let tolerance_mm = a.physics_mesh_tolerance_mm;
        if !(tolerance_mm.is_finite() && tolerance_mm >= 0.0) {
            anyhow::bail!(
                "--physics-mesh-tolerance-mm {tolerance_mm}: expected a distance of 0 or more, millimetres"
            );
        }
        let opts = holeplan::planning::plan::PlanOptions {
            opening: a.opening,
            grasp: a.grasp,
            lift_tip_up_deg: a.lift_tip_up_deg,
            max_lift_droop_deg: a.max_lift_droop_deg,
            ..Default::default()
        };
        let rows = holeplan::eval_insertion::evaluate_explained(
            a.insertion,
            a.insertion_first_seed,
            &opts,
            a.insertion_why.as_deref(),
            a.physics
                .then(|| holeplan::physics::PhysicsOptions {
                    gripper_touches_true_mesh: !a.physics_touch_decomposition,
                    true_mesh_tolerance_m: tolerance_mm * 1e-3,
                    ..Default::default()
                })
                .as_ref(),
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
    Ok(())
}
