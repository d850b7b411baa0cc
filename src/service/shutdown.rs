//! Serving until a shutdown signal, then the drain: stop taking work, let
//! queued and running jobs finish within the drain timeout, cancel what is
//! left (never drop it), keep answering for `--shutdown-grace`, and only
//! then stop the HTTP server.

use std::future::Future;
use std::time::Duration;

use tokio::net::TcpListener;
use tokio::sync::oneshot;
use tokio::time::timeout;

use super::config::Config;
use super::connections::{ConnectionLimits, listen, serve_connections};
use super::routes::{RESPONSE_GRACE, app};
use super::state::AppState;

/// After cancellation the solvers stop within milliseconds; this bounds
/// how long that may take before the server gives up waiting for them.
const CANCEL_GRACE: Duration = Duration::from_secs(10);

#[derive(Debug, thiserror::Error)]
pub enum ServeError {
    #[error("cannot listen on {address}: {source}")]
    Bind {
        address: std::net::SocketAddr,
        source: std::io::Error,
    },
    #[error("cannot start the solver threads or the job store: {0}")]
    Workers(std::io::Error),
    #[error("the HTTP server task failed: {0}")]
    Task(#[from] tokio::task::JoinError),
}

/// Serves on `config.listen` until SIGTERM or Ctrl-C, then drains.
pub async fn serve(config: Config) -> Result<(), ServeError> {
    let address = config.listen;
    let listener = listen(address).map_err(|source| ServeError::Bind { address, source })?;
    serve_on(listener, config, signal()).await
}

/// Serves on a bound listener until `shutdown` completes, then drains.
pub async fn serve_on(
    listener: TcpListener,
    config: Config,
    shutdown: impl Future<Output = ()> + Send + 'static,
) -> Result<(), ServeError> {
    let state = AppState::new(config).map_err(ServeError::Workers)?;
    let router = app(state.clone());
    if let Ok(address) = listener.local_addr() {
        tracing::info!(
            %address,
            workers = state.pool().workers(),
            queue_capacity = state.pool().queue_capacity(),
            "listening"
        );
    }
    state.jobs().start();
    let _upkeep = AbortOnDrop(tokio::spawn(super::metrics::upkeep(
        state.metrics().clone(),
    )));
    let (stop_http, http_stopped) = oneshot::channel::<()>();
    let mut server = tokio::spawn(serve_connections(
        listener,
        router,
        ConnectionLimits::of(state.config()),
        async {
            let _ = http_stopped.await;
        },
    ));

    tokio::select! {
        () = shutdown => {}
        ended = &mut server => {
            // The accept loop ends only when told to, so this is a panic in
            // it: nothing can reach the pool any more.
            drain(&state).await;
            ended?;
            return Ok(());
        }
    }

    // The listener keeps answering while draining: readyz says 503, new jobs
    // get 503, and clients can still poll their jobs to the end, for a
    // grace period after the last one ended so that a client polling every
    // so often sees how its job ended (the embedded store dies with us).
    drain(&state).await;
    tokio::time::sleep(state.config().shutdown_grace).await;
    let _ = stop_http.send(());
    match timeout(RESPONSE_GRACE, &mut server).await {
        Ok(ended) => ended?,
        Err(_) => {
            tracing::warn!("connections still open after the grace period: closing them");
            server.abort();
        }
    }
    tracing::info!("stopped");
    Ok(())
}

/// Stops taking work and waits for the pool, cancelling what is left at the
/// drain deadline.
pub async fn drain(state: &AppState) {
    state.begin_drain();
    state.jobs().stop_claiming().await;
    let pool = state.pool();
    let drain_timeout = state.config().drain_timeout;
    tracing::info!(
        queued = pool.queued(),
        running = pool.running(),
        ?drain_timeout,
        "shutting down: draining the solver pool"
    );
    if timeout(drain_timeout, pool.wait_idle()).await.is_err() {
        // A shared store's running jobs are released first: their solvers
        // then stop as if cancelled but write the job back as queued.
        state.jobs().give_up_unfinished().await;
        let cancelled = pool.cancel_all();
        tracing::warn!(
            cancelled,
            store = state.jobs().kind(),
            "drain deadline passed: unfinished jobs cancelled (embedded store) or released (shared)"
        );
        if timeout(CANCEL_GRACE, pool.wait_idle()).await.is_err() {
            tracing::error!("solver workers did not stop after cancellation");
            return;
        }
    }
    pool.shut_down().await;
    state.jobs().flush().await;
    tracing::info!("solver pool drained");
}

/// Completes on SIGTERM or Ctrl-C.
pub async fn signal() {
    let interrupt = async {
        if let Err(error) = tokio::signal::ctrl_c().await {
            tracing::warn!(%error, "cannot listen for Ctrl-C");
            std::future::pending::<()>().await;
        }
    };
    #[cfg(unix)]
    let terminate = async {
        use tokio::signal::unix::{SignalKind, signal};
        match signal(SignalKind::terminate()) {
            Ok(mut terminate) => {
                terminate.recv().await;
            }
            Err(error) => {
                tracing::warn!(%error, "cannot listen for SIGTERM");
                std::future::pending::<()>().await;
            }
        }
    };
    #[cfg(not(unix))]
    let terminate = std::future::pending::<()>();
    tokio::select! {
        () = interrupt => tracing::info!("Ctrl-C received"),
        () = terminate => tracing::info!("SIGTERM received"),
    }
}

/// Stops a background task when the server that started it returns.
struct AbortOnDrop(tokio::task::JoinHandle<()>);

impl Drop for AbortOnDrop {
    fn drop(&mut self) {
        self.0.abort();
    }
}
