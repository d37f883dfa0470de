//! Linearization at hover (MODEL.md §3) and exact zero-order-hold discretization.

use nalgebra::{SMatrix};

use super::{ModelError, Params, NU, NX, NY};

/// Which coefficients the linear model uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Coefficients {
    /// Derived from the nonlinear model (MODEL.md §3 formulas). The default.
    #[default]
    Derived,
    /// The paper's printed coefficients (eq. 15–20), kept for comparison only.
    Paper,
}

/// A linear state-space model `x' = A x + B u`, `y = C x` in deviation coordinates around
/// hover; continuous (`ts == None`) or discrete with sampling time `ts`.
#[derive(Debug, Clone, PartialEq)]
pub struct LinearModel {
    /// State matrix (16×16).
    pub a: SMatrix<f64, NX, NX>,
    /// Input matrix (16×4).
    pub b: SMatrix<f64, NX, NU>,
    /// Output matrix (8×16), picking the generalized coordinates.
    pub c: SMatrix<f64, NY, NX>,
    /// Sampling time (s) for a discrete model; `None` for continuous.
    pub ts: Option<f64>,
}

/// Placeholder signature, implemented by the model work.
pub fn linearize(_p: &Params, _coeffs: Coefficients) -> Result<LinearModel, ModelError> {
    unimplemented!()
}

/// Placeholder signature, implemented by the model work.
pub fn discretize_zoh(_lin: &LinearModel, _ts: f64) -> Result<LinearModel, ModelError> {
    unimplemented!()
}
