//! The mission loop: sample, ask the policy, hold its input over RK4 steps, record, measure.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::model::{self, Input, Output, State, NY};

use super::disturbance::{rk4_step_with_force, WindProcess};
use super::metrics::{Metrics, MetricsAccumulator};
use super::policy::{Observation, Policy};
use super::{Mission, SimError};

/// The plant trajectory, decimated by [`Mission::record_every`] (plus the last point).
/// All vectors have the same length.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Trajectory {
    /// Times (s).
    pub t: Vec<f64>,
    /// True plant states.
    pub states: Vec<State>,
    /// True (noise-free) outputs.
    pub outputs: Vec<Output>,
    /// Input held from this time on (at the last point: the last input applied; before any
    /// sample: the plant's hover input, the convention of `Δu_0`).
    pub inputs: Vec<Input>,
    /// Reference at this time.
    pub references: Vec<Output>,
}

impl Trajectory {
    fn with_capacity(n: usize) -> Self {
        Self {
            t: Vec::with_capacity(n),
            states: Vec::with_capacity(n),
            outputs: Vec::with_capacity(n),
            inputs: Vec::with_capacity(n),
            references: Vec::with_capacity(n),
        }
    }

    fn push(&mut self, t: f64, x: &State, u: &Input, r: Output) {
        self.t.push(t);
        self.states.push(*x);
        self.outputs.push(model::output(x));
        self.inputs.push(*u);
        self.references.push(r);
    }

    /// Number of recorded points.
    pub fn len(&self) -> usize {
        self.t.len()
    }

    /// Whether nothing was recorded.
    pub fn is_empty(&self) -> bool {
        self.t.is_empty()
    }
}

/// One controller sample.
#[derive(Debug, Clone, PartialEq)]
pub struct SampleRecord {
    /// Sample index from 0.
    pub k: usize,
    /// Sample time `k·Ts` (s).
    pub t: f64,
    /// Input the policy chose, held until the next sample.
    pub u: Input,
    /// Outputs the policy observed (with measurement noise).
    pub measured: Output,
    /// Status label the policy reported.
    pub status: &'static str,
    /// Reported computation time (µs).
    pub solve_time_us: f64,
    /// Reported solver iterations.
    pub iterations: u32,
    /// Whether the policy flagged this sample as a solver failure.
    pub failed: bool,
}

/// How a mission ended. Numerical trouble is an outcome, not an error, so sweeps can report it.
#[derive(Debug, Clone, PartialEq)]
pub enum Termination {
    /// Ran the full duration.
    Completed,
    /// The plant could not be integrated further (attitude singularity, non-finite state).
    PlantError(String),
    /// The policy returned an error or a non-finite input.
    PolicyError(String),
}

impl Termination {
    /// Whether the mission ran its full duration.
    pub fn is_completed(&self) -> bool {
        matches!(self, Termination::Completed)
    }
}

/// Everything a mission produced.
#[derive(Debug, Clone, PartialEq)]
pub struct MissionResult {
    /// Metrics over the fine trajectory (over the part that ran, if cut short).
    pub metrics: Metrics,
    /// Decimated trajectory.
    pub trajectory: Trajectory,
    /// One record per controller sample.
    pub samples: Vec<SampleRecord>,
    /// How it ended.
    pub termination: Termination,
    /// Last valid plant state.
    pub final_state: State,
    /// Time of the last valid plant state (s): the duration if completed.
    pub end_time: f64,
    /// The output bounds the violation metrics judged against (the mission's
    /// [`MetricsConfig::output_bounds`](crate::sim::MetricsConfig::output_bounds)), so a plot
    /// of the result can draw them.
    pub output_bounds: [Option<(f64, f64)>; NY],
}

/// Runs `mission` in closed loop with `policy`.
///
/// At each sample `t_k = k·Ts` the policy observes noisy outputs and state and returns an input,
/// held for `Ts/dt` RK4 steps of the plant (with the wind force, held over each step). The plant
/// runs `round(duration/dt)` steps; the last sample interval may be partial.
///
/// `Err` only for an invalid mission (see [`Mission::validate`]). A plant failure, a policy
/// error or a non-finite input ends the mission early with the matching [`Termination`] and
/// the partial result. Deterministic for a given [`Mission::seed`]: noise and gusts come from
/// two ChaCha8 streams of that seed, so turning one on does not change the other's draws.
pub fn run(mission: &Mission, policy: &mut dyn Policy) -> Result<MissionResult, SimError> {
    let plan = mission.plan(policy.sample_time())?;
    let p = &mission.plant;
    let dt = mission.dt;

    let mut noise_rng = ChaCha8Rng::seed_from_u64(mission.seed);
    noise_rng.set_stream(0);
    let mut wind_rng = ChaCha8Rng::seed_from_u64(mission.seed);
    wind_rng.set_stream(1);
    let mut wind = WindProcess::new(&mission.wind, dt, &mut wind_rng);

    let mut x = mission.initial_state;
    let hover = p.hover_input();
    let mut acc = MetricsAccumulator::new(&mission.metrics, &model::output(&x), &mission.reference.final_value(), hover);
    let mut trajectory = Trajectory::with_capacity(plan.steps / mission.record_every + 2);
    let mut samples = Vec::with_capacity(plan.steps.div_ceil(plan.steps_per_sample));
    let mut termination = Termination::Completed;
    let mut u = hover;
    let mut n = 0usize;
    let mut last_recorded = None;

    acc.push_point(0.0, &model::output(&x));
    'mission: for k in 0.. {
        if n >= plan.steps {
            break;
        }
        let t_k = n as f64 * dt;
        let (measured, measured_state) = mission.noise.measure(&x, &mut noise_rng);
        let obs = Observation { k, t: t_k, outputs: measured, state: measured_state, reference: &mission.reference };
        let action = match policy.act(&obs) {
            Ok(a) => a,
            Err(msg) => {
                termination = Termination::PolicyError(msg);
                break;
            }
        };
        if let Some(i) = action.u.iter().position(|v| !v.is_finite()) {
            termination = Termination::PolicyError(format!(
                "non-finite input at sample {k}: u[{i}] = {}",
                action.u[i]
            ));
            break;
        }
        u = action.u;
        acc.push_sample(&model::output(&x), &mission.reference.at(t_k), &u, &action.info);
        samples.push(SampleRecord {
            k,
            t: t_k,
            u,
            measured,
            status: action.info.status,
            solve_time_us: action.info.solve_time_us,
            iterations: action.info.iterations,
            failed: action.info.failed,
        });

        let end = (n + plan.steps_per_sample).min(plan.steps);
        while n < end {
            let t = n as f64 * dt;
            if n.is_multiple_of(mission.record_every) {
                trajectory.push(t, &x, &u, mission.reference.at(t));
                last_recorded = Some(n);
            }
            let next = match rk4_step_with_force(p, &x, &u, &wind.force(), dt) {
                Ok(next) => next,
                Err(e) => {
                    termination = Termination::PlantError(format!("at t = {t} s: {e}"));
                    break 'mission;
                }
            };
            if let Some(i) = next.iter().position(|v| !v.is_finite()) {
                termination = Termination::PlantError(format!(
                    "at t = {t} s: state entry {} ({}) became {}",
                    i,
                    model::STATE_NAMES[i],
                    next[i]
                ));
                break 'mission;
            }
            x = next;
            wind.advance(&mut wind_rng);
            n += 1;
            acc.push_point(n as f64 * dt, &model::output(&x));
        }
    }

    let end_time = n as f64 * dt;
    if last_recorded != Some(n) {
        trajectory.push(end_time, &x, &u, mission.reference.at(end_time));
    }
    Ok(MissionResult {
        metrics: acc.finish(termination.is_completed()),
        trajectory,
        samples,
        termination,
        final_state: x,
        end_time,
        output_bounds: mission.metrics.output_bounds,
    })
}
