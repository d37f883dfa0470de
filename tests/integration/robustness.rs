//! The robustness suite's short grid: what the default controller holds, and that the suite's checks catch what it does not.

use payload_mpc::mpc::{EstimatorKind, Preset, Settings};
use payload_mpc::service::{robustness_cases, run_suite, CaseResult, Grid};

fn quick(estimator: EstimatorKind) -> Vec<CaseResult> {
    // Through the builder, as the suite's command does: the assumed lag goes with Kalman only.
    let s = Settings::builder(Preset::Tuned).estimator(estimator).build().expect("valid settings");
    run_suite(&robustness_cases(Grid::Quick), &s, None)
}

fn check<'a>(r: &'a CaseResult, name: &str) -> &'a payload_mpc::service::CheckResult {
    r.checks
        .iter()
        .find(|c| c.name == name)
        .unwrap_or_else(|| panic!("{} has no {name} check", r.name))
}

#[test]
fn the_quick_grid_names_every_group_once_per_case() {
    let cases = robustness_cases(Grid::Quick);
    let mut names: Vec<&str> = cases.iter().map(|c| c.name.as_str()).collect();
    names.sort_unstable();
    names.dedup();
    assert_eq!(names.len(), cases.len(), "case names are unique");
    for g in [
        "paper",
        "vehicle-force",
        "payload-force",
        "wind-from-start",
        "noise",
        "mismatch",
        "initial-swing",
        "lag",
        "lag-modelled",
        "noisy-lag",
        "cable-length",
        "vehicle",
        "flexible-cable",
    ] {
        assert!(cases.iter().any(|c| c.group == g), "no {g} case");
    }
    assert!(robustness_cases(Grid::Full).len() > 3 * cases.len());
}

#[test]
fn the_default_controller_holds_forces_swing_and_lag_from_outputs_only() {
    let results = quick(EstimatorKind::Kalman);
    let report: Vec<String> = results
        .iter()
        .map(|r| {
            format!(
                "{} {}: {:?}",
                r.name,
                r.pass(),
                r.checks
                    .iter()
                    .map(|c| (c.name, c.value))
                    .collect::<Vec<_>>()
            )
        })
        .collect();
    for r in &results {
        match r.group {
            // Every check of these groups holds (thresholds in docs/robustness.md).
            "paper" | "vehicle-force" | "payload-force" | "wind-from-start" | "initial-swing" | "lag" | "noisy-lag"
            | "cable-length" | "vehicle" | "flexible-cable" => {
                assert!(r.pass(), "{}\n{}", r.name, report.join("\n"))
            }
            // Under sensor noise the swing stays within 1.1× the bounds and the rotors do not
            // chatter.
            "noise" => assert!(
                check(r, "swing").pass && check(r, "thrust_sd").pass,
                "{}\n{}",
                r.name,
                report.join("\n")
            ),
            // The short cable of the mismatch corner holds; the long one is documented open.
            "mismatch" if r.name.contains("0.25m") => {
                assert!(r.pass(), "{}\n{}", r.name, report.join("\n"))
            }
            // A modelled lag keeps the swing inside the bounds.
            "lag-modelled" => assert!(
                check(r, "swing").pass && check(r, "completes").pass,
                "{}",
                report.join("\n")
            ),
            _ => {}
        }
    }
    let paper = results.iter().find(|r| r.group == "paper").unwrap();
    assert!(check(paper, "yaw_rms").value <= 1e-4);
    assert!(check(paper, "settle").value <= 3.0);
}

#[test]
fn the_noise_group_fails_a_filter_that_reads_vertical_noise_as_force() {
    // Learnt at the calm rate whatever the noise (`noise_reference` 0), the vertical force
    // follows the 5 mm of noise on z and the thrust answers it: about 0.8 N of standard
    // deviation against 0.17 N with the default (docs/robustness.md, "Position noise and the
    // learning of forces"). The suite's thrust check must see it.
    let mut s = Settings::builder(Preset::Tuned).estimator(EstimatorKind::Kalman).build().expect("valid settings");
    s.kalman.noise_reference = [0.0; 3];
    let cases: Vec<_> = robustness_cases(Grid::Quick).into_iter().filter(|c| c.group == "noise").collect();
    assert!(!cases.is_empty());
    for r in run_suite(&cases, &s, None) {
        let thrust = check(&r, "thrust_sd");
        assert!(!thrust.pass && thrust.value > 0.5, "{}: {thrust:?}", r.name);
        assert!(check(&r, "swing").pass, "{}: the swing holds all the same", r.name);
    }
}

#[test]
fn the_suite_fails_a_controller_that_is_not_offset_free() {
    // Full-state feedback has no disturbance model: a steady force leaves an offset, which
    // the suite must report as a failure, not a pass.
    let results = quick(EstimatorKind::FullState);
    let forced = results
        .iter()
        .find(|r| r.name == "vehicle-force/0.300N@270")
        .unwrap();
    let offset = check(forced, "offset");
    assert!(!offset.pass && offset.value > 0.05, "{forced:?}");
    assert!(!forced.pass());
}

#[test]
fn the_wide_grid_loses_no_mission_and_flies_nine_in_ten_within_one_and_a_half_times_the_bounds() {
    // Everything at once over products of the conditions, the controller told none of them
    // (docs/robustness.md, "The wide grid"). Measured: no payload, cable, lag, wind, gust,
    // sensor-bias or vehicle case lost, and 408 of the 435 within 1.5× the bounds: 73 of the
    // 90 with wind from the start (70 before the start-up gains, 66 with the horizontal forces
    // slowed under noise and no start-up; 74 while the vertical force was learnt at the calm
    // rate under noise, when 86 of the 90 mismatched payloads and 38 of the 45 with 30 ms of
    // lag flew within; 62 while the box on a noisy position channel had no band and a
    // hundredth of its price), 46 of the 50 noisy vehicles (47 before the start-up gains)
    // (without the torque adaptation 8 of each 50 vehicles were lost and 36 and 34 flew
    // within; following the bank's longer cable too lost 18 and 17; the one filter loses 27 of
    // the 90 mismatched payloads and 18 of the 45 with 30 ms of lag).
    let cases = robustness_cases(Grid::Wide);
    assert_eq!(cases.len(), 435);
    let mut names: Vec<&str> = cases.iter().map(|c| c.name.as_str()).collect();
    names.sort_unstable();
    names.dedup();
    assert_eq!(names.len(), cases.len(), "case names are unique");
    let s = Settings::builder(Preset::Tuned).estimator(EstimatorKind::Kalman).build().expect("valid settings");
    let results = run_suite(&cases, &s, None);
    let of = |g: &str| results.iter().filter(|r| r.group == g).count();
    let lost = |g: &str| results.iter().filter(|r| r.group == g && r.termination != "completed").count();
    let within = |g: &str| results.iter().filter(|r| r.group == g && r.pass()).count();
    for (g, n, at_least) in [
        ("wide-mismatch", 90, 90),
        ("wide-mismatch-lag30", 45, 45),
        ("wide-wind", 90, 72),
        ("wide-vehicle", 50, 47),
        ("wide-vehicle-noise", 50, 46),
        ("wide-gusts", 80, 78),
        ("wide-bias", 30, 29),
    ] {
        assert_eq!(of(g), n, "{g}");
        assert_eq!(lost(g), 0, "{g}");
        assert!(within(g) >= at_least, "{g}: {} of {n} within 1.5× the bounds", within(g));
    }
}

#[test]
fn a_wind_blowing_from_the_start_is_learnt_in_the_first_samples() {
    // 0.2 N from t = 0 on 0.2–0.25 m cables under 5 mm / 2 mrad of noise, told. The filter
    // starts unsure of the horizontal forces (`initial_disturbance` [3, 3, 0]) and learns
    // the wind within the first samples, however slowly the steady state learns it under this
    // noise: within 1.3× the bounds (1.08–1.18×). From the steady-state gain they swing
    // 1.57–1.70× (docs/robustness.md, "The forces of the start").
    let names = [
        "wide-wind/0.015kg-0.25m-lag0ms-seed0-0.2N@0",
        "wide-wind/0.015kg-0.20m-lag0ms-seed0-0.2N@0",
        "wide-wind/0.030kg-0.20m-lag0ms-seed0-0.2N@0",
    ];
    let cases: Vec<_> = robustness_cases(Grid::Wide).into_iter().filter(|c| names.contains(&c.name.as_str())).collect();
    assert_eq!(cases.len(), names.len());
    let fly = |initial: [f64; 3]| {
        let mut s = Settings::builder(Preset::Tuned).estimator(EstimatorKind::Kalman).build().expect("valid settings");
        s.kalman.initial_disturbance = initial;
        run_suite(&cases, &s, None)
    };
    for r in fly(payload_mpc::mpc::DEFAULT_INITIAL_DISTURBANCE) {
        assert!(check(&r, "swing").value <= 1.3, "{}: {:?}", r.name, r.checks);
    }
    for r in fly([0.0; 3]) {
        assert!(check(&r, "swing").value > 1.5, "{} from the steady-state gain: {:?}", r.name, r.checks);
    }
}

#[test]
fn untold_noise_does_not_shake_a_short_lagging_pendulum_before_the_vehicle_has_hovered() {
    // 0.2 and 0.25 m cables (the model's is 0.35 m) on rotors lagging 30 ms, under 5 mm / 2 mrad
    // of noise the controller is not told of. Learnt at the calm rate through the climb, the
    // vertical force follows the noise, and the thrust's jitter pumps the short pendulum past
    // 1.8× its bounds; the filter assumes 2 mm of z noise until it has heard the z channel
    // hover (`NOISE_PRIOR_Z`), and these fly within 1.2× (docs/robustness.md, "Before the
    // noise is heard"). Without the noise estimate, which the assumption belongs to, they do not.
    use payload_mpc::service::run_suite_told;
    let names = ["wide-mismatch-lag30/0.030kg-0.20m-lag30ms-seed0", "wide-mismatch-lag30/0.015kg-0.25m-lag30ms-seed1"];
    let cases: Vec<_> = robustness_cases(Grid::Wide).into_iter().filter(|c| names.contains(&c.name.as_str())).collect();
    assert_eq!(cases.len(), names.len());
    let fly = |estimate: bool| {
        let mut s = Settings::builder(Preset::Tuned).estimator(EstimatorKind::Kalman).build().expect("valid settings");
        s.kalman.estimate_noise = estimate;
        run_suite_told(&cases, &s, false, None)
    };
    for r in fly(true) {
        assert!(check(&r, "swing").value <= 1.2, "{}: {:?}", r.name, r.checks);
    }
    for r in fly(false) {
        assert!(check(&r, "swing").value > 1.5, "{} without the estimate: {:?}", r.name, r.checks);
    }
}

#[test]
fn noise_the_controller_is_not_told_of_is_learnt_and_the_box_held_for_it() {
    // The paper mission under 5 mm / 2 mrad of sensor noise, the controller told none (a
    // session's default). Learnt from the residuals while hovering, the noise moves the box and
    // picks the filter's z gain as stated noise would: the per-axis position RMS after 5 s falls
    // from about 2.4 cm to 0.7 cm (median of 6 seeds; 0.64 cm told) and the thrust deviation
    // from 1.77 N to 0.18 N (0.17 N told; docs/robustness.md, "Noise the controller is not told
    // of"). In calm air it reads nothing: once the vehicle has hovered the flight is that of
    // the controller without the estimate, which it left only in the climb, where the z gain
    // assumed a little noise (`NOISE_PRIOR_Z`; a z overshoot of 13 mm instead of 3). The named
    // grid's noise cases, flown told nothing, pass every check.
    use payload_mpc::service::{run_mission, MissionSpec, SUITE_NOISE};
    let fly = |estimate: bool, noisy: bool, seed: u64| {
        let mut spec = MissionSpec::paper();
        if noisy {
            spec.mission.noise.output_std = SUITE_NOISE;
        }
        spec.mission.seed = seed;
        spec.controller.kalman.estimate_noise = estimate;
        assert_eq!(spec.controller.kalman.noise_std, [0.0; 8], "told nothing");
        run_mission(&spec).expect("flies")
    };
    let measure = |r: &payload_mpc::sim::MissionResult| {
        let tr = &r.trajectory;
        let after: Vec<usize> = (0..tr.t.len()).filter(|&i| tr.t[i] >= 5.0).collect();
        let rms = |c: usize, goal: f64| {
            (after.iter().map(|&i| (tr.outputs[i][c] - goal).powi(2)).sum::<f64>() / after.len() as f64).sqrt()
        };
        let worst = [1.0, 2.0, 3.0].iter().enumerate().map(|(c, g)| rms(c, *g)).fold(0.0, f64::max);
        let mean = after.iter().map(|&i| tr.inputs[i][0]).sum::<f64>() / after.len() as f64;
        let thrust = (after.iter().map(|&i| (tr.inputs[i][0] - mean).powi(2)).sum::<f64>() / after.len() as f64).sqrt();
        (worst, thrust)
    };
    for seed in 0..3 {
        let (learnt, learnt_thrust) = measure(&fly(true, true, seed));
        let (plain, plain_thrust) = measure(&fly(false, true, seed));
        assert!(learnt < 0.015 && learnt < 0.6 * plain, "seed {seed}: position RMS {learnt} m learnt, {plain} m not");
        assert!(learnt_thrust < 0.3 * plain_thrust, "seed {seed}: thrust sd {learnt_thrust} N learnt, {plain_thrust} N not");
    }
    let (calm, plain) = (fly(true, false, 0), fly(false, false, 0));
    assert!(calm.metrics.overshoot.z <= 0.015, "calm z overshoot {} m", calm.metrics.overshoot.z);
    let (a, b) = (&calm.trajectory, &plain.trajectory);
    let apart = (0..a.t.len())
        .filter(|&i| a.t[i] >= 8.0)
        .map(|i| (a.outputs[i] - b.outputs[i]).amax())
        .fold(0.0, f64::max);
    assert!(apart < 1e-3, "calm air after 8 s: {apart} apart from the flight without the estimate");
    let s = Settings::builder(Preset::Tuned).estimator(EstimatorKind::Kalman).build().expect("valid settings");
    let noisy: Vec<_> = robustness_cases(Grid::Quick).into_iter().filter(|c| c.group == "noise").collect();
    for r in payload_mpc::service::run_suite_told(&noisy, &s, false, None) {
        assert!(r.pass(), "{} told nothing: {:?}", r.name, r.checks);
    }
}
