//! Runs both transports over one service until a shutdown signal, then drains them.
//!
//! Listeners come from outside (so tests bind port 0), and one shutdown future stops both
//! servers: each stops accepting, finishes its in-flight requests, and returns.

use std::future::Future;
use std::time::Duration;

use tokio::net::TcpListener;
use tokio::sync::watch;

use crate::api::conn::{ConnectionOptions, Connections};
use crate::api::grpc::{self, GrpcOptions};
use crate::api::rest::{self, RestOptions};
use crate::service::Service;

/// How often buffered histogram samples are folded into the Prometheus registry.
const METRICS_UPKEEP: Duration = Duration::from_secs(5);

/// Everything the server needs besides its listeners and its service.
#[derive(Debug, Clone, Default)]
pub struct ServerOptions {
    /// gRPC transport options (auth, message size, stream idle timeout, concurrency).
    pub grpc: GrpcOptions,
    /// REST transport options (auth, body size, concurrency, timeout).
    pub rest: RestOptions,
    /// How often idle sessions are looked for; `None` = a tenth of the idle TTL, at least 1 s.
    pub evict_every: Option<Duration>,
    /// Serve both transports over TLS with this identity (`--tls-cert`, `--tls-key`).
    pub tls: Option<crate::api::tls::TlsIdentity>,
    /// Longest wait for in-flight requests after the shutdown signal; then the remaining
    /// connections are closed. `None` = [`DEFAULT_DRAIN_TIMEOUT`].
    pub drain_timeout: Option<Duration>,
    /// The connection cap (over both ports together) and the preface and header-read
    /// timeouts ([`crate::api::conn`]).
    pub connections: ConnectionOptions,
}

/// Default drain time after a shutdown signal: long enough for any step or mission request,
/// short enough that a client holding a half-sent request (or a long sweep call) cannot keep
/// the process alive past a supervisor's kill timeout (Kubernetes sends SIGKILL after 30 s).
pub const DEFAULT_DRAIN_TIMEOUT: Duration = Duration::from_secs(25);

/// Serves gRPC on `grpc_listener` and HTTP on `http_listener` until `shutdown` completes, then
/// drains in-flight requests on both (for at most the drain timeout: connections still open
/// then are closed, their requests unanswered, as after a crash), cancels the sweeps still
/// running, and returns. Idle sessions are evicted in the background.
pub async fn run(
    grpc_listener: TcpListener,
    http_listener: TcpListener,
    service: Service,
    options: ServerOptions,
    shutdown: impl Future<Output = ()> + Send + 'static,
) -> std::io::Result<()> {
    for (transport, token) in [("grpc", &options.grpc.auth_token), ("rest", &options.rest.auth_token)] {
        if let Some(t) = token {
            crate::api::auth::validate_token(t).map_err(|why| {
                std::io::Error::new(std::io::ErrorKind::InvalidInput, format!("the {transport} auth token {why}"))
            })?;
        }
    }
    let (stop_tx, stop_rx) = watch::channel(false);
    let stopped = |mut rx: watch::Receiver<bool>| async move {
        // An error means the sender is gone, which also means stop.
        let _ = rx.wait_for(|s| *s).await;
    };

    let ttl = service.sessions.limits().idle_ttl;
    let every = options.evict_every.unwrap_or_else(|| (ttl / 10).max(Duration::from_secs(1)));
    let sessions = service.sessions.clone();
    let evictor = tokio::spawn({
        let stop = stopped(stop_rx.clone());
        async move {
            let mut tick = tokio::time::interval(every);
            tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
            // Histogram samples are buffered until the recorder's upkeep drains them; with no
            // scraper calling /metrics the buffers would grow for the life of the server.
            let mut upkeep = tokio::time::interval(METRICS_UPKEEP);
            upkeep.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
            tokio::pin!(stop);
            loop {
                tokio::select! {
                    _ = &mut stop => break,
                    _ = tick.tick() => {
                        let gone = sessions.evict_idle();
                        if gone > 0 {
                            tracing::info!(evicted = gone, "idle sessions evicted");
                            crate::api::metrics::record_evictions(gone);
                        }
                    }
                    _ = upkeep.tick() => crate::api::metrics::prometheus().run_upkeep(),
                }
            }
        }
    });

    // One count for both ports: they share the process's file descriptors.
    let connections = Connections::new(options.connections);
    let mut grpc_options = options.grpc.clone();
    grpc_options.tls = grpc_options.tls.or_else(|| options.tls.clone());
    let grpc_task = tokio::spawn({
        let (service, connections, stop) = (service.clone(), connections.clone(), stopped(stop_rx.clone()));
        async move { grpc::serve_with(grpc_listener, service, grpc_options, &connections, stop).await }
    });
    let jobs = service.jobs.clone();
    let app = rest::router(service, options.rest.clone());
    let http_task = tokio::spawn({
        let (tls, stop) = (options.tls.clone(), stopped(stop_rx.clone()));
        async move { rest::serve_with(http_listener, app, &connections, tls.as_ref(), stop).await }
    });

    shutdown.await;
    let drain = options.drain_timeout.unwrap_or(DEFAULT_DRAIN_TIMEOUT);
    tracing::info!(timeout_s = drain.as_secs_f64(), "shutting down: draining in-flight requests");
    let _ = stop_tx.send(true);
    let (grpc_abort, http_abort) = (grpc_task.abort_handle(), http_task.abort_handle());
    let drained = tokio::time::timeout(drain, async { tokio::join!(grpc_task, http_task) }).await;
    let _ = evictor.await;
    match drained {
        Ok((g, h)) => {
            g.map_err(std::io::Error::other)?.map_err(std::io::Error::other)?;
            h.map_err(std::io::Error::other)??;
        }
        Err(_) => {
            // A client that never finishes its request (or a long sweep call) would otherwise
            // hold the process forever. Every acknowledged step is already durable; the
            // unanswered ones are retried by their clients, as after a crash.
            tracing::warn!(timeout_s = drain.as_secs_f64(), "drain timed out: closing the connections still open");
            grpc_abort.abort();
            http_abort.abort();
        }
    }
    // No one can fetch a sweep's results once the servers are down (a `RunSweep` still
    // streaming was given the drain time): the ones still running stop at their next chunk.
    let cancelled = jobs.cancel_all();
    if cancelled > 0 {
        tracing::info!(sweeps = cancelled, "sweeps still running cancelled at shutdown");
    }
    Ok(())
}

/// The runtime's clock for session idle times: it follows tokio's paused time in tests, and is
/// the monotonic wall clock otherwise.
#[derive(Debug, Clone, Copy, Default)]
pub struct TokioClock;

impl crate::service::Clock for TokioClock {
    fn now(&self) -> std::time::Instant {
        tokio::time::Instant::now().into_std()
    }
}

/// Completes on SIGINT (Ctrl-C) or SIGTERM.
pub async fn shutdown_signal() {
    let ctrl_c = async {
        let _ = tokio::signal::ctrl_c().await;
    };
    #[cfg(unix)]
    let term = async {
        match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
            Ok(mut s) => {
                s.recv().await;
            }
            Err(_) => std::future::pending::<()>().await,
        }
    };
    #[cfg(not(unix))]
    let term = std::future::pending::<()>();
    tokio::select! {
        _ = ctrl_c => {},
        _ = term => {},
    }
}
