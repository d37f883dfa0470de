//! The REST transport: an axum router over the [`Service`](crate::service::Service), JSON in and out, every failure as problem+json.
//!
//! Routes (bodies named as in the gRPC proto, vectors in docs/model.md §1 order, SI units):
//!
//! | route | what |
//! |---|---|
//! | `POST /v1/sessions` | create a session (`{}` works) → 201 |
//! | `GET /v1/sessions` | list sessions (an operator's call: 403 unless the server has a token) |
//! | `GET`, `DELETE /v1/sessions/{id}` | describe, delete (204) |
//! | `POST /v1/sessions/{id}/step` | one step; a retry of one of the last 64 `k` answers that step's reply, another `k` is 409 |
//! | `POST /v1/sessions/{id}/reset` | back to step 0 |
//! | `POST /v1/missions?format=json\|csv\|svg&compare=true` | fly one mission (the CLI's mission JSON; `{}` = the paper scenario), or one per control law |
//! | `POST /v1/sweeps` | start a sweep: `{"missions": [...]}` or `{"base": {...}, "grid": {"plant.payload_mass": [...]}}` → 202 |
//! | `GET`, `DELETE /v1/sweeps/{id}` | progress and results (`?trajectories=true` for full documents); cancel and drop |
//! | `GET /v1/scenarios/paper` | the paper scenario as a complete mission document |
//! | `GET /healthz`, `/readyz`, `/metrics` | liveness, readiness, Prometheus text (open, unlimited) |
//! | `GET /openapi.json`, `/docs` | OpenAPI 3.1 and Swagger UI (open, so a browser can load them) |
//!
//! `POST /v1/sessions` answers the session's secret (`secret`, only there); every
//! `/v1/sessions/{id}…` route needs it in the `X-Session-Secret` header (403 naming `secret`
//! when missing or wrong).
//!
//! Errors are RFC 9457 documents ([`problem`](crate::api::rest::problem)). Middleware, outermost first: tracing, body
//! limit, problem+json for any bare error, request counting; then on the API routes only:
//! bearer auth, load shedding over a global concurrency limit, the request timeout.

mod dto;
mod missions;
mod ops;
pub mod problem;
mod sessions;

use std::future::Future;
use std::sync::Arc;
use std::time::Duration;

use axum::error_handling::HandleErrorLayer;
use axum::extract::{DefaultBodyLimit, MatchedPath, Request, State};
use axum::http::{header, HeaderValue, Method, StatusCode};
use axum::middleware::{self, Next};
use axum::response::{IntoResponse, Response};
use axum::{BoxError, Extension, Router};
use tower::limit::GlobalConcurrencyLimitLayer;
use tower::ServiceBuilder;
use tower_http::catch_panic::CatchPanicLayer;
use tower_http::trace::TraceLayer;
use utoipa::openapi::security::{HttpAuthScheme, HttpBuilder, SecurityScheme};
use utoipa::{Modify, OpenApi};
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;
use utoipa_swagger_ui::SwaggerUi;

use crate::api::conn::{ConnectionOptions, Connections};
use crate::api::metrics;
use crate::service::Service;

pub use dto::{
    BoundValuesDto, CreateSessionRequest, CreatedSessionDto, FullResult, HealthReply, ListSessionsReply, MissionFailure,
    MissionSummary, SessionInfoDto, StepBoundsDto, StepReferenceDto, StepReplyDto, StepRequest, SweepItemDto, SweepRequest,
    SweepStarted, SweepStatusDto,
};
pub use problem::{ApiError, FieldViolation, JsonBody, Problem, PROBLEM_JSON};
pub use sessions::SECRET_HEADER;

/// How the REST server protects itself.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RestOptions {
    /// Bearer token required on every API route (`Authorization: Bearer <token>`); `None`
    /// turns auth off. `/healthz`, `/readyz`, `/metrics`, `/openapi.json` and `/docs` stay
    /// open. Default: none.
    pub auth_token: Option<String>,
    /// Largest request body accepted (bytes); larger is 413. Default 8 MiB.
    pub max_body_bytes: usize,
    /// Most API requests in flight at once; more are shed with 503 and `Retry-After` rather
    /// than queued (a late control input is useless). Default 512.
    pub concurrency_limit: usize,
    /// Longest an API request may take before it is answered with 503; a mission already
    /// running on the blocking pool finishes in the background. Default 60 s.
    pub request_timeout: Duration,
}

impl Default for RestOptions {
    fn default() -> Self {
        Self {
            auth_token: None,
            max_body_bytes: 8 * 1024 * 1024,
            concurrency_limit: 512,
            request_timeout: Duration::from_secs(60),
        }
    }
}

/// What the handlers share.
#[derive(Clone)]
pub(crate) struct AppState {
    service: Service,
    /// Whether the operator's routes (listing sessions) are answered: only behind a token.
    operator_calls: bool,
}

struct BearerAuth;

impl Modify for BearerAuth {
    fn modify(&self, openapi: &mut utoipa::openapi::OpenApi) {
        let components = openapi.components.get_or_insert_with(Default::default);
        components.add_security_scheme(
            "bearer",
            SecurityScheme::Http(
                HttpBuilder::new()
                    .scheme(HttpAuthScheme::Bearer)
                    .description(Some("Required when the server is started with a token."))
                    .build(),
            ),
        );
    }
}

#[derive(OpenApi)]
#[openapi(
    info(
        title = "payload-mpc",
        description = "Predictive control of a quadrotor with a cable-suspended payload.\n\n\
            Vectors follow docs/model.md §1, SI units: outputs `[x y z ψ θ φ α β]` (8; m, rad), state \
            `[x ẋ y ẏ z ż ψ ψ̇ θ θ̇ φ φ̇ α α̇ β β̇]` (16), inputs `[u1 τψ τθ τφ]` (4; N, N·m). \
            Mission bodies are the CLI's mission JSON: every field optional, unknown fields \
            rejected, `{}` is the paper scenario; `GET /v1/scenarios/paper` shows every field \
            with its default. Errors are RFC 9457 `application/problem+json` documents whose \
            `errors[].field` is the JSON path of the field at fault."
    ),
    modifiers(&BearerAuth),
    security(("bearer" = [])),
    tags(
        (name = "sessions", description = "Controller sessions: one controller per vehicle, stepped at its sampling rate"),
        (name = "missions", description = "Missions and sweeps on the simulated nonlinear plant"),
        (name = "operations", description = "Health, readiness and metrics (no token needed)"),
    ),
    components(schemas(Problem, FieldViolation))
)]
struct ApiDoc;

/// The OpenAPI 3.1 document of [`router`] (also served at `/openapi.json`, without the bearer
/// security requirement when the server has no token).
pub fn openapi() -> utoipa::openapi::OpenApi {
    parts().2
}

type Parts = (Router<AppState>, Router<AppState>, utoipa::openapi::OpenApi);

/// The API routes, the operational routes, and the OpenAPI document of both.
fn parts() -> Parts {
    let (api, mut doc) = OpenApiRouter::with_openapi(ApiDoc::openapi())
        .routes(routes!(sessions::create_session, sessions::list_sessions))
        .routes(routes!(sessions::get_session, sessions::delete_session))
        .routes(routes!(sessions::step))
        .routes(routes!(sessions::reset_session))
        .routes(routes!(missions::run_mission))
        .routes(routes!(missions::start_sweep))
        .routes(routes!(missions::get_sweep, missions::delete_sweep))
        .routes(routes!(missions::paper_scenario))
        .split_for_parts();
    let (ops, ops_doc) = OpenApiRouter::new()
        .routes(routes!(ops::healthz))
        .routes(routes!(ops::readyz))
        .routes(routes!(ops::metrics_text))
        .split_for_parts();
    doc.merge(ops_doc);
    document_middleware_responses(&mut doc);
    link_created_sessions(&mut doc);
    // An empty body reads as `{}`, which these two accept (utoipa can only say "optional" by
    // making the schema nullable too, and a `null` body is refused).
    for path in ["/v1/sessions", "/v1/missions"] {
        let body = doc.paths.paths.get_mut(path).and_then(|p| p.post.as_mut()).and_then(|op| op.request_body.as_mut());
        if let Some(utoipa::openapi::RefOr::T(body)) = body {
            body.required = Some(utoipa::openapi::Required::False);
        }
    }
    (api, ops, doc)
}

/// Links the create reply to the calls on the session it made: the body's `id` is their path id
/// and its `secret` their `X-Session-Secret`. Clients (and the property test's stateful phase)
/// learn from them that the secret travels from that reply to those headers.
fn link_created_sessions(doc: &mut utoipa::openapi::OpenApi) {
    use utoipa::openapi::link::LinkBuilder;
    use utoipa::openapi::RefOr;
    let created = doc.paths.paths.get_mut("/v1/sessions").and_then(|p| p.post.as_mut());
    let Some(RefOr::T(created)) = created.and_then(|op| op.responses.responses.get_mut("201")) else {
        return;
    };
    for (name, operation) in
        [("GetSession", "get_session"), ("Step", "step"), ("ResetSession", "reset_session"), ("DeleteSession", "delete_session")]
    {
        let link = LinkBuilder::new()
            .operation_id(operation)
            .parameter("path.id", "$response.body#/id")
            .parameter("header.X-Session-Secret", "$response.body#/secret")
            .description("The session just created, opened with its secret")
            .build();
        created.links.insert(name.to_string(), RefOr::T(link));
    }
}

/// Adds to every API operation the responses the middleware gives rather than its handler, so
/// that the document lists every status a client can get (the property test of
/// `tests/openapi/` holds the server to it): 401 (auth), 503 (load shedding, timeout), and
/// for a route with a body 400, 413 and 415; for a route with a path id, 400 (a segment that is
/// not UTF-8).
fn document_middleware_responses(doc: &mut utoipa::openapi::OpenApi) {
    use utoipa::openapi::{Content, Ref, ResponseBuilder};
    let problem = |description: &str| {
        ResponseBuilder::new()
            .description(description)
            .content(PROBLEM_JSON, Content::new(Some(Ref::from_schema_name("Problem"))))
            .build()
    };
    for (path, item) in doc.paths.paths.iter_mut() {
        if !path.starts_with("/v1/") {
            continue;
        }
        let has_id = path.contains('{');
        let ops = [&mut item.get, &mut item.post, &mut item.put, &mut item.delete, &mut item.patch];
        for op in ops.into_iter().flatten() {
            let has_body = op.request_body.is_some();
            let mut add = |status: &str, description: &str| {
                op.responses.responses.entry(status.to_string()).or_insert_with(|| problem(description).into());
            };
            add("401", "Bearer token missing or wrong (only when the server has a token); `WWW-Authenticate: Bearer`");
            add(
                "503",
                "Overloaded (too many requests in flight), over the request timeout, or the session store could \
                 not record a change; `Retry-After`",
            );
            if has_body {
                add("400", "Malformed JSON");
                add("413", "Body over the server's size limit");
                add("415", "Body not declared `application/json`");
            }
            if has_id {
                add("400", "A path segment that is not valid UTF-8");
            }
        }
    }
}

/// The REST API over `service`.
///
/// Serve it with [`serve`] or [`serve_with`] (connection limits, TCP_NODELAY, TLS), or with
/// `axum::serve` yourself, which has no header-read timeout and no connection cap:
///
/// ```no_run
/// # async fn run(listener: tokio::net::TcpListener, app: axum::Router) -> std::io::Result<()> {
/// payload_mpc::api::rest::serve(listener, app, async { /* signal */ }).await
/// # }
/// ```
pub fn router(service: Service, opts: RestOptions) -> Router {
    // Install the recorder before anything records, so that no early step is lost.
    metrics::prometheus();
    // Any configured token guards the routes; an empty one (refused at start by the CLI and
    // `server::run`) can never be presented, so it fails closed rather than open.
    let token = opts.auth_token;
    let auth = token.is_some();
    // The operator's routes need the operator's credential: with a token, `require_bearer` has
    // checked it before a handler runs.
    let state = AppState { service, operator_calls: auth };
    let (api, ops, doc) = parts();

    let limit = opts.concurrency_limit.max(1);
    let timeout = opts.request_timeout;
    // A route_layer is instantiated once per route: the global limit shares one semaphore
    // across them (a plain concurrency_limit would give every route its own budget).
    let shed = ServiceBuilder::new()
        .layer(HandleErrorLayer::new(move |e: BoxError| async move { overload_error(e, limit, timeout) }))
        .load_shed()
        .layer(GlobalConcurrencyLimitLayer::new(limit))
        .timeout(timeout);
    let mut api = api.route_layer(shed);
    // Auth outside the limit: a request without the token must not take a slot.
    if let Some(token) = token {
        api = api.route_layer(middleware::from_fn_with_state(Arc::<str>::from(token), require_bearer));
    }

    let mut doc = doc;
    if !auth {
        // Without a token no route needs one: the document says so, rather than promising a
        // 401 the server never gives.
        doc.security = None;
    }
    let docs = Router::from(SwaggerUi::new("/docs").url("/openapi.json", doc));
    Router::new()
        .merge(api.with_state(state.clone()))
        .merge(ops.with_state(state))
        .merge(docs)
        .fallback(no_route)
        .layer(middleware::from_fn(count_request))
        .layer(middleware::from_fn(problem_for_bare_errors))
        .layer(middleware::from_fn(end_json_with_newline))
        // A panic anywhere below (an extractor, a middleware, a handler's own code outside
        // `api::call`) is a problem+json 500, not a dropped connection.
        .layer(CatchPanicLayer::custom(panic_response))
        .layer(Extension(problem::BodyLimit(opts.max_body_bytes)))
        .layer(DefaultBodyLimit::max(opts.max_body_bytes))
        .layer(TraceLayer::new_for_http())
}

/// Serves `router` on `listener` under the default connection limits until `shutdown`
/// completes, then drains the open requests ([`serve_with`]).
pub async fn serve(
    listener: tokio::net::TcpListener,
    router: Router,
    shutdown: impl Future<Output = ()> + Send + 'static,
) -> std::io::Result<()> {
    serve_with(listener, router, &Connections::default(), None, shutdown).await
}

/// Serves `router` on `listener` (over TLS with `tls`) until `shutdown` completes, then stops
/// accepting, lets each connection finish its open requests, and returns once every
/// connection has ended.
///
/// Connections are admitted under `connections` ([`crate::api::conn`]): one over its cap gets
/// 503 `too-many-connections`; a connection must send its first bytes (and finish its TLS
/// handshake) within the preface timeout, and every HTTP/1 request head within the
/// header-read timeout.
pub async fn serve_with(
    listener: tokio::net::TcpListener,
    router: Router,
    connections: &Connections,
    tls: Option<&crate::api::tls::TlsIdentity>,
    shutdown: impl Future<Output = ()> + Send + 'static,
) -> std::io::Result<()> {
    let acceptor = connections.acceptor(listener);
    let options = *connections.options();
    let tls = tls.map(|t| t.acceptor());
    let cap = options.max_connections;
    let refusal = Router::new().fallback(move || async move { ApiError::too_many_connections(cap) });
    let (stop_tx, stop_rx) = tokio::sync::watch::channel(false);
    // Each connection task holds a sender; `recv` answers `None` once all of them are gone.
    let (open_tx, mut open_rx) = tokio::sync::mpsc::channel::<()>(1);
    tokio::pin!(shutdown);
    loop {
        let conn = tokio::select! {
            conn = acceptor.accept() => conn,
            () = &mut shutdown => break,
        };
        let over_cap = conn.info().over_cap;
        let app = if over_cap { refusal.clone() } else { router.clone() };
        let (tls, stop, open) = (tls.clone(), stop_rx.clone(), open_tx.clone());
        tokio::spawn(async move {
            match tls {
                None => serve_connection(conn, app, &options, over_cap, stop).await,
                Some(tls) => match tokio::time::timeout(options.preface_timeout, tls.accept(conn)).await {
                    Ok(Ok(stream)) => serve_connection(stream, app, &options, over_cap, stop).await,
                    Ok(Err(e)) => tracing::debug!(error = %e, "TLS handshake failed"),
                    Err(_) => tracing::debug!("TLS handshake timed out"),
                },
            }
            drop(open);
        });
    }
    drop(acceptor);
    let _ = stop_tx.send(true);
    drop(open_tx);
    let _ = open_rx.recv().await;
    Ok(())
}

/// One connection, HTTP/1 or HTTP/2 (by its first bytes), until it ends; once `stop` turns
/// true it finishes the requests it has and closes.
async fn serve_connection<IO>(
    io: IO,
    app: Router,
    options: &ConnectionOptions,
    over_cap: bool,
    mut stop: tokio::sync::watch::Receiver<bool>,
) where
    IO: tokio::io::AsyncRead + tokio::io::AsyncWrite + Unpin + Send + 'static,
{
    use hyper_util::rt::{TokioExecutor, TokioIo, TokioTimer};
    let mut builder = hyper_util::server::conn::auto::Builder::new(TokioExecutor::new());
    builder
        .http1()
        .timer(TokioTimer::new())
        .header_read_timeout(options.header_read_timeout)
        // A refusal closes its connection (`Connection: close`).
        .keep_alive(!over_cap);
    builder
        .http2()
        .timer(TokioTimer::new())
        .keep_alive_interval(crate::api::conn::KEEPALIVE_INTERVAL)
        .keep_alive_timeout(crate::api::conn::KEEPALIVE_TIMEOUT);
    let service = hyper_util::service::TowerToHyperService::new(app);
    let conn = builder.serve_connection_with_upgrades(TokioIo::new(io), service);
    tokio::pin!(conn);
    let mut stopping = false;
    loop {
        tokio::select! {
            ended = conn.as_mut() => {
                if let Err(e) = ended {
                    tracing::debug!(error = %e, "connection ended with an error");
                }
                return;
            }
            _ = stop.wait_for(|s| *s), if !stopping => {
                stopping = true;
                conn.as_mut().graceful_shutdown();
            }
        }
    }
}

fn overload_error(e: BoxError, limit: usize, timeout: Duration) -> ApiError {
    if e.is::<tower::load_shed::error::Overloaded>() {
        ApiError::overloaded(limit)
    } else if e.is::<tower::timeout::error::Elapsed>() {
        ApiError::timeout(timeout)
    } else {
        ApiError::internal(&format!("middleware error: {e}"))
    }
}

async fn require_bearer(State(token): State<Arc<str>>, req: Request, next: Next) -> Response {
    let given = req.headers().get(header::AUTHORIZATION).map(|v| v.as_bytes());
    match crate::api::auth::check(given, &token) {
        crate::api::auth::Verdict::Granted => next.run(req).await,
        verdict => ApiError::unauthorized(verdict == crate::api::auth::Verdict::Wrong).into_response(),
    }
}

async fn no_route(req: Request) -> ApiError {
    ApiError::no_route(req.uri().path())
}

/// The operation name of a route, as the gRPC method names it where there is one.
fn operation(method: &Method, path: Option<&str>) -> &'static str {
    match (method.as_str(), path.unwrap_or("")) {
        ("POST", "/v1/sessions") => "CreateSession",
        ("GET", "/v1/sessions") => "ListSessions",
        ("GET", "/v1/sessions/{id}") => "GetSession",
        ("DELETE", "/v1/sessions/{id}") => "DeleteSession",
        ("POST", "/v1/sessions/{id}/step") => "Step",
        ("POST", "/v1/sessions/{id}/reset") => "ResetSession",
        ("POST", "/v1/missions") => "RunMission",
        ("POST", "/v1/sweeps") => "StartSweep",
        ("GET", "/v1/sweeps/{id}") => "GetSweep",
        ("DELETE", "/v1/sweeps/{id}") => "DeleteSweep",
        ("GET", "/v1/scenarios/paper") => "GetPaperScenario",
        ("GET", "/healthz") => "Healthz",
        ("GET", "/readyz") => "Readyz",
        ("GET", "/metrics") => "Metrics",
        ("GET", "/openapi.json") => "OpenApi",
        (_, p) if p.starts_with("/docs") => "Docs",
        _ => "Other",
    }
}

async fn count_request(req: Request, next: Next) -> Response {
    let op = operation(req.method(), req.extensions().get::<MatchedPath>().map(MatchedPath::as_str));
    let response = next.run(req).await;
    metrics::record_request("rest", op, response.status().as_u16().to_string());
    response
}

/// Turns an error response that is not problem+json (axum's own 405, a rejection we did not
/// wrap) into one, keeping its status and headers, so that every failure has one shape.
/// The answer to a panic `CatchPanicLayer` caught: a problem+json 500 (the detail is logged).
fn panic_response(panic: Box<dyn std::any::Any + Send>) -> Response {
    ApiError::from(crate::api::call::Panicked::caught(panic.as_ref())).into_response()
}

/// Ends every JSON body (replies, problems, the OpenAPI document) with a newline, as a text
/// reply on a terminal should; the body streams on unchanged, with its length one more.
async fn end_json_with_newline(req: Request, next: Next) -> Response {
    use axum::body::{Body, HttpBody as _};
    use futures::StreamExt as _;

    let response = next.run(req).await;
    let is_json = response
        .headers()
        .get(header::CONTENT_TYPE)
        .and_then(|v| v.to_str().ok())
        .is_some_and(|ct| ct.starts_with("application/json") || ct.starts_with(PROBLEM_JSON));
    if !is_json {
        return response;
    }
    let (mut parts, body) = response.into_parts();
    if let Some(n) = body.size_hint().exact() {
        parts.headers.insert(header::CONTENT_LENGTH, HeaderValue::from(n + 1));
    } else {
        parts.headers.remove(header::CONTENT_LENGTH);
    }
    let newline = futures::stream::once(async { Ok::<_, axum::Error>(axum::body::Bytes::from_static(b"\n")) });
    Response::from_parts(parts, Body::from_stream(body.into_data_stream().chain(newline)))
}

async fn problem_for_bare_errors(req: Request, next: Next) -> Response {
    let (method, path) = (req.method().clone(), req.uri().path().to_string());
    let response = next.run(req).await;
    let status = response.status();
    let is_problem = response
        .headers()
        .get(header::CONTENT_TYPE)
        .and_then(|v| v.to_str().ok())
        .is_some_and(|ct| ct.starts_with(PROBLEM_JSON));
    if status.as_u16() < 400 || is_problem {
        return response;
    }
    let (mut parts, body) = response.into_parts();
    let text = axum::body::to_bytes(body, 64 * 1024).await.unwrap_or_default();
    let detail = String::from_utf8_lossy(&text).trim().to_string();
    let problem = if status == StatusCode::METHOD_NOT_ALLOWED {
        ApiError::method_not_allowed(method.as_str(), &path)
    } else if status == StatusCode::NOT_FOUND {
        ApiError::no_route(&path)
    } else {
        let reason = status.canonical_reason().unwrap_or("error");
        ApiError::other(status, if detail.is_empty() { reason.to_string() } else { detail })
    };
    let fresh = problem.into_response();
    parts.headers.insert(header::CONTENT_TYPE, HeaderValue::from_static(PROBLEM_JSON));
    parts.headers.remove(header::CONTENT_LENGTH);
    let (_, body) = fresh.into_parts();
    Response::from_parts(parts, body)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[tokio::test]
    async fn a_panic_below_the_handlers_guards_is_a_problem_500() {
        use tower::ServiceExt as _;
        let app: Router = Router::new()
            .route("/boom", axum::routing::get(|| async { panic!("boom") as &'static str }))
            .layer(CatchPanicLayer::custom(panic_response));
        let r = app.oneshot(Request::builder().uri("/boom").body(axum::body::Body::empty()).unwrap()).await.unwrap();
        assert_eq!(r.status(), StatusCode::INTERNAL_SERVER_ERROR);
        assert_eq!(r.headers()[header::CONTENT_TYPE], PROBLEM_JSON);
        let body = axum::body::to_bytes(r.into_body(), 1 << 16).await.unwrap();
        let text = String::from_utf8_lossy(&body);
        assert!(text.contains("internal") && !text.contains("boom"), "the panic's text is logged, not sent: {text}");
    }
}
