//! payload-mpc: constrained predictive control of a quadrotor carrying a cable-suspended payload.
//!
//! # Layout
//!
//! - [`model`] — the physics of MODEL.md: parameters, nonlinear dynamics, RK4, linearization.
//! - [`mpc`] — the controller: prediction matrices, constrained QP (Clarabel), estimators.
//! - [`sim`] — missions on the nonlinear plant, disturbances, metrics, parallel sweeps.
//! - [`service`] — what every caller uses: mission specs, missions, comparisons, sweeps.
//! - [`api`] — the documents: mission JSON in (errors name the JSON path), result JSON/CSV out.
//!
//! Dependencies point one way: `api` → `service` → `sim`, `mpc` → `model`. All but `api` are
//! pure (no serde, no async runtime); file formats and transports live in the outer layer.
#![warn(missing_docs)]

pub mod api;
pub mod model;
pub mod mpc;
pub mod server;
pub mod service;
pub mod sim;
