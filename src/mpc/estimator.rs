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

use super::riccati::kalman_gain;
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

/// Steady-state Kalman filter in predictor–corrector form.
#[derive(Debug, Clone)]
pub struct Kalman {
    /// The design, shared by every filter built from the same settings.
    gains: Arc<KalmanGains>,
    nd: usize,
    prior: Option<DVector<f64>>,
}

/// The augmented model and gain of a Kalman design.
#[derive(Debug)]
struct KalmanGains {
    a: DMatrix<f64>,
    b: DMatrix<f64>,
    c: DMatrix<f64>,
    l: DMatrix<f64>,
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

impl Kalman {
    /// Designs the filter. `bd` is the disturbance input matrix (16 × nd) or `None`.
    /// `params` and `ts` are the model's, for the nonlinear prediction.
    pub fn new(
        model: &LinearModel,
        bd: Option<&DMatrix<f64>>,
        s: &KalmanSettings,
        params: &Params,
        ts: f64,
        lag: &[f64; NU],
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
        let mut qn = DMatrix::zeros(n, n);
        qn.view_mut((0, 0), (NX, NX)).copy_from(&(&bd16 * bd16.transpose() * s.process));
        for i in 0..NX {
            qn[(i, i)] += s.identity;
        }
        for i in NX..n {
            // One disturbance per coordinate (Bd's columns follow the outputs' order).
            let scale = if nd == NY {
                s.disturbance_scale[i - NX]
            } else {
                1.0
            };
            qn[(i, i)] = s.disturbance * scale;
        }
        let rn = DMatrix::from_diagonal(&DVector::from_iterator(NY, s.measurement_variances()));
        let l = kalman_gain(&a, &c, &qn, &rn).ok_or_else(|| {
            MpcError::invalid("kalman", "a detectable design (the Riccati equation did not converge)", "these weights")
        })?;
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
        Ok(Self {
            gains: Arc::new(KalmanGains {
                a,
                b,
                c,
                l,
                nonlinear,
            }),
            nd,
            prior: None,
        })
    }

    /// The prior of the next step from this step's posterior and applied input (deviation),
    /// with the actuators at `act_dev` (deviation) at the start of the sample.
    ///
    /// Nonlinear: RK4 of the model over the sample with the command held (through the
    /// modelled actuator lag, held at its exact mean over each RK4 sub-step), plus the linear effect `Bd d` of the estimated disturbances; the disturbances
    /// themselves are constant. Where the model cannot be integrated (pitch at ±90°, overflow)
    /// the linear prediction is used, so the filter always has a prior.
    fn predict(&self, post: &DVector<f64>, u_dev: &Input, act_dev: &Input) -> DVector<f64> {
        let g = &*self.gains;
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

    fn correct(&self, y: &Output) -> DVector<f64> {
        let prior = self.prior.clone().unwrap_or_else(|| {
            let mut v = DVector::zeros(NX + self.nd);
            v.rows_mut(0, NX).copy_from(&state_from_outputs(y));
            v
        });
        let g = &*self.gains;
        let innovation = DVector::from_iterator(NY, y.iter().copied()) - &g.c * &prior;
        prior + &g.l * innovation
    }
}

impl Estimator {
    /// Builds the estimator of `kind` for the discrete model.
    pub fn new(
        kind: EstimatorKind,
        model: &LinearModel,
        bd: Option<&DMatrix<f64>>,
        kalman: &KalmanSettings,
        params: &Params,
        ts: f64,
        lag: &[f64; NU],
    ) -> Result<Self, MpcError> {
        Ok(match kind {
            EstimatorKind::IndependentModel => Self::Independent { model: model.clone(), xhat: None },
            EstimatorKind::FullState => Self::FullState,
            EstimatorKind::Kalman => {
                Self::Kalman(Box::new(Kalman::new(model, bd, kalman, params, ts, lag)?))
            }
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
                Estimate { x, d_out: y - model.c * x, d_force: None }
            }
            Self::FullState => Estimate {
                // Steps are validated to carry the state; outputs alone are the safe reading.
                x: state.copied().unwrap_or_else(|| state_from_outputs(y)),
                d_out: Output::zeros(),
                d_force: None,
            },
            Self::Kalman(k) => {
                let post = k.correct(y);
                let x = State::from_iterator(post.rows(0, NX).iter().copied());
                let d_force = (k.nd > 0).then(|| post.rows(NX, k.nd).into_owned());
                Estimate { x, d_out: Output::zeros(), d_force }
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
                k.prior = Some(k.predict(&post, u_dev, act_dev));
            }
        }
    }

    /// What the estimator carries between steps, as plain numbers: the independent model's
    /// x̂ (16 values) or the Kalman prior (16 + disturbance states); `None` before the first
    /// measurement and for full-state feedback.
    pub fn memory(&self) -> Option<Vec<f64>> {
        match self {
            Self::Independent { xhat, .. } => xhat.map(|x| x.as_slice().to_vec()),
            Self::FullState => None,
            Self::Kalman(k) => k.prior.as_ref().map(|p| p.as_slice().to_vec()),
        }
    }

    /// Puts back what [`Estimator::memory`] returned. A vector of the wrong length for this
    /// estimator is refused and nothing changes.
    pub fn set_memory(&mut self, memory: Option<&[f64]>) -> Result<(), MpcError> {
        let expected = match self {
            Self::Independent { .. } => NX,
            Self::FullState => 0,
            Self::Kalman(k) => NX + k.nd,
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
            Self::Kalman(k) => k.prior = memory.map(DVector::from_column_slice),
        }
        Ok(())
    }

    /// Forgets everything learned from measurements.
    pub fn reset(&mut self) {
        match self {
            Self::Independent { xhat, .. } => *xhat = None,
            Self::FullState => {}
            Self::Kalman(k) => k.prior = None,
        }
    }
}
