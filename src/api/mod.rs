//! The transports: gRPC and REST over the one service, and what both share (auth, admission, how calls run, metrics, TLS).
//!
//! Each transport maps its own messages to the documents of [`crate::doc`] and the service's
//! types, and its errors to its own status codes; nothing else lives here.

/// The bearer token both transports check, parsed and compared one way.
pub mod auth;
/// Connection admission for both servers: the connection cap, the preface deadline, the
/// open-file limit.
pub mod conn;
/// How both transports run service work (inline or on the blocking pool, panics caught).
pub mod call;
/// The gRPC transport (tonic): the Controller service, health, reflection, auth, limits.
pub mod grpc;
/// The Prometheus recorder and the metric names both transports record under.
pub mod metrics;
/// The REST transport (axum): routes, problem+json errors, auth, limits, OpenAPI.
pub mod rest;
/// TLS (rustls) for both transports.
pub mod tls;
