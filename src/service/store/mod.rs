//! The store of asynchronous jobs: one interface, [`JobStore`], over two
//! implementations. The HTTP handlers validate, call the store and render;
//! the solver workers report through a [`Claim`] the store handed them.
//!
//! - [`memory`]: the embedded default, a process's own map (jobs die with it).
//! - [`redis`]: Redis Streams shared by replicas (jobs outlive any one of them).
//!
//! The lifecycle both implement: `submit` (admission against the bound),
//! claim (the store hands a worker a [`Claim`]), progress, finish, `cancel`,
//! `read` and expire (the retention rule; Redis keys carry a TTL).

pub mod memory;
pub mod redis;
mod redis_scripts;
mod redis_worker;

use std::sync::Arc;
use std::sync::atomic::AtomicBool;
use std::time::{Duration, SystemTime};

use axum::body::Bytes;
use serde::{Serialize, Serializer};
use uuid::Uuid;

use crate::export::Representation;
use crate::motion;
use crate::schema::{MotionResult, ProblemDetails, ValidJob};
use crate::service::answers;
use crate::service::budget::Reservation;
use crate::service::error::ApiError;
use crate::service::pool::{SolverPool, Work};
use crate::service::runner::{self, Answer, Ending, Mode, Outcome};

pub use memory::MemoryStore;
pub use redis::RedisStore;

/// Where a job is in its life.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum JobStatus {
    Queued,
    Running,
    Succeeded,
    Failed,
    Cancelled,
}

impl JobStatus {
    /// The status as the job document writes it.
    pub fn label(self) -> &'static str {
        match self {
            JobStatus::Queued => "queued",
            JobStatus::Running => "running",
            JobStatus::Succeeded => "succeeded",
            JobStatus::Failed => "failed",
            JobStatus::Cancelled => "cancelled",
        }
    }

    pub fn is_finished(self) -> bool {
        matches!(
            self,
            JobStatus::Succeeded | JobStatus::Failed | JobStatus::Cancelled
        )
    }
}

/// What a running job last reported: its phase, the grid (nodes) it is
/// on, and there the iteration, objective and gradient norm (the last two
/// absent while the grid is being set up).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, serde::Deserialize)]
pub struct ProgressView {
    pub phase: Phase,
    pub grid_nodes: usize,
    pub iteration: usize,
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub objective: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub gradient_norm: Option<f64>,
}

/// [`motion::Phase`] as the job document names it.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Phase {
    Setup,
    Coarse,
    Newton,
}

impl From<&motion::Progress> for ProgressView {
    fn from(progress: &motion::Progress) -> Self {
        ProgressView {
            phase: match progress.phase {
                motion::Phase::Setup => Phase::Setup,
                motion::Phase::Coarse => Phase::Coarse,
                motion::Phase::Newton => Phase::Newton,
            },
            grid_nodes: progress.nodes,
            iteration: progress.iteration,
            objective: progress.objective,
            gradient_norm: progress.gradient_norm,
        }
    }
}

/// A solved job: what was asked, the motion its run gave, the answer's
/// text when it is not the result document itself (a glTF animation), and
/// the memory all this holds, reserved in the server's budget until the
/// last reader lets go.
#[derive(Debug)]
pub struct Solved {
    pub job: ValidJob,
    pub result: Arc<MotionResult>,
    /// The answer in the job's `output.format` when that is not the result
    /// document (which is written from `result` as it is sent).
    pub text: Option<axum::body::Bytes>,
    pub memory: Reservation,
}

/// A finished run as its readers see it, shared by every poll.
#[derive(Clone, Debug)]
pub struct Finished {
    solved: Arc<Solved>,
}

impl Finished {
    pub fn new(solved: Solved) -> Self {
        Finished {
            solved: Arc::new(solved),
        }
    }

    pub fn solved(&self) -> &Arc<Solved> {
        &self.solved
    }

    /// What keeping this costs, for the retention's byte budget: what it
    /// reserved in the memory budget.
    fn bytes(&self) -> usize {
        self.solved.memory.bytes()
    }
}

/// How a kept job ended: the run's [`Ending`] with its motion kept.
pub type Kept = Ending<Finished>;

/// The document `GET /v1/jobs/{id}` answers with.
#[derive(Clone, Debug, Serialize)]
pub struct JobView {
    pub id: Uuid,
    pub status: JobStatus,
    /// Grid nodes of the job, a measure of its size.
    pub nodes: usize,
    pub created_at: Timestamp,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub started_at: Option<Timestamp>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub finished_at: Option<Timestamp>,
    /// While running: the last iteration reported.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub progress: Option<ProgressView>,
    /// When finished with a motion: the answer document in the job's
    /// `output.format` (the result document, or the glTF animation),
    /// written after the other members as the document is sent.
    #[serde(skip)]
    pub result: Option<Finished>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub error: Option<ProblemDetails>,
}

/// A wall-clock instant, written as RFC 3339 in UTC with milliseconds.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
pub struct Timestamp(pub SystemTime);

impl Serialize for Timestamp {
    fn serialize<S: Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        serializer.collect_str(&humantime::format_rfc3339_millis(self.0))
    }
}

/// The retention rule for finished jobs.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Retention {
    /// A finished job is forgotten this long after it finished.
    pub max_age: Duration,
    /// At most this many finished jobs are kept, the oldest forgotten first.
    pub max_count: usize,
    /// At most this many bytes of results are kept (the newest job always is).
    pub max_bytes: usize,
}

/// The answer to a cancellation.
#[derive(Debug)]
pub enum Cancellation {
    /// The job was queued and now reads cancelled.
    Cancelled(JobView),
    /// The job is running; its solver stops within milliseconds.
    Requested(JobView),
    /// The job had already finished; nothing changed.
    AlreadyFinished(JobView),
}

/// Why an id names no job here, for a 404 that tells a lost job from an
/// expired one.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Absence {
    /// No job of this server ever had this id (not a UUIDv7 of its time).
    NeverIssued,
    /// Issued before this server (re)started; the embedded store does not
    /// outlive its process.
    BeforeRestart { started_at: SystemTime },
    /// Issued by this run: the job finished and was forgotten after its
    /// retention time, or was deleted.
    Forgotten { retention: Duration },
}

/// A job admitted by a handler, on its way into a store: the validated job,
/// its body as sent (what a shared store keeps to solve it elsewhere), the
/// document it is to be answered with, and the memory it reserved here.
pub struct Submission {
    pub job: ValidJob,
    pub body: Bytes,
    pub representation: Representation,
    pub memory: Reservation,
}

/// What every store needs to hand work to this process's solver pool.
#[derive(Clone)]
pub struct Runtime {
    pub pool: SolverPool,
    /// The server's cap on one solve (`--max-time-limit`).
    pub time_cap: Duration,
    /// `Retry-After` of the store's 503s.
    pub retry_after_secs: u64,
}

/// The job store of a server: the one interface the handlers, the pool's
/// workers and the shutdown use, whichever implementation is behind it.
#[derive(Clone)]
pub enum JobStore {
    Memory(Arc<MemoryStore>),
    Redis(Arc<RedisStore>),
}

impl JobStore {
    /// Admits a job against the queue bound and queues it: its document as
    /// it reads now (queued), or the 503 that refused it.
    pub async fn submit(&self, submission: Submission) -> Result<JobView, ApiError> {
        match self {
            JobStore::Memory(store) => store.submit(submission),
            JobStore::Redis(store) => store.submit(submission).await,
        }
    }

    /// The job `id` as it reads now, or `None` if the store has no such job.
    pub async fn read(&self, id: Uuid) -> Result<Option<JobView>, ApiError> {
        match self {
            JobStore::Memory(store) => Ok(store.get(id).map(|record| record.view())),
            JobStore::Redis(store) => store.read(id).await,
        }
    }

    /// Cancels job `id`: at once when queued, by its solver's next check
    /// when running (on whichever replica runs it).
    pub async fn cancel(&self, id: Uuid) -> Result<Option<Cancellation>, ApiError> {
        match self {
            JobStore::Memory(store) => Ok(store.get(id).map(|record| store.cancel(&record))),
            JobStore::Redis(store) => store.cancel(id).await,
        }
    }

    /// Cancels job `id` if unfinished and forgets it; false if there was none.
    pub async fn delete(&self, id: Uuid) -> Result<bool, ApiError> {
        match self {
            JobStore::Memory(store) => {
                Ok(store.get(id).map(|record| store.delete(&record)).is_some())
            }
            JobStore::Redis(store) => store.delete(id).await,
        }
    }

    /// Why `id` names no job (call it when `read` found none).
    pub fn absence(&self, id: Uuid) -> Absence {
        match self {
            JobStore::Memory(store) => store.absence(id),
            JobStore::Redis(store) => store.absence(id),
        }
    }

    /// Whether the store can take and serve jobs now; the 503 saying why not.
    pub async fn ready(&self) -> Result<(), ApiError> {
        match self {
            JobStore::Memory(_) => Ok(()),
            JobStore::Redis(store) => store.ready().await,
        }
    }

    /// The store's name, as `/readyz` reports it.
    pub fn kind(&self) -> &'static str {
        match self {
            JobStore::Memory(_) => "memory",
            JobStore::Redis(_) => "redis",
        }
    }

    /// Starts what the store runs in the background (a shared store's
    /// claiming loop); stops with [`JobStore::stop_claiming`].
    pub fn start(&self) {
        if let JobStore::Redis(store) = self {
            store.start();
        }
    }

    /// Shutdown begins: take no more jobs from the shared queue.
    pub async fn stop_claiming(&self) {
        if let JobStore::Redis(store) = self {
            store.stop_claiming().await;
        }
    }

    /// After the pool has drained: waits until every final state is written
    /// (a shared store writes them from the runtime, off the solver threads).
    pub async fn flush(&self) {
        if let JobStore::Redis(store) = self {
            store.flush().await;
        }
    }

    /// The drain deadline has passed: the embedded store cancels its
    /// unfinished jobs (they die with the process); a shared store releases
    /// its running ones to the queue, for another replica to solve.
    pub async fn give_up_unfinished(&self) {
        match self {
            JobStore::Memory(store) => store.cancel_all(),
            JobStore::Redis(store) => store.release_running().await,
        }
    }
}

/// A worker's hold on one job: how the solver thread reports to the store.
pub enum Claim {
    Memory(memory::MemoryClaim),
    Redis(redis_worker::RedisClaim),
}

impl Claim {
    /// The flag the solver polls at every iteration: set by a cancel (from
    /// any replica, for a shared store), a lost lease or the shutdown.
    pub fn cancel_flag(&self) -> Arc<AtomicBool> {
        match self {
            Claim::Memory(claim) => claim.record.cancel_flag(),
            Claim::Redis(claim) => claim.cancel_flag(),
        }
    }

    fn start(&self) {
        match self {
            // A job cancelled while queued fails to start; the run then
            // sees its flag and only reports the cancellation.
            Claim::Memory(claim) => {
                let _ = claim.record.start();
            }
            // A shared store marked it running when it was claimed.
            Claim::Redis(_) => {}
        }
    }

    fn progress(&self, progress: &motion::Progress) {
        match self {
            Claim::Memory(claim) => claim.record.report(progress),
            Claim::Redis(claim) => claim.report(progress),
        }
    }

    fn finish(self, job: ValidJob, outcome: Outcome, memory: Reservation) {
        match self {
            Claim::Memory(claim) => claim.finish(job, outcome, memory),
            // The job itself stays in Redis; the memory goes with the run.
            Claim::Redis(claim) => {
                drop((job, memory));
                claim.finish(outcome)
            }
        }
    }
}

/// The pool task that solves a claimed job and reports its ending to the store.
pub fn work(
    claim: Claim,
    job: ValidJob,
    representation: Representation,
    time_cap: Duration,
    memory: Reservation,
) -> Work {
    let span = tracing::Span::current();
    Box::new(move |cancel: &AtomicBool| {
        let _entered = span.enter();
        claim.start();
        let outcome = runner::run(
            &job,
            Mode::Async,
            representation,
            cancel,
            time_cap,
            &mut |progress| claim.progress(progress),
        );
        claim.finish(job, outcome, memory);
    })
}

/// Keeps a run's answer with its job, shrinking its reservation to what
/// that holds (the solve's working set is gone).
pub fn keep(job: ValidJob, answer: Answer, mut memory: Reservation) -> Finished {
    memory.shrink_to(answers::kept_bytes(&job, &answer));
    Finished::new(Solved {
        job,
        result: answer.result,
        text: answer.text.map(Bytes::from),
        memory,
    })
}

/// The id of a new job: a UUIDv7, whose first 48 bits are its creation
/// time in milliseconds (so that a later 404 can tell an id of an earlier
/// run) and whose other 74 bits are all random (no counter: ids stay
/// unguessable from one another).
pub fn new_id(now: SystemTime) -> Uuid {
    let since_epoch = now
        .duration_since(SystemTime::UNIX_EPOCH)
        .unwrap_or_default();
    Uuid::new_v7(uuid::Timestamp::from_unix(
        uuid::NoContext,
        since_epoch.as_secs(),
        since_epoch.subsec_nanos(),
    ))
}

/// When `id` was issued, if it is a UUIDv7 (every id a store issues is).
pub fn issued_at(id: Uuid) -> Option<SystemTime> {
    id.get_version()
        .filter(|version| *version == uuid::Version::SortRand)
        .and_then(|_| id.get_timestamp())
        .map(|timestamp| {
            let (secs, nanos) = timestamp.to_unix();
            SystemTime::UNIX_EPOCH + Duration::new(secs, nanos)
        })
}
