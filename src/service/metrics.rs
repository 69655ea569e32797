//! Service metrics: requests by method and outcome (gRPC code name), and per-stage latency
//! histograms, rendered as Prometheus text for `/metrics` and as percentiles for `/v1/status`
//! (from a bounded window of recent samples per stage).

use std::collections::{BTreeMap, VecDeque};
use std::sync::Mutex;

use crate::geometry::Real;

/// Histogram bucket upper bounds, milliseconds.
const BUCKETS_MS: [Real; 14] = [
    1.0, 2.0, 5.0, 10.0, 20.0, 50.0, 100.0, 200.0, 500.0, 1000.0, 2000.0, 5000.0, 10000.0, 30000.0,
];

/// Recent samples kept per stage for percentiles.
const WINDOW: usize = 1024;

#[derive(Default)]
struct Histogram {
    counts: [u64; BUCKETS_MS.len()],
    count: u64,
    sum_ms: Real,
    recent: VecDeque<Real>,
}

#[derive(Default)]
struct Inner {
    requests: BTreeMap<(String, String), u64>,
    stages: BTreeMap<String, Histogram>,
}

/// Thread-safe metrics.
#[derive(Default)]
pub struct Metrics {
    inner: Mutex<Inner>,
}

/// Percentiles of one stage.
#[derive(Debug, Clone, serde::Serialize)]
pub struct StagePercentiles {
    pub count: u64,
    pub p50_ms: Real,
    pub p90_ms: Real,
    pub p99_ms: Real,
}

impl Metrics {
    /// Counts a finished request.
    pub fn request(&self, method: &str, outcome: &str) {
        if let Ok(mut g) = self.inner.lock() {
            *g.requests
                .entry((method.to_string(), outcome.to_string()))
                .or_default() += 1;
        }
    }

    /// Records a stage duration.
    pub fn stage(&self, stage: &str, ms: Real) {
        if !ms.is_finite() {
            return;
        }
        if let Ok(mut g) = self.inner.lock() {
            let h = g.stages.entry(stage.to_string()).or_default();
            for (i, b) in BUCKETS_MS.iter().enumerate() {
                if ms <= *b {
                    h.counts[i] += 1;
                }
            }
            h.count += 1;
            h.sum_ms += ms;
            if h.recent.len() == WINDOW {
                h.recent.pop_front();
            }
            h.recent.push_back(ms);
        }
    }

    /// Requests by (method, outcome).
    pub fn requests(&self) -> BTreeMap<String, u64> {
        self.inner
            .lock()
            .map(|g| {
                g.requests
                    .iter()
                    .map(|((m, o), n)| (format!("{m} {o}"), *n))
                    .collect()
            })
            .unwrap_or_default()
    }

    /// Percentiles per stage over the recent window.
    pub fn percentiles(&self) -> BTreeMap<String, StagePercentiles> {
        let Ok(g) = self.inner.lock() else {
            return BTreeMap::new();
        };
        g.stages
            .iter()
            .map(|(k, h)| {
                let mut v: Vec<Real> = h.recent.iter().copied().collect();
                v.sort_by(Real::total_cmp);
                let q = |p: Real| {
                    if v.is_empty() {
                        Real::NAN
                    } else {
                        v[((v.len() - 1) as Real * p).round() as usize]
                    }
                };
                (
                    k.clone(),
                    StagePercentiles {
                        count: h.count,
                        p50_ms: q(0.5),
                        p90_ms: q(0.9),
                        p99_ms: q(0.99),
                    },
                )
            })
            .collect()
    }

    /// Prometheus text exposition, with the gauges given by the caller appended.
    pub fn prometheus(&self, gauges: &[(&str, &str, Real)]) -> String {
        let mut out = String::new();
        let Ok(g) = self.inner.lock() else {
            return out;
        };
        out.push_str(
            "# HELP holeplan_requests_total Requests by method and outcome (gRPC code).\n",
        );
        out.push_str("# TYPE holeplan_requests_total counter\n");
        for ((m, o), n) in &g.requests {
            out.push_str(&format!(
                "holeplan_requests_total{{method=\"{m}\",outcome=\"{o}\"}} {n}\n"
            ));
        }
        out.push_str("# HELP holeplan_stage_duration_ms Duration of each stage, milliseconds.\n");
        out.push_str("# TYPE holeplan_stage_duration_ms histogram\n");
        for (k, h) in &g.stages {
            for (i, b) in BUCKETS_MS.iter().enumerate() {
                out.push_str(&format!(
                    "holeplan_stage_duration_ms_bucket{{stage=\"{k}\",le=\"{b}\"}} {}\n",
                    h.counts[i]
                ));
            }
            out.push_str(&format!(
                "holeplan_stage_duration_ms_bucket{{stage=\"{k}\",le=\"+Inf\"}} {}\n",
                h.count
            ));
            out.push_str(&format!(
                "holeplan_stage_duration_ms_sum{{stage=\"{k}\"}} {}\n",
                h.sum_ms
            ));
            out.push_str(&format!(
                "holeplan_stage_duration_ms_count{{stage=\"{k}\"}} {}\n",
                h.count
            ));
        }
        for (name, help, v) in gauges {
            out.push_str(&format!(
                "# HELP {name} {help}\n# TYPE {name} gauge\n{name} {v}\n"
            ));
        }
        out
    }
}
