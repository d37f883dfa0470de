//! Starts the real `payload-mpc serve` binary for the integration tests that need a process: on ephemeral ports, read from its first log line.

#![allow(dead_code)] // each test module uses what it needs

use std::ffi::OsStr;
use std::io::{BufRead, BufReader};
use std::process::{Child, Command, Stdio};

use serde_json::Value;

/// A `payload-mpc serve` child on ephemeral ports, killed on drop.
pub struct Server {
    /// The process (a test may kill it itself, as `kill -9` would).
    pub child: Child,
    /// The bound gRPC address (`host:port`).
    pub grpc: String,
    /// The bound HTTP address (`host:port`).
    pub http: String,
    /// The first log line, parsed: the "payload-mpc serving" event with its fields.
    pub first_line: Value,
}

impl Drop for Server {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// Starts `payload-mpc serve` on ephemeral ports with JSON logs and the extra `args`, and
/// waits for its first log line, which names the bound addresses.
pub fn serve<I, S>(args: I) -> Server
where
    I: IntoIterator<Item = S>,
    S: AsRef<OsStr>,
{
    let mut child = Command::new(env!("CARGO_BIN_EXE_payload-mpc"))
        .args(["serve", "--grpc-addr", "127.0.0.1:0", "--http-addr", "127.0.0.1:0", "--log-format", "json"])
        .args(args)
        .env("RUST_LOG", "info")
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .expect("the server binary starts");
    let mut lines = BufReader::new(child.stdout.take().unwrap()).lines();
    let first = lines.next().expect("a first log line").expect("readable log");
    let v: Value = serde_json::from_str(&first).unwrap_or_else(|e| panic!("a JSON log line, got {first}: {e}"));
    assert_eq!(v["fields"]["message"], "payload-mpc serving", "{first}");
    let addr = |k: &str| v["fields"][k].as_str().unwrap_or_else(|| panic!("no {k} in {first}")).to_string();
    let (grpc, http) = (addr("grpc"), addr("http"));
    // Keep draining the log so the server never blocks on a full pipe.
    std::thread::spawn(move || for _ in lines {});
    Server { child, grpc, http, first_line: v }
}
