//! Error mapping: service and document errors to `tonic::Status` with rich details, or to in-band field errors.

use tonic::{Code, Status};
use tonic_types::{ErrorDetails, StatusExt};

use crate::doc::{json_path, InputError};
use crate::model::FieldPath;
use crate::service::ServiceError;

use super::pb;

/// A refusal ready for the wire: its gRPC code, the request field at fault (in the request's
/// names, from its root; the root when not about a field) and what is wrong. The field is
/// rendered once, as the JSON path (channels by index), when the status is built.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Fault {
    pub code: Code,
    pub field: FieldPath,
    pub description: String,
    /// `(resource type, name)` of a missing resource, for `google.rpc.ResourceInfo`.
    resource: Option<(String, String)>,
}

impl Fault {
    /// `INVALID_ARGUMENT` about one field.
    pub fn invalid(field: impl Into<FieldPath>, description: impl Into<String>) -> Self {
        Self {
            code: Code::InvalidArgument,
            field: field.into(),
            description: description.into(),
            resource: None,
        }
    }

    /// `PERMISSION_DENIED` about the session secret: `given` says whether the call carried one
    /// at all (a wrong one and none are refused alike; only the message differs).
    pub fn permission_denied(given: bool) -> Self {
        let description = if given {
            "the `x-session-secret` metadata is not this session's secret; send the secret CreateSession returned"
        } else {
            "expected the session's secret in the `x-session-secret` metadata (CreateSession returned it), got none"
        };
        Self { code: Code::PermissionDenied, field: FieldPath::new("secret"), description: description.into(), resource: None }
    }

    /// The fault `e` is, with a refused secret's message telling a missing secret from a wrong one.
    pub fn from_session(e: &ServiceError, secret_given: bool) -> Self {
        match e {
            ServiceError::PermissionDenied { .. } => Self::permission_denied(secret_given),
            _ => Self::from_service(e),
        }
    }

    /// A mission document's error; its path is relative to the document (already the JSON
    /// path), `mission` meaning the document itself.
    pub fn from_input(e: InputError) -> Self {
        let field = if e.path == "mission" { FieldPath::root() } else { e.path };
        Self::invalid(field, e.message)
    }

    /// The wire form of a service error. Fields of controller settings and missions are
    /// translated from the domain's names to the document's (`controller.q.alpha` →
    /// `controller.q[6]`), which are also the protobuf's. Internal detail is logged, not sent.
    pub fn from_service(e: &ServiceError) -> Self {
        let field = json_path(&e.field());
        match e {
            ServiceError::InvalidArgument { .. } | ServiceError::Controller(_) | ServiceError::Mission(_) => {
                Self::invalid(field, e.reason())
            }
            ServiceError::NotFound { what, id } => Self {
                code: Code::NotFound,
                field: FieldPath::new(if *what == "session" { "session_id" } else { "id" }),
                description: e.to_string(),
                resource: Some((what.to_string(), id.clone())),
            },
            ServiceError::FailedPrecondition { .. } => {
                Self { code: Code::FailedPrecondition, field, description: e.reason(), resource: None }
            }
            ServiceError::ResourceExhausted { .. } => Self {
                code: Code::ResourceExhausted,
                field: FieldPath::root(),
                description: e.to_string(),
                resource: None,
            },
            ServiceError::PermissionDenied { .. } => Self::permission_denied(true),
            ServiceError::Unavailable(detail) => {
                // The store's own reason may name internals: logged, not sent.
                tracing::warn!(detail = %detail, "session store unavailable answering a gRPC call");
                Self {
                    code: Code::Unavailable,
                    field: FieldPath::root(),
                    description: "the session store could not record the change; nothing was changed, retry the call"
                        .into(),
                    resource: None,
                }
            }
            ServiceError::Cancelled => Self {
                code: Code::Cancelled,
                field: FieldPath::root(),
                description: e.to_string(),
                resource: None,
            },
            ServiceError::Internal(detail) => {
                tracing::error!(detail = %detail, "internal error in a gRPC call");
                Self {
                    code: Code::Internal,
                    field: FieldPath::root(),
                    description: "internal error".into(),
                    resource: None,
                }
            }
        }
    }

    /// Re-roots the field under `prefix` (a document nested in a request field): an empty field
    /// becomes `prefix` itself.
    pub fn under(mut self, prefix: &FieldPath) -> Self {
        self.field = self.field.under(prefix);
        self
    }

    /// Names a fault about a nested document as a whole `name` (the request field holding
    /// it); a fault about a field inside keeps the document's path, as REST names it.
    pub fn or_named(mut self, name: &'static str) -> Self {
        if self.field.is_empty() {
            self.field = FieldPath::new(name);
        }
        self
    }

    fn message(&self) -> String {
        if self.field.is_empty() {
            self.description.clone()
        } else {
            format!("{}: {}", self.field.indexed(), self.description)
        }
    }

    /// The status, with `google.rpc.BadRequest` field violations for invalid arguments and a
    /// refused session secret, a `PreconditionFailure` (and the field violation) for a failed
    /// precondition, and `ResourceInfo` for a missing resource.
    pub fn into_status(self) -> Status {
        let mut details = ErrorDetails::new();
        match self.code {
            Code::InvalidArgument => {
                details.add_bad_request_violation(self.field.indexed(), self.description.clone());
            }
            Code::PermissionDenied if !self.field.is_empty() => {
                details.add_bad_request_violation(self.field.indexed(), self.description.clone());
            }
            Code::FailedPrecondition => {
                details.add_precondition_failure_violation(
                    "STEP_INDEX",
                    self.field.indexed(),
                    self.description.clone(),
                );
                details.add_bad_request_violation(self.field.indexed(), self.description.clone());
            }
            _ => {}
        }
        if let Some((kind, name)) = &self.resource {
            details.set_resource_info(kind.clone(), name.clone(), "", self.description.clone());
        }
        let message = self.message();
        if details.bad_request().is_none()
            && details.precondition_failure().is_none()
            && details.resource_info().is_none()
        {
            return Status::new(self.code, message);
        }
        Status::with_error_details(self.code, message, details)
    }

    /// The in-band form, for a step refused inside a stream.
    pub fn field_errors(&self) -> Vec<pb::FieldError> {
        vec![pb::FieldError { field: self.field.indexed(), description: self.description.clone() }]
    }
}

impl From<Fault> for Status {
    fn from(f: Fault) -> Self {
        f.into_status()
    }
}

/// The canonical name of a gRPC code (`INVALID_ARGUMENT`), as metrics labels and in-band
/// errors carry it.
pub(crate) fn code_name(code: Code) -> &'static str {
    match code {
        Code::Ok => "OK",
        Code::Cancelled => "CANCELLED",
        Code::Unknown => "UNKNOWN",
        Code::InvalidArgument => "INVALID_ARGUMENT",
        Code::DeadlineExceeded => "DEADLINE_EXCEEDED",
        Code::NotFound => "NOT_FOUND",
        Code::AlreadyExists => "ALREADY_EXISTS",
        Code::PermissionDenied => "PERMISSION_DENIED",
        Code::ResourceExhausted => "RESOURCE_EXHAUSTED",
        Code::FailedPrecondition => "FAILED_PRECONDITION",
        Code::Aborted => "ABORTED",
        Code::OutOfRange => "OUT_OF_RANGE",
        Code::Unimplemented => "UNIMPLEMENTED",
        Code::Internal => "INTERNAL",
        Code::Unavailable => "UNAVAILABLE",
        Code::DataLoss => "DATA_LOSS",
        Code::Unauthenticated => "UNAUTHENTICATED",
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mpc::MpcError;

    #[test]
    fn controller_fields_use_the_document_names() {
        let e = ServiceError::Controller(MpcError::invalid(FieldPath::new("q").channel(crate::model::Channels::Outputs, 6), "a finite weight >= 0", f64::NAN));
        let f = Fault::from_service(&e);
        assert_eq!(f.code, Code::InvalidArgument);
        assert_eq!(f.field.indexed(), "controller.q[6]");
        let s = f.into_status();
        let v = s.get_details_bad_request().unwrap().field_violations;
        assert_eq!(v[0].field, "controller.q[6]");
    }

    #[test]
    fn internal_detail_is_not_sent() {
        let s = Fault::from_service(&ServiceError::Internal("secret path /etc".into())).into_status();
        assert_eq!(s.code(), Code::Internal);
        assert!(!s.message().contains("secret"));
    }

    #[test]
    fn precondition_names_k() {
        let e = ServiceError::FailedPrecondition { field: "k".into(), expected: "3".into(), got: "5".into() };
        let s = Fault::from_service(&e).into_status();
        assert_eq!(s.code(), Code::FailedPrecondition);
        assert_eq!(s.get_details_precondition_failure().unwrap().violations[0].subject, "k");
        assert_eq!(s.get_details_bad_request().unwrap().field_violations[0].field, "k");
    }

    #[test]
    fn a_refused_secret_names_it() {
        let e = ServiceError::PermissionDenied { id: "abc".into() };
        for given in [false, true] {
            let s = Fault::from_session(&e, given).into_status();
            assert_eq!(s.code(), Code::PermissionDenied);
            assert_eq!(s.get_details_bad_request().unwrap().field_violations[0].field, "secret");
            assert!(s.message().contains("x-session-secret"), "{}", s.message());
            assert_eq!(s.message().contains("got none"), !given, "{}", s.message());
        }
    }

    #[test]
    fn an_unavailable_store_is_unavailable() {
        let s = Fault::from_service(&ServiceError::Unavailable("disk /var/x full".into())).into_status();
        assert_eq!(s.code(), Code::Unavailable);
        assert!(s.message().contains("retry"), "{}", s.message());
        assert!(!s.message().contains("/var/x"), "{}", s.message());
    }

    #[test]
    fn rerooting() {
        assert_eq!(Fault::invalid(FieldPath::root(), "x").under(&FieldPath::new("mission_json")).field, "mission_json");
        assert_eq!(
            Fault::invalid("controller.ny", "x").under(&FieldPath::new("mission_json")).field,
            "mission_json.controller.ny"
        );
    }
}
