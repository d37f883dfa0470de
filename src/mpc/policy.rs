//! Runs a controller inside a simulated mission: `mpc::Controller` as a `sim::Policy`.

//!
//! The one place where the controller meets the simulator's interface (`sim` knows nothing of
//! `mpc`): what a library user flies a mission with (`sim::run(&mission, &mut policy)`).

use super::{BoundsPreview, Controller, Measurement, ReferenceInput};
use crate::model::{BoundValues, Output, NU, NX, NY};
use crate::sim::{Action, Observation, Policy, StepInfo};

/// A controller seen by the simulator: samples the reference preview over the controller's
/// horizon and passes the full state only when its estimator uses it.
#[derive(Debug)]
pub struct ControllerPolicy {
    controller: Controller,
    preview: Vec<Output>,
    outputs: Vec<BoundValues<NY>>,
    states: Vec<BoundValues<NX>>,
    inputs: Vec<BoundValues<NU>>,
}

impl ControllerPolicy {
    /// Wraps a controller.
    pub fn new(controller: Controller) -> Self {
        let ny = controller.settings().ny;
        Self { controller, preview: Vec::with_capacity(ny), outputs: Vec::new(), states: Vec::new(), inputs: Vec::new() }
    }

    /// The wrapped controller.
    pub fn controller(&self) -> &Controller {
        &self.controller
    }
}

impl Policy for ControllerPolicy {
    fn sample_time(&self) -> f64 {
        self.controller.settings().ts
    }

    fn act(&mut self, obs: &Observation<'_>) -> Result<Action, String> {
        let ts = self.controller.settings().ts;
        let ny = self.controller.settings().ny;
        self.preview.clear();
        self.preview.extend((1..=ny).map(|i| obs.reference.at(obs.t + i as f64 * ts)));
        // The bound schedule over the horizon, sampled as the reference is: outputs and
        // states at k+1 … k+ny, inputs at k … k+nu−1.
        let schedule = obs.bounds;
        let at = |i: usize| obs.t + i as f64 * ts;
        self.outputs.clear();
        if !schedule.outputs.is_empty() {
            self.outputs.extend((1..=ny).map(|i| schedule.outputs_at(at(i))));
        }
        self.states.clear();
        if !schedule.states.is_empty() {
            self.states.extend((1..=ny).map(|i| schedule.states_at(at(i))));
        }
        self.inputs.clear();
        if !schedule.inputs.is_empty() {
            self.inputs.extend((0..self.controller.settings().nu).map(|i| schedule.inputs_at(at(i))));
        }
        let m = Measurement {
            outputs: obs.outputs,
            state: self.controller.needs_state().then_some(obs.state),
            reference: ReferenceInput::Preview(&self.preview),
            bounds: (!schedule.is_empty()).then_some(BoundsPreview {
                outputs: &self.outputs,
                states: &self.states,
                inputs: &self.inputs,
            }),
        };
        let out = self.controller.step(&m).map_err(|e| e.to_string())?;
        Ok(Action {
            u: out.u,
            info: StepInfo {
                status: out.status.label(),
                solve_time_us: out.diagnostics.solve_time_us,
                iterations: out.diagnostics.iterations,
                failed: out.status.is_fallback(),
                model: out.diagnostics.model_in_use,
                torque_gain: out.diagnostics.torque_gain,
                learnt_noise: out.diagnostics.learnt_noise,
            },
        })
    }
}
