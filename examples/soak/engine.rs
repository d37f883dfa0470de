//! The soak test's engine: many sessions stepping at a fixed rate over StepStream while sweeps run, reported per interval and judged.
//!
//! Used by `examples/soak`, both for the documented long run and for the 30-second version
//! that the test command runs (`scripts/test-all.sh`). Everything is loopback and bounded by `duration`: the server
//! runs in this process on port 0 with a short idle TTL, so that abandoned sessions are
//! evicted during the run and memory can be seen to stay flat.
//!
//! Load, all at once for `duration`:
//! - `sessions` controller sessions, each on its own gRPC `StepStream`, one step every
//!   `1/rate_hz` s (lock-step: the next request waits for the tick and the reply), replaying
//!   the paper mission's measurements and reset every 100 steps (one 10-s mission);
//! - sweeps of `sweep_missions` paper missions back to back over gRPC `RunSweep`;
//! - churn over REST: a session created and stepped once every `churn_every`, then abandoned
//!   for the idle-TTL evictor;
//! - a `/metrics` scrape per report interval (sessions gauge, evictions counter).

#![allow(dead_code)]

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use hdrhistogram::Histogram;
use payload_mpc::api::grpc::pb::{self, controller_client::ControllerClient};
use payload_mpc::server::{self, ServerOptions};
use payload_mpc::service::{run_mission, Limits, MissionSpec, Service, WorkLimits};
use tokio::net::TcpListener;
use tokio::sync::mpsc;
use tokio_stream::wrappers::ReceiverStream;
use tonic::transport::{Channel, Endpoint};

/// What to run.
#[derive(Debug, Clone)]
pub struct SoakConfig {
    /// How long the load runs.
    pub duration: Duration,
    /// Sessions stepping at once.
    pub sessions: usize,
    /// Steps per second per session.
    pub rate_hz: f64,
    /// Missions per sweep (0: no sweeps).
    pub sweep_missions: usize,
    /// Seconds of flight per sweep mission.
    pub sweep_mission_s: f64,
    /// One abandoned REST session per this interval (`None`: no churn).
    pub churn_every: Option<Duration>,
    /// Idle TTL of the server's sessions.
    pub idle_ttl: Duration,
    /// Length of one report interval.
    pub report_every: Duration,
    /// gRPC channels the stepping sessions share (streams are multiplexed over them).
    pub channels: usize,
    /// Keep the sessions in this store file, with `serve`'s default durability (every change
    /// journalled before its reply, checkpointed every second); `None` keeps them in memory
    /// (`serve --ephemeral`).
    pub store: Option<std::path::PathBuf>,
}

impl SoakConfig {
    /// The load: 256 sessions at 100 Hz while sweeps run, for `duration`.
    pub fn standard(duration: Duration) -> Self {
        Self {
            duration,
            sessions: 256,
            rate_hz: 100.0,
            sweep_missions: 16,
            sweep_mission_s: 5.0,
            churn_every: Some(Duration::from_millis(100)),
            idle_ttl: Duration::from_secs(3),
            report_every: Duration::from_secs(10),
            channels: 8,
            store: None,
        }
    }
}

/// One report interval.
#[derive(Debug, Clone)]
pub struct Interval {
    /// End of the interval since the start (s).
    pub t_s: f64,
    /// Steps answered in it.
    pub steps: u64,
    /// Step latency percentiles and maximum (µs, client-side round trip).
    pub p50_us: f64,
    /// 99th percentile (µs).
    pub p99_us: f64,
    /// Largest (µs).
    pub max_us: f64,
    /// Errors so far (transport errors, rejected steps, failed sweep items).
    pub errors: u64,
    /// Ticks a session missed because its previous step was still out, so far.
    pub missed_ticks: u64,
    /// Resident memory of this process (KiB), when readable.
    pub rss_kib: Option<u64>,
    /// Live sessions (the server's gauge).
    pub sessions: Option<f64>,
    /// Sessions evicted so far (the server's counter).
    pub evicted: Option<f64>,
    /// Sweep missions completed so far.
    pub sweep_missions: u64,
}

/// The whole run.
#[derive(Debug, Clone)]
pub struct SoakReport {
    /// One entry per report interval, in order.
    pub intervals: Vec<Interval>,
    /// Steps answered in all.
    pub steps: u64,
    /// Steps asked for at the nominal rate (sessions × rate × duration).
    pub nominal_steps: u64,
    /// Errors in all; must be 0.
    pub errors: u64,
    /// The first few error messages.
    pub error_samples: Vec<String>,
    /// Largest step latency of the run (µs).
    pub max_us: f64,
    /// Sweep missions completed.
    pub sweep_missions: u64,
    /// Sessions evicted by the server.
    pub evicted: f64,
    /// Fewest steps any one stepping session made.
    pub min_session_steps: u64,
}

impl SoakReport {
    /// What went wrong in a run of `cfg`, one sentence each; empty when the run passes.
    ///
    /// Only what must hold whatever the machine's speed is judged (shared machines): no
    /// errors; every interval answered steps (no stall) and no step took 5 s; every session
    /// made at least a tenth of its nominal steps; sweeps completed when there were any;
    /// abandoned sessions were evicted, so the live count stayed within the stepping sessions
    /// plus twice the churned ones one idle TTL keeps alive; and resident memory grew by at
    /// most `max_rss_growth` after warm-up. Latencies are reported, not judged.
    pub fn failures(&self, cfg: &SoakConfig, max_rss_growth: f64) -> Vec<String> {
        let mut out = Vec::new();
        if self.errors > 0 {
            out.push(format!("{} errors, among them {:?}", self.errors, self.error_samples));
        }
        let expected = (cfg.duration.as_secs_f64() / cfg.report_every.as_secs_f64()).ceil() as usize;
        if self.intervals.len() < expected {
            out.push(format!("{} report intervals, expected {expected}", self.intervals.len()));
        }
        for i in &self.intervals {
            if i.steps == 0 {
                out.push(format!("no step answered in the interval ending at {:.1} s: a stall", i.t_s));
            }
        }
        if self.max_us >= 5e6 {
            out.push(format!("a step took {:.1} s: a stall", self.max_us / 1e6));
        }
        let nominal = cfg.rate_hz * cfg.duration.as_secs_f64();
        if (self.min_session_steps as f64) < 0.1 * nominal {
            out.push(format!(
                "a session made only {} steps, under a tenth of its nominal {nominal:.0}",
                self.min_session_steps
            ));
        }
        if cfg.sweep_missions > 0 && self.sweep_missions == 0 {
            out.push("no sweep mission completed".to_string());
        }
        if let Some(churn) = cfg.churn_every {
            // Churned sessions live about one TTL plus one eviction period.
            let churn_alive = (cfg.idle_ttl.as_secs_f64() + 2.0) / churn.as_secs_f64();
            let bound = cfg.sessions as f64 + 2.0 * churn_alive;
            for i in &self.intervals {
                match i.sessions {
                    Some(live) if live > bound => {
                        out.push(format!("{live} sessions alive at {:.1} s, bound {bound}", i.t_s))
                    }
                    None => out.push(format!("the sessions gauge was not scraped at {:.1} s", i.t_s)),
                    Some(_) => {}
                }
            }
            // Every session abandoned more than a TTL (plus an eviction period) before the
            // end should be gone; 40 % of them is the floor (the churn itself slows on a loaded
            // machine).
            let due = (cfg.duration.as_secs_f64() - cfg.idle_ttl.as_secs_f64() - 2.0) / churn.as_secs_f64();
            if due > 0.0 && self.evicted < 0.4 * due {
                out.push(format!("only {} abandoned sessions evicted, expected at least {:.0}", self.evicted, 0.4 * due));
            }
        }
        if let Some(growth) = self.rss_growth() {
            if growth > max_rss_growth {
                out.push(format!(
                    "resident memory grew {:.1} % after warm-up, more than {:.1} %",
                    100.0 * growth,
                    100.0 * max_rss_growth
                ));
            }
        }
        out
    }

    /// Growth of resident memory over the run after warm-up (the first third): the last
    /// interval's RSS over the smallest RSS after warm-up, as a fraction.
    pub fn rss_growth(&self) -> Option<f64> {
        let warm = self.intervals.len() / 3;
        let after: Vec<u64> = self.intervals[warm..].iter().filter_map(|i| i.rss_kib).collect();
        let (first, last) = (*after.iter().min()?, *after.last()?);
        Some(last as f64 / first as f64 - 1.0)
    }
}

/// Shared counters of the load tasks.
struct Counters {
    steps: AtomicU64,
    errors: AtomicU64,
    missed: AtomicU64,
    sweep_missions: AtomicU64,
    /// Latencies of the current interval (µs), in a fixed-size histogram (1 µs to 100 s,
    /// 3 significant digits) so the soak's own memory does not grow with its load; reset at
    /// each report.
    latencies: Mutex<Histogram<u64>>,
    /// The first few errors, for the report.
    error_samples: Mutex<Vec<String>>,
}

impl Counters {
    fn new() -> Self {
        Self {
            steps: AtomicU64::new(0),
            errors: AtomicU64::new(0),
            missed: AtomicU64::new(0),
            sweep_missions: AtomicU64::new(0),
            latencies: Mutex::new(Histogram::new_with_bounds(1, 100_000_000, 3).expect("valid histogram bounds")),
            error_samples: Mutex::new(Vec::new()),
        }
    }

    fn error(&self, what: String) {
        self.errors.fetch_add(1, Ordering::Relaxed);
        let mut samples = self.error_samples.lock().unwrap();
        if samples.len() < 10 {
            samples.push(what);
        }
    }
}

/// The measured outputs of the paper mission flown once by the default controller.
fn paper_measurements() -> Arc<Vec<Vec<f64>>> {
    let result = run_mission(&MissionSpec::paper()).expect("the paper mission flies");
    Arc::new(result.samples.iter().map(|s| s.measured.as_slice().to_vec()).collect())
}

/// The `q` quantile of `h` (µs), NaN when empty.
fn quantile(h: &Histogram<u64>, q: f64) -> f64 {
    if h.is_empty() {
        f64::NAN
    } else {
        h.value_at_quantile(q) as f64
    }
}

/// Resident memory of this process (KiB).
pub fn rss_kib() -> Option<u64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    status.lines().find(|l| l.starts_with("VmRSS:"))?.split_whitespace().nth(1)?.parse().ok()
}

/// `message` as a call on a session: its secret and id as metadata, as a client sends them.
fn on_session<T>(id: &str, secret: &str, message: T) -> tonic::Request<T> {
    let mut r = tonic::Request::new(message);
    // The server made both (hex, and an id of visible ASCII): they are valid metadata.
    if let (Ok(secret), Ok(id)) = (secret.parse(), id.parse()) {
        r.metadata_mut().insert("x-session-secret", secret);
        r.metadata_mut().insert("x-session-id", id);
    }
    r
}

/// One stepping session: a stream, a tick, replayed measurements; returns its step count.
async fn stepper(
    mut client: ControllerClient<Channel>,
    measured: Arc<Vec<Vec<f64>>>,
    period: Duration,
    end: Instant,
    counters: Arc<Counters>,
) -> u64 {
    let (id, secret) = match client.create_session(pb::CreateSessionRequest::default()).await {
        Ok(r) => {
            let info = r.into_inner();
            (info.id, info.secret)
        }
        Err(e) => {
            counters.error(format!("create: {e}"));
            return 0;
        }
    };
    let (tx, rx) = mpsc::channel(2);
    let mut replies = match client.step_stream(on_session(&id, &secret, ReceiverStream::new(rx))).await {
        Ok(r) => r.into_inner(),
        Err(e) => {
            counters.error(format!("open stream: {e}"));
            return 0;
        }
    };
    let mut tick = tokio::time::interval(period);
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    let (mut k, mut done) = (0u64, 0u64);
    let mut last_tick = Instant::now();
    loop {
        let at = tick.tick().await.into_std();
        if at >= end {
            break;
        }
        // A tick later than one period after the last means ticks were skipped.
        let skipped = ((at - last_tick).as_secs_f64() / period.as_secs_f64()).round() as u64;
        if done > 0 && skipped > 1 {
            counters.missed.fetch_add(skipped - 1, Ordering::Relaxed);
        }
        last_tick = at;
        if k == 100 {
            if let Err(e) = client.reset_session(on_session(&id, &secret, pb::SessionRef { session_id: id.clone() })).await {
                counters.error(format!("reset: {e}"));
                break;
            }
            k = 0;
        }
        let request = pb::StepRequest {
            session_id: id.clone(),
            k,
            outputs: measured[k as usize % measured.len()].clone(),
            ..Default::default()
        };
        let sent = Instant::now();
        if tx.send(request).await.is_err() {
            counters.error("stream closed by the server".into());
            break;
        }
        match replies.message().await {
            Ok(Some(r)) if r.error_code.is_none() && r.k == k && r.u.len() == 4 => {
                let us = sent.elapsed().as_micros().min(u128::from(u64::MAX)) as u64;
                counters.latencies.lock().unwrap().saturating_record(us.max(1));
                counters.steps.fetch_add(1, Ordering::Relaxed);
                k += 1;
                done += 1;
            }
            Ok(Some(r)) => {
                counters.error(format!("step {k}: {:?} {:?}", r.error_code, r.error));
                break;
            }
            Ok(None) => {
                counters.error(format!("step {k}: stream ended"));
                break;
            }
            Err(e) => {
                counters.error(format!("step {k}: {e}"));
                break;
            }
        }
    }
    drop(tx);
    let _ = client.delete_session(on_session(&id, &secret, pb::SessionRef { session_id: id.clone() })).await;
    done
}

/// Sweeps back to back until `end`; the last one may finish after it.
async fn sweeper(mut client: ControllerClient<Channel>, cfg: SoakConfig, end: Instant, counters: Arc<Counters>) {
    let mission = format!("{{\"duration\": {}}}", cfg.sweep_mission_s);
    while Instant::now() < end {
        let request = pb::RunSweepRequest { missions_json: vec![mission.clone(); cfg.sweep_missions], include_trajectories: false, ..Default::default() };
        let mut events = match client.run_sweep(request).await {
            Ok(r) => r.into_inner(),
            Err(e) => {
                counters.error(format!("sweep start: {e}"));
                return;
            }
        };
        loop {
            match events.message().await {
                Ok(Some(pb::SweepEvent { event: Some(pb::sweep_event::Event::Item(item)) })) => {
                    if item.result.as_ref().is_some_and(|r| r.termination == "completed") {
                        counters.sweep_missions.fetch_add(1, Ordering::Relaxed);
                    } else {
                        counters.error(format!("sweep item {}: {:?}", item.index, item.error));
                    }
                }
                Ok(Some(_)) => {}
                Ok(None) => break,
                Err(e) => {
                    counters.error(format!("sweep: {e}"));
                    return;
                }
            }
        }
    }
}

/// Creates a REST session, steps it once and abandons it, every `every` until `end`.
async fn churner(http: reqwest::Client, base: String, every: Duration, end: Instant, counters: Arc<Counters>) {
    let mut tick = tokio::time::interval(every);
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    while tick.tick().await.into_std() < end {
        let created = http.post(format!("{base}/v1/sessions")).json(&serde_json::json!({})).send().await;
        let (id, secret) = match created {
            Ok(r) if r.status() == 201 => match r.json::<serde_json::Value>().await {
                Ok(v) => {
                    let text = |key: &str| v[key].as_str().unwrap_or_default().to_string();
                    (text("id"), text("secret"))
                }
                Err(e) => {
                    counters.error(format!("churn create body: {e}"));
                    continue;
                }
            },
            Ok(r) => {
                counters.error(format!("churn create: HTTP {}", r.status()));
                continue;
            }
            Err(e) => {
                counters.error(format!("churn create: {e}"));
                continue;
            }
        };
        let step = serde_json::json!({"k": 0, "outputs": [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]});
        match http.post(format!("{base}/v1/sessions/{id}/step")).header("x-session-secret", secret).json(&step).send().await {
            Ok(r) if r.status() == 200 => {}
            Ok(r) => counters.error(format!("churn step: HTTP {}", r.status())),
            Err(e) => counters.error(format!("churn step: {e}")),
        }
    }
}

/// Reads a sample's value from Prometheus text (`name value` or `name{...} value`).
fn scrape_value(text: &str, name: &str) -> Option<f64> {
    text.lines()
        .filter(|l| !l.starts_with('#'))
        .find(|l| l.split([' ', '{']).next() == Some(name))
        .and_then(|l| l.rsplit(' ').next())
        .and_then(|v| v.parse().ok())
}

/// Runs the soak and returns its report; `on_interval` sees each interval as it closes.
pub async fn run(cfg: SoakConfig, mut on_interval: impl FnMut(&Interval)) -> SoakReport {
    let measured = paper_measurements();
    let g = TcpListener::bind("127.0.0.1:0").await.expect("bind gRPC");
    let h = TcpListener::bind("127.0.0.1:0").await.expect("bind HTTP");
    let (grpc, http) = (g.local_addr().unwrap(), h.local_addr().unwrap());
    let limits = Limits { idle_ttl: cfg.idle_ttl, ..Limits::default() };
    let service = match &cfg.store {
        None => Service::new(limits, WorkLimits::default()),
        Some(path) => Service::durable(limits, WorkLimits::default(), server::TokioClock, path)
            .unwrap_or_else(|e| panic!("opening the store {}: {e}", path.display())),
    };
    let options = ServerOptions { evict_every: Some(Duration::from_secs(1)), ..ServerOptions::default() };
    let (stop_tx, stop_rx) = tokio::sync::oneshot::channel::<()>();
    let server = tokio::spawn(server::run(g, h, service, options, async move {
        let _ = stop_rx.await;
    }));

    let mut channels = Vec::new();
    for _ in 0..cfg.channels.max(1) {
        let endpoint = Endpoint::from_shared(format!("http://{grpc}")).unwrap().tcp_nodelay(true);
        channels.push(endpoint.connect().await.expect("connect"));
    }
    let counters = Arc::new(Counters::new());
    let start = Instant::now();
    let end = start + cfg.duration;
    let period = Duration::from_secs_f64(1.0 / cfg.rate_hz);
    let steppers: Vec<_> = (0..cfg.sessions)
        .map(|i| {
            let client = ControllerClient::new(channels[i % channels.len()].clone());
            tokio::spawn(stepper(client, measured.clone(), period, end, counters.clone()))
        })
        .collect();
    let sweeps = (cfg.sweep_missions > 0)
        .then(|| tokio::spawn(sweeper(ControllerClient::new(channels[0].clone()), cfg.clone(), end, counters.clone())));
    let base = format!("http://{http}");
    let rest = reqwest::Client::new();
    let churn = cfg.churn_every.map(|every| tokio::spawn(churner(rest.clone(), base.clone(), every, end, counters.clone())));

    let mut intervals = Vec::new();
    let mut last_steps = 0;
    let mut next = start + cfg.report_every;
    loop {
        tokio::time::sleep_until(next.min(end).into()).await;
        let lat = {
            let mut h = counters.latencies.lock().unwrap();
            let snapshot = h.clone();
            h.reset();
            snapshot
        };
        let metrics = match rest.get(format!("{base}/metrics")).send().await {
            Ok(r) => r.text().await.ok(),
            Err(_) => None,
        };
        let steps = counters.steps.load(Ordering::Relaxed);
        let interval = Interval {
            t_s: start.elapsed().as_secs_f64(),
            steps: steps - last_steps,
            p50_us: quantile(&lat, 0.50),
            p99_us: quantile(&lat, 0.99),
            max_us: if lat.is_empty() { f64::NAN } else { lat.max() as f64 },
            errors: counters.errors.load(Ordering::Relaxed),
            missed_ticks: counters.missed.load(Ordering::Relaxed),
            rss_kib: rss_kib(),
            sessions: metrics.as_deref().and_then(|m| scrape_value(m, "payload_mpc_sessions")),
            evicted: metrics.as_deref().and_then(|m| scrape_value(m, "payload_mpc_sessions_evicted_total")),
            sweep_missions: counters.sweep_missions.load(Ordering::Relaxed),
        };
        last_steps = steps;
        on_interval(&interval);
        intervals.push(interval);
        if next >= end {
            break;
        }
        next += cfg.report_every;
    }

    let mut min_session_steps = u64::MAX;
    for t in steppers {
        min_session_steps = min_session_steps.min(t.await.unwrap_or(0));
    }
    if let Some(t) = churn {
        let _ = t.await;
    }
    if let Some(t) = sweeps {
        let _ = t.await;
    }
    let _ = stop_tx.send(());
    let _ = server.await;
    let errors = counters.errors.load(Ordering::Relaxed);
    let error_samples = counters.error_samples.lock().unwrap().clone();
    SoakReport {
        steps: counters.steps.load(Ordering::Relaxed),
        nominal_steps: (cfg.sessions as f64 * cfg.rate_hz * cfg.duration.as_secs_f64()) as u64,
        errors,
        error_samples,
        max_us: intervals.iter().map(|i| i.max_us).filter(|v| v.is_finite()).fold(0.0, f64::max),
        sweep_missions: counters.sweep_missions.load(Ordering::Relaxed),
        evicted: intervals.iter().filter_map(|i| i.evicted).fold(0.0, f64::max),
        min_session_steps: if cfg.sessions == 0 { 0 } else { min_session_steps },
        intervals,
    }
}

/// A table header for [`format_interval`].
pub const HEADER: &str =
    "   t (s)    steps    p50 µs    p99 µs    max µs  errors  missed    RSS MiB  sessions  evicted  sweep missions";

/// One line of the interval table.
pub fn format_interval(i: &Interval) -> String {
    let opt = |v: Option<f64>| v.map_or_else(|| "-".to_string(), |v| format!("{v:.0}"));
    format!(
        "{:8.1} {:8} {:9.0} {:9.0} {:9.0} {:7} {:7} {:10.1} {:>9} {:>8} {:>15}",
        i.t_s,
        i.steps,
        i.p50_us,
        i.p99_us,
        i.max_us,
        i.errors,
        i.missed_ticks,
        i.rss_kib.map_or(f64::NAN, |k| k as f64 / 1024.0),
        opt(i.sessions),
        opt(i.evicted),
        i.sweep_missions
    )
}
