//! Answers on the wire: what a job's answer may cost before it is solved
//! (its size against `--max-answer-bytes`, its memory against the budget),
//! and the response bodies that write result documents as they are sent.
//!
//! A result document is never held as text: its body serializes a chunk of
//! [`crate::schema::JSON_CHUNK_BYTES`] at a time whenever hyper asks for the next one, so
//! a 60-MB answer costs the server its motion (a third of the text) and one
//! chunk, and a slow reader holds no solver thread. A body also holds the
//! memory reservation of what it writes until it is done with it.

use std::collections::VecDeque;
use std::pin::Pin;
use std::sync::Arc;
use std::task::{Context, Poll};

use axum::body::{Body, Bytes};
use axum::http::{HeaderValue, StatusCode, header};
use axum::response::{IntoResponse, Response};
use http_body::{Frame, SizeHint};

use super::budget::{self, Reservation};
use super::error::ApiError;
use super::runner::Answer;
use super::state::AppState;
use super::store::JobView;
use crate::export::{self, Representation};
use crate::schema::{JsonChunks, MotionResult, ValidJob};

/// Bytes a validated job holds in memory: its body's feature points, its
/// keys and its sample times (a raw body is dropped once parsed).
pub fn job_bytes(job: &ValidJob) -> usize {
    use std::mem::{size_of, size_of_val};
    let problem = job.problem();
    size_of::<ValidJob>()
        + size_of_val(problem.body.feature_points())
        + size_of_val(problem.keys.as_slice())
        + size_of_val(job.sample_times())
}

/// Bytes a result holds in memory: its samples, nodes, paths and history.
pub fn result_bytes(result: &MotionResult) -> usize {
    use std::mem::{size_of, size_of_val};
    size_of::<MotionResult>()
        + size_of_val(result.samples.as_slice())
        + size_of_val(result.keys.as_slice())
        + result.nodes.as_deref().map_or(0, size_of_val)
        + result.feature_paths.as_ref().map_or(0, |paths| {
            paths.iter().map(|path| size_of_val(path.as_slice())).sum()
        })
        + size_of_val(result.convergence.history.as_slice())
        + result.sample_clearance.as_deref().map_or(0, size_of_val)
}

/// What a finished run keeps of its memory reservation: the job (to draw
/// it), its motion and the answer's text.
pub fn kept_bytes(job: &ValidJob, answer: &Answer) -> usize {
    job_bytes(job) + result_bytes(&answer.result) + answer.text.as_ref().map_or(0, String::len)
}

/// Admits `job` to be answered as `representation`: refused (422) when its
/// answer could exceed `--max-answer-bytes`, and (503) when its input, its
/// solve and its answer would not fit the memory budget now. The
/// reservation lasts until its answer is written, or forgotten.
pub fn admit(
    state: &AppState,
    job: &ValidJob,
    representation: Representation,
) -> Result<Reservation, ApiError> {
    let answer = export::check_answer_size(job, representation, state.config().max_answer_bytes)?;
    let solve = budget::solve_bytes(job);
    state.reserve(job_bytes(job).saturating_add(solve).saturating_add(answer))
}

/// Reserves `bytes` for drawing `representation` of a kept job, after the
/// same size check as a new job.
pub fn admit_drawing(
    state: &AppState,
    job: &ValidJob,
    representation: Representation,
) -> Result<Reservation, ApiError> {
    state.reserve(export::check_answer_size(
        job,
        representation,
        state.config().max_answer_bytes,
    )?)
}

/// A response body: text pieces and result documents in order, each
/// document written a chunk at a time; it holds `held` (a memory
/// reservation, a connection's busy mark) until it is dropped.
struct Pieces<T> {
    pieces: VecDeque<Piece>,
    _held: T,
}

enum Piece {
    Text(Bytes),
    Json(JsonChunks),
}

impl<T: Unpin> http_body::Body for Pieces<T> {
    type Data = Bytes;
    type Error = axum::Error;

    fn poll_frame(
        self: Pin<&mut Self>,
        _: &mut Context<'_>,
    ) -> Poll<Option<Result<Frame<Bytes>, axum::Error>>> {
        let pieces = &mut self.get_mut().pieces;
        loop {
            let chunk = match pieces.front_mut() {
                None => return Poll::Ready(None),
                Some(Piece::Text(text)) => Some(Ok(std::mem::take(text))),
                Some(Piece::Json(chunks)) => chunks.next().map(|chunk| chunk.map(Bytes::from)),
            };
            match chunk {
                Some(Ok(bytes)) if !bytes.is_empty() => {
                    if matches!(pieces.front(), Some(Piece::Text(_))) {
                        pieces.pop_front();
                    }
                    return Poll::Ready(Some(Ok(Frame::data(bytes))));
                }
                Some(Err(error)) => {
                    pieces.clear();
                    return Poll::Ready(Some(Err(axum::Error::new(error))));
                }
                _ => {
                    pieces.pop_front();
                }
            }
        }
    }

    fn is_end_stream(&self) -> bool {
        self.pieces.is_empty()
    }

    fn size_hint(&self) -> SizeHint {
        // Exact when nothing is left to serialize, else unknown (chunked).
        let mut total = 0u64;
        for piece in &self.pieces {
            match piece {
                Piece::Text(text) => total += text.len() as u64,
                Piece::Json(_) => return SizeHint::new(),
            }
        }
        SizeHint::with_exact(total)
    }
}

fn body<T: Send + Unpin + 'static>(pieces: Vec<Piece>, held: T) -> Body {
    Body::new(Pieces {
        pieces: pieces.into(),
        _held: held,
    })
}

/// The answer document as a response: `text` when it was written already
/// (glTF, SVG), else the result document streamed from `result`.
pub fn answer_response<T: Send + Unpin + 'static>(
    representation: Representation,
    text: Option<Bytes>,
    result: Arc<MotionResult>,
    held: T,
) -> Response {
    let piece = match text {
        Some(text) => Piece::Text(text),
        None => Piece::Json(JsonChunks::new(result)),
    };
    (
        StatusCode::OK,
        [(
            header::CONTENT_TYPE,
            HeaderValue::from_static(representation.media_type()),
        )],
        body(vec![piece], held),
    )
        .into_response()
}

/// A job document as a response: the view's members, then its `result`
/// (streamed when it is the result document), holding the finished run
/// until it is sent.
pub fn job_response(status: StatusCode, view: JobView) -> Response {
    let finished = view.result.clone();
    let members = match serde_json::to_vec(&view) {
        Ok(members) => members,
        Err(error) => {
            return ApiError::Internal(format!("cannot write a job: {error}")).into_response();
        }
    };
    let pieces = match &finished {
        None => vec![Piece::Text(Bytes::from(members))],
        Some(finished) => {
            let solved = finished.solved();
            // `{...}` without its closing brace, then `,"result":`.
            let mut head = members;
            head.pop();
            head.extend_from_slice(b",\"result\":");
            let result = match &solved.text {
                Some(text) => Piece::Text(text.clone()),
                None => Piece::Json(JsonChunks::new(Arc::clone(&solved.result))),
            };
            vec![
                Piece::Text(Bytes::from(head)),
                result,
                Piece::Text(Bytes::from_static(b"}")),
            ]
        }
    };
    (
        status,
        [(
            header::CONTENT_TYPE,
            HeaderValue::from_static("application/json"),
        )],
        body(pieces, finished),
    )
        .into_response()
}
