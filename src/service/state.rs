//! The one state every handler shares.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use metrics_exporter_prometheus::PrometheusHandle;

use super::auth::Tokens;
use super::budget::{MemoryBudget, Reservation};
use super::config::Config;
use super::error::ApiError;
use super::metrics;
use super::pool::SolverPool;
use super::store::{JobStore, MemoryStore, RedisStore, Retention, Runtime};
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
    jobs: JobStore,
    budget: Arc<MemoryBudget>,
    metrics: PrometheusHandle,
    draining: AtomicBool,
    api_tokens: Tokens,
    metrics_tokens: Tokens,
}

impl AppState {
    /// Builds the state and starts the solver threads.
    pub fn new(config: Config) -> std::io::Result<AppState> {
        let pool = SolverPool::start(config.worker_count(), config.queue_capacity)?;
        let retention = Retention {
            max_age: config.job_retention,
            max_count: config.max_finished_jobs,
            max_bytes: config.max_retained_bytes,
        };
        let runtime = Runtime {
            pool: pool.clone(),
            time_cap: config.max_time_limit,
            retry_after_secs: config.retry_after_secs,
        };
        let api_tokens = Tokens::load(&config.api_token)?;
        let metrics_tokens = Tokens::load(&config.metrics_token)?;
        let budget = MemoryBudget::new(config.memory_limit());
        let jobs = match &config.redis_url {
            None => JobStore::Memory(Arc::new(MemoryStore::with_runtime(retention, runtime))),
            Some(url) => JobStore::Redis(Arc::new(
                RedisStore::new(url, &config, retention, runtime, Arc::clone(&budget))
                    .map_err(std::io::Error::other)?,
            )),
        };
        Ok(AppState {
            inner: Arc::new(Inner {
                budget,
                limits: config.limits(),
                config,
                pool,
                jobs,
                metrics: metrics::recorder(),
                draining: AtomicBool::new(false),
                api_tokens,
                metrics_tokens,
            }),
        })
    }

    /// The bearer tokens of `/v1` (none: open).
    pub fn api_tokens(&self) -> &Tokens {
        &self.inner.api_tokens
    }

    /// The bearer tokens of `/metrics` (none: open).
    pub fn metrics_tokens(&self) -> &Tokens {
        &self.inner.metrics_tokens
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

    /// The job store; solver tasks hold their own handle to it, never the
    /// whole state (and with it the pool that holds them).
    pub fn jobs(&self) -> &JobStore {
        &self.inner.jobs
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
