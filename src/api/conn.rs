//! Connection admission for both servers: one cap on open connections over both ports, a deadline for each connection's first bytes, a refusal for connections over the cap, and the open-file limit.
//!
//! Both transports accept through an [`Acceptor`], so a slow or idle client is bounded the same
//! way on either port:
//!
//! - **A cap** ([`ConnectionOptions::max_connections`]) on the connections open at once, counted
//!   over both ports together (they share the process's file descriptors). A connection over it
//!   is still accepted, so the listen backlog never fills, and is answered once: REST with 503
//!   `too-many-connections` (problem+json, `Retry-After`, `Connection: close`), gRPC with
//!   `RESOURCE_EXHAUSTED`. It is closed [`REFUSAL_LINGER`] later. Past a small reserve of such
//!   refusals, further connections are closed at once.
//! - **A preface deadline** ([`ConnectionOptions::preface_timeout`]): a connection must send its
//!   first [`PREFACE_BYTES`] bytes in time (the length of the HTTP/2 connection preface; any
//!   HTTP/1 request head with a `Host` header is longer), or it is closed. A bare `nc` holds a
//!   socket for this long, not for ever. Over TLS the handshake has the same deadline.
//! - **A header-read timeout** on HTTP/1 ([`ConnectionOptions::header_read_timeout`], REST):
//!   each request head must arrive in full in time (a half-sent request, "slowloris"), and an
//!   idle keep-alive connection is closed after as long.
//! - **HTTP/2 keep-alive pings** ([`KEEPALIVE_INTERVAL`], [`KEEPALIVE_TIMEOUT`]) on both ports:
//!   a peer that has gone away without closing is found and dropped.
//!
//! [`raise_fd_limit`] lifts the open-file soft limit to the hard limit at start, and
//! [`ConnectionOptions::fitted`] lowers the cap to what that limit leaves room for.

use std::future::Future as _;
use std::io;
use std::net::SocketAddr;
use std::pin::Pin;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Arc;
use std::task::{ready, Context, Poll};
use std::time::Duration;

use tokio::io::{AsyncRead, AsyncWrite, ReadBuf};
use tokio::net::{TcpListener, TcpStream};
use tokio::time::Sleep;

/// Bytes a new connection must send within the preface timeout: the length of the HTTP/2
/// client connection preface (`PRI * HTTP/2.0\r\n\r\nSM\r\n\r\n`).
pub const PREFACE_BYTES: usize = 24;

/// How long a connection over the cap is kept open to deliver its refusal.
pub const REFUSAL_LINGER: Duration = Duration::from_secs(2);

/// HTTP/2 keep-alive: a ping after this long without a frame from the peer.
pub const KEEPALIVE_INTERVAL: Duration = Duration::from_secs(60);

/// HTTP/2 keep-alive: a peer that does not answer a ping within this is dropped.
pub const KEEPALIVE_TIMEOUT: Duration = Duration::from_secs(20);

/// File descriptors kept free of the connection cap: listeners, the store, logs, the runtime.
pub const FD_RESERVE: u64 = 64;

/// How the servers bound their connections (flags `--max-connections`, `--preface-timeout-s`,
/// `--header-read-timeout-s`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ConnectionOptions {
    /// Most connections open at once, over both ports together. Default 4096.
    pub max_connections: usize,
    /// A new connection must send its first [`PREFACE_BYTES`] bytes (and finish its TLS
    /// handshake) within this, or it is closed. Default 10 s.
    pub preface_timeout: Duration,
    /// HTTP/1 (REST): a request head must arrive in full within this, counted from when the
    /// connection is ready for it; so it is also the longest idle time between two requests of
    /// a keep-alive connection. Default 20 s.
    pub header_read_timeout: Duration,
}

impl Default for ConnectionOptions {
    fn default() -> Self {
        Self {
            max_connections: 4096,
            preface_timeout: Duration::from_secs(10),
            header_read_timeout: Duration::from_secs(20),
        }
    }
}

impl ConnectionOptions {
    /// These options with the cap lowered, if need be, so that the cap, the refusal reserve and
    /// [`FD_RESERVE`] fit in `fd_limit` open files. Returns the options and whether the cap was
    /// lowered.
    pub fn fitted(mut self, fd_limit: u64) -> (Self, bool) {
        let room = fd_limit.saturating_sub(FD_RESERVE);
        // cap + reserve(cap) ≤ room; reserve(cap) ≤ cap / 16 + 16.
        let most = (room.saturating_sub(16) * 16 / 17).max(1);
        let most = usize::try_from(most).unwrap_or(usize::MAX);
        if self.max_connections > most {
            self.max_connections = most;
            return (self, true);
        }
        (self, false)
    }
}

/// Raises the open-file soft limit to the hard limit and returns the soft limit now in force
/// (`None` where the platform has no such limit).
pub fn raise_fd_limit() -> io::Result<Option<u64>> {
    #[cfg(unix)]
    {
        rlimit::increase_nofile_limit(u64::MAX).map(Some)
    }
    #[cfg(not(unix))]
    {
        Ok(None)
    }
}

/// The count of open connections, shared by every [`Acceptor`] made from one [`Connections`].
#[derive(Debug)]
struct Gate {
    max: usize,
    open: AtomicUsize,
    refusing: AtomicUsize,
}

impl Gate {
    /// Connections over the cap that are answered with a refusal; more are closed at once.
    fn max_refusing(&self) -> usize {
        self.max / 16 + 16
    }

    fn take(counter: &AtomicUsize, max: usize) -> bool {
        counter.fetch_update(Ordering::AcqRel, Ordering::Acquire, |n| (n < max).then_some(n + 1)).is_ok()
    }
}

/// What a connection was admitted as; gives its place back when dropped.
#[derive(Debug)]
struct Ticket {
    gate: Arc<Gate>,
    over_cap: bool,
}

impl Drop for Ticket {
    fn drop(&mut self) {
        let counter = if self.over_cap { &self.gate.refusing } else { &self.gate.open };
        counter.fetch_sub(1, Ordering::AcqRel);
    }
}

/// One process's connection policy: the options, and the count the cap is checked against
/// (shared by clones, so the gRPC and REST servers of one process count together).
#[derive(Debug, Clone)]
pub struct Connections {
    options: ConnectionOptions,
    gate: Arc<Gate>,
}

impl Default for Connections {
    fn default() -> Self {
        Self::new(ConnectionOptions::default())
    }
}

impl Connections {
    /// A policy with these options and no connection open.
    pub fn new(options: ConnectionOptions) -> Self {
        let gate = Gate { max: options.max_connections.max(1), open: AtomicUsize::new(0), refusing: AtomicUsize::new(0) };
        Self { options, gate: Arc::new(gate) }
    }

    /// The options.
    pub fn options(&self) -> &ConnectionOptions {
        &self.options
    }

    /// Connections open now under the cap (refusals not counted).
    pub fn open(&self) -> usize {
        self.gate.open.load(Ordering::Acquire)
    }

    /// Accepts from `listener` under this policy.
    pub fn acceptor(&self, listener: TcpListener) -> Acceptor {
        Acceptor { listener, connections: self.clone() }
    }

    fn admit(&self) -> Option<Ticket> {
        let gate = &self.gate;
        if Gate::take(&gate.open, gate.max) {
            return Some(Ticket { gate: gate.clone(), over_cap: false });
        }
        if Gate::take(&gate.refusing, gate.max_refusing()) {
            crate::api::metrics::record_connection_refused("over-cap");
            return Some(Ticket { gate: gate.clone(), over_cap: true });
        }
        crate::api::metrics::record_connection_refused("closed");
        None
    }
}

/// Accepts TCP connections as [`Conn`]s: admitted or refused by the cap, with `TCP_NODELAY`
/// (Nagle's algorithm would hold a small reply for tens of ms) and the preface deadline.
#[derive(Debug)]
pub struct Acceptor {
    listener: TcpListener,
    connections: Connections,
}

impl Acceptor {
    /// The next connection. Accept errors (a client that reset before it was accepted, or the
    /// process out of file descriptors) are logged and waited out, never returned: the server
    /// keeps serving the connections it has.
    pub async fn accept(&self) -> Conn<TcpStream> {
        loop {
            let (tcp, peer) = match self.listener.accept().await {
                Ok(c) => c,
                Err(e) => {
                    if !matches!(e.kind(), io::ErrorKind::ConnectionAborted | io::ErrorKind::ConnectionReset) {
                        tracing::warn!(error = %e, "accepting a connection failed; retrying in 50 ms");
                        tokio::time::sleep(Duration::from_millis(50)).await;
                    }
                    continue;
                }
            };
            let Some(ticket) = self.connections.admit() else {
                tracing::debug!(%peer, "connection closed at once: over the cap and its refusal reserve");
                continue;
            };
            if let Err(e) = tcp.set_nodelay(true) {
                tracing::debug!(%peer, error = %e, "cannot set TCP_NODELAY");
            }
            let local = tcp.local_addr().ok();
            let linger = if ticket.over_cap { REFUSAL_LINGER } else { self.connections.options.preface_timeout };
            return Conn {
                io: tcp,
                info: ConnInfo { local_addr: local, remote_addr: Some(peer), over_cap: ticket.over_cap },
                owed: if ticket.over_cap { usize::MAX } else { PREFACE_BYTES },
                deadline: Some(Box::pin(tokio::time::sleep(linger))),
                _ticket: ticket,
            };
        }
    }

    /// The connections as a stream, for tonic's `serve_with_incoming_shutdown`.
    pub fn into_stream(self) -> impl futures::Stream<Item = io::Result<Conn<TcpStream>>> + Send + 'static {
        futures::stream::unfold(self, |a| async move {
            let conn = a.accept().await;
            Some((Ok(conn), a))
        })
    }
}

/// What a server knows of a connection: its addresses and whether it came in over the cap
/// (the gRPC server finds it in each request's extensions).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ConnInfo {
    /// The server's address of the connection.
    pub local_addr: Option<SocketAddr>,
    /// The client's address.
    pub remote_addr: Option<SocketAddr>,
    /// Accepted over the cap: every request on it is refused.
    pub over_cap: bool,
}

/// An accepted connection: reads fail with `TimedOut` once its deadline passes while it still
/// owes bytes (the preface, for an admitted connection; for ever, for one over the cap, which
/// is how a refusal ends), and its place under the cap is given back when it is dropped.
#[derive(Debug)]
pub struct Conn<IO> {
    io: IO,
    info: ConnInfo,
    owed: usize,
    deadline: Option<Pin<Box<Sleep>>>,
    _ticket: Ticket,
}

impl<IO> Conn<IO> {
    /// Its addresses, and whether it came in over the cap.
    pub fn info(&self) -> ConnInfo {
        self.info
    }
}

impl<IO: AsyncRead + Unpin> AsyncRead for Conn<IO> {
    fn poll_read(self: Pin<&mut Self>, cx: &mut Context<'_>, buf: &mut ReadBuf<'_>) -> Poll<io::Result<()>> {
        let this = self.get_mut();
        if let Some(deadline) = &mut this.deadline {
            if deadline.as_mut().poll(cx).is_ready() {
                this.deadline = None;
                this.owed = usize::MAX;
                if !this.info.over_cap {
                    crate::api::metrics::record_connection_refused("preface-timeout");
                }
            }
        }
        if this.owed == usize::MAX && this.deadline.is_none() {
            return Poll::Ready(Err(io::Error::new(io::ErrorKind::TimedOut, "connection deadline passed")));
        }
        let before = buf.filled().len();
        ready!(Pin::new(&mut this.io).poll_read(cx, buf))?;
        let read = buf.filled().len() - before;
        if this.owed != usize::MAX {
            this.owed = this.owed.saturating_sub(read);
            if this.owed == 0 {
                this.deadline = None;
            }
        }
        Poll::Ready(Ok(()))
    }
}

impl<IO: AsyncWrite + Unpin> AsyncWrite for Conn<IO> {
    fn poll_write(self: Pin<&mut Self>, cx: &mut Context<'_>, buf: &[u8]) -> Poll<io::Result<usize>> {
        Pin::new(&mut self.get_mut().io).poll_write(cx, buf)
    }

    fn poll_flush(self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        Pin::new(&mut self.get_mut().io).poll_flush(cx)
    }

    fn poll_shutdown(self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        Pin::new(&mut self.get_mut().io).poll_shutdown(cx)
    }

    fn poll_write_vectored(
        self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        bufs: &[io::IoSlice<'_>],
    ) -> Poll<io::Result<usize>> {
        Pin::new(&mut self.get_mut().io).poll_write_vectored(cx, bufs)
    }

    fn is_write_vectored(&self) -> bool {
        self.io.is_write_vectored()
    }
}

impl tonic::transport::server::Connected for Conn<TcpStream> {
    type ConnectInfo = ConnInfo;

    fn connect_info(&self) -> ConnInfo {
        self.info
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tokio::io::{AsyncReadExt, AsyncWriteExt};

    async fn pair(connections: &Connections) -> (Acceptor, SocketAddr) {
        let listener = TcpListener::bind("127.0.0.1:0").await.unwrap();
        let addr = listener.local_addr().unwrap();
        (connections.acceptor(listener), addr)
    }

    #[tokio::test]
    async fn the_cap_counts_over_every_acceptor_and_frees_a_place_on_drop() {
        let connections = Connections::new(ConnectionOptions { max_connections: 2, ..ConnectionOptions::default() });
        let (a, addr_a) = pair(&connections).await;
        let (b, addr_b) = pair(&connections).await;
        let _c1 = TcpStream::connect(addr_a).await.unwrap();
        let _c2 = TcpStream::connect(addr_b).await.unwrap();
        let first = a.accept().await;
        let second = b.accept().await;
        assert!(!first.info().over_cap && !second.info().over_cap);
        assert_eq!(connections.open(), 2);
        let _c3 = TcpStream::connect(addr_a).await.unwrap();
        let third = a.accept().await;
        assert!(third.info().over_cap, "a third connection over both ports is over a cap of 2");
        assert_eq!(connections.open(), 2, "a refusal does not count under the cap");
        drop(first);
        assert_eq!(connections.open(), 1);
        let _c4 = TcpStream::connect(addr_b).await.unwrap();
        assert!(!b.accept().await.info().over_cap, "the dropped connection's place is free again");
    }

    #[tokio::test]
    async fn past_the_refusal_reserve_connections_are_closed_at_once() {
        let connections = Connections::new(ConnectionOptions { max_connections: 1, ..ConnectionOptions::default() });
        let reserve = connections.gate.max_refusing();
        let (a, addr) = pair(&connections).await;
        let mut clients = Vec::new();
        let mut held = Vec::new();
        for _ in 0..1 + reserve {
            clients.push(TcpStream::connect(addr).await.unwrap());
            held.push(a.accept().await);
        }
        assert_eq!(held.iter().filter(|c| c.info().over_cap).count(), reserve);
        // One more: accepted and closed, so the client reads end-of-file; the acceptor waits on.
        let mut late = TcpStream::connect(addr).await.unwrap();
        let accepted = tokio::time::timeout(Duration::from_millis(300), a.accept()).await;
        assert!(accepted.is_err(), "no connection is handed over past the reserve");
        let mut byte = [0u8; 1];
        let n = tokio::time::timeout(Duration::from_secs(5), late.read(&mut byte)).await.unwrap();
        assert!(matches!(n, Ok(0) | Err(_)), "the late connection is closed: {n:?}");
    }

    #[tokio::test]
    async fn a_connection_that_sends_less_than_the_preface_in_time_fails_its_reads() {
        let options = ConnectionOptions { preface_timeout: Duration::from_millis(200), ..ConnectionOptions::default() };
        let connections = Connections::new(options);
        let (a, addr) = pair(&connections).await;

        // 10 bytes, then nothing: the read after them fails at the deadline.
        let mut slow = TcpStream::connect(addr).await.unwrap();
        slow.write_all(&[b'x'; 10]).await.unwrap();
        let mut conn = a.accept().await;
        let mut buf = [0u8; 64];
        assert_eq!(conn.read(&mut buf).await.unwrap(), 10);
        let e = tokio::time::timeout(Duration::from_secs(5), conn.read(&mut buf)).await.unwrap().unwrap_err();
        assert_eq!(e.kind(), io::ErrorKind::TimedOut);

        // The whole preface in time: the deadline is lifted, and a later read just waits.
        let mut prompt = TcpStream::connect(addr).await.unwrap();
        prompt.write_all(&[b'y'; PREFACE_BYTES]).await.unwrap();
        let mut conn = a.accept().await;
        let mut got = 0;
        while got < PREFACE_BYTES {
            got += conn.read(&mut buf).await.unwrap();
        }
        let later = tokio::time::timeout(Duration::from_millis(500), conn.read(&mut buf)).await;
        assert!(later.is_err(), "a connection past its preface may stay idle: {later:?}");
    }

    #[test]
    fn the_cap_is_fitted_to_the_open_file_limit() {
        let options = ConnectionOptions { max_connections: 4096, ..ConnectionOptions::default() };
        assert_eq!(options.fitted(1 << 20), (options, false));
        let (fitted, lowered) = options.fitted(1024);
        assert!(lowered);
        let refusals = fitted.max_connections as u64 / 16 + 16;
        assert!(fitted.max_connections as u64 + refusals + FD_RESERVE <= 1024, "{fitted:?}");
        assert!(fitted.max_connections > 800, "{fitted:?}");
        assert_eq!(options.fitted(10).0.max_connections, 1, "never below one");
    }

    #[test]
    fn the_soft_open_file_limit_is_raised_to_the_hard_one() {
        let Some(now) = raise_fd_limit().unwrap() else { return };
        let (soft, hard) = rlimit::Resource::NOFILE.get().unwrap();
        assert_eq!(soft, now);
        // macOS caps the soft limit below an unlimited hard one; elsewhere they are equal.
        assert!(soft == hard || cfg!(target_os = "macos"), "soft {soft}, hard {hard}");
    }
}
