//! Operational routes, open without a token and outside the concurrency limit: liveness, readiness, Prometheus metrics.

use axum::extract::State;
use axum::http::{header, StatusCode};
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

/// Readiness: the server is accepting requests and can record changes. 503 while the session
/// store cannot commit (a full disk, a lost mount): changes would be refused, so a balancer
/// should send them elsewhere; it is 200 again once the store has committed a probe. A server
/// shutting down stops accepting connections, so a probe then fails to connect.
#[utoipa::path(
    get,
    path = "/readyz",
    tag = "operations",
    security(()),
    responses(
        (status = 200, description = "Serving", body = HealthReply),
        (status = 503, description = "The session store cannot record changes", body = HealthReply),
    )
)]
pub(crate) async fn readyz(State(state): State<AppState>) -> (StatusCode, Json<HealthReply>) {
    readiness(&state.service)
}

/// The readiness answer for `service`.
fn readiness(service: &crate::service::Service) -> (StatusCode, Json<HealthReply>) {
    if service.sessions.can_record() {
        (StatusCode::OK, Json(HealthReply { status: "ready".into() }))
    } else {
        (StatusCode::SERVICE_UNAVAILABLE, Json(HealthReply { status: "store-unavailable".into() }))
    }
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::service::{Limits, Service, SystemClock, WorkLimits};

    #[test]
    fn readiness_is_503_while_the_store_cannot_commit_and_200_again_after() {
        let path = std::env::temp_dir().join(format!("payload-mpc-readyz-{}.redb", std::process::id()));
        let _ = std::fs::remove_file(&path);
        let service = Service::durable(Limits::default(), WorkLimits::default(), SystemClock, &path).unwrap();
        assert_eq!(readiness(&service).0, StatusCode::OK);
        let s = service.sessions.create(Default::default()).unwrap();
        // A step the store cannot record, then two failing probes.
        service.sessions.fail_next_commits(3);
        let step = crate::service::StepInput { k: 0, outputs: vec![0.0; 8], state: None, reference: None, bounds: None };
        assert!(service.sessions.step(&s.id, &s.secret, &step).is_err());
        let (status, Json(body)) = readiness(&service);
        assert_eq!((status, body.status.as_str()), (StatusCode::SERVICE_UNAVAILABLE, "store-unavailable"));
        let start = std::time::Instant::now();
        while readiness(&service).0 != StatusCode::OK {
            assert!(start.elapsed() < std::time::Duration::from_secs(20), "never ready again");
            std::thread::sleep(std::time::Duration::from_millis(20));
        }
        assert_eq!(service.sessions.step(&s.id, &s.secret, &step).unwrap().k, 0);
        drop(service);
        let _ = std::fs::remove_file(&path);
    }
}
