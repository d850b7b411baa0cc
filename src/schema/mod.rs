//! The wire format shared by the CLI and the HTTP service: the JSON job and
//! result (see README), validation with JSON pointers, and conversion into
//! [`crate::motion`] types and back.
//!
//! Conventions, written once here and in `api/openapi.yaml`:
//! - The job picks one unit of length and one of time and uses them
//!   throughout; angles are radians.
//! - A pose maps a body point `x0` (body coordinates) to `R x0 + translation`
//!   (world coordinates): `translation` is where the body frame's origin goes,
//!   which is the barycenter only when the body's barycenter is at its origin.
//! - Quaternions are `{"w", "x", "y", "z"}` with named fields, `w` the scalar
//!   part, rotating body coordinates into world coordinates. Matrices are
//!   row-major arrays of rows.
//! - `velocity` is the velocity of the body frame's origin; `angular_velocity`
//!   is in the fixed (world) frame; both in the job's units of length and time.
//!
//! The one entry point for a whole run is [`solve_document`]; [`parse_job`]
//! and [`ValidJob::run`] are its two halves, for callers that need to report
//! progress or cancel in between.
//!
//! A solved job (the [`ValidJob`] and the [`MotionResult`] its run gave) is
//! answered as one of its [`Representation`]s by [`write_result`]: the
//! result document, a glTF 2.0 animation ([`gltf::document`]) or a picture
//! ([`plot::svg`]). [`solve_job`] runs a job document and keeps both halves, for
//! callers that want more than one answer from one run.

pub mod gltf;
mod job;
pub mod plot;
mod result;
mod validate;

use std::sync::atomic::AtomicBool;
use std::time::Duration;

use serde::{Deserialize, Serialize};

use crate::motion;

pub use job::{
    BodySpec, DEFAULT_MAX_ITERATIONS, DEFAULT_SAMPLE_COUNT, DEFAULT_STEPS_PER_INTERVAL,
    DEFAULT_TIME_LIMIT_MS, DEFAULT_TOLERANCE, DiscretizationSpec, EnergySpec, Job, KeySpec,
    OutputFormat, OutputSpec, RotationSpec, SamplesSpec, SolverSpec,
};
pub use result::{
    ConvergenceOut, DiscretizationOut, EnergyOut, HistoryOut, KeyOut, MotionResult, NodeOut,
    QuaternionOut, ReasonOut, SampleOut,
};
pub use validate::{MAX_ITERATIONS_LIMIT, ROTATION_TOLERANCE};

/// One offending field of a job.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FieldError {
    /// RFC 6901 JSON pointer into the job, e.g. `/keys/2/rotation`; `""` is
    /// the whole document.
    pub pointer: String,
    /// The reason, in plain words.
    pub message: String,
}

/// An RFC 9457 problem document: the one error format of the CLI and the service.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ProblemDetails {
    /// A URI naming the kind of problem, one of [`problem_type`].
    #[serde(rename = "type")]
    pub kind: String,
    pub title: String,
    /// The HTTP status this problem maps to.
    pub status: u16,
    pub detail: String,
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub errors: Vec<FieldError>,
}

/// The `type` URIs of the problems this module produces.
pub mod problem_type {
    /// The body is not JSON (status 400).
    pub const MALFORMED_JSON: &str = "urn:motion-design:problem:malformed-json";
    /// The body is JSON but not a valid job (status 422); `errors` lists why.
    pub const INVALID_JOB: &str = "urn:motion-design:problem:invalid-job";
    /// A fault of ours, not of the job (status 500).
    pub const INTERNAL: &str = "urn:motion-design:problem:internal";
}

impl ProblemDetails {
    /// Status 400: the body is not a JSON document.
    pub fn malformed_json(detail: impl Into<String>) -> ProblemDetails {
        ProblemDetails {
            kind: problem_type::MALFORMED_JSON.into(),
            title: "Malformed JSON".into(),
            status: 400,
            detail: detail.into(),
            errors: Vec::new(),
        }
    }

    /// Status 422: a JSON document that is not a valid job.
    pub fn invalid_job(errors: Vec<FieldError>) -> ProblemDetails {
        let detail = match errors.as_slice() {
            [one] => format!("{}: {}", display_pointer(&one.pointer), one.message),
            many => format!("the job has {} problems, listed in errors", many.len()),
        };
        ProblemDetails {
            kind: problem_type::INVALID_JOB.into(),
            title: "Invalid job".into(),
            status: 422,
            detail,
            errors,
        }
    }

    /// Status 500: something went wrong that the job did not cause.
    pub fn internal(detail: impl Into<String>) -> ProblemDetails {
        ProblemDetails {
            kind: problem_type::INTERNAL.into(),
            title: "Internal error".into(),
            status: 500,
            detail: detail.into(),
            errors: Vec::new(),
        }
    }

    /// The document as one line of JSON.
    pub fn to_json(&self) -> String {
        // Plain strings and numbers: serializing cannot fail.
        serde_json::to_string(self)
            .unwrap_or_else(|_| String::from(r#"{"title":"Internal error"}"#))
    }
}

fn display_pointer(pointer: &str) -> &str {
    if pointer.is_empty() {
        "(document)"
    } else {
        pointer
    }
}

/// Server- or CLI-side limits applied while validating a job.
#[derive(Clone, Debug, PartialEq)]
pub struct Limits {
    /// The most grid nodes a job may use (its discretization is refused above).
    pub max_nodes: usize,
    /// The most sample times a job may ask for.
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
    problem: motion::Problem,
    sample_times: Vec<f64>,
    tolerance: f64,
    max_iterations: usize,
    time_limit: Option<Duration>,
    output: OutputSpec,
}

/// Parses and validates a job document. Malformed JSON gives a 400 problem,
/// a well-formed but invalid job a 422 problem listing every offending field.
///
/// Type errors (a string where a number goes, a missing or unknown field)
/// stop the parse, so only the first is reported; every check after parsing
/// reports all of its findings at once.
pub fn parse_job(body: &[u8], limits: &Limits) -> Result<ValidJob, ProblemDetails> {
    let job = read_job(body)?;
    validate::validate(job, limits).map_err(ProblemDetails::invalid_job)
}

/// Parses a job document without validating it.
pub fn read_job(body: &[u8]) -> Result<Job, ProblemDetails> {
    let mut deserializer = serde_json::Deserializer::from_slice(body);
    let job: job::Object<Job> =
        serde_path_to_error::deserialize(&mut deserializer).map_err(|error| {
            let pointer = json_pointer(error.path());
            deserialize_problem(error.inner(), pointer, body)
        })?;
    deserializer
        .end()
        .map_err(|error| ProblemDetails::malformed_json(error.to_string()))?;
    Ok(job.0)
}

/// A syntax error is a 400; a type error in well-formed JSON (even one
/// serde_json calls syntax) a 422 at `pointer`.
fn deserialize_problem(error: &serde_json::Error, pointer: String, body: &[u8]) -> ProblemDetails {
    use serde_json::error::Category;
    // JSON itself puts no bound on numbers; one beyond f64 is a bad value at
    // its pointer, not bad syntax.
    let out_of_range = error.to_string().starts_with("number out of range");
    // serde_json reports some wrong shapes as bad syntax: an array longer
    // than a fixed-length one as trailing characters, a number where a name
    // (`output.format`) goes as "expected value". In well-formed JSON they
    // are bad values at their pointer too.
    let well_formed = std::str::from_utf8(body).is_ok()
        && serde_json::from_slice::<serde::de::IgnoredAny>(body).is_ok();
    match error.classify() {
        Category::Syntax if well_formed && !out_of_range => {
            let message = error.to_string();
            let message = if message.starts_with("trailing characters") {
                "more elements than this array's fixed length".into()
            } else if message.starts_with("expected value") {
                "expected a string".into()
            } else {
                plain_words(error)
            };
            ProblemDetails::invalid_job(vec![FieldError { pointer, message }])
        }
        Category::Syntax if out_of_range => ProblemDetails::invalid_job(vec![FieldError {
            pointer,
            message: "number out of range: its magnitude is beyond 1.7e308".into(),
        }]),
        Category::Data => ProblemDetails::invalid_job(vec![FieldError {
            pointer,
            message: plain_words(error),
        }]),
        Category::Io | Category::Syntax | Category::Eof => {
            ProblemDetails::malformed_json(error.to_string())
        }
    }
}

/// serde's message without the position (the pointer says where) and with
/// the Rust type names it mentions in the job's words.
fn plain_words(error: &serde_json::Error) -> String {
    let message = error.to_string();
    let position = format!(" at line {} column {}", error.line(), error.column());
    let message = message.strip_suffix(&position).unwrap_or(&message);
    let mut message = message.to_string();
    for (rust, json) in [
        ("expected f64", "expected a number"),
        ("expected u64", "expected a non-negative integer"),
        ("expected a boolean", "expected true or false"),
    ] {
        if let Some(rest) = message.strip_suffix(rust) {
            message = format!("{rest}{json}");
            break;
        }
    }
    message
}

/// The RFC 6901 pointer of a serde path (`~` and `/` in keys escaped).
fn json_pointer(path: &serde_path_to_error::Path) -> String {
    use serde_path_to_error::Segment;
    let mut pointer = String::new();
    for segment in path.iter() {
        match segment {
            Segment::Seq { index } => {
                pointer.push('/');
                pointer.push_str(&index.to_string());
            }
            Segment::Map { key } | Segment::Enum { variant: key } => {
                pointer.push('/');
                pointer.push_str(&key.replace('~', "~0").replace('/', "~1"));
            }
            Segment::Unknown => {}
        }
    }
    pointer
}

impl ValidJob {
    /// The number of grid nodes the job will use.
    pub fn nodes(&self) -> usize {
        motion::Grid::count_nodes(&self.problem)
    }

    /// The job's own time limit (`solver.time_limit_ms`; `None` when null).
    pub fn time_limit(&self) -> Option<Duration> {
        self.time_limit
    }

    /// The number of samples the result will have.
    pub fn sample_count(&self) -> usize {
        self.sample_times.len()
    }

    /// The times at which the result reports the motion, in the job's order.
    pub fn sample_times(&self) -> &[f64] {
        &self.sample_times
    }

    /// The well-posed problem the job describes.
    pub fn problem(&self) -> &motion::Problem {
        &self.problem
    }

    /// The document the job asks to be answered with (`output.format`).
    pub fn output_format(&self) -> OutputFormat {
        self.output.format
    }

    /// The feature point whose path a picture draws (`output.plot_point`,
    /// else 0); validated to be one of the body's feature points.
    pub fn plot_point(&self) -> usize {
        self.output
            .plot_point
            .and_then(|i| usize::try_from(i).ok())
            .unwrap_or(0)
    }

    /// Solves the job. `time_cap` caps the job's own time limit; `cancel` is
    /// checked at every iteration; `progress` hears every iteration. A run
    /// that stops early still gives its best motion; an error is only a job
    /// whose numbers overflow double precision once combined (422).
    pub fn run(
        &self,
        cancel: Option<&AtomicBool>,
        progress: Option<&mut dyn FnMut(&motion::Progress)>,
        time_cap: Option<Duration>,
    ) -> Result<MotionResult, ProblemDetails> {
        let time_limit = match (self.time_limit, time_cap) {
            (Some(own), Some(cap)) => Some(own.min(cap)),
            (own, cap) => own.or(cap),
        };
        let mut control = motion::Control {
            tolerance: self.tolerance,
            max_iterations: self.max_iterations,
            time_limit,
            cancel,
            // Shortens the callback's trait-object lifetime to the control's.
            progress: match progress {
                Some(p) => Some(p),
                None => None,
            },
        };
        let solution = motion::solve(&self.problem, &mut control).map_err(|errors| {
            ProblemDetails::invalid_job(
                errors
                    .iter()
                    .map(|e| {
                        let (pointer, message) = validate::problem_error(e, &self.problem.energy);
                        FieldError { pointer, message }
                    })
                    .collect(),
            )
        })?;
        Ok(MotionResult::new(
            &solution,
            &self.sample_times,
            &self.output,
        ))
    }
}

impl MotionResult {
    /// The document as one line of JSON.
    pub fn to_json(&self) -> Result<String, ProblemDetails> {
        serde_json::to_string(self).map_err(|error| {
            ProblemDetails::internal(format!("could not write the result: {error}"))
        })
    }
}

/// A job document in, the answer document out, in the format the job asks
/// for (`output.format`): the one path from bytes to bytes that the CLI and
/// the service share. Logs as [`solve_job`] does.
pub fn solve_document(body: &[u8], limits: &Limits) -> Result<String, ProblemDetails> {
    let (job, result) = solve_job(body, limits)?;
    write_result(&job, &result, job.output_format().into())
}

/// A document a solved job can be answered with: the job's own
/// `output.format` (the result document or its glTF animation), or a
/// picture of the motion. A server picks one from `Accept`; the CLI from
/// `output.format` (and `--plot` for the picture).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Representation {
    /// The result document ([`MotionResult`]), `application/json`.
    Json,
    /// A glTF 2.0 animation of the samples ([`gltf::document`]), `model/gltf+json`.
    Gltf,
    /// An SVG picture of the motion ([`plot::svg`]), `image/svg+xml`.
    Svg,
}

impl Representation {
    /// The media type of the document.
    pub fn media_type(self) -> &'static str {
        match self {
            Representation::Json => "application/json",
            Representation::Gltf => gltf::MEDIA_TYPE,
            Representation::Svg => plot::MEDIA_TYPE,
        }
    }
}

impl From<OutputFormat> for Representation {
    fn from(format: OutputFormat) -> Self {
        match format {
            OutputFormat::Json => Representation::Json,
            OutputFormat::Gltf => Representation::Gltf,
        }
    }
}

/// A solved job as the document `representation` names.
pub fn write_result(
    job: &ValidJob,
    result: &MotionResult,
    representation: Representation,
) -> Result<String, ProblemDetails> {
    match representation {
        Representation::Json => result.to_json(),
        Representation::Gltf => gltf::document(job, result)?.to_json(),
        Representation::Svg => plot::svg(job, result),
    }
}

/// A job document in, the validated job and its result out, for callers
/// that want more than one document of the same run (the CLI's `--plot`).
/// Logs the job's size and the run's outcome; every Newton iteration at
/// debug level.
pub fn solve_job(body: &[u8], limits: &Limits) -> Result<(ValidJob, MotionResult), ProblemDetails> {
    let job = parse_job(body, limits).inspect_err(|problem| {
        tracing::info!(
            status = problem.status,
            errors = problem.errors.len(),
            detail = %problem.detail,
            "job refused"
        );
    })?;
    tracing::info!(
        nodes = job.nodes(),
        samples = job.sample_count(),
        keys = job.problem().keys.len(),
        "solving a job"
    );
    let mut log_progress = |p: &motion::Progress| {
        tracing::debug!(
            iteration = p.iteration,
            objective = p.objective,
            gradient_norm = p.gradient_norm,
            "newton iteration"
        );
    };
    let result = job.run(None, Some(&mut log_progress), None)?;
    let c = &result.convergence;
    tracing::info!(
        reason = ?c.reason,
        iterations = c.iterations,
        gradient_norm = c.gradient_norm,
        solve_ms = c.solve_ms,
        "solved"
    );
    Ok((job, result))
}
