//! The REST request and response bodies (names as in the gRPC proto), with their OpenAPI schemas and the conversions to and from the service's types.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

use crate::doc::{object, objects, ControllerDoc, MetricsOut, ResultDoc, TerminationDoc};
use crate::model::{NX, NY};
use crate::mpc::{ControllerKind, EstimatorKind};
use crate::service::{SessionInfo, StepBoundValues, StepBounds, StepInput, StepReference, StepReply, MAX_ABS_VALUE};
use crate::sim::MissionResult;

use super::problem::ApiError;

/// `POST /v1/sessions`: every field optional; `{}` is the project's tuned controller tracking
/// the paper's setpoint (1, 2, 3).
#[derive(Debug, Clone, Default, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct CreateSessionRequest {
    /// The controller, exactly as the mission JSON's `controller` object (same field names,
    /// same defaults; `GET /v1/scenarios/paper` shows every field). Its `params` default to
    /// the paper's physical parameters.
    #[serde(default, deserialize_with = "object")]
    #[schema(value_type = Option<Object>)]
    pub controller: Option<ControllerDoc>,
    /// Setpoint of steps that carry no reference: 8 outputs `[x y z ψ θ φ α β]` (m, rad).
    /// Default `[1, 2, 3, 0, 0, 0, 0, 0]`.
    #[schema(value_type = Option<OutputVector>)]
    pub reference: Option<Vec<f64>>,
    /// Time budget of one step's computation (µs), in (0, 3.6e9] (an hour); over it the
    /// fallback input is applied with status `deadline`. Default: none.
    #[schema(exclusive_minimum = 0.0, maximum = 3.6e9)]
    pub deadline_us: Option<f64>,
}

impl CreateSessionRequest {
    /// The service's session configuration, or the error naming the field.
    pub(crate) fn to_config(&self) -> Result<crate::service::SessionConfig, ApiError> {
        let doc = self.controller.clone().unwrap_or_default();
        crate::doc::session_config(&doc, self.reference.as_deref(), self.deadline_us).map_err(ApiError::from_input)
    }
}

/// A controller session as seen from outside.
#[derive(Debug, Clone, Serialize, ToSchema)]
#[schema(as = SessionInfo)]
pub struct SessionInfoDto {
    /// Session id: 32 hex digits, after `NAME.` when the server runs with `--instance NAME`.
    #[schema(pattern = "^([a-z0-9-]{1,32}\\.)?[0-9a-f]{32}$")]
    pub id: String,
    /// The index the next step must carry.
    pub next_k: u64,
    /// Seconds since the session was last used.
    pub idle_s: f64,
    /// Control law: `mpc`, `mpc-unconstrained`, `lqr` or `nonlinear` (at `ts` = 0.01 s unless
    /// `ts` is given).
    pub kind: String,
    /// Estimator: `kalman`, `full-state` or `independent-model`.
    pub estimator: String,
    /// Sampling time (s).
    pub ts: f64,
    /// Prediction horizon (steps).
    pub ny: u32,
    /// Control horizon (steps).
    pub nu: u32,
    /// Setpoint of steps without a reference, 8 outputs (m, rad).
    pub reference: Vec<f64>,
    /// Step time budget (µs), `null` when none.
    pub deadline_us: Option<f64>,
    /// Status of the last step, `null` before the first.
    pub last_status: Option<String>,
    /// The effective controller settings, as the mission JSON's `controller` object (every
    /// field written out; the proto's `controller_json`, here as an object).
    #[schema(value_type = Object)]
    pub controller: ControllerDoc,
}

impl From<&SessionInfo> for SessionInfoDto {
    fn from(s: &SessionInfo) -> Self {
        Self {
            id: s.id.clone(),
            next_k: s.next_k,
            idle_s: s.idle.as_secs_f64(),
            kind: s.settings.kind.name().to_string(),
            estimator: s.settings.estimator.name().to_string(),
            ts: s.settings.ts,
            ny: s.settings.ny as u32,
            nu: s.settings.nu as u32,
            reference: s.reference.as_slice().to_vec(),
            deadline_us: s.deadline.map(|d| d.as_secs_f64() * 1e6),
            last_status: s.last_status.map(|st| st.label().to_string()),
            controller: ControllerDoc::complete(&s.settings),
        }
    }
}

/// `POST /v1/sessions`: the session as created, and its secret (the one reply that has it).
#[derive(Debug, Clone, Serialize, ToSchema)]
#[schema(as = CreatedSession)]
pub struct CreatedSessionDto {
    /// The session.
    #[serde(flatten)]
    pub session: SessionInfoDto,
    /// The session's secret, 64 hex digits: send it as the `X-Session-Secret` header on every
    /// call on the session. Returned only here; the server keeps only its hash, so a client
    /// that loses it loses the session.
    #[schema(pattern = "^[0-9a-f]{64}$")]
    pub secret: String,
}

/// `GET /v1/sessions`.
#[derive(Debug, Clone, Serialize, ToSchema)]
pub struct ListSessionsReply {
    /// Every live session, ordered by id.
    pub sessions: Vec<SessionInfoDto>,
}

/// `n` numbers within the range the service accepts in a measurement or reference
/// (`|value| <= 1e6`, [`MAX_ABS_VALUE`]).
fn bounded_numbers(n: usize, description: &str) -> utoipa::openapi::RefOr<utoipa::openapi::schema::Schema> {
    use utoipa::openapi::schema::{ArrayBuilder, KnownFormat, ObjectBuilder, SchemaFormat, Type};
    let number = ObjectBuilder::new()
        .schema_type(Type::Number)
        .format(Some(SchemaFormat::KnownFormat(KnownFormat::Double)))
        .minimum(Some(-MAX_ABS_VALUE))
        .maximum(Some(MAX_ABS_VALUE));
    ArrayBuilder::new().items(number).min_items(Some(n)).max_items(Some(n)).description(Some(description)).into()
}

/// 8 outputs `[x y z ψ θ φ α β]` (m, rad). Only a schema: the vectors decode as plain lists,
/// which the service checks.
pub(crate) struct OutputVector;

impl utoipa::PartialSchema for OutputVector {
    fn schema() -> utoipa::openapi::RefOr<utoipa::openapi::schema::Schema> {
        bounded_numbers(NY, "8 outputs `[x y z ψ θ φ α β]` (m, rad), each within ±1e6")
    }
}

impl ToSchema for OutputVector {}

/// 16 states `[x ẋ y ẏ z ż ψ ψ̇ θ θ̇ φ φ̇ α α̇ β β̇]`. Only a schema, like [`OutputVector`].
pub(crate) struct StateVector;

impl utoipa::PartialSchema for StateVector {
    fn schema() -> utoipa::openapi::RefOr<utoipa::openapi::schema::Schema> {
        bounded_numbers(NX, "16 states `[x ẋ y ẏ z ż ψ ψ̇ θ θ̇ φ φ̇ α α̇ β β̇]` (SI units), each within ±1e6")
    }
}

impl ToSchema for StateVector {}

/// The reference of one step: exactly one of `setpoint` and `preview`.
#[derive(Debug, Clone, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
#[schema(as = StepReference)]
pub struct StepReferenceDto {
    /// One output vector (8 numbers, m and rad) for the whole horizon.
    #[schema(value_type = Option<OutputVector>)]
    pub setpoint: Option<Vec<f64>>,
    /// Output vectors (8 numbers each) for steps k+1, k+2, …; shorter than the horizon holds
    /// its last row, longer is cut. At most 1,000 rows.
    #[schema(min_items = 1, max_items = 1000, value_type = Option<Vec<OutputVector>>)]
    pub preview: Option<Vec<Vec<f64>>>,
}

/// `POST /v1/sessions/{id}/step`.
#[derive(Debug, Clone, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct StepRequest {
    /// Step index: 0 for the first step, then consecutive. Retrying one of the last 64
    /// answered indices answers that step's reply again; any other index is 409.
    pub k: u64,
    /// Measured outputs `[x y z ψ θ φ α β]` (m, rad), 8 numbers.
    #[schema(value_type = OutputVector)]
    pub outputs: Vec<f64>,
    /// Measured full state `[x ẋ y ẏ z ż ψ ψ̇ θ θ̇ φ φ̇ α α̇ β β̇]`, 16 numbers; required by
    /// the `full-state` estimator, ignored by the others.
    #[schema(value_type = Option<StateVector>)]
    pub state: Option<Vec<f64>>,
    /// What to track at this step; the session's setpoint when absent.
    #[serde(default, deserialize_with = "object")]
    pub reference: Option<StepReferenceDto>,
    /// Bounds for this step's horizon, replacing the session's where given; the session's
    /// when absent.
    #[serde(default, deserialize_with = "object")]
    pub bounds: Option<StepBoundsDto>,
}

/// Bounds for one step's horizon: each list by horizon step (outputs and states from k+1,
/// inputs from k), a shorter list holding its last entry, an empty or absent one keeping the
/// session's bounds. Only bounds the session's controller has can be moved.
#[derive(Debug, Clone, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
#[schema(as = StepBounds)]
pub struct StepBoundsDto {
    /// Output bounds (8 channels) from k+1.
    #[serde(default, deserialize_with = "objects")]
    #[schema(max_items = 1000)]
    pub outputs: Option<Vec<BoundValuesDto>>,
    /// State bounds (16 channels) from k+1.
    #[serde(default, deserialize_with = "objects")]
    #[schema(max_items = 1000)]
    pub states: Option<Vec<BoundValuesDto>>,
    /// Absolute input bounds (4 channels) from k.
    #[serde(default, deserialize_with = "objects")]
    #[schema(max_items = 1000)]
    pub inputs: Option<Vec<BoundValuesDto>>,
}

/// One horizon step's bounds: one entry per channel, a number or `null` (the session's bound);
/// an absent side keeps every channel's.
#[derive(Debug, Clone, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
#[schema(as = BoundValues)]
pub struct BoundValuesDto {
    /// Lower bounds.
    pub lower: Option<Vec<Option<f64>>>,
    /// Upper bounds.
    pub upper: Option<Vec<Option<f64>>>,
}

impl StepBoundsDto {
    fn into_bounds(self) -> StepBounds {
        let values = |rows: Option<Vec<BoundValuesDto>>| {
            rows.unwrap_or_default()
                .into_iter()
                .map(|b| StepBoundValues { lower: b.lower.unwrap_or_default(), upper: b.upper.unwrap_or_default() })
                .collect()
        };
        StepBounds { outputs: values(self.outputs), states: values(self.states), inputs: values(self.inputs) }
    }
}

impl StepRequest {
    /// The service's step input (lengths and values are checked by the service, which names
    /// the field).
    pub(crate) fn into_input(self) -> Result<StepInput, ApiError> {
        let reference = match self.reference {
            None => None,
            Some(StepReferenceDto { setpoint: Some(s), preview: None }) => Some(StepReference::Setpoint(s)),
            Some(StepReferenceDto { setpoint: None, preview: Some(p) }) => Some(StepReference::Preview(p)),
            Some(StepReferenceDto { setpoint, .. }) => {
                let got = if setpoint.is_some() { "both" } else { "neither" };
                return Err(ApiError::invalid(
                    "reference",
                    format!("expected exactly one of setpoint and preview, got {got}"),
                ));
            }
        };
        Ok(StepInput {
            k: self.k,
            outputs: self.outputs,
            state: self.state,
            reference,
            bounds: self.bounds.map(StepBoundsDto::into_bounds),
        })
    }
}

/// The answer to a step.
#[derive(Debug, Clone, Serialize, ToSchema)]
#[schema(as = StepReply)]
pub struct StepReplyDto {
    /// The step index answered.
    pub k: u64,
    /// Absolute input `[u1 τψ τθ τφ]` (N, N·m).
    pub u: Vec<f64>,
    /// Body-frame torques `[τp τq τr]` (N·m).
    pub body_torques: Vec<f64>,
    /// `optimal`, `softened`, `saturated`, `infeasible`, `solver_failure` or `deadline`.
    pub status: String,
    /// Output-disturbance estimate d̂ (8; independent-model estimator, zero otherwise).
    pub d_hat: Vec<f64>,
    /// What computed the input: `closed-form`, `active-set`, `clarabel`, `lqr`, `nonlinear` or
    /// `fallback`.
    pub path: String,
    /// QP iterations (0 for closed forms).
    pub iterations: u32,
    /// Wall time of the controller's computation (µs).
    pub solve_time_us: f64,
    /// Constraints active at the optimum, `kind.channel.side@step` (e.g. `outputs.alpha.upper@3`).
    pub active_constraints: Vec<String>,
    /// Softened channels with their slack size.
    pub slacks: BTreeMap<String, f64>,
    /// The applied move Δu (absolute u minus the previous input).
    pub du: Vec<f64>,
    /// Which model's MPC design computed the step: 0 for the controller's own cable, `k` for
    /// the k-th further cable of `controller.kalman.cable_bank` (its factors in order, a
    /// factor of 1 left out).
    pub model_in_use: usize,
    /// With the Kalman filter's cable bank, each model's weight in this step's estimate (the
    /// controller's own cable first, then the bank's in order; they sum to 1); empty otherwise.
    pub model_weights: Vec<f64>,
    /// The torque adaptation's ratio per axis `[ψ θ φ]` that divided this step's torques
    /// (how many times more strongly the vehicle seems to answer a torque than the model; 1
    /// without the adaptation).
    pub torque_gain: Vec<f64>,
    /// The position sensor noise σ `[x y z]` (m) learnt from the filter's residuals after this
    /// step (`controller.kalman.estimate_noise`; zeros without it, before it has evidence of
    /// hover, and in calm air).
    pub learnt_noise: Vec<f64>,
}

impl From<&StepReply> for StepReplyDto {
    fn from(r: &StepReply) -> Self {
        let d = &r.diagnostics;
        Self {
            k: r.k,
            u: r.u.as_slice().to_vec(),
            body_torques: r.body_torques.to_vec(),
            status: r.status.label().to_string(),
            d_hat: d.d_hat.as_slice().to_vec(),
            path: d.path.label().to_string(),
            iterations: d.iterations,
            solve_time_us: d.solve_time_us,
            active_constraints: d.active.clone(),
            slacks: d.slacks.iter().cloned().collect(),
            du: d.du.as_slice().to_vec(),
            model_in_use: d.model_in_use,
            model_weights: d.model_weights.clone(),
            torque_gain: d.torque_gain.to_vec(),
            learnt_noise: d.learnt_noise.to_vec(),
        }
    }
}

/// `POST /v1/sweeps`: exactly one of `missions` and `base` (with `grid`).
#[derive(Debug, Clone, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct SweepRequest {
    /// Mission documents, flown in this order (at least one; at most the server's
    /// `--max-sweep-missions`).
    #[schema(value_type = Option<Vec<Object>>, min_items = 1)]
    pub missions: Option<Vec<serde_json::Value>>,
    /// The mission document every grid point starts from (`{}`: the paper scenario).
    #[schema(value_type = Option<Object>)]
    pub base: Option<serde_json::Value>,
    /// Dotted JSON paths into the mission document (`plant.payload_mass`,
    /// `controller.q[6]` for an element of an array the base already has), each with the
    /// values to try; the sweep flies the cartesian product, the first path varying slowest.
    #[schema(value_type = Option<Object>)]
    pub grid: Option<serde_json::Map<String, serde_json::Value>>,
    /// Fly each mission (or grid point) this many times, run `r` with the mission's seed plus
    /// `r` (noise and gusts differ, all else is equal): a Monte Carlo study. Missions are
    /// numbered point by point, the runs fastest. Default 1.
    #[schema(minimum = 1)]
    pub repeat: Option<u64>,
    /// Keep each mission's trajectory and controller samples, so that the results can be
    /// polled with `?trajectories=true` (the whole sweep within the server's
    /// `--max-result-mb`). Default false: the metrics only, whatever the sweep's size.
    #[serde(default)]
    pub trajectories: bool,
}

/// `POST /v1/sweeps` answered: the job is running.
#[derive(Debug, Clone, Serialize, ToSchema)]
pub struct SweepStarted {
    /// Sweep id: 32 hex digits, after `NAME.` when the server runs with `--instance NAME`.
    pub id: String,
    /// Missions in the sweep.
    pub total: usize,
    /// Where to poll: `/v1/sweeps/{id}`.
    pub status_url: String,
}

/// One mission's outcome in a finished sweep: a summary, the full result document
/// (`?trajectories=true`), or why it did not fly.
#[derive(Debug, Clone, Serialize)]
#[serde(untagged)]
pub enum SweepItemDto {
    /// Flown; metrics only.
    Summary(MissionSummary),
    /// Flown; the full result document (as `POST /v1/missions` answers it), with its index.
    Full(FullResult),
    /// Could not fly.
    Failed(MissionFailure),
}

// The schema by hand: the derive says `oneOf`, but the shapes overlap (a summary is also an
// open result document), so a valid item matched two and broke `oneOf`; `anyOf` is the truth.
impl utoipa::PartialSchema for SweepItemDto {
    fn schema() -> utoipa::openapi::RefOr<utoipa::openapi::schema::Schema> {
        use utoipa::openapi::schema::AnyOfBuilder;
        use utoipa::openapi::Ref;
        let described = |name: std::borrow::Cow<'static, str>, what: &str| {
            let mut r = Ref::from_schema_name(name);
            r.description = what.to_string();
            r
        };
        AnyOfBuilder::new()
            .item(described(MissionSummary::name(), "Flown; metrics only."))
            .item(described(
                FullResult::name(),
                "Flown; the full result document (as `POST /v1/missions` answers it), with its index.",
            ))
            .item(described(MissionFailure::name(), "Could not fly."))
            .description(Some(
                "One mission's outcome in a finished sweep: a summary, the full result document \
                 (`?trajectories=true`), or why it did not fly.",
            ))
            .into()
    }
}

impl ToSchema for SweepItemDto {
    fn name() -> std::borrow::Cow<'static, str> {
        "SweepItem".into()
    }

    fn schemas(schemas: &mut Vec<(String, utoipa::openapi::RefOr<utoipa::openapi::schema::Schema>)>) {
        use utoipa::PartialSchema;
        schemas.push((MissionSummary::name().into(), MissionSummary::schema()));
        schemas.push((FullResult::name().into(), FullResult::schema()));
        schemas.push((MissionFailure::name().into(), MissionFailure::schema()));
        MissionSummary::schemas(schemas);
        FullResult::schemas(schemas);
        MissionFailure::schemas(schemas);
    }
}

/// A flown mission's metrics.
#[derive(Debug, Clone, Serialize, ToSchema)]
pub struct MissionSummary {
    /// Index in the sweep.
    pub index: usize,
    /// Control law.
    pub controller: String,
    /// Estimator.
    pub estimator: String,
    /// How the mission ended: `{"kind": "completed"}` or a failure kind with its message.
    #[schema(value_type = Object)]
    pub termination: TerminationDoc,
    /// Time of the last valid plant state (s).
    pub end_time: f64,
    /// The mission metrics, as in the result document.
    #[schema(value_type = Object)]
    pub metrics: MetricsOut,
}

/// A flown mission's full result document.
#[derive(Debug, Clone, Serialize, ToSchema)]
pub struct FullResult {
    /// Index in the sweep.
    pub index: usize,
    /// The result document.
    #[serde(flatten)]
    #[schema(value_type = Object)]
    pub result: ResultDoc,
}

/// A mission of the sweep that did not fly.
#[derive(Debug, Clone, Serialize, ToSchema)]
pub struct MissionFailure {
    /// Index in the sweep.
    pub index: usize,
    /// Why: the field (a path in that mission's document) and the reason.
    pub error: super::problem::FieldViolation,
}

/// `GET /v1/sweeps/{id}`.
#[derive(Debug, Clone, Serialize, ToSchema)]
#[schema(as = SweepStatus)]
pub struct SweepStatusDto {
    /// Sweep id.
    pub id: String,
    /// `running`, `finished` or `cancelled`.
    pub state: String,
    /// Missions finished so far.
    pub done: usize,
    /// Missions in the sweep.
    pub total: usize,
    /// Seconds since the sweep started.
    pub elapsed_s: f64,
    /// Per-mission outcomes in input order, once every mission has finished.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub results: Option<Vec<SweepItemDto>>,
}

/// A result as the sweep reports it.
pub(crate) fn sweep_item(
    index: usize,
    flown: (ControllerKind, EstimatorKind),
    result: &Result<MissionResult, crate::service::ServiceError>,
    full: bool,
) -> SweepItemDto {
    match result {
        Ok(r) if full => SweepItemDto::Full(FullResult { index, result: ResultDoc::new(flown.0, flown.1, r) }),
        Ok(r) => SweepItemDto::Summary(MissionSummary {
            index,
            controller: flown.0.name().to_string(),
            estimator: flown.1.name().to_string(),
            termination: (&r.termination).into(),
            end_time: r.end_time,
            metrics: (&r.metrics).into(),
        }),
        Err(e) => {
            let e = crate::doc::InputError::from(e.clone());
            SweepItemDto::Failed(MissionFailure {
                index,
                error: super::problem::FieldViolation { field: e.path.indexed(), message: e.message },
            })
        }
    }
}

/// `GET /healthz`, `GET /readyz`.
#[derive(Debug, Clone, Serialize, ToSchema)]
pub struct HealthReply {
    /// `ok` (live), `ready` (serving requests) or `store-unavailable` (the session store cannot
    /// record changes: 503).
    pub status: String,
}
