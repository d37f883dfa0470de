//! The controller's active-set solver against DAQP on the identical QPs of a paper mission, both timed in one run.
//!
//! The default controller (Kalman estimator, swing scenario) flies the paper mission; every QP it
//! solves is kept (H and G fixed, f and b per step). This bench then solves that sequence with
//! [`ActiveSetQp`] warm-started as the controller does (each solve from the previous one's
//! active set) and cold, writes the sequence to `target/daqp/qps.json`, and runs
//! `benches/daqp_compare.py`, which solves the same sequence with DAQP (pip `daqp`), warm-started
//! the same way (DAQP's `sense = 1` on the previous active set) and cold. Both report per-QP
//! medians over the same repetitions, and the answers are compared.
//!
//! ```sh
//! python3 -m venv target/daqp-venv && target/daqp-venv/bin/pip install daqp numpy
//! DAQP_PYTHON=target/daqp-venv/bin/python cargo bench --bench daqp_compare
//! ```
//!
//! Without `DAQP_PYTHON` (or when it cannot import daqp) the active-set half runs alone and the
//! bench says how to add DAQP.

use std::hint::black_box;
use std::process::Command;
use std::time::Instant;

use payload_mpc::mpc::{ActiveSetQp, AsStatus, Controller, ControllerPolicy, QpSnapshot, Settings};
use payload_mpc::sim::{self, Action, Mission, Observation, Policy};

/// Times each QP of the sequence is solved (the whole sequence in order, this many times).
const REPS: usize = 200;
/// The controller's own iteration limit for the active set.
const MAX_ITER: usize = 200;

/// Flies with the default controller and keeps each new QP it solved.
struct Recorder {
    inner: ControllerPolicy,
    qps: Vec<QpSnapshot>,
}

impl Policy for Recorder {
    fn sample_time(&self) -> f64 {
        self.inner.sample_time()
    }

    fn act(&mut self, obs: &Observation<'_>) -> Result<Action, String> {
        let a = self.inner.act(obs)?;
        // A step that needed no QP (closed form) leaves the snapshot's f and b as they were.
        if let Some(s) = self.inner.controller().qp_snapshot() {
            let new = self.qps.last().is_none_or(|l| l.q != s.q || l.b != s.b);
            if new && s.q.iter().any(|v| *v != 0.0) {
                self.qps.push(s);
            }
        }
        Ok(a)
    }
}

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// Per-QP median solve time (µs) over the repetitions, the answers and the active sets.
struct Timed {
    per_qp_us: Vec<f64>,
    z: Vec<Vec<f64>>,
    active: Vec<Vec<usize>>,
}

fn time_active_set(qps: &[QpSnapshot], warm: bool) -> Timed {
    let first = &qps[0];
    let mut solver = ActiveSetQp::new(&first.p, &first.g).expect("the controller's QP builds");
    let n = first.p.nrows();
    let mut samples = vec![Vec::with_capacity(REPS); qps.len()];
    let (mut z, mut active) = (vec![vec![0.0; n]; qps.len()], vec![Vec::new(); qps.len()]);
    let mut guess: Vec<usize> = Vec::new();
    for _ in 0..REPS {
        guess.clear();
        for (i, qp) in qps.iter().enumerate() {
            let t = Instant::now();
            let info = solver.solve_from(black_box(&qp.q), black_box(&qp.b), &mut z[i], MAX_ITER, &guess);
            samples[i].push(t.elapsed().as_secs_f64() * 1e6);
            assert_eq!(info.status, AsStatus::Solved, "QP {i} not solved: {info:?}");
            active[i] = solver.active_set().to_vec();
            if warm {
                guess.clone_from(&active[i]);
            }
        }
    }
    Timed { per_qp_us: samples.iter_mut().map(|s| median(s)).collect(), z, active }
}

/// The sequence as JSON for the Python half: H and G row-major, then f and b per QP (∞ as null).
fn write_sequence(qps: &[QpSnapshot], path: &std::path::Path) {
    let rows = |m: &nalgebra::DMatrix<f64>| -> Vec<Vec<f64>> {
        (0..m.nrows()).map(|r| (0..m.ncols()).map(|c| m[(r, c)]).collect()).collect()
    };
    let finite = |v: &[f64]| -> Vec<Option<f64>> { v.iter().map(|x| x.is_finite().then_some(*x)).collect() };
    let doc = serde_json::json!({
        "reps": REPS,
        "h": rows(&qps[0].p),
        "g": rows(&qps[0].g),
        "steps": qps.iter().map(|q| serde_json::json!({"f": q.q, "b": finite(&q.b)})).collect::<Vec<_>>(),
    });
    std::fs::create_dir_all(path.parent().unwrap()).unwrap();
    std::fs::write(path, doc.to_string()).unwrap();
}

fn summary(name: &str, per_qp: &[f64]) -> (f64, f64) {
    let mut v = per_qp.to_vec();
    let mean = v.iter().sum::<f64>() / v.len() as f64;
    let med = median(&mut v);
    println!(
        "{name:34} median {med:7.2} µs   mean {mean:7.2} µs   max {:7.2} µs   (per QP, median of {REPS} runs)",
        v.last().unwrap()
    );
    (med, mean)
}

fn main() {
    // `cargo bench` passes `--bench`; a filter or `--test` (cargo test --benches) runs it once, short.
    let quick = std::env::args().any(|a| a == "--test");
    let mut rec = Recorder { inner: ControllerPolicy::new(Controller::new(Settings::default()).unwrap()), qps: Vec::new() };
    let result = sim::run(&Mission::paper(), &mut rec).expect("the paper mission flies");
    assert!(result.termination.is_completed(), "{:?}", result.termination);
    let qps = rec.qps;
    let (n, m) = (qps[0].p.nrows(), qps[0].g.nrows());
    assert!(qps.iter().all(|q| q.p == qps[0].p && q.g == qps[0].g), "H and G are fixed along a mission");
    println!("paper mission, default controller: {} QPs of {n} variables and {m} rows", qps.len());
    if quick {
        return;
    }

    let warm = time_active_set(&qps, true);
    let cold = time_active_set(&qps, false);
    let active_warm = summary("active set, warm (as the controller)", &warm.per_qp_us);
    let active_cold = summary("active set, cold", &cold.per_qp_us);
    let most = warm.active.iter().map(Vec::len).max().unwrap_or(0);
    println!("active constraints at the solution: at most {most}");

    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("target/daqp/qps.json");
    write_sequence(&qps, &path);
    let Some(python) = std::env::var_os("DAQP_PYTHON") else {
        println!("DAQP: set DAQP_PYTHON to a Python with `daqp` and `numpy` (see the header of this bench)");
        return;
    };
    let script = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("benches/daqp_compare.py");
    let out = Command::new(&python).arg(&script).arg(&path).output().expect("DAQP_PYTHON runs");
    if !out.status.success() {
        println!("DAQP: the script failed:\n{}", String::from_utf8_lossy(&out.stderr));
        return;
    }
    let d: serde_json::Value = serde_json::from_slice(&out.stdout).expect("the script prints JSON");
    let column = |k: &str| -> Vec<f64> { d[k].as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect() };
    println!("DAQP {}:", d["version"].as_str().unwrap_or("?"));
    let daqp_warm = summary("DAQP, warm (sense = 1), solve", &column("warm_solve_us"));
    summary("DAQP, warm, setup + solve", &column("warm_total_us"));
    let daqp_cold = summary("DAQP, cold, solve", &column("cold_solve_us"));
    summary("DAQP, cold, setup + solve", &column("cold_total_us"));
    summary("DAQP, warm, one Python call", &column("warm_call_us"));

    let worst = |key: &str| {
        let mut w: f64 = 0.0;
        for (i, zd) in d[key].as_array().unwrap().iter().enumerate() {
            for (a, b) in warm.z[i].iter().zip(zd.as_array().unwrap()) {
                w = w.max((a - b.as_f64().unwrap()).abs());
            }
        }
        w
    };
    println!(
        "largest |z_active_set - z_daqp| over every QP: {:.2e} at DAQP's default tolerances (the timed runs), \
         {:.2e} at 1e-9",
        worst("z"),
        worst("z_tight")
    );
    println!(
        "ratios (active set / DAQP solve time): warm {:.2}× by median, {:.2}× by mean; cold {:.2}× by median, {:.2}× by mean",
        active_warm.0 / daqp_warm.0,
        active_warm.1 / daqp_warm.1,
        active_cold.0 / daqp_cold.0,
        active_cold.1 / daqp_cold.1
    );
    // The machine drifts between the halves: the active set again, after DAQP.
    let again_warm = summary("active set, warm, after DAQP", &time_active_set(&qps, true).per_qp_us);
    let again_cold = summary("active set, cold, after DAQP", &time_active_set(&qps, false).per_qp_us);
    println!(
        "ratios with the run after DAQP: warm {:.2}× by median, cold {:.2}× by median",
        again_warm.0 / daqp_warm.0,
        again_cold.0 / daqp_cold.0
    );
}
