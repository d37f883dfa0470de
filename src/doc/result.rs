//! Mission results as documents: the result JSON (metrics, termination, trajectory, samples).
//!
//! Units are SI; times in s, solve times in µs, vectors in docs/model.md §1 order. Non-finite
//! numbers (a diverged run) are written as `null`, since JSON has no NaN.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use crate::mpc::{ControllerKind, EstimatorKind};
use crate::sim::{Metrics, MissionResult, Termination};

/// One flown mission as a document.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ResultDoc {
    /// Control law that flew it (`mpc`, `mpc-unconstrained`, `lqr`, `nonlinear`).
    pub controller: String,
    /// Estimator it used (`independent-model`, `full-state`, `kalman`).
    pub estimator: String,
    /// How the mission ended.
    pub termination: TerminationDoc,
    /// Time of the last valid plant state (s); the duration when completed.
    pub end_time: f64,
    /// What the mission is judged by.
    pub metrics: MetricsOut,
    /// The plant trajectory, decimated by the mission's `record_every`.
    pub trajectory: TrajectoryOut,
    /// One record per controller sample.
    pub samples: Vec<SampleOut>,
    /// Last valid plant state (16 numbers).
    pub final_state: Vec<f64>,
    /// The output bounds the violation metrics judged against (the mission's
    /// `metrics.output_bounds`, by default the controller's output constraints).
    pub bounds: BoundsOut,
    /// Cable tension and the intervals the cable went slack (tension ≤ 0: for the rigid rod or
    /// rigid links, where the model no longer holds; for elastic links, a link not pulling).
    /// Absent in documents from before it was reported.
    #[serde(default)]
    pub cable: CableOut,
}

/// Cable tension and slack intervals of a mission.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CableOut {
    /// Smallest tension over the mission (N): at the vehicle, or the least over elastic links.
    pub min_tension: f64,
    /// Total time with tension ≤ 0 (s).
    pub slack_time: f64,
    /// The slack intervals `[start, end]` (s), in order, at most 100.
    pub slack_intervals: Vec<[f64; 2]>,
}

/// Lower and upper bound per output `[x y z ψ θ φ α β]` (m, rad); `null` where that side is
/// unbounded.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BoundsOut {
    /// Lower bounds, 8 entries.
    pub lower: [Option<f64>; 8],
    /// Upper bounds, 8 entries.
    pub upper: [Option<f64>; 8],
}

impl BoundsOut {
    /// The document of per-output `(lo, hi)` bounds; infinite ends become `null`.
    pub fn new(bounds: &[Option<(f64, f64)>; 8]) -> Self {
        let side = |f: fn(&(f64, f64)) -> f64| bounds.map(|b| b.as_ref().map(f).filter(|v| v.is_finite()));
        Self { lower: side(|b| b.0), upper: side(|b| b.1) }
    }
}

/// How a mission ended: `{"kind": "completed"}`, or a failure kind with its message.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case", deny_unknown_fields)]
pub enum TerminationDoc {
    /// Ran the full duration.
    Completed,
    /// The plant could not be integrated further (the payload was lost, the attitude hit
    /// the Euler singularity, the state blew up).
    PlantError {
        /// What happened, and when.
        message: String,
    },
    /// The controller returned an error or a non-finite input.
    PolicyError {
        /// What happened, and when.
        message: String,
    },
    /// The vehicle was lost: a swing beyond π/2 or a position far outside the mission's box.
    Diverged {
        /// What happened, and when.
        message: String,
    },
}

/// Mission metrics (docs/model.md §6).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MetricsOut {
    /// Running cost `Σ (y−r)ᵀQ(y−r) + ΔuᵀRΔu` over controller samples.
    pub cost: f64,
    /// Largest swing magnitudes (rad).
    pub max_swing: SwingOut,
    /// Settling times (s); `null` if never settled (or the mission ended early).
    pub settling_time: SettlingOut,
    /// Overshoot of each position past its final reference (m, ≥ 0).
    pub overshoot: XyzOut,
    /// Output-bound violation.
    pub constraint_violation: ViolationOut,
    /// Input extremes.
    pub peaks: PeaksOut,
    /// Solver statistics.
    pub solver: SolverOut,
}

/// Largest |α| and |β| (rad).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SwingOut {
    /// max |α| (rad).
    pub alpha: f64,
    /// max |β| (rad).
    pub beta: f64,
}

/// Settling time per signal (s), `null` when not settled.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SettlingOut {
    /// x (s).
    pub x: Option<f64>,
    /// y (s).
    pub y: Option<f64>,
    /// z (s).
    pub z: Option<f64>,
    /// α below the swing threshold from this time on (s).
    pub alpha: Option<f64>,
    /// β below the swing threshold from this time on (s).
    pub beta: Option<f64>,
}

/// One number per position axis (m).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct XyzOut {
    /// x (m).
    pub x: f64,
    /// y (m).
    pub y: f64,
    /// z (m).
    pub z: f64,
}

/// How far the outputs left the mission's metric bounds.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ViolationOut {
    /// Largest single excess (m or rad).
    pub max: f64,
    /// Time integral of the summed excesses (m·s or rad·s).
    pub integral: f64,
}

/// Extremes of the applied inputs.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PeaksOut {
    /// Largest thrust u1 (N).
    pub thrust_max: f64,
    /// Smallest thrust u1 (N).
    pub thrust_min: f64,
    /// Largest |τ| per channel `[τψ τθ τφ]` (N·m).
    pub torque_max: [f64; 3],
}

/// What the controller reported about its solves.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SolverOut {
    /// Controller samples taken.
    pub samples: usize,
    /// How often each status occurred (`optimal`, `softened`, `saturated`, `infeasible`, …).
    pub status_counts: BTreeMap<String, usize>,
    /// Samples whose input was a fallback.
    pub failures: usize,
    /// Solver iterations per sample.
    pub iterations: IterationsOut,
    /// Step computation time per sample (µs).
    pub solve_time_us: SolveTimeOut,
}

/// Iterations per sample.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct IterationsOut {
    /// Mean.
    pub mean: f64,
    /// Most in one sample.
    pub max: u32,
}

/// Solve-time distribution (µs, nearest-rank percentiles).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SolveTimeOut {
    /// Median (µs).
    pub p50: f64,
    /// 99th percentile (µs).
    pub p99: f64,
    /// Longest (µs).
    pub max: f64,
    /// Mean (µs).
    pub mean: f64,
}

/// The trajectory, column by column; all lists have the same length.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrajectoryOut {
    /// Times (s).
    pub t: Vec<f64>,
    /// True outputs `[x y z ψ θ φ α β]` (m, rad), rows of 8.
    pub outputs: Vec<[f64; 8]>,
    /// Inputs held from each time on `[u1 τψ τθ τφ]` (N, N·m), rows of 4.
    pub inputs: Vec<[f64; 4]>,
    /// True states (docs/model.md §1 order), rows of 16.
    pub states: Vec<[f64; 16]>,
    /// References at each time, rows of 8.
    pub references: Vec<[f64; 8]>,
}

/// One controller sample.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SampleOut {
    /// Sample index from 0.
    pub k: usize,
    /// Sample time (s).
    pub t: f64,
    /// Input chosen `[u1 τψ τθ τφ]` (N, N·m).
    pub u: [f64; 4],
    /// Outputs the controller observed (with measurement noise).
    pub measured: [f64; 8],
    /// Status label.
    pub status: String,
    /// Step computation time (µs).
    pub solve_time_us: f64,
    /// Solver iterations.
    pub iterations: u32,
    /// Whether the input was a fallback.
    pub failed: bool,
    /// Which model's MPC design computed the input: 0 the controller's own cable, `k` the
    /// `k`-th further cable of its Kalman bank (`controller.kalman.cable_bank`). Absent in
    /// documents from before it was reported.
    #[serde(default)]
    pub model_in_use: usize,
    /// Per attitude axis `[ψ θ φ]`, the ratio the torque adaptation divided this sample's
    /// torques by (`controller.torque_adaptation`; ones without it, and in documents from
    /// before it was reported).
    #[serde(default = "unit_gain")]
    pub torque_gain: [f64; 3],
    /// The position sensor noise σ `[x y z]` (m) the controller had learnt from its residuals
    /// after this sample (`controller.kalman.estimate_noise`; zeros without it, before it has
    /// evidence, in calm air, and in documents from before it was reported).
    #[serde(default)]
    pub learnt_noise: [f64; 3],
}

/// The torque ratio of a controller that adapts none.
fn unit_gain() -> [f64; 3] {
    [1.0; 3]
}

impl From<&Termination> for TerminationDoc {
    fn from(t: &Termination) -> Self {
        match t {
            Termination::Completed => Self::Completed,
            Termination::PlantError(m) => Self::PlantError { message: m.clone() },
            Termination::PolicyError(m) => Self::PolicyError { message: m.clone() },
            Termination::Diverged(m) => Self::Diverged { message: m.clone() },
        }
    }
}

impl From<&Metrics> for MetricsOut {
    fn from(m: &Metrics) -> Self {
        let s = &m.solver;
        Self {
            cost: m.cost,
            max_swing: SwingOut { alpha: m.max_swing.alpha, beta: m.max_swing.beta },
            settling_time: SettlingOut {
                x: m.settling_time.x,
                y: m.settling_time.y,
                z: m.settling_time.z,
                alpha: m.settling_time.alpha,
                beta: m.settling_time.beta,
            },
            overshoot: XyzOut { x: m.overshoot.x, y: m.overshoot.y, z: m.overshoot.z },
            constraint_violation: ViolationOut {
                max: m.constraint_violation.max,
                integral: m.constraint_violation.integral,
            },
            peaks: PeaksOut {
                thrust_max: m.peaks.thrust_max,
                thrust_min: m.peaks.thrust_min,
                torque_max: m.peaks.torque_max,
            },
            solver: SolverOut {
                samples: s.samples,
                status_counts: s.status_counts.clone(),
                failures: s.failures,
                iterations: IterationsOut { mean: s.iterations_mean, max: s.iterations_max },
                solve_time_us: SolveTimeOut {
                    p50: s.solve_time_p50_us,
                    p99: s.solve_time_p99_us,
                    max: s.solve_time_max_us,
                    mean: s.solve_time_mean_us,
                },
            },
        }
    }
}

impl ResultDoc {
    /// The document of `result`, flown by `controller` with `estimator`.
    pub fn new(controller: ControllerKind, estimator: EstimatorKind, result: &MissionResult) -> Self {
        let tr = &result.trajectory;
        Self {
            controller: controller.name().to_string(),
            estimator: estimator.name().to_string(),
            termination: (&result.termination).into(),
            end_time: result.end_time,
            metrics: (&result.metrics).into(),
            trajectory: TrajectoryOut {
                t: tr.t.clone(),
                outputs: tr.outputs.iter().map(|v| (*v).into()).collect(),
                inputs: tr.inputs.iter().map(|v| (*v).into()).collect(),
                states: tr.states.iter().map(|v| (*v).into()).collect(),
                references: tr.references.iter().map(|v| (*v).into()).collect(),
            },
            samples: result
                .samples
                .iter()
                .map(|s| SampleOut {
                    k: s.k,
                    t: s.t,
                    u: s.u.into(),
                    measured: s.measured.into(),
                    status: s.info.status.to_string(),
                    solve_time_us: s.info.solve_time_us,
                    iterations: s.info.iterations,
                    failed: s.info.failed,
                    model_in_use: s.info.model,
                    torque_gain: s.info.torque_gain,
                    learnt_noise: s.info.learnt_noise,
                })
                .collect(),
            final_state: result.final_state.as_slice().to_vec(),
            bounds: BoundsOut::new(&result.output_bounds),
            cable: CableOut {
                min_tension: result.cable.min_tension,
                slack_time: result.cable.slack_time,
                slack_intervals: result
                    .cable
                    .slack_intervals
                    .iter()
                    .map(|&(a, b)| [a, b])
                    .collect(),
            },
        }
    }
}

/// Several results side by side, as `--compare` writes them: `{"results": [...]}`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CompareDoc {
    /// One document per controller, in the order flown.
    pub results: Vec<ResultDoc>,
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::model::{Input, Output, State};
    use crate::sim::{SampleRecord, Trajectory};

    pub(crate) fn fixture() -> MissionResult {
        let mut metrics = Metrics::default();
        metrics.settling_time.x = Some(2.5);
        metrics.solver.status_counts.insert("optimal".into(), 2);
        MissionResult {
            metrics,
            trajectory: Trajectory {
                t: vec![0.0, 0.01],
                states: vec![State::zeros(), State::from_element(0.5)],
                outputs: vec![Output::zeros(), Output::from_element(0.5)],
                inputs: vec![Input::new(4.214, 0.0, 0.0, 0.0), Input::new(5.0, 0.1, 0.0, 0.0)],
                references: vec![Output::from_element(1.0); 2],
            },
            samples: vec![SampleRecord {
                k: 0,
                t: 0.0,
                u: Input::new(5.0, 0.1, 0.0, 0.0),
                measured: Output::zeros(),
                info: crate::sim::StepInfo {
                    status: "optimal",
                    solve_time_us: 12.5,
                    iterations: 3,
                    failed: false,
                    model: 2,
                    torque_gain: [1.0, 1.25, 0.8],
                    learnt_noise: [0.004, 0.005, 0.0],
                },
            }],
            termination: Termination::PlantError("at t = 0.01 s: boom".into()),
            final_state: State::from_element(0.5),
            end_time: 0.01,
            cable: crate::sim::CableReport {
                min_tension: 0.29,
                slack_time: 0.0,
                slack_intervals: vec![],
            },
            output_bounds: [
                Some((0.0, 1.0)),
                None,
                Some((f64::NEG_INFINITY, 3.0)),
                None,
                None,
                None,
                None,
                None,
            ],
        }
    }

    #[test]
    fn json_has_the_documented_keys() {
        let doc = ResultDoc::new(ControllerKind::Lqr, EstimatorKind::FullState, &fixture());
        let v = serde_json::to_value(&doc).unwrap();
        assert_eq!(v["controller"], "lqr");
        assert_eq!(v["estimator"], "full-state");
        assert_eq!(v["termination"]["kind"], "plant-error");
        assert_eq!(v["termination"]["message"], "at t = 0.01 s: boom");
        assert_eq!(v["metrics"]["settling_time"]["x"], 2.5);
        assert!(v["metrics"]["settling_time"]["beta"].is_null());
        assert_eq!(v["metrics"]["solver"]["status_counts"]["optimal"], 2);
        for key in ["p50", "p99", "max", "mean"] {
            assert!(v["metrics"]["solver"]["solve_time_us"][key].is_number(), "{key}");
        }
        assert_eq!(v["trajectory"]["outputs"][1].as_array().unwrap().len(), 8);
        assert_eq!(v["trajectory"]["inputs"][1][0], 5.0);
        assert_eq!(v["trajectory"]["states"][0].as_array().unwrap().len(), 16);
        assert_eq!(v["samples"][0]["solve_time_us"], 12.5);
        assert_eq!(v["samples"][0]["status"], "optimal");
        assert_eq!(v["samples"][0]["model_in_use"], 2);
        assert_eq!(v["samples"][0]["torque_gain"], serde_json::json!([1.0, 1.25, 0.8]));
        assert_eq!(v["samples"][0]["learnt_noise"], serde_json::json!([0.004, 0.005, 0.0]));
        assert_eq!(v["bounds"]["lower"][0], 0.0);
        assert_eq!(v["bounds"]["upper"][0], 1.0);
        assert!(v["bounds"]["lower"][1].is_null() && v["bounds"]["upper"][1].is_null());
        assert!(v["bounds"]["lower"][2].is_null(), "an infinite end is null");
        assert_eq!(v["bounds"]["upper"][2], 3.0);
        let back: ResultDoc = serde_json::from_value(v.clone()).unwrap();
        assert_eq!(back, doc);
        let mut older = v;
        older["samples"][0].as_object_mut().unwrap().remove("model_in_use");
        older["samples"][0].as_object_mut().unwrap().remove("torque_gain");
        older["samples"][0].as_object_mut().unwrap().remove("learnt_noise");
        let back: ResultDoc = serde_json::from_value(older).unwrap();
        assert_eq!(back.samples[0].model_in_use, 0, "a document from before the field reads as the own model");
        assert_eq!(back.samples[0].torque_gain, [1.0; 3], "and as a controller that adapts no torque");
        assert_eq!(back.samples[0].learnt_noise, [0.0; 3], "that learnt no noise");
        let done = TerminationDoc::from(&Termination::Completed);
        assert_eq!(serde_json::to_value(done).unwrap(), serde_json::json!({"kind": "completed"}));
    }

}
