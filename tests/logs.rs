//! What a client can write into the server's log: nothing but quoted,
//! escaped values, in both log formats. Alone in its test binary: tracing
//! caches which callsites are enabled per process, and a test in parallel
//! with others could see its events filtered by their (absent) subscriber.

use std::sync::{Arc, Mutex};

use axum::body::Body;
use motion_design::service::{AppState, Config, app};
use tower::ServiceExt;

/// A log writer into a shared buffer, for reading back what was logged.
#[derive(Clone, Default)]
struct Captured(Arc<Mutex<Vec<u8>>>);

impl std::io::Write for Captured {
    fn write(&mut self, bytes: &[u8]) -> std::io::Result<usize> {
        self.0.lock().unwrap().extend_from_slice(bytes);
        Ok(bytes.len())
    }

    fn flush(&mut self) -> std::io::Result<()> {
        Ok(())
    }
}

const FORGED: &str = "x} status=500 forged=true request{";

/// Sends requests whose id or path try to write fields of their own, and
/// returns the log and the ids the server echoed.
async fn requests_with_hostile_values() -> Vec<(String, String)> {
    let state = AppState::new(Config {
        workers: std::num::NonZeroUsize::new(1),
        ..Config::default()
    })
    .unwrap();
    let huge = "a".repeat(64 * 1024);
    let mut echoed = Vec::new();
    for (id, path) in [
        (FORGED, "/healthz"),
        (huge.as_str(), "/healthz"),
        ("ok-id", "/v1/x%7D%20status=500%20forged=true%20request%7B"),
        ("ok-id", "/v1/x}status=500\"forged=true"),
    ] {
        let response = app(state.clone())
            .oneshot(
                axum::http::Request::get(path)
                    .header("x-request-id", id)
                    .body(Body::empty())
                    .unwrap(),
            )
            .await
            .unwrap();
        let echo = response.headers()["x-request-id"].to_str().unwrap();
        echoed.push((id.chars().take(40).collect(), echo.to_owned()));
    }
    echoed
}

fn check_echoes(echoed: &[(String, String)]) {
    for (sent, echo) in echoed {
        if sent == "ok-id" {
            assert_eq!(echo, sent);
        } else {
            assert!(
                uuid::Uuid::try_parse(echo).is_ok(),
                "a fresh id for {sent}, not {echo}"
            );
        }
    }
}

#[tokio::test]
async fn neither_log_format_lets_a_client_forge_fields() {
    // The human format.
    let captured = Captured::default();
    let writer = captured.clone();
    let subscriber = tracing_subscriber::fmt()
        .with_writer(move || writer.clone())
        .with_ansi(false)
        .finish();
    {
        let _guard = tracing::subscriber::set_default(subscriber);
        tracing::callsite::rebuild_interest_cache();
        check_echoes(&requests_with_hostile_values().await);
    }
    let log = String::from_utf8(captured.0.lock().unwrap().clone()).unwrap();
    assert_eq!(log.lines().count(), 4, "one line per response: {log}");
    for line in log.lines() {
        // The only status field of each line is the server's own, and a
        // path's `"` is escaped inside its quoted value.
        assert_eq!(
            line.matches("status=").count(),
            1 + usize::from(line.contains("status=500")),
            "{line}"
        );
        assert!(!line.contains(" forged=true"), "{line}");
        assert!(!line.contains(" status=500"), "{line}");
        assert!(
            line.len() < 1000,
            "the huge id is not logged: {} bytes",
            line.len()
        );
    }

    // The JSON format: every line parses, and the fields are the server's.
    let captured = Captured::default();
    let writer = captured.clone();
    let subscriber = tracing_subscriber::fmt()
        .json()
        .with_current_span(true)
        .with_writer(move || writer.clone())
        .finish();
    {
        let _guard = tracing::subscriber::set_default(subscriber);
        tracing::callsite::rebuild_interest_cache();
        check_echoes(&requests_with_hostile_values().await);
    }
    let log = String::from_utf8(captured.0.lock().unwrap().clone()).unwrap();
    assert_eq!(log.lines().count(), 4, "{log}");
    for line in log.lines() {
        let event: serde_json::Value = serde_json::from_str(line).expect("one JSON object a line");
        assert!(event.get("forged").is_none(), "{line}");
        let status = &event["fields"]["status"];
        assert!(status == 200 || status == 404, "{line}");
        assert!(line.len() < 1000, "{} bytes", line.len());
    }
}
