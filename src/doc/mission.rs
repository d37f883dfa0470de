//! The mission JSON document: serde DTOs with documented defaults, decoded and validated into a `MissionSpec`.
//!
//! This is the document the CLI reads and the REST API takes. Every field is optional; `{}` is
//! the paper scenario flown by the default (tuned) constrained MPC. Fields given override the
//! preset and the paper scenario; unknown fields are errors. Vectors follow docs/model.md §1:
//! outputs `[x y z ψ θ φ α β]` (8), state `[x ẋ y ẏ z ż ψ ψ̇ θ θ̇ φ φ̇ α α̇ β β̇]` (16), inputs
//! `[u1 τψ τθ τφ]` (4); SI units, angles in rad.
//!
//! Two links keep a partial document consistent: `controller.params` absent means "the same
//! as `plant`" (so setting only `plant` changes plant and model together, no mismatch), and
//! `metrics.q`, `metrics.r`, `metrics.output_bounds` absent mean "the controller's `q`, `r` and
//! output constraints" (the paper's `J_MPC`, judged against the bounds the controller was
//! given). [`render_mission`] writes those links as `null`, so an edited copy keeps them.
//!
//! Every error names the JSON path of the field (`controller.ny`, `reference.waypoints[2].t`,
//! `controller.constraints.outputs.upper[6]`) and says expected versus got.

use serde::{Deserialize, Serialize};

use crate::model::{FieldPath, State, NX, NY};
use crate::mpc::Bounds;
use crate::service::MissionSpec;
use crate::sim::{Cable, Mission, Noise, Wind};

use super::controller::{ControllerDoc, ParamsDoc};
use super::path::{fixed, inputs_of, outputs_of, params_error, InputError};
use super::bounds::BoundScheduleDoc;
use super::reference::ReferenceDoc;
use super::strict::{object, Strict};

/// The whole mission document. Every field is optional; the defaults are the paper scenario
/// (docs/model.md §4) flown by the `tuned` controller preset.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, expecting = "a mission object")]
pub struct MissionDoc {
    /// The controller. Default: the `tuned` preset (constrained MPC, Kalman estimator, ny = 15).
    #[serde(default, deserialize_with = "object")]
    pub controller: Option<ControllerDoc>,
    /// Physical parameters of the simulated plant. Default: the paper's (docs/model.md §1).
    #[serde(default, deserialize_with = "object")]
    pub plant: Option<ParamsDoc>,
    /// The simulated plant's cable. Default: the rigid rod of docs/model.md §2.
    #[serde(default, deserialize_with = "object")]
    pub cable: Option<CableDoc>,
    /// Initial state, 16 numbers `[x ẋ y ẏ z ż ψ ψ̇ θ θ̇ φ φ̇ α α̇ β β̇]` (m, m/s, rad, rad/s).
    /// Default: all zero (hovering at rest at the origin).
    pub initial_state: Option<Vec<f64>>,
    /// Length of the mission (s), > 0. Default 10.
    pub duration: Option<f64>,
    /// RK4 integration step of the plant (s), > 0; `controller.ts` must be a multiple of it, and
    /// `duration / dt` at most 10⁸ steps. Default 0.001.
    pub dt: Option<f64>,
    /// What the outputs should follow. Default: `{"setpoint": [1, 2, 3, 0, 0, 0, 0, 0]}`.
    #[serde(default, deserialize_with = "object")]
    pub reference: Option<ReferenceDoc>,
    /// Bounds that change over the mission (outputs, states, inputs). Default: none, the
    /// controller's bounds throughout. See [`BoundScheduleDoc`].
    #[serde(default, deserialize_with = "object")]
    pub bounds_schedule: Option<BoundScheduleDoc>,
    /// Wind force on the vehicle. Default: none.
    #[serde(default, deserialize_with = "object")]
    pub wind: Option<WindDoc>,
    /// Measurement noise on what the controller observes. Default: none.
    #[serde(default, deserialize_with = "object")]
    pub noise: Option<NoiseDoc>,
    /// First-order lag time constant of each actuator `[u1 τψ τθ τφ]` (s), 4 numbers ≥ 0; the
    /// plant gets the lagged input. Default `[0, 0, 0, 0]` (instant).
    pub actuator_lag: Option<Vec<f64>>,
    /// A swing beyond π/2, or a position more than this far (m) outside the box spanned by the
    /// start and the final reference, ends the mission as `diverged`. > 0. Default 100.
    pub divergence_margin: Option<f64>,
    /// What the mission is judged by. Defaults in [`MetricsDoc`].
    #[serde(default, deserialize_with = "object")]
    pub metrics: Option<MetricsDoc>,
    /// Record every n-th integration point in the trajectory, ≥ 1 (the last point is always
    /// recorded). Default 10 (every 10 ms at the default dt).
    pub record_every: Option<usize>,
    /// Seed of the noise and gust generators; same seed, same mission. Default 0.
    pub seed: Option<u64>,
}

/// The plant's cable: `{"model": "rigid"}` (the default), or `{"model": "links", "links": N,
/// "mass": kg}`, a chain of N rigid links with ball joints and the cable's mass lumped at the
/// joints, elastic when `stiffness` (N/m) is given, with `damping` (N·s/m) (docs/model.md §9).
/// The controller and the metrics see the chord's angles.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, expecting = "a cable object {model, links, mass, stiffness, damping}")]
pub struct CableDoc {
    /// `"rigid"` or `"links"`. Default `"rigid"`.
    pub model: Option<String>,
    /// Number of links, 1 ..= 50 (`links` only). Default 10.
    pub links: Option<usize>,
    /// The cable's mass (kg), ≥ 0, > 0 with more than one link (`links` only). Default 0.003.
    pub mass: Option<f64>,
    /// The whole cable's axial stiffness (N/m), > 0 (`links` only): the links become
    /// spring–dampers in series that pull but cannot push. Default: none, inextensible links.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub stiffness: Option<f64>,
    /// The whole cable's axial damping (N·s/m), ≥ 0 (elastic links only). Default: 5 % of
    /// critical for the payload bouncing on the cable, `0.1 √(stiffness · payload_mass)`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub damping: Option<f64>,
}

impl CableDoc {
    /// The cable, elastic links damped by default as [`crate::sim::default_damping`] says for a
    /// payload of mass `payload_mass`.
    fn to_cable(&self, payload_mass: f64) -> Result<Cable, InputError> {
        match self.model.as_deref().unwrap_or("rigid") {
            "rigid" => {
                let given = [
                    self.links.map(|_| "links"),
                    self.mass.map(|_| "mass"),
                    self.stiffness.map(|_| "stiffness"),
                    self.damping.map(|_| "damping"),
                ];
                if let Some(extra) = given.into_iter().flatten().next() {
                    return Err(InputError::expected(
                        FieldPath::new("cable").key(extra),
                        "nothing but the model with the rigid cable (model \"links\" has links, mass, stiffness and damping)",
                        "a value",
                    ));
                }
                Ok(Cable::Rigid)
            }
            "links" => {
                let (links, mass) = (self.links.unwrap_or(10), self.mass.unwrap_or(0.003));
                match (self.stiffness, self.damping) {
                    (None, None) => Ok(Cable::Links { links, mass }),
                    (None, Some(_)) => Err(InputError::expected(
                        "cable.damping",
                        "no damping without a stiffness (inextensible links have no axial motion to damp)",
                        "a value",
                    )),
                    (Some(stiffness), damping) => {
                        let damping = damping.unwrap_or_else(|| crate::sim::default_damping(stiffness, payload_mass));
                        Ok(Cable::Elastic { links, mass, stiffness, damping })
                    }
                }
            }
            other => Err(InputError::expected("cable.model", "\"rigid\" or \"links\"", format!("\"{other}\""))),
        }
    }

    fn full(c: &Cable) -> Self {
        match *c {
            Cable::Rigid => Self { model: Some("rigid".into()), ..Self::default() },
            Cable::Links { links, mass } => {
                Self { model: Some("links".into()), links: Some(links), mass: Some(mass), ..Self::default() }
            }
            Cable::Elastic { links, mass, stiffness, damping } => Self {
                model: Some("links".into()),
                links: Some(links),
                mass: Some(mass),
                stiffness: Some(stiffness),
                damping: Some(damping),
            },
        }
    }
}

/// Wind: external forces (inertial `[x y z]`, N): `e(t)·force + gusts` on the vehicle and
/// `e(t)·payload_force` on the payload, where the schedule `e(t)` is 0 before `onset`, ramps
/// linearly to 1 over `ramp` seconds (a step when 0) and then stays 1.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(
    deny_unknown_fields,
    expecting = "a wind object {force, payload_force, onset, ramp, velocity, drag, dryden, gust_std, gust_tau}"
)]
pub struct WindDoc {
    /// Steady force on the vehicle, 3 numbers (N). Default `[0, 0, 0]`.
    pub force: Option<Vec<f64>>,
    /// Steady force on the payload, 3 numbers (N). Default `[0, 0, 0]`.
    pub payload_force: Option<Vec<f64>>,
    /// When the steady forces start (s), ≥ 0. Default 0.
    pub onset: Option<f64>,
    /// How long they ramp up after `onset` (s), ≥ 0; 0 is a step. Default 0.
    pub ramp: Option<f64>,
    /// Wind velocity, 3 numbers (m/s), on the same schedule; it acts through `drag`.
    /// Default `[0, 0, 0]`.
    pub velocity: Option<Vec<f64>>,
    /// Linear drag coefficients `[vehicle, payload]` (N·s/m), ≥ 0: each body feels
    /// `drag · (wind velocity + turbulence − its own velocity)`. Default `[0, 0]` (no drag).
    pub drag: Option<Vec<f64>>,
    /// Dryden turbulence added to the wind velocity (needs `drag`). Default: none.
    #[serde(default, deserialize_with = "object")]
    pub dryden: Option<DrydenDoc>,
    /// Stationary standard deviation of the gust force per axis, 3 numbers ≥ 0 (N); 0 turns
    /// gusts off. Default `[0, 0, 0]`.
    pub gust_std: Option<Vec<f64>>,
    /// Correlation time of the gusts (s), > 0. Default 1.
    pub gust_tau: Option<f64>,
}

/// Dryden turbulence (MIL-HDBK-1797 spectra), as gust velocities acting through the drag.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, expecting = "a dryden object {sigma, length, airspeed}")]
pub struct DrydenDoc {
    /// Stationary standard deviation of the gust velocity per axis, 3 numbers ≥ 0 (m/s).
    /// Default `[0, 0, 0]` (off).
    pub sigma: Option<Vec<f64>>,
    /// Scale lengths `[Lu, Lv, Lw]`, 3 numbers > 0 (m). Default `[23, 23, 3]` (low altitude,
    /// about 3 m).
    pub length: Option<Vec<f64>>,
    /// Airspeed carrying the turbulence past the vehicle (m/s), > 0. Default 5.
    pub airspeed: Option<f64>,
}

/// Gaussian measurement noise on what the controller observes (never on the plant).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, expecting = "a noise object {outputs, velocities, bias}")]
pub struct NoiseDoc {
    /// Standard deviation per output, 8 numbers ≥ 0 (m, rad). Default all 0.
    pub outputs: Option<Vec<f64>>,
    /// Standard deviation per velocity `[ẋ ẏ ż ψ̇ θ̇ φ̇ α̇ β̇]`, 8 numbers ≥ 0 (m/s, rad/s).
    /// Default all 0.
    pub velocities: Option<Vec<f64>>,
    /// Constant sensor bias per output, 8 finite numbers (m, rad). Default all 0.
    pub bias: Option<Vec<f64>>,
}

/// What the mission is judged by (docs/model.md §6).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, expecting = "a metrics object")]
pub struct MetricsDoc {
    /// Position settling band, a fraction of the step (of 1 m for a zero step), > 0.
    /// Default 0.02.
    pub settling_band: Option<f64>,
    /// Swing settling threshold on |α|, |β| (rad), > 0. Default 0.01.
    pub swing_threshold: Option<f64>,
    /// Bounds for the constraint-violation metric, 8 entries, each `[lo, hi]` (either may be
    /// `null`: one-sided) or `null` (unbounded). Absent or `null`: the controller's output
    /// constraints (before tightening).
    pub output_bounds: Option<Vec<Option<Vec<Option<f64>>>>>,
    /// Output weights of the running cost, 8 numbers ≥ 0. Absent or `null`: `controller.q`.
    pub q: Option<Vec<f64>>,
    /// Input-move weights of the running cost, 4 numbers ≥ 0. Absent or `null`: `controller.r`.
    pub r: Option<Vec<f64>>,
}

/// Decodes and validates a mission document from JSON text. `{}` gives [`MissionSpec::paper`].
pub fn parse_mission(text: &str) -> Result<MissionSpec, InputError> {
    decode_mission(text)?.to_spec()
}

/// Decodes and validates a mission document already parsed to a JSON value (what an HTTP
/// framework hands over).
pub fn parse_mission_value(value: serde_json::Value) -> Result<MissionSpec, InputError> {
    let doc: Strict<MissionDoc> = serde_path_to_error::deserialize(value).map_err(InputError::from_json)?;
    doc.0.to_spec()
}

/// Decodes the document without validating it (structure and types only).
pub fn decode_mission(text: &str) -> Result<MissionDoc, InputError> {
    let mut de = serde_json::Deserializer::from_str(text);
    let doc: Strict<MissionDoc> = serde_path_to_error::deserialize(&mut de).map_err(InputError::from_json)?;
    de.end().map_err(|e| InputError::new("mission", e.to_string()))?;
    Ok(doc.0)
}

/// Metric bounds derived from output constraints: a channel with no finite side is unbounded.
fn bounds_of(b: &Bounds<NY>) -> [Option<(f64, f64)>; NY] {
    std::array::from_fn(|i| {
        let (lo, hi) = (b.lower[i], b.upper[i]);
        (lo.is_finite() || hi.is_finite()).then_some((lo, hi))
    })
}

impl MetricsDoc {
    fn output_bounds(
        path: FieldPath,
        v: &[Option<Vec<Option<f64>>>],
    ) -> Result<[Option<(f64, f64)>; NY], InputError> {
        if v.len() != NY {
            return Err(InputError::expected(
                path,
                "8 entries, [lo, hi] or null (x, y, z, psi, theta, phi, alpha, beta)",
                format!("{} entries", v.len()),
            ));
        }
        let mut out = [None; NY];
        for (i, entry) in v.iter().enumerate() {
            let Some(pair) = entry else { continue };
            let [lo, hi] = pair[..] else {
                return Err(InputError::expected(
                    path.clone().index(i),
                    "[lo, hi] (numbers or null) or null",
                    format!("{} entries", pair.len()),
                ));
            };
            let (lo, hi) = (lo.unwrap_or(f64::NEG_INFINITY), hi.unwrap_or(f64::INFINITY));
            if lo > hi {
                return Err(InputError::expected(
                    path.clone().index(i),
                    "lo <= hi",
                    format!("[{lo}, {hi}]"),
                ));
            }
            out[i] = (lo.is_finite() || hi.is_finite()).then_some((lo, hi));
        }
        Ok(out)
    }
}

impl MissionDoc {
    /// Fills the defaults, checks the document and returns the spec it describes. Every error
    /// names the JSON path of the field.
    pub fn to_spec(&self) -> Result<MissionSpec, InputError> {
        let mut mission = Mission::paper();
        if let Some(p) = &self.plant {
            p.apply(&mut mission.plant);
        }
        mission
            .plant
            .validate()
            .map_err(|e| params_error("plant", e))?;
        let controller_doc = self.controller.clone().unwrap_or_default();
        let mut controller = controller_doc.to_settings(&mission.plant)?;
        if let Some(x) = &self.initial_state {
            let x = fixed::<NX>("initial_state", x, "x, x_dot, y, y_dot, z, z_dot, psi, psi_dot, theta, theta_dot, phi, phi_dot, alpha, alpha_dot, beta, beta_dot")?;
            mission.initial_state = State::from(x);
        }
        if let Some(d) = self.duration {
            mission.duration = d;
        }
        if let Some(dt) = self.dt {
            mission.dt = dt;
        }
        if let Some(c) = &self.cable {
            mission.cable = c.to_cable(mission.plant.payload_mass)?;
        }
        if let Some(b) = &self.bounds_schedule {
            mission.bounds_schedule = b.to_schedule()?;
        }
        if let Some(r) = &self.reference {
            mission.reference = r.to_reference()?;
        }
        if let Some(w) = &self.wind {
            let mut wind = Wind::default();
            if let Some(f) = &w.force {
                wind.mean = fixed::<3>("wind.force", f, "x, y, z")?;
            }
            if let Some(f) = &w.payload_force {
                wind.payload_mean = fixed::<3>("wind.payload_force", f, "x, y, z")?;
            }
            if let Some(t) = w.onset {
                wind.onset = t;
            }
            if let Some(t) = w.ramp {
                wind.ramp = t;
            }
            if let Some(v) = &w.velocity {
                wind.velocity = fixed::<3>("wind.velocity", v, "x, y, z")?;
            }
            if let Some(d) = &w.drag {
                wind.drag = fixed::<2>("wind.drag", d, "vehicle, payload")?;
            }
            if let Some(d) = &w.dryden {
                if let Some(s) = &d.sigma {
                    wind.dryden.sigma = fixed::<3>("wind.dryden.sigma", s, "x, y, z")?;
                }
                if let Some(l) = &d.length {
                    wind.dryden.length = fixed::<3>("wind.dryden.length", l, "Lu, Lv, Lw")?;
                }
                if let Some(v) = d.airspeed {
                    wind.dryden.airspeed = v;
                }
            }
            if let Some(s) = &w.gust_std {
                wind.gust_std = fixed::<3>("wind.gust_std", s, "x, y, z")?;
            }
            if let Some(tau) = w.gust_tau {
                wind.gust_time_constant = tau;
            }
            mission.wind = wind;
        }
        if let Some(n) = &self.noise {
            let mut noise = Noise::default();
            if let Some(o) = &n.outputs {
                noise.output_std = outputs_of("noise.outputs", o)?;
            }
            if let Some(v) = &n.velocities {
                noise.velocity_std = fixed::<NY>(
                    "noise.velocities",
                    v,
                    "x_dot, y_dot, z_dot, psi_dot, theta_dot, phi_dot, alpha_dot, beta_dot",
                )?;
            }
            if let Some(b) = &n.bias {
                noise.output_bias = outputs_of("noise.bias", b)?;
            }
            mission.noise = noise;
        }
        if let Some(l) = &self.actuator_lag {
            mission.actuator_lag = inputs_of("actuator_lag", l)?;
        }
        if let Some(m) = self.divergence_margin {
            mission.divergence_margin = m;
        }
        // The filter is told the sensor noise the mission adds, unless the document says
        // otherwise: a stated noise model, not a guess.
        if controller_doc
            .kalman
            .as_ref()
            .is_none_or(|k| k.noise_std.is_none())
        {
            // Only a usable σ: a bad one is reported by the mission's own check, under
            // `noise.outputs`.
            if mission.noise.output_std.iter().all(|s| s.is_finite() && *s >= 0.0) {
                controller.kalman.noise_std = mission.noise.output_std.map(|s| s.min(1e3));
            }
        }
        let metrics = self.metrics.clone().unwrap_or_default();
        let m = &mut mission.metrics;
        m.settling_band = metrics.settling_band.unwrap_or(m.settling_band);
        m.swing_threshold = metrics.swing_threshold.unwrap_or(m.swing_threshold);
        m.q = match &metrics.q {
            Some(q) => outputs_of("metrics.q", q)?,
            None => controller.q,
        };
        m.r = match &metrics.r {
            Some(r) => inputs_of("metrics.r", r)?,
            None => controller.r,
        };
        m.output_bounds = match &metrics.output_bounds {
            Some(b) => MetricsDoc::output_bounds("metrics.output_bounds".into(), b)?,
            None => bounds_of(&controller.constraints.outputs),
        };
        if let Some(n) = self.record_every {
            mission.record_every = n;
        }
        if let Some(seed) = self.seed {
            mission.seed = seed;
        }
        let spec = MissionSpec { mission, controller };
        spec.validate()?;
        Ok(spec)
    }

    /// The complete document of `spec`: every field written out, except the links of the
    /// module docs (`controller.params`, `metrics.q`, `metrics.r`, `metrics.output_bounds`),
    /// which are `null` where they follow what they link to.
    pub fn from_spec(spec: &MissionSpec) -> Self {
        let (m, c) = (&spec.mission, &spec.controller);
        let derived_bounds = bounds_of(&c.constraints.outputs);
        Self {
            controller: Some(ControllerDoc::full(c, &m.plant)),
            plant: Some(ParamsDoc::full(&m.plant)),
            cable: Some(CableDoc::full(&m.cable)),
            initial_state: Some(m.initial_state.as_slice().to_vec()),
            duration: Some(m.duration),
            dt: Some(m.dt),
            reference: Some(ReferenceDoc::full(&m.reference)),
            bounds_schedule: Some(BoundScheduleDoc::full(&m.bounds_schedule)),
            actuator_lag: Some(m.actuator_lag.to_vec()),
            divergence_margin: Some(m.divergence_margin),
            wind: Some(WindDoc {
                force: Some(m.wind.mean.to_vec()),
                payload_force: Some(m.wind.payload_mean.to_vec()),
                onset: Some(m.wind.onset),
                ramp: Some(m.wind.ramp),
                velocity: Some(m.wind.velocity.to_vec()),
                drag: Some(m.wind.drag.to_vec()),
                dryden: Some(DrydenDoc {
                    sigma: Some(m.wind.dryden.sigma.to_vec()),
                    length: Some(m.wind.dryden.length.to_vec()),
                    airspeed: Some(m.wind.dryden.airspeed),
                }),
                gust_std: Some(m.wind.gust_std.to_vec()),
                gust_tau: Some(m.wind.gust_time_constant),
            }),
            noise: Some(NoiseDoc {
                outputs: Some(m.noise.output_std.to_vec()),
                velocities: Some(m.noise.velocity_std.to_vec()),
                bias: Some(m.noise.output_bias.to_vec()),
            }),
            metrics: Some(MetricsDoc {
                settling_band: Some(m.metrics.settling_band),
                swing_threshold: Some(m.metrics.swing_threshold),
                output_bounds: (m.metrics.output_bounds != derived_bounds).then(|| {
                    m.metrics
                        .output_bounds
                        .iter()
                        .map(|b| {
                            b.map(|(lo, hi)| vec![lo.is_finite().then_some(lo), hi.is_finite().then_some(hi)])
                        })
                        .collect()
                }),
                q: (m.metrics.q != c.q).then(|| m.metrics.q.to_vec()),
                r: (m.metrics.r != c.r).then(|| m.metrics.r.to_vec()),
            }),
            record_every: Some(m.record_every),
            seed: Some(m.seed),
        }
    }
}

/// The effective mission of `spec` as pretty JSON (see [`MissionDoc::from_spec`]); parsing it
/// back gives the same spec.
pub fn render_mission(spec: &MissionSpec) -> String {
    let value =
        serde_json::to_value(MissionDoc::from_spec(spec)).expect("a mission document always serializes");
    let mut out = String::new();
    pretty(&value, 0, &mut out);
    out
}

/// Pretty JSON with arrays of scalars kept on one line, so a vector reads as one.
fn pretty(v: &serde_json::Value, indent: usize, out: &mut String) {
    use serde_json::Value;
    let scalar = |v: &Value| !matches!(v, Value::Array(_) | Value::Object(_));
    let pad = |n: usize| "  ".repeat(n);
    match v {
        Value::Array(items) if items.is_empty() || items.iter().all(scalar) => {
            out.push('[');
            for (i, item) in items.iter().enumerate() {
                if i > 0 {
                    out.push_str(", ");
                }
                out.push_str(&item.to_string());
            }
            out.push(']');
        }
        Value::Array(items) => {
            out.push_str("[\n");
            for (i, item) in items.iter().enumerate() {
                out.push_str(&pad(indent + 1));
                pretty(item, indent + 1, out);
                out.push_str(if i + 1 < items.len() { ",\n" } else { "\n" });
            }
            out.push_str(&pad(indent));
            out.push(']');
        }
        Value::Object(map) if map.is_empty() => out.push_str("{}"),
        Value::Object(map) => {
            out.push_str("{\n");
            for (i, (key, item)) in map.iter().enumerate() {
                out.push_str(&pad(indent + 1));
                out.push_str(&Value::String(key.clone()).to_string());
                out.push_str(": ");
                pretty(item, indent + 1, out);
                out.push_str(if i + 1 < map.len() { ",\n" } else { "\n" });
            }
            out.push_str(&pad(indent));
            out.push('}');
        }
        scalar => out.push_str(&scalar.to_string()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::doc::*;
    use crate::mpc::{ControllerKind, EstimatorKind, Scenario, Settings, SoftPenalty};
    use crate::sim::MAX_STEPS;

    fn err(text: &str) -> InputError {
        parse_mission(text).expect_err(text)
    }

    fn path(text: &str) -> String {
        err(text).path.indexed()
    }

    #[test]
    fn empty_document_is_the_paper_spec() {
        assert_eq!(parse_mission("{}").unwrap(), MissionSpec::paper());
        assert_eq!(parse_mission(" { } \n").unwrap(), MissionSpec::paper());
        assert_eq!(parse_mission_value(serde_json::json!({})).unwrap(), MissionSpec::paper());
        assert_eq!(
            parse_mission(r#"{"controller": {}, "metrics": {}, "plant": {}}"#).unwrap(),
            MissionSpec::paper()
        );
    }

    #[test]
    fn a_bound_schedule_parses_renders_and_parses_back() {
        let text = r#"{"bounds_schedule": {"interpolation": "linear",
            "outputs": [{"t": 1, "upper": [null, null, null, null, null, null, 0.05, null]}, {"t": 2}],
            "inputs": [{"t": 0.5, "lower": [1, null, null, null], "upper": [6, null, null, null]}]}}"#;
        let spec = parse_mission(text).unwrap();
        let s = &spec.mission.bounds_schedule;
        assert_eq!(s.interpolation, crate::sim::Interpolation::Linear);
        assert_eq!((s.outputs.len(), s.states.len(), s.inputs.len()), (2, 0, 1));
        assert_eq!(s.outputs[0].limits.upper[6], Some(0.05));
        assert!(s.outputs[1].limits.is_empty(), "a knot with no sides gives the controller's bounds back");
        assert_eq!(s.inputs[0].limits.lower[0], Some(1.0));
        assert_eq!(parse_mission(&render_mission(&spec)).unwrap(), spec);
        assert_eq!(path(r#"{"bounds_schedule": {"outputs": [{"t": 1, "lower": [0]}]}}"#), "bounds_schedule.outputs[0].lower");
        assert_eq!(path(r#"{"bounds_schedule": {"states": [{"t": 1, "nope": 1}]}}"#), "bounds_schedule.states[0].nope");
        assert_eq!(path(r#"{"bounds_schedule": {"outputs": [{"upper": []}]}}"#), "bounds_schedule.outputs[0].t");
    }

    #[test]
    fn a_chain_cable_parses_renders_and_its_errors_are_named() {
        let spec = parse_mission(r#"{"cable": {"model": "links", "links": 12, "mass": 0.01}}"#).unwrap();
        assert_eq!(spec.mission.cable, Cable::Links { links: 12, mass: 0.01 });
        assert_eq!(parse_mission(&render_mission(&spec)).unwrap(), spec);
        let defaults = parse_mission(r#"{"cable": {"model": "links"}}"#).unwrap();
        assert_eq!(defaults.mission.cable, Cable::Links { links: 10, mass: 0.003 });
        assert_eq!(parse_mission(r#"{"cable": {}}"#).unwrap().mission.cable, Cable::Rigid);
        assert_eq!(path(r#"{"cable": {"model": "rope"}}"#), "cable.model");
        assert_eq!(path(r#"{"cable": {"links": 3}}"#), "cable.links");
        assert_eq!(path(r#"{"cable": {"model": "links", "links": 0}}"#), "cable.links");
        assert_eq!(path(r#"{"cable": {"model": "links", "links": 5, "mass": 0}}"#), "cable.mass");
        assert_eq!(path(r#"{"cable": {"stiffness": 100}}"#), "cable.stiffness");
        assert_eq!(path(r#"{"cable": {"model": "links", "stretch": 100}}"#), "cable.stretch");
    }

    #[test]
    fn an_elastic_cable_parses_renders_and_its_errors_are_named() {
        let spec = parse_mission(r#"{"cable": {"model": "links", "links": 4, "stiffness": 80, "damping": 0.5}}"#).unwrap();
        assert_eq!(spec.mission.cable, Cable::Elastic { links: 4, mass: 0.003, stiffness: 80.0, damping: 0.5 });
        assert_eq!(parse_mission(&render_mission(&spec)).unwrap(), spec);
        // No damping given: 5 % of critical for the 30 g payload on 80 N/m, 2 √(80 · 0.03).
        let default = parse_mission(r#"{"cable": {"model": "links", "stiffness": 80}}"#).unwrap();
        let Cable::Elastic { damping, .. } = default.mission.cable else { panic!("{:?}", default.mission.cable) };
        assert!((damping - 0.05 * 2.0 * (80.0f64 * 0.03).sqrt()).abs() < 1e-15, "{damping}");
        let undamped = parse_mission(r#"{"cable": {"model": "links", "stiffness": 80, "damping": 0}}"#).unwrap();
        assert_eq!(undamped.mission.cable, Cable::Elastic { links: 10, mass: 0.003, stiffness: 80.0, damping: 0.0 });
        let v: serde_json::Value = serde_json::from_str(&render_mission(&MissionSpec::paper())).unwrap();
        assert_eq!(v["cable"]["model"], "rigid");
        assert!(v["cable"].get("stiffness").is_none() && v["cable"].get("damping").is_none(), "{}", v["cable"]);
        assert_eq!(path(r#"{"cable": {"model": "links", "damping": 1}}"#), "cable.damping");
        assert_eq!(path(r#"{"cable": {"model": "rigid", "damping": 1}}"#), "cable.damping");
        for bad in ["0", "-5"] {
            let text = format!(r#"{{"cable": {{"model": "links", "stiffness": {bad}}}}}"#);
            assert_eq!(path(&text), "cable.stiffness", "{bad}");
        }
        assert_eq!(path(r#"{"cable": {"model": "links", "stiffness": 80, "damping": -1}}"#), "cable.damping");
        // Too stiff to integrate: named, with the substeps it would need.
        let e = err(r#"{"cable": {"model": "links", "links": 50, "stiffness": 1e9}}"#);
        assert_eq!(e.path.indexed(), "cable.stiffness", "{e}");
        assert!(e.to_string().contains("substeps"), "{e}");
    }

    #[test]
    fn rendered_defaults_parse_back_to_the_same_spec() {
        let text = render_mission(&MissionSpec::paper());
        assert_eq!(parse_mission(&text).unwrap(), MissionSpec::paper());
        let v: serde_json::Value = serde_json::from_str(&text).unwrap();
        assert_eq!(v["controller"]["params"], serde_json::Value::Null, "params follow the plant");
        assert_eq!(v["metrics"]["q"], serde_json::Value::Null, "metric weights follow the controller");
        assert_eq!(v["controller"]["ny"], 15);
        assert_eq!(v["controller"]["constraints"]["outputs"]["upper"][3], serde_json::Value::Null);
        assert_eq!(v["reference"]["setpoint"][2], 3.0);
    }

    #[test]
    fn a_rich_spec_round_trips() {
        let text = r#"{
            "controller": {"preset": "paper", "kind": "lqr", "estimator": "full-state", "solver": "clarabel",
                "ts": 0.05, "ny": 12, "nu": 2, "q": [1,1,2,0,0,0,3,3], "r": [1e-4,1e-4,1e-4,1e-4],
                "params": {"payload_mass": 0.05}, "coefficients": "paper",
                "constraints": {"rates": {"lower": [-1, null, null, null], "upper": [1, null, null, null]},
                                "outputs": {"soft": false}},
                "tightening": [0,0,0,0,0,0,0.1,0.1], "penalty": {"linear": 1e4},
                "kalman": {"disturbance_states": true}, "max_iter": 50, "saturate_baselines": false},
            "plant": {"cable_length": 0.4},
            "initial_state": [0,0,0,0,0,0,0,0,0,0,0,0,0.05,0,0,0],
            "duration": 2, "dt": 0.005,
            "reference": {"waypoints": [{"t": 0, "y": [1,0,1,0,0,0,0,0]}, {"t": 1, "y": [1,1,1,0,0,0,0,0]}]},
            "wind": {"force": [0.1, 0, 0], "gust_std": [0.02, 0.02, 0], "gust_tau": 0.5},
            "noise": {"outputs": [0.001,0.001,0.001,0,0,0,0.002,0.002]},
            "metrics": {"settling_band": 0.05, "swing_threshold": 0.02, "q": [1,1,1,1,1,1,1,1],
                        "output_bounds": [[0, 1], null, [null, 3], null, null, null, [-0.1, 0.1], null]},
            "record_every": 5, "seed": 42
        }"#;
        let spec = parse_mission(text).unwrap();
        assert_eq!(spec.controller.kind, ControllerKind::Lqr);
        assert_eq!(spec.controller.ny, 12);
        assert_eq!(spec.controller.params.payload_mass, 0.05);
        assert_eq!(spec.controller.params.cable_length, 0.4, "model params start from the plant's");
        assert_eq!(spec.mission.plant.payload_mass, 0.03);
        assert_eq!(spec.controller.constraints.rates.upper[0], 1.0);
        assert_eq!(spec.controller.constraints.rates.upper[1], f64::INFINITY);
        assert!(!spec.controller.constraints.outputs.soft);
        assert_eq!(spec.controller.constraints.outputs.upper[0], 1.0, "unmentioned sides keep the preset");
        assert_eq!(spec.controller.penalty.quadratic, SoftPenalty::default().quadratic);
        assert_eq!(spec.mission.metrics.r, spec.controller.r, "metrics.r follows the controller");
        assert_eq!(spec.mission.metrics.output_bounds[2], Some((f64::NEG_INFINITY, 3.0)));
        assert_eq!(spec.mission.wind.gust_time_constant, 0.5);
        let again = parse_mission(&render_mission(&spec)).unwrap();
        assert_eq!(again, spec);
        // Trajectory references too.
        let text =
            r#"{"reference": {"trajectory": {"dt": 0.5, "samples": [[0,0,0,0,0,0,0,0],[1,1,1,0,0,0,0,0]]}}}"#;
        let spec = parse_mission(text).unwrap();
        assert_eq!(parse_mission(&render_mission(&spec)).unwrap(), spec);
    }

    #[test]
    fn the_scenario_defaults_to_a_longer_cable_and_factors_of_one_switch_it_off() {
        let spec = parse_mission("{}").unwrap();
        assert_eq!(spec.controller.scenario, Some(crate::mpc::DEFAULT_SCENARIO));
        let v: serde_json::Value = serde_json::from_str(&render_mission(&spec)).unwrap();
        assert_eq!(v["controller"]["scenario"], serde_json::json!({"cable_length": 1.4, "payload_mass": 1.0}));
        let off = parse_mission(r#"{"controller": {"scenario": {"cable_length": 1, "payload_mass": 1}}}"#).unwrap();
        assert_eq!(off.controller.scenario, None);
        assert_eq!(parse_mission(&render_mission(&off)).unwrap(), off, "an absent scenario round-trips");
        // The paper preset has none; a given factor starts from 1 for the other one.
        let paper = parse_mission(r#"{"controller": {"preset": "paper", "scenario": {"payload_mass": 1.5}}}"#).unwrap();
        assert_eq!(paper.controller.scenario, Some(Scenario { cable_length: 1.0, payload_mass: 1.5 }));
        assert_eq!(path(r#"{"controller": {"scenario": {"cable_length": 0}}}"#), "controller.scenario.cable_length");
        assert_eq!(path(r#"{"controller": {"scenario": {"payload_mass": 9}}}"#), "controller.scenario.payload_mass");
        // An unknown field is named by its own path.
        assert_eq!(path(r#"{"controller": {"scenario": {"length": 1.2}}}"#), "controller.scenario.length");
    }

    #[test]
    fn the_torque_adaptation_is_on_by_default_off_in_the_paper_preset_and_named_when_wrong() {
        let spec = parse_mission("{}").unwrap();
        assert_eq!(spec.controller.torque_adaptation, Some(crate::mpc::DEFAULT_TORQUE_ADAPTATION));
        let v: serde_json::Value = serde_json::from_str(&render_mission(&spec)).unwrap();
        assert_eq!(v["controller"]["torque_adaptation"], serde_json::json!({"enabled": true, "prior": 0.03, "forgetting": 0.99}));
        let off = parse_mission(r#"{"controller": {"torque_adaptation": {"enabled": false}}}"#).unwrap();
        assert_eq!(off.controller.torque_adaptation, None);
        assert_eq!(parse_mission(&render_mission(&off)).unwrap(), off, "off round-trips");
        let paper = parse_mission(r#"{"controller": {"preset": "paper"}}"#).unwrap();
        assert_eq!(paper.controller.torque_adaptation, None);
        // A value given switches it on, in the paper preset and with the independent model too.
        let on = parse_mission(r#"{"controller": {"preset": "paper", "torque_adaptation": {"prior": 0.1}}}"#).unwrap();
        assert_eq!(on.controller.torque_adaptation, Some(crate::mpc::TorqueAdaptation { prior: 0.1, forgetting: 0.99 }));
        assert!(on.controller.adapts_torques());
        assert_eq!(parse_mission(&render_mission(&on)).unwrap(), on, "round-trips");
        let im = parse_mission(r#"{"controller": {"estimator": "independent-model"}}"#).unwrap();
        assert_eq!(im.controller.torque_adaptation, None, "dropped with the independent model");
        assert_eq!(path(r#"{"controller": {"torque_adaptation": {"prior": -1}}}"#), "controller.torque_adaptation.prior");
        assert_eq!(path(r#"{"controller": {"torque_adaptation": {"forgetting": 2}}}"#), "controller.torque_adaptation.forgetting");
        assert_eq!(path(r#"{"controller": {"torque_adaptation": {"gain": 1}}}"#), "controller.torque_adaptation.gain");
        assert_eq!(path(r#"{"controller": {"torque_adaptation": true}}"#), "controller.torque_adaptation");
    }

    #[test]
    fn the_filter_s_cable_bank_defaults_to_two_further_cables_and_names_a_bad_factor() {
        let spec = parse_mission("{}").unwrap();
        assert_eq!(spec.controller.kalman.cable_bank.factors(), crate::mpc::DEFAULT_CABLE_BANK);
        let v: serde_json::Value = serde_json::from_str(&render_mission(&spec)).unwrap();
        assert_eq!(v["controller"]["kalman"]["cable_bank"], serde_json::json!([0.6, 1.5]));
        for off in [r#"{"controller": {"kalman": {"cable_bank": []}}}"#, r#"{"controller": {"kalman": {"cable_bank": [1]}}}"#] {
            let off = parse_mission(off).unwrap();
            assert_eq!(off.controller.bank_models(), Vec::<f64>::new(), "{off:?}");
            assert_eq!(parse_mission(&render_mission(&off)).unwrap(), off, "round-trips");
        }
        let paper = parse_mission(r#"{"controller": {"preset": "paper", "estimator": "kalman"}}"#).unwrap();
        assert!(paper.controller.kalman.cable_bank.factors().is_empty(), "the paper preset runs one filter");
        assert_eq!(path(r#"{"controller": {"kalman": {"cable_bank": [0.6, 0.1]}}}"#), "controller.kalman.cable_bank[1]");
        assert_eq!(path(r#"{"controller": {"kalman": {"cable_bank": [0.5, 0.6, 0.7, 1.4, 2]}}}"#), "controller.kalman.cable_bank");
        assert_eq!(path(r#"{"controller": {"kalman": {"cable_bank": 0.6}}}"#), "controller.kalman.cable_bank");
    }

    #[test]
    fn a_session_config_is_checked_one_way_for_both_transports() {
        let doc = ControllerDoc::default();
        let c = session_config(&doc, None, None).unwrap();
        assert_eq!(c, crate::service::SessionConfig::default());
        let c = session_config(&doc, Some(&[1.0, 2.0, 3.0, 0.0, 0.0, 0.0, 0.0, 0.0]), Some(2500.0)).unwrap();
        assert_eq!(c.reference[2], 3.0);
        assert_eq!(c.deadline, Some(std::time::Duration::from_micros(2500)));
        assert_eq!(session_config(&doc, Some(&[1.0; 3]), None).unwrap_err().path, "reference");
        for us in [0.0, -5.0, 4e9, f64::NAN, f64::INFINITY] {
            let e = session_config(&doc, None, Some(us)).unwrap_err();
            assert_eq!(e.path, "deadline_us", "{us}");
        }
        assert!(session_config(&doc, None, Some(MAX_DEADLINE_US)).is_ok());
        let bad = ControllerDoc { q: Some(vec![1.0; 3]), ..ControllerDoc::default() };
        assert_eq!(session_config(&bad, None, None).unwrap_err().path, "controller.q");
    }

    #[test]
    fn setting_only_the_plant_means_no_mismatch() {
        let spec = parse_mission(r#"{"plant": {"payload_mass": 0.1}}"#).unwrap();
        assert_eq!(spec.controller.params, spec.mission.plant);
        // The default thrust bound follows the heavier system.
        assert!((spec.controller.constraints.inputs.upper[0] - 2.0 * 0.5 * 9.8).abs() < 1e-12);
        let spec = parse_mission(r#"{"controller": {"params": {"payload_mass": 0.1}}}"#).unwrap();
        assert_ne!(spec.controller.params, spec.mission.plant);
        let v: serde_json::Value = serde_json::from_str(&render_mission(&spec)).unwrap();
        assert_eq!(v["controller"]["params"]["payload_mass"], 0.1);
    }

    #[test]
    fn unknown_fields_are_named() {
        let e = err(r#"{"controler": {}}"#);
        assert_eq!(e.path, "controler");
        assert!(e.message.contains("unknown field `controler`"), "{e}");
        assert_eq!(path(r#"{"controller": {"horizon": 3}}"#), "controller.horizon");
        assert_eq!(
            path(r#"{"controller": {"constraints": {"outputs": {"hard": true}}}}"#),
            "controller.constraints.outputs.hard"
        );
        assert_eq!(
            path(r#"{"reference": {"waypoints": [{"t": 0, "y": [0,0,0,0,0,0,0,0], "z": 1}]}}"#),
            "reference.waypoints[0].z"
        );
    }

    #[test]
    fn wrong_types_are_named() {
        let e = err(r#"{"controller": {"ny": "x"}}"#);
        assert_eq!(e.to_string(), r#"controller.ny: invalid type: string "x", expected usize"#);
        assert_eq!(path(r#"{"controller": {"q": [1, 1, "a", 1, 1, 1, 1, 1]}}"#), "controller.q[2]");
        assert_eq!(path(r#"{"duration": "long"}"#), "duration");
        assert_eq!(path(r#"{"record_every": 1.5}"#), "record_every");
        assert_eq!(path(r#"{"seed": -1}"#), "seed");
        let e = err("[]");
        assert_eq!(e.path, "mission");
        assert_eq!(e.message, "invalid type: sequence, expected an object");
        // Objects never decode from arrays (serde's derive would read fields by position).
        assert_eq!(path("[null, null, null, null, null, null, null, null, null, null, null]"), "mission");
        assert_eq!(path(r#"{"wind": [[1, 0, 0], null, 2]}"#), "wind");
        assert_eq!(path(r#"{"controller": {"penalty": [1, 2]}}"#), "controller.penalty");
        assert_eq!(
            path(r#"{"reference": {"waypoints": [[0, [0,0,0,0,0,0,0,0]]]}}"#),
            "reference.waypoints[0]"
        );
        assert_eq!(path(r#"{"reference": {"trajectory": [0, 1, []]}}"#), "reference.trajectory");
        let e = err(r#"{"controller": {"ny": }}"#);
        assert_eq!(e.path, "controller.ny");
        assert!(e.message.contains("line 1"), "syntax errors keep their position: {e}");
        assert_eq!(path(r#"{} {}"#), "mission");
        // A missing field is named itself (a_missing_field_is_named_itself_not_its_parent).
        assert_eq!(path(r#"{"reference": {"waypoints": [{"t": 0}]}}"#), "reference.waypoints[0].y");
    }

    #[test]
    fn wrong_vector_lengths_are_named() {
        let e = err(r#"{"controller": {"q": [1, 2, 3]}}"#);
        assert_eq!(e.path, "controller.q");
        assert!(e.message.contains("expected 8 numbers") && e.message.contains("got 3 numbers"), "{e}");
        assert_eq!(path(r#"{"controller": {"r": [1, 2, 3, 4, 5]}}"#), "controller.r");
        assert_eq!(path(r#"{"initial_state": [0, 0]}"#), "initial_state");
        assert_eq!(path(r#"{"reference": {"setpoint": [1, 2, 3]}}"#), "reference.setpoint");
        assert_eq!(
            path(r#"{"reference": {"waypoints": [{"t": 0, "y": [0,0,0,0,0,0,0,0]}, {"t": 1, "y": [1]}]}}"#),
            "reference.waypoints[1].y"
        );
        assert_eq!(
            path(r#"{"reference": {"trajectory": {"dt": 1, "samples": [[1]]}}}"#),
            "reference.trajectory.samples[0]"
        );
        assert_eq!(path(r#"{"wind": {"force": [1, 2]}}"#), "wind.force");
        assert_eq!(path(r#"{"noise": {"velocities": [0]}}"#), "noise.velocities");
        assert_eq!(path(r#"{"metrics": {"output_bounds": [null]}}"#), "metrics.output_bounds");
        assert_eq!(
            path(r#"{"metrics": {"output_bounds": [null, [1], null, null, null, null, null, null]}}"#),
            "metrics.output_bounds[1]"
        );
        assert_eq!(
            path(r#"{"controller": {"constraints": {"inputs": {"upper": [1, 2]}}}}"#),
            "controller.constraints.inputs.upper"
        );
    }

    #[test]
    fn lower_above_upper_names_the_side_given() {
        let e = err(
            r#"{"controller": {"constraints": {"outputs": {"upper": [1, 2, 3, null, null, null, -0.2, 0.1745]}}}}"#,
        );
        assert_eq!(e.path.indexed(), "controller.constraints.outputs.upper[6]");
        assert!(e.message.contains("lower -0.1047 > upper -0.2"), "{e}");
        assert_eq!(
            path(
                r#"{"controller": {"constraints": {"rates": {"lower": [1, null, null, null], "upper": [0, null, null, null]}}}}"#
            ),
            "controller.constraints.rates.lower[0]"
        );
        assert_eq!(
            path(r#"{"metrics": {"output_bounds": [[2, 1], null, null, null, null, null, null, null]}}"#),
            "metrics.output_bounds[0]"
        );
    }

    #[test]
    fn a_missing_field_is_named_itself_not_its_parent() {
        // serde says "missing field `y`" at `reference.waypoints[0]`; every transport and the
        // CLI name the field itself.
        let e = err(r#"{"reference": {"waypoints": [{"t": 0}]}}"#);
        assert_eq!(e.path.indexed(), "reference.waypoints[0].y");
        assert_eq!(e.message, "expected the required field `y`, got none");
        // Other decode errors keep their path and drop serde's position.
        let e = err(r#"{"duration": "long"}"#);
        assert_eq!(e.path, "duration");
        assert!(!e.message.contains("line"), "{e}");
    }

    #[test]
    fn invalid_values_are_named_by_their_json_path() {
        let e = err(r#"{"plant": {"cable_length": -0.35}}"#);
        assert_eq!(e.path, "plant.cable_length");
        assert!(e.message.contains("> 0") && e.message.contains("-0.35"), "{e}");
        assert_eq!(path(r#"{"controller": {"params": {"ix": 0}}}"#), "controller.params.ix");
        let e = err(r#"{"controller": {"ny": 2, "nu": 3}}"#);
        assert_eq!(e.path, "controller.nu");
        assert!(e.message.contains("1 ..= ny (2)"), "{e}");
        assert_eq!(path(r#"{"controller": {"ny": 500}}"#), "controller.ny");
        assert_eq!(path(r#"{"controller": {"ts": 0.1005}}"#), "controller.ts");
        assert_eq!(path(r#"{"controller": {"ts": 0}}"#), "controller.ts");
        assert_eq!(path(r#"{"controller": {"q": [1, 1, 1, -1, 1, 1, 1, 1]}}"#), "controller.q[3]");
        assert_eq!(path(r#"{"controller": {"r": [1, 0, 1, 1]}}"#), "controller.r[1]");
        assert_eq!(
            path(r#"{"controller": {"tightening": [0, 0, 0, 0, 0, 0, 1, 0]}}"#),
            "controller.tightening[6]"
        );
        assert_eq!(path(r#"{"controller": {"penalty": {"linear": 0}}}"#), "controller.penalty.linear");
        assert_eq!(
            path(r#"{"controller": {"kalman": {"measurement": -1}}}"#),
            "controller.kalman.measurement"
        );
        assert_eq!(path(r#"{"controller": {"max_iter": 0}}"#), "controller.max_iter");
        let e = err(&format!(r#"{{"duration": {}, "dt": 1e-3}}"#, MAX_STEPS as f64 * 1e-3 * 2.0));
        assert_eq!(e.path, "duration");
        assert!(e.message.contains("100000000"), "{e}");
        assert_eq!(path(r#"{"dt": 0}"#), "dt");
        assert_eq!(path(r#"{"record_every": 0}"#), "record_every");
        assert_eq!(path(r#"{"reference": {"waypoints": []}}"#), "reference.waypoints");
        assert_eq!(
            path(
                r#"{"reference": {"waypoints": [{"t": 1, "y": [0,0,0,0,0,0,0,0]}, {"t": 0, "y": [0,0,0,0,0,0,0,0]}]}}"#
            ),
            "reference.waypoints[1].t"
        );
        assert_eq!(
            path(r#"{"reference": {"trajectory": {"dt": 0, "samples": [[0,0,0,0,0,0,0,0]]}}}"#),
            "reference.trajectory.dt"
        );
        assert_eq!(
            path(r#"{"reference": {"trajectory": {"dt": 1, "samples": []}}}"#),
            "reference.trajectory.samples"
        );
        assert_eq!(path(r#"{"wind": {"gust_std": [0, -1, 0]}}"#), "wind.gust_std[1]");
        assert_eq!(path(r#"{"wind": {"gust_tau": 0}}"#), "wind.gust_tau");
        assert_eq!(path(r#"{"noise": {"outputs": [0, 0, 0, 0, 0, 0, -1, 0]}}"#), "noise.outputs[6]");
        // The robustness fields, named by their JSON paths.
        assert_eq!(path(r#"{"noise": {"bias": [0, 0, 0, 1e400, 0, 0, 0, 0]}}"#), "noise.bias[3]");
        assert_eq!(path(r#"{"wind": {"payload_force": [1e400, 0, 0]}}"#), "wind.payload_force[0]");
        assert_eq!(path(r#"{"wind": {"ramp": -1}}"#), "wind.ramp");
        assert_eq!(path(r#"{"wind": {"velocity": [0, 0, 1e400], "drag": [1, 0]}}"#), "wind.velocity[2]");
        assert_eq!(path(r#"{"wind": {"drag": [0, -1]}}"#), "wind.drag[1]");
        assert_eq!(path(r#"{"wind": {"velocity": [1, 0, 0]}}"#), "wind.drag");
        assert_eq!(path(r#"{"wind": {"dryden": {"length": [1, 1, -1]}, "drag": [1, 0]}}"#), "wind.dryden.length[2]");
        assert_eq!(path(r#"{"wind": {"dryden": {"sigma": [0, -1, 0]}, "drag": [1, 0]}}"#), "wind.dryden.sigma[1]");
        assert_eq!(path(r#"{"wind": {"dryden": {"airspeed": 0}}}"#), "wind.dryden.airspeed");
        assert_eq!(path(r#"{"actuator_lag": [0, 0, -1, 0]}"#), "actuator_lag[2]");
        assert_eq!(path(r#"{"divergence_margin": 0}"#), "divergence_margin");
        assert_eq!(path(r#"{"controller": {"penalty": {"scale": [1, 0, 1, 1, 1, 1, 1, 1]}}}"#), "controller.penalty.scale[1]");
        assert_eq!(
            path(r#"{"controller": {"kalman": {"disturbance_scale": [-1, 1, 1, 1, 1, 1, 1, 1]}}}"#),
            "controller.kalman.disturbance_scale[0]"
        );
        assert_eq!(path(r#"{"controller": {"kalman": {"prediction": "exact"}}}"#), "controller.kalman.prediction");
        assert_eq!(path(r#"{"controller": {"kalman": {"noise_reference": [0, 0, -1]}}}"#), "controller.kalman.noise_reference[2]");
        assert_eq!(path(r#"{"controller": {"kalman": {"noise_reference": [0, 0]}}}"#), "controller.kalman.noise_reference");
        assert_eq!(path(r#"{"controller": {"kalman": {"estimate_noise": 1}}}"#), "controller.kalman.estimate_noise");
        assert!(!parse_mission(r#"{"controller": {"kalman": {"estimate_noise": false}}}"#).unwrap().controller.kalman.estimate_noise);
        assert_eq!(path(r#"{"metrics": {"q": [0, 0, -1, 0, 0, 0, 0, 0]}}"#), "metrics.q[2]");
        assert_eq!(path(r#"{"metrics": {"r": [0, 0, 0, -1]}}"#), "metrics.r[3]");
        assert_eq!(path(r#"{"metrics": {"settling_band": 0}}"#), "metrics.settling_band");
    }

    #[test]
    fn unknown_enum_names_are_named() {
        let e = err(r#"{"controller": {"kind": "pid"}}"#);
        assert_eq!(e.path, "controller.kind");
        assert!(
            e.message.contains("unknown variant `pid`") && e.message.contains("`mpc-unconstrained`"),
            "{e}"
        );
        assert_eq!(path(r#"{"controller": {"estimator": "luenberger"}}"#), "controller.estimator");
        assert_eq!(path(r#"{"controller": {"solver": "osqp"}}"#), "controller.solver");
        assert_eq!(path(r#"{"controller": {"preset": "fast"}}"#), "controller.preset");
        assert_eq!(path(r#"{"controller": {"coefficients": "printed"}}"#), "controller.coefficients");
    }

    #[test]
    fn enum_names_are_the_domain_names_both_ways() {
        for name in ControllerKind::NAMES {
            let doc: ControllerDoc = serde_json::from_value(serde_json::json!({ "kind": name })).unwrap();
            assert_eq!(doc.kind.map(ControllerKind::name), Some(*name));
            assert_eq!(serde_json::to_value(&doc).unwrap()["kind"], *name);
        }
        for name in EstimatorKind::NAMES {
            let doc: ControllerDoc = serde_json::from_value(serde_json::json!({ "estimator": name })).unwrap();
            assert_eq!(serde_json::to_value(&doc).unwrap()["estimator"], *name);
        }
        let text = render_mission(&MissionSpec::paper());
        let v: serde_json::Value = serde_json::from_str(&text).unwrap();
        assert_eq!(v["controller"]["solver"], "auto");
        assert_eq!(v["controller"]["coefficients"], "derived");
        assert_eq!(v["controller"]["kalman"]["prediction"], "nonlinear");
        assert!(v["controller"].get("preset").is_none(), "the preset is never written");
    }

    #[test]
    fn reference_must_be_exactly_one_kind() {
        let e = err(
            r#"{"reference": {"setpoint": [0,0,0,0,0,0,0,0], "waypoints": [{"t": 0, "y": [0,0,0,0,0,0,0,0]}]}}"#,
        );
        assert_eq!(e.path, "reference");
        assert!(
            e.message.contains("exactly one of") && e.message.contains("got setpoint and waypoints"),
            "{e}"
        );
        assert!(err(r#"{"reference": {}}"#).message.contains("got none"));
    }

    #[test]
    fn presets_are_the_base() {
        let spec = parse_mission(r#"{"controller": {"preset": "paper"}}"#).unwrap();
        assert_eq!(spec.controller, Settings::paper());
        let spec = parse_mission(r#"{"controller": {"preset": "paper", "ny": 20}}"#).unwrap();
        assert_eq!(spec.controller.ny, 20);
        assert_eq!(spec.controller.estimator, EstimatorKind::IndependentModel);
    }

    #[test]
    fn domain_paths_translate_to_json_paths() {
        use crate::model::{Channels::*, FieldPath as P};
        for (domain, json) in [
            (P::new("controller.ny"), "controller.ny"),
            (P::new("controller.q").channel(Outputs, 6), "controller.q[6]"),
            (P::new("controller.r").channel(Inputs, 1), "controller.r[1]"),
            (P::new("controller.constraints.states.lower").channel(States, 15), "controller.constraints.states.lower[15]"),
            (P::new("controller.constraints.rates.upper").channel(Inputs, 3), "controller.constraints.rates.upper[3]"),
            (P::new("initial_state").channel(States, 13), "initial_state[13]"),
            (P::new("reference.setpoint").channel(Outputs, 2), "reference.setpoint[2]"),
            (P::new("reference.waypoints[2].time"), "reference.waypoints[2].t"),
            (P::new("reference.waypoints[0].output").channel(Outputs, 7), "reference.waypoints[0].y[7]"),
            (P::new("reference.samples[4]").channel(Outputs, 0), "reference.trajectory.samples[4][0]"),
            (P::new("reference.t0"), "reference.trajectory.t0"),
            (P::new("wind.mean").channel(Axes, 2), "wind.force[2]"),
            (P::new("wind.payload_mean").channel(Axes, 0), "wind.payload_force[0]"),
            (P::new("wind.drag.payload"), "wind.drag[1]"),
            (P::new("wind.gust_time_constant"), "wind.gust_tau"),
            (P::new("noise.velocity_std").channel(Outputs, 0), "noise.velocities[0]"),
            (P::new("metrics.output_bounds").channel(Outputs, 1), "metrics.output_bounds[1]"),
            (P::new("metrics.r").channel(Inputs, 3), "metrics.r[3]"),
            (P::new("plant.ip"), "plant.ip"),
            (P::new("something.new"), "something.new"),
        ] {
            assert_eq!(json_path(&domain).indexed(), json, "{domain}");
        }
    }
}
