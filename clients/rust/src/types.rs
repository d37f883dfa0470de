//! The domain types both clients take and return: session settings, steps and their replies, mission results.
//!
//! Vectors follow docs/model.md §1, SI units: outputs `[x y z ψ θ φ α β]` (8; m, rad), state
//! `[x ẋ y ẏ z ż ψ ψ̇ θ θ̇ φ φ̇ α α̇ β β̇]` (16), inputs `[u1 τψ τθ τφ]` (4; N, N·m). A number
//! the server could not write (JSON has no NaN) reads as NaN.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use crate::num;
use crate::{Error, Result};

macro_rules! named {
    ($(#[$m:meta])* $name:ident { $($(#[$vm:meta])* $v:ident = $s:literal),+ $(,)? }) => {
        $(#[$m])*
        #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
        pub enum $name {
            $($(#[$vm])* #[serde(rename = $s)] $v),+
        }

        impl $name {
            /// Every value, in the order of the protocol's documentation.
            pub const ALL: &'static [Self] = &[$(Self::$v),+];

            /// The name on the wire (`"full-state"`).
            pub fn as_str(self) -> &'static str {
                match self {
                    $(Self::$v => $s),+
                }
            }

            /// The value of a wire name, or the protocol error listing the names expected.
            #[allow(dead_code)] // not every enum comes back from the server
            pub(crate) fn from_wire(what: &str, s: &str) -> Result<Self> {
                match s {
                    $($s => Ok(Self::$v),)+
                    _ => Err(Error::protocol(
                        format!("{what} to be one of {}", [$($s),+].join(", ")),
                        format!("`{s}`"),
                    )),
                }
            }
        }

        impl std::fmt::Display for $name {
            fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
                f.write_str(self.as_str())
            }
        }
    };
}

named! {
    /// What became of a step (a numerical outcome, not an error).
    Status {
        /// The QP was solved; no soft constraint was relaxed.
        Optimal = "optimal",
        /// Solved with at least one soft output constraint relaxed (slacks > 0).
        Softened = "softened",
        /// The input was clipped to its bounds (unconstrained laws).
        Saturated = "saturated",
        /// No input satisfies the hard constraints: the fallback input was applied.
        Infeasible = "infeasible",
        /// The solver failed (iteration limit, numerical trouble): the fallback input was applied.
        SolverFailure = "solver_failure",
        /// The computation overran the session's `deadline_us`: the fallback input was applied.
        Deadline = "deadline",
    }
}

named! {
    /// The control law.
    ControllerKind {
        /// Constrained MPC (the paper's controller).
        Mpc = "mpc",
        /// The same MPC without constraints, its input clipped to the actuators.
        MpcUnconstrained = "mpc-unconstrained",
        /// LQR with the same weights.
        Lqr = "lqr",
        /// The geometric anti-swing law (Sreenath, Lee & Kumar 2013), at 100 Hz by default.
        Nonlinear = "nonlinear",
    }
}

named! {
    /// Where the controller's state comes from.
    Estimator {
        /// A steady-state Kalman filter from the outputs only (default).
        Kalman = "kalman",
        /// The measured full state (steps must carry `state`).
        FullState = "full-state",
        /// The paper's independent model with an output-disturbance estimate.
        IndependentModel = "independent-model",
    }
}

named! {
    /// The base settings the other controller fields override.
    Preset {
        /// The project's tuning: ny = 15, swing bounds tightened 5 %, Kalman estimator.
        Tuned = "tuned",
        /// The paper's printed tuning.
        Paper = "paper",
    }
}

named! {
    /// How the constrained QP is solved.
    Solver {
        /// Closed form when nothing binds, else the active-set solver, Clarabel as fallback.
        Auto = "auto",
        /// Clarabel on every step.
        Clarabel = "clarabel",
        /// The dense active-set solver only.
        ActiveSet = "active-set",
    }
}

named! {
    /// The coefficients of the controller's linear model.
    Coefficients {
        /// Derived from the nonlinear model.
        Derived = "derived",
        /// The paper's printed structure.
        Paper = "paper",
    }
}

named! {
    /// How the Kalman filter predicts the next state.
    KalmanPrediction {
        /// RK4 of the nonlinear model over the sample (default).
        Nonlinear = "nonlinear",
        /// The discrete linear model.
        Linear = "linear",
    }
}

/// Health of the server's controller service.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Health {
    /// Answering requests.
    Serving,
    /// Up, but not answering requests (shutting down).
    NotServing,
}

/// Physical parameters of the controller's model (kg, m, m/s², kg·m²); unset fields are the
/// paper's Table 1.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct PhysicalParams {
    /// Quadrotor mass M (kg). Default 0.4.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub quad_mass: Option<f64>,
    /// Payload mass m (kg). Default 0.03.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub payload_mass: Option<f64>,
    /// Arm length d (m). Default 0.1.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub arm_length: Option<f64>,
    /// Cable length l (m). Default 0.35.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub cable_length: Option<f64>,
    /// Gravity g (m/s²). Default 9.8.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub gravity: Option<f64>,
    /// Moment of inertia about body x (kg·m²). Default 1.77e-3.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub ix: Option<f64>,
    /// Moment of inertia about body y (kg·m²). Default 1.77e-3.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub iy: Option<f64>,
    /// Moment of inertia about body z (kg·m²). Default 3.54e-3.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub iz: Option<f64>,
    /// Payload moment of inertia (kg·m²). Default 1e-6.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub ip: Option<f64>,
}

/// Per-channel bounds of one constraint kind; `-inf` / `+inf` entries are unbounded on that
/// side, NaN is refused. A side left `None` keeps the preset's bounds.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct Bounds {
    /// Lower bounds, one per channel.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub lower: Option<Vec<f64>>,
    /// Upper bounds, one per channel.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub upper: Option<Vec<f64>>,
    /// Soft (slack with an exact penalty) or hard.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub soft: Option<bool>,
}

/// The four constraint kinds; a kind left `None` keeps the preset's bounds.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct Constraints {
    /// Bounds on the predicted outputs (8 channels; m, rad).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub outputs: Option<Bounds>,
    /// Bounds on the predicted states (16 channels).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub states: Option<Bounds>,
    /// Bounds on the absolute inputs (4 channels; N, N·m).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub inputs: Option<Bounds>,
    /// Bounds on the input moves Δu per sample (4 channels).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub rates: Option<Bounds>,
}

/// Exact penalty on soft-constraint slacks: `linear·ε + ½·quadratic·ε²`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct SoftPenalty {
    /// L1 weight, > 0. Default 1e5.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub linear: Option<f64>,
    /// Quadratic weight, > 0. Default 100.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub quadratic: Option<f64>,
    /// Per-output factor on the L1 weight (the bounds' priority), > 0. Default
    /// `[1e-4, 1e-4, 1e-4, 1, 1, 1, 1, 1]`: the position box gives before the swing bounds.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub scale: Option<[f64; 8]>,
}

/// A second model on which the swing bounds must also hold: factors on the controller's own
/// cable length and payload mass, each in [0.2, 5]. Default 1.4 and 1; 1 and 1 switch it off.
/// Used with the offset-free Kalman filter (the default estimator); the others ignore it.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct Scenario {
    /// Factor on the controller's cable length. Default 1.4.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub cable_length: Option<f64>,
    /// Factor on the controller's payload mass. Default 1.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub payload_mass: Option<f64>,
}

/// The torque adaptation: per attitude axis the controller learns from the measured angles how
/// many times more strongly the vehicle answers a torque than its model (an inertia that is
/// not the model's) and divides its torques by that ratio. On by default with the constrained
/// MPC (off in [`Preset::Paper`] and with [`Estimator::IndependentModel`]); each step reports the ratio in force
/// ([`StepReply::torque_gain`](crate::StepReply)).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct TorqueAdaptation {
    /// On or off. Default on (off in the `paper` preset); giving `prior` or `forgetting`
    /// alone switches it on.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub enabled: Option<bool>,
    /// Weight of the prior that the vehicle is the model's (rad² of second difference), in
    /// (0, 1e6]. Default 0.03.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub prior: Option<f64>,
    /// Forgetting factor of the fit per sample, in [0.5, 1]. Default 0.99.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub forgetting: Option<f64>,
}

/// Kalman filter design (used with [`Estimator::Kalman`]).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct KalmanSettings {
    /// Weight of the input-channel process noise, > 0. Default 1e-6.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub process: Option<f64>,
    /// Identity added to the process noise, > 0. Default 1e-6.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub identity: Option<f64>,
    /// Measurement noise variance floor on every output, > 0. Default 5e-5.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub measurement: Option<f64>,
    /// Sensor noise standard deviation per output (m, rad), ≥ 0; its square is added to
    /// `measurement`. Default 0: tell a session the noise of the sensors it is fed.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub noise_std: Option<[f64; 8]>,
    /// Constant generalized-force disturbance states (offset-free tracking). Default true.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub disturbance_states: Option<bool>,
    /// Process noise variance of the disturbance states, > 0. Default 0.04.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub disturbance: Option<f64>,
    /// Per-coordinate factor on `disturbance`, ≥ 0. Default `[1, 1, 1, 1e-4, 1e-4, 1e-4, 1, 1]`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub disturbance_scale: Option<[f64; 8]>,
    /// Per position coordinate `[x y z]` (m), ≥ 0: the stated position noise (`noise_std`)
    /// at which that coordinate's force is learnt at half the rate; 0 ignores the noise.
    /// Default `[0.002, 0.002, 0.00016]`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub noise_reference: Option<[f64; 3]>,
    /// Per position coordinate `[x y z]` ((m/s²)²): how unsure the filter is of that
    /// coordinate's force when it starts, so that a force present from the start is learnt
    /// in the first samples; 0 everywhere: the steady-state gain from the first sample.
    /// Default `[3, 3, 0]`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub initial_disturbance: Option<[f64; 3]>,
    /// Learn the position sensor noise from the filter's residuals while hovering; where it
    /// exceeds `noise_std`, the position box and the filter's z gain follow it. Default true.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub estimate_noise: Option<bool>,
    /// How the filter predicts. Default [`KalmanPrediction::Nonlinear`].
    #[serde(skip_serializing_if = "Option::is_none")]
    pub prediction: Option<KalmanPrediction>,
    /// Cable lengths of further models the filter runs beside its own, as factors on the
    /// controller's cable length, each in [0.2, 5], at most 4 (the estimate blends them by
    /// how well each predicts the measurements, and the MPC steps with a design on the most
    /// likely model's cable when that cable is shorter than the model's). Default `[0.6, 1.5]`; `[1.0]` runs the one
    /// filter on both transports (over gRPC an empty list means the preset's).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub cable_bank: Option<Vec<f64>>,
}

/// The controller, as the mission JSON's `controller` object: every field optional, unset
/// fields keep the preset's value (the server validates and names the field at fault).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct ControllerConfig {
    /// Base settings. Default [`Preset::Tuned`].
    #[serde(skip_serializing_if = "Option::is_none")]
    pub preset: Option<Preset>,
    /// Control law. Default [`ControllerKind::Mpc`].
    #[serde(skip_serializing_if = "Option::is_none")]
    pub kind: Option<ControllerKind>,
    /// State source. Default [`Estimator::Kalman`].
    #[serde(skip_serializing_if = "Option::is_none")]
    pub estimator: Option<Estimator>,
    /// QP path. Default [`Solver::Auto`].
    #[serde(skip_serializing_if = "Option::is_none")]
    pub solver: Option<Solver>,
    /// Sampling time Ts (s). Default 0.1.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub ts: Option<f64>,
    /// Prediction horizon (steps), 1 ..= 200. Default 15.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub ny: Option<u32>,
    /// Control horizon (steps), 1 ..= ny. Default 3.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub nu: Option<u32>,
    /// Output weights (diagonal of Q), ≥ 0. Default all 1.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub q: Option<[f64; 8]>,
    /// Input-move weights (diagonal of R), > 0. Default all 1e-5.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub r: Option<[f64; 4]>,
    /// The controller's model parameters. Default: the paper's.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub params: Option<PhysicalParams>,
    /// Linear-model coefficients. Default [`Coefficients::Derived`].
    #[serde(skip_serializing_if = "Option::is_none")]
    pub coefficients: Option<Coefficients>,
    /// Constraint bounds; each kind and side given overrides the preset's.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub constraints: Option<Constraints>,
    /// Fraction by which each finite output bound is tightened inside the controller, in
    /// [0, 1). Default 0.05 on α and β.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub tightening: Option<[f64; 8]>,
    /// First-order lag τ (s) of each actuator that the controller models, in [0, 10].
    /// Default all 0.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub actuator_lag: Option<[f64; 4]>,
    /// Soft-constraint penalty.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub penalty: Option<SoftPenalty>,
    /// Swing bounds on a second model (robust to a payload that is not the model's).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub scenario: Option<Scenario>,
    /// Kalman filter design.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub kalman: Option<KalmanSettings>,
    /// Learning the vehicle's inertia from the measured attitude.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub torque_adaptation: Option<TorqueAdaptation>,
    /// Iteration limit of the QP solver. Default 200.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub max_iter: Option<u32>,
    /// Clip the baselines' inputs to the input bounds. Default true.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub saturate_baselines: Option<bool>,
}

impl ControllerConfig {
    /// Refuses NaN bounds before sending: JSON cannot carry NaN (it would arrive as `null`,
    /// "unbounded"), and gRPC refuses it, so both transports refuse it here alike.
    pub(crate) fn check(&self) -> Result<()> {
        let Some(c) = &self.constraints else { return Ok(()) };
        for (kind, b) in [("outputs", &c.outputs), ("states", &c.states), ("inputs", &c.inputs), ("rates", &c.rates)] {
            let Some(b) = b else { continue };
            for (side, v) in [("lower", &b.lower), ("upper", &b.upper)] {
                if let Some(i) = v.as_deref().unwrap_or_default().iter().position(|x| x.is_nan()) {
                    return Err(Error::invalid(
                        format!("controller.constraints.{kind}.{side}[{i}]"),
                        "expected a number or an infinity (unbounded), got NaN",
                    ));
                }
            }
        }
        Ok(())
    }
}

/// What a new session is: its controller, its default setpoint and its step time budget.
/// `SessionConfig::default()` is the paper's controller (the tuned preset) tracking (1, 2, 3).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct SessionConfig {
    /// The controller settings.
    pub controller: ControllerConfig,
    /// Setpoint of steps that carry no reference (8 outputs). Default `[1, 2, 3, 0, 0, 0, 0, 0]`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub reference: Option<[f64; 8]>,
    /// Step time budget (µs), > 0; over it the fallback input is applied with
    /// [`Status::Deadline`]. Default none.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub deadline_us: Option<f64>,
}

impl SessionConfig {
    /// The paper's controller with another estimator (a common change:
    /// [`Estimator::FullState`] when the full state is measured).
    pub fn with_estimator(estimator: Estimator) -> Self {
        Self {
            controller: ControllerConfig { estimator: Some(estimator), ..ControllerConfig::default() },
            ..Self::default()
        }
    }
}

/// What names a session and unlocks it: its id and its secret.
///
/// Creating a session answers both ([`NewSession::key`]); every later call on the session
/// needs them, and the server cannot give the secret again (it keeps only its hash). Keep the
/// key to go on after a restart: it serializes as `{"id", "secret"}`, and
/// [`Session::attach`](crate::Session::attach) takes it back. `Debug` does not print the
/// secret.
#[derive(Clone, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub struct SessionKey {
    id: String,
    secret: String,
}

impl SessionKey {
    /// The key of session `id` with its `secret` (as creating it answered them).
    pub fn new(id: impl Into<String>, secret: impl Into<String>) -> Self {
        Self { id: id.into(), secret: secret.into() }
    }

    /// The session id.
    pub fn id(&self) -> &str {
        &self.id
    }

    /// The session's secret (64 hex digits), sent as `x-session-secret` (gRPC metadata) or
    /// `X-Session-Secret` (REST header).
    pub fn secret(&self) -> &str {
        &self.secret
    }
}

impl std::fmt::Debug for SessionKey {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        // Never print the secret itself.
        f.debug_struct("SessionKey").field("id", &self.id).field("secret", &"<redacted>").finish()
    }
}

/// A session just created: its key (the only time the server gives the secret) and its
/// description.
#[derive(Debug, Clone, PartialEq)]
pub struct NewSession {
    /// The id and secret every later call on the session needs.
    pub key: SessionKey,
    /// The session as created.
    pub info: SessionInfo,
}

/// A controller session as the server describes it (never with its secret).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SessionInfo {
    /// Session id (32 hex digits, after `NAME.` when the server has an instance name).
    pub id: String,
    /// The index the next step must carry.
    pub next_k: u64,
    /// Seconds since the session was last used.
    pub idle_s: f64,
    /// Control law.
    pub kind: ControllerKind,
    /// Estimator.
    pub estimator: Estimator,
    /// Sampling time (s).
    pub ts: f64,
    /// Prediction horizon (steps).
    pub ny: u32,
    /// Control horizon (steps).
    pub nu: u32,
    /// Setpoint of steps without a reference.
    pub reference: [f64; 8],
    /// Step time budget (µs), if any.
    pub deadline_us: Option<f64>,
    /// Status of the last step; `None` before the first.
    pub last_status: Option<Status>,
    /// The effective controller settings as the mission JSON's `controller` object.
    pub controller: serde_json::Value,
}

/// What one step tracks.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Reference {
    /// One output vector for the whole horizon.
    Setpoint([f64; 8]),
    /// Output vectors for steps k+1, k+2, …; shorter than the horizon holds its last row.
    Preview(Vec<[f64; 8]>),
}

/// One controller step.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StepRequest {
    /// The session stepped, with its secret.
    pub session: SessionKey,
    /// Step index: 0, 1, 2, … Retrying one of the last 64 answered indices answers that
    /// step's reply again; any other index is [`Error::Conflict`].
    pub k: u64,
    /// Measured outputs `[x y z ψ θ φ α β]` (m, rad).
    pub outputs: [f64; 8],
    /// Measured full state; required by [`Estimator::FullState`], ignored otherwise.
    pub state: Option<[f64; 16]>,
    /// What to track; `None` is the session's setpoint.
    pub reference: Option<Reference>,
    /// Bounds for this step's horizon in place of the session's; `None` keeps them.
    pub bounds: Option<StepBounds>,
}

/// One horizon step's bounds of one kind: one entry per channel, `None` keeping the session's
/// bound there; an empty side keeps every channel's. Only a side the session already bounds
/// can be moved (its QP has rows only for those); the server names any other.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct BoundValues {
    /// Lower bounds.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub lower: Vec<Option<f64>>,
    /// Upper bounds.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub upper: Vec<Option<f64>>,
}

impl BoundValues {
    /// Upper bounds only, every channel given.
    pub fn upper(upper: &[f64]) -> Self {
        Self { lower: Vec::new(), upper: upper.iter().map(|v| Some(*v)).collect() }
    }
}

/// Bound overrides for one step's horizon (docs/model.md §8): row i of `outputs` (8 channels)
/// and `states` (16) holds at k+1+i, of `inputs` (4, absolute) at k+i; a shorter list holds
/// its last row, an empty one keeps the session's bounds of that kind.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct StepBounds {
    /// Output bounds `[x y z ψ θ φ α β]` per horizon step.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub outputs: Vec<BoundValues>,
    /// State bounds per horizon step.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub states: Vec<BoundValues>,
    /// Input bounds `[u1 τψ τθ τφ]` per horizon step.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub inputs: Vec<BoundValues>,
}

impl StepBounds {
    /// Refuses a bound given as NaN or ±inf before it is sent: JSON would carry it as `null`
    /// (the session's bound) and gRPC as a number the server refuses, so the two transports
    /// would differ. Leave a side `None` to keep the session's bound.
    pub(crate) fn check(&self) -> Result<()> {
        for (kind, rows) in [("outputs", &self.outputs), ("states", &self.states), ("inputs", &self.inputs)] {
            for (i, row) in rows.iter().enumerate() {
                for (side, values) in [("lower", &row.lower), ("upper", &row.upper)] {
                    if let Some((j, v)) = values.iter().enumerate().find_map(|(j, v)| v.filter(|v| !v.is_finite()).map(|v| (j, v))) {
                        return Err(Error::invalid(
                            format!("bounds.{kind}[{i}].{side}[{j}]"),
                            format!("expected a finite bound, or None for the session's, got {v}"),
                        ));
                    }
                }
            }
        }
        Ok(())
    }
}

impl StepRequest {
    /// Step `k` of the session `key` opens, with these outputs, no state, the session's
    /// setpoint and bounds.
    pub fn new(key: &SessionKey, k: u64, outputs: [f64; 8]) -> Self {
        Self { session: key.clone(), k, outputs, state: None, reference: None, bounds: None }
    }

    /// The same step with these bounds over its horizon.
    pub fn with_bounds(mut self, bounds: StepBounds) -> Self {
        self.bounds = Some(bounds);
        self
    }

    /// The same step carrying the measured full state.
    pub fn with_state(mut self, state: [f64; 16]) -> Self {
        self.state = Some(state);
        self
    }

    /// The same step tracking `reference`.
    pub fn with_reference(mut self, reference: Reference) -> Self {
        self.reference = Some(reference);
        self
    }
}

/// The answer to a step: the input to apply, with diagnostics.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StepReply {
    /// The step index answered.
    pub k: u64,
    /// Absolute input `[u1 τψ τθ τφ]` (N, N·m) to hold until the next step.
    #[serde(deserialize_with = "num::arr")]
    pub u: [f64; 4],
    /// Body-frame torques `[τp τq τr]` (N·m).
    #[serde(deserialize_with = "num::arr")]
    pub body_torques: [f64; 3],
    /// What became of the step.
    pub status: Status,
    /// Output-disturbance estimate (independent-model estimator; zero otherwise).
    #[serde(deserialize_with = "num::arr")]
    pub d_hat: [f64; 8],
    /// What computed the input: `closed-form`, `active-set`, `clarabel`, `lqr`, `nonlinear` or
    /// `fallback`.
    pub path: String,
    /// QP iterations (0 for closed forms).
    pub iterations: u32,
    /// Wall time of the controller's computation (µs).
    #[serde(deserialize_with = "num::f64")]
    pub solve_time_us: f64,
    /// Constraints active at the optimum, `kind.channel.side@step`.
    pub active_constraints: Vec<String>,
    /// Softened channels with their slack size.
    pub slacks: BTreeMap<String, f64>,
    /// The applied move Δu.
    #[serde(deserialize_with = "num::arr")]
    pub du: [f64; 4],
    /// Which model's MPC design computed the step: 0 for the controller's own cable, `k` for
    /// the k-th further cable of its Kalman bank (`KalmanSettings::cable_bank`'s factors in
    /// order, a factor of 1 left out). 0 from a server that does not report it.
    #[serde(default)]
    pub model_in_use: u32,
    /// With the Kalman filter's cable bank, each model's weight in this step's estimate (own
    /// cable first; they sum to 1); empty otherwise.
    #[serde(default)]
    pub model_weights: Vec<f64>,
    /// The torque adaptation's ratio per axis `[ψ θ φ]` that divided this step's torques: how
    /// many times more strongly the vehicle seems to answer a torque than the controller's
    /// model. Ones without the adaptation, and from a server that does not report it.
    #[serde(default = "ones")]
    pub torque_gain: [f64; 3],
    /// The position sensor noise σ `[x y z]` (m) the controller has learnt from its filter's
    /// residuals after this step (`controller.kalman.estimate_noise`). Zeros without the
    /// estimate, before it has evidence of hover, in calm air, and from a server that does not
    /// report it.
    #[serde(default)]
    pub learnt_noise: [f64; 3],
}

fn ones() -> [f64; 3] {
    [1.0; 3]
}

/// Where a sweep stands.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub struct SweepProgress {
    /// Missions finished.
    pub done: u64,
    /// Missions in the sweep.
    pub total: u64,
}

// ---------------------------------------------------------------------------------------------
// Mission results (the server's result document)
// ---------------------------------------------------------------------------------------------

/// How a mission ended.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case")]
pub enum Termination {
    /// Ran the full duration.
    Completed,
    /// The plant could not be integrated further (payload lost, attitude singularity).
    PlantError {
        /// What happened, and when.
        message: String,
    },
    /// The controller returned an error or a non-finite input.
    PolicyError {
        /// What happened, and when.
        message: String,
    },
    /// The vehicle was lost: a swing beyond π/2 or a position far outside the mission's box.
    Diverged {
        /// What happened, and when.
        message: String,
    },
}

/// Largest swing magnitudes (rad).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Swing {
    /// max |α| (rad).
    #[serde(deserialize_with = "num::f64")]
    pub alpha: f64,
    /// max |β| (rad).
    #[serde(deserialize_with = "num::f64")]
    pub beta: f64,
}

/// Settling time per signal (s); `None` when it never settled.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Settling {
    /// x (s).
    pub x: Option<f64>,
    /// y (s).
    pub y: Option<f64>,
    /// z (s).
    pub z: Option<f64>,
    /// α below the swing threshold from this time on (s).
    pub alpha: Option<f64>,
    /// β below the swing threshold from this time on (s).
    pub beta: Option<f64>,
}

/// One number per position axis (m).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Xyz {
    /// x (m).
    #[serde(deserialize_with = "num::f64")]
    pub x: f64,
    /// y (m).
    #[serde(deserialize_with = "num::f64")]
    pub y: f64,
    /// z (m).
    #[serde(deserialize_with = "num::f64")]
    pub z: f64,
}

/// How far the outputs left the bounds they were judged against.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Violation {
    /// Largest single excess (m or rad).
    #[serde(deserialize_with = "num::f64")]
    pub max: f64,
    /// Time integral of the summed excesses (m·s or rad·s).
    #[serde(deserialize_with = "num::f64")]
    pub integral: f64,
}

/// Extremes of the applied inputs.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Peaks {
    /// Largest thrust u1 (N).
    #[serde(deserialize_with = "num::f64")]
    pub thrust_max: f64,
    /// Smallest thrust u1 (N).
    #[serde(deserialize_with = "num::f64")]
    pub thrust_min: f64,
    /// Largest |τ| per channel `[τψ τθ τφ]` (N·m).
    #[serde(deserialize_with = "num::arr")]
    pub torque_max: [f64; 3],
}

/// Iterations per controller sample.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Iterations {
    /// Mean.
    #[serde(deserialize_with = "num::f64")]
    pub mean: f64,
    /// Most in one sample.
    pub max: u32,
}

/// Step computation time per sample (µs).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SolveTimes {
    /// Median (µs).
    #[serde(deserialize_with = "num::f64")]
    pub p50: f64,
    /// 99th percentile (µs).
    #[serde(deserialize_with = "num::f64")]
    pub p99: f64,
    /// Longest (µs).
    #[serde(deserialize_with = "num::f64")]
    pub max: f64,
    /// Mean (µs).
    #[serde(deserialize_with = "num::f64")]
    pub mean: f64,
}

/// What the controller reported about its solves.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SolverStats {
    /// Controller samples taken.
    pub samples: u64,
    /// How often each status occurred, by its wire name.
    pub status_counts: BTreeMap<String, u64>,
    /// Samples whose input was a fallback.
    pub failures: u64,
    /// Solver iterations per sample.
    pub iterations: Iterations,
    /// Step computation time per sample.
    pub solve_time_us: SolveTimes,
}

/// What a mission is judged by (docs/model.md §6).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Metrics {
    /// Running cost `Σ (y−r)ᵀQ(y−r) + ΔuᵀRΔu` over controller samples.
    #[serde(deserialize_with = "num::f64")]
    pub cost: f64,
    /// Largest |α| and |β|.
    pub max_swing: Swing,
    /// Settling times.
    pub settling_time: Settling,
    /// Overshoot of each position past its final reference (m, ≥ 0).
    pub overshoot: Xyz,
    /// Output-bound violation.
    pub constraint_violation: Violation,
    /// Input extremes.
    pub peaks: Peaks,
    /// Solver statistics.
    pub solver: SolverStats,
}

/// The plant trajectory, column by column (every list has one entry per time).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Trajectory {
    /// Times (s).
    #[serde(deserialize_with = "num::vec")]
    pub t: Vec<f64>,
    /// True outputs at each time.
    #[serde(deserialize_with = "num::rows")]
    pub outputs: Vec<[f64; 8]>,
    /// Inputs held from each time on.
    #[serde(deserialize_with = "num::rows")]
    pub inputs: Vec<[f64; 4]>,
    /// True states at each time.
    #[serde(deserialize_with = "num::rows")]
    pub states: Vec<[f64; 16]>,
    /// References at each time.
    #[serde(deserialize_with = "num::rows")]
    pub references: Vec<[f64; 8]>,
}

impl Trajectory {
    /// Number of recorded times.
    pub fn len(&self) -> usize {
        self.t.len()
    }

    /// Whether nothing was recorded.
    pub fn is_empty(&self) -> bool {
        self.t.is_empty()
    }
}

/// One controller sample of a mission.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Sample {
    /// Sample index from 0.
    pub k: u64,
    /// Sample time (s).
    #[serde(deserialize_with = "num::f64")]
    pub t: f64,
    /// Input chosen.
    #[serde(deserialize_with = "num::arr")]
    pub u: [f64; 4],
    /// Outputs the controller observed (with measurement noise).
    #[serde(deserialize_with = "num::arr")]
    pub measured: [f64; 8],
    /// What became of the step.
    pub status: Status,
    /// Step computation time (µs).
    #[serde(deserialize_with = "num::f64")]
    pub solve_time_us: f64,
    /// Solver iterations.
    pub iterations: u32,
    /// Whether the input was a fallback.
    pub failed: bool,
    /// Which model's MPC design computed the input: 0 for the controller's own cable, `k` for
    /// the k-th further cable of its Kalman bank, as in a step's diagnostics. 0 from a server
    /// that does not report it.
    #[serde(default)]
    pub model_in_use: u32,
    /// The torque adaptation's ratio per axis `[ψ θ φ]` that divided this sample's torques
    /// (as [`StepReply::torque_gain`]). Ones without the adaptation, and from a server that
    /// does not report it.
    #[serde(default = "ones")]
    pub torque_gain: [f64; 3],
    /// The position sensor noise σ `[x y z]` (m) the controller had learnt after this sample
    /// (as [`StepReply::learnt_noise`]). Zeros from a server that does not report it.
    #[serde(default)]
    pub learnt_noise: [f64; 3],
}

/// Lower and upper bound per output (m, rad); `None` where that side is unbounded.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct OutputBounds {
    /// Lower bounds.
    pub lower: [Option<f64>; 8],
    /// Upper bounds.
    pub upper: [Option<f64>; 8],
}

/// Where the cable went slack: for the rigid rod and rigid links, where the tension the model
/// implies at the vehicle fell to zero or below; for elastic links, where a link did not pull.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct CableReport {
    /// Smallest tension over the mission (N); the hanging payload alone gives `m g`.
    #[serde(deserialize_with = "num::f64")]
    pub min_tension: f64,
    /// Total time slack (s).
    #[serde(deserialize_with = "num::f64")]
    pub slack_time: f64,
    /// The slack intervals `[start, end]` (s), in order, at most 100.
    pub slack_intervals: Vec<[f64; 2]>,
}

/// One flown mission: the server's result document, the same over both transports.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MissionResult {
    /// Control law that flew it.
    pub controller: ControllerKind,
    /// Estimator it used.
    pub estimator: Estimator,
    /// How the mission ended.
    pub termination: Termination,
    /// Time of the last valid plant state (s); the duration when completed.
    #[serde(deserialize_with = "num::f64")]
    pub end_time: f64,
    /// What the mission is judged by.
    pub metrics: Metrics,
    /// The plant trajectory, decimated by the mission's `record_every`.
    pub trajectory: Trajectory,
    /// One record per controller sample.
    pub samples: Vec<Sample>,
    /// Last valid plant state.
    #[serde(deserialize_with = "num::arr")]
    pub final_state: [f64; 16],
    /// The output bounds the violation metrics were judged against.
    pub bounds: OutputBounds,
    /// Cable tension and slack (zeros from a server that predates the report).
    #[serde(default)]
    pub cable: CableReport,
}

impl MissionResult {
    /// A result document (JSON text) as the server writes it, checked for equal-length
    /// trajectory columns.
    pub fn from_json(text: &[u8]) -> Result<Self> {
        let r: Self = serde_json::from_slice(text).map_err(|e| {
            Error::protocol("a mission result document", format!("{e} in {}", crate::error::snippet(text)))
        })?;
        r.checked()
    }

    /// A result document already parsed as JSON.
    pub(crate) fn from_value(v: serde_json::Value) -> Result<Self> {
        let r: Self =
            serde_json::from_value(v).map_err(|e| Error::protocol("a mission result document", e.to_string()))?;
        r.checked()
    }

    fn checked(self) -> Result<Self> {
        let tr = &self.trajectory;
        let n = tr.t.len();
        for (name, len) in [
            ("outputs", tr.outputs.len()),
            ("inputs", tr.inputs.len()),
            ("states", tr.states.len()),
            ("references", tr.references.len()),
        ] {
            if len != n {
                return Err(Error::protocol(
                    format!("trajectory.{name} to have one row per time ({n})"),
                    format!("{len} rows"),
                ));
            }
        }
        Ok(self)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_do_not_print_their_secret() {
        let key = SessionKey::new("ab12", "f00d");
        let shown = format!("{key:?} {:?}", StepRequest::new(&key, 0, [0.0; 8]));
        assert!(shown.contains("ab12") && !shown.contains("f00d"), "{shown}");
        let json = serde_json::to_value(&key).unwrap();
        assert_eq!(json, serde_json::json!({"id": "ab12", "secret": "f00d"}));
        assert_eq!(serde_json::from_value::<SessionKey>(json).unwrap(), key);
    }

    #[test]
    fn names_round_trip() {
        for s in Status::ALL {
            assert_eq!(Status::from_wire("status", s.as_str()).unwrap(), *s);
            assert_eq!(serde_json::to_value(s).unwrap(), s.as_str());
        }
        assert_eq!(Estimator::FullState.as_str(), "full-state");
        let e = Status::from_wire("status", "great").unwrap_err();
        assert!(e.to_string().contains("one of optimal, softened"), "{e}");
        assert!(e.to_string().contains("`great`"), "{e}");
    }

    #[test]
    fn configs_serialize_as_the_mission_json() {
        let mut c = SessionConfig::with_estimator(Estimator::FullState);
        c.controller.constraints = Some(Constraints {
            outputs: Some(Bounds { lower: Some(vec![f64::NEG_INFINITY, 0.0]), upper: None, soft: Some(true) }),
            ..Constraints::default()
        });
        let v = serde_json::to_value(&c).unwrap();
        assert_eq!(v["controller"]["estimator"], "full-state");
        assert!(v["controller"]["constraints"]["outputs"]["lower"][0].is_null(), "an infinity is unbounded: null");
        assert!(v.get("reference").is_none());
        assert!(c.controller.check().is_ok());
        c.controller.constraints.as_mut().unwrap().outputs.as_mut().unwrap().lower = Some(vec![0.0, f64::NAN]);
        assert_eq!(c.controller.check().unwrap_err().field(), Some("controller.constraints.outputs.lower[1]"));
    }

    #[test]
    fn results_read_null_as_nan_and_check_rows() {
        let doc = serde_json::json!({
            "controller": "mpc", "estimator": "kalman", "termination": {"kind": "completed"},
            "end_time": 1.0,
            "metrics": {"cost": null, "max_swing": {"alpha": 0.1, "beta": 0.2},
                "settling_time": {"x": 1.0, "y": null, "z": null, "alpha": null, "beta": null},
                "overshoot": {"x": 0, "y": 0, "z": 0}, "constraint_violation": {"max": 0, "integral": 0},
                "peaks": {"thrust_max": 5, "thrust_min": 4, "torque_max": [0, 0, 0]},
                "solver": {"samples": 1, "status_counts": {"optimal": 1}, "failures": 0,
                    "iterations": {"mean": 1, "max": 1}, "solve_time_us": {"p50": 1, "p99": 1, "max": 1, "mean": 1}}},
            "trajectory": {"t": [0.0], "outputs": [[0,0,0,0,0,0,0,0]], "inputs": [[4.2,0,0,0]],
                "states": [[0,0,0,0,0,0,0,0,0,0,0,0,0,0,0,0]], "references": [[1,2,3,0,0,0,0,0]]},
            "samples": [], "final_state": [0,0,0,0,0,0,0,0,0,0,0,0,0,0,0,0],
            "bounds": {"lower": [0, null, null, null, null, null, null, null], "upper": [1, null, null, null, null, null, null, null]},
            "some_future_field": true
        });
        let r = MissionResult::from_value(doc.clone()).unwrap();
        assert!(r.metrics.cost.is_nan());
        assert_eq!(r.trajectory.len(), 1);
        assert_eq!(r.bounds.lower[0], Some(0.0));
        let mut short = doc;
        short["trajectory"]["inputs"] = serde_json::json!([]);
        let e = MissionResult::from_value(short).unwrap_err();
        assert!(matches!(e, Error::Protocol { .. }), "{e}");
        let text = serde_json::to_vec(&r).unwrap();
        let back = MissionResult::from_json(&text).unwrap();
        assert_eq!(back.trajectory, r.trajectory);
    }
}
