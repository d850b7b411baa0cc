//! Prometheus metrics: every name the service exports is written here once.
//!
//! | name | kind | labels |
//! | --- | --- | --- |
//! | `motion_design_jobs_submitted_total` | counter | `mode` = sync, async |
//! | `motion_design_jobs_rejected_total` | counter | `reason` = queue_full, memory_budget, shutting_down |
//! | `motion_design_jobs_finished_total` | counter | `mode`, `outcome` = succeeded, failed, cancelled |
//! | `motion_design_solve_seconds` | histogram | `outcome` |
//! | `motion_design_queue_depth` | gauge | |
//! | `motion_design_jobs_running` | gauge | |
//! | `motion_design_workers` | gauge | |
//! | `motion_design_queue_capacity` | gauge | |
//! | `motion_design_http_connections` | gauge | |
//! | `motion_design_memory_budget_bytes` | gauge | |
//! | `motion_design_memory_reserved_bytes` | gauge | |
//! | `motion_design_http_connections_refused_total` | counter | `reason` = waiting_at_cap, slow_head, per_address |
//! | `motion_design_http_requests_total` | counter | `method`, `route`, `status` |
//! | `motion_design_http_request_duration_seconds` | histogram | `method`, `route`, `status` |
//! | `motion_design_store_queue_length` | gauge | (Redis store: jobs waiting in the shared queue) |
//! | `motion_design_store_events_total` | counter | `event` = claim, reclaim, renewal, poison |
//! | `motion_design_redis_errors_total` | counter | `command` |
//! | `motion_design_redis_command_seconds` | histogram | `command` |

use std::sync::OnceLock;
use std::time::{Duration, Instant};

use axum::extract::{MatchedPath, Request};
use axum::http::Method;
use axum::middleware::Next;
use axum::response::Response;
use metrics::{Label, SharedString, counter, gauge, histogram};
use metrics_exporter_prometheus::{Matcher, PrometheusBuilder, PrometheusHandle};

pub const JOBS_SUBMITTED: &str = "motion_design_jobs_submitted_total";
pub const JOBS_REJECTED: &str = "motion_design_jobs_rejected_total";
pub const JOBS_FINISHED: &str = "motion_design_jobs_finished_total";
pub const SOLVE_SECONDS: &str = "motion_design_solve_seconds";
pub const QUEUE_DEPTH: &str = "motion_design_queue_depth";
pub const JOBS_RUNNING: &str = "motion_design_jobs_running";
pub const WORKERS: &str = "motion_design_workers";
pub const QUEUE_CAPACITY: &str = "motion_design_queue_capacity";
pub const HTTP_CONNECTIONS: &str = "motion_design_http_connections";
pub const MEMORY_BUDGET: &str = "motion_design_memory_budget_bytes";
pub const MEMORY_RESERVED: &str = "motion_design_memory_reserved_bytes";
pub const HTTP_CONNECTIONS_REFUSED: &str = "motion_design_http_connections_refused_total";
pub const HTTP_REQUESTS: &str = "motion_design_http_requests_total";
pub const HTTP_DURATION: &str = "motion_design_http_request_duration_seconds";
pub const STORE_QUEUE_LENGTH: &str = "motion_design_store_queue_length";
pub const STORE_EVENTS: &str = "motion_design_store_events_total";
pub const REDIS_ERRORS: &str = "motion_design_redis_errors_total";
pub const REDIS_SECONDS: &str = "motion_design_redis_command_seconds";

/// Solve times span a millisecond (a few keys) to the server's time cap.
const SOLVE_BUCKETS: &[f64] = &[
    0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0, 10.0, 30.0, 60.0, 120.0,
];
/// From 100 us: an overload refusal takes tens of microseconds in the server.
const HTTP_BUCKETS: &[f64] = &[
    0.0001, 0.00025, 0.0005, 0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5,
    5.0, 10.0, 30.0, 60.0,
];

/// The process-wide Prometheus recorder, installed on first use.
///
/// `metrics` has one global recorder per process, so every server started in
/// the process (tests start many) reports into the same one.
pub fn recorder() -> PrometheusHandle {
    static HANDLE: OnceLock<PrometheusHandle> = OnceLock::new();
    HANDLE
        .get_or_init(|| {
            let builder = PrometheusBuilder::new()
                .set_buckets_for_metric(Matcher::Full(SOLVE_SECONDS.into()), SOLVE_BUCKETS)
                .and_then(|b| b.set_buckets_for_metric(Matcher::Full(HTTP_DURATION.into()), HTTP_BUCKETS))
                .and_then(|b| b.set_buckets_for_metric(Matcher::Full(REDIS_SECONDS.into()), HTTP_BUCKETS));
            let builder = match builder {
                Ok(builder) => builder,
                Err(error) => {
                    tracing::error!(%error, "histogram buckets refused; falling back to summaries");
                    PrometheusBuilder::new()
                }
            };
            let recorder = builder.build_recorder();
            let handle = recorder.handle();
            if let Err(error) = metrics::set_global_recorder(recorder) {
                tracing::warn!(%error, "another metrics recorder is installed; /metrics will be empty");
            }
            describe();
            handle
        })
        .clone()
}

fn describe() {
    use metrics::{Unit, describe_counter, describe_gauge, describe_histogram};
    describe_counter!(JOBS_SUBMITTED, "Jobs admitted to the solver pool.");
    describe_counter!(
        JOBS_REJECTED,
        "Jobs refused because the queue was full or the server was shutting down."
    );
    describe_counter!(JOBS_FINISHED, "Jobs that left the solver pool, by outcome.");
    describe_histogram!(
        SOLVE_SECONDS,
        Unit::Seconds,
        "Wall-clock time of one solve."
    );
    describe_gauge!(QUEUE_DEPTH, "Jobs waiting for a solver worker.");
    describe_gauge!(JOBS_RUNNING, "Jobs being solved right now.");
    describe_gauge!(WORKERS, "Solver worker threads.");
    describe_gauge!(QUEUE_CAPACITY, "Jobs that may wait for a worker.");
    describe_gauge!(HTTP_CONNECTIONS, "HTTP connections open now.");
    describe_gauge!(MEMORY_BUDGET, "The memory budget (--max-memory), in bytes.");
    describe_gauge!(
        MEMORY_RESERVED,
        "Bytes reserved now for jobs, answers being written and finished jobs kept."
    );
    describe_counter!(
        HTTP_CONNECTIONS_REFUSED,
        "Connections the server closed or refused to protect the others, by reason."
    );
    describe_counter!(
        HTTP_REQUESTS,
        "HTTP requests answered, by route and status."
    );
    describe_histogram!(
        HTTP_DURATION,
        Unit::Seconds,
        "Time from the request to the response head in the server, by route and status."
    );
    describe_gauge!(
        STORE_QUEUE_LENGTH,
        "Jobs waiting in the shared Redis queue, not yet claimed by any replica."
    );
    describe_counter!(
        STORE_EVENTS,
        "Redis store events of this replica: claims, reclaims after a lapsed lease, lease renewals, poison jobs failed."
    );
    describe_counter!(
        REDIS_ERRORS,
        "Redis commands that failed or timed out, by command."
    );
    describe_histogram!(
        REDIS_SECONDS,
        Unit::Seconds,
        "Time of one Redis command or script, by command."
    );
}

/// How often recorded histogram samples are folded into their buckets.
const UPKEEP_PERIOD: Duration = Duration::from_secs(1);

/// Folds the histograms' recorded samples into their buckets every
/// [`UPKEEP_PERIOD`], for as long as the server runs. The recorder keeps
/// every sample until upkeep runs; without this, a server nobody scrapes
/// would grow by every request's duration (measured under overload: 0.4 MiB/s).
pub(crate) async fn upkeep(handle: PrometheusHandle) {
    let mut ticks = tokio::time::interval(UPKEEP_PERIOD);
    ticks.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    loop {
        ticks.tick().await;
        handle.run_upkeep();
    }
}

/// Renders the Prometheus text format.
pub fn render(handle: &PrometheusHandle) -> String {
    handle.run_upkeep();
    handle.render()
}

pub(crate) fn pool_sized(workers: usize, queue_capacity: usize) {
    gauge!(WORKERS).set(workers as f64);
    gauge!(QUEUE_CAPACITY).set(queue_capacity as f64);
}

pub(crate) fn pool_load(queued: usize, running: usize) {
    gauge!(QUEUE_DEPTH).set(queued as f64);
    gauge!(JOBS_RUNNING).set(running as f64);
}

pub(crate) fn memory_budget(bytes: usize) {
    gauge!(MEMORY_BUDGET).set(bytes as f64);
}

pub(crate) fn memory_reserved(bytes: usize) {
    gauge!(MEMORY_RESERVED).set(bytes as f64);
}

pub(crate) fn connection_opened() {
    gauge!(HTTP_CONNECTIONS).increment(1.0);
}

pub(crate) fn connection_closed() {
    gauge!(HTTP_CONNECTIONS).decrement(1.0);
}

/// A connection closed by the server to protect the others: `reason` is
/// `waiting_at_cap` (it waited longest for a head when the cap was
/// reached), `slow_head` (its head came below the minimum rate) or
/// `per_address` (its address held its share already).
pub(crate) fn connection_refused(reason: &'static str) {
    counter!(HTTP_CONNECTIONS_REFUSED, "reason" => reason).increment(1);
}

pub(crate) fn job_submitted(mode: &'static str) {
    counter!(JOBS_SUBMITTED, "mode" => mode).increment(1);
}

pub(crate) fn job_rejected(reason: &'static str) {
    counter!(JOBS_REJECTED, "reason" => reason).increment(1);
}

pub(crate) fn job_finished(mode: &'static str, outcome: &'static str, solve_time: Duration) {
    counter!(JOBS_FINISHED, "mode" => mode, "outcome" => outcome).increment(1);
    histogram!(SOLVE_SECONDS, "outcome" => outcome).record(solve_time.as_secs_f64());
}

pub(crate) fn store_queue_length(waiting: u64) {
    gauge!(STORE_QUEUE_LENGTH).set(waiting as f64);
}

/// `event` = claim, reclaim, renewal or poison.
pub(crate) fn store_event(event: &'static str) {
    counter!(STORE_EVENTS, "event" => event).increment(1);
}

pub(crate) fn redis_error(command: &'static str) {
    counter!(REDIS_ERRORS, "command" => command).increment(1);
}

pub(crate) fn redis_command(command: &'static str, took: Duration) {
    histogram!(REDIS_SECONDS, "command" => command).record(took.as_secs_f64());
}

/// Middleware: counts every answered request by its route template (never
/// the raw path, which would make one series per job id).
pub(crate) async fn track_http(request: Request, next: Next) -> Response {
    let started = Instant::now();
    let method = method_label(request.method());
    let route: SharedString = request
        .extensions()
        .get::<MatchedPath>()
        .map_or(SharedString::const_str("unmatched"), |path| {
            SharedString::from_owned(path.as_str().to_owned())
        });
    let response = next.run(request).await;
    let status = SharedString::from_owned(response.status().as_str().to_owned());
    let labels = [
        Label::from_static_parts("method", method),
        Label::new("route", route),
        Label::new("status", status),
    ];
    histogram!(HTTP_DURATION, labels.iter()).record(started.elapsed().as_secs_f64());
    counter!(HTTP_REQUESTS, labels.iter()).increment(1);
    response
}

/// The `method` label: the methods of RFC 9110 and PATCH by name, any other
/// as `other`. HTTP lets a client invent methods; each would otherwise be a
/// new series the recorder keeps for as long as the process lives.
fn method_label(method: &Method) -> &'static str {
    const KNOWN: [(Method, &str); 9] = [
        (Method::GET, "GET"),
        (Method::POST, "POST"),
        (Method::PUT, "PUT"),
        (Method::DELETE, "DELETE"),
        (Method::HEAD, "HEAD"),
        (Method::OPTIONS, "OPTIONS"),
        (Method::PATCH, "PATCH"),
        (Method::TRACE, "TRACE"),
        (Method::CONNECT, "CONNECT"),
    ];
    KNOWN
        .iter()
        .find(|(known, _)| known == method)
        .map_or("other", |(_, name)| name)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn invented_methods_share_one_label() {
        assert_eq!(method_label(&Method::POST), "POST");
        assert_eq!(method_label(&Method::PATCH), "PATCH");
        for invented in ["FOO", "BAR1", "post"] {
            let method = Method::from_bytes(invented.as_bytes()).unwrap();
            assert_eq!(method_label(&method), "other", "{invented}");
        }
    }
}
