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
//! - `velocity` and `acceleration` are those of the body frame's origin;
//!   `angular_velocity` and `angular_acceleration` are in the fixed (world)
//!   frame; all in the job's units of length and time.
//!
//! - `null` for an optional member is the member left out (only
//!   `solver.time_limit_ms: null` means something of its own, no limit).
//!
//! A job is read in two passes: its shape (`shape`: unknown members, wrong
//! types, missing members, all at once), then the typed parse and the
//! validation (`validate`), which collects every finding too, and the
//! warnings a result reports for what it changed (a rounded quaternion
//! normalized).
//!
//! A whole run is [`solve_job`]: [`parse_job`] and [`ValidJob::run`] are its
//! two halves, for callers that need to report progress or cancel in
//! between. What a solved job is drawn as (glTF, SVG) is
//! [`crate::export`]'s business, not the wire format's.

mod job;
mod result;
mod shape;
mod stream;
mod validate;

use std::sync::atomic::AtomicBool;
use std::time::Duration;

use serde::{Deserialize, Serialize};

use crate::motion;

pub use job::{
    BodySpec, DEFAULT_GLTF_TOLERANCE, DEFAULT_MAX_ITERATIONS, DEFAULT_SAMPLE_COUNT,
    DEFAULT_STEPS_PER_INTERVAL, DEFAULT_TIME_LIMIT_MS, DEFAULT_TOLERANCE, DiscretizationSpec,
    EnergySpec, FitSpec, GltfInterpolation, GltfSpec, GltfTime, Job, KeySpec, KeyStreamSpec,
    LossSpec, OutputFormat, OutputSpec, RotationSpec, SamplesSpec, SolverSpec, StreamFormat,
};
pub use result::{
    AnswerShape, ConvergenceOut, DiscretizationOut, EnergyOut, EstimatedErrorOut, FitOut,
    HistoryOut, JSON_CHUNK_BYTES, JsonChunks, KeyOut, LossOut, MotionResult, NodeOut,
    QuaternionOut, ReasonOut, SampleOut,
};
pub use validate::{MAX_ITERATIONS_LIMIT, ROTATION_TOLERANCE};

/// A field of a job and what is said about it: why it is refused (in a
/// problem's `errors`), or what was changed in it (in a result's `warnings`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FieldError {
    /// RFC 6901 JSON pointer into the job, e.g. `/keys/2/rotation`; `""` is
    /// the whole document.
    pub pointer: String,
    /// The reason, in plain words. It quotes at most the first 100
    /// characters of any value or key of the job.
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

    /// Status 422: a JSON document that is not a valid job. The errors are
    /// listed in the order of their pointers, each once.
    pub fn invalid_job(mut errors: Vec<FieldError>) -> ProblemDetails {
        errors.sort_by(|a, b| validate::compare_pointers(&a.pointer, &b.pointer));
        errors.dedup();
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
    /// What validation changed in the job (a rounded quaternion normalized,
    /// say), reported in the result's `warnings`.
    warnings: Vec<FieldError>,
    /// Where each of the problem's keys came from (the job's keys and its
    /// stream's lines, merged by time), for the pointers of later refusals.
    origins: Vec<validate::Origin>,
}

/// Parses and validates a job document. Malformed JSON gives a 400 problem,
/// a well-formed but invalid job a 422 problem listing every offending field.
///
/// Every unknown member, wrong type and missing member is reported at once
/// (a first pass over the document's shape). When those are only unknown
/// members, the rest of the job is still validated and its findings are
/// added; a wrong type or missing member stops there.
pub fn parse_job(body: &[u8], limits: &Limits) -> Result<ValidJob, ProblemDetails> {
    let (job, unknown) = read(body)?;
    match validate::validate(job, limits) {
        Ok(job) if unknown.is_empty() => Ok(job),
        Ok(_) => Err(ProblemDetails::invalid_job(unknown)),
        Err(mut errors) => {
            errors.extend(unknown);
            Err(ProblemDetails::invalid_job(errors))
        }
    }
}

/// The job document with `text` as its `key_stream.text` (the CLI's
/// `--key-stream FILE`): the stream's `format` defaults to `"tum"` and its
/// `weight` to `weight`. A job that is not a JSON object is returned as it
/// is, for [`parse_job`] to refuse; one with a text of its own, or without
/// a weight either way, is refused here, at the member's pointer.
pub fn with_key_stream(
    body: &[u8],
    text: String,
    weight: Option<f64>,
) -> Result<Vec<u8>, ProblemDetails> {
    let Ok(serde_json::Value::Object(mut job)) = serde_json::from_slice(body) else {
        return Ok(body.to_vec());
    };
    let refuse = |pointer: &str, message: &str| {
        ProblemDetails::invalid_job(vec![FieldError {
            pointer: pointer.into(),
            message: message.into(),
        }])
    };
    let stream = job
        .entry("key_stream")
        .or_insert_with(|| serde_json::Value::Object(Default::default()));
    if stream.is_null() {
        *stream = serde_json::Value::Object(Default::default());
    }
    let Some(stream) = stream.as_object_mut() else {
        return Err(refuse(
            "/key_stream",
            "expected a key stream object {format, text, weight} for --key-stream's lines",
        ));
    };
    if stream.get("text").is_some_and(|t| !t.is_null()) {
        return Err(refuse(
            "/key_stream/text",
            "the job has a stream text of its own and --key-stream gives another: give one",
        ));
    }
    stream
        .entry("format")
        .or_insert_with(|| serde_json::Value::from("tum"));
    match (stream.get("weight").filter(|w| !w.is_null()), weight) {
        (Some(_), Some(_)) => {
            return Err(refuse(
                "/key_stream/weight",
                "the job has a stream weight of its own and --stream-weight gives another: give one",
            ));
        }
        (None, Some(weight)) => {
            // A non-finite weight has no JSON number: null, then refused
            // by the validation at its pointer.
            stream.insert("weight".into(), serde_json::Value::from(weight));
        }
        (Some(_), None) => {}
        (None, None) => {
            return Err(refuse(
                "/key_stream/weight",
                "the stream's keys need a weight: give --stream-weight RHO or key_stream.weight",
            ));
        }
    }
    stream.insert("text".into(), serde_json::Value::String(text));
    serde_json::to_vec(&job)
        .map_err(|error| ProblemDetails::internal(format!("could not write the job: {error}")))
}

/// Parses a job document without validating it.
pub fn read_job(body: &[u8]) -> Result<Job, ProblemDetails> {
    match read(body)? {
        (job, unknown) if unknown.is_empty() => Ok(job),
        (_, unknown) => Err(ProblemDetails::invalid_job(unknown)),
    }
}

/// The typed job with its unknown members left out, and those members; a
/// problem when the body is not JSON or its shape is wrong otherwise.
fn read(body: &[u8]) -> Result<(Job, Vec<FieldError>), ProblemDetails> {
    let mut deserializer = serde_json::Deserializer::from_slice(body);
    let mut document: serde_json::Value = serde_path_to_error::deserialize(&mut deserializer)
        .map_err(|error| deserialize_problem(error.inner(), json_pointer(error.path()), body))?;
    deserializer
        .end()
        .map_err(|error| ProblemDetails::malformed_json(error.to_string()))?;
    let shape::Findings { unknown, malformed } = shape::check(&mut document);
    if !malformed.is_empty() {
        return Err(ProblemDetails::invalid_job([malformed, unknown].concat()));
    }
    let job = if unknown.is_empty() {
        // From the bytes again: a member given twice is refused there, where
        // the parsed document would only keep the last. The document goes
        // first, so that the two are never in memory together.
        drop(document);
        typed_job(&mut serde_json::Deserializer::from_slice(body), body)
    } else {
        typed_job(document, body)
    }?;
    Ok((job, unknown))
}

/// The typed parse of a document whose shape was checked: only a member
/// given twice (or a disagreement between the shape and the types, a bug)
/// is left for it to find.
fn typed_job<'de, D>(deserializer: D, body: &[u8]) -> Result<Job, ProblemDetails>
where
    D: serde::Deserializer<'de, Error = serde_json::Error>,
{
    serde_path_to_error::deserialize::<_, job::Object<Job>>(deserializer)
        .map(|job| job.0)
        .map_err(|error| deserialize_problem(error.inner(), json_pointer(error.path()), body))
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
            message: shape::quoted(&plain_words(error)),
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
                pointer.push_str(&shape::escape(key));
            }
            Segment::Unknown => {}
        }
    }
    pointer
}

impl ValidJob {
    /// The number of grid nodes the job will use.
    pub fn nodes(&self) -> usize {
        self.problem.max_grid_nodes()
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

    /// What the job's result document will hold, for a bound on its size
    /// before any work is done.
    pub fn answer_shape(&self) -> AnswerShape {
        AnswerShape {
            samples: self.sample_times.len(),
            feature_paths: if self.output.feature_paths {
                self.problem.body.feature_points().len()
            } else {
                0
            },
            nodes: if self.output.nodes { self.nodes() } else { 0 },
            keys: self.problem.keys.len(),
            iterations: self.max_iterations,
            warnings: self.warnings.len(),
            sample_clearance: if self.output.sample_clearance {
                self.sample_times.len()
            } else {
                0
            },
        }
    }

    /// What validation changed in the job, or found questionable, each at
    /// its pointer (the result's `warnings`).
    pub fn warnings(&self) -> &[FieldError] {
        &self.warnings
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

    /// Which times a glTF answer keeps (`output.gltf.time`, else relative).
    pub fn gltf_time(&self) -> GltfTime {
        self.output
            .gltf
            .as_ref()
            .map_or_else(GltfTime::default, |g| g.time)
    }

    /// How a glTF answer's samplers interpolate (`output.gltf.interpolation`,
    /// else linear).
    pub fn gltf_interpolation(&self) -> GltfInterpolation {
        self.output
            .gltf
            .as_ref()
            .map_or_else(GltfInterpolation::default, |g| g.interpolation)
    }

    /// How far a CUBICSPLINE glTF answer may stray from the motion
    /// (`output.gltf.tolerance`, else [`DEFAULT_GLTF_TOLERANCE`]); validated
    /// positive and finite.
    pub fn gltf_tolerance(&self) -> f64 {
        self.output
            .gltf
            .as_ref()
            .and_then(|g| g.tolerance)
            .unwrap_or(DEFAULT_GLTF_TOLERANCE)
    }

    /// Solves the job. `time_cap` caps the job's own time limit; `cancel` is
    /// looked at inside every phase of the run; `progress` hears every
    /// grid's setup and every iteration. A run
    /// that stops early still gives its best motion; an error is only a job
    /// whose numbers overflow double precision once combined, or whose
    /// barycenter system does not factor in double precision (422).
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
                        let (pointer, message) =
                            validate::problem_error(e, &self.problem, &self.origins);
                        FieldError { pointer, message }
                    })
                    .collect(),
            )
        })?;
        let mut warnings = self.warnings.clone();
        if let motion::Discretization::Accuracy(target) = self.problem.discretization {
            let nodes = solution.grid.len();
            let unmet = match solution.estimated_error {
                // (NaN counts as not met.)
                Some(error)
                    if !matches!(
                        error.objective.partial_cmp(&target),
                        Some(std::cmp::Ordering::Less | std::cmp::Ordering::Equal)
                    ) =>
                {
                    Some(format!(
                        "not met: the estimated relative error of the objective is {:e} on the \
                         finest grid the node cap allows ({nodes} nodes); raise max_nodes or ask \
                         for less",
                        error.objective
                    ))
                }
                // A grid whose run ended at the cap is answered as it stands
                // (`motion::refinement`): nothing estimates its error.
                None if solution.convergence.reason == motion::Reason::MaxIterations => {
                    Some(format!(
                        "not met: the run on the grid of {nodes} nodes ended at \
                         /solver/max_iterations before converging, so its error is not \
                         estimated; raise max_iterations"
                    ))
                }
                _ => None,
            };
            if let Some(message) = unmet {
                warnings.push(FieldError {
                    pointer: "/discretization/accuracy".into(),
                    message,
                });
            }
        }
        MotionResult::new(&solution, &self.sample_times, &self.output, &warnings)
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

/// A job document in, the validated job and its result out, for callers
/// that want one or more documents of the same run (see
/// [`crate::export::solve_document`]).
/// Logs the job's size and the run's outcome; every Newton iteration at
/// debug level.
pub fn solve_job(body: &[u8], limits: &Limits) -> Result<(ValidJob, MotionResult), ProblemDetails> {
    let job = parse_job(body, limits).inspect_err(|problem| {
        tracing::info!(
            status = problem.status,
            errors = problem.errors.len(),
            detail = ?problem.detail,
            "job refused"
        );
    })?;
    // The result document lists these too; a glTF or a picture cannot.
    for warning in &job.warnings {
        tracing::warn!(pointer = %warning.pointer, "{}", warning.message);
    }
    tracing::info!(
        nodes = job.nodes(),
        samples = job.sample_count(),
        keys = job.problem().keys.len(),
        "solving a job"
    );
    let mut log_progress = |p: &motion::Progress| {
        tracing::debug!(
            phase = ?p.phase,
            grid_nodes = p.nodes,
            iteration = p.iteration,
            objective = p.objective,
            gradient_norm = p.gradient_norm,
            "progress"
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
