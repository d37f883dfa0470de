//! Benchmarks of one `Controller::step`: at fixed measurements and along a replayed paper mission.
//!
//! Group `step/*` (see BENCHMARKS.md for results and targets): one `Controller::step` (tuned
//! preset, full-state estimator) at a state where no bound binds (closed form), at hover at the
//! origin with reference (1, 2, 3) (the thrust bound binds: dense dual active set), the per-step
//! average over a replayed paper mission, and the unconstrained MPC law; the default Kalman
//! controller along the same mission, against the linear filter (the previous default) as the
//! baseline, and the default on instant rotors (what its assumed lag costs).
//!
//! Before timing, the setup prints the shared summary (`common`): QP size, which solve path each
//! step of a paper mission takes, per-path step times, and the agreement of the controller's
//! solvers with the `auto` path.
//!
//! Run: `cargo bench --bench step`.

mod common;

use std::time::Duration;

use criterion::{criterion_group, criterion_main, Criterion};

use payload_mpc::mpc::{Controller, KalmanPrediction, Settings, SolvePath, SolverKind};

use common::{bench_fixed_step, bench_mission_replay, controller, fixture, meas, unconstrained_controller};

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
    // 60 extra QP rows cost, the default on instant rotors that of what its assumed lag
    // (four more model states) costs, and the default with one filter that of what the
    // filter's bank of two further cable lengths costs; the default without its torque
    // adaptation, that of the per-axis least-squares fits over the candidate lags.
    for (name, prediction, disturbance_states, scenario, lag, bank, adapt) in [
        ("kalman_default_mission_avg", KalmanPrediction::Nonlinear, true, true, true, true, true),
        ("kalman_no_adaptation_mission_avg", KalmanPrediction::Nonlinear, true, true, true, true, false),
        ("kalman_instant_mission_avg", KalmanPrediction::Nonlinear, true, true, false, true, true),
        ("kalman_no_scenario_mission_avg", KalmanPrediction::Nonlinear, true, false, true, true, true),
        ("kalman_one_filter_mission_avg", KalmanPrediction::Nonlinear, true, true, true, false, true),
        // Without disturbance states the builder drops the assumed lag, and so does this; the
        // previous default had one filter and no adaptation.
        ("kalman_linear_mission_avg", KalmanPrediction::Linear, false, true, false, false, false),
    ] {
        let mut s = Settings::tuned();
        s.kalman.prediction = prediction;
        s.kalman.disturbance_states = disturbance_states;
        if !scenario {
            s.scenario = None;
        }
        if !lag {
            s.actuator_lag = [0.0; 4];
        }
        if !bank {
            s.kalman.cable_bank = payload_mpc::mpc::CableBank::NONE;
        }
        if !adapt {
            s.torque_adaptation = None;
        }
        let mut c = Controller::new(s).expect("valid settings");
        g.bench_function(name, |b| bench_mission_replay(b, &mut c, &f.mission));
    }
    // The default without its noise estimate: what learning the position noise from the
    // residuals (and pricing the box by it) costs a step.
    let mut s = Settings::tuned();
    s.kalman.estimate_noise = false;
    let mut c = Controller::new(s).expect("valid settings");
    g.bench_function("kalman_no_noise_estimate_mission_avg", |b| bench_mission_replay(b, &mut c, &f.mission));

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

criterion_group!(benches, bench_step);
criterion_main!(benches);
