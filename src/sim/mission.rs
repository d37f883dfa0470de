//! What a mission is: plant, initial state, timing, reference, disturbances, metrics; validated once.

use crate::model::{Channels, FieldPath, ModelError, Output, Params, State, INPUT_NAMES, NU, OUTPUT_NAMES};

use super::disturbance::{Noise, Wind};
use super::metrics::MetricsConfig;
use super::{BoundSchedule, Cable, Elastic, Reference, SimError, MAX_LINKS, MAX_SUBSTEPS};

/// Most integration steps one mission may take (10⁸ = a day at 1 ms), so a typo in `duration`
/// is an error rather than hours of CPU.
pub const MAX_STEPS: usize = 100_000_000;
/// Most trajectory points one mission may record (≈ 0.3 KB each).
pub const MAX_RECORDS: usize = 2_000_000;
/// Relative tolerance for "Ts is an integer multiple of dt".
pub const TS_TOLERANCE: f64 = 1e-9;

/// One closed-loop run of the nonlinear plant. Fields are public; [`crate::sim::run`] calls
/// [`Mission::validate`] before integrating, so a mission is checked exactly once per run.
#[derive(Debug, Clone, PartialEq)]
pub struct Mission {
    /// Plant parameters (may differ from the controller's model: that is parameter mismatch).
    pub plant: Params,
    /// The plant's cable: the rigid rod of the model (default) or a chain of links.
    pub cable: Cable,
    /// Initial state (an initial swing goes here).
    pub initial_state: State,
    /// Length of the mission (s). Default 10.
    pub duration: f64,
    /// RK4 integration step (s). Default 1e-3. The controller's Ts must be a multiple of it.
    pub dt: f64,
    /// What the outputs should follow.
    pub reference: Reference,
    /// Bounds that change over the mission (default none: the controller's own throughout).
    pub bounds_schedule: BoundSchedule,
    /// Wind force on the vehicle. Default none.
    pub wind: Wind,
    /// Measurement noise on what the policy observes. Default none.
    pub noise: Noise,
    /// First-order lag time constant τ (s) of each actuator `[u1 τψ τθ τφ]`, ≥ 0: the plant
    /// receives `u̇_act = (u_cmd − u_act)/τ` instead of the commanded input (0 = instant, the
    /// default). Real rotors take 20–50 ms on a vehicle of this size.
    pub actuator_lag: [f64; NU],
    /// When the mission stops as diverged: a swing beyond π/2, or a position more than this
    /// far (m) outside the box spanned by the start and the final reference. Default 100.
    pub divergence_margin: f64,
    /// Metric weights, thresholds and bounds.
    pub metrics: MetricsConfig,
    /// Record every n-th integration point in the trajectory (≥ 1; the last point is always
    /// recorded). Default 10, i.e. every 10 ms at the default dt.
    pub record_every: usize,
    /// Seed of the noise and gust generators (ChaCha8); same seed, same mission.
    pub seed: u64,
}

/// Timing derived from a valid mission and the policy's Ts.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Plan {
    /// Integration steps in the mission, `round(duration/dt)`.
    pub steps: usize,
    /// Integration steps per controller sample, `Ts/dt`.
    pub steps_per_sample: usize,
}

/// What a run of a mission records, known before it starts ([`Mission::recorded`]): its
/// trajectory points and controller samples, and the memory they take.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Recorded {
    /// Integration steps.
    pub steps: usize,
    /// Trajectory points (every `record_every`-th step, the first and the last).
    pub points: usize,
    /// Controller samples ([`crate::sim::SampleRecord`]s).
    pub samples: usize,
}

impl Recorded {
    /// Bytes one trajectory point takes: its time, state, output, input and reference.
    pub const POINT_BYTES: usize = std::mem::size_of::<f64>()
        + std::mem::size_of::<State>()
        + 2 * std::mem::size_of::<Output>()
        + std::mem::size_of::<crate::model::Input>();
    /// Bytes one controller sample record takes.
    pub const SAMPLE_BYTES: usize = std::mem::size_of::<super::SampleRecord>();

    /// Bytes of the trajectory.
    pub fn trajectory_bytes(&self) -> usize {
        self.points.saturating_mul(Self::POINT_BYTES)
    }

    /// Bytes of the sample records.
    pub fn sample_bytes(&self) -> usize {
        self.samples.saturating_mul(Self::SAMPLE_BYTES)
    }

    /// Bytes of both: what the run's result holds in memory (its JSON document is about
    /// twice as large).
    pub fn bytes(&self) -> usize {
        self.trajectory_bytes().saturating_add(self.sample_bytes())
    }
}

impl Mission {
    /// What a run at the policy's sampling time `sample_time` records; `None` when the
    /// mission is invalid (then [`Mission::validate`] says why).
    pub fn recorded(&self, sample_time: f64) -> Option<Recorded> {
        let plan = self.plan(sample_time).ok()?;
        Some(Recorded {
            steps: plan.steps,
            points: plan.steps / self.record_every + 2,
            samples: plan.steps.div_ceil(plan.steps_per_sample),
        })
    }

    /// A mission with the defaults: paper plant, hovering at rest at the origin, 10 s at 1 ms,
    /// no disturbances, default metrics, every 10th point recorded, seed 0.
    pub fn new(reference: Reference) -> Self {
        Self {
            plant: Params::default(),
            cable: Cable::Rigid,
            initial_state: State::zeros(),
            duration: 10.0,
            dt: 1e-3,
            reference,
            bounds_schedule: BoundSchedule::default(),
            wind: Wind::default(),
            noise: Noise::default(),
            actuator_lag: [0.0; NU],
            divergence_margin: 100.0,
            metrics: MetricsConfig::default(),
            record_every: 10,
            seed: 0,
        }
    }

    /// The paper scenario (docs/model.md §4): from hover at the origin to (1, 2, 3), 10 s, 1 ms,
    /// Q = I8, R = 1e-5·I4, violation measured against 0 ≤ x ≤ 1, 0 ≤ y ≤ 2, 0 ≤ z ≤ 3,
    /// |α| ≤ 0.1047, |β| ≤ 0.1745.
    pub fn paper() -> Self {
        let mut m = Self::new(Reference::Setpoint(Output::from_column_slice(&[
            1.0, 2.0, 3.0, 0.0, 0.0, 0.0, 0.0, 0.0,
        ])));
        m.metrics.output_bounds = [
            Some((0.0, 1.0)),
            Some((0.0, 2.0)),
            Some((0.0, 3.0)),
            None,
            None,
            None,
            Some((-0.1047, 0.1047)),
            Some((-0.1745, 0.1745)),
        ];
        m
    }

    /// Checks the mission against the policy's sampling time `sample_time` (s). Errors name the
    /// field and say expected versus got.
    pub fn validate(&self, sample_time: f64) -> Result<(), SimError> {
        self.plan(sample_time).map(|_| ())
    }

    /// Validates and derives the step counts.
    pub(crate) fn plan(&self, sample_time: f64) -> Result<Plan, SimError> {
        self.plant.validate().map_err(|e| match e {
            ModelError::InvalidParameter { name, value } => {
                SimError::field(FieldPath::new("plant").key(name), "a finite number > 0", value)
            }
            other => SimError::field("plant", "valid parameters", other),
        })?;
        for (i, v) in self.initial_state.iter().enumerate() {
            finite(FieldPath::new("initial_state").channel(Channels::States, i), *v)?;
        }
        positive("duration", self.duration)?;
        positive("dt", self.dt)?;
        self.bounds_schedule.validate()?;
        let chained = match self.cable {
            Cable::Rigid => None,
            Cable::Links { links, mass } | Cable::Elastic { links, mass, .. } => Some((links, mass)),
        };
        if let Some((links, mass)) = chained {
            if links == 0 || links > MAX_LINKS {
                return Err(SimError::field("cable.links", format!("1 ..= {MAX_LINKS}"), links));
            }
            if !(mass.is_finite() && mass >= 0.0) {
                return Err(SimError::field("cable.mass", "a finite mass >= 0 kg", mass));
            }
            if links > 1 && mass <= 0.0 {
                return Err(SimError::field(
                    "cable.mass",
                    "a mass > 0 kg with more than one link (a massless joint has no dynamics)",
                    mass,
                ));
            }
        }
        if let Cable::Elastic { links, mass, stiffness, damping } = self.cable {
            if !(stiffness.is_finite() && stiffness > 0.0) {
                return Err(SimError::field("cable.stiffness", "a finite stiffness > 0 N/m", stiffness));
            }
            if !(damping.is_finite() && damping >= 0.0) {
                return Err(SimError::field("cable.damping", "a finite damping >= 0 N·s/m", damping));
            }
            let substeps = Elastic::new(&self.plant, links, mass, stiffness, damping).substeps(self.dt);
            if substeps > MAX_SUBSTEPS {
                return Err(SimError::field(
                    "cable.stiffness",
                    format!(
                        "a cable the plant can integrate in at most {MAX_SUBSTEPS} substeps of dt = {} s (lower the \
                         stiffness or damping, add cable mass, use fewer links, or leave stiffness out for \
                         inextensible links)",
                        self.dt
                    ),
                    format!("{stiffness} N/m, damping {damping} N·s/m: {substeps} substeps"),
                ));
            }
        }
        if self.dt > self.duration {
            return Err(SimError::field("dt", format!("at most duration = {} s", self.duration), self.dt));
        }
        positive("policy.sample_time", sample_time)?;
        let ratio = sample_time / self.dt;
        let steps_per_sample = ratio.round();
        if steps_per_sample < 1.0 || (ratio - steps_per_sample).abs() > TS_TOLERANCE * ratio {
            return Err(SimError::field(
                "policy.sample_time",
                format!("an integer multiple of dt = {} s", self.dt),
                format!("{sample_time} s ({ratio} × dt)"),
            ));
        }
        let steps = (self.duration / self.dt).round();
        if steps > MAX_STEPS as f64 {
            return Err(SimError::field(
                "duration",
                format!("at most {MAX_STEPS} integration steps of dt = {} s", self.dt),
                format!("{} s ({steps} steps)", self.duration),
            ));
        }
        if self.record_every == 0 {
            return Err(SimError::field("record_every", "at least 1", 0));
        }
        let steps = (steps as usize).max(1);
        if steps / self.record_every + 2 > MAX_RECORDS {
            return Err(SimError::field(
                "record_every",
                format!(
                    "at most {MAX_RECORDS} recorded points (duration / dt / record_every, with {steps} steps): \
                     raise record_every or shorten duration"
                ),
                self.record_every,
            ));
        }
        self.reference.validate()?;
        self.validate_wind()?;
        self.validate_noise()?;
        for i in 0..INPUT_NAMES.len() {
            non_negative(FieldPath::new("actuator_lag").channel(Channels::Inputs, i), self.actuator_lag[i])?;
        }
        positive("divergence_margin", self.divergence_margin)?;
        self.validate_metrics()?;
        Ok(Plan { steps, steps_per_sample: steps_per_sample as usize })
    }

    fn validate_wind(&self) -> Result<(), SimError> {
        for i in 0..3 {
            finite(FieldPath::new("wind.mean").channel(Channels::Axes, i), self.wind.mean[i])?;
            finite(
                FieldPath::new("wind.payload_mean").channel(Channels::Axes, i),
                self.wind.payload_mean[i],
            )?;
            non_negative(FieldPath::new("wind.gust_std").channel(Channels::Axes, i), self.wind.gust_std[i])?;
        }
        for i in 0..3 {
            finite(FieldPath::new("wind.velocity").channel(Channels::Axes, i), self.wind.velocity[i])?;
        }
        non_negative("wind.drag.vehicle", self.wind.drag[0])?;
        non_negative("wind.drag.payload", self.wind.drag[1])?;
        let d = &self.wind.dryden;
        for i in 0..3 {
            non_negative(FieldPath::new("wind.dryden.sigma").channel(Channels::Axes, i), d.sigma[i])?;
            positive(FieldPath::new("wind.dryden.length").channel(Channels::Axes, i), d.length[i])?;
        }
        positive("wind.dryden.airspeed", d.airspeed)?;
        let moving_air = self.wind.velocity.iter().any(|v| *v != 0.0) || d.is_active();
        if moving_air && self.wind.drag == [0.0; 2] {
            return Err(SimError::field(
                "wind.drag",
                "a drag coefficient > 0 on the vehicle or the payload: a wind velocity and Dryden \
                 turbulence act only through drag",
                "[0, 0]",
            ));
        }
        non_negative("wind.onset", self.wind.onset)?;
        non_negative("wind.ramp", self.wind.ramp)?;
        positive("wind.gust_time_constant", self.wind.gust_time_constant)
    }

    fn validate_noise(&self) -> Result<(), SimError> {
        for i in 0..OUTPUT_NAMES.len() {
            non_negative(
                FieldPath::new("noise.output_std").channel(Channels::Outputs, i),
                self.noise.output_std[i],
            )?;
            non_negative(
                FieldPath::new("noise.velocity_std").channel(Channels::Outputs, i),
                self.noise.velocity_std[i],
            )?;
            finite(
                FieldPath::new("noise.output_bias").channel(Channels::Outputs, i),
                self.noise.output_bias[i],
            )?;
        }
        Ok(())
    }

    fn validate_metrics(&self) -> Result<(), SimError> {
        let m = &self.metrics;
        for (i, q) in m.q.iter().enumerate() {
            non_negative(FieldPath::new("metrics.q").channel(Channels::Outputs, i), *q)?;
        }
        for (i, r) in m.r.iter().enumerate() {
            non_negative(FieldPath::new("metrics.r").channel(Channels::Inputs, i), *r)?;
        }
        positive("metrics.settling_band", m.settling_band)?;
        positive("metrics.swing_threshold", m.swing_threshold)?;
        for (i, b) in m.output_bounds.iter().enumerate() {
            if let Some((lo, hi)) = b {
                // Infinite ends are fine (one-sided bounds); NaN or lo > hi are not.
                if lo.is_nan() || hi.is_nan() || lo > hi {
                    return Err(SimError::field(
                        FieldPath::new("metrics.output_bounds").channel(Channels::Outputs, i),
                        "lo ≤ hi, neither NaN",
                        format!("({lo}, {hi})"),
                    ));
                }
            }
        }
        Ok(())
    }
}

fn finite(field: impl Into<FieldPath>, v: f64) -> Result<(), SimError> {
    if v.is_finite() {
        Ok(())
    } else {
        Err(SimError::field(field, "a finite number", v))
    }
}

fn positive(field: impl Into<FieldPath>, v: f64) -> Result<(), SimError> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        Err(SimError::field(field, "a finite number > 0", v))
    }
}

fn non_negative(field: impl Into<FieldPath>, v: f64) -> Result<(), SimError> {
    if v.is_finite() && v >= 0.0 {
        Ok(())
    } else {
        Err(SimError::field(field, "a finite number ≥ 0", v))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::NY;

    fn field_of(r: Result<(), SimError>) -> String {
        match r {
            Err(SimError::InvalidField { field, .. }) => field.to_string(),
            other => panic!("expected an invalid field, got {other:?}"),
        }
    }

    #[test]
    fn paper_mission_is_valid_at_the_paper_ts() {
        let m = Mission::paper();
        assert_eq!(m.plan(0.1), Ok(Plan { steps: 10_000, steps_per_sample: 100 }));
        assert_eq!(m.reference.final_value()[2], 3.0);
        assert_eq!(m.metrics.output_bounds[7], Some((-0.1745, 0.1745)));
        assert_eq!(m.metrics.q, [1.0; NY]);
        assert_eq!(m.metrics.r, [1e-5; NU]);
    }

    #[test]
    fn each_invalid_field_is_named() {
        let base = Mission::paper();
        let check = |f: &dyn Fn(&mut Mission), ts: f64, field: &str| {
            let mut m = base.clone();
            f(&mut m);
            assert_eq!(field_of(m.validate(ts)), field);
        };
        check(&|m| m.dt = 0.0, 0.1, "dt");
        check(&|m| m.dt = f64::NAN, 0.1, "dt");
        check(&|m| m.dt = 20.0, 0.1, "dt");
        check(&|m| m.duration = -1.0, 0.1, "duration");
        check(&|m| m.duration = f64::INFINITY, 0.1, "duration");
        check(&|m| m.duration = 1e9, 0.1, "duration");
        check(&|_| {}, 0.1005, "policy.sample_time");
        check(&|_| {}, 0.0004, "policy.sample_time");
        check(&|_| {}, -0.1, "policy.sample_time");
        check(&|m| m.plant.cable_length = 0.0, 0.1, "plant.cable_length");
        check(&|m| m.initial_state[13] = f64::NAN, 0.1, "initial_state.alpha_dot");
        check(&|m| m.record_every = 0, 0.1, "record_every");
        check(&|m| m.reference = Reference::Waypoints(vec![]), 0.1, "reference.waypoints");
        check(&|m| m.wind.gust_std[1] = -1.0, 0.1, "wind.gust_std.y");
        check(&|m| m.wind.gust_time_constant = 0.0, 0.1, "wind.gust_time_constant");
        check(&|m| m.wind.mean[2] = f64::NAN, 0.1, "wind.mean.z");
        check(
            &|m| m.wind.payload_mean[0] = f64::INFINITY,
            0.1,
            "wind.payload_mean.x",
        );
        check(&|m| m.wind.onset = -1.0, 0.1, "wind.onset");
        check(&|m| m.wind.velocity = [1.0, 0.0, 0.0], 0.1, "wind.drag");
        check(&|m| m.wind.drag[1] = -0.1, 0.1, "wind.drag.payload");
        check(&|m| m.wind.dryden.sigma = [1.0, 0.0, 0.0], 0.1, "wind.drag");
        check(&|m| m.wind.dryden.length[2] = 0.0, 0.1, "wind.dryden.length.z");
        check(&|m| m.wind.dryden.airspeed = f64::NAN, 0.1, "wind.dryden.airspeed");
        check(&|m| m.wind.ramp = f64::NAN, 0.1, "wind.ramp");
        check(
            &|m| m.actuator_lag[2] = -0.01,
            0.1,
            "actuator_lag.tau_theta",
        );
        check(&|m| m.divergence_margin = 0.0, 0.1, "divergence_margin");
        check(
            &|m| m.noise.output_std[6] = -0.1,
            0.1,
            "noise.output_std.alpha",
        );
        check(
            &|m| m.noise.velocity_std[0] = f64::INFINITY,
            0.1,
            "noise.velocity_std.x",
        );
        check(
            &|m| m.noise.output_bias[3] = f64::NAN,
            0.1,
            "noise.output_bias.psi",
        );
        check(&|m| m.metrics.q[2] = -1.0, 0.1, "metrics.q.z");
        check(&|m| m.metrics.r[3] = f64::NAN, 0.1, "metrics.r.tau_phi");
        check(&|m| m.metrics.settling_band = 0.0, 0.1, "metrics.settling_band");
        check(&|m| m.metrics.swing_threshold = -0.01, 0.1, "metrics.swing_threshold");
        check(&|m| m.metrics.output_bounds[1] = Some((2.0, 1.0)), 0.1, "metrics.output_bounds.y");
        // One-sided bounds are allowed.
        let mut m = base.clone();
        m.metrics.output_bounds[3] = Some((f64::NEG_INFINITY, 0.5));
        assert!(m.validate(0.1).is_ok());
    }

    #[test]
    fn messages_say_expected_and_got() {
        let e = Mission::paper().validate(0.1005).unwrap_err().to_string();
        assert!(e.contains("policy.sample_time") && e.contains("multiple of dt = 0.001") && e.contains("0.1005"), "{e}");
        let mut m = Mission::paper();
        m.dt = -2.0;
        let e = m.validate(0.1).unwrap_err().to_string();
        assert!(e.contains("`dt`") && e.contains("> 0") && e.contains("-2"), "{e}");
    }

    #[test]
    fn ts_equal_to_dt_and_float_ratios_are_accepted() {
        let m = Mission::paper();
        assert_eq!(m.plan(1e-3).unwrap().steps_per_sample, 1);
        assert_eq!(m.plan(0.3).unwrap().steps_per_sample, 300);
        let mut m = Mission::paper();
        m.dt = 0.1 / 7.0;
        assert_eq!(m.plan(0.1).unwrap().steps_per_sample, 7);
    }
}
