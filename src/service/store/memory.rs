//! The embedded store: the asynchronous jobs of this process, in its
//! memory, with the retention that forgets finished jobs by age, count and
//! size. The zero-configuration default; its jobs die with the process.
//!
//! Unfinished jobs are bounded by the pool's admission (workers + queue), so
//! only finished ones need a retention rule. A finished job keeps its motion
//! (the result document is written from it on every read, as it is sent),
//! the job it solved (to draw the other documents on request) and, for a
//! glTF job, its answer's text; all of it counts against the retention's
//! byte budget and the server's memory budget.

use std::collections::{HashMap, VecDeque};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant, SystemTime};

use uuid::Uuid;

use super::{
    Absence, Cancellation, Claim, Finished, JobStatus, JobView, Kept, ProgressView, Retention,
    Runtime, Submission, Timestamp, issued_at, keep, new_id, work,
};
use crate::motion;
use crate::schema::ValidJob;
use crate::service::budget::Reservation;
use crate::service::lock;
use crate::service::runner::{Ending, Outcome};

/// A worker's hold on a job of this store: the shared record itself.
pub struct MemoryClaim {
    pub(super) record: Arc<JobRecord>,
    store: Arc<MemoryStore>,
}

impl MemoryClaim {
    /// Keeps the run's motion with its job, in the retention's care.
    pub(super) fn finish(self, job: ValidJob, outcome: Outcome, memory: Reservation) {
        let ending = match outcome {
            Ending::Succeeded(answer) => Ending::Succeeded(keep(job, answer, memory)),
            Ending::Cancelled(answer) => {
                Ending::Cancelled(answer.map(|answer| keep(job, answer, memory)))
            }
            Ending::Failed(problem) => Ending::Failed(problem),
        };
        self.store.finish(&self.record, ending);
    }
}

/// One job, shared by the store and the worker that solves it.
#[derive(Debug)]
pub struct JobRecord {
    pub id: Uuid,
    pub nodes: usize,
    created_at: SystemTime,
    cancel: Arc<AtomicBool>,
    phase: Mutex<Phase>,
}

#[derive(Debug)]
struct Phase {
    status: JobStatus,
    started_at: Option<SystemTime>,
    finished_at: Option<SystemTime>,
    progress: Option<ProgressView>,
    ending: Option<Kept>,
}

impl JobRecord {
    /// The flag the solver checks at every iteration.
    pub fn cancel_flag(&self) -> Arc<AtomicBool> {
        Arc::clone(&self.cancel)
    }

    pub fn status(&self) -> JobStatus {
        lock(&self.phase).status
    }

    /// Moves a queued job to running; false if it was cancelled meanwhile.
    pub fn start(&self) -> bool {
        let mut phase = lock(&self.phase);
        if phase.status != JobStatus::Queued || self.cancel.load(Ordering::Relaxed) {
            return false;
        }
        phase.status = JobStatus::Running;
        phase.started_at = Some(SystemTime::now());
        true
    }

    pub fn report(&self, progress: &motion::Progress) {
        let mut phase = lock(&self.phase);
        if phase.status == JobStatus::Running {
            phase.progress = Some(progress.into());
        }
    }

    pub fn view(&self) -> JobView {
        let phase = lock(&self.phase);
        let (result, error) = match &phase.ending {
            Some(Ending::Succeeded(result)) => (Some(result.clone()), None),
            Some(Ending::Cancelled(result)) => (result.clone(), None),
            Some(Ending::Failed(problem)) => (None, Some(problem.clone())),
            None => (None, None),
        };
        JobView {
            id: self.id,
            status: phase.status,
            nodes: self.nodes,
            created_at: Timestamp(self.created_at),
            started_at: phase.started_at.map(Timestamp),
            finished_at: phase.finished_at.map(Timestamp),
            progress: phase
                .progress
                .filter(|_| phase.status == JobStatus::Running),
            result,
            error,
        }
    }

    /// The finished run with its motion, or the status of a job without one.
    pub fn finished(&self) -> Result<Finished, JobStatus> {
        let phase = lock(&self.phase);
        match &phase.ending {
            Some(Ending::Succeeded(finished)) | Some(Ending::Cancelled(Some(finished))) => {
                Ok(finished.clone())
            }
            _ => Err(phase.status),
        }
    }

    /// Records the ending; false if the job had already ended.
    fn end(&self, ending: Kept) -> bool {
        let mut phase = lock(&self.phase);
        if phase.status.is_finished() {
            return false;
        }
        phase.status = match ending {
            Ending::Succeeded(_) => JobStatus::Succeeded,
            Ending::Cancelled(_) => JobStatus::Cancelled,
            Ending::Failed(_) => JobStatus::Failed,
        };
        phase.finished_at = Some(SystemTime::now());
        phase.ending = Some(ending);
        true
    }

    fn retained_bytes(&self) -> usize {
        match &lock(&self.phase).ending {
            Some(Ending::Succeeded(result)) | Some(Ending::Cancelled(Some(result))) => {
                result.bytes()
            }
            _ => 0,
        }
    }
}

pub struct MemoryStore {
    runtime: Option<Runtime>,
    retention: Retention,
    /// When this store, and so this process's jobs, began: an id whose
    /// time is earlier was issued by an earlier run.
    started_at: SystemTime,
    inner: Mutex<Inner>,
}
#[derive(Default)]
struct Inner {
    jobs: HashMap<Uuid, Arc<JobRecord>>,
    /// Finished jobs in the order they finished, with when and their size.
    finished: VecDeque<(Uuid, Instant, usize)>,
    finished_bytes: usize,
}

impl MemoryStore {
    /// A store on its own, without a pool to submit to (unit tests).
    pub fn new(retention: Retention) -> Self {
        MemoryStore {
            runtime: None,
            retention,
            started_at: SystemTime::now(),
            inner: Mutex::new(Inner::default()),
        }
    }

    /// The store of a server, whose jobs go to `runtime`'s solver pool.
    pub fn with_runtime(retention: Retention, runtime: Runtime) -> Self {
        MemoryStore {
            runtime: Some(runtime),
            ..MemoryStore::new(retention)
        }
    }

    /// Registers a new queued job under a fresh id ([`new_id`]).
    pub fn create(&self, nodes: usize) -> Arc<JobRecord> {
        let now = SystemTime::now();
        let record = Arc::new(JobRecord {
            id: new_id(now),
            nodes,
            created_at: now,
            cancel: Arc::new(AtomicBool::new(false)),
            phase: Mutex::new(Phase {
                status: JobStatus::Queued,
                started_at: None,
                finished_at: None,
                progress: None,
                ending: None,
            }),
        });
        let mut inner = lock(&self.inner);
        self.prune(&mut inner, Instant::now());
        inner.jobs.insert(record.id, Arc::clone(&record));
        record
    }

    /// Registers the job and hands it straight to the pool, whose bound
    /// (workers + queue) is the admission: the claim is the pool's task.
    pub fn submit(
        self: &Arc<Self>,
        submission: Submission,
    ) -> Result<JobView, crate::service::ApiError> {
        let Some(runtime) = &self.runtime else {
            return Err(crate::service::ApiError::Internal(
                "a store without a pool".into(),
            ));
        };
        let Submission {
            job,
            representation,
            memory,
            ..
        } = submission;
        let record = self.create(job.nodes());
        let view = record.view();
        let claim = Claim::Memory(MemoryClaim {
            record: Arc::clone(&record),
            store: Arc::clone(self),
        });
        let cancel = claim.cancel_flag();
        let task = work(claim, job, representation, runtime.time_cap, memory);
        if let Err(refusal) = runtime.pool.try_submit(cancel, task) {
            self.discard(record.id);
            return Err(refusal.into_error(runtime.retry_after_secs));
        }
        Ok(view)
    }

    /// Forgets a job that the pool refused, so it never shows.
    pub fn discard(&self, id: Uuid) {
        lock(&self.inner).jobs.remove(&id);
    }

    /// Cancels a job that has not finished (its solver stops at its next
    /// iteration) and forgets it at once.
    pub fn delete(&self, record: &JobRecord) {
        let id = record.id;
        record.cancel.store(true, Ordering::Relaxed);
        let mut inner = lock(&self.inner);
        inner.jobs.remove(&id);
        if let Some(index) = inner.finished.iter().position(|entry| entry.0 == id)
            && let Some((_, _, bytes)) = inner.finished.remove(index)
        {
            inner.finished_bytes -= bytes;
        }
    }

    /// Why `id` names no job of this store (call it when `get` found none).
    pub fn absence(&self, id: Uuid) -> Absence {
        let now = SystemTime::now();
        match issued_at(id) {
            // The id's time has millisecond resolution.
            Some(at) if at + Duration::from_millis(1) < self.started_at => Absence::BeforeRestart {
                started_at: self.started_at,
            },
            Some(at) if at <= now => Absence::Forgotten {
                retention: self.retention.max_age,
            },
            _ => Absence::NeverIssued,
        }
    }

    pub fn get(&self, id: Uuid) -> Option<Arc<JobRecord>> {
        let mut inner = lock(&self.inner);
        self.prune(&mut inner, Instant::now());
        inner.jobs.get(&id).cloned()
    }

    /// Records how a job ended and applies the retention rule.
    pub fn finish(&self, record: &JobRecord, ending: Kept) {
        if record.end(ending) {
            self.retire(record.id, record.retained_bytes());
        }
    }

    pub fn cancel(&self, record: &JobRecord) -> Cancellation {
        if record.status().is_finished() {
            return Cancellation::AlreadyFinished(record.view());
        }
        record.cancel.store(true, Ordering::Relaxed);
        match record.status() {
            JobStatus::Queued => {
                // The worker that later takes it sees the flag and skips it.
                self.finish(record, Ending::Cancelled(None));
                Cancellation::Cancelled(record.view())
            }
            JobStatus::Running => Cancellation::Requested(record.view()),
            _ => Cancellation::AlreadyFinished(record.view()),
        }
    }

    /// Cancels every queued job at once and flags every running one; used
    /// when the shutdown's drain deadline has passed.
    pub fn cancel_all(&self) {
        let records: Vec<_> = lock(&self.inner).jobs.values().cloned().collect();
        for record in records {
            if !record.status().is_finished() {
                let _ = self.cancel(&record);
            }
        }
    }

    /// How many jobs the store holds, finished or not.
    pub fn len(&self) -> usize {
        lock(&self.inner).jobs.len()
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    fn retire(&self, id: Uuid, bytes: usize) {
        let mut inner = lock(&self.inner);
        if !inner.jobs.contains_key(&id) {
            return;
        }
        inner.finished.push_back((id, Instant::now(), bytes));
        inner.finished_bytes += bytes;
        self.prune(&mut inner, Instant::now());
    }

    fn prune(&self, inner: &mut Inner, now: Instant) {
        let Retention {
            max_age,
            max_count,
            max_bytes,
        } = self.retention;
        while let Some(&(id, finished_at, bytes)) = inner.finished.front() {
            let expired = now.saturating_duration_since(finished_at) >= max_age;
            let too_many = inner.finished.len() > max_count;
            let too_big = inner.finished_bytes > max_bytes && inner.finished.len() > 1;
            if !(expired || too_many || too_big) {
                break;
            }
            inner.finished.pop_front();
            inner.finished_bytes -= bytes;
            inner.jobs.remove(&id);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::service::store::Solved;

    fn retention(max_age: Duration, max_count: usize, max_bytes: usize) -> Retention {
        Retention {
            max_age,
            max_count,
            max_bytes,
        }
    }

    /// A finished run with a real (tiny) motion that reserved `bytes`.
    fn finished(bytes: usize) -> Finished {
        let job = crate::schema::parse_job(
            br#"{"body": {"points": [[1, 0, 0], [0, 1, 0], [0, 0, 1]]},
                 "keys": [
                   {"time": 0, "rotation": {"w": 1, "x": 0, "y": 0, "z": 0}, "translation": [0, 0, 0]},
                   {"time": 1, "rotation": {"w": 1, "x": 0, "y": 0, "z": 0}, "translation": [1, 0, 0]}],
                 "discretization": {"steps_per_interval": 4}, "samples": {"count": 3}}"#,
            &crate::schema::Limits::default(),
        )
        .unwrap();
        let result = Arc::new(job.run(None, None, None).unwrap());
        let memory = crate::service::budget::MemoryBudget::new(usize::MAX)
            .try_reserve(bytes)
            .unwrap();
        Finished::new(Solved {
            job,
            result,
            text: None,
            memory,
        })
    }

    fn result(bytes: usize) -> Kept {
        Ending::Succeeded(finished(bytes))
    }

    const LONG: Duration = Duration::from_secs(3600);

    #[test]
    fn a_job_goes_queued_running_succeeded_with_timestamps() {
        let store = MemoryStore::new(retention(LONG, 10, 1 << 20));
        let job = store.create(161);
        let view = job.view();
        assert_eq!(view.status, JobStatus::Queued);
        assert!(view.started_at.is_none() && view.finished_at.is_none());

        assert!(job.start());
        job.report(&motion::Progress {
            phase: motion::Phase::Newton,
            nodes: 101,
            iteration: 2,
            objective: Some(1.5),
            gradient_norm: Some(1e-3),
            factored: true,
        });
        let view = job.view();
        assert_eq!(view.status, JobStatus::Running);
        assert_eq!(view.progress.map(|p| p.iteration), Some(2));

        store.finish(&job, result(100));
        let view = store.get(job.id).unwrap().view();
        assert_eq!(view.status, JobStatus::Succeeded);
        assert!(
            view.progress.is_none(),
            "progress is shown only while running"
        );
        assert!(view.created_at <= view.started_at.unwrap());
        assert!(view.started_at.unwrap() <= view.finished_at.unwrap());
        assert!(view.result.is_some());
        let json = serde_json::to_string(&view).unwrap();
        assert!(json.contains(r#""status":"succeeded""#), "{json}");
        assert!(
            !json.contains("result"),
            "written apart, as it is sent: {json}"
        );
        assert_eq!(job.finished().unwrap().bytes(), 100);
        for status in [JobStatus::Queued, JobStatus::Cancelled, JobStatus::Failed] {
            let label = serde_json::to_value(status).unwrap();
            assert_eq!(label, status.label());
        }
    }

    #[test]
    fn timestamps_are_rfc3339_utc() {
        let json = serde_json::to_string(&Timestamp(
            SystemTime::UNIX_EPOCH + Duration::from_millis(1500),
        ))
        .unwrap();
        assert_eq!(json, r#""1970-01-01T00:00:01.500Z""#);
    }

    #[test]
    fn cancelling_a_queued_job_ends_it_and_the_worker_skips_it() {
        let store = MemoryStore::new(retention(LONG, 10, 1 << 20));
        let job = store.create(1);
        assert!(matches!(store.cancel(&job), Cancellation::Cancelled(_)));
        assert_eq!(job.status(), JobStatus::Cancelled);
        assert!(!job.start(), "a cancelled job must not start");
        // A late report of the worker does not overwrite the cancellation.
        store.finish(&job, result(10));
        assert_eq!(job.status(), JobStatus::Cancelled);
    }

    #[test]
    fn cancelling_a_running_job_sets_its_flag_and_waits_for_the_solver() {
        let store = MemoryStore::new(retention(LONG, 10, 1 << 20));
        let job = store.create(1);
        assert!(job.start());
        assert!(matches!(store.cancel(&job), Cancellation::Requested(_)));
        assert!(job.cancel_flag().load(Ordering::Relaxed));
        assert_eq!(job.status(), JobStatus::Running);
        store.finish(&job, Ending::Cancelled(None));
        assert!(matches!(
            store.cancel(&job),
            Cancellation::AlreadyFinished(_)
        ));
    }

    #[test]
    fn unknown_jobs_are_not_found() {
        let store = MemoryStore::new(retention(LONG, 10, 1 << 20));
        assert!(store.get(Uuid::new_v4()).is_none());
    }

    #[test]
    fn ids_are_v7_with_random_bits_and_tell_an_earlier_run() {
        let store = MemoryStore::new(retention(LONG, 10, 1 << 20));
        let a = store.create(1).id;
        let b = store.create(1).id;
        assert_eq!(a.get_version_num(), 7);
        // 74 random bits each: two ids of the same millisecond differ in
        // more than a counter's last bits.
        let (a_low, b_low) = (a.as_u128() & ((1 << 74) - 1), b.as_u128() & ((1 << 74) - 1));
        assert!((a_low ^ b_low).count_ones() > 8, "{a} {b}");
        // A v4 id, or one of the future, was never issued here.
        assert_eq!(store.absence(Uuid::new_v4()), Absence::NeverIssued);
        let future = Uuid::new_v7(uuid::Timestamp::from_unix(
            uuid::NoContext,
            4_102_444_800,
            0,
        ));
        assert_eq!(store.absence(future), Absence::NeverIssued);
        // An id of this run that is gone was forgotten.
        store.delete(&store.get(a).unwrap());
        assert!(matches!(store.absence(a), Absence::Forgotten { .. }));
        // A store started later (a restarted server) knows it came before.
        std::thread::sleep(Duration::from_millis(5));
        let restarted = MemoryStore::new(retention(LONG, 10, 1 << 20));
        assert!(matches!(
            restarted.absence(b),
            Absence::BeforeRestart { .. }
        ));
    }

    #[test]
    fn a_deleted_job_is_forgotten_and_its_solver_told_to_stop() {
        let store = MemoryStore::new(retention(LONG, 10, 1 << 20));
        let running = store.create(1);
        assert!(running.start());
        store.delete(&running);
        assert!(store.get(running.id).is_none());
        assert!(running.cancel_flag().load(Ordering::Relaxed));
        // The worker's late report changes nothing in the store.
        store.finish(&running, result(10));
        assert!(store.is_empty());
        let done = store.create(1);
        store.finish(&done, result(64));
        store.delete(&done);
        assert!(store.is_empty());
        assert_eq!(
            lock(&store.inner).finished_bytes,
            0,
            "its bytes are released"
        );
    }

    #[test]
    fn finished_jobs_expire_after_the_retention_time() {
        let store = MemoryStore::new(retention(Duration::from_millis(30), 10, 1 << 20));
        let done = store.create(1);
        store.finish(&done, result(10));
        let waiting = store.create(1);
        assert!(store.get(done.id).is_some());
        std::thread::sleep(Duration::from_millis(40));
        assert!(store.get(done.id).is_none(), "expired");
        assert!(
            store.get(waiting.id).is_some(),
            "unfinished jobs never expire"
        );
    }

    #[test]
    fn only_the_newest_finished_jobs_are_kept() {
        let store = MemoryStore::new(retention(LONG, 2, 1 << 20));
        let jobs: Vec<_> = (0..3).map(|_| store.create(1)).collect();
        for job in &jobs {
            store.finish(job, result(10));
        }
        assert!(store.get(jobs[0].id).is_none());
        assert!(store.get(jobs[1].id).is_some());
        assert!(store.get(jobs[2].id).is_some());
        assert_eq!(store.len(), 2);
    }

    #[test]
    fn results_beyond_the_byte_budget_are_forgotten_oldest_first() {
        let size = 1000;
        let big = size;
        let store = MemoryStore::new(retention(LONG, 100, size + size / 2));
        let first = store.create(1);
        store.finish(&first, result(big));
        let second = store.create(1);
        store.finish(&second, result(big));
        assert!(store.get(first.id).is_none());
        assert!(
            store.get(second.id).is_some(),
            "the newest job is kept even when over budget"
        );
    }

    #[test]
    fn discarded_jobs_vanish() {
        let store = MemoryStore::new(retention(LONG, 10, 1 << 20));
        let job = store.create(1);
        store.discard(job.id);
        assert!(store.is_empty());
    }
}
