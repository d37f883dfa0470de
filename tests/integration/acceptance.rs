//! Closed-loop acceptance on the nonlinear plant: the paper scenario, each estimator, baselines, steady forces, rotor lag.

use payload_mpc::mpc::{CableBank, Controller, ControllerKind, ControllerPolicy, EstimatorKind, Preset, Settings};
use payload_mpc::sim::{run, Mission, MissionResult, Wind};

const ALPHA_MAX: f64 = 0.1047;
const BETA_MAX: f64 = 0.1745;

fn fly(settings: Settings, mission: &Mission) -> MissionResult {
    let mut policy = ControllerPolicy::new(Controller::new(settings).expect("valid settings"));
    run(mission, &mut policy).expect("valid mission")
}

/// The tuned preset with `estimator`, as a mission document or a session gets it: through the
/// builder, so the preset's assumed rotor lag stays with the offset-free Kalman filter only.
fn tuned(estimator: EstimatorKind) -> Settings {
    Settings::builder(Preset::Tuned).estimator(estimator).build().expect("valid settings")
}

/// The larger swing of the flight as a multiple of the paper's bound on it.
fn swing_ratio(r: &MissionResult) -> f64 {
    (r.metrics.max_swing.alpha / ALPHA_MAX).max(r.metrics.max_swing.beta / BETA_MAX)
}

fn failures(r: &MissionResult) -> usize {
    r.metrics.solver.status_counts.iter().filter(|(k, _)| k.as_str() == "infeasible" || k.as_str() == "solver_failure").map(|(_, v)| v).sum()
}

#[test]
fn full_state_keeps_the_swing_within_the_paper_bounds_and_settles_in_time() {
    let r = fly(tuned(EstimatorKind::FullState), &Mission::paper());
    let m = &r.metrics;
    assert!(r.termination.is_completed(), "{:?}", r.termination);
    assert!(m.max_swing.alpha <= ALPHA_MAX * 1.02, "max |α| = {}", m.max_swing.alpha);
    assert!(m.max_swing.beta <= BETA_MAX * 1.02, "max |β| = {}", m.max_swing.beta);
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
    // docs/model.md §5: about 0.106 / 0.196 with ny = 10 and no tightening — just outside.
    assert!(r.metrics.max_swing.alpha < 0.12 && r.metrics.max_swing.beta < 0.22, "{:?}", r.metrics.max_swing);
    assert!(r.metrics.max_swing.beta > BETA_MAX, "the paper preset is expected to exceed |β| ≤ 0.1745 slightly");
}

#[test]
fn the_default_controller_keeps_the_paper_promise_from_outputs_only() {
    // The default: Kalman filter with nonlinear prediction and disturbance states.
    let r = fly(Settings::tuned(), &Mission::paper());
    let m = &r.metrics;
    assert!(r.termination.is_completed());
    assert!(
        m.max_swing.alpha <= ALPHA_MAX,
        "max |α| = {}",
        m.max_swing.alpha
    );
    assert!(
        m.max_swing.beta <= BETA_MAX,
        "max |β| = {}",
        m.max_swing.beta
    );
    for t in [m.settling_time.x, m.settling_time.y, m.settling_time.z] {
        assert!(
            t.is_some_and(|t| t <= 3.0),
            "settling {:?}",
            m.settling_time
        );
    }
    // No yaw chatter: τψ is quiet once the transient is over.
    let late: Vec<f64> = r
        .trajectory
        .t
        .iter()
        .zip(&r.trajectory.inputs)
        .filter(|(t, _)| **t > 5.0)
        .map(|(_, u)| u[1])
        .collect();
    let rms = (late.iter().map(|v| v * v).sum::<f64>() / late.len() as f64).sqrt();
    assert!(rms <= 1e-4, "RMS τψ after 5 s = {rms}");
    assert_eq!(failures(&r), 0);
}

#[test]
fn the_independent_model_is_available_and_reported_honestly() {
    // docs/model.md §5: on the nonlinear plant it cannot hold the swing bounds with this tuning.
    let r = fly(tuned(EstimatorKind::IndependentModel), &Mission::paper());
    assert!(r.termination.is_completed());
    assert!(r.metrics.max_swing.beta > BETA_MAX, "{:?}", r.metrics.max_swing);
}

#[test]
fn unconstrained_mpc_swings_more_than_constrained() {
    let constrained = fly(tuned(EstimatorKind::FullState), &Mission::paper());
    let mut s = tuned(EstimatorKind::FullState);
    s.kind = ControllerKind::MpcUnconstrained;
    let unconstrained = fly(s, &Mission::paper());
    let c = &constrained.metrics.max_swing;
    let u = &unconstrained.metrics.max_swing;
    assert!(u.alpha > c.alpha && u.beta > c.beta, "constrained {c:?}, unconstrained {u:?}");
}

#[test]
fn the_default_is_offset_free_under_a_steady_force_stepping_on_mid_flight() {
    let mut mission = Mission::paper();
    mission.wind = Wind {
        mean: [0.2, -0.1, 0.0],
        onset: 6.0,
        ..Wind::default()
    };
    mission.duration = 16.0;
    let r = fly(Settings::tuned(), &mission);
    assert!(r.termination.is_completed());
    assert!(
        r.metrics.max_swing.alpha <= ALPHA_MAX * 1.1,
        "{:?}",
        r.metrics.max_swing
    );
    // Within 1 cm from 5 s after the step on.
    for (t, y) in r.trajectory.t.iter().zip(&r.trajectory.outputs) {
        if *t >= 11.0 {
            assert!(
                (y[0] - 1.0).abs() < 0.01 && (y[1] - 2.0).abs() < 0.01,
                "t = {t}: x {} y {}",
                y[0],
                y[1]
            );
        }
    }
    // Without the disturbance states the same filter keeps an offset.
    let mut without = Settings::tuned();
    without.kalman.disturbance_states = false;
    let r = fly(without, &mission);
    let y = r.trajectory.outputs.last().unwrap();
    assert!(
        (y[0] - 1.0).abs() > 0.02 || (y[1] - 2.0).abs() > 0.02,
        "final x {} y {}",
        y[0],
        y[1]
    );
}

#[test]
fn a_cable_longer_than_the_model_keeps_the_swing_within_1_1x_the_bounds_by_the_scenario() {
    // The plant's payload hangs on 0.5 m, the controller's model on 0.35 m.
    let mut mission = Mission::paper();
    mission.plant.cable_length = 0.5;
    let r = fly(Settings::tuned(), &mission);
    assert!(r.termination.is_completed(), "{:?}", r.termination);
    let m = &r.metrics;
    assert!(m.max_swing.alpha <= ALPHA_MAX * 1.1 && m.max_swing.beta <= BETA_MAX * 1.1, "{:?}", m.max_swing);
    for t in [m.settling_time.x, m.settling_time.y, m.settling_time.z] {
        assert!(t.is_some_and(|t| t <= 5.0), "{:?}", m.settling_time);
    }
    // The nominal model alone, without the scenario and without the filter's cable bank
    // (whose long model also reads this cable), lets it swing past 1.1×.
    let mut nominal = Settings::tuned();
    nominal.scenario = None;
    nominal.kalman.cable_bank = CableBank::NONE;
    let r = fly(nominal, &mission);
    let m = &r.metrics;
    assert!(m.max_swing.alpha > ALPHA_MAX * 1.1 || m.max_swing.beta > BETA_MAX * 1.1, "{:?}", m.max_swing);
}

#[test]
fn the_default_assumes_enough_lag_to_fly_50_ms_rotors_it_was_not_told_of() {
    // Rotors lagging 50 ms that the controller is not told of: the default, which assumes
    // 10 ms, completes with the swing within the grid's 1.5× the bounds (1.26× measured); the
    // same controller on instant rotors (no assumed lag) swings 13× past them, and loses the
    // vehicle without the filter's cable bank. (Both controls without the noise estimate: the
    // oscillation of a loop near its margin reads as position noise, which softens the box,
    // and the instant-rotor control then swings 2.4×.)
    let mut mission = Mission::paper();
    mission.actuator_lag = [0.05; 4];
    let r = fly(Settings::tuned(), &mission);
    assert!(r.termination.is_completed(), "{:?}", r.termination);
    let worst = swing_ratio(&r);
    assert!(worst <= 1.5, "with the assumed lag: {worst:.3}× the bounds");
    let mut instant = Settings::tuned();
    instant.actuator_lag = [0.0; 4];
    instant.kalman.estimate_noise = false;
    let r = fly(instant.clone(), &mission);
    let worst = swing_ratio(&r);
    assert!(worst > 3.0, "on instant rotors: {:?}, {worst:.3}× the bounds", r.termination);
    instant.kalman.cable_bank = CableBank::NONE;
    let r = fly(instant, &mission);
    assert!(!r.termination.is_completed(), "on instant rotors, one filter: {:?}", r.termination);
}

#[test]
fn the_filter_s_cable_bank_flies_a_cable_40_percent_shorter_with_lagging_rotors() {
    // The payload hangs on 0.2 m, the model's cable is 0.35 m, and the rotors lag 20 ms that
    // nobody told the controller of. The default's bank (models at 0.6 and 1.5 times the
    // model's cable beside its own, which the MPC follows) completes within the grid's 1.5× the
    // swing bounds (1.00× measured); the one filter loses the vehicle, as it does on 0.2 m
    // without any lag.
    let mut mission = Mission::paper();
    mission.plant.cable_length = 0.2;
    mission.actuator_lag = [0.02; 4];
    let r = fly(Settings::tuned(), &mission);
    assert!(r.termination.is_completed(), "{:?}", r.termination);
    let worst = swing_ratio(&r);
    assert!(worst <= 1.5, "with the bank: {worst:.3}× the bounds");
    let mut one = Settings::tuned();
    one.kalman.cable_bank = CableBank::NONE;
    let r = fly(one, &mission);
    assert!(!r.termination.is_completed(), "the one filter: {:?}", r.termination);
}

#[test]
fn the_mpc_follows_the_bank_to_a_cable_less_than_half_the_model_s() {
    // A 0.15 m cable (43 % of the model's 0.35 m) on instant rotors, and 0.25 m with 30 ms of
    // lag nobody told the controller of. Before the MPC followed the bank (the filter alone
    // weighing the cables), the first was lost and the second swung to 1.99× the bounds;
    // stepping with the design of the most likely model they fly at 1.00× and 1.24×.
    for (cable, lag) in [(0.15, 0.0), (0.25, 0.03)] {
        let mut mission = Mission::paper();
        mission.plant.cable_length = cable;
        mission.actuator_lag = [lag; 4];
        let r = fly(Settings::tuned(), &mission);
        assert!(r.termination.is_completed(), "{cable} m, {lag} s: {:?}", r.termination);
        let worst = swing_ratio(&r);
        assert!(worst <= 1.5, "{cable} m, {lag} s: {worst:.3}× the bounds");
        // The mission records the switch: the first step is the own design's (no evidence
        // yet), and the 0.6× cable's (model 1) computes some of the steps after.
        assert_eq!(r.samples[0].info.model, 0, "{cable} m, {lag} s");
        assert!(r.samples.iter().any(|s| s.info.model == 1), "{cable} m, {lag} s: never stepped with the shorter cable's design");
    }
}

#[test]
fn a_heavier_slower_vehicle_than_the_model_s_is_not_lost_to_the_bank_s_longer_cable() {
    // The vehicle 1.2× the model's mass with 1.5× its inertia, on the model's cable: a slower
    // vehicle reads as a longer cable to the bank. When the MPC followed the bank's longer
    // cable too, it stepped with the 0.525 m design from 0.3 s on and lost the vehicle at
    // 6.3 s; keeping its own design it flies within 1.1× the bounds.
    let mut mission = Mission::paper();
    let p = &mut mission.plant;
    p.quad_mass *= 1.2;
    (p.ix, p.iy, p.iz) = (p.ix * 1.5, p.iy * 1.5, p.iz * 1.5);
    let r = fly(Settings::tuned(), &mission);
    assert!(r.termination.is_completed(), "{:?}", r.termination);
    let worst = swing_ratio(&r);
    assert!(worst <= 1.2, "{worst:.3}× the bounds");
    assert!(r.samples.iter().all(|s| s.info.model != 2), "stepped with the longer cable's design");
}

#[test]
fn a_vehicle_whose_inertia_is_not_the_model_s_flies_once_its_torques_are_adapted() {
    // Told nothing of the vehicle, the controller learns from the measured attitude how much
    // more (or less) strongly it answers a torque, and divides its torques by that. Without
    // that, both of these were lost: the nearly dead-beat attitude loop's gain margin is about
    // 1.8, less with rotor lag (docs/robustness.md, "The vehicle's inertia, learnt"). The
    // control flies without the noise estimate too: the attitude loop's oscillation reads as
    // position noise, and the box it then softens lets the 0.8× / 2× vehicle fly unadapted.
    // The 0.8× vehicle's weight, 20 % off the model's, is learnt slowly through the climb
    // since the filter assumes a little z noise until it has hovered (`NOISE_PRIOR_Z`): it
    // flew within 1.20× the bounds before that, 1.59× since (docs/robustness.md, "Before the
    // noise is heard").
    for (mass, inertia, lag, within) in [(1.2, 0.6, 0.02, 1.4), (0.8, 2.0, 0.0, 1.7)] {
        let mut mission = Mission::paper();
        let p = &mut mission.plant;
        p.quad_mass *= mass;
        (p.ix, p.iy, p.iz) = (p.ix * inertia, p.iy * inertia, p.iz * inertia);
        mission.actuator_lag = [lag; 4];
        let mut plain = Settings::tuned();
        plain.torque_adaptation = None;
        plain.kalman.estimate_noise = false;
        let lost = fly(plain, &mission);
        // Lost, or as good as: the 0.8× / 2× vehicle's swing reaches 13.8× the bounds without
        // diverging since the filter learns the horizontal forces of the start fast.
        assert!(
            !lost.termination.is_completed() || swing_ratio(&lost) > 5.0,
            "{mass}× mass, {inertia}× inertia: flew without the adaptation ({:.2}× the bounds)",
            swing_ratio(&lost)
        );
        let r = fly(Settings::tuned(), &mission);
        assert!(r.termination.is_completed(), "{mass}× mass, {inertia}× inertia: {:?}", r.termination);
        let worst = swing_ratio(&r);
        assert!(worst <= within, "{mass}× mass, {inertia}× inertia: {worst:.3}× the bounds");
    }
}

#[test]
fn under_sensor_noise_the_position_box_still_brakes_the_approach() {
    // 5 mm / 2 mrad of noise, told to the filter. The box on a noisy position channel is held
    // a noise band further out, so that noisy predictions near the reference do not bias it,
    // and is priced in full past that band (docs/robustness.md, "Soft constraints, their
    // priority, and noise"); the band and the lowered L1 price hold only where the coordinate
    // hovers, so an approach meets the box at its full price; and the horizontal forces are
    // learnt at a seventh of the calm rate under this noise (`noise_reference` 2 mm), so the
    // approach is not pushed by noise read as wind. Measured over these 10 seeds: overshoot
    // median 41 mm (worst 99); with the horizontal forces at the calm rate 76 mm (worst 174),
    // with the band also in the approach 105 mm, with the box nearly free (no band, a
    // hundredth of the quadratic price) 155 mm.
    let noise = [0.005, 0.005, 0.005, 0.002, 0.002, 0.002, 0.002, 0.002];
    let mut s = Settings::tuned();
    s.kalman.noise_std = noise;
    let mut overshoot: Vec<f64> = (0..10u64)
        .map(|seed| {
            let mut mission = Mission::paper();
            mission.noise.output_std = noise;
            mission.seed = seed;
            let r = fly(s.clone(), &mission);
            assert!(r.termination.is_completed(), "seed {seed}: {:?}", r.termination);
            assert!(swing_ratio(&r) <= 1.1, "seed {seed}: swing {:.3}× the bounds", swing_ratio(&r));
            let o = &r.metrics.overshoot;
            o.x.max(o.y).max(o.z)
        })
        .collect();
    overshoot.sort_by(f64::total_cmp);
    let median = (overshoot[4] + overshoot[5]) / 2.0;
    assert!(median <= 0.06, "median overshoot {median:.3} m over 10 seeds: {overshoot:?}");
}

#[test]
fn a_modelled_rotor_lag_keeps_the_swing_bounds_where_an_unmodelled_one_loses_the_vehicle() {
    let mut mission = Mission::paper();
    mission.actuator_lag = [0.07; 4];
    // Told nothing of it, the default (which assumes 10 ms; its margin is 50 ms) loses the
    // vehicle.
    let unmodelled = fly(Settings::tuned(), &mission);
    assert!(
        !unmodelled.termination.is_completed(),
        "{:?}",
        unmodelled.termination
    );
    let mut modelled = Settings::tuned();
    modelled.actuator_lag = [0.07; 4];
    let r = fly(modelled, &mission);
    assert!(r.termination.is_completed(), "{:?}", r.termination);
    assert!(
        r.metrics.max_swing.alpha <= ALPHA_MAX && r.metrics.max_swing.beta <= BETA_MAX,
        "{:?}",
        r.metrics.max_swing
    );
    let s = &r.metrics.settling_time;
    for t in [s.x, s.y, s.z] {
        assert!(t.is_some_and(|t| t <= 4.0), "{s:?}");
    }
}
