//! Server configuration: every flag of `motion-design serve` has an
//! environment variable, and the defaults work with no configuration at all.
//!
//! | flag | environment variable | default |
//! | --- | --- | --- |
//! | `--listen` | `MOTION_DESIGN_LISTEN` | `127.0.0.1:8080` |
//! | `--workers` | `MOTION_DESIGN_WORKERS` | available cores |
//! | `--queue-capacity` | `MOTION_DESIGN_QUEUE_CAPACITY` | 64 |
//! | `--max-body-bytes` | `MOTION_DESIGN_MAX_BODY_BYTES` | 8388608 (8 MiB) |
//! | `--max-time-limit` | `MOTION_DESIGN_MAX_TIME_LIMIT` | `60s` |
//! | `--max-nodes` | `MOTION_DESIGN_MAX_NODES` | 1000000 |
//! | `--max-samples` | `MOTION_DESIGN_MAX_SAMPLES` | 100000 |
//! | `--max-answer-bytes` | `MOTION_DESIGN_MAX_ANSWER_BYTES` | 67108864 (64 MiB) |
//! | `--max-memory` | `MOTION_DESIGN_MAX_MEMORY` | half the machine's or cgroup's memory |
//! | `--job-retention` | `MOTION_DESIGN_JOB_RETENTION` | `15m` |
//! | `--max-finished-jobs` | `MOTION_DESIGN_MAX_FINISHED_JOBS` | 1000 |
//! | `--max-retained-bytes` | `MOTION_DESIGN_MAX_RETAINED_BYTES` | 268435456 (256 MiB) |
//! | `--max-connections` | `MOTION_DESIGN_MAX_CONNECTIONS` | 1024 |
//! | `--max-connections-per-ip` | `MOTION_DESIGN_MAX_CONNECTIONS_PER_IP` | none |
//! | `--min-header-rate` | `MOTION_DESIGN_MIN_HEADER_RATE` | 128 (bytes/s) |
//! | `--header-read-timeout` | `MOTION_DESIGN_HEADER_READ_TIMEOUT` | `30s` |
//! | `--body-read-timeout` | `MOTION_DESIGN_BODY_READ_TIMEOUT` | `60s` |
//! | `--drain-timeout` | `MOTION_DESIGN_DRAIN_TIMEOUT` | `30s` |
//! | `--shutdown-grace` | `MOTION_DESIGN_SHUTDOWN_GRACE` | `2s` |
//! | `--retry-after-secs` | `MOTION_DESIGN_RETRY_AFTER_SECS` | 1 |
//! | `--log-format` | `MOTION_DESIGN_LOG_FORMAT` | `human` (or `json`) |
//! | `--redis-url` | `MOTION_DESIGN_REDIS_URL` | none: the embedded store |
//! | `--redis-prefix` | `MOTION_DESIGN_REDIS_PREFIX` | `motion-design` |
//! | `--redis-timeout` | `MOTION_DESIGN_REDIS_TIMEOUT` | `1s` |
//! | `--job-lease` | `MOTION_DESIGN_JOB_LEASE` | `10s` |
//! | `--job-max-attempts` | `MOTION_DESIGN_JOB_MAX_ATTEMPTS` | 3 |
//! | `--api-token` | `MOTION_DESIGN_API_TOKEN` | none: `/v1` open |
//! | `--metrics-token` | `MOTION_DESIGN_METRICS_TOKEN` | none: `/metrics` open |
//!
//! `healthcheck --url` reads `MOTION_DESIGN_HEALTHCHECK_URL` (default
//! `http://127.0.0.1:8080/healthz`). The log level comes from `RUST_LOG`.

use std::net::SocketAddr;
use std::num::NonZeroUsize;
use std::time::Duration;

use crate::motion;
use crate::schema::Limits;

/// How log lines are written to stderr.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, clap::ValueEnum)]
pub enum LogFormat {
    /// One readable line per event.
    #[default]
    Human,
    /// One JSON object per event, for log shippers.
    Json,
}

/// Configuration of `motion-design serve`.
///
/// Durations are written the human way: `500ms`, `30s`, `15m`, `1h`.
#[derive(Clone, Debug, PartialEq, clap::Args)]
pub struct Config {
    /// Address to listen on.
    #[arg(long, env = "MOTION_DESIGN_LISTEN", default_value_t = Config::DEFAULT_LISTEN)]
    pub listen: SocketAddr,

    /// Number of solver worker threads [default: the number of available cores].
    #[arg(long, env = "MOTION_DESIGN_WORKERS")]
    pub workers: Option<NonZeroUsize>,

    /// Jobs that may wait for a worker; beyond that a new job gets 503.
    #[arg(long, env = "MOTION_DESIGN_QUEUE_CAPACITY", default_value_t = Config::DEFAULT_QUEUE_CAPACITY)]
    pub queue_capacity: usize,

    /// Largest accepted request body, in bytes.
    #[arg(long, env = "MOTION_DESIGN_MAX_BODY_BYTES", default_value_t = Config::DEFAULT_MAX_BODY_BYTES)]
    pub max_body_bytes: usize,

    /// Server cap on a job's time limit (`solver.time_limit_ms` is lowered to it).
    #[arg(long, env = "MOTION_DESIGN_MAX_TIME_LIMIT", default_value = "60s", value_parser = humantime::parse_duration)]
    pub max_time_limit: Duration,

    /// Largest number of grid nodes a job may ask for.
    #[arg(long, env = "MOTION_DESIGN_MAX_NODES", default_value_t = motion::DEFAULT_MAX_NODES)]
    pub max_nodes: usize,

    /// Largest number of sample times a job may ask for.
    #[arg(long, env = "MOTION_DESIGN_MAX_SAMPLES", default_value_t = Config::DEFAULT_MAX_SAMPLES)]
    pub max_samples: usize,

    /// Largest answer a job may ask for, in bytes: a job whose answer could
    /// be larger (samples x feature points, nodes, glTF, SVG) is refused (422).
    #[arg(long, env = "MOTION_DESIGN_MAX_ANSWER_BYTES", default_value_t = Config::DEFAULT_MAX_ANSWER_BYTES)]
    pub max_answer_bytes: usize,

    /// Memory the server may reserve for jobs (input, solve, answer) and
    /// finished jobs kept, in bytes; beyond it a new job gets 503
    /// [default: half the memory of the machine or of the container's cgroup].
    #[arg(long, env = "MOTION_DESIGN_MAX_MEMORY")]
    pub max_memory: Option<usize>,

    /// How long a finished asynchronous job stays readable.
    #[arg(long, env = "MOTION_DESIGN_JOB_RETENTION", default_value = "15m", value_parser = humantime::parse_duration)]
    pub job_retention: Duration,

    /// How many finished asynchronous jobs are kept at most (oldest forgotten first).
    #[arg(long, env = "MOTION_DESIGN_MAX_FINISHED_JOBS", default_value_t = Config::DEFAULT_MAX_FINISHED_JOBS)]
    pub max_finished_jobs: usize,

    /// Budget for the serialized results of finished jobs, in bytes (oldest forgotten first).
    #[arg(long, env = "MOTION_DESIGN_MAX_RETAINED_BYTES", default_value_t = Config::DEFAULT_MAX_RETAINED_BYTES)]
    pub max_retained_bytes: usize,

    /// Connections served at once; further clients wait in the accept queue.
    #[arg(long, env = "MOTION_DESIGN_MAX_CONNECTIONS", default_value_t = Config::DEFAULT_MAX_CONNECTIONS)]
    pub max_connections: NonZeroUsize,

    /// Connections one client address may hold at once; beyond, a new one is
    /// answered 429 and closed [default: no limit: behind a proxy that
    /// terminates connections every client has the proxy's address].
    #[arg(long, env = "MOTION_DESIGN_MAX_CONNECTIONS_PER_IP")]
    pub max_connections_per_ip: Option<NonZeroUsize>,

    /// Bytes a second a request head must average once its first byte has
    /// come (checked after a second; 0 turns the rule off).
    #[arg(long, env = "MOTION_DESIGN_MIN_HEADER_RATE", default_value_t = Config::DEFAULT_MIN_HEADER_RATE)]
    pub min_header_rate: u64,

    /// How long a client may take to send a request's head, or stay idle
    /// between requests; then the connection is closed.
    #[arg(long, env = "MOTION_DESIGN_HEADER_READ_TIMEOUT", default_value = "30s", value_parser = humantime::parse_duration)]
    pub header_read_timeout: Duration,

    /// How long a client may take to send a request's body, from its head on (408 after).
    #[arg(long, env = "MOTION_DESIGN_BODY_READ_TIMEOUT", default_value = "60s", value_parser = humantime::parse_duration)]
    pub body_read_timeout: Duration,

    /// On shutdown, how long queued and running jobs may take before they are cancelled.
    #[arg(long, env = "MOTION_DESIGN_DRAIN_TIMEOUT", default_value = "30s", value_parser = humantime::parse_duration)]
    pub drain_timeout: Duration,

    /// After the drain, how long the server still answers (readyz 503) so
    /// that clients polling their jobs see how they ended.
    #[arg(long, env = "MOTION_DESIGN_SHUTDOWN_GRACE", default_value = "2s", value_parser = humantime::parse_duration)]
    pub shutdown_grace: Duration,

    /// `Retry-After` sent with a 503, in seconds.
    #[arg(long, env = "MOTION_DESIGN_RETRY_AFTER_SECS", default_value_t = Config::DEFAULT_RETRY_AFTER_SECS)]
    pub retry_after_secs: u64,

    /// Log format; the level comes from `RUST_LOG` (default `info`).
    #[arg(long, env = "MOTION_DESIGN_LOG_FORMAT", value_enum, default_value_t = LogFormat::Human)]
    pub log_format: LogFormat,

    /// Keep asynchronous jobs in Redis, shared by every replica given the
    /// same URL and prefix (e.g. `redis://127.0.0.1:6379/0`) [default: the
    /// embedded store, this process's memory].
    #[arg(long, env = "MOTION_DESIGN_REDIS_URL", hide_env_values = true)]
    pub redis_url: Option<Secret>,

    /// The prefix of every Redis key of this service: replicas that share
    /// jobs share it; two deployments on one Redis use two.
    #[arg(long, env = "MOTION_DESIGN_REDIS_PREFIX", default_value = Config::DEFAULT_REDIS_PREFIX)]
    pub redis_prefix: String,

    /// How long one Redis command may take; then its request gets 503.
    #[arg(long, env = "MOTION_DESIGN_REDIS_TIMEOUT", default_value = "1s", value_parser = humantime::parse_duration)]
    pub redis_timeout: Duration,

    /// How long a replica's claim on a running job lasts unless renewed (it
    /// is renewed while solving); a job whose claim ran out is solved again
    /// by another replica.
    #[arg(long, env = "MOTION_DESIGN_JOB_LEASE", default_value = "10s", value_parser = humantime::parse_duration)]
    pub job_lease: Duration,

    /// Claims a job may have (one per worker that took it and died, or
    /// released it at shutdown) before it fails as poison.
    #[arg(long, env = "MOTION_DESIGN_JOB_MAX_ATTEMPTS", default_value_t = Config::DEFAULT_JOB_MAX_ATTEMPTS)]
    pub job_max_attempts: u32,

    /// Bearer tokens every `/v1` route requires, comma-separated; a value
    /// starting with `/` is a file of tokens, one a line [default: none, the
    /// API is open: for a trusted network only].
    #[arg(
        long,
        env = "MOTION_DESIGN_API_TOKEN",
        value_delimiter = ',',
        hide_env_values = true
    )]
    pub api_token: Vec<Secret>,

    /// A bearer token `/metrics` requires (or a file of them, as for
    /// `--api-token`) [default: none, `/metrics` is open].
    #[arg(
        long,
        env = "MOTION_DESIGN_METRICS_TOKEN",
        value_delimiter = ',',
        hide_env_values = true
    )]
    pub metrics_token: Vec<Secret>,
}

/// A value that must never be written out (a token, a URL with a
/// password): its `Debug` says only that it is there.
#[derive(Clone, PartialEq, Eq)]
pub struct Secret(pub String);

impl Secret {
    pub fn expose(&self) -> &str {
        &self.0
    }
}

impl std::fmt::Debug for Secret {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("Secret(..)")
    }
}

impl std::str::FromStr for Secret {
    type Err = std::convert::Infallible;

    fn from_str(value: &str) -> Result<Self, Self::Err> {
        Ok(Secret(value.to_owned()))
    }
}

impl Config {
    pub const DEFAULT_LISTEN: SocketAddr = SocketAddr::V4(std::net::SocketAddrV4::new(
        std::net::Ipv4Addr::LOCALHOST,
        8080,
    ));
    pub const DEFAULT_QUEUE_CAPACITY: usize = 64;
    pub const DEFAULT_MAX_BODY_BYTES: usize = 8 * 1024 * 1024;
    pub const DEFAULT_MAX_TIME_LIMIT: Duration = Duration::from_secs(60);
    pub const DEFAULT_MAX_SAMPLES: usize = 100_000;
    pub const DEFAULT_MAX_ANSWER_BYTES: usize = 64 * 1024 * 1024;
    pub const DEFAULT_JOB_RETENTION: Duration = Duration::from_secs(15 * 60);
    pub const DEFAULT_MAX_FINISHED_JOBS: usize = 1000;
    pub const DEFAULT_MAX_RETAINED_BYTES: usize = 256 * 1024 * 1024;
    pub const DEFAULT_MAX_CONNECTIONS: NonZeroUsize = NonZeroUsize::new(1024).unwrap();
    pub const DEFAULT_MIN_HEADER_RATE: u64 = 128;
    pub const DEFAULT_HEADER_READ_TIMEOUT: Duration = Duration::from_secs(30);
    pub const DEFAULT_BODY_READ_TIMEOUT: Duration = Duration::from_secs(60);
    pub const DEFAULT_DRAIN_TIMEOUT: Duration = Duration::from_secs(30);
    pub const DEFAULT_SHUTDOWN_GRACE: Duration = Duration::from_secs(2);
    pub const DEFAULT_RETRY_AFTER_SECS: u64 = 1;
    pub const DEFAULT_REDIS_PREFIX: &str = "motion-design";
    pub const DEFAULT_REDIS_TIMEOUT: Duration = Duration::from_secs(1);
    pub const DEFAULT_JOB_LEASE: Duration = Duration::from_secs(10);
    pub const DEFAULT_JOB_MAX_ATTEMPTS: u32 = 3;

    /// The number of solver threads: the configured one, else the available cores.
    pub fn worker_count(&self) -> usize {
        self.workers
            .or_else(|| std::thread::available_parallelism().ok())
            .map_or(1, NonZeroUsize::get)
    }

    /// The memory budget: `--max-memory`, else the default share.
    pub fn memory_limit(&self) -> usize {
        self.max_memory.unwrap_or_else(super::budget::default_limit)
    }

    /// The validation limits handed to the schema.
    pub fn limits(&self) -> Limits {
        Limits {
            max_nodes: self.max_nodes,
            max_samples: self.max_samples,
        }
    }
}

impl Default for Config {
    fn default() -> Self {
        Config {
            listen: Config::DEFAULT_LISTEN,
            workers: None,
            queue_capacity: Config::DEFAULT_QUEUE_CAPACITY,
            max_body_bytes: Config::DEFAULT_MAX_BODY_BYTES,
            max_time_limit: Config::DEFAULT_MAX_TIME_LIMIT,
            max_nodes: motion::DEFAULT_MAX_NODES,
            max_samples: Config::DEFAULT_MAX_SAMPLES,
            max_answer_bytes: Config::DEFAULT_MAX_ANSWER_BYTES,
            max_memory: None,
            job_retention: Config::DEFAULT_JOB_RETENTION,
            max_finished_jobs: Config::DEFAULT_MAX_FINISHED_JOBS,
            max_retained_bytes: Config::DEFAULT_MAX_RETAINED_BYTES,
            max_connections: Config::DEFAULT_MAX_CONNECTIONS,
            max_connections_per_ip: None,
            min_header_rate: Config::DEFAULT_MIN_HEADER_RATE,
            header_read_timeout: Config::DEFAULT_HEADER_READ_TIMEOUT,
            body_read_timeout: Config::DEFAULT_BODY_READ_TIMEOUT,
            drain_timeout: Config::DEFAULT_DRAIN_TIMEOUT,
            shutdown_grace: Config::DEFAULT_SHUTDOWN_GRACE,
            retry_after_secs: Config::DEFAULT_RETRY_AFTER_SECS,
            log_format: LogFormat::Human,
            redis_url: None,
            redis_prefix: Config::DEFAULT_REDIS_PREFIX.to_owned(),
            redis_timeout: Config::DEFAULT_REDIS_TIMEOUT,
            job_lease: Config::DEFAULT_JOB_LEASE,
            job_max_attempts: Config::DEFAULT_JOB_MAX_ATTEMPTS,
            api_token: Vec::new(),
            metrics_token: Vec::new(),
        }
    }
}

/// Arguments of `motion-design healthcheck`.
#[derive(Clone, Debug, PartialEq, clap::Args)]
pub struct HealthcheckArgs {
    /// The liveness URL to probe (plain `http://` only).
    #[arg(
        long,
        env = "MOTION_DESIGN_HEALTHCHECK_URL",
        default_value = "http://127.0.0.1:8080/healthz"
    )]
    pub url: String,

    /// Give up after this long.
    #[arg(long, default_value = "5s", value_parser = humantime::parse_duration)]
    pub timeout: Duration,
}

#[cfg(test)]
mod tests {
    use clap::Parser;

    use super::*;

    #[derive(Parser)]
    struct Cli {
        #[command(flatten)]
        config: Config,
    }

    #[test]
    fn no_flags_give_the_documented_defaults() {
        // Environment variables would override the defaults: this test only
        // means something where none of MOTION_DESIGN_* is set.
        if std::env::vars().any(|(k, _)| k.starts_with("MOTION_DESIGN_")) {
            return;
        }
        let parsed = Cli::try_parse_from(["serve"])
            .expect("no flags parse")
            .config;
        assert_eq!(parsed, Config::default());
        assert_eq!(parsed.listen.to_string(), "127.0.0.1:8080");
        assert_eq!(parsed.max_body_bytes, 8 * 1024 * 1024);
        assert!(parsed.worker_count() >= 1);
    }

    #[test]
    fn flags_parse_human_durations() {
        let parsed = Cli::try_parse_from([
            "serve",
            "--listen",
            "0.0.0.0:9000",
            "--workers",
            "3",
            "--queue-capacity",
            "0",
            "--drain-timeout",
            "1500ms",
            "--job-retention",
            "2h",
            "--log-format",
            "json",
        ])
        .expect("flags parse")
        .config;
        assert_eq!(parsed.listen.port(), 9000);
        assert_eq!(parsed.worker_count(), 3);
        assert_eq!(parsed.queue_capacity, 0);
        assert_eq!(parsed.drain_timeout, Duration::from_millis(1500));
        assert_eq!(parsed.job_retention, Duration::from_secs(7200));
        assert_eq!(parsed.log_format, LogFormat::Json);
    }

    #[test]
    fn tokens_are_a_list_and_never_shown() {
        let parsed = Cli::try_parse_from([
            "serve",
            "--api-token",
            "one-token,/run/secrets/tokens",
            "--redis-url",
            "redis://user:secret-pass@127.0.0.1/0",
        ])
        .expect("flags parse")
        .config;
        assert_eq!(parsed.api_token.len(), 2);
        assert_eq!(parsed.api_token[1].expose(), "/run/secrets/tokens");
        let shown = format!("{parsed:?}");
        assert!(
            !shown.contains("one-token") && !shown.contains("secret-pass"),
            "{shown}"
        );
    }

    #[test]
    fn zero_workers_is_refused() {
        assert!(Cli::try_parse_from(["serve", "--workers", "0"]).is_err());
    }
}
