//! The wire format shared by the CLI and the HTTP service: the JSON job and
//! result (see README), validation with JSON pointers, and conversion into
//! [`crate::motion`] types and back.
//!
//! Conventions, written once here and in `api/openapi.yaml`:
//! - A pose maps a body point `x0` to `R x0 + translation`.
//! - Quaternions are `{"w", "x", "y", "z"}` with named fields.
//! - `velocity` is the velocity of the body frame's origin; `angular_velocity`
//!   is in the fixed (world) frame; both in the job's units of length and time.

use std::sync::atomic::AtomicBool;
use std::time::Duration;

use serde::{Deserialize, Serialize};

use crate::motion;

/// One offending field of a job.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FieldError {
    /// RFC 6901 JSON pointer into the job, e.g. `/keys/2/rotation`.
    pub pointer: String,
    pub message: String,
}

/// An RFC 9457 problem document: the one error format of the CLI and the service.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ProblemDetails {
    #[serde(rename = "type")]
    pub kind: String,
    pub title: String,
    pub status: u16,
    pub detail: String,
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub errors: Vec<FieldError>,
}

/// Server- or CLI-side limits applied while validating a job.
#[derive(Clone, Debug, PartialEq)]
pub struct Limits {
    pub max_nodes: usize,
    pub max_samples: usize,
}

impl Default for Limits {
    fn default() -> Self {
        Limits {
            max_nodes: motion::DEFAULT_MAX_NODES,
            max_samples: 100_000,
        }
    }
}

/// A job that passed validation, ready to solve.
#[derive(Clone, Debug)]
pub struct ValidJob {
    // filled in by the schema work
}

/// The result document (typed: never serialized through `serde_json::Value`).
#[derive(Clone, Debug, Serialize)]
pub struct MotionResult {
    // filled in by the schema work
}

/// Parses and validates a job document. Malformed JSON gives a 400 problem,
/// a well-formed but invalid job a 422 problem listing every offending field.
pub fn parse_job(body: &[u8], limits: &Limits) -> Result<ValidJob, ProblemDetails> {
    let _ = (body, limits);
    todo!()
}

impl ValidJob {
    /// The number of grid nodes the job will use.
    pub fn nodes(&self) -> usize {
        todo!()
    }

    /// The job's own time limit (`solver.time_limit_ms`).
    pub fn time_limit(&self) -> Option<Duration> {
        todo!()
    }

    /// Solves the job. `time_cap` caps the job's own time limit; `cancel` is
    /// checked at every iteration; `progress` hears every iteration.
    pub fn run(
        &self,
        cancel: Option<&AtomicBool>,
        progress: Option<&mut dyn FnMut(&motion::Progress)>,
        time_cap: Option<Duration>,
    ) -> MotionResult {
        let _ = (cancel, progress, time_cap);
        todo!()
    }
}
