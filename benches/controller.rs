//! Benchmarks of the controller step, the QP solvers on one identical QP, missions and sweeps.
//!
//! Groups (see BENCHMARKS.md for results and targets):
//!
//! - `step/*`: one `Controller::step` (tuned preset, full-state estimator) at a state where no
//!   bound binds (closed form), at hover at the origin with reference (1, 2, 3) (the thrust bound
//!   binds: dense dual active set), the per-step average over a replayed paper mission, and the
//!   unconstrained MPC law; the default Kalman controller along the same mission, against the
//!   linear filter (the previous default) as the baseline.
//! - `qp/*`: the QP of the origin step, solved by the controller with `SolverKind::ActiveSet` and
//!   `SolverKind::Clarabel`, by Clarabel directly on the snapshot (fresh setup, reused setup),
//!   and by OSQP (feature `osqp-compare`) cold, warm and along the mission's QP sequence.
//! - `mission/paper_10s`: one 10-s paper mission including controller construction.
//! - `sweep/1000`: 1000 paper missions with the payload mass varied by ±5 % (rayon).
//!
//! Before timing, the setup prints a summary: QP size, which solve path each step of a paper
//! mission takes, per-path step times, and the agreement of every solver with the `auto` path.
//!
//! Run: `cargo bench --bench controller` and `cargo bench --bench controller --features
//! osqp-compare` (needs cmake).

use std::collections::BTreeMap;
use std::hint::black_box;
use std::sync::OnceLock;
use std::time::{Duration, Instant};

use criterion::{criterion_group, criterion_main, BatchSize, Criterion, SamplingMode};
use nalgebra::DMatrix;

use payload_mpc::model::{self, Input, Output, State};
use payload_mpc::mpc::{
    Controller, ControllerKind, ControllerPolicy, EstimatorKind, KalmanPrediction, Measurement, QpSnapshot,
    ReferenceInput, Settings, SolvePath, SolverKind,
};
use payload_mpc::sim::{self, Action, Mission, Observation, Policy, StepInfo};

// ---------------------------------------------------------------------------------------------
// Fixtures
// ---------------------------------------------------------------------------------------------

/// The tuned preset (ny = 15, swing bounds tightened 5 %) with the full-state estimator.
fn tuned_full_state(solver: SolverKind) -> Settings {
    let mut s = Settings::tuned();
    s.estimator = EstimatorKind::FullState;
    s.solver = solver;
    s
}

fn controller(solver: SolverKind) -> Controller {
    Controller::new(tuned_full_state(solver)).expect("tuned settings are valid")
}

fn unconstrained_controller() -> Controller {
    let mut s = tuned_full_state(SolverKind::Auto);
    s.kind = ControllerKind::MpcUnconstrained;
    Controller::new(s).expect("valid settings")
}

/// Hovering at rest at position `p`.
fn hover_state(p: [f64; 3]) -> State {
    let mut x = State::zeros();
    x[0] = p[0];
    x[2] = p[1];
    x[4] = p[2];
    x
}

fn paper_reference() -> Output {
    Output::from_column_slice(&[1.0, 2.0, 3.0, 0.0, 0.0, 0.0, 0.0, 0.0])
}

/// One recorded controller input: what the simulator showed the controller at a sample.
#[derive(Clone)]
struct Sample {
    outputs: Output,
    state: State,
    preview: Vec<Output>,
    u: Input,
    path: SolvePath,
    status: &'static str,
    active: Vec<String>,
    /// The QP of this step when it needed one (the OSQP comparison replays them).
    #[cfg_attr(not(feature = "osqp-compare"), allow(dead_code))]
    qp: Option<QpSnapshot>,
}

impl Sample {
    fn measurement(&self) -> Measurement<'_> {
        Measurement {
            outputs: self.outputs,
            state: Some(self.state),
            reference: ReferenceInput::Preview(&self.preview),
        }
    }
}

/// A copy of `ControllerPolicy::act` that also records what the controller saw and did.
struct RecordingPolicy {
    controller: Controller,
    samples: Vec<Sample>,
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
            },
        })
    }
}

/// Everything the benchmarks share, computed once.
struct Fixture {
    /// Every sample of the paper mission (tuned, full state, auto).
    mission: Vec<Sample>,
    /// Hover at (1, 2, 3), reference (1, 2, 3): closed form.
    inactive: (State, Output),
    /// Hover at the origin, reference (1, 2, 3): the thrust bound binds, active set.
    active: (State, Output),
    /// The QP of the `active` step.
    snapshot: QpSnapshot,
    /// The first move Δu of the `active` step under `auto` (reference answer).
    du_auto: Input,
}

fn fixture() -> &'static Fixture {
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
        print_summary(&f);
        f
    })
}

/// Flies the paper mission with a controller built from `settings`, recording every sample.
/// The timed replays need the whole mission; the summary's other controllers (the paper
/// preset loses the payload, and the mission now ends there as diverged) are shown as far as
/// they flew.
fn record_mission(settings: Settings, must_complete: bool) -> Vec<Sample> {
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

fn meas(s: &(State, Output)) -> Measurement<'static> {
    Measurement {
        outputs: model::output(&s.0),
        state: Some(s.0),
        reference: ReferenceInput::Setpoint(s.1),
    }
}

fn percentile(sorted: &[f64], p: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let i = ((sorted.len() - 1) as f64 * p).round() as usize;
    sorted[i]
}

/// Per-path samples, keyed by the path label (plus "all").
type ByPath<T> = BTreeMap<&'static str, Vec<T>>;

/// Replays the mission `reps` times with a controller of the given solver, timing each step
/// individually; returns per-path step times (µs) and per-path iteration counts.
fn replay_timed(solver: SolverKind, samples: &[Sample], reps: usize) -> (ByPath<f64>, ByPath<u32>) {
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

fn print_summary(f: &Fixture) {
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
    let (_, it, z) = clarabel_fresh_solve(snap);
    println!(
        "Clarabel fresh setup on the raw snapshot (default settings): {it} iterations, max |du0 - du0_auto| = {:.2e}",
        max_du_diff(&z, &f.du_auto)
    );
    #[cfg(feature = "osqp-compare")]
    osqp_cmp::print_agreement(f);
    println!("=== end of summary ===\n");
}

/// `/proc/loadavg` (the machine is shared: other jobs skew the numbers).
fn loadavg() -> String {
    std::fs::read_to_string("/proc/loadavg")
        .map(|s| s.trim().to_string())
        .unwrap_or_else(|_| "n/a".into())
}

fn max_du_diff(z: &[f64], du: &Input) -> f64 {
    (0..4).map(|i| (z[i] - du[i]).abs()).fold(0.0, f64::max)
}

// ---------------------------------------------------------------------------------------------
// Raw Clarabel on the snapshot
// ---------------------------------------------------------------------------------------------

fn clarabel_csc(dense: &DMatrix<f64>, upper_only: bool) -> clarabel::algebra::CscMatrix<f64> {
    let (rows, cols) = dense.shape();
    let mut colptr = vec![0];
    let mut rowval = Vec::new();
    let mut nzval = Vec::new();
    for j in 0..cols {
        let last = if upper_only { j + 1 } else { rows };
        for i in 0..last {
            let v = dense[(i, j)];
            if v != 0.0 {
                rowval.push(i);
                nzval.push(v);
            }
        }
        colptr.push(rowval.len());
    }
    clarabel::algebra::CscMatrix::new(rows, cols, colptr, rowval, nzval)
}

/// Fresh Clarabel setup and solve on the unscaled snapshot with default settings (verbose off):
/// the "Clarabel 0.11, fresh setup" figure of docs/model.md §4.
fn clarabel_fresh_solve(s: &QpSnapshot) -> (bool, u32, Vec<f64>) {
    use clarabel::solver::{
        DefaultSettingsBuilder, DefaultSolver, IPSolver, NonnegativeConeT, SolverStatus,
    };
    let settings = DefaultSettingsBuilder::default()
        .verbose(false)
        .build()
        .unwrap();
    let p = clarabel_csc(&s.p, true);
    let a = clarabel_csc(&s.g, false);
    let cones = [NonnegativeConeT(s.g.nrows())];
    let mut solver = DefaultSolver::new(&p, &s.q, &a, &s.b, &cones, settings).unwrap();
    solver.solve();
    let ok = matches!(solver.solution.status, SolverStatus::Solved);
    (ok, solver.solution.iterations, solver.solution.x.clone())
}

/// Clarabel set up once with the controller's own settings and Jacobi scaling, then q and b
/// updated in place before every solve (what `SolverKind::Clarabel` does inside a step).
struct ClarabelReused {
    solver: clarabel::solver::DefaultSolver<f64>,
    d: Vec<f64>,
    q: Vec<f64>,
    b: Vec<f64>,
}

impl ClarabelReused {
    fn new(s: &QpSnapshot) -> Self {
        use clarabel::solver::{DefaultSettingsBuilder, DefaultSolver, NonnegativeConeT};
        let n = s.p.nrows();
        let d: Vec<f64> = (0..n)
            .map(|i| 1.0 / s.p[(i, i)].max(1e-300).sqrt())
            .collect();
        let dm = DMatrix::from_diagonal(&nalgebra::DVector::from_column_slice(&d));
        let p = &dm * &s.p * &dm;
        let g = &s.g * &dm;
        let settings = DefaultSettingsBuilder::default()
            .verbose(false)
            .presolve_enable(false)
            .input_sparse_dropzeros(false)
            .iterative_refinement_enable(false)
            .tol_gap_abs(1e-9)
            .tol_gap_rel(1e-9)
            .build()
            .unwrap();
        let cones = [NonnegativeConeT(s.g.nrows())];
        let solver = DefaultSolver::new(
            &clarabel_csc(&p, true),
            &vec![0.0; n],
            &clarabel_csc(&g, false),
            &vec![1.0; s.g.nrows()],
            &cones,
            settings,
        )
        .unwrap();
        let q = s.q.iter().zip(&d).map(|(q, d)| q * d).collect();
        Self {
            solver,
            d,
            q,
            b: s.b.clone(),
        }
    }

    fn solve(&mut self) -> f64 {
        use clarabel::solver::IPSolver;
        self.solver.update_q(&self.q).unwrap();
        self.solver.update_b(&self.b).unwrap();
        self.solver.solve();
        self.solver.solution.x[0] * self.d[0]
    }
}

// ---------------------------------------------------------------------------------------------
// OSQP (feature `osqp-compare`)
// ---------------------------------------------------------------------------------------------

#[cfg(feature = "osqp-compare")]
mod osqp_cmp {
    use super::*;
    use osqp::{CscMatrix, Problem, Settings as OsqpSettings, Status};
    use std::borrow::Cow;

    /// OSQP's infinity: bounds beyond it are treated as absent.
    pub const OSQP_INFTY: f64 = 1e30;

    /// Sparse CSC (exact zeros dropped); only the upper triangle when `upper`.
    pub fn csc(dense: &DMatrix<f64>, upper: bool) -> CscMatrix<'static> {
        let (rows, cols) = dense.shape();
        let mut indptr = vec![0];
        let mut indices = Vec::new();
        let mut data = Vec::new();
        for j in 0..cols {
            let last = if upper { j + 1 } else { rows };
            for i in 0..last {
                let v = dense[(i, j)];
                if v != 0.0 {
                    indices.push(i);
                    data.push(v);
                }
            }
            indptr.push(indices.len());
        }
        CscMatrix {
            nrows: rows,
            ncols: cols,
            indptr: Cow::Owned(indptr),
            indices: Cow::Owned(indices),
            data: Cow::Owned(data),
        }
    }

    /// verbose off, eps_abs = eps_rel = 1e-6, warm start on, polish as asked; the rest default.
    pub fn settings(polish: bool) -> OsqpSettings {
        OsqpSettings::default()
            .verbose(false)
            .eps_abs(1e-6)
            .eps_rel(1e-6)
            .warm_start(true)
            .polish(polish)
    }

    /// `G z ≤ b` as `l = −∞ ≤ G z ≤ u = b` (−∞ passed as −OSQP_INFTY).
    pub struct Osqp {
        pub prob: Problem,
        pub l: Vec<f64>,
    }

    impl Osqp {
        pub fn new(s: &QpSnapshot, polish: bool) -> Self {
            let p = csc(&s.p, true);
            let a = csc(&s.g, false);
            let l = vec![-OSQP_INFTY; s.b.len()];
            let prob = Problem::new(&p, &s.q, &a, &l, &s.b, &settings(polish)).expect("OSQP setup");
            Self { prob, l }
        }
    }

    /// Solves and returns (solved, iterations, x).
    pub fn solve(prob: &mut Problem) -> (bool, u32, Vec<f64>) {
        let st = prob.solve();
        let it = st.iter();
        match st {
            Status::Solved(sol) => (true, it, sol.x().to_vec()),
            Status::SolvedInaccurate(sol) | Status::MaxIterationsReached(sol) => {
                (false, it, sol.x().to_vec())
            }
            _ => (false, it, Vec::new()),
        }
    }

    /// One solve with explicit settings; returns (status label, iterations, µs, x).
    fn solve_with(
        p: &DMatrix<f64>,
        q: &[f64],
        g: &DMatrix<f64>,
        b: &[f64],
        st: &OsqpSettings,
    ) -> (&'static str, u32, f64, Vec<f64>) {
        let l = vec![-OSQP_INFTY; b.len()];
        let mut prob = Problem::new(csc(p, true), q, csc(g, false), &l, b, st).expect("OSQP setup");
        let t = Instant::now();
        let st = prob.solve();
        let us = t.elapsed().as_secs_f64() * 1e6;
        let it = st.iter();
        match st {
            Status::Solved(sol) => ("solved", it, us, sol.x().to_vec()),
            Status::SolvedInaccurate(sol) => ("solved_inaccurate", it, us, sol.x().to_vec()),
            Status::MaxIterationsReached(sol) => ("max_iterations", it, us, sol.x().to_vec()),
            _ => ("other", it, us, vec![f64::NAN; p.nrows()]),
        }
    }

    /// How OSQP fares on the snapshot at several tolerances and iteration limits, on a hard
    /// variant without the slack columns, and (with `OSQP_GRID=1`) over a rho/scaling grid.
    fn print_tolerance_study(f: &Fixture) {
        let s = &f.snapshot;
        println!("OSQP on the origin snapshot, setup + one solve (setup excluded from µs):");
        for max_iter in [4000u32, 20000] {
            for eps in [1e-3, 1e-4, 1e-5, 1e-6] {
                for polish in [false, true] {
                    let st = settings(polish)
                        .eps_abs(eps)
                        .eps_rel(eps)
                        .max_iter(max_iter);
                    let (label, it, us, x) = solve_with(&s.p, &s.q, &s.g, &s.b, &st);
                    println!(
                        "  max_iter {max_iter:>5} eps {eps:.0e} polish {polish:<5}: {label:<17} {it:>5} iterations {us:>9.1} µs, max |du0 - du0_auto| = {:.2e}",
                        max_du_diff(&x, &f.du_auto)
                    );
                }
            }
        }
        // Hard variant: the 12 move variables only, rows that involve them.
        let n_du = 12.min(s.p.nrows());
        let rows: Vec<usize> = (0..s.g.nrows())
            .filter(|&i| (0..n_du).any(|j| s.g[(i, j)] != 0.0))
            .collect();
        let g = DMatrix::from_fn(rows.len(), n_du, |i, j| s.g[(rows[i], j)]);
        let b: Vec<f64> = rows.iter().map(|&i| s.b[i]).collect();
        let p = s.p.view((0, 0), (n_du, n_du)).into_owned();
        let st = settings(true).max_iter(20000);
        let (label, it, us, x) = solve_with(&p, &s.q[..n_du], &g, &b, &st);
        println!(
            "  hard variant (slack columns removed, {} rows), eps 1e-6 polish, max_iter 20000: {label} {it} iterations {us:.1} µs, max |du0 - du0_auto| = {:.2e}",
            rows.len(),
            max_du_diff(&x, &f.du_auto)
        );
        if std::env::var_os("OSQP_GRID").is_some() {
            for scaling in [Some(10u32), Some(50), None] {
                for rho in [1e-3, 1e-2, 1e-1, 1.0, 10.0, 100.0] {
                    for adaptive in [true, false] {
                        let st = settings(true)
                            .max_iter(20000)
                            .rho(rho)
                            .scaling(scaling)
                            .adaptive_rho(adaptive);
                        let (label, it, us, x) = solve_with(&s.p, &s.q, &s.g, &s.b, &st);
                        println!(
                            "  grid scaling {scaling:?} rho {rho:.0e} adaptive_rho {adaptive:<5}: {label:<17} {it:>5} iterations {us:>9.1} µs, diff {:.2e}",
                            max_du_diff(&x, &f.du_auto)
                        );
                    }
                }
            }
        }
    }

    pub fn print_agreement(f: &Fixture) {
        print_tolerance_study(f);
        let s = &f.snapshot;
        for polish in [false, true] {
            let mut o = Osqp::new(s, polish);
            let (ok, it, x) = solve(&mut o.prob);
            let (ok2, it2, x2) = solve(&mut o.prob);
            println!(
                "OSQP polish={polish:<5} cold: solved {ok} in {it:>4} iterations, max |du0 - du0_auto| = {:.2e}; \
                 re-solve warm from its own answer: solved {ok2} in {it2} iterations, diff {:.2e}",
                max_du_diff(&x, &f.du_auto),
                max_du_diff(&x2, &f.du_auto)
            );
            // Keep re-solving (what qp/osqp_warm_same does): ADMM continues from where it stopped.
            let mut hist = Vec::new();
            let mut last = (false, 0, Vec::new());
            for _ in 0..30 {
                last = solve(&mut o.prob);
                hist.push(last.1);
            }
            println!(
                "  … 30 further warm re-solves: iterations {:?}; last solved {} diff {:.2e}",
                hist,
                last.0,
                max_du_diff(&last.2, &f.du_auto)
            );
        }
        // Warm-started along the mission's QP sequence.
        let seq: Vec<&QpSnapshot> = f.mission.iter().filter_map(|m| m.qp.as_ref()).collect();
        for polish in [false, true] {
            let mut o = Osqp::new(seq[0], polish);
            let mut its = Vec::new();
            let mut fails = 0;
            for q in &seq {
                o.prob.update_lin_cost(&q.q);
                o.prob.update_bounds(&o.l, &q.b);
                let (ok, it, _) = solve(&mut o.prob);
                fails += usize::from(!ok);
                its.push(it);
            }
            println!(
                "OSQP polish={polish:<5} warm along the mission's {} QP steps: iterations mean {:.1} max {}, not solved {fails}",
                seq.len(),
                its.iter().map(|&i| i as f64).sum::<f64>() / its.len() as f64,
                its.iter().max().unwrap()
            );
        }
    }

    pub fn bench(g: &mut criterion::BenchmarkGroup<'_, criterion::measurement::WallTime>) {
        let f = fixture();
        let s = &f.snapshot;
        let zeros_n = vec![0.0; s.p.nrows()];
        let zeros_m = vec![0.0; s.b.len()];
        let seq: Vec<&QpSnapshot> = f.mission.iter().filter_map(|m| m.qp.as_ref()).collect();
        // OSQP takes milliseconds here (thousands of iterations): one timing per sample.
        g.sampling_mode(SamplingMode::Flat)
            .warm_up_time(Duration::from_millis(500))
            .measurement_time(Duration::from_secs(3))
            .sample_size(20);
        for polish in [false, true] {
            let tag = if polish { "_polish" } else { "" };
            // Setup (incl. KKT factorisation) and solve from scratch every time.
            let p = csc(&s.p, true);
            let a = csc(&s.g, false);
            let l = vec![-OSQP_INFTY; s.b.len()];
            let st = settings(polish);
            g.bench_function(format!("osqp_setup_solve{tag}"), |bch| {
                bch.iter(|| {
                    let mut prob = Problem::new(&p, &s.q, &a, &l, &s.b, &st).unwrap();
                    black_box(solve(&mut prob).1)
                })
            });
            // Setup reused, iterate reset to zero before each solve (cold start).
            let mut o = Osqp::new(s, polish);
            g.bench_function(format!("osqp_cold{tag}"), |bch| {
                bch.iter(|| {
                    o.prob.warm_start(&zeros_n, &zeros_m);
                    black_box(solve(&mut o.prob).1)
                })
            });
            // Setup reused, warm-started from the previous answer to the very same QP (best case).
            let mut o = Osqp::new(s, polish);
            g.bench_function(format!("osqp_warm_same{tag}"), |bch| {
                bch.iter(|| black_box(solve(&mut o.prob).1))
            });
            // Warm-started along the mission's sequence of QPs (q and b updated, cycling);
            // time per QP.
            let mut o = Osqp::new(seq[0], polish);
            let mut k = 0usize;
            g.bench_function(format!("osqp_warm_mission_seq{tag}"), |bch| {
                bch.iter(|| {
                    let q = seq[k];
                    k = (k + 1) % seq.len();
                    o.prob.update_lin_cost(&q.q);
                    o.prob.update_bounds(&o.l, &q.b);
                    black_box(solve(&mut o.prob).1)
                })
            });
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Benchmarks
// ---------------------------------------------------------------------------------------------

/// Times one step at a fixed measurement; `reset()` (hover input, fresh estimator) runs before
/// every step, outside the timed section, so every timed step solves the same problem.
fn bench_fixed_step(b: &mut criterion::Bencher<'_>, c: &mut Controller, m: &Measurement<'_>) {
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
fn bench_mission_replay(b: &mut criterion::Bencher<'_>, c: &mut Controller, samples: &[Sample]) {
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

fn bench_step(cr: &mut Criterion) {
    let f = fixture();
    let mut g = cr.benchmark_group("step");
    g.warm_up_time(Duration::from_secs(1))
        .measurement_time(Duration::from_secs(4))
        .sample_size(60);

    let mut c = controller(SolverKind::Auto);
    let m = meas(&f.inactive);
    assert_eq!(c.step(&m).unwrap().diagnostics.path, SolvePath::ClosedForm);
    g.bench_function("constrained_inactive", |b| bench_fixed_step(b, &mut c, &m));

    let mut c = controller(SolverKind::Auto);
    let m = meas(&f.active);
    assert_eq!(c.step(&m).unwrap().diagnostics.path, SolvePath::ActiveSet);
    g.bench_function("constrained_active", |b| bench_fixed_step(b, &mut c, &m));

    let mut c = controller(SolverKind::Auto);
    g.bench_function("constrained_mission_avg", |b| {
        bench_mission_replay(b, &mut c, &f.mission)
    });

    // The default controller (Kalman filter with nonlinear prediction and disturbance states)
    // along the same mission, and the linear filter without disturbance states (the previous
    // default) as the in-process baseline of what the nonlinear prediction costs.
    // The default without its swing scenario is the in-process baseline of what the scenario's
    // 60 extra QP rows cost.
    for (name, prediction, disturbance_states, scenario) in [
        (
            "kalman_default_mission_avg",
            KalmanPrediction::Nonlinear,
            true,
            true,
        ),
        ("kalman_no_scenario_mission_avg", KalmanPrediction::Nonlinear, true, false),
        ("kalman_linear_mission_avg", KalmanPrediction::Linear, false, true),
    ] {
        let mut s = Settings::tuned();
        s.kalman.prediction = prediction;
        s.kalman.disturbance_states = disturbance_states;
        if !scenario {
            s.scenario = None;
        }
        let mut c = Controller::new(s).expect("valid settings");
        g.bench_function(name, |b| bench_mission_replay(b, &mut c, &f.mission));
    }

    let mut c = unconstrained_controller();
    let m = meas(&f.active);
    assert_eq!(c.step(&m).unwrap().diagnostics.path, SolvePath::ClosedForm);
    g.bench_function("unconstrained", |b| bench_fixed_step(b, &mut c, &m));
    let m = meas(&f.inactive);
    g.bench_function("unconstrained_inactive", |b| {
        bench_fixed_step(b, &mut c, &m)
    });

    let mut c = unconstrained_controller();
    g.bench_function("unconstrained_mission_avg", |b| {
        bench_mission_replay(b, &mut c, &f.mission)
    });

    // The cost of the reset that the fixed-state benchmarks keep out of the timing.
    let mut c = controller(SolverKind::Auto);
    g.bench_function("reset_only", |b| b.iter(|| c.reset()));
    g.finish();
}

fn bench_qp(cr: &mut Criterion) {
    let f = fixture();
    let mut g = cr.benchmark_group("qp");
    g.warm_up_time(Duration::from_secs(1))
        .measurement_time(Duration::from_secs(4))
        .sample_size(50);

    // The whole step on the origin measurement, per solver (auto = step/constrained_active).
    for solver in [
        SolverKind::Auto,
        SolverKind::ActiveSet,
        SolverKind::Clarabel,
    ] {
        let mut c = controller(solver);
        let m = meas(&f.active);
        g.bench_function(format!("step_origin_{}", solver.name()), |b| {
            bench_fixed_step(b, &mut c, &m)
        });
    }
    // The whole step along the recorded mission, per solver.
    for solver in [SolverKind::ActiveSet, SolverKind::Clarabel] {
        let mut c = controller(solver);
        g.bench_function(format!("step_mission_avg_{}", solver.name()), |b| {
            bench_mission_replay(b, &mut c, &f.mission)
        });
    }
    // Clarabel alone on the snapshot: fresh setup each time, and setup reused (data updated).
    let s = &f.snapshot;
    g.bench_function("clarabel_fresh_setup_solve", |b| {
        b.iter(|| black_box(clarabel_fresh_solve(s).1))
    });
    let mut cl = ClarabelReused::new(s);
    g.bench_function("clarabel_reused_setup_solve", |b| {
        b.iter(|| black_box(cl.solve()))
    });

    #[cfg(feature = "osqp-compare")]
    osqp_cmp::bench(&mut g);
    g.finish();
}

fn bench_mission(cr: &mut Criterion) {
    let _ = fixture();
    let mut g = cr.benchmark_group("mission");
    g.warm_up_time(Duration::from_secs(2))
        .measurement_time(Duration::from_secs(10))
        .sample_size(20);
    let mission = Mission::paper();
    for (name, solver) in [
        ("paper_10s", SolverKind::Auto),
        ("paper_10s_clarabel", SolverKind::Clarabel),
    ] {
        if solver == SolverKind::Clarabel {
            // ~70 ms per mission: one mission per sample.
            g.sampling_mode(SamplingMode::Flat)
                .sample_size(10)
                .measurement_time(Duration::from_secs(5));
        }
        g.bench_function(name, |b| {
            b.iter(|| {
                let mut policy = ControllerPolicy::new(controller(solver));
                let r = sim::run(black_box(&mission), &mut policy).unwrap();
                assert!(r.termination.is_completed());
                black_box(r.metrics.cost)
            })
        });
    }
    // What the plant integration alone costs: the same mission with the hover input held.
    struct Hold(Input);
    impl Policy for Hold {
        fn sample_time(&self) -> f64 {
            0.1
        }
        fn act(&mut self, _: &Observation<'_>) -> Result<Action, String> {
            Ok(Action {
                u: self.0,
                info: StepInfo {
                    status: "optimal",
                    solve_time_us: 0.0,
                    iterations: 0,
                    failed: false,
                },
            })
        }
    }
    g.sampling_mode(SamplingMode::Auto)
        .sample_size(20)
        .measurement_time(Duration::from_secs(8));
    g.bench_function("paper_10s_plant_only", |b| {
        b.iter(|| {
            let mut p = Hold(mission.plant.hover_input());
            black_box(sim::run(&mission, &mut p).unwrap().metrics.cost)
        })
    });
    // Controller construction alone. Controllers share their design (prediction matrices, QP
    // setup) through a process-wide registry of weak references, keyed by settings: dropping
    // each controller before the next is built measures a full build; with another controller
    // of the same settings alive, `new` reuses its design.
    g.bench_function("controller_new_cold", |b| {
        b.iter_batched(
            || tuned_full_state(SolverKind::Auto),
            |s| drop(black_box(Controller::new(s).unwrap())),
            BatchSize::SmallInput,
        )
    });
    let keep_alive = controller(SolverKind::Auto);
    g.bench_function("controller_new_shared", |b| {
        b.iter_batched(
            || tuned_full_state(SolverKind::Auto),
            |s| drop(black_box(Controller::new(s).unwrap())),
            BatchSize::SmallInput,
        )
    });
    drop(keep_alive);
    g.finish();
}

/// Mission `i` of the sweep: the paper mission with the plant's payload mass varied over ±5 %
/// (the controller keeps the nominal model: parameter mismatch).
fn sweep_mission(i: usize, n: usize) -> Mission {
    let mut m = Mission::paper();
    let frac = if n > 1 {
        i as f64 / (n - 1) as f64
    } else {
        0.5
    };
    m.plant.payload_mass *= 1.0 + 0.1 * (frac - 0.5);
    m.seed = i as u64;
    m
}

fn run_sweep(n: usize) -> Vec<Result<sim::MissionResult, sim::SimError>> {
    sim::sweep(
        n,
        |i| {
            Ok((
                sweep_mission(i, n),
                Box::new(ControllerPolicy::new(controller(SolverKind::Auto)))
                    as Box<dyn Policy + Send>,
            ))
        },
        None,
    )
}

fn bench_sweep(cr: &mut Criterion) {
    let _ = fixture();
    let mut g = cr.benchmark_group("sweep");
    g.sampling_mode(SamplingMode::Flat)
        .sample_size(10)
        .warm_up_time(Duration::from_millis(1))
        .measurement_time(Duration::from_secs(60));
    let reported = std::sync::Once::new();
    g.bench_function("1000", |b| {
        b.iter(|| {
            let t = Instant::now();
            let results = run_sweep(1000);
            let elapsed = t.elapsed();
            // Every mission must complete (a cheap check, µs against seconds).
            let completed = results.iter().filter(|r| matches!(r, Ok(m) if m.termination.is_completed())).count();
            assert_eq!(completed, 1000, "sweep missions failed");
            reported.call_once(|| {
                let mean_cost = results.iter().map(|r| r.as_ref().unwrap().metrics.cost).sum::<f64>() / 1000.0;
                println!(
                    "sweep check: 1000 missions in {:.2} s on {} rayon threads, {completed} completed, mean J = {mean_cost:.3}; load average {}",
                    elapsed.as_secs_f64(),
                    rayon::current_num_threads(),
                    loadavg()
                );
            });
            black_box(results.len())
        })
    });
    g.finish();
}

criterion_group!(benches, bench_step, bench_qp, bench_mission, bench_sweep);
criterion_main!(benches);
