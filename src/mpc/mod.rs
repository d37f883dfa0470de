//! The predictive controller: settings, prediction matrices, QP, estimators, `Controller::step`.

mod active_set;
mod adaptation;
mod builder;
mod clarabel_qp;
mod controller;
mod estimator;
pub mod nonlinear;
mod policy;
mod prediction;
mod qp;
pub use qp::{BoundsPreview, NOISE_BAND_SPEED, NOISE_PRICE_SIGMA, NOISY_POSITION_BAND, NOISY_POSITION_LINEAR};
pub use estimator::{NOISE_DEAD_ZONE, NOISE_FORGETTING, NOISE_HOVER_SPEED, NOISE_PRIOR_Z, STARTUP_MAX, STARTUP_NOISE_XY, STARTUP_REACH, Z_NOISE_LADDER};
mod riccati;
mod settings;

pub use active_set::{ActiveSetQp, AsError, AsSolveInfo, AsStatus};
pub use builder::{BoundsPatch, Preset, SettingsBuilder};
pub use policy::ControllerPolicy;
pub use controller::{ControlOutput, Controller, DesignCache, ControllerState, MODEL_SWITCH_EVIDENCE, Diagnostics, Measurement, QpSnapshot, ReferenceInput, SolvePath, Status};
pub use settings::{
    default_input_bounds, Bounds, CableBank, Constraints, ControllerKind, EstimatorKind, KalmanPrediction, KalmanSettings, MpcError,
    Scenario, Settings, SoftPenalty, SolverKind, TorqueAdaptation, DEFAULT_ASSUMED_LAG, DEFAULT_CABLE_BANK, DEFAULT_INITIAL_DISTURBANCE, DEFAULT_NOISE_REFERENCE, DEFAULT_SCENARIO,
    DEFAULT_TORQUE_ADAPTATION, MAX_CABLE_BANK,
    MAX_HORIZON, SCENARIO_FACTORS,
};

#[cfg(test)]
mod tests;
