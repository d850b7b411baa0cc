//! The listener and the connections: HTTP/1.1 by hyper, one task per
//! connection, at most `--max-connections` of them (and at most
//! `--max-connections-per-ip` from one address), each bounded in how long a
//! client may take to send a request's head or stay idle between requests
//! (the body's deadline is the job extractor's, in `extract`).
//!
//! A client that opens a connection and sends its head a byte at a time
//! (slowloris) would otherwise hold the connection, its task and its buffer
//! for as long as it likes; enough of them and nobody else can connect.
//! Three rules keep the server open to everyone else:
//! - at the cap, the connection that has waited longest for a request head
//!   is closed to make room ([`registry`]): a client that sends a whole
//!   request is served at once;
//! - a head that has been arriving for a second at less than
//!   `--min-header-rate` bytes a second is closed;
//! - a head must be complete within `--header-read-timeout`, and an idle
//!   connection is closed after as long.
//!
//! Layout: [`registry`] (the table of connections and the eviction rule),
//! [`io`] (the socket: bytes heard, lingering close), [`requests`] (busy
//! marking per request, `Connection: close` after an unread body).

pub mod io;
pub mod registry;
pub mod requests;

use std::convert::Infallible;
use std::net::SocketAddr;
use std::sync::Arc;
use std::time::Duration;

use axum::Router;
use axum::body::Body;
use hyper::body::Incoming;
use hyper::server::conn::http1;
use hyper::service::service_fn;
use hyper_util::rt::{TokioIo, TokioTimer};
use hyper_util::server::graceful::GracefulShutdown;
use tokio::io::AsyncWriteExt;
use tokio::net::{TcpListener, TcpSocket, TcpStream};
use tower::ServiceExt;

use self::io::TrackedIo;
use self::registry::{Connection, Refusal, Registry};
use self::requests::{BusyGuard, Holding};
use super::config::Config;
use super::metrics;

/// Connections the kernel completes before the server accepts them. The
/// standard library's 128 is too few for a burst: the kernel drops the SYN
/// of every connection beyond it, and that client waits a second for its
/// retransmission (seen as 1-s outliers when 256 clients connect at once).
/// Linux lowers it to `net.core.somaxconn` (4096 by default).
pub const ACCEPT_BACKLOG: u32 = 1024;

/// After a failed accept (out of file descriptors, most likely), wait this
/// long before the next: retrying at once would spin on the same error.
const ACCEPT_RETRY: Duration = Duration::from_millis(100);

/// How often a connection whose head is arriving checks its rate.
const HEAD_RATE_CHECK: Duration = Duration::from_secs(1);

/// A listener on `address` with [`ACCEPT_BACKLOG`]; `SO_REUSEADDR` as the
/// standard library sets it, so that a restarted server can bind at once.
pub fn listen(address: SocketAddr) -> std::io::Result<TcpListener> {
    let socket = if address.is_ipv4() {
        TcpSocket::new_v4()?
    } else {
        TcpSocket::new_v6()?
    };
    socket.set_reuseaddr(true)?;
    socket.bind(address)?;
    socket.listen(ACCEPT_BACKLOG)
}

/// What the clients together, and each client address, may make the
/// server hold.
#[derive(Clone, Copy, Debug)]
pub struct ConnectionLimits {
    /// Connections served at once; beyond, a waiting one is closed, or (all
    /// busy) the next client waits in the accept queue until one ends.
    pub max_connections: usize,
    /// Connections one client address may hold; `None`: no such limit
    /// (behind a proxy every client has the proxy's address).
    pub max_connections_per_ip: Option<usize>,
    /// How long a request's head may take, or a connection stay idle.
    pub header_read_timeout: Duration,
    /// Bytes a second a request head must average once it has begun (0: off).
    pub min_header_rate: u64,
}

impl ConnectionLimits {
    pub fn of(config: &Config) -> ConnectionLimits {
        ConnectionLimits {
            max_connections: config.max_connections.get(),
            max_connections_per_ip: config.max_connections_per_ip.map(|n| n.get()),
            header_read_timeout: config.header_read_timeout,
            min_header_rate: config.min_header_rate,
        }
    }
}

/// Accepts connections and serves `router` on each until `stop` completes;
/// then stops accepting, asks every connection to close once its request in
/// flight is answered (idle ones at once), and returns when all have.
pub async fn serve_connections(
    listener: TcpListener,
    router: Router,
    limits: ConnectionLimits,
    stop: impl Future<Output = ()>,
) {
    let mut builder = http1::Builder::new();
    builder
        .timer(TokioTimer::new())
        .header_read_timeout(limits.header_read_timeout);
    let registry = Arc::new(Registry::new(
        limits.max_connections,
        limits.max_connections_per_ip,
    ));
    let graceful = GracefulShutdown::new();
    let mut stop = std::pin::pin!(stop);
    loop {
        // Accept first, then make room: at the cap that evicts the
        // connection that has waited longest for a head, or, every one being
        // busy, holds this one until another ends or starts waiting.
        let accepted = tokio::select! {
            () = &mut stop => break,
            accepted = async {
                let accepted = listener.accept().await?;
                registry.make_room().await;
                Ok::<_, std::io::Error>(accepted)
            } => accepted,
        };
        let (stream, peer) = match accepted {
            Ok(accepted) => accepted,
            // The client gave up between its SYN and our accept.
            Err(error) if is_connection_error(&error) => continue,
            Err(error) => {
                tracing::error!(%error, "cannot accept a connection");
                tokio::time::sleep(ACCEPT_RETRY).await;
                continue;
            }
        };
        let connection = match registry.open(Some(peer.ip())) {
            Ok(connection) => connection,
            Err(Refusal::PerAddress { limit }) => {
                metrics::connection_refused("per_address");
                tokio::spawn(refuse_per_address(stream, limit));
                continue;
            }
        };
        // A response's last segment must not wait for the client's delayed
        // ACK of the one before (Nagle), which can add 40 ms to a large one.
        if let Err(error) = stream.set_nodelay(true) {
            tracing::debug!(%error, "cannot set TCP_NODELAY");
        }
        let io = TokioIo::new(TrackedIo::new(stream, Arc::clone(&connection)));
        let service = per_request(
            router.clone(),
            Arc::clone(&connection),
            Arc::clone(&registry),
        );
        let served = graceful.watch(builder.serve_connection(io, service));
        metrics::connection_opened();
        let registry = Arc::clone(&registry);
        let min_rate = limits.min_header_rate;
        tokio::spawn(async move {
            // A client that goes away or times out ends its connection;
            // nothing is lost that its own request did not hold. An evicted
            // or too slow connection is dropped while it waits for a head,
            // so it holds nothing a client is owed.
            tokio::select! {
                ended = served => if let Err(error) = ended {
                    tracing::debug!(%error, "connection ended with an error");
                },
                () = connection.evicted() => metrics::connection_refused("waiting_at_cap"),
                () = head_too_slow(&connection, min_rate) => metrics::connection_refused("slow_head"),
            }
            metrics::connection_closed();
            registry.close(&connection);
        });
    }
    drop(listener);
    graceful.shutdown().await;
}

/// The service hyper calls for each request of `connection`: the router,
/// with the connection marked busy until the response body is written and
/// known to the request (for the unread-body rule of [`requests`]).
fn per_request(
    router: Router,
    connection: Arc<Connection>,
    registry: Arc<Registry>,
) -> impl hyper::service::Service<
    hyper::Request<Incoming>,
    Response = axum::response::Response,
    Error = Infallible,
    Future = impl Future<Output = Result<axum::response::Response, Infallible>> + Send,
> + Clone {
    service_fn(move |request: hyper::Request<Incoming>| {
        let busy = BusyGuard::begin(Arc::clone(&connection), Arc::clone(&registry));
        let mut request = request.map(Body::new);
        request.extensions_mut().insert(Arc::clone(&connection));
        let router = router.clone();
        async move {
            let response = router.oneshot(request).await?;
            Ok(response.map(|body| Body::new(Holding::new(body, busy))))
        }
    })
}

/// Completes when `connection`'s head arrives too slowly (never when the
/// rule is off).
async fn head_too_slow(connection: &Connection, min_rate: u64) {
    if min_rate == 0 {
        return std::future::pending().await;
    }
    let mut checks = tokio::time::interval(HEAD_RATE_CHECK);
    checks.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    loop {
        checks.tick().await;
        if connection.head_too_slow(min_rate) {
            return;
        }
    }
}

/// Answers a connection over its address's share with 429 and closes it
/// (after reading, briefly, what the client sends, so the answer arrives).
async fn refuse_per_address(mut stream: TcpStream, limit: usize) {
    let body = format!(
        r#"{{"type":"urn:motion-design:problem:too-many-connections","title":"Too many connections","status":429,"detail":"this address already holds {limit} connections, the most one client may open; reuse one of them or close some"}}"#
    );
    let response = format!(
        "HTTP/1.1 429 Too Many Requests\r\ncontent-type: application/problem+json\r\n\
         content-length: {}\r\nconnection: close\r\n\r\n{body}",
        body.len()
    );
    let answered = tokio::time::timeout(io::LINGER_TIME, async {
        stream.write_all(response.as_bytes()).await?;
        stream.shutdown().await?;
        // Until the client closes: unread bytes at close would reset the
        // connection before the client reads the answer.
        let mut scratch = [0u8; 4096];
        while tokio::io::AsyncReadExt::read(&mut stream, &mut scratch).await? > 0 {}
        Ok::<_, std::io::Error>(())
    })
    .await;
    if let Ok(Err(error)) = answered {
        tracing::debug!(%error, "refusing a connection over its address's share");
    }
}

fn is_connection_error(error: &std::io::Error) -> bool {
    use std::io::ErrorKind;
    matches!(
        error.kind(),
        ErrorKind::ConnectionRefused | ErrorKind::ConnectionAborted | ErrorKind::ConnectionReset
    )
}

#[cfg(test)]
mod tests {
    use std::net::TcpStream;

    use super::*;

    /// A burst of connections beyond the standard library's backlog of 128
    /// completes while the server accepts none of them.
    #[tokio::test]
    async fn a_burst_of_connections_fits_the_accept_queue() {
        let listener = listen("127.0.0.1:0".parse().unwrap()).unwrap();
        let address = listener.local_addr().unwrap();
        let burst = tokio::task::spawn_blocking(move || {
            (0..300)
                .map(|_| TcpStream::connect_timeout(&address, Duration::from_millis(300)))
                .collect::<Result<Vec<_>, _>>()
        });
        let connections = burst.await.unwrap().expect("every connection completes");
        assert_eq!(connections.len(), 300);
        drop(listener);
    }
}
