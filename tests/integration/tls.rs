//! TLS on both transports: a client that trusts the server's certificate gets through on gRPC
//! and HTTP, a plaintext client and a client that does not trust it do not.

use std::net::SocketAddr;
use std::time::Duration;

use payload_mpc::api::grpc::pb::{self, controller_client::ControllerClient};
use payload_mpc::api::tls::TlsIdentity;
use payload_mpc::server::{self, ServerOptions};
use payload_mpc::service::Service;
use tokio::net::TcpListener;
use tokio::sync::oneshot;
use tonic::transport::{Certificate, ClientTlsConfig, Endpoint};

struct Tls {
    grpc: SocketAddr,
    http: SocketAddr,
    /// The server's self-signed certificate (PEM), which a client must trust.
    cert: String,
    stop: Option<oneshot::Sender<()>>,
    task: Option<tokio::task::JoinHandle<std::io::Result<()>>>,
}

impl Tls {
    async fn start() -> Self {
        let issued = rcgen::generate_simple_self_signed(vec!["localhost".to_string()]).unwrap();
        let cert = issued.cert.pem();
        let identity =
            TlsIdentity::from_pem(cert.clone().into_bytes(), issued.signing_key.serialize_pem().into_bytes()).unwrap();
        let options = ServerOptions { tls: Some(identity), ..ServerOptions::default() };
        let g = TcpListener::bind("127.0.0.1:0").await.unwrap();
        let h = TcpListener::bind("127.0.0.1:0").await.unwrap();
        let (grpc, http) = (g.local_addr().unwrap(), h.local_addr().unwrap());
        let (tx, rx) = oneshot::channel::<()>();
        let task = tokio::spawn(server::run(g, h, Service::default(), options, async move {
            let _ = rx.await;
        }));
        Self { grpc, http, cert, stop: Some(tx), task: Some(task) }
    }

    fn https(&self, trust: bool) -> reqwest::Client {
        let mut b = reqwest::Client::builder().timeout(Duration::from_secs(10)).tls_built_in_root_certs(false);
        if trust {
            b = b.add_root_certificate(reqwest::Certificate::from_pem(self.cert.as_bytes()).unwrap());
        }
        b.build().unwrap()
    }

    async fn shutdown(mut self) {
        self.stop.take().unwrap().send(()).unwrap();
        let done = tokio::time::timeout(Duration::from_secs(20), self.task.take().unwrap()).await;
        done.expect("the TLS server drains and stops").unwrap().unwrap();
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn rest_over_tls_serves_a_trusting_client_and_refuses_the_others() {
    let app = Tls::start().await;
    let base = format!("https://localhost:{}", app.http.port());
    let r = app.https(true).get(format!("{base}/healthz")).send().await.unwrap();
    assert_eq!(r.status(), 200);
    // A whole session over TLS: create (the secret comes back), then a step with it.
    let created: serde_json::Value =
        app.https(true).post(format!("{base}/v1/sessions")).json(&serde_json::json!({})).send().await.unwrap().json().await.unwrap();
    let (id, secret) = (created["id"].as_str().unwrap(), created["secret"].as_str().unwrap());
    let step = app
        .https(true)
        .post(format!("{base}/v1/sessions/{id}/step"))
        .header("x-session-secret", secret)
        .json(&serde_json::json!({"k": 0, "outputs": vec![0.0; 8]}))
        .send()
        .await
        .unwrap();
    assert_eq!(step.status(), 200, "{}", step.text().await.unwrap());
    // A client that does not trust the certificate fails the handshake.
    assert!(app.https(false).get(format!("{base}/healthz")).send().await.is_err(), "an untrusted certificate was accepted");
    // Plaintext HTTP to the TLS port gets no HTTP answer.
    let plain = reqwest::Client::new().get(format!("http://{}/healthz", app.http)).timeout(Duration::from_secs(5)).send().await;
    assert!(plain.is_err() || plain.unwrap().status() != 200, "plaintext was served on the TLS port");
    // The server still answers after the failed handshakes.
    assert_eq!(app.https(true).get(format!("{base}/healthz")).send().await.unwrap().status(), 200);
    app.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn grpc_over_tls_serves_a_trusting_client_and_refuses_the_others() {
    let app = Tls::start().await;
    let trusted = ClientTlsConfig::new().ca_certificate(Certificate::from_pem(&app.cert)).domain_name("localhost");
    let channel = Endpoint::from_shared(format!("https://{}", app.grpc)).unwrap().tls_config(trusted).unwrap().connect().await.unwrap();
    let mut client = ControllerClient::new(channel);
    let info = client.create_session(pb::CreateSessionRequest::default()).await.unwrap().into_inner();
    assert_eq!(info.id.len(), 32);
    assert_eq!(info.secret.len(), 64, "the create reply carries the secret");

    // No trust anchor for this certificate: the handshake fails.
    let untrusted = ClientTlsConfig::new().domain_name("localhost");
    let refused = Endpoint::from_shared(format!("https://{}", app.grpc)).unwrap().tls_config(untrusted).unwrap().connect().await;
    assert!(refused.is_err(), "an untrusted certificate was accepted");
    // Plaintext HTTP/2 to the TLS port: no call gets through.
    let plain = Endpoint::from_shared(format!("http://{}", app.grpc)).unwrap().timeout(Duration::from_secs(5)).connect().await;
    if let Ok(ch) = plain {
        let r = ControllerClient::new(ch).create_session(pb::CreateSessionRequest::default()).await;
        assert!(r.is_err(), "plaintext was served on the TLS port");
    }
    app.shutdown().await;
}
