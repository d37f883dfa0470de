//! The robustness suite: a named grid of disturbed, noisy, mismatched and lagged missions, each judged against stated thresholds.
//!
//! [`robustness_cases`] builds the grid (the full one, the short one the tests run, or the
//! wide one, [`wide_cases`], over products of the conditions);
//! [`run_suite`] flies it for a controller on rayon's pool and grades every case. The
//! thresholds are the acceptance targets of docs/robustness.md, written once here:
//!
//! - the paper scenario: swing within the bounds with no excess, x, y, z settled in 3 s, no yaw
//!   chatter (RMS of τψ after 5 s ≤ 1e-4 N·m);
//! - steady forces stepping on mid-flight (vehicle ≤ 0.3 N, payload ≤ 0.01 N, any horizontal
//!   direction): position within 1 cm from 5 s after the step on, swing within 1.1× the bounds,
//!   no sustained oscillation;
//! - sensor noise (5 mm, 2 mrad): swing within 1.1×, steady position RMS ≤ 1 cm per axis;
//! - payload mismatch (0.015–0.045 kg, 0.25–0.5 m): swing within 1.1×, settled in 5 s;
//! - initial swing up to 0.15 rad at hover: below 0.01 rad within 4 s, never growing past
//!   1.1× the bound (or the initial swing, if larger);
//! - unmodelled rotor lag (10–50 ms), gusts, Dryden turbulence through drag, and combinations:
//!   the mission completes with the swing within 1.5× the bounds;
//! - modelled rotor lag (10–50 ms): the paper-scenario targets, settling relaxed to 4 s;
//! - noise, mismatch and unmodelled lag together, a cable of 0.2 m or 0.7 m (57 % and twice
//!   the model's) with and without 20 ms of lag, and a vehicle whose mass (0.8 / 1.2×) and
//!   inertia (0.7 / 1.5×) are not the model's, with and without it: completes within 1.5×;
//! - a flexible cable (10 and 20 links, 3 g; 10 links, 30 g): swing within 1.1×, settled in 4 s.

use rayon::prelude::*;

use crate::model::{Output, State};
use crate::mpc::Settings;
use crate::sim::{Dryden, MissionResult, Reference, Wind};

use super::{run_mission, MissionSpec};

/// The paper's swing bounds |α| ≤ 0.1047, |β| ≤ 0.1745 (rad).
pub const SWING_BOUNDS: [f64; 2] = [0.1047, 0.1745];

/// One graded property of a case.
#[derive(Debug, Clone, PartialEq)]
pub enum Check {
    /// The mission ran its whole duration.
    Completes,
    /// max |α| ≤ factor · 0.1047 and max |β| ≤ factor · 0.1745 (or the initial swing, when
    /// that is larger: a swing the mission starts with is not the controller's excess).
    SwingWithin(f64),
    /// x, y and z settle (docs/model.md §6, 2 % band) within this many seconds.
    SettlesWithin(f64),
    /// RMS of τψ after 5 s ≤ this (N·m).
    YawQuiet(f64),
    /// Every position within this distance (m) of the reference from time `from` (s) on.
    OffsetFrom {
        /// From when (s).
        from: f64,
        /// Largest allowed error per axis (m).
        max: f64,
    },
    /// Over the last 5 s, the positions move by at most 2 cm and the swing by at most
    /// 0.02 rad peak to peak: no sustained oscillation.
    NoLimitCycle,
    /// Per-axis RMS of the position error after time `from` (s) ≤ `max` (m).
    PositionRms {
        /// From when (s).
        from: f64,
        /// Largest allowed RMS per axis (m).
        max: f64,
    },
    /// |α| and |β| stay below 0.01 rad from this time (s) on.
    SwingDampedBy(f64),
    /// The standard deviation of the thrust command after time `from` (s) ≤ `max` (N): the
    /// rotors are not made to chatter (sensor noise read as force is answered with thrust).
    ThrustQuiet {
        /// From when (s).
        from: f64,
        /// Largest allowed standard deviation (N).
        max: f64,
    },
}

/// The outcome of one check: what was measured against what was allowed.
#[derive(Debug, Clone, PartialEq)]
pub struct CheckResult {
    /// A short name (`swing`, `settle`, `yaw_rms`, `offset`, `limit_cycle`, `pos_rms`,
    /// `swing_damped`, `thrust_sd`, `completes`).
    pub name: &'static str,
    /// What was measured (in the check's units; for `swing`, the larger of the two ratios
    /// to the bounds; infinite when it could not be measured, e.g. never settled).
    pub value: f64,
    /// The threshold it is held to.
    pub limit: f64,
    /// Whether it held.
    pub pass: bool,
}

/// One scenario of the grid and what it is held to.
#[derive(Debug, Clone)]
pub struct Case {
    /// Group (`paper`, `vehicle-force`, `payload-force`, `wind-from-start`, `noise`, `mismatch`,
    /// `initial-swing`, `lag`, `lag-modelled`, `gusts`, `turbulence`, `combined`, `noisy-lag`,
    /// `cable-length`, `vehicle`, `flexible-cable`; the wide grid's `wide-*`, [`wide_cases`]).
    pub group: &'static str,
    /// Unique name within the suite, e.g. `vehicle-force/0.300N@90`.
    pub name: String,
    /// The mission; its controller is replaced by the one under test.
    pub spec: MissionSpec,
    /// Whether the controller under test is told the plant's actuator lag (a modelled lag)
    /// or not (an unmodelled one).
    pub model_lag: bool,
    /// What it is held to.
    pub checks: Vec<Check>,
}

/// A graded case.
#[derive(Debug, Clone)]
pub struct CaseResult {
    /// Group of the case.
    pub group: &'static str,
    /// Name of the case.
    pub name: String,
    /// How the mission ended (`completed`, `diverged`, …) or why it could not start.
    pub termination: String,
    /// max |α|, max |β| (rad).
    pub max_swing: [f64; 2],
    /// Every check, in order.
    pub checks: Vec<CheckResult>,
}

impl CaseResult {
    /// Whether every check held.
    pub fn pass(&self) -> bool {
        self.checks.iter().all(|c| c.pass)
    }
}

/// Which grid to build.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Grid {
    /// Every case (about 90 missions).
    Full,
    /// One or two cases per group, for the tests.
    Quick,
    /// The wide grid: 435 missions over the products of the conditions the named grid takes
    /// one at a time or at its corners ([`wide_cases`]), each held to completing within 1.5×
    /// the swing bounds.
    Wide,
}

/// The eight horizontal directions (degrees) the force cases blow from.
const DIRECTIONS: [f64; 8] = [0.0, 45.0, 90.0, 135.0, 180.0, 225.0, 270.0, 315.0];

/// When the force cases' forces step on (s): after the nominal transient has settled.
const FORCE_ONSET: f64 = 6.0;

/// Sensor noise of the noise cases: 5 mm on positions, 2 mrad on angles.
pub const SUITE_NOISE: [f64; 8] = [0.005, 0.005, 0.005, 0.002, 0.002, 0.002, 0.002, 0.002];

fn base() -> MissionSpec {
    MissionSpec::paper()
}

/// The plant's vehicle made `mass` times as heavy as the model's and `inertia` times its
/// inertia on every axis, its rotors lagging by `lag` (s), none of it told to the controller.
fn off_model_vehicle(spec: &mut MissionSpec, mass: f64, inertia: f64, lag: f64) {
    let p = &mut spec.mission.plant;
    p.quad_mass *= mass;
    (p.ix, p.iy, p.iz) = (p.ix * inertia, p.iy * inertia, p.iz * inertia);
    spec.mission.actuator_lag = [lag; 4];
}

fn horizontal(magnitude: f64, degrees: f64) -> [f64; 3] {
    let (s, c) = degrees.to_radians().sin_cos();
    [magnitude * c, magnitude * s, 0.0]
}

/// A case held to completing with the swing within `factor` × the bounds, its lag (if any)
/// not told to the controller.
fn completes_within(group: &'static str, name: String, spec: MissionSpec, factor: f64) -> Case {
    Case { group, name, spec, checks: vec![Check::Completes, Check::SwingWithin(factor)], model_lag: false }
}

/// The `noisy-lag` group's corners: payload mass (kg), cable length (m), unmodelled lag (s)
/// and seed.
fn noisy_lag_corners() -> impl Iterator<Item = (f64, f64, f64, u64)> {
    [0.015, 0.045].into_iter().flat_map(|mass| {
        [0.25, 0.5].into_iter().flat_map(move |cable| {
            [0.02, 0.03].into_iter().flat_map(move |lag| (0..2).map(move |seed| (mass, cable, lag, seed)))
        })
    })
}

/// The wide grid (docs/robustness.md, "The wide grid"): everything at once over products of
/// the conditions, the controller told none of them, every case held to completing with the
/// swing within 1.5× the bounds (its `swing` check's value tells 1.1× apart):
///
/// - `wide-mismatch`: the plant's payload 0.015 / 0.03 / 0.045 kg × cable 0.2 / 0.25 / 0.35 /
///   0.5 / 0.7 m, sensor noise ([`SUITE_NOISE`]) over seeds 0–2, on instant rotors and with
///   20 ms of lag (90 missions);
/// - `wide-mismatch-lag30`: the same with 30 ms of lag (45);
/// - `wide-wind`: the same payloads, cables and seeds with 0.2 N blowing from t = 0, from 0°,
///   90° or 180° (by seed), instant rotors and 20 ms of lag (90);
/// - `wide-vehicle`: the vehicle's mass 0.8 / 0.9 / 1.1 / 1.2 / 1.3× the model's × inertia
///   0.6 / 0.8 / 1.25 / 1.5 / 2×, instant rotors and 20 ms of lag, no noise (50);
/// - `wide-vehicle-noise`: the same with sensor noise, seed 0 (50);
/// - `wide-gusts`: the nominal plant in Ornstein–Uhlenbeck gusts of σ = 0.05 and 0.1 N
///   horizontally (half that vertically, 1 s correlation time), seeds 0–19, with and without
///   the noise (80);
/// - `wide-bias`: a constant sensor bias of ±0.01, ±0.02 or ±0.035 rad on the pitch, the
///   roll, either swing angle, or all four at once, with the noise (30). A position bias is
///   left out: no output tells it from a position, so the vehicle flies to the biased reading.
pub fn wide_cases() -> Vec<Case> {
    let mut cases = Vec::new();
    let payload_cable = || {
        [0.015, 0.03, 0.045].into_iter().flat_map(|mass| {
            [0.2, 0.25, 0.35, 0.5, 0.7].into_iter().flat_map(move |cable| (0..3u64).map(move |seed| (mass, cable, seed)))
        })
    };
    for (group, lags, wind) in [
        ("wide-mismatch", &[0.0, 0.02][..], false),
        ("wide-mismatch-lag30", &[0.03][..], false),
        ("wide-wind", &[0.0, 0.02][..], true),
    ] {
        for (mass, cable, seed) in payload_cable() {
            for &lag in lags {
                let mut spec = base();
                spec.mission.plant.payload_mass = mass;
                spec.mission.plant.cable_length = cable;
                spec.mission.noise.output_std = SUITE_NOISE;
                spec.mission.seed = seed;
                spec.mission.actuator_lag = [lag; 4];
                let mut name = format!("{group}/{mass:.3}kg-{cable:.2}m-lag{:.0}ms-seed{seed}", lag * 1e3);
                if wind {
                    let degrees = 90.0 * seed as f64;
                    spec.mission.wind = Wind { mean: horizontal(0.2, degrees), onset: 0.0, ..Wind::default() };
                    name.push_str(&format!("-0.2N@{degrees:.0}"));
                }
                cases.push(completes_within(group, name, spec, 1.5));
            }
        }
    }
    for (group, noise) in [("wide-vehicle", false), ("wide-vehicle-noise", true)] {
        for mass in [0.8, 0.9, 1.1, 1.2, 1.3] {
            for inertia in [0.6, 0.8, 1.25, 1.5, 2.0] {
                for lag in [0.0, 0.02] {
                    let mut spec = base();
                    off_model_vehicle(&mut spec, mass, inertia, lag);
                    if noise {
                        spec.mission.noise.output_std = SUITE_NOISE;
                    }
                    let name = format!("{group}/mass{mass:.1}x-inertia{inertia:.2}x-lag{:.0}ms", lag * 1e3);
                    cases.push(completes_within(group, name, spec, 1.5));
                }
            }
        }
    }
    for sigma in [0.05, 0.1] {
        for noise in [false, true] {
            for seed in 0..20 {
                let mut spec = base();
                spec.mission.wind = Wind { gust_std: [sigma, sigma, sigma / 2.0], gust_time_constant: 1.0, ..Wind::default() };
                spec.mission.seed = seed;
                if noise {
                    spec.mission.noise.output_std = SUITE_NOISE;
                }
                let name = format!("wide-gusts/{sigma:.2}N-{}seed{seed}", if noise { "noise-" } else { "" });
                cases.push(completes_within("wide-gusts", name, spec, 1.5));
            }
        }
    }
    // Output indices of θ, φ, α, β.
    let channels: [(&str, &[usize]); 5] =
        [("theta", &[4]), ("phi", &[5]), ("alpha", &[6]), ("beta", &[7]), ("tilt-and-swing", &[4, 5, 6, 7])];
    for bias in [0.01, 0.02, 0.035] {
        for (label, on) in channels {
            for sign in [1.0, -1.0] {
                let mut spec = base();
                spec.mission.noise.output_std = SUITE_NOISE;
                for &i in on {
                    spec.mission.noise.output_bias[i] = sign * bias;
                }
                let name = format!("wide-bias/{label}{:+.3}rad", sign * bias);
                cases.push(completes_within("wide-bias", name, spec, 1.5));
            }
        }
    }
    cases
}

/// The robustness grid. Every case starts from the paper scenario (docs/model.md §4).
/// [`Grid::Wide`] is [`wide_cases`].
pub fn robustness_cases(grid: Grid) -> Vec<Case> {
    if grid == Grid::Wide {
        return wide_cases();
    }
    let quick = grid == Grid::Quick;
    let mut cases = Vec::new();
    let swing = |f| Check::SwingWithin(f);

    cases.push(Case {
        group: "paper",
        name: "paper".into(),
        spec: base(),
        checks: vec![
            Check::Completes,
            swing(1.0),
            Check::SettlesWithin(3.0),
            Check::YawQuiet(1e-4),
        ],
        model_lag: false,
    });

    let force_checks = || {
        vec![
            Check::Completes,
            swing(1.1),
            Check::OffsetFrom {
                from: FORCE_ONSET + 5.0,
                max: 0.01,
            },
            Check::NoLimitCycle,
        ]
    };
    let (vehicle, payload, dirs): (&[f64], &[f64], &[f64]) = if quick {
        (&[0.3], &[0.01], &[0.0, 270.0])
    } else {
        (&[0.1, 0.2, 0.3], &[0.005, 0.01], &DIRECTIONS)
    };
    for (group, magnitudes, on_payload) in [("vehicle-force", vehicle, false), ("payload-force", payload, true)] {
        for &f in magnitudes {
            for &d in dirs {
                let mut spec = base();
                spec.mission.duration = 16.0;
                let force = horizontal(f, d);
                spec.mission.wind = Wind { onset: FORCE_ONSET, ..Wind::default() };
                if on_payload {
                    spec.mission.wind.payload_mean = force;
                } else {
                    spec.mission.wind.mean = force;
                }
                cases.push(Case {
                    group,
                    name: format!("{group}/{f:.3}N@{d:.0}"),
                    spec,
                    checks: force_checks(),
                    model_lag: false,
                });
            }
        }
    }
    // A steady wind already blowing when the flight starts (what a simulator with a wind
    // setting does): the filter must learn it during the transient, not while hovering.
    let (magnitudes, directions): (&[f64], &[f64]) =
        if quick { (&[0.1], &[0.0]) } else { (&[0.1, 0.2, 0.3], &[0.0, 90.0, 180.0, 270.0]) };
    for &f in magnitudes {
        for &d in directions {
            let mut spec = base();
            spec.mission.wind = Wind { mean: horizontal(f, d), onset: 0.0, ..Wind::default() };
            cases.push(completes_within("wind-from-start", format!("wind-from-start/{f:.3}N@{d:.0}"), spec, 1.1));
        }
    }

    let seeds = if quick { 0..2 } else { 0..10 };
    for seed in seeds {
        let mut spec = base();
        spec.mission.duration = 15.0;
        spec.mission.noise.output_std = SUITE_NOISE;
        spec.mission.seed = seed;
        cases.push(Case {
            group: "noise",
            name: format!("noise/seed{seed}"),
            spec,
            checks: vec![
                Check::Completes,
                swing(1.1),
                Check::PositionRms {
                    from: 6.0,
                    max: 0.01,
                },
                Check::ThrustQuiet {
                    from: 6.0,
                    max: 0.3,
                },
            ],
            model_lag: false,
        });
    }

    let (masses, cables): (&[f64], &[f64]) = if quick {
        (&[0.045], &[0.25, 0.5])
    } else {
        (&[0.015, 0.03, 0.045], &[0.25, 0.35, 0.5])
    };
    for &m in masses {
        for &l in cables {
            let mut spec = base();
            spec.mission.plant.payload_mass = m;
            spec.mission.plant.cable_length = l;
            cases.push(Case {
                group: "mismatch",
                name: format!("mismatch/{m:.3}kg-{l:.2}m"),
                spec,
                checks: vec![Check::Completes, swing(1.1), Check::SettlesWithin(5.0)],
                model_lag: false,
            });
        }
    }

    let swings: &[(f64, f64)] = if quick {
        &[(0.15, 0.0)]
    } else {
        &[
            (0.15, 0.0),
            (-0.15, 0.0),
            (0.0, 0.15),
            (0.0, -0.15),
            (0.1, 0.1),
            (0.05, 0.0),
        ]
    };
    for &(a0, b0) in swings {
        let mut spec = base();
        let hold = [0.5, 1.0, 1.5];
        let mut x0 = State::zeros();
        x0[0] = hold[0];
        x0[2] = hold[1];
        x0[4] = hold[2];
        x0[12] = a0;
        x0[14] = b0;
        spec.mission.initial_state = x0;
        spec.mission.reference = Reference::Setpoint(Output::from_column_slice(&[
            hold[0], hold[1], hold[2], 0.0, 0.0, 0.0, 0.0, 0.0,
        ]));
        cases.push(Case {
            group: "initial-swing",
            name: format!("initial-swing/a{a0:+.2}-b{b0:+.2}"),
            spec,
            checks: vec![Check::Completes, swing(1.1), Check::SwingDampedBy(4.0)],
            model_lag: false,
        });
    }

    let lags: &[f64] = if quick {
        &[0.02]
    } else {
        &[0.01, 0.02, 0.03, 0.05]
    };
    for &tau in lags {
        let mut spec = base();
        spec.mission.actuator_lag = [tau; 4];
        cases.push(completes_within("lag", format!("lag/{:.0}ms-unmodelled", tau * 1e3), spec.clone(), 1.5));
        cases.push(Case {
            group: "lag-modelled",
            name: format!("lag/{:.0}ms-modelled", tau * 1e3),
            spec,
            checks: vec![
                Check::Completes,
                swing(1.0),
                Check::SettlesWithin(4.0),
                Check::YawQuiet(1e-4),
            ],
            model_lag: true,
        });
    }

    if !quick {
        let gusts = Wind { gust_std: [0.1, 0.1, 0.05], gust_time_constant: 1.0, ..Wind::default() };
        let turbulence = Wind {
            drag: [0.1, 0.005],
            dryden: Dryden { sigma: [1.0, 1.0, 0.5], ..Dryden::default() },
            ..Wind::default()
        };
        for (group, label, wind) in [("gusts", "0.1N", gusts), ("turbulence", "dryden-1m/s", turbulence)] {
            for seed in 0..3 {
                let mut spec = base();
                spec.mission.duration = 15.0;
                spec.mission.wind = wind;
                spec.mission.seed = seed;
                cases.push(completes_within(group, format!("{group}/{label}-seed{seed}"), spec, 1.5));
            }
        }
        for seed in 0..3 {
            let mut spec = base();
            spec.mission.duration = 16.0;
            spec.mission.wind = Wind {
                mean: horizontal(0.2, 45.0 + 90.0 * seed as f64),
                onset: FORCE_ONSET,
                ..Wind::default()
            };
            spec.mission.noise.output_std = SUITE_NOISE;
            spec.mission.seed = seed;
            spec.mission.plant.payload_mass = 0.045;
            spec.mission.plant.cable_length = 0.5;
            spec.mission.actuator_lag = [0.02; 4];
            let name = format!("combined/wind0.2N-noise-0.045kg-0.5m-lag20ms-seed{seed}");
            cases.push(completes_within("combined", name, spec, 1.5));
        }
    }
    // Sensor noise, a payload that is not the model's and rotors that lag, all at once, at
    // the corners of the mismatch box, over two seeds: an external simulator has some of
    // each, and their sum is harder than each alone (a lag the calm plant survives can
    // swing a noisy, mismatched one past its bounds). The quick grid flies one corner.
    for (mass, cable, lag, seed) in noisy_lag_corners().filter(|c| !quick || *c == (0.045, 0.5, 0.02, 0)) {
        let mut spec = base();
        spec.mission.noise.output_std = SUITE_NOISE;
        spec.mission.seed = seed;
        spec.mission.plant.payload_mass = mass;
        spec.mission.plant.cable_length = cable;
        spec.mission.actuator_lag = [lag; 4];
        let name = format!("noisy-lag/{mass:.3}kg-{cable:.2}m-lag{:.0}ms-seed{seed}", lag * 1e3);
        cases.push(completes_within("noisy-lag", name, spec, 1.5));
    }
    // Cables far from the model's, told to nobody: 0.2 m (57 % of the model's 0.35 m, a
    // pendulum a third faster) and 0.7 m (twice the model's), on instant rotors and with 20 ms
    // of unmodelled lag. The one filter loses the vehicle on the short cable, with or without
    // the lag; the filter's cable bank is what holds it. The quick grid flies the short cable
    // with the lag.
    for cable in [0.2, 0.7] {
        for lag in [0.0, 0.02] {
            if quick && (cable, lag) != (0.2, 0.02) {
                continue;
            }
            let mut spec = base();
            spec.mission.plant.cable_length = cable;
            spec.mission.actuator_lag = [lag; 4];
            let name = format!("cable-length/{cable:.2}m-lag{:.0}ms", lag * 1e3);
            cases.push(completes_within("cable-length", name, spec, 1.5));
        }
    }
    // A vehicle that is not the model's, told to nobody: its mass 0.8 or 1.2 times the
    // model's and its inertia 0.7 or 1.5 times, on instant rotors and with 20 ms of
    // unmodelled lag. An external simulator's vehicle is seldom the paper's, and a heavier,
    // slower one reads as a longer cable to the filter's bank (docs/robustness.md, "The MPC
    // follows the bank"). The quick grid flies the heavier, slower vehicle on instant rotors.
    for mass in [0.8, 1.2] {
        for inertia in [0.7, 1.5] {
            for lag in [0.0, 0.02] {
                if quick && (mass, inertia, lag) != (1.2, 1.5, 0.0) {
                    continue;
                }
                let mut spec = base();
                off_model_vehicle(&mut spec, mass, inertia, lag);
                let name = format!("vehicle/mass{mass:.1}x-inertia{inertia:.1}x-lag{:.0}ms", lag * 1e3);
                cases.push(completes_within("vehicle", name, spec, 1.5));
            }
        }
    }
    // The flexible cable (docs/model.md §9): a chain of links, its mass from a tenth of the
    // payload's to all of it, inextensible or elastic (a stiff rope, a bungee, a very soft one;
    // damped at 5 % of critical), the controller's model still the rigid rod.
    let chains: &[(usize, f64, Option<f64>)] = if quick {
        &[(10, 0.003, None)]
    } else {
        &[(10, 0.003, None), (20, 0.003, None), (10, 0.03, None), (10, 0.003, Some(300.0)), (10, 0.003, Some(20.0)), (10, 0.003, Some(5.0))]
    };
    for &(links, mass, stiffness) in chains {
        let mut spec = base();
        let grams = mass * 1e3;
        let (cable, name) = match stiffness {
            None => (crate::sim::Cable::Links { links, mass }, format!("flexible-cable/{links}-links-{grams:.0}g")),
            Some(stiffness) => {
                let damping = crate::sim::default_damping(stiffness, spec.mission.plant.payload_mass);
                let cable = crate::sim::Cable::Elastic { links, mass, stiffness, damping };
                (cable, format!("flexible-cable/{links}-links-{grams:.0}g-{stiffness:.0}N-per-m"))
            }
        };
        spec.mission.cable = cable;
        cases.push(Case {
            group: "flexible-cable",
            name,
            spec,
            checks: vec![Check::Completes, swing(1.1), Check::SettlesWithin(4.0)],
            model_lag: false,
        });
    }
    cases
}

/// The controller a case is flown with: `controller`, told the case's sensor noise when it
/// states none itself and `tell_noise` (what the mission document does too), with its model at
/// `controller`'s parameters (nominal: the plant's mismatch is the point).
fn controller_for(case: &Case, controller: &Settings, tell_noise: bool) -> Settings {
    let mut s = controller.clone();
    if tell_noise && s.kalman.noise_std.iter().all(|v| *v == 0.0) {
        s.kalman.noise_std = case.spec.mission.noise.output_std;
    }
    if case.model_lag {
        s.actuator_lag = case.spec.mission.actuator_lag;
    }
    s
}

/// Flies every case with `controller` (in parallel) and grades it, the controller told each
/// case's sensor noise when it states none. `progress(done, total)` is called as cases finish.
pub fn run_suite(
    cases: &[Case],
    controller: &Settings,
    progress: Option<&(dyn Fn(usize, usize) + Sync)>,
) -> Vec<CaseResult> {
    run_suite_told(cases, controller, true, progress)
}

/// [`run_suite`], with `tell_noise` false flying every case with the controller's own
/// `noise_std` (zeros: told nothing, as a session whose client states no noise).
pub fn run_suite_told(
    cases: &[Case],
    controller: &Settings,
    tell_noise: bool,
    progress: Option<&(dyn Fn(usize, usize) + Sync)>,
) -> Vec<CaseResult> {
    let done = std::sync::atomic::AtomicUsize::new(0);
    cases
        .par_iter()
        .map(|case| {
            let mut spec = case.spec.clone();
            spec.controller = controller_for(case, controller, tell_noise);
            spec.mission.metrics.q = spec.controller.q;
            spec.mission.metrics.r = spec.controller.r;
            let graded = match run_mission(&spec) {
                Ok(r) => grade(case, &spec, &r),
                Err(e) => CaseResult {
                    group: case.group,
                    name: case.name.clone(),
                    termination: format!("invalid: {e}"),
                    max_swing: [f64::NAN; 2],
                    checks: vec![CheckResult {
                        name: "completes",
                        value: 0.0,
                        limit: 1.0,
                        pass: false,
                    }],
                },
            };
            let n = done.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1;
            if let Some(p) = progress {
                p(n, cases.len());
            }
            graded
        })
        .collect()
}

fn termination_label(r: &MissionResult) -> String {
    use crate::sim::Termination::*;
    match &r.termination {
        Completed => "completed".into(),
        PlantError(m) => format!("plant-error: {m}"),
        PolicyError(m) => format!("policy-error: {m}"),
        Diverged(m) => format!("diverged: {m}"),
    }
}

fn grade(case: &Case, spec: &MissionSpec, r: &MissionResult) -> CaseResult {
    let tr = &r.trajectory;
    let goal = spec.mission.reference.final_value();
    let completed = r.termination.is_completed();
    let x0 = &spec.mission.initial_state;
    let swing = [r.metrics.max_swing.alpha, r.metrics.max_swing.beta];
    let t_end = r.end_time;
    let after = |from: f64| {
        tr.t.iter()
            .enumerate()
            .filter(move |(_, t)| **t >= from)
            .map(|(i, _)| i)
    };
    // Every check is "measured value within its limit, on a mission that ran to the end" (a
    // settling time of a mission cut short is already `never`).
    let checks = case
        .checks
        .iter()
        .map(|check| {
            let (name, value, limit) = match *check {
                // 1 when it ran to the end, held to 1 (the rule below then reads `completed`).
                Check::Completes => ("completes", f64::from(u8::from(completed)), 1.0),
                Check::SwingWithin(factor) => {
                    let ratio = |k: usize| {
                        let allowed = (factor * SWING_BOUNDS[k]).max(x0[12 + 2 * k].abs());
                        swing[k] / allowed * factor
                    };
                    ("swing", ratio(0).max(ratio(1)), factor)
                }
                Check::SettlesWithin(limit) => {
                    let s = &r.metrics.settling_time;
                    let value = [s.x, s.y, s.z].iter().map(|v| v.unwrap_or(f64::INFINITY)).fold(0.0, f64::max);
                    ("settle", value, limit)
                }
                Check::YawQuiet(limit) => {
                    let v: Vec<f64> = after(5.0).map(|i| tr.inputs[i][1]).collect();
                    ("yaw_rms", rms(&v), limit)
                }
                Check::OffsetFrom { from, max } => {
                    let value = after(from)
                        .map(|i| (0..3).map(|a| (tr.outputs[i][a] - goal[a]).abs()).fold(0.0, f64::max))
                        .fold(0.0, f64::max);
                    ("offset", value, max)
                }
                Check::NoLimitCycle => {
                    let idx: Vec<usize> = after(t_end - 5.0).collect();
                    let p2p = |c: usize| {
                        let (lo, hi) = idx.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), &i| {
                            (lo.min(tr.outputs[i][c]), hi.max(tr.outputs[i][c]))
                        });
                        hi - lo
                    };
                    let pos = (0..3).map(p2p).fold(0.0, f64::max);
                    let sw = p2p(6).max(p2p(7));
                    // One number: the larger of the two ratios to their limits (2 cm, 0.02 rad).
                    ("limit_cycle", (pos / 0.02).max(sw / 0.02), 1.0)
                }
                Check::PositionRms { from, max } => {
                    let value = (0..3)
                        .map(|a| rms(&after(from).map(|i| tr.outputs[i][a] - goal[a]).collect::<Vec<_>>()))
                        .fold(0.0, f64::max);
                    ("pos_rms", value, max)
                }
                Check::SwingDampedBy(limit) => {
                    let s = &r.metrics.settling_time;
                    ("swing_damped", s.alpha.unwrap_or(f64::INFINITY).max(s.beta.unwrap_or(f64::INFINITY)), limit)
                }
                Check::ThrustQuiet { from, max } => {
                    let thrust: Vec<f64> = after(from).map(|i| tr.inputs[i][0]).collect();
                    let mean = thrust.iter().sum::<f64>() / thrust.len().max(1) as f64;
                    let deviations: Vec<f64> = thrust.iter().map(|u| u - mean).collect();
                    ("thrust_sd", rms(&deviations), max)
                }
            };
            CheckResult { name, value, limit, pass: completed && value <= limit }
        })
        .collect();
    CaseResult {
        group: case.group,
        name: case.name.clone(),
        termination: termination_label(r),
        max_swing: swing,
        checks,
    }
}

fn rms(v: &[f64]) -> f64 {
    if v.is_empty() {
        return f64::INFINITY;
    }
    (v.iter().map(|x| x * x).sum::<f64>() / v.len() as f64).sqrt()
}

/// The lag margin: the largest first-order actuator lag (the same τ on all four inputs) up to
/// which every lag on the grid `0, step, 2·step, …, max` still flies the paper scenario to the
/// end with the swing within 1.5× the bounds, for a controller that does not model the lag.
/// Returns the margin and, per τ, whether it passed.
pub fn lag_margin(controller: &Settings, step: f64, max: f64) -> (f64, Vec<(f64, bool)>) {
    let n = (max / step).round() as usize;
    let taus: Vec<f64> = (0..=n).map(|i| i as f64 * step).collect();
    let outcomes: Vec<(f64, bool)> = taus
        .par_iter()
        .map(|&tau| {
            let mut spec = base();
            spec.controller = controller.clone();
            spec.mission.actuator_lag = [tau; 4];
            let ok = run_mission(&spec).is_ok_and(|r| {
                r.termination.is_completed()
                    && r.metrics.max_swing.alpha <= 1.5 * SWING_BOUNDS[0]
                    && r.metrics.max_swing.beta <= 1.5 * SWING_BOUNDS[1]
            });
            (tau, ok)
        })
        .collect();
    let margin = outcomes
        .iter()
        .take_while(|(_, ok)| *ok)
        .last()
        .map_or(0.0, |(t, _)| *t);
    (margin, outcomes)
}
