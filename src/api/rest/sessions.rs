//! Session routes: create, list, describe, delete, reset and step a controller session.

use std::panic::{catch_unwind, AssertUnwindSafe};
use std::time::Instant;

use axum::extract::{Path, State};
use axum::http::{header, StatusCode};
use axum::response::{IntoResponse, Response};
use axum::Json;

use crate::api::metrics;
use crate::service::ServiceError;

use super::dto::{CreateSessionRequest, ListSessionsReply, SessionInfoDto, StepReplyDto, StepRequest};
use super::problem::{ApiError, JsonBody, Problem};
use super::AppState;

/// Runs a service call, turning a panic into a logged 500 instead of a dropped connection
/// (the service's locks tolerate poisoning, so the session stays usable).
pub(crate) fn guarded<T>(f: impl FnOnce() -> Result<T, ServiceError>) -> Result<T, ApiError> {
    match catch_unwind(AssertUnwindSafe(f)) {
        Ok(r) => r.map_err(ApiError::from),
        Err(panic) => {
            let message = panic
                .downcast_ref::<&str>()
                .map(|s| s.to_string())
                .or_else(|| panic.downcast_ref::<String>().cloned())
                .unwrap_or_else(|| "a panic without a message".into());
            Err(ApiError::internal(&format!("panic in a service call: {message}")))
        }
    }
}

/// Creates a controller session.
#[utoipa::path(
    post,
    path = "/v1/sessions",
    tag = "sessions",
    request_body(content = CreateSessionRequest, description = "Every field optional: `{}` (or an empty body) is the tuned controller tracking (1, 2, 3).",
        example = json!({"controller": {"estimator": "full-state", "ny": 12}, "reference": [0.5, 1, 1.5, 0, 0, 0, 0, 0]})),
    responses(
        (status = 201, description = "Created; `Location` names the session", body = SessionInfoDto,
            headers(("Location" = String, description = "`/v1/sessions/{id}`"))),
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
    let info = super::missions::blocking(move || guarded(|| sessions.create(config).and_then(|id| sessions.get(&id)))).await?;
    let location = format!("/v1/sessions/{}", info.id);
    Ok((StatusCode::CREATED, [(header::LOCATION, location)], Json(SessionInfoDto::from(&info))).into_response())
}

/// Lists every session.
#[utoipa::path(
    get,
    path = "/v1/sessions",
    tag = "sessions",
    responses((status = 200, description = "Every live session, ordered by id", body = ListSessionsReply))
)]
pub(crate) async fn list_sessions(State(state): State<AppState>) -> Result<Json<ListSessionsReply>, ApiError> {
    let all = guarded(|| Ok(state.service.sessions.list()))?;
    Ok(Json(ListSessionsReply { sessions: all.iter().map(SessionInfoDto::from).collect() }))
}

/// Describes one session.
#[utoipa::path(
    get,
    path = "/v1/sessions/{id}",
    tag = "sessions",
    params(("id" = String, Path, description = "Session id (32 hex digits)")),
    responses(
        (status = 200, description = "The session", body = SessionInfoDto),
        (status = 404, description = "No such session", body = Problem, content_type = "application/problem+json"),
    )
)]
pub(crate) async fn get_session(
    State(state): State<AppState>,
    Path(id): Path<String>,
) -> Result<Json<SessionInfoDto>, ApiError> {
    let info = guarded(|| state.service.sessions.get(&id))?;
    Ok(Json(SessionInfoDto::from(&info)))
}

/// Deletes a session.
#[utoipa::path(
    delete,
    path = "/v1/sessions/{id}",
    tag = "sessions",
    params(("id" = String, Path, description = "Session id (32 hex digits)")),
    responses(
        (status = 204, description = "Deleted"),
        (status = 404, description = "No such session", body = Problem, content_type = "application/problem+json"),
    )
)]
pub(crate) async fn delete_session(
    State(state): State<AppState>,
    Path(id): Path<String>,
) -> Result<StatusCode, ApiError> {
    guarded(|| state.service.sessions.delete(&id))?;
    Ok(StatusCode::NO_CONTENT)
}

/// Back to step 0: fresh estimator, hover as the previous input.
#[utoipa::path(
    post,
    path = "/v1/sessions/{id}/reset",
    tag = "sessions",
    params(("id" = String, Path, description = "Session id (32 hex digits)")),
    responses(
        (status = 200, description = "The session after the reset (`next_k` = 0)", body = SessionInfoDto),
        (status = 404, description = "No such session", body = Problem, content_type = "application/problem+json"),
    )
)]
pub(crate) async fn reset_session(
    State(state): State<AppState>,
    Path(id): Path<String>,
) -> Result<Json<SessionInfoDto>, ApiError> {
    let info = guarded(|| state.service.sessions.reset(&id))?;
    Ok(Json(SessionInfoDto::from(&info)))
}

/// One controller step.
///
/// Index `k` must be the session's next index; retrying the last index answers the same
/// reply (200) without stepping again; a skipped or stale index is 409.
#[utoipa::path(
    post,
    path = "/v1/sessions/{id}/step",
    tag = "sessions",
    params(("id" = String, Path, description = "Session id (32 hex digits)")),
    request_body(content = StepRequest, example = json!({"k": 0, "outputs": [0, 0, 0, 0, 0, 0, 0, 0], "state": [0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0]})),
    responses(
        (status = 200, description = "The input to apply, with diagnostics", body = StepReplyDto),
        (status = 400, description = "Malformed JSON", body = Problem, content_type = "application/problem+json"),
        (status = 404, description = "No such session", body = Problem, content_type = "application/problem+json"),
        (status = 409, description = "Skipped or stale step index", body = Problem, content_type = "application/problem+json"),
        (status = 422, description = "Invalid field (vector length, missing state, …)", body = Problem, content_type = "application/problem+json"),
    )
)]
pub(crate) async fn step(
    State(state): State<AppState>,
    Path(id): Path<String>,
    JsonBody(body): JsonBody<StepRequest>,
) -> Result<Response, ApiError> {
    let started = Instant::now();
    let input = body.into_input()?;
    // Inline on the runtime thread: a step takes microseconds (a Clarabel solve, the slow path,
    // a few hundred), well under what a hop to the blocking pool would add to the latency.
    let reply = guarded(|| state.service.sessions.step(&id, &input))?;
    let response = Json(StepReplyDto::from(&reply)).into_response();
    metrics::record_step("rest", started.elapsed(), &reply);
    Ok(response)
}
