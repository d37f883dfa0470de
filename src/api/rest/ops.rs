//! Operational routes, open without a token and outside the concurrency limit: liveness, readiness, Prometheus metrics.

use axum::extract::State;
use axum::http::header;
use axum::response::IntoResponse;
use axum::Json;

use crate::api::metrics;

use super::dto::HealthReply;
use super::AppState;

/// Liveness: the process answers.
#[utoipa::path(
    get,
    path = "/healthz",
    tag = "operations",
    security(()),
    responses((status = 200, description = "Alive", body = HealthReply))
)]
pub(crate) async fn healthz() -> Json<HealthReply> {
    Json(HealthReply { status: "ok".into() })
}

/// Readiness: the server is accepting requests (a server shutting down stops accepting
/// connections, so a probe then fails to connect).
#[utoipa::path(
    get,
    path = "/readyz",
    tag = "operations",
    security(()),
    responses((status = 200, description = "Serving", body = HealthReply))
)]
pub(crate) async fn readyz() -> Json<HealthReply> {
    Json(HealthReply { status: "ready".into() })
}

/// Prometheus metrics in the text exposition format.
#[utoipa::path(
    get,
    path = "/metrics",
    tag = "operations",
    security(()),
    responses((status = 200, description = "Prometheus text format", content_type = "text/plain", body = String))
)]
pub(crate) async fn metrics_text(State(state): State<AppState>) -> impl IntoResponse {
    let text = metrics::render(state.service.sessions.len());
    ([(header::CONTENT_TYPE, "text/plain; version=0.0.4; charset=utf-8")], text)
}
