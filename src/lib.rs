//! payload-mpc: constrained predictive control of a quadrotor carrying a cable-suspended payload.
//!
//! # Layout
//!
//! - [`model`] — the physics of MODEL.md: parameters, nonlinear dynamics, RK4, linearization.
//! - [`mpc`] — the controller: prediction matrices, constrained QP (Clarabel), estimators.
//! - [`sim`] — missions on the nonlinear plant, disturbances, metrics, parallel sweeps.
//!
//! Dependencies point one way: `sim`, `mpc` → `model`. The first three are pure (no serde,
//! no async runtime); transports and file formats live in the outer layers.
#![warn(missing_docs)]

pub mod model;
pub mod mpc;
pub mod service;
pub mod sim;
