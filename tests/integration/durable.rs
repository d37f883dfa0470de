//! Durable sessions through a real `payload-mpc serve`: `kill -9` in the middle of a mission,
//! a restart on the same store, and the client's retry gives the reply it would have had; the
//! whole mission is bit-identical to an uninterrupted run. Under both `--durability` policies.

use std::ffi::OsStr;
use std::path::Path;
use std::process::Command;
use std::time::{Duration, Instant};

use payload_mpc::service::{Limits, SessionConfig, Sessions, StepInput, StepReply};
use serde_json::{json, Value};

use crate::common;

use common::{Scratch, Server};

/// A server on the store file `store`, with the default durability.
fn serve(store: &Path) -> Server {
    serve_as(store, "process")
}

/// A server on the store file `store` with `--durability durability`.
fn serve_as(store: &Path, durability: &str) -> Server {
    let server = common::serve([OsStr::new("--store"), store.as_os_str(), OsStr::new("--durability"), OsStr::new(durability)]);
    assert_eq!(server.first_line["fields"]["store"], store.display().to_string(), "{}", server.first_line);
    assert_eq!(server.first_line["fields"]["durability"], durability, "{}", server.first_line);
    server
}

fn scratch(name: &str) -> Scratch {
    common::scratch(&format!("durable-{name}"))
}

const STEPS: u64 = 400;

/// Measured outputs of step k, already through JSON (so the server and the in-process run
/// below read the very same doubles).
fn outputs_at(k: u64) -> Vec<f64> {
    let t = k as f64 * 0.1;
    let raw = vec![0.4 * t.min(2.0), 0.6 * t.min(2.5), 0.9 * t.min(3.0), 0.0, 0.01 * (2.0 * t).sin(), -0.01 * t.cos(), 0.03 * (1.5 * t).sin(), 0.04 * t.sin()];
    serde_json::from_str(&serde_json::to_string(&raw).unwrap()).unwrap()
}

/// What a reply says, as JSON, without its solve time (a measurement of the run).
fn comparable(reply: &Value) -> Value {
    json!({"k": reply["k"], "u": reply["u"], "du": reply["du"], "status": reply["status"], "active": reply["active_constraints"]})
}

fn expected(r: &StepReply) -> Value {
    let v = json!({"k": r.k, "u": r.u.as_slice(), "du": r.diagnostics.du.as_slice(), "status": r.status.label(), "active": r.diagnostics.active});
    // Through JSON text, as the server's reply came.
    serde_json::from_str(&v.to_string()).unwrap()
}

fn http() -> reqwest::blocking::Client {
    reqwest::blocking::Client::builder().timeout(Duration::from_secs(10)).build().unwrap()
}

fn step(client: &reqwest::blocking::Client, base: &str, id: &str, secret: &str, k: u64) -> Result<Value, String> {
    let r = client
        .post(format!("{base}/v1/sessions/{id}/step"))
        .header("x-session-secret", secret)
        .json(&json!({"k": k, "outputs": outputs_at(k)}))
        .send()
        .map_err(|e| e.to_string())?;
    let status = r.status();
    let body: Value = r.json().map_err(|e| e.to_string())?;
    if status != 200 {
        return Err(format!("{status}: {body}"));
    }
    Ok(body)
}

#[test]
fn kill_9_mid_mission_then_retry_gives_a_bit_identical_mission() {
    kill_9_mid_mission(None);
}

#[test]
fn kill_9_mid_mission_then_retry_gives_a_bit_identical_mission_with_power_durability() {
    kill_9_mid_mission(Some("power"));
}

/// The mission, killed three times, on a server with the default durability (`None`: no
/// flag given) or with `--durability`.
fn kill_9_mid_mission(durability: Option<&str>) {
    let serve = |store: &Path| match durability {
        None => {
            let server = common::serve([OsStr::new("--store"), store.as_os_str()]);
            assert_eq!(server.first_line["fields"]["durability"], "process", "the default: {}", server.first_line);
            server
        }
        Some(d) => serve_as(store, d),
    };
    let dir = scratch(&format!("kill9-{}", durability.unwrap_or("default")));
    let store = dir.0.join("sessions.redb");

    // The uninterrupted run, in process.
    let reference: Vec<StepReply> = {
        let s = Sessions::new(Limits::default());
        let new = s.create(SessionConfig::default()).unwrap();
        (0..STEPS)
            .map(|k| s.step(&new.id, &new.secret, &StepInput { k, outputs: outputs_at(k), state: None, reference: None, bounds: None }).unwrap())
            .collect()
    };
    assert!(reference.iter().any(|r| !r.diagnostics.active.is_empty()), "the mission never reached a constraint");

    let client = http();
    let mut server = serve(&store);
    let base = format!("http://{}", server.http);
    let created: Value = client.post(format!("{base}/v1/sessions")).json(&json!({})).send().unwrap().json().unwrap();
    let id = created["id"].as_str().unwrap().to_string();
    let secret = created["secret"].as_str().unwrap().to_string();

    // Kill the server at three moments during the mission, each while a client thread is
    // stepping as fast as it can, and carry on after each restart from where the client was.
    let mut answered: Vec<Option<Value>> = vec![None; STEPS as usize];
    let mut next = 0u64;
    let mut kills = 0;
    // Restarts that found changes in the journal (the kill came between two checkpoints).
    let mut replayed = 0;
    for (round, kill_after) in [90u64, 200, 310].into_iter().enumerate() {
        let base = format!("http://{}", server.http);
        let (id2, secret2) = (id.clone(), secret.clone());
        let (acked_tx, acked) = std::sync::mpsc::channel::<u64>();
        let stepping = std::thread::spawn(move || {
            let client = http();
            let mut got = Vec::new();
            let mut k = next;
            // Step until the server goes away (or the mission ends).
            while k < STEPS {
                match step(&client, &base, &id2, &secret2, k) {
                    Ok(reply) => got.push((k, reply)),
                    Err(_) => break,
                }
                let _ = acked_tx.send(k);
                k += 1;
            }
            got
        });
        // Kill while the client is stepping: once step `kill_after` is acknowledged, at a moment
        // that varies with the round (the next request is usually in flight).
        while acked.recv_timeout(Duration::from_secs(30)).expect("the client steps") < kill_after {}
        std::thread::sleep(Duration::from_micros(300 * round as u64));
        server.child.kill().unwrap(); // SIGKILL: no drain, no flush.
        server.child.wait().unwrap();
        kills += 1;
        let got = stepping.join().unwrap();
        for (k, reply) in got {
            answered[k as usize] = Some(reply);
            next = k + 1;
        }
        server = serve(&store);
        let replay = server.earlier.iter().find(|l| l["fields"]["message"] == "session store journal replayed");
        if replay.is_some() {
            replayed += 1;
        }
        let base = format!("http://{}", server.http);
        let info: Value =
            client.get(format!("{base}/v1/sessions/{id}")).header("x-session-secret", &secret).send().unwrap().json().unwrap();
        let restored_next = info["next_k"].as_u64().unwrap();
        eprintln!(
            "round {round}: killed after k = {next} acknowledged steps, the store had {restored_next}; journal replay: {}",
            replay.map_or("none".to_string(), |l| l["fields"]["changes"].to_string())
        );
        // The store holds every acknowledged step, and at most the one in flight beyond it.
        assert!(restored_next == next || restored_next == next + 1, "round {round}: next {next}, restored {restored_next}");
        if next > 0 {
            // Retrying the last acknowledged step gives its reply again, solve time and all.
            let again = step(&client, &base, &id, &secret, next - 1);
            if restored_next == next {
                assert_eq!(again.unwrap(), *answered[next as usize - 1].as_ref().unwrap(), "round {round}: retry of k = {}", next - 1);
            }
        }
        // The client retries the step it was waiting for; committed or not, the answer is the one
        // the uninterrupted run gave.
        if next < STEPS {
            let reply = step(&client, &base, &id, &secret, next).unwrap();
            answered[next as usize] = Some(reply);
            next += 1;
        }
    }
    assert_eq!(kills, 3);
    match durability {
        // A checkpoint runs every second, and a kill lands between two of them.
        None => assert!(replayed > 0, "no restart replayed the journal: the test did not exercise it"),
        Some(_) => assert_eq!(replayed, 0, "a power store keeps no journal"),
    }
    let base = format!("http://{}", server.http);
    while next < STEPS {
        answered[next as usize] = Some(step(&client, &base, &id, &secret, next).unwrap());
        next += 1;
    }
    for (k, (got, want)) in answered.iter().zip(&reference).enumerate() {
        let got = got.as_ref().unwrap_or_else(|| panic!("k = {k} never answered"));
        assert_eq!(comparable(got), expected(want), "k = {k} differs from the uninterrupted run");
    }
    // A clean stop and start keeps the session too.
    drop(server);
    let server = serve(&store);
    let base = format!("http://{}", server.http);
    let info: Value = client.get(format!("{base}/v1/sessions/{id}")).header("x-session-secret", &secret).send().unwrap().json().unwrap();
    assert_eq!(info["next_k"], STEPS);
}

#[test]
fn a_second_server_on_the_same_store_is_refused_with_the_path() {
    let dir = scratch("locked");
    let store = dir.0.join("sessions.redb");
    let _first = serve(&store);
    let started = Instant::now();
    let out = Command::new(env!("CARGO_BIN_EXE_payload-mpc"))
        .args(["serve", "--grpc-addr", "127.0.0.1:0", "--http-addr", "127.0.0.1:0", "--store"])
        .arg(&store)
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2), "a second server on the store was not refused");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("--store") && err.contains(&store.display().to_string()) && err.contains("already open"), "{err}");
    assert!(started.elapsed() < Duration::from_secs(30));
}
