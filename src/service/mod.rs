//! The one API both transports and the CLI call: sessions, missions and sweeps.
//!
//! Knows nothing of HTTP, gRPC or JSON: adapters decode their formats into these types.

mod error;
mod jobs;
mod journal;
mod mission;
mod session;
mod store;
mod suite;

pub use error::ServiceError;
pub use jobs::{Activity, Keep, SweepJobs, SweepStatus, WorkLimits, DEFAULT_MAX_RESULT_BYTES, STEPPING_WINDOW};
pub use mission::{run_compare, run_mission, run_sweep, run_sweep_kept, sweep_designs, MissionSpec, COMPARED, SWEEP_DESIGN_BUDGET};
pub use store::{Durability, Quarantined, Store, StoreError, StoreOptions, CHECKPOINT_INTERVAL};
pub use suite::{
    lag_margin, robustness_cases, run_suite, run_suite_told, Case, CaseResult, Check, CheckResult, Grid, SUITE_NOISE, SWING_BOUNDS,
};
pub use session::{
    Clock, Limits, NewSession, SessionConfig, SessionInfo, Sessions, StepBoundValues, StepBounds, StepInput, StepReference,
    StepReply, SystemClock,
    MAX_ABS_VALUE, REPLY_WINDOW,
};

/// Everything one server holds: its sessions and its sweep jobs, behind cheap-clone handles.
#[derive(Debug, Clone)]
pub struct Service {
    /// Controller sessions.
    pub sessions: Sessions,
    /// Missions and sweeps.
    pub jobs: SweepJobs,
}

impl Service {
    /// The sessions and a job table whose sweeps give a core back while they step.
    fn from_parts(sessions: Sessions, work: WorkLimits) -> Self {
        let jobs = SweepJobs::new(work).yielding_to(sessions.activity());
        Self { sessions, jobs }
    }

    /// A service with these limits and the wall clock.
    pub fn new(limits: Limits, work: WorkLimits) -> Self {
        let sessions = Sessions::new(limits);
        Self::from_parts(sessions, work)
    }
}

impl Service {
    /// A service whose session idle times come from `clock`.
    pub fn with_clock(limits: Limits, work: WorkLimits, clock: impl Clock) -> Self {
        Self::from_parts(Sessions::with_clock(limits, clock), work)
    }
}

impl Service {
    /// A service whose sessions are kept durably in the redb file at `path` (see
    /// [`Sessions::durable`]): the sessions in it are restored first.
    pub fn durable(limits: Limits, work: WorkLimits, clock: impl Clock, path: &std::path::Path) -> Result<Self, StoreError> {
        Ok(Self::from_parts(Sessions::durable(limits, clock, path)?, work))
    }

    /// [`durable`](Self::durable) with these store options (see [`Sessions::durable_with`]);
    /// returns the sessions a recovering start set aside too (`serve --store-recover`).
    pub fn durable_with(
        limits: Limits,
        work: WorkLimits,
        clock: impl Clock,
        path: &std::path::Path,
        options: StoreOptions,
    ) -> Result<(Self, Vec<Quarantined>), StoreError> {
        let (sessions, set_aside) = Sessions::durable_with(limits, clock, path, options)?;
        Ok((Self::from_parts(sessions, work), set_aside))
    }
}

/// Longest instance name (see [`Service::with_instance`]).
pub const MAX_INSTANCE_NAME: usize = 32;

impl Service {
    /// Names this server in the ids it hands out: session and sweep ids become
    /// `<name>.<32 hex digits>`, so a proxy in front of several servers can send every call on
    /// an id to the server that holds it (docs/deploy.md). `name` is 1 to 32 characters of
    /// `a-z`, `0-9` and `-`. Call it on a service not yet cloned (at start-up).
    pub fn with_instance(mut self, name: &str) -> Result<Self, ServiceError> {
        let ok = (1..=MAX_INSTANCE_NAME).contains(&name.len())
            && name.bytes().all(|b| b.is_ascii_lowercase() || b.is_ascii_digit() || b == b'-');
        if !ok {
            return Err(ServiceError::invalid("instance", "1 to 32 characters of a-z, 0-9 and -", format!("{name:?}")));
        }
        let prefix = format!("{name}.");
        self.sessions.set_id_prefix(&prefix)?;
        self.jobs.set_id_prefix(&prefix);
        Ok(self)
    }
}

impl Default for Service {
    fn default() -> Self {
        Self::new(Limits::default(), WorkLimits::default())
    }
}

#[cfg(test)]
mod tests;
