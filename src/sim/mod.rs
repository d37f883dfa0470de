//! Missions on the nonlinear plant: RK4 at dt, zero-order hold at Ts, disturbances, metrics, sweeps.

mod policy;

pub use policy::{Action, Observation, Policy, StepInfo};

/// Placeholder until the simulator lands.
#[derive(Debug, Clone)]
pub enum Reference {}
