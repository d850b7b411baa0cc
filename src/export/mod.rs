//! What draws a solved job: the documents a job can be answered with besides
//! the result document itself. A solved job (the [`ValidJob`] and the
//! [`MotionResult`] its run gave) is answered as one of its
//! [`Representation`]s by [`write_result`]: the result document, a glTF 2.0
//! animation ([`gltf::document`]) or a picture ([`plot::svg`]).
//!
//! The wire format (the job and result documents, their validation) is
//! [`crate::schema`]'s; this module only reads it. Arrows:
//! `service -> export -> schema -> motion`.

pub mod gltf;
pub mod plot;
pub mod web;

use crate::schema::{
    FieldError, Limits, MotionResult, OutputFormat, ProblemDetails, ValidJob, solve_job,
};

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

/// An upper bound on the length in bytes of the document `representation`
/// of `job`'s answer, known before any work is done.
pub fn answer_bytes(job: &ValidJob, representation: Representation) -> usize {
    let samples = job.sample_count();
    let points = job.problem().body.feature_points().len();
    match representation {
        Representation::Json => job.answer_shape().max_json_bytes(),
        Representation::Gltf => gltf::max_bytes(points, samples, job.gltf_interpolation()),
        Representation::Svg => plot::max_bytes(job),
    }
}

/// Refuses (422, with a pointer at what makes it large) a job whose answer
/// as `representation` could exceed `cap` bytes; else its bound.
pub fn check_answer_size(
    job: &ValidJob,
    representation: Representation,
    cap: usize,
) -> Result<usize, ProblemDetails> {
    let bound = answer_bytes(job, representation);
    if bound <= cap {
        return Ok(bound);
    }
    let shape = job.answer_shape();
    let samples = job.sample_count();
    let points = job.problem().body.feature_points().len();
    let (pointer, what) = match representation {
        Representation::Json if shape.feature_paths > 0 => (
            "/output/feature_paths",
            format!(
                "{samples} samples of {} feature paths{}",
                shape.feature_paths,
                if shape.nodes > 0 {
                    format!(" and {} nodes", shape.nodes)
                } else {
                    String::new()
                }
            ),
        ),
        Representation::Json if shape.nodes > samples => {
            ("/output/nodes", format!("{} nodes", shape.nodes))
        }
        Representation::Json => ("/samples", format!("{samples} samples")),
        Representation::Gltf | Representation::Svg if points > samples => {
            ("/body", format!("a body of {points} feature points"))
        }
        Representation::Gltf | Representation::Svg => (
            "/samples",
            format!("{samples} samples of a body of {points} feature points"),
        ),
    };
    Err(ProblemDetails::invalid_job(vec![FieldError {
        pointer: pointer.into(),
        message: format!(
            "the answer ({}, {what}) could take up to {bound} bytes, more than this server's \
             limit of {cap} bytes (--max-answer-bytes): ask for fewer samples, fewer feature \
             points or fewer optional parts",
            representation.media_type()
        ),
    }]))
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

/// A job document in, the answer document out, in the format the job asks
/// for (`output.format`): the CLI's path from bytes to bytes. Logs as
/// [`solve_job`] does.
pub fn solve_document(body: &[u8], limits: &Limits) -> Result<String, ProblemDetails> {
    let (job, result) = solve_job(body, limits)?;
    write_result(&job, &result, job.output_format().into())
}
