//! Benchmarks of the QP of one step: the controller's solvers against Clarabel and OSQP run directly on it.
//!
//! Group `qp/*` (see BENCHMARKS.md for results): the QP of the origin step (hover at the origin,
//! reference (1, 2, 3)), solved by the controller with `SolverKind::Auto`, `ActiveSet` and
//! `Clarabel` (the whole step, at the origin and along the replayed paper mission), by Clarabel
//! directly on the snapshot (fresh setup, reused setup), and by OSQP (feature `osqp-compare`)
//! cold, warm and along the mission's QP sequence.
//!
//! Before timing, the setup prints the shared summary (`common`: QP size, which solve path each
//! step of a paper mission takes, per-path step times, the controller's solvers against `auto`)
//! and, at its end, the raw solvers' agreement with `auto`: Clarabel on the raw snapshot, and with
//! `osqp-compare` an OSQP tolerance study (`OSQP_GRID=1` adds a rho/scaling grid) and its cold,
//! warm and mission-sequence solves.
//!
//! Run: `cargo bench --bench qp_compare` and `cargo bench --bench qp_compare --features
//! osqp-compare` (needs cmake).

mod common;

use std::hint::black_box;
use std::time::Duration;

use criterion::{criterion_group, criterion_main, Criterion};
use nalgebra::DMatrix;

use payload_mpc::mpc::{QpSnapshot, SolverKind};

use common::{bench_fixed_step, bench_mission_replay, controller, dense_to_csc, max_du_diff, meas, Fixture};

/// The shared fixture, whose setup summary ends with the raw solvers' agreement.
fn fixture() -> &'static Fixture {
    common::fixture_with(print_raw_agreement)
}

/// The summary lines of the solvers run directly on the snapshot, against the `auto` answer.
fn print_raw_agreement(f: &Fixture) {
    let (_, it, z) = clarabel_fresh_solve(&f.snapshot);
    println!(
        "Clarabel fresh setup on the raw snapshot (default settings): {it} iterations, max |du0 - du0_auto| = {:.2e}",
        max_du_diff(&z, &f.du_auto)
    );
    #[cfg(feature = "osqp-compare")]
    osqp_cmp::print_agreement(f);
}

// ---------------------------------------------------------------------------------------------
// Raw Clarabel on the snapshot
// ---------------------------------------------------------------------------------------------

/// `dense` as Clarabel's CSC matrix (exact zeros dropped); only the upper triangle when `upper_only`.
fn clarabel_csc(dense: &DMatrix<f64>, upper_only: bool) -> clarabel::algebra::CscMatrix<f64> {
    let (colptr, rowval, nzval) = dense_to_csc(dense, upper_only);
    clarabel::algebra::CscMatrix::new(dense.nrows(), dense.ncols(), colptr, rowval, nzval)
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
    use std::borrow::Cow;
    use std::hint::black_box;
    use std::time::{Duration, Instant};

    use criterion::SamplingMode;
    use nalgebra::DMatrix;
    use osqp::{CscMatrix, Problem, Settings as OsqpSettings, Status};

    use payload_mpc::mpc::QpSnapshot;

    use crate::common::{dense_to_csc, max_du_diff, Fixture};

    /// OSQP's infinity: bounds beyond it are treated as absent.
    pub const OSQP_INFTY: f64 = 1e30;

    /// `dense` as OSQP's CSC matrix (exact zeros dropped); only the upper triangle when `upper`.
    pub fn csc(dense: &DMatrix<f64>, upper: bool) -> CscMatrix<'static> {
        let (indptr, indices, data) = dense_to_csc(dense, upper);
        CscMatrix {
            nrows: dense.nrows(),
            ncols: dense.ncols(),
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

    pub fn bench(g: &mut criterion::BenchmarkGroup<'_, criterion::measurement::WallTime>, f: &Fixture) {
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
    osqp_cmp::bench(&mut g, f);
    g.finish();
}

criterion_group!(benches, bench_qp);
criterion_main!(benches);
