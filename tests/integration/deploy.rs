//! docs/deploy.md for real: two `payload-mpc serve --instance` behind nginx with the
//! documented `docs/deploy/nginx.conf`; every session call and sweep poll through the proxy
//! reaches the server holding that id, on gRPC (unary and StepStream) and REST, and a sweep
//! split in chunks fans out over both servers.
//!
//! Needs nginx (Debian's `nginx` package; `.ci/run` installs it on CI). `scripts/test-all.sh`
//! sets `PAYLOAD_MPC_NGINX` when it finds one; then this test must run. Without the variable an `nginx` on PATH
//! (or /usr/sbin/nginx) is used, and with none the test says so and passes.

use std::path::{Path, PathBuf};
use std::process::{Child, Command};
use std::time::{Duration, Instant};

use payload_mpc::api::grpc::pb::{self, controller_client::ControllerClient};
use serde_json::{json, Value};
use tonic::transport::{Channel, Endpoint};

/// The proxy process, stopped on drop.
struct Proc(Child);

impl Drop for Proc {
    fn drop(&mut self) {
        // SIGTERM, nginx's fast shutdown: its master stops the workers. SIGKILL would kill the
        // master alone and leave the workers running, holding the ports.
        let stopped = Command::new("kill").args(["-TERM", &self.0.id().to_string()]).status().is_ok_and(|s| s.success());
        let deadline = Instant::now() + Duration::from_secs(10);
        while stopped && Instant::now() < deadline {
            if let Ok(Some(_)) = self.0.try_wait() {
                return;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

use crate::common;

/// One `serve --instance NAME --ephemeral` on ephemeral ports.
fn serve(name: &str) -> common::Server {
    common::serve(["--instance", name, "--ephemeral"])
}

fn nginx() -> Option<PathBuf> {
    if let Ok(p) = std::env::var("PAYLOAD_MPC_NGINX") {
        let p = PathBuf::from(p);
        assert!(p.exists(), "PAYLOAD_MPC_NGINX={} does not exist", p.display());
        return Some(p);
    }
    let on_path = Command::new("nginx").arg("-v").output().is_ok_and(|o| o.status.success());
    if on_path {
        return Some("nginx".into());
    }
    Path::new("/usr/sbin/nginx").exists().then(|| "/usr/sbin/nginx".into())
}

/// `N` distinct free ports for nginx to listen on. The listeners are held until all are
/// taken: dropped one by one, the kernel may hand out the same port twice (it did, and nginx
/// then served both blocks on one port).
fn free_ports<const N: usize>() -> [u16; N] {
    let held: Vec<std::net::TcpListener> = (0..N).map(|_| std::net::TcpListener::bind("127.0.0.1:0").unwrap()).collect();
    std::array::from_fn(|i| held[i].local_addr().unwrap().port())
}

/// The documented config with its addresses replaced by these (first all by placeholders, so a
/// new port can never be mistaken for an old one).
fn config(addrs: &[(&str, String)]) -> String {
    let doc = std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("docs/deploy/nginx.conf")).unwrap();
    let mut text = doc;
    for (i, (from, _)) in addrs.iter().enumerate() {
        assert!(text.contains(from), "docs/deploy/nginx.conf no longer mentions {from}");
        text = text.replace(from, &format!("@addr{i}@"));
    }
    for (i, (_, to)) in addrs.iter().enumerate() {
        text = text.replace(&format!("@addr{i}@"), to);
    }
    text
}

async fn wait_for(url: &str) {
    let deadline = Instant::now() + Duration::from_secs(20);
    while reqwest::get(url).await.map(|r| r.status() != 200).unwrap_or(true) {
        assert!(Instant::now() < deadline, "{url} never answered");
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}

fn session_request<T>(msg: T, id: &str, secret: &str) -> tonic::Request<T> {
    let mut r = tonic::Request::new(msg);
    r.metadata_mut().insert("x-session-id", id.parse().unwrap());
    r.metadata_mut().insert("x-session-secret", secret.parse().unwrap());
    r
}

fn step_request(id: &str, k: u64) -> pb::StepRequest {
    let t = k as f64 * 0.1;
    pb::StepRequest {
        session_id: id.into(),
        k,
        outputs: vec![0.1 * t, 0.2 * t, 0.3 * t, 0.0, 0.0, 0.0, 0.01 * t.sin(), 0.0],
        ..Default::default()
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn two_servers_behind_nginx_route_every_session_to_its_server() {
    let Some(nginx) = nginx() else {
        eprintln!("skipped: no nginx (apt-get install nginx, or set PAYLOAD_MPC_NGINX)");
        return;
    };
    let a = serve("a");
    let b = serve("b");
    let (a_grpc, a_http, b_grpc, b_http) = (a.grpc.clone(), a.http.clone(), b.grpc.clone(), b.http.clone());
    let [grpc_port, http_port] = free_ports::<2>();
    let (proxy_grpc, proxy_http) = (format!("127.0.0.1:{grpc_port}"), format!("127.0.0.1:{http_port}"));
    let dir = std::env::temp_dir().join(format!("payload-mpc-deploy-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(dir.join("tmp")).unwrap();
    let conf = dir.join("nginx.conf");
    std::fs::write(
        &conf,
        config(&[
            ("127.0.0.1:50061", a_grpc.clone()),
            ("127.0.0.1:50062", b_grpc.clone()),
            ("127.0.0.1:8081", a_http.clone()),
            ("127.0.0.1:8082", b_http.clone()),
            ("127.0.0.1:50051", proxy_grpc.clone()),
            ("127.0.0.1:8080", proxy_http.clone()),
        ]),
    )
    .unwrap();
    let check = Command::new(&nginx).arg("-p").arg(&dir).arg("-c").arg(&conf).args(["-e", "stderr", "-t"]).output().unwrap();
    assert!(check.status.success(), "nginx -t refused the config: {}", String::from_utf8_lossy(&check.stderr));
    let _proxy = Proc(
        Command::new(&nginx)
            .arg("-p")
            .arg(&dir)
            .arg("-c")
            .arg(&conf)
            .args(["-e", "stderr", "-g", "daemon off;"])
            .spawn()
            .expect("nginx starts"),
    );
    let base = format!("http://{proxy_http}");
    wait_for(&format!("{base}/healthz")).await;
    let http = reqwest::Client::new();

    // REST: sessions created through the proxy land on both servers; every later call on one
    // goes to its own server (a wrong one would answer 404).
    let mut sessions = Vec::new();
    for _ in 0..6 {
        let v: Value = http.post(format!("{base}/v1/sessions")).json(&json!({})).send().await.unwrap().json().await.unwrap();
        sessions.push((v["id"].as_str().unwrap().to_string(), v["secret"].as_str().unwrap().to_string()));
    }
    let on = |server: &str| sessions.iter().filter(|(id, _)| id.starts_with(&format!("{server}."))).count();
    assert!(on("a") > 0 && on("b") > 0, "round robin left a server without sessions: {sessions:?}");
    for (id, secret) in &sessions {
        for k in 0..15u64 {
            let r = http
                .post(format!("{base}/v1/sessions/{id}/step"))
                .header("x-session-secret", secret)
                .json(&json!({"k": k, "outputs": step_request(id, k).outputs}))
                .send()
                .await
                .unwrap();
            assert_eq!(r.status(), 200, "step {k} of {id} through the proxy: {}", r.text().await.unwrap());
        }
        // The session lives on the server its id names, and only there.
        let (own, other) = if id.starts_with("a.") { (&a_http, &b_http) } else { (&b_http, &a_http) };
        let direct = |addr: &String| http.get(format!("http://{addr}/v1/sessions/{id}")).header("x-session-secret", secret).send();
        let mine: Value = direct(own).await.unwrap().json().await.unwrap();
        assert_eq!(mine["next_k"], 15, "{id}");
        assert_eq!(direct(other).await.unwrap().status(), 404, "{id} is also on the other server");
    }

    // gRPC: unary steps and a StepStream through the proxy, routed by x-session-id.
    let channel: Channel = Endpoint::from_shared(format!("http://{proxy_grpc}")).unwrap().connect().await.unwrap();
    let mut client = ControllerClient::new(channel);
    let mut grpc_sessions = Vec::new();
    for _ in 0..4 {
        let info = client.create_session(pb::CreateSessionRequest::default()).await.unwrap().into_inner();
        grpc_sessions.push((info.id, info.secret));
    }
    assert!(grpc_sessions.iter().any(|(id, _)| id.starts_with("a.")) && grpc_sessions.iter().any(|(id, _)| id.starts_with("b.")));
    for (id, secret) in &grpc_sessions {
        for k in 0..10 {
            let reply = client.step(session_request(step_request(id, k), id, secret)).await.unwrap().into_inner();
            assert_eq!((reply.k, reply.error_code.as_deref()), (k, None), "{id}");
        }
        let requests: Vec<pb::StepRequest> = (10..60).map(|k| step_request(id, k)).collect();
        let mut replies =
            client.step_stream(session_request(tokio_stream::iter(requests), id, secret)).await.unwrap().into_inner();
        let mut next = 10;
        while let Some(r) = replies.message().await.unwrap() {
            assert_eq!((r.k, r.error_code.as_deref()), (next, None), "{id}: stream reply {r:?}");
            next += 1;
        }
        assert_eq!(next, 60, "{id}: the stream through the proxy ended early");
        let info = client.get_session(session_request(pb::SessionRef { session_id: id.clone() }, id, secret)).await.unwrap();
        assert_eq!(info.into_inner().next_k, 60);
    }

    // Sweeps fan out: a sweep split in two chunks runs one chunk on each server; each chunk is
    // polled through the proxy by its id.
    let mut sweeps = Vec::new();
    for chunk in 0..2 {
        let missions: Vec<Value> = (0..3).map(|i| json!({"duration": 1.0, "plant": {"payload_mass": 0.03 + 0.001 * f64::from(chunk * 3 + i)}})).collect();
        let r: Value = http.post(format!("{base}/v1/sweeps")).json(&json!({"missions": missions})).send().await.unwrap().json().await.unwrap();
        sweeps.push(r["id"].as_str().unwrap_or_else(|| panic!("no sweep id in {r}")).to_string());
    }
    assert!(sweeps.iter().any(|s| s.starts_with("a.")) && sweeps.iter().any(|s| s.starts_with("b.")), "{sweeps:?}");
    for id in &sweeps {
        let deadline = Instant::now() + Duration::from_secs(120);
        loop {
            let st: Value = http.get(format!("{base}/v1/sweeps/{id}")).send().await.unwrap().json().await.unwrap();
            if st["state"] == "finished" {
                assert_eq!(st["results"].as_array().map(Vec::len), Some(3), "{st}");
                break;
            }
            assert_eq!(st["state"], "running", "{st}");
            assert!(Instant::now() < deadline, "sweep {id} never finished");
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
    }
    let _ = std::fs::remove_dir_all(&dir);
}
