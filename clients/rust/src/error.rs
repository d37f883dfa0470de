//! The one error type of the crate, and how gRPC statuses and REST problem documents become it.

use std::time::Duration;

use tonic::Code;
use tonic_types::StatusExt;

/// Everything a call can fail with, the same on both transports.
///
/// Field paths (`outputs`, `controller.ny`, `reference.preview[1][1]`) are the server's:
/// dotted paths from the root of the request (for missions: of the mission document).
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// The request has a field the server (or this client, before sending) does not accept:
    /// gRPC `INVALID_ARGUMENT` with `google.rpc.BadRequest`, REST 400/413/415/422.
    #[error("invalid argument `{field}`: {description}")]
    Invalid {
        /// Dotted path of the field at fault (`body` for the request as a whole).
        field: String,
        /// What was expected and what came.
        description: String,
    },
    /// No such session or sweep (gRPC `NOT_FOUND`, REST 404).
    #[error("not found: {message}")]
    NotFound {
        /// The server's message (names the id).
        message: String,
    },
    /// The request does not fit the resource's state: a step index other than the session's
    /// next index (or one of its last 64, for a retry) (gRPC `FAILED_PRECONDITION`, REST 409).
    #[error("conflict on `{field}`: {description}")]
    Conflict {
        /// The field at fault (`k`).
        field: String,
        /// What the session expected and what came.
        description: String,
    },
    /// The call is not allowed (gRPC `PERMISSION_DENIED`, REST 403): the session's secret is
    /// missing or wrong (field `secret`), or an operator's call (listing sessions) on a server
    /// without a token (no field).
    #[error("permission denied{}: {description}", if field.is_empty() { String::new() } else { format!(" on `{field}`") })]
    PermissionDenied {
        /// The field at fault (`secret`), empty when not about one.
        field: String,
        /// What the server said.
        description: String,
    },
    /// The bearer token is missing or wrong (gRPC `UNAUTHENTICATED`, REST 401).
    #[error("unauthenticated: {message}")]
    Unauthenticated {
        /// The server's message.
        message: String,
    },
    /// The server cannot answer now: overloaded, timed out, shutting down or unreachable
    /// (gRPC `UNAVAILABLE`, REST 503), or a stream reply did not come in time.
    #[error("unavailable: {message}")]
    Unavailable {
        /// What happened.
        message: String,
        /// How long the server asked to wait before retrying, when it said.
        retry_after: Option<Duration>,
    },
    /// A server limit is reached: sessions, running sweeps, requests in flight (gRPC
    /// `RESOURCE_EXHAUSTED`, REST 429).
    #[error("resource exhausted: {message}")]
    ResourceExhausted {
        /// The server's message (names the limit).
        message: String,
        /// How long the server asked to wait before retrying, when it said.
        retry_after: Option<Duration>,
    },
    /// TLS could not be set up: a CA certificate file that cannot be read or holds no usable
    /// certificate, nothing to trust, or a handshake that failed (the server's certificate is
    /// not signed by a trusted authority or does not name the host; a plaintext server on an
    /// `https://` URL). Retrying does not help: the trust settings or the URL must change.
    #[error("TLS: {message}")]
    Tls {
        /// What failed, the file or host it concerns, and what usually fixes it.
        message: String,
    },
    /// The connection could not be made or broke (DNS, refused, reset, a broken stream).
    #[error("transport error: {0}")]
    Transport(#[source] Box<dyn std::error::Error + Send + Sync + 'static>),
    /// The server answered something this client does not understand.
    #[error("unexpected response: expected {expected}, got {got}")]
    Protocol {
        /// What the client expected.
        expected: String,
        /// What came instead.
        got: String,
    },
    /// Any other failure the server reported (an internal error, a cancelled job, a message
    /// over the size limit, a closed idle stream).
    #[error("server error {code}: {message}")]
    Server {
        /// The gRPC code name (`INTERNAL`) or the HTTP status (`500`).
        code: String,
        /// The server's message.
        message: String,
    },
}

/// The crate's `Result`.
pub type Result<T, E = Error> = std::result::Result<T, E>;

impl Error {
    /// A transport failure from any error.
    pub(crate) fn transport(e: impl Into<Box<dyn std::error::Error + Send + Sync + 'static>>) -> Self {
        Self::Transport(e.into())
    }

    /// A response that is not what was expected.
    pub(crate) fn protocol(expected: impl Into<String>, got: impl Into<String>) -> Self {
        Self::Protocol { expected: expected.into(), got: got.into() }
    }

    /// A request this client refuses before sending it.
    pub(crate) fn invalid(field: impl Into<String>, description: impl Into<String>) -> Self {
        Self::Invalid { field: field.into(), description: description.into() }
    }

    /// The field a field-level error names (`Invalid`, `Conflict`, `PermissionDenied` about
    /// the secret), if any.
    pub fn field(&self) -> Option<&str> {
        match self {
            Self::Invalid { field, .. } | Self::Conflict { field, .. } => Some(field),
            Self::PermissionDenied { field, .. } if !field.is_empty() => Some(field),
            _ => None,
        }
    }

    /// Whether retrying the same request later may succeed (`Unavailable`,
    /// `ResourceExhausted`, `Transport`). A step retried with the same `k` is answered at most
    /// once by the server, so retrying a step is always safe.
    pub fn is_retryable(&self) -> bool {
        matches!(self, Self::Unavailable { .. } | Self::ResourceExhausted { .. } | Self::Transport(_))
    }

    /// Renames the field of a field-level error.
    pub(crate) fn map_field(mut self, f: impl FnOnce(&str) -> String) -> Self {
        if let Self::Invalid { field, .. } | Self::Conflict { field, .. } = &mut self {
            *field = f(field);
        }
        self
    }

    /// The error of a gRPC code and its field errors (a status's details, or a stream reply's
    /// in-band `error` list).
    pub(crate) fn from_code(code: Code, message: &str, fields: &[(String, String)]) -> Self {
        let first = fields.first().cloned();
        let message = message.to_string();
        match code {
            Code::InvalidArgument => {
                let (field, description) = first.unwrap_or_else(|| (String::new(), message));
                Self::Invalid { field, description }
            }
            Code::FailedPrecondition => {
                let (field, description) = first.unwrap_or_else(|| (String::new(), message));
                Self::Conflict { field, description }
            }
            Code::PermissionDenied => {
                let (field, description) = first.unwrap_or_else(|| (String::new(), message));
                Self::PermissionDenied { field, description }
            }
            Code::NotFound => Self::NotFound { message: with_field(message, first) },
            Code::Unauthenticated => Self::Unauthenticated { message: with_field(message, first) },
            Code::Unavailable => Self::Unavailable { message: with_field(message, first), retry_after: None },
            Code::ResourceExhausted => {
                Self::ResourceExhausted { message: with_field(message, first), retry_after: None }
            }
            other => Self::Server { code: code_name(other).to_string(), message: with_field(message, first) },
        }
    }
}

/// The message of an in-band error that carries only field errors.
fn with_field(message: String, first: Option<(String, String)>) -> String {
    match (message.is_empty(), first) {
        (true, Some((f, d))) if f.is_empty() => d,
        (true, Some((f, d))) => format!("{f}: {d}"),
        _ => message,
    }
}

impl From<tonic::Status> for Error {
    /// A gRPC status as the crate's error: `INVALID_ARGUMENT` and `FAILED_PRECONDITION` read
    /// the `google.rpc.BadRequest` field violations of the status details (then the
    /// `PreconditionFailure` subject).
    fn from(status: tonic::Status) -> Self {
        let mut fields: Vec<(String, String)> = status
            .get_details_bad_request()
            .map(|b| b.field_violations.into_iter().map(|v| (v.field, v.description)).collect())
            .unwrap_or_default();
        if fields.is_empty() {
            if let Some(p) = status.get_details_precondition_failure() {
                fields = p.violations.into_iter().map(|v| (v.subject, v.description)).collect();
            }
        }
        // A status made by the client's own transport (connect refused, connection reset)
        // carries its cause as the source: that is a transport failure, not the server's word.
        if status.code() == Code::Unknown || status.code() == Code::Unavailable {
            if let Some(source) = std::error::Error::source(&status) {
                // A reconnection whose handshake failed (the first connection's is
                // `GrpcClient::connect`'s to report).
                if let Some(tls) = crate::tls::tls_cause(source) {
                    return crate::tls::handshake_error("the server", tls);
                }
                return Self::Unavailable { message: format!("{}: {}", status.message(), chain(source)), retry_after: None };
            }
        }
        Self::from_code(status.code(), status.message(), &fields)
    }
}

impl From<tonic::transport::Error> for Error {
    fn from(e: tonic::transport::Error) -> Self {
        Self::transport(e)
    }
}

/// An error and its causes on one line (tonic's own message is often only "transport error").
pub(crate) fn chain(e: &dyn std::error::Error) -> String {
    let mut out = e.to_string();
    let mut source = e.source();
    while let Some(s) = source {
        out.push_str(": ");
        out.push_str(&s.to_string());
        source = s.source();
    }
    out
}

/// The gRPC code of its canonical name (`INVALID_ARGUMENT`), as in-band stream errors carry it.
pub(crate) fn code_of_name(name: &str) -> Option<Code> {
    Some(match name {
        "OK" => Code::Ok,
        "CANCELLED" => Code::Cancelled,
        "UNKNOWN" => Code::Unknown,
        "INVALID_ARGUMENT" => Code::InvalidArgument,
        "DEADLINE_EXCEEDED" => Code::DeadlineExceeded,
        "NOT_FOUND" => Code::NotFound,
        "ALREADY_EXISTS" => Code::AlreadyExists,
        "PERMISSION_DENIED" => Code::PermissionDenied,
        "RESOURCE_EXHAUSTED" => Code::ResourceExhausted,
        "FAILED_PRECONDITION" => Code::FailedPrecondition,
        "ABORTED" => Code::Aborted,
        "OUT_OF_RANGE" => Code::OutOfRange,
        "UNIMPLEMENTED" => Code::Unimplemented,
        "INTERNAL" => Code::Internal,
        "UNAVAILABLE" => Code::Unavailable,
        "DATA_LOSS" => Code::DataLoss,
        "UNAUTHENTICATED" => Code::Unauthenticated,
        _ => return None,
    })
}

/// The canonical name of a gRPC code.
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

/// An RFC 9457 problem document as the REST server writes it.
#[derive(Debug, Default, serde::Deserialize)]
struct Problem {
    #[serde(rename = "type", default)]
    type_: String,
    #[serde(default)]
    detail: String,
    #[serde(default)]
    errors: Vec<ProblemField>,
}

#[derive(Debug, serde::Deserialize)]
struct ProblemField {
    field: String,
    message: String,
}

/// The error of a failed REST response (status, `Retry-After` in seconds, body).
pub(crate) fn from_problem(status: u16, retry_after: Option<Duration>, body: &[u8]) -> Error {
    let problem: Problem = match serde_json::from_slice(body) {
        Ok(p) => p,
        // Not a problem document (a proxy's page, an empty body): keep what it says.
        Err(_) => Problem { detail: snippet(body), ..Problem::default() },
    };
    let first = problem.errors.into_iter().next().map(|f| (f.field, f.message));
    let detail = if problem.detail.is_empty() { format!("HTTP {status}") } else { problem.detail };
    let kind = problem.type_.rsplit(':').next().unwrap_or_default().to_string();
    match status {
        400 | 413 | 415 | 422 => {
            let (field, description) = first.unwrap_or_else(|| ("body".to_string(), detail));
            Error::Invalid { field, description }
        }
        401 => Error::Unauthenticated { message: detail },
        403 => {
            let (field, description) = first.unwrap_or_else(|| (String::new(), detail));
            Error::PermissionDenied { field, description }
        }
        404 => Error::NotFound { message: detail },
        409 if kind == "failed-precondition" || kind.is_empty() => {
            let (field, description) = first.unwrap_or_else(|| (String::new(), detail));
            Error::Conflict { field, description }
        }
        429 => Error::ResourceExhausted { message: detail, retry_after },
        503 => Error::Unavailable { message: detail, retry_after },
        _ => Error::Server { code: status.to_string(), message: detail },
    }
}

/// The start of a body, as text, for error messages.
pub(crate) fn snippet(body: &[u8]) -> String {
    const MAX: usize = 200;
    let text = String::from_utf8_lossy(body);
    let text = text.trim();
    if text.is_empty() {
        return "an empty body".to_string();
    }
    match text.char_indices().nth(MAX) {
        Some((i, _)) => format!("`{}…`", &text[..i]),
        None => format!("`{text}`"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn problems_map_by_status() {
        let body = br#"{"type":"urn:payload-mpc:problem:invalid-argument","title":"Invalid argument","status":422,
            "detail":"outputs: expected 8","errors":[{"field":"outputs","message":"expected 8 numbers, got 7"}]}"#;
        match from_problem(422, None, body) {
            Error::Invalid { field, description } => {
                assert_eq!(field, "outputs");
                assert_eq!(description, "expected 8 numbers, got 7");
            }
            other => panic!("{other:?}"),
        }
        let conflict = br#"{"type":"urn:payload-mpc:problem:failed-precondition","detail":"k: expected 3, got 5",
            "errors":[{"field":"k","message":"expected 3, got 5"}]}"#;
        assert!(matches!(from_problem(409, None, conflict), Error::Conflict { field, .. } if field == "k"));
        let cancelled = br#"{"type":"urn:payload-mpc:problem:cancelled","detail":"cancelled","errors":[]}"#;
        assert!(matches!(from_problem(409, None, cancelled), Error::Server { code, .. } if code == "409"));
        let e = from_problem(503, Some(Duration::from_secs(1)), b"not json");
        assert!(matches!(e, Error::Unavailable { retry_after: Some(_), ref message } if message.contains("not json")));
        assert!(matches!(from_problem(401, None, b"{}"), Error::Unauthenticated { .. }));
        let denied = br#"{"type":"urn:payload-mpc:problem:permission-denied","detail":"no secret",
            "errors":[{"field":"secret","message":"expected the session's secret, got none"}]}"#;
        let e = from_problem(403, None, denied);
        assert!(matches!(&e, Error::PermissionDenied { description, .. } if description.contains("got none")), "{e:?}");
        assert_eq!(e.field(), Some("secret"));
        let operator = br#"{"type":"urn:payload-mpc:problem:permission-denied","detail":"needs a token","errors":[]}"#;
        let e = from_problem(403, None, operator);
        assert!(matches!(&e, Error::PermissionDenied { description, .. } if description == "needs a token"), "{e:?}");
        assert_eq!(e.field(), None);
        assert!(matches!(from_problem(500, None, b""), Error::Server { code, .. } if code == "500"));
    }

    #[test]
    fn statuses_map_by_code() {
        let mut details = tonic_types::ErrorDetails::new();
        details.add_bad_request_violation("outputs", "expected 8 values, got 7 values");
        let s = tonic::Status::with_error_details(Code::InvalidArgument, "outputs: …", details);
        match Error::from(s) {
            Error::Invalid { field, description } => {
                assert_eq!(field, "outputs");
                assert!(description.contains("got 7"));
            }
            other => panic!("{other:?}"),
        }
        assert!(matches!(Error::from(tonic::Status::not_found("no session")), Error::NotFound { .. }));
        assert!(matches!(Error::from(tonic::Status::unauthenticated("x")), Error::Unauthenticated { .. }));
        let mut details = tonic_types::ErrorDetails::new();
        details.add_bad_request_violation("secret", "not this session's secret");
        let denied = Error::from(tonic::Status::with_error_details(Code::PermissionDenied, "secret: …", details));
        assert!(matches!(&denied, Error::PermissionDenied { field, .. } if field == "secret"), "{denied:?}");
        let operator = Error::from(tonic::Status::permission_denied("needs a token"));
        assert!(matches!(&operator, Error::PermissionDenied { field, description } if field.is_empty() && description == "needs a token"));
        assert!(matches!(Error::from(tonic::Status::internal("x")), Error::Server { code, .. } if code == "INTERNAL"));
        assert!(matches!(Error::from_code(Code::FailedPrecondition, "", &[("k".into(), "expected 2, got 5".into())]),
            Error::Conflict { field, .. } if field == "k"));
        for code in [Code::InvalidArgument, Code::Unauthenticated, Code::DataLoss] {
            assert_eq!(code_of_name(code_name(code)), Some(code));
        }
        assert_eq!(code_of_name("NOPE"), None);
    }

    #[test]
    fn snippets_are_short() {
        assert_eq!(snippet(b"  "), "an empty body");
        assert!(snippet(&[b'a'; 500]).ends_with("…`"));
    }
}
