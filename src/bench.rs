//! Repeated-run timing of the perception stages (`holeplan bench perception`) and of the whole
//! chain with planning (`holeplan bench plan`): per-stage
//! median, min and max milliseconds over a number of runs after one warm-up, on a cloud file
//! or on a synthetic 640x480 scene. Reading the file is timed separately and excluded from the
//! total, as in the Open3D peer script.

use std::path::Path;
use std::time::Instant;

use serde::Serialize;

use crate::geometry::Real;
use crate::perception::cloud::PointCloud;
use crate::perception::detect::{DetectOptions, Viewpoint, detect};
use crate::perception::error::DetectError;

/// Summary statistics of one stage, milliseconds.
#[derive(Debug, Clone, Serialize)]
pub struct StageStats {
    pub median_ms: Real,
    pub min_ms: Real,
    pub max_ms: Real,
}

/// The bench output.
#[derive(Debug, Clone, Serialize)]
pub struct PerceptionBench {
    pub cloud: String,
    pub points: usize,
    pub finite_points: usize,
    pub reps: usize,
    pub read: Option<StageStats>,
    pub stages: std::collections::BTreeMap<String, StageStats>,
    /// Median of the whole chain (reading excluded), measured end to end.
    pub total_median_ms: Real,
    pub holes_found: usize,
}

fn stats(mut v: Vec<Real>) -> StageStats {
    v.sort_by(Real::total_cmp);
    StageStats {
        median_ms: v[v.len() / 2],
        min_ms: v[0],
        max_ms: v[v.len() - 1],
    }
}

/// Times `reps` detections of `cloud`.
///
/// # Errors
/// The detection error if the cloud cannot be processed.
pub fn bench_cloud(
    name: &str,
    cloud: &PointCloud,
    view: &Viewpoint,
    reps: usize,
    read_ms: Option<Vec<Real>>,
) -> Result<PerceptionBench, DetectError> {
    let opts = DetectOptions::default();
    let warm = detect(cloud, &opts, view)?;
    let mut per: std::collections::BTreeMap<String, Vec<Real>> = Default::default();
    let mut total = Vec::new();
    for _ in 0..reps.max(1) {
        let t = Instant::now();
        let d = detect(cloud, &opts, view)?;
        total.push(t.elapsed().as_secs_f64() * 1e3);
        // The end-to-end time is measured here; the stages come from the detection.
        for (k, v) in d
            .timings_ms
            .named()
            .into_iter()
            .filter(|(k, _)| *k != "total")
        {
            per.entry(k.to_string()).or_default().push(v);
        }
    }
    let total_stats = stats(total.clone());
    per.insert("total".into(), total);
    Ok(PerceptionBench {
        cloud: name.to_string(),
        points: cloud.points.len(),
        finite_points: cloud.finite_count(),
        reps,
        read: read_ms.map(stats),
        stages: per.into_iter().map(|(k, v)| (k, stats(v))).collect(),
        total_median_ms: total_stats.median_ms,
        holes_found: warm.holes.len(),
    })
}

/// Reads `path` `reps` times (timing it) and benches detection on it.
///
/// # Errors
/// Read or detection errors, as text.
pub fn bench_file(
    path: &Path,
    intrinsics: Option<crate::perception::cloud::Intrinsics>,
    reps: usize,
) -> Result<PerceptionBench, String> {
    let mut read = Vec::new();
    let mut cloud = None;
    for _ in 0..reps.max(1) {
        let t = Instant::now();
        let c = crate::perception::io::read_cloud(
            path,
            intrinsics,
            crate::perception::cloud::DEFAULT_MAX_POINTS,
        )
        .map_err(|e| e.to_string())?;
        read.push(t.elapsed().as_secs_f64() * 1e3);
        cloud = Some(c);
    }
    let cloud = cloud.ok_or("no cloud")?;
    bench_cloud(
        &path.display().to_string(),
        &cloud,
        &Viewpoint::default(),
        reps,
        Some(read),
    )
    .map_err(|e| e.to_string())
}

/// The `holeplan bench plan` output: perception and planning stages of the whole chain.
#[derive(Debug, Clone, Serialize)]
pub struct PlanBench {
    pub scene: String,
    pub reps: usize,
    pub planned: usize,
    pub stages: std::collections::BTreeMap<String, StageStats>,
    /// Perception plus planning, end to end, median.
    pub total_median_ms: Real,
    /// Building the planner (collision model and allowed-collision matrix), once per model.
    pub planner_setup_ms: Real,
}

/// Times `reps` runs of detection plus planning on the demo scene (640x480, default camera,
/// Baxter untucked), after one warm-up; per-stage medians. The planner is built once, as a
/// server does.
///
/// # Errors
/// A message when the scene cannot be planned at all.
pub fn bench_plan(reps: usize) -> Result<PlanBench, String> {
    use crate::planning::plan::{PlanOptions, Planner};
    use crate::planning::state::RobotState;
    let scene = crate::synth::scene::demo_scene();
    let camera = scene.camera();
    let cloud = scene.render(1);
    let t = Instant::now();
    let model = crate::robot::urdf::baxter().map_err(|e| e.to_string())?;
    let planner = Planner::new(std::sync::Arc::new(model));
    let planner_setup_ms = t.elapsed().as_secs_f64() * 1e3;
    let state = RobotState::baxter_untucked();
    let opts = PlanOptions::default();
    let mut per: std::collections::BTreeMap<String, Vec<Real>> = Default::default();
    let mut planned = 0;
    for rep in 0..=reps {
        let t0 = Instant::now();
        let (det, r) = crate::pipeline::detect_and_plan(
            &planner,
            &cloud,
            camera,
            &state,
            &DetectOptions::default(),
            &opts,
        )
        .map_err(|e| e.to_string())?;
        let total = t0.elapsed().as_secs_f64() * 1e3;
        if rep == 0 {
            r.map_err(|e| format!("the demo scene does not plan: {e}"))?;
            continue;
        }
        let Ok(o) = r else { continue };
        planned += 1;
        for (k, v) in det.timings_ms.named() {
            per.entry(format!("perception.{k}")).or_default().push(v);
        }
        let t = &o.plan.timings_ms;
        for (k, v) in [
            ("goals_and_rolls", t.goals_ms),
            ("insertion_and_lift", t.insertion_ms),
            ("approach", t.approach_ms),
            ("time_parameterisation", t.timing_ms),
            ("check", t.check_ms),
            ("total_chosen_arm", t.total_ms),
        ] {
            per.entry(format!("plan.{k}")).or_default().push(v);
        }
        per.entry("plan.total_both_arms".into())
            .or_default()
            .push(total - det.timings_ms.total_ms);
        per.entry("total".into()).or_default().push(total);
    }
    let total_median_ms = per
        .get("total")
        .map_or(Real::NAN, |v| stats(v.clone()).median_ms);
    Ok(PlanBench {
        scene: "demo scene (640x480, default camera, Baxter untucked)".into(),
        reps,
        planned,
        stages: per.into_iter().map(|(k, v)| (k, stats(v))).collect(),
        total_median_ms,
        planner_setup_ms,
    })
}
