//! Benchmarks of what durable sessions cost per step: the same steps in memory and with the redb store.
//!
//! Groups (results in BENCHMARKS.md), each over three setups: `memory`, `durable` (the
//! default `Durability::Process`: each step waits for its journal write) and `durable_power`
//! (`Durability::Power`: each step waits for the fsync'd commit holding it):
//!
//! - `session_step/*`: one session stepped in a loop (`Sessions::step`, the default Kalman
//!   session of the paper scenario): the latency a lone client sees.
//! - `session_step_64/*`: 64 threads each stepping its own session, timed per round of 64
//!   steps. `durable` steps append to the journal one after another, under its lock;
//!   `durable_power` commits whatever has queued in one transaction (group commit), so the 64
//!   steps share fsyncs.
//!
//! The store file is created under `target/` (the disk the server would use), not a tmpfs.
//!
//! Run: `cargo bench --bench store`.

use std::path::PathBuf;
use std::time::{Duration, Instant};

use criterion::{criterion_group, criterion_main, Criterion, Throughput};

use payload_mpc::service::{Durability, Limits, NewSession, SessionConfig, Sessions, StepInput, StoreOptions, SystemClock};

/// Measured outputs of step k: a slow climb with some swing, so the steps take the usual paths.
fn outputs_at(k: u64) -> Vec<f64> {
    let t = (k % 200) as f64 * 0.1;
    vec![0.05 * t, 0.1 * t, 0.15 * t, 0.0, 0.01 * t.sin(), -0.01 * t.cos(), 0.02 * (2.0 * t).sin(), 0.03 * t.sin()]
}

/// A session and the index its next step must carry; reset every 200 steps so the
/// measurements above stay a plausible flight.
struct Stepper {
    sessions: Sessions,
    session: NewSession,
    k: u64,
}

impl Stepper {
    fn new(sessions: &Sessions) -> Self {
        let session = sessions.create(SessionConfig::default()).expect("the default session is valid");
        Self { sessions: sessions.clone(), session, k: 0 }
    }

    fn step(&mut self) {
        if self.k == 200 {
            self.sessions.reset(&self.session.id, &self.session.secret).expect("reset");
            self.k = 0;
        }
        let input = StepInput { k: self.k, outputs: outputs_at(self.k), state: None, reference: None, bounds: None };
        self.sessions.step(&self.session.id, &self.session.secret, &input).expect("step");
        self.k += 1;
    }
}

/// A fresh store file under `target/`, removed first.
fn store_path(name: &str) -> PathBuf {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("target").join("bench-store");
    std::fs::create_dir_all(&dir).expect("target/ is writable");
    let p = dir.join(format!("{name}.redb"));
    let _ = std::fs::remove_file(&p);
    p
}

fn stores(name: &str) -> [(&'static str, Sessions); 3] {
    let durable = Sessions::durable(Limits::default(), SystemClock, &store_path(name)).expect("the store opens");
    let power = StoreOptions { durability: Durability::Power, ..StoreOptions::default() };
    let (durable_power, _) = Sessions::durable_with(Limits::default(), SystemClock, &store_path(&format!("{name}-power")), power)
        .expect("the store opens");
    [("memory", Sessions::new(Limits::default())), ("durable", durable), ("durable_power", durable_power)]
}

fn single(c: &mut Criterion) {
    let mut g = c.benchmark_group("session_step");
    g.measurement_time(Duration::from_secs(5));
    for (name, sessions) in stores("single") {
        let mut s = Stepper::new(&sessions);
        g.bench_function(name, |b| b.iter(|| s.step()));
    }
    g.finish();
}

fn concurrent(c: &mut Criterion) {
    const THREADS: usize = 64;
    let mut g = c.benchmark_group("session_step_64");
    g.measurement_time(Duration::from_secs(8));
    g.sample_size(20);
    g.throughput(Throughput::Elements(THREADS as u64));
    for (name, sessions) in stores("concurrent") {
        let steppers: Vec<std::sync::Mutex<Stepper>> =
            (0..THREADS).map(|_| std::sync::Mutex::new(Stepper::new(&sessions))).collect();
        // One round = every thread takes one step; `iters` rounds per sample, all threads
        // running side by side.
        g.bench_function(name, |b| {
            b.iter_custom(|iters| {
                let started = Instant::now();
                std::thread::scope(|scope| {
                    for s in &steppers {
                        scope.spawn(move || {
                            let mut s = s.lock().unwrap();
                            for _ in 0..iters {
                                s.step();
                            }
                        });
                    }
                });
                started.elapsed()
            })
        });
    }
    g.finish();
}

criterion_group!(benches, single, concurrent);
criterion_main!(benches);
