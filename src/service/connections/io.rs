//! A connection's socket as hyper sees it: every byte read is reported to
//! the connection's [`Connection`] record (so a trickled head can be told
//! from an idle connection), and closing it is a lingering close where a
//! response left part of its request unread.
//!
//! Closing a TCP socket whose receive buffer still holds unread bytes makes
//! the kernel send a reset instead of the normal end of stream, and a reset
//! can reach the client before it has read the response already sent: it
//! then sees "connection reset" in place of, say, its 413. So where a
//! request's body was left unread, the server ends its own side of the
//! stream first, then reads and discards what the client still sends until
//! the client closes too (or a time or byte limit is reached), and only then
//! closes the socket (RFC 9112, 9.6).

use std::io;
use std::pin::Pin;
use std::sync::Arc;
use std::task::{Context, Poll, ready};
use std::time::Duration;

use tokio::io::{AsyncRead, AsyncWrite, ReadBuf};
use tokio::net::TcpStream;
use tokio::time::Sleep;

use super::registry::Connection;

/// How long a lingering close waits for the client's end of the stream.
pub const LINGER_TIME: Duration = Duration::from_secs(2);
/// How much it reads and discards at most before closing regardless.
pub const LINGER_BYTES: usize = 16 * 1024 * 1024;

enum Closing {
    Open,
    Lingering {
        deadline: Pin<Box<Sleep>>,
        discarded: usize,
    },
    Closed,
}

pub struct TrackedIo {
    stream: TcpStream,
    connection: Arc<Connection>,
    closing: Closing,
}

impl TrackedIo {
    pub fn new(stream: TcpStream, connection: Arc<Connection>) -> TrackedIo {
        TrackedIo {
            stream,
            connection,
            closing: Closing::Open,
        }
    }
}

impl AsyncRead for TrackedIo {
    fn poll_read(
        self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &mut ReadBuf<'_>,
    ) -> Poll<io::Result<()>> {
        let this = self.get_mut();
        let before = buf.filled().len();
        let Poll::Ready(read) = Pin::new(&mut this.stream).poll_read(cx, buf) else {
            // Nothing more in the socket: the client owes the rest.
            this.connection.starving();
            return Poll::Pending;
        };
        read?;
        this.connection.heard(buf.filled().len() - before);
        Poll::Ready(Ok(()))
    }
}

impl AsyncWrite for TrackedIo {
    fn poll_write(
        self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &[u8],
    ) -> Poll<io::Result<usize>> {
        Pin::new(&mut self.get_mut().stream).poll_write(cx, buf)
    }

    fn poll_write_vectored(
        self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        bufs: &[io::IoSlice<'_>],
    ) -> Poll<io::Result<usize>> {
        Pin::new(&mut self.get_mut().stream).poll_write_vectored(cx, bufs)
    }

    fn is_write_vectored(&self) -> bool {
        self.stream.is_write_vectored()
    }

    fn poll_flush(self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        Pin::new(&mut self.get_mut().stream).poll_flush(cx)
    }

    fn poll_shutdown(self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        let this = self.get_mut();
        loop {
            match &mut this.closing {
                Closing::Open => {
                    ready!(Pin::new(&mut this.stream).poll_shutdown(cx))?;
                    if !this.connection.lingers() {
                        this.closing = Closing::Closed;
                        continue;
                    }
                    this.closing = Closing::Lingering {
                        deadline: Box::pin(tokio::time::sleep(LINGER_TIME)),
                        discarded: 0,
                    };
                }
                Closing::Lingering {
                    deadline,
                    discarded,
                } => {
                    if deadline.as_mut().poll(cx).is_ready() || *discarded >= LINGER_BYTES {
                        this.closing = Closing::Closed;
                        continue;
                    }
                    let mut scratch = [0u8; 8192];
                    let mut buf = ReadBuf::new(&mut scratch);
                    match Pin::new(&mut this.stream).poll_read(cx, &mut buf) {
                        Poll::Pending => return Poll::Pending,
                        // The client's end of stream, or its reset: done.
                        Poll::Ready(Ok(())) if buf.filled().is_empty() => {
                            this.closing = Closing::Closed;
                        }
                        Poll::Ready(Ok(())) => *discarded += buf.filled().len(),
                        Poll::Ready(Err(_)) => this.closing = Closing::Closed,
                    }
                }
                Closing::Closed => return Poll::Ready(Ok(())),
            }
        }
    }
}
