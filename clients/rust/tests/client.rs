//! The client against a real server started in-process on 127.0.0.1:0: every call on both transports, with the same test bodies.

#[path = "../examples/common/flight.rs"]
mod flight;

use std::time::Duration;

use payload_mpc::api::tls::TlsIdentity;
use payload_mpc::server::{run, ServerOptions};
use payload_mpc::service::Service;
use payload_mpc_client::{
    proto, BoundValues, Client, ControllerKind, Error, Estimator, GrpcClient, Health, Reference, RestClient, Session,
    SessionConfig, SessionKey, Status, StepBounds, StepRequest, SweepProgress, Termination, TlsConfig, TorqueAdaptation,
};
use serde_json::json;
use tokio::sync::oneshot;

/// A running server (both transports over one service); dropping it shuts the server down.
struct App {
    grpc_url: String,
    rest_url: String,
    stop: Option<oneshot::Sender<()>>,
}

impl Drop for App {
    fn drop(&mut self) {
        if let Some(tx) = self.stop.take() {
            let _ = tx.send(());
        }
    }
}

async fn spawn_app_with_token(token: &str) -> App {
    let mut options = ServerOptions::default();
    options.grpc.auth_token = Some(token.to_string());
    options.rest.auth_token = Some(token.to_string());
    spawn_app_with(options).await
}

async fn spawn_app_with(options: ServerOptions) -> App {
    let grpc = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let http = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    // A TLS server is reached by the name its certificate holds.
    let url = |l: &tokio::net::TcpListener| match options.tls {
        Some(_) => format!("https://localhost:{}", l.local_addr().unwrap().port()),
        None => format!("http://{}", l.local_addr().unwrap()),
    };
    let (grpc_url, rest_url) = (url(&grpc), url(&http));
    let (tx, rx) = oneshot::channel::<()>();
    tokio::spawn(run(grpc, http, Service::default(), options, async {
        let _ = rx.await;
    }));
    App { grpc_url, rest_url, stop: Some(tx) }
}

async fn spawn_app() -> App {
    spawn_app_with(ServerOptions::default()).await
}

/// A self-signed certificate for `localhost` and its key, both PEM.
fn self_signed_localhost() -> (String, String) {
    let issued = rcgen::generate_simple_self_signed(vec!["localhost".to_string()]).unwrap();
    (issued.cert.pem(), issued.signing_key.serialize_pem())
}

/// A server serving both transports over TLS with a fresh self-signed certificate for
/// `localhost` (URLs `https://localhost:PORT`), and that certificate, which a client must
/// trust.
async fn spawn_tls_app() -> (App, String) {
    let (cert, key) = self_signed_localhost();
    let identity = TlsIdentity::from_pem(cert.clone().into_bytes(), key.into_bytes()).unwrap();
    (spawn_app_with(ServerOptions { tls: Some(identity), ..ServerOptions::default() }).await, cert)
}

/// The token of [`spawn_operator_app`]'s server.
const OPERATOR_TOKEN: &str = "operator-token";

/// A server with a token, so that its operator's call (listing sessions) is open to a client
/// holding it ([`App::operator_client`]).
async fn spawn_operator_app() -> App {
    spawn_app_with_token(OPERATOR_TOKEN).await
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Transport {
    Grpc,
    Rest,
}

impl App {
    async fn client(&self, t: Transport) -> Client {
        self.client_with(t, None).await.unwrap()
    }

    /// A client with [`OPERATOR_TOKEN`].
    async fn operator_client(&self, t: Transport) -> Client {
        self.client_with(t, Some(OPERATOR_TOKEN)).await.unwrap()
    }

    async fn client_with(&self, t: Transport, token: Option<&str>) -> Result<Client, Error> {
        Ok(match t {
            Transport::Grpc => {
                let c = GrpcClient::connect(&self.grpc_url).await?;
                match token {
                    Some(tok) => c.with_token(tok)?.into(),
                    None => c.into(),
                }
            }
            Transport::Rest => {
                let c = RestClient::new(&self.rest_url)?;
                match token {
                    Some(tok) => c.with_token(tok)?.into(),
                    None => c.into(),
                }
            }
        })
    }
}

impl App {
    /// A client of this (TLS) server trusting what `tls` says. gRPC connects (and shakes hands)
    /// here, REST on its first call.
    async fn tls_client(&self, t: Transport, tls: &TlsConfig) -> Result<Client, Error> {
        Ok(match t {
            Transport::Grpc => GrpcClient::connect_with_tls(&self.grpc_url, tls).await?.into(),
            Transport::Rest => RestClient::new_with_tls(&self.rest_url, tls)?.into(),
        })
    }

    /// A client of this server's URL as given (`https://` with the system's roots alone).
    async fn bare_client(&self, t: Transport) -> Result<Client, Error> {
        Ok(match t {
            Transport::Grpc => GrpcClient::connect(&self.grpc_url).await?.into(),
            Transport::Rest => RestClient::new(&self.rest_url)?.into(),
        })
    }
}

/// Runs one test body on each transport, as `name::grpc` and `name::rest`.
macro_rules! on_both_transports {
    ($($name:ident),* $(,)?) => {
        $(
            mod $name {
                #[tokio::test]
                async fn grpc() {
                    super::$name(super::Transport::Grpc).await
                }
                #[tokio::test]
                async fn rest() {
                    super::$name(super::Transport::Rest).await
                }
            }
        )*
    };
}

on_both_transports!(
    session_lifecycle,
    field_errors_name_the_field,
    auth_needs_the_right_token,
    a_short_mission_has_a_consistent_trajectory,
    a_small_sweep_reports_progress_then_results,
    the_session_helper_tracks_k,
    step_bounds_replace_the_session_s_for_that_step,
    a_session_needs_its_own_secret,
    listing_sessions_is_an_operator_call,
    closed_loop_keeps_the_swing_within_the_paper_bounds,
    tls_sessions_step_when_the_ca_is_trusted,
    tls_refuses_a_certificate_it_does_not_trust,
    a_tls_client_of_a_plaintext_server_says_so,
);

// ---------------------------------------------------------------------------------------------
// Fixtures
// ---------------------------------------------------------------------------------------------

/// A deterministic measured-output sequence: the vehicle drifting towards the setpoint with a
/// little swing.
fn outputs_at(k: u64) -> [f64; 8] {
    let t = k as f64 * 0.1;
    [0.1 * t, 0.2 * t, 0.3 * t, 0.0, 0.01 * t.sin(), -0.01 * t.sin(), 0.02 * t.cos() - 0.02, 0.01 * t.sin()]
}

fn bits(v: &[f64]) -> Vec<u64> {
    v.iter().map(|x| x.to_bits()).collect()
}

#[track_caller]
fn assert_invalid<T: std::fmt::Debug>(r: Result<T, Error>, field: &str) {
    match r {
        Err(Error::Invalid { field: f, description }) => {
            assert_eq!(f, field, "{description}");
            assert!(description.contains("expected"), "the description says what was expected: {description}");
        }
        other => panic!("expected Error::Invalid naming `{field}`, got {other:?}"),
    }
}

#[track_caller]
fn assert_conflict<T: std::fmt::Debug>(r: Result<T, Error>, expected_k: u64, got_k: u64) {
    match r {
        Err(Error::Conflict { field, description }) => {
            assert_eq!(field, "k");
            assert!(
                description.contains(&expected_k.to_string()) && description.contains(&got_k.to_string()),
                "{description}"
            );
        }
        other => panic!("expected Error::Conflict on k, got {other:?}"),
    }
}

// ---------------------------------------------------------------------------------------------
// Bodies run on both transports
// ---------------------------------------------------------------------------------------------

#[track_caller]
fn assert_denied<T: std::fmt::Debug>(r: Result<T, Error>) {
    match r {
        Err(Error::PermissionDenied { field, description }) => {
            assert_eq!(field, "secret", "{description}");
            assert!(description.contains("secret"), "{description}");
        }
        other => panic!("expected Error::PermissionDenied on the secret, got {other:?}"),
    }
}

async fn session_lifecycle(t: Transport) {
    // With a token, so that the operator's list is open.
    let app = spawn_operator_app().await;
    let c = app.operator_client(t).await;
    assert_eq!(c.health().await.unwrap(), Health::Serving);

    let created = c.create_session(&SessionConfig::default()).await.unwrap();
    let key = created.key.clone();
    assert_eq!(key.secret().len(), 64);
    assert!(key.secret().chars().all(|ch| ch.is_ascii_hexdigit()), "the secret is 64 hex digits");
    assert_eq!(key.id(), created.info.id);
    let info = created.info;
    assert_eq!(info.id.len(), 32);
    assert!(info.id.chars().all(|ch| ch.is_ascii_hexdigit()), "{}", info.id);
    assert_eq!((info.next_k, info.kind, info.estimator), (0, ControllerKind::Mpc, Estimator::Kalman));
    assert_eq!((info.ny, info.nu, info.ts), (15, 3, 0.1));
    assert_eq!(info.reference, [1.0, 2.0, 3.0, 0.0, 0.0, 0.0, 0.0, 0.0]);
    assert_eq!(info.last_status, None);
    assert_eq!(info.controller["ny"], 15, "{}", info.controller);
    let id = key.clone();

    let other = c.create_session(&SessionConfig::with_estimator(Estimator::FullState)).await.unwrap().info;
    let mut listed: Vec<String> = c.list_sessions().await.unwrap().into_iter().map(|s| s.id).collect();
    let mut expected = vec![id.id().to_string(), other.id.clone()];
    expected.sort();
    listed.sort();
    assert_eq!(listed, expected);

    let mut replies = Vec::new();
    for k in 0..3 {
        let r = c.step(&StepRequest::new(&id, k, outputs_at(k))).await.unwrap();
        assert_eq!(r.k, k);
        assert!(r.u.iter().all(|v| v.is_finite()), "{:?}", r.u);
        assert!(r.u[0] > 0.0, "thrust is positive: {:?}", r.u);
        replies.push(r);
    }
    let got = c.get_session(&id).await.unwrap();
    assert_eq!(got.next_k, 3);
    assert!(got.last_status.is_some());

    // A retry of the last k answers the same reply, even with other outputs, and does not advance.
    let again = c.step(&StepRequest::new(&id, 2, [9.0; 8])).await.unwrap();
    assert_eq!(bits(&again.u), bits(&replies[2].u));
    assert_eq!(again.status, replies[2].status);
    assert_eq!(c.get_session(&id).await.unwrap().next_k, 3);

    // An earlier answered k (in the server's retry window of 64) is that step's reply again.
    let first = c.step(&StepRequest::new(&id, 0, [9.0; 8])).await.unwrap();
    assert_eq!(bits(&first.u), bits(&replies[0].u));

    // A skipped index is refused and changes nothing.
    assert_conflict(c.step(&StepRequest::new(&id, 5, outputs_at(5))).await, 3, 5);
    assert_eq!(c.get_session(&id).await.unwrap().next_k, 3);

    // A reset starts over, and the first step then answers as a fresh session's did.
    let reset = c.reset_session(&id).await.unwrap();
    assert_eq!((reset.next_k, reset.last_status), (0, None));
    let first = c.step(&StepRequest::new(&id, 0, outputs_at(0))).await.unwrap();
    assert_eq!(bits(&first.u), bits(&replies[0].u));

    c.delete_session(&id).await.unwrap();
    assert!(matches!(c.get_session(&id).await, Err(Error::NotFound { .. })));
    assert!(matches!(c.delete_session(&id).await, Err(Error::NotFound { .. })));
    assert!(matches!(c.step(&StepRequest::new(&id, 1, outputs_at(1))).await, Err(Error::NotFound { .. })));
    assert!(matches!(c.reset_session(&id).await, Err(Error::NotFound { .. })));
    let left: Vec<String> = c.list_sessions().await.unwrap().into_iter().map(|s| s.id).collect();
    assert_eq!(left, vec![other.id]);
}

async fn field_errors_name_the_field(t: Transport) {
    let app = spawn_operator_app().await;
    let c = app.operator_client(t).await;
    let id = c.create_session(&SessionConfig::default()).await.unwrap().key;

    // The typed API cannot send a wrong-length vector; the raw escape hatch of each transport
    // can (with the secret the raw call must carry itself), and its refusal maps to the same
    // error.
    let wrong_length = match &c {
        Client::Grpc(g) => {
            let req = proto::StepRequest { session_id: id.id().into(), k: 0, outputs: vec![0.0; 7], ..Default::default() };
            let mut req = tonic::Request::new(req);
            req.metadata_mut().insert("x-session-secret", id.secret().parse().unwrap());
            g.raw().step(req).await.map(|_| ()).map_err(Error::from)
        }
        Client::Rest(_) => {
            let url = format!("{}/v1/sessions/{}/step", app.rest_url, id.id());
            let resp = reqwest::Client::new()
                .post(url)
                .bearer_auth(OPERATOR_TOKEN)
                .header("x-session-secret", id.secret())
                .json(&json!({"k": 0, "outputs": [0, 0, 0, 0, 0, 0, 0]}))
                .send()
                .await
                .unwrap();
            assert_eq!(resp.status().as_u16(), 422);
            let problem: serde_json::Value = resp.json().await.unwrap();
            let e = &problem["errors"][0];
            Err(Error::Invalid {
                field: e["field"].as_str().unwrap().into(),
                description: e["message"].as_str().unwrap().into(),
            })
        }
    };
    assert_invalid(wrong_length, "outputs");

    // A non-finite measurement names its entry on both transports.
    let mut nan = outputs_at(0);
    nan[3] = f64::NAN;
    let r = c.step(&StepRequest::new(&id, 0, nan)).await;
    assert!(matches!(&r, Err(Error::Invalid { field, .. }) if field == "outputs[3]"), "{r:?}");

    // The full-state estimator needs the state.
    let full = c.create_session(&SessionConfig::with_estimator(Estimator::FullState)).await.unwrap().key;
    assert_invalid(c.step(&StepRequest::new(&full, 0, outputs_at(0))).await, "state");

    // Settings errors name the controller's field; a session that was refused does not exist.
    let mut bad = SessionConfig::default();
    bad.controller.ny = Some(0);
    assert_invalid(c.create_session(&bad).await, "controller.ny");
    let mut bad = SessionConfig::default();
    bad.controller.q = Some([1.0, 1.0, 1.0, 1.0, 1.0, 1.0, -1.0, 1.0]);
    assert_invalid(c.create_session(&bad).await, "controller.q[6]");
    let mut bad = SessionConfig::default();
    bad.controller.torque_adaptation = Some(TorqueAdaptation { prior: Some(-1.0), ..TorqueAdaptation::default() });
    assert_invalid(c.create_session(&bad).await, "controller.torque_adaptation.prior");
    assert_eq!(c.list_sessions().await.unwrap().len(), 2);
    // A valid one is taken as sent, on both transports.
    let mut slow = SessionConfig::default();
    slow.controller.torque_adaptation = Some(TorqueAdaptation { prior: Some(0.5), ..TorqueAdaptation::default() });
    let slow = c.create_session(&slow).await.unwrap().key;
    let info = c.get_session(&slow).await.unwrap();
    assert_eq!(info.controller["torque_adaptation"], json!({"enabled": true, "prior": 0.5, "forgetting": 0.99}));
    let first = c.step(&StepRequest::new(&slow, 0, outputs_at(0))).await.unwrap();
    assert_eq!(first.torque_gain, [1.0; 3], "nothing learnt at the first step");
    assert_eq!(first.learnt_noise, [0.0; 3], "no noise either");
    c.delete_session(&slow).await.unwrap();

    // Mission errors are paths in the mission document.
    assert_invalid(c.run_mission(&json!({"duration": -1})).await, "duration");
    assert_invalid(c.run_mission(&json!({"controller": {"ny": 0}})).await, "controller.ny");
    // The step after the refusals is still step 0.
    assert_eq!(c.step(&StepRequest::new(&id, 0, outputs_at(0))).await.unwrap().k, 0);
}

async fn auth_needs_the_right_token(t: Transport) {
    let app = spawn_app_with_token("s3cret").await;
    let none = app.client(t).await;
    assert!(
        matches!(none.create_session(&SessionConfig::default()).await, Err(Error::Unauthenticated { .. })),
        "no token"
    );
    assert!(matches!(none.list_sessions().await, Err(Error::Unauthenticated { .. })), "no token");
    // Health stays open.
    assert_eq!(none.health().await.unwrap(), Health::Serving);

    let wrong = app.client_with(t, Some("guess")).await.unwrap();
    let e = wrong.create_session(&SessionConfig::default()).await.unwrap_err();
    assert!(matches!(e, Error::Unauthenticated { .. }), "{e:?}");
    assert!(!e.to_string().contains("s3cret"), "{e}");

    let right = app.client_with(t, Some("s3cret")).await.unwrap();
    let id = right.create_session(&SessionConfig::default()).await.unwrap().key;
    right.step(&StepRequest::new(&id, 0, outputs_at(0))).await.unwrap();
    right.delete_session(&id).await.unwrap();

    // A token that cannot be sent is refused before anything is sent.
    assert!(
        matches!(app.client_with(t, Some("bad\ntoken")).await, Err(Error::Invalid { field, .. }) if field == "token")
    );
}

async fn a_short_mission_has_a_consistent_trajectory(t: Transport) {
    let app = spawn_app().await;
    let c = app.client(t).await;
    let r = c.run_mission(&json!({"duration": 2})).await.unwrap();
    assert_eq!(r.termination, Termination::Completed);
    assert_eq!((r.controller, r.estimator), (ControllerKind::Mpc, Estimator::Kalman));
    assert!((r.end_time - 2.0).abs() < 1e-9, "{}", r.end_time);

    let tr = &r.trajectory;
    // Decimated to 10 ms by default: 0, 0.01, …, 2.0.
    assert!(tr.len() >= 150, "{} rows", tr.len());
    assert_eq!(tr.outputs.len(), tr.len());
    assert_eq!(tr.inputs.len(), tr.len());
    assert_eq!(tr.states.len(), tr.len());
    assert_eq!(tr.references.len(), tr.len());
    assert_eq!(tr.t[0], 0.0);
    assert!((tr.t[tr.len() - 1] - 2.0).abs() < 1e-9, "{}", tr.t[tr.len() - 1]);
    assert!(tr.t.windows(2).all(|w| w[1] > w[0]), "times increase");
    for (i, (y, x)) in tr.outputs.iter().zip(&tr.states).enumerate() {
        // The outputs are the state's coordinates x, y, z, ψ, θ, φ, α, β.
        let picked = [x[0], x[2], x[4], x[6], x[8], x[10], x[12], x[14]];
        assert_eq!(bits(y), bits(&picked), "row {i}");
    }
    assert!(tr.inputs.iter().all(|u| u[0] > 0.0 && u.iter().all(|v| v.is_finite())));
    assert_eq!(tr.references[0], [1.0, 2.0, 3.0, 0.0, 0.0, 0.0, 0.0, 0.0]);
    assert_eq!(r.samples.len(), 20, "one sample per 0.1 s");

    // The metrics describe this trajectory (they are taken on the 1-ms one, which holds
    // every recorded point).
    let max_alpha = tr.outputs.iter().map(|y| y[6].abs()).fold(0.0, f64::max);
    assert!(max_alpha > 0.01 && max_alpha <= r.metrics.max_swing.alpha, "{max_alpha} vs {:?}", r.metrics.max_swing);
    assert_eq!(r.metrics.solver.samples, 20);
    assert_eq!(r.bounds.upper[6], Some(0.1047));
    assert_eq!(r.bounds.lower[7], Some(-0.1745));
    assert_eq!(r.bounds.upper[3], None, "ψ is unbounded");

    // The other transport flies the same mission to the same numbers.
    let other = app.client(if t == Transport::Grpc { Transport::Rest } else { Transport::Grpc }).await;
    let again = other.run_mission(&json!({"duration": 2})).await.unwrap();
    assert_eq!(again.trajectory, r.trajectory);
    assert_eq!(again.bounds, r.bounds);
    // The rigid rod stays taut in the climb; its least tension is where the controller stops it.
    assert_eq!(r.cable.slack_time, 0.0);
    assert!(r.cable.min_tension > 0.0 && r.cable.min_tension < 0.3, "{:?}", r.cable);
    assert_eq!(again.cable, r.cable);
    // An elastic cable really goes slack there, and the report says when.
    let bungee = c.run_mission(&json!({"duration": 2, "cable": {"model": "links", "stiffness": 20}})).await.unwrap();
    let slack = &bungee.cable;
    assert_eq!(slack.min_tension, 0.0);
    assert!(!slack.slack_intervals.is_empty() && slack.slack_intervals.iter().all(|[a, b]| a < b), "{slack:?}");
    let total: f64 = slack.slack_intervals.iter().map(|[a, b]| b - a).sum();
    assert!((total - slack.slack_time).abs() < 1e-9, "{slack:?}");
    assert_eq!(again.metrics.max_swing, r.metrics.max_swing);
}

async fn a_small_sweep_reports_progress_then_results(t: Transport) {
    let app = spawn_app().await;
    let c = app.client(t).await;
    let missions = [json!({"duration": 1}), json!({"duration": 1.5, "plant": {"payload_mass": 0.05}})];
    let mut progress: Vec<SweepProgress> = Vec::new();
    let results = c.run_sweep(&missions, |p| progress.push(p)).await.unwrap();
    assert_eq!(results.len(), 2);
    let ends: Vec<f64> = results.iter().map(|r| r.as_ref().unwrap().end_time).collect();
    assert!((ends[0] - 1.0).abs() < 1e-9 && (ends[1] - 1.5).abs() < 1e-9, "{ends:?}");
    for r in &results {
        let r = r.as_ref().unwrap();
        assert_eq!(r.termination, Termination::Completed);
        assert!(!r.trajectory.is_empty());
    }
    assert!(!progress.is_empty());
    assert!(progress.iter().all(|p| p.total == 2 && p.done <= 2), "{progress:?}");
    assert!(progress.windows(2).all(|w| w[1].done > w[0].done), "progress only moves forward: {progress:?}");
    assert_eq!(progress.last().unwrap().done, 2, "{progress:?}");

    // A sweep with a bad mission is refused as a whole, naming it.
    let bad = [json!({"duration": 1}), json!({"duration": -1})];
    assert_invalid(c.run_sweep(&bad, |_| {}).await, "missions[1].duration");
}

async fn the_session_helper_tracks_k(t: Transport) {
    let app = spawn_app().await;
    let c = app.client(t).await;
    let mut s = Session::create(c.clone(), &SessionConfig::default()).await.unwrap();
    s.open_stream().await.unwrap();
    assert_eq!(s.is_streaming(), t == Transport::Grpc);
    for k in 0..3 {
        assert_eq!(s.next_k(), k);
        assert_eq!(s.step(outputs_at(k), None).await.unwrap().k, k);
    }
    // Someone else steps the session past the server's retry window (64 replies): the
    // helper's next step is stale and refused (within the window it would have been answered
    // with that step's reply).
    let ahead = 3 + 64 + 2;
    for k in 3..ahead {
        c.step(&StepRequest::new(s.key(), k, outputs_at(k))).await.unwrap();
    }
    assert_conflict(s.step(outputs_at(3), None).await, ahead, 3);
    assert_eq!(s.next_k(), 3, "a refused step does not advance");
    assert_eq!(s.resync().await.unwrap().next_k, ahead);
    let r = s.step_with(outputs_at(5), None, Reference::Setpoint([0.5, 0.5, 0.5, 0.0, 0.0, 0.0, 0.0, 0.0])).await;
    assert_eq!(r.unwrap().k, ahead);
    assert_eq!(s.next_k(), ahead + 1);
    assert_eq!(s.reset().await.unwrap().next_k, 0);
    assert_eq!(s.next_k(), 0);
    s.step(outputs_at(0), None).await.unwrap();

    let attached = Session::attach(c.clone(), s.key().clone()).await.unwrap();
    assert_eq!(attached.next_k(), 1);
    let id = s.key().clone();
    s.close().await.unwrap();
    assert!(matches!(c.get_session(&id).await, Err(Error::NotFound { .. })));
}

async fn step_bounds_replace_the_session_s_for_that_step(t: Transport) {
    let app = spawn_app().await;
    let c = app.client(t).await;
    let config = SessionConfig::default();
    let (mut plain, mut tight) =
        (Session::create(c.clone(), &config).await.unwrap(), Session::create(c.clone(), &config).await.unwrap());
    for k in 0..3 {
        assert_eq!(bits(&plain.step(outputs_at(k), None).await.unwrap().u), bits(&tight.step(outputs_at(k), None).await.unwrap().u));
    }
    // The session bounds ψ on neither side: a bound there has no row to move, and is refused
    // naming the channel; the refused step changes nothing.
    let mut row = BoundValues::default();
    row.upper = vec![None, None, None, Some(0.1), None, None, None, None];
    let psi = StepBounds { outputs: vec![row], ..StepBounds::default() };
    assert_invalid(tight.step_with_bounds(outputs_at(3), None, None, psi).await, "bounds.outputs[0].upper[3]");
    assert_eq!(tight.next_k(), 3);
    // A non-finite bound is refused by the client on both transports alike (JSON has no inf).
    let mut row = BoundValues::default();
    row.lower = vec![None, None, None, None, None, None, Some(f64::NEG_INFINITY), None];
    let inf = StepBounds { outputs: vec![BoundValues::default(), row], ..StepBounds::default() };
    assert_invalid(tight.step_with_bounds(outputs_at(3), None, None, inf).await, "bounds.outputs[1].lower[6]");
    assert_eq!(tight.next_k(), 3);
    // The swing bounds halved over the whole horizon (one row, held), the position box kept
    // (None): the optimum moves.
    let halved = BoundValues {
        lower: vec![None, None, None, None, None, None, Some(-0.05), Some(-0.087)],
        upper: vec![None, None, None, None, None, None, Some(0.05), Some(0.087)],
    };
    let bounds = StepBounds { outputs: vec![halved], ..StepBounds::default() };
    let (a, b) = (plain.step(outputs_at(3), None).await.unwrap(), tight.step_with_bounds(outputs_at(3), None, None, bounds).await.unwrap());
    assert_eq!(b.k, 3);
    assert_ne!(bits(&a.u), bits(&b.u), "the halved swing bounds change the step");
    assert_eq!(tight.next_k(), 4);
}

async fn a_session_needs_its_own_secret(t: Transport) {
    let app = spawn_app().await;
    let c = app.client(t).await;
    let a = c.create_session(&SessionConfig::default()).await.unwrap().key;
    let b = c.create_session(&SessionConfig::default()).await.unwrap().key;
    assert_ne!(a.secret(), b.secret());
    c.step(&StepRequest::new(&a, 0, outputs_at(0))).await.unwrap();

    // B's secret, or none, does not open A: not to read, step, reset or delete it.
    for guess in [SessionKey::new(a.id(), b.secret()), SessionKey::new(a.id(), "")] {
        assert_denied(c.get_session(&guess).await);
        assert_denied(c.step(&StepRequest::new(&guess, 1, outputs_at(1))).await);
        assert_denied(c.reset_session(&guess).await);
        assert_denied(c.delete_session(&guess).await);
        assert_denied(Session::attach(c.clone(), guess.clone()).await);
    }
    // A is as it was: one step taken, its next step is 1.
    let info = c.get_session(&a).await.unwrap();
    assert_eq!((info.next_k, info.last_status.is_some()), (1, true));

    // The key is all a restarted client needs: it serializes, and attaches on a new connection.
    let saved = serde_json::to_string(&a).unwrap();
    let restarted = app.client(t).await;
    let mut s = Session::attach(restarted, serde_json::from_str(&saved).unwrap()).await.unwrap();
    assert_eq!(s.next_k(), 1);
    assert_eq!(s.step(outputs_at(1), None).await.unwrap().k, 1);
    s.close().await.unwrap();
    assert!(matches!(c.get_session(&a).await, Err(Error::NotFound { .. })));
    c.delete_session(&b).await.unwrap();
}

async fn listing_sessions_is_an_operator_call(t: Transport) {
    // Without a server token there is no operator: refused, naming no field.
    let open = spawn_app().await;
    let c = open.client(t).await;
    c.create_session(&SessionConfig::default()).await.unwrap();
    match c.list_sessions().await {
        Err(e @ Error::PermissionDenied { .. }) => {
            assert_eq!(e.field(), None);
            assert!(e.to_string().contains("token"), "{e}");
        }
        other => panic!("expected PermissionDenied, got {other:?}"),
    }

    // With one, the operator lists every session.
    let app = spawn_operator_app().await;
    let op = app.operator_client(t).await;
    let key = op.create_session(&SessionConfig::default()).await.unwrap().key;
    let listed = op.list_sessions().await.unwrap();
    assert_eq!(listed.iter().map(|s| s.id.as_str()).collect::<Vec<_>>(), [key.id()]);
}

async fn closed_loop_keeps_the_swing_within_the_paper_bounds(t: Transport) {
    let app = spawn_app().await;
    let c = app.client(t).await;
    let mut s = Session::create(c, &SessionConfig::with_estimator(Estimator::FullState)).await.unwrap();
    s.open_stream().await.unwrap();
    // The swing peaks while the vehicle accelerates, in the first seconds.
    let f = flight::fly(&mut s, 5.0, 0.1, 0.001, [1.0, 2.0, 3.0]).await.unwrap();
    s.close().await.unwrap();
    let (alpha, beta) = flight::SWING_BOUNDS;
    assert_eq!(f.steps, 50);
    assert!(f.max_alpha <= alpha * 1.02, "max |alpha| = {}", f.max_alpha);
    assert!(f.max_beta <= beta * 1.02, "max |beta| = {}", f.max_beta);
    // It did fly: the swing was excited, and the vehicle is near the setpoint (3.74 m away at the start).
    assert!(f.max_alpha > 0.05 && f.max_beta > 0.05, "{f:?}");
    assert!(f.final_position_error < 0.05, "{f:?}");
    let fallbacks: u64 = [Status::Infeasible, Status::SolverFailure, Status::Deadline]
        .iter()
        .map(|s| f.statuses.get(s).copied().unwrap_or(0))
        .sum();
    assert_eq!(fallbacks, 0, "{:?}", f.statuses);
}

/// A PEM file under the temp dir holding `pem`, removed when dropped.
struct TempPem(std::path::PathBuf);

impl TempPem {
    fn new(pem: &str) -> Self {
        static N: std::sync::atomic::AtomicUsize = std::sync::atomic::AtomicUsize::new(0);
        let n = N.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        let path = std::env::temp_dir().join(format!("payload-mpc-client-ca-{}-{n}.pem", std::process::id()));
        std::fs::write(&path, pem).unwrap();
        Self(path)
    }
}

impl Drop for TempPem {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.0);
    }
}

#[track_caller]
fn assert_tls_error<T: std::fmt::Debug>(r: Result<T, Error>, says: &[&str]) {
    match r {
        Err(e @ Error::Tls { .. }) => {
            let message = e.to_string();
            for part in says {
                assert!(message.contains(part), "expected the TLS error to say `{part}`, got: {message}");
            }
            assert!(!e.is_retryable(), "a refused handshake is not retried: {message}");
        }
        other => panic!("expected Error::Tls saying {says:?}, got {other:?}"),
    }
}

async fn tls_sessions_step_when_the_ca_is_trusted(t: Transport) {
    let (app, cert) = spawn_tls_app().await;
    // The server's certificate from a file, trusted in addition to the system's roots.
    let file = TempPem::new(&cert);
    let c = app.tls_client(t, &TlsConfig::new().with_ca_file(&file.0).unwrap()).await.unwrap();
    assert_eq!(c.health().await.unwrap(), Health::Serving);
    let key = c.create_session(&SessionConfig::default()).await.unwrap().key;
    for k in 0..3 {
        let r = c.step(&StepRequest::new(&key, k, outputs_at(k))).await.unwrap();
        assert_eq!(r.k, k);
        assert!(r.u[0] > 0.0, "thrust is positive: {:?}", r.u);
    }
    assert_eq!(c.get_session(&key).await.unwrap().next_k, 3);
    c.delete_session(&key).await.unwrap();

    // The certificate as PEM bytes and nothing else trusted; the session helper (over gRPC it
    // steps on one StepStream, so the stream runs over TLS too).
    let only = TlsConfig::new().with_ca_pem(&cert).unwrap().with_system_roots(false);
    let mut s = Session::create(app.tls_client(t, &only).await.unwrap(), &SessionConfig::default()).await.unwrap();
    s.open_stream().await.unwrap();
    for k in 0..3 {
        assert_eq!(s.step(outputs_at(k), None).await.unwrap().k, k);
    }
    s.close().await.unwrap();
}

async fn tls_refuses_a_certificate_it_does_not_trust(t: Transport) {
    let (app, cert) = spawn_tls_app().await;
    let create = |c: Result<Client, Error>| async move { c?.create_session(&SessionConfig::default()).await };

    // Another authority than the one that signed the server's certificate.
    let (other, _) = self_signed_localhost();
    let wrong = TlsConfig::new().with_ca_pem(&other).unwrap().with_system_roots(false);
    assert_tls_error(create(app.tls_client(t, &wrong).await).await, &["handshake", "localhost", "not signed by a trusted"]);

    // A bare https:// URL trusts the system's roots, which do not hold a self-signed
    // certificate (on a machine without roots, it is refused before the handshake).
    assert_tls_error(create(app.bare_client(t).await).await, &[]);

    // The right authority, but the server reached by an address its certificate does not name.
    let trusted = TlsConfig::new().with_ca_pem(&cert).unwrap().with_system_roots(false);
    let by_ip = match t {
        Transport::Grpc => GrpcClient::connect_with_tls(app.grpc_url.replace("localhost", "127.0.0.1"), &trusted)
            .await
            .map(Client::from),
        Transport::Rest => RestClient::new_with_tls(&app.rest_url.replace("localhost", "127.0.0.1"), &trusted).map(Client::from),
    };
    assert_tls_error(create(by_ip).await, &["handshake", "does not name the host"]);

    // TLS settings with an http:// URL are refused rather than ignored.
    let plain = app.grpc_url.replace("https://", "http://");
    let refused = match t {
        Transport::Grpc => GrpcClient::connect_with_tls(&plain, &trusted).await.map(Client::from),
        Transport::Rest => RestClient::new_with_tls(&plain, &trusted).map(Client::from),
    };
    assert_invalid(refused, if t == Transport::Grpc { "endpoint" } else { "base_url" });

    // The server still serves a client that trusts it.
    let c = app.tls_client(t, &trusted).await.unwrap();
    assert_eq!(c.health().await.unwrap(), Health::Serving);
}

async fn a_tls_client_of_a_plaintext_server_says_so(t: Transport) {
    let app = spawn_app().await;
    let (cert, _) = self_signed_localhost();
    let tls = TlsConfig::new().with_ca_pem(&cert).unwrap().with_system_roots(false);
    let url = match t {
        Transport::Grpc => &app.grpc_url,
        Transport::Rest => &app.rest_url,
    };
    let https = url.replace("http://", "https://");
    let c = match t {
        Transport::Grpc => GrpcClient::connect_with_tls(&https, &tls).await.map(Client::from),
        Transport::Rest => RestClient::new_with_tls(&https, &tls).map(Client::from),
    };
    let r = async move { c?.create_session(&SessionConfig::default()).await }.await;
    assert_tls_error(r, &["handshake", "plaintext"]);
}

// ---------------------------------------------------------------------------------------------
// gRPC only: the step stream
// ---------------------------------------------------------------------------------------------

#[tokio::test]
async fn step_stream_answers_refusals_in_band_and_stays_usable() {
    let app = spawn_app().await;
    let c = GrpcClient::connect(&app.grpc_url).await.unwrap();
    let id = c.create_session(&SessionConfig::default()).await.unwrap().key;
    let other = c.create_session(&SessionConfig::default()).await.unwrap().key;
    let mut stream = c.step_stream(&id).await.unwrap();

    assert_conflict(stream.step(&StepRequest::new(&id, 5, outputs_at(5))).await, 0, 5);
    assert!(stream.is_usable());
    // The stream serves the session it was opened for: another one is refused in-band.
    assert_invalid(stream.step(&StepRequest::new(&other, 0, outputs_at(0))).await, "session_id");
    assert!(stream.is_usable());
    assert_eq!(c.get_session(&other).await.unwrap().next_k, 0, "the other session was not stepped");

    let first = stream.step(&StepRequest::new(&id, 0, outputs_at(0))).await.unwrap();
    assert_eq!(first.k, 0);
    let retry = stream.step(&StepRequest::new(&id, 0, outputs_at(0))).await.unwrap();
    assert_eq!(bits(&retry.u), bits(&first.u));
    for k in 1..5 {
        assert_eq!(stream.step(&StepRequest::new(&id, k, outputs_at(k))).await.unwrap().k, k);
    }
    // Unary and stream steps share the session's index.
    assert_eq!(c.step(&StepRequest::new(&id, 5, outputs_at(5))).await.unwrap().k, 5);
    assert_eq!(stream.step(&StepRequest::new(&id, 6, outputs_at(6))).await.unwrap().k, 6);
    stream.close().await.unwrap();
    assert_eq!(c.get_session(&id).await.unwrap().next_k, 7);

    // The full-state estimator's missing state and an unknown session are refused in-band too.
    let full = c.create_session(&SessionConfig::with_estimator(Estimator::FullState)).await.unwrap().key;
    let mut stream = c.step_stream(&full).await.unwrap();
    assert_invalid(stream.step(&StepRequest::new(&full, 0, outputs_at(0))).await, "state");
    stream.close().await.unwrap();
    let gone = SessionKey::new("0123", "00");
    let mut stream = c.step_stream(&gone).await.unwrap();
    assert!(matches!(stream.step(&StepRequest::new(&gone, 0, outputs_at(0))).await, Err(Error::NotFound { .. })));
    stream.close().await.unwrap();
}

#[tokio::test]
async fn a_stream_with_a_wrong_secret_steps_nothing() {
    let app = spawn_app().await;
    let c = GrpcClient::connect(&app.grpc_url).await.unwrap();
    let a = c.create_session(&SessionConfig::default()).await.unwrap().key;
    let guess = SessionKey::new(a.id(), "f".repeat(64));
    let mut stream = c.step_stream(&guess).await.unwrap();
    for _ in 0..2 {
        // Refused in-band, every time; the stream stays open.
        assert_denied(stream.step(&StepRequest::new(&guess, 0, outputs_at(0))).await);
        assert!(stream.is_usable());
    }
    stream.close().await.unwrap();
    assert_eq!(c.get_session(&a).await.unwrap().next_k, 0);
}

#[tokio::test]
async fn a_stream_the_server_closed_is_broken_and_the_session_goes_on_unary() {
    let mut options = ServerOptions::default();
    options.grpc.stream_idle_timeout = Duration::from_millis(200);
    let app = spawn_app_with(options).await;
    let c = GrpcClient::connect(&app.grpc_url).await.unwrap();
    let id = c.create_session(&SessionConfig::default()).await.unwrap().key;
    let mut stream = c.step_stream(&id).await.unwrap();
    stream.step(&StepRequest::new(&id, 0, outputs_at(0))).await.unwrap();
    // Idle past the server's per-stream deadline: it ends the call.
    tokio::time::sleep(Duration::from_millis(500)).await;
    let e = stream.step(&StepRequest::new(&id, 1, outputs_at(1))).await.unwrap_err();
    assert!(matches!(&e, Error::Server { code, .. } if code == "DEADLINE_EXCEEDED"), "{e:?}");
    assert!(!stream.is_usable());
    let later = stream.step(&StepRequest::new(&id, 1, outputs_at(1))).await.unwrap_err();
    assert!(matches!(later, Error::Transport(_)), "{later:?}");
    // The refused step changed nothing: step 1 is still next.
    assert_eq!(c.get_session(&id).await.unwrap().next_k, 1);

    // The session helper drops a broken stream and goes on with unary steps.
    let mut s = Session::attach(c.clone(), id.clone()).await.unwrap();
    s.open_stream().await.unwrap();
    assert_eq!(s.step(outputs_at(1), None).await.unwrap().k, 1);
    tokio::time::sleep(Duration::from_millis(500)).await;
    assert!(s.step(outputs_at(2), None).await.is_err());
    assert!(!s.is_streaming());
    assert_eq!(s.step(outputs_at(2), None).await.unwrap().k, 2);
    s.close().await.unwrap();
}

// ---------------------------------------------------------------------------------------------
// Connection failures
// ---------------------------------------------------------------------------------------------

/// A port with nothing listening on it.
async fn closed_port() -> String {
    let l = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let addr = l.local_addr().unwrap();
    drop(l);
    format!("http://{addr}")
}

#[tokio::test]
async fn no_server_is_a_transport_error() {
    let url = closed_port().await;
    let e = GrpcClient::connect(&url).await.unwrap_err();
    assert!(matches!(e, Error::Transport(_)), "{e:?}");
    assert!(e.to_string().contains("127.0.0.1"), "{e}");
    let rest = RestClient::new(&url).unwrap();
    let e = rest.list_sessions().await.unwrap_err();
    assert!(matches!(e, Error::Transport(_)), "{e:?}");
    assert!(e.is_retryable());
}

#[tokio::test]
async fn a_reply_that_is_not_the_service_s_is_a_protocol_error() {
    // Something else answers HTTP on the port: a 200 whose body is not a session.
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let url = format!("http://{}", listener.local_addr().unwrap());
    tokio::spawn(async move {
        use tokio::io::{AsyncReadExt, AsyncWriteExt};
        while let Ok((mut sock, _)) = listener.accept().await {
            let mut buf = [0u8; 4096];
            let _ = sock.read(&mut buf).await;
            let body = r#"{"hello": "world"}"#;
            let reply = format!(
                "HTTP/1.1 200 OK\r\ncontent-type: application/json\r\ncontent-length: {}\r\nconnection: close\r\n\r\n{body}",
                body.len()
            );
            let _ = sock.write_all(reply.as_bytes()).await;
        }
    });
    let e = RestClient::new(&url).unwrap().get_session(&SessionKey::new("x", "y")).await.unwrap_err();
    match e {
        Error::Protocol { expected, got } => {
            assert!(expected.contains("SessionInfo"), "{expected}");
            assert!(got.contains("hello"), "{got}");
        }
        other => panic!("{other:?}"),
    }
}
