//! Missions on the nonlinear plant: RK4 at dt, zero-order hold at Ts, disturbances, metrics, sweeps.
//!
//! A [`Mission`] says what to fly (plant, initial state, reference, wind, noise, metric
//! settings); [`run`] flies it with anything implementing [`Policy`] and returns a
//! [`MissionResult`]; [`sweep`] runs many in parallel. Pure: plain Rust, nalgebra, rand, rayon.

mod chain;
mod disturbance;
mod elastic;
mod metrics;
mod mission;
mod policy;
mod reference;
mod run;
mod schedule;
mod sweep;

#[cfg(test)]
mod tests;

use std::fmt::Display;

use thiserror::Error;

use crate::model::FieldPath;

pub use disturbance::{
    cable_tension, derivative_with_force, derivative_with_forces, rk4_step_with_force,
    rk4_step_with_forces, rk4_step_with_forces_from, Dryden, Forces, Noise, Wind,
};
pub use metrics::{
    settling_time, Metrics, MetricsAccumulator, MetricsConfig, Peaks, Settling, SolverStats, Swing,
    Violation, Xyz, ZERO_STEP,
};
pub use mission::{Mission, Recorded, MAX_RECORDS, MAX_STEPS, TS_TOLERANCE};
pub use policy::{Action, Observation, Policy, StepInfo};
pub use reference::Reference;
pub use chain::{Cable, CablePlant, Chain, ChainState, MAX_LINKS};
pub use elastic::{default_damping, Elastic, DEFAULT_DAMPING_RATIO, MAX_SUBSTEPS, SUBSTEP_DECAY_H, SUBSTEP_RHO_H};
pub use schedule::{BoundSchedule, Interpolation, Knot};
pub use run::{run, CableReport, MissionResult, SampleRecord, Termination, Trajectory};
pub use sweep::{sweep, sweep_with};

/// Errors of the simulator layer: the mission could not be started as specified.
/// (A mission that starts and then diverges is not an error; see [`Termination`].)
#[derive(Debug, Clone, PartialEq, Error)]
#[non_exhaustive]
pub enum SimError {
    /// A mission field is invalid.
    #[error("invalid mission field `{field}`: expected {expected}, got {got}")]
    InvalidField {
        /// Where the field sits in the mission, e.g. `reference.waypoints[2].time`.
        field: FieldPath,
        /// What was expected.
        expected: String,
        /// What was given.
        got: String,
    },
    /// Building the mission or its policy failed (reported by a sweep's factory).
    #[error("mission setup failed: {0}")]
    Setup(String),
    /// Mission `index` of a sweep panicked; the other missions are unaffected.
    #[error("mission {index} panicked: {message}")]
    Panicked {
        /// Index in the sweep.
        index: usize,
        /// The panic message.
        message: String,
    },
}

impl SimError {
    /// An [`SimError::InvalidField`] from anything printable.
    pub fn field(field: impl Into<FieldPath>, expected: impl Into<String>, got: impl Display) -> Self {
        SimError::InvalidField { field: field.into(), expected: expected.into(), got: got.to_string() }
    }
}
