//! The physics of docs/model.md: validated parameters, named vectors, nonlinear dynamics, linearization.
//!
//! Pure: plain Rust and nalgebra in and out. Orders are those of docs/model.md §1:
//! state `[x ẋ y ẏ z ż ψ ψ̇ θ θ̇ φ φ̇ α α̇ β β̇]`, outputs `[x y z ψ θ φ α β]`,
//! inputs `[u1 τψ τθ τφ]`.

mod dynamics;
mod geometry;
mod bound_values;
mod linear;
mod names;
mod params;
mod path;
mod trig;

pub use dynamics::{body_torques, derivative, energy, output, rk4_step, rk4_step_from};
pub use bound_values::BoundValues;
pub use geometry::{cable_partials, thrust_axis, CableDirection};
pub use linear::{discretize_zoh, linearize, Coefficients, LinearModel};
pub(crate) use names::names;
pub use names::UnknownName;
pub use params::{ModelError, Params};
pub use path::{Channels, FieldPath, Segment};
pub use trig::sin_cos;

use nalgebra::SVector;

/// Number of states (paper's χ).
pub const NX: usize = 16;
/// Number of measured outputs.
pub const NY: usize = 8;
/// Number of inputs.
pub const NU: usize = 4;

/// Full state `[x ẋ y ẏ z ż ψ ψ̇ θ θ̇ φ φ̇ α α̇ β β̇]` (SI units, angles in rad).
pub type State = SVector<f64, NX>;
/// Outputs `[x y z ψ θ φ α β]` (m and rad).
pub type Output = SVector<f64, NY>;
/// Inputs `[u1 τψ τθ τφ]`: thrust (N) and generalized Euler-angle torques (N·m).
pub type Input = SVector<f64, NU>;

/// Names of the state entries, in order, for diagnostics and error messages.
pub const STATE_NAMES: [&str; NX] = [
    "x", "x_dot", "y", "y_dot", "z", "z_dot", "psi", "psi_dot", "theta", "theta_dot", "phi",
    "phi_dot", "alpha", "alpha_dot", "beta", "beta_dot",
];
/// Names of the outputs, in order.
pub const OUTPUT_NAMES: [&str; NY] = ["x", "y", "z", "psi", "theta", "phi", "alpha", "beta"];
/// Names of the inputs, in order.
pub const INPUT_NAMES: [&str; NU] = ["u1", "tau_psi", "tau_theta", "tau_phi"];

/// Index of each output's coordinate in the state vector (`y = C x` picks these).
pub const OUTPUT_STATE_INDEX: [usize; NY] = [0, 2, 4, 6, 8, 10, 12, 14];
