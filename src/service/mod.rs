//! The one API both transports and the CLI call: missions and sweeps (sessions come later).

mod mission;
mod policy;

pub use mission::{run_compare, run_mission, run_sweep, MissionSpec, ServiceError, COMPARED};
pub use policy::ControllerPolicy;
