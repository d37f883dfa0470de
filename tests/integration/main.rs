//! Every integration test in one binary (one link instead of fifteen), a module per concern.
//!
//! Run one concern with `cargo test --test integration grpc::`, one test by its name. The soak
//! is not here: it judges the resident memory of its process, which other tests would share,
//! so `scripts/test-all.sh` runs the soak example for 30 s on its own.

mod common;

mod acceptance;
mod both;
mod cli;
mod deploy;
mod durable;
mod faults;
mod field_paths;
mod grpc;
mod hostile;
mod isolation;
mod layering;
mod recipes;
mod rest;
mod robustness;
mod sweeps;
mod server;
mod tls;
