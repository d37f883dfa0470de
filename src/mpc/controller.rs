//! `Controller::step`: one measurement in, one graded input out, with diagnostics.

use std::sync::{Arc, Mutex, Weak};
use std::time::{Duration, Instant};

use nalgebra::{DMatrix, DVector};

use crate::model::{
    discretize_zoh, linearize, Channels, FieldPath, Input, LinearModel, Output, State, NU, NX, NY,
    OUTPUT_STATE_INDEX,
};

use super::active_set::{ActiveSetQp, AsError, AsStatus};
use super::clarabel_qp::{ClarabelOutcome, ClarabelQp};
use super::adaptation::TorqueGain;
use super::estimator::{Estimate, Estimator, KalmanModel};
use super::prediction::{ModelMatrices, Prediction};
use super::qp::{noise_terms, BoundsPreview, Layout, StepData};
use super::riccati::lqr_gain;
use super::settings::{ControllerKind, EstimatorKind, MpcError, Settings, SolverKind, SWING_CHANNELS};

/// The reference the controller tracks at a step.
#[derive(Debug, Clone, Copy)]
pub enum ReferenceInput<'a> {
    /// One output vector for the whole horizon.
    Setpoint(Output),
    /// The reference at steps k+1, k+2, …; shorter than ny holds its last entry, longer is cut.
    Preview(&'a [Output]),
}

/// One step's input to the controller.
#[derive(Debug, Clone, Copy)]
pub struct Measurement<'a> {
    /// Measured outputs `[x y z ψ θ φ α β]`.
    pub outputs: Output,
    /// Measured full state, required by the full-state estimator, ignored by the others.
    pub state: Option<State>,
    /// What to track.
    pub reference: ReferenceInput<'a>,
    /// Bounds that replace the settings' over this step's horizon (a bound schedule's
    /// preview, or a per-step override); `None`: the settings' bounds. The constrained MPC
    /// uses them; the other laws ignore them.
    pub bounds: Option<BoundsPreview<'a>>,
}

/// The graded outcome of a step. Numerical trouble is a status, never an error.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
#[non_exhaustive]
pub enum Status {
    /// The QP optimum with every soft constraint met (or the baseline law's answer).
    Optimal,
    /// The QP optimum, with some soft constraints relaxed (slacks > 0).
    Softened,
    /// The baseline law's answer, clipped to the input bounds.
    Saturated,
    /// The hard constraints cannot all hold: the fallback input is applied.
    Infeasible,
    /// The solver failed (iteration limit, numerical error): the fallback input is applied.
    SolverFailure,
    /// The step's time budget ran out: the fallback input is applied.
    Deadline,
}

impl Status {
    /// Short label used in metrics and the API.
    pub fn label(self) -> &'static str {
        match self {
            Self::Optimal => "optimal",
            Self::Softened => "softened",
            Self::Saturated => "saturated",
            Self::Infeasible => "infeasible",
            Self::SolverFailure => "solver_failure",
            Self::Deadline => "deadline",
        }
    }

    /// Whether the applied input is the fallback (previous input clipped to the bounds).
    pub fn is_fallback(self) -> bool {
        matches!(self, Self::Infeasible | Self::SolverFailure | Self::Deadline)
    }
}

/// Which computation produced the input.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
#[non_exhaustive]
pub enum SolvePath {
    /// The unconstrained optimum already satisfied every bound (or the unconstrained law).
    ClosedForm,
    /// The dense dual active-set method.
    ActiveSet,
    /// Clarabel.
    Clarabel,
    /// The LQR gain.
    Lqr,
    /// The nonlinear law ([`super::nonlinear`]).
    Nonlinear,
    /// No solve: the fallback input.
    Fallback,
}

impl SolvePath {
    /// Short label.
    pub fn label(self) -> &'static str {
        match self {
            Self::ClosedForm => "closed-form",
            Self::ActiveSet => "active-set",
            Self::Clarabel => "clarabel",
            Self::Lqr => "lqr",
            Self::Nonlinear => "nonlinear",
            Self::Fallback => "fallback",
        }
    }
}

/// What happened inside a step.
#[derive(Debug, Clone, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct Diagnostics {
    /// Which computation produced the input.
    pub path: SolvePath,
    /// QP iterations (0 for closed forms).
    pub iterations: u32,
    /// Wall time of the whole step computation (µs).
    pub solve_time_us: f64,
    /// Constraints active at the optimum, named `kind.channel.side@step`.
    pub active: Vec<String>,
    /// Slacks that are non-zero, by softened channel, with their size.
    pub slacks: Vec<(String, f64)>,
    /// The output disturbance d̂ used (independent model; zero for the others).
    pub d_hat: Output,
    /// The first move Δu applied (absolute u minus previous u).
    pub du: Input,
    /// Which model's MPC design computed the step: 0 for the controller's own, `k` for the
    /// k-th further cable of its Kalman bank ([`Controller::model_in_use`]).
    pub model_in_use: usize,
    /// With a Kalman bank, each model's weight in this step's estimate (the controller's own
    /// first, then the bank's cables in order; they sum to 1); empty otherwise.
    pub model_weights: Vec<f64>,
    /// The torque adaptation's ratio per axis `[ψ θ φ]` that divided this step's torques (1
    /// without the adaptation, [`Controller::torque_gain`]).
    pub torque_gain: [f64; 3],
    /// The position sensor noise σ `[x y z]` (m) learnt from the filter's residuals after this
    /// step's measurement ([`Controller::learnt_noise`]): zeros without the noise estimate,
    /// before it has evidence, and in calm air.
    pub learnt_noise: [f64; 3],
}

impl Diagnostics {
    /// The diagnostics of a step that applied the fallback without solving.
    fn fallback() -> Self {
        Self {
            path: SolvePath::Fallback,
            iterations: 0,
            solve_time_us: 0.0,
            active: Vec::new(),
            slacks: Vec::new(),
            d_hat: Output::zeros(),
            du: Input::zeros(),
            model_in_use: 0,
            model_weights: Vec::new(),
            torque_gain: [1.0; 3],
            learnt_noise: [0.0; 3],
        }
    }
}

/// Everything a controller carries from one step to the next beyond its settings: with the
/// settings it rebuilds the controller exactly (every later step bit-identical), which is how
/// sessions survive a restart. Of the solvers only the active set's last working set is kept
/// (the next solve starts from it); Clarabel starts from its own initial point every time.
#[derive(Debug, Clone, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct ControllerState {
    /// The model's input at the last step (hover before the first): the input applied, except
    /// that with the torque adaptation its torques are the applied ones times the ratio.
    pub u_prev: Input,
    /// Steps taken since creation or the last reset.
    pub steps: u64,
    /// The estimator's memory: the independent model's x̂ (16 values) or the Kalman prior
    /// (16 plus the disturbance states); `None` before the first measurement and for full state.
    pub estimator: Option<Vec<f64>>,
    /// The modelled actuators' output now (equal to `u_prev` when no lag is modelled).
    pub actuator: Input,
    /// The QP rows active at the last step the active-set solver solved (ascending; empty
    /// when the last step needed no QP): where the next solve starts.
    pub active: Vec<usize>,
    /// The torque adaptation's memory (its sums, ratio and last applied torques); `None`
    /// without the adaptation.
    pub torque_adaptation: Option<Vec<f64>>,
}

/// A step's answer: the absolute input to apply, its status, and diagnostics.
#[derive(Debug, Clone, PartialEq)]
pub struct ControlOutput {
    /// Absolute input `[u1 τψ τθ τφ]` (N, N·m).
    pub u: Input,
    /// Generalized torques converted to body-frame torques `[τp τq τr]` at the measured attitude.
    pub body_torques: [f64; 3],
    /// Outcome.
    pub status: Status,
    /// Details.
    pub diagnostics: Diagnostics,
}

/// A dense copy of one step's QP (see [`Controller::qp_snapshot`]).
#[derive(Debug, Clone, PartialEq)]
pub struct QpSnapshot {
    /// Hessian (n × n, symmetric).
    pub p: DMatrix<f64>,
    /// Linear term (n).
    pub q: Vec<f64>,
    /// Inequality rows (m × n).
    pub g: DMatrix<f64>,
    /// Right-hand sides (m).
    pub b: Vec<f64>,
}

/// Slacks below this are zero: the soft constraint held.
const SLACK_TOL: f64 = 1e-6;

/// Largest magnitude an estimated state or disturbance may have (SI units) for the step to be
/// trusted. The model is linearized about hover, and the service refuses measurements beyond
/// ±1e6; an estimate past 1e12 can only come from overflowing data.
const MAX_ESTIMATE: f64 = 1e12;

/// Everything that depends only on the settings, built once and shared (read-only) by every
/// controller with equal settings: a server's sessions mostly use the same few configurations,
/// and the matrices are most of a controller's memory.
struct Design {
    settings: Settings,
    model: LinearModel,
    pred: Prediction,
    /// `Φ_scenario − Φ_nominal` on the swing rows only (2 ny × nz, rows α, β of each step):
    /// how the second model whose swing the QP also bounds ([`Settings::scenario`]) disagrees
    /// with the nominal one about a deviation of ζ.
    scenario_diff: Option<DMatrix<f64>>,
    layout: Layout,
    /// A fresh active-set solver; clones share its factorisation.
    active_set: Option<ActiveSetQp>,
    /// A fresh estimator; Kalman clones share their gains. `None` in a bank's design, which
    /// steps on its owner's estimate.
    estimator: Option<Estimator>,
    /// The disturbance steady state `[x_s; u_s] = S d` (Kalman with disturbance states).
    steady: Option<DMatrix<f64>>,
    /// Its output offsets, for the reference.
    dist_target: Option<DMatrix<f64>>,
    lqr: Option<DMatrix<f64>>,
    /// The nonlinear law's gains (kind `nonlinear`).
    nonlinear: Option<super::nonlinear::Gains>,
    /// With a Kalman bank, one entry per further model of the bank (in its order): the MPC
    /// designed on that model's cable, which the controller steps with while the evidence
    /// favours that model ([`Controller::model_in_use`]), on its owner's estimate (it has no
    /// estimator of its own); `None` for a model the law does not follow
    /// ([`Settings::follows_bank_model`]).
    bank: Vec<Option<Design>>,
}

/// How much more likely than the controller's own model (a log-likelihood margin: e¹ ≈ 2.7
/// times) a bank's model must have become before the MPC designed on it takes over the step.
/// The own design is kept while the evidence is weak, as at the start of a flight, so a
/// transient that the models explain about equally does not move it (docs/robustness.md, "The
/// MPC follows the bank": 0, always the most likely model, loses grid cases and 10 ms of lag
/// margin; 2 and 3 hold fewer of the short-cable cases).
pub const MODEL_SWITCH_EVIDENCE: f64 = 1.0;

/// The design a bank's scores select: once the own model's deficit exceeds
/// [`MODEL_SWITCH_EVIDENCE`], the most likely model's (the first of equals), if the law has a
/// design on it; else the own. `bank` is [`Design`]'s, one entry per further model. When a
/// model the law does not follow is the most likely (a longer cable), the own design flies:
/// not a shorter cable's, which the evidence is against.
fn design_for(scores: Option<&[f64]>, bank: &[Option<Design>]) -> usize {
    let Some(scores) = scores.filter(|s| s.len() == 1 + bank.len()) else {
        return 0;
    };
    if scores[0] <= MODEL_SWITCH_EVIDENCE {
        return 0;
    }
    let mut best = 0;
    for (k, &s) in scores.iter().enumerate() {
        if s < scores[best] {
            best = k;
        }
    }
    if best > 0 && bank[best - 1].is_some() {
        best
    } else {
        0
    }
}

/// Shared controller designs: the controllers built through one cache share the read-only
/// matrices of equal settings (models, predictions, the QP's factorisation, the Kalman gains),
/// so a design is built once for many sessions or missions, not once each.
///
/// A cheap-clone handle, owned by whoever wants the sharing (the service's sessions, a sweep);
/// there is no process-wide cache. [`DesignCache::new`] holds designs weakly: a design goes
/// when its last controller does, which suits sessions that live side by side.
/// [`DesignCache::keeping`] also keeps the most recently used designs alive with no controller
/// on them, up to a budget of bytes, which suits a sweep, whose missions come one after another
/// on each worker (held weakly only, each mission would build its design afresh: about a tenth
/// of a paper mission's CPU). The lock is held only to look up or insert, never to build.
/// A build holds a lock of its settings' own, so that many controllers asked for at once on
/// one configuration (a fleet of sessions created together) build its design once and share
/// it, instead of each building it (a default design takes about 3 ms); designs of different
/// settings still build side by side.
#[derive(Debug, Clone, Default)]
pub struct DesignCache {
    designs: Arc<Mutex<Designs>>,
    /// The settings being built, each with the lock its builder holds.
    pub(super) building: Arc<Mutex<Vec<(Settings, Arc<Mutex<()>>)>>>,
}

/// The cache's contents: every design built and still alive, and the recently used ones kept.
#[derive(Default)]
struct Designs {
    alive: Vec<Weak<Design>>,
    /// Most recently used last, with their [`Settings::design_bytes`]; at most `budget` bytes
    /// in all.
    kept: Vec<(Arc<Design>, usize)>,
    budget: usize,
}

impl std::fmt::Debug for Designs {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Designs").field("alive", &self.alive.len()).field("kept", &self.kept.len()).field("budget", &self.budget).finish()
    }
}

impl Designs {
    fn lookup(&mut self, settings: &Settings) -> Option<Arc<Design>> {
        self.alive.retain(|w| w.strong_count() > 0);
        let found = self.alive.iter().filter_map(Weak::upgrade).find(|d| d.settings == *settings)?;
        self.keep_recent(&found);
        Some(found)
    }

    /// Makes `design` the most recently used kept one, then lets the least recently used go
    /// until the kept ones fit the budget (a design larger than the whole budget is not kept).
    fn keep_recent(&mut self, design: &Arc<Design>) {
        if self.budget == 0 {
            return;
        }
        self.kept.retain(|(d, _)| !Arc::ptr_eq(d, design));
        self.kept.push((Arc::clone(design), design.settings.design_bytes()));
        let mut total: usize = self.kept.iter().map(|(_, bytes)| bytes).sum();
        while total > self.budget {
            total -= self.kept.remove(0).1;
        }
    }
}

impl DesignCache {
    /// An empty cache that holds designs weakly: each goes with its last controller.
    pub fn new() -> Self {
        Self::default()
    }

    /// An empty cache that also keeps the most recently used designs alive while no
    /// controller is on them, as many as fit in `budget` bytes by [`Settings::design_bytes`]
    /// (for a sweep: a few designs, each reused by many missions in turn). Designs beyond
    /// those are held weakly, as by [`DesignCache::new`].
    pub fn keeping(budget: usize) -> Self {
        Self { designs: Arc::new(Mutex::new(Designs { budget, ..Designs::default() })), building: Arc::default() }
    }

    /// A controller for `settings`, on the cached design when one with equal settings is alive
    /// (else a new design, then cached). As [`Controller::new`] otherwise.
    pub fn controller(&self, settings: Settings) -> Result<Controller, MpcError> {
        Ok(Controller::on(self.design(settings)?))
    }

    /// How many designs are alive in this cache.
    pub fn len(&self) -> usize {
        self.lock().alive.iter().filter(|w| w.strong_count() > 0).count()
    }

    /// Whether no design is alive in this cache.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, Designs> {
        // Plain data: a panic elsewhere cannot leave it half-written.
        self.designs.lock().unwrap_or_else(|p| p.into_inner())
    }

    fn design(&self, settings: Settings) -> Result<Arc<Design>, MpcError> {
        if let Some(d) = self.lock().lookup(&settings) {
            return Ok(d);
        }
        // One build per settings at a time: whoever waited for a build of the same settings
        // finds its design when the lock is theirs.
        let gate = {
            let mut building = self.building.lock().unwrap_or_else(|p| p.into_inner());
            match building.iter().find(|(s, _)| *s == settings) {
                Some((_, g)) => Arc::clone(g),
                None => {
                    let g = Arc::new(Mutex::new(()));
                    building.push((settings.clone(), Arc::clone(&g)));
                    g
                }
            }
        };
        let _held = gate.lock().unwrap_or_else(|p| p.into_inner());
        let found = self.lock().lookup(&settings);
        let result = match found {
            Some(d) => Ok(d),
            None => self.build(settings.clone()),
        };
        // Those already waiting hold the gate and find the design; later ones find it at once.
        self.building.lock().unwrap_or_else(|p| p.into_inner()).retain(|(_, g)| !Arc::ptr_eq(g, &gate));
        result
    }

    fn build(&self, settings: Settings) -> Result<Arc<Design>, MpcError> {
        let built = Arc::new(Design::build(settings.clone())?);
        let mut designs = self.lock();
        if let Some(d) = designs.lookup(&settings) {
            return Ok(d);
        }
        designs.alive.push(Arc::downgrade(&built));
        designs.keep_recent(&built);
        Ok(built)
    }
}

/// A ready-to-step predictive controller (or baseline) with its estimator and memory.
pub struct Controller {
    design: Arc<Design>,
    active_set: Option<ActiveSetQp>,
    /// Built on first use: with the default `auto` path it is needed only when the active set
    /// fails, and it is the largest per-controller structure.
    clarabel: Option<ClarabelQp>,
    estimator: Estimator,
    u_eq: Input,
    u_prev: Input,
    /// The modelled actuators' output at the start of the coming step.
    act: Input,
    /// `exp(−Ts/τ)` per input (0 where no lag is modelled).
    lag_decay: Input,
    steps: u64,
    /// The active set the last QP solve ended with: the next one starts from it.
    warm: Vec<usize>,
    /// Which model's design the solvers belong to (0: the controller's own; else the bank's
    /// k-th further model), as the bank's scores selected it at the last step.
    in_use: usize,
    /// The torque adaptation ([`Settings::adapts_torques`]): its ratio divides the torques
    /// applied. `u_prev` and `act` are the model's, in its units.
    adapt: Option<TorqueGain>,
    // Workspaces, so a step allocates little.
    q: Vec<f64>,
    b: Vec<f64>,
    z: Vec<f64>,
    duals: Vec<f64>,
}

impl std::fmt::Debug for Controller {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Controller")
            .field("kind", &self.design.settings.kind)
            .field("estimator", &self.design.settings.estimator)
            .field("steps", &self.steps)
            .finish_non_exhaustive()
    }
}

/// The generalized-force disturbance input: one constant acceleration per coordinate, entering
/// that coordinate's velocity, discretized exactly with the model (ZOH).
fn disturbance_input(ct: &LinearModel, ts: f64) -> DMatrix<f64> {
    let n = NX + NY;
    let mut m = DMatrix::zeros(n, n);
    m.view_mut((0, 0), (NX, NX)).copy_from(&ct.a);
    for (i, &s) in OUTPUT_STATE_INDEX.iter().enumerate() {
        m[(s + 1, NX + i)] = 1.0;
    }
    let e = (m * ts).exp();
    e.view((0, NX), (NX, NY)).into_owned()
}

/// `S` such that `[x_s; u_s] = S d` is the steady state that cancels a constant disturbance `d`
/// while holding x, y, z, ψ at zero offset (the controller tracks those; tilt and swing take
/// whatever the disturbance needs): `x_s = A x_s + B u_s + Bd d`.
fn steady_state_map(model: &LinearModel, bd: &DMatrix<f64>) -> DMatrix<f64> {
    let n = NX + NU;
    let mut m = DMatrix::zeros(n, n);
    let a_minus_i = model.a - nalgebra::SMatrix::<f64, NX, NX>::identity();
    m.view_mut((0, 0), (NX, NX)).copy_from(&a_minus_i);
    m.view_mut((0, NX), (NX, NU)).copy_from(&model.b);
    for (r, s) in [0usize, 2, 4, 6].iter().enumerate() {
        m[(NX + r, *s)] = 1.0;
    }
    // The pseudo-inverse keeps this well defined even where the square system is singular.
    let pinv = m.pseudo_inverse(1e-12).unwrap_or_else(|_| DMatrix::zeros(n, n));
    -(pinv.view((0, 0), (n, NX)) * bd)
}

/// Output offsets `δy = C x_s` of the steady state of [`steady_state_map`], for the reference.
fn target_map(model: &LinearModel, steady: &DMatrix<f64>) -> DMatrix<f64> {
    let c = DMatrix::from_iterator(NY, NX, model.c.iter().copied());
    c * steady.rows(0, NX)
}

impl Design {
    /// The design of model `k` of the bank (0: the controller's own; the own, too, for a model
    /// the law does not follow, which [`design_for`] never selects).
    fn at(&self, k: usize) -> &Design {
        k.checked_sub(1).and_then(|i| self.bank.get(i)).and_then(Option::as_ref).unwrap_or(self)
    }

    fn build(settings: Settings) -> Result<Self, MpcError> {
        Self::build_with(settings, true)
    }

    /// [`Design::build`]; without `estimator` (a bank's design) the filter is not designed.
    fn build_with(settings: Settings, estimator: bool) -> Result<Self, MpcError> {
        settings.validate()?;
        let s = &settings;
        let ct = linearize(&s.params, s.coefficients)?;
        let model = discretize_zoh(&ct, s.ts)?;
        let bd = (s.estimator == EstimatorKind::Kalman && s.kalman.disturbance_states)
            .then(|| disturbance_input(&ct, s.ts));
        let with_states = s.kind == ControllerKind::Mpc && s.constraints.states.any();
        let lagged = s.actuator_lag.iter().any(|t| *t > 0.0);
        let matrices = if lagged {
            ModelMatrices::with_lag(&ct, s.ts, &s.actuator_lag)
        } else {
            ModelMatrices::of(&model)
        };
        let pred =
            Prediction::from_matrices(&matrices, s.ny, s.nu, &s.q, &s.r, bd.as_ref(), with_states)
                .map_err(|e| ill_posed(s, e.pivot))?;
        let scenario = match s.active_scenario() {
            Some(sc) => {
                // The same structure as the nominal prediction (lag states, disturbance
                // input), on the scenario's parameters.
                let ct_s = linearize(&sc.params(&s.params), s.coefficients)?;
                let matrices_s = if lagged {
                    ModelMatrices::with_lag(&ct_s, s.ts, &s.actuator_lag)
                } else {
                    ModelMatrices::of(&discretize_zoh(&ct_s, s.ts)?)
                };
                let bd_s = bd.as_ref().map(|_| disturbance_input(&ct_s, s.ts));
                Some(
                    Prediction::from_matrices(&matrices_s, s.ny, s.nu, &s.q, &s.r, bd_s.as_ref(), false)
                        .map_err(|e| ill_posed(s, e.pivot))?,
                )
            }
            None => None,
        };
        let mut constrained = s.clone();
        if s.kind != ControllerKind::Mpc {
            // Baselines keep the input bounds only, to saturate their answer.
            constrained.constraints = super::settings::Constraints {
                outputs: super::settings::Bounds::none(true),
                states: super::settings::Bounds::none(true),
                inputs: s.constraints.inputs,
                rates: super::settings::Bounds::none(false),
            };
        }
        let layout = Layout::new(&constrained, &pred, scenario.as_ref());
        let scenario_diff = scenario.as_ref().map(|sp| {
            let swing = SWING_CHANNELS.len();
            DMatrix::from_fn(swing * s.ny, pred.nz, |r, j| {
                let row = (r / swing) * NY + SWING_CHANNELS.start + r % swing;
                sp.y.free[(row, j)] - pred.y.free[(row, j)]
            })
        });
        let qp = s.kind == ControllerKind::Mpc && layout.m() > 0;
        let active_set = if qp && s.solver != SolverKind::Clarabel {
            Some(
                ActiveSetQp::new(&layout.p, &layout.g).map_err(|e| match e {
                    AsError::NotPositiveDefinite { pivot, .. } => ill_posed(s, Some(pivot)),
                    other => MpcError::invalid("solver", "a QP the active-set method accepts", other),
                })?,
            )
        } else {
            None
        };
        if qp && s.solver != SolverKind::ActiveSet {
            // Check once that Clarabel accepts the problem, so that the lazily built solver
            // of a controller cannot fail to build later.
            ClarabelQp::new(&layout.p, &layout.g, s.max_iter)
                .map_err(|e| MpcError::invalid("solver", "a QP Clarabel accepts", e))?;
        }
        // A Kalman bank's further models: the same structure on other cable lengths.
        let factors = s.bank_models();
        let mut others = Vec::with_capacity(factors.len());
        for f in &factors {
            let p = crate::model::Params { cable_length: s.params.cable_length * f, ..s.params };
            let ct_k = linearize(&p, s.coefficients)?;
            let model_k = discretize_zoh(&ct_k, s.ts)?;
            let bd_k = bd.as_ref().map(|_| disturbance_input(&ct_k, s.ts));
            others.push((model_k, bd_k, p));
        }
        let mut models = vec![KalmanModel { model: &model, bd: bd.as_ref(), params: s.params }];
        models.extend(others.iter().map(|(m, b, p)| KalmanModel { model: m, bd: b.as_ref(), params: *p }));
        let estimator = if estimator {
            Some(Estimator::new(s.estimator, &model, &models, &s.kalman, s.ts, &s.actuator_lag)?)
        } else {
            None
        };
        let lqr = if s.kind == ControllerKind::Lqr {
            let a = DMatrix::from_iterator(NX, NX, model.a.iter().copied());
            let b = DMatrix::from_iterator(NX, NU, model.b.iter().copied());
            let c = DMatrix::from_iterator(NY, NX, model.c.iter().copied());
            let qy = DMatrix::from_diagonal(&DVector::from_column_slice(&s.q));
            let q = c.transpose() * qy * &c + DMatrix::identity(NX, NX) * 1e-9;
            let r = DMatrix::from_diagonal(&DVector::from_column_slice(&s.r));
            Some(lqr_gain(&a, &b, &q, &r).ok_or_else(|| {
                MpcError::invalid("kind", "weights for which the LQR Riccati equation converges", "lqr")
            })?)
        } else {
            None
        };
        // Its sampling time is checked with the settings (`Settings::validate`).
        let nonlinear = (s.kind == ControllerKind::Nonlinear).then_some(super::nonlinear::DEFAULT_GAINS);
        let steady = bd.as_ref().map(|b| steady_state_map(&model, b));
        let dist_target = steady.as_ref().map(|s| target_map(&model, s));
        // The MPC follows the bank: the same design on each followed model's cable.
        let bank = factors
            .iter()
            .map(|&f| {
                if !s.follows_bank_model(f) {
                    return Ok(None);
                }
                let mut sk = s.clone();
                sk.params.cable_length = s.params.cable_length * f;
                sk.kalman.cable_bank = super::settings::CableBank::NONE;
                Design::build_with(sk, false).map(Some).map_err(|e| {
                    MpcError::invalid("kalman.cable_bank", format!("cable factors on which the MPC can be designed ({e})"), f)
                })
            })
            .collect::<Result<Vec<_>, _>>()?;
        Ok(Self {
            bank,
            settings,
            model,
            pred,
            scenario_diff,
            layout,
            active_set,
            estimator,
            steady,
            dist_target,
            lqr,
            nonlinear,
        })
    }
}

impl Controller {
    /// Validates the settings and builds everything a step needs: model, predictions, QP,
    /// solvers, estimator. A [`DesignCache`] builds controllers that share the read-only part
    /// with others of equal settings; this one has its own.
    pub fn new(settings: Settings) -> Result<Self, MpcError> {
        Ok(Self::on(Arc::new(Design::build(settings)?)))
    }

    /// A controller at its initial state on `design`.
    fn on(design: Arc<Design>) -> Self {
        let (n, m) = (design.layout.n(), design.layout.m());
        let u_eq = design.settings.params.hover_input();
        let lag_decay = Input::from_fn(|i, _| {
            let tau = design.settings.actuator_lag[i];
            if tau > 0.0 {
                (-design.settings.ts / tau).exp()
            } else {
                0.0
            }
        });
        let s = &design.settings;
        let adapt = s.torque_adaptation.filter(|_| s.adapts_torques()).map(|t| {
            TorqueGain::new(t, &s.params, s.ts, (s.constraints.inputs.lower, s.constraints.inputs.upper))
        });
        Self {
            active_set: design.active_set.clone(),
            clarabel: None,
            estimator: design.estimator.clone().expect("a controller is built on a design of its own, which has its estimator"),
            design,
            u_eq,
            u_prev: u_eq,
            act: u_eq,
            lag_decay,
            steps: 0,
            warm: Vec::with_capacity(n),
            in_use: 0,
            adapt,
            q: vec![0.0; n],
            b: vec![0.0; m],
            z: vec![0.0; n],
            duals: vec![0.0; m],
        }
    }

    /// With a bank of Kalman models ([`crate::mpc::KalmanSettings::cable_bank`]), each
    /// model's weight in the last estimate: the controller's own cable first, then the bank's
    /// further cable lengths in order. A diagnostic of which cable the plant seems to have;
    /// `None` without a bank.
    pub fn model_weights(&self) -> Option<Vec<f64>> {
        self.estimator.model_weights()
    }

    /// The position sensor noise σ `[x y z]` (m) the filter has learnt from its residuals
    /// while hovering ([`crate::mpc::KalmanSettings::estimate_noise`]; 0 until it has evidence, and below
    /// [`crate::mpc::NOISE_DEAD_ZONE`]); `None` without the estimate.
    pub fn learnt_noise(&self) -> Option<[f64; 3]> {
        self.estimator.learnt_noise()
    }

    /// Which model's MPC design the last step used: 0 for the controller's own, `k` for the
    /// bank's k-th further cable ([`crate::mpc::KalmanSettings::cable_bank`]'s factors in
    /// order, a factor of 1 left out). It changes when the bank's evidence for another model
    /// that the law follows ([`Settings::follows_bank_model`]: a shorter cable) passes
    /// [`MODEL_SWITCH_EVIDENCE`].
    pub fn model_in_use(&self) -> usize {
        self.in_use
    }

    /// Puts the solvers on design `k`'s QP (a fresh active set, no warm start: another
    /// model's QP has other data on the same rows).
    fn use_design(&mut self, k: usize) {
        if k != self.in_use {
            self.in_use = k;
            self.active_set = self.design.at(k).active_set.clone();
            self.clarabel = None;
            self.warm.clear();
        }
    }

    /// The settings this controller was built from.
    pub fn settings(&self) -> &Settings {
        &self.design.settings
    }

    /// The discrete linear model of its settings, which it predicts with while its own
    /// design is in use (with a Kalman bank a step may use another's, [`Controller::model_in_use`]).
    pub fn model(&self) -> &LinearModel {
        &self.design.model
    }

    /// The input applied at the last step (hover before the first step).
    pub fn previous_input(&self) -> Input {
        self.adapt.as_ref().map_or(self.u_prev, |a| a.applied(&self.u_prev))
    }

    /// The torque adaptation's ratio in force per axis `[ψ θ φ]` (how many times more
    /// strongly the vehicle seems to answer a torque than the model; 1 without the
    /// adaptation, [`Settings::adapts_torques`]).
    pub fn torque_gain(&self) -> [f64; 3] {
        self.adapt.as_ref().map_or([1.0; 3], TorqueGain::gain)
    }

    /// Number of steps taken since creation or the last reset.
    pub fn steps_taken(&self) -> u64 {
        self.steps
    }

    /// Whether steps must carry the full state.
    pub fn needs_state(&self) -> bool {
        self.estimator.needs_state()
    }

    /// Names of the QP rows, in order (for tools that inspect the problem).
    pub fn constraint_names(&self) -> Vec<String> {
        self.design.layout.names.clone()
    }

    /// The QP of the most recent step that reached the solver, as dense data
    /// `min ½ zᵀPz + qᵀz s.t. G z ≤ b` (for benchmarks and external solver comparisons).
    /// `None` for laws without a QP. The `q` and `b` are those of the last step that needed a
    /// QP solve (zero before any).
    pub fn qp_snapshot(&self) -> Option<QpSnapshot> {
        let d = self.design.at(self.in_use);
        (d.settings.kind == ControllerKind::Mpc && d.layout.m() > 0).then(|| QpSnapshot {
            p: d.layout.p.clone(),
            q: self.q.clone(),
            g: d.layout.g.clone(),
            b: self.b.clone(),
        })
    }

    /// What this controller carries between steps ([`ControllerState`]).
    pub fn state(&self) -> ControllerState {
        ControllerState {
            u_prev: self.u_prev,
            steps: self.steps,
            estimator: self.estimator.memory(),
            actuator: self.act,
            active: self.warm.clone(),
            torque_adaptation: self.adapt.as_ref().map(TorqueGain::memory),
        }
    }

    /// Puts back a [`ControllerState`] taken from a controller with the same settings. A
    /// state that does not fit (wrong estimator size, non-finite input) is refused and nothing
    /// changes.
    pub fn set_state(&mut self, s: &ControllerState) -> Result<(), MpcError> {
        if let Some(i) = s.u_prev.iter().position(|v| !v.is_finite()) {
            return Err(MpcError::invalid(FieldPath::new("u_prev").channel(Channels::Inputs, i), "a finite number", s.u_prev[i]));
        }
        if let Some(i) = s.actuator.iter().position(|v| !v.is_finite()) {
            return Err(MpcError::invalid(
                FieldPath::new("actuator").channel(Channels::Inputs, i),
                "a finite number",
                s.actuator[i],
            ));
        }
        let rows = self.active_set.as_ref().map_or(0, |qp| qp.m());
        if let Some(i) = s.active.iter().position(|&r| r >= rows) {
            return Err(MpcError::invalid(FieldPath::new("active").index(i), format!("a row of the QP, below {rows}"), s.active[i]));
        }
        let adapt = match (&self.adapt, &s.torque_adaptation) {
            (Some(a), Some(m)) => {
                let mut a = a.clone();
                a.set_memory(m)?;
                Some(a)
            }
            (None, None) => None,
            (Some(_), None) => {
                return Err(MpcError::invalid("torque_adaptation", "the adaptation's memory: these settings adapt the torques", "none"))
            }
            (None, Some(_)) => {
                return Err(MpcError::invalid("torque_adaptation", "none: these settings do not adapt the torques", "a memory"))
            }
        };
        self.estimator.set_memory(s.estimator.as_deref())?;
        self.adapt = adapt;
        self.use_design(design_for(self.estimator.bank_scores(), &self.design.bank));
        self.warm.clear();
        self.warm.extend_from_slice(&s.active);
        self.u_prev = s.u_prev;
        self.act = s.actuator;
        self.steps = s.steps;
        Ok(())
    }

    /// Back to the state right after construction: hover input, fresh estimator.
    pub fn reset(&mut self) {
        self.estimator.reset();
        if let Some(a) = self.adapt.as_mut() {
            a.reset();
        }
        self.use_design(0);
        self.u_prev = self.u_eq;
        self.act = self.u_eq;
        self.steps = 0;
        self.warm.clear();
    }

    /// Checks a measurement; the error names the field. Nothing is changed.
    pub fn validate(&self, m: &Measurement<'_>) -> Result<(), MpcError> {
        check_finite(|| "outputs".into(), Channels::Outputs, m.outputs.as_slice())?;
        match (&m.state, self.estimator.needs_state()) {
            (Some(x), _) => check_finite(|| "state".into(), Channels::States, x.as_slice())?,
            (None, true) => {
                return Err(MpcError::invalid("state", "the full state (16 values): this session uses the full-state estimator", "none"))
            }
            (None, false) => {}
        }
        match m.reference {
            ReferenceInput::Setpoint(r) => check_finite(|| "reference".into(), Channels::Outputs, r.as_slice())?,
            ReferenceInput::Preview(p) => {
                if p.is_empty() {
                    return Err(MpcError::invalid("reference.preview", "at least one output vector", "an empty list"));
                }
                for (i, r) in p.iter().enumerate() {
                    check_finite(|| FieldPath::new("reference.preview").index(i), Channels::Outputs, r.as_slice())?;
                }
            }
        }
        if let Some(b) = &m.bounds {
            self.design.settings.check_bounds(b)?;
        }
        if let Some(x) = &m.state {
            // The rotation kinematics are singular at θ = ±90°: refuse before touching anything.
            crate::model::body_torques(x, &self.u_prev).map_err(|e| {
                MpcError::invalid(FieldPath::new("state").channel(Channels::States, 8), "a pitch away from ±90° (the Euler-angle kinematics are singular there)", e)
            })?;
        }
        Ok(())
    }

    /// One control step: validates the measurement (an `Err` changes nothing), estimates,
    /// solves, advances the estimator and the previous input, and returns the graded answer.
    pub fn step(&mut self, m: &Measurement<'_>) -> Result<ControlOutput, MpcError> {
        self.step_with_deadline(m, None)
    }

    /// [`Controller::step`] with a time budget: when the computation takes longer than
    /// `deadline`, its result is discarded and the fallback input is applied with status
    /// [`Status::Deadline`] (a late optimum is of no use to a vehicle that needed the input).
    pub fn step_with_deadline(&mut self, m: &Measurement<'_>, deadline: Option<Duration>) -> Result<ControlOutput, MpcError> {
        self.validate(m)?;
        let started = Instant::now();
        let est = self.estimator.estimate(&m.outputs, m.state.as_ref());
        // Finite data can still overflow (measurements near f64::MAX): an estimate beyond
        // MAX_ESTIMATE (or NaN) or a non-finite move is a solver failure answered with the
        // fallback, and that step's estimate is not kept, so the controller is never left
        // holding NaN or a state no later measurement could pull back.
        let finite_est = est
            .x
            .iter()
            .chain(est.d_out.iter())
            .chain(est.d_force.iter().flatten())
            .all(|v| v.abs() <= MAX_ESTIMATE);
        let (du, mut status, mut diag) = if finite_est {
            let design = Arc::clone(&self.design);
            let k = design_for(est.bank_scores(), &design.bank);
            self.use_design(k);
            self.solve(design.at(k), &est, &m.reference, m.bounds.as_ref())
        } else {
            (Input::zeros(), Status::SolverFailure, Diagnostics::fallback())
        };
        let numeric_ok = finite_est && du.iter().all(|v| v.is_finite());
        if !numeric_ok {
            status = Status::SolverFailure;
            diag.path = SolvePath::Fallback;
        }
        if deadline.is_some_and(|d| started.elapsed() > d) {
            status = Status::Deadline;
            diag.path = SolvePath::Fallback;
        }
        let u = if status.is_fallback() { self.held_input() } else { self.u_prev + du };
        // The torques the vehicle gets are the model's divided by the ratio learnt from this
        // measurement; the model goes on with its own (what a bound clipped taken off).
        let previous = self.previous_input();
        let (applied, u) = match self.adapt.as_mut() {
            Some(a) => {
                a.observe(&m.outputs);
                a.apply(&u)
            }
            None => (u, u),
        };
        let u_dev = u - self.u_eq;
        if numeric_ok {
            self.estimator.commit(&est, &u_dev, &(self.act - self.u_eq));
        }
        // The actuators over the coming sample: exact first-order response to the held command.
        self.act = Input::from_fn(|i, _| u[i] + (self.act[i] - u[i]) * self.lag_decay[i]);
        diag.du = applied - previous;
        diag.torque_gain = self.torque_gain();
        diag.learnt_noise = self.learnt_noise().unwrap_or([0.0; 3]);
        diag.d_hat = if finite_est { est.d_out } else { Output::zeros() };
        diag.model_in_use = self.in_use;
        if finite_est {
            diag.model_weights = est.bank_weights().unwrap_or_default();
        }
        self.u_prev = u;
        self.steps += 1;
        diag.solve_time_us = started.elapsed().as_secs_f64() * 1e6;
        let attitude = m.state.unwrap_or(est.x);
        let u = applied;
        let body_torques = crate::model::body_torques(&attitude, &u).unwrap_or([u[3], u[2], u[1]]);
        Ok(ControlOutput { u, body_torques, status, diagnostics: diag })
    }

    /// What a step that falls back applies: the previous input clipped to the input bounds
    /// (with the torque adaptation, the model's previous input clipped, and divided by the
    /// ratio in force).
    pub fn fallback_input(&self) -> Input {
        let held = self.held_input();
        self.adapt.as_ref().map_or(held, |a| a.divide(&held).0)
    }

    /// The model's previous input clipped to the input bounds: what a fallback holds, in the
    /// model's units (before the torque adaptation divides it).
    fn held_input(&self) -> Input {
        clip(&self.u_prev, &self.design.settings.constraints.inputs.lower, &self.design.settings.constraints.inputs.upper)
    }

    fn reference_stack(d: &Design, r: &ReferenceInput<'_>, est: &Estimate) -> DVector<f64> {
        let ny = d.pred.ny;
        let offset = match (&d.dist_target, &est.d_force) {
            (Some(t), Some(force)) => t * force,
            _ => DVector::zeros(NY),
        };
        let mut out = DVector::zeros(NY * ny);
        for i in 0..ny {
            let ri = match r {
                ReferenceInput::Setpoint(v) => *v,
                ReferenceInput::Preview(p) => p[i.min(p.len() - 1)],
            };
            for c in 0..NY {
                out[i * NY + c] = ri[c] + offset[c];
            }
        }
        out
    }

    /// Free responses of the nominal outputs, of the states (with state bounds) and of the
    /// scenario's outputs (with a scenario), all from the same ζ and estimated disturbances.
    fn free_response(&self, d: &Design, est: &Estimate) -> (DVector<f64>, Option<DVector<f64>>, Option<DVector<f64>>) {
        let nz = d.pred.nz;
        let mut zeta = DVector::zeros(nz);
        zeta.rows_mut(0, NX).copy_from(&est.x);
        if nz > NX + NU {
            // The lag-extended model: ζ = [x; a; u_prev].
            zeta.rows_mut(NX, NU).copy_from(&(self.act - self.u_eq));
        }
        zeta.rows_mut(nz - NU, NU)
            .copy_from(&(self.u_prev - self.u_eq));
        let pred = &d.pred;
        let mut free_y = &pred.y.free * &zeta;
        for i in 0..pred.ny {
            for c in 0..NY {
                free_y[i * NY + c] += est.d_out[c];
            }
        }
        if let (Some(g), Some(d)) = (&pred.y.dist, &est.d_force) {
            free_y += g * d;
        }
        // The scenario model predicts how the deviation from the disturbance steady state
        // evolves; the steady state itself (and so the estimated forces' effect) is the
        // nominal model's, since the forces were estimated with that model. Predicting the
        // forces through the scenario's model instead would turn a steady tilt into a
        // standing swing that exists in neither model (measured: a limit cycle under 0.3 N).
        let free_y_scenario = d.scenario_diff.as_ref().map(|diff| {
            let mut zeta_ss = DVector::zeros(nz);
            if let (Some(s), Some(force)) = (&d.steady, &est.d_force) {
                let xu = s * force;
                zeta_ss.rows_mut(0, NX).copy_from(&xu.rows(0, NX));
                if nz > NX + NU {
                    zeta_ss.rows_mut(NX, NU).copy_from(&xu.rows(NX, NU));
                }
                zeta_ss.rows_mut(nz - NU, NU).copy_from(&xu.rows(NX, NU));
            }
            // Only the swing rows are read by the scenario's QP rows; the rest stay nominal.
            let correction = diff * (&zeta - &zeta_ss);
            let mut y = free_y.clone();
            let swing = SWING_CHANNELS.len();
            for (r, v) in correction.iter().enumerate() {
                y[(r / swing) * NY + SWING_CHANNELS.start + r % swing] += v;
            }
            y
        });
        let free_x = d.pred.x.as_ref().map(|x| {
            let mut v = &x.free * &zeta;
            if let (Some(g), Some(force)) = (&x.dist, &est.d_force) {
                v += g * force;
            }
            v
        });
        (free_y, free_x, free_y_scenario)
    }

    fn solve(&mut self, d: &Design, est: &Estimate, r: &ReferenceInput<'_>, bounds: Option<&BoundsPreview<'_>>) -> (Input, Status, Diagnostics) {
        let mut diag = Diagnostics { path: SolvePath::ClosedForm, ..Diagnostics::fallback() };
        if let Some(k) = &d.lqr {
            diag.path = SolvePath::Lqr;
            let rr = match r {
                ReferenceInput::Setpoint(v) => *v,
                ReferenceInput::Preview(p) => p[0],
            };
            let mut x_ref = State::zeros();
            for (i, &s) in OUTPUT_STATE_INDEX.iter().enumerate() {
                x_ref[s] = rr[i] - est.d_out[i];
            }
            let dx = DVector::from_iterator(NX, (est.x - x_ref).iter().copied());
            let u_dev = -(k * dx);
            let u = self.u_eq + Input::from_iterator(u_dev.iter().copied());
            return self.saturated(u - self.u_prev, diag);
        }
        if let Some(gains) = &self.design.nonlinear {
            return self.nonlinear(gains, est, r, diag);
        }
        let (free_y, free_x, free_y_scenario) = self.free_response(d, est);
        let error = Self::reference_stack(d, r, est) - &free_y;
        let du_all = &d.pred.k_unc * &error;
        let du0 = Input::from_iterator(du_all.rows(0, NU).iter().copied());
        if d.settings.kind == ControllerKind::MpcUnconstrained {
            return self.saturated(du0, diag);
        }
        if d.layout.m() == 0 {
            return (du0, Status::Optimal, diag);
        }
        let u_prev: [f64; NU] = self.u_prev.into();
        let speed = [est.x[1], est.x[3], est.x[5]];
        let (band, price) = noise_terms(&d.settings, &est.learnt_noise(), &speed);
        let data = StepData {
            free_y: &free_y,
            free_x: free_x.as_ref(),
            free_y_scenario: free_y_scenario.as_ref(),
            u_prev: &u_prev,
            bounds,
            band,
        };
        d.layout.rhs(&data, &mut self.b);
        if d.layout.max_violation(du_all.as_slice(), &self.b) <= 1e-9 {
            self.warm.clear();
            return (du0, Status::Optimal, diag);
        }
        d.layout.linear_term(&d.pred, &error, &price, &mut self.q);
        let mut solved = false;
        let use_clarabel = d.settings.solver != SolverKind::ActiveSet;
        if let Some(qp) = self.active_set.as_mut() {
            let info = qp.solve_from(&self.q, &self.b, &mut self.z, d.settings.max_iter as usize, &self.warm);
            self.warm.clear();
            diag.iterations = info.iterations;
            diag.path = SolvePath::ActiveSet;
            match info.status {
                AsStatus::Solved => {
                    solved = true;
                    self.warm.extend_from_slice(qp.active_set());
                    diag.active = qp.active_set().iter().filter_map(|&i| d.layout.names.get(i).cloned()).collect();
                }
                AsStatus::Infeasible if !use_clarabel => {
                    return (Input::zeros(), Status::Infeasible, Diagnostics { path: SolvePath::Fallback, ..diag });
                }
                _ if !use_clarabel => {
                    return (Input::zeros(), Status::SolverFailure, Diagnostics { path: SolvePath::Fallback, ..diag });
                }
                _ => {}
            }
        }
        if !solved {
            if self.clarabel.is_none() {
                // Checked buildable when the design was made; a failure here is still graded.
                let layout = &d.layout;
                self.clarabel = ClarabelQp::new(&layout.p, &layout.g, d.settings.max_iter).ok();
            }
            let Some(qp) = self.clarabel.as_mut() else {
                return (Input::zeros(), Status::SolverFailure, Diagnostics { path: SolvePath::Fallback, ..diag });
            };
            let (outcome, iters) = qp.solve(&self.q, &self.b, &mut self.z, &mut self.duals);
            diag.iterations += iters;
            diag.path = SolvePath::Clarabel;
            match outcome {
                ClarabelOutcome::Solved => {
                    let scale = self.duals.iter().fold(1.0f64, |a, v| a.max(v.abs()));
                    diag.active = self
                        .design
                        .layout
                        .names
                        .iter()
                        .zip(&self.duals)
                        .filter(|(_, d)| **d > 1e-7 * scale)
                        .map(|(n, _)| n.clone())
                        .collect();
                }
                ClarabelOutcome::Infeasible => {
                    return (Input::zeros(), Status::Infeasible, Diagnostics { path: SolvePath::Fallback, ..diag })
                }
                ClarabelOutcome::Failed => {
                    return (Input::zeros(), Status::SolverFailure, Diagnostics { path: SolvePath::Fallback, ..diag })
                }
            }
        }
        let n_du = d.layout.n_du;
        for (k, name) in d.layout.slacks.iter().enumerate() {
            let e = self.z[n_du + k];
            if e > SLACK_TOL {
                diag.slacks.push((name.clone(), e));
            }
        }
        let du0 = Input::from_iterator(self.z[..NU].iter().copied());
        let status = if diag.slacks.is_empty() { Status::Optimal } else { Status::Softened };
        (du0, status, diag)
    }

    /// The nonlinear law's move at the estimated state (docs/model.md §7): the reference's
    /// position and yaw with their preview derivatives, less the independent model's output
    /// residual; the forces on the vehicle and the payload that the Kalman filter's
    /// disturbance states imply are cancelled.
    fn nonlinear(
        &self,
        gains: &super::nonlinear::Gains,
        est: &Estimate,
        r: &ReferenceInput<'_>,
        mut diag: Diagnostics,
    ) -> (Input, Status, Diagnostics) {
        use nalgebra::Vector3;
        diag.path = SolvePath::Nonlinear;
        let at = |i: usize| -> Output {
            let ri = match r {
                ReferenceInput::Setpoint(v) => *v,
                ReferenceInput::Preview(p) => p[i.min(p.len() - 1)],
            };
            ri - est.d_out
        };
        let pos = |o: Output| Vector3::new(o[0], o[1], o[2]);
        let ts = self.design.settings.ts;
        // The preview is the reference at k+1, k+2, …: the target now is its first entry,
        // its rate and curvature the differences of the first three.
        let (r1, r2, r3) = (at(0), at(1), at(2));
        let velocity = (pos(r2) - pos(r1)) / ts;
        let acceleration = (pos(r3) - pos(r2) * 2.0 + pos(r1)) / (ts * ts);
        let p = &self.design.settings.params;
        let (vehicle_force, payload_force) =
            est.d_force.as_ref().map_or((Vector3::zeros(), Vector3::zeros()), |d| super::nonlinear::forces(p, d.as_slice()));
        let target =
            super::nonlinear::Target { position: pos(r1), velocity, acceleration, yaw: r1[3], vehicle_force, payload_force };
        let x = est.x;
        let thrust_now = super::nonlinear::thrust_vector(&x, self.act[0]);
        match super::nonlinear::input(p, gains, &x, &target, &thrust_now) {
            Some((u, _)) => self.saturated(u - self.u_prev, diag),
            None => (Input::zeros(), Status::SolverFailure, Diagnostics { path: SolvePath::Fallback, ..diag }),
        }
    }

    /// A baseline's move, clipped so that the input stays within its bounds.
    fn saturated(&self, du: Input, diag: Diagnostics) -> (Input, Status, Diagnostics) {
        let u = self.u_prev + du;
        if !self.design.settings.saturate_baselines {
            return (du, Status::Optimal, diag);
        }
        let b = &self.design.settings.constraints.inputs;
        let clipped = clip(&u, &b.lower, &b.upper);
        let status = if clipped == u { Status::Optimal } else { Status::Saturated };
        (clipped - self.u_prev, status, diag)
    }
}

fn clip(u: &Input, lo: &[f64; NU], hi: &[f64; NU]) -> Input {
    Input::from_fn(|i, _| u[i].clamp(lo[i], hi[i]))
}

/// The path is built only for the error: a step checks some 140 values, and building their
/// paths eagerly (an allocation each for the preview's rows) cost about 5 % of the step.
fn check_finite(field: impl FnOnce() -> FieldPath, of: Channels, v: &[f64]) -> Result<(), MpcError> {
    match v.iter().position(|x| !x.is_finite()) {
        None => Ok(()),
        Some(i) => Err(MpcError::invalid(field().channel(of, i), "a finite number", v[i])),
    }
}


// Sessions live behind locks on a multi-threaded server, and sweeps run on rayon threads.
const _: () = {
    const fn assert_send<T: Send>() {}
    assert_send::<Controller>();
};

/// The error for settings whose condensed QP is not positive definite in floating point.
///
/// It names `ny`, the usual cause: the prediction grows like ny⁴·ts⁴ through the chain of
/// integrators (input → attitude → velocity → position), so with the paper's small R the
/// Hessian's condition number passes 1/ε somewhere past ny ≈ 25 at ts = 0.1 s.
fn ill_posed(s: &Settings, pivot: Option<usize>) -> MpcError {
    let at = pivot.map_or_else(String::new, |p| format!(" (Cholesky pivot {p} broke down)"));
    MpcError::invalid(
        "ny",
        "a horizon short enough for the QP to stay numerically positive definite: shorten ny or nu, \
         lower ts, or raise r",
        format!("ny = {}, nu = {}, ts = {} s, r = {:?}{at}", s.ny, s.nu, s.ts, s.r),
    )
}

#[cfg(test)]
mod disturbance_model_tests {
    use super::*;

    /// Rank of `[[A − I, Bd], [C, Cd]]`: the augmented pair is detectable (at the integrating
    /// modes) iff it equals nx + nd (Pannocchia & Rawlings 2003, Maeder et al. 2009).
    fn rank(model: &LinearModel, bd: &DMatrix<f64>, cd: &DMatrix<f64>) -> usize {
        let nd = bd.ncols();
        let mut m = DMatrix::zeros(NX + NY, NX + nd);
        let a_minus_i = model.a - nalgebra::SMatrix::<f64, NX, NX>::identity();
        m.view_mut((0, 0), (NX, NX)).copy_from(&a_minus_i);
        m.view_mut((0, NX), (NX, nd)).copy_from(bd);
        m.view_mut((NX, 0), (NY, NX)).copy_from(&model.c);
        m.view_mut((NX, NX), (NY, nd)).copy_from(cd);
        m.rank(1e-9)
    }

    #[test]
    fn generalized_force_disturbances_are_detectable_and_output_disturbances_are_not() {
        let p = crate::model::Params::default();
        let ct = linearize(&p, crate::model::Coefficients::Derived).unwrap();
        let model = discretize_zoh(&ct, 0.1).unwrap();
        // One constant generalized force per coordinate (8 = the number of measured outputs).
        let bd = disturbance_input(&ct, 0.1);
        assert_eq!(bd.ncols(), NY);
        assert_eq!(rank(&model, &bd, &DMatrix::zeros(NY, NY)), NX + NY);
        // Output disturbances on this integrating plant: the integrators' modes and a constant
        // output offset cannot be told apart, so the pair is not detectable.
        let out = rank(&model, &DMatrix::zeros(NX, NY), &DMatrix::identity(NY, NY));
        assert!(out < NX + NY, "output-disturbance rank {out}");
        // The steady state is an equilibrium of the disturbed model for any constant force...
        let s = steady_state_map(&model, &bd);
        let d = DVector::from_fn(NY, |i, _| 0.1 * (i as f64 + 1.0) * if i % 2 == 0 { 1.0 } else { -1.0 });
        let xu = &s * &d;
        let (x, u) = (xu.rows(0, NX).into_owned(), xu.rows(NX, NU).into_owned());
        let a = DMatrix::from_iterator(NX, NX, model.a.iter().copied());
        let b = DMatrix::from_iterator(NX, NU, model.b.iter().copied());
        let residual = (&a * &x + &b * &u + &bd * &d - &x).amax();
        assert!(residual < 1e-9, "x_s = A x_s + B u_s + Bd d misses by {residual}");
        // ...and the target map holds x, y, z, ψ at zero offset.
        let t = target_map(&model, &s);
        for c in 0..4 {
            assert!(
                t.row(c).iter().all(|v| v.abs() < 1e-9),
                "row {c}: {}",
                t.row(c)
            );
        }
    }
}
