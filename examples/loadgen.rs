//! Load generator: step latency and throughput over gRPC (unary, stream) and REST, on loopback.
//!
//! Starts its own server on 127.0.0.1 port 0 (or targets `--grpc`/`--http` given) and measures,
//! in one process so the numbers are comparable: an in-process step (the baseline), gRPC unary
//! with one client, gRPC unary over 64 sessions, `StepStream` (lock-step and pipelined), REST
//! over 64 sessions, and the memory of idle sessions. Every loop is bounded in count and time.
//!
//! The gRPC scenarios then run again against the transport's floor: a bare tonic server in the
//! same process, with no layers, that answers every call at once from memory with a real step's
//! reply (same size). What the server adds above that floor is its own cost: the controller, the
//! session, the store and its layers.
//!
//! ```sh
//! cargo run --release --example loadgen            # all scenarios, ~1.5 minutes
//! cargo run --release --example loadgen -- --quick # a few seconds per scenario
//! ```

use std::sync::Arc;
use std::time::{Duration, Instant};

use payload_mpc::api::grpc::pb::{self, controller_client::ControllerClient};
use payload_mpc::server::{self, ServerOptions};
use payload_mpc::service::{run_mission, Limits, MissionSpec, Service, SessionConfig, Sessions, StepInput, WorkLimits};
use tokio::net::TcpListener;
use tonic::transport::{Channel, Endpoint};

/// The measured outputs of the paper mission flown once by the default controller. Every
/// session replays them as one 10-s mission (100 steps) and is then reset (or replaced) to fly
/// it again, so steps take the paths a real flight takes.
fn paper_measurements() -> Arc<Vec<Vec<f64>>> {
    let result = run_mission(&MissionSpec::paper()).expect("the paper mission flies");
    Arc::new(result.samples.iter().map(|s| s.measured.as_slice().to_vec()).collect())
}

static MEASURED: std::sync::OnceLock<Arc<Vec<Vec<f64>>>> = std::sync::OnceLock::new();

fn outputs_at(k: u64) -> Vec<f64> {
    let m = MEASURED.get_or_init(paper_measurements);
    m[(k as usize) % m.len()].clone()
}

/// Steps in one replayed mission.
const MISSION_STEPS: u64 = 100;

fn percentile(sorted: &[f64], p: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let i = ((p / 100.0) * (sorted.len() - 1) as f64).round() as usize;
    sorted[i.min(sorted.len() - 1)]
}

/// Prints one scenario's line; returns its p50 (µs) and rate (steps/s).
fn report(name: &str, mut lat_us: Vec<f64>, steps: usize, elapsed: Duration, baseline_p50: f64) -> (f64, f64) {
    lat_us.sort_by(|a, b| a.total_cmp(b));
    let p50 = percentile(&lat_us, 50.0);
    let rate = steps as f64 / elapsed.as_secs_f64();
    println!(
        "{name:40} {steps:>8} steps {rate:>10.0} steps/s   p50 {:>8.1} µs   p99 {:>8.1} µs   p50/in-process {:>6.1}×",
        p50,
        percentile(&lat_us, 99.0),
        p50 / baseline_p50
    );
    (p50, rate)
}

/// Waits for every per-session task and pools their latencies.
async fn join_latencies(tasks: Vec<tokio::task::JoinHandle<Vec<f64>>>) -> Vec<f64> {
    let mut all = Vec::new();
    for t in tasks {
        all.extend(t.await.unwrap());
    }
    all
}

fn rss_kib() -> Option<u64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmRSS:"))?;
    line.split_whitespace().nth(1)?.parse().ok()
}

async fn channel(addr: &str) -> Channel {
    Endpoint::from_shared(format!("http://{addr}")).unwrap().tcp_nodelay(true).connect().await.unwrap()
}

/// A session's id and secret.
type Key = (String, String);

async fn grpc_session(client: &mut ControllerClient<Channel>) -> Key {
    let info = client.create_session(pb::CreateSessionRequest::default()).await.unwrap().into_inner();
    (info.id, info.secret)
}

/// `message` as a call on the session `key`: its secret and id as metadata, as a client sends them.
fn on_session<T>((id, secret): &Key, message: T) -> tonic::Request<T> {
    let mut r = tonic::Request::new(message);
    r.metadata_mut().insert("x-session-secret", secret.parse().unwrap());
    r.metadata_mut().insert("x-session-id", id.parse().unwrap());
    r
}

fn session_ref(key: &Key) -> tonic::Request<pb::SessionRef> {
    on_session(key, pb::SessionRef { session_id: key.0.clone() })
}

fn grpc_step(id: &str, k: u64) -> pb::StepRequest {
    pb::StepRequest { session_id: id.to_string(), k, outputs: outputs_at(k), ..Default::default() }
}

/// The transport's floor: a tonic `Controller` with no layers that answers at once from memory.
mod echo {
    use std::pin::Pin;

    use payload_mpc::api::grpc::pb::{self, controller_server::Controller};
    use tokio_stream::{Stream, StreamExt};
    use tonic::{Request, Response, Status, Streaming};

    type BoxStream<T> = Pin<Box<dyn Stream<Item = Result<T, Status>> + Send + 'static>>;

    /// Answers steps with `reply` (its `k` set to the request's), sessions with a fixed id.
    pub struct Echo {
        pub reply: pb::StepReply,
    }

    fn session() -> pb::SessionInfo {
        pb::SessionInfo { id: "0".repeat(32), secret: "0".repeat(64), ..Default::default() }
    }

    fn not_here<T>() -> Result<Response<T>, Status> {
        Err(Status::unimplemented("the echo floor answers sessions and steps only"))
    }

    #[tonic::async_trait]
    impl Controller for Echo {
        async fn create_session(&self, _: Request<pb::CreateSessionRequest>) -> Result<Response<pb::SessionInfo>, Status> {
            Ok(Response::new(session()))
        }
        async fn get_session(&self, _: Request<pb::SessionRef>) -> Result<Response<pb::SessionInfo>, Status> {
            Ok(Response::new(session()))
        }
        async fn list_sessions(&self, _: Request<pb::ListSessionsRequest>) -> Result<Response<pb::ListSessionsReply>, Status> {
            not_here()
        }
        async fn reset_session(&self, _: Request<pb::SessionRef>) -> Result<Response<pb::SessionInfo>, Status> {
            Ok(Response::new(session()))
        }
        async fn delete_session(&self, _: Request<pb::SessionRef>) -> Result<Response<pb::DeleteSessionReply>, Status> {
            not_here()
        }
        async fn step(&self, request: Request<pb::StepRequest>) -> Result<Response<pb::StepReply>, Status> {
            Ok(Response::new(pb::StepReply { k: request.get_ref().k, ..self.reply.clone() }))
        }
        type StepStreamStream = BoxStream<pb::StepReply>;
        async fn step_stream(
            &self,
            request: Request<Streaming<pb::StepRequest>>,
        ) -> Result<Response<Self::StepStreamStream>, Status> {
            let reply = self.reply.clone();
            let replies = request.into_inner().map(move |r| r.map(|q| pb::StepReply { k: q.k, ..reply.clone() }));
            Ok(Response::new(Box::pin(replies)))
        }
        async fn run_mission(&self, _: Request<pb::RunMissionRequest>) -> Result<Response<pb::MissionResult>, Status> {
            not_here()
        }
        type RunSweepStream = BoxStream<pb::SweepEvent>;
        async fn run_sweep(&self, _: Request<pb::RunSweepRequest>) -> Result<Response<Self::RunSweepStream>, Status> {
            not_here()
        }
    }

    /// Serves the floor on 127.0.0.1 port 0 until the process ends; returns its address.
    pub async fn spawn(reply: pb::StepReply) -> String {
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
        let addr = listener.local_addr().unwrap().to_string();
        // No Nagle on the accepted sockets, as the real server's acceptor does: a lock-step
        // round trip would otherwise wait out the peer's delayed ACK (about 40 ms).
        let incoming = tokio_stream::wrappers::TcpListenerStream::new(listener).map(|s| {
            if let Ok(s) = &s {
                let _ = s.set_nodelay(true);
            }
            s
        });
        let server = tonic::transport::Server::builder()
            .add_service(pb::controller_server::ControllerServer::new(Echo { reply }))
            .serve_with_incoming(incoming);
        tokio::spawn(server);
        addr
    }
}

/// The p50 (µs) of each gRPC scenario, to set the server's against the floor's.
#[derive(Debug, Default, Clone, Copy)]
struct GrpcFigures {
    unary_p50: f64,
    unary_64_rate: f64,
    stream_p50: f64,
    pipelined_rate: f64,
}

/// The gRPC scenarios against `grpc_addr`, each line labelled with `label`.
async fn grpc_scenarios(label: &str, grpc_addr: &str, window: Duration, baseline: f64) -> GrpcFigures {
    let mut figures = GrpcFigures::default();

    // gRPC unary, one client, lock-step. A lone lock-step client is single-threaded by
    // nature, so it runs on its own current-thread runtime: no cross-thread wake-ups on the
    // client side of each round trip.
    let addr = grpc_addr.to_string();
    let (lat, total, elapsed) = std::thread::spawn(move || {
        let rt = tokio::runtime::Builder::new_current_thread().enable_all().build().unwrap();
        rt.block_on(async move {
            let mut client = ControllerClient::new(channel(&addr).await);
            let key = grpc_session(&mut client).await;
            let (mut lat, mut k, mut total, started) = (Vec::new(), 0u64, 0usize, Instant::now());
            while started.elapsed() < window && total < 100_000 {
                if k == MISSION_STEPS {
                    client.reset_session(session_ref(&key)).await.unwrap();
                    k = 0;
                }
                let t = Instant::now();
                client.step(on_session(&key, grpc_step(&key.0, k))).await.unwrap();
                lat.push(t.elapsed().as_secs_f64() * 1e6);
                k += 1;
                total += 1;
            }
            (lat, total, started.elapsed())
        })
    })
    .join()
    .unwrap();
    figures.unary_p50 = report(&format!("{label}gRPC unary, 1 client"), lat, total, elapsed, baseline).0;

    // gRPC unary, 64 sessions, each its own lock-step loop, over 4 connections.
    let mut chans = Vec::new();
    for _ in 0..4 {
        chans.push(channel(grpc_addr).await);
    }
    let started = Instant::now();
    let mut tasks = Vec::new();
    for i in 0..64 {
        let mut c = ControllerClient::new(chans[i % 4].clone());
        tasks.push(tokio::spawn(async move {
            let key = grpc_session(&mut c).await;
            let (mut lat, mut k) = (Vec::new(), 0u64);
            let t0 = Instant::now();
            while t0.elapsed() < window {
                if k == MISSION_STEPS {
                    c.reset_session(session_ref(&key)).await.unwrap();
                    k = 0;
                }
                let t = Instant::now();
                c.step(on_session(&key, grpc_step(&key.0, k))).await.unwrap();
                lat.push(t.elapsed().as_secs_f64() * 1e6);
                k += 1;
            }
            lat
        }));
    }
    let all = join_latencies(tasks).await;
    let n = all.len();
    figures.unary_64_rate = report(&format!("{label}gRPC unary, 64 sessions"), all, n, started.elapsed(), baseline).1;

    // StepStream: lock-step on one stream, then pipelined on 8 streams. A stream serves
    // one session: the lock-step one resets its session between replayed missions (untimed);
    // the pipelined ones fly one replayed mission per stream, over sessions created up front
    // so the timed loop only opens streams and steps.
    let mut c = ControllerClient::new(channel(grpc_addr).await);
    let key = grpc_session(&mut c).await;
    let (tx, rx) = tokio::sync::mpsc::channel::<pb::StepRequest>(1);
    let mut replies = c.step_stream(on_session(&key, tokio_stream::wrappers::ReceiverStream::new(rx))).await.unwrap().into_inner();
    let (mut lat, mut i, started) = (Vec::new(), 0u64, Instant::now());
    while started.elapsed() < window && i < 300 * MISSION_STEPS {
        let k = i % MISSION_STEPS;
        if k == 0 && i > 0 {
            c.reset_session(session_ref(&key)).await.unwrap();
        }
        let t = Instant::now();
        tx.send(grpc_step(&key.0, k)).await.unwrap();
        let r = replies.message().await.unwrap().unwrap();
        assert!(r.error_code.is_none(), "stream step rejected: {:?}", r.error);
        lat.push(t.elapsed().as_secs_f64() * 1e6);
        i += 1;
    }
    drop(tx);
    figures.stream_p50 = report(&format!("{label}StepStream, 1 stream lock-step"), lat, i as usize, started.elapsed(), baseline).0;

    let mut tasks = Vec::new();
    for i in 0..8 {
        let mut c = ControllerClient::new(chans[i % 4].clone());
        tasks.push(tokio::spawn(async move {
            let mut pool = Vec::new();
            for _ in 0..600 {
                pool.push(grpc_session(&mut c).await);
            }
            // Timed from here: creating the session pool is not stepping.
            let streaming = Instant::now();
            let mut n = 0usize;
            for key in &pool {
                if streaming.elapsed() >= window {
                    break;
                }
                // A whole replayed mission in flight at once: the server answers in order.
                let requests: Vec<pb::StepRequest> = (0..MISSION_STEPS).map(|k| grpc_step(&key.0, k)).collect();
                let mut replies =
                    c.step_stream(on_session(key, tokio_stream::iter(requests))).await.unwrap().into_inner();
                while let Ok(Some(r)) = replies.message().await {
                    assert!(r.error_code.is_none(), "stream step rejected: {:?}", r.error);
                    n += 1;
                }
            }
            (n, streaming.elapsed())
        }));
    }
    let (mut n, mut longest) = (0, Duration::ZERO);
    for t in tasks {
        let (count, took) = t.await.unwrap();
        n += count;
        longest = longest.max(took);
    }
    figures.pipelined_rate = report(&format!("{label}StepStream, 8 streams pipelined"), Vec::new(), n, longest, baseline).1;
    figures
}

#[tokio::main]
async fn main() {
    let args: Vec<String> = std::env::args().collect();
    let quick = args.iter().any(|a| a == "--quick");
    let arg = |name: &str| args.iter().position(|a| a == name).and_then(|i| args.get(i + 1)).cloned();
    let window = if quick { Duration::from_secs(2) } else { Duration::from_secs(8) };

    MEASURED.get_or_init(paper_measurements);
    // 1. In-process baseline: the service's own step, no transport.
    let sessions = Sessions::new(Limits::default());
    let local = sessions.create(SessionConfig::default()).unwrap();
    let (id, secret) = (&local.id, &local.secret);
    let mut lat = Vec::new();
    let started = Instant::now();
    let mut k = 0;
    let mut total = 0;
    while started.elapsed() < window / 2 && total < 200_000 {
        if k == MISSION_STEPS {
            sessions.reset(id, secret).unwrap();
            k = 0;
        }
        let t = Instant::now();
        sessions.step(id, secret, &StepInput { k, outputs: outputs_at(k), state: None, reference: None, bounds: None }).unwrap();
        lat.push(t.elapsed().as_secs_f64() * 1e6);
        k += 1;
        total += 1;
    }
    let mut sorted = lat.clone();
    sorted.sort_by(|a, b| a.total_cmp(b));
    let baseline = percentile(&sorted, 50.0);
    report("in-process step (baseline)", lat, total, started.elapsed(), baseline);

    // The server under test: ours on port 0 unless addresses are given.
    let (grpc_addr, http_addr, stop) = match (arg("--grpc"), arg("--http")) {
        (Some(g), Some(h)) => (g, h, None),
        _ => {
            let g = TcpListener::bind("127.0.0.1:0").await.unwrap();
            let h = TcpListener::bind("127.0.0.1:0").await.unwrap();
            let (ga, ha) = (g.local_addr().unwrap().to_string(), h.local_addr().unwrap().to_string());
            let (tx, rx) = tokio::sync::oneshot::channel::<()>();
            let service = Service::new(Limits::default(), WorkLimits::default());
            tokio::spawn(server::run(g, h, service, ServerOptions::default(), async move {
                let _ = rx.await;
            }));
            (ga, ha, Some(tx))
        }
    };

    // 2–4. The gRPC scenarios against the server under test.
    let server = grpc_scenarios("", &grpc_addr, window, baseline).await;

    // 5. REST, 64 sessions, lock-step each.
    let http = reqwest::Client::builder().tcp_nodelay(true).pool_max_idle_per_host(64).build().unwrap();
    let base = format!("http://{http_addr}");
    let started = Instant::now();
    let mut tasks = Vec::new();
    for _ in 0..64 {
        let (http, base) = (http.clone(), base.clone());
        tasks.push(tokio::spawn(async move {
            let created: serde_json::Value =
                http.post(format!("{base}/v1/sessions")).json(&serde_json::json!({})).send().await.unwrap().json().await.unwrap();
            let url = format!("{base}/v1/sessions/{}/step", created["id"].as_str().unwrap());
            let secret = created["secret"].as_str().unwrap().to_string();
            let (mut lat, mut k) = (Vec::new(), 0u64);
            let t0 = Instant::now();
            let reset = url.replace("/step", "/reset");
            while t0.elapsed() < window {
                if k == MISSION_STEPS {
                    http.post(&reset).header("x-session-secret", &secret).send().await.unwrap().bytes().await.unwrap();
                    k = 0;
                }
                let t = Instant::now();
                let r = http
                    .post(&url)
                    .header("x-session-secret", &secret)
                    .json(&serde_json::json!({"k": k, "outputs": outputs_at(k)}))
                    .send()
                    .await
                    .unwrap();
                assert!(r.status().is_success(), "REST step failed: {}", r.status());
                r.bytes().await.unwrap();
                lat.push(t.elapsed().as_secs_f64() * 1e6);
                k += 1;
            }
            lat
        }));
    }
    let all = join_latencies(tasks).await;
    let n = all.len();
    report("REST, 64 sessions", all, n, started.elapsed(), baseline);

    // 6. Memory per idle session, in-process.
    let store = Sessions::new(Limits { max_sessions: 100_000, ..Limits::default() });
    let before = rss_kib();
    let count = if quick { 2_000 } else { 10_000 };
    for _ in 0..count {
        store.create(SessionConfig::default()).unwrap();
    }
    if let (Some(b), Some(a)) = (before, rss_kib()) {
        println!("idle sessions: {count} sessions, {:.1} KiB each (resident set growth)", (a.saturating_sub(b)) as f64 / count as f64);
    }
    // 7. The floor: the same gRPC scenarios against a bare tonic server answering from memory
    // with a reply this server gave (same size), and what the server adds above it.
    let reply = {
        let mut c = ControllerClient::new(channel(&grpc_addr).await);
        let key = grpc_session(&mut c).await;
        c.step(on_session(&key, grpc_step(&key.0, 0))).await.unwrap().into_inner()
    };
    let floor_addr = echo::spawn(reply).await;
    let floor = grpc_scenarios("floor: ", &floor_addr, window, baseline).await;
    println!(
        "above the floor: unary p50 +{:.1} µs, 64-session rate {:.2}×, stream lock-step p50 +{:.1} µs, pipelined rate {:.2}×",
        server.unary_p50 - floor.unary_p50,
        server.unary_64_rate / floor.unary_64_rate,
        server.stream_p50 - floor.stream_p50,
        server.pipelined_rate / floor.pipelined_rate
    );
    if let Some(stop) = stop {
        let _ = stop.send(());
    }
}
