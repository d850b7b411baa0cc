//! Each request on a connection: it marks its connection busy from its
//! head until its response is written (so that only waiting connections are
//! ever evicted at the cap), and a response that leaves part of its request
//! body unread says `Connection: close` and closes the connection cleanly.
//!
//! A refused request (413 over the body limit, 415, a 503 before the body
//! is read, a 404 with a body) leaves the rest of its body on the wire,
//! where the connection's next request would begin. Such a connection
//! cannot be reused; saying so in the response lets a keep-alive client
//! send its next request on a new connection instead of losing it.

use std::pin::Pin;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::task::{Context, Poll};

use axum::body::{Body, Bytes};
use axum::extract::Request;
use axum::http::{HeaderValue, header};
use axum::middleware::Next;
use axum::response::Response;
use http_body::{Body as _, Frame, SizeHint};

use super::registry::{Connection, Registry};

/// Marks its connection waiting again when dropped: when the response
/// body has been written, or the request was abandoned.
pub struct BusyGuard {
    connection: Arc<Connection>,
    registry: Arc<Registry>,
}

impl BusyGuard {
    /// Marks `connection` busy; `None` if it was just evicted.
    pub fn begin(connection: Arc<Connection>, registry: Arc<Registry>) -> Option<BusyGuard> {
        connection.begin_request().then_some(BusyGuard {
            connection,
            registry,
        })
    }
}

impl Drop for BusyGuard {
    fn drop(&mut self) {
        self.connection.end_request();
        self.registry.waiting();
    }
}

/// A body that carries something until it is done with.
pub struct Holding<T> {
    inner: Body,
    _held: T,
}

impl<T> Holding<T> {
    pub fn new(inner: Body, held: T) -> Holding<T> {
        Holding { inner, _held: held }
    }
}

impl<T: Unpin> http_body::Body for Holding<T> {
    type Data = Bytes;
    type Error = axum::Error;

    fn poll_frame(
        self: Pin<&mut Self>,
        cx: &mut Context<'_>,
    ) -> Poll<Option<Result<Frame<Bytes>, axum::Error>>> {
        Pin::new(&mut self.get_mut().inner).poll_frame(cx)
    }

    fn is_end_stream(&self) -> bool {
        self.inner.is_end_stream()
    }

    fn size_hint(&self) -> SizeHint {
        self.inner.size_hint()
    }
}

/// A request body that records whether it was read to its end.
struct Tracked {
    inner: Body,
    finished: Arc<AtomicBool>,
}

impl http_body::Body for Tracked {
    type Data = Bytes;
    type Error = axum::Error;

    fn poll_frame(
        self: Pin<&mut Self>,
        cx: &mut Context<'_>,
    ) -> Poll<Option<Result<Frame<Bytes>, axum::Error>>> {
        let this = self.get_mut();
        let polled = Pin::new(&mut this.inner).poll_frame(cx);
        if matches!(polled, Poll::Ready(None)) || this.inner.is_end_stream() {
            this.finished.store(true, Ordering::Relaxed);
        }
        polled
    }

    fn is_end_stream(&self) -> bool {
        self.inner.is_end_stream()
    }

    fn size_hint(&self) -> SizeHint {
        self.inner.size_hint()
    }
}

/// Middleware: `Connection: close` on every response whose request body
/// was not read to its end, and a lingering close of its connection.
pub async fn close_if_body_unread(request: Request, next: Next) -> Response {
    let connection = request.extensions().get::<Arc<Connection>>().cloned();
    let (parts, body) = request.into_parts();
    let finished = Arc::new(AtomicBool::new(body.is_end_stream()));
    let body = Body::new(Tracked {
        inner: body,
        finished: Arc::clone(&finished),
    });
    let mut response = next.run(Request::from_parts(parts, body)).await;
    if !finished.load(Ordering::Relaxed) {
        response
            .headers_mut()
            .insert(header::CONNECTION, HeaderValue::from_static("close"));
    }
    let closes = response
        .headers()
        .get(header::CONNECTION)
        .is_some_and(|value| value.as_bytes().eq_ignore_ascii_case(b"close"));
    if let (true, Some(connection)) = (closes, connection) {
        connection.set_linger();
    }
    response
}
