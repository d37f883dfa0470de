//! What the controller benches share: fixtures, the recorded paper mission, the timing loops and the setup summary.
//!
//! `benches/step.rs`, `benches/qp_compare.rs` and `benches/mission.rs` each include this module
//! (`mod common;`) and use a part of it, hence the `dead_code` allowance below.
//!
//! [`fixture`] builds, once per process, the states and the QP the benches time and records the
//! paper mission; its first call prints the setup summary (load average, QP size, which solve
//! path each step of a paper mission takes, per-path step times, the agreement of the
//! controller's solvers with the `auto` path). `qp_compare` adds the raw solvers' agreement at
//! the end of it through [`fixture_with`].

#![allow(dead_code)]

use std::collections::BTreeMap;
use std::hint::black_box;
use std::sync::OnceLock;
use std::time::{Duration, Instant};

use nalgebra::DMatrix;

use payload_mpc::model::{self, Input, Output, State};
use payload_mpc::mpc::{
    Controller, ControllerKind, ControllerPolicy, EstimatorKind, Measurement, Preset, QpSnapshot, ReferenceInput,
    Settings, SolvePath, SolverKind,
};
use payload_mpc::sim::{self, Action, Mission, Observation, Policy, StepInfo};

// ---------------------------------------------------------------------------------------------
// Fixtures
// ---------------------------------------------------------------------------------------------

/// The tuned preset (ny = 15, swing bounds tightened 5 %) with the full-state estimator, built
/// as a session gets it (the preset's assumed lag goes with the Kalman filter only).
pub fn tuned_full_state(solver: SolverKind) -> Settings {
    Settings::builder(Preset::Tuned).estimator(EstimatorKind::FullState).solver(solver).build().expect("valid settings")
}

pub fn controller(solver: SolverKind) -> Controller {
    Controller::new(tuned_full_state(solver)).expect("tuned settings are valid")
}

pub fn unconstrained_controller() -> Controller {
    let mut s = tuned_full_state(SolverKind::Auto);
    s.kind = ControllerKind::MpcUnconstrained;
    Controller::new(s).expect("valid settings")
}

/// Hovering at rest at position `p`.
pub fn hover_state(p: [f64; 3]) -> State {
    let mut x = State::zeros();
    x[0] = p[0];
    x[2] = p[1];
    x[4] = p[2];
    x
}

pub fn paper_reference() -> Output {
    Output::from_column_slice(&[1.0, 2.0, 3.0, 0.0, 0.0, 0.0, 0.0, 0.0])
}

/// One recorded controller input: what the simulator showed the controller at a sample.
#[derive(Clone)]
pub struct Sample {
    pub outputs: Output,
    pub state: State,
    pub preview: Vec<Output>,
    pub u: Input,
    pub path: SolvePath,
    pub status: &'static str,
    pub active: Vec<String>,
    /// The QP of this step when it needed one (the OSQP comparison replays them).
    pub qp: Option<QpSnapshot>,
}

impl Sample {
    pub fn measurement(&self) -> Measurement<'_> {
        Measurement {
            outputs: self.outputs,
            state: Some(self.state),
            reference: ReferenceInput::Preview(&self.preview),
            bounds: None,
        }
    }
}

/// A copy of `ControllerPolicy::act` that also records what the controller saw and did.
pub struct RecordingPolicy {
    pub controller: Controller,
    pub samples: Vec<Sample>,
}

impl Policy for RecordingPolicy {
    fn sample_time(&self) -> f64 {
        self.controller.settings().ts
    }

    fn act(&mut self, obs: &Observation<'_>) -> Result<Action, String> {
        let ts = self.controller.settings().ts;
        let ny = self.controller.settings().ny;
        let preview: Vec<Output> = (1..=ny)
            .map(|i| obs.reference.at(obs.t + i as f64 * ts))
            .collect();
        let m = Measurement {
            outputs: obs.outputs,
            state: Some(obs.state),
            reference: ReferenceInput::Preview(&preview),
            bounds: None,
        };
        let out = self.controller.step(&m).map_err(|e| e.to_string())?;
        let qp = (out.diagnostics.path != SolvePath::ClosedForm)
            .then(|| self.controller.qp_snapshot())
            .flatten();
        self.samples.push(Sample {
            outputs: obs.outputs,
            state: obs.state,
            preview,
            u: out.u,
            path: out.diagnostics.path,
            status: out.status.label(),
            active: out.diagnostics.active.clone(),
            qp,
        });
        Ok(Action {
            u: out.u,
            info: StepInfo {
                status: out.status.label(),
                solve_time_us: out.diagnostics.solve_time_us,
                iterations: out.diagnostics.iterations,
                failed: out.status.is_fallback(),
                model: out.diagnostics.model_in_use,
                torque_gain: out.diagnostics.torque_gain,
                learnt_noise: out.diagnostics.learnt_noise,
            },
        })
    }
}

/// Everything the benchmarks share, computed once.
pub struct Fixture {
    /// Every sample of the paper mission (tuned, full state, auto).
    pub mission: Vec<Sample>,
    /// Hover at (1, 2, 3), reference (1, 2, 3): closed form.
    pub inactive: (State, Output),
    /// Hover at the origin, reference (1, 2, 3): the thrust bound binds, active set.
    pub active: (State, Output),
    /// The QP of the `active` step.
    pub snapshot: QpSnapshot,
    /// The first move Δu of the `active` step under `auto` (reference answer).
    pub du_auto: Input,
}

/// The shared fixture; the first call in the process builds it and prints the setup summary.
pub fn fixture() -> &'static Fixture {
    fixture_with(|_| {})
}

/// [`fixture`], with `extra` printing a bench's own lines at the end of the setup summary (only
/// the call that builds the fixture prints; later calls return it as it is).
pub fn fixture_with(extra: impl FnOnce(&Fixture)) -> &'static Fixture {
    static F: OnceLock<Fixture> = OnceLock::new();
    F.get_or_init(|| {
        let r = paper_reference();
        // Closed-form state.
        let inactive = (hover_state([1.0, 2.0, 3.0]), r);
        let mut c = controller(SolverKind::Auto);
        let out = c.step(&meas(&inactive)).unwrap();
        assert_eq!(
            out.diagnostics.path,
            SolvePath::ClosedForm,
            "hover at the setpoint must not need a QP"
        );

        // Active-set state and its QP.
        let active = (hover_state([0.0, 0.0, 0.0]), r);
        let mut c = controller(SolverKind::Auto);
        let out = c.step(&meas(&active)).unwrap();
        assert_eq!(
            out.diagnostics.path,
            SolvePath::ActiveSet,
            "hover at the origin towards (1,2,3) must take the active-set path"
        );
        let snapshot = c.qp_snapshot().expect("constrained MPC has a QP");
        let du_auto = out.diagnostics.du;

        // Record the paper mission through the same adapter logic as ControllerPolicy.
        let samples = record_mission(tuned_full_state(SolverKind::Auto), true);
        // The recording adapter must fly exactly like ControllerPolicy.
        let mut policy = ControllerPolicy::new(controller(SolverKind::Auto));
        let reference = sim::run(&Mission::paper(), &mut policy).unwrap();
        assert_eq!(reference.samples.len(), samples.len());
        for (a, b) in reference.samples.iter().zip(&samples) {
            assert_eq!(a.u, b.u, "recording policy diverged from ControllerPolicy");
        }
        let f = Fixture {
            mission: samples,
            inactive,
            active,
            snapshot,
            du_auto,
        };
        print_summary(&f, extra);
        f
    })
}

/// Flies the paper mission with a controller built from `settings`, recording every sample.
/// The timed replays need the whole mission; the summary's other controllers (the paper
/// preset loses the payload, and the mission now ends there as diverged) are shown as far as
/// they flew.
pub fn record_mission(settings: Settings, must_complete: bool) -> Vec<Sample> {
    let mut rec = RecordingPolicy {
        controller: Controller::new(settings).expect("valid settings"),
        samples: Vec::new(),
    };
    let res = sim::run(&Mission::paper(), &mut rec).expect("paper mission is valid");
    if must_complete {
        assert!(res.termination.is_completed(), "paper mission must complete: {:?}", res.termination);
    } else if !res.termination.is_completed() {
        println!("  (ended early: {:?})", res.termination);
    }
    rec.samples
}

pub fn meas(s: &(State, Output)) -> Measurement<'static> {
    Measurement {
        outputs: model::output(&s.0),
        state: Some(s.0),
        reference: ReferenceInput::Setpoint(s.1),
        bounds: None,
    }
}

pub fn percentile(sorted: &[f64], p: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let i = ((sorted.len() - 1) as f64 * p).round() as usize;
    sorted[i]
}

/// Per-path samples, keyed by the path label (plus "all").
pub type ByPath<T> = BTreeMap<&'static str, Vec<T>>;

/// Replays the mission `reps` times with a controller of the given solver, timing each step
/// individually; returns per-path step times (µs) and per-path iteration counts.
pub fn replay_timed(solver: SolverKind, samples: &[Sample], reps: usize) -> (ByPath<f64>, ByPath<u32>) {
    let mut c = controller(solver);
    let mut times: ByPath<f64> = BTreeMap::new();
    let mut iters: ByPath<u32> = BTreeMap::new();
    for _ in 0..reps {
        c.reset();
        for s in samples {
            let m = s.measurement();
            let t = Instant::now();
            let out = c.step(&m).unwrap();
            let dt = t.elapsed().as_secs_f64() * 1e6;
            times
                .entry(out.diagnostics.path.label())
                .or_default()
                .push(dt);
            iters
                .entry(out.diagnostics.path.label())
                .or_default()
                .push(out.diagnostics.iterations);
            times.entry("all").or_default().push(dt);
        }
    }
    for v in times.values_mut() {
        v.sort_by(|a, b| a.partial_cmp(b).unwrap());
    }
    (times, iters)
}

/// `/proc/loadavg` (the machine is shared: other jobs skew the numbers).
pub fn loadavg() -> String {
    std::fs::read_to_string("/proc/loadavg")
        .map(|s| s.trim().to_string())
        .unwrap_or_else(|_| "n/a".into())
}

pub fn max_du_diff(z: &[f64], du: &Input) -> f64 {
    (0..4).map(|i| (z[i] - du[i]).abs()).fold(0.0, f64::max)
}

/// Sparse CSC arrays `(indptr, indices, data)` of `dense`, exact zeros dropped; only the upper
/// triangle when `upper_only`. Clarabel's and OSQP's `CscMatrix` are both built from these.
pub fn dense_to_csc(dense: &DMatrix<f64>, upper_only: bool) -> (Vec<usize>, Vec<usize>, Vec<f64>) {
    let (rows, cols) = dense.shape();
    let mut indptr = vec![0];
    let mut indices = Vec::new();
    let mut data = Vec::new();
    for j in 0..cols {
        let last = if upper_only { j + 1 } else { rows };
        for i in 0..last {
            let v = dense[(i, j)];
            if v != 0.0 {
                indices.push(i);
                data.push(v);
            }
        }
        indptr.push(indices.len());
    }
    (indptr, indices, data)
}

// ---------------------------------------------------------------------------------------------
// Setup summary
// ---------------------------------------------------------------------------------------------

fn print_path_counts(title: &str, samples: &[Sample]) {
    let mut paths: BTreeMap<&'static str, usize> = BTreeMap::new();
    let mut statuses: BTreeMap<&'static str, usize> = BTreeMap::new();
    for s in samples {
        *paths.entry(s.path.label()).or_default() += 1;
        *statuses.entry(s.status).or_default() += 1;
    }
    let n = samples.len();
    println!("{title}: {n} controller steps");
    for (k, v) in &paths {
        println!(
            "  path {k:<12} {v:>4} steps  ({:.1} %)",
            100.0 * *v as f64 / n as f64
        );
    }
    println!("  statuses: {statuses:?}");
}

/// The summary printed before the timings; `extra` prints the bench's own lines before its end.
fn print_summary(f: &Fixture, extra: impl FnOnce(&Fixture)) {
    let snap = &f.snapshot;
    let nnz_g = snap.g.iter().filter(|v| **v != 0.0).count();
    println!("\n=== payload-mpc benchmark setup summary ===");
    println!("load average at start: {}", loadavg());
    println!(
        "QP of the origin step (tuned, full state, ny = 15): n = {} variables, m = {} inequality rows, nnz(G) = {}",
        snap.p.nrows(),
        snap.g.nrows(),
        nnz_g
    );
    println!(
        "auto answer at the origin step: du0 = {:?}",
        f.du_auto.as_slice()
    );

    // Path counts over the paper mission.
    print_path_counts("paper mission (tuned, full state, auto)", &f.mission);
    let first_closed = f
        .mission
        .iter()
        .position(|s| s.path == SolvePath::ClosedForm);
    let last_qp = f
        .mission
        .iter()
        .rposition(|s| s.path != SolvePath::ClosedForm);
    println!("  first closed-form step: {first_closed:?}, last QP step: {last_qp:?}");
    for k in [0usize, 1, 5, 20, 50, 99] {
        if let Some(s) = f.mission.get(k) {
            let shown: Vec<&str> = s.active.iter().take(6).map(String::as_str).collect();
            println!(
                "  step {k:>3}: {} active rows {:?}{}",
                s.active.len(),
                shown,
                if s.active.len() > 6 { " …" } else { "" }
            );
        }
    }
    print_path_counts(
        "paper mission (tuned as shipped: Kalman estimator, auto)",
        &record_mission(Settings::tuned(), true),
    );
    print_path_counts(
        "paper mission (paper preset: independent model, ny = 10, auto)",
        &record_mission(Settings::paper(), false),
    );

    // Per-step wall time by path, measured individually over 30 replays, for each solver.
    for solver in [
        SolverKind::Auto,
        SolverKind::ActiveSet,
        SolverKind::Clarabel,
    ] {
        let (times, iters) = replay_timed(solver, &f.mission, 30);
        println!(
            "per-step wall time over 30 replays of the mission, solver = {} (µs):",
            solver.name()
        );
        for (k, v) in &times {
            let it = iters.get(k).map(|x| {
                let mean = x.iter().map(|&i| i as f64).sum::<f64>() / x.len() as f64;
                let max = x.iter().max().copied().unwrap_or(0);
                format!(", iterations mean {mean:.1} max {max}")
            });
            println!(
                "  {k:<12} n = {:>5}  p50 {:>8.2}  p90 {:>8.2}  p99 {:>8.2}  max {:>8.2}  mean {:>8.2}{}",
                v.len(),
                percentile(v, 0.5),
                percentile(v, 0.9),
                percentile(v, 0.99),
                v.last().copied().unwrap_or(f64::NAN),
                v.iter().sum::<f64>() / v.len() as f64,
                it.unwrap_or_default()
            );
        }
    }

    // Agreement with auto on the origin step.
    for solver in [SolverKind::ActiveSet, SolverKind::Clarabel] {
        let mut c = controller(solver);
        let out = c.step(&meas(&f.active)).unwrap();
        let d = (out.diagnostics.du - f.du_auto).abs().max();
        println!(
            "origin step with solver = {:<10}: path {:<10} iterations {:>3}, max |du0 - du0_auto| = {d:.2e}",
            solver.name(),
            out.diagnostics.path.label(),
            out.diagnostics.iterations
        );
    }
    extra(f);
    println!("=== end of summary ===\n");
}

// ---------------------------------------------------------------------------------------------
// Timing loops
// ---------------------------------------------------------------------------------------------

/// Times one step at a fixed measurement; `reset()` (hover input, fresh estimator) runs before
/// every step, outside the timed section, so every timed step solves the same problem.
pub fn bench_fixed_step(b: &mut criterion::Bencher<'_>, c: &mut Controller, m: &Measurement<'_>) {
    b.iter_custom(|iters| {
        let mut total = Duration::ZERO;
        for _ in 0..iters {
            c.reset();
            let t = Instant::now();
            let out = c.step(black_box(m)).unwrap();
            total += t.elapsed();
            black_box(out);
        }
        total
    })
}

/// Times steps through the recorded mission, cycling (reset at the start of each pass, outside
/// the timed section); time per step, averaged over the mission.
pub fn bench_mission_replay(b: &mut criterion::Bencher<'_>, c: &mut Controller, samples: &[Sample]) {
    let mut k = 0usize;
    b.iter_custom(|iters| {
        let mut total = Duration::ZERO;
        for _ in 0..iters {
            if k == 0 {
                c.reset();
            }
            let m = samples[k].measurement();
            let t = Instant::now();
            let out = c.step(black_box(&m)).unwrap();
            total += t.elapsed();
            black_box(out);
            k = (k + 1) % samples.len();
        }
        total
    })
}
