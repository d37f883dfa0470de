//! Typed clients of the payload-mpc controller service, over gRPC and REST, with the same methods and types on both.
//!
//! ```no_run
//! # async fn demo() -> payload_mpc_client::Result<()> {
//! use payload_mpc_client::{Estimator, GrpcClient, Session, SessionConfig};
//!
//! let client = GrpcClient::connect("http://127.0.0.1:50051").await?;
//! let mut session = Session::create(client, &SessionConfig::with_estimator(Estimator::Kalman)).await?;
//! session.open_stream().await?;
//! let reply = session.step([0.0; 8], None).await?; // measured outputs [x y z ψ θ φ α β]
//! println!("apply u = {:?} ({})", reply.u, reply.status);
//! session.close().await?;
//! # Ok(()) }
//! ```
//!
//! # Layout
//!
//! - [`GrpcClient`] — gRPC (tonic): every call, plus [`GrpcClient::step_stream`], the
//!   lock-step [`StepStream`]; [`proto`] is the generated code for calls the typed API does
//!   not make.
//! - [`RestClient`] — REST (reqwest, HTTP/1.1): the same calls, plus raw JSON
//!   [`RestClient::get_json`] / [`RestClient::post_json`] for other routes.
//! - [`TlsConfig`] — which certificate authorities an `https://` connection trusts (the
//!   system's roots by default, a CA of your own in addition or instead), for both transports
//!   ([`GrpcClient::connect_with_tls`], [`RestClient::new_with_tls`]); rustls on ring. A
//!   failed handshake or an unreadable CA file is [`Error::Tls`].
//! - [`Client`] — either one behind one type; [`Session`] — a session with its key and step
//!   index.
//! - Sessions are isolated by a secret: [`GrpcClient::create_session`] answers a
//!   [`NewSession`] whose [`SessionKey`] (id and secret) every later call on the session takes;
//!   the clients send the secret as `x-session-secret` metadata (gRPC, with the id as
//!   `x-session-id` for proxies that route by session) or the `X-Session-Secret` header (REST).
//!   A missing or wrong secret is [`Error::PermissionDenied`].
//! - Plain domain types, at the crate root: [`SessionConfig`] (with [`ControllerConfig`]),
//!   [`StepRequest`], [`StepReply`], [`Status`], [`SessionInfo`], [`MissionResult`], …;
//!   vectors are fixed-size arrays in docs/model.md §1 order, SI units.
//! - [`Error`] — one error for both transports: gRPC statuses (with their
//!   `google.rpc.BadRequest` details) and REST problem+json documents map to the same
//!   variants.
#![warn(missing_docs)]

mod client;
mod error;
mod grpc;
mod num;
mod rest;
mod session;
mod tls;
mod types;

/// The protobuf messages and the tonic client of `payload_mpc.v1`, generated from
/// `proto/payload_mpc/v1/controller.proto`.
#[allow(missing_docs, clippy::all, clippy::pedantic, rustdoc::all)]
pub mod proto {
    tonic::include_proto!("payload_mpc.v1");
}

pub use client::Client;
pub use error::{Error, Result};
pub use grpc::{BearerAuth, GrpcClient, RawClient, StepStream, DEFAULT_STREAM_REPLY_TIMEOUT};
pub use rest::RestClient;
pub use session::Session;
pub use tls::TlsConfig;
pub use types::{
    BoundValues, Bounds, CableReport, Coefficients, Constraints, ControllerConfig, ControllerKind, Estimator, Health, Iterations, KalmanPrediction, KalmanSettings,
    Metrics, MissionResult, NewSession, OutputBounds, Peaks, PhysicalParams, Preset, Reference, Sample, SessionConfig,
    Scenario, SessionInfo, SessionKey, Settling, SoftPenalty, SolveTimes, Solver, SolverStats, Status, StepBounds, StepReply, StepRequest, SweepProgress, Swing,
    Termination, TorqueAdaptation, Trajectory, Violation, Xyz,
};
