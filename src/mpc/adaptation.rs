//! Online estimate of how strongly the vehicle's attitude answers its torques, against the model, and the torque scaling that makes it answer as the model does.
//!
//! The rotation decouples from translation and swing (docs/model.md §2): near hover each Euler
//! angle is a double integrator driven by its torque over the inertia, `η̈ = τ / I`. A vehicle
//! whose inertia is not the model's answers every torque `I_model / I_plant` times as strongly,
//! which is a loop gain the MPC's nearly dead-beat attitude loop does not tolerate far from 1.
//! Per axis this estimates that ratio `g` from the measured angles and the torques applied, by
//! exponentially weighted least squares on the second difference of the angle:
//!
//! `Δ²η_k = η_k − 2η_{k−1} + η_{k−2} = g m_k + c`,
//!
//! where `m_k` is the second difference the model's inertia predicts from the torques applied
//! alone, through a first-order actuator lag, and `c` a constant torque. The lag of the real
//! rotors is not known and changes `m_k` as much as the inertia does (the torques of a nearly
//! dead-beat loop change sign from sample to sample), so the regression runs once per
//! candidate lag of [`LAGS`] and the candidate that fits best gives `g`. The controller then
//! applies `τ / g` (the ratio in force following the fit by at most 3 % a sample), and its
//! model, fed the undivided `τ`, sees the vehicle it was designed for.
//! A prior `w (g − 1)²` holds `g` at 1 until the torques have said otherwise
//! (docs/robustness.md, "The vehicle's inertia, learnt").

use super::settings::{MpcError, TorqueAdaptation};
use crate::model::{FieldPath, Input, Output, Params, NU};

/// Euler-angle outputs `[ψ θ φ]` (indices into the output vector) and the torque inputs that
/// drive them (indices into the input vector).
const AXES: [(usize, usize); 3] = [(3, 1), (4, 2), (5, 3)];

/// Actuator lags (s) the regression tries, one fit each; the one whose residual is smallest
/// gives the ratio.
pub(crate) const LAGS: [f64; 7] = [0.0, 0.01, 0.02, 0.03, 0.045, 0.06, 0.08];
const NL: usize = LAGS.len();

/// Range the ratio is held in: a vehicle with 0.4 to 2.5 times the model's inertia.
pub(crate) const GAIN_RANGE: std::ops::RangeInclusive<f64> = 0.4..=2.5;

/// Largest relative change of the ratio in force from one sample to the next: 3 %, so 1 to
/// 1.67 takes 17 samples. The fit itself moves faster; applied at once, a ratio that jumps in
/// the middle of a manoeuvre (1 to 1.27 in one sample on 0.7× the inertia) swung the payload
/// to 1.33× the bounds where a ratio held from the start gives 0.88–1.01× (docs/robustness.md,
/// "The vehicle's inertia, learnt").
const MAX_CHANGE: f64 = 0.03;

/// A second difference larger than this (rad) in one sample is not attitude dynamics the
/// regression describes (a wrapped yaw, a sensor glitch): the row is left out.
const MAX_SECOND_DIFFERENCE: f64 = 0.5;

/// One axis under one candidate lag: the modelled actuator and the sums that involve `m`.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
struct Fit {
    /// The modelled actuator's output (applied torque) at the start of the coming interval.
    act: f64,
    /// Velocity increment and in-sample displacement the model predicted over the last interval.
    v1: f64,
    p1: f64,
    /// Exponentially weighted Σ m², Σ m, Σ m·Δ².
    smm: f64,
    sm: f64,
    smd: f64,
}

const FIT_LEN: usize = 6;

impl Fit {
    fn to_slice(self) -> [f64; FIT_LEN] {
        [self.act, self.v1, self.p1, self.smm, self.sm, self.smd]
    }

    fn from_slice(s: &[f64]) -> Self {
        Self { act: s[0], v1: s[1], p1: s[2], smm: s[3], sm: s[4], smd: s[5] }
    }
}

/// One axis: the measured angle at the last two samples, the sums that do not involve `m`
/// (Σ 1, Σ Δ², Σ Δ²²) and one fit per candidate lag.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
struct Axis {
    y1: f64,
    y2: f64,
    s1: f64,
    sd: f64,
    sdd: f64,
    fits: [Fit; NL],
}

const AXIS_LEN: usize = 5 + NL * FIT_LEN;

impl Axis {
    /// `g` and the residual of the data for fit `c`, with the prior `w (g − 1)² + w_c c²`.
    fn solve(&self, c: usize, w: f64, wc: f64) -> (f64, f64) {
        let f = &self.fits[c];
        let (a, b, d) = (f.smm + w, f.sm, self.s1 + wc);
        let (r0, r1) = (f.smd + w, self.sd);
        let det = a * d - b * b;
        let g = (r0 * d - b * r1) / det;
        let k = (a * r1 - b * r0) / det;
        let res = self.sdd - 2.0 * (g * f.smd + k * self.sd) + g * g * f.smm + 2.0 * g * k * f.sm + k * k * self.s1;
        (g, res)
    }
}

/// Weight of the prior on the constant torque term `c` (rad² of second difference per sample,
/// squared): small, so a steady torque is learnt from a few samples.
const PRIOR_CONSTANT: f64 = 1e-3;

/// Torque-gain adaptation of the three attitude axes: its ratio divides the torques applied.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct TorqueGain {
    ts: f64,
    /// `1 / I` per axis `[ψ θ φ]` of the controller's model.
    inv_inertia: [f64; 3],
    /// `exp(−Ts/τ)` per candidate lag (0 for none).
    decay: [f64; NL],
    settings: TorqueAdaptation,
    bounds: ([f64; NU], [f64; NU]),
    // Memory:
    axes: [Axis; 3],
    /// Samples observed (the regression needs three before its first row).
    seen: u64,
    /// The ratio in force over the coming interval.
    gain: [f64; 3],
    /// The torques `[τψ τθ τφ]` applied over the coming interval.
    applied: [f64; 3],
}

/// Floats in [`TorqueGain::memory`].
pub(crate) const MEMORY_LEN: usize = 1 + 3 + 3 + 3 * AXIS_LEN;

impl TorqueGain {
    /// The adaptation of a controller with model `params`, sampling time `ts` and input
    /// bounds `bounds`, at hover with the ratio 1.
    pub(crate) fn new(settings: TorqueAdaptation, params: &Params, ts: f64, bounds: ([f64; NU], [f64; NU])) -> Self {
        Self {
            ts,
            inv_inertia: [1.0 / params.iz, 1.0 / params.iy, 1.0 / params.ix],
            decay: LAGS.map(|t| if t > 0.0 { (-ts / t).exp() } else { 0.0 }),
            settings,
            bounds,
            axes: [Axis::default(); 3],
            seen: 0,
            gain: [1.0; 3],
            applied: [0.0; 3],
        }
    }

    /// The ratio in force per axis `[ψ θ φ]`: how many times more strongly the vehicle's
    /// attitude answers a torque than the model's.
    pub(crate) fn gain(&self) -> [f64; 3] {
        self.gain
    }

    /// Takes the outputs measured at the end of the interval over which the last applied
    /// torques acted, and updates the ratio.
    pub(crate) fn observe(&mut self, y: &Output) {
        let (t, l) = (self.ts, self.settings.forgetting);
        let (w, wc) = (self.settings.prior, PRIOR_CONSTANT);
        for (a, &(out, _)) in AXES.iter().enumerate() {
            let mut axis = self.axes[a];
            let (u, yk) = (self.applied[a], y[out]);
            if self.seen == 0 {
                (axis.y1, axis.y2) = (yk, yk);
            }
            let dd = yk - 2.0 * axis.y1 + axis.y2;
            let row = self.seen >= 2 && dd.abs() <= MAX_SECOND_DIFFERENCE;
            if row {
                axis.s1 = l * axis.s1 + 1.0;
                axis.sd = l * axis.sd + dd;
                axis.sdd = l * axis.sdd + dd * dd;
            }
            for (c, fit) in axis.fits.iter_mut().enumerate() {
                let s0 = fit.act;
                let (v, p) = if LAGS[c] > 0.0 {
                    let (tau, e) = (LAGS[c], 1.0 - self.decay[c]);
                    (u * t + (s0 - u) * tau * e, u * t * t / 2.0 + (s0 - u) * tau * (t - tau * e))
                } else {
                    (u * t, u * t * t / 2.0)
                };
                let (v, p) = (v * self.inv_inertia[a], p * self.inv_inertia[a]);
                fit.act = u + (s0 - u) * self.decay[c];
                // The model's second difference ending now, from the last two intervals.
                let m = t * fit.v1 + p - fit.p1;
                if row {
                    fit.smm = l * fit.smm + m * m;
                    fit.sm = l * fit.sm + m;
                    fit.smd = l * fit.smd + m * dd;
                }
                (fit.v1, fit.p1) = (v, p);
            }
            (axis.y2, axis.y1) = (axis.y1, yk);
            let best = (0..NL)
                .map(|c| axis.solve(c, w, wc))
                .filter(|(g, res)| g.is_finite() && res.is_finite())
                .min_by(|x, y| x.1.total_cmp(&y.1));
            // Data that overflow keep the axis where it was (and the ratio with it).
            let finite = axis.is_finite();
            if let (Some((g, _)), true) = (best, finite) {
                self.axes[a] = axis;
                let (now, step) = (self.gain[a], 1.0 + MAX_CHANGE);
                self.gain[a] = g.clamp(now / step, now * step).clamp(*GAIN_RANGE.start(), *GAIN_RANGE.end());
            }
        }
        self.seen += 1;
    }

    /// The input to apply for the model's input `u`: its torques divided by the ratio, within
    /// the input bounds; remembered as what the next [`TorqueGain::observe`] measures the
    /// answer to. Returns the applied input and the model's input equivalent to it (`u`
    /// unless a bound clipped a torque).
    pub(crate) fn apply(&mut self, u: &Input) -> (Input, Input) {
        let (applied, model) = self.divide(u);
        for (a, &(_, i)) in AXES.iter().enumerate() {
            self.applied[a] = applied[i];
        }
        (applied, model)
    }

    /// [`TorqueGain::apply`] without remembering it.
    pub(crate) fn divide(&self, u: &Input) -> (Input, Input) {
        let (lo, hi) = self.bounds;
        let (mut applied, mut model) = (*u, *u);
        for (a, &(_, i)) in AXES.iter().enumerate() {
            applied[i] = (u[i] / self.gain[a]).clamp(lo[i], hi[i]);
            model[i] = applied[i] * self.gain[a];
        }
        (applied, model)
    }

    /// The input applied at the last step, `u_model` with the torques of the last
    /// [`TorqueGain::apply`].
    pub(crate) fn applied(&self, u_model: &Input) -> Input {
        let mut u = *u_model;
        for (a, &(_, i)) in AXES.iter().enumerate() {
            u[i] = self.applied[a];
        }
        u
    }

    /// Back to the state of [`TorqueGain::new`].
    pub(crate) fn reset(&mut self) {
        self.axes = [Axis::default(); 3];
        self.seen = 0;
        self.gain = [1.0; 3];
        self.applied = [0.0; 3];
    }

    /// The memory, flat ([`MEMORY_LEN`] floats): samples seen, the ratio, the applied
    /// torques, then per axis its sums and fits.
    pub(crate) fn memory(&self) -> Vec<f64> {
        let mut m = Vec::with_capacity(MEMORY_LEN);
        m.push(self.seen as f64);
        m.extend_from_slice(&self.gain);
        m.extend_from_slice(&self.applied);
        for axis in &self.axes {
            m.extend_from_slice(&axis.to_slice());
        }
        m
    }

    /// Puts back a [`TorqueGain::memory`]; one of the wrong length, with a non-finite value,
    /// a count that is not a whole number, or a ratio outside [`GAIN_RANGE`] is refused and
    /// nothing changes.
    pub(crate) fn set_memory(&mut self, m: &[f64]) -> Result<(), MpcError> {
        let field = || FieldPath::new("torque_adaptation");
        if m.len() != MEMORY_LEN {
            return Err(MpcError::invalid(field(), format!("{MEMORY_LEN} values"), m.len()));
        }
        if let Some(i) = m.iter().position(|v| !v.is_finite()) {
            return Err(MpcError::invalid(field().index(i), "a finite number", m[i]));
        }
        if !(m[0] >= 0.0 && m[0].fract() == 0.0 && m[0] < 2f64.powi(53)) {
            return Err(MpcError::invalid(field().index(0), "a count of samples (a whole number >= 0)", m[0]));
        }
        if let Some(i) = (1..4).find(|&i| !GAIN_RANGE.contains(&m[i])) {
            return Err(MpcError::invalid(
                field().index(i),
                format!("a ratio in [{}, {}]", GAIN_RANGE.start(), GAIN_RANGE.end()),
                m[i],
            ));
        }
        self.seen = m[0] as u64;
        self.gain.copy_from_slice(&m[1..4]);
        self.applied.copy_from_slice(&m[4..7]);
        for (a, axis) in self.axes.iter_mut().enumerate() {
            *axis = Axis::from_slice(&m[7 + a * AXIS_LEN..7 + (a + 1) * AXIS_LEN]);
        }
        Ok(())
    }
}

impl Axis {
    fn is_finite(&self) -> bool {
        [self.y1, self.y2, self.s1, self.sd, self.sdd].iter().all(|v| v.is_finite())
            && self.fits.iter().all(|f| f.to_slice().iter().all(|v| v.is_finite()))
    }

    fn to_slice(&self) -> Vec<f64> {
        let mut v = vec![self.y1, self.y2, self.s1, self.sd, self.sdd];
        for f in &self.fits {
            v.extend_from_slice(&f.to_slice());
        }
        v
    }

    fn from_slice(s: &[f64]) -> Self {
        let mut fits = [Fit::default(); NL];
        for (c, f) in fits.iter_mut().enumerate() {
            *f = Fit::from_slice(&s[5 + c * FIT_LEN..5 + (c + 1) * FIT_LEN]);
        }
        Self { y1: s[0], y2: s[1], s1: s[2], sd: s[3], sdd: s[4], fits }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::{Input, Output};
    use rand::{Rng, SeedableRng};

    const TS: f64 = 0.1;

    fn gain_for(settings: TorqueAdaptation) -> TorqueGain {
        let tau = 1.0;
        TorqueGain::new(settings, &Params::default(), TS, ([0.0, -tau, -tau, -tau], [10.0, tau, tau, tau]))
    }

    const DEFAULT: TorqueAdaptation = super::super::settings::DEFAULT_TORQUE_ADAPTATION;

    /// A prior too weak to matter: what the regression itself finds.
    const WEAK: TorqueAdaptation = TorqueAdaptation { prior: 1e-6, forgetting: 0.99 };

    /// The three attitude axes as double integrators `η̈ = s / I_plant`, each torque through a
    /// first-order lag `lag`, integrated over a sample in 1000 exact lag steps.
    struct Plant {
        inertia: [f64; 3],
        lag: f64,
        eta: [f64; 3],
        rate: [f64; 3],
        act: [f64; 3],
    }

    impl Plant {
        fn sample(&mut self, torque: [f64; 3]) {
            let n = 1000;
            let h = TS / n as f64;
            let decay = if self.lag > 0.0 { (-h / self.lag).exp() } else { 0.0 };
            for _ in 0..n {
                for a in 0..3 {
                    let s0 = self.act[a];
                    self.act[a] = torque[a] + (s0 - torque[a]) * decay;
                    let acc = 0.5 * (s0 + self.act[a]) / self.inertia[a];
                    self.eta[a] += self.rate[a] * h + 0.5 * acc * h * h;
                    self.rate[a] += acc * h;
                }
            }
        }
    }

    /// Flies `samples` samples of the model's torques `command(k)` through the adaptation on a
    /// plant of `ratio` × the model's inertia, with measurement noise `noise` (rad); returns
    /// the adaptation.
    fn fly(
        settings: TorqueAdaptation,
        ratio: f64,
        lag: f64,
        noise: f64,
        samples: usize,
        command: impl Fn(usize) -> [f64; 3],
    ) -> TorqueGain {
        let p = Params::default();
        let mut g = gain_for(settings);
        let mut plant = Plant {
            inertia: [p.iz * ratio, p.iy * ratio, p.ix * ratio],
            lag,
            eta: [0.0; 3],
            rate: [0.0; 3],
            act: [0.0; 3],
        };
        let mut rng = rand::rngs::StdRng::seed_from_u64(7);
        for k in 0..samples {
            let mut y = Output::zeros();
            for a in 0..3 {
                y[3 + a] = plant.eta[a] + noise * (rng.random::<f64>() * 2.0 - 1.0) * 3f64.sqrt();
            }
            g.observe(&y);
            let c = command(k);
            let (applied, _) = g.apply(&Input::new(4.0, c[0], c[1], c[2]));
            plant.sample([applied[1], applied[2], applied[3]]);
        }
        g
    }

    /// Torques like a nearly dead-beat loop's in a mission: pulses that change sign from sample
    /// to sample, of a size that moves the angle's second difference by a few hundredths of a
    /// radian.
    fn pulses(k: usize) -> [f64; 3] {
        let s = [1.0, -1.0, 0.5, -0.5, 0.0, 0.8, -0.8, 0.3][k % 8];
        [0.005 * s, 0.015 * s, -0.012 * s]
    }

    #[test]
    fn the_ratio_is_learnt_whatever_the_rotors_lag() {
        for ratio in [0.6, 1.0, 2.0] {
            for lag in [0.0, 0.02, 0.05] {
                let g = fly(WEAK, ratio, lag, 0.0, 30, pulses).gain();
                for (a, v) in g.iter().enumerate() {
                    let want = 1.0 / ratio;
                    // Within 2 % on a candidate lag, 4 % between two (50 ms).
                    assert!((v / want - 1.0).abs() < 0.05, "inertia {ratio}×, lag {lag} s, axis {a}: {v:.3} against {want:.3}");
                }
            }
        }
    }

    #[test]
    fn on_the_model_s_vehicle_with_sensor_noise_the_ratio_stays_near_one() {
        // 2 mrad of noise on each angle (5 mrad on its second difference), and torques whose
        // evidence outweighs the prior within a few seconds (the half-size pulses move the
        // second difference by about 0.01–0.04 rad).
        let half = |k: usize| pulses(k).map(|t| t * 0.5);
        for v in fly(DEFAULT, 1.0, 0.01, 0.002, 300, half).gain() {
            assert!((v - 1.0).abs() < 0.05, "{v:.3}");
        }
        // The same noise and torques on a vehicle with half the inertia: the evidence moves
        // pitch and roll part of the way to 2 against the prior (measured 1.26 and 1.19; yaw's
        // torques are a quarter of theirs, and its evidence too weak to move the prior much).
        let g = fly(DEFAULT, 0.5, 0.01, 0.002, 300, half).gain();
        assert!(g[1] > 1.15 && g[2] > 1.1 && g.iter().all(|v| *v <= 2.0), "{g:?}");
        // Without the prior, the noise moves the weakly excited yaw: what the prior is for.
        let g = fly(WEAK, 1.0, 0.01, 0.002, 300, half).gain();
        assert!((g[0] - 1.0).abs() > 0.1 && (g[1] - 1.0).abs() < 0.05, "{g:?}");
    }

    #[test]
    fn the_default_prior_believes_a_different_vehicle_as_the_evidence_grows() {
        // Shrunk towards 1 by the prior's weight against the torques' evidence Σ m²: the ratio
        // moves further the longer the torques say so (measured 1.28 on pitch after 3 s of
        // these pulses, for a true 2; a vehicle that the nominal loop shakes gives more
        // evidence, faster).
        let one = fly(DEFAULT, 0.5, 0.0, 0.0, 10, pulses).gain();
        let three = fly(DEFAULT, 0.5, 0.0, 0.0, 30, pulses).gain();
        for a in 1..3 {
            assert!(one[a] > 1.05 && one[a] < three[a] && three[a] < 2.0, "axis {a}: {:.3} then {:.3}", one[a], three[a]);
        }
        assert!(three[1] > 1.2, "{three:?}");
    }

    #[test]
    fn the_ratio_in_force_moves_by_at_most_three_percent_a_sample() {
        // The fit reads half the inertia from the first rows (without a prior, 2 at once); the
        // ratio applied follows it step by step: 1.03^k after k rows, then the fit's value.
        let mut last = 1.0;
        for n in 3..40 {
            let g = fly(WEAK, 0.5, 0.0, 0.0, n, pulses).gain()[1];
            assert!(g <= last * (1.0 + MAX_CHANGE) + 1e-12 && g >= last / (1.0 + MAX_CHANGE) - 1e-12, "{n}: {last} -> {g}");
            last = g;
        }
        assert!((last - 2.0).abs() < 0.05, "{last}");
    }

    #[test]
    fn without_torques_the_prior_holds_the_ratio_at_one() {
        let g = fly(DEFAULT, 0.5, 0.0, 0.002, 200, |_| [0.0; 3]).gain();
        for v in g {
            assert!((v - 1.0).abs() < 0.02, "{v:.3}");
        }
    }

    #[test]
    fn the_torques_applied_are_the_model_s_divided_by_the_ratio_within_the_bounds() {
        let mut g = fly(WEAK, 0.5, 0.0, 0.0, 30, pulses);
        let ratio = g.gain();
        assert!(ratio.iter().all(|v| (v - 2.0).abs() < 0.1), "{ratio:?}");
        let (applied, model) = g.apply(&Input::new(4.0, 0.01, -0.02, 3.0));
        assert_eq!(applied[0], 4.0, "the thrust is not touched");
        assert!((applied[1] - 0.01 / ratio[0]).abs() < 1e-15 && (applied[2] + 0.02 / ratio[1]).abs() < 1e-15);
        assert_eq!(applied[3], 1.0, "clipped to the torque bound");
        assert_eq!(model[3], ratio[2], "the model goes on with the torque the bound left");
        assert_eq!(g.applied(&Input::new(1.0, 9.0, 9.0, 9.0)), Input::new(1.0, applied[1], applied[2], applied[3]));
    }

    #[test]
    fn a_wrapped_yaw_is_left_out_of_the_regression() {
        let mut g = gain_for(DEFAULT);
        for k in 0..40 {
            let mut y = Output::zeros();
            y[3] = if k >= 20 { 2.0 * std::f64::consts::PI } else { 0.0 };
            g.observe(&y);
            g.apply(&Input::new(4.0, 0.0, 0.0, 0.0));
        }
        assert_eq!(g.gain()[0], 1.0, "a jump of 2π is no torque's doing");
    }

    #[test]
    fn the_memory_comes_back_exactly_and_a_bad_one_changes_nothing() {
        let a = fly(DEFAULT, 0.7, 0.02, 0.001, 30, pulses);
        let m = a.memory();
        assert_eq!(m.len(), MEMORY_LEN);
        let mut b = gain_for(DEFAULT);
        b.set_memory(&m).unwrap();
        assert_eq!(a, b);
        let fresh = gain_for(DEFAULT);
        let mut c = fresh.clone();
        let mut nan = m.clone();
        nan[20] = f64::NAN;
        let mut high = m.clone();
        high[2] = 3.0;
        let mut count = m.clone();
        count[0] = 1.5;
        for (bad, field) in [(&m[1..], "torque_adaptation"), (&nan[..], "torque_adaptation[20]"), (&high[..], "torque_adaptation[2]"), (&count[..], "torque_adaptation[0]")] {
            let e = c.set_memory(bad).unwrap_err();
            assert!(e.to_string().contains(field), "{e}");
            assert_eq!(c, fresh, "{field}: a refused memory changes nothing");
        }
    }
}
