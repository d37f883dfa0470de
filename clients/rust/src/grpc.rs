//! The gRPC client: the service's calls in the crate's types over tonic (plaintext or TLS), a bearer token and session secrets as metadata, TCP_NODELAY on, and the lock-step `StepStream`.

use std::collections::BTreeMap;
use std::time::Duration;

use serde_json::Value;
use tokio::sync::mpsc;
use tokio_stream::wrappers::ReceiverStream;
use tonic::metadata::{Ascii, MetadataValue};
use tonic::service::interceptor::InterceptedService;
use tonic::service::Interceptor;
use tonic::transport::{Channel, ClientTlsConfig, Endpoint};
use tonic::Code;

use crate::error::{chain, code_of_name};
use crate::num::fixed;
use crate::proto as pb;
use crate::tls::{handshake_error, tls_cause, TlsConfig};
use crate::types::{
    Coefficients, ControllerConfig, ControllerKind, Estimator, Health, KalmanPrediction, MissionResult, NewSession, Preset, Reference,
    SessionConfig, SessionInfo, SessionKey, Solver, Status, StepBounds, StepReply, StepRequest, SweepProgress,
};
use crate::{Error, Result};

/// Largest message either side may send (a sweep's results with trajectories are large; the
/// server's own request limit is 4 MiB by default).
const MAX_MESSAGE_BYTES: usize = 64 * 1024 * 1024;

/// The fully qualified name of the controller service, as health checks know it.
const SERVICE_NAME: &str = "payload_mpc.v1.Controller";

/// Metadata key of the session secret on every call on a session.
const SECRET_METADATA: &str = "x-session-secret";

/// Metadata key of the session id, for proxies that route by session.
const SESSION_ID_METADATA: &str = "x-session-id";

/// `message` as a call on the session `key` opens: its secret as `x-session-secret` (marked
/// sensitive, so tonic never logs it) and its id as `x-session-id`.
fn on_session<T>(key: &SessionKey, message: T) -> Result<tonic::Request<T>> {
    let mut request = tonic::Request::new(message);
    let mut secret: MetadataValue<Ascii> = key
        .secret()
        .parse()
        .map_err(|_| Error::invalid("secret", "expected the session's secret in visible ASCII, got other characters"))?;
    secret.set_sensitive(true);
    let id: MetadataValue<Ascii> = key
        .id()
        .parse()
        .map_err(|_| Error::invalid("session_id", "expected a session id in visible ASCII, got other characters"))?;
    request.metadata_mut().insert(SECRET_METADATA, secret);
    request.metadata_mut().insert(SESSION_ID_METADATA, id);
    Ok(request)
}

/// How long connecting (TCP, then the TLS handshake) may take.
const CONNECT_TIMEOUT: Duration = Duration::from_secs(10);

/// The endpoint of a URL, `scheme://` put in front of a bare `host:port`.
fn endpoint_of(mut url: String, scheme: &str) -> Result<(Endpoint, String)> {
    if !url.contains("://") {
        url = format!("{scheme}://{url}");
    }
    let ep = Endpoint::from_shared(url.clone()).map_err(|e| {
        Error::invalid("endpoint", format!("expected a URL like {scheme}://127.0.0.1:50051, got `{url}` ({e})"))
    })?;
    Ok((ep, url))
}

/// How long [`StepStream::step`] waits for a reply unless told otherwise.
pub const DEFAULT_STREAM_REPLY_TIMEOUT: Duration = Duration::from_secs(10);

/// The interceptor that adds `authorization: Bearer <token>` to every call, when a token is set.
#[derive(Clone, Default)]
pub struct BearerAuth(Option<MetadataValue<Ascii>>);

impl std::fmt::Debug for BearerAuth {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        // Never print the token itself.
        f.write_str(if self.0.is_some() { "BearerAuth(<set>)" } else { "BearerAuth(none)" })
    }
}

impl Interceptor for BearerAuth {
    fn call(&mut self, mut request: tonic::Request<()>) -> std::result::Result<tonic::Request<()>, tonic::Status> {
        if let Some(v) = &self.0 {
            request.metadata_mut().insert("authorization", v.clone());
        }
        Ok(request)
    }
}

/// The generated tonic client, with the token interceptor: for calls the typed API does not
/// make (see [`GrpcClient::raw`]).
pub type RawClient = pb::controller_client::ControllerClient<InterceptedService<Channel, BearerAuth>>;

/// A gRPC connection to the controller service. Cheap to clone (clones share one HTTP/2
/// connection); every method takes `&self`.
#[derive(Clone, Debug)]
pub struct GrpcClient {
    channel: Channel,
    auth: BearerAuth,
    endpoint: String,
}

impl GrpcClient {
    /// Connects to `endpoint` (`http://127.0.0.1:50051`; a bare `host:port` means `http://`),
    /// with TCP_NODELAY (Nagle's algorithm adds tens of ms to small replies) and a 10 s
    /// connect timeout. An `https://` endpoint connects over TLS trusting the system's roots
    /// ([`TlsConfig::new`]); to trust a CA of your own, use [`GrpcClient::connect_with_tls`].
    ///
    /// # Errors
    ///
    /// [`Error::Invalid`] (field `endpoint`) for a URL that is not one, [`Error::Tls`] when
    /// the TLS handshake fails, [`Error::Transport`] when the server cannot be reached.
    pub async fn connect(endpoint: impl Into<String>) -> Result<Self> {
        let (ep, url) = endpoint_of(endpoint.into(), "http")?;
        let tls = (ep.uri().scheme_str() == Some("https")).then(TlsConfig::new);
        Self::connect_endpoint(ep, url, tls.as_ref()).await
    }

    /// Connects to `endpoint` over TLS, trusting what `tls` says (`https://host:port`; a bare
    /// `host:port` means `https://`). The server's certificate must name the URL's host.
    ///
    /// # Errors
    ///
    /// As [`GrpcClient::connect`]; an `http://` endpoint is [`Error::Invalid`] (field
    /// `endpoint`) rather than a silent plaintext connection.
    pub async fn connect_with_tls(endpoint: impl Into<String>, tls: &TlsConfig) -> Result<Self> {
        let (ep, url) = endpoint_of(endpoint.into(), "https")?;
        if ep.uri().scheme_str() != Some("https") {
            return Err(Error::invalid("endpoint", format!("expected an https:// URL with TLS settings, got `{url}`")));
        }
        Self::connect_endpoint(ep, url, Some(tls)).await
    }

    async fn connect_endpoint(ep: Endpoint, url: String, tls: Option<&TlsConfig>) -> Result<Self> {
        let mut ep = ep.tcp_nodelay(true).connect_timeout(CONNECT_TIMEOUT);
        if let Some(tls) = tls {
            let trusted = tls.trusted()?;
            let config = ClientTlsConfig::new().trust_anchors(trusted.anchors).timeout(CONNECT_TIMEOUT);
            ep = ep.tls_config(config).map_err(|e| Error::Tls { message: format!("for {url}: {}", chain(&e)) })?;
        }
        let channel = ep.connect().await.map_err(|e| match tls_cause(&e) {
            Some(t) => handshake_error(&url, t),
            None => Error::transport(format!("cannot connect to {url}: {}", chain(&e))),
        })?;
        Ok(Self { channel, auth: BearerAuth::default(), endpoint: url })
    }

    /// The same connection, sending `authorization: Bearer <token>` on every call.
    ///
    /// # Errors
    ///
    /// [`Error::Invalid`] (field `token`) for a token that cannot be metadata (not visible ASCII).
    pub fn with_token(mut self, token: &str) -> Result<Self> {
        let mut value: MetadataValue<Ascii> = format!("Bearer {token}")
            .parse()
            .map_err(|_| Error::invalid("token", "expected visible ASCII characters, got others"))?;
        value.set_sensitive(true);
        self.auth = BearerAuth(Some(value));
        Ok(self)
    }

    /// The endpoint this client connected to.
    pub fn endpoint(&self) -> &str {
        &self.endpoint
    }

    /// The generated client on this connection, with the token, for calls the typed API does
    /// not make. Map its `tonic::Status` errors with `Error::from`.
    pub fn raw(&self) -> RawClient {
        pb::controller_client::ControllerClient::with_interceptor(self.channel.clone(), self.auth.clone())
            .max_decoding_message_size(MAX_MESSAGE_BYTES)
            .max_encoding_message_size(MAX_MESSAGE_BYTES)
    }

    /// Creates a session; `&SessionConfig::default()` is the paper's controller tracking (1, 2, 3).
    /// Answers its key (id and secret: the only time the server gives the secret) and its
    /// description.
    pub async fn create_session(&self, config: &SessionConfig) -> Result<NewSession> {
        config.controller.check()?;
        let reply = self.raw().create_session(create_request(config)).await?.into_inner();
        if reply.secret.is_empty() {
            return Err(Error::protocol("the session's secret in the CreateSession reply", "none"));
        }
        let key = SessionKey::new(reply.id.clone(), reply.secret.clone());
        Ok(NewSession { key, info: session_info(reply)? })
    }

    /// Describes one session.
    pub async fn get_session(&self, key: &SessionKey) -> Result<SessionInfo> {
        let reply = self.raw().get_session(on_session(key, session_ref(key))?).await?;
        session_info(reply.into_inner())
    }

    /// Every live session, ordered by id, without secrets: an operator's call, answered only
    /// by a server started with a token ([`Error::PermissionDenied`] otherwise).
    pub async fn list_sessions(&self) -> Result<Vec<SessionInfo>> {
        let reply = self.raw().list_sessions(pb::ListSessionsRequest {}).await?;
        reply.into_inner().sessions.into_iter().map(session_info).collect()
    }

    /// Back to step 0: fresh estimator, hover as the previous input.
    pub async fn reset_session(&self, key: &SessionKey) -> Result<SessionInfo> {
        let reply = self.raw().reset_session(on_session(key, session_ref(key))?).await?;
        session_info(reply.into_inner())
    }

    /// Deletes a session.
    pub async fn delete_session(&self, key: &SessionKey) -> Result<()> {
        self.raw().delete_session(on_session(key, session_ref(key))?).await?;
        Ok(())
    }

    /// One controller step (unary). For a high-rate loop, [`GrpcClient::step_stream`] saves
    /// the per-call overhead.
    pub async fn step(&self, request: &StepRequest) -> Result<StepReply> {
        let reply = self.raw().step(on_session(&request.session, step_request(request)?)?).await?;
        step_reply(reply.into_inner())
    }

    /// Opens a `StepStream` for the session `key` opens: one request, then its reply, in lock
    /// step. The server binds the stream to that session; a request for another one is
    /// refused ([`Error::Invalid`] on `session_id`) and the stream stays usable.
    pub async fn step_stream(&self, key: &SessionKey) -> Result<StepStream> {
        // Capacity 1: the handle sends one request and waits for its reply before the next.
        let (tx, rx) = mpsc::channel(1);
        let replies = self.raw().step_stream(on_session(key, ReceiverStream::new(rx))?).await?.into_inner();
        Ok(StepStream { tx: Some(tx), replies, timeout: Some(DEFAULT_STREAM_REPLY_TIMEOUT), broken: None })
    }

    /// Flies one mission on the server's nonlinear plant. `mission` is the mission JSON
    /// (`{}` is the paper scenario); error fields are paths in it (`body` for the whole).
    pub async fn run_mission(&self, mission: &Value) -> Result<MissionResult> {
        let request = pb::RunMissionRequest { mission_json: mission.to_string(), include_trajectory: true };
        let reply = self.raw().run_mission(request).await.map_err(|s| Error::from(s).map_field(mission_field))?;
        MissionResult::from_json(reply.into_inner().result_json.as_bytes())
    }

    /// Flies many missions; `on_progress` hears where the sweep stands as it moves (first
    /// with `done = 0`, last with `done = total`). Answers one result per mission, in input
    /// order; a mission that could not fly is an [`Error::Invalid`] naming the field in its
    /// document (`mission` for the whole). A request refused as a whole names
    /// `missions[i].…`.
    pub async fn run_sweep(
        &self,
        missions: &[Value],
        mut on_progress: impl FnMut(SweepProgress) + Send,
    ) -> Result<Vec<Result<MissionResult>>> {
        let request = pb::RunSweepRequest {
            missions_json: missions.iter().map(Value::to_string).collect(),
            include_trajectories: true,
            ..Default::default()
        };
        let mut events =
            self.raw().run_sweep(request).await.map_err(Error::from)?.into_inner();
        let mut slots: Vec<Option<Result<MissionResult>>> = missions.iter().map(|_| None).collect();
        while let Some(event) = events.message().await.map_err(Error::from)? {
            match event.event {
                Some(pb::sweep_event::Event::Progress(p)) => {
                    on_progress(SweepProgress { done: p.done, total: p.total })
                }
                Some(pb::sweep_event::Event::Item(item)) => {
                    let i = usize::try_from(item.index).unwrap_or(usize::MAX);
                    let Some(slot) = slots.get_mut(i) else {
                        return Err(Error::protocol(
                            format!("a sweep item index below {}", missions.len()),
                            item.index.to_string(),
                        ));
                    };
                    *slot = Some(match item.result {
                        Some(r) => MissionResult::from_json(r.result_json.as_bytes()),
                        None => {
                            let fields: Vec<(String, String)> =
                                item.error.into_iter().map(|e| (e.field, e.description)).collect();
                            Err(Error::from_code(Code::InvalidArgument, "", &fields))
                        }
                    });
                }
                // An event kind from a newer server: nothing this client can use.
                None => {}
            }
        }
        slots
            .into_iter()
            .enumerate()
            .map(|(i, s)| {
                s.ok_or_else(|| Error::protocol(format!("a result for mission {i}"), "the end of the sweep stream"))
            })
            .collect()
    }

    /// Whether the controller service is serving (`grpc.health.v1`, open without a token).
    pub async fn health(&self) -> Result<Health> {
        use tonic_health::pb::health_check_response::ServingStatus;
        let mut health = tonic_health::pb::health_client::HealthClient::new(self.channel.clone());
        let reply = health.check(tonic_health::pb::HealthCheckRequest { service: SERVICE_NAME.into() }).await?;
        Ok(match reply.into_inner().status() {
            ServingStatus::Serving => Health::Serving,
            _ => Health::NotServing,
        })
    }
}

/// A bidirectional `StepStream` used in lock step: [`StepStream::step`] sends one request and
/// waits for its reply. It serves the one session it was opened for.
///
/// A step the server refuses (a wrong `k`, a bad field) comes back as `Err` and the stream
/// stays usable. A broken stream (the connection dropped, no reply within the timeout, the
/// server closed it after 30 s without a request) answers every later call with an error:
/// open a new one; the session's `k` is unaffected, and a step retried with the same `k`
/// is answered at most once.
#[derive(Debug)]
pub struct StepStream {
    tx: Option<mpsc::Sender<pb::StepRequest>>,
    replies: tonic::Streaming<pb::StepReply>,
    timeout: Option<Duration>,
    broken: Option<String>,
}

impl StepStream {
    /// How long [`StepStream::step`] waits for a reply (`None`: forever). Default
    /// [`DEFAULT_STREAM_REPLY_TIMEOUT`]. tonic's own timeouts do not bound a stream's messages.
    pub fn set_reply_timeout(&mut self, timeout: Option<Duration>) {
        self.timeout = timeout;
    }

    /// Whether the stream can still carry steps.
    pub fn is_usable(&self) -> bool {
        self.broken.is_none() && self.tx.is_some()
    }

    fn break_with(&mut self, why: String) {
        self.broken = Some(why);
        self.tx = None;
    }

    /// Sends one step and waits for its reply.
    pub async fn step(&mut self, request: &StepRequest) -> Result<StepReply> {
        if let Some(why) = &self.broken {
            return Err(Error::transport(format!("the step stream broke earlier ({why}); open a new one")));
        }
        let Some(tx) = &self.tx else {
            return Err(Error::transport("the step stream was closed; open a new one"));
        };
        if tx.send(step_request(request)?).await.is_err() {
            // The call is over; its status says why.
            let why = match self.replies.message().await {
                Err(status) => Error::from(status),
                Ok(_) => Error::protocol("the stream to accept a request", "a closed stream"),
            };
            self.break_with(why.to_string());
            return Err(why);
        }
        let next = self.replies.message();
        let got = match self.timeout {
            Some(t) => match tokio::time::timeout(t, next).await {
                Ok(got) => got,
                Err(_) => {
                    // A late reply would be read as the answer to the next request.
                    let why = format!("no StepReply within {t:?}");
                    self.break_with(why.clone());
                    return Err(Error::Unavailable { message: why, retry_after: None });
                }
            },
            None => next.await,
        };
        match got {
            Ok(Some(reply)) => {
                if reply.k != request.k {
                    let e = Error::protocol(
                        format!("the reply to step {}", request.k),
                        format!("a reply to step {}", reply.k),
                    );
                    self.break_with(e.to_string());
                    return Err(e);
                }
                step_reply(reply)
            }
            Ok(None) => {
                let e = Error::protocol("a StepReply", "the end of the stream");
                self.break_with(e.to_string());
                Err(e)
            }
            Err(status) => {
                let e = Error::from(status);
                self.break_with(e.to_string());
                Err(e)
            }
        }
    }

    /// Ends the stream: the server sees the end of the requests and closes its side.
    pub async fn close(mut self) -> Result<()> {
        self.tx = None;
        let drain = async {
            while self.replies.message().await?.is_some() {}
            Ok::<_, tonic::Status>(())
        };
        match tokio::time::timeout(Duration::from_secs(5), drain).await {
            Ok(r) => r.map_err(Error::from),
            Err(_) => {
                Err(Error::Unavailable { message: "the stream did not close within 5 s".into(), retry_after: None })
            }
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Field names: the server names fields as the REST API does (`duration`, `missions[2].…`,
// `reference.preview[1][7]`); only a mission document as a whole is its request field.
// ---------------------------------------------------------------------------------------------

/// `mission_json` (the document as a whole) → `body`, as REST names it.
fn mission_field(f: &str) -> String {
    if f == "mission_json" {
        "body".into()
    } else {
        f.to_string()
    }
}

// ---------------------------------------------------------------------------------------------
// Conversions between the crate's types and the protobuf messages
// ---------------------------------------------------------------------------------------------

fn name<T: Copy>(v: Option<T>, f: fn(T) -> &'static str) -> Option<String> {
    v.map(|v| f(v).to_string())
}

fn bounds(b: &Option<crate::types::Bounds>) -> Option<pb::Bounds> {
    b.as_ref().map(|b| pb::Bounds {
        lower: b.lower.clone().unwrap_or_default(),
        upper: b.upper.clone().unwrap_or_default(),
        soft: b.soft,
    })
}

fn controller(c: &ControllerConfig) -> pb::ControllerConfig {
    pb::ControllerConfig {
        preset: name(c.preset, Preset::as_str),
        kind: name(c.kind, ControllerKind::as_str),
        estimator: name(c.estimator, Estimator::as_str),
        solver: name(c.solver, Solver::as_str),
        ts: c.ts,
        ny: c.ny,
        nu: c.nu,
        q: c.q.map(Vec::from).unwrap_or_default(),
        r: c.r.map(Vec::from).unwrap_or_default(),
        params: c.params.as_ref().map(|p| pb::PhysicalParams {
            quad_mass: p.quad_mass,
            payload_mass: p.payload_mass,
            arm_length: p.arm_length,
            cable_length: p.cable_length,
            gravity: p.gravity,
            ix: p.ix,
            iy: p.iy,
            iz: p.iz,
            ip: p.ip,
        }),
        coefficients: name(c.coefficients, Coefficients::as_str),
        constraints: c.constraints.as_ref().map(|k| pb::Constraints {
            outputs: bounds(&k.outputs),
            states: bounds(&k.states),
            inputs: bounds(&k.inputs),
            rates: bounds(&k.rates),
        }),
        tightening: c.tightening.map(Vec::from).unwrap_or_default(),
        actuator_lag: c.actuator_lag.map(Vec::from).unwrap_or_default(),
        penalty: c.penalty.as_ref().map(|p| pb::SoftPenalty {
            linear: p.linear,
            quadratic: p.quadratic,
            scale: p.scale.map(Vec::from).unwrap_or_default(),
        }),
        scenario: c.scenario.as_ref().map(|s| pb::Scenario {
            cable_length: s.cable_length,
            payload_mass: s.payload_mass,
        }),
        kalman: c.kalman.as_ref().map(|k| pb::KalmanSettings {
            process: k.process,
            identity: k.identity,
            measurement: k.measurement,
            noise_std: k.noise_std.map(Vec::from).unwrap_or_default(),
            disturbance_states: k.disturbance_states,
            disturbance: k.disturbance,
            disturbance_scale: k.disturbance_scale.map(Vec::from).unwrap_or_default(),
            noise_reference: k.noise_reference.map(Vec::from).unwrap_or_default(),
            initial_disturbance: k.initial_disturbance.map(Vec::from).unwrap_or_default(),
            estimate_noise: k.estimate_noise,
            prediction: name(k.prediction, KalmanPrediction::as_str),
            cable_bank: k.cable_bank.clone().unwrap_or_default(),
        }),
        torque_adaptation: c.torque_adaptation.as_ref().map(|t| pb::TorqueAdaptation {
            enabled: t.enabled,
            prior: t.prior,
            forgetting: t.forgetting,
        }),
        max_iter: c.max_iter,
        saturate_baselines: c.saturate_baselines,
    }
}

fn create_request(c: &SessionConfig) -> pb::CreateSessionRequest {
    pb::CreateSessionRequest {
        controller: Some(controller(&c.controller)),
        reference: c.reference.map(Vec::from).unwrap_or_default(),
        deadline_us: c.deadline_us,
    }
}

fn session_ref(key: &SessionKey) -> pb::SessionRef {
    pb::SessionRef { session_id: key.id().to_string() }
}

fn session_info(s: pb::SessionInfo) -> Result<SessionInfo> {
    let controller = if s.controller_json.is_empty() {
        Value::Null
    } else {
        serde_json::from_str(&s.controller_json)
            .map_err(|e| Error::protocol("SessionInfo.controller_json to be JSON", e.to_string()))?
    };
    Ok(SessionInfo {
        kind: ControllerKind::from_wire("SessionInfo.kind", &s.kind)?,
        estimator: Estimator::from_wire("SessionInfo.estimator", &s.estimator)?,
        reference: fixed("SessionInfo.reference", &s.reference)?,
        last_status: match s.last_status.as_str() {
            "" => None,
            st => Some(Status::from_wire("SessionInfo.last_status", st)?),
        },
        id: s.id,
        next_k: s.next_k,
        idle_s: s.idle_s,
        ts: s.ts,
        ny: s.ny,
        nu: s.nu,
        deadline_us: s.deadline_us,
        controller,
    })
}

fn step_request(r: &StepRequest) -> Result<pb::StepRequest> {
    if let Some(b) = &r.bounds {
        b.check()?;
    }
    let reference = r.reference.as_ref().map(|r| pb::Reference {
        kind: Some(match r {
            Reference::Setpoint(s) => pb::reference::Kind::Setpoint(pb::Setpoint { values: s.to_vec() }),
            Reference::Preview(rows) => {
                pb::reference::Kind::Preview(pb::Preview { values: rows.iter().flatten().copied().collect() })
            }
        }),
    });
    Ok(pb::StepRequest {
        session_id: r.session.id().to_string(),
        k: r.k,
        outputs: r.outputs.to_vec(),
        state: r.state.map(Vec::from).unwrap_or_default(),
        reference,
        bounds: r.bounds.as_ref().map(step_bounds),
    })
}

/// Bound overrides on the wire: `None` (the session's bound) is NaN there.
fn step_bounds(b: &StepBounds) -> pb::StepBounds {
    let rows = |rows: &[crate::types::BoundValues]| {
        let side = |v: &[Option<f64>]| v.iter().map(|x| x.unwrap_or(f64::NAN)).collect();
        rows.iter().map(|r| pb::BoundValues { lower: side(&r.lower), upper: side(&r.upper) }).collect()
    };
    pb::StepBounds { outputs: rows(&b.outputs), states: rows(&b.states), inputs: rows(&b.inputs) }
}

fn step_reply(r: pb::StepReply) -> Result<StepReply> {
    if let Some(code) = &r.error_code {
        let fields: Vec<(String, String)> = r.error.into_iter().map(|e| (e.field, e.description)).collect();
        return Err(match code_of_name(code) {
            Some(c) => Error::from_code(c, "", &fields),
            None => Error::Server {
                code: code.clone(),
                message: fields.first().map(|(f, d)| format!("{f}: {d}")).unwrap_or_default(),
            },
        });
    }
    Ok(StepReply {
        k: r.k,
        u: fixed("StepReply.u", &r.u)?,
        body_torques: fixed("StepReply.body_torques", &r.body_torques)?,
        status: Status::from_wire("StepReply.status", &r.status)?,
        d_hat: fixed("StepReply.d_hat", &r.d_hat)?,
        path: r.path,
        iterations: r.iterations,
        solve_time_us: r.solve_time_us,
        active_constraints: r.active_constraints,
        slacks: r.slacks.into_iter().collect::<BTreeMap<_, _>>(),
        du: fixed("StepReply.du", &r.du)?,
        model_in_use: r.model_in_use,
        model_weights: r.model_weights,
        torque_gain: if r.torque_gain.is_empty() { [1.0; 3] } else { fixed("StepReply.torque_gain", &r.torque_gain)? },
        learnt_noise: if r.learnt_noise.is_empty() { [0.0; 3] } else { fixed("StepReply.learnt_noise", &r.learnt_noise)? },
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fields_follow_the_rest_names() {
        assert_eq!(mission_field("controller.ny"), "controller.ny");
        assert_eq!(mission_field("mission_json"), "body");
    }

    #[test]
    fn in_band_errors_are_errors() {
        let r = pb::StepReply {
            k: 3,
            error_code: Some("FAILED_PRECONDITION".into()),
            error: vec![pb::FieldError { field: "k".into(), description: "expected 2, got 3".into() }],
            ..Default::default()
        };
        match step_reply(r).unwrap_err() {
            Error::Conflict { field, description } => {
                assert_eq!((field.as_str(), description.as_str()), ("k", "expected 2, got 3"))
            }
            other => panic!("{other:?}"),
        }
        let short = pb::StepReply { u: vec![1.0; 3], status: "optimal".into(), ..Default::default() };
        let e = step_reply(short).unwrap_err();
        assert!(e.to_string().contains("expected 4 numbers in StepReply.u, got 3"), "{e}");
    }

    #[test]
    fn previews_are_flattened_row_by_row() {
        let req = StepRequest::new(&SessionKey::new("s", "x"), 0, [0.0; 8]).with_reference(Reference::Preview(vec![[1.0; 8], [2.0; 8]]));
        let Some(pb::reference::Kind::Preview(p)) = step_request(&req).unwrap().reference.and_then(|r| r.kind) else {
            panic!("a preview")
        };
        assert_eq!(p.values.len(), 16);
        assert_eq!((p.values[7], p.values[8]), (1.0, 2.0));
    }
}
