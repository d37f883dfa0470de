//! Absurd but well-formed requests on both transports: each is refused with an error naming its field, before any work is done, and leaves the server as it was.
//!
//! "Before any work" is shown by what the server holds afterwards (no new session, no sweep
//! job in the only sweep slot, a session whose next step equals its untouched twin's) and,
//! where nothing is left to look at (a single mission), by a bound of seconds on a refusal
//! whose work would take hours. REST goes through `Router::oneshot`, gRPC through a real server
//! on 127.0.0.1:0; both share one `Service` per test so its state can be inspected.

use std::collections::HashMap;
use std::net::SocketAddr;
use std::sync::{LazyLock, Mutex};
use std::time::{Duration, Instant};

use axum::body::{to_bytes, Body};
use axum::http::{header, Method, Request, StatusCode};
use axum::Router;
use serde_json::{json, Value};
use tokio::sync::oneshot;
use tonic::transport::{Channel, Endpoint};
use tonic::{Code, Request as GrpcRequest, Status};
use tonic_types::StatusExt;
use tower::ServiceExt;

use payload_mpc::api::grpc::pb::controller_client::ControllerClient;
use payload_mpc::api::grpc::pb::{self, reference};
use payload_mpc::api::grpc::{serve, GrpcOptions};
use payload_mpc::api::rest::{router, RestOptions};
use payload_mpc::service::{Limits, Service, WorkLimits};

/// Longest a refusal may take where the refused work would take minutes to hours. Only for
/// requests that leave nothing behind to inspect; generous, so a loaded 2-core machine passes.
const REFUSED_WITHIN: Duration = Duration::from_secs(5);

// ---------------------------------------------------------------------------------------------
// Fixtures
// ---------------------------------------------------------------------------------------------

/// The service under attack: default limits except three sessions at most and one sweep at a
/// time (so a sweep that slipped through would hold the only slot), one sweep thread.
fn service() -> Service {
    Service::new(
        Limits { max_sessions: 3, ..Limits::default() },
        WorkLimits { max_running_sweeps: 1, sweep_threads: 1, ..WorkLimits::default() },
    )
}

struct Reply {
    status: StatusCode,
    content_type: String,
    body: Value,
    text: String,
}

/// The secret of every session these tests created over REST, by id: [`send`] sends it with
/// every call on the session, as a client does (hostile data, not a hostile caller).
static SECRETS: LazyLock<Mutex<HashMap<String, String>>> = LazyLock::new(Mutex::default);

async fn send(app: &Router, method: Method, uri: &str, body: Option<String>) -> Reply {
    let creating = method == Method::POST && uri == "/v1/sessions";
    let mut builder = Request::builder().method(method).uri(uri);
    let session = uri.strip_prefix("/v1/sessions/").map(|rest| rest.split('/').next().unwrap_or(rest));
    if let Some(secret) = session.and_then(|id| SECRETS.lock().unwrap().get(id).cloned()) {
        builder = builder.header("x-session-secret", secret);
    }
    let req = match body {
        Some(b) => builder.header(header::CONTENT_TYPE, "application/json").body(Body::from(b)).unwrap(),
        None => builder.body(Body::empty()).unwrap(),
    };
    let response = app.clone().oneshot(req).await.unwrap();
    let status = response.status();
    let content_type =
        response.headers().get(header::CONTENT_TYPE).map(|v| v.to_str().unwrap().to_string()).unwrap_or_default();
    let bytes = to_bytes(response.into_body(), usize::MAX).await.unwrap();
    let text = String::from_utf8_lossy(&bytes).to_string();
    let body = serde_json::from_slice(&bytes).unwrap_or(Value::Null);
    if creating && status == StatusCode::CREATED {
        let (id, secret) = (body["id"].as_str().unwrap(), body["secret"].as_str().unwrap());
        SECRETS.lock().unwrap().insert(id.to_string(), secret.to_string());
    }
    Reply { status, content_type, body, text }
}

async fn post(app: &Router, uri: &str, body: impl Into<String>) -> Reply {
    send(app, Method::POST, uri, Some(body.into())).await
}

/// `r` is a problem+json document with `status`, whose first field at fault is `field`.
#[track_caller]
fn assert_problem(r: &Reply, status: StatusCode, field: &str) {
    assert_eq!(r.status, status, "{}", r.text);
    assert_eq!(r.content_type, "application/problem+json", "{}", r.text);
    assert_eq!(r.body["errors"][0]["field"], field, "{}", r.text);
    assert!(!r.body["errors"][0]["message"].as_str().unwrap_or("").is_empty(), "{}", r.text);
}

/// A real gRPC server over `service`; dropping it shuts the server down.
struct Grpc {
    client: ControllerClient<Channel>,
    _shutdown: oneshot::Sender<()>,
}

async fn grpc(service: Service, opts: GrpcOptions) -> Grpc {
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let addr: SocketAddr = listener.local_addr().unwrap();
    let (tx, rx) = oneshot::channel::<()>();
    tokio::spawn(serve(listener, service, opts, async {
        let _ = rx.await;
    }));
    let channel = Endpoint::from_shared(format!("http://{addr}")).unwrap().tcp_nodelay(true).connect().await.unwrap();
    Grpc { client: ControllerClient::new(channel), _shutdown: tx }
}

/// `message` as a call on the session `id` whose secret is `secret`, with the metadata a client sends.
fn on_session<T>(id: &str, secret: &str, message: T) -> GrpcRequest<T> {
    let mut r = GrpcRequest::new(message);
    r.metadata_mut().insert("x-session-secret", secret.parse().unwrap());
    r.metadata_mut().insert("x-session-id", id.parse().unwrap());
    r
}

/// `r` is `INVALID_ARGUMENT` with exactly one `BadRequest` field violation, on `field`.
#[track_caller]
fn assert_invalid<T: std::fmt::Debug>(r: Result<T, Status>, field: &str) {
    let s = r.expect_err("the request should be refused");
    assert_eq!(s.code(), Code::InvalidArgument, "{s:?}");
    let v = s.get_details_bad_request().expect("a BadRequest detail").field_violations;
    assert_eq!(v.len(), 1, "{v:?}");
    assert_eq!(v[0].field, field, "{s:?}");
    assert!(!v[0].description.is_empty());
}

fn zeros(n: usize) -> Vec<f64> {
    vec![0.0; n]
}

/// `body` is refused by `POST /v1/missions` within [`REFUSED_WITHIN`], naming `field`.
async fn refuse_mission_rest(app: &Router, query: &str, body: &str, field: &str) {
    let started = Instant::now();
    let r = post(app, &format!("/v1/missions{query}"), body).await;
    assert_problem(&r, StatusCode::UNPROCESSABLE_ENTITY, field);
    assert!(started.elapsed() < REFUSED_WITHIN, "{body}: refused only after {:?}", started.elapsed());
}

// ---------------------------------------------------------------------------------------------
// Missions of 10⁹ integration steps
// ---------------------------------------------------------------------------------------------

/// 10⁹ steps (1e6 s at 1 ms), 10¹⁰ (10 s at 1 ns), and 1.5·10⁷, which the simulator would
/// take but the server's limit (10⁷) does not: at a few µs a step, minutes to hours of work.
const LONG_MISSIONS: [&str; 3] =
    [r#"{"duration": 1e6, "dt": 1e-3}"#, r#"{"dt": 1e-9, "controller": {"ts": 1e-7}}"#, r#"{"duration": 1.5e4}"#];

#[tokio::test]
async fn a_mission_of_a_billion_steps_is_refused_naming_duration_rest() {
    let app = router(service(), RestOptions::default());
    for body in LONG_MISSIONS {
        refuse_mission_rest(&app, "", body, "duration").await;
        // Compared against three control laws, it is refused as one request.
        refuse_mission_rest(&app, "?compare=true&format=svg", body, "duration").await;
    }
}

#[tokio::test]
async fn a_mission_of_a_billion_steps_is_refused_naming_duration_grpc() {
    let mut app = grpc(service(), GrpcOptions::default()).await;
    for body in LONG_MISSIONS {
        let started = Instant::now();
        let req = pb::RunMissionRequest { mission_json: body.into(), include_trajectory: true };
        assert_invalid(app.client.run_mission(req).await, "duration");
        assert!(started.elapsed() < REFUSED_WITHIN, "{body}: refused only after {:?}", started.elapsed());
    }
}

// ---------------------------------------------------------------------------------------------
// Missions whose result would be hundreds of MB
// ---------------------------------------------------------------------------------------------

/// 10⁴ s at 1 ms, the longest mission the step limit allows: at the default decimation a
/// million trajectory points, 0.3 GB recorded and a 0.6 GB JSON answer.
const HUGE_RESULT: &str = r#"{"duration": 10000}"#;

#[tokio::test]
async fn a_mission_with_a_huge_result_is_refused_naming_record_every_rest() {
    let app = router(service(), RestOptions::default());
    refuse_mission_rest(&app, "", HUGE_RESULT, "record_every").await;
    refuse_mission_rest(&app, "?format=csv", HUGE_RESULT, "record_every").await;
    // Compared, the nonlinear law samples at 100 Hz: its samples alone (which no decimation
    // thins) overflow the budget, so it is the duration that has to give.
    refuse_mission_rest(&app, "?compare=true", HUGE_RESULT, "duration").await;
    // In a sweep that keeps the metrics only, each mission is still held to the budget while
    // it flies.
    let r = post(&app, "/v1/sweeps", format!(r#"{{"missions": [{{}}, {HUGE_RESULT}]}}"#)).await;
    assert_problem(&r, StatusCode::UNPROCESSABLE_ENTITY, "missions[1].record_every");
}

#[tokio::test]
async fn a_mission_with_a_huge_result_is_refused_naming_record_every_grpc() {
    let mut app = grpc(service(), GrpcOptions::default()).await;
    for include_trajectory in [true, false] {
        let req = pb::RunMissionRequest { mission_json: HUGE_RESULT.into(), include_trajectory };
        assert_invalid(app.client.run_mission(req).await, "record_every");
    }
}

// ---------------------------------------------------------------------------------------------
// Sweeps of 10⁷ missions
// ---------------------------------------------------------------------------------------------

/// A grid whose cartesian product is 10⁷ missions: seven axes of ten values.
fn ten_million_grid() -> Value {
    let ten = |a: f64, step: f64| (0..10).map(|i| a + step * i as f64).collect::<Vec<_>>();
    json!({
        "base": {"duration": 1},
        "grid": {
            "plant.payload_mass": ten(0.01, 0.01),
            "plant.cable_length": ten(0.2, 0.05),
            "plant.quad_mass": ten(0.3, 0.02),
            "plant.arm_length": ten(0.08, 0.005),
            "wind.force[0]": ten(0.0, 0.01),
            "seed": ten(0.0, 1.0),
            "duration": ten(0.5, 0.1),
        }
    })
}

/// A sweep small enough to start: it takes the only sweep slot if nothing else holds it.
fn small_sweep() -> Value {
    json!({"missions": [{"duration": 0.2}]})
}

#[tokio::test]
async fn a_sweep_of_ten_million_missions_is_refused_before_any_starts_rest() {
    let app = router(service(), RestOptions::default());
    let r = post(&app, "/v1/sweeps", ten_million_grid().to_string()).await;
    assert_problem(&r, StatusCode::UNPROCESSABLE_ENTITY, "grid");
    assert!(r.body["detail"].as_str().unwrap().contains("10000000"), "{}", r.text);

    // An explicit list one over the limit names the list; one of 10⁷ entries does not fit the
    // 8 MiB body limit (3 bytes each) and is refused before it is parsed.
    let over = json!({"missions": vec![json!({}); 10_001]}).to_string();
    assert_problem(&post(&app, "/v1/sweeps", over).await, StatusCode::UNPROCESSABLE_ENTITY, "missions");
    let huge = format!(r#"{{"missions": [{}{{}}]}}"#, "{},".repeat(10_000_000 - 1));
    assert_problem(&post(&app, "/v1/sweeps", huge).await, StatusCode::PAYLOAD_TOO_LARGE, "body");

    // None of them took the only sweep slot: a small sweep starts at once.
    let r = post(&app, "/v1/sweeps", small_sweep().to_string()).await;
    assert_eq!(r.status, StatusCode::ACCEPTED, "{}", r.text);
    let id = r.body["id"].as_str().unwrap().to_string();
    assert_eq!(send(&app, Method::DELETE, &format!("/v1/sweeps/{id}"), None).await.status, StatusCode::NO_CONTENT);
}

#[tokio::test]
async fn a_sweep_of_a_million_missions_is_refused_before_they_are_decoded_grpc() {
    let mut app = grpc(service(), GrpcOptions::default()).await;
    // 10⁷ texts do not fit a 4 MiB message; 10⁶ empty ones (the paper mission each) do (2 MB).
    // Counting them is instant; decoding a million missions first took seconds and gigabytes.
    let started = Instant::now();
    let req = pb::RunSweepRequest { missions_json: vec![String::new(); 1_000_000], include_trajectories: false, ..Default::default() };
    assert_invalid(app.client.run_sweep(req).await.map(|_| ()), "missions");
    assert!(started.elapsed() < REFUSED_WITHIN, "refused only after {:?}", started.elapsed());
    // A million texts that are not JSON: the refusal names the count, not `missions[0]`,
    // so the count was checked before the first text was decoded.
    let req = pb::RunSweepRequest { missions_json: vec!["x".into(); 1_000_000], include_trajectories: false, ..Default::default() };
    assert_invalid(app.client.run_sweep(req).await.map(|_| ()), "missions");
    // Over the 4 MiB message limit (as 10⁷ texts would be; one 5 MiB text shows the same
    // refusal without half a gigabyte of test strings).
    let too_big = pb::RunSweepRequest { missions_json: vec!["x".repeat(5 << 20)], include_trajectories: false, ..Default::default() };
    let s = app.client.run_sweep(too_big).await.map(|_| ()).unwrap_err();
    assert_eq!(s.code(), Code::OutOfRange, "{s:?}");

    // Neither took the only sweep slot: a small sweep starts.
    let small = pb::RunSweepRequest { missions_json: vec![r#"{"duration": 0.2}"#.into()], ..Default::default() };
    let stream = app.client.run_sweep(small).await.expect("the sweep slot is free");
    drop(stream);
}

// ---------------------------------------------------------------------------------------------
// Horizons of 10⁵, and a control horizon longer than the prediction horizon
// ---------------------------------------------------------------------------------------------

#[tokio::test]
async fn horizons_of_a_hundred_thousand_are_refused_naming_the_horizon_rest() {
    let svc = service();
    let app = router(svc.clone(), RestOptions::default());
    let cases = [
        (json!({"ny": 100_000}), "controller.ny"),
        (json!({"ny": 100_000, "nu": 100_000}), "controller.ny"),
        (json!({"nu": 100_000}), "controller.nu"),
        (json!({"ny": 20, "nu": 21}), "controller.nu"),
        (json!({"nu": u64::MAX}), "controller.nu"),
    ];
    for (controller, field) in cases {
        let r = post(&app, "/v1/sessions", json!({"controller": controller}).to_string()).await;
        assert_problem(&r, StatusCode::UNPROCESSABLE_ENTITY, field);
        refuse_mission_rest(&app, "", &json!({"controller": controller}).to_string(), field).await;
    }
    assert_eq!(svc.sessions.len(), 0, "a refused create left a session");
}

#[tokio::test]
async fn horizons_of_a_hundred_thousand_are_refused_naming_the_horizon_grpc() {
    let svc = service();
    let mut app = grpc(svc.clone(), GrpcOptions::default()).await;
    let cases = [
        (Some(100_000), None, "controller.ny", r#"{"ny": 100000}"#),
        (None, Some(100_000), "controller.nu", r#"{"nu": 100000}"#),
        (Some(20), Some(21), "controller.nu", r#"{"ny": 20, "nu": 21}"#),
        (None, Some(u32::MAX), "controller.nu", r#"{"nu": 4294967295}"#),
    ];
    for (ny, nu, field, json) in cases {
        let controller = pb::ControllerConfig { ny, nu, ..Default::default() };
        let req = pb::CreateSessionRequest { controller: Some(controller), ..Default::default() };
        assert_invalid(app.client.create_session(req).await, field);
        let mission =
            pb::RunMissionRequest { mission_json: format!(r#"{{"controller": {json}}}"#), include_trajectory: false };
        assert_invalid(app.client.run_mission(mission).await, field);
    }
    assert_eq!(svc.sessions.len(), 0, "a refused create left a session");
}

// ---------------------------------------------------------------------------------------------
// 10⁶ sessions against a limit of 3
// ---------------------------------------------------------------------------------------------

/// Settings every cheap check accepts but whose design fails to build (a sampling time of
/// 10⁶ s makes the condensed QP indefinite): below the limit they are refused with 422 by the
/// build; at the limit, with 429 — which shows the limit is checked before anything is built.
const BUILD_FAILS: &str = r#"{"controller": {"ts": 1e6}}"#;

#[tokio::test]
async fn sessions_over_the_limit_are_refused_before_a_controller_is_built_rest() {
    let svc = service();
    let app = router(svc.clone(), RestOptions::default());
    assert_problem(&post(&app, "/v1/sessions", BUILD_FAILS).await, StatusCode::UNPROCESSABLE_ENTITY, "controller.ny");
    let mut ids = Vec::new();
    for _ in 0..3 {
        let r = post(&app, "/v1/sessions", "{}").await;
        assert_eq!(r.status, StatusCode::CREATED, "{}", r.text);
        ids.push(r.body["id"].as_str().unwrap().to_string());
    }
    // The next thousand creates of a million: each refused, none kept.
    for _ in 0..1000 {
        let r = post(&app, "/v1/sessions", "{}").await;
        assert_eq!(r.status, StatusCode::TOO_MANY_REQUESTS, "{}", r.text);
        assert_eq!(r.content_type, "application/problem+json");
        assert_eq!(r.body["type"], "urn:payload-mpc:problem:resource-exhausted", "{}", r.text);
    }
    assert_eq!(svc.sessions.len(), 3);
    let r = post(&app, "/v1/sessions", BUILD_FAILS).await;
    assert_eq!(
        r.status,
        StatusCode::TOO_MANY_REQUESTS,
        "the design was built before the limit was checked: {}",
        r.text
    );
    // Invalid settings still hear what is wrong (their check costs microseconds).
    let r = post(&app, "/v1/sessions", r#"{"controller": {"ny": 100000}}"#).await;
    assert_problem(&r, StatusCode::UNPROCESSABLE_ENTITY, "controller.ny");
    // A freed place is usable again.
    assert_eq!(
        send(&app, Method::DELETE, &format!("/v1/sessions/{}", ids[0]), None).await.status,
        StatusCode::NO_CONTENT
    );
    assert_eq!(post(&app, "/v1/sessions", "{}").await.status, StatusCode::CREATED);
    assert_eq!(svc.sessions.len(), 3);
}

#[tokio::test]
async fn sessions_over_the_limit_are_refused_before_a_controller_is_built_grpc() {
    let svc = service();
    let mut app = grpc(svc.clone(), GrpcOptions::default()).await;
    let build_fails = || pb::CreateSessionRequest {
        controller: Some(pb::ControllerConfig { ts: Some(1e6), ..Default::default() }),
        ..Default::default()
    };
    assert_invalid(app.client.create_session(build_fails()).await, "controller.ny");
    for _ in 0..3 {
        app.client.create_session(pb::CreateSessionRequest::default()).await.unwrap();
    }
    for _ in 0..1000 {
        let s = app.client.create_session(pb::CreateSessionRequest::default()).await.unwrap_err();
        assert_eq!(s.code(), Code::ResourceExhausted, "{s:?}");
    }
    assert_eq!(svc.sessions.len(), 3);
    let s = app.client.create_session(build_fails()).await.unwrap_err();
    assert_eq!(s.code(), Code::ResourceExhausted, "the design was built before the limit was checked: {s:?}");
    assert_eq!(svc.sessions.len(), 3);
}

// ---------------------------------------------------------------------------------------------
// Bad step data: a 10⁶-row preview, NaN, infinity, absurd magnitudes
// ---------------------------------------------------------------------------------------------

/// Two sessions with equal settings, both stepped once; `a` then takes the hostile steps and
/// must still equal `b`: same next index, and a bit-identical reply to the same next step.
struct Twins {
    a: String,
    b: String,
    /// The secrets of `a` and `b`.
    secret_a: String,
    secret_b: String,
}

impl Twins {
    /// `message` as a call on `a`.
    fn on_a<T>(&self, message: T) -> GrpcRequest<T> {
        on_session(&self.a, &self.secret_a, message)
    }
}

fn hover_step(k: u64) -> Value {
    json!({"k": k, "outputs": zeros(8)})
}

async fn twins_rest(app: &Router) -> Twins {
    let mut ids = Vec::new();
    let mut secrets = Vec::new();
    for _ in 0..2 {
        let r = post(app, "/v1/sessions", "{}").await;
        assert_eq!(r.status, StatusCode::CREATED, "{}", r.text);
        let id = r.body["id"].as_str().unwrap().to_string();
        secrets.push(r.body["secret"].as_str().unwrap().to_string());
        let r = post(app, &format!("/v1/sessions/{id}/step"), hover_step(0).to_string()).await;
        assert_eq!(r.status, StatusCode::OK, "{}", r.text);
        ids.push(id);
    }
    Twins { b: ids.pop().unwrap(), a: ids.pop().unwrap(), secret_b: secrets.pop().unwrap(), secret_a: secrets.pop().unwrap() }
}

async fn assert_twins_rest(app: &Router, svc: &Service, t: &Twins) {
    assert_eq!(svc.sessions.get(&t.a, &t.secret_a).unwrap().next_k, 1, "a refused step advanced the session");
    let next = json!({"k": 1, "outputs": [0.1, 0.2, 0.3, 0.0, 0.01, -0.01, 0.02, 0.01]}).to_string();
    let a = post(app, &format!("/v1/sessions/{}/step", t.a), next.clone()).await;
    let b = post(app, &format!("/v1/sessions/{}/step", t.b), next).await;
    assert_eq!(a.status, StatusCode::OK, "{}", a.text);
    assert_eq!(a.body["u"], b.body["u"], "a refused step changed the session");
    assert_eq!(a.body["d_hat"], b.body["d_hat"]);
}

/// A step body for session `k` = 1 whose `field` is set to `value` (raw JSON text, so that it
/// can be what serde_json would never write).
fn step_with(field: &str, value: &str) -> String {
    match field {
        "outputs" => format!(r#"{{"k": 1, "outputs": {value}}}"#),
        _ => format!(r#"{{"k": 1, "outputs": [0,0,0,0,0,0,0,0], "{field}": {value}}}"#),
    }
}

#[tokio::test]
async fn bad_step_data_is_refused_naming_the_entry_and_changes_nothing_rest() {
    let svc = service();
    let app = router(svc.clone(), RestOptions::default());
    let t = twins_rest(&app).await;
    let step = |body: String| {
        let app = app.clone();
        let uri = format!("/v1/sessions/{}/step", t.a);
        async move { post(&app, &uri, body).await }
    };
    let cases = [
        // Past the range of a double: JSON has no NaN or infinity, so these are what a client
        // can send; the decoder refuses them at the entry.
        (step_with("outputs", "[0, 0, 0, 1e999, 0, 0, 0, 0]"), StatusCode::BAD_REQUEST, "body"),
        (step_with("outputs", "[0, 0, 0, NaN, 0, 0, 0, 0]"), StatusCode::BAD_REQUEST, "body"),
        (step_with("state", &format!("[{}1e999]", "0, ".repeat(15))), StatusCode::BAD_REQUEST, "body"),
        // Finite but absurd (found by the OpenAPI property test: values near 1e300 made the
        // controller answer NaN).
        (step_with("outputs", "[1.7e308, 0, 0, 0, 0, 0, 0, 0]"), StatusCode::UNPROCESSABLE_ENTITY, "outputs[0]"),
        (step_with("outputs", "[0, 0, 0, 0, 0, 0, 0, -1e7]"), StatusCode::UNPROCESSABLE_ENTITY, "outputs[7]"),
        (step_with("state", &format!("[{}1e300]", "0, ".repeat(15))), StatusCode::UNPROCESSABLE_ENTITY, "state[15]"),
        (
            step_with("reference", r#"{"setpoint": [0, 0, 1e300, 0, 0, 0, 0, 0]}"#),
            StatusCode::UNPROCESSABLE_ENTITY,
            "reference.setpoint[2]",
        ),
        (
            step_with("reference", r#"{"preview": [[0, 0, 0, 0, 0, 0, 0, 0], [0, 0, 0, 0, 0, 0, 0, 1e300]]}"#),
            StatusCode::UNPROCESSABLE_ENTITY,
            "reference.preview[1][7]",
        ),
        // A huge control horizon's worth of preview rows: 10⁶ rows of 8 (18 MB) are over the
        // body limit; 10⁶ empty rows (3 MB) are within it and refused by the preview limit.
        (
            step_with(
                "reference",
                &format!(r#"{{"preview": [{}[0,0,0,0,0,0,0,0]]}}"#, "[0,0,0,0,0,0,0,0],".repeat(999_999)),
            ),
            StatusCode::PAYLOAD_TOO_LARGE,
            "body",
        ),
        (
            step_with("reference", &format!(r#"{{"preview": [{}[]]}}"#, "[],".repeat(999_999))),
            StatusCode::UNPROCESSABLE_ENTITY,
            "reference.preview",
        ),
        // Even as a retry of the last index (k = 0), a malformed step is refused.
        (r#"{"k": 0, "outputs": [0, 0, 0, 0, 0, 0, 0]}"#.to_string(), StatusCode::UNPROCESSABLE_ENTITY, "outputs"),
    ];
    for (body, status, field) in cases {
        let r = step(body.clone()).await;
        assert_problem(&r, status, field);
    }
    // The largest index a client can send is a stale one, not an overflow (it was a 500).
    let r = step(format!(r#"{{"k": {}, "outputs": [0, 0, 0, 0, 0, 0, 0, 0]}}"#, u64::MAX)).await;
    assert_problem(&r, StatusCode::CONFLICT, "k");
    assert_twins_rest(&app, &svc, &t).await;
}

#[tokio::test]
async fn a_million_row_preview_is_refused_by_the_preview_limit_when_the_body_limit_allows_it_rest() {
    let svc = service();
    let app = router(svc.clone(), RestOptions { max_body_bytes: 64 * 1024 * 1024, ..RestOptions::default() });
    let t = twins_rest(&app).await;
    let rows = format!(r#"{{"preview": [{}[0,0,0,0,0,0,0,0]]}}"#, "[0,0,0,0,0,0,0,0],".repeat(999_999));
    let r = post(&app, &format!("/v1/sessions/{}/step", t.a), step_with("reference", &rows)).await;
    assert_problem(&r, StatusCode::UNPROCESSABLE_ENTITY, "reference.preview");
    assert!(r.body["detail"].as_str().unwrap().contains("1000000 vectors"), "{}", r.text);
    assert_twins_rest(&app, &svc, &t).await;
}

async fn twins_grpc(app: &mut Grpc) -> Twins {
    let mut made = Vec::new();
    for _ in 0..2 {
        let info = app.client.create_session(pb::CreateSessionRequest::default()).await.unwrap().into_inner();
        let step = pb::StepRequest { session_id: info.id.clone(), k: 0, outputs: zeros(8), ..Default::default() };
        app.client.step(on_session(&info.id, &info.secret, step)).await.unwrap();
        made.push((info.id, info.secret));
    }
    let ((b, secret_b), (a, secret_a)) = (made.pop().unwrap(), made.pop().unwrap());
    Twins { a, b, secret_a, secret_b }
}

async fn assert_twins_grpc(app: &mut Grpc, svc: &Service, t: &Twins) {
    assert_eq!(svc.sessions.get(&t.a, &t.secret_a).unwrap().next_k, 1, "a refused step advanced the session");
    let next = |id: &str| pb::StepRequest {
        session_id: id.into(),
        k: 1,
        outputs: vec![0.1, 0.2, 0.3, 0.0, 0.01, -0.01, 0.02, 0.01],
        ..Default::default()
    };
    let a = app.client.step(t.on_a(next(&t.a))).await.unwrap().into_inner();
    let b = app.client.step(on_session(&t.b, &t.secret_b, next(&t.b))).await.unwrap().into_inner();
    let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    assert_eq!(bits(&a.u), bits(&b.u), "a refused step changed the session");
    assert_eq!(bits(&a.d_hat), bits(&b.d_hat));
}

fn setpoint(values: Vec<f64>) -> Option<pb::Reference> {
    Some(pb::Reference { kind: Some(reference::Kind::Setpoint(pb::Setpoint { values })) })
}

fn preview(values: Vec<f64>) -> Option<pb::Reference> {
    Some(pb::Reference { kind: Some(reference::Kind::Preview(pb::Preview { values })) })
}

fn with_entry(n: usize, i: usize, v: f64) -> Vec<f64> {
    let mut out = zeros(n);
    out[i] = v;
    out
}

#[tokio::test]
async fn bad_step_data_is_refused_naming_the_entry_and_changes_nothing_grpc() {
    let svc = service();
    // A message limit large enough for a 10⁶-row preview (64 MB), so that the service's own
    // preview limit is what refuses it; the default 4 MiB limit refuses it earlier, below.
    let big = GrpcOptions { max_message_bytes: 128 * 1024 * 1024, ..GrpcOptions::default() };
    let mut app = grpc(svc.clone(), big).await;
    let t = twins_grpc(&mut app).await;
    let base = || pb::StepRequest { session_id: t.a.clone(), k: 1, outputs: zeros(8), ..Default::default() };
    let cases = [
        (pb::StepRequest { outputs: with_entry(8, 3, f64::NAN), ..base() }, "outputs[3]"),
        (pb::StepRequest { outputs: with_entry(8, 0, f64::INFINITY), ..base() }, "outputs[0]"),
        (pb::StepRequest { outputs: with_entry(8, 5, -1e300), ..base() }, "outputs[5]"),
        (pb::StepRequest { state: with_entry(16, 9, f64::NEG_INFINITY), ..base() }, "state[9]"),
        (pb::StepRequest { state: with_entry(16, 15, f64::NAN), ..base() }, "state[15]"),
        (pb::StepRequest { state: zeros(100_000), ..base() }, "state"),
        (pb::StepRequest { outputs: zeros(100_000), ..base() }, "outputs"),
        (pb::StepRequest { reference: setpoint(with_entry(8, 2, f64::NAN)), ..base() }, "reference.setpoint[2]"),
        (
            pb::StepRequest { reference: preview(with_entry(16, 9, f64::INFINITY)), ..base() },
            "reference.preview[1][1]",
        ),
        (pb::StepRequest { reference: preview(zeros(8 * 1_000_000)), ..base() }, "reference.preview"),
        (pb::StepRequest { reference: preview(zeros(8 * 1_000_000 + 1)), ..base() }, "reference.preview"),
        // A malformed retry of the last index is refused too.
        (pb::StepRequest { k: 0, outputs: with_entry(8, 1, f64::NAN), ..base() }, "outputs[1]"),
    ];
    for (req, field) in cases {
        assert_invalid(app.client.step(t.on_a(req)).await, field);
    }
    // The largest index a client can send is a stale one, not an overflow (it was a panic).
    let s = app.client.step(t.on_a(pb::StepRequest { k: u64::MAX, ..base() })).await.unwrap_err();
    assert_eq!(s.code(), Code::FailedPrecondition, "{s:?}");
    // In a stream, the same refusal comes back in-band and the stream goes on.
    let (tx, rx) = tokio::sync::mpsc::channel(4);
    let mut replies =
        app.client.step_stream(t.on_a(tokio_stream::wrappers::ReceiverStream::new(rx))).await.unwrap().into_inner();
    tx.send(pb::StepRequest { outputs: with_entry(8, 6, f64::NAN), ..base() }).await.unwrap();
    let reply = replies.message().await.unwrap().unwrap();
    assert_eq!(reply.error_code.as_deref(), Some("INVALID_ARGUMENT"), "{reply:?}");
    assert_eq!(reply.error[0].field, "outputs[6]");
    drop(tx);
    assert_twins_grpc(&mut app, &svc, &t).await;

    // At the default 4 MiB, a 64 MB preview is refused by size before it is decoded.
    let mut small = grpc(svc.clone(), GrpcOptions::default()).await;
    let req = pb::StepRequest {
        session_id: t.a.clone(),
        k: 2,
        outputs: zeros(8),
        reference: preview(zeros(8_000_000)),
        ..Default::default()
    };
    let s = small.client.step(t.on_a(req)).await.unwrap_err();
    assert_eq!(s.code(), Code::OutOfRange, "{s:?}");
    assert_eq!(svc.sessions.get(&t.a, &t.secret_a).unwrap().next_k, 2);
}

// ---------------------------------------------------------------------------------------------
// Session settings: deadline and reference
// ---------------------------------------------------------------------------------------------

#[tokio::test]
async fn absurd_deadlines_and_references_are_refused_naming_the_field_rest() {
    let svc = service();
    let app = router(svc.clone(), RestOptions::default());
    let cases = [
        (r#"{"deadline_us": -5}"#, StatusCode::UNPROCESSABLE_ENTITY, "deadline_us"),
        (r#"{"deadline_us": 0}"#, StatusCode::UNPROCESSABLE_ENTITY, "deadline_us"),
        (r#"{"deadline_us": 1e300}"#, StatusCode::UNPROCESSABLE_ENTITY, "deadline_us"),
        (r#"{"deadline_us": 4e9}"#, StatusCode::UNPROCESSABLE_ENTITY, "deadline_us"),
        // NaN and infinity are not JSON: the body is refused as such.
        (r#"{"deadline_us": NaN}"#, StatusCode::BAD_REQUEST, "body"),
        (r#"{"deadline_us": 1e999}"#, StatusCode::BAD_REQUEST, "body"),
        (r#"{"reference": [1e300, 0, 0, 0, 0, 0, 0, 0]}"#, StatusCode::UNPROCESSABLE_ENTITY, "reference[0]"),
        (r#"{"reference": [0, 0, 0, 0, 0, 0, 0, -2e6]}"#, StatusCode::UNPROCESSABLE_ENTITY, "reference[7]"),
    ];
    for (body, status, field) in cases {
        assert_problem(&post(&app, "/v1/sessions", body).await, status, field);
    }
    assert_eq!(svc.sessions.len(), 0, "a refused create left a session");
}

#[tokio::test]
async fn absurd_deadlines_and_references_are_refused_naming_the_field_grpc() {
    let svc = service();
    let mut app = grpc(svc.clone(), GrpcOptions::default()).await;
    for us in [-5.0, 0.0, f64::NAN, f64::INFINITY, f64::NEG_INFINITY, 1e300, 4e9] {
        let req = pb::CreateSessionRequest { deadline_us: Some(us), ..Default::default() };
        assert_invalid(app.client.create_session(req).await, "deadline_us");
    }
    for (reference, field) in [
        (with_entry(8, 0, f64::NAN), "reference[0]"),
        (with_entry(8, 4, f64::INFINITY), "reference[4]"),
        (with_entry(8, 7, 1e300), "reference[7]"),
        (zeros(1_000), "reference"),
    ] {
        let req = pb::CreateSessionRequest { reference, ..Default::default() };
        assert_invalid(app.client.create_session(req).await, field);
    }
    assert_eq!(svc.sessions.len(), 0, "a refused create left a session");
}

// ---------------------------------------------------------------------------------------------
// Bytes that are not protobuf
// ---------------------------------------------------------------------------------------------

/// A codec that sends and receives raw bytes, to put a malformed message on the wire.
#[derive(Clone, Copy, Default)]
struct RawBytes;

impl tonic::codec::Codec for RawBytes {
    type Encode = Vec<u8>;
    type Decode = Vec<u8>;
    type Encoder = RawBytes;
    type Decoder = RawBytes;
    fn encoder(&mut self) -> RawBytes {
        RawBytes
    }
    fn decoder(&mut self) -> RawBytes {
        RawBytes
    }
}

impl tonic::codec::Encoder for RawBytes {
    type Item = Vec<u8>;
    type Error = Status;
    fn encode(&mut self, item: Vec<u8>, buf: &mut tonic::codec::EncodeBuf<'_>) -> Result<(), Status> {
        prost::bytes::BufMut::put_slice(buf, &item);
        Ok(())
    }
}

impl tonic::codec::Decoder for RawBytes {
    type Item = Vec<u8>;
    type Error = Status;
    fn decode(&mut self, buf: &mut tonic::codec::DecodeBuf<'_>) -> Result<Option<Vec<u8>>, Status> {
        let mut out = vec![0; prost::bytes::Buf::remaining(buf)];
        prost::bytes::Buf::copy_to_slice(buf, &mut out);
        Ok(Some(out))
    }
}

#[tokio::test]
async fn a_message_that_is_not_protobuf_is_invalid_argument_on_every_method() {
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let addr: SocketAddr = listener.local_addr().unwrap();
    let (_stop, stopped) = oneshot::channel::<()>();
    tokio::spawn(serve(listener, service(), GrpcOptions::default(), async {
        let _ = stopped.await;
    }));
    let channel = Endpoint::from_shared(format!("http://{addr}")).unwrap().connect().await.unwrap();
    let mut grpc = tonic::client::Grpc::new(channel);
    // Field 1, length-delimited, with a length that never ends: no message type decodes it.
    let garbage = || vec![0x0a, 0xff];
    let path = |m: &str| format!("/payload_mpc.v1.Controller/{m}").parse::<tonic::codegen::http::uri::PathAndQuery>().unwrap();
    let unary = ["CreateSession", "GetSession", "ListSessions", "ResetSession", "DeleteSession", "Step", "RunMission"];
    for method in unary {
        grpc.ready().await.unwrap();
        let r = grpc.unary(GrpcRequest::new(garbage()), path(method), RawBytes).await;
        let s = r.expect_err(method);
        assert_eq!(s.code(), Code::InvalidArgument, "{method}: {s:?}");
        assert!(s.message().contains("not valid protobuf"), "{method}: {}", s.message());
    }
    grpc.ready().await.unwrap();
    let s = match grpc.server_streaming(GrpcRequest::new(garbage()), path("RunSweep"), RawBytes).await {
        Err(s) => s,
        Ok(r) => r.into_inner().message().await.expect_err("RunSweep answered a malformed request"),
    };
    assert_eq!(s.code(), Code::InvalidArgument, "RunSweep: {s:?}");
    // The server goes on serving well-formed calls.
    let mut client = ControllerClient::connect(format!("http://{addr}")).await.unwrap();
    client.create_session(pb::CreateSessionRequest::default()).await.unwrap();
}
