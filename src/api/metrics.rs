//! The process's Prometheus recorder and the metric names both transports record under.
//!
//! The recorder is installed once per process ([`prometheus`](crate::api::metrics::prometheus)); the REST adapter renders it at
//! `GET /metrics`. Both adapters record with the names below so that one dashboard covers
//! them, told apart by the `transport` label (`rest`, `grpc`, `grpc_stream`).
//!
//! Metric values are in base units (seconds), as Prometheus conventions ask; the buckets are
//! chosen for this controller, whose steps take microseconds to a few milliseconds.

use std::sync::OnceLock;
use std::time::Duration;

use metrics_exporter_prometheus::{Matcher, PrometheusBuilder, PrometheusHandle};

use crate::service::StepReply;

/// Histogram: wall time of one step as the transport sees it (decoded request to encoded
/// reply), seconds. Label `transport`.
pub const STEP_DURATION: &str = "payload_mpc_step_duration_seconds";
/// Histogram: the controller's own computation time of one step (its `solve_time_us`), seconds.
pub const SOLVE_TIME: &str = "payload_mpc_solve_time_seconds";
/// Counter: steps answered, by graded outcome. Label `status` (`optimal`, `softened`, …).
pub const STEP_STATUS: &str = "payload_mpc_step_status_total";
/// Counter: requests handled. Labels `transport`, `method` (operation name, e.g. `Step`) and
/// `code` (the HTTP status for REST, the gRPC code name for gRPC).
pub const REQUESTS: &str = "payload_mpc_requests_total";
/// Gauge: live controller sessions (set when scraped).
pub const SESSIONS: &str = "payload_mpc_sessions";
/// Counter: sessions evicted after their idle TTL.
pub const SESSIONS_EVICTED: &str = "payload_mpc_sessions_evicted_total";
/// Counter: connections refused or closed by [`crate::api::conn`]. Label `reason`: `over-cap`
/// (answered with a refusal), `closed` (over the cap and its refusal reserve: closed at once),
/// `preface-timeout` (too slow to send its first bytes).
pub const CONNECTIONS_REFUSED: &str = "payload_mpc_connections_refused_total";

/// Histogram bucket bounds (s): 1 µs to 1 s, roughly 1–2.5–5 per decade. A step is a few µs
/// on the closed-form path, hundreds of µs through Clarabel; the upper buckets catch stalls.
pub const LATENCY_BUCKETS: [f64; 19] = [
    1e-6, 2.5e-6, 5e-6, 1e-5, 2.5e-5, 5e-5, 1e-4, 2.5e-4, 5e-4, 1e-3, 2.5e-3, 5e-3, 1e-2, 2.5e-2, 5e-2, 0.1, 0.25, 0.5,
    1.0,
];

/// The process's Prometheus recorder, installed as the global `metrics` recorder on first use.
///
/// Idempotent and cheap after the first call; both transports call it before recording so
/// that nothing recorded early goes to the no-op recorder. If some other recorder was
/// installed first, the handle renders an empty registry (and a warning is logged).
pub fn prometheus() -> &'static PrometheusHandle {
    static HANDLE: OnceLock<PrometheusHandle> = OnceLock::new();
    HANDLE.get_or_init(|| {
        let builder = [STEP_DURATION, SOLVE_TIME].into_iter().fold(PrometheusBuilder::new(), |b, name| {
            b.set_buckets_for_metric(Matcher::Full(name.to_string()), &LATENCY_BUCKETS)
                .expect("the bucket list is not empty")
        });
        let recorder = builder.build_recorder();
        let handle = recorder.handle();
        if let Err(e) = metrics::set_global_recorder(recorder) {
            tracing::warn!("another metrics recorder is installed; /metrics will be empty: {e}");
        }
        describe();
        handle
    })
}

fn describe() {
    metrics::describe_histogram!(
        STEP_DURATION,
        metrics::Unit::Seconds,
        "Wall time of one controller step in the transport"
    );
    metrics::describe_histogram!(SOLVE_TIME, metrics::Unit::Seconds, "Controller computation time of one step");
    metrics::describe_counter!(STEP_STATUS, "Controller steps answered, by status");
    metrics::describe_counter!(REQUESTS, "Requests handled, by transport, method and result code");
    metrics::describe_gauge!(SESSIONS, "Live controller sessions");
    metrics::describe_counter!(SESSIONS_EVICTED, "Sessions evicted after their idle TTL");
    metrics::describe_counter!(CONNECTIONS_REFUSED, "Connections refused or closed by the connection limits, by reason");
}

/// Records `n` sessions evicted for idleness.
pub fn record_evictions(n: usize) {
    prometheus();
    metrics::counter!(SESSIONS_EVICTED).increment(n as u64);
}

/// Records one answered step: its transport-level duration, the controller's solve time and
/// its status. Call only for steps the controller answered (not for rejected ones).
pub fn record_step(transport: &'static str, elapsed: Duration, reply: &StepReply) {
    metrics::histogram!(STEP_DURATION, "transport" => transport).record(elapsed.as_secs_f64());
    let solve = reply.diagnostics.solve_time_us * 1e-6;
    if solve.is_finite() && solve >= 0.0 {
        metrics::histogram!(SOLVE_TIME).record(solve);
    }
    metrics::counter!(STEP_STATUS, "status" => reply.status.label()).increment(1);
}

/// Counts a connection refused or closed by the connection limits ([`CONNECTIONS_REFUSED`]).
pub fn record_connection_refused(reason: &'static str) {
    metrics::counter!(CONNECTIONS_REFUSED, "reason" => reason).increment(1);
}

/// Counts one handled request.
pub fn record_request(transport: &'static str, method: &'static str, code: String) {
    metrics::counter!(REQUESTS, "transport" => transport, "method" => method, "code" => code).increment(1);
}

/// Renders the registry in the Prometheus text format, after setting the sessions gauge to
/// `sessions` and running the recorder's upkeep (which drains histogram buffers; without an
/// exporter task nothing else would).
pub fn render(sessions: usize) -> String {
    let handle = prometheus();
    metrics::gauge!(SESSIONS).set(sessions as f64);
    handle.run_upkeep();
    handle.render()
}
