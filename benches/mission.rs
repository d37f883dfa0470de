//! Benchmarks of whole simulations: one paper mission, its parts, and a 1000-mission sweep.
//!
//! Groups (see BENCHMARKS.md for results and targets):
//!
//! - `mission/*`: one 10-s paper mission including controller construction (`paper_10s`, and
//!   `paper_10s_clarabel` with `SolverKind::Clarabel`), the same mission with the hover input
//!   held (the plant integration alone), and `Controller::new` with and without a live
//!   controller of the same settings to share its design, and built in full for the default
//!   (three designs: its own and one per cable of its filter's bank) and with one filter.
//! - `sweep/1000`: 1000 paper missions with the payload mass varied by ±5 % (rayon).
//!
//! Before timing, the setup prints the shared summary (`common`), as every controller bench does;
//! the sweep prints a check line with the load average.
//!
//! Run: `cargo bench --bench mission`.

mod common;

use std::hint::black_box;
use std::time::{Duration, Instant};

use criterion::{criterion_group, criterion_main, BatchSize, Criterion, SamplingMode};

use payload_mpc::model::Input;
use payload_mpc::mpc::{Controller, ControllerPolicy, SolverKind};
use payload_mpc::sim::{self, Action, Mission, Observation, Policy, StepInfo};

use common::{controller, fixture, loadavg, tuned_full_state};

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
                    model: 0,
                    torque_gain: [1.0; 3],
                    learnt_noise: [0.0; 3],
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
    // Controller construction alone. `Controller::new` builds its design (prediction matrices,
    // QP setup) in full; controllers built through one `DesignCache` share the design of equal
    // settings while a controller on it is alive.
    g.bench_function("controller_new_cold", |b| {
        b.iter_batched(
            || tuned_full_state(SolverKind::Auto),
            |s| drop(black_box(Controller::new(s).unwrap())),
            BatchSize::SmallInput,
        )
    });
    // The default (Kalman filter, its cable bank of three models, and an MPC design on its
    // own and on the bank's shorter cable: two designs) against the same with one filter (one
    // design) and the same without the filter's start-up gains, all built in full.
    for (name, bank, startup) in [
        ("controller_new_cold_default", true, true),
        ("controller_new_cold_one_filter", false, true),
        ("controller_new_cold_no_startup", true, false),
    ] {
        let mut s = payload_mpc::mpc::Settings::tuned();
        if !bank {
            s.kalman.cable_bank = payload_mpc::mpc::CableBank::NONE;
        }
        if !startup {
            s.kalman.initial_disturbance = [0.0; 3];
        }
        g.bench_function(name, |b| {
            b.iter_batched(|| s.clone(), |s| drop(black_box(Controller::new(s).unwrap())), BatchSize::SmallInput)
        });
    }
    let cache = payload_mpc::mpc::DesignCache::new();
    let keep_alive = cache.controller(tuned_full_state(SolverKind::Auto)).unwrap();
    g.bench_function("controller_new_shared", |b| {
        b.iter_batched(
            || tuned_full_state(SolverKind::Auto),
            |s| drop(black_box(cache.controller(s).unwrap())),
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

criterion_group!(benches, bench_mission, bench_sweep);
criterion_main!(benches);
