//! The shared store: asynchronous jobs in Redis, solved by whichever replica
//! claims them first, readable and cancellable from any replica.
//!
//! The queue is a stream read by a consumer group ([`super::redis_worker`]
//! claims from it); each job is a hash with a TTL; the steps that read and
//! then write are Lua scripts ([`super::redis_scripts`]), so that the queue
//! bound and the job's state hold across replicas. A job is solved at least
//! once: a replica that dies while solving loses its lease and another
//! solves the job again, under the same id.
//!
//! Every command is bounded by `--redis-timeout`: a Redis out of reach
//! costs the `/v1/jobs` routes a 503 (never a hang), and the connection
//! manager reconnects by itself on a later command.

use std::collections::HashMap;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant, SystemTime};

use axum::body::Bytes;
use redis::aio::{ConnectionManager, ConnectionManagerConfig};
use tokio::sync::watch;
use uuid::Uuid;

use super::redis_scripts::{CANCEL, DELETE, SUBMIT};
use super::redis_worker::Running;
use super::{
    Absence, Cancellation, Finished, JobStatus, JobView, ProgressView, Retention, Runtime, Solved,
    Submission, Timestamp, issued_at, new_id,
};
use crate::schema::{Limits, MotionResult, ProblemDetails, parse_job};
use crate::service::budget::MemoryBudget;
use crate::service::config::Config;
use crate::service::error::ApiError;
use crate::service::{lock, metrics};

/// Results up to this size stay in the job's hash; larger ones get a key of
/// their own (same TTL), so that a poll of a running job never moves them.
pub(super) const INLINE_RESULT_MAX: usize = 16 * 1024;

/// The shortest `--job-lease`.
const MIN_LEASE: Duration = Duration::from_millis(300);

/// The shortest TTL of an unfinished job ([`RedisStore::unfinished_ttl_ms`]).
const UNFINISHED_TTL_MIN: Duration = Duration::from_secs(3600);

/// Job bodies larger than this are parsed off the async runtime.
const PARSE_INLINE_MAX: usize = 64 * 1024;

pub struct RedisStore {
    /// Every command but the blocking read.
    pub(super) redis: ConnectionManager,
    /// The claim loop's blocking `XREADGROUP` alone: on the shared
    /// connection it would hold up every other command while it waits.
    pub(super) reader: ConnectionManager,
    pub(super) prefix: String,
    /// This process's consumer name in the group, unique per start.
    pub(super) consumer: String,
    pub(super) timeout: Duration,
    pub(super) lease: Duration,
    pub(super) max_attempts: u32,
    pub(super) capacity: usize,
    pub(super) retention: Retention,
    pub(super) limits: Limits,
    pub(super) max_answer_bytes: usize,
    pub(super) runtime: Runtime,
    pub(super) budget: Arc<MemoryBudget>,
    /// The jobs this process is solving, whose leases it renews.
    pub(super) running: Mutex<HashMap<Uuid, Arc<Running>>>,
    /// True once shutdown has begun: claim nothing more.
    pub(super) stop: watch::Sender<bool>,
    pub(super) tasks: Mutex<Vec<tokio::task::JoinHandle<()>>>,
}

/// The fields of a job's hash, as read.
type Fields = HashMap<String, Vec<u8>>;

impl RedisStore {
    /// The store for `url`; connects lazily (a Redis down at start only
    /// makes the server not ready until it is up).
    pub fn new(
        url: &crate::service::config::Secret,
        config: &Config,
        retention: Retention,
        runtime: Runtime,
        budget: Arc<MemoryBudget>,
    ) -> Result<RedisStore, String> {
        // Renewals come every third of a lease: shorter ones would make
        // live replicas steal each other's jobs.
        if config.job_lease < MIN_LEASE {
            return Err(format!(
                "--job-lease must be at least {}",
                humantime::format_duration(MIN_LEASE)
            ));
        }
        if config.job_max_attempts == 0 {
            return Err("--job-max-attempts must be at least 1".to_owned());
        }
        let client =
            redis::Client::open(url.expose()).map_err(|error| format!("--redis-url: {error}"))?;
        let timeout = config.redis_timeout;
        let settings = ConnectionManagerConfig::new()
            .set_connection_timeout(Some(timeout))
            .set_response_timeout(Some(timeout))
            .set_max_delay(Duration::from_secs(2))
            .set_number_of_retries(2);
        let connect = |settings| {
            ConnectionManager::new_lazy_with_config(client.clone(), settings)
                .map_err(|error| format!("cannot set up the Redis connection: {error}"))
        };
        let redis = connect(settings.clone())?;
        let reader = connect(
            settings.set_response_timeout(Some(super::redis_worker::READ_BLOCK + timeout)),
        )?;
        let (stop, _) = watch::channel(false);
        Ok(RedisStore {
            redis,
            reader,
            prefix: config.redis_prefix.clone(),
            consumer: format!("{}-{}", std::process::id(), Uuid::new_v4().simple()),
            timeout,
            lease: config.job_lease,
            max_attempts: config.job_max_attempts,
            capacity: config.queue_capacity,
            retention,
            limits: config.limits(),
            max_answer_bytes: config.max_answer_bytes,
            runtime,
            budget,
            running: Mutex::new(HashMap::new()),
            stop,
            tasks: Mutex::new(Vec::new()),
        })
    }

    /// The queue's key.
    pub(super) fn stream_key(&self) -> String {
        format!("{}:stream", self.prefix)
    }

    pub(super) fn key(&self, kind: &str, id: Uuid) -> String {
        format!("{}:{kind}:{id}", self.prefix)
    }

    /// The TTL of a finished job's keys: the retention, in milliseconds.
    pub(super) fn ttl_ms(&self) -> u64 {
        millis(self.retention.max_age).max(1)
    }

    /// The TTL of an unfinished job's hash (refreshed by every claim and
    /// renewal): long enough for any wait in a bounded queue; it only
    /// forgets the hash of a job whose stream entry was lost with Redis.
    pub(super) fn unfinished_ttl_ms(&self) -> u64 {
        millis(self.retention.max_age.max(UNFINISHED_TTL_MIN))
    }

    /// Runs one command or script within `--redis-timeout`, timed and
    /// counted; its failure is the 503 the client sees.
    pub(super) async fn call<T>(
        &self,
        what: &'static str,
        command: impl Future<Output = redis::RedisResult<T>>,
    ) -> Result<T, ApiError> {
        let started = Instant::now();
        let answer = tokio::time::timeout(self.timeout, command).await;
        metrics::redis_command(what, started.elapsed());
        let error = match answer {
            Ok(Ok(value)) => return Ok(value),
            Ok(Err(error)) => error.to_string(),
            Err(_) => format!(
                "no answer within {}",
                humantime::format_duration(self.timeout)
            ),
        };
        metrics::redis_error(what);
        tracing::warn!(command = what, error = %error, "redis command failed");
        Err(ApiError::StoreUnavailable {
            reason: error,
            retry_after_secs: self.runtime.retry_after_secs,
        })
    }

    /// Admits and queues a job in one script (the bound holds across replicas).
    pub async fn submit(&self, submission: Submission) -> Result<JobView, ApiError> {
        let Submission { job, body, .. } = submission;
        let now = SystemTime::now();
        let id = new_id(now);
        let mut script = SUBMIT.prepare_invoke();
        script
            .arg(&self.prefix)
            .arg(id.to_string())
            .arg(self.capacity)
            .arg(self.unfinished_ttl_ms())
            .arg("status")
            .arg(JobStatus::Queued.label())
            .arg("nodes")
            .arg(job.nodes())
            .arg("created_at")
            .arg(epoch_ms(now))
            .arg("attempts")
            .arg(0)
            .arg("body")
            .arg(body.as_ref());
        let mut redis = self.redis.clone();
        let admitted: i64 = self.call("submit", script.invoke_async(&mut redis)).await?;
        if admitted == 0 {
            metrics::job_rejected("queue_full");
            return Err(ApiError::Overloaded {
                retry_after_secs: self.runtime.retry_after_secs,
            });
        }
        Ok(JobView {
            id,
            status: JobStatus::Queued,
            nodes: job.nodes(),
            created_at: Timestamp(now),
            started_at: None,
            finished_at: None,
            progress: None,
            result: None,
            error: None,
        })
    }

    /// The job as its hash reads now, with its motion when it has one.
    pub async fn read(&self, id: Uuid) -> Result<Option<JobView>, ApiError> {
        let mut redis = self.redis.clone();
        let fields: Fields = self
            .call(
                "read",
                redis::cmd("HGETALL")
                    .arg(self.key("job", id))
                    .query_async(&mut redis),
            )
            .await?;
        let Some(status) = fields.get("status").and_then(|s| status_of(s)) else {
            return Ok(None);
        };
        let time = |name: &str| {
            text(&fields, name)
                .and_then(|ms| ms.parse::<u64>().ok())
                .map(|ms| Timestamp(SystemTime::UNIX_EPOCH + Duration::from_millis(ms)))
        };
        let progress = (status == JobStatus::Running)
            .then(|| fields.get("progress"))
            .flatten()
            .and_then(|json| serde_json::from_slice::<ProgressView>(json).ok());
        let error = fields
            .get("error")
            .and_then(|json| serde_json::from_slice::<ProblemDetails>(json).ok());
        let has_motion = matches!(status, JobStatus::Succeeded | JobStatus::Cancelled)
            && (fields.contains_key("result") || fields.contains_key("result_key"));
        let result = if has_motion {
            self.finished(id, &fields).await?
        } else {
            None
        };
        Ok(Some(JobView {
            id,
            status,
            nodes: text(&fields, "nodes")
                .and_then(|n| n.parse().ok())
                .unwrap_or(0),
            created_at: time("created_at").unwrap_or(Timestamp(SystemTime::UNIX_EPOCH)),
            started_at: time("started_at"),
            finished_at: time("finished_at"),
            progress,
            result,
            error,
        }))
    }

    /// A finished job's motion, read back: its job parsed again (to draw the
    /// other documents) and its result, within the memory budget.
    async fn finished(&self, id: Uuid, fields: &Fields) -> Result<Option<Finished>, ApiError> {
        let result = self.big(fields, "result", "result_key", id).await?;
        let text = self.big(fields, "text", "text_key", id).await?;
        let (Some(result), Some(body)) = (result, fields.get("body").cloned()) else {
            // Its big result expired a moment before its hash.
            return Ok(None);
        };
        // A parsed result holds about as much as its text; the job about
        // three times its body.
        let bytes = body.len() * 3 + result.len() + text.as_ref().map_or(0, Vec::len);
        let memory = self.budget.try_reserve(bytes).ok_or_else(|| {
            metrics::job_rejected("memory_budget");
            ApiError::OutOfMemory {
                needed: bytes,
                budget: self.budget.limit(),
                retry_after_secs: self.runtime.retry_after_secs,
            }
        })?;
        let limits = self.limits.clone();
        let parse = move || {
            let job = parse_job(&body, &limits)?;
            let result: MotionResult = serde_json::from_slice(&result).map_err(|error| {
                ApiError::Internal(format!("a stored result does not read back: {error}")).problem()
            })?;
            Ok::<_, ProblemDetails>((job, result))
        };
        let parsed = if bytes <= PARSE_INLINE_MAX {
            parse()
        } else {
            tokio::task::spawn_blocking(parse)
                .await
                .map_err(|error| ApiError::Internal(format!("reading a result failed: {error}")))?
        };
        let (job, result) = parsed.map_err(|problem| {
            ApiError::Internal(format!(
                "a stored job does not read back: {}",
                problem.detail
            ))
        })?;
        Ok(Some(Finished::new(Solved {
            job,
            result: Arc::new(result),
            text: text.map(Bytes::from),
            memory,
        })))
    }

    /// A value kept in the hash when small (`field`), or in its own key.
    async fn big(
        &self,
        fields: &Fields,
        field: &str,
        marker: &str,
        id: Uuid,
    ) -> Result<Option<Vec<u8>>, ApiError> {
        if let Some(value) = fields.get(field) {
            return Ok(Some(value.clone()));
        }
        if !fields.contains_key(marker) {
            return Ok(None);
        }
        let mut redis = self.redis.clone();
        self.call(
            "read_result",
            redis::cmd("GET")
                .arg(self.key(field, id))
                .query_async(&mut redis),
        )
        .await
    }

    pub async fn cancel(&self, id: Uuid) -> Result<Option<Cancellation>, ApiError> {
        let mut script = CANCEL.prepare_invoke();
        script
            .arg(&self.prefix)
            .arg(id.to_string())
            .arg(epoch_ms(SystemTime::now()))
            .arg(self.ttl_ms());
        self.retention_args(&mut script);
        let mut redis = self.redis.clone();
        let before: Option<String> = self.call("cancel", script.invoke_async(&mut redis)).await?;
        let Some(before) = before else {
            return Ok(None);
        };
        let Some(view) = self.read(id).await? else {
            return Ok(None);
        };
        Ok(Some(match before.as_str() {
            "queued" => Cancellation::Cancelled(view),
            "running" => Cancellation::Requested(view),
            _ => Cancellation::AlreadyFinished(view),
        }))
    }

    pub async fn delete(&self, id: Uuid) -> Result<bool, ApiError> {
        let mut script = DELETE.prepare_invoke();
        script.arg(&self.prefix).arg(id.to_string());
        let mut redis = self.redis.clone();
        let existed: i64 = self.call("delete", script.invoke_async(&mut redis)).await?;
        Ok(existed == 1)
    }

    /// The retention's arguments of a script that ends a job.
    pub(super) fn retention_args(&self, script: &mut redis::ScriptInvocation<'_>) {
        script
            .arg(millis(self.retention.max_age))
            .arg(self.retention.max_count)
            .arg(self.retention.max_bytes);
    }

    /// No hash for a UUIDv7 of the past: forgotten (expired, deleted, or
    /// lost with a Redis that kept nothing); anything else never was.
    pub fn absence(&self, id: Uuid) -> Absence {
        match issued_at(id) {
            Some(at) if at <= SystemTime::now() => Absence::Forgotten {
                retention: self.retention.max_age,
            },
            _ => Absence::NeverIssued,
        }
    }

    /// Ready while Redis answers a PING within the timeout.
    pub async fn ready(&self) -> Result<(), ApiError> {
        let mut redis = self.redis.clone();
        let _: String = self
            .call("ping", redis::cmd("PING").query_async(&mut redis))
            .await?;
        Ok(())
    }

    /// Starts the claim loop and the lease renewals.
    pub fn start(self: &Arc<Self>) {
        let mut tasks = lock(&self.tasks);
        tasks.push(tokio::spawn(super::redis_worker::claim_loop(Arc::clone(
            self,
        ))));
        tasks.push(tokio::spawn(super::redis_worker::lease_loop(Arc::clone(
            self,
        ))));
    }

    /// Stops claiming and waits for the claim loop (the lease loop goes on
    /// while jobs still run here).
    pub async fn stop_claiming(&self) {
        self.stop.send_replace(true);
        let claim_loop = {
            let mut tasks = lock(&self.tasks);
            (!tasks.is_empty()).then(|| tasks.remove(0))
        };
        if let Some(claim_loop) = claim_loop {
            let _ = claim_loop.await;
        }
    }
}

impl Drop for RedisStore {
    fn drop(&mut self) {
        for task in lock(&self.tasks).drain(..) {
            task.abort();
        }
    }
}

fn status_of(label: &[u8]) -> Option<JobStatus> {
    [
        JobStatus::Queued,
        JobStatus::Running,
        JobStatus::Succeeded,
        JobStatus::Failed,
        JobStatus::Cancelled,
    ]
    .into_iter()
    .find(|status| status.label().as_bytes() == label)
}

fn text<'a>(fields: &'a Fields, name: &str) -> Option<&'a str> {
    fields.get(name).and_then(|v| std::str::from_utf8(v).ok())
}

pub(super) fn epoch_ms(at: SystemTime) -> u64 {
    millis(
        at.duration_since(SystemTime::UNIX_EPOCH)
            .unwrap_or_default(),
    )
}

pub(super) fn millis(duration: Duration) -> u64 {
    u64::try_from(duration.as_millis()).unwrap_or(u64::MAX)
}
