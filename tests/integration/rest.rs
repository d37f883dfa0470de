//! The REST transport end to end: routes through `Router::oneshot`, plus one real server on 127.0.0.1:0.

use std::collections::HashMap;
use std::sync::{LazyLock, Mutex};
use std::time::{Duration, Instant};

use axum::body::{to_bytes, Body};
use axum::http::{header, HeaderMap, Method, Request, StatusCode};
use axum::Router;
use serde_json::{json, Value};
use tower::ServiceExt;

use payload_mpc::api::rest::{router, RestOptions};
use payload_mpc::service::{Limits, Service, WorkLimits};

use super::both::service;

// ---------------------------------------------------------------------------------------------
// Fixtures
// ---------------------------------------------------------------------------------------------

fn app() -> Router {
    router(service(), RestOptions::default())
}

fn app_with(opts: RestOptions) -> Router {
    router(service(), opts)
}

/// A server with a token, every request to it sent by the operator (the token added on the
/// way in): for the operator's call, listing sessions.
fn operator_app() -> Router {
    const TOKEN: &str = "operator-token";
    router(service(), RestOptions { auth_token: Some(TOKEN.into()), ..RestOptions::default() }).layer(
        axum::middleware::map_request(|mut req: Request<Body>| async move {
            req.headers_mut().insert(header::AUTHORIZATION, format!("Bearer {TOKEN}").parse().unwrap());
            req
        }),
    )
}

/// The secret of every session these tests created, by id (ids are unique across the whole
/// test binary): [`send`] sends it with every call on the session, as a client does.
static SECRETS: LazyLock<Mutex<HashMap<String, String>>> = LazyLock::new(Mutex::default);

/// The session id a `/v1/sessions/{id}…` URI names.
fn session_of(uri: &str) -> Option<&str> {
    let rest = uri.strip_prefix("/v1/sessions/")?;
    Some(rest.split(['/', '?']).next().unwrap_or(rest))
}

/// A response, its body parsed as JSON when it is JSON (else a string).
struct Reply {
    status: StatusCode,
    headers: HeaderMap,
    body: Value,
    text: String,
}

async fn send_raw(app: &Router, req: Request<Body>) -> Reply {
    let response = app.clone().oneshot(req).await.unwrap();
    let status = response.status();
    let headers = response.headers().clone();
    let bytes = to_bytes(response.into_body(), usize::MAX).await.unwrap();
    let text = String::from_utf8_lossy(&bytes).to_string();
    let body = serde_json::from_slice(&bytes).unwrap_or(Value::String(text.clone()));
    Reply { status, headers, body, text }
}

/// One request; a call on a session this binary created carries its `X-Session-Secret`, and a
/// session created here has its secret remembered.
async fn send(app: &Router, method: Method, uri: &str, body: Option<Value>) -> Reply {
    let creating = method == Method::POST && uri == "/v1/sessions";
    let mut builder = Request::builder().method(method).uri(uri);
    if let Some(secret) = session_of(uri).and_then(|id| SECRETS.lock().unwrap().get(id).cloned()) {
        builder = builder.header("x-session-secret", secret);
    }
    let req = match body {
        Some(v) => builder.header(header::CONTENT_TYPE, "application/json").body(Body::from(v.to_string())).unwrap(),
        None => builder.body(Body::empty()).unwrap(),
    };
    let r = send_raw(app, req).await;
    if creating && r.status == StatusCode::CREATED {
        let (id, secret) = (r.body["id"].as_str().unwrap(), r.body["secret"].as_str().unwrap());
        SECRETS.lock().unwrap().insert(id.to_string(), secret.to_string());
    }
    r
}

async fn get(app: &Router, uri: &str) -> Reply {
    send(app, Method::GET, uri, None).await
}

async fn post(app: &Router, uri: &str, body: Value) -> Reply {
    send(app, Method::POST, uri, Some(body)).await
}

/// Creates a session from `body` and returns its id.
async fn create(app: &Router, body: Value) -> String {
    let r = post(app, "/v1/sessions", body).await;
    assert_eq!(r.status, StatusCode::CREATED, "{}", r.text);
    r.body["id"].as_str().unwrap().to_string()
}

/// Hovering at the origin, at rest.
fn hover_outputs() -> Value {
    json!([0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0])
}

async fn step(app: &Router, id: &str, body: Value) -> Reply {
    post(app, &format!("/v1/sessions/{id}/step"), body).await
}

/// Checks that `r` is a problem+json document with `status` naming `field` first.
fn assert_problem(r: &Reply, status: StatusCode, field: &str) {
    assert_eq!(r.status, status, "{}", r.text);
    assert_eq!(r.headers[header::CONTENT_TYPE], "application/problem+json", "{}", r.text);
    for key in ["type", "title", "status", "detail", "errors"] {
        assert!(r.body.get(key).is_some(), "problem without `{key}`: {}", r.text);
    }
    assert_eq!(r.body["status"], status.as_u16());
    let errors = r.body["errors"].as_array().unwrap();
    assert!(!errors.is_empty(), "no field named: {}", r.text);
    assert_eq!(errors[0]["field"], field, "{}", r.text);
    assert!(!errors[0]["message"].as_str().unwrap().is_empty());
}

fn is_hex_id(s: &str) -> bool {
    s.len() == 32 && s.chars().all(|c| c.is_ascii_hexdigit() && !c.is_ascii_uppercase())
}

// ---------------------------------------------------------------------------------------------
// Sessions
// ---------------------------------------------------------------------------------------------

#[tokio::test]
async fn a_create_names_its_location_and_an_empty_body_is_the_defaults() {
    // What a new session holds is `both::an_empty_create_…`; here, what only REST has.
    let app = app();
    let r = post(&app, "/v1/sessions", json!({})).await;
    assert_eq!(r.status, StatusCode::CREATED, "{}", r.text);
    let id = r.body["id"].as_str().unwrap();
    assert!(is_hex_id(id), "{id}");
    assert_eq!(r.headers[header::LOCATION], format!("/v1/sessions/{id}"));
    assert_eq!(r.headers[header::CACHE_CONTROL], "no-store", "the body carries the secret");
    let r = get(&app, &format!("/v1/sessions/{id}")).await;
    assert!(r.body["idle_s"].as_f64().unwrap() >= 0.0, "{}", r.text);

    // An empty body without a content type is `{}` too.
    let req = Request::post("/v1/sessions").body(Body::empty()).unwrap();
    let r = send_raw(&app, req).await;
    assert_eq!(r.status, StatusCode::CREATED, "{}", r.text);
    assert!(is_hex_id(r.body["id"].as_str().unwrap()));
}

#[tokio::test]
async fn a_step_answers_the_solver_fields_and_takes_the_state_and_a_preview() {
    // The inputs, the status and k are `both::steps_answer_every_field_…`.
    let app = app();
    let id = create(&app, json!({})).await;
    let r = step(&app, &id, json!({"k": 0, "outputs": hover_outputs()})).await;
    assert_eq!(r.status, StatusCode::OK, "{}", r.text);
    let b = &r.body;
    assert!(b["iterations"].is_u64());
    assert!(b["solve_time_us"].as_f64().unwrap() >= 0.0);
    assert!(b["active_constraints"].is_array());
    assert!(b["slacks"].is_object());

    // Full state and both reference forms are accepted.
    let full = create(&app, json!({"controller": {"estimator": "full-state"}})).await;
    let state = vec![0.0; 16];
    let r = step(&app, &full, json!({"k": 0, "outputs": hover_outputs(), "state": state, "reference": {"setpoint": [1, 1, 1, 0, 0, 0, 0, 0]}})).await;
    assert_eq!(r.status, StatusCode::OK, "{}", r.text);
    let preview = vec![vec![0.1, 0.0, 0.1, 0.0, 0.0, 0.0, 0.0, 0.0]; 20];
    let r = step(
        &app,
        &full,
        json!({"k": 1, "outputs": hover_outputs(), "state": state, "reference": {"preview": preview}}),
    )
    .await;
    assert_eq!(r.status, StatusCode::OK, "{}", r.text);
}

// ---------------------------------------------------------------------------------------------
// Validation: one invalid field per case, each named
// ---------------------------------------------------------------------------------------------

#[tokio::test]
async fn step_validation_names_the_field() {
    let app = app();
    let id = create(&app, json!({})).await;
    let full = create(&app, json!({"controller": {"estimator": "full-state"}})).await;
    let u = StatusCode::UNPROCESSABLE_ENTITY;
    let cases: Vec<(&str, Value, StatusCode, &str)> = vec![
        (&id, json!({"k": 0, "outputs": [0, 0, 0, 0, 0, 0, 0]}), u, "outputs"),
        (&id, json!({"k": 0, "outputs": hover_outputs(), "state": vec![0.0; 15]}), u, "state"),
        (
            &id,
            json!({"k": 0, "outputs": hover_outputs(), "reference": {"setpoint": [1, 2, 3]}}),
            u,
            "reference.setpoint",
        ),
        (
            &id,
            json!({"k": 0, "outputs": hover_outputs(), "reference": {"preview": [vec![0.0; 8], vec![0.0; 9]]}}),
            u,
            "reference.preview[1]",
        ),
        (&id, json!({"k": 0, "outputs": hover_outputs(), "reference": {"preview": []}}), u, "reference.preview"),
        (
            &id,
            json!({"k": 0, "outputs": hover_outputs(), "reference": {"setpoint": vec![0.0; 8], "preview": [vec![0.0; 8]]}}),
            u,
            "reference",
        ),
        (&id, json!({"k": 0, "outputs": hover_outputs(), "reference": {"trajectory": []}}), u, "reference.trajectory"),
        (&id, json!({"k": 0, "outputs": hover_outputs(), "bogus": 1}), u, "bogus"),
        (&id, json!({"k": "zero", "outputs": hover_outputs()}), u, "k"),
        (&id, json!({"k": -1, "outputs": hover_outputs()}), u, "k"),
        (&id, json!({"k": 0, "outputs": [0, 0, "x", 0, 0, 0, 0, 0]}), u, "outputs[2]"),
        (&id, json!({"k": 0}), u, "outputs"),
        (&id, json!({"outputs": hover_outputs()}), u, "k"),
        (&id, json!([0, 1]), u, "body"),
        (&full, json!({"k": 0, "outputs": hover_outputs()}), u, "state"),
        ("0123456789abcdef0123456789abcdef", json!({"k": 0, "outputs": hover_outputs()}), StatusCode::NOT_FOUND, "id"),
    ];
    for (session, body, status, field) in cases {
        let r = step(&app, session, body.clone()).await;
        assert_problem(&r, status, field);
        let message = r.body["errors"][0]["message"].as_str().unwrap();
        assert!(message.contains("expected") || status == StatusCode::NOT_FOUND, "{body}: {message}");
    }
    // None of those stepped the session.
    assert_eq!(get(&app, &format!("/v1/sessions/{id}")).await.body["next_k"], 0);
}

#[tokio::test]
async fn create_validation_names_the_field() {
    let app = operator_app();
    let u = StatusCode::UNPROCESSABLE_ENTITY;
    let lower = json!([0, 0, 0, null, null, null, -0.1, -0.1]);
    let upper = json!([1, 2, -3, null, null, null, 0.1, 0.1]);
    let cases: Vec<(Value, &str)> = vec![
        (json!({"controller": {"ny": 2, "nu": 3}}), "controller.nu"),
        (json!({"controller": {"ny": 0}}), "controller.ny"),
        (json!({"controller": {"params": {"payload_mass": 0}}}), "controller.params.payload_mass"),
        (json!({"controller": {"params": {"cable_length": -0.35}}}), "controller.params.cable_length"),
        (
            json!({"controller": {"constraints": {"outputs": {"lower": lower, "upper": upper}}}}),
            "controller.constraints.outputs.lower[2]",
        ),
        (json!({"controller": {"q": [1, 1, 1]}}), "controller.q"),
        (json!({"controller": {"r": [1, 1, 0, 1]}}), "controller.r[2]"),
        (json!({"controller": {"bogus": true}}), "controller.bogus"),
        (json!({"controller": {"ny": "ten"}}), "controller.ny"),
        (json!({"controller": {"estimator": "oracle"}}), "controller.estimator"),
        (json!({"controller": [1, 2]}), "controller"),
        (json!({"reference": [1, 2, 3]}), "reference"),
        (json!({"deadline_us": -5}), "deadline_us"),
        (json!({"deadline_us": 0}), "deadline_us"),
        (json!({"unknown": 1}), "unknown"),
    ];
    for (body, field) in cases {
        let r = post(&app, "/v1/sessions", body.clone()).await;
        assert_problem(&r, u, field);
    }
    assert!(get(&app, "/v1/sessions").await.body["sessions"].as_array().unwrap().is_empty(), "none was created");
}

#[tokio::test]
async fn malformed_bodies_are_problems_too() {
    let app = app();
    let raw = |body: &'static str, content_type: Option<&str>| {
        let mut b = Request::post("/v1/sessions");
        if let Some(ct) = content_type {
            b = b.header(header::CONTENT_TYPE, ct);
        }
        b.body(Body::from(body)).unwrap()
    };
    let r = send_raw(&app, raw("{\"controller\": ", Some("application/json"))).await;
    assert_problem(&r, StatusCode::BAD_REQUEST, "body");
    let r = send_raw(&app, raw("{} trailing", Some("application/json"))).await;
    assert_problem(&r, StatusCode::BAD_REQUEST, "body");
    let r = send_raw(&app, raw("{\"deadline_us\": NaN}", Some("application/json"))).await;
    assert_problem(&r, StatusCode::BAD_REQUEST, "body");
    let r = send_raw(&app, raw("{}", Some("text/plain"))).await;
    assert_problem(&r, StatusCode::UNSUPPORTED_MEDIA_TYPE, "content-type");
    let r = send_raw(&app, raw("{}", None)).await;
    assert_problem(&r, StatusCode::UNSUPPORTED_MEDIA_TYPE, "content-type");
    let r = send_raw(&app, raw("{}", Some("application/json; charset=utf-8"))).await;
    assert_eq!(r.status, StatusCode::CREATED, "{}", r.text);
}

#[tokio::test]
async fn oversized_body_is_413() {
    let app = app_with(RestOptions { max_body_bytes: 1024, ..RestOptions::default() });
    let big = json!({"controller": {"q": vec![1.0; 400]}});
    let r = post(&app, "/v1/sessions", big.clone()).await;
    assert_problem(&r, StatusCode::PAYLOAD_TOO_LARGE, "body");
    assert!(r.body["detail"].as_str().unwrap().contains("1024"), "{}", r.text);
    // Also without a Content-Length (a streamed body).
    let stream = futures::stream::iter(vec![Ok::<_, std::io::Error>(big.to_string().into_bytes())]);
    let req = Request::post("/v1/missions")
        .header(header::CONTENT_TYPE, "application/json")
        .body(Body::from_stream(stream))
        .unwrap();
    assert_problem(&send_raw(&app, req).await, StatusCode::PAYLOAD_TOO_LARGE, "body");
}

#[tokio::test]
async fn unknown_routes_and_methods_are_problems() {
    let app = app();
    let r = get(&app, "/v2/nothing").await;
    assert_eq!(r.status, StatusCode::NOT_FOUND);
    assert_eq!(r.headers[header::CONTENT_TYPE], "application/problem+json");
    let r = send(&app, Method::DELETE, "/v1/sessions", None).await;
    assert_eq!(r.status, StatusCode::METHOD_NOT_ALLOWED);
    assert_eq!(r.headers[header::CONTENT_TYPE], "application/problem+json");
    assert!(r.headers.contains_key(header::ALLOW));
    assert_eq!(r.body["status"], 405);
    let r = post(&app, "/v1/missions?format=xml", json!({})).await;
    assert_problem(&r, StatusCode::UNPROCESSABLE_ENTITY, "format");
    let r = post(&app, "/v1/missions?frmat=csv", json!({})).await;
    assert_problem(&r, StatusCode::UNPROCESSABLE_ENTITY, "frmat");
}

// ---------------------------------------------------------------------------------------------
// Auth
// ---------------------------------------------------------------------------------------------

#[tokio::test]
async fn bearer_token_guards_the_api_but_not_health() {
    let app = app_with(RestOptions { auth_token: Some("s3cret".into()), ..RestOptions::default() });
    let r = post(&app, "/v1/sessions", json!({})).await;
    assert_problem(&r, StatusCode::UNAUTHORIZED, "authorization");
    assert!(r.headers[header::WWW_AUTHENTICATE].to_str().unwrap().starts_with("Bearer"));

    let with = |token: &str| {
        Request::post("/v1/sessions")
            .header(header::CONTENT_TYPE, "application/json")
            .header(header::AUTHORIZATION, token)
            .body(Body::from("{}"))
            .unwrap()
    };
    // Which tokens pass is `both::a_token_guards_the_operator_calls_…`; here, the challenge.
    let r = send_raw(&app, with("Bearer wrong")).await;
    assert_problem(&r, StatusCode::UNAUTHORIZED, "authorization");
    assert!(r.headers[header::WWW_AUTHENTICATE].to_str().unwrap().contains("invalid_token"));
    assert_eq!(send_raw(&app, with("Bearer s3cret")).await.status, StatusCode::CREATED);

    assert_eq!(get(&app, "/v1/sessions").await.status, StatusCode::UNAUTHORIZED);
    for open in ["/healthz", "/readyz", "/metrics", "/openapi.json"] {
        assert_eq!(get(&app, open).await.status, StatusCode::OK, "{open}");
    }
}

// ---------------------------------------------------------------------------------------------
// Missions and sweeps
// ---------------------------------------------------------------------------------------------

#[tokio::test]
async fn a_mission_document_names_its_law_and_ends_with_the_final_state() {
    // The flight itself (completed, within the bounds) is `both::the_paper_mission_…`.
    let app = app();
    let r = post(&app, "/v1/missions", json!({"duration": 2})).await;
    assert_eq!(r.status, StatusCode::OK, "{}", r.text.chars().take(500).collect::<String>());
    assert_eq!((&r.body["controller"], &r.body["estimator"]), (&json!("mpc"), &json!("kalman")));
    assert_eq!(r.body["final_state"].as_array().unwrap().len(), 16);
}

#[tokio::test]
async fn a_mission_as_csv() {
    let app = app();
    let r = post(&app, "/v1/missions?format=csv", json!({"duration": 1})).await;
    assert_eq!(r.status, StatusCode::OK, "{}", r.text);
    assert!(r.headers[header::CONTENT_TYPE].to_str().unwrap().starts_with("text/csv"));
    let lines: Vec<&str> = r.text.lines().collect();
    assert!(lines[0].starts_with("t,x,y,z,psi,theta,phi,alpha,beta,u1,"), "{}", lines[0]);
    assert!(lines.len() > 50);
    assert!(lines.iter().all(|l| l.split(',').count() == 21));
    let r = post(&app, "/v1/missions?format=json", json!({"duration": 1})).await;
    assert_eq!(r.status, StatusCode::OK);
    assert!(r.body["metrics"].is_object());
}

#[tokio::test]
async fn a_mission_as_an_svg_figure() {
    let app = app();
    let r = post(&app, "/v1/missions?format=svg", json!({"duration": 1})).await;
    assert_eq!(r.status, StatusCode::OK, "{}", r.text.chars().take(500).collect::<String>());
    assert_eq!(r.headers[header::CONTENT_TYPE], "image/svg+xml");
    assert!(r.text.starts_with("<svg") && r.text.trim_end().ends_with("</svg>"));
    for panel in ["Positions", "Attitude", "Swing angles", "Thrust", "Torques", "bounds"] {
        assert!(r.text.contains(panel), "panel `{panel}` missing");
    }
    let r = post(&app, "/v1/missions?format=svg&compare=true", json!({"duration": 1})).await;
    assert_eq!(r.status, StatusCode::OK);
    for label in ["mpc / kalman", "mpc-unconstrained / kalman", "lqr / kalman", "nonlinear / kalman", "Swing β"] {
        assert!(r.text.contains(label), "`{label}` missing from the comparison");
    }
}

#[tokio::test]
async fn a_compared_mission_answers_one_document_per_control_law() {
    let app = app();
    let r = post(&app, "/v1/missions?compare", json!({"duration": 1})).await;
    assert_eq!(r.status, StatusCode::OK, "{}", r.text.chars().take(500).collect::<String>());
    let kinds: Vec<&str> = r.body["results"].as_array().unwrap().iter().map(|d| d["controller"].as_str().unwrap()).collect();
    assert_eq!(kinds, ["mpc", "mpc-unconstrained", "lqr", "nonlinear"]);
    // The nonlinear law runs at 100 Hz: ten samples per MPC sample.
    let samples = |i: usize| r.body["results"][i]["samples"].as_array().map(Vec::len).unwrap_or(0);
    assert_eq!((samples(0), samples(3)), (10, 100));
    // The documents carry the bounds their metrics judged against: the paper's swing bounds.
    assert_eq!(r.body["results"][0]["bounds"]["upper"][6], 0.1047);
    let r = post(&app, "/v1/missions?compare=1&format=csv", json!({"duration": 1})).await;
    assert!(r.text.starts_with("controller,t,x,"), "{}", r.text.chars().take(80).collect::<String>());
    for (query, field) in [("format=png", "format"), ("compare=maybe", "compare"), ("colour=red", "colour")] {
        let r = post(&app, &format!("/v1/missions?{query}"), json!({})).await;
        assert_problem(&r, StatusCode::UNPROCESSABLE_ENTITY, field);
    }
}

#[tokio::test]
async fn the_paper_scenario_document_is_complete() {
    let app = app();
    let r = get(&app, "/v1/scenarios/paper").await;
    assert_eq!(r.status, StatusCode::OK);
    assert!(r.headers[header::CONTENT_TYPE].to_str().unwrap().starts_with("application/json"));
    for key in ["controller", "plant", "initial_state", "duration", "dt", "reference", "metrics"] {
        assert!(r.body.get(key).is_some(), "{key} missing");
    }
    assert_eq!(r.body["duration"], 10.0);
    assert_eq!(r.body["reference"]["setpoint"], json!([1.0, 2.0, 3.0, 0.0, 0.0, 0.0, 0.0, 0.0]));
    // Edited, it is a valid mission.
    let mut doc = r.body.clone();
    doc["duration"] = json!(0.5);
    assert_eq!(post(&app, "/v1/missions", doc).await.status, StatusCode::OK);
}

/// Polls a sweep until it is no longer running.
async fn wait_for_sweep(app: &Router, id: &str, query: &str) -> Reply {
    let start = Instant::now();
    loop {
        let r = get(app, &format!("/v1/sweeps/{id}{query}")).await;
        assert_eq!(r.status, StatusCode::OK, "{}", r.text);
        if r.body["state"] != "running" {
            return r;
        }
        assert!(start.elapsed() < Duration::from_secs(120), "sweep still running: {}", r.text);
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}

#[tokio::test]
async fn a_grid_sweep_finishes_with_one_result_per_point() {
    let app = app();
    let body = json!({
        "base": {"duration": 1},
        "grid": {"plant.payload_mass": [0.02, 0.03], "plant.cable_length": [0.3, 0.5]},
    });
    let r = post(&app, "/v1/sweeps", body).await;
    assert_eq!(r.status, StatusCode::ACCEPTED, "{}", r.text);
    let id = r.body["id"].as_str().unwrap().to_string();
    assert!(is_hex_id(&id));
    assert_eq!(r.body["total"], 4);
    assert_eq!(r.body["status_url"], format!("/v1/sweeps/{id}"));
    assert_eq!(r.headers[header::LOCATION], format!("/v1/sweeps/{id}"));

    let done = wait_for_sweep(&app, &id, "").await;
    assert_eq!(done.body["state"], "finished", "{}", done.text);
    assert_eq!(done.body["done"], 4);
    assert_eq!(done.body["total"], 4);
    assert!(done.body["elapsed_s"].as_f64().unwrap() >= 0.0);
    let results = done.body["results"].as_array().unwrap();
    assert_eq!(results.len(), 4);
    for (i, item) in results.iter().enumerate() {
        assert_eq!(item["index"], i);
        assert_eq!(item["termination"]["kind"], "completed", "{item}");
        assert!(item["metrics"]["max_swing"]["alpha"].is_number());
        assert!(item.get("trajectory").is_none(), "metrics only by default");
    }
    // Heavier payloads swing differently: the grid points are distinct missions.
    assert_ne!(results[0]["metrics"]["cost"], results[3]["metrics"]["cost"]);

    // It kept the metrics only, so the trajectories cannot be asked for afterwards.
    let full = get(&app, &format!("/v1/sweeps/{id}?trajectories=true")).await;
    assert_problem(&full, StatusCode::UNPROCESSABLE_ENTITY, "trajectories");
}

#[tokio::test]
async fn a_sweep_started_with_trajectories_returns_them() {
    let app = app();
    let body = json!({"missions": [{"duration": 0.3}, {"duration": 0.2}], "trajectories": true});
    let r = post(&app, "/v1/sweeps", body).await;
    assert_eq!(r.status, StatusCode::ACCEPTED, "{}", r.text);
    let id = r.body["id"].as_str().unwrap().to_string();
    wait_for_sweep(&app, &id, "").await;
    let full = get(&app, &format!("/v1/sweeps/{id}?trajectories=true")).await;
    assert_eq!(full.status, StatusCode::OK, "{}", full.text);
    let results = full.body["results"].as_array().unwrap();
    assert!(results.iter().all(|r| r["trajectory"]["t"].is_array() && r["index"].is_u64()));
    // The summary of the same sweep is still there.
    let summary = get(&app, &format!("/v1/sweeps/{id}")).await;
    assert!(summary.body["results"][0]["metrics"]["cost"].is_number(), "{}", summary.text);
}

#[tokio::test]
async fn sweep_of_explicit_missions_reports_each() {
    let app = app();
    let r = post(
        &app,
        "/v1/sweeps",
        json!({"missions": [{"duration": 0.5}, {"duration": 0.5, "controller": {"kind": "lqr"}}]}),
    )
    .await;
    assert_eq!(r.status, StatusCode::ACCEPTED, "{}", r.text);
    let id = r.body["id"].as_str().unwrap().to_string();
    let done = wait_for_sweep(&app, &id, "").await;
    let results = done.body["results"].as_array().unwrap();
    assert_eq!(results[0]["controller"], "mpc");
    assert_eq!(results[1]["controller"], "lqr");
}

#[tokio::test]
async fn sweep_requests_are_validated_before_any_work() {
    let app = app();
    let u = StatusCode::UNPROCESSABLE_ENTITY;
    let cases: Vec<(Value, &str)> = vec![
        (json!({"missions": [{}, {"controller": {"ny": 0}}]}), "missions[1].controller.ny"),
        (json!({"missions": []}), "missions"),
        (json!({}), "missions"),
        (json!({"missions": [{}], "grid": {"duration": [1]}}), "missions"),
        (json!({"base": {}}), "grid"),
        (json!({"grid": {"plant.payload_mass": []}}), "grid.plant.payload_mass"),
        (json!({"grid": {"plant.payload_mass": 0.02}}), "grid.plant.payload_mass"),
        (json!({"grid": {"plant..mass": [1]}}), "grid.plant..mass"),
        (json!({"grid": {"plant.payload_mass": [0.02, 0]}}), "grid.plant.payload_mass[1]"),
        (json!({"base": {"dt": -1}, "grid": {"duration": [1]}}), "base.dt"),
        (json!({"base": [], "grid": {"duration": [1]}}), "base"),
        (json!({"missions": [{}], "extra": 1}), "extra"),
    ];
    for (body, field) in cases {
        let r = post(&app, "/v1/sweeps", body.clone()).await;
        assert_problem(&r, u, field);
    }
}

#[tokio::test]
async fn deleting_a_sweep_cancels_and_drops_it() {
    let app = app();
    let r =
        post(&app, "/v1/sweeps", json!({"base": {"duration": 2}, "grid": {"seed": [1, 2, 3, 4, 5, 6, 7, 8]}})).await;
    assert_eq!(r.status, StatusCode::ACCEPTED, "{}", r.text);
    let id = r.body["id"].as_str().unwrap().to_string();
    let r = send(&app, Method::DELETE, &format!("/v1/sweeps/{id}"), None).await;
    assert_eq!(r.status, StatusCode::NO_CONTENT, "{}", r.text);
    assert_problem(&get(&app, &format!("/v1/sweeps/{id}")).await, StatusCode::NOT_FOUND, "id");
    assert_problem(&send(&app, Method::DELETE, &format!("/v1/sweeps/{id}"), None).await, StatusCode::NOT_FOUND, "id");
    let r = get(&app, "/v1/sweeps/0123456789abcdef0123456789abcdef?trajectories=maybe").await;
    assert_problem(&r, StatusCode::UNPROCESSABLE_ENTITY, "trajectories");
}

// ---------------------------------------------------------------------------------------------
// Limits
// ---------------------------------------------------------------------------------------------

/// A request whose body arrives only when the returned sender sends (or is dropped): it holds
/// its concurrency slot meanwhile, deterministically.
fn stalled_request(
    uri: &str,
) -> (Request<Body>, futures::channel::mpsc::UnboundedSender<Result<Vec<u8>, std::io::Error>>) {
    let (tx, rx) = futures::channel::mpsc::unbounded::<Result<Vec<u8>, std::io::Error>>();
    let req = Request::post(uri).header(header::CONTENT_TYPE, "application/json").body(Body::from_stream(rx)).unwrap();
    (req, tx)
}

#[tokio::test]
async fn requests_over_the_concurrency_limit_are_shed_with_503() {
    let app = app_with(RestOptions { concurrency_limit: 1, ..RestOptions::default() });
    let (req, body) = stalled_request("/v1/sessions");
    let holder = tokio::spawn({
        let app = app.clone();
        async move { send_raw(&app, req).await.status }
    });
    // Let the holder take the only slot (it then waits for its body).
    tokio::time::sleep(Duration::from_millis(50)).await;
    // Another route: the limit is one budget for the whole API, not one per route.
    let r = get(&app, "/v1/scenarios/paper").await;
    assert_eq!(r.status, StatusCode::SERVICE_UNAVAILABLE, "{}", r.text);
    assert_eq!(r.headers[header::CONTENT_TYPE], "application/problem+json");
    assert!(r.headers.contains_key(header::RETRY_AFTER));
    assert!(r.body["type"].as_str().unwrap().ends_with("overloaded"));
    // Health stays outside the limit.
    assert_eq!(get(&app, "/healthz").await.status, StatusCode::OK);
    body.unbounded_send(Ok(b"{}".to_vec())).unwrap();
    drop(body);
    assert_eq!(holder.await.unwrap(), StatusCode::CREATED);
    assert_eq!(get(&app, "/v1/scenarios/paper").await.status, StatusCode::OK, "the slot is free again");
}

#[tokio::test]
async fn a_request_over_the_timeout_is_503() {
    let app = app_with(RestOptions { request_timeout: Duration::from_millis(50), ..RestOptions::default() });
    let (req, _body) = stalled_request("/v1/missions");
    let r = send_raw(&app, req).await;
    assert_eq!(r.status, StatusCode::SERVICE_UNAVAILABLE, "{}", r.text);
    assert!(r.body["type"].as_str().unwrap().ends_with("timeout"));
    assert!(r.headers.contains_key(header::RETRY_AFTER));
    assert_eq!(get(&app, "/v1/scenarios/paper").await.status, StatusCode::OK);
}

#[tokio::test]
async fn the_session_limit_is_429_with_retry_after() {
    let service = Service::new(
        Limits { max_sessions: 1, ..Limits::default() },
        WorkLimits { sweep_threads: 1, ..WorkLimits::default() },
    );
    let app = router(service, RestOptions::default());
    create(&app, json!({})).await;
    let r = post(&app, "/v1/sessions", json!({})).await;
    assert_eq!(r.status, StatusCode::TOO_MANY_REQUESTS, "{}", r.text);
    assert!(r.headers.contains_key(header::RETRY_AFTER));
    assert_eq!(r.headers[header::CONTENT_TYPE], "application/problem+json");
}

// ---------------------------------------------------------------------------------------------
// Operations and documentation
// ---------------------------------------------------------------------------------------------

#[tokio::test]
async fn metrics_show_the_step_histogram_after_a_step() {
    let app = app();
    let id = create(&app, json!({})).await;
    assert_eq!(step(&app, &id, json!({"k": 0, "outputs": hover_outputs()})).await.status, StatusCode::OK);
    let r = get(&app, "/metrics").await;
    assert_eq!(r.status, StatusCode::OK);
    assert!(r.headers[header::CONTENT_TYPE].to_str().unwrap().starts_with("text/plain"));
    let text = &r.text;
    assert!(text.contains("payload_mpc_step_duration_seconds_bucket{transport=\"rest\""), "{text}");
    assert!(text.contains("le=\"0.0001\""), "µs buckets: {text}");
    assert!(text.contains("payload_mpc_solve_time_seconds_bucket"), "{text}");
    assert!(text.contains("payload_mpc_step_status_total{status="), "{text}");
    assert!(text.contains("payload_mpc_requests_total{transport=\"rest\",method=\"Step\",code=\"200\"}"), "{text}");
    assert!(text.contains("payload_mpc_sessions"), "{text}");
}

#[tokio::test]
async fn health_and_readiness() {
    let app = app();
    let r = get(&app, "/healthz").await;
    assert_eq!((r.status, r.body["status"].as_str()), (StatusCode::OK, Some("ok")));
    let r = get(&app, "/readyz").await;
    assert_eq!((r.status, r.body["status"].as_str()), (StatusCode::OK, Some("ready")));
}

#[tokio::test]
async fn json_replies_and_problems_end_with_a_newline_and_say_their_length() {
    let app = app();
    let ok = get(&app, "/healthz").await;
    let problem = post(&app, "/v1/sessions", json!({"controller": {"ny": 0}})).await;
    assert_eq!(problem.status, StatusCode::UNPROCESSABLE_ENTITY);
    for r in [ok, problem] {
        assert!(r.text.ends_with("}\n"), "{:?}", r.text);
        assert_eq!(r.headers[header::CONTENT_LENGTH], r.text.len().to_string().as_str());
    }
}

#[tokio::test]
async fn openapi_lists_every_route_with_schemas() {
    let app = app();
    let r = get(&app, "/openapi.json").await;
    assert_eq!(r.status, StatusCode::OK);
    let doc = &r.body;
    assert!(doc["openapi"].as_str().unwrap().starts_with("3.1"), "{}", doc["openapi"]);
    let paths = doc["paths"].as_object().unwrap();
    let expect = [
        ("/v1/sessions", &["post", "get"][..]),
        ("/v1/sessions/{id}", &["get", "delete"]),
        ("/v1/sessions/{id}/step", &["post"]),
        ("/v1/sessions/{id}/reset", &["post"]),
        ("/v1/missions", &["post"]),
        ("/v1/sweeps", &["post"]),
        ("/v1/sweeps/{id}", &["get", "delete"]),
        ("/v1/scenarios/paper", &["get"]),
        ("/healthz", &["get"]),
        ("/readyz", &["get"]),
        ("/metrics", &["get"]),
    ];
    for (path, methods) in expect {
        for m in methods {
            assert!(paths.get(path).and_then(|p| p.get(m)).is_some(), "{m} {path} missing");
        }
    }
    let step = &paths["/v1/sessions/{id}/step"]["post"];
    assert!(step["requestBody"]["content"]["application/json"]["schema"]["$ref"]
        .as_str()
        .unwrap()
        .ends_with("StepRequest"));
    let schemas = doc["components"]["schemas"].as_object().unwrap();
    for s in
        ["StepRequest", "StepReply", "CreateSessionRequest", "SessionInfo", "Problem", "SweepRequest", "SweepStatus"]
    {
        assert!(schemas.contains_key(s), "schema {s} missing");
    }
    assert!(schemas["StepRequest"]["properties"]["outputs"].is_object());
    assert!(doc["components"]["securitySchemes"]["bearer"].is_object());

    // Every call on a session documents the secret header and its 403; only creating answers it.
    for (path, method) in [
        ("/v1/sessions/{id}", "get"),
        ("/v1/sessions/{id}", "delete"),
        ("/v1/sessions/{id}/step", "post"),
        ("/v1/sessions/{id}/reset", "post"),
    ] {
        let op = &paths[path][method];
        let header = op["parameters"].as_array().unwrap().iter().find(|p| p["in"] == "header");
        let header = header.unwrap_or_else(|| panic!("{method} {path}: no header parameter"));
        assert_eq!((&header["name"], &header["required"]), (&json!("X-Session-Secret"), &json!(true)), "{method} {path}");
        assert!(op["responses"]["403"].is_object(), "{method} {path}: no 403");
    }
    assert!(paths["/v1/sessions"]["get"]["responses"]["403"].is_object(), "listing: no 403");
    let created = &paths["/v1/sessions"]["post"]["responses"]["201"]["content"]["application/json"]["schema"]["$ref"];
    assert!(created.as_str().unwrap().ends_with("CreatedSession"), "{created}");
    let parts = schemas["CreatedSession"]["allOf"].as_array().unwrap();
    assert!(parts.iter().any(|p| p["required"] == json!(["secret"])), "{}", schemas["CreatedSession"]);
    assert!(schemas["SessionInfo"]["properties"].get("secret").is_none(), "SessionInfo has no secret");
    // The create reply links to the calls on its session, the secret going to their header.
    let links = &paths["/v1/sessions"]["post"]["responses"]["201"]["links"];
    for (name, op) in [("GetSession", "get_session"), ("Step", "step"), ("ResetSession", "reset_session"), ("DeleteSession", "delete_session")] {
        assert_eq!(links[name]["operationId"], op, "{links}");
        assert_eq!(links[name]["parameters"]["header.X-Session-Secret"], "$response.body#/secret", "{links}");
        assert_eq!(links[name]["parameters"]["path.id"], "$response.body#/id", "{links}");
    }
}

#[tokio::test]
async fn docs_page_is_html() {
    let app = app();
    let r = get(&app, "/docs/").await;
    assert_eq!(r.status, StatusCode::OK);
    assert!(r.headers[header::CONTENT_TYPE].to_str().unwrap().starts_with("text/html"));
    assert!(r.text.to_lowercase().contains("swagger"), "{}", r.text.chars().take(300).collect::<String>());
    let r = get(&app, "/docs").await;
    assert!(r.status.is_redirection(), "{}", r.status);
}

// ---------------------------------------------------------------------------------------------
// A real server
// ---------------------------------------------------------------------------------------------

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_real_server_on_localhost() {
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let addr = listener.local_addr().unwrap();
    let app = router(service(), RestOptions { auth_token: Some("tok".into()), ..RestOptions::default() });
    let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
    let server = tokio::spawn(payload_mpc::api::rest::serve(listener, app, async {
        let _ = stopped.await;
    }));
    let base = format!("http://{addr}");
    let client = reqwest::Client::new();

    let r = client.get(format!("{base}/healthz")).send().await.unwrap();
    assert_eq!(r.status(), 200);
    let r = client.post(format!("{base}/v1/sessions")).json(&json!({})).send().await.unwrap();
    assert_eq!(r.status(), 401);
    assert!(r.headers()["www-authenticate"].to_str().unwrap().starts_with("Bearer"));

    let r = client.post(format!("{base}/v1/sessions")).bearer_auth("tok").json(&json!({})).send().await.unwrap();
    assert_eq!(r.status(), 201);
    let created: Value = r.json().await.unwrap();
    let (id, secret) = (created["id"].as_str().unwrap(), created["secret"].as_str().unwrap());
    for k in 0..3 {
        let r = client
            .post(format!("{base}/v1/sessions/{id}/step"))
            .bearer_auth("tok")
            .header("x-session-secret", secret)
            .json(&json!({"k": k, "outputs": hover_outputs()}))
            .send()
            .await
            .unwrap();
        assert_eq!(r.status(), 200);
        let reply: Value = r.json().await.unwrap();
        assert_eq!(reply["k"], k);
    }
    let r = client
        .post(format!("{base}/v1/sessions/{id}/step"))
        .bearer_auth("tok")
        .header("x-session-secret", secret)
        .json(&json!({"k": 9, "outputs": hover_outputs()}))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 409);
    assert_eq!(r.headers()["content-type"], "application/problem+json");
    // The token is the server's; the session still needs its own secret.
    let r = client.get(format!("{base}/v1/sessions/{id}")).bearer_auth("tok").send().await.unwrap();
    assert_eq!(r.status(), 403);

    // Docs: the redirect is followed to the Swagger UI page.
    let r = client.get(format!("{base}/docs")).send().await.unwrap();
    assert_eq!(r.status(), 200);
    assert!(r.headers()["content-type"].to_str().unwrap().starts_with("text/html"));

    stop.send(()).unwrap();
    server.await.unwrap().unwrap();
}

#[tokio::test]
async fn a_session_takes_the_robustness_settings_a_mission_takes() {
    let app = app();
    let body = json!({"controller": {
        "kalman": {"noise_std": [0.005, 0.005, 0.005, 0.002, 0.002, 0.002, 0.002, 0.002]},
        "actuator_lag": [0.02, 0.02, 0.02, 0.02]
    }});
    let r = post(&app, "/v1/sessions", body).await;
    assert_eq!(r.status, StatusCode::CREATED, "{}", r.text);
    let c = &r.body["controller"];
    assert_eq!(c["kalman"]["noise_std"][0], 0.005);
    assert_eq!(c["kalman"]["disturbance_states"], true, "offset-free by default, as in missions");
    assert_eq!(c["kalman"]["prediction"], "nonlinear");
    assert_eq!(c["kalman"]["noise_reference"], json!([0.002, 0.002, 0.00016]), "the forces are learnt slowly under noise");
    assert_eq!(c["kalman"]["initial_disturbance"], json!([3.0, 3.0, 0.0]), "the horizontal forces are learnt fast at the start");
    assert_eq!(c["kalman"]["estimate_noise"], true, "noise it is not told of is learnt");
    assert_eq!(c["actuator_lag"], json!([0.02, 0.02, 0.02, 0.02]));
    assert_eq!(c["penalty"]["scale"][0], 1e-4);
    let id = r.body["id"].as_str().unwrap().to_string();
    let r = step(&app, &id, json!({"k": 0, "outputs": hover_outputs()})).await;
    assert_eq!(r.status, StatusCode::OK, "{}", r.text);

    let r = post(&app, "/v1/sessions", json!({"controller": {"kalman": {"noise_std": [0, 0, -1, 0, 0, 0, 0, 0]}}})).await;
    assert_problem(&r, StatusCode::UNPROCESSABLE_ENTITY, "controller.kalman.noise_std[2]");
    let r = post(&app, "/v1/sessions", json!({"controller": {"kalman": {"noise_reference": [0, 0, -1]}}})).await;
    assert_problem(&r, StatusCode::UNPROCESSABLE_ENTITY, "controller.kalman.noise_reference[2]");
    let r = post(&app, "/v1/sessions", json!({"controller": {"kalman": {"initial_disturbance": [0, -1, 0]}}})).await;
    assert_problem(&r, StatusCode::UNPROCESSABLE_ENTITY, "controller.kalman.initial_disturbance[1]");
    let r = post(&app, "/v1/sessions", json!({"controller": {"kalman": {"initial_disturbance": [1, 1]}}})).await;
    assert_problem(&r, StatusCode::UNPROCESSABLE_ENTITY, "controller.kalman.initial_disturbance");
    let r = post(&app, "/v1/sessions", json!({"controller": {"actuator_lag": [0, 0, 0, 20]}})).await;
    assert_problem(&r, StatusCode::UNPROCESSABLE_ENTITY, "controller.actuator_lag[3]");
}

#[tokio::test]
async fn a_session_takes_the_swing_scenario_and_names_a_bad_factor() {
    let app = app();
    let r = post(&app, "/v1/sessions", json!({})).await;
    assert_eq!(r.status, StatusCode::CREATED, "{}", r.text);
    assert_eq!(r.body["controller"]["scenario"], json!({"cable_length": 1.4, "payload_mass": 1.0}), "on by default, as in missions");
    let r = post(&app, "/v1/sessions", json!({"controller": {"scenario": {"cable_length": 1.2, "payload_mass": 0.5}}})).await;
    assert_eq!(r.status, StatusCode::CREATED, "{}", r.text);
    assert_eq!(r.body["controller"]["scenario"], json!({"cable_length": 1.2, "payload_mass": 0.5}));
    let r = post(&app, "/v1/sessions", json!({"controller": {"scenario": {"cable_length": 6}}})).await;
    assert_problem(&r, StatusCode::UNPROCESSABLE_ENTITY, "controller.scenario.cable_length");
}
