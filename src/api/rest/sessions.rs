//! Session routes: create, list, describe, delete, reset and step a controller session.
//!
//! Every route under `/v1/sessions/{id}` needs the session's secret in the `X-Session-Secret`
//! header (creating the session answered it, once); missing or wrong is 403 naming `secret`.
//! Listing every session is an operator's call, answered only on a server with a token.

use std::convert::Infallible;
use std::time::Instant;

use axum::extract::{FromRequestParts, Path, State};
use axum::http::request::Parts;
use axum::http::{header, StatusCode};
use axum::response::{IntoResponse, Response};
use axum::Json;

use crate::api::metrics;
use crate::service::{Service, ServiceError, Sessions};

use super::dto::{CreateSessionRequest, CreatedSessionDto, ListSessionsReply, SessionInfoDto, StepReplyDto, StepRequest};
use super::problem::{ApiError, JsonBody, Problem};
use super::AppState;

/// The header that carries a session's secret on every call on the session.
pub const SECRET_HEADER: &str = "x-session-secret";

/// The `X-Session-Secret` header of a request (never a rejection: a missing secret is refused
/// by the service, as a wrong one is, after the session is found).
#[derive(Debug, Clone)]
pub(crate) struct SessionSecret(Option<String>);

impl SessionSecret {
    /// The secret to show the service: empty when none was given. A value that is not visible
    /// ASCII cannot be a secret the server handed out (they are hex), so it reads as a wrong one.
    fn as_str(&self) -> &str {
        self.0.as_deref().unwrap_or("")
    }

    /// The service error as a problem, telling a missing secret from a wrong one.
    fn explain(&self, e: ServiceError) -> ApiError {
        match e {
            ServiceError::PermissionDenied { .. } => ApiError::permission_denied(self.0.is_some()),
            e => ApiError::from(e),
        }
    }
}

impl<S: Send + Sync> FromRequestParts<S> for SessionSecret {
    type Rejection = Infallible;

    async fn from_request_parts(parts: &mut Parts, _state: &S) -> Result<Self, Self::Rejection> {
        let given = parts.headers.get(SECRET_HEADER).map(|v| v.to_str().unwrap_or("\u{0}").to_string());
        Ok(Self(given.filter(|v| !v.is_empty())))
    }
}

/// The path of every call under `/v1/sessions/{id}`.
#[derive(Debug, serde::Deserialize, utoipa::IntoParams)]
#[into_params(parameter_in = Path)]
pub(crate) struct SessionPath {
    /// Session id: 32 hex digits, after `NAME.` when the server has an instance name
    id: String,
}

/// The secret every call under `/v1/sessions/{id}` carries, as the OpenAPI document shows it
/// (the handlers read it with [`SessionSecret`], which never rejects).
#[derive(utoipa::IntoParams)]
#[into_params(parameter_in = Header)]
#[allow(dead_code)] // a description only: never built
pub(crate) struct SecretHeader {
    /// The session's secret (64 hex digits), as creating the session returned it; missing or wrong is 403
    #[param(rename = "X-Session-Secret")]
    secret: String,
}

/// The refusals every call under `/v1/sessions/{id}` may get, as the OpenAPI document shows
/// them.
#[derive(utoipa::IntoResponses)]
#[allow(dead_code)] // a description only: never built
pub(crate) enum SessionRefusals {
    /// `X-Session-Secret` missing or not this session's secret
    #[response(status = 403, content_type = "application/problem+json")]
    Forbidden(Problem),
    /// No such session
    #[response(status = 404, content_type = "application/problem+json")]
    NotFound(Problem),
}

/// Runs a service call, turning a panic into a logged 500 instead of a dropped connection
/// (the service's locks tolerate poisoning, so the session stays usable).
pub(crate) fn guarded<T>(f: impl FnOnce() -> Result<T, ServiceError>) -> Result<T, ApiError> {
    guarded_with(f, ApiError::from)
}

/// A call that changes a session ([`crate::api::call::changing`]).
async fn changing<T: Send + 'static>(
    state: &AppState,
    f: impl FnOnce(&Service) -> Result<T, ApiError> + Send + 'static,
) -> Result<T, ApiError> {
    crate::api::call::changing(&state.service, f).await.map_err(ApiError::from)?
}

/// A change to the session `id`, its refusals explained by `secret` ([`changing`], [`guarded_with`]).
async fn on_session<T: Send + 'static>(
    state: &AppState,
    id: String,
    secret: SessionSecret,
    f: impl FnOnce(&Sessions, &str, &str) -> Result<T, ServiceError> + Send + 'static,
) -> Result<T, ApiError> {
    changing(state, move |s| guarded_with(|| f(&s.sessions, &id, secret.as_str()), |e| secret.explain(e))).await
}

/// [`guarded`] with the service's refusals explained by `explain`.
fn guarded_with<T>(
    f: impl FnOnce() -> Result<T, ServiceError>,
    explain: impl FnOnce(ServiceError) -> ApiError,
) -> Result<T, ApiError> {
    crate::api::call::guarded(f).map_err(ApiError::from)?.map_err(explain)
}

/// Creates a controller session.
#[utoipa::path(
    post,
    path = "/v1/sessions",
    tag = "sessions",
    request_body(content = CreateSessionRequest, description = "Every field optional: `{}` (or an empty body) is the tuned controller tracking (1, 2, 3).",
        example = json!({"controller": {"estimator": "full-state", "ny": 12}, "reference": [0.5, 1, 1.5, 0, 0, 0, 0, 0]})),
    responses(
        (status = 201, description = "Created; `Location` names the session. The body's `secret` is returned only here: \
            send it as `X-Session-Secret` on every call on the session", body = CreatedSessionDto,
            headers(("Location" = String, description = "`/v1/sessions/{id}`"),
                    ("Cache-Control" = String, description = "`no-store`: the body carries the session's secret"))),
        (status = 400, description = "Malformed JSON", body = Problem, content_type = "application/problem+json"),
        (status = 422, description = "Invalid field", body = Problem, content_type = "application/problem+json"),
        (status = 429, description = "Session limit reached", body = Problem, content_type = "application/problem+json"),
    )
)]
pub(crate) async fn create_session(
    State(state): State<AppState>,
    JsonBody(body): JsonBody<CreateSessionRequest>,
) -> Result<Response, ApiError> {
    let config = body.to_config()?;
    let sessions = state.service.sessions.clone();
    // Building a controller is CPU work (a Riccati solve, the prediction matrices: about a
    // millisecond, far longer at the largest horizons): off the runtime threads, so steps on
    // other sessions never wait behind it.
    let created = super::missions::blocking(move || guarded(|| sessions.create(config))).await?;
    let location = format!("/v1/sessions/{}", created.id);
    let body = CreatedSessionDto { session: SessionInfoDto::from(&created.info), secret: created.secret };
    // The body carries a credential: no cache may keep it.
    let headers = [(header::LOCATION, location), (header::CACHE_CONTROL, "no-store".to_string())];
    Ok((StatusCode::CREATED, headers, Json(body)).into_response())
}

/// Lists every session (an operator's call).
///
/// Answered only when the server has a bearer token (which the caller then presented): the
/// list shows every session's id. Secrets are never listed.
#[utoipa::path(
    get,
    path = "/v1/sessions",
    tag = "sessions",
    responses(
        (status = 200, description = "Every live session, ordered by id (no secrets)", body = ListSessionsReply),
        (status = 403, description = "The server has no token, so there is no operator to answer", body = Problem, content_type = "application/problem+json"),
    )
)]
pub(crate) async fn list_sessions(State(state): State<AppState>) -> Result<Json<ListSessionsReply>, ApiError> {
    if !state.operator_calls {
        return Err(ApiError::operator_only("listing sessions"));
    }
    let all = guarded(|| Ok(state.service.sessions.list()))?;
    Ok(Json(ListSessionsReply { sessions: all.iter().map(SessionInfoDto::from).collect() }))
}

/// Describes one session.
#[utoipa::path(
    get,
    path = "/v1/sessions/{id}",
    tag = "sessions",
    params(SessionPath, SecretHeader),
    responses(
        (status = 200, description = "The session", body = SessionInfoDto),
        SessionRefusals,
    )
)]
pub(crate) async fn get_session(
    State(state): State<AppState>,
    Path(SessionPath { id }): Path<SessionPath>,
    secret: SessionSecret,
) -> Result<Json<SessionInfoDto>, ApiError> {
    let info = guarded_with(|| state.service.sessions.get(&id, secret.as_str()), |e| secret.explain(e))?;
    Ok(Json(SessionInfoDto::from(&info)))
}

/// Deletes a session.
#[utoipa::path(
    delete,
    path = "/v1/sessions/{id}",
    tag = "sessions",
    params(SessionPath, SecretHeader),
    responses(
        (status = 204, description = "Deleted"),
        SessionRefusals,
    )
)]
pub(crate) async fn delete_session(
    State(state): State<AppState>,
    Path(SessionPath { id }): Path<SessionPath>,
    secret: SessionSecret,
) -> Result<StatusCode, ApiError> {
    on_session(&state, id, secret, |s, id, secret| s.delete(id, secret)).await?;
    Ok(StatusCode::NO_CONTENT)
}

/// Back to step 0: fresh estimator, hover as the previous input.
#[utoipa::path(
    post,
    path = "/v1/sessions/{id}/reset",
    tag = "sessions",
    params(SessionPath, SecretHeader),
    responses(
        (status = 200, description = "The session after the reset (`next_k` = 0)", body = SessionInfoDto),
        SessionRefusals,
    )
)]
pub(crate) async fn reset_session(
    State(state): State<AppState>,
    Path(SessionPath { id }): Path<SessionPath>,
    secret: SessionSecret,
) -> Result<Json<SessionInfoDto>, ApiError> {
    let info = on_session(&state, id, secret, |s, id, secret| s.reset(id, secret)).await?;
    Ok(Json(SessionInfoDto::from(&info)))
}

/// One controller step.
///
/// Index `k` must be the session's next index; retrying one of the last 64 answered indices
/// answers that step's reply again (200) without stepping; a skipped index, or one older than
/// that window, is 409.
#[utoipa::path(
    post,
    path = "/v1/sessions/{id}/step",
    tag = "sessions",
    params(SessionPath, SecretHeader),
    request_body(content = StepRequest, example = json!({"k": 0, "outputs": [0, 0, 0, 0, 0, 0, 0, 0], "state": [0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0]})),
    responses(
        (status = 200, description = "The input to apply, with diagnostics", body = StepReplyDto),
        (status = 400, description = "Malformed JSON", body = Problem, content_type = "application/problem+json"),
        SessionRefusals,
        (status = 409, description = "Skipped or stale step index", body = Problem, content_type = "application/problem+json"),
        (status = 422, description = "Invalid field (vector length, missing state, …)", body = Problem, content_type = "application/problem+json"),
    )
)]
pub(crate) async fn step(
    State(state): State<AppState>,
    Path(SessionPath { id }): Path<SessionPath>,
    secret: SessionSecret,
    JsonBody(body): JsonBody<StepRequest>,
) -> Result<Response, ApiError> {
    let started = Instant::now();
    let input = body.into_input()?;
    // In memory, inline on the runtime thread: a step takes microseconds (a Clarabel solve, the
    // slow path, a few hundred), well under what a hop to the blocking pool would add.
    let reply = on_session(&state, id, secret, move |s, id, secret| s.step(id, secret, &input)).await?;
    let response = Json(StepReplyDto::from(&reply)).into_response();
    metrics::record_step("rest", started.elapsed(), &reply);
    Ok(response)
}

