//! payload-mpc: constrained predictive control of a quadrotor carrying a cable-suspended payload.
//!
//! # Layout
//!
//! - [`model`] — the physics of docs/model.md: parameters, nonlinear dynamics, RK4, linearization.
//! - [`mpc`] — the controller: prediction matrices (optionally with rotor-lag states),
//!   constrained QP (Clarabel, active set), estimators (the default Kalman filter predicts with
//!   the nonlinear model and estimates constant generalized forces: docs/robustness.md), and
//!   [`mpc::ControllerPolicy`], the controller as a simulator policy.
//! - [`sim`] — missions on the nonlinear plant, disturbances (forces on both bodies, schedules,
//!   gusts, sensor noise, actuator lag), divergence, metrics, parallel sweeps.
//! - [`service`] — the one API every caller uses: sessions (exactly-once steps, TTL, limits),
//!   missions, comparisons, sweep jobs, and the robustness suite.
//! - [`doc`] — the documents: mission JSON in (errors name the JSON path), result JSON, CSV and
//!   SVG out; built into the core's types (`mpc::SettingsBuilder`) and the service's.
//! - [`api`] — the transports: the gRPC adapter (`api::grpc`), the REST adapter (`api::rest`), and
//!   what both share: the bearer-token check (`api::auth`), connection admission, how calls run,
//!   Prometheus metrics, TLS.
//! - [`server`] — both transports over one service, one shutdown.
//!
//! Dependencies point one way: `api`/`server` → `doc` → `service` → `mpc` → `sim` → `model` (`mpc` uses
//! only the simulator's policy interface). `model`, `mpc` and `sim` import no async runtime,
//! transport, store or JSON crate, and serde only behind the feature `serde`, which the durable
//! store turns on (`tests/integration/layering.rs` checks all of this).
//!
//! # Features
//!
//! - `server` (default): `service`, `api`, `server` and the `payload-mpc` binary. Without it
//!   (`default-features = false`) the crate is the core alone, `model`, `mpc` and `sim`, with
//!   none of the server's dependencies (`examples/core-mission`, a package that uses it so).
//! - `serde`: serde derives on the domain types (parameters, settings, controller state).
//!
//! docs/architecture.md has the whole picture.
#![warn(missing_docs)]

#[cfg(feature = "server")]
pub mod api;
#[cfg(feature = "server")]
pub mod doc;
pub mod model;
pub mod mpc;
#[cfg(test)]
mod reference_data;
#[cfg(feature = "server")]
pub mod server;
#[cfg(feature = "server")]
pub mod service;
pub mod sim;
