//! Closed-loop tests of the simulator: ZOH + RK4 wiring, disturbances, determinism, early ends, sweeps.

use std::sync::Mutex;

use crate::model::{Input, Output, Params, State, NY, OUTPUT_STATE_INDEX};

use super::*;

/// Holds one input forever.
struct Constant {
    ts: f64,
    u: Input,
    /// Every observation, for the noise tests.
    seen: Vec<(Output, State)>,
}

impl Constant {
    fn new(ts: f64, u: Input) -> Self {
        Self { ts, u, seen: Vec::new() }
    }
}

impl Policy for Constant {
    fn sample_time(&self) -> f64 {
        self.ts
    }
    fn act(&mut self, obs: &Observation<'_>) -> Result<Action, String> {
        self.seen.push((obs.outputs, obs.state));
        Ok(Action { u: self.u, info: StepInfo { status: "constant", solve_time_us: 0.0, iterations: 0, failed: false, model: 0, torque_gain: [1.0; 3], learnt_noise: [0.0; 3] } })
    }
}

/// Thrust alternating between `hover·(1 ± a)` sample by sample, to check the hold.
struct Alternating {
    ts: f64,
    hover: f64,
    a: f64,
}

impl Policy for Alternating {
    fn sample_time(&self) -> f64 {
        self.ts
    }
    fn act(&mut self, obs: &Observation<'_>) -> Result<Action, String> {
        let s = if obs.k.is_multiple_of(2) { self.a } else { -self.a };
        Ok(Action {
            u: Input::new(self.hover * (1.0 + s), 0.0, 0.0, 0.0),
            info: StepInfo { status: "alt", solve_time_us: 1.0, iterations: 1, failed: false, model: 0, torque_gain: [1.0; 3], learnt_noise: [0.0; 3] },
        })
    }
}

/// Altitude PD on the measurements, so noise feeds back into the trajectory.
struct AltitudePd {
    ts: f64,
    hover: f64,
}

impl Policy for AltitudePd {
    fn sample_time(&self) -> f64 {
        self.ts
    }
    fn act(&mut self, obs: &Observation<'_>) -> Result<Action, String> {
        let r = obs.reference.at(obs.t)[2];
        let u1 = (self.hover + 2.0 * (r - obs.outputs[2]) - 1.5 * obs.state[5]).clamp(0.0, 2.0 * self.hover);
        Ok(Action {
            u: Input::new(u1, 0.0, 0.0, 0.0),
            info: StepInfo { status: if obs.k.is_multiple_of(3) { "a" } else { "b" }, solve_time_us: obs.k as f64, iterations: 2, failed: obs.k.is_multiple_of(5), model: obs.k % 2, torque_gain: [1.0, 1.0, 1.0 + obs.k as f64], learnt_noise: [0.0, 1e-3 * obs.k as f64, 0.0] },
        })
    }
}

/// Fails at sample `at`, with an error or a NaN input.
struct FailsAt {
    at: usize,
    nan: bool,
}

impl Policy for FailsAt {
    fn sample_time(&self) -> f64 {
        0.1
    }
    fn act(&mut self, obs: &Observation<'_>) -> Result<Action, String> {
        if obs.k == self.at {
            if !self.nan {
                return Err("boom".into());
            }
            let u = Input::new(f64::NAN, 0.0, 0.0, 0.0);
            return Ok(Action { u, info: StepInfo { status: "nan", solve_time_us: 0.0, iterations: 0, failed: false, model: 0, torque_gain: [1.0; 3], learnt_noise: [0.0; 3] } });
        }
        Ok(Action { u: Params::default().hover_input(), info: StepInfo { status: "ok", solve_time_us: 0.0, iterations: 0, failed: false, model: 0, torque_gain: [1.0; 3], learnt_noise: [0.0; 3] } })
    }
}

fn hover_mission() -> Mission {
    let mut m = Mission::paper();
    m.reference = Reference::Setpoint(Output::zeros());
    m
}

#[test]
fn hovering_with_hover_thrust_stays_put_and_scores_zero() {
    let m = hover_mission();
    let mut pol = Constant::new(0.1, m.plant.hover_input());
    let r = run(&m, &mut pol).unwrap();
    assert_eq!(r.termination, Termination::Completed);
    assert!(r.final_state.norm() < 1e-12, "{}", r.final_state);
    assert_eq!(r.end_time, 10.0);
    assert_eq!(r.trajectory.len(), 1001, "every 10 ms plus t = 0");
    assert_eq!(*r.trajectory.t.last().unwrap(), 10.0);
    assert_eq!(r.samples.len(), 100);
    assert!((r.samples[37].t - 3.7).abs() < 1e-12);
    let mt = &r.metrics;
    assert!(mt.cost.abs() < 1e-20, "Δu_0 is measured from the plant's hover input: {}", mt.cost);
    assert!(mt.max_swing.alpha < 1e-12 && mt.max_swing.beta < 1e-12);
    let s = mt.settling_time;
    assert_eq!([s.x, s.y, s.z, s.alpha, s.beta], [Some(0.0); 5], "never left the band");
    assert!(mt.overshoot.x < 1e-12 && mt.overshoot.y < 1e-12 && mt.overshoot.z < 1e-12);
    assert_eq!(mt.constraint_violation.max, 0.0, "on the lower bounds, not past them");
    assert_eq!(mt.constraint_violation.integral, 0.0);
    assert_eq!(mt.peaks, Peaks { thrust_max: m.plant.hover_thrust(), thrust_min: m.plant.hover_thrust(), torque_max: [0.0; 3] });
    assert_eq!(mt.solver.samples, 100);
    assert_eq!(mt.solver.status_counts.get("constant"), Some(&100));
    assert_eq!(mt.solver.failures, 0);
}

#[test]
fn free_fall_follows_half_g_t_squared() {
    let mut m = hover_mission();
    m.duration = 1.0;
    let mut pol = Constant::new(0.1, Input::zeros());
    let r = run(&m, &mut pol).unwrap();
    assert!(r.termination.is_completed());
    let g = m.plant.gravity;
    for (t, x) in r.trajectory.t.iter().zip(&r.trajectory.states) {
        let z = -0.5 * g * t * t;
        assert!((x[4] - z).abs() < 1e-9, "t = {t}: z = {} vs {z}", x[4]);
        assert!((x[5] + g * t).abs() < 1e-9);
        let others: f64 = (0..16).filter(|i| *i != 4 && *i != 5).map(|i| x[i].abs()).sum();
        assert!(others < 1e-12, "falling level, the payload does not swing");
    }
    assert!((r.final_state[4] + 0.5 * g).abs() < 1e-9);
}

#[test]
fn inputs_are_held_for_one_sample_period() {
    let mut m = hover_mission();
    m.duration = 1.0;
    m.record_every = 1;
    let (ts, a) = (0.05, 0.5);
    let mut pol = Alternating { ts, hover: m.plant.hover_thrust(), a };
    let r = run(&m, &mut pol).unwrap();
    let g = m.plant.gravity;
    // Exact ZOH answer: constant acceleration ±a·g over each period [k·Ts, (k+1)·Ts).
    let exact = |t: f64| {
        let (mut z, mut v, mut t0) = (0.0, 0.0, 0.0);
        let mut k = 0;
        loop {
            let acc = if k % 2 == 0 { a * g } else { -a * g };
            let h = (t - t0).min(ts);
            if t - t0 <= ts + 1e-12 {
                return (z + v * h + 0.5 * acc * h * h, v + acc * h);
            }
            z += v * ts + 0.5 * acc * ts * ts;
            v += acc * ts;
            t0 += ts;
            k += 1;
        }
    };
    assert_eq!(r.trajectory.len(), 1001);
    for (i, t) in r.trajectory.t.iter().enumerate() {
        let (z, v) = exact(*t);
        assert!((r.trajectory.states[i][4] - z).abs() < 1e-9, "t = {t}");
        assert!((r.trajectory.states[i][5] - v).abs() < 1e-9, "t = {t}");
    }
    // The recorded input is the one held from that instant on.
    assert_eq!(r.trajectory.inputs[0][0], m.plant.hover_thrust() * 1.5);
    assert_eq!(r.trajectory.inputs[49][0], m.plant.hover_thrust() * 1.5);
    assert_eq!(r.trajectory.inputs[50][0], m.plant.hover_thrust() * 0.5);
    assert_eq!(r.samples.len(), 20);
}

#[test]
fn recorded_references_follow_waypoints() {
    let mut m = hover_mission();
    m.duration = 1.0;
    let mut r1 = Output::zeros();
    r1[0] = 0.5;
    m.reference = Reference::Waypoints(vec![(0.0, Output::zeros()), (0.42, r1)]);
    let r = run(&m, &mut Constant::new(0.1, m.plant.hover_input())).unwrap();
    for (t, rr) in r.trajectory.t.iter().zip(&r.trajectory.references) {
        assert_eq!(rr[0], if *t >= 0.42 { 0.5 } else { 0.0 }, "t = {t}");
    }
    // Cost at samples: x is 0 but the reference is 0.5 from the 5th sample on.
    assert!((r.metrics.cost - 5.0 * 0.25).abs() < 1e-12, "{}", r.metrics.cost);
}

fn noisy_mission(seed: u64) -> Mission {
    let mut m = Mission::paper();
    m.duration = 2.0;
    m.seed = seed;
    m.noise = Noise {
        output_std: [0.01; NY],
        velocity_std: [0.05; NY],
        ..Noise::default()
    };
    m.wind = Wind {
        mean: [0.02, 0.0, 0.0],
        gust_std: [0.05, 0.05, 0.02],
        gust_time_constant: 0.3,
        ..Wind::default()
    };
    m
}

#[test]
fn same_seed_same_result_different_seed_different_noise() {
    let hover = Params::default().hover_thrust();
    let a = run(&noisy_mission(7), &mut AltitudePd { ts: 0.02, hover }).unwrap();
    let b = run(&noisy_mission(7), &mut AltitudePd { ts: 0.02, hover }).unwrap();
    assert_eq!(a, b);
    assert!(a.samples.iter().all(|s| s.info.model == s.k % 2), "each sample records the model its policy reported");
    assert!(a.samples.iter().all(|s| s.info.torque_gain == [1.0, 1.0, 1.0 + s.k as f64]), "and the torque ratio it reported");
    assert!(a.samples.iter().all(|s| s.info.learnt_noise == [0.0, 1e-3 * s.k as f64, 0.0]), "and the noise it learnt");
    let c = run(&noisy_mission(8), &mut AltitudePd { ts: 0.02, hover }).unwrap();
    assert_ne!(a.samples[0].measured, c.samples[0].measured);
    assert_ne!(a.final_state, c.final_state);
    assert!(a.termination.is_completed() && c.termination.is_completed());
}

#[test]
fn measurement_noise_has_the_configured_std_and_agrees_between_views() {
    let mut m = hover_mission();
    m.seed = 11;
    let std = [0.01, 0.02, 0.03, 0.001, 0.002, 0.003, 0.005, 0.0];
    let vstd = [0.1, 0.0, 0.2, 0.01, 0.02, 0.03, 0.04, 0.05];
    m.noise = Noise {
        output_std: std,
        velocity_std: vstd,
        ..Noise::default()
    };
    let mut pol = Constant::new(m.dt, m.plant.hover_input());
    let r = run(&m, &mut pol).unwrap();
    assert!(r.final_state.norm() < 1e-12, "noise is not fed to the plant");
    let n = pol.seen.len();
    assert_eq!(n, 10_000);
    let sample_std = |f: &dyn Fn(&(Output, State)) -> f64| {
        let v: Vec<f64> = pol.seen.iter().map(f).collect();
        let mean = v.iter().sum::<f64>() / n as f64;
        (v.iter().map(|a| (a - mean).powi(2)).sum::<f64>() / (n - 1) as f64).sqrt()
    };
    for i in 0..NY {
        let j = OUTPUT_STATE_INDEX[i];
        let s = sample_std(&|o| o.0[i]);
        let sv = sample_std(&|o| o.1[j + 1]);
        for (got, want) in [(s, std[i]), (sv, vstd[i])] {
            if want == 0.0 {
                assert_eq!(got, 0.0, "channel {i}");
            } else {
                assert!((got / want - 1.0).abs() < 0.1, "channel {i}: {got} vs {want}");
            }
        }
        assert!(pol.seen.iter().all(|(y, x)| y[i] == x[j]), "same draw on output and state entry {i}");
    }
    // Independent channels: x and y noise uncorrelated.
    let cov = pol.seen.iter().map(|o| o.0[0] * o.0[1]).sum::<f64>() / n as f64;
    assert!((cov / (std[0] * std[1])).abs() < 0.05, "correlation {}", cov / (std[0] * std[1]));
}

#[test]
fn constant_wind_pushes_the_centre_of_mass_at_f_over_total_mass() {
    let mut m = hover_mission();
    m.duration = 1.0;
    m.record_every = 1;
    let f = [0.1, -0.05, 0.0];
    m.wind = Wind::constant(f);
    let r = run(&m, &mut Constant::new(0.1, m.plant.hover_input())).unwrap();
    assert!(r.termination.is_completed());
    let p = m.plant;
    let (mq, mp, l) = (p.quad_mass, p.payload_mass, p.cable_length);
    for (t, x) in r.trajectory.t.iter().zip(&r.trajectory.states) {
        let com_x = (mq * x[0] + mp * (x[0] + l * x[12].sin() * x[14].cos())) / p.total_mass();
        let com_y = (mq * x[2] + mp * (x[2] + l * x[14].sin())) / p.total_mass();
        let want_x = 0.5 * f[0] / p.total_mass() * t * t;
        let want_y = 0.5 * f[1] / p.total_mass() * t * t;
        assert!((com_x - want_x).abs() < 1e-9 + 1e-7 * want_x.abs(), "t = {t}: {com_x} vs {want_x}");
        assert!((com_y - want_y).abs() < 1e-9 + 1e-7 * want_y.abs(), "t = {t}: {com_y} vs {want_y}");
    }
    // The quad alone starts at F / (M + m·Ip/(m l² + Ip)) ≈ F/M: the payload hangs from a pivot.
    let m_eff = p.total_mass() - mp * mp * l * l / (mp * l * l + p.ip);
    let t = r.trajectory.t[10];
    let x = r.trajectory.states[10][0];
    let want = 0.5 * f[0] / m_eff * t * t;
    assert!((x / want - 1.0).abs() < 0.01, "{x} vs {want}");
    assert!(r.metrics.max_swing.alpha > 0.0 && r.metrics.max_swing.beta > 0.0);
}

/// Hover until sample `at`, then a thrust so large the accelerations overflow.
struct Overflows {
    at: usize,
}

impl Policy for Overflows {
    fn sample_time(&self) -> f64 {
        0.1
    }
    fn act(&mut self, obs: &Observation<'_>) -> Result<Action, String> {
        let mut u = Params::default().hover_input();
        if obs.k >= self.at {
            u[0] = 1e308; // finite, so the policy is not at fault; u1/(M+m) is not
        }
        Ok(Action { u, info: StepInfo { status: "ok", solve_time_us: 0.0, iterations: 0, failed: false, model: 0, torque_gain: [1.0; 3], learnt_noise: [0.0; 3] } })
    }
}

#[test]
fn a_plant_failure_mid_mission_ends_it_with_a_partial_result() {
    let m = hover_mission();
    let r = run(&m, &mut Overflows { at: 3 }).unwrap();
    let Termination::PlantError(msg) = &r.termination else { panic!("{:?}", r.termination) };
    assert!(msg.contains("at t = 0.3"), "{msg}");
    assert!((r.end_time - 0.3).abs() < 1e-12, "{}", r.end_time);
    assert_eq!(*r.trajectory.t.last().unwrap(), r.end_time);
    assert_eq!(r.trajectory.len(), 31, "0, 10 ms, …, 300 ms, not duplicated");
    assert_eq!(*r.trajectory.states.last().unwrap(), r.final_state);
    assert!(r.final_state.norm() < 1e-12, "the last valid state, before the failing step");
    assert_eq!(r.samples.len(), 4, "the sample that asked for it is recorded");
    assert_eq!(r.metrics.settling_time, Settling::default(), "a failed mission has not settled");
    assert_eq!(r.metrics.peaks.thrust_max, 1e308);
}

#[test]
fn a_singular_initial_attitude_fails_at_the_first_step() {
    let mut m = hover_mission();
    m.initial_state[8] = std::f64::consts::FRAC_PI_2;
    let r = run(&m, &mut Constant::new(0.1, m.plant.hover_input())).unwrap();
    let Termination::PlantError(msg) = &r.termination else { panic!("{:?}", r.termination) };
    assert!(msg.contains("at t = 0 s"), "{msg}");
    assert_eq!(r.end_time, 0.0);
    assert_eq!(r.trajectory.len(), 1);
    assert_eq!(r.samples.len(), 1);
}

#[test]
fn a_policy_error_or_nan_input_ends_the_mission() {
    let m = hover_mission();
    let r = run(&m, &mut FailsAt { at: 3, nan: false }).unwrap();
    assert_eq!(r.termination, Termination::PolicyError("boom".into()));
    assert_eq!(r.samples.len(), 3);
    assert!((r.end_time - 0.3).abs() < 1e-12);
    assert_eq!(*r.trajectory.t.last().unwrap(), r.end_time);
    assert_eq!(r.trajectory.len(), 31);
    let r = run(&m, &mut FailsAt { at: 0, nan: true }).unwrap();
    let Termination::PolicyError(msg) = &r.termination else { panic!("{:?}", r.termination) };
    assert!(msg.contains("non-finite") && msg.contains("u[0]"), "{msg}");
    assert!(r.samples.is_empty());
    assert_eq!(r.trajectory.len(), 1);
    assert_eq!(r.trajectory.inputs[0], m.plant.hover_input());
}

#[test]
fn an_invalid_mission_is_an_error_before_anything_runs() {
    let mut pol = Constant::new(0.1005, Input::zeros());
    let e = run(&Mission::paper(), &mut pol).unwrap_err();
    assert!(matches!(&e, SimError::InvalidField { field, .. } if field == "policy.sample_time"), "{e}");
    assert!(pol.seen.is_empty());
}

#[test]
fn sweep_equals_sequential_runs_and_reports_progress() {
    let hover = Params::default().hover_thrust();
    let make = |i: usize| -> Result<(Mission, Box<dyn Policy + Send>), SimError> {
        if i == 2 {
            return Err(SimError::Setup("no controller for 2".into()));
        }
        let mut m = noisy_mission(i as u64);
        m.duration = 1.0;
        let mut r = Output::zeros();
        r[2] = 0.1 * i as f64;
        m.reference = Reference::Setpoint(r);
        Ok((m, Box::new(AltitudePd { ts: 0.05, hover })))
    };
    let reported = Mutex::new(Vec::new());
    let progress = |done: usize, total: usize| {
        // A Mutex because workers report concurrently; the test only collects.
        reported.lock().unwrap().push((done, total));
    };
    let n = 7;
    let results = sweep(n, make, Some(&progress));
    assert_eq!(results.len(), n);
    for (i, res) in results.iter().enumerate() {
        match make(i) {
            Err(e) => assert_eq!(res.as_ref().unwrap_err(), &e),
            Ok((m, mut p)) => assert_eq!(res.as_ref().unwrap(), &run(&m, p.as_mut()).unwrap(), "mission {i}"),
        }
    }
    let mut seen = reported.into_inner().unwrap();
    seen.sort();
    assert_eq!(seen, (1..=n).map(|d| (d, n)).collect::<Vec<_>>());
    assert!(sweep(0, make, None).is_empty());
}

#[test]
fn a_panicking_mission_does_not_take_the_sweep_down() {
    struct Panics;
    impl Policy for Panics {
        fn sample_time(&self) -> f64 {
            0.1
        }
        fn act(&mut self, _: &Observation<'_>) -> Result<Action, String> {
            panic!("policy bug")
        }
    }
    let results = sweep(
        3,
        |i| {
            let m = hover_mission();
            let p: Box<dyn Policy + Send> =
                if i == 1 { Box::new(Panics) } else { Box::new(Constant::new(0.1, m.plant.hover_input())) };
            Ok((m, p))
        },
        None,
    );
    assert!(results[0].is_ok() && results[2].is_ok());
    assert_eq!(results[1], Err(SimError::Panicked { index: 1, message: "policy bug".into() }));
}

#[test]
fn a_payload_force_does_the_work_it_should_on_the_system_energy() {
    // With the rotors off, the mechanical energy changes only by the external force's power at
    // the point it acts: dE/dt = F · ξ̇p with ξ̇p = ξ̇ + l (rα α̇ + rβ β̇).
    let p = Params::default();
    let mut x = State::zeros();
    x[1] = 0.3;
    x[5] = -0.2;
    x[12] = 0.4;
    x[13] = 0.7;
    x[14] = -0.3;
    x[15] = 0.5;
    let forces = Forces {
        vehicle: nalgebra::Vector3::zeros(),
        payload: nalgebra::Vector3::new(0.02, -0.05, 0.01),
    };
    let dx = derivative_with_forces(&p, &x, &Input::zeros(), &forces).unwrap();
    let h = 1e-6;
    let de = (crate::model::energy(&p, &(x + dx * h)) - crate::model::energy(&p, &(x - dx * h)))
        / (2.0 * h);
    let (sa, ca) = x[12].sin_cos();
    let (sb, cb) = x[14].sin_cos();
    let r_a = nalgebra::Vector3::new(ca * cb, 0.0, sa * cb);
    let r_b = nalgebra::Vector3::new(-sa * sb, cb, ca * sb);
    let v_p =
        nalgebra::Vector3::new(x[1], x[3], x[5]) + (r_a * x[13] + r_b * x[15]) * p.cable_length;
    let power = forces.payload.dot(&v_p);
    assert!(
        (de - power).abs() < 1e-6 * power.abs().max(1e-3),
        "dE/dt = {de}, F·v = {power}"
    );
    // No force: the plain model, bit for bit.
    let none = Forces::default();
    assert_eq!(
        derivative_with_forces(&p, &x, &Input::zeros(), &none).unwrap(),
        crate::model::derivative(&p, &x, &Input::zeros()).unwrap()
    );
}

#[test]
fn cable_tension_is_the_payload_weight_at_hover_and_zero_in_free_fall() {
    let p = Params::default();
    let x = State::zeros();
    let hover = derivative_with_forces(&p, &x, &p.hover_input(), &Forces::default()).unwrap();
    let t = cable_tension(&p, &x, &hover, &nalgebra::Vector3::zeros());
    assert!(
        (t - p.payload_mass * p.gravity).abs() < 1e-12,
        "hover tension {t}"
    );
    let fall = derivative_with_forces(&p, &x, &Input::zeros(), &Forces::default()).unwrap();
    let t = cable_tension(&p, &x, &fall, &nalgebra::Vector3::zeros());
    assert!(t.abs() < 1e-12, "free-fall tension {t}");
}

/// Hover thrust, then rotors off from `.0` s.
struct OffAfter(f64);

impl Policy for OffAfter {
    fn sample_time(&self) -> f64 {
        0.1
    }
    fn act(&mut self, obs: &Observation<'_>) -> Result<Action, String> {
        let u1 = if obs.t < self.0 - 1e-9 {
            Params::default().hover_thrust()
        } else {
            0.0
        };
        Ok(Action {
            u: Input::new(u1, 0.0, 0.0, 0.0),
            info: StepInfo {
                status: "x",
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

#[test]
fn an_elastic_cable_goes_slack_when_the_rotors_stop() {
    // Elastic links, no cable mass: hovering, the one link holds the payload's weight at
    // its static stretch (m g / k); rotors off at 0.5 s, vehicle and payload fall together and
    // the stretched link springs back, so it is slack from within a quarter of its period on,
    // apart from brief rebounds.
    let mut m = hover_mission();
    m.duration = 1.0;
    m.divergence_margin = 1e3;
    m.cable = Cable::Elastic { links: 1, mass: 0.0, stiffness: 200.0, damping: 0.0 };
    let r = run(&m, &mut OffAfter(2.0)).unwrap();
    assert_eq!(r.cable.slack_time, 0.0, "hovering keeps the cable taut");
    let weight = m.plant.payload_mass * m.plant.gravity;
    assert!((r.cable.min_tension - weight).abs() < 1e-6 * weight, "{} vs m g = {weight}", r.cable.min_tension);
    let r = run(&m, &mut OffAfter(0.5)).unwrap();
    let (t0, _) = r.cable.slack_intervals[0];
    // A quarter period of the payload on its spring, from the released stretch.
    let quarter = std::f64::consts::FRAC_PI_2 * (m.plant.payload_mass * m.plant.quad_mass
        / (m.plant.payload_mass + m.plant.quad_mass) / 200.0).sqrt();
    assert!(t0 > 0.5 && t0 < 0.5 + quarter + 2e-3, "slack from {t0} s (quarter period {quarter:.4} s)");
    assert!(r.cable.slack_time > 0.4, "{:?}", r.cable);
    assert_eq!(r.cable.min_tension, 0.0);
}

#[test]
fn a_slack_cable_is_reported_with_its_interval() {
    // Hover 0.5 s, then rotors off: the cable goes slack from then on.
    let mut m = hover_mission();
    m.duration = 1.0;
    m.divergence_margin = 1e3;
    let mut pol = Alternating {
        ts: 0.5,
        hover: m.plant.hover_thrust(),
        a: 0.0,
    };
    let r = run(&m, &mut pol).unwrap();
    assert_eq!(r.cable.slack_time, 0.0, "hovering keeps the cable taut");
    assert!((r.cable.min_tension - m.plant.payload_mass * m.plant.gravity).abs() < 1e-9);
    let r = run(&m, &mut OffAfter(0.5)).unwrap();
    assert_eq!(r.cable.slack_intervals.len(), 1, "{:?}", r.cable);
    let (t0, t1) = r.cable.slack_intervals[0];
    assert!(
        (t0 - 0.5).abs() < 2e-3 && (t1 - 1.0).abs() < 1e-9,
        "{t0} .. {t1}"
    );
    assert!((r.cable.slack_time - 0.5).abs() < 2e-3);
}

#[test]
fn an_actuator_lag_delays_the_thrust_as_a_first_order_filter() {
    // Vertical only, so z̈ = (a(t) − (M+m) g)/(M+m) with a(t) = u + (hover − u) e^{−t/τ}:
    // z(t) = Δ/(M+m) · (t²/2 − τ t + τ² (1 − e^{−t/τ})).
    let mut m = hover_mission();
    m.duration = 0.3;
    let tau = 0.05;
    m.actuator_lag = [tau, 0.0, 0.0, 0.0];
    let delta = 0.5;
    let mut pol = Constant::new(
        0.1,
        m.plant.hover_input() + Input::new(delta, 0.0, 0.0, 0.0),
    );
    let r = run(&m, &mut pol).unwrap();
    let mass = m.plant.total_mass();
    for (t, x) in r.trajectory.t.iter().zip(&r.trajectory.states) {
        let want = delta / mass * (t * t / 2.0 - tau * t + tau * tau * (1.0 - (-t / tau).exp()));
        assert!(
            (x[4] - want).abs() < 2e-6,
            "t = {t}: z = {} vs {want}",
            x[4]
        );
    }
    // Without the lag the thrust acts at once and climbs farther.
    m.actuator_lag = [0.0; 4];
    let instant = run(&m, &mut pol).unwrap();
    assert!(instant.final_state[4] > r.final_state[4] + 1e-3);
}

#[test]
fn leaving_the_box_or_swinging_past_pi_over_two_is_diverged() {
    let mut m = hover_mission();
    m.divergence_margin = 0.5;
    let r = run(&m, &mut Constant::new(0.1, Input::zeros())).unwrap();
    let Termination::Diverged(msg) = &r.termination else {
        panic!("{:?}", r.termination)
    };
    assert!(
        msg.contains("position z") && msg.contains("left the box"),
        "{msg}"
    );
    // z = −g t²/2 reaches −0.5 m at t ≈ 0.319 s.
    assert!(
        (r.end_time - (1.0 / m.plant.gravity).sqrt()).abs() < 2e-3,
        "{}",
        r.end_time
    );
    assert_eq!(
        r.metrics.settling_time,
        Settling::default(),
        "a diverged mission has not settled"
    );

    let mut m = hover_mission();
    m.initial_state[12] = 1.5;
    m.initial_state[13] = 3.0;
    let r = run(&m, &mut Constant::new(0.1, m.plant.hover_input())).unwrap();
    let Termination::Diverged(msg) = &r.termination else {
        panic!("{:?}", r.termination)
    };
    assert!(msg.contains("swing alpha") && msg.contains("π/2"), "{msg}");
}

#[test]
fn a_scheduled_force_is_off_before_onset_and_ramps_to_full() {
    let w = Wind {
        mean: [0.3, 0.0, 0.0],
        onset: 2.0,
        ramp: 1.0,
        ..Wind::default()
    };
    assert_eq!(w.envelope(1.999), 0.0);
    assert!((w.envelope(2.5) - 0.5).abs() < 1e-12);
    assert_eq!(w.envelope(3.0), 1.0);
    assert_eq!(w.envelope(10.0), 1.0);
    let step = Wind { onset: 1.0, ..w };
    let step = Wind { ramp: 0.0, ..step };
    assert_eq!(step.envelope(0.99), 0.0);
    assert_eq!(step.envelope(1.0), 1.0);
    // Before the onset the mission is the calm one, bit for bit.
    let mut m = hover_mission();
    m.duration = 1.0;
    let calm = run(&m, &mut Constant::new(0.1, m.plant.hover_input())).unwrap();
    m.wind = Wind {
        payload_mean: [0.0, 0.05, 0.0],
        onset: 1.5,
        ..Wind::default()
    };
    let late = run(&m, &mut Constant::new(0.1, m.plant.hover_input())).unwrap();
    assert_eq!(calm.trajectory, late.trajectory);
    m.wind.onset = 0.5;
    let early = run(&m, &mut Constant::new(0.1, m.plant.hover_input())).unwrap();
    assert!(
        early.final_state[14] > 1e-3,
        "a +y force on the payload swings it towards +y: β = {}",
        early.final_state[14]
    );
}

#[test]
fn a_sensor_bias_shifts_what_the_policy_sees_and_never_the_plant() {
    let mut m = hover_mission();
    m.duration = 0.5;
    m.noise.output_bias = [0.1, -0.2, 0.0, 0.0, 0.0, 0.0, 0.01, 0.0];
    let mut pol = Constant::new(0.1, m.plant.hover_input());
    let r = run(&m, &mut pol).unwrap();
    assert!(r.final_state.norm() < 1e-12, "the plant is untouched");
    for (y, x) in &pol.seen {
        assert_eq!((y[0], y[1], y[6]), (0.1, -0.2, 0.01));
        assert_eq!(
            (x[0], x[2], x[12]),
            (0.1, -0.2, 0.01),
            "the state view agrees"
        );
    }
}

#[test]
fn drag_pulls_a_hovering_vehicle_along_with_the_wind_and_damps_it_in_still_air() {
    let mut m = hover_mission();
    m.duration = 2.0;
    m.wind = Wind {
        velocity: [2.0, 0.0, 0.0],
        drag: [0.1, 0.01],
        ..Wind::default()
    };
    let r = run(&m, &mut Constant::new(0.1, m.plant.hover_input())).unwrap();
    let x = r.final_state;
    assert!(
        x[0] > 0.05 && x[1] > 0.0 && x[1] < 2.0,
        "pushed downwind, slower than the wind: x {} ẋ {}",
        x[0],
        x[1]
    );
    // Still air with drag: a moving vehicle slows down; without drag it coasts.
    let mut m = hover_mission();
    m.duration = 1.0;
    m.initial_state[3] = 1.0;
    let coast = run(&m, &mut Constant::new(0.1, m.plant.hover_input())).unwrap();
    m.wind = Wind {
        drag: [0.2, 0.0],
        ..Wind::default()
    };
    let damped = run(&m, &mut Constant::new(0.1, m.plant.hover_input())).unwrap();
    assert!(
        damped.final_state[3] < coast.final_state[3] - 0.1,
        "{} vs {}",
        damped.final_state[3],
        coast.final_state[3]
    );
}

#[test]
fn what_a_mission_records_is_known_before_it_runs() {
    for (duration, record_every, ts) in [(1.0, 10, 0.01), (0.7, 3, 0.05), (0.25, 1, 0.001), (2.0, 1000, 0.1)] {
        let mut m = hover_mission();
        (m.duration, m.record_every) = (duration, record_every);
        let mut pol = Constant::new(ts, m.plant.hover_input());
        let r = run(&m, &mut pol).unwrap();
        let told = m.recorded(ts).unwrap();
        assert_eq!(told.samples, r.samples.len(), "{duration} s at Ts {ts}");
        // The estimate is an upper bound of at most one point (the last point may coincide
        // with a decimated one).
        let points = r.trajectory.len();
        assert!(told.points == points || told.points == points + 1, "{told:?} vs {points} points");
        assert_eq!(told.bytes(), told.points * Recorded::POINT_BYTES + told.samples * Recorded::SAMPLE_BYTES);
    }
    let mut bad = hover_mission();
    bad.dt = -1.0;
    assert_eq!(bad.recorded(0.01), None, "an invalid mission has no estimate");
    // A sweep that keeps the metrics only drops the recordings in its workers.
    let m = hover_mission();
    let results = sweep_with(
        3,
        |_| Ok((m.clone(), Box::new(Constant::new(0.01, m.plant.hover_input())) as Box<dyn Policy + Send>)),
        |mut r| {
            r.trajectory = Trajectory::default();
            r.samples = Vec::new();
            r
        },
        None,
    );
    for r in results {
        let r = r.unwrap();
        assert!(r.trajectory.is_empty() && r.samples.is_empty());
        assert_eq!(r.termination, Termination::Completed);
    }
}

#[test]
fn violation_metrics_judge_the_outputs_against_the_bound_schedule() {
    // Hovering at z = 0 all along: within the configured bounds (0 ≤ z ≤ 3), but from t = 4 s
    // a knot moves z's lower bound to 0.1 (held), then runs it linearly to 0.3 at t = 6 s.
    let mut m = hover_mission();
    let knot = |t: f64, lo: f64| {
        let mut limits = crate::model::BoundValues::default();
        limits.lower[2] = Some(lo);
        crate::sim::Knot { t, limits }
    };
    m.bounds_schedule.outputs = vec![knot(4.0, 0.1), knot(6.0, 0.3)];
    let mut pol = Constant::new(0.1, m.plant.hover_input());
    let held = run(&m, &mut pol).unwrap().metrics.constraint_violation;
    assert!((held.max - 0.3).abs() < 1e-12, "{held:?}");
    // 0.1 over [4, 6) and 0.3 over [6, 10]: 1.4 m·s, to the trapezoid's step.
    assert!((held.integral - 1.4).abs() < 2e-3, "{held:?}");
    m.bounds_schedule.interpolation = crate::sim::Interpolation::Linear;
    let linear = run(&m, &mut pol).unwrap().metrics.constraint_violation;
    // 0.1 → 0.3 over [4, 6] (0.4) and 0.3 over [6, 10] (1.2).
    assert!((linear.integral - 1.6).abs() < 2e-3, "{linear:?}");
}
