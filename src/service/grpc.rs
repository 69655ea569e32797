//! The tonic service: each call gets a request id (returned as `x-request-id` metadata) and a
//! deadline (from `grpc-timeout`), is refused at once while draining or when the queue is full,
//! runs on the worker pool, and maps every error once to a status with details.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use tokio_stream::wrappers::ReceiverStream;
use tonic::{Code, Request, Response, Status};
use tracing::Instrument;

use crate::service::error::{ServiceError, draining, refusal};
use crate::service::proto;
use crate::service::proto::insertion_planner_server::InsertionPlanner;
use crate::service::state::{AppState, JobCtx, JobRecord};

/// The gRPC service over the shared state.
#[derive(Clone)]
pub struct Service {
    pub state: Arc<AppState>,
}

/// Parses a `grpc-timeout` value (`100m`, `5S`, ...).
pub fn parse_grpc_timeout(v: &str) -> Option<Duration> {
    if v.len() < 2 {
        return None;
    }
    let (n, unit) = v.split_at(v.len() - 1);
    let n: u64 = n.parse().ok()?;
    Some(match unit {
        "H" => Duration::from_secs(n * 3600),
        "M" => Duration::from_secs(n * 60),
        "S" => Duration::from_secs(n),
        "m" => Duration::from_millis(n),
        "u" => Duration::from_micros(n),
        "n" => Duration::from_nanos(n),
        _ => return None,
    })
}

fn status_of(e: &ServiceError, request_id: &str) -> Status {
    let mut s = e.to_status(request_id);
    if e.code == Code::ResourceExhausted {
        // A retry hint in the standard details.
        let mut d = tonic_types::ErrorDetails::new();
        d.set_error_info(
            e.reason.as_str_name(),
            crate::service::error::ERROR_DOMAIN,
            [("request_id".to_string(), request_id.to_string())],
        );
        d.set_retry_info(Some(Duration::from_millis(200)));
        s = <Status as tonic_types::StatusExt>::with_error_details(e.code, e.message.clone(), d);
    }
    if let Ok(v) = request_id.parse() {
        s.metadata_mut().insert("x-request-id", v);
    }
    s
}

impl Service {
    fn ctx<T>(&self, req: &Request<T>) -> JobCtx {
        let request_id = self.state.request_id_from(
            req.metadata()
                .get("x-request-id")
                .and_then(|v| v.to_str().ok()),
        );
        let arrived = Instant::now();
        let deadline = req
            .metadata()
            .get("grpc-timeout")
            .and_then(|v| v.to_str().ok())
            .and_then(parse_grpc_timeout)
            // A little before the client's deadline, so that our DEADLINE_EXCEEDED (with its
            // details) leaves before tonic's own timer answers CANCELLED.
            .map(|d| arrived + d - (d / 10).min(Duration::from_millis(50)));
        JobCtx {
            request_id,
            arrived,
            deadline,
            cancel: Arc::new(AtomicBool::new(false)),
        }
    }

    /// UNAVAILABLE (recorded like any answer) once the server is draining.
    fn refuse_if_draining(&self, method: &'static str, ctx: &JobCtx) -> Result<(), Status> {
        if !self.state.draining.load(Ordering::SeqCst) {
            return Ok(());
        }
        let e = draining();
        self.finish(method, ctx, Err(&e));
        Err(status_of(&e, &ctx.request_id))
    }

    fn finish(&self, method: &'static str, ctx: &JobCtx, outcome: Result<(), &ServiceError>) {
        let code = match outcome {
            Ok(()) => "OK".to_string(),
            Err(e) => format!("{:?}", e.code),
        };
        let ms = ctx.arrived.elapsed().as_secs_f64() * 1e3;
        self.state.metrics.request(method, &code);
        self.state.metrics.stage(&format!("{method}.total"), ms);
        match outcome {
            Ok(()) => tracing::info!(method, request_id = %ctx.request_id, ms, "done"),
            Err(e) => {
                tracing::warn!(method, request_id = %ctx.request_id, ms, code = ?e.code, reason = e.reason.as_str_name(), "{}", e.message)
            }
        }
    }
}

#[tonic::async_trait]
impl InsertionPlanner for Service {
    async fn detect_holes(
        &self,
        request: Request<proto::DetectRequest>,
    ) -> Result<Response<proto::DetectResponse>, Status> {
        let ctx = self.ctx(&request);
        let span = tracing::info_span!("DetectHoles", request_id = %ctx.request_id);
        async move {
            let st = self.state.clone();
            self.refuse_if_draining("DetectHoles", &ctx)?;
            let req = request.into_inner();
            let jctx = ctx.clone();
            let st2 = st.clone();
            let rx = match st.pool.submit(move || {
                let t = Instant::now();
                let r = st2.run_detect(&req, &jctx, true);
                let (outcome, message, holes, points, svg) = match &r {
                    Ok((resp, svg)) => (
                        "OK".to_string(),
                        String::new(),
                        resp.holes.len(),
                        resp.points as usize,
                        svg.clone(),
                    ),
                    Err(e) => (format!("{:?}", e.code), e.message.clone(), 0, 0, None),
                };
                st2.record(JobRecord {
                    id: jctx.request_id.clone(),
                    method: "DetectHoles",
                    outcome,
                    message,
                    duration_ms: t.elapsed().as_secs_f64() * 1e3,
                    holes,
                    points,
                    svg,
                    plan_svg: None,
                });
                r.map(|x| x.0)
            }) {
                Ok(rx) => rx,
                Err(r) => {
                    let e = refusal(r);
                    self.finish("DetectHoles", &ctx, Err(&e));
                    return Err(status_of(&e, &ctx.request_id));
                }
            };
            let wait = async {
                match rx.await {
                    Ok(Ok(r)) => r,
                    Ok(Err(panic)) => Err(ServiceError::new(
                        Code::Internal,
                        proto::FailureCode::InternalError,
                        format!("internal error (request id {}): {panic}", ctx.request_id),
                    )),
                    Err(_) => Err(ServiceError::new(
                        Code::Internal,
                        proto::FailureCode::InternalError,
                        format!(
                            "internal error (request id {}): the job was lost",
                            ctx.request_id
                        ),
                    )),
                }
            };
            let result = match ctx.deadline {
                Some(d) => match tokio::time::timeout_at(d.into(), wait).await {
                    Ok(r) => r,
                    Err(_) => {
                        ctx.cancel.store(true, Ordering::SeqCst);
                        Err(ServiceError::new(
                            Code::DeadlineExceeded,
                            proto::FailureCode::Cancelled,
                            "the deadline passed before detection finished",
                        ))
                    }
                },
                None => wait.await,
            };
            self.finish("DetectHoles", &ctx, result.as_ref().map(|_| ()));
            match result {
                Ok(r) => {
                    let mut resp = Response::new(r);
                    if let Ok(v) = ctx.request_id.parse() {
                        resp.metadata_mut().insert("x-request-id", v);
                    }
                    Ok(resp)
                }
                Err(e) => Err(status_of(&e, &ctx.request_id)),
            }
        }
        .instrument(span)
        .await
    }

    type PlanInsertionStream = ReceiverStream<Result<proto::PlanEvent, Status>>;

    async fn plan_insertion(
        &self,
        request: Request<proto::PlanRequest>,
    ) -> Result<Response<Self::PlanInsertionStream>, Status> {
        let ctx = self.ctx(&request);
        let st = self.state.clone();
        self.refuse_if_draining("PlanInsertion", &ctx)?;
        let req = request.into_inner();
        // Bounded: a reader that does not read holds at most `stream_buffer_events` events
        // here (plus what HTTP/2 flow control lets through); then the worker waits up to
        // `slow_reader_timeout_s` and gives up, cancelling the job.
        let (tx, rx) = tokio::sync::mpsc::channel::<Result<proto::PlanEvent, Status>>(
            st.config.stream_buffer_events.max(1),
        );
        let jctx = ctx.clone();
        let st2 = st.clone();
        let wtx = tx.clone();
        let this = self.clone();
        let job = move || {
            let _span =
                tracing::info_span!("PlanInsertion", request_id = %jctx.request_id).entered();
            let t = Instant::now();
            let patience = Duration::from_secs_f64(st2.config.slow_reader_timeout_s);
            let slow = std::cell::Cell::new(false);
            let mut emit = |ev: proto::PlanEvent| -> bool {
                match send_patiently(&wtx, Ok(ev), patience, Some(&jctx.cancel)) {
                    Sent::Yes => true,
                    Sent::Gone => false,
                    Sent::TimedOut => {
                        tracing::warn!(request_id = %jctx.request_id, "slow reader: giving up");
                        slow.set(true);
                        jctx.cancel.store(true, Ordering::SeqCst);
                        false
                    }
                }
            };
            let mut pictures = crate::service::state::Pictures::default();
            let mut r = st2.run_plan(&req, &jctx, &mut emit, &mut pictures);
            if slow.get() {
                r = Err(ServiceError::new(
                    tonic::Code::Cancelled,
                    proto::FailureCode::Cancelled,
                    format!(
                        "slow reader: no event taken for {:.1} s (slow_reader_timeout_s); the job was cancelled",
                        patience.as_secs_f64()
                    ),
                ));
            }
            let rec_outcome = match &r {
                Ok(()) => "OK".to_string(),
                Err(e) => format!("{:?}", e.code),
            };
            st2.record(JobRecord {
                id: jctx.request_id.clone(),
                method: "PlanInsertion",
                outcome: rec_outcome,
                message: r
                    .as_ref()
                    .err()
                    .map(|e| e.message.clone())
                    .unwrap_or_default(),
                duration_ms: t.elapsed().as_secs_f64() * 1e3,
                holes: 0,
                points: 0,
                svg: pictures.overlay,
                plan_svg: pictures.plan,
            });
            this.finish("PlanInsertion", &jctx, r.as_ref().map(|_| ()));
            if let Err(e) = r {
                // Best effort, and never longer than the reader's patience: a reader that
                // reads nothing must not hold the worker.
                let _ = send_patiently(&wtx, Err(status_of(&e, &jctx.request_id)), patience, None);
            }
        };
        let submitted = st.pool.submit(job);
        let rx_done = match submitted {
            Ok(r) => r,
            Err(r) => {
                let e = refusal(r);
                self.finish("PlanInsertion", &ctx, Err(&e));
                return Err(status_of(&e, &ctx.request_id));
            }
        };
        // Watcher: cancels the job when the client goes or the deadline passes; reports a
        // worker panic.
        let wctx = ctx.clone();
        let patience = Duration::from_secs_f64(st.config.slow_reader_timeout_s);
        let this = self.clone();
        tokio::spawn(async move {
            let deadline = async {
                match wctx.deadline {
                    Some(d) => tokio::time::sleep_until(d.into()).await,
                    None => std::future::pending().await,
                }
            };
            tokio::select! {
                biased;
                r = rx_done => {
                    if let Ok(Err(panic)) = r {
                        let e = ServiceError::new(
                            Code::Internal,
                            proto::FailureCode::InternalError,
                            format!("internal error (request id {}): {panic}", wctx.request_id),
                        );
                        this.finish("PlanInsertion", &wctx, Err(&e));
                        let _ = tokio::time::timeout(
                            patience,
                            tx.send(Err(status_of(&e, &wctx.request_id))),
                        )
                        .await;
                    }
                }
                _ = tx.closed() => { wctx.cancel.store(true, Ordering::SeqCst); }
                _ = deadline => {
                    wctx.cancel.store(true, Ordering::SeqCst);
                    let e = ServiceError::new(
                        Code::DeadlineExceeded,
                        proto::FailureCode::Cancelled,
                        "the deadline passed before planning finished",
                    );
                    let _ = tokio::time::timeout(
                        patience,
                        tx.send(Err(status_of(&e, &wctx.request_id))),
                    )
                    .await;
                }
            }
        });
        let mut resp = Response::new(ReceiverStream::new(rx));
        if let Ok(v) = ctx.request_id.parse() {
            resp.metadata_mut().insert("x-request-id", v);
        }
        Ok(resp)
    }

    async fn register_robot(
        &self,
        request: Request<proto::RegisterRobotRequest>,
    ) -> Result<Response<proto::RobotInfo>, Status> {
        let ctx = self.ctx(&request);
        let st = self.state.clone();
        let req = request.into_inner();
        let st2 = st.clone();
        let r = match st.pool.submit(move || st2.run_register(&req)) {
            Ok(rx) => match rx.await {
                Ok(Ok(r)) => r,
                _ => Err(ServiceError::new(
                    Code::Internal,
                    proto::FailureCode::InternalError,
                    format!("internal error (request id {})", ctx.request_id),
                )),
            },
            Err(r) => Err(refusal(r)),
        };
        self.finish("RegisterRobot", &ctx, r.as_ref().map(|_| ()));
        r.map(Response::new)
            .map_err(|e| status_of(&e, &ctx.request_id))
    }

    async fn get_robot(
        &self,
        request: Request<proto::GetRobotRequest>,
    ) -> Result<Response<proto::RobotInfo>, Status> {
        let ctx = self.ctx(&request);
        let id = request.into_inner().id;
        let id = if id.is_empty() {
            self.state.baxter_id.clone()
        } else {
            id
        };
        let r = match self.state.models.get(&id) {
            Some(m) => crate::service::state::robot_info(&m, &[]),
            None => Err(ServiceError::new(
                Code::NotFound,
                proto::FailureCode::UnknownRobot,
                format!(
                    "robot id {id:?} is not known here: register it again (replicas share no state)"
                ),
            )),
        };
        self.finish("GetRobot", &ctx, r.as_ref().map(|_| ()));
        r.map(Response::new)
            .map_err(|e| status_of(&e, &ctx.request_id))
    }
}

/// How a send to a stream's buffer ended.
enum Sent {
    Yes,
    /// The reader is gone (or the job was cancelled).
    Gone,
    /// The buffer stayed full for the whole patience.
    TimedOut,
}

/// Sends from a worker thread into a stream's bounded buffer, waiting at most `patience` for
/// room (polling, so a cancel is seen within 2 ms).
fn send_patiently<T>(
    tx: &tokio::sync::mpsc::Sender<T>,
    item: T,
    patience: Duration,
    cancel: Option<&std::sync::atomic::AtomicBool>,
) -> Sent {
    let since = Instant::now();
    let mut item = item;
    loop {
        if cancel.is_some_and(|c| c.load(Ordering::Relaxed)) {
            return Sent::Gone;
        }
        match tx.try_send(item) {
            Ok(()) => return Sent::Yes,
            Err(tokio::sync::mpsc::error::TrySendError::Closed(_)) => return Sent::Gone,
            Err(tokio::sync::mpsc::error::TrySendError::Full(back)) => {
                if since.elapsed() > patience {
                    return Sent::TimedOut;
                }
                item = back;
                std::thread::sleep(Duration::from_millis(2));
            }
        }
    }
}
