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
        Self {
            ts,
            u,
            seen: Vec::new(),
        }
    }
}

impl Policy for Constant {
    fn sample_time(&self) -> f64 {
        self.ts
    }
    fn act(&mut self, obs: &Observation<'_>) -> Result<Action, String> {
        self.seen.push((obs.outputs, obs.state));
        Ok(Action {
            u: self.u,
            info: StepInfo {
                status: "constant",
                solve_time_us: 0.0,
                iterations: 0,
                failed: false,
            },
        })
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
        let s = if obs.k.is_multiple_of(2) {
            self.a
        } else {
            -self.a
        };
        Ok(Action {
            u: Input::new(self.hover * (1.0 + s), 0.0, 0.0, 0.0),
            info: StepInfo {
                status: "alt",
                solve_time_us: 1.0,
                iterations: 1,
                failed: false,
            },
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
        let u1 = (self.hover + 2.0 * (r - obs.outputs[2]) - 1.5 * obs.state[5])
            .clamp(0.0, 2.0 * self.hover);
        Ok(Action {
            u: Input::new(u1, 0.0, 0.0, 0.0),
            info: StepInfo {
                status: if obs.k.is_multiple_of(3) { "a" } else { "b" },
                solve_time_us: obs.k as f64,
                iterations: 2,
                failed: obs.k.is_multiple_of(5),
            },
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
            return Ok(Action {
                u,
                info: StepInfo {
                    status: "nan",
                    solve_time_us: 0.0,
                    iterations: 0,
                    failed: false,
                },
            });
        }
        Ok(Action {
            u: Params::default().hover_input(),
            info: StepInfo {
                status: "ok",
                solve_time_us: 0.0,
                iterations: 0,
                failed: false,
            },
        })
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
    assert!(
        mt.cost.abs() < 1e-20,
        "Δu_0 is measured from the plant's hover input: {}",
        mt.cost
    );
    assert!(mt.max_swing.alpha < 1e-12 && mt.max_swing.beta < 1e-12);
    let s = mt.settling_time;
    assert_eq!(
        [s.x, s.y, s.z, s.alpha, s.beta],
        [Some(0.0); 5],
        "never left the band"
    );
    assert!(mt.overshoot.x < 1e-12 && mt.overshoot.y < 1e-12 && mt.overshoot.z < 1e-12);
    assert_eq!(
        mt.constraint_violation.max, 0.0,
        "on the lower bounds, not past them"
    );
    assert_eq!(mt.constraint_violation.integral, 0.0);
    assert_eq!(
        mt.peaks,
        Peaks {
            thrust_max: m.plant.hover_thrust(),
            thrust_min: m.plant.hover_thrust(),
            torque_max: [0.0; 3]
        }
    );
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
        let others: f64 = (0..16)
            .filter(|i| *i != 4 && *i != 5)
            .map(|i| x[i].abs())
            .sum();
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
    let mut pol = Alternating {
        ts,
        hover: m.plant.hover_thrust(),
        a,
    };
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
    assert!(
        (r.metrics.cost - 5.0 * 0.25).abs() < 1e-12,
        "{}",
        r.metrics.cost
    );
}

fn noisy_mission(seed: u64) -> Mission {
    let mut m = Mission::paper();
    m.duration = 2.0;
    m.seed = seed;
    m.noise = Noise {
        output_std: [0.01; NY],
        velocity_std: [0.05; NY],
    };
    m.wind = Wind {
        mean: [0.02, 0.0, 0.0],
        gust_std: [0.05, 0.05, 0.02],
        gust_time_constant: 0.3,
    };
    m
}

#[test]
fn same_seed_same_result_different_seed_different_noise() {
    let hover = Params::default().hover_thrust();
    let a = run(&noisy_mission(7), &mut AltitudePd { ts: 0.02, hover }).unwrap();
    let b = run(&noisy_mission(7), &mut AltitudePd { ts: 0.02, hover }).unwrap();
    assert_eq!(a, b);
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
    };
    let mut pol = Constant::new(m.dt, m.plant.hover_input());
    let r = run(&m, &mut pol).unwrap();
    assert!(
        r.final_state.norm() < 1e-12,
        "noise is not fed to the plant"
    );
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
                assert!(
                    (got / want - 1.0).abs() < 0.1,
                    "channel {i}: {got} vs {want}"
                );
            }
        }
        assert!(
            pol.seen.iter().all(|(y, x)| y[i] == x[j]),
            "same draw on output and state entry {i}"
        );
    }
    // Independent channels: x and y noise uncorrelated.
    let cov = pol.seen.iter().map(|o| o.0[0] * o.0[1]).sum::<f64>() / n as f64;
    assert!(
        (cov / (std[0] * std[1])).abs() < 0.05,
        "correlation {}",
        cov / (std[0] * std[1])
    );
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
        assert!(
            (com_x - want_x).abs() < 1e-9 + 1e-7 * want_x.abs(),
            "t = {t}: {com_x} vs {want_x}"
        );
        assert!(
            (com_y - want_y).abs() < 1e-9 + 1e-7 * want_y.abs(),
            "t = {t}: {com_y} vs {want_y}"
        );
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
        Ok(Action {
            u,
            info: StepInfo {
                status: "ok",
                solve_time_us: 0.0,
                iterations: 0,
                failed: false,
            },
        })
    }
}

#[test]
fn a_plant_failure_mid_mission_ends_it_with_a_partial_result() {
    let m = hover_mission();
    let r = run(&m, &mut Overflows { at: 3 }).unwrap();
    let Termination::PlantError(msg) = &r.termination else {
        panic!("{:?}", r.termination)
    };
    assert!(msg.contains("at t = 0.3"), "{msg}");
    assert!((r.end_time - 0.3).abs() < 1e-12, "{}", r.end_time);
    assert_eq!(*r.trajectory.t.last().unwrap(), r.end_time);
    assert_eq!(
        r.trajectory.len(),
        31,
        "0, 10 ms, …, 300 ms, not duplicated"
    );
    assert_eq!(*r.trajectory.states.last().unwrap(), r.final_state);
    assert!(
        r.final_state.norm() < 1e-12,
        "the last valid state, before the failing step"
    );
    assert_eq!(
        r.samples.len(),
        4,
        "the sample that asked for it is recorded"
    );
    assert_eq!(
        r.metrics.settling_time,
        Settling::default(),
        "a failed mission has not settled"
    );
    assert_eq!(r.metrics.peaks.thrust_max, 1e308);
}

#[test]
fn a_singular_initial_attitude_fails_at_the_first_step() {
    let mut m = hover_mission();
    m.initial_state[8] = std::f64::consts::FRAC_PI_2;
    let r = run(&m, &mut Constant::new(0.1, m.plant.hover_input())).unwrap();
    let Termination::PlantError(msg) = &r.termination else {
        panic!("{:?}", r.termination)
    };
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
    let Termination::PolicyError(msg) = &r.termination else {
        panic!("{:?}", r.termination)
    };
    assert!(msg.contains("non-finite") && msg.contains("u[0]"), "{msg}");
    assert!(r.samples.is_empty());
    assert_eq!(r.trajectory.len(), 1);
    assert_eq!(r.trajectory.inputs[0], m.plant.hover_input());
}

#[test]
fn an_invalid_mission_is_an_error_before_anything_runs() {
    let mut pol = Constant::new(0.1005, Input::zeros());
    let e = run(&Mission::paper(), &mut pol).unwrap_err();
    assert!(
        matches!(&e, SimError::InvalidField { field, .. } if field == "policy.sample_time"),
        "{e}"
    );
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
            Ok((m, mut p)) => assert_eq!(
                res.as_ref().unwrap(),
                &run(&m, p.as_mut()).unwrap(),
                "mission {i}"
            ),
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
            let p: Box<dyn Policy + Send> = if i == 1 {
                Box::new(Panics)
            } else {
                Box::new(Constant::new(0.1, m.plant.hover_input()))
            };
            Ok((m, p))
        },
        None,
    );
    assert!(results[0].is_ok() && results[2].is_ok());
    assert_eq!(
        results[1],
        Err(SimError::Panicked {
            index: 1,
            message: "policy bug".into()
        })
    );
}
