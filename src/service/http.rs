//! The small REST endpoint (axum): health and readiness for orchestrators, status and
//! Prometheus metrics, and for curl debugging a detect on a posted PCD/PLY body, the recent
//! jobs, and a recent job's detection picture.

use std::collections::HashMap;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use axum::Router;
use axum::body::Bytes;
use axum::extract::{DefaultBodyLimit, Path, Query, State};
use axum::http::{StatusCode, header};
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use tonic::Code;

use crate::perception::detect::DetectOptions;
use crate::service::error::{Reason, ServiceError, from_cloud};
use crate::service::job::{self, Job};
use crate::service::state::{AppState, JobCtx, JobRecord};

/// The router over the shared state.
pub fn router(state: Arc<AppState>) -> Router {
    let limit = state.config.max_message_bytes;
    Router::new()
        .route("/healthz", get(|| async { "ok\n" }))
        .route("/readyz", get(readyz))
        .route("/v1/status", get(status))
        .route("/metrics", get(metrics))
        .route("/v1/detect", post(detect_body))
        .route("/v1/jobs/recent", get(recent))
        .route("/v1/jobs/{id}/overlay.svg", get(overlay))
        .route("/v1/jobs/{id}/plan.svg", get(plan_picture))
        .layer(DefaultBodyLimit::max(limit))
        .layer(axum::middleware::map_request_with_state(
            state.clone(),
            budget_body,
        ))
        .layer(axum::middleware::from_fn_with_state(
            state.clone(),
            require_token,
        ))
        .with_state(state)
}

/// Every request body counts against the server's byte budget while it is received.
async fn budget_body(
    State(st): State<Arc<AppState>>,
    req: axum::extract::Request,
) -> axum::extract::Request {
    let budget = st.body_budget.clone();
    req.map(|b| axum::body::Body::new(crate::service::budget::BudgetBody::new(b, budget)))
}

/// The routes a connection over `max_connections` still gets: liveness and readiness.
pub fn health_router(state: Arc<AppState>) -> Router {
    Router::new()
        .route("/healthz", get(|| async { "ok\n" }))
        .route("/readyz", get(readyz))
        .fallback(|| async {
            (
                StatusCode::SERVICE_UNAVAILABLE,
                [(header::RETRY_AFTER, "1")],
                "over max_connections: only /healthz and /readyz are served on this connection\n",
            )
        })
        .with_state(state)
}

/// Bearer tokens on every route but the health checks (and `/metrics` unless configured).
async fn require_token(
    State(st): State<Arc<AppState>>,
    req: axum::extract::Request,
    next: axum::middleware::Next,
) -> Response {
    let path = req.uri().path();
    let open = path == "/healthz"
        || path == "/readyz"
        || (path == "/metrics" && !st.config.metrics_require_auth);
    let h = req
        .headers()
        .get_all(header::AUTHORIZATION)
        .iter()
        .map(|v| v.to_str().unwrap_or(""));
    if open || crate::service::auth::authorized(&st.config.auth_tokens, h) {
        next.run(req).await
    } else {
        // One label for every route: a path chosen by an unauthenticated client must not
        // grow the metrics.
        st.metrics.request("http", "Unauthenticated");
        (
            StatusCode::UNAUTHORIZED,
            [(header::WWW_AUTHENTICATE, "Bearer")],
            format!("{}\n", crate::service::auth::REFUSAL),
        )
            .into_response()
    }
}

fn json(code: u16, v: serde_json::Value) -> Response {
    (
        StatusCode::from_u16(code).unwrap_or(StatusCode::INTERNAL_SERVER_ERROR),
        [(header::CONTENT_TYPE, "application/json")],
        format!("{v:#}\n"),
    )
        .into_response()
}

fn error(e: &ServiceError, request_id: &str) -> Response {
    json(
        e.http_status(),
        serde_json::json!({
            "error": e.message,
            "code": format!("{:?}", e.code),
            "reason": e.reason_name(),
            "field": e.field,
            "request_id": request_id,
        }),
    )
}

async fn readyz(State(st): State<Arc<AppState>>) -> Response {
    let draining = st.draining.load(Ordering::SeqCst);
    let queued = st.pool.stats.queued.load(Ordering::SeqCst);
    let full =
        queued >= st.pool.capacity && st.pool.stats.busy.load(Ordering::SeqCst) >= st.pool.workers;
    if draining {
        (StatusCode::SERVICE_UNAVAILABLE, "draining\n").into_response()
    } else if full {
        (StatusCode::SERVICE_UNAVAILABLE, "queue full\n").into_response()
    } else {
        "ready\n".into_response()
    }
}

async fn status(State(st): State<Arc<AppState>>) -> Response {
    let (hits, misses, held) = st.models.stats();
    let connections: Vec<serde_json::Value> = [&st.grpc_conns, &st.http_conns]
        .iter()
        .map(|c| {
            serde_json::json!({
                "listener": c.name,
                "open": c.open(),
                "max": c.max_connections,
                "refused": c.refused.load(Ordering::Relaxed),
                "closed_idle": c.closed_idle.load(Ordering::Relaxed),
                "closed_unread": c.closed_unread.load(Ordering::Relaxed),
            })
        })
        .collect();
    json(
        200,
        serde_json::json!({
            "version": env!("CARGO_PKG_VERSION"),
            "uptime_s": st.started.elapsed().as_secs_f64(),
            "draining": st.draining.load(Ordering::SeqCst),
            "workers": {
                "total": st.pool.workers,
                "busy": st.pool.stats.busy.load(Ordering::SeqCst),
                "panicked": st.pool.stats.panicked.load(Ordering::Relaxed),
            },
            "queue": {
                "depth": st.pool.stats.queued.load(Ordering::SeqCst),
                "capacity": st.pool.capacity,
            },
            "connections": connections,
            "bodies_in_receipt": {
                "bytes": st.body_budget.in_use(),
                "max_inflight_body_bytes": st.body_budget.limit(),
            },
            "requests": st.metrics.requests(),
            "latency_ms": st.metrics.percentiles(),
            "models": {"held": held, "hits": hits, "misses": misses, "baxter_id": st.baxter_id},
            "limits": {
                "max_message_bytes": st.config.max_message_bytes,
                "max_points": st.config.max_points,
                "max_concurrent_streams": st.config.max_concurrent_streams,
                "max_urdf_bytes": st.config.max_urdf_bytes,
            },
        }),
    )
}

async fn metrics(State(st): State<Arc<AppState>>) -> Response {
    let text = st.metrics.prometheus(&[
        (
            "holeplan_workers_busy",
            "Workers running a job.",
            st.pool.stats.busy.load(Ordering::SeqCst) as f64,
        ),
        (
            "holeplan_workers_total",
            "Workers in the pool.",
            st.pool.workers as f64,
        ),
        (
            "holeplan_queue_depth",
            "Jobs waiting for a worker.",
            st.pool.stats.queued.load(Ordering::SeqCst) as f64,
        ),
        (
            "holeplan_worker_panics_total",
            "Jobs that panicked (answered INTERNAL).",
            st.pool.stats.panicked.load(Ordering::Relaxed) as f64,
        ),
        (
            "holeplan_uptime_seconds",
            "Seconds since start.",
            st.started.elapsed().as_secs_f64(),
        ),
        (
            "holeplan_draining",
            "1 while shutting down.",
            if st.draining.load(Ordering::SeqCst) {
                1.0
            } else {
                0.0
            },
        ),
    ]);
    ([(header::CONTENT_TYPE, "text/plain; version=0.0.4")], text).into_response()
}

/// `POST /v1/detect?intrinsics=fx,fy,cx,cy&base_from_camera=x,y,z,qx,qy,qz,qw&format=pcd|ply`:
/// the `holeplan detect` JSON of the body, through the worker pool.
async fn detect_body(
    State(st): State<Arc<AppState>>,
    Query(q): Query<HashMap<String, String>>,
    headers: axum::http::HeaderMap,
    body: Result<Bytes, axum::extract::rejection::BytesRejection>,
) -> Response {
    let request_id = st.request_id_from(headers.get("x-request-id").and_then(|v| v.to_str().ok()));
    let mut resp = detect_response(st, q, body, &request_id).await;
    if let Ok(v) = request_id.parse() {
        resp.headers_mut().insert("x-request-id", v);
    }
    resp
}

async fn detect_response(
    st: Arc<AppState>,
    q: HashMap<String, String>,
    body: Result<Bytes, axum::extract::rejection::BytesRejection>,
    request_id: &str,
) -> Response {
    const METHOD: &str = "POST /v1/detect";
    let ctx = JobCtx {
        request_id: request_id.to_string(),
        arrived: Instant::now(),
        deadline: None,
        cancel: Arc::new(AtomicBool::new(false)),
    };
    let body = match body {
        Ok(b) => b,
        Err(rej) => {
            let status = rej.status();
            let e = ServiceError {
                code: if status == StatusCode::PAYLOAD_TOO_LARGE {
                    Code::ResourceExhausted
                } else {
                    Code::InvalidArgument
                },
                reason: Reason::InvalidInput,
                field: Some("body".into()),
                message: if status == StatusCode::PAYLOAD_TOO_LARGE {
                    format!(
                        "body: over the max_message_bytes limit of {} bytes",
                        st.config.max_message_bytes
                    )
                } else {
                    format!("body: {}", rej.body_text())
                },
            };
            job::finish(&st, METHOD, &ctx, Err(&e));
            let mut r = error(&e, request_id);
            *r.status_mut() = status;
            return r;
        }
    };
    let answer = async {
        Job::new(&st, METHOD, &ctx)
            .submit(move |st, ctx, leaves| detect(st, &q, &body, ctx, leaves))?
            .answer(std::future::pending())
            .await
    };
    match answer.await {
        Ok(v) => json(200, v),
        Err(e) => error(&e, request_id),
    }
}

/// The detection of a posted body on a worker: its format and query parameters read, the
/// `holeplan detect` JSON with the request id.
fn detect(
    st: &AppState,
    q: &HashMap<String, String>,
    body: &[u8],
    ctx: &JobCtx,
    leaves: &mut job::Leaves,
) -> Result<serde_json::Value, ServiceError> {
    let max = st.config.max_points;
    let k = q
        .get("intrinsics")
        .map(|s| crate::perception::cloud::Intrinsics::parse(s))
        .transpose()
        .map_err(|e| ServiceError::invalid("intrinsics", e.to_string()))?;
    let b = q
        .get("base_from_camera")
        .map(|s| crate::geometry::parse_pose(s))
        .transpose()
        .map_err(|e| ServiceError::invalid("base_from_camera", e.to_string()))?;
    let format = q.get("format").map(String::as_str).unwrap_or_else(|| {
        if body.starts_with(b"ply") {
            "ply"
        } else {
            "pcd"
        }
    });
    let mut cloud = match format {
        "pcd" => {
            crate::perception::io::pcd::parse_pcd_limited(body, max, st.config.max_decoded_bytes)
        }
        "ply" => crate::perception::io::ply::parse_ply_cloud(body, max),
        other => {
            return Err(ServiceError::invalid(
                "format",
                format!("{other:?} is not pcd or ply"),
            ));
        }
    }
    .map_err(|e| from_cloud("body", &e))?;
    if k.is_some() {
        cloud.intrinsics = k;
    }
    let opts = DetectOptions {
        keep_outlines: true,
        max_points: crate::perception::detect::MaxPoints(max),
        ..Default::default()
    };
    let det = st.perceive(&cloud, &opts, b)?;
    leaves.holes = det.holes.len();
    leaves.points = det.cloud.points;
    leaves.svg = Some(crate::perception::svg::render(&det, Some(&cloud)));
    let mut v = serde_json::to_value(&det).unwrap_or_default();
    v["request_id"] = serde_json::Value::String(ctx.request_id.clone());
    Ok(v)
}

async fn recent(State(st): State<Arc<AppState>>) -> Response {
    let jobs: Vec<JobRecord> = st
        .recent
        .lock()
        .map(|q| q.iter().rev().cloned().collect())
        .unwrap_or_default();
    let v: Vec<serde_json::Value> = jobs
        .iter()
        .map(|j| {
            let mut v = serde_json::to_value(j).unwrap_or_default();
            if j.svg.is_some() {
                v["overlay"] = serde_json::Value::String(format!("/v1/jobs/{}/overlay.svg", j.id));
            }
            if j.plan_svg.is_some() {
                v["plan"] = serde_json::Value::String(format!("/v1/jobs/{}/plan.svg", j.id));
            }
            v
        })
        .collect();
    json(200, serde_json::json!({ "jobs": v }))
}

async fn overlay(State(st): State<Arc<AppState>>, Path(id): Path<String>) -> Response {
    picture(&st, &id, |j| j.svg.clone())
}

async fn plan_picture(State(st): State<Arc<AppState>>, Path(id): Path<String>) -> Response {
    picture(&st, &id, |j| j.plan_svg.clone())
}

/// A recent job's picture, or 404 naming the job.
fn picture(st: &AppState, id: &str, which: impl Fn(&JobRecord) -> Option<String>) -> Response {
    let svg = st
        .recent
        .lock()
        .ok()
        .and_then(|q| q.iter().find(|j| j.id == id).and_then(&which));
    match svg {
        Some(s) => ([(header::CONTENT_TYPE, "image/svg+xml")], s).into_response(),
        None => (
            StatusCode::NOT_FOUND,
            format!("no recent job {id:?} with a picture (only the last jobs are kept)\n"),
        )
            .into_response(),
    }
}
