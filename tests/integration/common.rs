//! Starts the real `payload-mpc serve` binary for the integration tests that need a process: on ephemeral ports, read from its first log line.

#![allow(dead_code)] // each test module uses what it needs

use std::ffi::OsStr;
use std::io::{BufRead, BufReader};
use std::path::PathBuf;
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
    /// The "payload-mpc serving" log line, parsed, with its fields.
    pub first_line: Value,
    /// The log lines before it, parsed.
    pub earlier: Vec<Value>,
}

impl Drop for Server {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// Starts `payload-mpc serve` on ephemeral ports with JSON logs and the extra `args`, and
/// waits for its "payload-mpc serving" log line, which names the bound addresses (lines
/// before it, such as a journal replay, are kept in `earlier`).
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
    let mut earlier = Vec::new();
    let serving = loop {
        let Some(Ok(line)) = lines.next() else {
            let _ = child.kill();
            let _ = child.wait();
            panic!("the server stopped logging before it was serving; it logged {earlier:#?}");
        };
        match serde_json::from_str::<Value>(&line) {
            Ok(v) if v["fields"]["message"] == "payload-mpc serving" => break v,
            Ok(v) => earlier.push(v),
            Err(e) => {
                let _ = child.kill();
                let _ = child.wait();
                panic!("a JSON log line, got {line}: {e}");
            }
        }
    };
    let mut server = Server { child, grpc: String::new(), http: String::new(), first_line: serving.clone(), earlier };
    // (A panic here drops the server, which kills the child.)
    let addr = |k: &str| serving["fields"][k].as_str().unwrap_or_else(|| panic!("no {k} in {serving}")).to_string();
    (server.grpc, server.http) = (addr("grpc"), addr("http"));
    // Keep draining the log so the server never blocks on a full pipe.
    std::thread::spawn(move || for _ in lines {});
    server
}

/// A scratch directory, removed when dropped.
pub struct Scratch(pub PathBuf);

impl Drop for Scratch {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// A fresh scratch directory under the system's temporary one, named for this process and `name`.
pub fn scratch(name: &str) -> Scratch {
    let dir = std::env::temp_dir().join(format!("payload-mpc-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    Scratch(dir)
}
