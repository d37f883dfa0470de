//! `serve`: the tonic server with the controller (behind the bearer-token check), health, reflection, a global concurrency limit and the connection limits.

use std::future::Future;
use std::time::Duration;

use tonic::service::interceptor::InterceptedService;
use tonic::transport::Server;
use tonic::{Code, Request, Status};
use tonic_health::ServingStatus;

use crate::api::auth::{self, Verdict};
use crate::api::conn::{ConnInfo, Connections, KEEPALIVE_INTERVAL, KEEPALIVE_TIMEOUT};
use crate::service::Service;

use super::controller::{count_request, ControllerService};
use super::pb::controller_server::ControllerServer;
use super::{FILE_DESCRIPTOR_SET, SERVICE_NAME};

/// How the gRPC server is run.
#[derive(Clone)]
pub struct GrpcOptions {
    /// When set, every controller call must carry `authorization: Bearer <token>` metadata
    /// (missing or wrong: `UNAUTHENTICATED`). Health and reflection stay open. The operator's
    /// call `ListSessions` is answered only when a token is set. Default: none.
    pub auth_token: Option<String>,
    /// Largest request message accepted (bytes); larger ones are refused with `OUT_OF_RANGE`
    /// before they are decoded. Default 4 MiB.
    pub max_message_bytes: usize,
    /// A `StepStream` with no request for this long is closed with `DEADLINE_EXCEEDED`.
    /// Default 30 s.
    pub stream_idle_timeout: Duration,
    /// Most requests in progress at once over all connections; over it a request is refused
    /// at once with `RESOURCE_EXHAUSTED` (load shedding, not queueing). 0 means no limit.
    /// A streaming call counts until its response starts. Default 1024.
    pub concurrency_limit: usize,
    /// Most HTTP/2 streams (calls) open at once on one connection, advertised to the client
    /// (`SETTINGS_MAX_CONCURRENT_STREAMS`): a client opening more waits for one to end. Open
    /// `StepStream`s count, and so do calls the concurrency limit above would not see (an
    /// open stream counts against it only until its response starts), so this bounds what one
    /// connection can hold (50,000 open streams took 0.6 GB). Default 256.
    pub max_streams_per_connection: u32,
    /// Serve TLS (HTTP/2 over rustls) with this identity instead of plaintext. Default: none.
    pub tls: Option<crate::api::tls::TlsIdentity>,
}

impl Default for GrpcOptions {
    fn default() -> Self {
        Self {
            auth_token: None,
            max_message_bytes: 4 * 1024 * 1024,
            stream_idle_timeout: Duration::from_secs(30),
            concurrency_limit: 1024,
            max_streams_per_connection: 256,
            tls: None,
        }
    }
}

impl std::fmt::Debug for GrpcOptions {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        // Never print the token itself.
        f.debug_struct("GrpcOptions")
            .field("auth_token", &self.auth_token.as_ref().map(|_| "<set>"))
            .field("max_message_bytes", &self.max_message_bytes)
            .field("stream_idle_timeout", &self.stream_idle_timeout)
            .field("concurrency_limit", &self.concurrency_limit)
            .field("max_streams_per_connection", &self.max_streams_per_connection)
            .field("tls", &self.tls.is_some())
            .finish()
    }
}

/// The bearer-token check in front of the controller service ([`crate::api::auth::check`], as
/// on REST).
#[derive(Clone)]
struct BearerAuth {
    token: std::sync::Arc<str>,
}

impl tonic::service::Interceptor for BearerAuth {
    fn call(&mut self, request: Request<()>) -> Result<Request<()>, Status> {
        let given = request.metadata().get("authorization").map(|v| v.as_bytes());
        let why = match auth::check(given, &self.token) {
            Verdict::Granted => return Ok(request),
            Verdict::Wrong => "wrong bearer token",
            Verdict::Missing => "missing `authorization: Bearer <token>` metadata",
        };
        // The interceptor runs before routing, so the method is not known here.
        count_request("unknown", Code::Unauthenticated);
        Err(Status::unauthenticated(why))
    }
}

/// Serves the controller on `listener` under the default connection limits ([`serve_with`]).
pub async fn serve(
    listener: tokio::net::TcpListener,
    service: Service,
    opts: GrpcOptions,
    shutdown: impl Future<Output = ()> + Send + 'static,
) -> Result<(), tonic::transport::Error> {
    serve_with(listener, service, opts, &Connections::default(), shutdown).await
}

/// Serves the controller on `listener` until `shutdown` completes, then stops accepting, ends
/// open `StepStream`s with `UNAVAILABLE` between two steps, and waits for the other calls in
/// progress (graceful shutdown).
///
/// Next to `payload_mpc.v1.Controller` it serves `grpc.health.v1.Health` (the controller
/// reported `SERVING`, then `NOT_SERVING` once shutdown starts) and server reflection v1 and
/// v1alpha. Connections are admitted under `connections` ([`crate::api::conn`]): every call on
/// one over its cap is `RESOURCE_EXHAUSTED`, a connection must send its preface (and finish
/// its TLS handshake) within the preface timeout, and HTTP/2 pings find dead peers.
pub async fn serve_with(
    listener: tokio::net::TcpListener,
    service: Service,
    opts: GrpcOptions,
    connections: &Connections,
    shutdown: impl Future<Output = ()> + Send + 'static,
) -> Result<(), tonic::transport::Error> {
    // Install the process's recorder before anything is recorded (idempotent).
    crate::api::metrics::prometheus();
    // Turned true when shutdown starts, so open StepStreams end instead of holding the server.
    let (draining_tx, draining) = tokio::sync::watch::channel(false);
    // The operator's calls need the operator's credential: with a token, the interceptor below
    // has checked it before any call arrives.
    // Any configured token guards the service, even one `auth::validate_token` would refuse
    // (the CLI and `server::run` refuse those at start): such a token can never be presented,
    // so it fails closed.
    let has_token = opts.auth_token.is_some();
    let (sessions, draining_seen) = (service.sessions.clone(), draining.clone());
    let controller = ControllerServer::new(
        ControllerService::new(service, opts.stream_idle_timeout, draining).with_operator_calls(has_token),
    )
    .max_decoding_message_size(opts.max_message_bytes);
    let auth = opts.auth_token.as_deref().map(|t| BearerAuth { token: t.into() });
    let (open, guarded) = match auth {
        None => (Some(controller), None),
        Some(check) => (None, Some(InterceptedService::new(controller, check))),
    };

    let (health, health_service) = tonic_health::server::health_reporter();
    health.set_service_status(SERVICE_NAME, ServingStatus::Serving).await;
    // The controller is NOT_SERVING while the session store cannot record changes (as REST's
    // /readyz is 503), and SERVING again once it can; checked every STORE_HEALTH_POLL.
    let watcher = {
        let (health, mut draining) = (health.clone(), draining_seen);
        tokio::spawn(async move {
            let mut serving = true;
            let mut tick = tokio::time::interval(STORE_HEALTH_POLL);
            loop {
                tokio::select! {
                    _ = tick.tick() => {}
                    _ = draining.changed() => return,
                }
                if *draining.borrow() {
                    return;
                }
                let now = sessions.can_record();
                if now != serving {
                    serving = now;
                    let status = if now { ServingStatus::Serving } else { ServingStatus::NotServing };
                    tracing::warn!(serving = now, "controller health follows the session store");
                    health.set_service_status(SERVICE_NAME, status).await;
                }
            }
        })
    };

    let reflection = || {
        tonic_reflection::server::Builder::configure()
            .register_encoded_file_descriptor_set(FILE_DESCRIPTOR_SET)
            .register_encoded_file_descriptor_set(tonic_health::pb::FILE_DESCRIPTOR_SET)
    };
    // The descriptor sets are compiled in, so these only fail on a broken build; serve the
    // controller regardless.
    let reflection_v1 =
        reflection().build_v1().map_err(|e| tracing::error!(error = %e, "reflection v1 disabled")).ok();
    let reflection_v1alpha = reflection()
        .build_v1alpha()
        .map_err(|e| tracing::error!(error = %e, "reflection v1alpha disabled"))
        .ok();

    // One semaphore shared by every connection (the layer is built once and cloned per
    // connection); tonic's own limit is per connection, which many connections get around.
    let limit = match opts.concurrency_limit {
        0 => tokio::sync::Semaphore::MAX_PERMITS,
        n => n.min(tokio::sync::Semaphore::MAX_PERMITS),
    };
    let shedding = tower::ServiceBuilder::new().load_shed().concurrency_limit(limit).into_inner();

    let options = *connections.options();
    let incoming = connections.acceptor(listener).into_stream();
    // The sender lives until the server is done (a dropped sender does not drain a stream).
    let draining_tx = std::sync::Arc::new(draining_tx);
    let drain = draining_tx.clone();
    let shutdown = async move {
        shutdown.await;
        health.set_service_status(SERVICE_NAME, ServingStatus::NotServing).await;
        let _ = drain.send(true);
    };
    let mut builder = Server::builder();
    if let Some(tls) = &opts.tls {
        builder = builder.tls_config(tls.tonic(options.preface_timeout))?;
    }
    // A panic below the services' own guards (`api::call`) is an `INTERNAL` status, not a
    // reset stream.
    let catch_panics = tower_http::catch_panic::CatchPanicLayer::custom(panic_status);
    let over_cap = tower::layer::layer_fn(move |inner| RefuseOverCap { inner, cap: options.max_connections });
    let served = builder
        .http2_keepalive_interval(Some(KEEPALIVE_INTERVAL))
        .http2_keepalive_timeout(Some(KEEPALIVE_TIMEOUT))
        .layer(catch_panics)
        .max_concurrent_streams(Some(opts.max_streams_per_connection.max(1)))
        .layer(over_cap)
        .layer(shedding)
        .add_service(health_service)
        .add_optional_service(open)
        .add_optional_service(guarded)
        .add_optional_service(reflection_v1)
        .add_optional_service(reflection_v1alpha)
        .serve_with_incoming_shutdown(incoming, shutdown)
        .await;
    watcher.abort();
    drop(draining_tx);
    served
}

/// Answers every call on a connection accepted over the cap with `RESOURCE_EXHAUSTED`
/// ([`crate::api::conn`] closes the connection soon after).
#[derive(Clone)]
struct RefuseOverCap<S> {
    inner: S,
    cap: usize,
}

type HttpResponse = tonic::codegen::http::Response<tonic::body::Body>;

impl<S, B> tower::Service<tonic::codegen::http::Request<B>> for RefuseOverCap<S>
where
    S: tower::Service<tonic::codegen::http::Request<B>, Response = HttpResponse>,
{
    type Response = HttpResponse;
    type Error = S::Error;
    type Future = futures::future::Either<std::future::Ready<Result<HttpResponse, S::Error>>, S::Future>;

    fn poll_ready(&mut self, cx: &mut std::task::Context<'_>) -> std::task::Poll<Result<(), Self::Error>> {
        self.inner.poll_ready(cx)
    }

    fn call(&mut self, request: tonic::codegen::http::Request<B>) -> Self::Future {
        if request.extensions().get::<ConnInfo>().is_some_and(|c| c.over_cap) {
            count_request("unknown", Code::ResourceExhausted);
            let why = format!(
                "too many connections: the server has its limit of {} open (--max-connections); retry shortly",
                self.cap
            );
            return futures::future::Either::Left(std::future::ready(Ok(Status::resource_exhausted(why).into_http())));
        }
        futures::future::Either::Right(self.inner.call(request))
    }
}

/// The answer to a panic `CatchPanicLayer` caught: `INTERNAL` (the detail is logged).
fn panic_status(panic: Box<dyn std::any::Any + Send>) -> tonic::codegen::http::Response<tonic::body::Body> {
    let _ = crate::api::call::Panicked::caught(panic.as_ref());
    tonic::Status::internal("internal error").into_http()
}

#[cfg(test)]
mod tests {
    use std::time::{Duration, Instant};

    use tonic_health::pb::health_check_response::ServingStatus as Health;
    use tonic_health::pb::{health_client::HealthClient, HealthCheckRequest};

    use crate::service::{Limits, Service, StepInput, SystemClock, WorkLimits};

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn the_controller_is_not_serving_while_the_store_cannot_commit_and_serving_after() {
        let path = std::env::temp_dir().join(format!("payload-mpc-grpc-health-{}.redb", std::process::id()));
        let _ = std::fs::remove_file(&path);
        let service = Service::durable(Limits::default(), WorkLimits::default(), SystemClock, &path).unwrap();
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
        let addr = listener.local_addr().unwrap();
        let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
        let server = tokio::spawn(super::serve(listener, service.clone(), super::GrpcOptions::default(), async {
            let _ = stopped.await;
        }));
        let channel = tonic::transport::Endpoint::from_shared(format!("http://{addr}")).unwrap().connect().await.unwrap();
        let health = HealthClient::new(channel);
        let status = || {
            let mut health = health.clone();
            async move {
                let request = HealthCheckRequest { service: super::SERVICE_NAME.into() };
                health.check(request).await.unwrap().into_inner().status
            }
        };
        assert_eq!(status().await, Health::Serving as i32);
        let s = service.sessions.create(Default::default()).unwrap();
        // A step the store cannot record, then failing probes for a few seconds.
        service.sessions.fail_next_commits(10);
        let step = StepInput { k: 0, outputs: vec![0.0; 8], state: None, reference: None, bounds: None };
        let sessions = service.sessions.clone();
        let (id, secret) = (s.id.clone(), s.secret.clone());
        let refused = tokio::task::spawn_blocking(move || sessions.step(&id, &secret, &step).is_err()).await.unwrap();
        assert!(refused);
        let start = Instant::now();
        while status().await != Health::NotServing as i32 {
            assert!(start.elapsed() < Duration::from_secs(10), "still SERVING while the store cannot commit");
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
        while status().await != Health::Serving as i32 {
            assert!(start.elapsed() < Duration::from_secs(30), "never SERVING again");
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
        drop(health);
        stop.send(()).unwrap();
        server.await.unwrap().unwrap();
        drop(service);
        let _ = std::fs::remove_file(&path);
    }

    #[test]
    fn a_caught_panic_is_internal_with_no_detail() {
        let r = super::panic_status(Box::new("boom"));
        assert_eq!(r.headers()["grpc-status"], "13");
        assert_eq!(r.headers()["grpc-message"], "internal%20error");
    }
}

/// How often the gRPC health status looks at the session store.
const STORE_HEALTH_POLL: std::time::Duration = std::time::Duration::from_millis(250);
