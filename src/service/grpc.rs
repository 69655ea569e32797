//! The tonic service: each call gets a request id (returned as `x-request-id` metadata) and a
//! deadline (from `grpc-timeout`) and runs as a [`Job`] (refused while draining or when the
//! queue is full, answered by its result, its panic or its deadline); each method's work on the
//! worker (decode, detect, plan, stream the events) is here, and every error becomes a status
//! with details once.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use tokio_stream::wrappers::ReceiverStream;
use tonic::{Code, Request, Response, Status};
use tracing::Instrument;

use crate::pipeline::{PlanInput, plan};
use crate::service::convert::{self, Phase};
use crate::service::error::{Reason, ServiceError, from_plan};
use crate::service::job::{Job, Leaves};
use crate::service::proto;
use crate::service::proto::insertion_planner_server::InsertionPlanner;
use crate::service::state::{AppState, JobCtx};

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
            e.reason_name(),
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
}

/// The response with its `x-request-id`.
fn with_id<T>(r: T, ctx: &JobCtx) -> Response<T> {
    let mut resp = Response::new(r);
    if let Ok(v) = ctx.request_id.parse() {
        resp.metadata_mut().insert("x-request-id", v);
    }
    resp
}

#[tonic::async_trait]
impl InsertionPlanner for Service {
    async fn detect_holes(
        &self,
        request: Request<proto::DetectRequest>,
    ) -> Result<Response<proto::DetectResponse>, Status> {
        let ctx = self.ctx(&request);
        let span = tracing::info_span!("DetectHoles", request_id = %ctx.request_id);
        let req = request.into_inner();
        let answer = async {
            Job::new(&self.state, "DetectHoles", &ctx)
                .submit(move |st, ctx, leaves| detect(st, &req, ctx, leaves))?
                .answer(std::future::pending())
                .await
        };
        match answer.instrument(span).await {
            Ok(r) => Ok(with_id(r, &ctx)),
            Err(e) => Err(status_of(&e, &ctx.request_id)),
        }
    }

    type PlanInsertionStream = ReceiverStream<Result<proto::PlanEvent, Status>>;

    async fn plan_insertion(
        &self,
        request: Request<proto::PlanRequest>,
    ) -> Result<Response<Self::PlanInsertionStream>, Status> {
        let ctx = self.ctx(&request);
        let req = request.into_inner();
        // Bounded: a reader that does not read holds at most `stream_buffer_events` events
        // here (plus what HTTP/2 flow control lets through); then the worker waits up to
        // `slow_reader_timeout_s` and gives up, cancelling the job.
        let (tx, rx) = tokio::sync::mpsc::channel::<Result<proto::PlanEvent, Status>>(
            self.state.config.stream_buffer_events.max(1),
        );
        let patience = Duration::from_secs_f64(self.state.config.slow_reader_timeout_s);
        let wtx = tx.clone();
        let pending = Job::new(&self.state, "PlanInsertion", &ctx)
            .submit(move |st, ctx, leaves| plan_streamed(st, &req, ctx, &wtx, patience, leaves))
            .map_err(|e| status_of(&e, &ctx.request_id))?;
        // The answer: the job's error (or the deadline's) ends the stream; a client that goes
        // away cancels the job.
        let request_id = ctx.request_id.clone();
        tokio::spawn(async move {
            let r = pending.answer(tx.closed()).await;
            if let Err(e) = r {
                let _ =
                    tokio::time::timeout(patience, tx.send(Err(status_of(&e, &request_id)))).await;
            }
        });
        Ok(with_id(ReceiverStream::new(rx), &ctx))
    }

    async fn register_robot(
        &self,
        request: Request<proto::RegisterRobotRequest>,
    ) -> Result<Response<proto::RobotInfo>, Status> {
        let ctx = self.ctx(&request);
        let req = request.into_inner();
        let answer = async {
            Job::new(&self.state, "RegisterRobot", &ctx)
                .submit(move |st, _, _| {
                    if req.urdf.is_empty() {
                        return Err(ServiceError::invalid("urdf", "empty"));
                    }
                    let model = st.load_urdf(&req.urdf)?;
                    convert::robot_info(&model, &req.arms)
                })?
                .answer(std::future::pending())
                .await
        };
        answer
            .await
            .map(|r| with_id(r, &ctx))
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
            Some(m) => convert::robot_info(&m, &[]),
            None => Err(ServiceError::new(
                Code::NotFound,
                Reason::UnknownRobot,
                format!(
                    "robot id {id:?} is not known here: register it again (replicas share no state)"
                ),
            )),
        };
        crate::service::job::finish(&self.state, "GetRobot", &ctx, r.as_ref().map(|_| ()));
        r.map(|r| with_id(r, &ctx))
            .map_err(|e| status_of(&e, &ctx.request_id))
    }
}

/// DetectHoles on a worker: decode, detect, the response (and the picture for the record).
fn detect(
    st: &AppState,
    req: &proto::DetectRequest,
    ctx: &JobCtx,
    leaves: &mut Leaves,
) -> Result<proto::DetectResponse, ServiceError> {
    st.checkpoint(ctx, "queue")?;
    let t = Instant::now();
    let cloud = convert::sensor(req.sensor.as_ref(), st.limits())?;
    let mut opts = convert::detect_options(req.options.as_ref(), st.limits())?;
    opts.keep_outlines = true;
    let b = req
        .base_from_camera
        .as_ref()
        .map(|p| convert::pose("base_from_camera", p))
        .transpose()?;
    st.metrics.stage("decode", t.elapsed().as_secs_f64() * 1e3);
    st.checkpoint(ctx, "decode")?;
    let det = st.perceive(&cloud, &opts, b)?;
    leaves.holes = det.holes.len();
    leaves.points = det.cloud.points;
    leaves.svg = Some(crate::perception::svg::render(&det, Some(&cloud)));
    Ok(convert::detect_response(&det, &ctx.request_id))
}

/// PlanInsertion on a worker, its events sent into the stream's buffer as they come; a reader
/// that takes none for `patience` cancels the job.
fn plan_streamed(
    st: &AppState,
    req: &proto::PlanRequest,
    ctx: &JobCtx,
    tx: &tokio::sync::mpsc::Sender<Result<proto::PlanEvent, Status>>,
    patience: Duration,
    leaves: &mut Leaves,
) -> Result<(), ServiceError> {
    let slow = std::cell::Cell::new(false);
    let mut emit = |ev: proto::PlanEvent| -> bool {
        match send_patiently(tx, Ok(ev), patience, Some(&ctx.cancel)) {
            Sent::Yes => true,
            Sent::Gone => false,
            Sent::TimedOut => {
                tracing::warn!(request_id = %ctx.request_id, "slow reader: giving up");
                slow.set(true);
                ctx.cancel.store(true, Ordering::SeqCst);
                false
            }
        }
    };
    let r = plan_events(st, req, ctx, &mut emit, leaves);
    if slow.get() {
        return Err(ServiceError::new(
            Code::Cancelled,
            Reason::Cancelled,
            format!(
                "slow reader: no event taken for {:.1} s (slow_reader_timeout_s); the job was cancelled",
                patience.as_secs_f64()
            ),
        ));
    }
    r
}

/// The plan's events in order: progress, the holes, the trajectories, the summary. `emit`
/// returns false when the client is gone.
fn plan_events(
    st: &AppState,
    req: &proto::PlanRequest,
    ctx: &JobCtx,
    emit: &mut dyn FnMut(proto::PlanEvent) -> bool,
    leaves: &mut Leaves,
) -> Result<(), ServiceError> {
    let progress = |stage: &str, phase: Phase| convert::progress(stage, phase, ctx.elapsed_ms());
    let gone = || ServiceError::new(Code::Cancelled, Reason::Cancelled, "the client went away");
    if !emit(progress("queue", Phase::Finished)) {
        return Err(gone());
    }
    st.checkpoint(ctx, "queue")?;
    let Some(robot) = req.robot.as_ref() else {
        return Err(ServiceError::invalid(
            "robot",
            "missing: joint state and base_from_camera are required",
        ));
    };
    let Some(bp) = robot.base_from_camera.as_ref() else {
        return Err(ServiceError::invalid("robot.base_from_camera", "missing"));
    };
    let base_from_camera = convert::pose("robot.base_from_camera", bp)?;
    let state = convert::robot_state(robot)?;
    let opts = convert::plan_options(req.options.as_ref())?;
    let mut dopts = convert::detect_options(req.detect.as_ref(), st.limits())?;
    dopts.keep_outlines = true;
    let (_, planner) = st.planner_for(&robot.robot_id, &robot.urdf)?;
    let cloud = convert::sensor(req.sensor.as_ref(), st.limits())?;
    if !emit(progress("perception", Phase::Started)) {
        return Err(gone());
    }
    let det = st.perceive(&cloud, &dopts, Some(base_from_camera))?;
    leaves.holes = det.holes.len();
    leaves.points = det.cloud.points;
    if !emit(progress("perception", Phase::Finished)) || !emit(convert::holes_event(&det)) {
        return Err(gone());
    }
    st.checkpoint(ctx, "perception")?;
    if !emit(progress("planning", Phase::Started)) {
        return Err(gone());
    }
    let input = PlanInput {
        detection: &det,
        cloud: &cloud,
        base_from_camera,
        state: &state,
    };
    let t = Instant::now();
    let outcome = plan(&planner, &input, &opts, Some(&ctx.cancel));
    let plan_ms = t.elapsed().as_secs_f64() * 1e3;
    leaves.svg = Some(crate::perception::svg::render(&det, Some(&cloud)));
    leaves.plan_svg = Some(crate::pipeline::picture::render(
        &planner,
        &cloud,
        &base_from_camera,
        &det,
        (&outcome).into(),
    ));
    st.metrics.stage("planning", plan_ms);
    let outcome = match outcome {
        Ok(o) => o,
        Err(e) => {
            // A cancel inside planning: say whether it was the deadline.
            if e.code == crate::planning::plan::FailureCode::Cancelled {
                st.checkpoint(ctx, "planning")?;
            }
            return Err(from_plan(&e));
        }
    };
    st.checkpoint(ctx, "planning")?;
    let trajectories = std::iter::once(convert::trajectory_event(&outcome.plan, true)).chain(
        outcome
            .alternatives
            .iter()
            .map(|alt| convert::trajectory_event(alt, false)),
    );
    for ev in std::iter::once(progress("planning", Phase::Finished)).chain(trajectories) {
        if !emit(ev) {
            return Err(gone());
        }
    }
    // The summary's total counts the trajectories' sending.
    let summary =
        convert::summary_event(&det, &outcome, plan_ms, ctx.elapsed_ms(), &ctx.request_id);
    if !emit(summary) {
        return Err(gone());
    }
    Ok(())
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
