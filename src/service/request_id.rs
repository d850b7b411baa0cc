//! The request id: the client's `x-request-id` when it is safe to echo and
//! log, else a fresh UUID (tower-http's `SetRequestIdLayer` makes one for a
//! request that has none).
//!
//! A client-chosen id is written into every log line of its request and
//! sent back in the response, so an unbounded or odd one would let a client
//! bloat both or forge log fields; such an id is dropped, not echoed.

use axum::extract::Request;
use axum::http::HeaderValue;
use axum::middleware::Next;
use axum::response::Response;

/// The header that carries the id, both ways.
pub const HEADER: &str = "x-request-id";

/// The longest client id kept (a UUID is 36, a W3C trace id 32).
pub const MAX_LEN: usize = 200;

/// Whether a client's id is kept: 1 to [`MAX_LEN`] characters from a set
/// that trace and correlation ids use (letters, digits and `-_.:=;/+@`),
/// with no space, quote, brace or control character that could end a log
/// field or a header.
pub fn is_safe(value: &HeaderValue) -> bool {
    let bytes = value.as_bytes();
    !bytes.is_empty()
        && bytes.len() <= MAX_LEN
        && bytes
            .iter()
            .all(|b| b.is_ascii_alphanumeric() || b"-_.:=;/+@".contains(b))
}

/// Removes every `x-request-id` unless there is exactly one and it is safe,
/// so that the layer after this one generates a fresh id instead.
pub async fn drop_unsafe(mut request: Request, next: Next) -> Response {
    let headers = request.headers();
    let mut values = headers.get_all(HEADER).iter();
    let keep = match (values.next(), values.next()) {
        (Some(value), None) => is_safe(value),
        (None, _) => true,
        (Some(_), Some(_)) => false,
    };
    if !keep {
        request.headers_mut().remove(HEADER);
    }
    next.run(request).await
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ordinary_ids_are_kept() {
        for id in [
            "abc-123",
            "d99a516b-bb94-4f76-958a-39cd216707e4",
            "00-4bf92f3577b34da6a3ce929d0e0e4736-00f067aa0ba902b7-01",
            "Root=1-5759e988-bd862e3fe1be46a994272793;Parent=53995c3f42cd8ad8",
        ] {
            assert!(is_safe(&HeaderValue::from_static(id)), "{id}");
        }
    }

    #[test]
    fn long_or_odd_ids_are_dropped() {
        let long = "a".repeat(MAX_LEN + 1);
        for id in [
            long.as_str(),
            "",
            "x} status=500 forged=true request{",
            "a b",
            "quote\"d",
            "tab\there",
        ] {
            let value = HeaderValue::from_str(id).unwrap();
            assert!(!is_safe(&value), "{id:?}");
        }
        assert!(is_safe(
            &HeaderValue::from_str(&"a".repeat(MAX_LEN)).unwrap()
        ));
        // Bytes beyond ASCII are never kept.
        assert!(!is_safe(&HeaderValue::from_bytes(b"caf\xc3\xa9").unwrap()));
    }
}
