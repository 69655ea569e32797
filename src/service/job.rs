//! The life of a job, the same for every entry point (gRPC DetectHoles, PlanInsertion and
//! RegisterRobot, REST `POST /v1/detect`):
//!
//! 1. refused at once while the server drains or when the queue is full;
//! 2. run on a worker, where a panic is caught, and kept in the recent jobs as the worker
//!    finished it (with what it leaves: counts and pictures);
//! 3. answered with its result (or its panic) when the worker returns, with DEADLINE_EXCEEDED
//!    when the deadline passes first, or with CANCELLED when the client goes first; the last two
//!    cancel the job, which stops at its next stage boundary;
//! 4. counted in the metrics (per method and code, and the total time) and logged, once.

use std::future::Future;
use std::sync::Arc;
use std::sync::atomic::Ordering;

use tonic::Code;

use crate::service::error::{Reason, ServiceError, draining, refusal};
use crate::service::state::{AppState, JobCtx, JobRecord};

/// What a finished job leaves in its record.
#[derive(Debug, Default)]
pub struct Leaves {
    pub holes: usize,
    pub points: usize,
    /// The detection picture.
    pub svg: Option<String>,
    /// The plan picture.
    pub plan_svg: Option<String>,
}

/// A job of one request, before it is queued.
pub struct Job {
    state: Arc<AppState>,
    method: &'static str,
    ctx: JobCtx,
}

/// A queued job, to be answered.
pub struct Pending<T> {
    job: Job,
    rx: tokio::sync::oneshot::Receiver<Result<Result<T, ServiceError>, String>>,
}

impl Job {
    pub fn new(state: &Arc<AppState>, method: &'static str, ctx: &JobCtx) -> Self {
        Job {
            state: state.clone(),
            method,
            ctx: ctx.clone(),
        }
    }

    /// Queues `work`, which runs on a worker after the stage hook's `"start"`.
    ///
    /// # Errors
    /// UNAVAILABLE while draining, RESOURCE_EXHAUSTED when the queue is full (already counted
    /// and logged).
    pub fn submit<T, F>(self, work: F) -> Result<Pending<T>, ServiceError>
    where
        T: Send + 'static,
        F: FnOnce(&AppState, &JobCtx, &mut Leaves) -> Result<T, ServiceError> + Send + 'static,
    {
        if self.state.draining.load(Ordering::SeqCst) {
            return Err(self.refused(draining()));
        }
        let (state, ctx, method) = (self.state.clone(), self.ctx.clone(), self.method);
        let submitted = self.state.pool.submit(move || {
            let mut leaves = Leaves::default();
            let r = state
                .pool
                .catch(|| {
                    state.at_stage(&ctx, "start");
                    work(&state, &ctx, &mut leaves)
                })
                .unwrap_or_else(|panic| Err(ServiceError::internal(&ctx.request_id, &panic)));
            state.record(record(method, &ctx, r.as_ref().map(|_| ()), leaves));
            r
        });
        match submitted {
            Ok(rx) => Ok(Pending { job: self, rx }),
            Err(r) => Err(self.refused(refusal(r))),
        }
    }

    fn refused(&self, e: ServiceError) -> ServiceError {
        finish(&self.state, self.method, &self.ctx, Err(&e));
        e
    }
}

impl<T> Pending<T> {
    /// The job's answer: the worker's result, or the deadline's or the client's departure
    /// (`gone` resolving) if either comes first, which cancels the job.
    ///
    /// # Errors
    /// The job's error, INTERNAL for a panic or a lost job, DEADLINE_EXCEEDED, CANCELLED.
    pub async fn answer(self, gone: impl Future<Output = ()>) -> Result<T, ServiceError> {
        let Pending { job, rx } = self;
        let ctx = &job.ctx;
        let deadline = async {
            match ctx.deadline {
                Some(d) => tokio::time::sleep_until(d.into()).await,
                None => std::future::pending().await,
            }
        };
        let r = tokio::select! {
            biased;
            r = rx => match r {
                Ok(Ok(r)) => r,
                Ok(Err(panic)) => Err(ServiceError::internal(&ctx.request_id, &panic)),
                Err(_) => Err(ServiceError::internal(&ctx.request_id, "the job was lost")),
            },
            () = deadline => {
                ctx.cancel.store(true, Ordering::SeqCst);
                Err(ServiceError::new(
                    Code::DeadlineExceeded,
                    Reason::Cancelled,
                    format!("the deadline passed before the job ({}) finished", job.method),
                ))
            }
            () = gone => {
                ctx.cancel.store(true, Ordering::SeqCst);
                Err(ServiceError::new(Code::Cancelled, Reason::Cancelled, "the client went away"))
            }
        };
        finish(&job.state, job.method, ctx, r.as_ref().map(|_| ()));
        r
    }
}

/// The recent-jobs entry of a job the worker finished.
fn record(
    method: &'static str,
    ctx: &JobCtx,
    outcome: Result<(), &ServiceError>,
    leaves: Leaves,
) -> JobRecord {
    let (outcome, message) = match outcome {
        Ok(()) => ("OK".to_string(), String::new()),
        Err(e) => (format!("{:?}", e.code), e.message.clone()),
    };
    JobRecord {
        id: ctx.request_id.clone(),
        method,
        outcome,
        message,
        duration_ms: ctx.elapsed_ms(),
        holes: leaves.holes,
        points: leaves.points,
        svg: leaves.svg,
        plan_svg: leaves.plan_svg,
    }
}

/// Counts an answer (per method and code, and its time since arrival) and logs it.
pub fn finish(
    state: &AppState,
    method: &'static str,
    ctx: &JobCtx,
    outcome: Result<(), &ServiceError>,
) {
    let code = match outcome {
        Ok(()) => "OK".to_string(),
        Err(e) => format!("{:?}", e.code),
    };
    let ms = ctx.elapsed_ms();
    state.metrics.request(method, &code);
    state.metrics.stage(&format!("{method}.total"), ms);
    match outcome {
        Ok(()) => tracing::info!(method, request_id = %ctx.request_id, ms, "done"),
        Err(e) => {
            tracing::warn!(method, request_id = %ctx.request_id, ms, code = ?e.code, reason = e.reason_name(), "{}", e.message);
        }
    }
}
