//! Every service error, mapped once to a gRPC status (and an HTTP status for REST): the code,
//! a message naming the stage and the reason, and the machine-readable reason in the status
//! details (`google.rpc.ErrorInfo`, plus `google.rpc.BadRequest` naming the field).

use tonic::Code;
use tonic_types::{ErrorDetails, StatusExt};

use crate::perception::error::{CloudError, DetectError};
use crate::planning::plan::{FailureCode, PlanFailure};

/// The error domain of `ErrorInfo`.
pub const ERROR_DOMAIN: &str = "holeplan.v1";

/// The machine-readable reason of a failed request (`ErrorInfo.reason`, the proto's
/// `FailureCode` by name: see `convert::failure_code`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Reason {
    /// The request is malformed or over a limit.
    InvalidInput,
    /// The queue is full, or the server is draining.
    Overloaded,
    /// The robot id is not registered here.
    UnknownRobot,
    /// No support plane in the cloud.
    NoPlane,
    /// A panic or a lost job: a defect of ours.
    Internal,
    /// The client went away or the deadline passed.
    Cancelled,
    /// Planning's own failure code.
    Plan(FailureCode),
}

/// A failed request.
#[derive(Debug, Clone)]
pub struct ServiceError {
    pub code: Code,
    pub reason: Reason,
    /// The request field at fault (for INVALID_ARGUMENT).
    pub field: Option<String>,
    pub message: String,
}

impl ServiceError {
    pub fn invalid(field: &str, message: impl Into<String>) -> Self {
        ServiceError {
            code: Code::InvalidArgument,
            reason: Reason::InvalidInput,
            field: Some(field.to_string()),
            message: format!("{field}: {}", message.into()),
        }
    }

    pub fn new(code: Code, reason: Reason, message: impl Into<String>) -> Self {
        ServiceError {
            code,
            reason,
            field: None,
            message: message.into(),
        }
    }

    /// INTERNAL: a defect of ours, with the request id to quote in a report.
    pub fn internal(request_id: &str, what: &str) -> Self {
        ServiceError::new(
            Code::Internal,
            Reason::Internal,
            format!("internal error (request id {request_id}): {what}"),
        )
    }

    /// The reason's name as `ErrorInfo` and the REST body carry it (`INVALID_INPUT`, ...).
    pub fn reason_name(&self) -> &'static str {
        crate::service::convert::failure_code(self.reason).as_str_name()
    }

    /// The error with the stage prefixed to its message.
    pub fn at(mut self, stage: &str) -> Self {
        self.message = format!("{stage}: {}", self.message);
        self
    }

    /// The gRPC status with its details.
    pub fn to_status(&self, request_id: &str) -> tonic::Status {
        let mut details = ErrorDetails::new();
        details.set_error_info(
            self.reason_name(),
            ERROR_DOMAIN,
            [("request_id".to_string(), request_id.to_string())],
        );
        if let Some(f) = &self.field {
            details.add_bad_request_violation(f.clone(), self.message.clone());
        }
        tonic::Status::with_error_details(self.code, self.message.clone(), details)
    }

    /// The HTTP status of the REST endpoint.
    pub fn http_status(&self) -> u16 {
        match self.code {
            Code::InvalidArgument => 400,
            Code::NotFound => 404,
            Code::FailedPrecondition => 422,
            Code::ResourceExhausted => 429,
            Code::Unavailable => 503,
            Code::DeadlineExceeded => 504,
            Code::Unauthenticated => 401,
            _ => 500,
        }
    }
}

impl std::fmt::Display for ServiceError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}", self.message)
    }
}

/// A cloud problem is the caller's: INVALID_ARGUMENT on `field`.
/// The answer to a job the pool refused: a full queue (RESOURCE_EXHAUSTED, clients retry) or
/// a pool that has closed for shutdown.
pub fn refusal(r: crate::service::pool::Refused) -> ServiceError {
    match r {
        crate::service::pool::Refused::Full { capacity, workers } => ServiceError::new(
            Code::ResourceExhausted,
            Reason::Overloaded,
            format!(
                "the queue is full (queue_capacity {capacity}, {workers} workers busy); retry in a moment or on another replica"
            ),
        ),
        crate::service::pool::Refused::Closed => draining(),
    }
}

/// UNAVAILABLE while shutting down: new work goes to another replica.
pub fn draining() -> ServiceError {
    ServiceError::new(
        Code::Unavailable,
        Reason::Overloaded,
        "the server is draining (shutting down); retry on another replica",
    )
}

pub fn from_cloud(field: &str, e: &CloudError) -> ServiceError {
    match e {
        CloudError::TooManyPoints { .. } | CloudError::GridTooLarge { .. } => ServiceError {
            code: Code::InvalidArgument,
            reason: Reason::InvalidInput,
            field: Some(field.into()),
            message: format!("{field}: {e} (the server's max_points limit)"),
        },
        CloudError::DecodeBudget { .. } => ServiceError {
            code: Code::InvalidArgument,
            reason: Reason::InvalidInput,
            field: Some(field.into()),
            message: format!("{field}: {e} (the server's max_decoded_bytes limit)"),
        },
        _ => ServiceError::invalid(field, e.to_string()),
    }
}

/// Detection errors: bad clouds and options are INVALID_ARGUMENT, no table FAILED_PRECONDITION.
pub fn from_detect(e: &DetectError) -> ServiceError {
    match e {
        DetectError::Cloud(c) => from_cloud("sensor", c),
        DetectError::NoPlane(_) => {
            ServiceError::new(Code::FailedPrecondition, Reason::NoPlane, e.to_string())
        }
        DetectError::BadOption { name, .. } => {
            ServiceError::invalid(&format!("options.{name}"), e.to_string())
        }
    }
}

/// Planning failures: bad state or options are INVALID_ARGUMENT, a cancel CANCELLED, a failed
/// check INTERNAL (a plan we would not hand out), the rest FAILED_PRECONDITION.
pub fn from_plan(e: &PlanFailure) -> ServiceError {
    let reason = Reason::Plan(e.code);
    let (code, field) = match e.code {
        FailureCode::InvalidRobotState => (Code::InvalidArgument, Some("robot")),
        FailureCode::InvalidOptions => (Code::InvalidArgument, Some("options")),
        FailureCode::Cancelled => (Code::Cancelled, None),
        FailureCode::CheckFailed => (Code::Internal, None),
        _ => (Code::FailedPrecondition, None),
    };
    ServiceError {
        code,
        reason,
        field: field.map(str::to_string),
        message: format!("planning: {}", e.message),
    }
}
