//! The solver pool: a fixed set of OS threads taking tasks from one bounded
//! queue, so CPU-bound solving never runs on the async runtime's threads.
//!
//! Admission is decided at once (mini-redis style: a bound, not a wait): a
//! task is taken while fewer than `workers + queue_capacity` tasks are
//! queued or running, and refused otherwise. The pool knows nothing of
//! motions: a task is a closure that gets its own cancel flag, which lets the
//! pool be tested with closures that only sleep.

use std::collections::{HashMap, VecDeque};
use std::panic::{AssertUnwindSafe, catch_unwind};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Condvar, Mutex};
use std::thread::JoinHandle;

use tokio::sync::watch;

use super::error::ApiError;
use super::{lock, metrics};

/// The work of one task. It is always called, even when its cancel flag was
/// set while it waited, so that it can report its own cancellation.
pub type Work = Box<dyn FnOnce(&AtomicBool) + Send + 'static>;

/// Why a task was not taken.
#[derive(Clone, Copy, Debug, PartialEq, Eq, thiserror::Error)]
pub enum Refusal {
    #[error("the solver queue is full")]
    QueueFull,
    #[error("the solver pool no longer accepts work")]
    Closed,
}

impl Refusal {
    /// The 503 a client gets for it, counted by reason.
    pub fn into_error(self, retry_after_secs: u64) -> ApiError {
        match self {
            Refusal::QueueFull => {
                metrics::job_rejected("queue_full");
                ApiError::Overloaded { retry_after_secs }
            }
            Refusal::Closed => {
                metrics::job_rejected("shutting_down");
                ApiError::ShuttingDown { retry_after_secs }
            }
        }
    }
}

/// A handle to the pool; clones share it.
#[derive(Clone)]
pub struct SolverPool {
    shared: Arc<Shared>,
}

struct Shared {
    state: Mutex<State>,
    work_ready: Condvar,
    /// Queued plus running tasks; `wait_idle` waits for zero.
    outstanding: watch::Sender<usize>,
    workers: usize,
    queue_capacity: usize,
    threads: Mutex<Vec<JoinHandle<()>>>,
}

struct Task {
    id: u64,
    cancel: Arc<AtomicBool>,
    work: Work,
}

#[derive(Default)]
struct State {
    queue: VecDeque<Task>,
    /// Cancel flags of the running tasks, so that a shutdown can stop them.
    running: HashMap<u64, Arc<AtomicBool>>,
    next_id: u64,
    closed: bool,
    /// Workers exit once the queue is empty.
    stopping: bool,
}

impl SolverPool {
    /// Starts `workers` solver threads (at least one).
    pub fn start(workers: usize, queue_capacity: usize) -> std::io::Result<SolverPool> {
        let workers = workers.max(1);
        let (outstanding, _) = watch::channel(0);
        let pool = SolverPool {
            shared: Arc::new(Shared {
                state: Mutex::new(State::default()),
                work_ready: Condvar::new(),
                outstanding,
                workers,
                queue_capacity,
                threads: Mutex::new(Vec::with_capacity(workers)),
            }),
        };
        for index in 0..workers {
            let shared = Arc::clone(&pool.shared);
            let thread = std::thread::Builder::new()
                .name(format!("solver-{index}"))
                .spawn(move || {
                    yield_to_http();
                    shared.work_loop()
                })?;
            lock(&pool.shared.threads).push(thread);
        }
        metrics::pool_sized(workers, queue_capacity);
        Ok(pool)
    }

    /// Queues a task, or refuses it at once.
    pub fn try_submit(&self, cancel: Arc<AtomicBool>, work: Work) -> Result<(), Refusal> {
        let shared = &self.shared;
        let mut state = lock(&shared.state);
        if state.closed {
            return Err(Refusal::Closed);
        }
        if state.queue.len() + state.running.len() >= shared.workers + shared.queue_capacity {
            return Err(Refusal::QueueFull);
        }
        let id = state.next_id;
        state.next_id += 1;
        state.queue.push_back(Task { id, cancel, work });
        shared.outstanding.send_modify(|n| *n += 1);
        shared.publish(&state);
        drop(state);
        shared.work_ready.notify_one();
        Ok(())
    }

    /// Refuses new tasks from now on; queued and running ones go on.
    pub fn close(&self) {
        lock(&self.shared.state).closed = true;
    }

    /// Sets the cancel flag of every queued and running task; returns how many.
    pub fn cancel_all(&self) -> usize {
        let state = lock(&self.shared.state);
        let flags = state
            .queue
            .iter()
            .map(|t| &t.cancel)
            .chain(state.running.values());
        let mut count = 0;
        for flag in flags {
            flag.store(true, Ordering::Relaxed);
            count += 1;
        }
        count
    }

    /// Waits until no task is queued or running.
    pub async fn wait_idle(&self) {
        let mut outstanding = self.shared.outstanding.subscribe();
        // The sender lives as long as `self`, so this cannot fail.
        let _ = outstanding.wait_for(|n| *n == 0).await;
    }

    /// Waits until a worker is free (fewer tasks queued or running than
    /// workers): a shared store claims a job only then.
    pub async fn wait_for_idle_worker(&self) {
        let mut outstanding = self.shared.outstanding.subscribe();
        let workers = self.shared.workers;
        let _ = outstanding.wait_for(|n| *n < workers).await;
    }

    /// Closes the pool, lets the workers finish the queue, and joins them.
    pub async fn shut_down(&self) {
        {
            let mut state = lock(&self.shared.state);
            state.closed = true;
            state.stopping = true;
        }
        self.shared.work_ready.notify_all();
        let threads = std::mem::take(&mut *lock(&self.shared.threads));
        let joined = tokio::task::spawn_blocking(move || {
            for thread in threads {
                // A worker only panics through a bug in the pool itself (task
                // panics are caught); it has been logged by the panic hook.
                let _ = thread.join();
            }
        });
        let _ = joined.await;
    }

    /// Tasks waiting for a worker.
    pub fn queued(&self) -> usize {
        lock(&self.shared.state).queue.len()
    }

    /// Tasks being worked on.
    pub fn running(&self) -> usize {
        lock(&self.shared.state).running.len()
    }

    pub fn workers(&self) -> usize {
        self.shared.workers
    }

    /// Whether a task submitted now would be taken (it may not be, a moment
    /// later): lets a server refuse at once, before it validates the job.
    pub fn has_room(&self) -> bool {
        let state = lock(&self.shared.state);
        state.queue.len() + state.running.len() < self.shared.workers + self.shared.queue_capacity
    }

    pub fn queue_capacity(&self) -> usize {
        self.shared.queue_capacity
    }
}

/// The niceness of the solver threads, the lowest priority: answers (a
/// refusal under overload above all) never wait for a solver's time slice,
/// and the solvers still have every cycle the HTTP runtime leaves. With wrk
/// at concurrency 256 on 2 cores and one busy solver (30-s runs), refusals
/// went from 22k/s with p99 about 100 ms to 28.7k/s with p99 22 ms (at
/// niceness 10: 27k/s, p99 60-190 ms); small jobs from 2 450/s to 2 650/s.
const SOLVER_NICENESS: libc::c_int = 19;

/// Lowers the calling thread's priority to [`SOLVER_NICENESS`] (on Linux,
/// `setpriority` with `who = 0` applies to the calling thread alone).
/// Raising one's niceness needs no privilege; a failure only costs latency.
fn yield_to_http() {
    #[cfg(target_os = "linux")]
    {
        // SAFETY: setpriority takes plain integers and touches no memory of ours.
        let status = unsafe { libc::setpriority(libc::PRIO_PROCESS, 0, SOLVER_NICENESS) };
        if status != 0 {
            tracing::warn!(
                error = %std::io::Error::last_os_error(),
                "could not lower the solver thread's priority"
            );
        }
    }
}

impl Shared {
    fn work_loop(&self) {
        loop {
            let task = {
                let mut state = lock(&self.state);
                loop {
                    if let Some(task) = state.queue.pop_front() {
                        state.running.insert(task.id, Arc::clone(&task.cancel));
                        self.publish(&state);
                        break task;
                    }
                    if state.stopping {
                        return;
                    }
                    state = self
                        .work_ready
                        .wait(state)
                        .unwrap_or_else(|poisoned| poisoned.into_inner());
                }
            };
            let Task { id, cancel, work } = task;
            // The work reports its own failures; this only keeps a worker
            // alive (and the counts right) should a task panic anyway.
            if catch_unwind(AssertUnwindSafe(|| work(&cancel))).is_err() {
                tracing::error!("a solver task panicked");
            }
            let mut state = lock(&self.state);
            state.running.remove(&id);
            self.publish(&state);
            drop(state);
            self.outstanding.send_modify(|n| *n = n.saturating_sub(1));
        }
    }

    fn publish(&self, state: &State) {
        metrics::pool_load(state.queue.len(), state.running.len());
    }
}

#[cfg(test)]
mod tests {
    use std::sync::mpsc;
    use std::time::{Duration, Instant};

    use super::*;

    /// A task that waits until it is released or cancelled, and says which.
    fn gated(release: &Arc<AtomicBool>, done: &mpsc::Sender<&'static str>) -> Work {
        let release = Arc::clone(release);
        let done = done.clone();
        Box::new(move |cancel: &AtomicBool| {
            let start = Instant::now();
            while !release.load(Ordering::Relaxed) && start.elapsed() < Duration::from_secs(10) {
                if cancel.load(Ordering::Relaxed) {
                    let _ = done.send("cancelled");
                    return;
                }
                std::thread::sleep(Duration::from_millis(1));
            }
            let _ = done.send("finished");
        })
    }

    fn flag() -> Arc<AtomicBool> {
        Arc::new(AtomicBool::new(false))
    }

    async fn eventually(mut condition: impl FnMut() -> bool) {
        let start = Instant::now();
        while !condition() {
            assert!(
                start.elapsed() < Duration::from_secs(5),
                "condition never held"
            );
            tokio::time::sleep(Duration::from_millis(2)).await;
        }
    }

    #[tokio::test]
    async fn admits_workers_plus_capacity_then_refuses_at_once() {
        let pool = SolverPool::start(1, 2).unwrap();
        let release = flag();
        let (done, finished) = mpsc::channel();
        for _ in 0..3 {
            pool.try_submit(flag(), gated(&release, &done)).unwrap();
        }
        let refused_at = Instant::now();
        assert_eq!(
            pool.try_submit(flag(), gated(&release, &done)),
            Err(Refusal::QueueFull)
        );
        assert!(refused_at.elapsed() < Duration::from_millis(50));
        eventually(|| pool.running() == 1).await;
        assert_eq!(pool.queued(), 2);

        release.store(true, Ordering::Relaxed);
        pool.wait_idle().await;
        let outcomes: Vec<_> = finished.try_iter().collect();
        assert_eq!(outcomes, ["finished"; 3]);
        // Room again once the queue has drained.
        pool.try_submit(flag(), gated(&release, &done)).unwrap();
        pool.wait_idle().await;
        pool.shut_down().await;
    }

    #[tokio::test]
    async fn zero_capacity_still_feeds_idle_workers() {
        let pool = SolverPool::start(2, 0).unwrap();
        let release = flag();
        let (done, _finished) = mpsc::channel();
        pool.try_submit(flag(), gated(&release, &done)).unwrap();
        pool.try_submit(flag(), gated(&release, &done)).unwrap();
        assert_eq!(
            pool.try_submit(flag(), gated(&release, &done)),
            Err(Refusal::QueueFull)
        );
        release.store(true, Ordering::Relaxed);
        pool.shut_down().await;
    }

    #[tokio::test]
    async fn runs_tasks_on_solver_threads_in_parallel() {
        let pool = SolverPool::start(2, 0).unwrap();
        let (names, named) = mpsc::channel();
        let barrier = Arc::new(std::sync::Barrier::new(2));
        for _ in 0..2 {
            let names = names.clone();
            let barrier = Arc::clone(&barrier);
            pool.try_submit(
                flag(),
                Box::new(move |_: &AtomicBool| {
                    // Both must be running at once to pass the barrier.
                    barrier.wait();
                    let _ = names.send(std::thread::current().name().map(str::to_owned));
                }),
            )
            .unwrap();
        }
        pool.wait_idle().await;
        let mut names: Vec<_> = named.try_iter().flatten().collect();
        names.sort();
        assert_eq!(names, ["solver-0", "solver-1"]);
        pool.shut_down().await;
    }

    #[cfg(target_os = "linux")]
    #[tokio::test]
    async fn solver_threads_run_below_the_http_threads_priority() {
        let pool = SolverPool::start(1, 0).unwrap();
        let (sender, received) = mpsc::channel();
        pool.try_submit(
            flag(),
            Box::new(move |_: &AtomicBool| {
                // SAFETY: getpriority takes plain integers.
                let _ = sender.send(unsafe { libc::getpriority(libc::PRIO_PROCESS, 0) });
            }),
        )
        .unwrap();
        pool.wait_idle().await;
        // SAFETY: as above; this is the test's own thread.
        let own = unsafe { libc::getpriority(libc::PRIO_PROCESS, 0) };
        let solver = received.try_recv().unwrap();
        // (A process already nicer than that keeps its niceness.)
        assert!(
            solver >= SOLVER_NICENESS.max(own),
            "solver niceness {solver}, this thread's {own}"
        );
        pool.shut_down().await;
    }

    #[tokio::test]
    async fn a_closed_pool_refuses_but_finishes_its_queue() {
        let pool = SolverPool::start(1, 4).unwrap();
        let release = flag();
        let (done, finished) = mpsc::channel();
        pool.try_submit(flag(), gated(&release, &done)).unwrap();
        pool.try_submit(flag(), gated(&release, &done)).unwrap();
        pool.close();
        assert_eq!(
            pool.try_submit(flag(), gated(&release, &done)),
            Err(Refusal::Closed)
        );
        release.store(true, Ordering::Relaxed);
        pool.shut_down().await;
        assert_eq!(finished.try_iter().count(), 2);
    }

    #[tokio::test]
    async fn cancel_all_reaches_queued_and_running_tasks() {
        let pool = SolverPool::start(1, 4).unwrap();
        let never = flag();
        let (done, finished) = mpsc::channel();
        let flags: Vec<_> = (0..3).map(|_| flag()).collect();
        for f in &flags {
            pool.try_submit(Arc::clone(f), gated(&never, &done))
                .unwrap();
        }
        eventually(|| pool.running() == 1).await;
        assert_eq!(pool.cancel_all(), 3);
        pool.wait_idle().await;
        assert!(flags.iter().all(|f| f.load(Ordering::Relaxed)));
        assert_eq!(finished.try_iter().collect::<Vec<_>>(), ["cancelled"; 3]);
        pool.shut_down().await;
    }

    #[tokio::test]
    async fn a_panicking_task_leaves_the_worker_alive() {
        let pool = SolverPool::start(1, 1).unwrap();
        pool.try_submit(flag(), Box::new(|_: &AtomicBool| panic!("solver bug")))
            .unwrap();
        let (done, finished) = mpsc::channel();
        let release = Arc::new(AtomicBool::new(true));
        pool.try_submit(flag(), gated(&release, &done)).unwrap();
        pool.wait_idle().await;
        assert_eq!(finished.try_iter().collect::<Vec<_>>(), ["finished"]);
        pool.shut_down().await;
    }
}
