//! Field paths of the documents: the error that names one, the vectors checked against one, and the translation from the domain's dotted names.

use thiserror::Error;

use crate::model::{ModelError, INPUT_NAMES, NU, NY, OUTPUT_NAMES, STATE_NAMES};
use crate::service::ServiceError;

/// A mission document that cannot be used: where (a JSON path from the document's root, or
/// `mission` for the document itself) and why (expected versus got).
#[derive(Debug, Clone, PartialEq, Eq, Error)]
#[error("{path}: {message}")]
pub struct InputError {
    /// Dotted JSON path, e.g. `controller.ny` or `controller.q[3]`.
    pub path: String,
    /// What is wrong.
    pub message: String,
}

impl InputError {
    pub(crate) fn new(path: impl Into<String>, message: impl Into<String>) -> Self {
        Self { path: path.into(), message: message.into() }
    }

    pub(crate) fn expected(
        path: impl Into<String>,
        expected: impl std::fmt::Display,
        got: impl std::fmt::Display,
    ) -> Self {
        Self::new(path, format!("expected {expected}, got {got}"))
    }
}

impl From<ServiceError> for InputError {
    fn from(e: ServiceError) -> Self {
        let field = e.field();
        let path = if field.is_empty() { "mission".to_string() } else { json_path(&field) };
        Self::new(path, e.reason())
    }
}

/// A vector of exactly `N` numbers.
pub(super) fn fixed<const N: usize>(path: &str, v: &[f64], what: &str) -> Result<[f64; N], InputError> {
    <[f64; N]>::try_from(v).map_err(|_| {
        InputError::expected(path, format!("{N} numbers ({what})"), format!("{} numbers", v.len()))
    })
}

pub(super) fn outputs_of(path: &str, v: &[f64]) -> Result<[f64; NY], InputError> {
    fixed::<NY>(path, v, "x, y, z, psi, theta, phi, alpha, beta")
}

pub(super) fn inputs_of(path: &str, v: &[f64]) -> Result<[f64; NU], InputError> {
    fixed::<NU>(path, v, "u1, tau_psi, tau_theta, tau_phi")
}

pub(super) fn params_error(prefix: &str, e: ModelError) -> InputError {
    match e {
        ModelError::InvalidParameter { name, value } => {
            InputError::expected(format!("{prefix}.{name}"), "a finite number > 0", value)
        }
        other => InputError::new(prefix, other.to_string()),
    }
}

const AXES: [&str; 3] = ["x", "y", "z"];

/// Translates a dotted domain path (as [`ServiceError::field`] gives it, channels by name) to
/// the JSON path of this document (channels by index, the document's field names). Paths it
/// does not know pass through unchanged.
pub fn json_path(domain: &str) -> String {
    const INDEXED: &[(&str, &str, &[&str])] = &[
        ("controller.q.", "controller.q", &OUTPUT_NAMES),
        ("controller.r.", "controller.r", &INPUT_NAMES),
        (
            "controller.tightening.",
            "controller.tightening",
            &OUTPUT_NAMES,
        ),
        (
            "controller.kalman.noise_std.",
            "controller.kalman.noise_std",
            &OUTPUT_NAMES,
        ),
        (
            "controller.kalman.disturbance_scale.",
            "controller.kalman.disturbance_scale",
            &OUTPUT_NAMES,
        ),
        (
            "controller.penalty.scale.",
            "controller.penalty.scale",
            &OUTPUT_NAMES,
        ),
        (
            "controller.actuator_lag.",
            "controller.actuator_lag",
            &INPUT_NAMES,
        ),
        ("controller.constraints.outputs.upper.", "controller.constraints.outputs.upper", &OUTPUT_NAMES),
        ("controller.constraints.states.upper.", "controller.constraints.states.upper", &STATE_NAMES),
        ("controller.constraints.inputs.upper.", "controller.constraints.inputs.upper", &INPUT_NAMES),
        ("controller.constraints.rates.upper.", "controller.constraints.rates.upper", &INPUT_NAMES),
        (
            "controller.constraints.outputs.",
            "controller.constraints.outputs.lower",
            &OUTPUT_NAMES,
        ),
        (
            "controller.constraints.states.",
            "controller.constraints.states.lower",
            &STATE_NAMES,
        ),
        (
            "controller.constraints.inputs.",
            "controller.constraints.inputs.lower",
            &INPUT_NAMES,
        ),
        (
            "controller.constraints.rates.",
            "controller.constraints.rates.lower",
            &INPUT_NAMES,
        ),
        ("initial_state.", "initial_state", &STATE_NAMES),
        ("reference.setpoint.", "reference.setpoint", &OUTPUT_NAMES),
        ("wind.mean.", "wind.force", &AXES),
        ("wind.payload_mean.", "wind.payload_force", &AXES),
        ("wind.dryden.sigma.", "wind.dryden.sigma", &AXES),
        ("wind.dryden.length.", "wind.dryden.length", &AXES),
        ("wind.velocity.", "wind.velocity", &AXES),
        ("actuator_lag.", "actuator_lag", &INPUT_NAMES),
        ("wind.gust_std.", "wind.gust_std", &AXES),
        ("noise.output_std.", "noise.outputs", &OUTPUT_NAMES),
        ("noise.velocity_std.", "noise.velocities", &OUTPUT_NAMES),
        ("noise.output_bias.", "noise.bias", &OUTPUT_NAMES),
        ("metrics.q.", "metrics.q", &OUTPUT_NAMES),
        ("metrics.r.", "metrics.r", &INPUT_NAMES),
        ("metrics.output_bounds.", "metrics.output_bounds", &OUTPUT_NAMES),
    ];
    for (from, to, names) in INDEXED {
        if let Some(i) = domain.strip_prefix(from).and_then(|rest| names.iter().position(|n| *n == rest)) {
            return format!("{to}[{i}]");
        }
    }
    match domain {
        "wind.gust_time_constant" => return "wind.gust_tau".into(),
        "wind.drag.vehicle" => return "wind.drag[0]".into(),
        "wind.drag.payload" => return "wind.drag[1]".into(),
        "reference.t0" | "reference.dt" | "reference.samples" => {
            return domain.replacen("reference.", "reference.trajectory.", 1);
        }
        _ => {}
    }
    // `reference.waypoints[k].time`, `reference.waypoints[k].output.<name>`,
    // `reference.samples[k].<name>`.
    for (from, to) in [
        ("reference.waypoints[", "reference.waypoints["),
        ("reference.samples[", "reference.trajectory.samples["),
    ] {
        let Some(rest) = domain.strip_prefix(from) else { continue };
        let Some((k, tail)) = rest.split_once(']') else { continue };
        let channel = |name: &str| OUTPUT_NAMES.iter().position(|n| *n == name);
        let tail = match tail {
            ".time" => Some(".t".to_string()),
            _ => {
                tail.strip_prefix(".output.").or_else(|| tail.strip_prefix('.')).and_then(channel).map(|i| {
                    if to.starts_with("reference.waypoints") {
                        format!(".y[{i}]")
                    } else {
                        format!("[{i}]")
                    }
                })
            }
        };
        if let Some(tail) = tail {
            return format!("{to}{k}]{tail}");
        }
    }
    domain.to_string()
}
