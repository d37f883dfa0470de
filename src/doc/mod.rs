//! The documents the CLI and both transports speak: the mission JSON in; result JSON, CSV and SVG figures out.
//!
//! Transport-neutral and the only home of serde's document types: decode with
//! [`parse_mission`] (every error names the JSON path, [`InputError`]), call the
//! [`crate::service`], encode with [`ResultDoc`], [`trajectory_csv`] or [`mission_svg`]. The
//! transports in [`crate::api`] only map their own messages to and from these.
//!
//! - `mission`: the mission document, its defaults and its round trip ([`render_mission`]);
//! - `controller`: the controller document, built into `Settings` by `mpc::SettingsBuilder`,
//!   and a session's configuration ([`session_config`]);
//! - `reference`: setpoint, waypoints or a sampled trajectory;
//! - `path`: field paths, the error that names one, domain names translated to them;
//! - `strict`: objects only, kind enums by name;
//! - `result`, `csv`, `svg`: results as JSON, CSV and figures;
//! - `sweep`: a sweep's missions by index and by shard, its records and their summary.

mod bounds;
mod controller;
mod csv;
mod mission;
mod path;
mod reference;
mod result;
mod strict;
mod svg;
mod sweep;

pub use controller::{
    session_config, BoundsDoc, ConstraintsDoc, ControllerDoc, KalmanDoc, ParamsDoc, PenaltyDoc, ScenarioDoc,
    TorqueAdaptationDoc, MAX_DEADLINE_US,
};
pub use bounds::{BoundScheduleDoc, KnotDoc};
pub use csv::{compare_csv, csv_header, trajectory_csv};
pub use mission::{
    decode_mission, parse_mission, parse_mission_value, render_mission, CableDoc, DrydenDoc, MetricsDoc, MissionDoc,
    NoiseDoc, WindDoc,
};
pub use path::{json_path, InputError};
pub use reference::{ReferenceDoc, TrajectoryDoc, WaypointDoc, MAX_REFERENCE_POINTS};
pub use result::{
    BoundsOut, CableOut, CompareDoc, IterationsOut, MetricsOut, PeaksOut, ResultDoc, SampleOut, SettlingOut,
    SolveTimeOut, SolverOut, SwingOut, TerminationDoc, TrajectoryOut, ViolationOut, XyzOut,
};
pub(crate) use strict::{object, objects, Strict};
pub use svg::{compare_svg, mission_svg, SvgError};
pub use sweep::{
    csv_columns, csv_row, metric_names, sweep_record, MergeError, Merger, MetricSummary, Shard, Summarizer, SweepHeader,
    SweepPlan, SweepSummary, SWEEP_FORMAT,
};
