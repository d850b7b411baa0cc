//! Extractors whose rejections are the service's own problem documents.

use axum::body::Bytes;
use axum::extract::{FromRequest, FromRequestParts, Request};
use axum::http::request::Parts;
use axum::http::{HeaderMap, StatusCode, header};

use headers_accept::Accept;
use mediatype::MediaType;

use super::error::ApiError;
use super::state::AppState;
use super::store::JobStore;
use crate::export::Representation;
use crate::schema::{ValidJob, parse_job};

/// Bodies above this size are parsed on a blocking thread: validating
/// megabytes of JSON takes milliseconds the runtime should not lose.
const PARSE_INLINE_MAX: usize = 64 * 1024;

/// Memory a job body takes while it is read and parsed, per byte of body:
/// the bytes themselves, the first pass's JSON tree (a number of a few
/// characters becomes a tree node of 32 bytes and more) and the typed job.
const PARSE_BYTES_PER_BODY_BYTE: usize = 16;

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
/// the schema (the same `parse_job` as `motion-design solve`). When the
/// solver pool is full the job is refused (503) as soon as its body is read,
/// without validating it: under overload refusals must stay cheap. The body
/// comes along as sent, for a shared store to keep.
pub struct JobDocument(pub ValidJob, pub Bytes);

impl FromRequest<AppState> for JobDocument {
    type Rejection = ApiError;

    async fn from_request(request: Request, state: &AppState) -> Result<Self, ApiError> {
        let is_async = request.uri().path().starts_with("/v1/jobs");
        if let Err(found) = json_content_type(request.headers()) {
            return Err(ApiError::UnsupportedMediaType { found });
        }
        // Reading and parsing the body takes memory of its own: its bytes,
        // and while parsing a multiple of them, counted in the budget until
        // the job is parsed (the job then reserves what it holds itself).
        let max_body = state.config().max_body_bytes;
        let declared = request
            .headers()
            .get(header::CONTENT_LENGTH)
            .and_then(|value| value.to_str().ok()?.parse::<usize>().ok());
        let reading = declared.unwrap_or(max_body).min(max_body);
        let parsing = reading.saturating_mul(PARSE_BYTES_PER_BODY_BYTE);
        let _reading = state.reserve(parsing)?;
        // The deadline is polled only if the body is not all there at once:
        // a small job arriving with its head costs no timer.
        let limit = state.config().body_read_timeout;
        let body = tokio::time::timeout(limit, Bytes::from_request(request, state))
            .await
            .map_err(|_| ApiError::BodyTimedOut { limit })?
            .map_err(|rejection| {
                if rejection.status() == StatusCode::PAYLOAD_TOO_LARGE {
                    ApiError::BodyTooLarge {
                        limit: state.config().max_body_bytes,
                    }
                } else {
                    ApiError::UnreadableBody(rejection.body_text())
                }
            })?;
        // The embedded store and the synchronous route queue on this
        // process's pool; a shared store has its own bound, across replicas.
        let pool_bound = !is_async || matches!(state.jobs(), JobStore::Memory(_));
        if pool_bound && !state.pool().has_room() {
            super::metrics::job_rejected("queue_full");
            return Err(state.overloaded());
        }
        let job = if body.len() <= PARSE_INLINE_MAX {
            parse_job(&body, state.limits())
        } else {
            let limits = state.limits().clone();
            let body = body.clone();
            tokio::task::spawn_blocking(move || parse_job(&body, &limits))
                .await
                .map_err(|error| ApiError::Internal(format!("job validation failed: {error}")))?
        };
        Ok(JobDocument(job?, body))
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

/// The request's `Accept` header, for content negotiation (RFC 9110,
/// 12.5.1): absent, it accepts anything.
pub struct Accepted(Option<(String, Result<Accept, ()>)>);

impl<S: Send + Sync> FromRequestParts<S> for Accepted {
    type Rejection = ApiError;

    async fn from_request_parts(parts: &mut Parts, _: &S) -> Result<Self, ApiError> {
        let values: Vec<_> = parts.headers.get_all(header::ACCEPT).iter().collect();
        if values.is_empty() {
            return Ok(Accepted(None));
        }
        let text = values
            .iter()
            .map(|value| String::from_utf8_lossy(value.as_bytes()))
            .collect::<Vec<_>>()
            .join(", ");
        let parsed = text.parse::<Accept>().map_err(|_| ());
        Ok(Accepted(Some((text, parsed))))
    }
}

impl Accepted {
    /// The document to answer with: the client's most preferred of
    /// `offered`, ties going to the earlier in `offered` (the server's own
    /// preference); 406 when it accepts none of them or cannot be read.
    pub fn choose(&self, offered: &[Representation]) -> Result<Representation, ApiError> {
        let Some((text, parsed)) = &self.0 else {
            return Ok(offered.first().copied().unwrap_or(Representation::Json));
        };
        let types: Vec<MediaType<'static>> = offered
            .iter()
            .filter_map(|r| MediaType::parse(r.media_type()).ok())
            .collect();
        let chosen = parsed
            .as_ref()
            .ok()
            .and_then(|accept| accept.negotiate(&types))
            .and_then(|chosen| {
                offered
                    .iter()
                    .copied()
                    .find(|r| MediaType::parse(r.media_type()).ok().as_ref() == Some(chosen))
            });
        chosen.ok_or_else(|| ApiError::NotAcceptable {
            accept: text.clone(),
            offered: offered.iter().map(|r| r.media_type()).collect(),
        })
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

    fn accepted(value: Option<&str>) -> Accepted {
        let mut parts = axum::http::Request::builder()
            .body(())
            .unwrap()
            .into_parts()
            .0;
        if let Some(value) = value {
            parts
                .headers
                .insert(header::ACCEPT, HeaderValue::from_str(value).unwrap());
        }
        extract_now(Accepted::from_request_parts(&mut parts, &()))
    }

    /// The extractor never waits: poll it once.
    fn extract_now<T>(future: impl std::future::Future<Output = Result<T, ApiError>>) -> T {
        let runtime = tokio::runtime::Builder::new_current_thread()
            .build()
            .unwrap();
        runtime.block_on(future).ok().unwrap()
    }

    const ALL: [Representation; 3] = [
        Representation::Json,
        Representation::Gltf,
        Representation::Svg,
    ];

    #[test]
    fn no_accept_or_any_takes_the_servers_first_choice() {
        assert_eq!(accepted(None).choose(&ALL).unwrap(), Representation::Json);
        let gltf_first = [Representation::Gltf, Representation::Json];
        assert_eq!(
            accepted(Some("*/*")).choose(&gltf_first).unwrap(),
            Representation::Gltf
        );
        assert_eq!(
            accepted(Some("application/*")).choose(&ALL).unwrap(),
            Representation::Json
        );
    }

    #[test]
    fn the_clients_preference_and_quality_decide() {
        assert_eq!(
            accepted(Some("image/svg+xml")).choose(&ALL).unwrap(),
            Representation::Svg
        );
        assert_eq!(
            accepted(Some("model/gltf+json")).choose(&ALL).unwrap(),
            Representation::Gltf
        );
        assert_eq!(
            accepted(Some("application/json;q=0.5, model/gltf+json;q=0.9"))
                .choose(&ALL)
                .unwrap(),
            Representation::Gltf
        );
        assert_eq!(
            accepted(Some("image/*, */*;q=0.1")).choose(&ALL).unwrap(),
            Representation::Svg
        );
        assert_eq!(
            accepted(Some("text/html, image/svg+xml;q=0"))
                .choose(&ALL)
                .ok(),
            None,
            "q=0 means not acceptable"
        );
    }

    #[test]
    fn nothing_acceptable_or_unreadable_is_406() {
        for value in ["text/html", "image/png, text/csv", "not a media type"] {
            let error = accepted(Some(value)).choose(&ALL).unwrap_err();
            assert_eq!(error.status(), StatusCode::NOT_ACCEPTABLE, "{value}");
            assert!(error.problem().detail.contains("image/svg+xml"));
        }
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
