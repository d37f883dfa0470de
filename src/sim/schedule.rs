//! Bound schedules: output, state and input bounds as piecewise-constant or piecewise-linear functions of time.

use crate::model::{BoundValues, Channels, FieldPath, NU, NX, NY};

use super::SimError;

/// How a schedule's values run between its knots.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Interpolation {
    /// Each knot's bounds hold until the next knot (piecewise constant).
    #[default]
    Hold,
    /// Bounds run linearly from one knot to the next where both give that side; a side only
    /// the earlier knot gives holds until the next.
    Linear,
}

crate::model::names!(Interpolation { Hold => "hold", Linear => "linear" });

/// One knot: from time `t` (s) these bounds apply (`None` sides: the controller's own).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Knot<const N: usize> {
    /// Time (s) from the mission's start.
    pub t: f64,
    /// The bounds from then on.
    pub limits: BoundValues<N>,
}

/// A mission's bound schedule: knots in increasing time per kind. Before a kind's first knot
/// (and for a kind with none) the controller's configured bounds apply; after its last knot,
/// the last knot's bounds hold. The controller sees the schedule over its horizon, as it sees
/// the reference preview, and the mission's violation metrics judge the outputs against it.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct BoundSchedule {
    /// Between knots.
    pub interpolation: Interpolation,
    /// Output bounds `[x y z ψ θ φ α β]`.
    pub outputs: Vec<Knot<NY>>,
    /// State bounds (docs/model.md §1 order).
    pub states: Vec<Knot<NX>>,
    /// Absolute input bounds `[u1 τψ τθ τφ]`.
    pub inputs: Vec<Knot<NU>>,
}

fn at<const N: usize>(knots: &[Knot<N>], how: Interpolation, t: f64) -> BoundValues<N> {
    // The last knot at or before t (knots are sorted; validated).
    let i = knots.partition_point(|k| k.t <= t);
    if i == 0 {
        return BoundValues::default();
    }
    let a = &knots[i - 1];
    let Some(b) = knots.get(i).filter(|_| how == Interpolation::Linear) else {
        return a.limits;
    };
    let w = (t - a.t) / (b.t - a.t);
    let mix = |x: [Option<f64>; N], y: [Option<f64>; N]| {
        std::array::from_fn(|c| match (x[c], y[c]) {
            (Some(p), Some(q)) => Some(p + (q - p) * w),
            (p, _) => p,
        })
    };
    BoundValues { lower: mix(a.limits.lower, b.limits.lower), upper: mix(a.limits.upper, b.limits.upper) }
}

fn validate_kind<const N: usize>(knots: &[Knot<N>], kind: &'static str, of: Channels) -> Result<(), SimError> {
    let field = |i: usize| FieldPath::new("bounds_schedule").key(kind).index(i);
    for (i, k) in knots.iter().enumerate() {
        if !k.t.is_finite() || k.t < 0.0 {
            return Err(SimError::field(field(i).key("t"), "a finite time >= 0 s", k.t));
        }
        if i > 0 && k.t <= knots[i - 1].t {
            return Err(SimError::field(
                field(i).key("t"),
                format!("a time after the previous knot's {} s (knots in increasing time)", knots[i - 1].t),
                k.t,
            ));
        }
        for c in 0..N {
            for (side, v) in [("lower", k.limits.lower[c]), ("upper", k.limits.upper[c])] {
                if let Some(v) = v.filter(|v| !v.is_finite()) {
                    return Err(SimError::field(field(i).key(side).channel(of, c), "a finite number, or null", v));
                }
            }
            if let (Some(lo), Some(hi)) = (k.limits.lower[c], k.limits.upper[c]) {
                if lo > hi {
                    return Err(SimError::field(
                        field(i).key("upper").channel(of, c),
                        "lower bound <= upper bound",
                        format!("lower {lo} > upper {hi}"),
                    ));
                }
            }
        }
    }
    Ok(())
}

impl BoundSchedule {
    /// Whether the schedule has no knot.
    pub fn is_empty(&self) -> bool {
        self.outputs.is_empty() && self.states.is_empty() && self.inputs.is_empty()
    }

    /// The output bounds at time `t`.
    pub fn outputs_at(&self, t: f64) -> BoundValues<NY> {
        at(&self.outputs, self.interpolation, t)
    }

    /// The state bounds at time `t`.
    pub fn states_at(&self, t: f64) -> BoundValues<NX> {
        at(&self.states, self.interpolation, t)
    }

    /// The input bounds at time `t`.
    pub fn inputs_at(&self, t: f64) -> BoundValues<NU> {
        at(&self.inputs, self.interpolation, t)
    }

    /// The output bounds the metrics judge against at time `t`: `base` (the mission's
    /// `metrics.output_bounds`) with the schedule's sides put in where it gives them.
    pub fn judged(&self, t: f64, base: &[Option<(f64, f64)>; NY]) -> [Option<(f64, f64)>; NY] {
        let now = self.outputs_at(t);
        std::array::from_fn(|c| {
            let (lo, hi) = base[c].unwrap_or((f64::NEG_INFINITY, f64::INFINITY));
            let (lo, hi) = (now.lower[c].unwrap_or(lo), now.upper[c].unwrap_or(hi));
            (lo.is_finite() || hi.is_finite()).then_some((lo, hi))
        })
    }

    /// Checks times (finite, ≥ 0, increasing per kind) and values (finite; lower ≤ upper where
    /// a knot gives both); errors name `bounds_schedule.outputs[2].upper.alpha`. Whether the
    /// controller has the bounds a knot moves is the controller's to check.
    pub fn validate(&self) -> Result<(), SimError> {
        validate_kind(&self.outputs, "outputs", Channels::Outputs)?;
        validate_kind(&self.states, "states", Channels::States)?;
        validate_kind(&self.inputs, "inputs", Channels::Inputs)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn alpha_knot(t: f64, hi: f64) -> Knot<NY> {
        let mut limits = BoundValues::default();
        limits.upper[6] = Some(hi);
        Knot { t, limits }
    }

    #[test]
    fn held_and_linear_schedules_between_before_and_after_their_knots() {
        let mut s = BoundSchedule { outputs: vec![alpha_knot(1.0, 0.1), alpha_knot(3.0, 0.05)], ..Default::default() };
        assert_eq!(s.outputs_at(0.5).upper[6], None, "before the first knot: the controller's");
        assert_eq!(s.outputs_at(1.0).upper[6], Some(0.1));
        assert_eq!(s.outputs_at(2.0).upper[6], Some(0.1));
        assert_eq!(s.outputs_at(3.0).upper[6], Some(0.05));
        assert_eq!(s.outputs_at(99.0).upper[6], Some(0.05), "after the last: held");
        s.interpolation = Interpolation::Linear;
        assert!((s.outputs_at(2.0).upper[6].unwrap() - 0.075).abs() < 1e-15);
        assert!((s.outputs_at(2.5).upper[6].unwrap() - 0.0625).abs() < 1e-15);
        assert_eq!(s.outputs_at(2.0).lower[6], None);
        // A side the later knot leaves out holds.
        s.outputs[1].limits.upper[6] = None;
        assert_eq!(s.outputs_at(2.9).upper[6], Some(0.1));
    }

    #[test]
    fn bad_schedules_are_named_by_field() {
        let field = |s: BoundSchedule| match s.validate().unwrap_err() {
            SimError::InvalidField { field, .. } => field.to_string(),
            other => panic!("{other}"),
        };
        let s = BoundSchedule { outputs: vec![alpha_knot(1.0, 0.1), alpha_knot(1.0, 0.05)], ..Default::default() };
        assert_eq!(field(s), "bounds_schedule.outputs[1].t");
        let s = BoundSchedule { outputs: vec![alpha_knot(-1.0, 0.1)], ..Default::default() };
        assert_eq!(field(s), "bounds_schedule.outputs[0].t");
        let s = BoundSchedule { outputs: vec![alpha_knot(0.0, f64::NAN)], ..Default::default() };
        assert_eq!(field(s), "bounds_schedule.outputs[0].upper.alpha");
        let mut k = Knot { t: 0.0, limits: BoundValues::<NU>::default() };
        (k.limits.lower[0], k.limits.upper[0]) = (Some(5.0), Some(4.0));
        let s = BoundSchedule { inputs: vec![k], ..Default::default() };
        assert_eq!(field(s), "bounds_schedule.inputs[0].upper.u1");
        assert!(BoundSchedule::default().validate().is_ok());
    }
}
