//! Errors of the service layer, each naming the field and what was expected.

use thiserror::Error;

use crate::model::{FieldPath, ModelError};
use crate::mpc::MpcError;
use crate::sim::SimError;

/// Errors of the service layer. Numerical outcomes (a softened or infeasible step, a mission
/// that diverges) are not errors: they are statuses and terminations in the results.
#[derive(Debug, Clone, PartialEq, Error)]
#[non_exhaustive]
pub enum ServiceError {
    /// The controller settings are invalid (fields are under `controller.`).
    #[error("{}: {}", self.field(), self.reason())]
    Controller(#[from] MpcError),
    /// The mission is invalid, or a sweep entry failed to start or panicked.
    #[error("{}: {}", self.field(), self.reason())]
    Mission(#[from] SimError),
    /// A request field has a value outside what it accepts.
    #[error("{field}: expected {expected}, got {got}")]
    InvalidArgument {
        /// Where the field sits in the request.
        field: FieldPath,
        /// What the field accepts.
        expected: String,
        /// What it was given.
        got: String,
    },
    /// No such session or sweep.
    #[error("no {what} with id `{id}`")]
    NotFound {
        /// `session` or `sweep`.
        what: &'static str,
        /// The id asked for.
        id: String,
    },
    /// The request is valid but does not fit the session's state (a skipped or stale step).
    #[error("{field}: expected {expected}, got {got}")]
    FailedPrecondition {
        /// The field at fault (`k`).
        field: FieldPath,
        /// What the session expects.
        expected: String,
        /// What it was given.
        got: String,
    },
    /// A server limit is reached (sessions, running sweeps).
    #[error("too many {what}: the limit is {limit}")]
    ResourceExhausted {
        /// What ran out.
        what: String,
        /// The limit.
        limit: u64,
    },
    /// The session exists, but the request did not carry its secret (or carried another).
    #[error("session `{id}`: the session secret is missing or does not match; send the secret that creating the session returned")]
    PermissionDenied {
        /// The session asked for.
        id: String,
    },
    /// The session store could not record the change, so it was not made; retrying may work.
    #[error("the session store is unavailable ({0}); nothing was changed, retry the request")]
    Unavailable(String),
    /// The work was cancelled before it ran.
    #[error("cancelled before it ran")]
    Cancelled,
    /// Something broke inside the server; the detail is for the log, not the client.
    #[error("internal error")]
    Internal(String),
}

impl ServiceError {
    /// Builds an [`ServiceError::InvalidArgument`].
    pub fn invalid(field: impl Into<FieldPath>, expected: impl Into<String>, got: impl std::fmt::Display) -> Self {
        Self::InvalidArgument { field: field.into(), expected: expected.into(), got: got.to_string() }
    }

    /// A controller's refusal of a step's data: its fields are the step's (`outputs.z`,
    /// `state`), not the settings'.
    pub fn from_step(e: MpcError) -> Self {
        match e {
            MpcError::Invalid { field, expected, got } => Self::InvalidArgument { field, expected, got },
            MpcError::Model(m) => Self::invalid("state", "a state the model can evaluate", m),
        }
    }

    /// The offending field from the request's root (shown: `controller.ny`,
    /// `controller.q.alpha`, `plant.cable_length`, `outputs.z`, `k`); the mission's
    /// `policy.sample_time` is reported as `controller.ts`. The root for errors not about a
    /// field.
    pub fn field(&self) -> FieldPath {
        match self {
            Self::Controller(e) => e.field().under(&FieldPath::new("controller")),
            Self::Mission(SimError::InvalidField { field, .. }) if *field == "policy.sample_time" => {
                FieldPath::new("controller.ts")
            }
            Self::Mission(SimError::InvalidField { field, .. }) => field.clone(),
            Self::InvalidArgument { field, .. } | Self::FailedPrecondition { field, .. } => field.clone(),
            Self::NotFound { .. } => FieldPath::new("id"),
            Self::PermissionDenied { .. } => FieldPath::new("secret"),
            Self::Mission(_) | Self::Unavailable(_) | Self::ResourceExhausted { .. } | Self::Cancelled | Self::Internal(_) => {
                FieldPath::root()
            }
        }
    }

    /// What is wrong, without the field: "expected …, got …" where the field is known.
    pub fn reason(&self) -> String {
        match self {
            Self::Controller(MpcError::Invalid { expected, got, .. })
            | Self::Mission(SimError::InvalidField { expected, got, .. })
            | Self::InvalidArgument { expected, got, .. }
            | Self::FailedPrecondition { expected, got, .. } => format!("expected {expected}, got {got}"),
            Self::Controller(MpcError::Model(ModelError::InvalidParameter { value, .. })) => {
                format!("expected a finite number > 0, got {value}")
            }
            Self::Controller(MpcError::Model(e)) => e.to_string(),
            Self::Mission(e) => e.to_string(),
            other => other.to_string(),
        }
    }
}
