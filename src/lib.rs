//! payload-mpc: constrained predictive control of a quadrotor carrying a cable-suspended payload.
//!
//! # Layout
//!
//! - [`model`] — the physics of MODEL.md: parameters, nonlinear dynamics, RK4, linearization.
//! - [`mpc`] — the controller: prediction matrices (optionally with rotor-lag states),
//!   constrained QP (Clarabel, active set), estimators (the default Kalman filter predicts with
//!   the nonlinear model and estimates constant generalized forces: docs/robustness.md).
//! - [`sim`] — missions on the nonlinear plant, disturbances (forces on both bodies, schedules,
//!   gusts, sensor noise, actuator lag), divergence, metrics, parallel sweeps.
//! - [`service`] — the one API every caller uses: sessions (exactly-once steps, TTL, limits),
//!   missions, comparisons, sweep jobs, and the robustness suite.
//! - [`api`] — the outer layer: mission JSON in (errors name the JSON path), result JSON/CSV/SVG
//!   out, the gRPC adapter (`api::grpc`), the REST adapter (`api::rest`), Prometheus metrics.
//! - [`server`] — both transports over one service, one shutdown.
//!
//! Dependencies point one way: `api`/`server` → `service` → `sim`, `mpc` → `model`. All but
//! `api` and `server` are pure (no serde, no async runtime).
#![warn(missing_docs)]

pub mod api;
pub mod model;
pub mod mpc;
pub mod server;
pub mod service;
pub mod sim;
