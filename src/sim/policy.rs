//! The small interface between the simulator and whatever computes the inputs.

use crate::model::{Input, Output, State};

use super::Reference;

/// What the controller sees at a sample instant.
#[derive(Debug, Clone, Copy)]
pub struct Observation<'a> {
    /// Controller sample index, from 0.
    pub k: usize,
    /// Time of this sample (s).
    pub t: f64,
    /// Measured outputs (with measurement noise when the mission adds it).
    pub outputs: Output,
    /// Measured full state (with measurement noise on its output entries when the mission adds it).
    pub state: State,
    /// The mission's reference; a policy samples its own preview from it.
    pub reference: &'a Reference,
    /// The mission's bound schedule; a policy samples its own preview from it.
    pub bounds: &'a super::BoundSchedule,
}

/// Per-step report a policy gives back with its input, for the mission's solver metrics.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepInfo {
    /// Short status label (e.g. `optimal`, `softened`, `fallback-infeasible`).
    pub status: &'static str,
    /// Time spent computing this input (µs).
    pub solve_time_us: f64,
    /// Solver iterations (0 for closed-form laws).
    pub iterations: u32,
    /// Whether the status counts as a solver failure (the input is a fallback).
    pub failed: bool,
    /// Which of the policy's models computed the input: 0 for its own (and for a policy with
    /// one), `k` for its `k`-th further one (a controller that follows a bank of models).
    pub model: usize,
    /// Per attitude axis `[ψ θ φ]`, the ratio the policy divided its torques by because the
    /// vehicle answers them more strongly than its model (1 for a policy that adapts none).
    pub torque_gain: [f64; 3],
    /// The position sensor noise σ `[x y z]` (m) the policy has learnt from its measurements
    /// (zeros for a policy that learns none).
    pub learnt_noise: [f64; 3],
}

/// The input to hold until the next sample, and how it was obtained.
#[derive(Debug, Clone, PartialEq)]
pub struct Action {
    /// Absolute input `[u1 τψ τθ τφ]`.
    pub u: Input,
    /// Diagnostics for the metrics.
    pub info: StepInfo,
}

/// Anything that turns observations into inputs at a fixed sampling time.
pub trait Policy {
    /// Sampling time Ts (s) at which the simulator calls [`Policy::act`].
    fn sample_time(&self) -> f64;
    /// Computes the input for this sample. An `Err` ends the mission with that message.
    fn act(&mut self, obs: &Observation<'_>) -> Result<Action, String>;
}
