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

use crate::schema::{Limits, MotionResult, OutputFormat, ProblemDetails, ValidJob, solve_job};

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

/// A job document in, the answer document out, in the format the job asks
/// for (`output.format`): the CLI's path from bytes to bytes. Logs as
/// [`solve_job`] does.
pub fn solve_document(body: &[u8], limits: &Limits) -> Result<String, ProblemDetails> {
    let (job, result) = solve_job(body, limits)?;
    write_result(&job, &result, job.output_format().into())
}
