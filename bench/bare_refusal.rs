//! The ceiling of the load benchmark's overload phase on this machine: a
//! bare axum server that answers every `POST /v1/motions` with a fixed 503
//! problem document of the service's size, with no layers, no logging, no
//! metrics and no pool. `bench/load.sh` drives it exactly as it drives the
//! service, so the two sets of figures differ only by the service's own work.
//!
//! `cargo run --release --example bare-refusal -- 127.0.0.1:18182`

use axum::Router;
use axum::body::Bytes;
use axum::http::{StatusCode, header};
use axum::response::IntoResponse;
use axum::routing::post;

const PROBLEM: &str = r#"{"type":"urn:motion-design:problem:overloaded","title":"Solver queue full","status":503,"detail":"every solver worker is busy and the queue is full; retry later"}"#;

async fn refuse(_job: Bytes) -> impl IntoResponse {
    (
        StatusCode::SERVICE_UNAVAILABLE,
        [
            (header::CONTENT_TYPE, "application/problem+json"),
            (header::RETRY_AFTER, "1"),
        ],
        PROBLEM,
    )
}

#[tokio::main]
async fn main() -> std::io::Result<()> {
    let listen = std::env::args()
        .nth(1)
        .unwrap_or_else(|| "127.0.0.1:18182".to_owned());
    let listener = tokio::net::TcpListener::bind(&listen).await?;
    axum::serve(listener, Router::new().route("/v1/motions", post(refuse))).await
}
