//! Assembly of the condensed QP (paper eq. 30–32): constraint rows, slacks, and per-step data.

use nalgebra::{DMatrix, DVector};

use crate::model::{BoundValues, INPUT_NAMES, NU, NX, NY, OUTPUT_NAMES, STATE_NAMES};

use super::prediction::Prediction;
use super::settings::{Bounds, Settings, SWING_CHANNELS};

/// The kind of predicted quantity a constraint row bounds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Quantity {
    /// A predicted output.
    Output,
    /// A predicted state.
    State,
    /// An absolute input over the control horizon.
    Input,
    /// An input move over the control horizon.
    Rate,
    /// A swing angle predicted by the second model of [`super::settings::Scenario`].
    Scenario,
}


impl Quantity {
    fn name(self) -> &'static str {
        match self {
            Self::Output => "outputs",
            Self::State => "states",
            Self::Input => "inputs",
            Self::Rate => "rates",
            Self::Scenario => "scenario",
        }
    }

    fn channel_name(self, c: usize) -> &'static str {
        match self {
            Self::Output | Self::Scenario => OUTPUT_NAMES[c],
            Self::State => STATE_NAMES[c],
            Self::Input | Self::Rate => INPUT_NAMES[c],
        }
    }
}

/// One inequality row: `sign · (value − bound) ≤ slack`, with `value = free + g · ΔU`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Row {
    /// Which quantity.
    pub quantity: Quantity,
    /// Channel index within the quantity.
    pub channel: usize,
    /// Horizon step: 1..=ny for outputs, states and scenario rows, 0..nu for inputs and rates.
    pub step: usize,
    /// Upper (`true`) or lower bound.
    pub upper: bool,
    /// The bound, after tightening.
    pub bound: f64,
    /// The tightening factor `1 − tightening[c]` applied to it (1 where none), applied to a
    /// scheduled bound too.
    pub keep: f64,
    /// Index of the slack variable that softens this row, if soft.
    pub slack: Option<usize>,
}

impl Row {
    /// A readable name, e.g. `outputs.alpha.upper@3`.
    pub fn name(&self) -> String {
        format!(
            "{}.{}.{}@{}",
            self.quantity.name(),
            self.quantity.channel_name(self.channel),
            if self.upper { "upper" } else { "lower" },
            self.step
        )
    }
}

/// The fixed structure of the QP: variables `[ΔU; ε]`, rows `G z ≤ b`, Hessian P.
#[derive(Debug, Clone)]
pub struct Layout {
    /// Number of move variables (4 nu).
    pub n_du: usize,
    /// Slack names (`outputs.alpha`), one per softened channel.
    pub slacks: Vec<String>,
    /// Constraint rows, in G's order; the slack sign rows `−ε ≤ 0` follow them in G.
    pub rows: Vec<Row>,
    /// `rows[i].name()`, formatted once: diagnostics name the active rows on every step.
    pub names: Vec<String>,
    /// Inequality matrix over `[ΔU; ε]` (rows + slacks rows).
    pub g: DMatrix<f64>,
    /// Hessian over `[ΔU; ε]`.
    pub p: DMatrix<f64>,
    /// Linear weight of each slack (the penalty, times the output's priority scale).
    pub rho: Vec<f64>,
    /// The output channel each slack softens, for the output slacks (`None` for the others).
    pub slack_output: Vec<Option<usize>>,
}

/// Per-step data that the rows' right-hand sides depend on.
pub struct StepData<'a> {
    /// Free output response over the horizon (8 ny), disturbance estimate included.
    pub free_y: &'a DVector<f64>,
    /// Free state response (16 ny), when state constraints exist.
    pub free_x: Option<&'a DVector<f64>>,
    /// Free output response of the scenario model (8 ny), when the design has one.
    pub free_y_scenario: Option<&'a DVector<f64>>,
    /// Previous absolute input.
    pub u_prev: &'a [f64; NU],
    /// Bounds that replace the settings' over the horizon, if any.
    pub bounds: Option<&'a BoundsPreview<'a>>,
    /// Per output, how much further out (m) than its bounds this step holds the soft ones: the
    /// noise band of a position ([`noise_terms`]), 0 elsewhere.
    pub band: [f64; NY],
}

/// Bounds that change over the horizon, replacing the settings' where given: the controller
/// sees a bound schedule the way it sees a reference preview. Each list is indexed by horizon
/// step (outputs and states at k+1, k+2, …; inputs at k, k+1, … over the control horizon);
/// a list shorter than the horizon holds its last entry, an empty one keeps the settings'.
/// Only bounds the settings have can be moved (the QP has rows for those alone), and a moved
/// bound keeps the settings' softness and tightening. Rates are not scheduled.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct BoundsPreview<'a> {
    /// Output bounds from k+1.
    pub outputs: &'a [BoundValues<NY>],
    /// State bounds from k+1.
    pub states: &'a [BoundValues<NX>],
    /// Absolute input bounds from k.
    pub inputs: &'a [BoundValues<NU>],
}

impl BoundsPreview<'_> {
    /// The scheduled bound of a row, before tightening, if the preview moves it.
    fn of(&self, row: &Row) -> Option<f64> {
        fn pick<const N: usize>(list: &[BoundValues<N>], i: usize, row: &Row) -> Option<f64> {
            list.get(i.min(list.len().checked_sub(1)?))?.side(row.channel, row.upper)
        }
        match row.quantity {
            Quantity::Output | Quantity::Scenario => pick(self.outputs, row.step - 1, row),
            Quantity::State => pick(self.states, row.step - 1, row),
            Quantity::Input => pick(self.inputs, row.step, row),
            Quantity::Rate => None,
        }
    }
}

/// Adds the rows of one kind of bound; each softened channel gets one slack, whose linear
/// and quadratic weights are the penalty's times the factors `scale[c]` (both 1 when `None`).
fn add_rows<const N: usize>(
    rows: &mut Vec<Row>,
    slacks: &mut Vec<(String, (f64, f64))>,
    q: Quantity,
    bounds: &Bounds<N>,
    tightening: Option<&[f64; NY]>,
    scale: Option<&[(f64, f64); NY]>,
    steps: std::ops::Range<usize>,
) {
    for c in 0..N {
        let shrink = tightening.map_or(0.0, |t| t[c]);
        let lo = bounds.lower[c];
        let hi = bounds.upper[c];
        if !lo.is_finite() && !hi.is_finite() {
            continue;
        }
        let slack = bounds.soft.then(|| {
            slacks.push((
                format!("{}.{}", q.name(), q.channel_name(c)),
                scale.map_or((1.0, 1.0), |s| s[c]),
            ));
            slacks.len() - 1
        });
        // Tightening moves a bound towards zero by a fraction of its size, which for the
        // symmetric swing bounds is the usual back-off margin.
        let keep = 1.0 - shrink;
        let (lo, hi) = (lo * keep, hi * keep);
        for step in steps.clone() {
            for (upper, bound) in [(false, lo), (true, hi)] {
                if bound.is_finite() {
                    rows.push(Row { quantity: q, channel: c, step, upper, bound, keep, slack });
                }
            }
        }
    }
}

/// Factor on the L1 weight of a position bound under [`NOISE_PRICE_SIGMA`] of sensor noise,
/// stated or learnt ([`noise_terms`]).
pub const NOISY_POSITION_LINEAR: f64 = 1e-3;
/// The position noise σ (m) at which a position bound's L1 price has fallen to
/// [`NOISY_POSITION_LINEAR`] of its own ([`noise_terms`]): the noise of the grid.
pub const NOISE_PRICE_SIGMA: f64 = 5e-3;
/// Speeds (m/s) of a coordinate's estimate between which its position bounds' noise band and
/// price come in ([`noise_terms`]): whole below the first, none above the second. The
/// band keeps noisy predictions near a reference on the bound from biasing the position; in an
/// approach the box brakes at its full price, as in calm air.
pub const NOISE_BAND_SPEED: [f64; 2] = [0.3, 0.6];

/// How many standard deviations of the position sensor noise, stated or learnt, past a soft
/// position bound its rows hold it ([`noise_terms`]; a hard bound is held where it is set).
pub const NOISY_POSITION_BAND: f64 = 6.0;

/// The (linear, quadratic) factors of each output's slack on the penalty's weights.
///
/// `penalty.scale` sets the priority. A position bound on a noisy channel is priced and
/// placed differently per step ([`noise_terms`]). Swing bounds keep their exact L1
/// weight whatever the noise (docs/robustness.md, "Soft constraints, their priority, and
/// noise").
fn output_slack_factors(s: &Settings) -> [(f64, f64); NY] {
    std::array::from_fn(|c| {
        let scale = s.penalty.scale[c];
        if !s.offset_free() {
            // The priorities need an offset-free estimator: without a disturbance model a
            // steady force is held only by the bounds, so every output keeps the full price.
            (1.0, 1.0)
        } else {
            // The priority is the L1 price; the quadratic term only keeps the QP strictly
            // convex in the slacks, and a full one stops a cheap bound from being crossed freely.
            (scale, 1.0)
        }
    })
}

/// The noise terms of this step's position bounds, from each coordinate's sensor noise σ
/// (m: the stated one or the one `learnt` from the residuals, whichever is larger) and its
/// estimated speed `speed` (m/s): per output the band to add to the rows' right-hand sides,
/// and per position coordinate the factor on its slack's L1 weight ([`Layout::linear_term`]).
///
/// An L1 price is a kink at the bound, and with the paper's reference sitting on the bound
/// every noisy prediction past it is answered with a push back, a one-sided reaction that
/// averages to a bias of a few noise σ (2–3 cm at 5 mm). The box cannot be held more
/// tightly than the position is known, so a hovering coordinate's rows hold it
/// [`NOISY_POSITION_BAND`] σ further out, where the noisy predictions near the reference
/// seldom reach, and its L1 price falls smoothly to [`NOISY_POSITION_LINEAR`] of its own as
/// σ reaches [`NOISE_PRICE_SIGMA`] (`1 / (1 + (σ / NOISE_PRICE_SIGMA)² (1 / factor − 1))`);
/// past the band it keeps its full quadratic price. A coordinate on the move has neither:
/// both fade out between the speeds of [`NOISE_BAND_SPEED`], so an approach is braked by
/// the box as in calm air. Only with the priorities in force and on soft bounds: a hard
/// box stays where it is set.
pub(crate) fn noise_terms(s: &Settings, learnt: &[f64; 3], speed: &[f64; 3]) -> ([f64; NY], [f64; 3]) {
    let mut band = [0.0; NY];
    let mut price = [1.0; 3];
    if !s.offset_free() || !s.constraints.outputs.soft {
        return (band, price);
    }
    for c in 0..3 {
        let sigma = s.kalman.noise_std[c].max(learnt[c]);
        if sigma == 0.0 {
            continue;
        }
        let [slow, fast] = NOISE_BAND_SPEED;
        let hover = ((fast - speed[c].abs()) / (fast - slow)).clamp(0.0, 1.0);
        let reduced = 1.0 / (1.0 + (sigma / NOISE_PRICE_SIGMA).powi(2) * (1.0 / NOISY_POSITION_LINEAR - 1.0));
        band[c] = hover * NOISY_POSITION_BAND * sigma;
        price[c] = 1.0 - hover * (1.0 - reduced);
    }
    (band, price)
}

impl Layout {
    /// Lays out every finite bound of the settings as QP rows over the horizon. With a
    /// scenario prediction, every swing-bound row is repeated on the scenario's prediction,
    /// sharing the nominal row's bound and slack: the swing is held on both models at one
    /// price.
    pub fn new(s: &Settings, pred: &Prediction, scenario: Option<&Prediction>) -> Self {
        let (ny, nu) = (pred.ny, pred.nu);
        let c = &s.constraints;
        let mut rows = Vec::new();
        let mut slacks = Vec::new();
        let factors = output_slack_factors(s);
        let scale = Some(&factors);
        add_rows(
            &mut rows,
            &mut slacks,
            Quantity::Output,
            &c.outputs,
            Some(&s.tightening),
            scale,
            1..ny + 1,
        );
        if scenario.is_some() {
            let swing: Vec<Row> = rows
                .iter()
                .filter(|r| SWING_CHANNELS.contains(&r.channel))
                .map(|r| Row { quantity: Quantity::Scenario, ..*r })
                .collect();
            rows.extend(swing);
        }
        add_rows(
            &mut rows,
            &mut slacks,
            Quantity::State,
            &c.states,
            None,
            None,
            1..ny + 1,
        );
        add_rows(
            &mut rows,
            &mut slacks,
            Quantity::Input,
            &c.inputs,
            None,
            None,
            0..nu,
        );
        add_rows(
            &mut rows,
            &mut slacks,
            Quantity::Rate,
            &c.rates,
            None,
            None,
            0..nu,
        );
        let (slacks, scales): (Vec<String>, Vec<(f64, f64)>) = slacks.into_iter().unzip();
        let n_du = NU * nu;
        let ns = slacks.len();
        let n = n_du + ns;
        let m = rows.len() + ns;
        let mut g = DMatrix::zeros(m, n);
        for (r, row) in rows.iter().enumerate() {
            let sign = if row.upper { 1.0 } else { -1.0 };
            match row.quantity {
                Quantity::Output => {
                    let src = (row.step - 1) * NY + row.channel;
                    for j in 0..n_du {
                        g[(r, j)] = sign * pred.y.forced[(src, j)];
                    }
                }
                Quantity::State => {
                    let x = pred.x.as_ref().expect("state predictions are built when state bounds exist");
                    let src = (row.step - 1) * NX + row.channel;
                    for j in 0..n_du {
                        g[(r, j)] = sign * x.forced[(src, j)];
                    }
                }
                Quantity::Scenario => {
                    let sp = scenario.expect("scenario rows exist only with a scenario prediction");
                    let src = (row.step - 1) * NY + row.channel;
                    for j in 0..n_du {
                        g[(r, j)] = sign * sp.y.forced[(src, j)];
                    }
                }
                Quantity::Input => {
                    for j in 0..=row.step {
                        g[(r, j * NU + row.channel)] = sign;
                    }
                }
                Quantity::Rate => g[(r, row.step * NU + row.channel)] = sign,
            }
            if let Some(k) = row.slack {
                g[(r, n_du + k)] = -1.0;
            }
        }
        for k in 0..ns {
            g[(rows.len() + k, n_du + k)] = -1.0;
        }
        let mut p = DMatrix::zeros(n, n);
        p.view_mut((0, 0), (n_du, n_du)).copy_from(&pred.h);
        for k in 0..ns {
            p[(n_du + k, n_du + k)] = s.penalty.quadratic * scales[k].1;
        }
        let names = rows.iter().map(Row::name).collect();
        let rho = scales.iter().map(|f| s.penalty.linear * f.0).collect();
        let mut slack_output = vec![None; ns];
        for row in rows.iter().filter(|r| r.quantity == Quantity::Output) {
            if let Some(k) = row.slack {
                slack_output[k] = Some(row.channel);
            }
        }
        Self {
            n_du,
            slacks,
            rows,
            names,
            g,
            p,
            rho,
            slack_output,
        }
    }

    /// Number of variables.
    pub fn n(&self) -> usize {
        self.n_du + self.slacks.len()
    }

    /// Number of inequality rows (constraint rows and slack sign rows).
    pub fn m(&self) -> usize {
        self.g.nrows()
    }

    /// The value of a row's quantity with no move (its free response).
    fn free_value(&self, row: &Row, d: &StepData<'_>) -> f64 {
        match row.quantity {
            Quantity::Output => d.free_y[(row.step - 1) * NY + row.channel],
            Quantity::State => d.free_x.map_or(0.0, |x| x[(row.step - 1) * NX + row.channel]),
            Quantity::Scenario => d.free_y_scenario.map_or(0.0, |y| y[(row.step - 1) * NY + row.channel]),
            Quantity::Input => d.u_prev[row.channel],
            Quantity::Rate => 0.0,
        }
    }

    /// Right-hand sides `b` for this step (length m).
    pub fn rhs(&self, d: &StepData<'_>, b: &mut [f64]) {
        for (r, row) in self.rows.iter().enumerate() {
            let free = self.free_value(row, d);
            let bound = d.bounds.and_then(|s| s.of(row)).map_or(row.bound, |v| v * row.keep);
            b[r] = if row.upper { bound - free } else { free - bound };
            if row.quantity == Quantity::Output && row.slack.is_some() {
                b[r] += d.band[row.channel];
            }
        }
        for v in &mut b[self.rows.len()..] {
            *v = 0.0;
        }
    }

    /// Linear term `q = [−ΦᵀQ̄ (R̂ − Ŷfree); ρ · price]` for this step (`price`: a factor on the
    /// slack of each position coordinate's bounds, [`noise_terms`]; 1 on the others).
    pub fn linear_term(&self, pred: &Prediction, error: &DVector<f64>, price: &[f64; 3], q: &mut [f64]) {
        let g = &pred.phit_q * error;
        for j in 0..self.n_du {
            q[j] = -g[j];
        }
        for ((q, rho), channel) in q[self.n_du..].iter_mut().zip(&self.rho).zip(&self.slack_output) {
            *q = rho * channel.and_then(|c| price.get(c)).copied().unwrap_or(1.0);
        }
    }

    /// Largest violation of the rows by moves `du` with zero slacks (≤ 0 when all hold).
    ///
    /// Column by column, since `g` is stored by columns: each row still sums `−b + Σⱼ g[r, j]
    /// du[j]` in the order of `j`, so the result is that of a row-by-row sum, bit for bit.
    pub fn max_violation(&self, du: &[f64], b: &[f64]) -> f64 {
        let (rows, stride) = (self.rows.len(), self.g.nrows());
        let mut v: Vec<f64> = b[..rows].iter().map(|x| -x).collect();
        for (j, x) in du.iter().enumerate() {
            let column = &self.g.as_slice()[j * stride..j * stride + rows];
            for (vr, g) in v.iter_mut().zip(column) {
                *vr += g * x;
            }
        }
        v.into_iter().fold(f64::NEG_INFINITY, f64::max)
    }
}
