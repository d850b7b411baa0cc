//! The real server on a loopback port, for the tests that speak HTTP to it
//! (`tests/http.rs`, `tests/viewer.rs`); included with `#[path]`, so that
//! the tests that need no server do not compile it.

use std::sync::OnceLock;
use std::time::Duration;

use motion_design::service::{self, Config, ServeError};
use tokio::sync::oneshot;
use tokio::task::JoinHandle;

pub struct TestApp {
    /// `http://127.0.0.1:PORT`
    pub base: String,
    pub client: reqwest::Client,
    shutdown: Option<oneshot::Sender<()>>,
    pub server: JoinHandle<Result<(), ServeError>>,
}

pub fn test_config() -> Config {
    Config {
        workers: std::num::NonZeroUsize::new(2),
        queue_capacity: 8,
        drain_timeout: Duration::from_secs(10),
        shutdown_grace: Duration::from_millis(100),
        ..Config::default()
    }
}

pub async fn spawn_app() -> TestApp {
    spawn_app_with(test_config()).await
}

/// Starts the real server on 127.0.0.1 with an OS-chosen port; the returned
/// app's `shut_down` stands in for SIGTERM.
pub async fn spawn_app_with(config: Config) -> TestApp {
    static LOGS: OnceLock<()> = OnceLock::new();
    LOGS.get_or_init(|| {
        if std::env::var_os("RUST_LOG").is_some() {
            service::init_tracing(service::LogFormat::Human);
        }
    });
    let listener = service::listen("127.0.0.1:0".parse().unwrap()).expect("bind loopback");
    let address = listener.local_addr().expect("local address");
    let (shutdown, signal) = oneshot::channel::<()>();
    let server = tokio::spawn(service::serve_on(listener, config, async {
        let _ = signal.await;
    }));
    TestApp {
        base: format!("http://{address}"),
        client: reqwest::Client::builder()
            .timeout(Duration::from_secs(30))
            .build()
            .expect("client"),
        shutdown: Some(shutdown),
        server,
    }
}

impl TestApp {
    pub fn url(&self, path: &str) -> String {
        format!("{}{path}", self.base)
    }

    /// Sends the shutdown signal without waiting for the server.
    pub fn signal_shutdown(&mut self) {
        if let Some(shutdown) = self.shutdown.take() {
            let _ = shutdown.send(());
        }
    }

    /// Signals shutdown and waits for the server to stop.
    pub async fn shut_down(mut self, limit: Duration) -> Result<(), ServeError> {
        self.signal_shutdown();
        tokio::time::timeout(limit, self.server)
            .await
            .expect("the server stops in time")
            .expect("the server task does not panic")
    }
}
