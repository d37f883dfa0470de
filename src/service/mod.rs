//! The one API both transports and the CLI call: missions and sweeps (sessions come later).

mod policy;

pub use policy::ControllerPolicy;
