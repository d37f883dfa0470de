//! The same bad input gets the same answer on both transports: one table of requests, each sent over REST and over gRPC, must name the same field with the same kind of error.
//!
//! REST goes through the router in process and gRPC through a real server on 127.0.0.1:0, both
//! over one `Service`. A row gives the request twice (the REST JSON body and the protobuf
//! message of the same content), the field both must name, and the kind of refusal (REST status
//! and gRPC code, which `kind` pairs up).

use std::net::SocketAddr;

use axum::body::{to_bytes, Body};
use axum::http::{Method, Request, StatusCode};
use axum::Router;
use serde_json::{json, Value};
use tokio::sync::oneshot;
use tonic::transport::Endpoint;
use tonic::{Request as GrpcRequest, Status};
use tonic_types::StatusExt;
use tower::ServiceExt;

use payload_mpc::api::grpc::pb::controller_client::ControllerClient;
use payload_mpc::api::grpc::pb;
use payload_mpc::api::grpc::{serve, GrpcOptions};
use payload_mpc::api::rest::{router, RestOptions};
use payload_mpc::service::Service;

use super::both::{grpc_kind, rest_kind, Kind};

/// What a refusal says, in transport-neutral terms: its kind and the field it names.
type Outcome = (Kind, String);

fn from_status(s: &Status) -> Outcome {
    let field = s.get_details_bad_request().and_then(|b| b.field_violations.first().map(|v| v.field.clone()));
    (grpc_kind(s.code()), field.unwrap_or_default())
}

struct Both {
    rest: Router,
    grpc: ControllerClient<tonic::transport::Channel>,
    _stop: oneshot::Sender<()>,
}

async fn both() -> Both {
    let service = Service::default();
    let rest = router(service.clone(), RestOptions::default());
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let addr: SocketAddr = listener.local_addr().unwrap();
    let (stop, stopped) = oneshot::channel::<()>();
    tokio::spawn(serve(listener, service, GrpcOptions::default(), async {
        let _ = stopped.await;
    }));
    let channel = Endpoint::from_shared(format!("http://{addr}")).unwrap().connect().await.unwrap();
    Both { rest, grpc: ControllerClient::new(channel), _stop: stop }
}

impl Both {
    async fn rest(&self, method: Method, uri: &str, body: Option<Value>, secret: Option<&str>) -> (StatusCode, Value) {
        let mut req = Request::builder().method(method).uri(uri).header("content-type", "application/json");
        if let Some(s) = secret {
            req = req.header("x-session-secret", s);
        }
        let body = body.map_or_else(Body::empty, |b| Body::from(b.to_string()));
        let r = self.rest.clone().oneshot(req.body(body).unwrap()).await.unwrap();
        let status = r.status();
        let bytes = to_bytes(r.into_body(), usize::MAX).await.unwrap();
        (status, serde_json::from_slice(&bytes).unwrap_or(Value::Null))
    }

    async fn rest_outcome(&self, method: Method, uri: &str, body: Value, secret: Option<&str>) -> Outcome {
        let (status, body) = self.rest(method, uri, Some(body), secret).await;
        (rest_kind(status), body["errors"][0]["field"].as_str().unwrap_or_default().to_string())
    }

    /// A session created over REST: (id, secret). It is the same service on both transports.
    async fn session(&self) -> (String, String) {
        let (status, body) = self.rest(Method::POST, "/v1/sessions", Some(json!({})), None).await;
        assert_eq!(status, StatusCode::CREATED);
        (body["id"].as_str().unwrap().into(), body["secret"].as_str().unwrap().into())
    }
}

/// Records in `differ` where either transport's `rest` or `grpc` outcome is not `expected`.
fn compare(differ: &mut Vec<String>, what: impl std::fmt::Display, expected: Outcome, rest: Outcome, grpc: Outcome) {
    if rest != expected || grpc != expected {
        differ.push(format!("{what}: expected {expected:?}, REST {rest:?}, gRPC {grpc:?}"));
    }
}

fn with_secret<T>(m: T, secret: &str) -> GrpcRequest<T> {
    let mut r = GrpcRequest::new(m);
    r.metadata_mut().insert("x-session-secret", secret.parse().unwrap());
    r
}

fn hover() -> Vec<f64> {
    vec![0.0; 8]
}

#[tokio::test]
async fn a_bad_session_creation_names_the_same_field_on_both_transports() {
    let app = both().await;
    let controller = |c: pb::ControllerConfig| pb::CreateSessionRequest { controller: Some(c), ..Default::default() };
    let cases: Vec<(Value, pb::CreateSessionRequest, &str)> = vec![
        (json!({"controller": {"ny": 0}}), controller(pb::ControllerConfig { ny: Some(0), ..Default::default() }), "controller.ny"),
        (json!({"controller": {"nu": 40}}), controller(pb::ControllerConfig { nu: Some(40), ..Default::default() }), "controller.nu"),
        (json!({"controller": {"ts": -0.1}}), controller(pb::ControllerConfig { ts: Some(-0.1), ..Default::default() }), "controller.ts"),
        (
            json!({"controller": {"q": [1, 1, 1]}}),
            controller(pb::ControllerConfig { q: vec![1.0; 3], ..Default::default() }),
            "controller.q",
        ),
        (
            json!({"controller": {"q": [1, 1, 1, 1, 1, 1, -1, 1]}}),
            controller(pb::ControllerConfig { q: vec![1.0, 1.0, 1.0, 1.0, 1.0, 1.0, -1.0, 1.0], ..Default::default() }),
            "controller.q[6]",
        ),
        (
            json!({"controller": {"estimator": "kalmann"}}),
            controller(pb::ControllerConfig { estimator: Some("kalmann".into()), ..Default::default() }),
            "controller.estimator",
        ),
        (
            json!({"controller": {"tightening": [0, 0, 0, 0, 0, 0, 1.5, 0]}}),
            controller(pb::ControllerConfig { tightening: vec![0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.5, 0.0], ..Default::default() }),
            "controller.tightening[6]",
        ),
        (json!({"reference": [1, 2, 3]}), pb::CreateSessionRequest { reference: vec![1.0, 2.0, 3.0], ..Default::default() }, "reference"),
        (json!({"deadline_us": -5}), pb::CreateSessionRequest { deadline_us: Some(-5.0), ..Default::default() }, "deadline_us"),
    ];
    let mut differ = Vec::new();
    for (body, message, field) in cases {
        let rest = app.rest_outcome(Method::POST, "/v1/sessions", body.clone(), None).await;
        let grpc = from_status(&app.grpc.clone().create_session(message).await.unwrap_err());
        compare(&mut differ, &body, (Kind::Invalid, field.to_string()), rest, grpc);
    }
    assert!(differ.is_empty(), "the transports differ:\n{}", differ.join("\n"));
}

#[tokio::test]
async fn a_bad_step_names_the_same_field_on_both_transports() {
    let app = both().await;
    let (id, secret) = app.session().await;
    let step = |k: u64, outputs: Vec<f64>| pb::StepRequest { session_id: id.clone(), k, outputs, ..Default::default() };
    let preview = |rows: Vec<Vec<f64>>| {
        Some(pb::Reference { kind: Some(pb::reference::Kind::Preview(pb::Preview { values: rows.concat() })) })
    };
    let mut outputs_3 = hover();
    outputs_3[3] = 1e7;
    let cases: Vec<(Value, pb::StepRequest, Kind, &str)> = vec![
        (json!({"k": 0, "outputs": [0, 0, 0]}), step(0, vec![0.0; 3]), Kind::Invalid, "outputs"),
        (json!({"k": 0, "outputs": outputs_3}), step(0, outputs_3.clone()), Kind::Invalid, "outputs[3]"),
        (json!({"k": 0, "outputs": hover(), "state": [0, 0]}), pb::StepRequest { state: vec![0.0; 2], ..step(0, hover()) }, Kind::Invalid, "state"),
        (
            json!({"k": 0, "outputs": hover(), "reference": {"preview": [[1, 2, 3, 0, 0, 0, 0, 0], [1, 2, 3, 0, 0, 0, 0, 1e9]]}}),
            pb::StepRequest {
                reference: preview(vec![vec![1.0, 2.0, 3.0, 0.0, 0.0, 0.0, 0.0, 0.0], vec![1.0, 2.0, 3.0, 0.0, 0.0, 0.0, 0.0, 1e9]]),
                ..step(0, hover())
            },
            Kind::Invalid,
            "reference.preview[1][7]",
        ),
        // An empty preview: refused by the service for both (the transports only decode it).
        (
            json!({"k": 0, "outputs": hover(), "reference": {"preview": []}}),
            pb::StepRequest { reference: preview(vec![]), ..step(0, hover()) },
            Kind::Invalid,
            "reference.preview",
        ),
        (json!({"k": 4, "outputs": hover()}), step(4, hover()), Kind::Conflict, "k"),
    ];
    let mut differ = Vec::new();
    for (body, message, kind, field) in cases {
        let uri = format!("/v1/sessions/{id}/step");
        let rest = app.rest_outcome(Method::POST, &uri, body.clone(), Some(&secret)).await;
        let grpc = from_status(&app.grpc.clone().step(with_secret(message, &secret)).await.unwrap_err());
        compare(&mut differ, &body, (kind, field.to_string()), rest, grpc);
    }
    // A wrong secret.
    let rest = app.rest_outcome(Method::POST, &format!("/v1/sessions/{id}/step"), json!({"k": 0, "outputs": hover()}), Some("0")).await;
    let grpc = from_status(&app.grpc.clone().step(with_secret(step(0, hover()), "0")).await.unwrap_err());
    compare(&mut differ, "wrong secret", (Kind::Denied, "secret".to_string()), rest, grpc);
    assert!(differ.is_empty(), "the transports differ:\n{}", differ.join("\n"));
}

#[tokio::test]
async fn a_bad_mission_or_sweep_names_the_same_path_in_the_document_on_both_transports() {
    let app = both().await;
    let missions: Vec<(Value, &str)> = vec![
        (json!({"duration": -1}), "duration"),
        (json!({"controller": {"ny": 0}}), "controller.ny"),
        (json!({"plant": {"cable_length": -0.35}}), "plant.cable_length"),
        (json!({"controller": {"estimator": "kalmann"}}), "controller.estimator"),
        (json!({"initial_state": [0, 0]}), "initial_state"),
        (json!({"dureation": 5}), "dureation"),
    ];
    let mut differ = Vec::new();
    for (doc, field) in &missions {
        let rest = app.rest_outcome(Method::POST, "/v1/missions", doc.clone(), None).await;
        let request = pb::RunMissionRequest { mission_json: doc.to_string(), include_trajectory: false };
        let grpc = from_status(&app.grpc.clone().run_mission(request).await.unwrap_err());
        compare(&mut differ, format!("mission {doc}"), (Kind::Invalid, field.to_string()), rest, grpc);
        // The same document as the second mission of a sweep.
        let sweep = [json!({}), doc.clone()];
        let rest = app.rest_outcome(Method::POST, "/v1/sweeps", json!({ "missions": sweep }), None).await;
        let request = pb::RunSweepRequest { missions_json: sweep.iter().map(Value::to_string).collect(), include_trajectories: false, ..Default::default() };
        let grpc = match app.grpc.clone().run_sweep(request).await {
            Err(s) => from_status(&s),
            Ok(r) => from_status(&r.into_inner().message().await.expect_err("the sweep started")),
        };
        compare(&mut differ, format!("sweep with {doc}"), (Kind::Invalid, format!("missions[1].{field}")), rest, grpc);
    }
    assert!(differ.is_empty(), "the transports differ:\n{}", differ.join("\n"));
}
