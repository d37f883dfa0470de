//! The whole server on port 0: both transports agree with the in-process controller, auth,
//! graceful shutdown, idle eviction in paused time, concurrency, and steps while a sweep runs.

use std::net::SocketAddr;
use std::time::{Duration, Instant};

use payload_mpc::api::grpc::pb::{self, controller_client::ControllerClient};
use payload_mpc::server::{self, ServerOptions, TokioClock};
use payload_mpc::service::{Limits, Service, SessionConfig, StepInput, WorkLimits};
use serde_json::{json, Value};
use tokio::net::TcpListener;
use tokio::sync::oneshot;
use tonic::transport::{Channel, Endpoint};

struct App {
    grpc: SocketAddr,
    http: SocketAddr,
    stop: Option<oneshot::Sender<()>>,
    task: Option<tokio::task::JoinHandle<std::io::Result<()>>>,
}

impl App {
    async fn start(service: Service, options: ServerOptions) -> Self {
        let g = TcpListener::bind("127.0.0.1:0").await.unwrap();
        let h = TcpListener::bind("127.0.0.1:0").await.unwrap();
        let (grpc, http) = (g.local_addr().unwrap(), h.local_addr().unwrap());
        let (tx, rx) = oneshot::channel::<()>();
        let task = tokio::spawn(server::run(g, h, service, options, async move {
            let _ = rx.await;
        }));
        Self { grpc, http, stop: Some(tx), task: Some(task) }
    }

    async fn grpc_client(&self) -> ControllerClient<Channel> {
        let ch = Endpoint::from_shared(format!("http://{}", self.grpc)).unwrap().tcp_nodelay(true).connect().await.unwrap();
        ControllerClient::new(ch)
    }

    fn url(&self, path: &str) -> String {
        format!("http://{}{path}", self.http)
    }

    async fn shutdown(mut self) {
        self.stop.take().unwrap().send(()).unwrap();
        let done = tokio::time::timeout(Duration::from_secs(20), self.task.take().unwrap()).await;
        done.expect("the server drains and stops").unwrap().unwrap();
    }
}

/// `message` as a call on a session: its secret and id as metadata, as a client sends them.
fn on_session<T>(id: &str, secret: &str, message: T) -> tonic::Request<T> {
    let mut r = tonic::Request::new(message);
    r.metadata_mut().insert("x-session-secret", secret.parse().unwrap());
    r.metadata_mut().insert("x-session-id", id.parse().unwrap());
    r
}

/// A measured-output sequence that moves the controller through several regimes.
fn outputs_at(k: u64) -> Vec<f64> {
    let t = k as f64 * 0.1;
    vec![0.2 * t, 0.3 * t, 0.5 * t, 0.0, 0.01 * (t * 3.0).sin(), -0.01 * t.cos(), 0.02 * (t * 2.0).sin(), 0.03 * t.sin()]
}

const STEPS: u64 = 25;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn every_transport_gives_the_in_process_inputs_bit_for_bit() {
    let app = App::start(Service::default(), ServerOptions::default()).await;

    // In process.
    let local = Service::default();
    let local_session = local.sessions.create(SessionConfig::default()).unwrap();
    let (id, secret) = (&local_session.id, &local_session.secret);
    let mut expected = Vec::new();
    for k in 0..STEPS {
        let r = local.sessions.step(id, secret, &StepInput { k, outputs: outputs_at(k), state: None, reference: None, bounds: None }).unwrap();
        expected.push(r.u.as_slice().to_vec());
    }

    // gRPC unary.
    let mut client = app.grpc_client().await;
    let s = client.create_session(pb::CreateSessionRequest::default()).await.unwrap().into_inner();
    let (sid, secret) = (s.id, s.secret);
    for k in 0..STEPS {
        let r = client
            .step(on_session(&sid, &secret, pb::StepRequest { session_id: sid.clone(), k, outputs: outputs_at(k), ..Default::default() }))
            .await
            .unwrap()
            .into_inner();
        assert_eq!(r.u, expected[k as usize], "gRPC unary, step {k}");
    }

    // gRPC stream.
    let s = client.create_session(pb::CreateSessionRequest::default()).await.unwrap().into_inner();
    let (sid, secret) = (s.id, s.secret);
    let requests: Vec<pb::StepRequest> = (0..STEPS)
        .map(|k| pb::StepRequest { session_id: sid.clone(), k, outputs: outputs_at(k), ..Default::default() })
        .collect();
    let mut replies = client.step_stream(on_session(&sid, &secret, tokio_stream::iter(requests))).await.unwrap().into_inner();
    let mut k = 0;
    while let Some(r) = replies.message().await.unwrap() {
        assert_eq!(r.k, k);
        assert_eq!(r.u, expected[k as usize], "gRPC stream, step {k}");
        k += 1;
    }
    assert_eq!(k, STEPS);

    // REST.
    let http = reqwest::Client::new();
    let created: Value = http.post(app.url("/v1/sessions")).json(&json!({})).send().await.unwrap().json().await.unwrap();
    let (rid, rsecret) = (created["id"].as_str().unwrap(), created["secret"].as_str().unwrap());
    for k in 0..STEPS {
        let r: Value = http
            .post(app.url(&format!("/v1/sessions/{rid}/step")))
            .header("x-session-secret", rsecret)
            .json(&json!({"k": k, "outputs": outputs_at(k)}))
            .send()
            .await
            .unwrap()
            .json()
            .await
            .unwrap();
        let u: Vec<f64> = r["u"].as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect();
        assert_eq!(u, expected[k as usize], "REST, step {k}");
    }
    app.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn one_token_guards_both_transports() {
    let mut options = ServerOptions::default();
    options.grpc.auth_token = Some("s3cret".into());
    options.rest.auth_token = Some("s3cret".into());
    let app = App::start(Service::default(), options).await;
    let mut client = app.grpc_client().await;
    let e = client.create_session(pb::CreateSessionRequest::default()).await.unwrap_err();
    assert_eq!(e.code(), tonic::Code::Unauthenticated);
    let mut req = tonic::Request::new(pb::CreateSessionRequest::default());
    req.metadata_mut().insert("authorization", "Bearer s3cret".parse().unwrap());
    client.create_session(req).await.unwrap();
    let http = reqwest::Client::new();
    assert_eq!(http.post(app.url("/v1/sessions")).json(&json!({})).send().await.unwrap().status(), 401);
    let ok = http.post(app.url("/v1/sessions")).bearer_auth("s3cret").json(&json!({})).send().await.unwrap();
    assert_eq!(ok.status(), 201);
    assert_eq!(http.get(app.url("/healthz")).send().await.unwrap().status(), 200);
    app.shutdown().await;
}

#[tokio::test(start_paused = true)]
async fn idle_sessions_are_evicted_in_paused_time() {
    let limits = Limits { idle_ttl: Duration::from_secs(60), ..Limits::default() };
    let service = Service::with_clock(limits, WorkLimits::default(), TokioClock);
    let options = ServerOptions { evict_every: Some(Duration::from_secs(5)), ..ServerOptions::default() };
    let sessions = service.sessions.clone();
    let app = App::start(service, options).await;
    let idle = sessions.create(SessionConfig::default()).unwrap();
    let used = sessions.create(SessionConfig::default()).unwrap();
    tokio::time::sleep(Duration::from_secs(40)).await;
    let input = StepInput { k: 0, outputs: vec![0.0; 8], state: None, reference: None, bounds: None };
    sessions.step(&used.id, &used.secret, &input).unwrap();
    tokio::time::sleep(Duration::from_secs(30)).await;
    assert!(sessions.get(&idle.id, &idle.secret).is_err(), "the idle session outlived its TTL");
    assert!(sessions.get(&used.id, &used.secret).is_ok(), "a session used 30 s ago was evicted");
    tokio::time::sleep(Duration::from_secs(40)).await;
    assert!(sessions.is_empty());
    app.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn many_sessions_step_concurrently_and_a_sweep_does_not_stall_them() {
    let app = App::start(Service::default(), ServerOptions::default()).await;
    let client = app.grpc_client().await;

    // Baseline latency of a lone client.
    let mut c = client.clone();
    let s = c.create_session(pb::CreateSessionRequest::default()).await.unwrap().into_inner();
    let (sid, secret) = (s.id, s.secret);
    let mut quiet = Vec::new();
    for k in 0..200 {
        let t = Instant::now();
        let req = pb::StepRequest { session_id: sid.clone(), k, outputs: outputs_at(k), ..Default::default() };
        c.step(on_session(&sid, &secret, req)).await.unwrap();
        quiet.push(t.elapsed());
    }

    // A sweep of 40 full missions in the background.
    let http = reqwest::Client::new();
    let missions: Vec<Value> = (0..40).map(|_| json!({})).collect();
    let started: Value = http.post(app.url("/v1/sweeps")).json(&json!({"missions": missions})).send().await.unwrap().json().await.unwrap();
    let sweep = started["id"].as_str().unwrap().to_string();

    // 32 sessions stepping at once, while the sweep runs.
    let mut tasks = Vec::new();
    for _ in 0..32 {
        let mut c = client.clone();
        tasks.push(tokio::spawn(async move {
            let s = c.create_session(pb::CreateSessionRequest::default()).await.unwrap().into_inner();
            let (sid, secret) = (s.id, s.secret);
            let mut lat = Vec::new();
            for k in 0..50 {
                let t = Instant::now();
                let req = pb::StepRequest { session_id: sid.clone(), k, outputs: outputs_at(k), ..Default::default() };
                let r = c
                    .step(on_session(&sid, &secret, req))
                    .await
                    .unwrap()
                    .into_inner();
                assert_eq!(r.k, k);
                lat.push(t.elapsed());
            }
            lat
        }));
    }
    let mut busy = Vec::new();
    for t in tasks {
        busy.extend(t.await.unwrap());
    }
    let status: Value = http.get(app.url(&format!("/v1/sweeps/{sweep}"))).send().await.unwrap().json().await.unwrap();
    assert!(status["done"].as_u64().unwrap() <= 40);
    quiet.sort();
    busy.sort();
    let p50 = |v: &Vec<Duration>| v[v.len() / 2];
    // Steps are served while the sweep runs: no stall (a stalled server would time out the
    // clients or show second-long medians). Absolute speed is measured in BENCHMARKS.md.
    assert!(p50(&busy) < Duration::from_millis(250), "median step latency under load {:?} (quiet {:?})", p50(&busy), p50(&quiet));
    assert_eq!(busy.len(), 32 * 50);
    app.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn shutdown_drains_an_in_flight_mission() {
    // Within the drain timeout (long here: a debug build on a loaded machine is slow) the
    // mission in flight is answered.
    let options = ServerOptions { drain_timeout: Some(Duration::from_secs(300)), ..ServerOptions::default() };
    let app = App::start(Service::default(), options).await;
    let url = app.url("/v1/missions");
    // The client reads the whole reply in its task: a 27 MB body must keep flowing while the
    // server drains.
    let pending = tokio::spawn(async move {
        let r = reqwest::Client::new().post(url).json(&json!({"duration": 400})).send().await?;
        let status = r.status();
        r.json::<Value>().await.map(|body| (status, body))
    });
    // A 400-s mission takes well over 100 ms to fly: shutdown starts while it is in flight.
    tokio::time::sleep(Duration::from_millis(100)).await;
    assert!(!pending.is_finished(), "the mission finished before shutdown began; make it longer");
    app.shutdown().await;
    let (status, body) = pending.await.unwrap().expect("the in-flight mission is answered, not dropped");
    assert_eq!(status, 200);
    assert_eq!(body["termination"]["kind"], "completed");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn shutdown_ends_open_step_streams_keeping_every_answered_step() {
    let service = Service::default();
    let app = App::start(service.clone(), ServerOptions::default()).await;
    let mut client = app.grpc_client().await;
    let s = client.create_session(pb::CreateSessionRequest::default()).await.unwrap().into_inner();
    let (id, secret) = (s.id, s.secret);
    let (tx, rx) = tokio::sync::mpsc::channel(4);
    let stream = on_session(&id, &secret, tokio_stream::wrappers::ReceiverStream::new(rx));
    let mut replies = client.step_stream(stream).await.unwrap().into_inner();
    let request = |k: u64| pb::StepRequest { session_id: id.clone(), k, outputs: outputs_at(k), ..Default::default() };
    let mut answered = Vec::new();
    for k in 0..3 {
        tx.send(request(k)).await.unwrap();
        let reply = replies.message().await.unwrap().expect("a reply");
        assert!(reply.error_code.is_none());
        answered.push(reply.u);
    }
    // The client keeps its stream open; shutdown must not wait for it to hang up.
    let started = Instant::now();
    let stopping = tokio::spawn(app.shutdown());
    // Wait until the server no longer accepts new connections (shutdown has begun), then
    // send one more step: it must be either answered (and applied) or refused, never applied
    // without an answer.
    tokio::time::sleep(Duration::from_millis(200)).await;
    let _ = tx.send(request(3)).await;
    let mut late_answered = false;
    let status = loop {
        match tokio::time::timeout(Duration::from_secs(10), replies.message()).await {
            Err(_) => panic!("the stream stayed open after shutdown began"),
            Ok(Ok(Some(reply))) => {
                assert_eq!(reply.k, 3);
                late_answered = true;
            }
            Ok(Ok(None)) => panic!("the stream ended without a status"),
            Ok(Err(status)) => break status,
        }
    };
    assert_eq!(status.code(), tonic::Code::Unavailable, "{status:?}");
    stopping.await.unwrap();
    assert!(started.elapsed() < Duration::from_secs(10), "shutdown took {:?}", started.elapsed());
    // Every answered step was applied, and nothing unanswered.
    assert_eq!(service.sessions.get(&id, &secret).unwrap().next_k, if late_answered { 4 } else { 3 });
    // The answered inputs are the ones an uninterrupted in-process session gives.
    let fresh = Service::default();
    let other = fresh.sessions.create(SessionConfig::default()).unwrap();
    for (k, u) in answered.iter().enumerate() {
        let input = StepInput { k: k as u64, outputs: outputs_at(k as u64), state: None, reference: None, bounds: None };
        let reply = fresh.sessions.step(&other.id, &other.secret, &input).unwrap();
        assert_eq!(reply.u.as_slice(), u.as_slice());
    }
    drop(tx);
}

#[tokio::test]
async fn an_unusable_auth_token_is_refused_before_serving() {
    for token in ["", "tökén"] {
        let g = TcpListener::bind("127.0.0.1:0").await.unwrap();
        let h = TcpListener::bind("127.0.0.1:0").await.unwrap();
        let mut options = ServerOptions::default();
        options.rest.auth_token = Some(token.into());
        let service = Service::with_clock(Limits::default(), WorkLimits::default(), TokioClock);
        let err = server::run(g, h, service, options, std::future::pending()).await.unwrap_err();
        assert_eq!(err.kind(), std::io::ErrorKind::InvalidInput, "{token:?}");
        assert!(err.to_string().contains("rest auth token"), "{err}");
    }
}

#[tokio::test]
async fn a_half_sent_request_does_not_hold_the_shutdown_past_the_drain_timeout() {
    let g = TcpListener::bind("127.0.0.1:0").await.unwrap();
    let h = TcpListener::bind("127.0.0.1:0").await.unwrap();
    let http = h.local_addr().unwrap();
    let grpc = g.local_addr().unwrap();
    let options = ServerOptions { drain_timeout: Some(Duration::from_millis(300)), ..ServerOptions::default() };
    let service = Service::with_clock(Limits::default(), WorkLimits::default(), TokioClock);
    // A sweep of minutes of work, running when the signal comes.
    let specs = (0..2000).map(|_| payload_mpc::service::MissionSpec::paper()).collect();
    let sweep = service.jobs.start(specs, payload_mpc::service::Keep::Summary).unwrap();
    let (stop, stopped) = oneshot::channel::<()>();
    let task = tokio::spawn(server::run(g, h, service.clone(), options, async move {
        let _ = stopped.await;
    }));
    // A request line and one header, never finished; and a bare connection on the gRPC port.
    use tokio::io::AsyncWriteExt;
    let mut half = tokio::net::TcpStream::connect(http).await.unwrap();
    half.write_all(b"GET /healthz HTTP/1.1\r\nHost: x\r\n").await.unwrap();
    let _bare = tokio::net::TcpStream::connect(grpc).await.unwrap();
    tokio::time::sleep(Duration::from_millis(100)).await;
    stop.send(()).unwrap();
    // Without the drain timeout this waits for the client for ever.
    let done = tokio::time::timeout(Duration::from_secs(20), task).await;
    assert!(done.is_ok(), "shutdown still waiting 20 s after the signal");
    done.unwrap().unwrap().unwrap();
    // The sweep was cancelled at the deadline, not left running.
    assert_eq!(service.jobs.status(&sweep).unwrap().state, "cancelled");
}

/// Reads from `tcp` until the server closes it (end of file or a reset); what it read.
async fn read_until_closed(tcp: &mut tokio::net::TcpStream, within: Duration) -> Option<Vec<u8>> {
    use tokio::io::AsyncReadExt;
    let mut got = Vec::new();
    let read = async {
        let mut buf = [0u8; 4096];
        loop {
            match tcp.read(&mut buf).await {
                Ok(0) | Err(_) => return,
                Ok(n) => got.extend_from_slice(&buf[..n]),
            }
        }
    };
    tokio::time::timeout(within, read).await.ok().map(|()| got)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_half_sent_request_and_a_silent_connection_are_closed_after_their_timeouts() {
    use payload_mpc::api::conn::ConnectionOptions;
    use tokio::io::AsyncWriteExt;
    let connections = ConnectionOptions {
        preface_timeout: Duration::from_millis(300),
        header_read_timeout: Duration::from_millis(300),
        ..ConnectionOptions::default()
    };
    let app = App::start(Service::default(), ServerOptions { connections, ..ServerOptions::default() }).await;
    // Slowloris: a request line and one header, never finished.
    let mut half = tokio::net::TcpStream::connect(app.http).await.unwrap();
    half.write_all(b"GET /healthz HTTP/1.1\r\nHost: x\r\n").await.unwrap();
    // Bare connections that never send a byte, on both ports.
    let mut bare_rest = tokio::net::TcpStream::connect(app.http).await.unwrap();
    let mut bare_grpc = tokio::net::TcpStream::connect(app.grpc).await.unwrap();
    // Half an HTTP/2 preface on the gRPC port.
    let mut half_preface = tokio::net::TcpStream::connect(app.grpc).await.unwrap();
    half_preface.write_all(b"PRI * HTTP/2.0\r\n").await.unwrap();
    for (what, tcp) in
        [("half-sent request", &mut half), ("bare REST", &mut bare_rest), ("bare gRPC", &mut bare_grpc), ("half preface", &mut half_preface)]
    {
        assert!(read_until_closed(tcp, Duration::from_secs(10)).await.is_some(), "{what}: still open 10 s on");
    }
    // A prompt client is served as before, on a keep-alive connection.
    let http = reqwest::Client::new();
    for _ in 0..2 {
        assert_eq!(http.get(app.url("/healthz")).send().await.unwrap().status(), 200);
    }
    app.grpc_client().await.create_session(pb::CreateSessionRequest::default()).await.unwrap();
    app.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn connections_over_the_cap_are_refused_on_both_ports_until_one_closes() {
    use payload_mpc::api::conn::ConnectionOptions;
    let connections = ConnectionOptions { max_connections: 2, ..ConnectionOptions::default() };
    let app = App::start(Service::default(), ServerOptions { connections, ..ServerOptions::default() }).await;
    // Two idle connections fill the cap: one on each port, as the cap counts both.
    let idle_rest = tokio::net::TcpStream::connect(app.http).await.unwrap();
    let idle_grpc = tokio::net::TcpStream::connect(app.grpc).await.unwrap();
    tokio::time::sleep(Duration::from_millis(100)).await;

    let http = reqwest::Client::new();
    let r = http.get(app.url("/healthz")).send().await.unwrap();
    assert_eq!(r.status(), 503);
    assert_eq!(r.headers()["retry-after"], "1");
    assert_eq!(r.headers()["content-type"], "application/problem+json");
    assert_eq!(r.headers()["connection"], "close");
    let problem: Value = r.json().await.unwrap();
    assert!(problem["type"].as_str().unwrap().ends_with("too-many-connections"), "{problem}");
    assert!(problem["detail"].as_str().unwrap().contains("2 connections"), "{problem}");
    let e = app.grpc_client().await.create_session(pb::CreateSessionRequest::default()).await.unwrap_err();
    assert_eq!(e.code(), tonic::Code::ResourceExhausted, "{e:?}");
    assert!(e.message().contains("--max-connections"), "{e:?}");

    // Once the idle ones close (and the refused ones have gone), both ports serve again.
    drop((idle_rest, idle_grpc));
    let deadline = Instant::now() + Duration::from_secs(10);
    loop {
        let rest = reqwest::Client::new().get(app.url("/healthz")).send().await.unwrap().status();
        let grpc = app.grpc_client().await.create_session(pb::CreateSessionRequest::default()).await;
        if rest == 200 && grpc.is_ok() {
            break;
        }
        assert!(Instant::now() < deadline, "still refused 10 s after the idle connections closed: {rest} {grpc:?}");
        tokio::time::sleep(Duration::from_millis(200)).await;
    }
    app.shutdown().await;
}
