//! The outer layer's documents: the mission JSON in; result JSON, CSV and SVG figures out (serde lives here).
//!
//! Transport-neutral, so the CLI and the REST API speak the same documents: decode with
//! [`parse_mission`] (errors name the JSON path), call the [`crate::service`], encode with
//! [`ResultDoc`] or [`trajectory_csv`].

mod mission_json;
mod result_json;
mod svg;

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

pub use mission_json::{
    decode_mission, json_path, parse_mission, parse_mission_value, render_mission, session_config, BoundsDoc,
    CoefficientsDoc, ConstraintsDoc, ControllerDoc, DrydenDoc, EstimatorDoc, InputError, KalmanDoc, KindDoc, MetricsDoc,
    MissionDoc, NoiseDoc, ParamsDoc, PenaltyDoc, PredictionDoc, PresetDoc, ReferenceDoc, ScenarioDoc, SolverDoc,
    TrajectoryDoc, WaypointDoc, WindDoc, MAX_DEADLINE_US, MAX_REFERENCE_POINTS,
};
pub use result_json::{
    compare_csv, csv_header, trajectory_csv, BoundsOut, CableOut, CompareDoc, IterationsOut, MetricsOut, PeaksOut, ResultDoc,
    SampleOut, SettlingOut, SolveTimeOut, SolverOut, SwingOut, TerminationDoc, TrajectoryOut, ViolationOut,
    XyzOut,
};
pub use svg::{compare_svg, mission_svg, SvgError};
