//! Controller settings: presets, documented defaults, and validation before anything is built.

use thiserror::Error;

use crate::model::{names, BoundValues, Channels, Coefficients, FieldPath, ModelError, Params, NU, NX, NY};

/// Which control law the controller runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
#[non_exhaustive]
pub enum ControllerKind {
    /// The constrained MPC of the paper (eq. 30–32), soft constraints by default.
    #[default]
    Mpc,
    /// The unconstrained MPC law (eq. 29); the result is clipped to the input bounds when
    /// [`Settings::saturate_baselines`] is set (an actuator cannot deliver more).
    MpcUnconstrained,
    /// Discrete infinite-horizon LQR on the same linear model and weights (baseline).
    Lqr,
    /// The paper's other comparator, a nonlinear anti-swing law: the geometric payload-position
    /// controller of Sreenath, Lee & Kumar (2013), see [`super::nonlinear`]. Continuous-time,
    /// so it needs a short sampling time ([`super::nonlinear::Gains::max_ts`]).
    Nonlinear,
}

names!(ControllerKind { Mpc => "mpc", MpcUnconstrained => "mpc-unconstrained", Lqr => "lqr", Nonlinear => "nonlinear" });

/// How the controller obtains the state it predicts from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
#[non_exhaustive]
pub enum EstimatorKind {
    /// The paper's independent model: the linear model run in parallel, fed the applied inputs;
    /// the output residual d̂ is held over the horizon. Weak on the nonlinear plant.
    IndependentModel,
    /// Measured full state (16 values) in every step; d̂ = 0.
    FullState,
    /// Kalman filter from outputs only: constant gain, nonlinear prediction and constant
    /// generalized-force disturbance states by default (see [`KalmanSettings`]).
    #[default]
    Kalman,
}

names!(EstimatorKind { IndependentModel => "independent-model", FullState => "full-state", Kalman => "kalman" });

/// Which QP path the constrained MPC uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
#[non_exhaustive]
pub enum SolverKind {
    /// Closed form when no bound binds, else the dense dual active-set method, with Clarabel as
    /// the fallback when the active set fails. Fast and checked against Clarabel in the tests.
    #[default]
    Auto,
    /// Clarabel's interior-point method on every step (setup reused, data updated in place).
    Clarabel,
    /// The dense dual active-set method only (after the closed-form check).
    ActiveSet,
}

names!(SolverKind { Auto => "auto", Clarabel => "clarabel", ActiveSet => "active-set" });

/// Per-channel lower/upper bounds; an infinite value means "no bound on that side".
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
#[cfg_attr(feature = "serde", serde(into = "BoundsRepr", try_from = "BoundsRepr"))]
pub struct Bounds<const N: usize> {
    /// Lower bounds.
    pub lower: [f64; N],
    /// Upper bounds.
    pub upper: [f64; N],
    /// Soft (slack with an exact penalty) or hard.
    pub soft: bool,
}

/// The serialized form of [`Bounds`]: serde derives arrays only of literal lengths.
#[cfg(feature = "serde")]
#[derive(serde::Serialize, serde::Deserialize)]
struct BoundsRepr {
    lower: Vec<f64>,
    upper: Vec<f64>,
    soft: bool,
}

#[cfg(feature = "serde")]
impl<const N: usize> From<Bounds<N>> for BoundsRepr {
    fn from(b: Bounds<N>) -> Self {
        Self { lower: b.lower.to_vec(), upper: b.upper.to_vec(), soft: b.soft }
    }
}

#[cfg(feature = "serde")]
impl<const N: usize> TryFrom<BoundsRepr> for Bounds<N> {
    type Error = String;

    fn try_from(r: BoundsRepr) -> Result<Self, String> {
        let array = |v: Vec<f64>, side: &str| {
            <[f64; N]>::try_from(v).map_err(|v| format!("{side} bounds: expected {N} values, got {}", v.len()))
        };
        Ok(Self { lower: array(r.lower, "lower")?, upper: array(r.upper, "upper")?, soft: r.soft })
    }
}

impl<const N: usize> Bounds<N> {
    /// No bound on any channel.
    pub fn none(soft: bool) -> Self {
        Self { lower: [f64::NEG_INFINITY; N], upper: [f64::INFINITY; N], soft }
    }

    /// Whether any channel has a finite bound.
    pub fn any(&self) -> bool {
        self.lower.iter().chain(self.upper.iter()).any(|v| v.is_finite())
    }

    /// Number of finite bounds (both sides), and of channels that have one.
    fn counts(&self) -> (usize, usize) {
        let sides = self.lower.iter().chain(self.upper.iter()).filter(|v| v.is_finite()).count();
        let channels = (0..N).filter(|&i| self.lower[i].is_finite() || self.upper[i].is_finite()).count();
        (sides, channels)
    }

    /// Checks every channel; a lower bound above its upper is named by `conflict` (the side
    /// that was given last, `lower` unless told).
    fn validate(&self, kind: &'static str, of: Channels, conflict: &'static str) -> Result<(), MpcError> {
        let side = |name: &'static str, i| FieldPath::new("constraints").key(kind).key(name).channel(of, i);
        for i in 0..N {
            let (lo, hi) = (self.lower[i], self.upper[i]);
            let bad_lower = lo.is_nan() || lo == f64::INFINITY;
            if bad_lower || hi.is_nan() || hi == f64::NEG_INFINITY {
                return Err(MpcError::Invalid {
                    field: side(if bad_lower { "lower" } else { "upper" }, i),
                    expected: "a lower bound below +inf and an upper bound above -inf, not NaN".into(),
                    got: format!("[{lo}, {hi}]"),
                });
            }
            if lo > hi {
                return Err(MpcError::Invalid {
                    field: side(conflict, i),
                    expected: "lower bound <= upper bound".into(),
                    got: format!("lower {lo} > upper {hi}"),
                });
            }
        }
        Ok(())
    }
}

/// The four kinds of constraint of the QP (paper eq. 30–32), each with per-channel bounds.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct Constraints {
    /// Bounds on the predicted outputs `[x y z ψ θ φ α β]` over the horizon.
    pub outputs: Bounds<NY>,
    /// Bounds on the predicted states over the horizon.
    pub states: Bounds<NX>,
    /// Bounds on the absolute inputs `[u1 τψ τθ τφ]` over the control horizon.
    pub inputs: Bounds<NU>,
    /// Bounds on the input moves Δu over the control horizon.
    pub rates: Bounds<NU>,
}

impl Constraints {
    /// The paper scenario's output bounds (0 ≤ x ≤ 1, 0 ≤ y ≤ 2, 0 ≤ z ≤ 3, |α| ≤ 0.1047,
    /// |β| ≤ 0.1745), soft, plus the default input bounds of [`default_input_bounds`].
    pub fn paper(p: &Params) -> Self {
        let inf = f64::INFINITY;
        Self {
            outputs: Bounds {
                lower: [0.0, 0.0, 0.0, -inf, -inf, -inf, -0.1047, -0.1745],
                upper: [1.0, 2.0, 3.0, inf, inf, inf, 0.1047, 0.1745],
                soft: true,
            },
            states: Bounds::none(true),
            inputs: default_input_bounds(p),
            rates: Bounds::none(false),
        }
    }

    /// Only the default input bounds.
    pub fn inputs_only(p: &Params) -> Self {
        Self {
            outputs: Bounds::none(true),
            states: Bounds::none(true),
            inputs: default_input_bounds(p),
            rates: Bounds::none(false),
        }
    }
}

/// Default actuator bounds, hard: `0 ≤ u1 ≤ 2 (M+m) g`; `|τθ|, |τφ| ≤ d · u1_max / 4` (one
/// rotor at full thrust on an arm of length d against one at zero); `|τψ| ≤ 0.25 ·` that (rotor
/// drag torques are several times smaller than lift torques).
pub fn default_input_bounds(p: &Params) -> Bounds<NU> {
    let u1_max = 2.0 * p.hover_thrust();
    let tau = p.arm_length * u1_max / 4.0;
    let tau_psi = 0.25 * tau;
    Bounds { lower: [0.0, -tau_psi, -tau, -tau], upper: [u1_max, tau_psi, tau, tau], soft: false }
}

/// How the Kalman filter predicts the next state.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
#[non_exhaustive]
pub enum KalmanPrediction {
    /// RK4 of the nonlinear model over the sample (gain from the hover linearization): a
    /// constant-gain extended Kalman filter.
    #[default]
    Nonlinear,
    /// The discrete linear model (the classic steady-state filter).
    Linear,
}

names!(KalmanPrediction { Nonlinear => "nonlinear", Linear => "linear" });

/// Kalman filter design: process noise `q · B_d B_dᵀ + identity · I` (uncertainty entering
/// through the input channels, docs/model.md §5), measurement noise `measurement + σᵢ²` on output i
/// (a floor for what the model misses, plus the stated sensor noise σ), and `disturbance`
/// noise on the disturbance states.
///
/// The defaults are chosen by the analysis and the grid of docs/robustness.md: disturbance
/// states on (offset-free under steady forces and payload mismatch), nonlinear prediction (so
/// they stay near zero in calm air and the nominal transient keeps its speed).
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct KalmanSettings {
    /// Weight q of the input-channel process noise `q · B_d B_dᵀ`.
    pub process: f64,
    /// Small identity added to the process noise so every state is excited.
    pub identity: f64,
    /// Measurement noise variance floor on every output: what the model misses, added to
    /// every stated sensor variance. Default 5e-5 (about 7 mm and 7 mrad); a floor this high
    /// keeps the filter from chasing each sample, which is the phase a lag or a mismatched
    /// pendulum needs (docs/robustness.md, "Covariances from a stated noise model").
    pub measurement: f64,
    /// Sensor noise standard deviation per output `[x y z ψ θ φ α β]` (m, rad), ≥ 0; its
    /// square is added to `measurement`. Missions fill it from their `noise` unless given.
    pub noise_std: [f64; NY],
    /// Add constant generalized-force disturbance states (one per coordinate, entering its
    /// velocity) for offset-free tracking under wind and model mismatch.
    pub disturbance_states: bool,
    /// Process noise variance of the disturbance states (per step): how fast a force is
    /// learnt against the measurement floor. Default 0.04 (with the floor of 5e-5: a steady
    /// force stepping on, or blowing from the start, is learnt before the swing grows).
    pub disturbance: f64,
    /// Per-coordinate factor `[x y z ψ θ φ α β]` on `disturbance`, ≥ 0: how fast each
    /// generalized-force estimate may move. Wind and payload forces act on translation and
    /// swing; the attitude channels get a small factor so that attitude sensor noise is not
    /// read as a torque (which the vehicle would answer with a tilt, and so a position error).
    pub disturbance_scale: [f64; NY],
    /// Per position coordinate `[x y z]`, the stated position noise (`noise_std`, m) at which
    /// that coordinate's force is learnt at half the rate, ≥ 0: its random walk's variance is
    /// divided by `1 + (σ / noise_reference)²`. A force learnt fast reads position noise as
    /// force, and the MPC, holding it over the horizon, answers it with thrust and tilt
    /// (docs/robustness.md, "Position noise and the learning of forces"). 0 leaves the rate
    /// whatever the noise. Default [`DEFAULT_NOISE_REFERENCE`].
    pub noise_reference: [f64; 3],
    /// Per position coordinate `[x y z]`, how unsure the filter is of that coordinate's force
    /// when it starts, ≥ 0: the variance ((m/s²)², the force per unit of mass) added to the
    /// steady-state covariance of that disturbance state at the first update, after which the
    /// filter runs the time-varying gains that follow from it until they are back at the
    /// steady state ([`crate::mpc::STARTUP_REACH`], at most [`crate::mpc::STARTUP_MAX`]
    /// samples). A force present from the start (a wind blowing, a weight not the model's) is
    /// then learnt within the first samples, however slowly the steady state learns it under
    /// noise (docs/robustness.md, "The forces of the start"). The start-up is designed for the
    /// stated noise, or with [`KalmanSettings::estimate_noise`] and none stated for
    /// [`crate::mpc::STARTUP_NOISE_XY`] on x, y and [`crate::mpc::NOISE_PRIOR_Z`] on z. 0
    /// everywhere: the steady-state gain from the first sample. Default
    /// [`DEFAULT_INITIAL_DISTURBANCE`].
    pub initial_disturbance: [f64; 3],
    /// Learn the position sensor noise from the filter's residuals while the vehicle hovers
    /// (the first difference of `y − C x̂`, [`crate::mpc::NOISE_FORGETTING`]), and hold the
    /// position box as for stated noise of that size where it exceeds the stated one (while the
    /// coordinate hovers, [`crate::mpc::NOISE_BAND_SPEED`]): the
    /// band and the L1 price of [`crate::mpc::NOISY_POSITION_BAND`] and
    /// [`crate::mpc::NOISY_POSITION_LINEAR`], and the filter's z gain that of the design told
    /// that z noise ([`crate::mpc::Z_NOISE_LADDER`]; docs/robustness.md, "Noise the controller
    /// is not told of"). Until the estimate has heard z hover, and with no z noise stated, the
    /// z gain assumes [`crate::mpc::NOISE_PRIOR_Z`] of it. Default true.
    pub estimate_noise: bool,
    /// How the next state is predicted.
    pub prediction: KalmanPrediction,
    /// Cable lengths, as factors on the controller's own, of further models the filter runs
    /// beside its own: a bank whose estimates are blended by how well each model predicts the
    /// measurements (docs/robustness.md, "A bank of cable lengths"). The predictive laws also
    /// hold an MPC design per shorter cable (factor below 1, [`Settings::follows_bank_model`])
    /// and step with it while it is the most likely model
    /// ([`crate::mpc::MODEL_SWITCH_EVIDENCE`]). Default [`DEFAULT_CABLE_BANK`]; empty: the one
    /// filter and the one design.
    pub cable_bank: CableBank,
}

/// The default [`KalmanSettings::noise_reference`] (m): the vertical force (the weight the
/// thrust answers, which gusts move little) is learnt at a thousandth of the calm rate under
/// the robustness grid's 5 mm of position noise; the horizontal forces (wind, which a tilt
/// answers) at a seventh of it there (half the rate at 2 mm), so that an approach is not
/// braked and pushed by noise read as wind: the noisy paper mission's overshoot falls from
/// 76 to 41 mm (median of 10 seeds). A wind blowing from the start, which that slowing would
/// learn late, is left to the start-up gains ([`DEFAULT_INITIAL_DISTURBANCE`];
/// docs/robustness.md, "Position noise and the learning of forces", "The forces of the start").
pub const DEFAULT_NOISE_REFERENCE: [f64; 3] = [2e-3, 2e-3, 1.6e-4];

/// The default [`KalmanSettings::initial_disturbance`] ((m/s²)²): the horizontal forces are
/// not known at the start to about 1.7 m/s² (0.75 N on the paper's vehicle, almost four times
/// the wide grid's wind). Larger learns the wind from the start a little better and reads more
/// of a mismatched model's climb as force (10: one more of the wide grid's 90 wind flights and
/// 2 more of the 192 off-grid ones within 1.5×, but 3 fewer of 96 mismatched flights told
/// nothing of their noise, and their overshoot 54 → 69 mm; 1: 2 fewer off-grid wind flights).
/// The vertical one is left at its
/// steady state: learnt fast in the first samples, it reads the climb's transient under rotor
/// lag the model does not have as force, and the thrust answers it (measured on the wide grid:
/// 15 flights lost, 12 gained, among them the 20 %-lighter vehicles; docs/robustness.md, "The
/// forces of the start").
pub const DEFAULT_INITIAL_DISTURBANCE: [f64; 3] = [3.0, 3.0, 0.0];
/// Most further models a Kalman bank takes; each costs a filter update (a nonlinear
/// prediction) per step.
pub const MAX_CABLE_BANK: usize = 4;

/// The cable-length factors of the `tuned` preset's Kalman bank: a pendulum 40 % shorter and
/// one 50 % longer than the model's, beside the model's own. A controller whose filter knows
/// the plant's cable holds the swing bounds on a cable 40 % shorter with 20 ms of unmodelled
/// rotor lag, where the one filter loses the vehicle; the bank recovers most of that without
/// being told (docs/robustness.md).
pub const DEFAULT_CABLE_BANK: [f64; 2] = [0.6, 1.5];

/// The cable-length factors of a Kalman bank's further models, at most [`MAX_CABLE_BANK`]
/// (a fixed-size list, so that the settings stay `Copy`).
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct CableBank {
    len: u8,
    factors: [f64; MAX_CABLE_BANK],
}

impl CableBank {
    /// No further model: the one filter.
    pub const NONE: Self = Self { len: 0, factors: [0.0; MAX_CABLE_BANK] };

    /// A bank of these factors; `None` if there are more than [`MAX_CABLE_BANK`].
    pub fn new(factors: &[f64]) -> Option<Self> {
        let mut bank = Self::NONE;
        bank.factors.get_mut(..factors.len())?.copy_from_slice(factors);
        bank.len = factors.len() as u8;
        Some(bank)
    }

    /// The factors, in order.
    pub fn factors(&self) -> &[f64] {
        &self.factors[..usize::from(self.len).min(MAX_CABLE_BANK)]
    }

    /// The models the filter runs beside its own: the factors other than 1 (the model's own
    /// cable), each once, in order.
    pub fn models(&self) -> Vec<f64> {
        let mut out: Vec<f64> = Vec::with_capacity(MAX_CABLE_BANK);
        for &f in self.factors() {
            if f != 1.0 && !out.contains(&f) {
                out.push(f);
            }
        }
        out
    }
}

impl KalmanSettings {
    /// The measurement noise variance of each output: `measurement + noise_std[i]²`.
    pub fn measurement_variances(&self) -> impl Iterator<Item = f64> + '_ {
        self.noise_std.iter().map(|s| self.measurement + s * s)
    }

    /// The variance per step of coordinate `i`'s generalized-force random walk:
    /// `disturbance · disturbance_scale[i]`, on a position coordinate divided by
    /// `1 + (noise_std[i] / noise_reference[i])²` ([`KalmanSettings::noise_reference`]).
    pub fn disturbance_variance(&self, i: usize) -> f64 {
        let v = self.disturbance * self.disturbance_scale[i];
        match self.noise_reference.get(i) {
            Some(&r) if r > 0.0 => v / (1.0 + (self.noise_std[i] / r).powi(2)),
            _ => v,
        }
    }
}

impl Default for KalmanSettings {
    fn default() -> Self {
        Self {
            process: 1e-6,
            identity: 1e-6,
            measurement: 5e-5,
            noise_std: [0.0; NY],
            disturbance_states: true,
            disturbance: 4e-2,
            disturbance_scale: [1.0, 1.0, 1.0, 1e-4, 1e-4, 1e-4, 1.0, 1.0],
            noise_reference: DEFAULT_NOISE_REFERENCE,
            initial_disturbance: DEFAULT_INITIAL_DISTURBANCE,
            estimate_noise: true,
            prediction: KalmanPrediction::Nonlinear,
            cable_bank: CableBank::NONE,
        }
    }
}

/// Exact-penalty weights for soft constraints: `s · linear · ε + ½ quadratic · ε²` per slack,
/// where `s` is the output's entry of `scale` (1 for state, input and rate bounds).
///
/// A linear weight above the constraint's multiplier makes the soft answer equal the hard one
/// whenever the hard problem is feasible (the exact-penalty theorem). When the bounds cannot
/// all hold, the scales set the priority: the cheaper slack gives first. The default keeps the
/// swing (and attitude) bounds exact at 1e5 and prices the position box 10⁴× lower, so that a
/// steady force pushing a position against its bound (the paper's reference sits exactly on
/// the box) is met by the offset-free tracking, never bought with swing. The priority applies
/// with an offset-free estimator (Kalman with disturbance states); without one the bounds are
/// what holds a steady force, and all keep the full price. A position bound on a channel with
/// stated sensor noise is priced smoothly instead (see docs/robustness.md).
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct SoftPenalty {
    /// L1 weight.
    pub linear: f64,
    /// Quadratic weight (keeps the QP strictly convex in the slacks).
    pub quadratic: f64,
    /// Per-output factor `[x y z ψ θ φ α β]` on the L1 weight, > 0: the priority of the bounds.
    pub scale: [f64; NY],
}

/// Default priority scale of the position bounds relative to the swing bounds.
pub const POSITION_PENALTY_SCALE: f64 = 1e-4;

impl Default for SoftPenalty {
    fn default() -> Self {
        let p = POSITION_PENALTY_SCALE;
        Self {
            linear: 1e5,
            quadratic: 1e2,
            scale: [p, p, p, 1.0, 1.0, 1.0, 1.0, 1.0],
        }
    }
}

/// A second model the swing bounds must also hold on: the controller's own parameters with the
/// cable and the payload mass scaled by these factors.
///
/// The controller predicts with one linear model, but the payload it carries is rarely
/// exactly that model's. A longer cable swings more slowly and further for the same
/// acceleration, and the excess builds within the first swing period, before any online
/// estimate could learn the length (docs/robustness.md). With a scenario the QP bounds the
/// swing angles predicted by both models (the same moves, the same estimated state and
/// forces, the same slack per channel), so the moves it picks keep the swing inside the
/// bounds for every payload between the two. This is the two-model case of multi-model
/// (scenario) robust MPC. The cost and the estimator stay nominal.
///
/// The second model predicts the deviation from the disturbance steady state, so it applies
/// with an offset-free estimator (Kalman with disturbance states, the default); with the
/// other estimators it adds no rows, as the soft-constraint priority does not apply there.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct Scenario {
    /// Cable length of the second model, as a factor on `params.cable_length`.
    pub cable_length: f64,
    /// Payload mass of the second model, as a factor on `params.payload_mass`.
    pub payload_mass: f64,
}

/// The default scenario of the `tuned` preset: a cable 40 % longer than the model's, the
/// payload mass unchanged. The long cable is the mismatch the nominal controller cannot
/// absorb; 1.4 is the factor chosen by a sweep that weighed the worst mismatch case against
/// the unmodelled-lag margin (docs/robustness.md).
pub const DEFAULT_SCENARIO: Scenario = Scenario { cable_length: 1.4, payload_mass: 1.0 };

/// The rotor lag τ (s, on every input) the `tuned` preset assumes, whether or not the plant
/// has it. A dead-beat attitude loop has little phase to spare against a lag it does not
/// know; assuming 10 ms kept the lag-free plant's grid (84 of 89 cases, as with none) and
/// widened the unmodelled-lag margin from 25 to 40 ms, to 55 ms with the filter's floor and
/// disturbance random walk chosen after it, and 50 ms with its cable bank
/// (docs/robustness.md, "Rotor lag"). It
/// goes with the offset-free Kalman filter only: full-state feedback, whose estimate follows
/// every sample, is made worse by a lag the plant does not have (38 → 10 of 89), so
/// [`SettingsBuilder::build`](super::SettingsBuilder::build) drops it for other estimators
/// unless the lag was set.
pub const DEFAULT_ASSUMED_LAG: f64 = 0.01;

/// Online adaptation of the torques to the vehicle's inertia ([`Settings::torque_adaptation`]):
/// per attitude axis, a least-squares estimate of how many times more strongly the measured
/// angle answers the applied torque than the model's, by which the torques are then divided
/// (docs/robustness.md, "The vehicle's inertia, learnt").
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct TorqueAdaptation {
    /// Weight of the prior that the vehicle's inertia is the model's, in the regression's units
    /// (rad² of the angle's second difference over a sample): 0.03 is worth 30 samples in
    /// which the model's torques move the angle's second difference by 0.03 rad. Larger is
    /// slower to believe a different vehicle; > 0.
    pub prior: f64,
    /// Forgetting factor per sample, in [0.5, 1] (0.99: a memory of about 100 samples).
    pub forgetting: f64,
}

/// The `tuned` preset's torque adaptation. Measured over the wide grid (`suite robustness
/// --wide`): the vehicles off the model's mass and inertia that the controller lost, 16 of 100,
/// all fly, and every other group is as it was; a prior of 1e-3 learns the inertia within
/// 0.5 s but costs the noisy, lagging and windy groups a few flights within 1.5× the bounds.
pub const DEFAULT_TORQUE_ADAPTATION: TorqueAdaptation = TorqueAdaptation { prior: 0.03, forgetting: 0.99 };

/// The output channels a scenario's rows bound: the swing angles α, β.
pub const SWING_CHANNELS: std::ops::Range<usize> = 6..8;

/// Range of each scenario factor, and of each factor of a Kalman bank.
pub const SCENARIO_FACTORS: std::ops::RangeInclusive<f64> = 0.2..=5.0;

impl Scenario {
    /// The second model's parameters, from the controller's.
    pub fn params(&self, nominal: &Params) -> Params {
        Params {
            cable_length: nominal.cable_length * self.cable_length,
            payload_mass: nominal.payload_mass * self.payload_mass,
            ..*nominal
        }
    }
}

/// Every setting of a controller. Start from [`Settings::tuned`] (the default) or
/// [`Settings::paper`], change fields, and hand it to [`crate::mpc::Controller::new`], which
/// validates it once; a controller that exists is ready to step.
#[derive(Debug, Clone, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct Settings {
    /// Control law.
    pub kind: ControllerKind,
    /// The controller's model parameters (may differ from the plant's).
    pub params: Params,
    /// Linear-model coefficients.
    pub coefficients: Coefficients,
    /// Sampling time Ts (s).
    pub ts: f64,
    /// Prediction horizon ny (steps).
    pub ny: usize,
    /// Control horizon nu (steps), 1 ≤ nu ≤ ny.
    pub nu: usize,
    /// Output weights (diagonal of Q).
    pub q: [f64; NY],
    /// Input-move weights (diagonal of R).
    pub r: [f64; NU],
    /// Constraints (MPC only; the baselines use only the input bounds, for saturation).
    pub constraints: Constraints,
    /// Fraction by which each finite output bound is tightened towards zero inside the
    /// controller (0.05 moves |α| ≤ 0.1047 to |α| ≤ 0.0995); the mission still judges the
    /// original bound. A back-off margin for what the linear prediction misses.
    pub tightening: [f64; NY],
    /// Soft-constraint penalty.
    pub penalty: SoftPenalty,
    /// A second model the swing bounds must also hold on (MPC with finite swing bounds and an
    /// offset-free estimator; `None`: the nominal model alone).
    pub scenario: Option<Scenario>,
    /// First-order lag time constant τ (s) of each actuator `[u1 τψ τθ τφ]` that the
    /// controller models, ≥ 0 (0 = the input acts at once, the paper's;
    /// [`DEFAULT_ASSUMED_LAG`] on every input in the `tuned` preset). With a lag the
    /// prediction model carries the four actuator states, and the Kalman filter's nonlinear
    /// prediction drives the model through the same lag (the linear one ignores it).
    pub actuator_lag: [f64; NU],
    /// Online adaptation of the torques to the vehicle's inertia, for the constrained MPC
    /// (`None`: the torques the model asks for are applied as they are). On in the `tuned`
    /// preset, off in the paper's; the builder drops it for the independent model (measured
    /// worse there) unless it was set.
    pub torque_adaptation: Option<TorqueAdaptation>,
    /// Estimator.
    pub estimator: EstimatorKind,
    /// Kalman design, used when `estimator` is Kalman.
    pub kalman: KalmanSettings,
    /// QP path.
    pub solver: SolverKind,
    /// Iteration limit of the QP solver.
    pub max_iter: u32,
    /// Clip the baselines' inputs to the input bounds (actuator saturation).
    pub saturate_baselines: bool,
}

impl Default for Settings {
    fn default() -> Self {
        Self::tuned()
    }
}

impl Settings {
    /// The paper as printed, made safe: Ts = 0.1 s, ny = 10, nu = 3, Q = I8, R = 1e-5·I4, the
    /// paper's independent-model estimator, the scenario's output bounds (soft) and the default
    /// input bounds, no tightening.
    pub fn paper() -> Self {
        let params = Params::default();
        Self {
            kind: ControllerKind::Mpc,
            params,
            coefficients: Coefficients::Derived,
            ts: 0.1,
            ny: 10,
            nu: 3,
            q: [1.0; NY],
            r: [1e-5; NU],
            constraints: Constraints::paper(&params),
            tightening: [0.0; NY],
            // As printed: one weight for every bound (no priority between them).
            penalty: SoftPenalty {
                scale: [1.0; NY],
                ..SoftPenalty::default()
            },
            scenario: None,
            actuator_lag: [0.0; NU],
            torque_adaptation: None,
            estimator: EstimatorKind::IndependentModel,
            kalman: KalmanSettings::default(),
            solver: SolverKind::Auto,
            max_iter: 200,
            saturate_baselines: true,
        }
    }

    /// The project's default: the paper's tuning with ny = 15 and the swing bounds tightened
    /// by 5 % inside the controller, the soft-constraint priority of [`SoftPenalty`], and in
    /// place of the independent model a Kalman filter that predicts with the nonlinear model
    /// and estimates constant generalized forces: the swing stays within the paper's bounds
    /// on the nonlinear plant from outputs alone, offset-free under steady forces, and
    /// [`DEFAULT_ASSUMED_LAG`] of rotor lag assumed, so that rotors lagging by up to 50 ms that
    /// nobody told it of still fly, the swing within 1.5× the bounds, and a bank of two further
    /// cable lengths in the filter ([`DEFAULT_CABLE_BANK`]), so that a cable 40 % shorter than
    /// the model's, with 20 ms of lag, still flies (docs/robustness.md). Setting `estimator` on
    /// the struct keeps that lag; the builder drops it for estimators other than the
    /// offset-free Kalman filter.
    pub fn tuned() -> Self {
        let mut s = Self::paper();
        s.ny = 15;
        s.estimator = EstimatorKind::Kalman;
        s.tightening[6] = 0.05;
        s.tightening[7] = 0.05;
        s.penalty = SoftPenalty::default();
        s.scenario = Some(DEFAULT_SCENARIO);
        s.actuator_lag = [DEFAULT_ASSUMED_LAG; NU];
        s.torque_adaptation = Some(DEFAULT_TORQUE_ADAPTATION);
        s.kalman.cable_bank = CableBank::new(&DEFAULT_CABLE_BANK).expect("the default bank fits");
        s
    }

    /// The cable-length factors of the further models the Kalman filter runs:
    /// [`CableBank::models`]. None for the other estimators, and none for the nonlinear law,
    /// which reads the disturbance estimate as physical forces through the controller's own
    /// model (a blend of models' estimates does not convert that way: measured, a 5.6 mm
    /// standing error under 0.2 N where the one filter has none).
    pub fn bank_models(&self) -> Vec<f64> {
        if self.estimator == EstimatorKind::Kalman && self.kind != ControllerKind::Nonlinear {
            self.kalman.cable_bank.models()
        } else {
            Vec::new()
        }
    }

    /// Whether the MPC holds a design on the filter's further model with cable factor `f`
    /// ([`Settings::bank_models`]) and steps with it while that model is the most likely. The
    /// predictive laws follow the bank's **shorter** cables (`f < 1`) only; LQR and the
    /// nonlinear law keep their own design.
    ///
    /// Why not the longer ones: a design on a cable shorter than the plant's is robust, one on
    /// a longer cable is not, and the evidence for a longer cable also comes from a heavier,
    /// slower vehicle. Measured on the 0.35 m plant with its vehicle mass and inertia off by
    /// 0.8–1.3× and 0.6–2× (the controller told neither): the 0.21 m design flies all 36
    /// within 1.51× the swing bounds, the 0.525 m design loses 21 of them, and following it
    /// lost the heavier vehicles with 1.5–2× the inertia (5 of the 36 instead of 1; with 20 ms
    /// of lag, 14 of the 30 off the nominal inertia instead of 8). A longer cable is left to the design's swing scenario, as
    /// before the MPC followed the bank (docs/robustness.md, "The MPC follows the bank").
    pub fn follows_bank_model(&self, f: f64) -> bool {
        matches!(self.kind, ControllerKind::Mpc | ControllerKind::MpcUnconstrained) && f < 1.0
    }

    /// The cable-length factors of the MPC designs the controller holds beside its own: the
    /// filter's further models it follows ([`Settings::follows_bank_model`]), in the bank's
    /// order.
    pub fn bank_designs(&self) -> Vec<f64> {
        self.bank_models().into_iter().filter(|&f| self.follows_bank_model(f)).collect()
    }

    /// Whether the controller adapts its torques to the vehicle's inertia: a
    /// [`Settings::torque_adaptation`] is set and the law is the constrained MPC (the other
    /// laws apply their torques as they are).
    pub fn adapts_torques(&self) -> bool {
        self.torque_adaptation.is_some() && self.kind == ControllerKind::Mpc
    }

    /// Whether the estimator is the offset-free one (Kalman with disturbance states), which
    /// the default scenario and the default assumed lag go with.
    pub fn offset_free(&self) -> bool {
        self.estimator == EstimatorKind::Kalman && self.kalman.disturbance_states
    }

    /// The scenario the design will build rows for: the setting, where it applies. It needs the
    /// constrained MPC, a finite swing bound, and an offset-free estimator (Kalman with
    /// disturbance states), since it predicts around the disturbance steady state; a scenario
    /// equal to the nominal model would only repeat rows (a degenerate QP).
    pub fn active_scenario(&self) -> Option<Scenario> {
        let offset_free = self.offset_free();
        let b = &self.constraints.outputs;
        let swing_bounded = SWING_CHANNELS.clone().any(|c| b.lower[c].is_finite() || b.upper[c].is_finite());
        self.scenario.filter(|sc| {
            self.kind == ControllerKind::Mpc && offset_free && swing_bounded && sc.params(&self.params) != self.params
        })
    }

    /// Bytes the design of these settings will hold (prediction matrices, QP rows in both the
    /// assembly and the active-set solver, factorizations), estimated from the sizes alone so
    /// that a server can refuse a design before building it. Within a factor of about 1.5 of
    /// the real figure; a long horizon with a long control horizon is what makes it large.
    pub fn design_bytes(&self) -> usize {
        let (ny, nu) = (self.ny, self.nu);
        let nz = NX + NU + if self.actuator_lag.iter().any(|t| *t > 0.0) { NU } else { 0 };
        let c = &self.constraints;
        let (out_sides, out_soft) = c.outputs.counts();
        let (state_sides, state_soft) = c.states.counts();
        let (input_sides, input_soft) = c.inputs.counts();
        let (rate_sides, rate_soft) = c.rates.counts();
        let soft = |b: bool, k: usize| if b { k } else { 0 };
        let slacks = soft(c.outputs.soft, out_soft)
            + soft(c.states.soft, state_soft)
            + soft(c.inputs.soft, input_soft)
            + soft(c.rates.soft, rate_soft);
        let n = NU * nu + slacks;
        let mut rows = (out_sides + state_sides) * ny + (input_sides + rate_sides) * nu + slacks;
        let scenario = self.active_scenario().is_some();
        if scenario {
            let swing_sides: usize = SWING_CHANNELS
                .map(|i| usize::from(c.outputs.lower[i].is_finite()) + usize::from(c.outputs.upper[i].is_finite()))
                .sum();
            rows += swing_sides * ny;
        }
        let predicted = NY * ny + if c.states.any() { NX * ny } else { 0 };
        let floats = 3 * rows * n            // G in the layout, and rows and columns in the active set
            + 3 * n * n                      // Hessian, its factor and the active set's work matrix
            + predicted * (nz + NU * nu + NY) // free, forced and disturbance responses
            + 2 * NU * nu * NY * ny          // the unconstrained gain and the gradient map
            + if scenario { NY * ny * (nz + NU * nu) } else { 0 };
        // A predictive law keeps one such design per bank model it follows (the shorter
        // cables); every model has a filter.
        let designs = 1 + self.bank_designs().len();
        let filters = self.bank_models().len() * 4 * (NX + NY) * (NX + NY); // a bank's further filters: A, B, C, L
        // Every filter's start-up gains, at their most.
        let startup = if self.kalman.initial_disturbance.iter().any(|&v| v > 0.0) {
            (1 + self.bank_models().len()) * super::STARTUP_MAX * (NX + NY) * NY
        } else {
            0
        };
        (floats * designs + filters + startup) * std::mem::size_of::<f64>()
    }

    /// Checks a bound preview against these settings: finite values, only on sides the
    /// settings bound (the QP has rows for those alone), and lower ≤ upper at every step once
    /// combined with the settings' other side. Errors name `bounds.outputs[i].upper.alpha` and
    /// so on. The laws other than the constrained MPC ignore bounds, so accept any.
    pub fn check_bounds(&self, b: &super::BoundsPreview<'_>) -> Result<(), MpcError> {
        fn check<const N: usize>(
            list: &[BoundValues<N>],
            kind: &'static str,
            of: Channels,
            configured: &Bounds<N>,
        ) -> Result<(), MpcError> {
            for (i, l) in list.iter().enumerate() {
                let at = |side: &'static str, c| FieldPath::new("bounds").key(kind).index(i).key(side).channel(of, c);
                for c in 0..N {
                    for (side, given, set) in [("lower", l.lower[c], configured.lower[c]), ("upper", l.upper[c], configured.upper[c])] {
                        let Some(v) = given else { continue };
                        if !v.is_finite() {
                            return Err(MpcError::invalid(at(side, c), "a finite number, or null to keep the configured bound", v));
                        }
                        if !set.is_finite() {
                            return Err(MpcError::invalid(
                                at(side, c),
                                format!(
                                    "null: the controller has no {side} bound on {kind} {} to move (give it one in \
                                     constraints.{kind}, generous if need be)",
                                    of.names()[c]
                                ),
                                v,
                            ));
                        }
                    }
                    let (lo, hi) = (l.lower[c].unwrap_or(configured.lower[c]), l.upper[c].unwrap_or(configured.upper[c]));
                    if lo > hi {
                        let side = if l.upper[c].is_some() { "upper" } else { "lower" };
                        return Err(MpcError::invalid(at(side, c), "lower bound <= upper bound", format!("lower {lo} > upper {hi}")));
                    }
                }
            }
            Ok(())
        }
        if self.kind != ControllerKind::Mpc {
            return Ok(());
        }
        let c = &self.constraints;
        check(b.outputs, "outputs", Channels::Outputs, &c.outputs)?;
        check(b.states, "states", Channels::States, &c.states)?;
        check(b.inputs, "inputs", Channels::Inputs, &c.inputs)
    }

    /// Looks a preset up by name (`tuned`, `paper`).
    pub fn preset(name: &str) -> Option<Self> {
        name.parse::<super::Preset>().ok().map(Self::from)
    }

    /// Checks every setting; the error names the field and says what was expected.
    pub fn validate(&self) -> Result<(), MpcError> {
        self.validate_naming(["lower"; 4])
    }

    /// [`validate`](Self::validate), naming a bound conflict of each constraint kind
    /// (outputs, states, inputs, rates) by the side given.
    pub(crate) fn validate_naming(&self, conflicts: [&'static str; 4]) -> Result<(), MpcError> {
        self.params.validate().map_err(MpcError::Model)?;
        positive("ts", self.ts)?;
        let max_ts = super::nonlinear::DEFAULT_GAINS.max_ts();
        if self.kind == ControllerKind::Nonlinear && self.ts > max_ts * (1.0 + 1e-9) {
            return Err(MpcError::invalid(
                "ts",
                format!(
                    "at most {max_ts:.4} s for the nonlinear law, which is continuous-time and held between samples \
                     (its default is {} s)",
                    super::nonlinear::DEFAULT_TS
                ),
                self.ts,
            ));
        }
        if self.ny == 0 || self.ny > MAX_HORIZON {
            return Err(MpcError::invalid("ny", format!("1 ..= {MAX_HORIZON}"), self.ny));
        }
        if self.nu == 0 || self.nu > self.ny {
            return Err(MpcError::invalid(
                "nu",
                format!("1 ..= ny ({}), since moves after the prediction horizon have no effect", self.ny),
                self.nu,
            ));
        }
        for (i, &v) in self.q.iter().enumerate() {
            if !(v.is_finite() && v >= 0.0) {
                return Err(MpcError::invalid(FieldPath::new("q").channel(Channels::Outputs, i), "a finite weight >= 0", v));
            }
        }
        for (i, &v) in self.r.iter().enumerate() {
            if !(v.is_finite() && v > 0.0) {
                return Err(MpcError::invalid(FieldPath::new("r").channel(Channels::Inputs, i), "a finite weight > 0", v));
            }
        }
        for (i, &v) in self.tightening.iter().enumerate() {
            if !(v.is_finite() && (0.0..1.0).contains(&v)) {
                return Err(MpcError::invalid(
                    FieldPath::new("tightening").channel(Channels::Outputs, i),
                    "a fraction in [0, 1)",
                    v,
                ));
            }
        }
        self.constraints.outputs.validate("outputs", Channels::Outputs, conflicts[0])?;
        self.constraints.states.validate("states", Channels::States, conflicts[1])?;
        self.constraints.inputs.validate("inputs", Channels::Inputs, conflicts[2])?;
        self.constraints.rates.validate("rates", Channels::Inputs, conflicts[3])?;
        for (i, &v) in self.actuator_lag.iter().enumerate() {
            if !(v.is_finite() && (0.0..=MAX_LAG).contains(&v)) {
                return Err(MpcError::invalid(
                    FieldPath::new("actuator_lag").channel(Channels::Inputs, i),
                    format!("a time constant in [0, {MAX_LAG}] s"),
                    v,
                ));
            }
        }
        if let Some(t) = &self.torque_adaptation {
            if !(t.prior.is_finite() && t.prior > 0.0 && t.prior <= 1e6) {
                return Err(MpcError::invalid("torque_adaptation.prior", "a finite weight in (0, 1e6]", t.prior));
            }
            if !(t.forgetting.is_finite() && (0.5..=1.0).contains(&t.forgetting)) {
                return Err(MpcError::invalid("torque_adaptation.forgetting", "a factor in [0.5, 1]", t.forgetting));
            }
        }
        if let Some(sc) = &self.scenario {
            for (name, v) in [("scenario.cable_length", sc.cable_length), ("scenario.payload_mass", sc.payload_mass)] {
                if !(v.is_finite() && SCENARIO_FACTORS.contains(&v)) {
                    return Err(MpcError::invalid(
                        name,
                        format!("a factor in [{}, {}] on the controller's own parameter", SCENARIO_FACTORS.start(), SCENARIO_FACTORS.end()),
                        v,
                    ));
                }
            }
            sc.params(&self.params)
                .validate()
                .map_err(|e| MpcError::invalid("scenario", "factors that leave the model's parameters valid", e))?;
        }
        positive("penalty.linear", self.penalty.linear)?;
        positive("penalty.quadratic", self.penalty.quadratic)?;
        for (i, &v) in self.penalty.scale.iter().enumerate() {
            positive(FieldPath::new("penalty.scale").channel(Channels::Outputs, i), v)?;
        }
        if self.estimator == EstimatorKind::Kalman {
            positive("kalman.process", self.kalman.process)?;
            positive("kalman.identity", self.kalman.identity)?;
            positive("kalman.measurement", self.kalman.measurement)?;
            positive("kalman.disturbance", self.kalman.disturbance)?;
            for (i, &v) in self.kalman.disturbance_scale.iter().enumerate() {
                if !(v.is_finite() && v >= 0.0) {
                    return Err(MpcError::invalid(
                        FieldPath::new("kalman.disturbance_scale").channel(Channels::Outputs, i),
                        "a finite factor >= 0",
                        v,
                    ));
                }
            }
            for (i, &v) in self.kalman.noise_reference.iter().enumerate() {
                if !(v.is_finite() && v >= 0.0) {
                    return Err(MpcError::invalid(
                        FieldPath::new("kalman.noise_reference").channel(Channels::Outputs, i),
                        "a finite position noise >= 0 (m)",
                        v,
                    ));
                }
            }
            for (i, &v) in self.kalman.initial_disturbance.iter().enumerate() {
                if !(v.is_finite() && (0.0..=1e6).contains(&v)) {
                    return Err(MpcError::invalid(
                        FieldPath::new("kalman.initial_disturbance").channel(Channels::Outputs, i),
                        "a finite variance in [0, 1e6] ((m/s^2)^2)",
                        v,
                    ));
                }
            }
            for (i, &v) in self.kalman.noise_std.iter().enumerate() {
                if !(v.is_finite() && (0.0..=1e3).contains(&v)) {
                    return Err(MpcError::invalid(
                        FieldPath::new("kalman.noise_std").channel(Channels::Outputs, i),
                        "a finite standard deviation in [0, 1000]",
                        v,
                    ));
                }
            }
            for (i, &v) in self.kalman.cable_bank.factors().iter().enumerate() {
                let at = || FieldPath::new("kalman.cable_bank").index(i);
                if !(v.is_finite() && SCENARIO_FACTORS.contains(&v)) {
                    return Err(MpcError::invalid(
                        at(),
                        format!("a factor in [{}, {}] on the controller's cable length", SCENARIO_FACTORS.start(), SCENARIO_FACTORS.end()),
                        v,
                    ));
                }
                Params { cable_length: self.params.cable_length * v, ..self.params }
                    .validate()
                    .map_err(|e| MpcError::invalid(at(), "a factor that leaves the model's parameters valid", e))?;
            }
        }
        if self.max_iter == 0 || self.max_iter > 10_000 {
            return Err(MpcError::invalid("max_iter", "1 ..= 10000", self.max_iter));
        }
        Ok(())
    }
}

/// Largest actuator lag a controller models (s): far beyond any rotor, and small enough that
/// its discretization stays well conditioned.
pub const MAX_LAG: f64 = 10.0;

/// Largest prediction horizon accepted; keeps the condensed QP small enough to build quickly.
pub const MAX_HORIZON: usize = 200;

fn positive(field: impl Into<FieldPath>, v: f64) -> Result<(), MpcError> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        Err(MpcError::invalid(field, "a finite number > 0", v))
    }
}

/// Errors of the controller layer: settings or step inputs that cannot be used.
#[derive(Debug, Clone, PartialEq, Error)]
#[non_exhaustive]
pub enum MpcError {
    /// A field has a value outside what it accepts.
    #[error("`{field}`: expected {expected}, got {got}")]
    Invalid {
        /// Where the field sits in the settings (or in a step's data).
        field: FieldPath,
        /// What the field accepts.
        expected: String,
        /// What it was given.
        got: String,
    },
    /// The model parameters or the model evaluation failed.
    #[error("params: {0}")]
    Model(#[from] ModelError),
}

impl MpcError {
    /// Builds an [`MpcError::Invalid`].
    pub fn invalid(field: impl Into<FieldPath>, expected: impl Into<String>, got: impl std::fmt::Display) -> Self {
        Self::Invalid { field: field.into(), expected: expected.into(), got: got.to_string() }
    }

    /// The field the error is about.
    pub fn field(&self) -> FieldPath {
        match self {
            Self::Invalid { field, .. } => field.clone(),
            Self::Model(ModelError::InvalidParameter { name, .. }) => FieldPath::new("params").key(*name),
            Self::Model(_) => FieldPath::new("params"),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn presets_validate() {
        Settings::paper().validate().unwrap();
        Settings::tuned().validate().unwrap();
        assert_eq!(Settings::default(), Settings::tuned());
        assert_eq!(Settings::preset("paper"), Some(Settings::paper()));
        assert!(Settings::preset("fast").is_none());
    }

    #[test]
    fn default_input_bounds_follow_the_parameters() {
        let b = default_input_bounds(&Params::default());
        assert!((b.upper[0] - 8.428).abs() < 1e-12);
        assert_eq!(b.lower[0], 0.0);
        assert!((b.upper[2] - 0.1 * 8.428 / 4.0).abs() < 1e-12);
        assert!(!b.soft);
    }

    #[test]
    fn nu_greater_than_ny_is_rejected_by_name() {
        let mut s = Settings::paper();
        s.nu = 11;
        let e = s.validate().unwrap_err();
        assert_eq!(e.field(), "nu");
        assert!(e.to_string().contains("1 ..= ny (10)"), "{e}");
    }

    #[test]
    fn lower_above_upper_is_rejected_by_name() {
        let mut s = Settings::paper();
        s.constraints.outputs.lower[6] = 0.2;
        let e = s.validate().unwrap_err();
        assert_eq!(e.field(), "constraints.outputs.lower.alpha");
    }

    #[test]
    fn non_positive_parameter_is_rejected_by_name() {
        let mut s = Settings::paper();
        s.params.cable_length = -0.35;
        assert_eq!(s.validate().unwrap_err().field(), "params.cable_length");
        let mut s = Settings::paper();
        s.ts = f64::NAN;
        assert_eq!(s.validate().unwrap_err().field(), "ts");
        let mut s = Settings::paper();
        s.r[1] = 0.0;
        assert_eq!(s.validate().unwrap_err().field(), "r.tau_psi");
        let mut s = Settings::paper();
        s.ny = 0;
        assert_eq!(s.validate().unwrap_err().field(), "ny");
    }
}
