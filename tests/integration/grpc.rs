//! The gRPC transport end to end: a real server on 127.0.0.1:0, the generated client, every RPC and its error codes.

use std::collections::HashMap;
use std::net::SocketAddr;
use std::time::Duration;

use payload_mpc::api::grpc::pb::controller_client::ControllerClient;
use payload_mpc::api::grpc::pb::{self, reference, sweep_event};
use payload_mpc::api::grpc::{serve, GrpcOptions};
use payload_mpc::service::{Limits, Service, SessionConfig, StepInput, WorkLimits};
use tokio::sync::oneshot;
use tonic::transport::{Channel, Endpoint};
use tonic::{Code, Request, Response, Status};
use tonic_types::StatusExt;

/// A running server and a client connected to it; dropping it shuts the server down.
///
/// The helpers that call a session (`step`, `get_session`, …) send what a client sends: the
/// session's secret as `x-session-secret` (for the sessions [`create`] made through this app;
/// none for others) and its id as `x-session-id`, plus the server's token when it has one.
pub(crate) struct App {
    addr: SocketAddr,
    pub(crate) client: ControllerClient<Channel>,
    shutdown: Option<oneshot::Sender<()>>,
    server: Option<tokio::task::JoinHandle<Result<(), tonic::transport::Error>>>,
    /// The secret of every session created through [`create`], by id.
    pub(crate) secrets: HashMap<String, String>,
    /// The server's token, sent as `authorization: Bearer …` by the helpers.
    token: Option<String>,
}

impl App {
    /// `message` with the server's token, if any.
    pub(crate) fn authorized<T>(&self, message: T) -> Request<T> {
        let mut r = Request::new(message);
        if let Some(t) = &self.token {
            r.metadata_mut().insert("authorization", format!("Bearer {t}").parse().unwrap());
        }
        r
    }

    /// `message` as a call on session `id`: the token, the session's secret if this app knows
    /// it, and `x-session-id`.
    pub(crate) fn on_session<T>(&self, id: &str, message: T) -> Request<T> {
        let mut r = self.authorized(message);
        if let Some(secret) = self.secrets.get(id) {
            r.metadata_mut().insert("x-session-secret", secret.parse().unwrap());
        }
        if let Ok(v) = id.parse() {
            r.metadata_mut().insert("x-session-id", v);
        }
        r
    }

    pub(crate) async fn step(&mut self, req: pb::StepRequest) -> Result<Response<pb::StepReply>, Status> {
        let r = self.on_session(&req.session_id.clone(), req);
        self.client.step(r).await
    }

    pub(crate) async fn get_session(&mut self, id: &str) -> Result<Response<pb::SessionInfo>, Status> {
        let r = self.on_session(id, pb::SessionRef { session_id: id.into() });
        self.client.get_session(r).await
    }

    pub(crate) async fn reset_session(&mut self, id: &str) -> Result<Response<pb::SessionInfo>, Status> {
        let r = self.on_session(id, pb::SessionRef { session_id: id.into() });
        self.client.reset_session(r).await
    }

    pub(crate) async fn delete_session(&mut self, id: &str) -> Result<Response<pb::DeleteSessionReply>, Status> {
        let r = self.on_session(id, pb::SessionRef { session_id: id.into() });
        self.client.delete_session(r).await
    }

    /// A `StepStream` for session `id`, with its metadata.
    async fn step_stream(
        &mut self,
        id: &str,
        requests: impl tokio_stream::Stream<Item = pb::StepRequest> + Send + 'static,
    ) -> Result<Response<tonic::Streaming<pb::StepReply>>, Status> {
        let r = self.on_session(id, requests);
        self.client.step_stream(r).await
    }

    async fn channel(&self) -> Channel {
        Endpoint::from_shared(format!("http://{}", self.addr))
            .unwrap()
            .tcp_nodelay(true)
            .connect()
            .await
            .unwrap()
    }

    /// Graceful shutdown: the serve future must end cleanly.
    async fn stop(mut self) {
        self.shutdown.take().unwrap().send(()).unwrap();
        let done = tokio::time::timeout(Duration::from_secs(10), self.server.take().unwrap()).await;
        done.expect("server stops within 10 s").unwrap().unwrap();
    }
}

impl Drop for App {
    fn drop(&mut self) {
        if let Some(tx) = self.shutdown.take() {
            let _ = tx.send(());
        }
    }
}

async fn grpc_app_with(opts: GrpcOptions) -> App {
    grpc_app_on(Service::default(), opts).await
}

/// A gRPC server over `service` on 127.0.0.1:0 and a client of it (also the gRPC side of
/// `both::spawn_app`).
pub(crate) async fn grpc_app_on(service: Service, opts: GrpcOptions) -> App {
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let addr = listener.local_addr().unwrap();
    let (tx, rx) = oneshot::channel::<()>();
    let server = tokio::spawn(serve(listener, service, opts.clone(), async {
        let _ = rx.await;
    }));
    let channel =
        Endpoint::from_shared(format!("http://{addr}")).unwrap().tcp_nodelay(true).connect().await.unwrap();
    let client = ControllerClient::new(channel).max_decoding_message_size(64 * 1024 * 1024);
    let token = opts.auth_token.clone();
    App { addr, client, shutdown: Some(tx), server: Some(server), secrets: HashMap::new(), token }
}

async fn grpc_app() -> App {
    grpc_app_with(GrpcOptions::default()).await
}

// ---------------------------------------------------------------------------------------------
// Fixtures
// ---------------------------------------------------------------------------------------------

/// A deterministic measured-output sequence: the vehicle drifting towards the setpoint with a
/// little swing.
fn outputs_at(k: u64) -> Vec<f64> {
    let t = k as f64 * 0.1;
    vec![
        0.1 * t,
        0.2 * t,
        0.3 * t,
        0.0,
        0.01 * t.sin(),
        -0.01 * t.sin(),
        0.02 * t.cos() - 0.02,
        0.01 * t.sin(),
    ]
}

fn step_req(id: &str, k: u64) -> pb::StepRequest {
    pb::StepRequest { session_id: id.into(), k, outputs: outputs_at(k), ..Default::default() }
}

/// Creates a session; the app keeps its secret for the helpers' later calls.
async fn create(app: &mut App, req: pb::CreateSessionRequest) -> Result<pb::SessionInfo, Status> {
    let req = app.authorized(req);
    let info = app.client.create_session(req).await.map(|r| r.into_inner())?;
    app.secrets.insert(info.id.clone(), info.secret.clone());
    Ok(info)
}

async fn new_session(app: &mut App) -> String {
    create(app, pb::CreateSessionRequest::default()).await.unwrap().id
}

fn with_controller(c: pb::ControllerConfig) -> pb::CreateSessionRequest {
    pb::CreateSessionRequest { controller: Some(c), ..Default::default() }
}

fn violation_fields(s: &Status) -> Vec<String> {
    s.get_details_bad_request()
        .map(|b| b.field_violations.into_iter().map(|v| v.field).collect())
        .unwrap_or_default()
}

#[track_caller]
fn assert_invalid(r: Result<impl std::fmt::Debug, Status>, field: &str) {
    let s = r.expect_err("the request should be refused");
    assert_eq!(s.code(), Code::InvalidArgument, "{s:?}");
    assert_eq!(violation_fields(&s), vec![field.to_string()], "{s:?}");
    let v = s.get_details_bad_request().unwrap().field_violations;
    assert!(!v[0].description.is_empty());
}

fn bits(u: &[f64]) -> Vec<u64> {
    u.iter().map(|v| v.to_bits()).collect()
}

// ---------------------------------------------------------------------------------------------
// Sessions
// ---------------------------------------------------------------------------------------------

#[tokio::test]
async fn unary_and_stream_steps_are_bit_identical_to_the_in_process_service() {
    const N: u64 = 30;
    let mut app = grpc_app().await;
    let unary_id = new_session(&mut app).await;
    let stream_id = new_session(&mut app).await;

    let mut unary = Vec::new();
    for k in 0..N {
        unary.push(app.step(step_req(&unary_id, k)).await.unwrap().into_inner().u);
    }

    let requests: Vec<pb::StepRequest> = (0..N).map(|k| step_req(&stream_id, k)).collect();
    let mut replies = app.step_stream(&stream_id, tokio_stream::iter(requests)).await.unwrap().into_inner();
    let mut streamed = Vec::new();
    while let Some(r) = replies.message().await.unwrap() {
        assert_eq!(r.k, streamed.len() as u64, "replies come in request order");
        streamed.push(r.u);
    }

    let local = Service::default();
    let local_session = local.sessions.create(SessionConfig::default()).unwrap();
    let (id, secret) = (&local_session.id, &local_session.secret);
    let in_process: Vec<Vec<f64>> = (0..N)
        .map(|k| {
            let input = StepInput { k, outputs: outputs_at(k), state: None, reference: None, bounds: None };
            local.sessions.step(id, secret, &input).unwrap().u.iter().copied().collect()
        })
        .collect();

    assert_eq!(streamed.len(), N as usize);
    for k in 0..N as usize {
        assert_eq!(bits(&unary[k]), bits(&in_process[k]), "unary step {k}");
        assert_eq!(bits(&streamed[k]), bits(&in_process[k]), "streamed step {k}");
    }
    app.stop().await;
}

#[tokio::test]
async fn steps_with_a_setpoint_or_a_preview_reference() {
    let mut app = grpc_app().await;
    let id = new_session(&mut app).await;
    let mut req = step_req(&id, 0);
    req.reference = Some(pb::Reference {
        kind: Some(reference::Kind::Setpoint(pb::Setpoint {
            values: vec![0.5, 0.5, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        })),
    });
    app.step(req).await.unwrap();
    let mut req = step_req(&id, 1);
    let rows: Vec<f64> = (0..20).flat_map(|i| [0.05 * i as f64, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0]).collect();
    req.reference =
        Some(pb::Reference { kind: Some(reference::Kind::Preview(pb::Preview { values: rows })) });
    let r = app.step(req).await.unwrap().into_inner();
    assert_eq!(r.u.len(), 4);
    app.stop().await;
}

// ---------------------------------------------------------------------------------------------
// Validation: one invalid field per case, named in the field violations
// ---------------------------------------------------------------------------------------------

#[tokio::test]
async fn wrong_vector_lengths_are_named() {
    let service = Service::default();
    let mut app = grpc_app_on(service.clone(), GrpcOptions::default()).await;
    let id = new_session(&mut app).await;

    let mut req = step_req(&id, 0);
    req.outputs.pop();
    assert_invalid(app.step(req).await, "outputs");
    let mut req = step_req(&id, 0);
    req.state = vec![0.0; 15];
    assert_invalid(app.step(req).await, "state");
    let mut req = step_req(&id, 0);
    req.reference =
        Some(pb::Reference { kind: Some(reference::Kind::Setpoint(pb::Setpoint { values: vec![1.0; 7] })) });
    assert_invalid(app.step(req).await, "reference.setpoint");
    let mut req = step_req(&id, 0);
    req.reference =
        Some(pb::Reference { kind: Some(reference::Kind::Preview(pb::Preview { values: vec![1.0; 9] })) });
    assert_invalid(app.step(req).await, "reference.preview");

    assert_invalid(
        create(&mut app, with_controller(pb::ControllerConfig { q: vec![1.0; 7], ..Default::default() }))
            .await,
        "controller.q",
    );
    assert_invalid(
        create(&mut app, with_controller(pb::ControllerConfig { r: vec![1.0; 5], ..Default::default() }))
            .await,
        "controller.r",
    );
    assert_invalid(
        create(&mut app, pb::CreateSessionRequest { reference: vec![1.0; 3], ..Default::default() }).await,
        "reference",
    );
    let bounds = pb::Constraints {
        inputs: Some(pb::Bounds { lower: vec![0.0; 3], ..Default::default() }),
        ..Default::default()
    };
    assert_invalid(
        create(
            &mut app,
            with_controller(pb::ControllerConfig { constraints: Some(bounds), ..Default::default() }),
        )
        .await,
        "controller.constraints.inputs.lower",
    );
    // Nothing was created, and the session was not advanced.
    assert_eq!(service.sessions.list().len(), 1);
    app.step(step_req(&id, 0)).await.unwrap();
    app.stop().await;
}

#[tokio::test]
async fn nan_is_refused_naming_the_entry() {
    let mut app = grpc_app().await;
    let id = new_session(&mut app).await;
    let mut req = step_req(&id, 0);
    req.outputs[2] = f64::NAN;
    assert_invalid(app.step(req).await, "outputs[2]");
    let mut req = step_req(&id, 0);
    req.reference = Some(pb::Reference {
        kind: Some(reference::Kind::Preview(pb::Preview {
            values: [vec![0.0; 8], vec![0.0, f64::NAN, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]].concat(),
        })),
    });
    // Named as REST names it: row 1, column 1 of the preview (the flattened value 9).
    assert_invalid(app.step(req).await, "reference.preview[1][1]");

    assert_invalid(
        create(&mut app, with_controller(pb::ControllerConfig { ts: Some(f64::NAN), ..Default::default() }))
            .await,
        "controller.ts",
    );
    let mut q = vec![1.0; 8];
    q[6] = f64::NAN;
    assert_invalid(
        create(&mut app, with_controller(pb::ControllerConfig { q, ..Default::default() })).await,
        "controller.q[6]",
    );
    let mut upper = vec![f64::INFINITY; 8];
    upper[1] = f64::NAN;
    let bounds =
        pb::Constraints { outputs: Some(pb::Bounds { upper, ..Default::default() }), ..Default::default() };
    assert_invalid(
        create(
            &mut app,
            with_controller(pb::ControllerConfig { constraints: Some(bounds), ..Default::default() }),
        )
        .await,
        "controller.constraints.outputs.upper[1]",
    );
    let mut reference = vec![0.0; 8];
    reference[4] = f64::NAN;
    assert_invalid(
        create(&mut app, pb::CreateSessionRequest { reference, ..Default::default() }).await,
        "reference[4]",
    );
    assert_invalid(
        create(&mut app, pb::CreateSessionRequest { deadline_us: Some(f64::NAN), ..Default::default() })
            .await,
        "deadline_us",
    );
    app.stop().await;
}

#[tokio::test]
async fn infinite_bounds_mean_unbounded() {
    let mut app = grpc_app().await;
    let bounds = pb::Constraints {
        outputs: Some(pb::Bounds {
            lower: vec![f64::NEG_INFINITY; 8],
            upper: vec![f64::INFINITY; 8],
            soft: Some(true),
        }),
        rates: Some(pb::Bounds { lower: vec![-1.0; 4], upper: vec![1.0; 4], soft: None }),
        ..Default::default()
    };
    let info = create(
        &mut app,
        with_controller(pb::ControllerConfig { constraints: Some(bounds), ..Default::default() }),
    )
    .await
    .unwrap();
    let doc: serde_json::Value = serde_json::from_str(&info.controller_json).unwrap();
    assert!(doc["constraints"]["outputs"]["upper"].as_array().unwrap().iter().all(|v| v.is_null()), "{doc}");
    assert_eq!(doc["constraints"]["rates"]["upper"][0], 1.0);
    // +inf as a lower bound is not "unbounded": refused.
    let bad = pb::Constraints {
        rates: Some(pb::Bounds { lower: vec![f64::INFINITY; 4], ..Default::default() }),
        ..Default::default()
    };
    assert_invalid(
        create(
            &mut app,
            with_controller(pb::ControllerConfig { constraints: Some(bad), ..Default::default() }),
        )
        .await,
        "controller.constraints.rates.lower[0]",
    );
    app.stop().await;
}

#[tokio::test]
async fn a_control_horizon_longer_than_the_prediction_horizon_names_nu() {
    let mut app = grpc_app().await;
    let c = pb::ControllerConfig { ny: Some(4), nu: Some(6), ..Default::default() };
    assert_invalid(create(&mut app, with_controller(c)).await, "controller.nu");
    assert_invalid(
        create(&mut app, with_controller(pb::ControllerConfig { ny: Some(0), ..Default::default() })).await,
        "controller.ny",
    );
    app.stop().await;
}

#[tokio::test]
async fn non_positive_parameters_are_named() {
    let mut app = grpc_app().await;
    let params = pb::PhysicalParams { quad_mass: Some(0.0), ..Default::default() };
    assert_invalid(
        create(
            &mut app,
            with_controller(pb::ControllerConfig { params: Some(params), ..Default::default() }),
        )
        .await,
        "controller.params.quad_mass",
    );
    let penalty = pb::SoftPenalty { linear: Some(-1.0), quadratic: None, scale: vec![] };
    assert_invalid(
        create(
            &mut app,
            with_controller(pb::ControllerConfig { penalty: Some(penalty), ..Default::default() }),
        )
        .await,
        "controller.penalty.linear",
    );
    let scenario = pb::Scenario { cable_length: Some(0.1), payload_mass: None };
    assert_invalid(
        create(
            &mut app,
            with_controller(pb::ControllerConfig { scenario: Some(scenario), ..Default::default() }),
        )
        .await,
        "controller.scenario.cable_length",
    );
    assert_invalid(
        create(&mut app, with_controller(pb::ControllerConfig { ts: Some(-0.1), ..Default::default() }))
            .await,
        "controller.ts",
    );
    assert_invalid(
        create(&mut app, pb::CreateSessionRequest { deadline_us: Some(0.0), ..Default::default() }).await,
        "deadline_us",
    );
    assert_invalid(
        create(
            &mut app,
            with_controller(pb::ControllerConfig { kind: Some("pid".into()), ..Default::default() }),
        )
        .await,
        "controller.kind",
    );
    app.stop().await;
}

#[tokio::test]
async fn a_lower_bound_above_the_upper_bound_is_named() {
    let mut app = grpc_app().await;
    let mut lower = vec![f64::NEG_INFINITY; 8];
    lower[0] = 2.0; // the preset's upper x bound is 1
    let bounds =
        pb::Constraints { outputs: Some(pb::Bounds { lower, ..Default::default() }), ..Default::default() };
    assert_invalid(
        create(
            &mut app,
            with_controller(pb::ControllerConfig { constraints: Some(bounds), ..Default::default() }),
        )
        .await,
        "controller.constraints.outputs.lower[0]",
    );
    app.stop().await;
}

#[tokio::test]
async fn an_oversized_message_is_refused_before_decoding() {
    let mut app = grpc_app_with(GrpcOptions { max_message_bytes: 16 * 1024, ..Default::default() }).await;
    let id = new_session(&mut app).await;
    let mut req = step_req(&id, 0);
    req.state = vec![0.0; 4096]; // 32 KiB
    let s = app.step(req).await.unwrap_err();
    assert_eq!(s.code(), Code::OutOfRange, "{s:?}");
    // The connection and the session are still fine.
    app.step(step_req(&id, 0)).await.unwrap();
    app.stop().await;
}

// ---------------------------------------------------------------------------------------------
// Auth, health, reflection, limits
// ---------------------------------------------------------------------------------------------

#[tokio::test]
async fn a_token_guards_the_controller_but_not_health() {
    let app = grpc_app_with(GrpcOptions { auth_token: Some("s3cret".into()), ..Default::default() }).await;
    let mut client = app.client.clone();
    // Which tokens pass is `both::a_token_guards_the_operator_calls_…`; here, that none is
    // refused and that health needs none.
    let none = client.list_sessions(pb::ListSessionsRequest {}).await.unwrap_err();
    assert_eq!(none.code(), Code::Unauthenticated);
    assert!(none.message().contains("authorization"), "{none:?}");

    let mut health = tonic_health::pb::health_client::HealthClient::new(app.channel().await);
    let r = health
        .check(tonic_health::pb::HealthCheckRequest { service: "payload_mpc.v1.Controller".into() })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(r.status, tonic_health::pb::health_check_response::ServingStatus::Serving as i32);
    app.stop().await;
}

#[tokio::test]
async fn health_reports_the_controller_serving() {
    let app = grpc_app().await;
    let mut health = tonic_health::pb::health_client::HealthClient::new(app.channel().await);
    for service in ["", "payload_mpc.v1.Controller"] {
        let r = health
            .check(tonic_health::pb::HealthCheckRequest { service: service.into() })
            .await
            .unwrap()
            .into_inner();
        assert_eq!(
            r.status,
            tonic_health::pb::health_check_response::ServingStatus::Serving as i32,
            "{service:?}"
        );
    }
    let unknown =
        health.check(tonic_health::pb::HealthCheckRequest { service: "nope.Nope".into() }).await.unwrap_err();
    assert_eq!(unknown.code(), Code::NotFound);
    app.stop().await;
}

#[tokio::test]
async fn reflection_v1_and_v1alpha_list_the_controller() {
    let app = grpc_app().await;
    {
        use tonic_reflection::pb::v1::server_reflection_client::ServerReflectionClient;
        use tonic_reflection::pb::v1::server_reflection_request::MessageRequest;
        use tonic_reflection::pb::v1::server_reflection_response::MessageResponse;
        use tonic_reflection::pb::v1::ServerReflectionRequest;
        let mut client = ServerReflectionClient::new(app.channel().await);
        let req = ServerReflectionRequest {
            host: String::new(),
            message_request: Some(MessageRequest::ListServices(String::new())),
        };
        let mut replies =
            client.server_reflection_info(tokio_stream::iter([req])).await.unwrap().into_inner();
        let reply = replies.message().await.unwrap().unwrap();
        let Some(MessageResponse::ListServicesResponse(list)) = reply.message_response else {
            panic!("{reply:?}")
        };
        let names: Vec<String> = list.service.into_iter().map(|s| s.name).collect();
        assert!(names.contains(&"payload_mpc.v1.Controller".to_string()), "{names:?}");
        assert!(names.contains(&"grpc.health.v1.Health".to_string()), "{names:?}");

        // The file that defines the service resolves too (what grpcurl/buf curl do next).
        let req = ServerReflectionRequest {
            host: String::new(),
            message_request: Some(MessageRequest::FileContainingSymbol("payload_mpc.v1.Controller".into())),
        };
        let mut replies =
            client.server_reflection_info(tokio_stream::iter([req])).await.unwrap().into_inner();
        let reply = replies.message().await.unwrap().unwrap();
        let Some(MessageResponse::FileDescriptorResponse(files)) = reply.message_response else {
            panic!("{reply:?}")
        };
        assert!(!files.file_descriptor_proto.is_empty());
    }
    {
        use tonic_reflection::pb::v1alpha::server_reflection_client::ServerReflectionClient;
        use tonic_reflection::pb::v1alpha::server_reflection_request::MessageRequest;
        use tonic_reflection::pb::v1alpha::server_reflection_response::MessageResponse;
        use tonic_reflection::pb::v1alpha::ServerReflectionRequest;
        let mut client = ServerReflectionClient::new(app.channel().await);
        let req = ServerReflectionRequest {
            host: String::new(),
            message_request: Some(MessageRequest::ListServices(String::new())),
        };
        let mut replies =
            client.server_reflection_info(tokio_stream::iter([req])).await.unwrap().into_inner();
        let reply = replies.message().await.unwrap().unwrap();
        let Some(MessageResponse::ListServicesResponse(list)) = reply.message_response else {
            panic!("{reply:?}")
        };
        assert!(list.service.iter().any(|s| s.name == "payload_mpc.v1.Controller"));
    }
    app.stop().await;
}

#[tokio::test]
async fn over_the_concurrency_limit_a_request_is_shed() {
    let mut app = grpc_app_with(GrpcOptions { concurrency_limit: 1, ..Default::default() }).await;
    // A long mission holds the only slot for a while.
    let mut busy = app.client.clone();
    let long = tokio::spawn(async move {
        busy.run_mission(pb::RunMissionRequest {
            mission_json: r#"{"duration": 3000, "record_every": 100}"#.into(),
            include_trajectory: false,
        })
        .await
    });
    tokio::time::sleep(Duration::from_millis(150)).await;
    let shed = app.client.create_session(pb::CreateSessionRequest::default()).await;
    let done = long.await.unwrap();
    assert!(done.is_ok(), "{done:?}");
    let s = shed.expect_err("the second request should be shed while the mission runs");
    assert!(matches!(s.code(), Code::ResourceExhausted | Code::Unavailable), "{s:?}");
    // The slot is free again.
    app.client.create_session(pb::CreateSessionRequest::default()).await.unwrap();
    app.stop().await;
}

// ---------------------------------------------------------------------------------------------
// Missions and sweeps
// ---------------------------------------------------------------------------------------------

#[tokio::test]
async fn a_mission_reply_carries_the_trajectory_and_the_result_document_on_request() {
    // The flight itself (completed, within the bounds) is `both::the_paper_mission_…`.
    let mut app = grpc_app().await;
    let r = app
        .client
        .run_mission(pb::RunMissionRequest { mission_json: r#"{"duration": 3}"#.into(), include_trajectory: true })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(r.termination, "completed", "{}", r.termination_message);
    assert!((r.end_time - 3.0).abs() < 1e-9);
    let m = r.metrics.unwrap();
    assert!(m.settling_x > 0.0);
    assert!(m.status_counts.values().sum::<u64>() > 0);
    assert!(!r.t.is_empty());
    assert_eq!(r.outputs.len(), 8 * r.t.len());
    assert_eq!(r.inputs.len(), 4 * r.t.len());
    let doc: serde_json::Value = serde_json::from_str(&r.result_json).unwrap();
    assert_eq!(doc["termination"]["kind"], "completed");

    // An empty mission JSON is the paper scenario too; without the trajectory it is small.
    let r = app.client.run_mission(pb::RunMissionRequest::default()).await.unwrap().into_inner();
    assert_eq!(r.termination, "completed");
    assert!(r.t.is_empty() && r.result_json.is_empty());
    app.stop().await;
}

#[tokio::test]
async fn a_mission_that_is_not_json_names_mission_json() {
    // Fields inside the document are named by their JSON path (`both::an_invalid_mission_…`);
    // the document as a whole is its request field.
    let mut app = grpc_app().await;
    let bad = |json: &str| pb::RunMissionRequest { mission_json: json.into(), include_trajectory: false };
    assert_invalid(app.client.run_mission(bad("not json")).await, "mission_json");
    app.stop().await;
}

#[tokio::test]
async fn a_sweep_streams_progress_then_one_item_per_mission_in_order() {
    let mut app = grpc_app().await;
    let missions = vec![
        r#"{"duration": 1}"#.to_string(),
        r#"{"duration": 1, "controller": {"preset": "paper"}}"#.to_string(),
        r#"{"duration": 1, "controller": {"estimator": "full-state"}}"#.to_string(),
    ];
    let mut events = app
        .client
        .run_sweep(pb::RunSweepRequest { missions_json: missions, include_trajectories: true, ..Default::default() })
        .await
        .unwrap()
        .into_inner();
    let mut progress = Vec::new();
    let mut items = Vec::new();
    while let Some(e) = events.message().await.unwrap() {
        match e.event.unwrap() {
            sweep_event::Event::Progress(p) => {
                assert!(items.is_empty(), "progress comes before the items");
                progress.push((p.done, p.total));
            }
            sweep_event::Event::Item(i) => items.push(i),
        }
    }
    assert!(!progress.is_empty());
    assert!(progress.iter().all(|&(_, total)| total == 3));
    assert!(progress.windows(2).all(|w| w[0].0 < w[1].0), "{progress:?}");
    assert_eq!(progress.last(), Some(&(3, 3)));
    assert_eq!(items.iter().map(|i| i.index).collect::<Vec<_>>(), vec![0, 1, 2]);
    let controllers: Vec<String> = items
        .iter()
        .map(|i| {
            let r = i.result.as_ref().unwrap();
            assert_eq!(r.termination, "completed", "mission {}: {}", i.index, r.termination_message);
            assert!((r.end_time - 1.0).abs() < 1e-9);
            let doc: serde_json::Value = serde_json::from_str(&r.result_json).unwrap();
            format!("{}/{}", doc["controller"].as_str().unwrap(), doc["estimator"].as_str().unwrap())
        })
        .collect();
    assert_eq!(controllers, ["mpc/kalman", "mpc/independent-model", "mpc/full-state"]);
    app.stop().await;
}

#[tokio::test]
async fn a_client_that_leaves_a_sweep_frees_its_slot() {
    let work = WorkLimits { max_running_sweeps: 1, ..WorkLimits::default() };
    let mut app = grpc_app_on(Service::new(Limits::default(), work), GrpcOptions::default()).await;
    let long = || pb::RunSweepRequest {
        missions_json: vec![r#"{"duration": 2000}"#.to_string(); 3],
        include_trajectories: false,
        ..Default::default()
    };
    let mut events = app.client.run_sweep(long()).await.unwrap().into_inner();
    events.message().await.unwrap().unwrap();
    // While it streams, it holds the only sweep slot.
    let busy = app.client.run_sweep(long()).await.map(|_| ()).unwrap_err();
    assert_eq!(busy.code(), Code::ResourceExhausted, "{busy:?}");
    drop(events);
    // Leaving cancels and drops the job, so a new sweep starts long before the first would end.
    let short =
        pb::RunSweepRequest { missions_json: vec![r#"{"duration": 1}"#.into()], ..Default::default() };
    let deadline = std::time::Instant::now() + Duration::from_secs(2);
    loop {
        match app.client.run_sweep(short.clone()).await {
            Ok(_) => break,
            Err(s) if s.code() == Code::ResourceExhausted && std::time::Instant::now() < deadline => {
                tokio::time::sleep(Duration::from_millis(25)).await;
            }
            Err(s) => panic!("the slot was not freed: {s:?}"),
        }
    }
    app.stop().await;
}

#[tokio::test]
async fn an_invalid_sweep_entry_is_named_before_anything_runs() {
    let mut app = grpc_app().await;
    let missions = vec!["{}".to_string(), r#"{"controller": {"nu": 99}}"#.to_string()];
    let r = app
        .client
        .run_sweep(pb::RunSweepRequest { missions_json: missions, include_trajectories: false, ..Default::default() })
        .await;
    assert_invalid(r.map(|_| ()), "missions[1].controller.nu");
    let r = app.client.run_sweep(pb::RunSweepRequest::default()).await;
    assert_invalid(r.map(|_| ()), "missions");
    // A sweep file (both.rs flies them) or a list, not both; a file that is not JSON is named
    // as the request field.
    let both = pb::RunSweepRequest { missions_json: vec!["{}".into()], sweep_json: r#"{"base": {}}"#.into(), ..Default::default() };
    assert_invalid(app.client.run_sweep(both).await.map(|_| ()), "sweep_json");
    let not_json = pb::RunSweepRequest { sweep_json: "nope".into(), ..Default::default() };
    assert_invalid(app.client.run_sweep(not_json).await.map(|_| ()), "sweep_json");
    app.stop().await;
}

// ---------------------------------------------------------------------------------------------
// StepStream
// ---------------------------------------------------------------------------------------------

#[tokio::test]
async fn a_bad_request_in_a_stream_is_answered_in_band_and_the_stream_goes_on() {
    let mut app = grpc_app().await;
    let id = new_session(&mut app).await;
    let (tx, rx) = tokio::sync::mpsc::channel(4);
    let mut replies =
        app.step_stream(&id, tokio_stream::wrappers::ReceiverStream::new(rx)).await.unwrap().into_inner();

    tx.send(step_req(&id, 0)).await.unwrap();
    let r = replies.message().await.unwrap().unwrap();
    assert_eq!((r.k, r.u.len(), r.error_code.clone()), (0, 4, None));

    let mut bad = step_req(&id, 1);
    bad.outputs[5] = f64::NAN;
    tx.send(bad).await.unwrap();
    let r = replies.message().await.unwrap().unwrap();
    assert_eq!(r.k, 1);
    assert_eq!(r.error_code.as_deref(), Some("INVALID_ARGUMENT"));
    assert_eq!(r.error[0].field, "outputs[5]");
    assert!(r.u.is_empty());

    tx.send(step_req(&id, 5)).await.unwrap();
    let r = replies.message().await.unwrap().unwrap();
    assert_eq!(r.error_code.as_deref(), Some("FAILED_PRECONDITION"));
    assert_eq!(r.error[0].field, "k");

    // The stream serves the session of its metadata: a request for another is refused.
    let other = new_session(&mut app).await;
    tx.send(step_req(&other, 0)).await.unwrap();
    let r = replies.message().await.unwrap().unwrap();
    assert_eq!(r.error_code.as_deref(), Some("INVALID_ARGUMENT"));
    assert_eq!(r.error[0].field, "session_id");
    assert!(r.error[0].description.contains("x-session-id"), "{}", r.error[0].description);

    tx.send(step_req(&id, 1)).await.unwrap();
    let r = replies.message().await.unwrap().unwrap();
    assert_eq!((r.k, r.u.len(), r.error_code), (1, 4, None));

    drop(tx);
    assert!(replies.message().await.unwrap().is_none(), "the stream ends when the client's side does");
    app.stop().await;
}

#[tokio::test]
async fn an_idle_stream_is_closed_with_deadline_exceeded() {
    let mut app =
        grpc_app_with(GrpcOptions { stream_idle_timeout: Duration::from_millis(200), ..Default::default() })
            .await;
    let id = new_session(&mut app).await;
    let (tx, rx) = tokio::sync::mpsc::channel(4);
    let mut replies =
        app.step_stream(&id, tokio_stream::wrappers::ReceiverStream::new(rx)).await.unwrap().into_inner();
    tx.send(step_req(&id, 0)).await.unwrap();
    replies.message().await.unwrap().unwrap();
    let started = std::time::Instant::now();
    let end = tokio::time::timeout(Duration::from_secs(5), replies.message())
        .await
        .expect("the server closes the stream");
    let s = end.unwrap_err();
    assert_eq!(s.code(), Code::DeadlineExceeded, "{s:?}");
    assert!(started.elapsed() >= Duration::from_millis(150));
    drop(tx);
    app.stop().await;
}

#[tokio::test]
async fn one_connection_holds_at_most_its_stream_limit_and_the_next_call_waits() {
    let mut app = grpc_app_with(GrpcOptions { max_streams_per_connection: 2, ..Default::default() }).await;
    let id = new_session(&mut app).await;
    // Two open StepStreams take both of the connection's streams.
    let mut open = Vec::new();
    for _ in 0..2 {
        let (tx, rx) = tokio::sync::mpsc::channel(4);
        let replies = app.step_stream(&id, tokio_stream::wrappers::ReceiverStream::new(rx)).await.unwrap().into_inner();
        open.push((tx, replies));
    }
    // A third call on the same connection waits for one of them (the client honours the
    // server's SETTINGS_MAX_CONCURRENT_STREAMS)...
    let mut client = app.client.clone();
    let pending = tokio::spawn(async move {
        let r = Request::new(pb::ListSessionsRequest {});
        client.list_sessions(r).await.map(|_| ()).map_err(|s| s.code())
    });
    tokio::time::sleep(Duration::from_millis(500)).await;
    assert!(!pending.is_finished(), "a third stream opened on a connection limited to two");
    // ...and goes through once one ends.
    drop(open.pop());
    let done = tokio::time::timeout(Duration::from_secs(10), pending).await.expect("the waiting call never ran").unwrap();
    // ListSessions without a token is refused as an operator's call: what matters is that it ran.
    assert_eq!(done, Err(Code::PermissionDenied));
    drop(open);
    app.stop().await;
}
