//! The service's one error type: every failure a handler can meet, each
//! answered as an RFC 9457 `application/problem+json` document.

use axum::http::{HeaderValue, StatusCode, header};
use axum::response::{IntoResponse, Response};

use super::store::Absence;
use crate::schema::{FieldError, ProblemDetails};

/// The media type of every error body.
pub const PROBLEM_JSON: &str = "application/problem+json";

/// The `type` URI of the service's own problems (the schema names its own).
pub fn problem_type(slug: &str) -> String {
    format!("urn:motion-design:problem:{slug}")
}

#[derive(Debug, thiserror::Error)]
pub enum ApiError {
    /// 400 or 422, as the schema decided: a malformed or invalid job,
    /// with its own problem document (field pointers included).
    #[error("{}: {}", .0.title, .0.detail)]
    InvalidJob(ProblemDetails),

    /// 400: the body could not be read (e.g. the connection broke mid-body).
    #[error("the request body could not be read: {0}")]
    UnreadableBody(String),

    /// 408: the body did not arrive within `--body-read-timeout`.
    #[error("the request body did not arrive within {limit:?}")]
    BodyTimedOut { limit: std::time::Duration },

    /// 413: the body is longer than `--max-body-bytes`.
    #[error("the request body is larger than the limit of {limit} bytes")]
    BodyTooLarge { limit: usize },

    /// 415: a job must be sent as `application/json`.
    #[error("unsupported content type {found:?}")]
    UnsupportedMediaType { found: Option<String> },

    /// 406: the client's `Accept` header admits none of the documents this
    /// route can answer with (or cannot be read).
    #[error("none of {offered:?} is acceptable")]
    NotAcceptable {
        accept: String,
        offered: Vec<&'static str>,
    },

    /// 409: the job has no motion (yet) to answer with.
    #[error("job {id} has no motion: it is {status}")]
    NoMotionYet { id: String, status: &'static str },

    /// 404: no such job; `absence` says whether it was never issued, lost
    /// in a restart, or forgotten.
    #[error("no job {id}")]
    JobNotFound { id: String, absence: Absence },

    /// 404: the viewer has no file of this name (`GET /web/{name}`).
    #[error("no viewer file {name}")]
    AssetNotFound { name: String },

    /// 404: no example job of this name (`GET /v1/examples/{name}`).
    #[error("no example {name}")]
    ExampleNotFound { name: String },

    /// 404: no such route.
    #[error("no route {path}")]
    RouteNotFound { path: String },

    /// 405: the route exists but not with this method.
    #[error("method {method} not allowed")]
    MethodNotAllowed { method: String },

    /// 503 with `Retry-After`: the solver queue is full.
    #[error("the solver queue is full")]
    Overloaded { retry_after_secs: u64 },

    /// 503 with `Retry-After`: the job's memory would pass the budget now.
    #[error("the job needs {needed} bytes beyond the memory budget")]
    OutOfMemory {
        needed: usize,
        budget: usize,
        retry_after_secs: u64,
    },

    /// 503 with `Retry-After`: the server is shutting down and takes no new work.
    #[error("the server is shutting down")]
    ShuttingDown { retry_after_secs: u64 },

    /// 503 with `Retry-After`: the shared job store (Redis) did not answer.
    #[error("the job store is unavailable: {reason}")]
    StoreUnavailable {
        reason: String,
        retry_after_secs: u64,
    },

    /// 401 with `WWW-Authenticate: Bearer`: no token, or not one of ours.
    #[error("unauthorized: {reason}")]
    Unauthorized { reason: &'static str },

    /// 503: a synchronous job was cancelled by the shutdown's drain deadline.
    #[error("the job was cancelled because the server is shutting down")]
    CancelledByShutdown,

    /// 500: a bug. Logged with its cause; the client sees only that it happened.
    #[error("internal error: {0}")]
    Internal(String),
}

impl ApiError {
    pub fn status(&self) -> StatusCode {
        match self {
            ApiError::InvalidJob(problem) => {
                StatusCode::from_u16(problem.status).unwrap_or(StatusCode::UNPROCESSABLE_ENTITY)
            }
            ApiError::UnreadableBody(_) => StatusCode::BAD_REQUEST,
            ApiError::BodyTimedOut { .. } => StatusCode::REQUEST_TIMEOUT,
            ApiError::BodyTooLarge { .. } => StatusCode::PAYLOAD_TOO_LARGE,
            ApiError::UnsupportedMediaType { .. } => StatusCode::UNSUPPORTED_MEDIA_TYPE,
            ApiError::NotAcceptable { .. } => StatusCode::NOT_ACCEPTABLE,
            ApiError::NoMotionYet { .. } => StatusCode::CONFLICT,
            ApiError::JobNotFound { .. }
            | ApiError::AssetNotFound { .. }
            | ApiError::ExampleNotFound { .. }
            | ApiError::RouteNotFound { .. } => StatusCode::NOT_FOUND,
            ApiError::MethodNotAllowed { .. } => StatusCode::METHOD_NOT_ALLOWED,
            ApiError::Overloaded { .. }
            | ApiError::OutOfMemory { .. }
            | ApiError::ShuttingDown { .. }
            | ApiError::StoreUnavailable { .. }
            | ApiError::CancelledByShutdown => StatusCode::SERVICE_UNAVAILABLE,
            ApiError::Unauthorized { .. } => StatusCode::UNAUTHORIZED,
            ApiError::Internal(_) => StatusCode::INTERNAL_SERVER_ERROR,
        }
    }

    /// The problem document the client sees.
    pub fn problem(&self) -> ProblemDetails {
        let status = self.status().as_u16();
        let own = |slug: &str, title: &str, detail: String| ProblemDetails {
            kind: problem_type(slug),
            title: title.to_owned(),
            status,
            detail,
            errors: Vec::<FieldError>::new(),
        };
        match self {
            ApiError::InvalidJob(problem) => problem.clone(),
            ApiError::UnreadableBody(_) => own(
                "unreadable-body",
                "Unreadable request body",
                self.to_string(),
            ),
            ApiError::BodyTimedOut { .. } => {
                own("body-timed-out", "Request body timed out", self.to_string())
            }
            ApiError::BodyTooLarge { .. } => {
                own("body-too-large", "Request body too large", self.to_string())
            }
            ApiError::UnsupportedMediaType { found } => own(
                "unsupported-media-type",
                "Unsupported media type",
                match found {
                    Some(found) => format!(
                        "a job must be sent as application/json, not {}",
                        excerpt(found)
                    ),
                    None => "a job must be sent with Content-Type: application/json".to_owned(),
                },
            ),
            ApiError::NotAcceptable { accept, offered } => own(
                "not-acceptable",
                "Not acceptable",
                format!(
                    "Accept: {} admits none of the documents this route answers with: {}",
                    excerpt(accept),
                    offered.join(", ")
                ),
            ),
            ApiError::NoMotionYet { id, status } => own(
                "no-motion-yet",
                "No motion yet",
                format!(
                    "job {id} is {status}: it has no motion to answer with (a job has one once \
                     it succeeded, or was cancelled mid-run)"
                ),
            ),
            ApiError::JobNotFound { id, absence } => own(
                "job-not-found",
                "Job not found",
                not_found_detail(&excerpt(id), *absence),
            ),
            ApiError::AssetNotFound { name } => own(
                "asset-not-found",
                "No such viewer file",
                format!("the viewer has no file {}", excerpt(name)),
            ),
            ApiError::ExampleNotFound { name } => own(
                "example-not-found",
                "No such example",
                format!(
                    "there is no example job {} (GET /v1/examples lists them)",
                    excerpt(name)
                ),
            ),
            ApiError::RouteNotFound { path } => own(
                "route-not-found",
                "Not found",
                format!("there is no route {}", excerpt(path)),
            ),
            ApiError::MethodNotAllowed { method } => own(
                "method-not-allowed",
                "Method not allowed",
                format!("this route does not take {}", excerpt(method)),
            ),
            ApiError::Overloaded { .. } => own(
                "overloaded",
                "Solver queue full",
                "every solver worker is busy and the queue is full; retry later".to_owned(),
            ),
            ApiError::OutOfMemory { needed, budget, .. } => own(
                "memory-budget",
                "Memory budget full",
                format!(
                    "the job needs up to {needed} bytes (its input, its solve and its answer) and \
                     the server's memory budget of {budget} bytes has no room for them now; \
                     retry later"
                ),
            ),
            ApiError::ShuttingDown { .. } => own(
                "shutting-down",
                "Shutting down",
                "the server is shutting down and takes no new jobs".to_owned(),
            ),
            ApiError::StoreUnavailable { reason, .. } => own(
                "store-unavailable",
                "Job store unavailable",
                format!("the job store (Redis) cannot be reached now ({reason}); retry later"),
            ),
            ApiError::Unauthorized { reason } => own(
                "unauthorized",
                "Unauthorized",
                format!("{reason}: send Authorization: Bearer <token> with a token of this server"),
            ),
            ApiError::CancelledByShutdown => own(
                "cancelled-by-shutdown",
                "Cancelled by shutdown",
                "the job did not finish before the server's drain deadline and was cancelled"
                    .to_owned(),
            ),
            // The cause stays in the log: it may name internals.
            ApiError::Internal(_) => own(
                "internal",
                "Internal server error",
                "the server met an error it did not expect; this is a bug".to_owned(),
            ),
        }
    }

    fn retry_after_secs(&self) -> Option<u64> {
        match self {
            ApiError::Overloaded { retry_after_secs }
            | ApiError::OutOfMemory {
                retry_after_secs, ..
            }
            | ApiError::ShuttingDown { retry_after_secs }
            | ApiError::StoreUnavailable {
                retry_after_secs, ..
            } => Some(*retry_after_secs),
            _ => None,
        }
    }
}

/// Why job `id` is not there, in words a client can act on.
fn not_found_detail(id: &str, absence: Absence) -> String {
    match absence {
        Absence::NeverIssued => format!("there is no job {id}: this server never issued that id"),
        Absence::BeforeRestart { started_at } => format!(
            "job {id} is not known to this server: it was submitted before the server \
             restarted at {}, and jobs kept in memory do not outlive the process",
            humantime::format_rfc3339_millis(started_at)
        ),
        Absence::Forgotten { retention } => format!(
            "there is no job {id} any more: it finished and was forgotten after its \
             retention time ({}), or was deleted",
            humantime::format_duration(retention)
        ),
    }
}

/// At most the first [`EXCERPT_CHARS`] characters of a client's value, for
/// an error document: the rest is only counted, so that a huge value is
/// not echoed back.
pub fn excerpt(value: &str) -> String {
    match value.char_indices().nth(EXCERPT_CHARS) {
        None => value.to_owned(),
        Some((cut, _)) => format!(
            "{}... ({} characters)",
            &value[..cut],
            value.chars().count()
        ),
    }
}

/// How much of a client's value an error document quotes.
pub const EXCERPT_CHARS: usize = 100;

/// The response for a problem document, with its status and media type.
pub fn problem_response(problem: &ProblemDetails) -> Response {
    let status = StatusCode::from_u16(problem.status).unwrap_or(StatusCode::INTERNAL_SERVER_ERROR);
    match serde_json::to_vec(problem) {
        Ok(body) => (
            status,
            [(header::CONTENT_TYPE, HeaderValue::from_static(PROBLEM_JSON))],
            body,
        )
            .into_response(),
        // A struct of strings and numbers always serializes; keep a body anyway.
        Err(_) => (
            status,
            [(header::CONTENT_TYPE, HeaderValue::from_static(PROBLEM_JSON))],
        )
            .into_response(),
    }
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        if let ApiError::Internal(cause) = &self {
            tracing::error!(%cause, "internal error");
        }
        let mut response = problem_response(&self.problem());
        if let Some(secs) = self.retry_after_secs() {
            response
                .headers_mut()
                .insert(header::RETRY_AFTER, HeaderValue::from(secs));
        }
        if matches!(self, ApiError::Unauthorized { .. }) {
            response.headers_mut().insert(
                header::WWW_AUTHENTICATE,
                HeaderValue::from_static("Bearer realm=\"motion-design\""),
            );
        }
        if matches!(self, ApiError::BodyTimedOut { .. }) {
            // The rest of the body may still come; this connection is done
            // (RFC 9110, 15.5.9).
            response
                .headers_mut()
                .insert(header::CONNECTION, HeaderValue::from_static("close"));
        }
        response
    }
}

impl From<ProblemDetails> for ApiError {
    fn from(problem: ProblemDetails) -> Self {
        ApiError::InvalidJob(problem)
    }
}

#[cfg(test)]
mod tests {
    use axum::body::to_bytes;

    use super::*;

    async fn body_of(response: Response) -> serde_json::Value {
        let bytes = to_bytes(response.into_body(), usize::MAX).await.unwrap();
        serde_json::from_slice(&bytes).unwrap()
    }

    #[tokio::test]
    async fn overload_is_a_problem_with_retry_after() {
        let response = ApiError::Overloaded {
            retry_after_secs: 3,
        }
        .into_response();
        assert_eq!(response.status(), StatusCode::SERVICE_UNAVAILABLE);
        assert_eq!(response.headers()[header::CONTENT_TYPE], PROBLEM_JSON);
        assert_eq!(response.headers()[header::RETRY_AFTER], "3");
        let body = body_of(response).await;
        assert_eq!(body["status"], 503);
        assert_eq!(body["type"], "urn:motion-design:problem:overloaded");
        assert!(body["title"].is_string() && body["detail"].is_string());
        assert!(body.get("errors").is_none(), "no empty error list");
    }

    #[tokio::test]
    async fn a_schema_problem_keeps_its_status_and_pointers() {
        let problem = ProblemDetails {
            kind: "urn:example:invalid-job".into(),
            title: "Invalid job".into(),
            status: 422,
            detail: "2 problems".into(),
            errors: vec![
                FieldError {
                    pointer: "/keys/2/rotation".into(),
                    message: "not a unit quaternion".into(),
                },
                FieldError {
                    pointer: "/period".into(),
                    message: "required when closed".into(),
                },
            ],
        };
        let response = ApiError::from(problem).into_response();
        assert_eq!(response.status(), StatusCode::UNPROCESSABLE_ENTITY);
        assert!(response.headers().get(header::RETRY_AFTER).is_none());
        let body = body_of(response).await;
        assert_eq!(body["errors"][0]["pointer"], "/keys/2/rotation");
        assert_eq!(body["errors"][1]["pointer"], "/period");
    }

    #[tokio::test]
    async fn internal_errors_do_not_leak_their_cause() {
        let response = ApiError::Internal("worker 3 lost /secret/path".into()).into_response();
        assert_eq!(response.status(), StatusCode::INTERNAL_SERVER_ERROR);
        let body = body_of(response).await;
        assert!(!body.to_string().contains("/secret/path"));
    }
}
