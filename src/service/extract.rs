//! Extractors whose rejections are the service's own problem documents.

use axum::body::Bytes;
use axum::extract::{FromRequest, FromRequestParts, Request};
use axum::http::request::Parts;
use axum::http::{HeaderMap, StatusCode, header};

use super::error::ApiError;
use super::state::AppState;
use crate::schema::{ValidJob, parse_job};

/// Bodies above this size are parsed on a blocking thread: validating
/// megabytes of JSON takes milliseconds the runtime should not lose.
const PARSE_INLINE_MAX: usize = 64 * 1024;

/// Refuses new work with 503 once the server is draining, before the body is read.
pub struct Admission;

impl FromRequestParts<AppState> for Admission {
    type Rejection = ApiError;

    async fn from_request_parts(_: &mut Parts, state: &AppState) -> Result<Self, ApiError> {
        if state.is_draining() {
            super::metrics::job_rejected("shutting_down");
            return Err(state.shutting_down());
        }
        Ok(Admission)
    }
}

/// A job document: `application/json`, within the body limit, and valid by
/// the schema (the same `parse_job` as `motion-design solve`).
pub struct JobDocument(pub ValidJob);

impl FromRequest<AppState> for JobDocument {
    type Rejection = ApiError;

    async fn from_request(request: Request, state: &AppState) -> Result<Self, ApiError> {
        if let Err(found) = json_content_type(request.headers()) {
            return Err(ApiError::UnsupportedMediaType { found });
        }
        let body = Bytes::from_request(request, state)
            .await
            .map_err(|rejection| {
                if rejection.status() == StatusCode::PAYLOAD_TOO_LARGE {
                    ApiError::BodyTooLarge {
                        limit: state.config().max_body_bytes,
                    }
                } else {
                    ApiError::UnreadableBody(rejection.body_text())
                }
            })?;
        let job = if body.len() <= PARSE_INLINE_MAX {
            parse_job(&body, state.limits())
        } else {
            let limits = state.limits().clone();
            tokio::task::spawn_blocking(move || parse_job(&body, &limits))
                .await
                .map_err(|error| ApiError::Internal(format!("job validation failed: {error}")))?
        };
        Ok(JobDocument(job?))
    }
}

/// `Ok` for `application/json` or any `application/*+json`, parameters
/// allowed; otherwise the content type found, if any.
fn json_content_type(headers: &HeaderMap) -> Result<(), Option<String>> {
    let Some(value) = headers.get(header::CONTENT_TYPE) else {
        return Err(None);
    };
    let text = value
        .to_str()
        .map_err(|_| Some(String::from_utf8_lossy(value.as_bytes()).into_owned()))?;
    let essence = text
        .split(';')
        .next()
        .unwrap_or_default()
        .trim()
        .to_ascii_lowercase();
    let is_json = essence == "application/json"
        || essence
            .strip_prefix("application/")
            .is_some_and(|subtype| subtype.ends_with("+json"));
    if is_json {
        Ok(())
    } else {
        Err(Some(text.to_owned()))
    }
}

#[cfg(test)]
mod tests {
    use axum::http::HeaderValue;

    use super::*;

    fn with_type(value: &str) -> HeaderMap {
        let mut headers = HeaderMap::new();
        headers.insert(header::CONTENT_TYPE, HeaderValue::from_str(value).unwrap());
        headers
    }

    #[test]
    fn json_and_json_suffixes_are_accepted() {
        assert!(json_content_type(&with_type("application/json")).is_ok());
        assert!(json_content_type(&with_type("Application/JSON; charset=utf-8")).is_ok());
        assert!(json_content_type(&with_type("application/vnd.motion+json")).is_ok());
    }

    #[test]
    fn other_or_missing_types_are_refused() {
        assert_eq!(json_content_type(&HeaderMap::new()), Err(None));
        assert_eq!(
            json_content_type(&with_type("text/plain")),
            Err(Some("text/plain".to_owned()))
        );
        assert!(json_content_type(&with_type("application/jsonx")).is_err());
        assert!(json_content_type(&with_type("text/json+xml")).is_err());
    }
}
