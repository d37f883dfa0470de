//! The mission document's reference: a setpoint, waypoints or a sampled trajectory.

use serde::{Deserialize, Serialize};

use crate::model::{FieldPath, Output};
use crate::sim::Reference;

use super::path::{outputs_of, InputError};
use super::strict::{object, objects};

/// Most points a reference may list (waypoints or trajectory samples).
pub const MAX_REFERENCE_POINTS: usize = 1_000_000;

/// The reference: exactly one of `setpoint`, `waypoints`, `trajectory`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, expecting = "a reference object with one of setpoint, waypoints, trajectory")]
pub struct ReferenceDoc {
    /// One constant output reference, 8 numbers (m, rad).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub setpoint: Option<Vec<f64>>,
    /// Piecewise-constant references, times nondecreasing; before the first time, the first
    /// holds; at equal times the later entry wins.
    #[serde(skip_serializing_if = "Option::is_none")]
    #[serde(default, deserialize_with = "objects")]
    pub waypoints: Option<Vec<WaypointDoc>>,
    /// A uniformly sampled reference, linearly interpolated, held at its ends.
    #[serde(skip_serializing_if = "Option::is_none")]
    #[serde(default, deserialize_with = "object")]
    pub trajectory: Option<TrajectoryDoc>,
}

/// One waypoint: from time `t` on, the outputs should be `y`. Both fields are required.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, expecting = "a waypoint object {t, y}")]
pub struct WaypointDoc {
    /// Time from which this waypoint holds (s). Required.
    pub t: f64,
    /// Output reference, 8 numbers (m, rad). Required.
    pub y: Vec<f64>,
}

/// A sampled reference: `samples[i]` at `t0 + i·dt`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, expecting = "a trajectory object {t0, dt, samples}")]
pub struct TrajectoryDoc {
    /// Time of the first sample (s). Default 0.
    pub t0: Option<f64>,
    /// Sample spacing (s), > 0. Required.
    pub dt: f64,
    /// Output references, each 8 numbers (m, rad); at least one. Required.
    pub samples: Vec<Vec<f64>>,
}

impl ReferenceDoc {
    pub(super) fn to_reference(&self) -> Result<Reference, InputError> {
        let given: Vec<&str> = [
            self.setpoint.is_some().then_some("setpoint"),
            self.waypoints.is_some().then_some("waypoints"),
            self.trajectory.is_some().then_some("trajectory"),
        ]
        .into_iter()
        .flatten()
        .collect();
        if given.len() != 1 {
            return Err(InputError::expected(
                "reference",
                "exactly one of setpoint, waypoints, trajectory",
                if given.is_empty() { "none".to_string() } else { given.join(" and ") },
            ));
        }
        if let Some(y) = &self.setpoint {
            return Ok(Reference::Setpoint(Output::from(outputs_of("reference.setpoint", y)?)));
        }
        if let Some(w) = &self.waypoints {
            cap("reference.waypoints", w.len())?;
            let points = w
                .iter()
                .enumerate()
                .map(|(i, p)| {
                    Ok((p.t, Output::from(outputs_of(FieldPath::new("reference.waypoints").index(i).key("y"), &p.y)?)))
                })
                .collect::<Result<_, InputError>>()?;
            return Ok(Reference::Waypoints(points));
        }
        let t = self.trajectory.as_ref().expect("exactly one reference kind is given");
        cap("reference.trajectory.samples", t.samples.len())?;
        let samples = t
            .samples
            .iter()
            .enumerate()
            .map(|(i, y)| Ok(Output::from(outputs_of(FieldPath::new("reference.trajectory.samples").index(i), y)?)))
            .collect::<Result<_, InputError>>()?;
        Ok(Reference::Sampled { t0: t.t0.unwrap_or(0.0), dt: t.dt, samples })
    }

    pub(super) fn full(r: &Reference) -> Self {
        match r {
            Reference::Setpoint(y) => Self { setpoint: Some(y.as_slice().to_vec()), ..Self::default() },
            Reference::Waypoints(w) => Self {
                waypoints: Some(
                    w.iter().map(|(t, y)| WaypointDoc { t: *t, y: y.as_slice().to_vec() }).collect(),
                ),
                ..Self::default()
            },
            Reference::Sampled { t0, dt, samples } => Self {
                trajectory: Some(TrajectoryDoc {
                    t0: Some(*t0),
                    dt: *dt,
                    samples: samples.iter().map(|y| y.as_slice().to_vec()).collect(),
                }),
                ..Self::default()
            },
        }
    }
}

fn cap(path: &'static str, n: usize) -> Result<(), InputError> {
    if n > MAX_REFERENCE_POINTS {
        return Err(InputError::expected(path, format!("at most {MAX_REFERENCE_POINTS} points"), n));
    }
    Ok(())
}

