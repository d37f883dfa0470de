//! Mission metrics (docs/model.md §6), accumulated online from the fine trajectory and the samples.
//!
//! The accumulator sees every integration point, so the numbers are those of the plant at the
//! integration step, not only at controller samples, without keeping the fine trajectory in
//! memory. It takes plain vectors, so known answers can be checked on synthetic series.

use std::collections::BTreeMap;

use crate::model::{Input, Output, NU, NY};

use super::policy::StepInfo;

/// Steps smaller than this (m) count as "no step": the settling band is then absolute.
pub const ZERO_STEP: f64 = 1e-6;

/// What the metrics weigh and where their thresholds lie.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MetricsConfig {
    /// Diagonal of the output weight Q in the running cost. Default `I8`.
    pub q: [f64; NY],
    /// Diagonal of the input-rate weight R in the running cost. Default `1e-5·I4`.
    pub r: [f64; NU],
    /// Position settling band as a fraction of the step. Default 0.02.
    pub settling_band: f64,
    /// Swing settling threshold on |α|, |β| (rad). Default 0.01.
    pub swing_threshold: f64,
    /// Bounds `(lo, hi)` per output for the constraint-violation metrics; `None` = unbounded.
    /// Either end may be infinite (one-sided). Default: all `None`.
    pub output_bounds: [Option<(f64, f64)>; NY],
}

impl Default for MetricsConfig {
    /// The paper's weights (Q = I8, R = 1e-5·I4), 2 % band, 0.01 rad, no bounds.
    fn default() -> Self {
        Self {
            q: [1.0; NY],
            r: [1e-5; NU],
            settling_band: 0.02,
            swing_threshold: 0.01,
            output_bounds: [None; NY],
        }
    }
}

/// Largest swing magnitudes over the mission (rad).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Swing {
    /// max |α| (rad).
    pub alpha: f64,
    /// max |β| (rad).
    pub beta: f64,
}

/// Settling times (s). `None` when the signal was outside its band at the last instant, or the
/// mission did not complete (a diverged run has not settled, whatever its last point says).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Settling {
    /// Position x: last time outside ±band·|step| of the final reference.
    pub x: Option<f64>,
    /// Position y, as x.
    pub y: Option<f64>,
    /// Position z, as x.
    pub z: Option<f64>,
    /// Swing α: last time |α| exceeded the threshold.
    pub alpha: Option<f64>,
    /// Swing β, as α.
    pub beta: Option<f64>,
}

/// One number per position axis.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Xyz {
    /// x (m).
    pub x: f64,
    /// y (m).
    pub y: f64,
    /// z (m).
    pub z: f64,
}

/// How far outputs left their bounds.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Violation {
    /// Largest single bound excess at any instant (m or rad).
    pub max: f64,
    /// Time integral of the sum of all outputs' excesses (trapezoid rule; m·s or rad·s).
    pub integral: f64,
}

/// Extremes of the applied inputs (held values, so the samples give them exactly).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Peaks {
    /// Largest thrust u1 (N); 0 when no input was applied.
    pub thrust_max: f64,
    /// Smallest thrust u1 (N); 0 when no input was applied.
    pub thrust_min: f64,
    /// Largest |τ| per channel `[τψ τθ τφ]` (N·m).
    pub torque_max: [f64; 3],
}

/// What the policy reported about its solves.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct SolverStats {
    /// Number of samples (policy calls that returned an input).
    pub samples: usize,
    /// How often each status label occurred.
    pub status_counts: BTreeMap<String, usize>,
    /// Samples whose [`StepInfo::failed`] was set.
    pub failures: usize,
    /// Mean solver iterations per sample.
    pub iterations_mean: f64,
    /// Most solver iterations in one sample.
    pub iterations_max: u32,
    /// Median solve time (µs, nearest-rank).
    pub solve_time_p50_us: f64,
    /// 99th-percentile solve time (µs, nearest-rank).
    pub solve_time_p99_us: f64,
    /// Longest solve time (µs).
    pub solve_time_max_us: f64,
    /// Mean solve time (µs).
    pub solve_time_mean_us: f64,
}

/// Everything a mission is judged by (docs/model.md §6).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Metrics {
    /// Running cost `Σ_k (y_k − r_k)ᵀ Q (y_k − r_k) + Δu_kᵀ R Δu_k` over controller samples, with
    /// the true (noise-free) outputs, `r_k = r(t_k)` and `Δu_0 = u_0 − hover input of the plant`.
    pub cost: f64,
    /// Largest swing.
    pub max_swing: Swing,
    /// Settling times.
    pub settling_time: Settling,
    /// Overshoot of each position past its final reference in the direction of the step (m, ≥ 0);
    /// for a zero step, the largest deviation either way.
    pub overshoot: Xyz,
    /// Output-bound violation.
    pub constraint_violation: Violation,
    /// Input extremes.
    pub peaks: Peaks,
    /// Solver statistics.
    pub solver: SolverStats,
}

/// Tracks "last time outside the band" for one signal.
#[derive(Debug, Clone, Copy)]
struct Settle {
    first_t: Option<f64>,
    last_outside: Option<f64>,
    outside_now: bool,
}

impl Settle {
    fn new() -> Self {
        Self { first_t: None, last_outside: None, outside_now: false }
    }

    fn push(&mut self, t: f64, outside: bool) {
        self.first_t.get_or_insert(t);
        self.outside_now = outside;
        if outside {
            self.last_outside = Some(t);
        }
    }

    /// Never outside: settled from the first instant.
    fn finish(&self) -> Option<f64> {
        if self.outside_now {
            None
        } else {
            self.last_outside.or(self.first_t)
        }
    }
}

/// Settling time of one signal: the last time `t[i]` with `|y[i] − target| > half_width`;
/// the first time if it never left the band; `None` if it is outside at the last instant
/// (or the series is empty).
pub fn settling_time(t: &[f64], y: &[f64], target: f64, half_width: f64) -> Option<f64> {
    let mut s = Settle::new();
    for (ti, yi) in t.iter().zip(y) {
        s.push(*ti, (yi - target).abs() > half_width);
    }
    s.finish()
}

/// Accumulates [`Metrics`] point by point: [`push_point`](Self::push_point) at every
/// integration point (including t = 0 and the last), [`push_sample`](Self::push_sample) at
/// every controller sample.
#[derive(Debug, Clone)]
pub struct MetricsAccumulator {
    config: MetricsConfig,
    target: Output,
    step: [f64; 3],
    half_width: [f64; 3],
    settle: [Settle; 5],
    overshoot: [f64; 3],
    swing: [f64; 2],
    violation_max: f64,
    violation_integral: f64,
    previous: Option<(f64, f64)>,
    cost: f64,
    u_prev: Input,
    thrust: Option<(f64, f64)>,
    torque_max: [f64; 3],
    status_counts: BTreeMap<&'static str, usize>,
    failures: usize,
    iterations_sum: u64,
    iterations_max: u32,
    solve_times: Vec<f64>,
}

impl MetricsAccumulator {
    /// `initial` is the true output at t = 0 (the step is `final_reference − initial`);
    /// `u_before` is the input taken as held before the first sample, for `Δu_0`.
    ///
    /// Position bands are `settling_band·|step|`, or `settling_band·1 m` when
    /// `|step| < ZERO_STEP` (so a hold-position mission still has a meaningful band).
    pub fn new(config: &MetricsConfig, initial: &Output, final_reference: &Output, u_before: Input) -> Self {
        let mut step = [0.0; 3];
        let mut half_width = [0.0; 3];
        for i in 0..3 {
            step[i] = final_reference[i] - initial[i];
            half_width[i] = config.settling_band * if step[i].abs() < ZERO_STEP { 1.0 } else { step[i].abs() };
        }
        Self {
            config: *config,
            target: *final_reference,
            step,
            half_width,
            settle: [Settle::new(); 5],
            overshoot: [0.0; 3],
            swing: [0.0; 2],
            violation_max: 0.0,
            violation_integral: 0.0,
            previous: None,
            cost: 0.0,
            u_prev: u_before,
            thrust: None,
            torque_max: [0.0; 3],
            status_counts: BTreeMap::new(),
            failures: 0,
            iterations_sum: 0,
            iterations_max: 0,
            solve_times: Vec::new(),
        }
    }

    /// The output bounds the violation metrics judge the next points against (a bound
    /// schedule sets them as it goes).
    pub fn set_output_bounds(&mut self, bounds: [Option<(f64, f64)>; NY]) {
        self.config.output_bounds = bounds;
    }

    /// One point of the plant trajectory: true output `y` at time `t` (times increasing),
    /// judged against the current output bounds ([`set_output_bounds`](Self::set_output_bounds)).
    pub fn push_point(&mut self, t: f64, y: &Output) {
        for i in 0..3 {
            let dev = y[i] - self.target[i];
            self.settle[i].push(t, dev.abs() > self.half_width[i]);
            let past = if self.step[i].abs() < ZERO_STEP { dev.abs() } else { dev * self.step[i].signum() };
            self.overshoot[i] = self.overshoot[i].max(past);
        }
        for (k, idx) in [6, 7].into_iter().enumerate() {
            self.settle[3 + k].push(t, y[idx].abs() > self.config.swing_threshold);
            self.swing[k] = self.swing[k].max(y[idx].abs());
        }
        let mut sum = 0.0;
        for (i, b) in self.config.output_bounds.iter().enumerate() {
            if let Some((lo, hi)) = b {
                let excess = (lo - y[i]).max(y[i] - hi).max(0.0);
                sum += excess;
                self.violation_max = self.violation_max.max(excess);
            }
        }
        if let Some((t0, s0)) = self.previous {
            self.violation_integral += 0.5 * (s0 + sum) * (t - t0);
        }
        self.previous = Some((t, sum));
    }

    /// One controller sample: true output `y` and reference `r` at the sample, the input `u`
    /// the policy chose, and its report.
    pub fn push_sample(&mut self, y: &Output, r: &Output, u: &Input, info: &StepInfo) {
        let e = y - r;
        let du = u - self.u_prev;
        self.cost += (0..NY).map(|i| self.config.q[i] * e[i] * e[i]).sum::<f64>()
            + (0..NU).map(|i| self.config.r[i] * du[i] * du[i]).sum::<f64>();
        self.u_prev = *u;
        self.thrust = Some(match self.thrust {
            None => (u[0], u[0]),
            Some((lo, hi)) => (lo.min(u[0]), hi.max(u[0])),
        });
        for i in 0..3 {
            self.torque_max[i] = self.torque_max[i].max(u[i + 1].abs());
        }
        *self.status_counts.entry(info.status).or_insert(0) += 1;
        self.failures += usize::from(info.failed);
        self.iterations_sum += u64::from(info.iterations);
        self.iterations_max = self.iterations_max.max(info.iterations);
        self.solve_times.push(info.solve_time_us);
    }

    /// The metrics; `completed` is false for a mission cut short, whose settling times are `None`.
    pub fn finish(mut self, completed: bool) -> Metrics {
        let settled = |s: &Settle| if completed { s.finish() } else { None };
        let n = self.solve_times.len();
        self.solve_times.sort_by(f64::total_cmp);
        let rank = |p: f64| -> f64 {
            if n == 0 {
                return 0.0;
            }
            let idx = ((p * n as f64).ceil() as usize).clamp(1, n) - 1;
            self.solve_times[idx]
        };
        let (thrust_min, thrust_max) = self.thrust.unwrap_or((0.0, 0.0));
        Metrics {
            cost: self.cost,
            max_swing: Swing { alpha: self.swing[0], beta: self.swing[1] },
            settling_time: Settling {
                x: settled(&self.settle[0]),
                y: settled(&self.settle[1]),
                z: settled(&self.settle[2]),
                alpha: settled(&self.settle[3]),
                beta: settled(&self.settle[4]),
            },
            overshoot: Xyz { x: self.overshoot[0], y: self.overshoot[1], z: self.overshoot[2] },
            constraint_violation: Violation { max: self.violation_max, integral: self.violation_integral },
            peaks: Peaks { thrust_max, thrust_min, torque_max: self.torque_max },
            solver: SolverStats {
                samples: n,
                status_counts: self.status_counts.iter().map(|(k, v)| (k.to_string(), *v)).collect(),
                failures: self.failures,
                iterations_mean: if n == 0 { 0.0 } else { self.iterations_sum as f64 / n as f64 },
                iterations_max: self.iterations_max,
                solve_time_p50_us: rank(0.5),
                solve_time_p99_us: rank(0.99),
                solve_time_max_us: self.solve_times.last().copied().unwrap_or(0.0),
                solve_time_mean_us: if n == 0 { 0.0 } else { self.solve_times.iter().sum::<f64>() / n as f64 },
            },
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn info(status: &'static str, us: f64, it: u32, failed: bool) -> StepInfo {
        StepInfo { status, solve_time_us: us, iterations: it, failed, model: 0, torque_gain: [1.0; 3], learnt_noise: [0.0; 3] }
    }

    /// x: ramp 0 → 1.2 on [0,1], back to 1.0 on [1,2], then at 1.0 except one dip to 0.97 at
    /// t = 5; α: 0.05 until t < 3, then 0.005. Grid 10 ms.
    fn synthetic() -> (Vec<f64>, Vec<Output>) {
        let mut t = Vec::new();
        let mut ys = Vec::new();
        for n in 0..=1000 {
            let ti = n as f64 * 0.01;
            let mut y = Output::zeros();
            y[0] = if n <= 100 {
                1.2 * ti
            } else if n <= 200 {
                1.2 - 0.2 * (ti - 1.0)
            } else if n == 500 {
                0.97
            } else {
                1.0
            };
            y[6] = if n < 300 { 0.05 } else { 0.005 };
            y[7] = if n == 123 { -0.2 } else { 0.0 };
            t.push(ti);
            ys.push(y);
        }
        (t, ys)
    }

    #[test]
    fn known_settling_overshoot_and_violation() {
        let (t, ys) = synthetic();
        let mut target = Output::zeros();
        target[0] = 1.0;
        let mut cfg = MetricsConfig::default();
        cfg.output_bounds[0] = Some((0.0, 1.0));
        let mut acc = MetricsAccumulator::new(&cfg, &ys[0], &target, Input::zeros());
        for (ti, y) in t.iter().zip(&ys) {
            acc.push_point(*ti, y);
        }
        let m = acc.finish(true);
        assert_eq!(m.settling_time.x, Some(5.0));
        assert!((m.settling_time.alpha.unwrap() - 2.99).abs() < 1e-12);
        assert!((m.settling_time.beta.unwrap() - 1.23).abs() < 1e-12);
        assert_eq!(m.settling_time.y, Some(0.0), "never outside its absolute band");
        assert!((m.overshoot.x - 0.2).abs() < 1e-12, "{}", m.overshoot.x);
        assert_eq!(m.overshoot.y, 0.0);
        assert!((m.max_swing.alpha - 0.05).abs() < 1e-15);
        assert!((m.max_swing.beta - 0.2).abs() < 1e-15);
        assert!((m.constraint_violation.max - 0.2).abs() < 1e-12);
        // Exact area of the excess above 1: ½·(1 − 1/1.2)·0.2 + ½·1·0.2.
        let exact = 0.5 * (1.0 - 1.0 / 1.2) * 0.2 + 0.1;
        assert!((m.constraint_violation.integral - exact).abs() < 2e-4, "{}", m.constraint_violation.integral);
        // A cut-short mission does not claim settling.
        let mut acc = MetricsAccumulator::new(&cfg, &ys[0], &target, Input::zeros());
        acc.push_point(0.0, &ys[0]);
        assert_eq!(acc.finish(false).settling_time, Settling::default());
    }

    #[test]
    fn settling_helper_on_plain_arrays() {
        let t = [0.0, 1.0, 2.0, 3.0, 4.0];
        assert_eq!(settling_time(&t, &[0.0, 0.5, 0.99, 1.0, 1.0], 1.0, 0.02), Some(1.0));
        assert_eq!(settling_time(&t, &[1.0, 1.0, 1.0, 1.0, 1.0], 1.0, 0.02), Some(0.0));
        assert_eq!(settling_time(&t, &[0.0, 1.0, 1.0, 1.0, 0.5], 1.0, 0.02), None);
        assert_eq!(settling_time(&[], &[], 1.0, 0.02), None);
    }

    #[test]
    fn overshoot_follows_the_step_direction() {
        let cfg = MetricsConfig::default();
        let mut target = Output::zeros();
        target[2] = -2.0;
        let mut acc = MetricsAccumulator::new(&cfg, &Output::zeros(), &target, Input::zeros());
        for (n, z) in [0.0, -1.0, -2.3, -1.9, 0.5].into_iter().enumerate() {
            let mut y = Output::zeros();
            y[2] = z;
            acc.push_point(n as f64, &y);
        }
        let m = acc.finish(true);
        assert!((m.overshoot.z - 0.3).abs() < 1e-12, "past −2 going down; the rebound above does not count");
        assert_eq!(m.settling_time.z, None, "outside at the end");
    }

    #[test]
    fn cost_peaks_and_solver_stats() {
        let mut cfg = MetricsConfig::default();
        cfg.q[0] = 2.0;
        cfg.r = [0.5, 1.0, 1.0, 1.0];
        let hover = Input::new(4.0, 0.0, 0.0, 0.0);
        let mut acc = MetricsAccumulator::new(&cfg, &Output::zeros(), &Output::zeros(), hover);
        let mut y = Output::zeros();
        y[0] = 1.0;
        y[6] = 0.5;
        let r = Output::zeros();
        acc.push_sample(&y, &r, &Input::new(6.0, 0.1, -0.3, 0.0), &info("optimal", 10.0, 5, false));
        acc.push_sample(&Output::zeros(), &r, &Input::new(3.0, 0.1, 0.0, 0.2), &info("fallback", 30.0, 9, true));
        acc.push_sample(&Output::zeros(), &r, &Input::new(3.0, 0.1, 0.0, 0.2), &info("optimal", 20.0, 1, false));
        let m = acc.finish(true);
        // k=0: 2·1 + 0.25 + 0.5·4 + 0.01 + 0.09; k=1: 0.5·9 + 0.09 + 0.04; k=2: 0.
        let expected = 2.0 + 0.25 + 2.0 + 0.01 + 0.09 + 4.5 + 0.09 + 0.04;
        assert!((m.cost - expected).abs() < 1e-12, "{} vs {expected}", m.cost);
        assert_eq!(m.peaks, Peaks { thrust_max: 6.0, thrust_min: 3.0, torque_max: [0.1, 0.3, 0.2] });
        let s = &m.solver;
        assert_eq!(s.samples, 3);
        assert_eq!(s.status_counts.get("optimal"), Some(&2));
        assert_eq!(s.status_counts.get("fallback"), Some(&1));
        assert_eq!(s.failures, 1);
        assert!((s.iterations_mean - 5.0).abs() < 1e-12);
        assert_eq!(s.iterations_max, 9);
        assert_eq!((s.solve_time_p50_us, s.solve_time_p99_us, s.solve_time_max_us), (20.0, 30.0, 30.0));
        assert!((s.solve_time_mean_us - 20.0).abs() < 1e-12);
    }
}
