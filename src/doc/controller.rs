//! The mission document's controller: presets, the law and estimator by name, weights, constraints, the Kalman design; into `Settings` through `mpc::SettingsBuilder`.

use serde::{Deserialize, Serialize};

use crate::model::{Coefficients, FieldPath, Output, Params, NY};
use crate::mpc::{
    Bounds, BoundsPatch, CableBank, ControllerKind, EstimatorKind, KalmanPrediction, KalmanSettings, Preset, Settings,
    SettingsBuilder, SoftPenalty, SolverKind, TorqueAdaptation, DEFAULT_TORQUE_ADAPTATION, MAX_CABLE_BANK,
};
use crate::service::{ServiceError, SessionConfig};

use super::path::{fixed, inputs_of, outputs_of, InputError};
use super::strict::{named, object};

/// Physical parameters (paper Table 1); each must be finite and > 0. A missing field keeps
/// its base value: the paper's for `plant`, the plant's for `controller.params`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, expecting = "an object of physical parameters")]
pub struct ParamsDoc {
    /// Quadrotor mass M (kg). Default 0.4.
    pub quad_mass: Option<f64>,
    /// Payload mass m (kg). Default 0.03.
    pub payload_mass: Option<f64>,
    /// Arm length d (m); sets the default torque bounds. Default 0.1.
    pub arm_length: Option<f64>,
    /// Cable length l (m). Default 0.35.
    pub cable_length: Option<f64>,
    /// Gravity g (m/s²). Default 9.8.
    pub gravity: Option<f64>,
    /// Moment of inertia about body x, Ix (kg·m²). Default 1.77e-3.
    pub ix: Option<f64>,
    /// Moment of inertia about body y, Iy (kg·m²). Default 1.77e-3.
    pub iy: Option<f64>,
    /// Moment of inertia about body z, Iz (kg·m²). Default 3.54e-3.
    pub iz: Option<f64>,
    /// Payload moment of inertia Ip (kg·m²). Default 1e-6.
    pub ip: Option<f64>,
}

/// The controller. Fields given override the preset; defaults below are the `tuned` preset's
/// (the `paper` preset differs in `ny` = 10, `estimator` = `independent-model`, no tightening).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, expecting = "a controller object")]
pub struct ControllerDoc {
    /// Base settings, `"tuned"` or `"paper"`. Default `"tuned"`.
    #[serde(default, with = "named", skip_serializing_if = "Option::is_none")]
    pub preset: Option<Preset>,
    /// Control law: `"mpc"`, `"mpc-unconstrained"`, `"lqr"` or `"nonlinear"` (the geometric
    /// anti-swing law, which runs at `ts` = 0.01 s unless `ts` is given). Default `"mpc"`.
    #[serde(default, with = "named")]
    pub kind: Option<ControllerKind>,
    /// First-order lag τ (s) of each actuator `[u1 τψ τθ τφ]` that the controller models, 4
    /// numbers in [0, 10]. Default: `[0.01, 0.01, 0.01, 0.01]` with the offset-free Kalman
    /// filter of the `tuned` preset (an assumed lag, for rotors that lag by an amount nobody
    /// said), `[0, 0, 0, 0]` with any other estimator and in the `paper` preset. Set it to the
    /// plant's `actuator_lag` when the rotors are known to lag, and to zeros when they act at
    /// once. A value given is kept whatever the estimator: switching a printed default document
    /// to `"full-state"`, set it to zeros as well.
    pub actuator_lag: Option<Vec<f64>>,
    /// State source: `"independent-model"`, `"full-state"` or `"kalman"`. Default `"kalman"`
    /// (`"independent-model"` in the paper preset).
    #[serde(default, with = "named")]
    pub estimator: Option<EstimatorKind>,
    /// QP path: `"auto"`, `"clarabel"` or `"active-set"`. Default `"auto"`.
    #[serde(default, with = "named")]
    pub solver: Option<SolverKind>,
    /// Sampling time Ts (s), > 0 and a multiple of `dt`. Default 0.1.
    pub ts: Option<f64>,
    /// Prediction horizon (steps), 1 ..= 200. Default 15 (10 in the paper preset).
    pub ny: Option<usize>,
    /// Control horizon (steps), 1 ..= ny. Default 3.
    pub nu: Option<usize>,
    /// Output weights, diagonal of Q, 8 numbers ≥ 0. Default all 1.
    pub q: Option<Vec<f64>>,
    /// Input-move weights, diagonal of R, 4 numbers > 0. Default all 1e-5.
    pub r: Option<Vec<f64>>,
    /// The controller's model parameters. Absent or `null`: the plant's. Given fields override
    /// the plant's values, which makes a model mismatch.
    #[serde(default, deserialize_with = "object")]
    pub params: Option<ParamsDoc>,
    /// Linear-model coefficients, `"derived"` or `"paper"`. Default `"derived"`.
    #[serde(default, with = "named")]
    pub coefficients: Option<Coefficients>,
    /// Constraint bounds; each kind and side given overrides the preset's.
    #[serde(default, deserialize_with = "object")]
    pub constraints: Option<ConstraintsDoc>,
    /// Fraction by which each finite output bound is tightened inside the controller, 8
    /// numbers in [0, 1). Default 0.05 on α and β, 0 elsewhere (all 0 in the paper preset).
    pub tightening: Option<Vec<f64>>,
    /// Soft-constraint penalty. Defaults in [`PenaltyDoc`].
    #[serde(default, deserialize_with = "object")]
    pub penalty: Option<PenaltyDoc>,
    /// A second model on which the swing bounds must also hold (robust to a payload that is not
    /// the model's). Defaults in [`ScenarioDoc`].
    #[serde(default, deserialize_with = "object")]
    pub scenario: Option<ScenarioDoc>,
    /// Kalman filter design (used with `estimator` = `"kalman"`). Defaults in [`KalmanDoc`].
    #[serde(default, deserialize_with = "object")]
    pub kalman: Option<KalmanDoc>,
    /// Online adaptation of the torques to the vehicle's inertia (the constrained MPC only).
    /// Defaults in [`TorqueAdaptationDoc`].
    #[serde(default, deserialize_with = "object")]
    pub torque_adaptation: Option<TorqueAdaptationDoc>,
    /// Iteration limit of the QP solver, 1 ..= 10000. Default 200.
    pub max_iter: Option<u32>,
    /// Clip the baselines' inputs to the input bounds (actuator saturation). Default true.
    pub saturate_baselines: Option<bool>,
}

/// The four constraint kinds (paper eq. 30–32). A kind left out keeps the preset's bounds.
///
/// Preset bounds: `outputs` the paper scenario's, soft: 0 ≤ x ≤ 1, 0 ≤ y ≤ 2, 0 ≤ z ≤ 3,
/// |α| ≤ 0.1047, |β| ≤ 0.1745, ψ θ φ unbounded; `states` none (soft); `inputs` hard,
/// 0 ≤ u1 ≤ 2(M+m)g, |τθ|, |τφ| ≤ d·u1_max/4, |τψ| ≤ that/4, computed from the controller's
/// `params`; `rates` none (hard).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, expecting = "a constraints object")]
pub struct ConstraintsDoc {
    /// Bounds on the predicted outputs (8 channels; m, rad).
    #[serde(default, deserialize_with = "object")]
    pub outputs: Option<BoundsDoc>,
    /// Bounds on the predicted states (16 channels; SI).
    #[serde(default, deserialize_with = "object")]
    pub states: Option<BoundsDoc>,
    /// Bounds on the absolute inputs (4 channels; N, N·m).
    #[serde(default, deserialize_with = "object")]
    pub inputs: Option<BoundsDoc>,
    /// Bounds on the input moves Δu per sample (4 channels; N, N·m).
    #[serde(default, deserialize_with = "object")]
    pub rates: Option<BoundsDoc>,
}

/// Per-channel bounds of one constraint kind; `null` entries are unbounded on that side.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, expecting = "a bounds object {lower, upper, soft}")]
pub struct BoundsDoc {
    /// Lower bounds, one per channel, number or `null` (no bound). Default: the preset's.
    pub lower: Option<Vec<Option<f64>>>,
    /// Upper bounds, one per channel, number or `null` (no bound). Default: the preset's.
    pub upper: Option<Vec<Option<f64>>>,
    /// Soft (slack with an exact penalty) or hard. Default: the preset's.
    pub soft: Option<bool>,
}

/// Exact penalty on soft-constraint slacks: `linear·ε + ½·quadratic·ε²`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, expecting = "a penalty object {linear, quadratic}")]
pub struct PenaltyDoc {
    /// L1 weight, > 0. Default 1e5.
    pub linear: Option<f64>,
    /// Quadratic weight, > 0. Default 100.
    pub quadratic: Option<f64>,
    /// Per-output factor on the L1 weight, 8 numbers > 0: the priority of the bounds when not
    /// all can hold. Default `[1e-4, 1e-4, 1e-4, 1, 1, 1, 1, 1]` (the position box gives
    /// before the swing bounds); the `paper` preset uses 1 for all.
    pub scale: Option<Vec<f64>>,
}

/// The swing-bound scenario: the controller's own parameters with the cable length and the
/// payload mass scaled by these factors, each in [0.2, 5]. The QP bounds the swing predicted by
/// this model as well as the nominal one. Default `{"cable_length": 1.4, "payload_mass": 1}`
/// (a cable 40 % longer than the model's); factors 1 and 1 switch it off, as in the `paper`
/// preset. It applies with the offset-free Kalman filter (the default estimator); the other
/// estimators ignore it. See docs/robustness.md.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, expecting = "a scenario object {cable_length, payload_mass}")]
pub struct ScenarioDoc {
    /// Factor on the controller's cable length. Default 1.4.
    pub cable_length: Option<f64>,
    /// Factor on the controller's payload mass. Default 1.
    pub payload_mass: Option<f64>,
}

/// The torque adaptation: per attitude axis, the controller learns from the measured angles
/// how many times more strongly the vehicle answers a torque than its model (an inertia that is
/// not the model's) and divides the torques by that ratio, held in [0.4, 2.5]. On by default
/// with the constrained MPC (off in the `paper` preset and with `"independent-model"`); the
/// other laws ignore it. See docs/robustness.md, "The vehicle's inertia, learnt".
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, expecting = "a torque_adaptation object {enabled, prior, forgetting}")]
pub struct TorqueAdaptationDoc {
    /// On or off. Default: on in the `tuned` preset (except with `"independent-model"`), off in
    /// the `paper` preset; on when `prior` or `forgetting` is given.
    pub enabled: Option<bool>,
    /// Weight of the prior that the vehicle is the model's (rad² of the angle's second
    /// difference), > 0; larger believes a different vehicle more slowly. Default 0.03.
    pub prior: Option<f64>,
    /// Forgetting factor per sample, in [0.5, 1]. Default 0.99.
    pub forgetting: Option<f64>,
}

/// Kalman filter design (docs/model.md §5).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, expecting = "a kalman object")]
pub struct KalmanDoc {
    /// Weight q of the input-channel process noise `q·B_d B_dᵀ`, > 0. Default 1e-6.
    pub process: Option<f64>,
    /// Identity added to the process noise, > 0. Default 1e-6.
    pub identity: Option<f64>,
    /// Measurement noise variance floor on every output (what the model misses), > 0.
    /// Default 5e-5.
    pub measurement: Option<f64>,
    /// Sensor noise standard deviation per output, 8 numbers in [0, 1000] (m, rad); its square
    /// is added to `measurement`. Default: the mission's `noise.outputs` (0 without noise).
    pub noise_std: Option<Vec<f64>>,
    /// Constant generalized-force disturbance states (offset-free under steady forces and
    /// payload mismatch). Default true.
    pub disturbance_states: Option<bool>,
    /// Process noise variance of the disturbance states, > 0. Default 0.04.
    pub disturbance: Option<f64>,
    /// Per-coordinate factor on `disturbance`, 8 numbers ≥ 0 `[x y z ψ θ φ α β]`. Default
    /// `[1, 1, 1, 1e-4, 1e-4, 1e-4, 1, 1]` (forces move fast, attitude torques slowly).
    pub disturbance_scale: Option<Vec<f64>>,
    /// Per position coordinate, 3 numbers ≥ 0 `[x y z]` (m): the stated position noise
    /// (`noise_std`) at which that coordinate's force is learnt at half the rate (its random
    /// walk divided by `1 + (σ / noise_reference)²`), so that noise is not read as force; 0
    /// ignores the noise. Default `[0.002, 0.002, 0.00016]` (at 5 mm of noise the vertical
    /// force is learnt at a thousandth of the rate, the horizontal ones at a seventh).
    pub noise_reference: Option<Vec<f64>>,
    /// Per position coordinate, 3 numbers in [0, 1e6] `[x y z]` ((m/s²)²): how unsure the
    /// filter is of that coordinate's force when it starts. The first samples then learn a
    /// force present from the start (a wind blowing) fast, with the time-varying gains that
    /// follow, before the steady-state rate takes over (docs/robustness.md, "The forces of the
    /// start"); 0 everywhere: the steady-state gain from the first sample. Default `[3, 3, 0]`.
    pub initial_disturbance: Option<Vec<f64>>,
    /// Learn the position sensor noise from the filter's residuals while hovering, and hold
    /// the position box and pick the filter's z gain as for stated noise of that size where it
    /// exceeds `noise_std` (docs/robustness.md, "Noise the controller is not told of"); until
    /// the vehicle has hovered, with no z noise stated, the z gain assumes 2 mm of it
    /// (docs/robustness.md, "Before the noise is heard"). Default true.
    pub estimate_noise: Option<bool>,
    /// `"nonlinear"` (RK4 of the model over the sample) or `"linear"`. Default `"nonlinear"`.
    #[serde(default, with = "named")]
    pub prediction: Option<KalmanPrediction>,
    /// Cable lengths of further models the filter runs beside its own, as factors on the
    /// controller's cable length, each in [0.2, 5], at most 4: the estimate blends the models
    /// by how well each predicts the measurements, so a cable that is not the model's is
    /// learnt in flight; the predictive laws also hold an MPC design per shorter cable (factor
    /// below 1) and step with it once the evidence that it is the most likely is strong. Each
    /// costs a filter update per step (and a shorter one a design). Default `[0.6, 1.5]` (`[]` in
    /// the `paper` preset); `[]` or `[1]` (1 is the model's own cable): the one filter. The
    /// nonlinear law always runs the one filter (it reads the forces through its own model).
    pub cable_bank: Option<Vec<f64>>,
}

impl ParamsDoc {
    pub(super) fn apply(&self, p: &mut Params) {
        let fields = [
            (self.quad_mass, &mut p.quad_mass),
            (self.payload_mass, &mut p.payload_mass),
            (self.arm_length, &mut p.arm_length),
            (self.cable_length, &mut p.cable_length),
            (self.gravity, &mut p.gravity),
            (self.ix, &mut p.ix),
            (self.iy, &mut p.iy),
            (self.iz, &mut p.iz),
            (self.ip, &mut p.ip),
        ];
        for (given, slot) in fields {
            if let Some(v) = given {
                *slot = v;
            }
        }
    }

    /// The document of these parameters, every field given.
    pub fn full(p: &Params) -> Self {
        Self {
            quad_mass: Some(p.quad_mass),
            payload_mass: Some(p.payload_mass),
            arm_length: Some(p.arm_length),
            cable_length: Some(p.cable_length),
            gravity: Some(p.gravity),
            ix: Some(p.ix),
            iy: Some(p.iy),
            iz: Some(p.iz),
            ip: Some(p.ip),
        }
    }
}

impl BoundsDoc {
    /// The change this document asks for: `null` entries are unbounded on that side.
    fn patch<const N: usize>(&self, path: FieldPath, names: &str) -> Result<BoundsPatch<N>, InputError> {
        let side = |v: &Option<Vec<Option<f64>>>, key: &'static str, missing: f64| -> Result<Option<[f64; N]>, InputError> {
            let Some(v) = v else { return Ok(None) };
            if v.len() != N {
                return Err(InputError::expected(
                    path.clone().key(key),
                    format!("{N} entries, number or null ({names})"),
                    format!("{} entries", v.len()),
                ));
            }
            Ok(Some(std::array::from_fn(|i| v[i].unwrap_or(missing))))
        };
        Ok(BoundsPatch {
            lower: side(&self.lower, "lower", f64::NEG_INFINITY)?,
            upper: side(&self.upper, "upper", f64::INFINITY)?,
            soft: self.soft,
        })
    }

    fn full<const N: usize>(b: &Bounds<N>) -> Self {
        let finite = |v: f64| v.is_finite().then_some(v);
        Self {
            lower: Some(b.lower.iter().map(|&v| finite(v)).collect()),
            upper: Some(b.upper.iter().map(|&v| finite(v)).collect()),
            soft: Some(b.soft),
        }
    }
}

impl ControllerDoc {
    /// The complete document of `settings`, every field written out (`params` included): what
    /// both transports show as a session's effective controller.
    pub fn complete(settings: &Settings) -> Self {
        let mut doc = Self::full(settings, &settings.params);
        doc.params = Some(ParamsDoc::full(&settings.params));
        doc
    }

    /// The settings this document asks for, on top of the preset, with the model parameters
    /// starting from `plant`; checked by [`SettingsBuilder::build`], errors named by JSON path.
    pub fn to_settings(&self, plant: &Params) -> Result<Settings, InputError> {
        /// Applies a setter when the document gives the value.
        fn set<T>(b: SettingsBuilder, v: Option<T>, f: fn(SettingsBuilder, T) -> SettingsBuilder) -> SettingsBuilder {
            match v {
                Some(v) => f(b, v),
                None => b,
            }
        }
        let mut params = *plant;
        if let Some(p) = &self.params {
            p.apply(&mut params);
        }
        let outputs = |path: &'static str, v: &Option<Vec<f64>>| v.as_deref().map(|v| outputs_of(path, v)).transpose();
        let inputs = |path: &'static str, v: &Option<Vec<f64>>| v.as_deref().map(|v| inputs_of(path, v)).transpose();
        let mut b = Settings::builder(self.preset.unwrap_or_default()).params(params);
        b = set(b, self.kind, SettingsBuilder::kind);
        b = set(b, self.estimator, SettingsBuilder::estimator);
        b = set(b, self.solver, SettingsBuilder::solver);
        b = set(b, self.coefficients, SettingsBuilder::coefficients);
        b = set(b, self.ts, SettingsBuilder::ts);
        b = set(b, self.ny, SettingsBuilder::ny);
        b = set(b, self.nu, SettingsBuilder::nu);
        b = set(b, outputs("controller.q", &self.q)?, SettingsBuilder::q);
        b = set(b, inputs("controller.r", &self.r)?, SettingsBuilder::r);
        b = set(b, outputs("controller.tightening", &self.tightening)?, SettingsBuilder::tightening);
        b = set(b, inputs("controller.actuator_lag", &self.actuator_lag)?, SettingsBuilder::actuator_lag);
        if let Some(c) = &self.constraints {
            const INPUTS: &str = "u1, tau_psi, tau_theta, tau_phi";
            fn patch<const N: usize>(b: &Option<BoundsDoc>, kind: &'static str, names: &str) -> Result<Option<BoundsPatch<N>>, InputError> {
                b.as_ref().map(|b| b.patch(FieldPath::new("controller.constraints").key(kind), names)).transpose()
            }
            let outputs = patch(&c.outputs, "outputs", "x, y, z, psi, theta, phi, alpha, beta")?;
            b = set(b, outputs, SettingsBuilder::output_bounds);
            b = set(b, patch(&c.states, "states", "the 16 states")?, SettingsBuilder::state_bounds);
            b = set(b, patch(&c.inputs, "inputs", INPUTS)?, SettingsBuilder::input_bounds);
            b = set(b, patch(&c.rates, "rates", INPUTS)?, SettingsBuilder::rate_bounds);
        }
        if let Some(p) = &self.penalty {
            let scale = outputs("controller.penalty.scale", &p.scale)?;
            b = b.penalty(|s| {
                s.linear = p.linear.unwrap_or(s.linear);
                s.quadratic = p.quadratic.unwrap_or(s.quadratic);
                s.scale = scale.unwrap_or(s.scale);
            });
        }
        if let Some(d) = &self.scenario {
            b = b.scenario(d.cable_length, d.payload_mass);
        }
        if let Some(t) = &self.torque_adaptation {
            let base = Settings::from(self.preset.unwrap_or_default()).torque_adaptation;
            let on = t.enabled.unwrap_or(base.is_some() || t.prior.is_some() || t.forgetting.is_some());
            let values = base.unwrap_or(DEFAULT_TORQUE_ADAPTATION);
            let chosen = TorqueAdaptation {
                prior: t.prior.unwrap_or(values.prior),
                forgetting: t.forgetting.unwrap_or(values.forgetting),
            };
            b = b.torque_adaptation(on.then_some(chosen));
        }
        if let Some(k) = &self.kalman {
            let noise_std = outputs("controller.kalman.noise_std", &k.noise_std)?;
            let disturbance_scale = outputs("controller.kalman.disturbance_scale", &k.disturbance_scale)?;
            let noise_reference = k
                .noise_reference
                .as_deref()
                .map(|v| fixed::<3>("controller.kalman.noise_reference", v, "x, y, z"))
                .transpose()?;
            let initial_disturbance = k
                .initial_disturbance
                .as_deref()
                .map(|v| fixed::<3>("controller.kalman.initial_disturbance", v, "x, y, z"))
                .transpose()?;
            let cable_bank = k
                .cable_bank
                .as_deref()
                .map(|v| {
                    CableBank::new(v).ok_or_else(|| {
                        InputError::new(
                            "controller.kalman.cable_bank",
                            format!("expected at most {MAX_CABLE_BANK} cable-length factors, got {}", v.len()),
                        )
                    })
                })
                .transpose()?;
            b = b.kalman(|d| {
                d.process = k.process.unwrap_or(d.process);
                d.identity = k.identity.unwrap_or(d.identity);
                d.measurement = k.measurement.unwrap_or(d.measurement);
                d.disturbance_states = k.disturbance_states.unwrap_or(d.disturbance_states);
                d.disturbance = k.disturbance.unwrap_or(d.disturbance);
                d.noise_std = noise_std.unwrap_or(d.noise_std);
                d.disturbance_scale = disturbance_scale.unwrap_or(d.disturbance_scale);
                d.noise_reference = noise_reference.unwrap_or(d.noise_reference);
                d.initial_disturbance = initial_disturbance.unwrap_or(d.initial_disturbance);
                d.estimate_noise = k.estimate_noise.unwrap_or(d.estimate_noise);
                d.prediction = k.prediction.unwrap_or(d.prediction);
                d.cable_bank = cable_bank.unwrap_or(d.cable_bank);
            });
        }
        b = set(b, self.max_iter, SettingsBuilder::max_iter);
        b = set(b, self.saturate_baselines, SettingsBuilder::saturate_baselines);
        b.build().map_err(|e| ServiceError::Controller(e).into())
    }

    pub(super) fn full(s: &Settings, plant: &Params) -> Self {
        let SoftPenalty {
            linear,
            quadratic,
            scale,
        } = s.penalty;
        let KalmanSettings {
            process,
            identity,
            measurement,
            noise_std,
            disturbance_states,
            disturbance,
            disturbance_scale,
            noise_reference,
            initial_disturbance,
            estimate_noise,
            prediction,
            cable_bank,
        } = s.kalman;
        Self {
            preset: None,
            kind: Some(s.kind),
            estimator: Some(s.estimator),
            solver: Some(s.solver),
            ts: Some(s.ts),
            ny: Some(s.ny),
            nu: Some(s.nu),
            q: Some(s.q.to_vec()),
            r: Some(s.r.to_vec()),
            params: (s.params != *plant).then(|| ParamsDoc::full(&s.params)),
            coefficients: Some(s.coefficients),
            constraints: Some(ConstraintsDoc {
                outputs: Some(BoundsDoc::full(&s.constraints.outputs)),
                states: Some(BoundsDoc::full(&s.constraints.states)),
                inputs: Some(BoundsDoc::full(&s.constraints.inputs)),
                rates: Some(BoundsDoc::full(&s.constraints.rates)),
            }),
            tightening: Some(s.tightening.to_vec()),
            actuator_lag: Some(s.actuator_lag.to_vec()),
            penalty: Some(PenaltyDoc {
                linear: Some(linear),
                quadratic: Some(quadratic),
                scale: Some(scale.to_vec()),
            }),
            scenario: Some(ScenarioDoc {
                cable_length: Some(s.scenario.map_or(1.0, |c| c.cable_length)),
                payload_mass: Some(s.scenario.map_or(1.0, |c| c.payload_mass)),
            }),
            torque_adaptation: Some({
                let t = s.torque_adaptation.unwrap_or(DEFAULT_TORQUE_ADAPTATION);
                TorqueAdaptationDoc {
                    enabled: Some(s.torque_adaptation.is_some()),
                    prior: Some(t.prior),
                    forgetting: Some(t.forgetting),
                }
            }),
            kalman: Some(KalmanDoc {
                process: Some(process),
                identity: Some(identity),
                measurement: Some(measurement),
                noise_std: Some(noise_std.to_vec()),
                disturbance_states: Some(disturbance_states),
                disturbance: Some(disturbance),
                disturbance_scale: Some(disturbance_scale.to_vec()),
                noise_reference: Some(noise_reference.to_vec()),
                initial_disturbance: Some(initial_disturbance.to_vec()),
                estimate_noise: Some(estimate_noise),
                prediction: Some(prediction),
                cable_bank: Some(cable_bank.factors().to_vec()),
            }),
            max_iter: Some(s.max_iter),
            saturate_baselines: Some(s.saturate_baselines),
        }
    }
}

/// Longest step time budget a session accepts (µs): an hour. Anything longer is no deadline
/// at all, and the bound keeps the `Duration` in range.
pub const MAX_DEADLINE_US: f64 = 3.6e9;

/// The session a create request asks for, built the same way for both transports: the
/// controller document (a session's model starts from the paper's parameters, since there is
/// no plant to follow), an optional setpoint of 8 numbers and an optional step time budget.
/// The settings are checked again, fully, when the session builds its controller; the
/// setpoint's range is the service's check (it names `reference[i]`).
pub fn session_config(
    controller: &ControllerDoc,
    reference: Option<&[f64]>,
    deadline_us: Option<f64>,
) -> Result<SessionConfig, InputError> {
    let mut config = SessionConfig { settings: controller.to_settings(&Params::default())?, ..Default::default() };
    if let Some(r) = reference {
        if r.len() != NY {
            return Err(InputError::expected(
                "reference",
                format!("{NY} numbers (x, y, z, psi, theta, phi, alpha, beta)"),
                format!("{} numbers", r.len()),
            ));
        }
        config.reference = Output::from_column_slice(r);
    }
    if let Some(us) = deadline_us {
        let ok = us.is_finite() && us > 0.0 && us <= MAX_DEADLINE_US;
        let d = ok.then(|| std::time::Duration::try_from_secs_f64(us * 1e-6).ok()).flatten();
        config.deadline = Some(d.ok_or_else(|| InputError::expected("deadline_us", "a number of µs in (0, 3.6e9]", us))?);
    }
    Ok(config)
}

