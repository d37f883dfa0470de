//! The mission loop: sample, ask the policy, hold its input over RK4 steps, record, measure.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::model::{self, Input, Output, State, NY};

use super::disturbance::{
    cable_tension, derivative_with_forces, rk4_step_with_forces_from, DrydenProcess, WindProcess,
};
use super::chain::CablePlant;
use super::metrics::{Metrics, MetricsAccumulator};
use super::policy::{Observation, Policy, StepInfo};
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
    /// What the policy reported with the input (status, time, iterations, model, torque ratio).
    pub info: StepInfo,
}

/// How a mission ended. Numerical trouble is an outcome, not an error, so sweeps can report it.
#[derive(Debug, Clone, PartialEq)]
#[non_exhaustive]
pub enum Termination {
    /// Ran the full duration.
    Completed,
    /// The plant could not be integrated further (attitude singularity, non-finite state).
    PlantError(String),
    /// The policy returned an error or a non-finite input.
    PolicyError(String),
    /// The vehicle was lost: a swing angle beyond π/2 (the payload above the vehicle's
    /// horizon, far outside the model the controller linearizes), or a position more than
    /// [`Mission::divergence_margin`] outside the box spanned by the start and the final
    /// reference.
    Diverged(String),
}

impl Termination {
    /// Whether the mission ran its full duration.
    pub fn is_completed(&self) -> bool {
        matches!(self, Termination::Completed)
    }
}

/// Where the cable went slack. For the rigid rod and rigid links, the tension the model implies
/// at the vehicle went to zero or below (a real cable would be slack there, while the model's
/// rod pushes); for elastic links, some link was not stretched and pulled with no force.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct CableReport {
    /// Smallest tension over the mission (N): at the vehicle, or for elastic links the least
    /// over the links; the hanging payload alone gives `m g`.
    pub min_tension: f64,
    /// Total time with tension ≤ 0 (s).
    pub slack_time: f64,
    /// The intervals `[start, end]` (s) with tension ≤ 0, in order (at most 100 are listed).
    pub slack_intervals: Vec<(f64, f64)>,
}

/// Most slack intervals a [`CableReport`] lists.
const MAX_SLACK_INTERVALS: usize = 100;

/// Why a state is outside what the mission accepts as flying, if it is.
fn divergence(x: &State, lo: &[f64; 3], hi: &[f64; 3]) -> Option<String> {
    let half_pi = std::f64::consts::FRAC_PI_2;
    for (i, name) in [(12, "alpha"), (14, "beta")] {
        if x[i].abs() > half_pi {
            return Some(format!("swing {name} = {:.3} rad is beyond π/2", x[i]));
        }
    }
    for (axis, name) in ["x", "y", "z"].into_iter().enumerate() {
        let v = x[2 * axis];
        if v < lo[axis] || v > hi[axis] {
            return Some(format!(
                "position {name} = {v:.3} m left the box [{:.1}, {:.1}] m",
                lo[axis], hi[axis]
            ));
        }
    }
    None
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
    /// Cable tension and slack intervals.
    pub cable: CableReport,
}

/// Runs `mission` in closed loop with `policy`.
///
/// At each sample `t_k = k·Ts` the policy observes noisy outputs and state and returns an input,
/// held for `Ts/dt` RK4 steps of the plant (with the wind forces, held over each step; through
/// the actuator lags when the mission has them). The trajectory records the commanded input.
/// A state beyond what the mission accepts as flying ends it as [`Termination::Diverged`]. The plant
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
    // Turbulence has a stream of its own, so turning it on changes no other draw.
    let mut turbulence_rng = ChaCha8Rng::seed_from_u64(mission.seed);
    turbulence_rng.set_stream(2);
    let mut turbulence = DrydenProcess::new(&mission.wind.dryden, dt, &mut turbulence_rng);

    let mut x = mission.initial_state;
    // A flexible cable: the chain plant, starting straight along the initial cable.
    let chain = CablePlant::new(p, &mission.cable);
    let mut chain_state = chain.as_ref().map(|c| c.from_rigid(&x));
    let hover = p.hover_input();
    // The divergence box: the start and the final reference, widened by the margin.
    let goal = mission.reference.final_value();
    let (mut box_lo, mut box_hi) = ([0.0; 3], [0.0; 3]);
    for axis in 0..3 {
        let (a, b) = (x[2 * axis], goal[axis]);
        box_lo[axis] = a.min(b) - mission.divergence_margin;
        box_hi[axis] = a.max(b) + mission.divergence_margin;
    }
    // Actuator lag: per integration step, the exact decay of each first-order lag and the
    // fraction of the starting offset present on average over the step (the input held for
    // that step is the lag's exact mean, so the hold adds no first-order error).
    let lag_decay: [f64; crate::model::NU] = std::array::from_fn(|i| {
        if mission.actuator_lag[i] > 0.0 {
            (-dt / mission.actuator_lag[i]).exp()
        } else {
            0.0
        }
    });
    let lag_mean: [f64; crate::model::NU] = std::array::from_fn(|i| {
        let tau = mission.actuator_lag[i];
        if tau > 0.0 {
            tau / dt * (1.0 - lag_decay[i])
        } else {
            0.0
        }
    });
    // The actuators' output at the start of the step, and what the plant gets over it.
    let mut act = hover;
    let mut u_act = hover;
    let mut cable = CableReport {
        min_tension: f64::INFINITY,
        ..CableReport::default()
    };
    let mut slack_since: Option<f64> = None;
    let mut acc = MetricsAccumulator::new(
        &mission.metrics,
        &model::output(&x),
        &mission.reference.final_value(),
        hover,
    );
    let mut trajectory = Trajectory::with_capacity(plan.steps / mission.record_every + 2);
    let mut samples = Vec::with_capacity(plan.steps.div_ceil(plan.steps_per_sample));
    let mut termination = Termination::Completed;
    let mut u = hover;
    let mut n = 0usize;
    let mut last_recorded = None;

    let scheduled = !mission.bounds_schedule.outputs.is_empty();
    if scheduled {
        acc.set_output_bounds(mission.bounds_schedule.judged(0.0, &mission.metrics.output_bounds));
    }
    acc.push_point(0.0, &model::output(&x));
    'mission: for k in 0.. {
        if n >= plan.steps {
            break;
        }
        let t_k = n as f64 * dt;
        let (measured, measured_state) = mission.noise.measure(&x, &mut noise_rng);
        let obs = Observation {
            k,
            t: t_k,
            outputs: measured,
            state: measured_state,
            reference: &mission.reference,
            bounds: &mission.bounds_schedule,
        };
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
            info: action.info,
        });

        let end = (n + plan.steps_per_sample).min(plan.steps);
        while n < end {
            let t = n as f64 * dt;
            if n.is_multiple_of(mission.record_every) {
                trajectory.push(t, &x, &u, mission.reference.at(t));
                last_recorded = Some(n);
            }
            for i in 0..crate::model::NU {
                u_act[i] = u[i] + (act[i] - u[i]) * lag_mean[i];
                act[i] = u[i] + (act[i] - u[i]) * lag_decay[i];
            }
            let forces = wind.forces_at(p, &x, t, &turbulence.velocity());
            let stepped = match (&chain, chain_state.as_mut()) {
                // The chain plant: its own RK4 step, observed as the vehicle and the chord.
                (Some(ch), Some(s)) => ch.step(s, &u_act, &forces, dt).map(|(next, tension)| {
                    *s = next;
                    (ch.observe(s), tension)
                }),
                // The first RK4 stage also gives the cable tension at the start of the step.
                _ => derivative_with_forces(p, &x, &u_act, &forces).and_then(|k1| {
                    let tension = cable_tension(p, &x, &k1, &forces.payload);
                    rk4_step_with_forces_from(p, &x, &u_act, &forces, dt, &k1).map(|next| (next, tension))
                }),
            };
            let (next, tension) = match stepped {
                Ok(s) => s,
                Err(e) => {
                    termination = Termination::PlantError(format!("at t = {t} s: {e}"));
                    break 'mission;
                }
            };
            cable.min_tension = cable.min_tension.min(tension);
            match (tension <= 0.0, slack_since) {
                (true, None) => slack_since = Some(t),
                (false, Some(t0)) => {
                    close_slack(&mut cable, t0, t);
                    slack_since = None;
                }
                _ => {}
            }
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
            turbulence.advance(&mut turbulence_rng);
            n += 1;
            if scheduled {
                acc.set_output_bounds(mission.bounds_schedule.judged(n as f64 * dt, &mission.metrics.output_bounds));
            }
            acc.push_point(n as f64 * dt, &model::output(&x));
            if let Some(why) = divergence(&x, &box_lo, &box_hi) {
                termination =
                    Termination::Diverged(format!("at t = {:.3} s: {why}", n as f64 * dt));
                break 'mission;
            }
        }
    }

    let end_time = n as f64 * dt;
    if let Some(t0) = slack_since {
        close_slack(&mut cable, t0, end_time);
    }
    if !cable.min_tension.is_finite() {
        cable.min_tension = 0.0;
    }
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
        cable,
    })
}

fn close_slack(cable: &mut CableReport, t0: f64, t1: f64) {
    cable.slack_time += t1 - t0;
    if cable.slack_intervals.len() < MAX_SLACK_INTERVALS {
        cable.slack_intervals.push((t0, t1));
    }
}
