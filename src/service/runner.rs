//! One job on a solver thread: run it under the server's time cap, write its
//! answer document there (off the async runtime), count it and log it.

use std::panic::{AssertUnwindSafe, catch_unwind};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use super::error::ApiError;
use super::metrics;
use crate::export::{self, Representation};
use crate::motion;
use crate::schema::{MotionResult, ProblemDetails, ReasonOut, ValidJob};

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

/// How a run ended: the one type for it, from the solver thread (with its
/// [`Answer`]) to the store (with the motion kept, [`crate::service::store::Kept`]).
#[derive(Clone, Debug)]
pub enum Ending<T> {
    Succeeded(T),
    /// The cancel flag was set; a run stopped mid-way keeps its best motion.
    Cancelled(Option<T>),
    Failed(ProblemDetails),
}

/// A run's ending as the solver thread has it.
pub type Outcome = Ending<Answer>;

/// A run's motion and the document it was asked for: its text when that is
/// not the result document (which is written from `result` as it is sent).
#[derive(Clone, Debug)]
pub struct Answer {
    pub representation: Representation,
    pub text: Option<String>,
    pub result: Arc<MotionResult>,
}

impl<T> Ending<T> {
    pub fn label(&self) -> &'static str {
        match self {
            Ending::Succeeded(_) => "succeeded",
            Ending::Cancelled(_) => "cancelled",
            Ending::Failed(_) => "failed",
        }
    }
}

/// Runs a job on the calling (solver) thread and writes its result as
/// `representation`.
///
/// `on_progress` hears every grid's setup and every iteration. The outcome is `Cancelled` when the
/// solver says it stopped for the cancel flag (a run that converged just
/// before the flag was set still succeeded).
pub fn run(
    job: &ValidJob,
    mode: Mode,
    representation: Representation,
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
    let solved = catch_unwind(AssertUnwindSafe(|| {
        let result = job.run(Some(cancel), Some(on_progress), Some(time_cap))?;
        let convergence = &result.convergence;
        let stopped_by_cancel = convergence.reason == ReasonOut::Cancelled;
        let iterations = convergence.iterations;
        let text = match representation {
            Representation::Json => None,
            other => Some(export::write_result(job, &result, other)?),
        };
        let answer = Answer {
            representation,
            text,
            result: Arc::new(result),
        };
        Ok::<_, ProblemDetails>((answer, stopped_by_cancel, iterations))
    }));
    let solve_time = started.elapsed();
    let (outcome, iterations) = match solved {
        Ok(Ok((answer, true, iterations))) => (Outcome::Cancelled(Some(answer)), Some(iterations)),
        Ok(Ok((answer, false, iterations))) => (Outcome::Succeeded(answer), Some(iterations)),
        // A motion that cannot be written as asked (a glTF whose numbers do
        // not fit single precision) is the job's own problem, a 4xx.
        Ok(Err(problem)) if problem.status < 500 => (Outcome::Failed(problem), None),
        Ok(Err(problem)) => {
            tracing::error!(detail = ?problem.detail, "a job failed");
            (
                Outcome::Failed(ApiError::Internal(problem.detail).problem()),
                None,
            )
        }
        Err(panic) => {
            let message = panic
                .downcast_ref::<&str>()
                .map(|s| (*s).to_owned())
                .or_else(|| panic.downcast_ref::<String>().cloned())
                .unwrap_or_default();
            tracing::error!(panic = ?message, "the solver panicked");
            (Outcome::Failed(ApiError::Internal(message).problem()), None)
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::schema::{Limits, parse_job};

    const JOB: &str = r#"{
        "body": {"points": [[0.6, 0, 0], [-0.6, 0, 0], [0, 0.25, 0], [0, 0, 0.9]]},
        "keys": [
            {"time": 0, "rotation": {"w": 1, "x": 0, "y": 0, "z": 0}, "translation": [0, 0, 0]},
            {"time": 1, "rotation": {"axis": [0, 0, 1], "angle": 2.5}, "translation": [1, 0, 0]},
            {"time": 2, "rotation": {"axis": [1, 0, 0], "angle": 2.0}, "translation": [2, 1, 0]}
        ],
        "samples": {"count": 5}
    }"#;

    fn job() -> ValidJob {
        parse_job(JOB.as_bytes(), &Limits::default()).expect("a valid job")
    }

    fn result_of(answer: &Answer) -> serde_json::Value {
        assert_eq!(answer.representation, Representation::Json);
        assert!(
            answer.text.is_none(),
            "the result document is written as it is sent"
        );
        serde_json::to_value(&*answer.result).expect("the result is JSON")
    }

    #[test]
    fn a_run_succeeds_with_its_serialized_result() {
        let cancel = AtomicBool::new(false);
        let mut heard = 0;
        let outcome = run(
            &job(),
            Mode::Sync,
            Representation::Json,
            &cancel,
            Duration::from_secs(30),
            &mut |_| heard += 1,
        );
        let Outcome::Succeeded(answer) = outcome else {
            panic!("{outcome:?}")
        };
        let result = result_of(&answer);
        assert_eq!(result["convergence"]["reason"], "tolerance");
        assert_eq!(result["samples"].as_array().map(Vec::len), Some(5));
        assert!(heard >= 1, "progress heard every iteration");
    }

    #[test]
    fn a_job_cancelled_before_it_starts_is_not_solved() {
        let cancel = AtomicBool::new(true);
        let mut heard = 0;
        let outcome = run(
            &job(),
            Mode::Async,
            Representation::Json,
            &cancel,
            Duration::from_secs(30),
            &mut |_| heard += 1,
        );
        assert!(matches!(outcome, Outcome::Cancelled(None)), "{outcome:?}");
        assert_eq!(heard, 0);
    }

    #[test]
    fn a_job_cancelled_mid_run_keeps_its_best_motion() {
        let cancel = AtomicBool::new(false);
        let outcome = run(
            &job(),
            Mode::Async,
            Representation::Json,
            &cancel,
            Duration::from_secs(30),
            &mut |_| cancel.store(true, Ordering::Relaxed),
        );
        let Outcome::Cancelled(Some(answer)) = outcome else {
            panic!("{outcome:?}")
        };
        assert_eq!(result_of(&answer)["convergence"]["reason"], "cancelled");
    }
}
