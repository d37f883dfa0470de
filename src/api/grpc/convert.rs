//! Conversions between the protobuf messages and the domain: requests into validated domain inputs, results into replies.
//!
//! The controller configuration goes through the mission JSON's [`ControllerDoc`], so gRPC and
//! the JSON documents share one set of defaults and one validation: an unset field (or an
//! empty string or list) keeps the preset's value; `-inf` / `+inf` bounds are "unbounded on
//! that side"; NaN anywhere is refused, naming the field.

use std::collections::HashMap;
use std::str::FromStr;

use crate::doc::{
    BoundsDoc, ConstraintsDoc, ControllerDoc, KalmanDoc, ParamsDoc, PenaltyDoc, ResultDoc, ScenarioDoc, TorqueAdaptationDoc,
};
use crate::model::{FieldPath, UnknownName, NY};
use crate::mpc::Settings;
use crate::service::{SessionConfig, SessionInfo, StepBoundValues, StepBounds, StepInput, StepReference, StepReply};
use crate::sim::{Metrics, MissionResult, Termination};

use super::pb;
use super::status::Fault;

// ---------------------------------------------------------------------------------------------
// Requests
// ---------------------------------------------------------------------------------------------

/// A kind enum by its name (`"mpc-unconstrained"`), through the enum's own `FromStr` as the
/// mission JSON reads it; an unset or empty string keeps the default.
fn enum_name<T: FromStr<Err = UnknownName>>(field: &'static str, v: &Option<String>) -> Result<Option<T>, Fault> {
    match v.as_deref() {
        None | Some("") => Ok(None),
        Some(s) => s.parse().map(Some).map_err(|e: UnknownName| Fault::invalid(field, e.to_string())),
    }
}

/// An optional list: empty means "not given".
fn list(v: Vec<f64>) -> Option<Vec<f64>> {
    (!v.is_empty()).then_some(v)
}

/// One side of a bounds message: empty keeps the preset's; NaN and the infinity pointing the
/// wrong way (a lower bound of +inf, an upper bound of -inf) are refused, naming the entry.
fn side(path: FieldPath, v: &[f64], lower: bool) -> Result<Option<Vec<Option<f64>>>, Fault> {
    if v.is_empty() {
        return Ok(None);
    }
    for (i, &x) in v.iter().enumerate() {
        let wrong_infinity = if lower { x == f64::INFINITY } else { x == f64::NEG_INFINITY };
        if x.is_nan() || wrong_infinity {
            let expected =
                if lower { "a number or -inf (unbounded)" } else { "a number or +inf (unbounded)" };
            return Err(Fault::invalid(path.index(i), format!("expected {expected}, got {x}")));
        }
    }
    // An infinite bound is the same as no bound: the domain stores "unbounded" as ±inf.
    Ok(Some(v.iter().map(|&x| x.is_finite().then_some(x)).collect()))
}

fn bounds(path: &'static str, b: &Option<pb::Bounds>) -> Result<Option<BoundsDoc>, Fault> {
    let Some(b) = b else { return Ok(None) };
    Ok(Some(BoundsDoc {
        lower: side(FieldPath::new(path).key("lower"), &b.lower, true)?,
        upper: side(FieldPath::new(path).key("upper"), &b.upper, false)?,
        soft: b.soft,
    }))
}

fn params(p: &pb::PhysicalParams) -> ParamsDoc {
    ParamsDoc {
        quad_mass: p.quad_mass,
        payload_mass: p.payload_mass,
        arm_length: p.arm_length,
        cable_length: p.cable_length,
        gravity: p.gravity,
        ix: p.ix,
        iy: p.iy,
        iz: p.iz,
        ip: p.ip,
    }
}

/// The controller document a `ControllerConfig` describes (names as in the mission JSON, so
/// the document's errors already carry the request's paths, `controller.…`).
pub(crate) fn controller_doc(c: pb::ControllerConfig) -> Result<ControllerDoc, Fault> {
    let constraints = match &c.constraints {
        None => None,
        Some(k) => Some(ConstraintsDoc {
            outputs: bounds("controller.constraints.outputs", &k.outputs)?,
            states: bounds("controller.constraints.states", &k.states)?,
            inputs: bounds("controller.constraints.inputs", &k.inputs)?,
            rates: bounds("controller.constraints.rates", &k.rates)?,
        }),
    };
    Ok(ControllerDoc {
        preset: enum_name("controller.preset", &c.preset)?,
        kind: enum_name("controller.kind", &c.kind)?,
        estimator: enum_name("controller.estimator", &c.estimator)?,
        solver: enum_name("controller.solver", &c.solver)?,
        ts: c.ts,
        ny: c.ny.map(|v| v as usize),
        nu: c.nu.map(|v| v as usize),
        q: list(c.q),
        r: list(c.r),
        params: c.params.as_ref().map(params),
        coefficients: enum_name("controller.coefficients", &c.coefficients)?,
        constraints,
        tightening: list(c.tightening),
        actuator_lag: list(c.actuator_lag),
        penalty: c.penalty.map(|s| PenaltyDoc {
            linear: s.linear,
            quadratic: s.quadratic,
            scale: list(s.scale),
        }),
        scenario: c.scenario.map(|s| ScenarioDoc {
            cable_length: s.cable_length,
            payload_mass: s.payload_mass,
        }),
        torque_adaptation: c.torque_adaptation.map(|t| TorqueAdaptationDoc {
            enabled: t.enabled,
            prior: t.prior,
            forgetting: t.forgetting,
        }),
        kalman: match c.kalman {
            None => None,
            Some(k) => Some(KalmanDoc {
                process: k.process,
                identity: k.identity,
                measurement: k.measurement,
                noise_std: list(k.noise_std),
                disturbance_states: k.disturbance_states,
                disturbance: k.disturbance,
                disturbance_scale: list(k.disturbance_scale),
                noise_reference: list(k.noise_reference),
                initial_disturbance: list(k.initial_disturbance),
                estimate_noise: k.estimate_noise,
                prediction: enum_name("controller.kalman.prediction", &k.prediction)?,
                cable_bank: list(k.cable_bank),
            }),
        },
        max_iter: c.max_iter,
        saturate_baselines: c.saturate_baselines,
    })
}

/// The session a `CreateSessionRequest` asks for; the settings are checked again (fully) when
/// the session builds its controller.
pub(crate) fn session_config(req: pb::CreateSessionRequest) -> Result<SessionConfig, Fault> {
    let doc = controller_doc(req.controller.unwrap_or_default())?;
    // An empty repeated field is the proto's "absent".
    let reference = (!req.reference.is_empty()).then_some(req.reference.as_slice());
    crate::doc::session_config(&doc, reference, req.deadline_us).map_err(Fault::from_input)
}

/// The step a `StepRequest` carries (vectors checked by the service, which names them).
pub(crate) fn step_input(req: pb::StepRequest) -> Result<(String, StepInput), Fault> {
    let reference = match req.reference.and_then(|r| r.kind) {
        None => None,
        Some(pb::reference::Kind::Setpoint(s)) => Some(StepReference::Setpoint(s.values)),
        Some(pb::reference::Kind::Preview(p)) => {
            // Only the flattening is this transport's to check; the row count (an empty
            // preview included) is the service's, as on REST.
            if p.values.len() % NY != 0 {
                return Err(Fault::invalid(
                    "reference.preview",
                    format!("expected rows of {NY} outputs (a multiple of {NY} values), got {} values", p.values.len()),
                ));
            }
            Some(StepReference::Preview(p.values.chunks(NY).map(<[f64]>::to_vec).collect()))
        }
    };
    let values = |rows: Vec<pb::BoundValues>| {
        // NaN is the proto's null: keep the session's bound.
        let side = |v: Vec<f64>| v.into_iter().map(|x| (!x.is_nan()).then_some(x)).collect();
        rows.into_iter().map(|b| StepBoundValues { lower: side(b.lower), upper: side(b.upper) }).collect()
    };
    let bounds = req.bounds.map(|b| StepBounds { outputs: values(b.outputs), states: values(b.states), inputs: values(b.inputs) });
    let input = StepInput { k: req.k, outputs: req.outputs, state: list(req.state), reference, bounds };
    Ok((req.session_id, input))
}

// ---------------------------------------------------------------------------------------------
// Replies
// ---------------------------------------------------------------------------------------------

/// The effective controller settings of a session as the mission JSON's `controller` object,
/// every field written out (as the REST API shows them).
fn controller_json(settings: &Settings) -> String {
    serde_json::to_string(&ControllerDoc::complete(settings)).unwrap_or_else(|e| {
        tracing::error!(error = %e, "serializing a controller document");
        String::new()
    })
}

pub(crate) fn session_info(s: SessionInfo) -> pb::SessionInfo {
    let settings = &s.settings;
    pb::SessionInfo {
        id: s.id.clone(),
        next_k: s.next_k,
        idle_s: s.idle.as_secs_f64(),
        kind: settings.kind.name().into(),
        estimator: settings.estimator.name().into(),
        ts: settings.ts,
        ny: settings.ny as u32,
        nu: settings.nu as u32,
        reference: s.reference.iter().copied().collect(),
        deadline_us: s.deadline.map(|d| d.as_secs_f64() * 1e6),
        last_status: s.last_status.map(|st| st.label().to_string()).unwrap_or_default(),
        controller_json: controller_json(settings),
        // Only the CreateSession reply carries the secret; the server does not keep it.
        secret: String::new(),
    }
}

pub(crate) fn step_reply(r: &StepReply) -> pb::StepReply {
    let d = &r.diagnostics;
    pb::StepReply {
        k: r.k,
        u: r.u.iter().copied().collect(),
        body_torques: r.body_torques.to_vec(),
        status: r.status.label().into(),
        d_hat: d.d_hat.iter().copied().collect(),
        path: d.path.label().into(),
        iterations: d.iterations,
        solve_time_us: d.solve_time_us,
        active_constraints: d.active.clone(),
        slacks: d.slacks.iter().cloned().collect::<HashMap<_, _>>(),
        du: d.du.iter().copied().collect(),
        error_code: None,
        error: Vec::new(),
        model_in_use: u32::try_from(d.model_in_use).unwrap_or(u32::MAX),
        model_weights: d.model_weights.clone(),
        torque_gain: d.torque_gain.to_vec(),
        learnt_noise: d.learnt_noise.to_vec(),
    }
}

fn metrics(m: &Metrics) -> pb::Metrics {
    let settled = |t: Option<f64>| t.unwrap_or(-1.0);
    let s = &m.solver;
    pb::Metrics {
        cost: m.cost,
        max_alpha: m.max_swing.alpha,
        max_beta: m.max_swing.beta,
        settling_x: settled(m.settling_time.x),
        settling_y: settled(m.settling_time.y),
        settling_z: settled(m.settling_time.z),
        settling_alpha: settled(m.settling_time.alpha),
        settling_beta: settled(m.settling_time.beta),
        overshoot_x: m.overshoot.x,
        overshoot_y: m.overshoot.y,
        overshoot_z: m.overshoot.z,
        violation_max: m.constraint_violation.max,
        violation_integral: m.constraint_violation.integral,
        status_counts: s.status_counts.iter().map(|(k, &v)| (k.clone(), v as u64)).collect(),
        solve_time_p50_us: s.solve_time_p50_us,
        solve_time_p99_us: s.solve_time_p99_us,
        solve_time_max_us: s.solve_time_max_us,
    }
}

/// The reply for a flown mission; with `trajectory`, also the decimated trajectory and the
/// full result JSON (as the REST API gives it). CPU work proportional to the trajectory: call
/// it off the async runtime for long missions.
pub(crate) fn mission_result(
    spec_labels: (crate::mpc::ControllerKind, crate::mpc::EstimatorKind),
    r: &MissionResult,
    trajectory: bool,
) -> pb::MissionResult {
    let (termination, message) = match &r.termination {
        Termination::Completed => ("completed", String::new()),
        Termination::PlantError(m) => ("plant-error", m.clone()),
        Termination::PolicyError(m) => ("policy-error", m.clone()),
        Termination::Diverged(m) => ("diverged", m.clone()),
    };
    let mut out = pb::MissionResult {
        termination: termination.into(),
        termination_message: message,
        end_time: r.end_time,
        metrics: Some(metrics(&r.metrics)),
        ..Default::default()
    };
    if trajectory {
        let tr = &r.trajectory;
        out.t = tr.t.clone();
        out.outputs = tr.outputs.iter().flat_map(|v| v.iter().copied()).collect();
        out.inputs = tr.inputs.iter().flat_map(|v| v.iter().copied()).collect();
        let doc = ResultDoc::new(spec_labels.0, spec_labels.1, r);
        out.result_json = serde_json::to_string(&doc).unwrap_or_else(|e| {
            tracing::error!(error = %e, "serializing a result document");
            String::new()
        });
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn empty_config_is_the_tuned_preset() {
        let c = session_config(pb::CreateSessionRequest::default()).unwrap();
        assert_eq!(c, SessionConfig::default());
    }

    #[test]
    fn infinite_bounds_are_unbounded_and_nan_is_named() {
        let mut cfg = pb::ControllerConfig {
            constraints: Some(pb::Constraints {
                rates: Some(pb::Bounds {
                    lower: vec![f64::NEG_INFINITY; 4],
                    upper: vec![1.0, f64::INFINITY, 1.0, 1.0],
                    soft: None,
                }),
                ..Default::default()
            }),
            ..Default::default()
        };
        let s = controller_doc(cfg.clone()).unwrap().to_settings(&crate::model::Params::default()).unwrap();
        assert_eq!(s.constraints.rates.upper[0], 1.0);
        assert_eq!(s.constraints.rates.upper[1], f64::INFINITY);
        assert_eq!(s.constraints.rates.lower[2], f64::NEG_INFINITY);
        cfg.constraints.as_mut().unwrap().rates.as_mut().unwrap().upper[2] = f64::NAN;
        assert_eq!(controller_doc(cfg).unwrap_err().field, "controller.constraints.rates.upper[2]");
    }
}
