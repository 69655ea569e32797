//! Repeated-run timing of the perception stages (`holeplan bench perception`): per-stage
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
pub fn bench_file(path: &Path, reps: usize) -> Result<PerceptionBench, String> {
    let mut read = Vec::new();
    let mut cloud = None;
    for _ in 0..reps.max(1) {
        let t = Instant::now();
        let c = crate::perception::io::read_cloud(
            path,
            None,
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
