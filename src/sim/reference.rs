//! Output references over time: constant setpoints, piecewise-constant waypoints, sampled signals.

use crate::model::{Channels, FieldPath, Output, NY};

use super::SimError;

/// What the outputs `[x y z ψ θ φ α β]` should follow, as a function of mission time.
#[derive(Debug, Clone, PartialEq)]
pub enum Reference {
    /// One constant reference for the whole mission.
    Setpoint(Output),
    /// Piecewise constant: at time `t` the latest waypoint whose time is ≤ `t` holds; before
    /// the first waypoint, the first one. Equal times are allowed (the later entry wins), which
    /// is how a jump at an instant is written.
    Waypoints(Vec<(f64, Output)>),
    /// Uniformly sampled signal, `samples[i]` at `t0 + i·dt`, linearly interpolated in between
    /// and held at its first/last value outside the sampled span.
    Sampled {
        /// Time of the first sample (s).
        t0: f64,
        /// Spacing of the samples (s), > 0.
        dt: f64,
        /// The samples, at least one.
        samples: Vec<Output>,
    },
}

impl Reference {
    /// The reference at time `t` (s).
    ///
    /// An empty (unvalidated) list yields zeros rather than panicking; [`Reference::validate`]
    /// rejects such references before any mission runs.
    pub fn at(&self, t: f64) -> Output {
        match self {
            Reference::Setpoint(r) => *r,
            Reference::Waypoints(w) => {
                if w.is_empty() {
                    return Output::zeros();
                }
                // Times are nondecreasing, so this is the count of waypoints already reached.
                let reached = w.partition_point(|(tw, _)| *tw <= t);
                w[reached.saturating_sub(1)].1
            }
            Reference::Sampled { t0, dt, samples } => {
                let (Some(first), Some(last)) = (samples.first(), samples.last()) else {
                    return Output::zeros();
                };
                let s = (t - t0) / dt;
                // NaN holds the first value rather than propagating.
                if s.is_nan() || s <= 0.0 {
                    return *first;
                }
                let i = s.floor();
                if i >= (samples.len() - 1) as f64 {
                    return *last;
                }
                let i = i as usize;
                let frac = s - i as f64;
                samples[i] + (samples[i + 1] - samples[i]) * frac
            }
        }
    }

    /// The value the reference ends at (held after the last waypoint or sample); the target
    /// of settling-time and overshoot metrics.
    pub fn final_value(&self) -> Output {
        match self {
            Reference::Setpoint(r) => *r,
            Reference::Waypoints(w) => w.last().map(|(_, r)| *r).unwrap_or_else(Output::zeros),
            Reference::Sampled { samples, .. } => {
                samples.last().copied().unwrap_or_else(Output::zeros)
            }
        }
    }

    /// Checks the reference: non-empty, every number finite, waypoint times nondecreasing,
    /// sample spacing > 0. The error names the offending field (e.g. `reference.waypoints[2].time`).
    pub fn validate(&self) -> Result<(), SimError> {
        match self {
            Reference::Setpoint(r) => check_output(FieldPath::new("reference.setpoint"), r),
            Reference::Waypoints(w) => {
                if w.is_empty() {
                    return Err(SimError::field(
                        "reference.waypoints",
                        "at least one waypoint",
                        "an empty list",
                    ));
                }
                let mut previous = f64::NEG_INFINITY;
                for (i, (t, r)) in w.iter().enumerate() {
                    let field = FieldPath::new("reference.waypoints").index(i).key("time");
                    if !t.is_finite() {
                        return Err(SimError::field(field.clone(), "a finite time (s)", t));
                    }
                    if *t < previous {
                        return Err(SimError::field(
                            field,
                            format!("a time ≥ {previous} (times must be nondecreasing)"),
                            t,
                        ));
                    }
                    previous = *t;
                    check_output(FieldPath::new("reference.waypoints").index(i).key("output"), r)?;
                }
                Ok(())
            }
            Reference::Sampled { t0, dt, samples } => {
                if !t0.is_finite() {
                    return Err(SimError::field("reference.t0", "a finite time (s)", t0));
                }
                if !(dt.is_finite() && *dt > 0.0) {
                    return Err(SimError::field("reference.dt", "a finite number > 0 (s)", dt));
                }
                if samples.is_empty() {
                    return Err(SimError::field(
                        "reference.samples",
                        "at least one sample",
                        "an empty list",
                    ));
                }
                for (i, r) in samples.iter().enumerate() {
                    check_output(FieldPath::new("reference.samples").index(i), r)?;
                }
                Ok(())
            }
        }
    }
}

/// Every entry of an output-sized vector must be finite; the error names the entry.
fn check_output(prefix: FieldPath, r: &Output) -> Result<(), SimError> {
    for i in 0..NY {
        if !r[i].is_finite() {
            return Err(SimError::field(
                prefix.clone().channel(Channels::Outputs, i),
                "a finite number",
                r[i],
            ));
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn out(x: f64) -> Output {
        Output::from_element(x)
    }

    #[test]
    fn setpoint_is_constant() {
        let r = Reference::Setpoint(out(1.5));
        assert_eq!(r.at(-3.0), out(1.5));
        assert_eq!(r.at(1e6), out(1.5));
        assert_eq!(r.final_value(), out(1.5));
    }

    #[test]
    fn waypoints_hold_the_latest_reached() {
        let r = Reference::Waypoints(vec![(1.0, out(10.0)), (2.0, out(20.0)), (2.0, out(25.0)), (4.0, out(40.0))]);
        assert_eq!(r.at(0.0), out(10.0), "before the first: the first");
        assert_eq!(r.at(1.0), out(10.0));
        assert_eq!(r.at(1.999), out(10.0));
        assert_eq!(r.at(2.0), out(25.0), "equal times: the later entry wins");
        assert_eq!(r.at(3.5), out(25.0));
        assert_eq!(r.at(4.0), out(40.0));
        assert_eq!(r.at(100.0), out(40.0));
        assert_eq!(r.final_value(), out(40.0));
    }

    #[test]
    fn samples_interpolate_linearly_and_hold_at_ends() {
        let r = Reference::Sampled { t0: 1.0, dt: 0.5, samples: vec![out(0.0), out(2.0), out(-1.0)] };
        assert_eq!(r.at(0.0), out(0.0));
        assert_eq!(r.at(1.0), out(0.0));
        assert!((r.at(1.25) - out(1.0)).norm() < 1e-12);
        assert!((r.at(1.5) - out(2.0)).norm() < 1e-12);
        assert!((r.at(1.875) - out(-0.25)).norm() < 1e-12);
        assert_eq!(r.at(2.0), out(-1.0));
        assert_eq!(r.at(1e9), out(-1.0));
        assert_eq!(r.at(f64::NAN), out(0.0));
        assert_eq!(r.final_value(), out(-1.0));
        let single = Reference::Sampled { t0: 0.0, dt: 1.0, samples: vec![out(3.0)] };
        assert_eq!(single.at(5.0), out(3.0));
    }

    fn field_of(e: SimError) -> String {
        match e {
            SimError::InvalidField { field, .. } => field.to_string(),
            other => panic!("unexpected {other:?}"),
        }
    }

    #[test]
    fn validation_names_the_field() {
        assert!(Reference::Setpoint(out(0.0)).validate().is_ok());
        let mut bad = out(0.0);
        bad[6] = f64::NAN;
        assert_eq!(field_of(Reference::Setpoint(bad).validate().unwrap_err()), "reference.setpoint.alpha");
        assert_eq!(field_of(Reference::Waypoints(vec![]).validate().unwrap_err()), "reference.waypoints");
        let w = Reference::Waypoints(vec![(0.0, out(0.0)), (2.0, out(0.0)), (1.0, out(0.0))]);
        let e = w.validate().unwrap_err();
        assert!(e.to_string().contains("nondecreasing") && e.to_string().contains("got 1"), "{e}");
        assert_eq!(field_of(e), "reference.waypoints[2].time");
        let w = Reference::Waypoints(vec![(f64::INFINITY, out(0.0))]);
        assert_eq!(field_of(w.validate().unwrap_err()), "reference.waypoints[0].time");
        let s = Reference::Sampled { t0: 0.0, dt: 0.0, samples: vec![out(0.0)] };
        assert_eq!(field_of(s.validate().unwrap_err()), "reference.dt");
        let s = Reference::Sampled { t0: f64::NAN, dt: 0.1, samples: vec![out(0.0)] };
        assert_eq!(field_of(s.validate().unwrap_err()), "reference.t0");
        let s = Reference::Sampled { t0: 0.0, dt: 0.1, samples: vec![] };
        assert_eq!(field_of(s.validate().unwrap_err()), "reference.samples");
        let s = Reference::Sampled { t0: 0.0, dt: 0.1, samples: vec![out(0.0), bad] };
        assert_eq!(field_of(s.validate().unwrap_err()), "reference.samples[1].alpha");
    }
}
