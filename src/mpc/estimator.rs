//! State estimators: the paper's independent model, full-state feedback, a steady-state Kalman filter.
//!
//! The Kalman filter's gain comes from the hover linearization (so it is computed once per
//! design), but by default its prediction runs the nonlinear model over the sample (a
//! constant-gain extended Kalman filter): the linear model's error during a fast transient is
//! then not mistaken for a disturbance, which is what made the disturbance states slow the
//! calm transient. See docs/robustness.md.

use std::sync::Arc;

use nalgebra::{DMatrix, DVector};

use crate::model::{
    rk4_step, Input, LinearModel, Output, Params, State, NU, NX, NY, OUTPUT_STATE_INDEX,
};

use super::riccati::{kalman_covariance, kalman_gain_of, kalman_startup_gains};
use super::settings::{EstimatorKind, KalmanPrediction, KalmanSettings, MpcError};

/// What the predictions start from at one step.
#[derive(Debug, Clone)]
pub struct Estimate {
    /// State estimate (positions absolute, the rest in deviation from hover).
    pub x: State,
    /// Output offset held over the horizon (the independent model's d̂; zero otherwise).
    pub d_out: Output,
    /// Estimated constant generalized-force disturbances (Kalman with disturbance states).
    pub d_force: Option<DVector<f64>>,
    /// A Kalman bank's update for this measurement, committed with the step (`None` with a
    /// single model).
    bank: Option<BankUpdate>,
    /// The position noise learnt from the residuals, after this measurement
    /// ([`KalmanSettings::estimate_noise`]).
    noise: Option<NoiseUpdate>,
}

impl Estimate {
    /// The position sensor noise σ `[x y z]` (m) learnt from the filter's residuals up to this
    /// measurement, past [`NOISE_DEAD_ZONE`] ([`KalmanSettings::estimate_noise`]); zeros
    /// without the estimate or before it has evidence.
    pub fn learnt_noise(&self) -> [f64; 3] {
        self.noise.as_ref().map_or([0.0; 3], |n| n.sigma)
    }

    /// With a bank, every model's log-likelihood deficit after this measurement (the
    /// controller's own model first); `None` with a single model.
    pub fn bank_scores(&self) -> Option<&[f64]> {
        self.bank.as_ref().map(|b| b.scores.as_slice())
    }

    /// With a bank, every model's weight in this estimate (summing to 1); `None` with a single
    /// model.
    pub fn bank_weights(&self) -> Option<Vec<f64>> {
        self.bank.as_ref().map(|b| Kalman::weights(&b.scores))
    }
}

/// What a step of a bank of Kalman filters computes before it is committed: every model's
/// posterior and innovation score after this measurement.
#[derive(Debug, Clone)]
struct BankUpdate {
    posts: Vec<DVector<f64>>,
    scores: Vec<f64>,
}

/// A state with the coordinates of the measurement and zero velocities: how the independent
/// model and the Kalman filter start, so that the first residual is zero.
fn state_from_outputs(y: &Output) -> State {
    let mut x = State::zeros();
    for (i, &s) in OUTPUT_STATE_INDEX.iter().enumerate() {
        x[s] = y[i];
    }
    x
}

/// The estimators, each holding only what it needs between steps.
#[derive(Debug, Clone)]
pub enum Estimator {
    /// Paper's independent model: `x̂⁺ = A x̂ + B (u − u_eq)`, `d̂ = y − C x̂`.
    Independent {
        /// Discrete model.
        model: LinearModel,
        /// Model state for the coming step; `None` before the first measurement.
        xhat: Option<State>,
    },
    /// The measured state is the estimate.
    FullState,
    /// Steady-state Kalman filter on the model augmented with disturbance states.
    Kalman(Box<Kalman>),
}

/// Steady-state Kalman filter in predictor–corrector form. With a bank of models (cable
/// lengths other than the controller's, [`KalmanSettings::cable_bank`]) one such filter runs per
/// model, side by side on the same measurements and inputs, and the estimate is their blend
/// weighted by how likely each model's predictions have made the measurements: multiple-model adaptive
/// estimation (docs/robustness.md, "A bank of cable lengths").
#[derive(Debug, Clone)]
pub struct Kalman {
    /// The designs, one per model (the controller's own first), shared by every filter built
    /// from the same settings.
    gains: Arc<[KalmanGains]>,
    nd: usize,
    /// Each model's prior for the coming step; `None` before the first measurement.
    prior: Option<Vec<DVector<f64>>>,
    /// Each model's log-likelihood deficit: how much less likely than the most likely model
    /// the measurements so far make it, in [0, [`BANK_FLOOR`]] (with a bank; a single filter
    /// keeps `[0]`).
    scores: Vec<f64>,
    /// With the noise estimate ([`KalmanSettings::estimate_noise`]): what its statistic reads
    /// per unit of sensor noise on each position coordinate ([`noise_readings`]).
    noise_reading: Option<NoiseReading>,
    /// The noise estimate's memory with the σ it reads (read once, when it is committed or
    /// restored); `None` before the first measurement.
    noise: Option<NoiseUpdate>,
    /// How many measurements the filter has taken, counted up to one past its longest
    /// start-up: which start-up gain the next one takes.
    seen: u32,
}

/// How near the steady-state gain a start-up gain must come, row by row relative to the row's
/// largest entry, for the start-up to end ([`KalmanSettings::initial_disturbance`]).
pub const STARTUP_REACH: f64 = 1e-2;

/// The x and y position noise (m) the start-up gains are designed for when none is stated and
/// the noise estimate is on ([`KalmanSettings::initial_disturbance`]): a start-up designed for
/// none reads noise it is not told of as force at once, and the approach overshoots (the paper
/// mission under 5 mm told nothing: 66 mm median, 40 mm designed for 5 mm; docs/robustness.md,
/// "The forces of the start"). The steady-state gains are not moved by it.
pub const STARTUP_NOISE_XY: f64 = 5e-3;

/// Most start-up gains a filter keeps: 40 samples (4 s at the paper's 0.1 s). The default
/// start-up reaches [`STARTUP_REACH`] within 8 samples for no noise (none stated, the noise
/// estimate off), 11 for 5 mm (stated, or [`STARTUP_NOISE_XY`] assumed) and 21 with 2 cm
/// stated; a slower one ends here and takes the steady-state gain.
pub const STARTUP_MAX: usize = 40;

/// Largest log-likelihood deficit a bank's model can fall behind the best one (a weight of
/// e⁻¹⁰ ≈ 4.5e-5 relative to it): no model is ruled out for good, so one that becomes right
/// later (a payload picked up, a cable that stretches) takes over within a few samples of
/// evidence.
pub const BANK_FLOOR: f64 = 10.0;

/// The z noise levels (m) the noise estimate's designs are told ([`KalmanGains::z_column`]):
/// its gain follows the learnt z noise between them, so that learnt noise slows the vertical
/// force as stated noise does ([`KalmanSettings::noise_reference`]). Only the controller's own
/// model holds them (a Riccati solve each); a bank's other models take the same change of
/// their z column, since the vertical channel of the hover model does not see the cable.
pub const Z_NOISE_LADDER: [f64; 4] = [2e-3, 4e-3, 8e-3, 1.6e-2];

/// Where z noise `sigma` (m) falls on a ladder of `levels` (ascending, above `told`, the
/// design's own): the entry below (`None`: the design's own, at `told`), the entry above and
/// the weight of the one above, for linear interpolation in σ; past the last level, the last
/// with weight 1. `None` at or below `told`, or on an empty ladder: the design's own.
fn ladder_point(told: f64, levels: impl Iterator<Item = f64>, sigma: f64) -> Option<(Option<usize>, usize, f64)> {
    if sigma <= told {
        return None;
    }
    let mut below = (None, told);
    let mut last = None;
    for (i, level) in levels.enumerate() {
        if sigma <= level {
            return Some((below.0, i, (sigma - below.1) / (level - below.1)));
        }
        below = (Some(i), level);
        last = Some(i);
    }
    last.map(|i| (Some(i), i, 1.0))
}

/// Forgetting per sample of the position noise's running estimate
/// ([`KalmanSettings::estimate_noise`]): about the last 10 s at the paper's sample time.
pub const NOISE_FORGETTING: f64 = 0.99;

/// Speed (m/s) of a coordinate's estimate below which its residuals count towards its noise:
/// while the vehicle manoeuvres the residuals also hold what the model misses of the manoeuvre
/// (in calm air the climb alone reads as 3 mm of noise on z). Not lower: under 5 mm of noise
/// on z the estimated climb rate itself jitters past 0.1 m/s, and a gate there keeps only the
/// quieter samples (z read 3.1 mm for 5).
pub const NOISE_HOVER_SPEED: f64 = 0.3;

/// Learnt noise below this σ (m) is none, and above it counts as `√(σ² − dead²)`: in calm air
/// what the model misses reads as a fraction of a millimetre, which must not move the box.
pub const NOISE_DEAD_ZONE: f64 = 1e-3;

/// How much evidence (the running weight, 1 − forgetting^n for n samples) the noise estimate
/// needs before it speaks: 10 hovering samples.
const NOISE_MIN_WEIGHT: f64 = 0.095;

/// The z noise σ (m) the filter's z gain assumes until the noise estimate has its evidence on z
/// ([`NOISE_MIN_WEIGHT`] of hovering samples), when it learnt no more: the gain of
/// [`Z_NOISE_LADDER`]'s first level, which learns the vertical force 157 times more slowly than
/// the calm rate. A session's client seldom states its noise, and before the vehicle has hovered
/// nothing tells noise from a manoeuvre; learnt at the calm rate through the climb, the vertical
/// force follows the noise and the thrust jitter pumps a short or lagging pendulum. In calm air
/// the hovering samples read next to no noise and the calm gain returns within a few seconds
/// (the climb's end reads as about 1.4 mm at first on the paper mission; docs/robustness.md,
/// "Before the noise is heard").
pub const NOISE_PRIOR_Z: f64 = 2e-3;

/// What the position noise estimate carries between steps, per position coordinate: the last
/// posterior residual, the running (exponentially weighted) sum of half the squared first
/// differences of the residual while hovering, and the running weight of those samples.
#[derive(Debug, Clone, Copy, PartialEq)]
struct NoiseMemory {
    last: [f64; 3],
    sum: [f64; 3],
    weight: [f64; 3],
}

/// What the noise statistic reads per unit of sensor noise, per position coordinate
/// ([`noise_readings`]): for the design's own gain, and on z for each gain of its ladder
/// ([`KalmanGains::z_column`]), since the z gain follows the learnt noise and the reading
/// follows the gain.
#[derive(Debug, Clone)]
struct NoiseReading {
    base: [f64; 3],
    told_z: f64,
    /// `(level, reading on z)` per ladder design, in order.
    z: Vec<(f64, f64)>,
}

impl NoiseReading {
    fn new(g: &KalmanGains) -> Self {
        let base = noise_readings(&g.a, &g.c, &g.l);
        let z = g
            .z_ladder
            .iter()
            .map(|(level, column)| {
                let mut l = g.l.clone();
                l.set_column(2, column);
                (*level, noise_readings(&g.a, &g.c, &l)[2])
            })
            .collect();
        Self { base, told_z: g.told_z, z }
    }

    /// The reading on z with the gain for learnt z noise `sigma`, interpolated as the gain is.
    fn z_at(&self, sigma: f64) -> f64 {
        match ladder_point(self.told_z, self.z.iter().map(|z| z.0), sigma) {
            None => self.base[2],
            Some((below, above, t)) => below.map_or(self.base[2], |i| self.z[i].1) * (1.0 - t) + self.z[above].1 * t,
        }
    }

    /// The σ a memory reads: on z the fixed point of σ = statistic / reading(σ) (a few
    /// iterations from the design's own reading; the reading moves slowly with σ).
    fn sigma(&self, m: &NoiseMemory) -> [f64; 3] {
        let mut reading = self.base;
        let mut sigma = m.sigma(&reading);
        for _ in 0..6 {
            reading[2] = self.z_at(sigma[2]);
            sigma = m.sigma(&reading);
        }
        sigma
    }
}

/// A step's update of the noise estimate: the memory after it and the σ it reads.
#[derive(Debug, Clone, Copy, PartialEq)]
struct NoiseUpdate {
    memory: NoiseMemory,
    sigma: [f64; 3],
}

impl NoiseMemory {
    /// No residual seen, no evidence.
    const EMPTY: Self = Self { last: [0.0; 3], sum: [0.0; 3], weight: [0.0; 3] };

    /// After the posterior `post` for `y` (`prev`: the memory before, `None` at the first
    /// measurement).
    fn update(prev: Option<&Self>, post: &DVector<f64>, y: &Output, c_mat: &DMatrix<f64>) -> Self {
        let fitted = c_mat * post;
        let mut memory = Self::EMPTY;
        for c in 0..3 {
            let r = y[c] - fitted[c];
            memory.last[c] = r;
            let (mut sum, mut weight) = prev.map_or((0.0, 0.0), |p| (p.sum[c], p.weight[c]));
            // Velocity of coordinate c: the state is [x ẋ y ẏ z ż …].
            if let Some(p) = prev.filter(|_| post[2 * c + 1].abs() < NOISE_HOVER_SPEED) {
                let d = r - p.last[c];
                sum = NOISE_FORGETTING * sum + (1.0 - NOISE_FORGETTING) * 0.5 * d * d;
                weight = NOISE_FORGETTING * weight + (1.0 - NOISE_FORGETTING);
            }
            memory.sum[c] = sum;
            memory.weight[c] = weight;
        }
        memory
    }

    /// The σ per position coordinate this memory reads: the statistic's running RMS over
    /// `reading`, past [`NOISE_DEAD_ZONE`]; 0 before [`NOISE_MIN_WEIGHT`] of evidence.
    fn sigma(&self, reading: &[f64; 3]) -> [f64; 3] {
        std::array::from_fn(|c| {
            if self.weight[c] >= NOISE_MIN_WEIGHT && reading[c] > 0.0 {
                let raw = (self.sum[c] / self.weight[c]).sqrt() / reading[c];
                (raw * raw - NOISE_DEAD_ZONE * NOISE_DEAD_ZONE).max(0.0).sqrt()
            } else {
                0.0
            }
        })
    }

    fn to_vec(self) -> Vec<f64> {
        self.last.iter().chain(&self.sum).chain(&self.weight).copied().collect()
    }
}

/// Per position coordinate, the standard deviation of the noise statistic (half the squared
/// first difference of the posterior residual `y − C x̂`, square-rooted) per unit of white
/// sensor noise on the positions, for this steady-state design: the error dynamics
/// `e⁺ = A (I − L C) e − A L v` driven by unit noise on x, y and z, their stationary
/// covariance by doubling, and the residual `r = (I − C L)(C e + v)`'s variance and lag-one
/// covariance from it. The nonlinear prediction is the linear one near hover.
fn noise_readings(a: &DMatrix<f64>, c_mat: &DMatrix<f64>, l: &DMatrix<f64>) -> [f64; 3] {
    let n = a.nrows();
    let eye_n = DMatrix::<f64>::identity(n, n);
    let eye_y = DMatrix::<f64>::identity(NY, NY);
    let f = a * (&eye_n - l * c_mat);
    let gv = -(a * l);
    let mut v = DMatrix::<f64>::zeros(NY, NY);
    for c in 0..3 {
        v[(c, c)] = 1.0;
    }
    // Σ = Σₖ Fᵏ (G V Gᵀ) Fᵀᵏ by doubling: S ← S + Fₖ S Fₖᵀ, Fₖ ← Fₖ².
    let mut sigma = &gv * &v * gv.transpose();
    let mut fk = f.clone();
    for _ in 0..40 {
        let add = &fk * &sigma * fk.transpose();
        let done = add.norm() <= 1e-12 * sigma.norm().max(1e-300);
        sigma += add;
        fk = &fk * &fk;
        if done || !sigma.iter().all(|x| x.is_finite()) {
            break;
        }
    }
    let d = &eye_y - c_mat * l;
    let h = &d * c_mat;
    let var_r = &h * &sigma * h.transpose() + &d * &v * d.transpose();
    let cov1 = &h * &f * &sigma * h.transpose() + &h * &gv * &v * d.transpose();
    std::array::from_fn(|c| {
        let var_dr = 2.0 * var_r[(c, c)] - 2.0 * cov1[(c, c)];
        if var_dr.is_finite() && var_dr > 0.0 { (0.5 * var_dr).sqrt() } else { 0.0 }
    })
}

/// The augmented model and gain of a Kalman design.
#[derive(Debug)]
struct KalmanGains {
    a: DMatrix<f64>,
    b: DMatrix<f64>,
    c: DMatrix<f64>,
    l: DMatrix<f64>,
    /// The start-up gains ([`KalmanSettings::initial_disturbance`]): the time-varying filter's
    /// from a covariance that does not know the forces yet, one per measurement from the
    /// second on, until they come within [`STARTUP_REACH`] of `l` (empty without them).
    startup: Vec<DMatrix<f64>>,
    /// With the noise estimate: the z column of the gain of the same design told each level
    /// of [`Z_NOISE_LADDER`] above the stated z noise, in order (empty otherwise).
    z_ladder: Vec<(f64, DVector<f64>)>,
    /// The stated z noise (m): where the ladder starts from the design's own column.
    told_z: f64,
    /// Inverse measurement variances, which weigh the innovations of a bank's scores.
    rn_inv: DVector<f64>,
    nd: usize,
    /// Nonlinear prediction: the model's parameters, the hover input, the sample time and the
    /// RK4 sub-steps per sample. `None` predicts with the linear model.
    nonlinear: Option<NonlinearPredictor>,
}

/// What the nonlinear prediction of the Kalman filter needs.
#[derive(Debug, Clone, Copy)]
struct NonlinearPredictor {
    params: Params,
    u_eq: Input,
    substeps: usize,
    h: f64,
    /// The modelled actuator lag τ per input (0 = instant).
    lag: [f64; NU],
}

/// Longest RK4 sub-step of the nonlinear prediction (s). The fastest mode of the hover model is
/// the swing (≈ 5.5 rad/s at the paper's parameters, faster for shorter cables); 20 ms keeps
/// ω·h ≤ 0.2 there even for a 0.1 m cable, where RK4's relative error per step is ~1e-5.
const MAX_SUBSTEP: f64 = 0.02;

/// One model of a Kalman design: its discrete model, disturbance input (16 × nd, or `None`)
/// and parameters (for the nonlinear prediction).
pub struct KalmanModel<'a> {
    /// Discrete hover model.
    pub model: &'a LinearModel,
    /// Disturbance input matrix.
    pub bd: Option<&'a DMatrix<f64>>,
    /// Physical parameters.
    pub params: Params,
}

impl Kalman {
    /// Designs the filter: one steady-state filter per model (the controller's own first).
    /// `ts` and `lag` are the controller's, for the nonlinear prediction.
    pub fn new(models: &[KalmanModel<'_>], s: &KalmanSettings, ts: f64, lag: &[f64; NU]) -> Result<Self, MpcError> {
        let gains = models
            .iter()
            .enumerate()
            .map(|(k, m)| KalmanGains::new(m.model, m.bd, s, &m.params, ts, lag, k == 0))
            .collect::<Result<Vec<_>, _>>()?;
        let nd = models.first().and_then(|m| m.bd).map_or(0, |b| b.ncols());
        let noise_reading = (s.estimate_noise && nd == NY).then(|| NoiseReading::new(&gains[0]));
        Ok(Self {
            scores: vec![0.0; gains.len()],
            gains: gains.into(),
            nd,
            prior: None,
            noise_reading,
            noise: None,
            seen: 0,
        })
    }
}

impl KalmanGains {
    /// One model's design; `ladder`: also the z columns of [`Z_NOISE_LADDER`] (the
    /// controller's own model only).
    fn new(
        model: &LinearModel,
        bd: Option<&DMatrix<f64>>,
        s: &KalmanSettings,
        params: &Params,
        ts: f64,
        lag: &[f64; NU],
        ladder: bool,
    ) -> Result<Self, MpcError> {
        let nd = bd.map_or(0, |b| b.ncols());
        let n = NX + nd;
        let mut a = DMatrix::zeros(n, n);
        a.view_mut((0, 0), (NX, NX)).copy_from(&model.a);
        if let Some(bd) = bd {
            a.view_mut((0, NX), (NX, nd)).copy_from(bd);
            a.view_mut((NX, NX), (nd, nd)).fill_with_identity();
        }
        let mut b = DMatrix::zeros(n, NU);
        b.view_mut((0, 0), (NX, NU)).copy_from(&model.b);
        let mut c = DMatrix::zeros(NY, n);
        c.view_mut((0, 0), (NY, NX)).copy_from(&model.c);
        let bd16 = DMatrix::from_iterator(NX, NU, model.b.iter().copied());
        let covariances = |s: &KalmanSettings| {
            let mut qn = DMatrix::zeros(n, n);
            qn.view_mut((0, 0), (NX, NX)).copy_from(&(&bd16 * bd16.transpose() * s.process));
            for i in 0..NX {
                qn[(i, i)] += s.identity;
            }
            for i in NX..n {
                // One disturbance per coordinate (Bd's columns follow the outputs' order).
                qn[(i, i)] = if nd == NY { s.disturbance_variance(i - NX) } else { s.disturbance };
            }
            let rn = DMatrix::from_diagonal(&DVector::from_iterator(NY, s.measurement_variances()));
            (qn, rn)
        };
        let undetectable =
            || MpcError::invalid("kalman", "a detectable design (the Riccati equation did not converge)", "these weights");
        // A design's noise covariances and steady-state P; its gain.
        let design = |s: &KalmanSettings| {
            let (qn, rn) = covariances(s);
            let p = kalman_covariance(&a, &c, &qn, &rn).ok_or_else(undetectable)?;
            Ok::<_, MpcError>((qn, rn, p))
        };
        let gain = |(_, rn, p): &(DMatrix<f64>, DMatrix<f64>, DMatrix<f64>)| kalman_gain_of(&c, p, rn).ok_or_else(undetectable);
        let rn_inv = DVector::from_iterator(NY, s.measurement_variances().map(|v| 1.0 / v));
        let own = design(s)?;
        let l = gain(&own)?;
        // The z column of the designs for learnt z noise above the stated (the gains follow the
        // learnt noise as they follow the stated one: above all, the vertical force slows).
        let mut z_ladder = Vec::new();
        if ladder && s.estimate_noise && nd == NY {
            for &level in Z_NOISE_LADDER.iter().filter(|&&v| v > s.noise_std[2]) {
                let mut t = *s;
                t.noise_std[2] = level;
                z_ladder.push((level, gain(&design(&t)?)?.column(2).into_owned()));
            }
        }
        // The start-up gains: the forces of the first samples are not known
        // (`initial_disturbance`), so the filter weighs its first residuals more on them. They
        // are designed for the noise the filter starts with: the stated, or, with the noise
        // estimate and none stated (it has no evidence yet), [`NOISE_PRIOR_Z`] on z and
        // [`STARTUP_NOISE_XY`] on x and y.
        let startup = if nd == NY && s.initial_disturbance.iter().any(|&v| v > 0.0) {
            let mut t = *s;
            if s.estimate_noise && s.noise_std[2] == 0.0 {
                t.noise_std[2] = NOISE_PRIOR_Z;
            }
            for c in 0..2 {
                if s.estimate_noise && s.noise_std[c] == 0.0 {
                    t.noise_std[c] = STARTUP_NOISE_XY;
                }
            }
            // The own design when the start-up assumes nothing (noise stated, or the estimate off).
            let d = if t == *s { own } else { design(&t)? };
            let mut extra = vec![0.0; n];
            extra[NX..NX + 3].copy_from_slice(&s.initial_disturbance);
            kalman_startup_gains(&a, &c, &d.0, &d.1, &d.2, &extra, STARTUP_REACH, STARTUP_MAX).ok_or_else(undetectable)?
        } else {
            Vec::new()
        };
        let nonlinear = (s.prediction == KalmanPrediction::Nonlinear).then(|| {
            let substeps = (ts / MAX_SUBSTEP).ceil().max(1.0) as usize;
            NonlinearPredictor {
                params: *params,
                u_eq: params.hover_input(),
                substeps,
                h: ts / substeps as f64,
                lag: *lag,
            }
        });
        Ok(Self { a, b, c, l, startup, z_ladder, told_z: s.noise_std[2], rn_inv, nd, nonlinear })
    }

    /// The prior of the next step from this step's posterior and applied input (deviation),
    /// with the actuators at `act_dev` (deviation) at the start of the sample.
    ///
    /// Nonlinear: RK4 of the model over the sample with the command held (through the
    /// modelled actuator lag, held at its exact mean over each RK4 sub-step), plus the linear effect `Bd d` of the estimated disturbances; the disturbances
    /// themselves are constant. Where the model cannot be integrated (pitch at ±90°, overflow)
    /// the linear prediction is used, so the filter always has a prior.
    fn predict(&self, post: &DVector<f64>, u_dev: &Input, act_dev: &Input) -> DVector<f64> {
        let g = self;
        let u = DVector::from_iterator(NU, u_dev.iter().copied());
        let linear = || &g.a * post + &g.b * &u;
        let Some(nl) = &g.nonlinear else {
            return linear();
        };
        let mut x = State::from_iterator(post.rows(0, NX).iter().copied());
        let u_abs = nl.u_eq + u_dev;
        let a0 = nl.u_eq + act_dev;
        for k in 0..nl.substeps {
            let t0 = k as f64 * nl.h;
            // Held over the sub-step: the lagged actuator's exact mean over it.
            let applied = Input::from_fn(|i, _| {
                let tau = nl.lag[i];
                if tau > 0.0 {
                    let mean = tau / nl.h * ((-t0 / tau).exp() - (-(t0 + nl.h) / tau).exp());
                    u_abs[i] + (a0[i] - u_abs[i]) * mean
                } else {
                    u_abs[i]
                }
            });
            match rk4_step(&nl.params, &x, &applied, nl.h) {
                Ok(next) => x = next,
                Err(_) => return linear(),
            }
        }
        let mut prior = DVector::zeros(NX + self.nd);
        prior.rows_mut(0, NX).copy_from(&x);
        if self.nd > 0 {
            let d = post.rows(NX, self.nd);
            let bd = g.a.view((0, NX), (NX, self.nd));
            let mut xs = prior.rows_mut(0, NX);
            xs += bd * d;
            prior.rows_mut(NX, self.nd).copy_from(&d);
        }
        prior
    }

    /// The posterior from a prior (`None`: the first measurement, with zero velocities and
    /// disturbances), and the innovation's energy weighed by the measurement variances; with
    /// z noise learnt above the stated, `z_change` is what the z column of the gain gains for
    /// it ([`KalmanGains::z_column`] of the own model, less its own column). After `seen`
    /// measurements, while the start-up lasts, its gain is used instead, as it was designed
    /// (for the noise the filter starts with), and `z_change` is not.
    fn correct(
        &self,
        prior: Option<&DVector<f64>>,
        y: &Output,
        z_change: Option<&DVector<f64>>,
        seen: u32,
    ) -> (DVector<f64>, f64) {
        let startup = (seen as usize).checked_sub(1).and_then(|k| self.startup.get(k));
        let (l, z_change) = match startup {
            Some(l) => (l, None),
            None => (&self.l, z_change),
        };
        let prior = prior.cloned().unwrap_or_else(|| {
            let mut v = DVector::zeros(NX + self.nd);
            v.rows_mut(0, NX).copy_from(&state_from_outputs(y));
            v
        });
        let innovation = DVector::from_iterator(NY, y.iter().copied()) - &self.c * &prior;
        let energy = innovation.iter().zip(self.rn_inv.iter()).map(|(e, w)| e * e * w).sum();
        let mut post = prior + l * &innovation;
        if let Some(change) = z_change {
            post += change * innovation[2];
        }
        (post, energy)
    }

    /// The z column of the gain for z noise `sigma` (m) learnt above the stated: linear in σ
    /// between the ladder's designs (from the design's own column at the stated noise), the
    /// last one's beyond it; `None` at or below the stated noise, or without a ladder.
    fn z_column(&self, sigma: f64) -> Option<DVector<f64>> {
        let (below, above, t) = ladder_point(self.told_z, self.z_ladder.iter().map(|z| z.0), sigma)?;
        let upper = &self.z_ladder[above].1 * t;
        Some(match below {
            None => self.l.column(2) * (1.0 - t) + upper,
            Some(i) => &self.z_ladder[i].1 * (1.0 - t) + upper,
        })
    }
}

impl Kalman {
    /// The z noise σ (m) that picks this step's z gain ([`KalmanGains::z_column`]): the one
    /// learnt up to the last committed step; until the estimate has its evidence on z,
    /// [`NOISE_PRIOR_Z`] when no z noise is stated (stated noise is the client's word); 0
    /// without the estimate.
    fn z_gain_noise(&self) -> f64 {
        if self.noise_reading.is_none() {
            return 0.0;
        }
        match &self.noise {
            Some(n) if n.memory.weight[2] >= NOISE_MIN_WEIGHT => n.sigma[2],
            // Before its evidence the estimate reads nothing (`NoiseMemory::sigma`).
            _ if self.gains[0].told_z == 0.0 => NOISE_PRIOR_Z,
            _ => 0.0,
        }
    }

    /// Back to before the first measurement.
    fn reset(&mut self) {
        self.prior = None;
        self.scores.fill(0.0);
        self.noise = None;
        self.seen = 0;
    }

    /// The longest start-up of the bank's filters (0 without start-up gains).
    fn startup_len(&self) -> u32 {
        self.gains.iter().map(|g| g.startup.len()).max().unwrap_or(0) as u32
    }

    /// How many values the noise estimate adds to the memory: 9 with it, 0 without.
    fn noise_len(&self) -> usize {
        if self.noise_reading.is_some() {
            9
        } else {
            0
        }
    }

    /// Each model's weight from its score, the posterior probability `exp(−s)` normalized
    /// to sum to 1. Before any measurement every model weighs the same.
    fn weights(scores: &[f64]) -> Vec<f64> {
        let w: Vec<f64> = scores.iter().map(|s| (-s).exp()).collect();
        let total: f64 = w.iter().sum();
        w.into_iter().map(|v| v / total).collect()
    }

    /// The posterior the controller uses for `y` and, with a bank, every model's posterior
    /// and score after it. A model's log-likelihood gains `−½ eᵀ R⁻¹ e` from this innovation
    /// (recursive Bayes over the bank); the estimate is the blend of the posteriors by
    /// [`Kalman::weights`]. Innovations that do not tell the models apart (a steady state that
    /// every model explains) leave the weights where they were.
    fn correct(&self, y: &Output) -> (DVector<f64>, Option<BankUpdate>) {
        let prior = |k: usize| self.prior.as_ref().map(|p| &p[k]);
        let own = &self.gains[0];
        let z_change = own.z_column(self.z_gain_noise()).map(|c| c - own.l.column(2));
        if self.gains.len() == 1 {
            return (own.correct(prior(0), y, z_change.as_ref(), self.seen).0, None);
        }
        let mut posts = Vec::with_capacity(self.gains.len());
        let mut log_likelihood = Vec::with_capacity(self.gains.len());
        for (k, g) in self.gains.iter().enumerate() {
            let (post, energy) = g.correct(prior(k), y, z_change.as_ref(), self.seen);
            posts.push(post);
            log_likelihood.push(-self.scores[k] - 0.5 * energy);
        }
        let best = log_likelihood.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        let scores: Vec<f64> = log_likelihood.iter().map(|l| (best - l).min(BANK_FLOOR)).collect();
        let mut blend = DVector::zeros(posts[0].len());
        for (p, w) in posts.iter().zip(Self::weights(&scores)) {
            blend.axpy(w, p, 1.0);
        }
        (blend, Some(BankUpdate { posts, scores }))
    }
}

impl Estimator {
    /// Builds the estimator of `kind` for the discrete model. A Kalman filter runs one
    /// filter per entry of `models` (the first is `model` itself, with its disturbance input
    /// and parameters; further ones make a bank).
    pub fn new(
        kind: EstimatorKind,
        model: &LinearModel,
        models: &[KalmanModel<'_>],
        kalman: &KalmanSettings,
        ts: f64,
        lag: &[f64; NU],
    ) -> Result<Self, MpcError> {
        Ok(match kind {
            EstimatorKind::IndependentModel => Self::Independent { model: model.clone(), xhat: None },
            EstimatorKind::FullState => Self::FullState,
            EstimatorKind::Kalman => Self::Kalman(Box::new(Kalman::new(models, kalman, ts, lag)?)),
        })
    }

    /// Whether steps must carry the full state.
    pub fn needs_state(&self) -> bool {
        matches!(self, Self::FullState)
    }

    /// The estimate for this measurement, without changing anything (a step that is rejected
    /// later leaves the estimator as it was).
    pub fn estimate(&self, y: &Output, state: Option<&State>) -> Estimate {
        match self {
            Self::Independent { model, xhat } => {
                let x = xhat.unwrap_or_else(|| state_from_outputs(y));
                Estimate { x, d_out: y - model.c * x, d_force: None, bank: None, noise: None }
            }
            Self::FullState => Estimate {
                // Steps are validated to carry the state; outputs alone are the safe reading.
                x: state.copied().unwrap_or_else(|| state_from_outputs(y)),
                d_out: Output::zeros(),
                d_force: None,
                bank: None,
                noise: None,
            },
            Self::Kalman(k) => {
                let (post, bank) = k.correct(y);
                let noise = k.noise_reading.as_ref().map(|r| {
                    let memory = NoiseMemory::update(k.noise.as_ref().map(|n| &n.memory), &post, y, &k.gains[0].c);
                    NoiseUpdate { memory, sigma: r.sigma(&memory) }
                });
                let x = State::from_iterator(post.rows(0, NX).iter().copied());
                let d_force = (k.nd > 0).then(|| post.rows(NX, k.nd).into_owned());
                Estimate { x, d_out: Output::zeros(), d_force, bank, noise }
            }
        }
    }

    /// Advances the estimator past this step, given the estimate it used, the applied input
    /// and the actuators' state at the start of the step (both in deviation from hover; the
    /// actuators equal the previous input when no lag is modelled).
    pub fn commit(&mut self, est: &Estimate, u_dev: &Input, act_dev: &Input) {
        match self {
            Self::Independent { model, xhat } => *xhat = Some(model.a * est.x + model.b * u_dev),
            Self::FullState => {}
            Self::Kalman(k) => {
                let mut post = DVector::zeros(NX + k.nd);
                post.rows_mut(0, NX).copy_from(&est.x);
                if let Some(d) = &est.d_force {
                    post.rows_mut(NX, k.nd).copy_from(d);
                }
                let priors = match &est.bank {
                    None => vec![k.gains[0].predict(&post, u_dev, act_dev)],
                    Some(bank) => {
                        // Each model goes on from its own posterior, not from the blend.
                        k.scores.clone_from(&bank.scores);
                        let models = k.gains.iter().zip(&bank.posts);
                        models.map(|(g, p)| g.predict(p, u_dev, act_dev)).collect()
                    }
                };
                k.prior = Some(priors);
                k.noise = est.noise;
                k.seen = (k.seen + 1).min(k.startup_len() + 1);
            }
        }
    }

    /// With a bank of Kalman models, each model's weight in the last estimate (the
    /// controller's own first, then [`KalmanSettings::cable_bank`]'s in order); `None` for a
    /// single filter and every other estimator.
    pub fn model_weights(&self) -> Option<Vec<f64>> {
        match self {
            Self::Kalman(k) if k.gains.len() > 1 => Some(Kalman::weights(&k.scores)),
            _ => None,
        }
    }

    /// With the noise estimate ([`KalmanSettings::estimate_noise`]), the position sensor noise
    /// σ `[x y z]` (m) learnt up to the last committed measurement ([`Estimate::learnt_noise`]);
    /// `None` without it.
    pub fn learnt_noise(&self) -> Option<[f64; 3]> {
        match self {
            Self::Kalman(k) => k.noise_reading.as_ref().map(|_| k.noise.map_or([0.0; 3], |n| n.sigma)),
            _ => None,
        }
    }

    /// With a bank of Kalman models, each model's log-likelihood deficit after the last
    /// committed measurement (the controller's own first); `None` otherwise.
    pub fn bank_scores(&self) -> Option<&[f64]> {
        match self {
            Self::Kalman(k) if k.gains.len() > 1 => Some(&k.scores),
            _ => None,
        }
    }

    /// What the estimator carries between steps, as plain numbers: the independent model's
    /// x̂ (16 values) or the Kalman prior (16 + disturbance states), and for a bank of K
    /// Kalman models, the K priors followed by the K scores; then, with the noise estimate,
    /// its 9 values (per position coordinate the last residual, the running sum and the
    /// running weight); last, with start-up gains ([`KalmanSettings::initial_disturbance`]),
    /// how many measurements it has taken (counted up to one past the start-up); `None`
    /// before the first measurement and for full-state feedback.
    pub fn memory(&self) -> Option<Vec<f64>> {
        match self {
            Self::Independent { xhat, .. } => xhat.map(|x| x.as_slice().to_vec()),
            Self::FullState => None,
            Self::Kalman(k) => k.prior.as_ref().map(|priors| {
                let mut m: Vec<f64> = priors.iter().flat_map(|p| p.iter().copied()).collect();
                if k.gains.len() > 1 {
                    m.extend_from_slice(&k.scores);
                }
                if k.noise_reading.is_some() {
                    let memory = k.noise.map_or(NoiseMemory::EMPTY, |n| n.memory);
                    m.extend(memory.to_vec());
                }
                if k.startup_len() > 0 {
                    m.push(f64::from(k.seen));
                }
                m
            }),
        }
    }

    /// Puts back what [`Estimator::memory`] returned. A vector of the wrong length for this
    /// estimator is refused and nothing changes.
    pub fn set_memory(&mut self, memory: Option<&[f64]>) -> Result<(), MpcError> {
        let expected = match self {
            Self::Independent { .. } => NX,
            Self::FullState => 0,
            Self::Kalman(k) => {
                let models = k.gains.len();
                models * (NX + k.nd)
                    + if models > 1 { models } else { 0 }
                    + k.noise_len()
                    + usize::from(k.startup_len() > 0)
            }
        };
        if let Some(m) = memory {
            if m.len() != expected || expected == 0 {
                return Err(MpcError::invalid(
                    "estimator",
                    format!("estimator memory of {expected} values"),
                    format!("{} values", m.len()),
                ));
            }
        }
        match self {
            Self::Independent { xhat, .. } => *xhat = memory.map(State::from_column_slice),
            Self::FullState => {}
            Self::Kalman(k) => {
                let models = k.gains.len();
                let n = NX + k.nd;
                let Some(m) = memory else {
                    k.reset();
                    return Ok(());
                };
                let banked = models * n + if models > 1 { models } else { 0 };
                let scores = if models > 1 { m[models * n..banked].to_vec() } else { vec![0.0] };
                if !scores.iter().all(|s| (0.0..=BANK_FLOOR).contains(s)) {
                    return Err(MpcError::invalid(
                        "estimator",
                        format!("a bank's scores in [0, {BANK_FLOOR}]"),
                        format!("{scores:?}"),
                    ));
                }
                let startup = k.startup_len();
                let (m, seen) = if startup > 0 {
                    let (rest, last) = m.split_at(m.len() - 1);
                    let count = last[0];
                    if !(count >= 1.0 && count <= f64::from(startup + 1) && count.fract() == 0.0) {
                        return Err(MpcError::invalid(
                            "estimator",
                            format!("a count of measurements taken, a whole number in [1, {}]", startup + 1),
                            count,
                        ));
                    }
                    (rest, count as u32)
                } else {
                    (m, 0)
                };
                let noise = match &m[banked..] {
                    [] => None,
                    v => {
                        let memory = NoiseMemory {
                            last: [v[0], v[1], v[2]],
                            sum: [v[3], v[4], v[5]],
                            weight: [v[6], v[7], v[8]],
                        };
                        let sane = memory.last.iter().all(|x| x.is_finite())
                            && memory.sum.iter().all(|x| x.is_finite() && *x >= 0.0)
                            && memory.weight.iter().all(|w| (0.0..=1.0).contains(w));
                        if !sane {
                            return Err(MpcError::invalid(
                                "estimator",
                                "a noise estimate of finite residuals, sums >= 0 and weights in [0, 1]",
                                format!("{v:?}"),
                            ));
                        }
                        k.noise_reading.as_ref().map(|r| NoiseUpdate { memory, sigma: r.sigma(&memory) })
                    }
                };
                k.prior = Some((0..models).map(|i| DVector::from_column_slice(&m[i * n..(i + 1) * n])).collect());
                k.scores = scores;
                k.noise = noise;
                k.seen = seen;
            }
        }
        Ok(())
    }

    /// Forgets everything learned from measurements.
    pub fn reset(&mut self) {
        match self {
            Self::Independent { xhat, .. } => *xhat = None,
            Self::FullState => {}
            Self::Kalman(k) => k.reset(),
        }
    }
}
