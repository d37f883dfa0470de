//! Faults injected into sessions and transports: graded statuses with the fallback, never a poisoned session, and resources freed when a client goes away.
//!
//! Companions elsewhere: overflowing data inside the controller
//! (`mpc::tests::overflowing_measurements_are_a_solver_failure_and_do_not_poison_the_controller`),
//! NaN and absurd measurements at the service (`tests/integration/hostile.rs`), a plant that fails inside
//! a mission (`sim::tests`), a sweep client that leaves (`tests/integration/grpc.rs`), and shutdown with
//! streams and missions in flight (`tests/integration/server.rs`).

use std::time::Duration;

use payload_mpc::api::grpc::pb::{self, controller_client::ControllerClient};
use payload_mpc::server::{self, ServerOptions};
use payload_mpc::service::{Service, SessionConfig, StepInput};
use serde_json::json;
use tokio::net::TcpListener;
use tonic::transport::Endpoint;

/// A session config from the controller JSON `controller` (the REST body's `controller`).
fn config(controller: serde_json::Value) -> SessionConfig {
    let doc: payload_mpc::doc::ControllerDoc = serde_json::from_value(controller).unwrap();
    let settings = doc.to_settings(&payload_mpc::model::Params::default()).unwrap();
    SessionConfig { settings, ..SessionConfig::default() }
}

fn at_altitude(z: f64) -> StepInput {
    let mut state = vec![0.0; 16];
    state[4] = z;
    let mut outputs = vec![0.0; 8];
    outputs[2] = z;
    StepInput { k: 0, outputs, state: Some(state), reference: None, bounds: None }
}

#[test]
fn an_infeasible_step_falls_back_and_the_session_steps_on_as_if_it_never_happened() {
    // Hard z ≤ −1 with thrust ≥ 0: infeasible one step ahead from rest at z = 0, feasible from
    // z = −1.5 (inside the band, hovering). Each solver path keeps its own state (warm starts,
    // Clarabel's problem data), so each is checked. The torque adaptation is off: it remembers
    // the torques applied, the fallback's too (the plant felt them), so with it a session that
    // fell back rightly differs from a fresh one in the eighth digit.
    for solver in ["auto", "clarabel", "active-set"] {
        let controller = json!({
            "estimator": "full-state",
            "torque_adaptation": {"enabled": false},
            "solver": solver,
            "constraints": {"outputs": {"soft": false,
                "lower": [0, 0, -2, null, null, null, -0.1047, -0.1745],
                "upper": [1, 2, -1, null, null, null, 0.1047, 0.1745]}},
        });
        let service = Service::default();
        let hit = service.sessions.create(config(controller.clone())).unwrap();
        let first = service.sessions.step(&hit.id, &hit.secret, &at_altitude(0.0)).unwrap();
        assert_eq!(first.status.label(), "infeasible", "{solver}");
        // The fallback holds hover (the previous input, clipped to the bounds).
        assert_eq!(first.u, payload_mpc::model::Params::default().hover_input(), "{solver}");

        // From a feasible state the faulted session answers exactly what a fresh one does,
        // for several steps (the solver's own state included).
        let fresh = service.sessions.create(config(controller)).unwrap();
        for k in 0..5u64 {
            let z = -1.5 + 0.01 * k as f64;
            let mut next = at_altitude(z);
            next.k = k + 1;
            let after = service.sessions.step(&hit.id, &hit.secret, &next).unwrap();
            next.k = k;
            let clean = service.sessions.step(&fresh.id, &fresh.secret, &next).unwrap();
            assert!(!after.status.is_fallback(), "{solver} step {k}: {:?}", after.status);
            assert_eq!(after.u, clean.u, "{solver} step {k}: the infeasible step left nothing behind");
            assert_eq!(after.status, clean.status, "{solver} step {k}");
        }
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_client_that_drops_its_stream_mid_mission_leaves_the_session_usable() {
    let service = Service::default();
    let g = TcpListener::bind("127.0.0.1:0").await.unwrap();
    let h = TcpListener::bind("127.0.0.1:0").await.unwrap();
    let addr = g.local_addr().unwrap();
    let (stop_tx, stop_rx) = tokio::sync::oneshot::channel::<()>();
    let task = tokio::spawn(server::run(g, h, service.clone(), ServerOptions::default(), async move {
        let _ = stop_rx.await;
    }));
    let channel = Endpoint::from_shared(format!("http://{addr}")).unwrap().connect().await.unwrap();
    let mut client = ControllerClient::new(channel);
    let created = client.create_session(pb::CreateSessionRequest::default()).await.unwrap().into_inner();
    let (id, secret) = (created.id, created.secret);
    let step = |k: u64| pb::StepRequest { session_id: id.clone(), k, outputs: vec![0.01 * k as f64; 8], ..Default::default() };
    // Every call on the session carries its secret, as a client's does.
    fn with_secret<T>(secret: &str, message: T) -> tonic::Request<T> {
        let mut r = tonic::Request::new(message);
        r.metadata_mut().insert("x-session-secret", secret.parse().unwrap());
        r
    }

    // Five steps over a stream, then the client vanishes without closing it cleanly.
    {
        let (tx, rx) = tokio::sync::mpsc::channel(4);
        let mut replies =
            client.step_stream(with_secret(&secret, tokio_stream::wrappers::ReceiverStream::new(rx))).await.unwrap().into_inner();
        for k in 0..5 {
            tx.send(step(k)).await.unwrap();
            assert!(replies.message().await.unwrap().unwrap().error_code.is_none());
        }
        // One more request sent whose reply is never read, then everything is dropped.
        tx.send(step(5)).await.unwrap();
    }
    // The session goes on over unary from where the stream left it (k = 5 answered or not,
    // never half-applied), and a second stream can be opened on it.
    tokio::time::sleep(Duration::from_millis(100)).await;
    let get = with_secret(&secret, pb::SessionRef { session_id: id.clone() });
    let next_k = client.get_session(get).await.unwrap().into_inner().next_k;
    assert!(next_k == 5 || next_k == 6, "next_k {next_k}");
    let reply = client.step(with_secret(&secret, step(next_k))).await.unwrap().into_inner();
    assert_eq!(reply.k, next_k);
    // Nothing holds the server open: it stops promptly.
    stop_tx.send(()).unwrap();
    tokio::time::timeout(Duration::from_secs(10), task).await.expect("the server stops").unwrap().unwrap();
}
