//! The listener and the connections: HTTP/1.1 by hyper, one task per
//! connection, at most `--max-connections` of them, each bounded in how
//! long a client may take to send a request's head or stay idle between
//! requests (the body's deadline is the job extractor's, in `extract`).
//!
//! A client that opens a connection and sends its head a byte at a time
//! (slowloris) would otherwise hold the connection, its task and its buffer
//! for as long as it likes; enough of them and nobody else can connect.

use std::net::SocketAddr;
use std::sync::Arc;
use std::time::Duration;

use axum::Router;
use hyper::server::conn::http1;
use hyper_util::rt::{TokioIo, TokioTimer};
use hyper_util::server::graceful::GracefulShutdown;
use hyper_util::service::TowerToHyperService;
use tokio::net::{TcpListener, TcpSocket, TcpStream};
use tokio::sync::{OwnedSemaphorePermit, Semaphore};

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

/// What the clients together may make the server hold.
#[derive(Clone, Copy, Debug)]
pub struct ConnectionLimits {
    /// Connections served at once; the next waits in the accept queue
    /// until one ends, so memory stays bounded whatever clients open.
    pub max_connections: usize,
    /// How long a request's head may take, or a connection stay idle.
    pub header_read_timeout: Duration,
}

impl ConnectionLimits {
    pub fn of(config: &Config) -> ConnectionLimits {
        ConnectionLimits {
            max_connections: config.max_connections.get(),
            header_read_timeout: config.header_read_timeout,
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
    let service = TowerToHyperService::new(router);
    let graceful = GracefulShutdown::new();
    let slots = Arc::new(Semaphore::new(limits.max_connections));
    let mut stop = std::pin::pin!(stop);
    loop {
        let accepted = tokio::select! {
            () = &mut stop => break,
            accepted = accept(&listener, &slots) => accepted,
        };
        let (stream, slot) = match accepted {
            Ok(accepted) => accepted,
            // The client gave up between its SYN and our accept.
            Err(error) if is_connection_error(&error) => continue,
            Err(error) => {
                tracing::error!(%error, "cannot accept a connection");
                tokio::time::sleep(ACCEPT_RETRY).await;
                continue;
            }
        };
        // A response's last segment must not wait for the client's delayed
        // ACK of the one before (Nagle), which can add 40 ms to a large one.
        if let Err(error) = stream.set_nodelay(true) {
            tracing::debug!(%error, "cannot set TCP_NODELAY");
        }
        let connection = builder.serve_connection(TokioIo::new(stream), service.clone());
        let connection = graceful.watch(connection);
        metrics::connection_opened();
        tokio::spawn(async move {
            // A client that goes away or times out ends its connection;
            // nothing is lost that its own request did not hold.
            if let Err(error) = connection.await {
                tracing::debug!(%error, "connection ended with an error");
            }
            metrics::connection_closed();
            drop(slot);
        });
    }
    drop(listener);
    graceful.shutdown().await;
}

/// The next connection, once a slot is free for it.
async fn accept(
    listener: &TcpListener,
    slots: &Arc<Semaphore>,
) -> std::io::Result<(TcpStream, OwnedSemaphorePermit)> {
    let slot = Arc::clone(slots)
        .acquire_owned()
        .await
        .map_err(|_| std::io::Error::other("the connection slots were closed"))?;
    let (stream, _) = listener.accept().await?;
    Ok((stream, slot))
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
