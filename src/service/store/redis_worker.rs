//! The Redis store's worker side: claiming jobs from the stream into this
//! process's solver pool, renewing their leases while they are solved,
//! writing their final state, and handing them back at shutdown.
//!
//! A replica claims a job only when one of its solver threads is free (the
//! stream is the queue; the pool's own queue stays for synchronous jobs).
//! The lease is the stream entry's idle time: renewing resets it, and every
//! claim loop takes over (`XAUTOCLAIM`) entries idle for longer than the
//! lease, whose replica has died. Each claim counts an attempt; past
//! `--job-max-attempts` the job fails as poison instead of being solved.

use std::collections::HashMap;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant, SystemTime};

use redis::streams::{StreamAutoClaimReply, StreamId, StreamReadReply};
use uuid::Uuid;

use super::redis::{INLINE_RESULT_MAX, RedisStore, epoch_ms};
use super::redis_scripts::{CLAIM, FINISH, RELEASE, RENEW};
use super::{Claim, ProgressView, work};
use crate::export::{self, Representation};
use crate::motion;
use crate::schema::{ProblemDetails, parse_job};
use crate::service::budget;
use crate::service::error::{ApiError, problem_type};
use crate::service::runner::{Ending, Outcome};
use crate::service::{answers, lock, metrics};

/// How long one blocking `XREADGROUP` waits for a job; also how late the
/// claim loop notices the shutdown.
pub(super) const READ_BLOCK: Duration = Duration::from_millis(500);

/// The shortest pause after a failed Redis command before the next.
const BACKOFF: Duration = Duration::from_millis(100);

/// How long a worker keeps trying to write a final state while Redis is out
/// of reach; after that the job's lease lapses and another replica solves it.
const FINISH_PATIENCE: Duration = Duration::from_secs(30);

/// How often a replica removes the consumers of replicas that died.
const SWEEP_PERIOD: Duration = Duration::from_secs(60);

/// A job this process is solving: what the lease loop and the solver share.
pub struct Running {
    id: Uuid,
    /// The job's current stream entry (renewing it keeps the lease).
    entry: String,
    cancel: Arc<AtomicBool>,
    progress: Mutex<Option<ProgressView>>,
    /// Handed back to the queue at shutdown: write nothing at the end.
    released: AtomicBool,
    /// No longer ours (deleted, or reclaimed after a lapse): write nothing.
    lost: AtomicBool,
}

/// A worker's hold on a job of the Redis store.
pub struct RedisClaim {
    running: Arc<Running>,
    store: Arc<RedisStore>,
    handle: tokio::runtime::Handle,
    /// Set by `finish`; a claim dropped without it (its task panicked)
    /// stops renewing, so the lease lapses and the attempt counts.
    finished: bool,
}

impl Drop for RedisClaim {
    fn drop(&mut self) {
        if !self.finished {
            tracing::error!(job = %self.running.id, "a job's task ended without an ending: its lease will lapse");
            lock(&self.store.running).remove(&self.running.id);
        }
    }
}

impl RedisClaim {
    pub(super) fn cancel_flag(&self) -> Arc<AtomicBool> {
        Arc::clone(&self.running.cancel)
    }

    /// Kept for the next renewal, which writes it (the solver never waits
    /// for Redis).
    pub(super) fn report(&self, progress: &motion::Progress) {
        *lock(&self.running.progress) = Some(progress.into());
    }

    /// Hands the final state to a task of the runtime, which writes it,
    /// retrying while Redis is out of reach (the lease is renewed meanwhile,
    /// as the job stays among the running ones until written). The solver
    /// thread is free at once: a Redis outage holds no worker.
    pub(super) fn finish(mut self, outcome: Outcome) {
        self.finished = true;
        let running = Arc::clone(&self.running);
        let store = Arc::clone(&self.store);
        if running.released.load(Ordering::Relaxed) || running.lost.load(Ordering::Relaxed) {
            lock(&store.running).remove(&running.id);
            return;
        }
        let final_state = FinalState::of(outcome);
        self.handle.spawn(async move {
            let started = Instant::now();
            let mut pause = BACKOFF;
            loop {
                match store.write_final(&running, &final_state).await {
                    Ok(()) => break,
                    Err(_) if running.lost.load(Ordering::Relaxed) => break,
                    Err(_) if started.elapsed() < FINISH_PATIENCE => {
                        tokio::time::sleep(pause).await;
                        pause = (pause * 2).min(Duration::from_secs(2));
                    }
                    Err(error) => {
                        tracing::error!(%error, job = %running.id, "final state not written: another replica will solve the job again");
                        break;
                    }
                }
            }
            lock(&store.running).remove(&running.id);
        });
    }
}

/// What the final state of a job writes into its hash.
struct FinalState {
    status: &'static str,
    error: Option<Vec<u8>>,
    result: Option<Vec<u8>>,
    text: Option<Vec<u8>>,
}

impl FinalState {
    fn of(outcome: Outcome) -> FinalState {
        let status = outcome.label();
        let (answer, error) = match outcome {
            Ending::Succeeded(answer) => (Some(answer), None),
            Ending::Cancelled(answer) => (answer, None),
            Ending::Failed(problem) => (None, Some(problem)),
        };
        let result = answer
            .as_ref()
            .and_then(|answer| serde_json::to_vec(&*answer.result).ok());
        let text = answer
            .and_then(|answer| answer.text)
            .map(String::into_bytes);
        FinalState {
            status,
            error: error.and_then(|problem| serde_json::to_vec(&problem).ok()),
            result,
            text,
        }
    }

    fn poison(attempts: i64, max: u32) -> FinalState {
        let problem = ProblemDetails {
            kind: problem_type("job-crashed-workers"),
            title: "Job crashed its workers".to_owned(),
            status: 500,
            detail: format!(
                "the job was claimed {} times by workers that stopped before finishing it \
                 (--job-max-attempts {max}); it is not tried again",
                attempts - 1
            ),
            errors: Vec::new(),
        };
        FinalState {
            status: "failed",
            error: serde_json::to_vec(&problem).ok(),
            result: None,
            text: None,
        }
    }

    fn bytes(&self) -> usize {
        [&self.error, &self.result, &self.text]
            .iter()
            .map(|value| value.as_ref().map_or(0, Vec::len))
            .sum()
    }
}

impl RedisStore {
    /// The final state, by this worker as owner (or by a claimer failing a
    /// poison job: `owner` empty).
    async fn write_final_as(
        &self,
        id: Uuid,
        entry: &str,
        owner: &str,
        state: &FinalState,
    ) -> Result<(), ApiError> {
        let mut script = FINISH.prepare_invoke();
        script
            .arg(&self.prefix)
            .arg(id.to_string())
            .arg(entry)
            .arg(owner)
            .arg(state.status)
            .arg(epoch_ms(SystemTime::now()))
            .arg(self.ttl_ms())
            .arg(state.bytes());
        self.retention_args(&mut script);
        let mut big: [&[u8]; 2] = [&[], &[]];
        for (slot, (field, value)) in [("result", &state.result), ("text", &state.text)]
            .into_iter()
            .enumerate()
        {
            match value {
                Some(value) if value.len() <= INLINE_RESULT_MAX => {
                    script.arg(field).arg(value.as_slice());
                }
                Some(value) => {
                    script.arg(format!("{field}_key")).arg(1);
                    big[slot] = value.as_slice();
                }
                None => {}
            }
        }
        if let Some(error) = &state.error {
            script.arg("error").arg(error.as_slice());
        }
        script.arg("|").arg(big[0]).arg(big[1]);
        let mut redis = self.redis.clone();
        let _: i64 = self.call("finish", script.invoke_async(&mut redis)).await?;
        Ok(())
    }

    async fn write_final(&self, running: &Running, state: &FinalState) -> Result<(), ApiError> {
        self.write_final_as(running.id, &running.entry, &self.consumer, state)
            .await
    }

    /// Puts a job this process holds back in the queue (`uncount`: it never
    /// started, so its attempt does not count).
    async fn release(&self, id: Uuid, entry: &str, uncount: bool) -> Result<(), ApiError> {
        let mut script = RELEASE.prepare_invoke();
        script
            .arg(&self.prefix)
            .arg(id.to_string())
            .arg(entry)
            .arg(&self.consumer)
            .arg(if uncount { "1" } else { "0" });
        let mut redis = self.redis.clone();
        let _: i64 = self
            .call("release", script.invoke_async(&mut redis))
            .await?;
        Ok(())
    }

    /// At the drain deadline: every job still solved here goes back to the
    /// queue with its attempt counted, for another replica; its solver is
    /// stopped and writes nothing.
    pub async fn release_running(&self) {
        let running: Vec<_> = lock(&self.running).values().cloned().collect();
        for job in running {
            job.released.store(true, Ordering::Relaxed);
            job.cancel.store(true, Ordering::Relaxed);
            match self.release(job.id, &job.entry, false).await {
                Ok(()) => tracing::info!(job = %job.id, "released to another replica"),
                Err(error) => {
                    tracing::warn!(job = %job.id, %error, "not released: another replica takes it once its lease lapses")
                }
            }
        }
    }

    /// Waits until every job solved here has its final state written (or
    /// was given up on after [`FINISH_PATIENCE`]): the last step of a drain.
    pub async fn flush(&self) {
        let deadline = Instant::now() + FINISH_PATIENCE + self.timeout;
        while !lock(&self.running).is_empty() && Instant::now() < deadline {
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
        self.leave_group().await;
    }

    /// Removes this process's consumer from the group, if it holds no
    /// entry (one it holds must stay pending, for another to reclaim), so
    /// that redeploys do not pile up consumers.
    async fn leave_group(&self) {
        let stream = self.stream_key();
        let mut redis = self.redis.clone();
        let held: Result<Vec<redis::Value>, _> = self
            .call(
                "xpending",
                redis::cmd("XPENDING")
                    .arg(&stream)
                    .arg("solvers")
                    .arg("-")
                    .arg("+")
                    .arg(1)
                    .arg(&self.consumer)
                    .query_async(&mut redis),
            )
            .await;
        if held.is_ok_and(|held| held.is_empty()) {
            self.remove_consumer(&self.consumer).await;
        }
    }

    /// Deletes consumer `name` from the group (a failure only leaves it).
    async fn remove_consumer(&self, name: &str) {
        let mut redis = self.redis.clone();
        let _: Result<i64, _> = self
            .call(
                "xgroup_delconsumer",
                redis::cmd("XGROUP")
                    .arg("DELCONSUMER")
                    .arg(self.stream_key())
                    .arg("solvers")
                    .arg(name)
                    .query_async(&mut redis),
            )
            .await;
    }

    /// Removes from the group every consumer that holds no entry and has not
    /// read for ten leases: those of replicas that died (their entries were
    /// reclaimed). A live replica's blocking reads keep it fresh, and one
    /// removed all the same is made again by its next read.
    async fn sweep_consumers(&self) {
        let stream = self.stream_key();
        let mut redis = self.redis.clone();
        let consumers: Result<Vec<HashMap<String, redis::Value>>, _> = self
            .call(
                "xinfo_consumers",
                redis::cmd("XINFO")
                    .arg("CONSUMERS")
                    .arg(&stream)
                    .arg("solvers")
                    .query_async(&mut redis),
            )
            .await;
        let stale_after = i64::try_from(super::redis::millis(self.lease * 10)).unwrap_or(i64::MAX);
        for consumer in consumers.unwrap_or_default() {
            let field = |name: &str| consumer.get(name).and_then(as_int);
            let name = consumer.get("name").and_then(as_string).unwrap_or_default();
            let idle = field("idle").unwrap_or(0);
            if name != self.consumer && field("pending") == Some(0) && idle > stale_after {
                self.remove_consumer(&name).await;
            }
        }
    }

    /// Creates the consumer group (and the stream) if missing.
    async fn ensure_group(&self) -> Result<(), ApiError> {
        let mut redis = self.redis.clone();
        let created: redis::RedisResult<()> = redis::cmd("XGROUP")
            .arg("CREATE")
            .arg(self.stream_key())
            .arg("solvers")
            .arg("0")
            .arg("MKSTREAM")
            .query_async(&mut redis)
            .await;
        match created {
            Err(error) if error.code() == Some("BUSYGROUP") => Ok(()),
            other => self.call("create_group", async { other }).await,
        }
    }

    /// The next entry for this replica: one whose lease lapsed first (every
    /// half lease), else a new one (waiting up to [`READ_BLOCK`]).
    async fn next_entry(&self, reclaim: bool) -> Result<Option<(StreamId, bool)>, ApiError> {
        let stream = self.stream_key();
        if reclaim {
            let mut redis = self.redis.clone();
            let reply: StreamAutoClaimReply = self
                .call(
                    "xautoclaim",
                    redis::cmd("XAUTOCLAIM")
                        .arg(&stream)
                        .arg("solvers")
                        .arg(&self.consumer)
                        .arg(super::redis::millis(self.lease))
                        .arg("0-0")
                        .arg("COUNT")
                        .arg(1)
                        .query_async(&mut redis),
                )
                .await?;
            if let Some(entry) = reply.claimed.into_iter().next() {
                return Ok(Some((entry, true)));
            }
        }
        let mut reader = self.reader.clone();
        let started = Instant::now();
        let reply: redis::RedisResult<StreamReadReply> = redis::cmd("XREADGROUP")
            .arg("GROUP")
            .arg("solvers")
            .arg(&self.consumer)
            .arg("COUNT")
            .arg(1)
            .arg("BLOCK")
            .arg(super::redis::millis(READ_BLOCK))
            .arg("STREAMS")
            .arg(&stream)
            .arg(">")
            .query_async(&mut reader)
            .await;
        metrics::redis_command("xreadgroup", started.elapsed());
        let reply = reply.map_err(|error| {
            metrics::redis_error("xreadgroup");
            ApiError::StoreUnavailable {
                reason: error.to_string(),
                retry_after_secs: self.runtime.retry_after_secs,
            }
        })?;
        Ok(reply
            .keys
            .into_iter()
            .flat_map(|key| key.ids)
            .next()
            .map(|entry| (entry, false)))
    }

    /// Claims `entry`'s job and hands it to a solver thread.
    async fn take(self: &Arc<Self>, entry: StreamId, reclaimed: bool) -> Result<(), ApiError> {
        let Some(id) = entry
            .get::<String>("id")
            .and_then(|id| Uuid::try_parse(&id).ok())
        else {
            // Not an entry of ours: drop it so it never blocks the queue.
            let mut redis = self.redis.clone();
            let stream = self.stream_key();
            let _: i64 = self
                .call(
                    "xdel",
                    redis::cmd("XDEL")
                        .arg(stream)
                        .arg(&entry.id)
                        .query_async(&mut redis),
                )
                .await?;
            return Ok(());
        };
        let mut script = CLAIM.prepare_invoke();
        script
            .arg(&self.prefix)
            .arg(id.to_string())
            .arg(&entry.id)
            .arg(&self.consumer)
            .arg(self.max_attempts)
            .arg(self.unfinished_ttl_ms())
            .arg(epoch_ms(SystemTime::now()));
        let mut redis = self.redis.clone();
        let claimed: Vec<redis::Value> =
            self.call("claim", script.invoke_async(&mut redis)).await?;
        let verdict = claimed.first().and_then(as_string).unwrap_or_default();
        let attempts = claimed.get(1).and_then(as_int).unwrap_or(0);
        match verdict.as_str() {
            "claimed" => {}
            "poison" => {
                tracing::warn!(job = %id, attempts, "job failed: it crashed its workers");
                metrics::store_event("poison");
                let state = FinalState::poison(attempts, self.max_attempts);
                return self.write_final_as(id, &entry.id, "", &state).await;
            }
            // Deleted, expired, or ended while queued (cancelled).
            _ => return Ok(()),
        }
        metrics::store_event(if reclaimed { "reclaim" } else { "claim" });
        let body = claimed.get(2).and_then(as_bytes).unwrap_or_default();
        let job = match parse_job(&body, &self.limits) {
            Ok(job) => job,
            Err(problem) => {
                // Validated when submitted: only a change of limits between
                // replicas gets here; the job fails with the reason.
                let state = FinalState::of_problem(problem);
                return self
                    .write_final_as(id, &entry.id, &self.consumer, &state)
                    .await;
            }
        };
        let representation = Representation::from(job.output_format());
        let answer =
            export::check_answer_size(&job, representation, self.max_answer_bytes).unwrap_or(0);
        let bytes = answers::job_bytes(&job)
            .saturating_add(budget::solve_bytes(&job))
            .saturating_add(answer);
        let Some(memory) = self.budget.try_reserve(bytes) else {
            // No room here now: back to the queue, the attempt not counted.
            self.release(id, &entry.id, true).await?;
            tokio::time::sleep(READ_BLOCK).await;
            return Ok(());
        };
        let running = Arc::new(Running {
            id,
            entry: entry.id.clone(),
            cancel: Arc::new(AtomicBool::new(false)),
            progress: Mutex::new(None),
            released: AtomicBool::new(false),
            lost: AtomicBool::new(false),
        });
        lock(&self.running).insert(id, Arc::clone(&running));
        let claim = Claim::Redis(RedisClaim {
            running: Arc::clone(&running),
            store: Arc::clone(self),
            handle: tokio::runtime::Handle::current(),
            finished: false,
        });
        let task = work(claim, job, representation, self.runtime.time_cap, memory);
        if let Err(refusal) = self
            .runtime
            .pool
            .try_submit(Arc::clone(&running.cancel), task)
        {
            // A synchronous job took the free worker, or shutdown began.
            tracing::debug!(%refusal, job = %id, "claimed job handed back");
            lock(&self.running).remove(&id);
            self.release(id, &entry.id, true).await?;
        }
        Ok(())
    }

    /// Renews the lease of every job solved here, writes its progress and
    /// reads its cancel flag.
    async fn renew_all(&self) {
        let running: Vec<_> = lock(&self.running).values().cloned().collect();
        for job in running {
            let latest = *lock(&job.progress);
            // Kept in the hash as the job document shows it.
            let progress = latest
                .and_then(|p| serde_json::to_string(&p).ok())
                .unwrap_or_default();
            let mut script = RENEW.prepare_invoke();
            script
                .arg(&self.prefix)
                .arg(job.id.to_string())
                .arg(&job.entry)
                .arg(&self.consumer)
                .arg(self.unfinished_ttl_ms())
                .arg(progress);
            let mut redis = self.redis.clone();
            match self
                .call("renew", script.invoke_async::<i64>(&mut redis))
                .await
            {
                Ok(-1) => {
                    if !job.released.load(Ordering::Relaxed) {
                        tracing::warn!(job = %job.id, "job deleted or taken over: its solver stops");
                    }
                    job.lost.store(true, Ordering::Relaxed);
                    job.cancel.store(true, Ordering::Relaxed);
                }
                Ok(1) => {
                    metrics::store_event("renewal");
                    job.cancel.store(true, Ordering::Relaxed);
                }
                Ok(_) => metrics::store_event("renewal"),
                // Counted and logged by `call`; the lease may yet hold.
                Err(_) => {}
            }
        }
    }

    /// Jobs waiting in the shared queue (not yet claimed), for the gauge.
    async fn waiting(&self) -> Result<u64, ApiError> {
        let stream = self.stream_key();
        let mut redis = self.redis.clone();
        let length: u64 = self
            .call(
                "xlen",
                redis::cmd("XLEN").arg(&stream).query_async(&mut redis),
            )
            .await?;
        let pending: redis::RedisResult<Vec<redis::Value>> = redis::cmd("XPENDING")
            .arg(&stream)
            .arg("solvers")
            .query_async(&mut redis)
            .await;
        let pending = pending
            .ok()
            .and_then(|summary| summary.first().and_then(as_int))
            .unwrap_or(0);
        Ok(length.saturating_sub(u64::try_from(pending).unwrap_or(0)))
    }
}

impl FinalState {
    fn of_problem(problem: ProblemDetails) -> FinalState {
        FinalState {
            status: "failed",
            error: serde_json::to_vec(&problem).ok(),
            result: None,
            text: None,
        }
    }
}

/// Claims jobs while a solver thread is free, until shutdown begins.
pub(super) async fn claim_loop(store: Arc<RedisStore>) {
    let mut stop = store.stop.subscribe();
    let mut pause = BACKOFF;
    let mut group_ready = false;
    let mut last_reclaim: Option<Instant> = None;
    while !*stop.borrow() {
        let outcome = async {
            if !group_ready {
                store.ensure_group().await?;
                group_ready = true;
            }
            tokio::select! {
                () = store.runtime.pool.wait_for_idle_worker() => {}
                _ = stop.changed() => return Ok(()),
            }
            let reclaim = last_reclaim.is_none_or(|at| at.elapsed() >= store.lease / 2);
            if reclaim {
                last_reclaim = Some(Instant::now());
            }
            if let Some((entry, reclaimed)) = store.next_entry(reclaim).await? {
                store.take(entry, reclaimed).await?;
            }
            Ok::<_, ApiError>(())
        }
        .await;
        match outcome {
            Ok(()) => pause = BACKOFF,
            Err(error) => {
                // The group may be gone with a Redis that restarted empty.
                group_ready = false;
                tracing::debug!(%error, "claim loop: retrying");
                tokio::select! {
                    () = tokio::time::sleep(pause) => {}
                    _ = stop.changed() => {}
                }
                pause = (pause * 2).min(Duration::from_secs(2));
            }
        }
    }
}

/// Renews leases (and so polls cancel flags) often enough that a cancel on
/// any replica stops the solver within a quarter second, and never less
/// than three times a lease; also keeps the queue gauge current.
pub(super) async fn lease_loop(store: Arc<RedisStore>) {
    let period = (store.lease / 3).min(Duration::from_millis(250));
    let mut ticks = tokio::time::interval(period);
    ticks.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    let mut last_gauge = Instant::now();
    let mut last_sweep = Instant::now();
    let stop = store.stop.subscribe();
    loop {
        ticks.tick().await;
        if *stop.borrow() && lock(&store.running).is_empty() {
            // Shutdown, and every job solved here has been written or released.
            return;
        }
        store.renew_all().await;
        if last_gauge.elapsed() >= Duration::from_secs(1) {
            last_gauge = Instant::now();
            if let Ok(waiting) = store.waiting().await {
                metrics::store_queue_length(waiting);
            }
        }
        if last_sweep.elapsed() >= SWEEP_PERIOD {
            last_sweep = Instant::now();
            store.sweep_consumers().await;
        }
    }
}

fn as_string(value: &redis::Value) -> Option<String> {
    as_bytes(value).and_then(|bytes| String::from_utf8(bytes).ok())
}

fn as_bytes(value: &redis::Value) -> Option<Vec<u8>> {
    match value {
        redis::Value::BulkString(bytes) => Some(bytes.clone()),
        redis::Value::SimpleString(text) => Some(text.clone().into_bytes()),
        _ => None,
    }
}

fn as_int(value: &redis::Value) -> Option<i64> {
    match value {
        redis::Value::Int(n) => Some(*n),
        _ => as_string(value).and_then(|text| text.parse().ok()),
    }
}
