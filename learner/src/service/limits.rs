//! What one client, or a flood of them, may hold of the service: the bounds
//! that keep a learner training while dashboards, scripts and broken peers
//! crowd its port.
//!
//! * **Connections** are capped ([`ServeLimits::max_connections`], clamped
//!   to what the process's open-file limit leaves after
//!   [`FD_RESERVE`] descriptors for checkpoints, logs and shared memory). A
//!   connection over the cap is accepted and closed at once, so its client
//!   fails fast instead of hanging in the listen backlog, and the refusals
//!   are logged (at most once per [`REFUSAL_LOG_EVERY`]). Without a cap a
//!   flood would use up the descriptors, and the next checkpoint write
//!   would fail with `EMFILE`.
//! * **Silent connections** — opened and never spoken on, the cheapest way
//!   to hold a slot — are closed after [`ServeLimits::handshake_timeout`]
//!   without their first byte (the HTTP/2 preface, or the TLS hello).
//! * **Half-open connections** — a peer that vanished without a FIN (its
//!   host lost power, a NAT forgot it) or a process that stopped reading —
//!   are found by HTTP/2 pings: every
//!   [`ServeLimits::http2_keepalive_interval`] the server pings, and a ping
//!   not answered within [`ServeLimits::http2_keepalive_timeout`] closes the
//!   connection (an actor's parameter stream ends with it, so it is marked
//!   disconnected). TCP keepalive ([`ServeLimits::tcp_keepalive`]) covers a
//!   connection whose HTTP/2 session never started.
//! * **Streams** per connection are capped by HTTP/2's
//!   `SETTINGS_MAX_CONCURRENT_STREAMS`
//!   ([`ServeLimits::max_streams_per_connection`]); a client over it waits
//!   for one of its streams to end (tonic's client queues), it does not fail.
//!
//! No per-request timeout is set: `PushTrajectories` and the watch streams
//! are meant to last the whole run, and a server-side deadline would cut
//! them. Established connections that stay idle (a channel a dashboard keeps
//! open between polls) are kept: they answer pings, cost one descriptor and
//! a few kilobytes, and the connection cap bounds them.

use std::io;
use std::pin::Pin;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::task::{Context, Poll};
use std::time::{Duration, Instant};

use tokio::io::{AsyncRead, AsyncWrite, ReadBuf};
use tokio::net::TcpStream;
use tokio::sync::{OwnedSemaphorePermit, Semaphore};
use tokio_stream::{Stream, StreamExt};
use tonic::transport::server::{Connected, TcpConnectInfo, TcpIncoming};

/// Open-file descriptors kept free of connections for everything else the
/// learner opens (checkpoint files, `progress.csv`, event files, shared
/// memory, the runtime's own).
pub const FD_RESERVE: usize = 256;
/// Refused connections are logged at most this often.
pub const REFUSAL_LOG_EVERY: Duration = Duration::from_secs(10);

/// The bounds of [`crate::service`]'s listeners (see the module docs). The
/// defaults suit a learner with tens of actors and a few hundred status
/// clients; `eeac learner` sets them from its flags.
#[derive(Clone, Debug, PartialEq)]
pub struct ServeLimits {
    /// Most TCP connections open at once on one listener (clamped to the
    /// open-file limit less [`FD_RESERVE`]).
    pub max_connections: usize,
    /// Most concurrent HTTP/2 streams (calls) on one connection.
    pub max_streams_per_connection: u32,
    /// A connection that sends nothing for this long after it was accepted
    /// is closed.
    pub handshake_timeout: Duration,
    /// Interval of the server's HTTP/2 pings on an open connection.
    pub http2_keepalive_interval: Duration,
    /// A ping not answered within this closes the connection.
    pub http2_keepalive_timeout: Duration,
    /// Idle time before the kernel's TCP keepalive probes start.
    pub tcp_keepalive: Duration,
}

impl Default for ServeLimits {
    fn default() -> ServeLimits {
        ServeLimits {
            max_connections: 1024,
            max_streams_per_connection: 32,
            handshake_timeout: Duration::from_secs(10),
            http2_keepalive_interval: Duration::from_secs(20),
            http2_keepalive_timeout: Duration::from_secs(20),
            tcp_keepalive: Duration::from_secs(60),
        }
    }
}

impl ServeLimits {
    /// `builder` with the HTTP/2 bounds set.
    pub(super) fn apply<L>(&self, builder: tonic::transport::Server<L>) -> tonic::transport::Server<L> {
        builder
            .max_concurrent_streams(self.max_streams_per_connection)
            .http2_keepalive_interval(Some(self.http2_keepalive_interval))
            .http2_keepalive_timeout(Some(self.http2_keepalive_timeout))
    }

    /// The connection cap in force: [`ServeLimits::max_connections`], or
    /// less where the process's open-file limit (`open_files`, `None` if
    /// unknown) would not leave [`FD_RESERVE`] descriptors beside it.
    pub fn connection_cap(&self, open_files: Option<usize>) -> usize {
        let room = open_files.map_or(usize::MAX, |n| n.saturating_sub(FD_RESERVE));
        self.max_connections.min(room).max(1)
    }

    /// The accepted connections of `listener`, with `TCP_NODELAY` (without
    /// it unary calls wait ~40 ms for Nagle's algorithm), TCP keepalive, the
    /// connection cap and the handshake timeout. `name` says which listener
    /// in the log.
    pub(super) fn incoming(
        &self,
        listener: tokio::net::TcpListener,
        name: &'static str,
    ) -> impl Stream<Item = io::Result<Limited>> + use<> {
        let open_files = open_file_limit();
        let cap = self.connection_cap(open_files);
        if cap < self.max_connections {
            tracing::warn!(
                "{name}: at most {cap} connections, not {}: the open-file limit is {}",
                self.max_connections,
                open_files.unwrap_or(0)
            );
        }
        let slots = Arc::new(Semaphore::new(cap));
        let timeout = self.handshake_timeout;
        let refusals = Refusals::default();
        TcpIncoming::from(listener).with_nodelay(Some(true)).with_keepalive(Some(self.tcp_keepalive)).filter_map(
            move |accepted| match accepted {
                Ok(stream) => match slots.clone().try_acquire_owned() {
                    Ok(permit) => Some(Ok(Limited::new(stream, permit, timeout))),
                    Err(_) => {
                        // Dropping the stream closes it.
                        refusals.note(name, cap);
                        None
                    }
                },
                Err(e) => Some(Err(e)),
            },
        )
    }
}

/// Counts connections refused at the cap and logs them now and then.
#[derive(Default)]
struct Refusals {
    count: AtomicU64,
    /// Milliseconds after `since` of the last log line (0: none yet).
    logged_ms: AtomicU64,
    since: std::sync::OnceLock<Instant>,
}

impl Refusals {
    fn note(&self, name: &str, cap: usize) {
        let total = self.count.fetch_add(1, Ordering::Relaxed) + 1;
        let since = *self.since.get_or_init(Instant::now);
        let now_ms = u64::try_from(since.elapsed().as_millis()).unwrap_or(u64::MAX).max(1);
        let last = self.logged_ms.load(Ordering::Relaxed);
        let every = u64::try_from(REFUSAL_LOG_EVERY.as_millis()).unwrap_or(u64::MAX);
        if (last == 0 || now_ms.saturating_sub(last) >= every)
            && self.logged_ms.compare_exchange(last, now_ms, Ordering::Relaxed, Ordering::Relaxed).is_ok()
        {
            tracing::warn!("{name}: {cap} connections are open, refusing more ({total} refused so far)");
        }
    }
}

/// The soft limit on open files of this process, from `/proc/self/limits`
/// (`None` where that cannot be read or says "unlimited").
pub fn open_file_limit() -> Option<usize> {
    let text = std::fs::read_to_string("/proc/self/limits").ok()?;
    parse_open_file_limit(&text)
}

/// The soft "Max open files" value of a `/proc/<pid>/limits` text.
fn parse_open_file_limit(text: &str) -> Option<usize> {
    let line = text.lines().find(|l| l.starts_with("Max open files"))?;
    line.trim_start_matches("Max open files").split_whitespace().next()?.parse().ok()
}

/// An accepted connection holding its slot under the cap until it closes,
/// and closed with `TimedOut` if its first byte does not come within the
/// handshake timeout.
pub struct Limited {
    stream: TcpStream,
    _slot: OwnedSemaphorePermit,
    /// Until the first byte arrives: when the connection is given up.
    silent_until: Option<Pin<Box<tokio::time::Sleep>>>,
}

impl Limited {
    fn new(stream: TcpStream, slot: OwnedSemaphorePermit, timeout: Duration) -> Limited {
        Limited { stream, _slot: slot, silent_until: Some(Box::pin(tokio::time::sleep(timeout))) }
    }
}

impl AsyncRead for Limited {
    fn poll_read(mut self: Pin<&mut Self>, cx: &mut Context<'_>, buf: &mut ReadBuf<'_>) -> Poll<io::Result<()>> {
        let before = buf.filled().len();
        let read = Pin::new(&mut self.stream).poll_read(cx, buf);
        match read {
            Poll::Ready(Ok(())) if buf.filled().len() > before => self.silent_until = None,
            Poll::Pending => {
                if let Some(deadline) = self.silent_until.as_mut()
                    && deadline.as_mut().poll(cx).is_ready()
                {
                    return Poll::Ready(Err(io::Error::new(
                        io::ErrorKind::TimedOut,
                        "the client sent nothing within the handshake timeout",
                    )));
                }
            }
            Poll::Ready(_) => {}
        }
        read
    }
}

impl AsyncWrite for Limited {
    fn poll_write(mut self: Pin<&mut Self>, cx: &mut Context<'_>, buf: &[u8]) -> Poll<io::Result<usize>> {
        Pin::new(&mut self.stream).poll_write(cx, buf)
    }

    fn poll_flush(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        Pin::new(&mut self.stream).poll_flush(cx)
    }

    fn poll_shutdown(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        Pin::new(&mut self.stream).poll_shutdown(cx)
    }

    fn poll_write_vectored(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        bufs: &[io::IoSlice<'_>],
    ) -> Poll<io::Result<usize>> {
        Pin::new(&mut self.stream).poll_write_vectored(cx, bufs)
    }

    fn is_write_vectored(&self) -> bool {
        self.stream.is_write_vectored()
    }
}

impl Connected for Limited {
    type ConnectInfo = TcpConnectInfo;

    fn connect_info(&self) -> TcpConnectInfo {
        self.stream.connect_info()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tokio::io::{AsyncReadExt, AsyncWriteExt};

    #[test]
    fn the_open_file_limit_is_read_from_proc_limits() {
        let text = "Limit                     Soft Limit           Hard Limit           Units     \n\
                    Max cpu time              unlimited            unlimited            seconds   \n\
                    Max open files            1024                 524288               files     \n";
        assert_eq!(parse_open_file_limit(text), Some(1024));
        assert_eq!(parse_open_file_limit("Max open files  unlimited unlimited files\n"), None);
        assert_eq!(parse_open_file_limit(""), None);
        let limits = ServeLimits::default();
        assert_eq!(limits.connection_cap(Some(1024)), 1024 - FD_RESERVE);
        assert_eq!(limits.connection_cap(Some(1 << 20)), limits.max_connections);
        assert_eq!(limits.connection_cap(None), limits.max_connections);
        assert_eq!(limits.connection_cap(Some(10)), 1, "never zero");
    }

    /// Whether the server closed `c` (EOF or reset) within `within`.
    async fn closed(c: &mut TcpStream, within: Duration) -> bool {
        let mut byte = [0u8; 1];
        match tokio::time::timeout(within, c.read(&mut byte)).await {
            Ok(Ok(0) | Err(_)) => true,
            Ok(Ok(_)) | Err(_) => false,
        }
    }

    #[test]
    fn connections_over_the_cap_are_closed_and_silent_ones_time_out() {
        let rt = tokio::runtime::Builder::new_current_thread().enable_all().build().expect("runtime");
        rt.block_on(async {
            let limits = ServeLimits {
                max_connections: 3,
                handshake_timeout: Duration::from_millis(400),
                ..ServeLimits::default()
            };
            let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.expect("bind");
            let addr = listener.local_addr().expect("addr");
            // An echo server on the limited stream: it echoes until the
            // connection ends, then drops it (freeing its slot).
            let mut incoming = Box::pin(limits.incoming(listener, "test"));
            tokio::spawn(async move {
                while let Some(Ok(mut c)) = incoming.next().await {
                    tokio::spawn(async move {
                        let mut buf = [0u8; 64];
                        while let Ok(n @ 1..) = c.read(&mut buf).await {
                            if c.write_all(&buf[..n]).await.is_err() {
                                break;
                            }
                        }
                    });
                }
            });
            // A client that speaks keeps its connection past the timeout.
            let mut talker = TcpStream::connect(addr).await.expect("connect");
            talker.write_all(b"x").await.expect("write");
            let mut byte = [0u8; 1];
            talker.read_exact(&mut byte).await.expect("echo");
            let mut silent = Vec::new();
            for _ in 0..2 {
                silent.push(TcpStream::connect(addr).await.expect("connect"));
            }
            // The cap is full: a fourth connection is closed at once.
            let mut over = TcpStream::connect(addr).await.expect("the kernel accepts");
            assert!(closed(&mut over, Duration::from_millis(300)).await, "over the cap but not closed");
            // The silent ones are closed after the handshake timeout...
            for s in &mut silent {
                assert!(closed(s, Duration::from_secs(3)).await, "a silent connection was kept");
            }
            // ...which frees their slots, while the talker stays served.
            let mut fresh = TcpStream::connect(addr).await.expect("connect");
            fresh.write_all(b"y").await.expect("write");
            fresh.read_exact(&mut byte).await.expect("a freed slot serves");
            assert_eq!(&byte, b"y");
            talker.write_all(b"z").await.expect("write");
            talker.read_exact(&mut byte).await.expect("the talker is still served");
            assert_eq!(&byte, b"z");
        });
    }
}
