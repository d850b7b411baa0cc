//! The router and its handlers.

use std::any::Any;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use axum::body::Bytes;
use axum::extract::{DefaultBodyLimit, Path, Request, State};
use axum::http::{HeaderValue, Method, StatusCode, Uri, header};
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use axum::{Json, Router, middleware};
use serde::Serialize;
use tokio::sync::oneshot;
use tower::ServiceBuilder;
use tower_http::catch_panic::CatchPanicLayer;
use tower_http::request_id::{MakeRequestUuid, PropagateRequestIdLayer, SetRequestIdLayer};
use tower_http::trace::{DefaultOnFailure, DefaultOnResponse, TraceLayer};
use tracing::{Level, Span};
use uuid::Uuid;

use super::answers;
use super::auth;
use super::connections::requests::close_if_body_unread;
use super::error::{ApiError, problem_response};
use super::extract::{Accepted, Admission, JobDocument};
use super::metrics;
use super::pool::Refusal;
use super::request_id;
use super::runner::{self, Mode, Outcome};
use super::state::AppState;
use super::store::{Absence, Cancellation, Finished, JobView, Solved, Submission};
use crate::export::{self, Representation, web};
use crate::schema::OutputFormat;

/// The contract: served at `/v1/openapi.yaml` and kept equal to the routes by tests.
pub const OPENAPI_YAML: &str = include_str!("../../api/openapi.yaml");

/// The service's router; tests drive it directly or behind a real listener.
pub fn app(state: AppState) -> Router {
    let body_limit = state.config().max_body_bytes;
    let api = Router::new()
        .route("/v1/motions", post(solve_now))
        .route("/v1/jobs", post(submit_job))
        .route("/v1/jobs/{id}", get(get_job).delete(delete_job))
        .route("/v1/jobs/{id}/cancel", post(cancel_job))
        .route("/v1/jobs/{id}/result", get(job_result))
        .route("/v1/jobs/{id}/plot.svg", get(job_plot))
        .route("/v1/jobs/{id}/scene", get(job_scene))
        .route("/v1/examples", get(list_examples))
        .route("/v1/examples/{name}", get(get_example))
        .route("/v1/openapi.yaml", get(openapi))
        .route_layer(middleware::from_fn_with_state(
            state.api_tokens().clone(),
            auth::require,
        ));
    let metrics_route = Router::new()
        .route("/metrics", get(metrics_text))
        .route_layer(middleware::from_fn_with_state(
            state.metrics_tokens().clone(),
            auth::require,
        ));
    // The probes stay open, whatever the tokens; so does the viewer's page,
    // which holds no data (it asks the API, with the token it is given).
    Router::new()
        .merge(api)
        .merge(metrics_route)
        .route("/", get(viewer_page))
        .route("/web/{name}", get(viewer_file))
        .route("/healthz", get(healthz))
        .route("/readyz", get(readyz))
        .fallback(route_not_found)
        .method_not_allowed_fallback(method_not_allowed)
        .layer(DefaultBodyLimit::max(body_limit))
        .layer(middleware::from_fn(metrics::track_http))
        .layer(
            ServiceBuilder::new()
                .layer(middleware::from_fn(request_id::drop_unsafe))
                .layer(SetRequestIdLayer::x_request_id(MakeRequestUuid))
                .layer(
                    TraceLayer::new_for_http()
                        .make_span_with(request_span)
                        .on_response(DefaultOnResponse::new().level(Level::INFO))
                        // The response line above already has every status;
                        // a 503 under overload is the design working, and real
                        // bugs are logged as errors where they occur. A second
                        // line per refusal cost a tenth of the refusal rate.
                        .on_failure(DefaultOnFailure::new().level(Level::DEBUG)),
                )
                .layer(PropagateRequestIdLayer::x_request_id())
                .layer(middleware::from_fn(close_if_body_unread))
                .layer(CatchPanicLayer::custom(panic_response)),
        )
        .with_state(state)
}

/// One span per request, named by its request id so that the job's log
/// line (logged on a solver thread inside this span) can be traced back.
/// The path is the client's own text, so it is quoted and escaped (`?`):
/// in the human format a `%` field is written as it is, and a path could
/// then write fields of its own into the line. The request id needs no
/// quotes: only ids of a safe alphabet are kept ([`request_id::is_safe`]).
fn request_span(request: &Request) -> Span {
    let request_id = request
        .headers()
        .get(request_id::HEADER)
        .and_then(|value| value.to_str().ok())
        .unwrap_or_default();
    tracing::info_span!(
        "request",
        method = %request.method(),
        path = ?request.uri().path(),
        request_id = %request_id,
    )
}

fn panic_response(panic: Box<dyn Any + Send + 'static>) -> Response {
    let message = panic
        .downcast_ref::<&str>()
        .map(|s| (*s).to_owned())
        .or_else(|| panic.downcast_ref::<String>().cloned())
        .unwrap_or_default();
    ApiError::Internal(format!("handler panicked: {message}")).into_response()
}

/// Sets a job's cancel flag unless disarmed: held by the synchronous
/// handler, whose future hyper drops when the client goes away.
struct CancelOnDrop(Option<Arc<AtomicBool>>);

impl CancelOnDrop {
    fn disarm(mut self) {
        self.0 = None;
    }
}

impl Drop for CancelOnDrop {
    fn drop(&mut self) {
        if let Some(flag) = self.0.take() {
            flag.store(true, Ordering::Relaxed);
            tracing::info!("client went away: job cancelled");
        }
    }
}

fn refused(state: &AppState, refusal: Refusal) -> ApiError {
    refusal.into_error(state.config().retry_after_secs)
}

/// The documents a solved job can be answered with, the job's own
/// `output.format` first (it wins whenever the client accepts anything).
fn offered(format: OutputFormat) -> [Representation; 3] {
    let own = Representation::from(format);
    let other = match own {
        Representation::Gltf => Representation::Json,
        _ => Representation::Gltf,
    };
    [own, other, Representation::Svg]
}

/// Draws a kept job as `representation` on a solver thread (a picture
/// takes milliseconds the runtime should not lose), through the same bounded
/// pool as the jobs, within the memory budget.
async fn render(
    state: &AppState,
    solved: Arc<Solved>,
    representation: Representation,
) -> Result<Response, ApiError> {
    let memory = answers::admit_drawing(state, &solved.job, representation)?;
    let (deliver, delivered) = oneshot::channel();
    let span = Span::current();
    let drawn = Arc::clone(&solved);
    state
        .pool()
        .try_submit(
            Arc::new(AtomicBool::new(false)),
            Box::new(move |_: &AtomicBool| {
                let _entered = span.enter();
                let _ = deliver.send(export::write_result(
                    &drawn.job,
                    &drawn.result,
                    representation,
                ));
            }),
        )
        .map_err(|refusal| refused(state, refusal))?;
    let text = delivered
        .await
        .map_err(|_| ApiError::Internal("a rendering task ended without a document".into()))??;
    let result = Arc::clone(&solved.result);
    Ok(answers::answer_response(
        representation,
        Some(Bytes::from(text)),
        result,
        (memory, solved),
    ))
}

/// `POST /v1/motions`: solve through the pool and answer with the result,
/// as the job's `output.format` asks or `Accept` prefers.
async fn solve_now(
    State(state): State<AppState>,
    _: Admission,
    accepted: Accepted,
    JobDocument(job, _): JobDocument,
) -> Result<Response, ApiError> {
    let representation = accepted.choose(&offered(job.output_format()))?;
    let mut memory = answers::admit(&state, &job, representation)?;
    let cancel = Arc::new(AtomicBool::new(false));
    let (deliver, delivered) = oneshot::channel();
    let time_cap = state.config().max_time_limit;
    let span = Span::current();
    state
        .pool()
        .try_submit(
            Arc::clone(&cancel),
            Box::new(move |cancel: &AtomicBool| {
                let _entered = span.enter();
                let outcome = runner::run(
                    &job,
                    Mode::Sync,
                    representation,
                    cancel,
                    time_cap,
                    &mut |_| {},
                );
                // The solve's working set is gone; its answer stays until sent.
                if let Outcome::Succeeded(answer) = &outcome {
                    memory.shrink_to(answers::kept_bytes(&job, answer));
                }
                // The client may have gone; then nobody waits for this.
                let _ = deliver.send((outcome, memory));
            }),
        )
        .map_err(|refusal| refused(&state, refusal))?;
    metrics::job_submitted(Mode::Sync.label());
    let guard = CancelOnDrop(Some(cancel));
    let (outcome, memory) = delivered
        .await
        .map_err(|_| ApiError::Internal("a solver task ended without an outcome".into()))?;
    guard.disarm();
    match outcome {
        Outcome::Succeeded(answer) => Ok(answers::answer_response(
            answer.representation,
            answer.text.map(Bytes::from),
            answer.result,
            memory,
        )),
        // Only the shutdown's deadline cancels a job whose client still waits.
        Outcome::Cancelled(_) => Err(ApiError::CancelledByShutdown),
        Outcome::Failed(problem) => Ok(problem_response(&problem)),
    }
}

/// `POST /v1/jobs`: queue the job and answer 202 with where to poll.
async fn submit_job(
    State(state): State<AppState>,
    _: Admission,
    JobDocument(job, body): JobDocument,
) -> Result<Response, ApiError> {
    let representation = Representation::from(job.output_format());
    let memory = answers::admit(&state, &job, representation)?;
    let view = state
        .jobs()
        .submit(Submission {
            job,
            body,
            representation,
            memory,
        })
        .await?;
    metrics::job_submitted(Mode::Async.label());
    let location = format!("/v1/jobs/{}", view.id);
    let mut response = answers::job_response(StatusCode::ACCEPTED, view);
    if let Ok(location) = HeaderValue::from_str(&location) {
        response.headers_mut().insert(header::LOCATION, location);
    }
    Ok(response)
}

/// The job's id, or the 404 for an id that is not a UUID (never issued).
fn job_id(id: &str) -> Result<Uuid, ApiError> {
    Uuid::try_parse(id).map_err(|_| ApiError::JobNotFound {
        id: id.to_owned(),
        absence: Absence::NeverIssued,
    })
}

/// The 404 for job `id`, saying why the store has none.
fn not_found(state: &AppState, id: &str, uuid: Uuid) -> ApiError {
    ApiError::JobNotFound {
        id: id.to_owned(),
        absence: state.jobs().absence(uuid),
    }
}

/// The job `id` names as it reads now, or the 404 that says why there is none.
async fn job_view(state: &AppState, id: &str) -> Result<JobView, ApiError> {
    let uuid = job_id(id)?;
    state
        .jobs()
        .read(uuid)
        .await?
        .ok_or_else(|| not_found(state, id, uuid))
}

/// `GET /v1/jobs/{id}`
async fn get_job(
    State(state): State<AppState>,
    Path(id): Path<String>,
) -> Result<Response, ApiError> {
    let view = job_view(&state, &id).await?;
    Ok(answers::job_response(StatusCode::OK, view))
}

/// A job's finished run, or 409 while it has none (404 for no such job).
async fn finished_job(state: &AppState, id: String) -> Result<Finished, ApiError> {
    let view = job_view(state, &id).await?;
    view.result.ok_or(ApiError::NoMotionYet {
        id,
        status: view.status.label(),
    })
}

/// `GET /v1/jobs/{id}/result`: the answer document alone, in the job's
/// `output.format`, or another representation if `Accept` prefers it.
async fn job_result(
    State(state): State<AppState>,
    Path(id): Path<String>,
    accepted: Accepted,
) -> Result<Response, ApiError> {
    let finished = finished_job(&state, id).await?;
    let solved = Arc::clone(finished.solved());
    let format = solved.job.output_format();
    let representation = accepted.choose(&offered(format))?;
    if representation == Representation::from(format) {
        // Its text when already written (glTF, shared), else streamed.
        let text = solved.text.clone();
        let result = Arc::clone(&solved.result);
        return Ok(answers::answer_response(
            representation,
            text,
            result,
            solved,
        ));
    }
    render(&state, solved, representation).await
}

/// `GET /v1/jobs/{id}/plot.svg`: a picture of the job's motion.
async fn job_plot(
    State(state): State<AppState>,
    Path(id): Path<String>,
    accepted: Accepted,
) -> Result<Response, ApiError> {
    let representation = accepted.choose(&[Representation::Svg])?;
    let finished = finished_job(&state, id).await?;
    render(&state, Arc::clone(finished.solved()), representation).await
}

/// `GET /v1/jobs/{id}/scene`: what the viewer draws besides the result;
/// for a job with a motion, as the result is.
async fn job_scene(
    State(state): State<AppState>,
    Path(id): Path<String>,
) -> Result<Json<web::Scene>, ApiError> {
    let finished = finished_job(&state, id).await?;
    Ok(Json(web::scene(&finished.solved().job)))
}

#[derive(Serialize)]
struct ExampleList {
    examples: Vec<ExampleEntry>,
}

#[derive(Serialize)]
struct ExampleEntry {
    name: &'static str,
    href: String,
}

/// `GET /v1/examples`: the example jobs the binary carries.
async fn list_examples() -> Json<ExampleList> {
    Json(ExampleList {
        examples: web::EXAMPLES
            .iter()
            .map(|(name, _)| ExampleEntry {
                name,
                href: format!("/v1/examples/{name}"),
            })
            .collect(),
    })
}

/// `GET /v1/examples/{name}`: one example job, as its file has it.
async fn get_example(Path(name): Path<String>) -> Result<Response, ApiError> {
    let text = web::example(&name).ok_or(ApiError::ExampleNotFound { name })?;
    Ok((
        [(
            header::CONTENT_TYPE,
            HeaderValue::from_static("application/json"),
        )],
        text,
    )
        .into_response())
}

/// The headers of every file of the viewer: no external origin, no sniffing.
fn viewer_headers(media_type: &'static str) -> [(header::HeaderName, HeaderValue); 3] {
    [
        (header::CONTENT_TYPE, HeaderValue::from_static(media_type)),
        (
            header::CONTENT_SECURITY_POLICY,
            HeaderValue::from_static(web::CONTENT_SECURITY_POLICY),
        ),
        (
            header::X_CONTENT_TYPE_OPTIONS,
            HeaderValue::from_static("nosniff"),
        ),
    ]
}

/// `GET /`: the viewer.
async fn viewer_page() -> Response {
    (viewer_headers("text/html; charset=utf-8"), web::INDEX_HTML).into_response()
}

/// `GET /web/{name}`: one of the viewer's scripts or its style sheet.
async fn viewer_file(Path(name): Path<String>) -> Result<Response, ApiError> {
    let asset = web::asset(&name).ok_or(ApiError::AssetNotFound { name })?;
    Ok((viewer_headers(asset.media_type), asset.text).into_response())
}

/// `POST /v1/jobs/{id}/cancel`: 202 when the job now reads cancelled or
/// its solver has been asked to stop, 200 when it had already finished.
async fn cancel_job(
    State(state): State<AppState>,
    Path(id): Path<String>,
) -> Result<Response, ApiError> {
    let uuid = job_id(&id)?;
    let cancellation = state.jobs().cancel(uuid).await?;
    Ok(
        match cancellation.ok_or_else(|| not_found(&state, &id, uuid))? {
            Cancellation::Cancelled(view) | Cancellation::Requested(view) => {
                answers::job_response(StatusCode::ACCEPTED, view)
            }
            Cancellation::AlreadyFinished(view) => answers::job_response(StatusCode::OK, view),
        },
    )
}

/// `DELETE /v1/jobs/{id}`: cancels the job if it has not finished and
/// forgets it (204; its id then answers 404).
async fn delete_job(
    State(state): State<AppState>,
    Path(id): Path<String>,
) -> Result<StatusCode, ApiError> {
    let uuid = job_id(&id)?;
    if state.jobs().delete(uuid).await? {
        Ok(StatusCode::NO_CONTENT)
    } else {
        Err(not_found(&state, &id, uuid))
    }
}

#[derive(Serialize)]
struct Health {
    status: &'static str,
}

/// `GET /healthz`: the process is alive and answering.
async fn healthz() -> Json<Health> {
    Json(Health { status: "ok" })
}

#[derive(Serialize)]
struct Readiness {
    status: &'static str,
    /// `memory` or `redis`.
    store: &'static str,
    workers: usize,
    queue_capacity: usize,
    queued: usize,
    running: usize,
}

/// `GET /readyz`: ready to take work; 503 once shutdown has begun, or while
/// the job store is out of reach (with the reason).
async fn readyz(State(state): State<AppState>) -> Result<Json<Readiness>, ApiError> {
    if state.is_draining() {
        return Err(state.shutting_down());
    }
    // A shared store out of reach: this replica cannot serve jobs.
    state.jobs().ready().await?;
    let pool = state.pool();
    Ok(Json(Readiness {
        status: "ready",
        store: state.jobs().kind(),
        workers: pool.workers(),
        queue_capacity: pool.queue_capacity(),
        queued: pool.queued(),
        running: pool.running(),
    }))
}

/// `GET /metrics`: Prometheus text format.
async fn metrics_text(State(state): State<AppState>) -> Response {
    (
        [(
            header::CONTENT_TYPE,
            HeaderValue::from_static("text/plain; version=0.0.4; charset=utf-8"),
        )],
        metrics::render(state.metrics()),
    )
        .into_response()
}

/// `GET /v1/openapi.yaml`
async fn openapi() -> Response {
    (
        [(
            header::CONTENT_TYPE,
            HeaderValue::from_static("application/yaml"),
        )],
        OPENAPI_YAML,
    )
        .into_response()
}

async fn route_not_found(uri: Uri) -> ApiError {
    ApiError::RouteNotFound {
        path: uri.path().to_owned(),
    }
}

async fn method_not_allowed(method: Method) -> ApiError {
    ApiError::MethodNotAllowed {
        method: method.to_string(),
    }
}

/// How long the HTTP server may still take, once the pool has drained, to
/// send the last responses before it stops waiting for connections.
pub(crate) const RESPONSE_GRACE: Duration = Duration::from_secs(5);

#[cfg(test)]
mod tests {
    use axum::body::{Body, to_bytes};
    use tower::ServiceExt;

    use super::*;
    use crate::service::Config;

    fn state() -> AppState {
        AppState::new(Config {
            workers: std::num::NonZeroUsize::new(1),
            max_body_bytes: 64,
            ..Config::default()
        })
        .unwrap()
    }

    async fn call(
        request: axum::http::Request<Body>,
    ) -> (StatusCode, axum::http::HeaderMap, serde_json::Value) {
        let response = app(state()).oneshot(request).await.unwrap();
        let (parts, body) = response.into_parts();
        let bytes = to_bytes(body, usize::MAX).await.unwrap();
        let json = serde_json::from_slice(&bytes).unwrap_or(serde_json::Value::Null);
        (parts.status, parts.headers, json)
    }

    fn request(method: &str, uri: &str) -> axum::http::request::Builder {
        axum::http::Request::builder().method(method).uri(uri)
    }

    #[tokio::test]
    async fn unknown_routes_are_404_problems() {
        let (status, headers, body) =
            call(request("GET", "/v2/nothing").body(Body::empty()).unwrap()).await;
        assert_eq!(status, StatusCode::NOT_FOUND);
        assert_eq!(headers[header::CONTENT_TYPE], "application/problem+json");
        assert_eq!(body["type"], "urn:motion-design:problem:route-not-found");
        assert!(
            headers.contains_key("x-request-id"),
            "a request id is generated"
        );
    }

    #[tokio::test]
    async fn wrong_methods_are_405_problems_with_allow() {
        let (status, headers, body) =
            call(request("GET", "/v1/motions").body(Body::empty()).unwrap()).await;
        assert_eq!(status, StatusCode::METHOD_NOT_ALLOWED);
        assert_eq!(headers[header::ALLOW], "POST");
        assert_eq!(body["status"], 405);
    }

    #[tokio::test]
    async fn a_job_that_is_not_json_is_415() {
        let (status, _, body) = call(
            request("POST", "/v1/motions")
                .header("content-type", "text/plain")
                .body(Body::from("{}"))
                .unwrap(),
        )
        .await;
        assert_eq!(status, StatusCode::UNSUPPORTED_MEDIA_TYPE);
        assert_eq!(
            body["type"],
            "urn:motion-design:problem:unsupported-media-type"
        );
    }

    #[tokio::test]
    async fn a_body_over_the_limit_is_413() {
        let (status, _, body) = call(
            request("POST", "/v1/jobs")
                .header("content-type", "application/json")
                .body(Body::from(vec![b' '; 65]))
                .unwrap(),
        )
        .await;
        assert_eq!(status, StatusCode::PAYLOAD_TOO_LARGE);
        assert_eq!(body["status"], 413);
    }

    #[tokio::test]
    async fn request_ids_are_echoed() {
        let response = app(state())
            .oneshot(
                request("GET", "/healthz")
                    .header("x-request-id", "abc-123")
                    .body(Body::empty())
                    .unwrap(),
            )
            .await
            .unwrap();
        assert_eq!(response.status(), StatusCode::OK);
        assert_eq!(response.headers()["x-request-id"], "abc-123");
    }

    #[tokio::test]
    async fn a_malformed_job_id_is_an_unknown_job() {
        let (status, _, body) = call(
            request("GET", "/v1/jobs/not-a-uuid")
                .body(Body::empty())
                .unwrap(),
        )
        .await;
        assert_eq!(status, StatusCode::NOT_FOUND);
        assert_eq!(body["type"], "urn:motion-design:problem:job-not-found");
        let (status, _, _) = call(
            request("DELETE", &format!("/v1/jobs/{}", Uuid::new_v4()))
                .body(Body::empty())
                .unwrap(),
        )
        .await;
        assert_eq!(status, StatusCode::NOT_FOUND);
    }

    #[tokio::test]
    async fn draining_servers_are_not_ready_and_refuse_jobs() {
        let state = state();
        state.begin_drain();
        let router = app(state);
        let response = router
            .clone()
            .oneshot(request("GET", "/readyz").body(Body::empty()).unwrap())
            .await
            .unwrap();
        assert_eq!(response.status(), StatusCode::SERVICE_UNAVAILABLE);
        assert!(response.headers().contains_key(header::RETRY_AFTER));
        let response = router
            .oneshot(
                request("POST", "/v1/jobs")
                    .header("content-type", "application/json")
                    .body(Body::from("{}"))
                    .unwrap(),
            )
            .await
            .unwrap();
        assert_eq!(response.status(), StatusCode::SERVICE_UNAVAILABLE);
    }
}
