//! The REST client: the service's routes in the crate's types over reqwest (HTTP/1.1, plaintext or TLS), problem+json errors as the crate's `Error`.

use std::time::Duration;

use reqwest::header::{HeaderValue, AUTHORIZATION, RETRY_AFTER};
use reqwest::{Method, RequestBuilder, Url};
use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};
use serde_json::{json, Value};

use crate::error::{chain, from_problem, snippet};
use crate::tls::{handshake_error, tls_cause, TlsConfig};
use crate::types::{
    Health, MissionResult, NewSession, Reference, SessionConfig, SessionInfo, SessionKey, StepBounds, StepReply,
    StepRequest, SweepProgress,
};
use crate::{Error, Result};

/// How often a sweep is polled at first; the interval doubles up to [`SWEEP_POLL_MAX`].
const SWEEP_POLL_MIN: Duration = Duration::from_millis(20);
/// The longest interval between two polls of a sweep.
const SWEEP_POLL_MAX: Duration = Duration::from_millis(250);

/// A REST client of the controller service. Cheap to clone (clones share one connection
/// pool); every method takes `&self`.
#[derive(Clone)]
pub struct RestClient {
    http: reqwest::Client,
    base: Url,
    token: Option<HeaderValue>,
}

impl std::fmt::Debug for RestClient {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        // Never print the token itself.
        f.debug_struct("RestClient")
            .field("base", &self.base.as_str())
            .field("token", &self.token.as_ref().map(|_| "<set>"))
            .finish()
    }
}

/// The body of `POST /v1/sessions/{id}/step`.
#[derive(Serialize)]
struct StepBody<'a> {
    k: u64,
    outputs: &'a [f64; 8],
    #[serde(skip_serializing_if = "Option::is_none")]
    state: Option<&'a [f64; 16]>,
    #[serde(skip_serializing_if = "Option::is_none")]
    reference: Option<&'a Reference>,
    #[serde(skip_serializing_if = "Option::is_none")]
    bounds: Option<&'a StepBounds>,
}

/// The reply of `POST /v1/sessions`: the session and, only there, its secret.
#[derive(Deserialize)]
struct Created {
    #[serde(flatten)]
    info: SessionInfo,
    secret: String,
}

/// The header that carries a session's secret on every call on the session.
const SECRET_HEADER: &str = "x-session-secret";

#[derive(Deserialize)]
struct SessionList {
    sessions: Vec<SessionInfo>,
}

#[derive(Deserialize)]
struct SweepStarted {
    id: String,
}

#[derive(Deserialize)]
struct SweepStatus {
    done: u64,
    total: u64,
    results: Option<Vec<Value>>,
}

#[derive(Deserialize)]
struct HealthReply {
    status: String,
}

impl RestClient {
    /// A client of the server at `base_url` (`http://127.0.0.1:8080`; a bare `host:port`
    /// means `http://`; a path prefix such as `http://host/mpc` is kept). Nothing is sent
    /// until the first call. An `https://` URL speaks TLS trusting the system's roots
    /// ([`TlsConfig::new`]); to trust a CA of your own, use [`RestClient::new_with_tls`].
    ///
    /// # Errors
    ///
    /// [`Error::Invalid`] (field `base_url`) for a URL that is not an http:// or https:// one;
    /// [`Error::Tls`] for an `https://` URL on a system without root certificates.
    pub fn new(base_url: &str) -> Result<Self> {
        let base = parse_base(base_url, "http")?;
        let tls = (base.scheme() == "https").then(TlsConfig::new);
        Self::build(base, tls.as_ref())
    }

    /// A client of the server at `base_url` over TLS, trusting what `tls` says
    /// (`https://host:port`; a bare `host:port` means `https://`). The server's certificate
    /// must name the URL's host. The handshake happens on the first call; one that fails is
    /// [`Error::Tls`].
    ///
    /// # Errors
    ///
    /// As [`RestClient::new`]; an `http://` URL is [`Error::Invalid`] (field `base_url`) rather
    /// than a silent plaintext client; [`Error::Tls`] when `tls` leaves nothing to trust.
    pub fn new_with_tls(base_url: &str, tls: &TlsConfig) -> Result<Self> {
        let base = parse_base(base_url, "https")?;
        if base.scheme() != "https" {
            return Err(Error::invalid("base_url", format!("expected an https:// URL with TLS settings, got `{base_url}`")));
        }
        Self::build(base, Some(tls))
    }

    fn build(base: Url, tls: Option<&TlsConfig>) -> Result<Self> {
        let mut builder = reqwest::Client::builder()
            // Nagle's algorithm would hold a small request until the server's delayed ACK.
            .tcp_nodelay(true)
            .connect_timeout(Duration::from_secs(10));
        if let Some(tls) = tls {
            // Only what `tls` trusts: the crate's one trust store, the same as gRPC's.
            builder = builder.tls_built_in_root_certs(false);
            for der in tls.trusted()?.ders {
                let cert = reqwest::Certificate::from_der(&der)
                    .map_err(|e| Error::Tls { message: format!("a trusted certificate reqwest refused: {e}") })?;
                builder = builder.add_root_certificate(cert);
            }
        }
        let http = builder.build().map_err(|e| match tls {
            Some(_) => Error::Tls { message: format!("cannot set up TLS for {base}: {}", describe(&e)) },
            None => Error::transport(e),
        })?;
        Ok(Self { http, base, token: None })
    }

    /// The same client, sending `Authorization: Bearer <token>` on every call.
    ///
    /// # Errors
    ///
    /// [`Error::Invalid`] (field `token`) for a token that cannot be a header value.
    pub fn with_token(mut self, token: &str) -> Result<Self> {
        let mut value = HeaderValue::from_str(&format!("Bearer {token}"))
            .map_err(|_| Error::invalid("token", "expected visible ASCII characters, got others"))?;
        value.set_sensitive(true);
        self.token = Some(value);
        Ok(self)
    }

    /// The server's base URL.
    pub fn base_url(&self) -> &Url {
        &self.base
    }

    /// The URL of `segments` under the base, each segment percent-encoded.
    fn url(&self, segments: &[&str]) -> Url {
        let mut url = self.base.clone();
        // `new` refused URLs that cannot be a base, so the segments are always there.
        if let Ok(mut path) = url.path_segments_mut() {
            path.pop_if_empty().extend(segments);
        }
        url
    }

    /// The URL of a path (`/v1/sweeps/abc?trajectories=true`) under the base (its prefix kept).
    fn path_url(&self, path: &str) -> Url {
        let (path, query) = path.split_once('?').map_or((path, None), |(p, q)| (p, Some(q)));
        let segments: Vec<&str> = path.split('/').filter(|s| !s.is_empty()).collect();
        let mut url = self.url(&segments);
        url.set_query(query);
        url
    }

    fn request(&self, method: Method, url: Url) -> RequestBuilder {
        let req = self.http.request(method, url);
        match &self.token {
            Some(t) => req.header(AUTHORIZATION, t.clone()),
            None => req,
        }
    }

    /// `request` on the session `key` opens: its secret as `X-Session-Secret` (marked
    /// sensitive).
    fn on_session(&self, request: RequestBuilder, key: &SessionKey) -> Result<RequestBuilder> {
        let mut secret = HeaderValue::from_str(key.secret())
            .map_err(|_| Error::invalid("secret", "expected the session's secret in visible ASCII, got other characters"))?;
        secret.set_sensitive(true);
        Ok(request.header(SECRET_HEADER, secret))
    }

    /// Sends `req`; a success's body, or the error its problem document describes.
    async fn send(&self, req: RequestBuilder) -> Result<(u16, Vec<u8>)> {
        let resp = req.send().await.map_err(|e| match tls_cause(&e) {
            Some(t) => handshake_error(&self.base.origin().ascii_serialization(), t),
            None => Error::transport(describe(&e)),
        })?;
        let status = resp.status().as_u16();
        let retry_after = resp
            .headers()
            .get(RETRY_AFTER)
            .and_then(|v| v.to_str().ok())
            .and_then(|v| v.trim().parse::<u64>().ok())
            .map(Duration::from_secs);
        let body = resp.bytes().await.map_err(|e| Error::transport(describe(&e)))?;
        if (200..300).contains(&status) {
            Ok((status, body.to_vec()))
        } else {
            Err(from_problem(status, retry_after, &body))
        }
    }

    /// Sends `req` and decodes the success's JSON body as `what`.
    async fn call<T: DeserializeOwned>(&self, req: RequestBuilder, what: &str) -> Result<T> {
        let (_, body) = self.send(req).await?;
        decode(&body, what)
    }

    /// `GET` a path under the base (`"/v1/scenarios/paper"`) and answer its JSON: for routes the
    /// typed API does not cover.
    pub async fn get_json(&self, path: &str) -> Result<Value> {
        self.call(self.request(Method::GET, self.path_url(path)), "a JSON document").await
    }

    /// `POST` a JSON body to a path under the base and answer the reply's JSON (`null` for an
    /// empty reply): for routes and bodies the typed API does not cover (grid sweeps, raw
    /// step bodies).
    pub async fn post_json(&self, path: &str, body: &Value) -> Result<Value> {
        let (_, bytes) = self.send(self.request(Method::POST, self.path_url(path)).json(body)).await?;
        if bytes.is_empty() {
            return Ok(Value::Null);
        }
        decode(&bytes, "a JSON document")
    }

    /// Creates a session; `&SessionConfig::default()` is the paper's controller tracking (1, 2, 3).
    /// Answers its key (id and secret: the only time the server gives the secret) and its
    /// description.
    pub async fn create_session(&self, config: &SessionConfig) -> Result<NewSession> {
        config.controller.check()?;
        let req = self.request(Method::POST, self.url(&["v1", "sessions"])).json(config);
        let created: Created = self.call(req, "a created session (SessionInfo with its secret)").await?;
        Ok(NewSession { key: SessionKey::new(created.info.id.clone(), created.secret), info: created.info })
    }

    /// Describes one session.
    pub async fn get_session(&self, key: &SessionKey) -> Result<SessionInfo> {
        let req = self.on_session(self.request(Method::GET, self.url(&["v1", "sessions", key.id()])), key)?;
        self.call(req, "a SessionInfo document").await
    }

    /// Every live session, ordered by id, without secrets: an operator's call, answered only
    /// by a server started with a token ([`Error::PermissionDenied`] otherwise).
    pub async fn list_sessions(&self) -> Result<Vec<SessionInfo>> {
        let req = self.request(Method::GET, self.url(&["v1", "sessions"]));
        Ok(self.call::<SessionList>(req, "a session list").await?.sessions)
    }

    /// Back to step 0: fresh estimator, hover as the previous input.
    pub async fn reset_session(&self, key: &SessionKey) -> Result<SessionInfo> {
        let url = self.url(&["v1", "sessions", key.id(), "reset"]);
        let req = self.on_session(self.request(Method::POST, url), key)?;
        self.call(req, "a SessionInfo document").await
    }

    /// Deletes a session.
    pub async fn delete_session(&self, key: &SessionKey) -> Result<()> {
        let req = self.on_session(self.request(Method::DELETE, self.url(&["v1", "sessions", key.id()])), key)?;
        self.send(req).await?;
        Ok(())
    }

    /// One controller step.
    pub async fn step(&self, request: &StepRequest) -> Result<StepReply> {
        if let Some(b) = &request.bounds {
            b.check()?;
        }
        let body = StepBody {
            k: request.k,
            outputs: &request.outputs,
            state: request.state.as_ref(),
            reference: request.reference.as_ref(),
            bounds: request.bounds.as_ref(),
        };
        let url = self.url(&["v1", "sessions", request.session.id(), "step"]);
        let req = self.on_session(self.request(Method::POST, url), &request.session)?.json(&body);
        self.call(req, "a StepReply document").await
    }

    /// Flies one mission on the server's nonlinear plant. `mission` is the mission JSON
    /// (`{}` is the paper scenario); error fields are paths in it (`body` for the whole).
    pub async fn run_mission(&self, mission: &Value) -> Result<MissionResult> {
        let req = self.request(Method::POST, self.url(&["v1", "missions"])).json(mission);
        let (_, body) = self.send(req).await?;
        MissionResult::from_json(&body)
    }

    /// Flies many missions (`POST /v1/sweeps`, then polls the sweep); `on_progress` hears
    /// where it stands as it moves (first with `done = 0`, last with `done = total`).
    /// Answers one result per mission, in input order; a mission that could not fly is an
    /// [`Error::Invalid`] naming the field in its document (`mission` for the whole). A
    /// request refused as a whole names `missions[i].…`.
    pub async fn run_sweep(
        &self,
        missions: &[Value],
        mut on_progress: impl FnMut(SweepProgress) + Send,
    ) -> Result<Vec<Result<MissionResult>>> {
        // A sweep keeps trajectories only when asked at the start.
        let body = json!({ "missions": missions, "trajectories": true });
        let req = self.request(Method::POST, self.url(&["v1", "sweeps"])).json(&body);
        let started: SweepStarted = self.call(req, "a started sweep").await?;
        let mut url = self.url(&["v1", "sweeps", &started.id]);
        url.set_query(Some("trajectories=true"));
        let mut last = None;
        let mut wait = SWEEP_POLL_MIN;
        let results = loop {
            let status: SweepStatus = self.call(self.request(Method::GET, url.clone()), "a sweep status").await?;
            let done = if status.results.is_some() { status.total } else { status.done };
            if last != Some(done) {
                last = Some(done);
                on_progress(SweepProgress { done, total: status.total });
            }
            if let Some(results) = status.results {
                break results;
            }
            tokio::time::sleep(wait).await;
            wait = (wait * 2).min(SWEEP_POLL_MAX);
        };
        // The record is no longer needed; the server would drop it later on its own.
        let _ = self.send(self.request(Method::DELETE, self.url(&["v1", "sweeps", &started.id]))).await;
        if results.len() != missions.len() {
            return Err(Error::protocol(format!("{} sweep results", missions.len()), results.len().to_string()));
        }
        Ok(results.into_iter().map(sweep_item).collect())
    }

    /// Whether the server is ready (`GET /readyz`, open without a token).
    pub async fn health(&self) -> Result<Health> {
        match self.call::<HealthReply>(self.request(Method::GET, self.url(&["readyz"])), "a health reply").await {
            Ok(h) if h.status == "ready" => Ok(Health::Serving),
            Ok(_) | Err(Error::Unavailable { .. }) => Ok(Health::NotServing),
            Err(e) => Err(e),
        }
    }
}

/// One item of a finished sweep: a full result document (with its `index`), or
/// `{"index", "error": {"field", "message"}}`.
fn sweep_item(item: Value) -> Result<MissionResult> {
    if let Some(e) = item.get("error") {
        let text = |k: &str| e.get(k).and_then(Value::as_str).unwrap_or_default().to_string();
        return Err(Error::Invalid { field: text("field"), description: text("message") });
    }
    MissionResult::from_value(item)
}

/// The base URL of `base_url`, `scheme://` put in front of a bare `host:port`.
fn parse_base(base_url: &str, scheme: &str) -> Result<Url> {
    let expected = || format!("expected an http:// or https:// URL like {scheme}://127.0.0.1:8080, got `{base_url}`");
    let full = if base_url.contains("://") { base_url.to_string() } else { format!("{scheme}://{base_url}") };
    let base = Url::parse(&full).map_err(|e| Error::invalid("base_url", format!("{} ({e})", expected())))?;
    if base.cannot_be_a_base() || !matches!(base.scheme(), "http" | "https") {
        return Err(Error::invalid("base_url", expected()));
    }
    Ok(base)
}

fn decode<T: DeserializeOwned>(body: &[u8], what: &str) -> Result<T> {
    serde_json::from_slice(body).map_err(|e| Error::protocol(what, format!("{e} in {}", snippet(body))))
}

/// A reqwest error with its causes (its own message is only "error sending request").
fn describe(e: &reqwest::Error) -> String {
    chain(e)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::types::BoundValues;

    #[test]
    fn urls_keep_the_prefix_and_encode_ids() {
        let c = RestClient::new("http://127.0.0.1:8080").unwrap();
        assert_eq!(c.url(&["v1", "sessions", "ab"]).as_str(), "http://127.0.0.1:8080/v1/sessions/ab");
        let c = RestClient::new("http://host/mpc/").unwrap();
        assert_eq!(c.url(&["v1", "sessions", "a/b c"]).as_str(), "http://host/mpc/v1/sessions/a%2Fb%20c");
        assert_eq!(
            c.path_url("/v1/sweeps/x?trajectories=true").as_str(),
            "http://host/mpc/v1/sweeps/x?trajectories=true"
        );
        assert_eq!(RestClient::new("127.0.0.1:9").unwrap().base_url().as_str(), "http://127.0.0.1:9/");
        assert!(matches!(RestClient::new("ftp://host"), Err(Error::Invalid { .. })));
        assert!(matches!(RestClient::new("not a url"), Err(Error::Invalid { .. })));
    }

    #[test]
    fn tls_settings_want_an_https_url() {
        let tls = TlsConfig::new();
        let e = RestClient::new_with_tls("http://127.0.0.1:8080", &tls).unwrap_err();
        assert!(matches!(&e, Error::Invalid { field, description } if field == "base_url" && description.contains("https://")), "{e}");
        let nothing = TlsConfig::new().with_system_roots(false);
        assert!(matches!(RestClient::new_with_tls("https://localhost:1", &nothing), Err(Error::Tls { .. })));
    }

    #[test]
    fn step_bodies_are_the_server_s() {
        let req = StepRequest::new(&SessionKey::new("s", "x"), 4, [1.0; 8]).with_reference(Reference::Setpoint([2.0; 8]));
        let body = StepBody { k: req.k, outputs: &req.outputs, state: None, reference: req.reference.as_ref(), bounds: None };
        let v = serde_json::to_value(&body).unwrap();
        assert_eq!(v["k"], 4);
        assert_eq!(v["outputs"].as_array().unwrap().len(), 8);
        assert!(v.get("state").is_none() && v.get("bounds").is_none());
        assert_eq!(v["reference"]["setpoint"][0], 2.0);
        let mut row = BoundValues::upper(&[1.0, 2.0, 3.0, 0.0, 0.0, 0.0, 0.05, 0.09]);
        row.upper[3] = None;
        let bounds = StepBounds { outputs: vec![row], ..StepBounds::default() };
        let body = StepBody { bounds: Some(&bounds), ..body };
        let v = serde_json::to_value(&body).unwrap();
        assert_eq!(v["bounds"], json!({"outputs": [{"upper": [1.0, 2.0, 3.0, null, 0.0, 0.0, 0.05, 0.09]}]}));
    }

    #[test]
    fn failed_sweep_items_are_invalid() {
        let e = sweep_item(json!({"index": 1, "error": {"field": "duration", "message": "expected > 0, got -1"}}))
            .unwrap_err();
        assert_eq!(e.field(), Some("duration"));
    }
}
