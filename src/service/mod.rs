//! The HTTP service: motion-design jobs over HTTP/JSON on a bounded solver pool.
//!
//! The job and result documents are the schema's ([`crate::schema`]), so a job
//! that works with `motion-design solve` works here and the other way round.
//! The contract is `api/openapi.yaml`, served at `GET /v1/openapi.yaml`.
//!
//! # Endpoints
//! - `POST /v1/motions`: solve through the pool, 200 with the result; a client
//!   that disconnects cancels its job.
//! - `POST /v1/jobs`: 202, `Location: /v1/jobs/{id}`; `GET /v1/jobs/{id}` polls
//!   (queued, running with progress, succeeded with the result, failed,
//!   cancelled); `DELETE /v1/jobs/{id}` cancels.
//! - `GET /healthz`, `GET /readyz` (503 while draining), `GET /metrics`.
//!
//! # Layout
//! - [`answers`]: answers' cost before solving, and bodies that stream them.
//! - [`auth`]: bearer tokens on `/v1` and, by flag, on `/metrics`.
//! - [`budget`]: the process-wide memory budget.
//! - [`config`]: `serve` and `healthcheck` flags, each with an environment variable.
//! - [`routes`]: the router factory [`app`] and the handlers.
//! - [`extract`]: extractors whose rejections are problem documents.
//! - [`error`]: [`ApiError`], the one error type, as `application/problem+json`.
//! - [`pool`]: the solver threads and their bounded queue.
//! - [`runner`]: one job on a solver thread (time cap, serialization, log line).
//! - [`store`]: the asynchronous jobs behind one interface: embedded or on Redis.
//! - [`metrics`]: the Prometheus names and the HTTP middleware.
//! - [`request_id`]: which client request ids are echoed and logged.
//! - [`connections`]: the listener and the HTTP/1.1 connections, with their read timeouts.
//! - [`shutdown`]: serving, signals and the drain.
//! - [`telemetry`], [`healthcheck`]: logging and the container probe.

pub mod answers;
pub mod auth;
pub mod budget;
pub mod config;
pub mod connections;
pub mod error;
pub mod extract;
pub mod healthcheck;
pub mod metrics;
pub mod pool;
pub mod request_id;
pub mod routes;
pub mod runner;
pub mod shutdown;
pub mod state;
pub mod store;
pub mod telemetry;

use std::process::ExitCode;

pub use config::{Config, HealthcheckArgs, LogFormat};
pub use connections::listen;
pub use error::ApiError;
pub use healthcheck::healthcheck;
pub use routes::{OPENAPI_YAML, app};
pub use shutdown::{ServeError, serve, serve_on};
pub use state::AppState;
pub use telemetry::init_tracing;

/// Locks `mutex`, even one a panicking thread left poisoned: every state
/// the service guards stays consistent at each point a panic could leave
/// it (a solver's panic is caught around the solve, outside any lock).
pub(crate) fn lock<T>(mutex: &std::sync::Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    mutex
        .lock()
        .unwrap_or_else(|poisoned| poisoned.into_inner())
}

/// `motion-design serve`: runs the server on its own runtime until SIGTERM
/// or Ctrl-C and the drain are over. Exit 0 after a clean shutdown.
pub fn run(config: Config) -> ExitCode {
    let runtime = match tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .thread_name("http")
        .build()
    {
        Ok(runtime) => runtime,
        Err(error) => {
            tracing::error!(%error, "cannot start the async runtime");
            return ExitCode::FAILURE;
        }
    };
    match runtime.block_on(serve(config)) {
        Ok(()) => ExitCode::SUCCESS,
        Err(error) => {
            tracing::error!(%error, "server failed");
            ExitCode::FAILURE
        }
    }
}
