//! Session isolation on both transports: a session opens only to its own secret, a routing id must name the request's session, a stream serves one session, and listing sessions is an operator's call.
//!
//! Every request here spells out its metadata or headers, so the tests say the wire contract:
//! `x-session-secret` / `x-session-id` (gRPC) and `X-Session-Secret` (REST).

use std::net::SocketAddr;
use std::time::Duration;

use axum::body::{to_bytes, Body};
use axum::http::{header, Method, Request as HttpRequest, StatusCode};
use axum::Router;
use serde_json::{json, Value};
use tokio::sync::oneshot;
use tonic::transport::{Channel, Endpoint};
use tonic::{Code, Request, Status};
use tonic_types::StatusExt;
use tower::ServiceExt;

use payload_mpc::api::grpc::pb::{self, controller_client::ControllerClient};
use payload_mpc::api::grpc::{serve, GrpcOptions};
use payload_mpc::api::rest::{router, RestOptions};
use payload_mpc::service::{Limits, Service, WorkLimits};

// ---------------------------------------------------------------------------------------------
// Fixtures
// ---------------------------------------------------------------------------------------------

fn service() -> Service {
    Service::new(Limits::default(), WorkLimits { sweep_threads: 1, ..WorkLimits::default() })
}

/// A gRPC server on 127.0.0.1:0 over `service`; dropping it shuts the server down.
struct Grpc {
    client: ControllerClient<Channel>,
    _stop: oneshot::Sender<()>,
}

async fn grpc_on(service: Service, opts: GrpcOptions) -> Grpc {
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let addr: SocketAddr = listener.local_addr().unwrap();
    let (tx, rx) = oneshot::channel::<()>();
    tokio::spawn(serve(listener, service, opts, async {
        let _ = rx.await;
    }));
    let channel = Endpoint::from_shared(format!("http://{addr}")).unwrap().connect().await.unwrap();
    Grpc { client: ControllerClient::new(channel), _stop: tx }
}

async fn grpc() -> Grpc {
    grpc_on(service(), GrpcOptions::default()).await
}

/// A session as its creator holds it.
#[derive(Debug, Clone)]
struct Key {
    id: String,
    secret: String,
}

/// `message` with the given metadata (`None`: not sent).
fn with_metadata<T>(message: T, secret: Option<&str>, routing_id: Option<&str>) -> Request<T> {
    let mut r = Request::new(message);
    if let Some(s) = secret {
        r.metadata_mut().insert("x-session-secret", s.parse().unwrap());
    }
    if let Some(id) = routing_id {
        r.metadata_mut().insert("x-session-id", id.parse().unwrap());
    }
    r
}

async fn grpc_create(g: &mut Grpc) -> Key {
    let info = g.client.create_session(pb::CreateSessionRequest::default()).await.unwrap().into_inner();
    assert_eq!(info.secret.len(), 64, "the create reply carries the secret");
    assert!(info.secret.chars().all(|c| c.is_ascii_hexdigit()), "{}", info.secret);
    Key { id: info.id, secret: info.secret }
}

fn outputs_at(k: u64) -> Vec<f64> {
    let t = k as f64 * 0.1;
    vec![0.1 * t, 0.2 * t, 0.3 * t, 0.0, 0.0, 0.0, 0.01 * t.sin(), 0.0]
}

fn step_req(id: &str, k: u64) -> pb::StepRequest {
    pb::StepRequest { session_id: id.into(), k, outputs: outputs_at(k), ..Default::default() }
}

fn session_ref(id: &str) -> pb::SessionRef {
    pb::SessionRef { session_id: id.into() }
}

/// Asserts a refusal of the session secret: PERMISSION_DENIED with a field violation on `secret`.
#[track_caller]
fn assert_denied<T: std::fmt::Debug>(r: Result<T, Status>, what: &str) {
    let s = r.expect_err(what);
    assert_eq!(s.code(), Code::PermissionDenied, "{what}: {s:?}");
    let v = s.get_details_bad_request().expect("a BadRequest detail").field_violations;
    assert_eq!(v[0].field, "secret", "{what}");
    assert!(s.message().contains("x-session-secret"), "{what}: {}", s.message());
}

/// Asserts INVALID_ARGUMENT naming `session_id`.
#[track_caller]
fn assert_wrong_session<T: std::fmt::Debug>(r: Result<T, Status>, what: &str) {
    let s = r.expect_err(what);
    assert_eq!(s.code(), Code::InvalidArgument, "{what}: {s:?}");
    assert_eq!(s.get_details_bad_request().unwrap().field_violations[0].field, "session_id", "{what}");
}

async fn grpc_info(g: &mut Grpc, key: &Key) -> pb::SessionInfo {
    let r = with_metadata(session_ref(&key.id), Some(&key.secret), Some(&key.id));
    g.client.get_session(r).await.unwrap().into_inner()
}

// ---------------------------------------------------------------------------------------------
// gRPC
// ---------------------------------------------------------------------------------------------

#[tokio::test]
async fn grpc_another_session_s_secret_or_none_opens_nothing() {
    let mut g = grpc().await;
    let a = grpc_create(&mut g).await;
    let b = grpc_create(&mut g).await;
    let first = g.client.step(with_metadata(step_req(&a.id, 0), Some(&a.secret), Some(&a.id))).await.unwrap();
    let first = first.into_inner();
    let before = grpc_info(&mut g, &a).await;
    assert_eq!((before.next_k, before.secret.as_str()), (1, ""), "only the create reply carries the secret");

    // B holds its own session; with A's id it may present its secret, none, or a guess.
    for (secret, label) in [(Some(b.secret.as_str()), "B's secret"), (None, "no secret"), (Some("0"), "a guess")] {
        for routing in [Some(a.id.as_str()), None] {
            let what = format!("{label}, x-session-id {routing:?}");
            let r = g.client.get_session(with_metadata(session_ref(&a.id), secret, routing)).await;
            assert_denied(r, &format!("GetSession with {what}"));
            let r = g.client.step(with_metadata(step_req(&a.id, 1), secret, routing)).await;
            assert_denied(r, &format!("Step with {what}"));
            let r = g.client.reset_session(with_metadata(session_ref(&a.id), secret, routing)).await;
            assert_denied(r, &format!("ResetSession with {what}"));
            let r = g.client.delete_session(with_metadata(session_ref(&a.id), secret, routing)).await;
            assert_denied(r, &format!("DeleteSession with {what}"));
        }
    }
    // A missing secret and a wrong one are told apart in the message only.
    let none = g.client.get_session(with_metadata(session_ref(&a.id), None, None)).await.unwrap_err();
    assert!(none.message().contains("got none"), "{}", none.message());

    // A is exactly as it was: same index and status, and its next step answers as it would have.
    let after = grpc_info(&mut g, &a).await;
    assert_eq!((after.next_k, &after.last_status), (before.next_k, &before.last_status));
    let retry = g.client.step(with_metadata(step_req(&a.id, 0), Some(&a.secret), Some(&a.id))).await.unwrap();
    assert_eq!(retry.into_inner(), first, "a retry of step 0 still answers the cached reply");
    let next = g.client.step(with_metadata(step_req(&a.id, 1), Some(&a.secret), Some(&a.id))).await.unwrap();
    assert_eq!(next.into_inner().k, 1);

    // The right secret works for every call, with or without x-session-id.
    let r = g.client.reset_session(with_metadata(session_ref(&a.id), Some(&a.secret), None)).await.unwrap();
    assert_eq!(r.into_inner().next_k, 0);
    g.client.delete_session(with_metadata(session_ref(&a.id), Some(&a.secret), Some(&a.id))).await.unwrap();
    let gone = g.client.get_session(with_metadata(session_ref(&a.id), Some(&a.secret), None)).await.unwrap_err();
    assert_eq!(gone.code(), Code::NotFound);
    // B was never touched.
    assert_eq!(grpc_info(&mut g, &b).await.next_k, 0);
}

#[tokio::test]
async fn grpc_a_routing_id_that_differs_from_the_request_is_refused() {
    let mut g = grpc().await;
    let a = grpc_create(&mut g).await;
    let b = grpc_create(&mut g).await;
    // A's request with A's secret, routed as B's: a proxy would have sent it to B's server.
    let r = g.client.get_session(with_metadata(session_ref(&a.id), Some(&a.secret), Some(&b.id))).await;
    assert_wrong_session(r, "GetSession");
    let r = g.client.step(with_metadata(step_req(&a.id, 0), Some(&a.secret), Some(&b.id))).await;
    assert_wrong_session(r, "Step");
    let r = g.client.reset_session(with_metadata(session_ref(&a.id), Some(&a.secret), Some(&b.id))).await;
    assert_wrong_session(r, "ResetSession");
    let r = g.client.delete_session(with_metadata(session_ref(&a.id), Some(&a.secret), Some(&b.id))).await;
    let s = r.unwrap_err();
    assert_eq!(s.code(), Code::InvalidArgument);
    assert!(s.message().contains(&a.id) && s.message().contains(&b.id), "names both: {}", s.message());
    // Nothing happened to either.
    assert_eq!(grpc_info(&mut g, &a).await.next_k, 0);
    assert_eq!(grpc_info(&mut g, &b).await.next_k, 0);
}

/// A stream's replies to `requests`, sent one at a time with `metadata` on the call.
async fn stream_replies(
    g: &mut Grpc,
    requests: Vec<pb::StepRequest>,
    secret: Option<&str>,
    routing: Option<&str>,
) -> Vec<pb::StepReply> {
    let n = requests.len();
    let call = with_metadata(tokio_stream::iter(requests), secret, routing);
    let mut replies = g.client.step_stream(call).await.unwrap().into_inner();
    let mut out = Vec::new();
    while let Some(r) = tokio::time::timeout(Duration::from_secs(10), replies.message()).await.unwrap().unwrap() {
        out.push(r);
    }
    assert_eq!(out.len(), n, "one reply per request");
    out
}

#[tokio::test]
async fn grpc_a_stream_serves_only_its_session_and_only_with_its_secret() {
    let mut g = grpc().await;
    let a = grpc_create(&mut g).await;
    let b = grpc_create(&mut g).await;

    // B's secret on a stream for A: every step refused in-band, the stream stays open.
    let replies =
        stream_replies(&mut g, vec![step_req(&a.id, 0), step_req(&a.id, 0)], Some(&b.secret), Some(&a.id)).await;
    for r in &replies {
        assert_eq!(r.error_code.as_deref(), Some("PERMISSION_DENIED"), "{r:?}");
        assert_eq!(r.error[0].field, "secret");
        assert!(r.u.is_empty());
    }
    // No secret at all: the same.
    let replies = stream_replies(&mut g, vec![step_req(&a.id, 0)], None, Some(&a.id)).await;
    assert_eq!(replies[0].error_code.as_deref(), Some("PERMISSION_DENIED"));
    assert_eq!(grpc_info(&mut g, &a).await.next_k, 0, "A was not stepped");

    // Bound by x-session-id: B's request on A's stream is refused, A's go on.
    let replies = stream_replies(
        &mut g,
        vec![step_req(&a.id, 0), step_req(&b.id, 0), step_req(&a.id, 1)],
        Some(&a.secret),
        Some(&a.id),
    )
    .await;
    assert_eq!((replies[0].k, replies[0].error_code.clone()), (0, None));
    assert_eq!(replies[1].error_code.as_deref(), Some("INVALID_ARGUMENT"));
    assert_eq!(replies[1].error[0].field, "session_id");
    assert!(replies[1].error[0].description.contains("x-session-id"), "{:?}", replies[1].error);
    assert_eq!((replies[2].k, replies[2].error_code.clone()), (1, None));

    // Without x-session-id the first request binds it.
    let replies =
        stream_replies(&mut g, vec![step_req(&a.id, 2), step_req(&b.id, 0), step_req(&a.id, 3)], Some(&a.secret), None)
            .await;
    assert_eq!(replies[0].error_code, None);
    assert_eq!(replies[1].error[0].field, "session_id");
    assert!(replies[1].error[0].description.contains("first request"), "{:?}", replies[1].error);
    assert_eq!(replies[2].error_code, None);

    // A stream whose first request is for another session than its x-session-id is refused too.
    let replies = stream_replies(&mut g, vec![step_req(&b.id, 0)], Some(&b.secret), Some(&a.id)).await;
    assert_eq!(replies[0].error[0].field, "session_id");

    assert_eq!(grpc_info(&mut g, &a).await.next_k, 4);
    let b_now = grpc_info(&mut g, &Key { id: b.id.clone(), secret: b.secret.clone() }).await;
    assert_eq!(b_now.next_k, 0, "B was never stepped");
}

#[tokio::test]
async fn grpc_listing_sessions_needs_a_server_token() {
    let mut open = grpc().await;
    grpc_create(&mut open).await;
    let s = open.client.list_sessions(pb::ListSessionsRequest {}).await.unwrap_err();
    assert_eq!(s.code(), Code::PermissionDenied, "{s:?}");
    assert!(s.message().contains("--auth-token"), "{}", s.message());

    let mut guarded = grpc_on(service(), GrpcOptions { auth_token: Some("op".into()), ..Default::default() }).await;
    fn bearer<T>(m: T) -> Request<T> {
        let mut r = Request::new(m);
        r.metadata_mut().insert("authorization", "Bearer op".parse().unwrap());
        r
    }
    let info = guarded.client.create_session(bearer(pb::CreateSessionRequest::default())).await.unwrap().into_inner();
    let listed = guarded.client.list_sessions(bearer(pb::ListSessionsRequest {})).await.unwrap().into_inner();
    assert_eq!(listed.sessions.len(), 1);
    assert_eq!(listed.sessions[0].id, info.id);
    assert_eq!(listed.sessions[0].secret, "", "no secret in a list");
    // The token does not stand in for a session's secret.
    let mut r = bearer(session_ref(&info.id));
    r.metadata_mut().insert("x-session-id", info.id.parse().unwrap());
    assert_denied(guarded.client.get_session(r).await, "GetSession with the token only");
}

// ---------------------------------------------------------------------------------------------
// REST
// ---------------------------------------------------------------------------------------------

struct Reply {
    status: StatusCode,
    headers: axum::http::HeaderMap,
    body: Value,
}

/// One request; `secret` is sent as `X-Session-Secret` when given.
async fn call(app: &Router, method: Method, uri: &str, body: Option<Value>, secret: Option<&[u8]>) -> Reply {
    let mut b = HttpRequest::builder().method(method).uri(uri);
    if let Some(s) = secret {
        b = b.header("x-session-secret", axum::http::HeaderValue::from_bytes(s).unwrap());
    }
    let req = match body {
        Some(v) => b.header(header::CONTENT_TYPE, "application/json").body(Body::from(v.to_string())).unwrap(),
        None => b.body(Body::empty()).unwrap(),
    };
    let response = app.clone().oneshot(req).await.unwrap();
    let (status, headers) = (response.status(), response.headers().clone());
    let bytes = to_bytes(response.into_body(), usize::MAX).await.unwrap();
    Reply { status, headers, body: serde_json::from_slice(&bytes).unwrap_or(Value::Null) }
}

async fn rest_create(app: &Router) -> Key {
    let r = call(app, Method::POST, "/v1/sessions", Some(json!({})), None).await;
    assert_eq!(r.status, StatusCode::CREATED, "{}", r.body);
    assert_eq!(r.headers[header::CACHE_CONTROL], "no-store", "the body carries a credential");
    let secret = r.body["secret"].as_str().unwrap().to_string();
    assert_eq!(secret.len(), 64);
    assert!(secret.chars().all(|c| c.is_ascii_hexdigit()), "{secret}");
    Key { id: r.body["id"].as_str().unwrap().to_string(), secret }
}

#[track_caller]
fn assert_403(r: &Reply, what: &str) {
    assert_eq!(r.status, StatusCode::FORBIDDEN, "{what}: {}", r.body);
    assert_eq!(r.headers[header::CONTENT_TYPE], "application/problem+json", "{what}");
    assert_eq!(r.body["type"], "urn:payload-mpc:problem:permission-denied", "{what}");
    assert_eq!(r.body["errors"][0]["field"], "secret", "{what}");
    assert!(r.body["detail"].as_str().unwrap().contains("X-Session-Secret"), "{what}: {}", r.body);
}

#[tokio::test]
async fn rest_another_session_s_secret_or_none_opens_nothing() {
    let app = router(service(), RestOptions::default());
    let a = rest_create(&app).await;
    let b = rest_create(&app).await;
    let at = |path: &str| format!("/v1/sessions/{}{path}", a.id);
    let step0 = json!({"k": 0, "outputs": outputs_at(0)});
    let first = call(&app, Method::POST, &at("/step"), Some(step0.clone()), Some(a.secret.as_bytes())).await;
    assert_eq!(first.status, StatusCode::OK, "{}", first.body);
    let before = call(&app, Method::GET, &at(""), None, Some(a.secret.as_bytes())).await;
    assert_eq!(before.body["next_k"], 1);
    assert!(before.body.get("secret").is_none(), "only the create reply carries the secret: {}", before.body);

    let guesses: [(Option<&[u8]>, &str); 5] = [
        (Some(b.secret.as_bytes()), "B's secret"),
        (None, "no secret"),
        (Some(b""), "an empty header"),
        (Some(&a.secret.as_bytes()[..63]), "A's secret less a digit"),
        (Some(b"\xff\xfe"), "bytes that are not text"),
    ];
    for (secret, label) in guesses {
        let r = call(&app, Method::GET, &at(""), None, secret).await;
        assert_403(&r, &format!("GET with {label}"));
        let r = call(&app, Method::POST, &at("/step"), Some(json!({"k": 1, "outputs": outputs_at(1)})), secret).await;
        assert_403(&r, &format!("step with {label}"));
        let r = call(&app, Method::POST, &at("/reset"), None, secret).await;
        assert_403(&r, &format!("reset with {label}"));
        let r = call(&app, Method::DELETE, &at(""), None, secret).await;
        assert_403(&r, &format!("DELETE with {label}"));
    }
    let none = call(&app, Method::GET, &at(""), None, None).await;
    assert!(none.body["detail"].as_str().unwrap().contains("got none"), "{}", none.body);
    let wrong = call(&app, Method::GET, &at(""), None, Some(b.secret.as_bytes())).await;
    assert!(!wrong.body["detail"].as_str().unwrap().contains("got none"), "{}", wrong.body);
    assert!(!wrong.body.to_string().contains(&a.secret), "a refusal never shows the secret");

    // A is exactly as it was; its retry answers the cached reply and its next step goes on.
    let after = call(&app, Method::GET, &at(""), None, Some(a.secret.as_bytes())).await;
    assert_eq!((&after.body["next_k"], &after.body["last_status"]), (&before.body["next_k"], &before.body["last_status"]));
    let retry = call(&app, Method::POST, &at("/step"), Some(step0), Some(a.secret.as_bytes())).await;
    assert_eq!(retry.body, first.body);
    let next = call(&app, Method::POST, &at("/step"), Some(json!({"k": 1, "outputs": outputs_at(1)})), Some(a.secret.as_bytes())).await;
    assert_eq!(next.body["k"], 1, "{}", next.body);

    // The right secret resets and deletes.
    let r = call(&app, Method::POST, &at("/reset"), None, Some(a.secret.as_bytes())).await;
    assert_eq!((r.status, &r.body["next_k"]), (StatusCode::OK, &json!(0)));
    let r = call(&app, Method::DELETE, &at(""), None, Some(a.secret.as_bytes())).await;
    assert_eq!(r.status, StatusCode::NO_CONTENT);
    let r = call(&app, Method::GET, &at(""), None, Some(a.secret.as_bytes())).await;
    assert_eq!(r.status, StatusCode::NOT_FOUND);
    let r = call(&app, Method::GET, &format!("/v1/sessions/{}", b.id), None, Some(b.secret.as_bytes())).await;
    assert_eq!(r.body["next_k"], 0, "B was never touched");
}

#[tokio::test]
async fn rest_listing_sessions_needs_a_server_token() {
    let open = router(service(), RestOptions::default());
    rest_create(&open).await;
    let r = call(&open, Method::GET, "/v1/sessions", None, None).await;
    assert_eq!(r.status, StatusCode::FORBIDDEN, "{}", r.body);
    assert_eq!(r.body["type"], "urn:payload-mpc:problem:permission-denied");
    assert!(r.body["detail"].as_str().unwrap().contains("--auth-token"), "{}", r.body);

    let guarded = router(service(), RestOptions { auth_token: Some("op".into()), ..RestOptions::default() });
    let bearer = |method: Method, uri: &str, secret: Option<&str>| {
        let mut b = HttpRequest::builder().method(method).uri(uri).header(header::AUTHORIZATION, "Bearer op");
        if let Some(s) = secret {
            b = b.header("x-session-secret", s);
        }
        b.body(Body::empty()).unwrap()
    };
    let created = guarded.clone().oneshot(bearer(Method::POST, "/v1/sessions", None)).await.unwrap();
    assert_eq!(created.status(), StatusCode::CREATED);
    let created: Value = serde_json::from_slice(&to_bytes(created.into_body(), usize::MAX).await.unwrap()).unwrap();
    let listed = guarded.clone().oneshot(bearer(Method::GET, "/v1/sessions", None)).await.unwrap();
    assert_eq!(listed.status(), StatusCode::OK);
    let listed: Value = serde_json::from_slice(&to_bytes(listed.into_body(), usize::MAX).await.unwrap()).unwrap();
    let sessions = listed["sessions"].as_array().unwrap();
    assert_eq!(sessions.len(), 1);
    assert_eq!(sessions[0]["id"], created["id"]);
    assert!(sessions[0].get("secret").is_none(), "no secret in a list: {listed}");
    assert!(!listed.to_string().contains(created["secret"].as_str().unwrap()));
    // The token does not stand in for a session's secret.
    let uri = format!("/v1/sessions/{}", created["id"].as_str().unwrap());
    let r = guarded.clone().oneshot(bearer(Method::GET, &uri, None)).await.unwrap();
    assert_eq!(r.status(), StatusCode::FORBIDDEN);
    let r = guarded.clone().oneshot(bearer(Method::GET, &uri, created["secret"].as_str())).await.unwrap();
    assert_eq!(r.status(), StatusCode::OK);
}

// ---------------------------------------------------------------------------------------------
// Both transports, one store
// ---------------------------------------------------------------------------------------------

#[tokio::test]
async fn a_secret_opens_its_session_on_either_transport() {
    let shared = service();
    let mut g = grpc_on(shared.clone(), GrpcOptions::default()).await;
    let rest = router(shared, RestOptions::default());
    let a = rest_create(&rest).await;
    let r = g.client.step(with_metadata(step_req(&a.id, 0), Some(&a.secret), Some(&a.id))).await.unwrap();
    assert_eq!(r.into_inner().k, 0);
    let b = grpc_create(&mut g).await;
    let r = call(&rest, Method::GET, &format!("/v1/sessions/{}", b.id), None, Some(b.secret.as_bytes())).await;
    assert_eq!(r.status, StatusCode::OK);
    // And is refused on either with the other's.
    let r = call(&rest, Method::GET, &format!("/v1/sessions/{}", a.id), None, Some(b.secret.as_bytes())).await;
    assert_403(&r, "REST, B's secret for A");
    assert_denied(
        g.client.get_session(with_metadata(session_ref(&b.id), Some(&a.secret), Some(&b.id))).await,
        "gRPC, A's secret for B",
    );
}
