//! Field paths of the documents: the error that names one, the vectors checked against one, and the translation from the domain's dotted names.

use thiserror::Error;

use crate::model::{FieldPath, ModelError, Segment, NU, NY};
use crate::service::ServiceError;

/// A mission document that cannot be used: where (a path in the document's own names, from its
/// root, or `mission` for the document itself) and why (expected versus got).
#[derive(Debug, Clone, PartialEq, Eq, Error)]
#[error("{}: {message}", path.indexed())]
pub struct InputError {
    /// Where, in the document's names: rendered with [`FieldPath::indexed`] it is the JSON
    /// path, e.g. `controller.ny` or `controller.q[3]`.
    pub path: FieldPath,
    /// What is wrong.
    pub message: String,
}

impl InputError {
    pub(crate) fn new(path: impl Into<FieldPath>, message: impl Into<String>) -> Self {
        Self { path: path.into(), message: message.into() }
    }

    /// This error of a mission document found at `prefix` of a larger one (`missions[2]`,
    /// `base`): its path under the prefix, the document itself being the prefix.
    pub fn under(self, prefix: &FieldPath) -> Self {
        let path = if self.path == "mission" { prefix.clone() } else { self.path.under(prefix) };
        Self { path, message: self.message }
    }

    /// The error of a JSON document that did not decode, located by its path (the document
    /// itself being `mission`). serde reports a missing field at its parent (``missing field
    /// `y` ``); this names the field itself and says what was expected, like every other
    /// message, so that every caller (REST, gRPC, the CLI) names `reference.waypoints[0].y`.
    pub fn from_json(e: serde_path_to_error::Error<serde_json::Error>) -> Self {
        use serde_path_to_error::Segment as S;
        let mut path = e.path().iter().fold(FieldPath::root(), |p, s| match s {
            S::Seq { index } => p.index(*index),
            S::Map { key } => p.key(key.clone()),
            S::Enum { variant } => p.key(variant.clone()),
            S::Unknown => p.key("?"),
        });
        let inner = e.into_inner();
        let mut message = inner.to_string();
        if inner.is_data() {
            // A type or value error is located by its path; the position only helps for syntax errors.
            if inner.line() > 0 {
                let suffix = format!(" at line {} column {}", inner.line(), inner.column());
                if let Some(stripped) = message.strip_suffix(&suffix) {
                    message = stripped.to_string();
                }
            }
            if let Some(name) = message.strip_prefix("missing field `").and_then(|m| m.split('`').next()) {
                let name = name.to_string();
                message = format!("expected the required field `{name}`, got none");
                path = path.key(name);
            }
        }
        let path = if path.is_empty() { FieldPath::new("mission") } else { path };
        Self::new(path, message)
    }

    pub(crate) fn expected(
        path: impl Into<FieldPath>,
        expected: impl std::fmt::Display,
        got: impl std::fmt::Display,
    ) -> Self {
        Self::new(path, format!("expected {expected}, got {got}"))
    }
}

impl From<ServiceError> for InputError {
    fn from(e: ServiceError) -> Self {
        let field = e.field();
        let path = if field.is_empty() { FieldPath::new("mission") } else { json_path(&field) };
        Self::new(path, e.reason())
    }
}

/// A vector of exactly `N` numbers.
pub(super) fn fixed<const N: usize>(path: impl Into<FieldPath>, v: &[f64], what: &str) -> Result<[f64; N], InputError> {
    <[f64; N]>::try_from(v).map_err(|_| {
        InputError::expected(path, format!("{N} numbers ({what})"), format!("{} numbers", v.len()))
    })
}

pub(super) fn outputs_of(path: impl Into<FieldPath>, v: &[f64]) -> Result<[f64; NY], InputError> {
    fixed::<NY>(path, v, "x, y, z, psi, theta, phi, alpha, beta")
}

pub(super) fn inputs_of(path: impl Into<FieldPath>, v: &[f64]) -> Result<[f64; NU], InputError> {
    fixed::<NU>(path, v, "u1, tau_psi, tau_theta, tau_phi")
}

pub(super) fn params_error(prefix: &'static str, e: ModelError) -> InputError {
    match e {
        ModelError::InvalidParameter { name, value } => {
            InputError::expected(FieldPath::new(prefix).key(name), "a finite number > 0", value)
        }
        other => InputError::new(prefix, other.to_string()),
    }
}

/// Domain names that a document spells differently: a domain path starting with the first
/// is the document's path starting with the second. Channels need no entry: they render by
/// index in a document ([`FieldPath::indexed`]).
const RENAMED: &[(&str, &str)] = &[
    ("wind.mean", "wind.force"),
    ("wind.payload_mean", "wind.payload_force"),
    ("wind.gust_time_constant", "wind.gust_tau"),
    ("wind.drag.vehicle", "wind.drag[0]"),
    ("wind.drag.payload", "wind.drag[1]"),
    ("noise.output_std", "noise.outputs"),
    ("noise.velocity_std", "noise.velocities"),
    ("noise.output_bias", "noise.bias"),
    ("reference.t0", "reference.trajectory.t0"),
    ("reference.dt", "reference.trajectory.dt"),
    ("reference.samples", "reference.trajectory.samples"),
];

/// Translates a domain path (as [`ServiceError::field`] gives it) to the path of this
/// document: the document's field names ([`RENAMED`]), and a waypoint's `time` and `output`
/// as the document's `t` and `y`. Render it with [`FieldPath::indexed`] for the JSON path.
pub fn json_path(domain: &FieldPath) -> FieldPath {
    let mut path = domain.clone();
    for (from, to) in RENAMED {
        let from_path = FieldPath::new(from);
        if path.starts_with(from) {
            path = path.replace_prefix(from_path.segments().len(), &FieldPath::new(to));
            break;
        }
    }
    if path.starts_with("reference.waypoints") {
        // `reference.waypoints[k].time` → `.t`, `…[k].output.<channel>` → `.y[i]`.
        let mut segments: Vec<Segment> = path.segments().to_vec();
        if let Some(Segment::Key(k)) = segments.get_mut(3) {
            match k.as_ref() {
                "time" => *k = "t".into(),
                "output" => *k = "y".into(),
                _ => {}
            }
        }
        path = FieldPath::from(segments);
    }
    path
}
