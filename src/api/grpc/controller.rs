//! `ControllerService`: the generated `Controller` trait over the service layer, with per-call metrics.

use std::pin::Pin;
use std::time::{Duration, Instant};

use futures::Stream;
use tokio::sync::{mpsc, watch};
use tokio_stream::wrappers::ReceiverStream;
use tonic::{Code, Request, Response, Status, Streaming};

use crate::api::metrics;
use crate::doc::{parse_mission, SweepPlan};
use crate::model::FieldPath;
use crate::mpc::{ControllerKind, EstimatorKind};
use crate::service::{Keep, MissionSpec, Service, ServiceError, SweepJobs};

use super::convert;
use super::credentials::{SessionMetadata, SESSION_ID_METADATA};
use super::pb::{self, controller_server::Controller};
use super::status::{code_name, Fault};

/// How often a streaming sweep polls its job for progress.
const SWEEP_POLL: Duration = Duration::from_millis(75);

/// The `payload_mpc.v1.Controller` implementation: a cheap clone of the [`Service`] handles,
/// the per-message idle deadline of `StepStream`, the server's draining flag, and whether the
/// operator's calls (`ListSessions`) are open.
#[derive(Debug, Clone)]
pub struct ControllerService {
    service: Service,
    stream_idle_timeout: Duration,
    draining: watch::Receiver<bool>,
    operator_calls: bool,
}

impl ControllerService {
    /// The gRPC face of `service`; a `StepStream` with no request for `stream_idle_timeout` is
    /// closed with `DEADLINE_EXCEEDED` (tonic's own timeout bounds only the response headers).
    /// Once `draining` turns true (the server is shutting down) every open `StepStream` is
    /// ended with `UNAVAILABLE` between two steps: each step already answered stays answered,
    /// and a request not yet read gets no reply, so the client knows it was not applied.
    /// Without this, graceful shutdown would wait for every stream's client to hang up.
    ///
    /// `ListSessions` is refused with `PERMISSION_DENIED` until [`with_operator_calls`]
    /// opens it.
    ///
    /// [`with_operator_calls`]: ControllerService::with_operator_calls
    pub fn new(service: Service, stream_idle_timeout: Duration, draining: watch::Receiver<bool>) -> Self {
        Self { service, stream_idle_timeout, draining, operator_calls: false }
    }

    /// Answers `ListSessions` when `open`. It shows every session's id, so open it only behind
    /// a bearer-token check: [`serve`](super::serve) does when the server has a token.
    pub fn with_operator_calls(mut self, open: bool) -> Self {
        self.operator_calls = open;
        self
    }
}

/// Counts a finished call in `payload_mpc_requests_total{transport="grpc", method, code}`.
fn finish<T>(method: &'static str, r: Result<T, Status>) -> Result<T, Status> {
    let code = match &r {
        Ok(_) => Code::Ok,
        Err(s) => s.code(),
    };
    count_request(method, code);
    r
}

pub(crate) fn count_request(method: &'static str, code: Code) {
    metrics::record_request("grpc", method, code_name(code).to_string());
}

fn service_status(e: &ServiceError) -> Status {
    Fault::from_service(e).into_status()
}

/// The session metadata of a unary session call, checked against the request's `session_id`.
fn session_metadata<T>(request: &Request<T>, session_id: &str) -> Result<SessionMetadata, Status> {
    let meta = SessionMetadata::read(request.metadata())?;
    meta.check(session_id)?;
    Ok(meta)
}

/// A session call of the service with the secret `meta` carries, its refusal as a status.
fn with_session<T>(
    meta: &SessionMetadata,
    call: impl FnOnce(&str) -> Result<T, ServiceError>,
) -> Result<T, Status> {
    call(&meta.secret).map_err(|e| Fault::from_session(&e, meta.has_secret()).into_status())
}

/// One step through the service with the session's secret, timed and counted; a refusal names
/// the request's fields.
fn step(
    service: &Service,
    req: pb::StepRequest,
    meta: &SessionMetadata,
    transport: &'static str,
) -> Result<pb::StepReply, Fault> {
    let started = Instant::now();
    let (id, input) = convert::step_input(req)?;
    let reply = service
        .sessions
        .step(&id, &meta.secret, &input)
        .map_err(|e| Fault::from_session(&e, meta.has_secret()))?;
    let out = convert::step_reply(&reply);
    metrics::record_step(transport, started.elapsed(), &reply);
    Ok(out)
}

/// A step refused inside a stream, answered in-band.
fn in_band(k: u64, fault: &Fault) -> pb::StepReply {
    pb::StepReply {
        k,
        error_code: Some(code_name(fault.code).into()),
        error: fault.field_errors(),
        ..Default::default()
    }
}

/// A call that changes a session ([`crate::api::call::changing`]; a panic is `INTERNAL`).
async fn changing<T: Send + 'static>(service: &Service, f: impl FnOnce(&Service) -> T + Send + 'static) -> Result<T, Status> {
    crate::api::call::changing(service, f).await.map_err(|p| lost(&p))
}

/// The status of work that panicked.
fn lost(p: &crate::api::call::Panicked) -> Status {
    service_status(&ServiceError::Internal(p.to_string()))
}

/// A call that changes the session a request names (reset, delete): the metadata is checked,
/// then `call` runs with the session's id and the secret given, as [`changing`] runs it.
async fn on_session<T: Send + 'static>(
    service: &Service,
    request: Request<pb::SessionRef>,
    call: impl FnOnce(&Service, &str, &str) -> Result<T, ServiceError> + Send + 'static,
) -> Result<T, Status> {
    let meta = session_metadata(&request, &request.get_ref().session_id)?;
    let id = request.into_inner().session_id;
    changing(service, move |s| with_session(&meta, |secret| call(s, &id, secret))).await?
}

/// CPU-bound work on the blocking pool ([`crate::api::call::blocking`]; a panic is `INTERNAL`).
async fn blocking<T: Send + 'static>(f: impl FnOnce() -> T + Send + 'static) -> Result<T, Status> {
    crate::api::call::blocking(f).await.map_err(|p| lost(&p))
}

fn labels(spec: &MissionSpec) -> (ControllerKind, EstimatorKind) {
    (spec.controller.kind, spec.controller.estimator)
}

/// A mission JSON text from a request; empty means the paper scenario.
fn mission_text(s: &str) -> &str {
    if s.trim().is_empty() {
        "{}"
    } else {
        s
    }
}

/// Waits until `rx` reads true (`true`), or its sender is gone without that (`false`).
async fn draining(rx: &mut watch::Receiver<bool>) -> bool {
    rx.wait_for(|d| *d).await.is_ok()
}

type BoxStream<T> = Pin<Box<dyn Stream<Item = Result<T, Status>> + Send + 'static>>;

#[tonic::async_trait]
impl Controller for ControllerService {
    async fn create_session(
        &self,
        request: Request<pb::CreateSessionRequest>,
    ) -> Result<Response<pb::SessionInfo>, Status> {
        let sessions = self.service.sessions.clone();
        let req = request.into_inner();
        // Building a controller is CPU work (a Riccati solve, the prediction matrices: about a
        // millisecond, far longer at the largest horizons): off the runtime threads, so steps
        // on other sessions never wait behind it.
        let r = blocking(move || {
            let config = convert::session_config(req)?;
            let created = sessions.create(config).map_err(|e| Fault::from_service(&e))?;
            // The one reply that carries the secret: the server keeps only its hash.
            let info = pb::SessionInfo { secret: created.secret, ..convert::session_info(created.info) };
            Ok::<_, Fault>(Response::new(info))
        })
        .await
        .and_then(|r| r.map_err(Status::from));
        finish("CreateSession", r)
    }

    async fn get_session(
        &self,
        request: Request<pb::SessionRef>,
    ) -> Result<Response<pb::SessionInfo>, Status> {
        let r = session_metadata(&request, &request.get_ref().session_id).and_then(|meta| {
            let id = &request.get_ref().session_id;
            with_session(&meta, |secret| self.service.sessions.get(id, secret))
        });
        finish("GetSession", r.map(|i| Response::new(convert::session_info(i))))
    }

    async fn list_sessions(
        &self,
        _request: Request<pb::ListSessionsRequest>,
    ) -> Result<Response<pb::ListSessionsReply>, Status> {
        if !self.operator_calls {
            // Without a token anyone could list every session's id: an operator's call needs
            // the operator's credential, which only a server with a token asks for.
            let msg = "ListSessions is an operator's call: it needs the server started with a bearer token \
                (`--auth-token`), sent as `authorization: Bearer <token>` metadata";
            return finish("ListSessions", Err(Status::permission_denied(msg)));
        }
        // `session_info` leaves the secret empty: the server does not have it.
        let sessions = self.service.sessions.list().into_iter().map(convert::session_info).collect();
        finish("ListSessions", Ok(Response::new(pb::ListSessionsReply { sessions })))
    }

    async fn reset_session(
        &self,
        request: Request<pb::SessionRef>,
    ) -> Result<Response<pb::SessionInfo>, Status> {
        let r = on_session(&self.service, request, |s, id, secret| s.sessions.reset(id, secret)).await;
        finish("ResetSession", r.map(|i| Response::new(convert::session_info(i))))
    }

    async fn delete_session(
        &self,
        request: Request<pb::SessionRef>,
    ) -> Result<Response<pb::DeleteSessionReply>, Status> {
        let r = on_session(&self.service, request, |s, id, secret| s.sessions.delete(id, secret)).await;
        finish("DeleteSession", r.map(|()| Response::new(pb::DeleteSessionReply {})))
    }

    async fn step(&self, request: Request<pb::StepRequest>) -> Result<Response<pb::StepReply>, Status> {
        let r = async {
            let meta = session_metadata(&request, &request.get_ref().session_id)?;
            let req = request.into_inner();
            let reply = changing(&self.service, move |s| step(s, req, &meta, "grpc")).await?;
            reply.map(Response::new).map_err(Status::from)
        };
        finish("Step", r.await)
    }

    type StepStreamStream = BoxStream<pb::StepReply>;

    async fn step_stream(
        &self,
        request: Request<Streaming<pb::StepRequest>>,
    ) -> Result<Response<Self::StepStreamStream>, Status> {
        struct State {
            inbound: Streaming<pb::StepRequest>,
            service: Service,
            idle: Duration,
            draining: watch::Receiver<bool>,
            closed: bool,
            /// The stream's secret, and the session it serves once known (`x-session-id`, else
            /// the first request's).
            meta: SessionMetadata,
            /// Whether the session was named by `x-session-id` (for the refusal's message).
            routed: bool,
        }
        let meta = match SessionMetadata::read(request.metadata()) {
            Ok(meta) => meta,
            Err(fault) => return finish("StepStream", Err(fault.into_status())),
        };
        let state = State {
            routed: meta.session_id.is_some(),
            meta,
            inbound: request.into_inner(),
            service: self.service.clone(),
            idle: self.stream_idle_timeout,
            draining: self.draining.clone(),
            closed: false,
        };
        // Pull-driven: the next request is read only when tonic asks for the next reply, so
        // replies stay in request order and a slow reader slows the writer (no buffering).
        let replies = futures::stream::unfold(state, |mut st| async move {
            if st.closed {
                return None;
            }
            let next = tokio::select! {
                // Draining first: a pipelining client must not keep a stream open forever.
                biased;
                // A dropped sender is not a shutdown (a library user may pass a receiver
                // whose sender is gone): only `true` drains.
                drained = draining(&mut st.draining) => match drained {
                    true => None,
                    false => std::future::pending().await,
                },
                next = tokio::time::timeout(st.idle, st.inbound.message()) => Some(next),
            };
            let Some(next) = next else {
                st.closed = true;
                count_request("StepStream", Code::Unavailable);
                let msg = "the server is shutting down: steps answered so far are applied, later ones are not";
                return Some((Err(Status::unavailable(msg)), st));
            };
            match next {
                Err(_) => {
                    st.closed = true;
                    count_request("StepStream", Code::DeadlineExceeded);
                    let msg = format!("no StepRequest for {:?}: closing the stream", st.idle);
                    Some((Err(Status::deadline_exceeded(msg)), st))
                }
                Ok(Ok(Some(req))) => {
                    let k = req.k;
                    // One session per stream: bound by the metadata, else by the first request.
                    let bound = st.meta.session_id.get_or_insert_with(|| req.session_id.clone()).clone();
                    let answer = if req.session_id == bound {
                        let meta = st.meta.clone();
                        changing(&st.service, move |s| step(s, req, &meta, "grpc_stream"))
                            .await
                            .unwrap_or_else(|status| Err(Fault::from_service(&ServiceError::Internal(status.message().into()))))
                    } else {
                        let by = if st.routed {
                            format!("its `{SESSION_ID_METADATA}` metadata")
                        } else {
                            "its first request".to_string()
                        };
                        Err(Fault::invalid(
                            "session_id",
                            format!(
                                "expected this stream's session `{bound}` (named by {by}), got `{}`: \
                                 open one stream per session",
                                req.session_id
                            ),
                        ))
                    };
                    let reply = match answer {
                        Ok(reply) => reply,
                        Err(fault) => {
                            count_request("StepStream.step", fault.code);
                            in_band(k, &fault)
                        }
                    };
                    Some((Ok(reply), st))
                }
                Ok(Ok(None)) => None,
                Ok(Err(status)) => {
                    // The client's side broke (a message over the size limit, a reset): end the
                    // stream with its status.
                    st.closed = true;
                    count_request("StepStream", status.code());
                    Some((Err(status), st))
                }
            }
        });
        finish("StepStream", Ok(Response::new(Box::pin(replies) as BoxStream<pb::StepReply>)))
    }

    async fn run_mission(
        &self,
        request: Request<pb::RunMissionRequest>,
    ) -> Result<Response<pb::MissionResult>, Status> {
        let req = request.into_inner();
        let jobs = self.service.jobs.clone();
        // Decoding, flying and encoding are all CPU work: off the async runtime.
        let r = blocking(move || {
            // Fields inside the document are named as REST names them (`duration`); the
            // document as a whole is `mission_json`.
            let spec = parse_mission(mission_text(&req.mission_json))
                .map_err(|e| Fault::from_input(e).or_named("mission_json"))?;
            let result = jobs.run_one(&spec).map_err(|e| Fault::from_service(&e).or_named("mission_json"))?;
            Ok::<_, Fault>(convert::mission_result(labels(&spec), &result, req.include_trajectory))
        })
        .await
        .and_then(|r| r.map_err(Status::from))
        .map(Response::new);
        finish("RunMission", r)
    }

    type RunSweepStream = BoxStream<pb::SweepEvent>;

    async fn run_sweep(
        &self,
        request: Request<pb::RunSweepRequest>,
    ) -> Result<Response<Self::RunSweepStream>, Status> {
        let req = request.into_inner();
        let include = req.include_trajectories;
        let jobs = self.service.jobs.clone();
        let r = async {
            if !req.sweep_json.is_empty() && !req.missions_json.is_empty() {
                let both = "expected missions_json or sweep_json, got both";
                return Err(Fault::invalid("sweep_json", both).into_status());
            }
            // Count before decoding: a 4 MiB message holds two million empty mission texts, and
            // decoding each into a mission would take seconds and gigabytes before the count
            // check in `start` refused them. A sweep file's plan counts its missions itself.
            if req.sweep_json.is_empty() {
                jobs.limits()
                    .check_sweep_size(req.missions_json.len())
                    .map_err(|e| Fault::from_service(&e).into_status())?;
            }
            let max = jobs.limits().max_sweep_missions;
            let specs = blocking(move || {
                if !req.sweep_json.is_empty() {
                    // One plan for the three callers (REST, the CLI, here): the same grid order,
                    // seeds and field paths.
                    return SweepPlan::parse(&req.sweep_json, max).and_then(|plan| plan.specs()).map_err(|e| {
                        if e.path == "sweep" {
                            Fault::invalid("sweep_json", e.message)
                        } else {
                            Fault::from_input(e)
                        }
                    });
                }
                req.missions_json
                    .iter()
                    .enumerate()
                    .map(|(i, text)| {
                        parse_mission(mission_text(text))
                            .map_err(|e| Fault::from_input(e).under(&FieldPath::new("missions").index(i)))
                    })
                    .collect::<Result<Vec<_>, Fault>>()
            })
            .await?
            .map_err(Status::from)?;
            let id = jobs
                .start(specs, if include { Keep::Trajectories } else { Keep::Summary })
                .map_err(|e| Fault::from_service(&e).into_status())?;
            let (tx, rx) = mpsc::channel(16);
            tokio::spawn(drive_sweep(jobs, id, include, tx));
            Ok(Response::new(Box::pin(ReceiverStream::new(rx)) as BoxStream<pb::SweepEvent>))
        }
        .await;
        finish("RunSweep", r)
    }
}

/// Streams a running sweep: progress whenever it moves, then one item per mission in input
/// order. A client that goes away cancels the sweep (missions not yet started are skipped).
async fn drive_sweep(
    jobs: SweepJobs,
    id: String,
    include: bool,
    tx: mpsc::Sender<Result<pb::SweepEvent, Status>>,
) {
    let abandon = |jobs: &SweepJobs, id: &str| {
        tracing::debug!(sweep = %id, "sweep client went away: cancelling");
        // The job may already be gone; either way nothing is left to do.
        let _ = jobs.remove(id);
    };
    let progress = |done: usize, total: usize| pb::SweepEvent {
        event: Some(pb::sweep_event::Event::Progress(pb::SweepProgress {
            done: done as u64,
            total: total as u64,
        })),
    };
    let mut last_done = None;
    let mut ticker = tokio::time::interval(SWEEP_POLL);
    ticker.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    let results = loop {
        ticker.tick().await;
        if tx.is_closed() {
            return abandon(&jobs, &id);
        }
        let status = match jobs.status(&id) {
            Ok(s) => s,
            Err(e) => {
                let _ = tx.send(Err(service_status(&e))).await;
                return;
            }
        };
        let done = if status.results.is_some() { status.total } else { status.done };
        if last_done != Some(done) {
            last_done = Some(done);
            if tx.send(Ok(progress(done, status.total))).await.is_err() {
                return abandon(&jobs, &id);
            }
        }
        if let Some(results) = status.results {
            break (results, status.flown);
        }
    };
    let (results, flown) = results;
    // The job's record is no longer needed: the results are held here.
    let _ = jobs.remove(&id);
    for (i, r) in results.iter().enumerate() {
        let item = match r {
            Ok(_) => {
                // Encoding a result is proportional to its trajectory: off the runtime too.
                let (all, label) = (results.clone(), flown[i]);
                let encoded = blocking(move || {
                    all[i].as_ref().ok().map(|r| convert::mission_result(label, r, include))
                });
                match encoded.await {
                    Ok(m) => pb::SweepItem { index: i as u64, result: m, error: Vec::new() },
                    Err(status) => {
                        let _ = tx.send(Err(status)).await;
                        return;
                    }
                }
            }
            Err(e) => {
                // Named relative to the mission, as REST's failed items are (`duration`, or
                // `mission` for the mission as a whole).
                let e = crate::doc::InputError::from(e.clone());
                let error = vec![pb::FieldError { field: e.path.indexed(), description: e.message }];
                pb::SweepItem { index: i as u64, result: None, error }
            }
        };
        if tx.send(Ok(pb::SweepEvent { event: Some(pb::sweep_event::Event::Item(item)) })).await.is_err() {
            return;
        }
    }
}
