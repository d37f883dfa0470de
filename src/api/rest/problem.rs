//! Every REST failure as an RFC 9457 `application/problem+json` document, and the JSON body extractor that produces them.
//!
//! Problem types (the `type` member; `title` is fixed per type):
//!
//! | type (`urn:payload-mpc:problem:…`) | status | when |
//! |---|---|---|
//! | `malformed-json` | 400 | the body is not JSON (syntax, truncated, not UTF-8) |
//! | `unauthorized` | 401 | bearer token missing or wrong (`WWW-Authenticate: Bearer`) |
//! | `permission-denied` | 403 | the `X-Session-Secret` header is missing or is not the session's secret (field `secret`); listing sessions on a server without a token |
//! | `not-found` | 404 | unknown session, sweep or route |
//! | `method-not-allowed` | 405 | known route, other method |
//! | `failed-precondition` | 409 | a skipped or stale step index `k` |
//! | `cancelled` | 409 | the work was cancelled before it ran |
//! | `payload-too-large` | 413 | the body exceeds the configured limit |
//! | `unsupported-media-type` | 415 | a body that is not declared `application/json` |
//! | `invalid-argument` | 422 | valid JSON that does not fit: wrong type, unknown or missing field, wrong vector length, value out of range |
//! | `resource-exhausted` | 429 | a server limit (sessions, running sweeps); `Retry-After` |
//! | `overloaded` | 503 | too many requests in flight (load shedding); `Retry-After` |
//! | `timeout` | 503 | the request took longer than the server's timeout; `Retry-After` |
//! | `too-many-connections` | 503 | the connection came in over the server's connection cap (`--max-connections`); `Retry-After`, `Connection: close` |
//! | `unavailable` | 503 | the session store could not record the change (nothing changed); `Retry-After` |
//! | `bad-request` | 4xx | any other client error axum itself answers (kept status) |
//! | `internal` | 500 | a bug; the detail is logged, the client gets a generic one |
//!
//! `errors` lists the fields at fault, each as `{"field", "message"}`, the field a dotted JSON
//! path from the body's root (`outputs`, `controller.ny`, `reference.preview[2]`) and the
//! message saying what was expected and what was given.

use axum::body::Bytes;
use axum::extract::{FromRequest, Request};
use axum::http::{header, HeaderMap, HeaderValue, StatusCode};
use axum::response::{IntoResponse, Response};

use serde::de::DeserializeOwned;
use serde::Serialize;
use utoipa::ToSchema;

use crate::doc::{json_path, InputError, Strict};
use crate::service::ServiceError;
use crate::sim::SimError;

/// What a client is told when the session store could not record a change.
pub(crate) const UNAVAILABLE: &str = "the session store could not record the change; nothing was changed, retry the request";

/// The media type of every error body.
pub const PROBLEM_JSON: &str = "application/problem+json";

/// One field at fault.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, ToSchema)]
pub struct FieldViolation {
    /// Dotted JSON path of the field from the body's root (`controller.ny`, `outputs`,
    /// `reference.preview[2]`), a query parameter's name, `id` for a path id, or `body`
    /// for the body as a whole.
    pub field: String,
    /// What is wrong: expected versus got.
    pub message: String,
}

/// An RFC 9457 problem document.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, ToSchema)]
pub struct Problem {
    /// Problem type URI, `urn:payload-mpc:problem:<kind>` (see the module docs for the list).
    #[serde(rename = "type")]
    pub type_: String,
    /// Short summary of the problem type (the same for every problem of a type).
    pub title: String,
    /// HTTP status code.
    pub status: u16,
    /// What went wrong with this request.
    pub detail: String,
    /// The fields at fault (may be empty).
    pub errors: Vec<FieldViolation>,
}

/// A failed request, on its way to becoming a problem response.
#[derive(Debug, Clone)]
pub struct ApiError {
    status: StatusCode,
    kind: &'static str,
    title: &'static str,
    detail: String,
    errors: Vec<FieldViolation>,
    retry_after: Option<u64>,
    www_authenticate: Option<&'static str>,
}

impl ApiError {
    fn new(status: StatusCode, kind: &'static str, title: &'static str, detail: impl Into<String>) -> Self {
        Self {
            status,
            kind,
            title,
            detail: detail.into(),
            errors: Vec::new(),
            retry_after: None,
            www_authenticate: None,
        }
    }

    /// The HTTP status.
    pub fn status(&self) -> StatusCode {
        self.status
    }

    /// The problem document this error is sent as.
    pub fn problem(&self) -> Problem {
        Problem {
            type_: format!("urn:payload-mpc:problem:{}", self.kind),
            title: self.title.to_string(),
            status: self.status.as_u16(),
            detail: self.detail.clone(),
            errors: self.errors.clone(),
        }
    }

    fn with_field(mut self, field: impl Into<String>, message: impl Into<String>) -> Self {
        self.errors.push(FieldViolation { field: field.into(), message: message.into() });
        self
    }

    /// 422: a field has a value the request does not accept.
    pub fn invalid(field: impl Into<String>, message: impl Into<String>) -> Self {
        let (field, message) = (field.into(), message.into());
        Self::new(
            StatusCode::UNPROCESSABLE_ENTITY,
            "invalid-argument",
            "Invalid argument",
            format!("{field}: {message}"),
        )
        .with_field(field, message)
    }

    /// 400: the body is not JSON.
    pub fn malformed(message: impl Into<String>) -> Self {
        let message = message.into();
        Self::new(
            StatusCode::BAD_REQUEST,
            "malformed-json",
            "Malformed JSON",
            format!("the body is not valid JSON: {message}"),
        )
        .with_field("body", message)
    }

    /// 404 for an unknown route.
    pub fn no_route(path: &str) -> Self {
        Self::new(StatusCode::NOT_FOUND, "not-found", "Not found", format!("no route `{path}`"))
    }

    /// 405 for a known route asked with another method.
    pub fn method_not_allowed(method: &str, path: &str) -> Self {
        Self::new(
            StatusCode::METHOD_NOT_ALLOWED,
            "method-not-allowed",
            "Method not allowed",
            format!("`{path}` does not accept {method}"),
        )
    }

    /// 401 with a `WWW-Authenticate: Bearer` challenge.
    pub fn unauthorized(given: bool) -> Self {
        let (detail, challenge) = if given {
            ("the bearer token is not valid", r#"Bearer realm="payload-mpc", error="invalid_token""#)
        } else {
            ("this route needs `Authorization: Bearer <token>`", r#"Bearer realm="payload-mpc""#)
        };
        let mut e = Self::new(StatusCode::UNAUTHORIZED, "unauthorized", "Unauthorized", detail)
            .with_field("authorization", detail);
        e.www_authenticate = Some(challenge);
        e
    }

    /// 403 about the session secret: `given` says whether the request carried one at all (a
    /// wrong one and none are refused alike; only the message differs).
    pub fn permission_denied(given: bool) -> Self {
        let message = if given {
            "the `X-Session-Secret` header is not this session's secret; send the secret that creating the session returned"
        } else {
            "expected the session's secret in the `X-Session-Secret` header (creating the session returned it), got none"
        };
        Self::new(StatusCode::FORBIDDEN, "permission-denied", "Permission denied", message).with_field("secret", message)
    }

    /// 403 for an operator's route on a server that has no operator credential (no token).
    pub fn operator_only(what: &str) -> Self {
        Self::new(
            StatusCode::FORBIDDEN,
            "permission-denied",
            "Permission denied",
            format!(
                "{what} is an operator's call: it needs the server started with a bearer token (`--auth-token`), \
                 sent as `Authorization: Bearer <token>`"
            ),
        )
    }

    /// 503: the session store could not record a change; nothing changed, a retry may work.
    pub fn unavailable(detail: impl Into<String>) -> Self {
        let mut e = Self::new(StatusCode::SERVICE_UNAVAILABLE, "unavailable", "Unavailable", detail);
        e.retry_after = Some(1);
        e
    }

    /// 413: the body is larger than the limit.
    pub fn too_large(limit: usize) -> Self {
        Self::new(
            StatusCode::PAYLOAD_TOO_LARGE,
            "payload-too-large",
            "Payload too large",
            format!("the body exceeds the limit of {limit} bytes"),
        )
        .with_field("body", format!("expected at most {limit} bytes"))
    }

    /// 415: a body that is not declared as JSON.
    pub fn unsupported_media_type(got: &str) -> Self {
        Self::new(
            StatusCode::UNSUPPORTED_MEDIA_TYPE,
            "unsupported-media-type",
            "Unsupported media type",
            format!("expected `Content-Type: application/json`, got `{got}`"),
        )
        .with_field("content-type", format!("expected application/json, got {got}"))
    }

    /// 503 from load shedding: too many requests in flight.
    pub fn overloaded(limit: usize) -> Self {
        let mut e = Self::new(
            StatusCode::SERVICE_UNAVAILABLE,
            "overloaded",
            "Overloaded",
            format!("the server is handling its limit of {limit} requests; retry shortly"),
        );
        e.retry_after = Some(1);
        e
    }

    /// 503 on a connection accepted over the connection cap ([`crate::api::conn`]).
    pub fn too_many_connections(cap: usize) -> Self {
        let mut e = Self::new(
            StatusCode::SERVICE_UNAVAILABLE,
            "too-many-connections",
            "Too many connections",
            format!("the server has its limit of {cap} connections open (--max-connections); retry shortly"),
        );
        e.retry_after = Some(1);
        e
    }

    /// 503 from the request timeout.
    pub fn timeout(after: std::time::Duration) -> Self {
        let mut e = Self::new(
            StatusCode::SERVICE_UNAVAILABLE,
            "timeout",
            "Timeout",
            format!("the request took longer than the server's limit of {} s", after.as_secs_f64()),
        );
        e.retry_after = Some(1);
        e
    }

    /// Any other error status, with this detail.
    pub fn other(status: StatusCode, detail: impl Into<String>) -> Self {
        let kind = if status.is_server_error() { "internal" } else { "bad-request" };
        let title = status.canonical_reason().unwrap_or("Error");
        Self::new(status, kind, title, detail)
    }

    /// 500 with a generic detail; `log` goes to the log only.
    pub fn internal(log: &str) -> Self {
        tracing::error!(error = log, "internal error answering a REST request");
        Self::new(
            StatusCode::INTERNAL_SERVER_ERROR,
            "internal",
            "Internal error",
            "the server failed to answer; the failure is logged",
        )
    }

    /// 422 from a document's error (its path is already the document's; the document itself
    /// is the body).
    pub fn from_input(e: InputError) -> Self {
        let field = if e.path == "mission" { "body".to_string() } else { e.path.indexed() };
        Self::invalid(field, e.message)
    }
}

impl From<ServiceError> for ApiError {
    fn from(e: ServiceError) -> Self {
        let field = json_path(&e.field());
        // The service names channels (`controller.q.alpha`); the body has arrays (`controller.q[6]`).
        let path = if field.is_empty() { "body".to_string() } else { field.indexed() };
        match &e {
            ServiceError::InvalidArgument { .. }
            | ServiceError::Controller(_)
            | ServiceError::Mission(SimError::InvalidField { .. } | SimError::Setup(_)) => {
                Self::invalid(path, e.reason())
            }
            ServiceError::Mission(SimError::Panicked { .. }) | ServiceError::Internal(_) => {
                Self::internal(&format!("{e:?}"))
            }
            ServiceError::NotFound { .. } => Self::new(StatusCode::NOT_FOUND, "not-found", "Not found", e.to_string())
                .with_field("id", e.to_string()),
            ServiceError::FailedPrecondition { .. } => Self::new(
                StatusCode::CONFLICT,
                "failed-precondition",
                "Failed precondition",
                format!("{path}: {}", e.reason()),
            )
            .with_field(path, e.reason()),
            ServiceError::ResourceExhausted { .. } => {
                let mut out =
                    Self::new(StatusCode::TOO_MANY_REQUESTS, "resource-exhausted", "Resource exhausted", e.to_string());
                out.retry_after = Some(5);
                out
            }
            ServiceError::Cancelled => Self::new(StatusCode::CONFLICT, "cancelled", "Cancelled", e.to_string()),
            ServiceError::PermissionDenied { .. } => Self::permission_denied(true),
            ServiceError::Unavailable(detail) => {
                // The store's own reason may name internals: logged, not sent.
                tracing::warn!(detail = %detail, "session store unavailable answering a REST request");
                Self::unavailable(UNAVAILABLE)
            }
        }
    }
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        let body = serde_json::to_vec(&self.problem()).unwrap_or_else(|_| b"{}".to_vec());
        let mut headers = HeaderMap::new();
        headers.insert(header::CONTENT_TYPE, HeaderValue::from_static(PROBLEM_JSON));
        if let Some(s) = self.retry_after {
            headers.insert(header::RETRY_AFTER, HeaderValue::from(s));
        }
        if let Some(c) = self.www_authenticate {
            headers.insert(header::WWW_AUTHENTICATE, HeaderValue::from_static(c));
        }
        (self.status, headers, body).into_response()
    }
}

/// Whether a `Content-Type` value is JSON (`application/json`, `application/*+json`, any
/// parameters).
fn is_json(content_type: &str) -> bool {
    let essence = content_type.split(';').next().unwrap_or("").trim().to_ascii_lowercase();
    essence == "application/json" || (essence.starts_with("application/") && essence.ends_with("+json"))
}

/// The body's bytes, checked to be declared JSON; an empty body reads as `{}` (every request
/// body of this API has all-optional fields or names what is missing).
async fn json_bytes(req: Request) -> Result<Bytes, ApiError> {
    let content_type = req.headers().get(header::CONTENT_TYPE).map(|v| v.to_str().unwrap_or("(not text)").to_string());
    let limit = req.extensions().get::<BodyLimit>().map(|l| l.0);
    let bytes = Bytes::from_request(req, &()).await.map_err(|rejection| {
        if rejection.status() == StatusCode::PAYLOAD_TOO_LARGE {
            ApiError::too_large(limit.unwrap_or_default())
        } else {
            ApiError::malformed(rejection.body_text())
        }
    })?;
    if bytes.iter().all(u8::is_ascii_whitespace) {
        return Ok(Bytes::from_static(b"{}"));
    }
    match content_type {
        Some(ct) if is_json(&ct) => Ok(bytes),
        Some(ct) => Err(ApiError::unsupported_media_type(&ct)),
        None => Err(ApiError::unsupported_media_type("(none)")),
    }
}

/// The configured body limit, put in the request extensions so the extractor can say it.
#[derive(Debug, Clone, Copy)]
pub(crate) struct BodyLimit(pub usize);

/// A `serde_path_to_error` failure as a problem naming the field.
pub(crate) fn json_error(e: serde_path_to_error::Error<serde_json::Error>) -> ApiError {
    if !e.inner().is_data() {
        return ApiError::malformed(e.into_inner().to_string());
    }
    ApiError::from_input(InputError::from_json(e))
}

/// `Json<T>` with every rejection as a problem naming the field (axum's own rejections are
/// text/plain and say neither field nor path).
#[derive(Debug, Clone, Copy, Default)]
pub struct JsonBody<T>(pub T);

impl<T: DeserializeOwned, S: Send + Sync> FromRequest<S> for JsonBody<T> {
    type Rejection = ApiError;

    async fn from_request(req: Request, _state: &S) -> Result<Self, Self::Rejection> {
        let bytes = json_bytes(req).await?;
        let mut de = serde_json::Deserializer::from_slice(&bytes);
        let value: Strict<T> = serde_path_to_error::deserialize(&mut de).map_err(json_error)?;
        de.end().map_err(|e| ApiError::malformed(e.to_string()))?;
        Ok(Self(value.0))
    }
}

/// Query parameters as `(name, value)` pairs; names must be among `known`, each at most once.
/// Hand-parsed so that an error names the parameter (the values here are plain words).
pub(crate) fn query_pairs<'a>(query: Option<&'a str>, known: &[&str]) -> Result<Vec<(&'a str, &'a str)>, ApiError> {
    let mut out: Vec<(&str, &str)> = Vec::new();
    for pair in query.unwrap_or("").split('&').filter(|p| !p.is_empty()) {
        let (name, value) = pair.split_once('=').unwrap_or((pair, ""));
        if !known.contains(&name) {
            return Err(ApiError::invalid(
                name,
                format!("expected one of the query parameters {}, got `{name}`", known.join(", ")),
            ));
        }
        if out.iter().any(|(n, _)| *n == name) {
            return Err(ApiError::invalid(name, "expected the query parameter at most once, got it twice"));
        }
        out.push((name, value));
    }
    Ok(out)
}

/// The words [`query_bool`] accepts, true ones first.
const QUERY_BOOL_WORDS: [&str; 5] = ["true", "1", "", "false", "0"];

/// A boolean query value: `true`/`false`/`1`/`0`, or empty (a bare `?name`) for true.
pub(crate) fn query_bool(name: &str, value: &str) -> Result<bool, ApiError> {
    match QUERY_BOOL_WORDS.iter().position(|w| *w == value) {
        Some(i) => Ok(i < 3),
        None => Err(ApiError::invalid(name, format!("expected true or false, got `{value}`"))),
    }
}

/// The OpenAPI schema of a [`query_bool`] parameter: the exact words it accepts (a plain
/// `boolean` would promise that `?name` and `?name=1` are refused).
pub(crate) struct QueryBool;

impl utoipa::PartialSchema for QueryBool {
    fn schema() -> utoipa::openapi::RefOr<utoipa::openapi::schema::Schema> {
        use utoipa::openapi::schema::{ObjectBuilder, Type};
        ObjectBuilder::new()
            .schema_type(Type::String)
            .enum_values(Some(QUERY_BOOL_WORDS))
            .description(Some("`true`, `1` or empty (a bare `?name`) for true; `false` or `0` for false"))
            .into()
    }
}

impl From<crate::api::call::Panicked> for ApiError {
    fn from(p: crate::api::call::Panicked) -> Self {
        Self::internal(&p.to_string())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Debug, serde::Deserialize)]
    #[serde(deny_unknown_fields)]
    #[allow(dead_code)]
    struct Inner {
        n: u64,
    }

    #[derive(Debug, serde::Deserialize)]
    #[serde(deny_unknown_fields)]
    #[allow(dead_code)]
    struct Outer {
        inner: Option<Inner>,
        v: Option<Vec<f64>>,
    }

    fn field_of(text: &str) -> (StatusCode, String) {
        let mut de = serde_json::Deserializer::from_str(text);
        let e = serde_path_to_error::deserialize::<_, Outer>(&mut de).unwrap_err();
        let e = json_error(e);
        (e.status(), e.problem().errors[0].field.clone())
    }

    #[test]
    fn errors_name_the_field() {
        assert_eq!(field_of(r#"{"inner": {"n": "a"}}"#), (StatusCode::UNPROCESSABLE_ENTITY, "inner.n".into()));
        assert_eq!(field_of(r#"{"inner": {}}"#).1, "inner.n");
        assert_eq!(field_of(r#"{"bogus": 1}"#).1, "bogus");
        assert_eq!(field_of(r#"{"inner": {"n": 1, "m": 2}}"#).1, "inner.m");
        assert_eq!(field_of(r#"{"v": [1, "x"]}"#).1, "v[1]");
        assert_eq!(field_of(r#"[]"#).1, "body");
        assert_eq!(field_of(r#"{"v": [1,"#), (StatusCode::BAD_REQUEST, "body".into()));
    }

    #[test]
    fn a_refused_secret_is_403_naming_it() {
        for given in [false, true] {
            let e = ApiError::permission_denied(given);
            let p = e.problem();
            assert_eq!((p.status, p.type_.as_str()), (403, "urn:payload-mpc:problem:permission-denied"));
            assert_eq!(p.errors[0].field, "secret");
            assert!(p.detail.contains("X-Session-Secret"), "{}", p.detail);
            assert_eq!(p.detail.contains("got none"), !given, "{}", p.detail);
        }
        let from_service = ApiError::from(ServiceError::PermissionDenied { id: "abc".into() });
        assert_eq!(from_service.status(), StatusCode::FORBIDDEN);
    }

    #[test]
    fn an_unavailable_store_is_503_with_retry_after() {
        let e = ApiError::from(ServiceError::Unavailable("disk /var/x full".into()));
        assert_eq!(e.problem().type_, "urn:payload-mpc:problem:unavailable");
        assert!(!e.problem().detail.contains("/var/x"));
        let response = e.into_response();
        assert_eq!(response.status(), StatusCode::SERVICE_UNAVAILABLE);
        assert_eq!(response.headers()[header::RETRY_AFTER], "1");
    }

    #[test]
    fn json_media_types() {
        assert!(is_json("application/json"));
        assert!(is_json("Application/JSON; charset=utf-8"));
        assert!(is_json("application/merge-patch+json"));
        assert!(!is_json("text/plain"));
        assert!(!is_json("application/x-www-form-urlencoded"));
    }
}
