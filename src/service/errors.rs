//! The one error catalogue of the service (Meilisearch-style error-code table).
//!
//! Every error a client can see has a stable `code`, an HTTP status and a title, listed once in
//! [`Code`]; [`ApiError`] serialises it as RFC 9457 `application/problem+json`:
//! `{type, title, status, detail, code, request_id}`. Internal errors get a generic detail plus
//! the request id; the real error goes to the log.
//!
//! The catalogue also holds the codes of a failed or canceled job (`job.error.code`): the
//! pipeline's (`invalid_input`, `initial_map_required`, `numerical_failure`, `canceled`), plus
//! `mesh_unavailable`, `model_unavailable`, `timeout` (`--job-timeout-s`), `too_many_attempts` (PostgreSQL: the job's lease expired after its
//! `--max-attempts`-th start) and `internal` (a panic in a job). [`Code::PROBLEM`] lists the codes answered
//! as problem+json (the `Problem` schema of `openapi.yaml`), [`Code::JOB`] those of a job (its
//! `Job.error` schema); `internal` is in both. A job code's status is the one a synchronous answer
//! would have; jobs report it in their view, never as a response status.

use axum::http::{HeaderValue, StatusCode, header};
use axum::response::{IntoResponse, Response};
use serde::Serialize;

/// Stable error codes with their HTTP status and title.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Code {
    MalformedJson,
    InvalidRequest,
    UnknownField,
    InvalidQuery,
    InvalidIdempotencyKey,
    UnsupportedMediaType,
    PayloadTooLarge,
    RequestTimeout,
    RouteNotFound,
    MethodNotAllowed,
    MeshNotFound,
    JobNotFound,
    UnknownMesh,
    MeshParseError,
    InvalidMesh,
    MeshTooLarge,
    InvalidInitialMap,
    InvalidFunctionalMap,
    InvalidGroundTruth,
    InvalidYBasis,
    InvalidOptions,
    JobTooLarge,
    IdempotencyKeyReused,
    MeshInUse,
    ResultNotReady,
    ResultUnavailable,
    JobFinished,
    QueueFull,
    NotReady,
    Internal,
    InvalidInput,
    InitialMapRequired,
    NumericalFailure,
    Canceled,
    MeshUnavailable,
    TooManyAttempts,
    ModelNotFound,
    UnknownModel,
    InvalidModel,
    ModelMismatch,
    ModelInUse,
    ModelUnavailable,
    Unauthorized,
    Timeout,
    QuotaBytesExceeded,
    QuotaMeshesExceeded,
    QuotaJobsExceeded,
    InsufficientStorage,
}

impl Code {
    /// Every code.
    pub const ALL: &'static [Code] = &[
        Code::MalformedJson,
        Code::InvalidRequest,
        Code::UnknownField,
        Code::InvalidQuery,
        Code::InvalidIdempotencyKey,
        Code::UnsupportedMediaType,
        Code::PayloadTooLarge,
        Code::RequestTimeout,
        Code::RouteNotFound,
        Code::MethodNotAllowed,
        Code::MeshNotFound,
        Code::JobNotFound,
        Code::UnknownMesh,
        Code::MeshParseError,
        Code::InvalidMesh,
        Code::MeshTooLarge,
        Code::InvalidInitialMap,
        Code::InvalidFunctionalMap,
        Code::InvalidGroundTruth,
        Code::InvalidYBasis,
        Code::InvalidOptions,
        Code::JobTooLarge,
        Code::IdempotencyKeyReused,
        Code::MeshInUse,
        Code::ResultNotReady,
        Code::ResultUnavailable,
        Code::JobFinished,
        Code::QueueFull,
        Code::NotReady,
        Code::Internal,
        Code::InvalidInput,
        Code::InitialMapRequired,
        Code::NumericalFailure,
        Code::Canceled,
        Code::MeshUnavailable,
        Code::TooManyAttempts,
        Code::ModelNotFound,
        Code::UnknownModel,
        Code::InvalidModel,
        Code::ModelMismatch,
        Code::ModelInUse,
        Code::ModelUnavailable,
        Code::Unauthorized,
        Code::Timeout,
        Code::QuotaBytesExceeded,
        Code::QuotaMeshesExceeded,
        Code::QuotaJobsExceeded,
        Code::InsufficientStorage,
    ];

    /// The codes a response can carry (`Problem.code` of `openapi.yaml`).
    pub const PROBLEM: &'static [Code] = &[
        Code::MalformedJson,
        Code::InvalidRequest,
        Code::UnknownField,
        Code::InvalidQuery,
        Code::InvalidIdempotencyKey,
        Code::UnsupportedMediaType,
        Code::PayloadTooLarge,
        Code::RequestTimeout,
        Code::RouteNotFound,
        Code::MethodNotAllowed,
        Code::MeshNotFound,
        Code::JobNotFound,
        Code::UnknownMesh,
        Code::MeshParseError,
        Code::InvalidMesh,
        Code::MeshTooLarge,
        Code::InvalidInitialMap,
        Code::InvalidFunctionalMap,
        Code::InvalidGroundTruth,
        Code::InvalidYBasis,
        Code::InvalidOptions,
        Code::JobTooLarge,
        Code::IdempotencyKeyReused,
        Code::MeshInUse,
        Code::ResultNotReady,
        Code::ResultUnavailable,
        Code::JobFinished,
        Code::QueueFull,
        Code::NotReady,
        Code::Internal,
        Code::ModelNotFound,
        Code::UnknownModel,
        Code::InvalidModel,
        Code::ModelMismatch,
        Code::ModelInUse,
        Code::Unauthorized,
        Code::QuotaBytesExceeded,
        Code::QuotaMeshesExceeded,
        Code::QuotaJobsExceeded,
        Code::InsufficientStorage,
    ];

    /// The codes of a failed or canceled job (`Job.error.code` of `openapi.yaml`).
    pub const JOB: &'static [Code] = &[
        Code::InvalidInput,
        Code::InitialMapRequired,
        Code::NumericalFailure,
        Code::Canceled,
        Code::MeshUnavailable,
        Code::TooManyAttempts,
        Code::ModelUnavailable,
        Code::Timeout,
        Code::Internal,
    ];

    /// `(status, code string, title)`.
    pub fn info(self) -> (StatusCode, &'static str, &'static str) {
        use StatusCode as S;
        match self {
            Code::MalformedJson => (S::BAD_REQUEST, "malformed_json", "Malformed JSON"),
            Code::InvalidRequest => (
                S::UNPROCESSABLE_ENTITY,
                "invalid_request",
                "Request body does not match the schema",
            ),
            Code::UnknownField => (S::UNPROCESSABLE_ENTITY, "unknown_field", "Unknown field"),
            Code::InvalidQuery => (S::BAD_REQUEST, "invalid_query", "Invalid query parameter"),
            Code::InvalidIdempotencyKey => (
                S::BAD_REQUEST,
                "invalid_idempotency_key",
                "Invalid Idempotency-Key header",
            ),
            Code::UnsupportedMediaType => (
                S::UNSUPPORTED_MEDIA_TYPE,
                "unsupported_media_type",
                "Unsupported media type",
            ),
            Code::PayloadTooLarge => (
                S::PAYLOAD_TOO_LARGE,
                "payload_too_large",
                "Request body too large",
            ),
            Code::RequestTimeout => (S::REQUEST_TIMEOUT, "request_timeout", "Request timed out"),
            Code::RouteNotFound => (S::NOT_FOUND, "route_not_found", "No such route"),
            Code::MethodNotAllowed => (
                S::METHOD_NOT_ALLOWED,
                "method_not_allowed",
                "Method not allowed",
            ),
            Code::MeshNotFound => (S::NOT_FOUND, "mesh_not_found", "Mesh not found"),
            Code::JobNotFound => (S::NOT_FOUND, "job_not_found", "Job not found"),
            Code::UnknownMesh => (
                S::UNPROCESSABLE_ENTITY,
                "unknown_mesh",
                "The job refers to an unknown mesh",
            ),
            Code::MeshParseError => (
                S::UNPROCESSABLE_ENTITY,
                "mesh_parse_error",
                "The mesh file cannot be parsed",
            ),
            Code::InvalidMesh => (
                S::UNPROCESSABLE_ENTITY,
                "invalid_mesh",
                "The mesh is not a valid manifold triangle mesh",
            ),
            Code::MeshTooLarge => (
                S::UNPROCESSABLE_ENTITY,
                "mesh_too_large",
                "The mesh has more vertices or faces than allowed",
            ),
            Code::InvalidInitialMap => (
                S::UNPROCESSABLE_ENTITY,
                "invalid_initial_map",
                "Invalid initial map",
            ),
            Code::InvalidFunctionalMap => (
                S::UNPROCESSABLE_ENTITY,
                "invalid_functional_map",
                "Invalid functional map",
            ),
            Code::InvalidGroundTruth => (
                S::UNPROCESSABLE_ENTITY,
                "invalid_ground_truth",
                "Invalid ground truth",
            ),
            Code::InvalidYBasis => (
                S::UNPROCESSABLE_ENTITY,
                "invalid_y_basis",
                "Invalid y_basis",
            ),
            Code::InvalidOptions => (
                S::UNPROCESSABLE_ENTITY,
                "invalid_options",
                "Invalid job options",
            ),
            Code::JobTooLarge => (
                S::UNPROCESSABLE_ENTITY,
                "job_too_large",
                "The job exceeds a limit of this service",
            ),
            Code::IdempotencyKeyReused => (
                S::UNPROCESSABLE_ENTITY,
                "idempotency_key_reused",
                "Idempotency-Key reused with a different body",
            ),
            Code::MeshInUse => (
                S::CONFLICT,
                "mesh_in_use",
                "The mesh is used by an unfinished job",
            ),
            Code::ResultNotReady => (
                S::CONFLICT,
                "result_not_ready",
                "The job has no result (yet)",
            ),
            Code::ResultUnavailable => (
                S::CONFLICT,
                "result_unavailable",
                "The result is not available in this format",
            ),
            Code::JobFinished => (S::CONFLICT, "job_finished", "The job has already finished"),
            Code::QueueFull => (
                S::SERVICE_UNAVAILABLE,
                "queue_full",
                "The job queue is full",
            ),
            Code::NotReady => (S::SERVICE_UNAVAILABLE, "not_ready", "Service not ready"),
            Code::Internal => (S::INTERNAL_SERVER_ERROR, "internal", "Internal error"),
            Code::InvalidInput => (
                S::UNPROCESSABLE_ENTITY,
                "invalid_input",
                "The pipeline refused its input",
            ),
            Code::InitialMapRequired => (
                S::UNPROCESSABLE_ENTITY,
                "initial_map_required",
                "An initial map is required",
            ),
            Code::NumericalFailure => (
                S::INTERNAL_SERVER_ERROR,
                "numerical_failure",
                "A numerical stage failed",
            ),
            Code::Canceled => (S::CONFLICT, "canceled", "The job was canceled"),
            Code::MeshUnavailable => (
                S::CONFLICT,
                "mesh_unavailable",
                "A mesh of the job is no longer available",
            ),
            Code::TooManyAttempts => (
                S::INTERNAL_SERVER_ERROR,
                "too_many_attempts",
                "The job's worker stopped during each of its attempts",
            ),
            Code::ModelNotFound => (S::NOT_FOUND, "model_not_found", "Model not found"),
            Code::UnknownModel => (
                S::UNPROCESSABLE_ENTITY,
                "unknown_model",
                "The job refers to an unknown model",
            ),
            Code::InvalidModel => (
                S::UNPROCESSABLE_ENTITY,
                "invalid_model",
                "Not a valid flowmatch model file",
            ),
            Code::ModelMismatch => (
                S::UNPROCESSABLE_ENTITY,
                "model_mismatch",
                "The model does not fit the job",
            ),
            Code::ModelInUse => (
                S::CONFLICT,
                "model_in_use",
                "The model is used by an unfinished job",
            ),
            Code::ModelUnavailable => (
                S::CONFLICT,
                "model_unavailable",
                "The model of the job is no longer available",
            ),
            Code::Timeout => (
                S::GATEWAY_TIMEOUT,
                "timeout",
                "The job ran longer than this service's deadline",
            ),
            Code::Unauthorized => (
                S::UNAUTHORIZED,
                "unauthorized",
                "A valid API key is required",
            ),
            Code::QuotaBytesExceeded => (
                S::INSUFFICIENT_STORAGE,
                "quota_bytes_exceeded",
                "The owner's storage quota (bytes) is exhausted",
            ),
            Code::QuotaMeshesExceeded => (
                S::INSUFFICIENT_STORAGE,
                "quota_meshes_exceeded",
                "The owner's mesh quota is exhausted",
            ),
            Code::QuotaJobsExceeded => (
                S::TOO_MANY_REQUESTS,
                "quota_jobs_exceeded",
                "The owner has as many jobs in flight as its quota allows",
            ),
            Code::InsufficientStorage => (
                S::INSUFFICIENT_STORAGE,
                "insufficient_storage",
                "The service is short of disk space",
            ),
        }
    }

    pub fn as_str(self) -> &'static str {
        self.info().1
    }

    /// The job code of a pipeline error (`None` for a code outside [`Code::JOB`]).
    pub fn of_job(code: &str) -> Option<Code> {
        Code::JOB.iter().copied().find(|c| c.as_str() == code)
    }
}

/// An error answered as `application/problem+json`.
#[derive(Debug)]
pub struct ApiError {
    pub code: Code,
    pub detail: String,
    /// Seconds for a `Retry-After` header.
    pub retry_after: Option<u64>,
}

impl ApiError {
    pub fn new(code: Code, detail: impl Into<String>) -> ApiError {
        ApiError {
            code,
            detail: detail.into(),
            retry_after: None,
        }
    }

    /// An internal error: `err` goes to the log, the client gets a generic message.
    pub fn internal(err: impl std::fmt::Display) -> ApiError {
        tracing::error!(error = %err, request_id = %current_request_id(), "internal error");
        ApiError::new(
            Code::Internal,
            "an internal error occurred; quote the request id when reporting it",
        )
    }
}

impl std::fmt::Display for ApiError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}: {}", self.code.as_str(), self.detail)
    }
}

impl std::error::Error for ApiError {}

impl From<sqlx::Error> for ApiError {
    fn from(e: sqlx::Error) -> Self {
        ApiError::internal(format!("database: {e}"))
    }
}

/// RFC 9457 problem details with the `code` extension.
#[derive(Serialize)]
struct Problem<'a> {
    #[serde(rename = "type")]
    type_: String,
    title: &'a str,
    status: u16,
    detail: &'a str,
    code: &'a str,
    request_id: String,
}

pub const PROBLEM_JSON: &str = "application/problem+json";

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        let (status, code, title) = self.code.info();
        let body = Problem {
            type_: format!("urn:flowmatch:error:{code}"),
            title,
            status: status.as_u16(),
            detail: &self.detail,
            code,
            request_id: current_request_id(),
        };
        let bytes = serde_json::to_vec(&body).unwrap_or_default();
        let mut resp = (status, bytes).into_response();
        resp.headers_mut()
            .insert(header::CONTENT_TYPE, HeaderValue::from_static(PROBLEM_JSON));
        if let Some(s) = self.retry_after
            && let Ok(v) = HeaderValue::from_str(&s.to_string())
        {
            resp.headers_mut().insert(header::RETRY_AFTER, v);
        }
        resp
    }
}

tokio::task_local! {
    /// The `x-request-id` of the request being served (set by the request-id middleware).
    pub static REQUEST_ID: String;
}

/// The current request id, or `"-"` outside a request.
pub fn current_request_id() -> String {
    REQUEST_ID
        .try_with(|s| s.clone())
        .unwrap_or_else(|_| "-".to_string())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn codes_are_unique_and_statuses_are_errors() {
        let mut seen = std::collections::HashSet::new();
        for c in Code::ALL {
            let (status, code, _) = c.info();
            assert!(seen.insert(code), "duplicate code {code}");
            assert!(status.is_client_error() || status.is_server_error());
            // The serde name equals the catalogue string.
            assert_eq!(serde_json::to_value(c).unwrap(), code);
        }
        assert_eq!(seen.len(), Code::ALL.len());
        // Every code is answered or reported by a job (or both).
        for c in Code::ALL {
            assert!(Code::PROBLEM.contains(c) || Code::JOB.contains(c), "{c:?}");
        }
        assert_eq!(Code::of_job("canceled"), Some(Code::Canceled));
        assert_eq!(Code::of_job("malformed_json"), None);
    }
}
