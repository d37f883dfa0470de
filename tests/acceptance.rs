//! Closed-loop acceptance on the nonlinear plant: the paper scenario, each estimator, baselines.

use payload_mpc::mpc::{Controller, ControllerKind, EstimatorKind, Settings};
use payload_mpc::service::ControllerPolicy;
use payload_mpc::sim::{run, Mission, MissionResult, Wind};

const ALPHA_MAX: f64 = 0.1047;
const BETA_MAX: f64 = 0.1745;

fn fly(settings: Settings, mission: &Mission) -> MissionResult {
    let mut policy = ControllerPolicy::new(Controller::new(settings).expect("valid settings"));
    run(mission, &mut policy).expect("valid mission")
}

fn tuned(estimator: EstimatorKind) -> Settings {
    let mut s = Settings::tuned();
    s.estimator = estimator;
    s
}

fn failures(r: &MissionResult) -> usize {
    r.metrics
        .solver
        .status_counts
        .iter()
        .filter(|(k, _)| k.as_str() == "infeasible" || k.as_str() == "solver_failure")
        .map(|(_, v)| v)
        .sum()
}

#[test]
fn full_state_keeps_the_swing_within_the_paper_bounds_and_settles_in_time() {
    let r = fly(tuned(EstimatorKind::FullState), &Mission::paper());
    let m = &r.metrics;
    assert!(r.termination.is_completed(), "{:?}", r.termination);
    assert!(
        m.max_swing.alpha <= ALPHA_MAX * 1.02,
        "max |α| = {}",
        m.max_swing.alpha
    );
    assert!(
        m.max_swing.beta <= BETA_MAX * 1.02,
        "max |β| = {}",
        m.max_swing.beta
    );
    // Settling within 3.5 s and at most 1 % overshoot of each step (1, 2, 3 m).
    for (name, t, over, step) in [
        ("x", m.settling_time.x, m.overshoot.x, 1.0),
        ("y", m.settling_time.y, m.overshoot.y, 2.0),
        ("z", m.settling_time.z, m.overshoot.z, 3.0),
    ] {
        let t = t.unwrap_or_else(|| panic!("{name} never settled"));
        assert!(t <= 3.5, "{name} settled at {t} s");
        assert!(over <= 0.01 * step, "{name} overshoot {over} m");
    }
    assert_eq!(failures(&r), 0, "{:?}", m.solver.status_counts);
}

#[test]
fn the_paper_preset_stays_selectable_and_flies_with_full_state() {
    let mut s = Settings::paper();
    s.estimator = EstimatorKind::FullState;
    let r = fly(s, &Mission::paper());
    assert!(r.termination.is_completed());
    // MODEL.md §5: about 0.106 / 0.196 with ny = 10 and no tightening — just outside.
    assert!(
        r.metrics.max_swing.alpha < 0.12 && r.metrics.max_swing.beta < 0.22,
        "{:?}",
        r.metrics.max_swing
    );
    assert!(
        r.metrics.max_swing.beta > BETA_MAX,
        "the paper preset is expected to exceed |β| ≤ 0.1745 slightly"
    );
}

#[test]
fn kalman_from_outputs_only_stays_near_the_bounds_and_settles_within_five_seconds() {
    let r = fly(tuned(EstimatorKind::Kalman), &Mission::paper());
    let m = &r.metrics;
    assert!(r.termination.is_completed());
    assert!(
        m.max_swing.alpha <= ALPHA_MAX * 1.10,
        "max |α| = {}",
        m.max_swing.alpha
    );
    assert!(
        m.max_swing.beta <= BETA_MAX * 1.10,
        "max |β| = {}",
        m.max_swing.beta
    );
    for t in [m.settling_time.x, m.settling_time.y, m.settling_time.z] {
        assert!(
            t.is_some_and(|t| t <= 5.0),
            "settling {:?}",
            m.settling_time
        );
    }
    assert_eq!(failures(&r), 0);
}

#[test]
fn the_independent_model_is_available_and_reported_honestly() {
    // MODEL.md §5: on the nonlinear plant it cannot hold the swing bounds with this tuning.
    let r = fly(tuned(EstimatorKind::IndependentModel), &Mission::paper());
    assert!(r.termination.is_completed());
    assert!(
        r.metrics.max_swing.beta > BETA_MAX,
        "{:?}",
        r.metrics.max_swing
    );
}

#[test]
fn unconstrained_mpc_swings_more_than_constrained() {
    let constrained = fly(tuned(EstimatorKind::FullState), &Mission::paper());
    let mut s = tuned(EstimatorKind::FullState);
    s.kind = ControllerKind::MpcUnconstrained;
    let unconstrained = fly(s, &Mission::paper());
    let c = &constrained.metrics.max_swing;
    let u = &unconstrained.metrics.max_swing;
    assert!(
        u.alpha > c.alpha && u.beta > c.beta,
        "constrained {c:?}, unconstrained {u:?}"
    );
}

#[test]
fn kalman_with_disturbance_states_is_offset_free_under_a_constant_wind() {
    let mut mission = Mission::paper();
    mission.wind = Wind::constant([0.2, -0.1, 0.0]);
    mission.duration = 20.0;
    let mut with = tuned(EstimatorKind::Kalman);
    with.kalman.disturbance_states = true;
    with.kalman.disturbance = 1e-4;
    let r = fly(with, &mission);
    let y = r.trajectory.outputs.last().unwrap();
    assert!(
        (y[0] - 1.0).abs() < 5e-3 && (y[1] - 2.0).abs() < 5e-3,
        "final x {} y {}",
        y[0],
        y[1]
    );
    // Full-state feedback without a disturbance model keeps a steady offset.
    let r = fly(tuned(EstimatorKind::FullState), &mission);
    let y = r.trajectory.outputs.last().unwrap();
    assert!((y[0] - 1.0).abs() > 0.05, "final x {}", y[0]);
}
