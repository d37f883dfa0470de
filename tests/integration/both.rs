//! Scenarios that must hold on both transports, written once: `spawn_app(transport, …)` gives one vocabulary of session and mission calls, and every scenario runs over gRPC and over REST.
//!
//! gRPC goes through a real server on 127.0.0.1:0 (the helpers of `grpc.rs`), REST through the
//! router in process. A scenario sees only transport-neutral answers: [`Info`], [`Stepped`],
//! [`Flown`] and, for a refusal, [`Refusal`] (its kind, the field it names and its message).
//! What one transport alone has (REST's `Location` header, gRPC's reflection, streams, CSV and
//! SVG documents) stays in `grpc.rs` and `rest.rs`.

use std::collections::HashMap;

use axum::body::{to_bytes, Body};
use axum::http::{header, Method, Request, StatusCode};
use axum::Router;
use serde_json::{json, Value};
use tonic::{Code, Status};
use tonic_types::StatusExt;
use tower::ServiceExt;

use payload_mpc::api::grpc::pb;
use payload_mpc::api::grpc::GrpcOptions;
use payload_mpc::api::rest::{router, RestOptions};
use payload_mpc::service::{Limits, Service, WorkLimits};

use super::grpc::{grpc_app_on, App as GrpcApp};

/// Which transport a scenario runs over.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Transport {
    Grpc,
    Rest,
}

/// The kind of a refusal, named the same on both transports.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kind {
    /// gRPC `INVALID_ARGUMENT`, REST 422.
    Invalid,
    /// gRPC `FAILED_PRECONDITION`, REST 409.
    Conflict,
    /// gRPC `NOT_FOUND`, REST 404.
    NotFound,
    /// gRPC `UNAUTHENTICATED`, REST 401.
    Unauthenticated,
    /// gRPC `PERMISSION_DENIED`, REST 403.
    Denied,
    /// Anything else, with what the transport said.
    Other,
}

/// The kind of a gRPC refusal.
pub fn grpc_kind(c: Code) -> Kind {
    match c {
        Code::InvalidArgument => Kind::Invalid,
        Code::FailedPrecondition => Kind::Conflict,
        Code::NotFound => Kind::NotFound,
        Code::Unauthenticated => Kind::Unauthenticated,
        Code::PermissionDenied => Kind::Denied,
        _ => Kind::Other,
    }
}

/// The kind of a REST refusal.
pub fn rest_kind(s: StatusCode) -> Kind {
    match s {
        StatusCode::UNPROCESSABLE_ENTITY => Kind::Invalid,
        StatusCode::CONFLICT => Kind::Conflict,
        StatusCode::NOT_FOUND => Kind::NotFound,
        StatusCode::UNAUTHORIZED => Kind::Unauthenticated,
        StatusCode::FORBIDDEN => Kind::Denied,
        _ => Kind::Other,
    }
}

/// A refused call: its kind, the field it names first ("" when none) and its message.
#[derive(Debug, Clone)]
pub struct Refusal {
    pub kind: Kind,
    pub field: String,
    pub message: String,
}

/// What a session is created with (unset: the server's default).
#[derive(Debug, Clone, Default)]
pub struct Create {
    pub preset: Option<&'static str>,
    pub kind: Option<&'static str>,
    pub estimator: Option<&'static str>,
    pub ny: Option<u32>,
    pub ts: Option<f64>,
    pub reference: Option<Vec<f64>>,
    pub deadline_us: Option<f64>,
}

/// A session as either transport describes it.
#[derive(Debug, Clone)]
pub struct Info {
    pub id: String,
    /// Only in the answer to a create; empty elsewhere.
    pub secret: String,
    pub next_k: u64,
    pub kind: String,
    pub estimator: String,
    pub ny: u32,
    pub nu: u32,
    pub reference: Vec<f64>,
    pub deadline_us: Option<f64>,
    /// `None` before the first step.
    pub last_status: Option<String>,
    /// The effective controller settings, written out in full.
    pub controller: Value,
}

/// A step's answer.
#[derive(Debug, Clone)]
pub struct Stepped {
    pub k: u64,
    pub u: Vec<f64>,
    pub du: Vec<f64>,
    pub d_hat: Vec<f64>,
    pub body_torques: Vec<f64>,
    pub status: String,
    pub path: String,
    pub model_in_use: u64,
    pub model_weights: Vec<f64>,
    /// The whole reply as the transport sent it: two replies are the same reply when these are
    /// equal.
    pub whole: String,
}

/// A flown mission's outcome.
#[derive(Debug, Clone)]
pub struct Flown {
    pub termination: String,
    pub end_time: f64,
    pub max_alpha: f64,
    pub max_beta: f64,
    /// Samples of the returned trajectory.
    pub samples: usize,
}

/// The server's token and what the app sends.
#[derive(Debug, Clone, Default)]
pub struct Options {
    /// The server's bearer token.
    pub token: Option<String>,
}

/// The service behind one transport, and the secret of every session created through it.
pub struct App {
    pub transport: Transport,
    grpc: Option<GrpcApp>,
    rest: Option<Router>,
    token: Option<String>,
    secrets: HashMap<String, String>,
}

/// A small service: two sweep threads, so that many tests in parallel do not oversubscribe
/// (also the service behind `rest.rs`'s router).
pub fn service() -> Service {
    Service::new(Limits::default(), WorkLimits { sweep_threads: 2, ..WorkLimits::default() })
}

/// The one way these scenarios start a server: the service behind `transport`, with the
/// options' token, every call of the app sending it (an operator's client).
pub async fn spawn_app(transport: Transport, opts: Options) -> App {
    let (grpc, rest) = match transport {
        Transport::Grpc => {
            let o = GrpcOptions { auth_token: opts.token.clone(), ..GrpcOptions::default() };
            (Some(grpc_app_on(service(), o).await), None)
        }
        Transport::Rest => {
            let o = RestOptions { auth_token: opts.token.clone(), ..RestOptions::default() };
            (None, Some(router(service(), o)))
        }
    };
    App { transport, grpc, rest, token: opts.token, secrets: HashMap::new() }
}

fn from_status(s: Status) -> Refusal {
    let kind = grpc_kind(s.code());
    let field = s.get_details_bad_request().and_then(|b| b.field_violations.first().map(|v| v.field.clone()));
    let field = field.or_else(|| s.get_details_resource_info().map(|_| "id".to_string()));
    Refusal { kind, field: field.unwrap_or_default(), message: format!("{}: {}", s.code(), s.message()) }
}

/// A REST reply, its body parsed (`Null` when it is not JSON).
struct Reply {
    status: StatusCode,
    body: Value,
    text: String,
}

impl Reply {
    /// The reply when its status is `ok`, else the problem document as a refusal.
    fn expect(self, ok: StatusCode) -> Result<Value, Refusal> {
        if self.status == ok {
            return Ok(self.body);
        }
        let kind = rest_kind(self.status);
        let field = self.body["errors"][0]["field"].as_str().unwrap_or_default().to_string();
        Err(Refusal { kind, field, message: format!("{}: {}", self.status, self.text) })
    }
}

fn floats(v: &Value) -> Vec<f64> {
    v.as_array().map(|a| a.iter().map(|x| x.as_f64().expect("a number")).collect()).unwrap_or_default()
}

fn info_of_json(b: &Value) -> Info {
    Info {
        id: b["id"].as_str().unwrap().to_string(),
        secret: b["secret"].as_str().unwrap_or_default().to_string(),
        next_k: b["next_k"].as_u64().unwrap(),
        kind: b["kind"].as_str().unwrap().to_string(),
        estimator: b["estimator"].as_str().unwrap().to_string(),
        ny: b["ny"].as_u64().unwrap() as u32,
        nu: b["nu"].as_u64().unwrap() as u32,
        reference: floats(&b["reference"]),
        deadline_us: b["deadline_us"].as_f64(),
        last_status: b["last_status"].as_str().map(str::to_string),
        controller: b["controller"].clone(),
    }
}

fn info_of_pb(i: pb::SessionInfo) -> Info {
    Info {
        controller: serde_json::from_str(&i.controller_json).expect("controller_json is JSON"),
        last_status: (!i.last_status.is_empty()).then_some(i.last_status),
        id: i.id,
        secret: i.secret,
        next_k: i.next_k,
        kind: i.kind,
        estimator: i.estimator,
        ny: i.ny,
        nu: i.nu,
        reference: i.reference,
        deadline_us: i.deadline_us,
    }
}

impl App {
    fn grpc(&mut self) -> &mut GrpcApp {
        self.grpc.as_mut().expect("a gRPC app")
    }

    /// One REST request, with the token and, on a session this app created, its secret.
    async fn rest(&self, method: Method, uri: &str, body: Option<Value>, auth: Option<&str>) -> Reply {
        let mut req = Request::builder().method(method).uri(uri);
        let id = uri.strip_prefix("/v1/sessions/").map(|r| r.split(['/', '?']).next().unwrap_or(r));
        if let Some(secret) = id.and_then(|id| self.secrets.get(id)) {
            req = req.header("x-session-secret", secret);
        }
        let token = self.token.as_ref().map(|t| format!("Bearer {t}"));
        if let Some(a) = auth.map(str::to_string).or(token) {
            req = req.header(header::AUTHORIZATION, a);
        }
        let req = match body {
            Some(v) => req.header(header::CONTENT_TYPE, "application/json").body(Body::from(v.to_string())),
            None => req.body(Body::empty()),
        };
        let router = self.rest.clone().expect("a REST app");
        let r = router.oneshot(req.unwrap()).await.unwrap();
        let status = r.status();
        let bytes = to_bytes(r.into_body(), usize::MAX).await.unwrap();
        let text = String::from_utf8_lossy(&bytes).to_string();
        Reply { status, body: serde_json::from_slice(&bytes).unwrap_or(Value::Null), text }
    }

    /// Creates a session; the app keeps its secret for its later calls.
    pub async fn create(&mut self, c: Create) -> Result<Info, Refusal> {
        let info = match self.transport {
            Transport::Grpc => {
                let controller = pb::ControllerConfig {
                    preset: c.preset.map(Into::into),
                    kind: c.kind.map(Into::into),
                    estimator: c.estimator.map(Into::into),
                    ny: c.ny,
                    ts: c.ts,
                    ..Default::default()
                };
                let req = pb::CreateSessionRequest {
                    controller: Some(controller),
                    reference: c.reference.unwrap_or_default(),
                    deadline_us: c.deadline_us,
                };
                let app = self.grpc();
                let req = app.authorized(req);
                info_of_pb(app.client.create_session(req).await.map_err(from_status)?.into_inner())
            }
            Transport::Rest => {
                let mut controller = serde_json::Map::new();
                for (k, v) in [("preset", c.preset), ("kind", c.kind), ("estimator", c.estimator)] {
                    if let Some(v) = v {
                        controller.insert(k.into(), json!(v));
                    }
                }
                if let Some(ny) = c.ny {
                    controller.insert("ny".into(), json!(ny));
                }
                if let Some(ts) = c.ts {
                    controller.insert("ts".into(), json!(ts));
                }
                let mut body = json!({"controller": controller});
                if let Some(r) = c.reference {
                    body["reference"] = json!(r);
                }
                if let Some(d) = c.deadline_us {
                    body["deadline_us"] = json!(d);
                }
                let r = self.rest(Method::POST, "/v1/sessions", Some(body), None).await;
                info_of_json(&r.expect(StatusCode::CREATED)?)
            }
        };
        self.secrets.insert(info.id.clone(), info.secret.clone());
        if let Some(g) = self.grpc.as_mut() {
            g.secrets.insert(info.id.clone(), info.secret.clone());
        }
        Ok(info)
    }

    /// Creates a session with the server's defaults and returns its id.
    pub async fn session(&mut self) -> String {
        self.create(Create::default()).await.expect("a default session").id
    }

    /// Step `k` of session `id` with these measured outputs and, optionally, a setpoint.
    pub async fn step(&mut self, id: &str, k: u64, outputs: &[f64], setpoint: Option<&[f64]>) -> Result<Stepped, Refusal> {
        self.step_bounded(id, k, outputs, setpoint, None).await
    }

    /// [`step`](Self::step) with a bound override for the step's horizon, written as REST's
    /// `bounds` (`null` entries become the proto's NaN).
    pub async fn step_bounded(
        &mut self,
        id: &str,
        k: u64,
        outputs: &[f64],
        setpoint: Option<&[f64]>,
        bounds: Option<&Value>,
    ) -> Result<Stepped, Refusal> {
        match self.transport {
            Transport::Grpc => {
                let reference = setpoint.map(|s| pb::Reference {
                    kind: Some(pb::reference::Kind::Setpoint(pb::Setpoint { values: s.to_vec() })),
                });
                let side = |v: &Value| v.as_array().map_or_else(Vec::new, |a| a.iter().map(|x| x.as_f64().unwrap_or(f64::NAN)).collect());
                let rows = |b: &Value, kind: &str| {
                    b[kind].as_array().map_or_else(Vec::new, |rows| {
                        rows.iter().map(|r| pb::BoundValues { lower: side(&r["lower"]), upper: side(&r["upper"]) }).collect()
                    })
                };
                let bounds = bounds.map(|b| pb::StepBounds { outputs: rows(b, "outputs"), states: rows(b, "states"), inputs: rows(b, "inputs") });
                let req = pb::StepRequest { session_id: id.into(), k, outputs: outputs.to_vec(), reference, bounds, ..Default::default() };
                let r = self.grpc().step(req).await.map_err(from_status)?.into_inner();
                Ok(Stepped {
                    whole: format!("{r:?}"),
                    k: r.k,
                    u: r.u,
                    du: r.du,
                    d_hat: r.d_hat,
                    body_torques: r.body_torques,
                    status: r.status,
                    path: r.path,
                    model_in_use: u64::from(r.model_in_use),
                    model_weights: r.model_weights,
                })
            }
            Transport::Rest => {
                let mut body = json!({"k": k, "outputs": outputs});
                if let Some(s) = setpoint {
                    body["reference"] = json!({"setpoint": s});
                }
                if let Some(b) = bounds {
                    body["bounds"] = b.clone();
                }
                let r = self.rest(Method::POST, &format!("/v1/sessions/{id}/step"), Some(body), None).await;
                let whole = r.text.clone();
                let b = r.expect(StatusCode::OK)?;
                Ok(Stepped {
                    k: b["k"].as_u64().unwrap(),
                    u: floats(&b["u"]),
                    du: floats(&b["du"]),
                    d_hat: floats(&b["d_hat"]),
                    body_torques: floats(&b["body_torques"]),
                    status: b["status"].as_str().unwrap().to_string(),
                    path: b["path"].as_str().unwrap().to_string(),
                    model_in_use: b["model_in_use"].as_u64().unwrap(),
                    model_weights: floats(&b["model_weights"]),
                    whole,
                })
            }
        }
    }

    pub async fn get(&mut self, id: &str) -> Result<Info, Refusal> {
        match self.transport {
            Transport::Grpc => Ok(info_of_pb(self.grpc().get_session(id).await.map_err(from_status)?.into_inner())),
            Transport::Rest => {
                Ok(info_of_json(&self.rest(Method::GET, &format!("/v1/sessions/{id}"), None, None).await.expect(StatusCode::OK)?))
            }
        }
    }

    pub async fn reset(&mut self, id: &str) -> Result<Info, Refusal> {
        match self.transport {
            Transport::Grpc => Ok(info_of_pb(self.grpc().reset_session(id).await.map_err(from_status)?.into_inner())),
            Transport::Rest => {
                let r = self.rest(Method::POST, &format!("/v1/sessions/{id}/reset"), Some(json!({})), None).await;
                Ok(info_of_json(&r.expect(StatusCode::OK)?))
            }
        }
    }

    pub async fn delete(&mut self, id: &str) -> Result<(), Refusal> {
        match self.transport {
            Transport::Grpc => self.grpc().delete_session(id).await.map(drop).map_err(from_status),
            Transport::Rest => {
                self.rest(Method::DELETE, &format!("/v1/sessions/{id}"), None, None).await.expect(StatusCode::NO_CONTENT).map(drop)
            }
        }
    }

    /// Lists the sessions (an operator's call), sending `authorization` as given (`None`: the
    /// app's token, if any).
    pub async fn list(&mut self, authorization: Option<&str>) -> Result<Vec<Info>, Refusal> {
        match self.transport {
            Transport::Grpc => {
                let app = self.grpc();
                let mut req = app.authorized(pb::ListSessionsRequest {});
                if let Some(a) = authorization {
                    req.metadata_mut().insert("authorization", a.parse().unwrap());
                }
                let r = app.client.list_sessions(req).await.map_err(from_status)?.into_inner();
                Ok(r.sessions.into_iter().map(info_of_pb).collect())
            }
            Transport::Rest => {
                let r = self.rest(Method::GET, "/v1/sessions", None, authorization).await.expect(StatusCode::OK)?;
                Ok(r["sessions"].as_array().unwrap().iter().map(info_of_json).collect())
            }
        }
    }

    /// Flies the mission JSON `mission`, with its trajectory.
    pub async fn mission(&mut self, mission: Value) -> Result<Flown, Refusal> {
        match self.transport {
            Transport::Grpc => {
                let req = pb::RunMissionRequest { mission_json: mission.to_string(), include_trajectory: true };
                let app = self.grpc();
                let req = app.authorized(req);
                let r = app.client.run_mission(req).await.map_err(from_status)?.into_inner();
                let m = r.metrics.expect("metrics");
                Ok(Flown {
                    termination: r.termination,
                    end_time: r.end_time,
                    max_alpha: m.max_alpha,
                    max_beta: m.max_beta,
                    samples: r.t.len(),
                })
            }
            Transport::Rest => {
                let b = self.rest(Method::POST, "/v1/missions", Some(mission), None).await.expect(StatusCode::OK)?;
                Ok(Flown {
                    termination: b["termination"]["kind"].as_str().unwrap().to_string(),
                    end_time: b["end_time"].as_f64().unwrap(),
                    max_alpha: b["metrics"]["max_swing"]["alpha"].as_f64().unwrap(),
                    max_beta: b["metrics"]["max_swing"]["beta"].as_f64().unwrap(),
                    samples: b["trajectory"]["t"].as_array().unwrap().len(),
                })
            }
        }
    }
}

impl App {
    /// Runs the sweep file `sweep` (REST's POST /v1/sweeps body, gRPC's `sweep_json`) to its
    /// end: each mission's index and termination, in index order.
    pub async fn sweep(&mut self, sweep: Value) -> Result<Vec<(u64, String)>, Refusal> {
        match self.transport {
            Transport::Grpc => {
                let req = pb::RunSweepRequest { sweep_json: sweep.to_string(), ..Default::default() };
                let app = self.grpc();
                let req = app.authorized(req);
                let mut events = app.client.run_sweep(req).await.map_err(from_status)?.into_inner();
                let mut items = Vec::new();
                while let Some(e) = events.message().await.map_err(from_status)? {
                    if let Some(pb::sweep_event::Event::Item(i)) = e.event {
                        items.push((i.index, i.result.map(|r| r.termination).unwrap_or_default()));
                    }
                }
                Ok(items)
            }
            Transport::Rest => {
                let started = self.rest(Method::POST, "/v1/sweeps", Some(sweep), None).await.expect(StatusCode::ACCEPTED)?;
                let uri = format!("/v1/sweeps/{}", started["id"].as_str().unwrap());
                let deadline = std::time::Instant::now() + std::time::Duration::from_secs(120);
                loop {
                    let r = self.rest(Method::GET, &uri, None, None).await.expect(StatusCode::OK)?;
                    if r["state"] != "running" {
                        let items = r["results"].as_array().unwrap().iter();
                        return Ok(items
                            .map(|i| (i["index"].as_u64().unwrap(), i["termination"]["kind"].as_str().unwrap_or("").to_string()))
                            .collect());
                    }
                    assert!(std::time::Instant::now() < deadline, "the sweep is still running: {r}");
                    tokio::time::sleep(std::time::Duration::from_millis(50)).await;
                }
            }
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Fixtures
// ---------------------------------------------------------------------------------------------

/// A deterministic measured-output sequence: the vehicle drifting towards the setpoint with a
/// little swing.
fn outputs_at(k: u64) -> Vec<f64> {
    let t = k as f64 * 0.1;
    vec![0.1 * t, 0.2 * t, 0.3 * t, 0.0, 0.01 * t.sin(), -0.01 * t.sin(), 0.02 * t.cos() - 0.02, 0.01 * t.sin()]
}

#[track_caller]
fn assert_refused<T: std::fmt::Debug>(r: Result<T, Refusal>, kind: Kind, field: &str) -> Refusal {
    let e = r.expect_err("the call should be refused");
    assert_eq!((e.kind, e.field.as_str()), (kind, field), "{e:?}");
    assert!(!e.message.is_empty());
    e
}

/// Runs each scenario `name(Transport)` as two tests, `name::grpc` and `name::rest`.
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
    an_empty_create_gives_a_32_hex_id_and_the_default_controller,
    sessions_live_through_get_list_reset_and_delete,
    steps_answer_every_field_and_advance_k,
    retrying_an_answered_k_returns_the_identical_reply_without_advancing,
    skipped_and_stale_indices_are_conflicts_naming_k,
    unknown_session_ids_are_not_found,
    a_token_guards_the_operator_calls_with_the_bearer_scheme_in_any_case,
    the_paper_mission_completes_within_the_swing_bounds,
    an_invalid_mission_names_the_json_path,
    a_sweep_file_flies_every_grid_point_and_run_in_order,
    an_invalid_sweep_file_names_the_field_before_anything_flies,
    a_nonlinear_session_runs_at_100_hz_and_steps_through_its_law,
    a_step_may_move_the_bounds_over_its_horizon_and_bad_bounds_are_named,
);

// ---------------------------------------------------------------------------------------------
// Scenarios
// ---------------------------------------------------------------------------------------------

async fn an_empty_create_gives_a_32_hex_id_and_the_default_controller(t: Transport) {
    let mut app = spawn_app(t, Options::default()).await;
    let info = app.create(Create::default()).await.unwrap();
    assert_eq!(info.id.len(), 32);
    assert!(info.id.chars().all(|c| c.is_ascii_hexdigit() && !c.is_ascii_uppercase()), "{}", info.id);
    assert_eq!(info.secret.len(), 64, "the secret comes with the create, and only there");
    assert_eq!(info.next_k, 0);
    assert_eq!((info.kind.as_str(), info.estimator.as_str()), ("mpc", "kalman"));
    assert_eq!((info.ny, info.nu), (15, 3));
    assert_eq!(info.reference, vec![1.0, 2.0, 3.0, 0.0, 0.0, 0.0, 0.0, 0.0]);
    assert_eq!((info.deadline_us, info.last_status), (None, None));
    // Written out in full: the model parameters too.
    assert_eq!(info.controller["ny"], 15);
    assert_eq!(info.controller["params"]["payload_mass"], 0.03, "{}", info.controller);
    assert_eq!(app.get(&info.id).await.unwrap().secret, "", "a described session carries no secret");
}

async fn sessions_live_through_get_list_reset_and_delete(t: Transport) {
    // With a token: listing is an operator's call.
    let mut app = spawn_app(t, Options { token: Some("operator".into()) }).await;
    let a = app.session().await;
    let b = app
        .create(Create {
            preset: Some("paper"),
            ny: Some(12),
            reference: Some(vec![0.5, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0]),
            deadline_us: Some(50_000.0),
            ..Create::default()
        })
        .await
        .unwrap();
    assert_eq!((b.ny, b.estimator.as_str()), (12, "independent-model"), "the paper preset's estimator");
    let got = app.get(&b.id).await.unwrap();
    assert_eq!((got.deadline_us, got.reference[0]), (Some(50_000.0), 0.5));
    let lqr = app.create(Create { kind: Some("lqr"), ..Create::default() }).await.unwrap();
    assert_eq!(lqr.kind, "lqr");

    let all = app.list(None).await.unwrap();
    assert!(all.iter().all(|s| s.secret.is_empty()), "a list carries no secrets");
    let listed: Vec<String> = all.into_iter().map(|s| s.id).collect();
    let mut expected = vec![a.clone(), b.id.clone(), lqr.id.clone()];
    expected.sort();
    assert_eq!(listed, expected, "every session, ordered by id");

    app.step(&a, 0, &outputs_at(0), None).await.unwrap();
    app.step(&a, 1, &outputs_at(1), None).await.unwrap();
    let got = app.get(&a).await.unwrap();
    assert_eq!(got.next_k, 2);
    assert!(got.last_status.is_some());

    let reset = app.reset(&a).await.unwrap();
    assert_eq!((reset.next_k, reset.last_status), (0, None));
    app.step(&a, 0, &outputs_at(0), None).await.unwrap();

    app.delete(&a).await.unwrap();
    assert_refused(app.get(&a).await, Kind::NotFound, "id");
    assert_refused(app.delete(&a).await, Kind::NotFound, "id");
    assert_eq!(app.list(None).await.unwrap().len(), 2);
}

async fn steps_answer_every_field_and_advance_k(t: Transport) {
    let mut app = spawn_app(t, Options::default()).await;
    let id = app.session().await;
    for k in 0..20 {
        let r = app.step(&id, k, &outputs_at(k), None).await.unwrap();
        assert_eq!(r.k, k);
        assert_eq!((r.u.len(), r.du.len(), r.d_hat.len(), r.body_torques.len()), (4, 4, 8, 3));
        assert!(r.u.iter().chain(&r.du).chain(&r.d_hat).chain(&r.body_torques).all(|v| v.is_finite()), "{r:?}");
        assert!(["optimal", "softened", "saturated"].contains(&r.status.as_str()), "{}", r.status);
        assert!(["closed-form", "active-set", "clarabel"].contains(&r.path.as_str()), "{}", r.path);
        // Thrust within the default bounds 0 ..= 2(M + m)g = 2 · 0.43 · 9.8.
        assert!((0.0..=2.0 * 0.43 * 9.8 + 1e-9).contains(&r.u[0]), "{:?}", r.u);
        // The default filter's cable bank: three models' weights, and one of their designs.
        assert!(r.model_in_use < 3 && r.model_weights.len() == 3, "{r:?}");
        assert!((r.model_weights.iter().sum::<f64>() - 1.0).abs() < 1e-9, "{r:?}");
    }
    assert_eq!(app.get(&id).await.unwrap().next_k, 20);
    // A step with its own setpoint is answered too.
    let r = app.step(&id, 20, &outputs_at(20), Some(&[1.0, 1.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0])).await.unwrap();
    assert_eq!(r.k, 20);
}

async fn retrying_an_answered_k_returns_the_identical_reply_without_advancing(t: Transport) {
    let mut app = spawn_app(t, Options::default()).await;
    let id = app.session().await;
    app.step(&id, 0, &outputs_at(0), None).await.unwrap();
    let first = app.step(&id, 1, &outputs_at(1), None).await.unwrap();
    // A retry carries the same index; even different data gets the cached answer.
    let again = app.step(&id, 1, &[9.0; 8], None).await.unwrap();
    assert_eq!(again.whole, first.whole, "a retry is answered from the cache, not stepped again");
    assert_eq!(app.get(&id).await.unwrap().next_k, 2);
    app.step(&id, 2, &outputs_at(2), None).await.unwrap();
}

async fn skipped_and_stale_indices_are_conflicts_naming_k(t: Transport) {
    let mut app = spawn_app(t, Options::default()).await;
    let id = app.session().await;
    let skipped = assert_refused(app.step(&id, 1, &outputs_at(1), None).await, Kind::Conflict, "k");
    assert!(skipped.message.contains("expected the next step index 0"), "{}", skipped.message);
    let mut answered = Vec::new();
    for k in 0..4 {
        answered.push(app.step(&id, k, &outputs_at(k), None).await.unwrap());
    }
    // An earlier answered index is in the retry window: that step's reply again.
    assert_eq!(app.step(&id, 1, &outputs_at(1), None).await.unwrap().whole, answered[1].whole);
    let ahead = assert_refused(app.step(&id, 9, &outputs_at(9), None).await, Kind::Conflict, "k");
    assert!(ahead.message.contains("or 0..=3 to retry"), "{}", ahead.message);
    // Refusals changed nothing.
    assert_eq!(app.get(&id).await.unwrap().next_k, 4);
    app.step(&id, 4, &outputs_at(4), None).await.unwrap();
}

async fn unknown_session_ids_are_not_found(t: Transport) {
    let mut app = spawn_app(t, Options::default()).await;
    let unknown = "0123456789abcdef0123456789abcdef";
    assert_refused(app.step(unknown, 0, &outputs_at(0), None).await, Kind::NotFound, "id");
    assert_refused(app.get(unknown).await, Kind::NotFound, "id");
    assert_refused(app.reset(unknown).await, Kind::NotFound, "id");
    assert_refused(app.delete(unknown).await, Kind::NotFound, "id");
}

async fn a_token_guards_the_operator_calls_with_the_bearer_scheme_in_any_case(t: Transport) {
    let mut app = spawn_app(t, Options { token: Some("s3cret".into()) }).await;
    app.session().await;
    for (authorization, ok) in [
        ("Bearer s3cret", true),
        ("bearer s3cret", true),
        ("BEARER  s3cret", true),
        ("Bearer wrong", false),
        ("Bearer s3cre", false),
        ("Basic s3cret", false),
        ("s3cret", false),
    ] {
        let got = app.list(Some(authorization)).await;
        match ok {
            true => assert_eq!(got.expect(authorization).len(), 1),
            false => {
                assert_refused(got, Kind::Unauthenticated, if t == Transport::Rest { "authorization" } else { "" });
            }
        }
    }
}

async fn the_paper_mission_completes_within_the_swing_bounds(t: Transport) {
    let mut app = spawn_app(t, Options::default()).await;
    for mission in [json!({}), json!({"controller": {}})] {
        let r = app.mission(mission).await.unwrap();
        assert_eq!(r.termination, "completed");
        assert!((r.end_time - 10.0).abs() < 1e-9, "{}", r.end_time);
        assert!(r.max_alpha <= 0.1047 * 1.1, "max |alpha| {}", r.max_alpha);
        assert!(r.max_beta <= 0.1745 * 1.1, "max |beta| {}", r.max_beta);
        assert!(r.samples > 50, "{} samples", r.samples);
    }
}

async fn an_invalid_mission_names_the_json_path(t: Transport) {
    let mut app = spawn_app(t, Options::default()).await;
    for (mission, field) in [
        (json!({"controller": {"ny": 0}}), "controller.ny"),
        (json!({"plant": {"gravity": -1}}), "plant.gravity"),
        (json!({"plant": {"payload_mass": -1}}), "plant.payload_mass"),
        (json!({"duration": "long"}), "duration"),
        (json!({"duration": 1e9}), "duration"),
        (json!({"initial_state": [0, 0]}), "initial_state"),
        (json!({"reference": {"waypoints": [{"t": 0}]}}), "reference.waypoints[0].y"),
        (json!({"colour": "red"}), "colour"),
    ] {
        assert_refused(app.mission(mission).await, Kind::Invalid, field);
    }
}

async fn a_sweep_file_flies_every_grid_point_and_run_in_order(t: Transport) {
    let mut app = spawn_app(t, Options::default()).await;
    let sweep = json!({"base": {"duration": 0.5}, "grid": {"plant.payload_mass": [0.02, 0.04]}, "repeat": 2});
    let items = app.sweep(sweep).await.unwrap();
    let expected: Vec<(u64, String)> = (0..4).map(|i| (i, "completed".to_string())).collect();
    assert_eq!(items, expected, "two points, two runs each, in index order");
}

async fn an_invalid_sweep_file_names_the_field_before_anything_flies(t: Transport) {
    let mut app = spawn_app(t, Options::default()).await;
    for (sweep, field) in [
        (json!({"base": {}, "grid": {"plant.payload_mass": [0.02, -1]}}), "grid.plant.payload_mass[1]"),
        (json!({"missions": [{}, {"duration": -1}]}), "missions[1].duration"),
        (json!({"base": {}, "grid": {"plant.payload_mass": [0.02]}, "repeat": 0}), "repeat"),
    ] {
        assert_refused(app.sweep(sweep).await, Kind::Invalid, field);
    }
}

async fn a_nonlinear_session_runs_at_100_hz_and_steps_through_its_law(t: Transport) {
    let mut app = spawn_app(t, Options::default()).await;
    let info = app.create(Create { kind: Some("nonlinear"), ..Create::default() }).await.unwrap();
    assert_eq!(info.kind, "nonlinear");
    assert_eq!(info.controller["ts"], 0.01, "the law's own rate when no ts is given: {}", info.controller);
    for k in 0..3 {
        let s = app.step(&info.id, k, &outputs_at(k), None).await.unwrap();
        assert_eq!(s.path, "nonlinear");
        // Below and behind the reference (1, 2, 3): more thrust than hover.
        assert!(s.u[0] > 0.43 * 9.8, "u = {:?}", s.u);
    }
    // A ts the continuous-time law cannot be held over is refused, naming it.
    let e = assert_refused(
        app.create(Create { kind: Some("nonlinear"), ts: Some(0.1), ..Create::default() }).await,
        Kind::Invalid,
        "controller.ts",
    );
    assert!(e.message.contains("nonlinear law"), "{e:?}");
}

async fn a_step_may_move_the_bounds_over_its_horizon_and_bad_bounds_are_named(t: Transport) {
    let mut app = spawn_app(t, Options::default()).await;
    let (a, b) = (app.session().await, app.session().await);
    // Thrust capped at 4.5 N over the control horizon (the default cap is 2 (M+m) g = 8.4 N):
    // the first step from hover towards (1, 2, 3) asks for more when it may.
    let capped = json!({"inputs": [{"upper": [4.5, null, null, null]}]});
    let free = app.step(&a, 0, &[0.0; 8], None).await.unwrap();
    let held = app.step_bounded(&b, 0, &[0.0; 8], None, Some(&capped)).await.unwrap();
    assert!(free.u[0] > 4.6, "unbounded first thrust {:?}", free.u);
    assert!(held.u[0] <= 4.5 + 1e-9, "capped first thrust {:?}", held.u);
    // Bad bounds are refused naming the field, and change nothing.
    for (bounds, field) in [
        (json!({"outputs": [{"lower": [0.0, 0.0]}]}), "bounds.outputs[0].lower"),
        (json!({"outputs": [{}, {"upper": [null, null, null, 0.1, null, null, null, null]}]}), "bounds.outputs[1].upper[3]"),
        (json!({"inputs": [{"lower": [5.0, null, null, null], "upper": [4.0, null, null, null]}]}), "bounds.inputs[0].upper[0]"),
        (json!({"states": [{"upper": [2e6, null, null, null, null, null, null, null, null, null, null, null, null, null, null, null]}]}), "bounds.states[0].upper[0]"),
    ] {
        let e = assert_refused(app.step_bounded(&b, 1, &[0.0; 8], None, Some(&bounds)).await, Kind::Invalid, field);
        assert!(!e.message.is_empty());
    }
    assert_eq!(app.get(&b).await.unwrap().next_k, 1, "refused steps change nothing");
    app.step_bounded(&b, 1, &[0.0; 8], None, Some(&capped)).await.unwrap();
}
