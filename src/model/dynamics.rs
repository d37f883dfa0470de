//! Nonlinear Euler–Lagrange dynamics (MODEL.md §2), RK4, energy, outputs and body torques.
use super::{Input, ModelError, Output, Params, State};

/// Placeholder signature.
pub fn derivative(_p: &Params, _x: &State, _u: &Input) -> Result<State, ModelError> { unimplemented!() }
/// Placeholder signature.
pub fn rk4_step(_p: &Params, _x: &State, _u: &Input, _dt: f64) -> Result<State, ModelError> { unimplemented!() }
/// Placeholder signature.
pub fn energy(_p: &Params, _x: &State) -> f64 { unimplemented!() }
/// Placeholder signature.
pub fn output(_x: &State) -> Output { unimplemented!() }
/// Placeholder signature.
pub fn body_torques(_x: &State, _u: &Input) -> Result<[f64; 3], ModelError> { unimplemented!() }
