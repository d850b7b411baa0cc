//! The one state every handler shares.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use metrics_exporter_prometheus::PrometheusHandle;

use super::budget::{MemoryBudget, Reservation};
use super::config::Config;
use super::error::ApiError;
use super::jobs::{JobStore, Retention};
use super::metrics;
use super::pool::SolverPool;
use crate::schema::Limits;

/// Cheap to clone: everything lives behind one `Arc`.
#[derive(Clone)]
pub struct AppState {
    inner: Arc<Inner>,
}

struct Inner {
    config: Config,
    limits: Limits,
    pool: SolverPool,
    jobs: Arc<JobStore>,
    budget: Arc<MemoryBudget>,
    metrics: PrometheusHandle,
    draining: AtomicBool,
}

impl AppState {
    /// Builds the state and starts the solver threads.
    pub fn new(config: Config) -> std::io::Result<AppState> {
        let pool = SolverPool::start(config.worker_count(), config.queue_capacity)?;
        let jobs = Arc::new(JobStore::new(Retention {
            max_age: config.job_retention,
            max_count: config.max_finished_jobs,
            max_bytes: config.max_retained_bytes,
        }));
        let budget = MemoryBudget::new(config.memory_limit());
        Ok(AppState {
            inner: Arc::new(Inner {
                budget,
                limits: config.limits(),
                config,
                pool,
                jobs,
                metrics: metrics::recorder(),
                draining: AtomicBool::new(false),
            }),
        })
    }

    pub fn config(&self) -> &Config {
        &self.inner.config
    }

    pub fn limits(&self) -> &Limits {
        &self.inner.limits
    }

    pub fn pool(&self) -> &SolverPool {
        &self.inner.pool
    }

    pub fn jobs(&self) -> &JobStore {
        &self.inner.jobs
    }

    /// The store on its own, for solver tasks: they must not keep the whole
    /// state (and with it the pool that holds them) alive.
    pub fn jobs_handle(&self) -> Arc<JobStore> {
        Arc::clone(&self.inner.jobs)
    }

    /// The memory budget every job, answer and kept result reserves from.
    pub fn budget(&self) -> &Arc<MemoryBudget> {
        &self.inner.budget
    }

    pub fn metrics(&self) -> &PrometheusHandle {
        &self.inner.metrics
    }

    /// True once shutdown has begun: readyz answers 503, new jobs get 503.
    pub fn is_draining(&self) -> bool {
        self.inner.draining.load(Ordering::Relaxed)
    }

    /// Stops taking new jobs; queued and running ones go on.
    pub fn begin_drain(&self) {
        self.inner.draining.store(true, Ordering::Relaxed);
        self.inner.pool.close();
    }

    /// The 503 for a job that arrives while draining.
    pub(crate) fn shutting_down(&self) -> ApiError {
        ApiError::ShuttingDown {
            retry_after_secs: self.inner.config.retry_after_secs,
        }
    }

    /// Reserves `bytes` of the memory budget, or the 503 (`memory-budget`,
    /// with `Retry-After`) for a job that does not fit now.
    pub(crate) fn reserve(&self, bytes: usize) -> Result<Reservation, ApiError> {
        self.inner.budget.try_reserve(bytes).ok_or_else(|| {
            metrics::job_rejected("memory_budget");
            ApiError::OutOfMemory {
                needed: bytes,
                budget: self.inner.budget.limit(),
                retry_after_secs: self.inner.config.retry_after_secs,
            }
        })
    }

    pub(crate) fn overloaded(&self) -> ApiError {
        ApiError::Overloaded {
            retry_after_secs: self.inner.config.retry_after_secs,
        }
    }
}
