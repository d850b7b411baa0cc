//! One job on a solver thread: run it under the server's time cap, serialize
//! its result there (off the async runtime), count it and log it.

use std::panic::{AssertUnwindSafe, catch_unwind};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use serde_json::value::RawValue;

use super::error::ApiError;
use super::jobs::SerializedResult;
use super::metrics;
use crate::motion;
use crate::schema::{ProblemDetails, ValidJob};

/// Whether a job was asked for synchronously or asynchronously (a metric label).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Mode {
    Sync,
    Async,
}

impl Mode {
    pub fn label(self) -> &'static str {
        match self {
            Mode::Sync => "sync",
            Mode::Async => "async",
        }
    }
}

/// How one run ended.
#[derive(Debug)]
pub enum Outcome {
    Succeeded(Box<RawValue>),
    /// The cancel flag was set; a run stopped mid-way keeps its best motion.
    Cancelled(Option<Box<RawValue>>),
    Failed(ProblemDetails),
}

impl Outcome {
    pub fn label(&self) -> &'static str {
        match self {
            Outcome::Succeeded(_) => "succeeded",
            Outcome::Cancelled(_) => "cancelled",
            Outcome::Failed(_) => "failed",
        }
    }
}

/// Runs a job on the calling (solver) thread.
///
/// `on_progress` hears every iteration. The outcome is `Cancelled` when the
/// flag was set by the time the run returned, whatever stopped it: the
/// flag is what the caller asked for, and the result says why it stopped.
pub fn run(
    job: &ValidJob,
    mode: Mode,
    cancel: &AtomicBool,
    time_cap: Duration,
    on_progress: &mut dyn FnMut(&motion::Progress),
) -> Outcome {
    let nodes = job.nodes();
    if cancel.load(Ordering::Relaxed) {
        let outcome = Outcome::Cancelled(None);
        finished(mode, &outcome, nodes, None, Duration::ZERO);
        return outcome;
    }
    let started = Instant::now();
    let mut iterations = None;
    let solved = catch_unwind(AssertUnwindSafe(|| {
        let mut progress = |p: &motion::Progress| {
            iterations = Some(p.iteration);
            on_progress(p);
        };
        let result = job.run(Some(cancel), Some(&mut progress), Some(time_cap));
        serde_json::value::to_raw_value(&result)
    }));
    let solve_time = started.elapsed();
    let outcome = match solved {
        Ok(Ok(raw)) if cancel.load(Ordering::Relaxed) => Outcome::Cancelled(Some(raw)),
        Ok(Ok(raw)) => Outcome::Succeeded(raw),
        Ok(Err(error)) => {
            tracing::error!(%error, "a result did not serialize");
            Outcome::Failed(ApiError::Internal(error.to_string()).problem())
        }
        Err(panic) => {
            let message = panic
                .downcast_ref::<&str>()
                .map(|s| (*s).to_owned())
                .or_else(|| panic.downcast_ref::<String>().cloned())
                .unwrap_or_default();
            tracing::error!(panic = %message, "the solver panicked");
            Outcome::Failed(ApiError::Internal(message).problem())
        }
    };
    finished(mode, &outcome, nodes, iterations, solve_time);
    outcome
}

fn finished(
    mode: Mode,
    outcome: &Outcome,
    nodes: usize,
    iterations: Option<usize>,
    solve_time: Duration,
) {
    metrics::job_finished(mode.label(), outcome.label(), solve_time);
    tracing::info!(
        mode = mode.label(),
        outcome = outcome.label(),
        nodes,
        iterations,
        solve_ms = solve_time.as_secs_f64() * 1e3,
        "job finished"
    );
}

impl From<Box<RawValue>> for SerializedResult {
    fn from(raw: Box<RawValue>) -> Self {
        SerializedResult::new(raw)
    }
}
