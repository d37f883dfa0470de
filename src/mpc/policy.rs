//! Runs a controller inside a simulated mission: `mpc::Controller` as a `sim::Policy`.

//!
//! The one place where the controller meets the simulator's interface (`sim` knows nothing of
//! `mpc`): what a library user flies a mission with (`sim::run(&mission, &mut policy)`).

use super::{Controller, Measurement, ReferenceInput};
use crate::model::Output;
use crate::sim::{Action, Observation, Policy, StepInfo};

/// A controller seen by the simulator: samples the reference preview over the controller's
/// horizon and passes the full state only when its estimator uses it.
#[derive(Debug)]
pub struct ControllerPolicy {
    controller: Controller,
    preview: Vec<Output>,
}

impl ControllerPolicy {
    /// Wraps a controller.
    pub fn new(controller: Controller) -> Self {
        let ny = controller.settings().ny;
        Self { controller, preview: Vec::with_capacity(ny) }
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
        let m = Measurement {
            outputs: obs.outputs,
            state: self.controller.needs_state().then_some(obs.state),
            reference: ReferenceInput::Preview(&self.preview),
        };
        let out = self.controller.step(&m).map_err(|e| e.to_string())?;
        Ok(Action {
            u: out.u,
            info: StepInfo {
                status: out.status.label(),
                solve_time_us: out.diagnostics.solve_time_us,
                iterations: out.diagnostics.iterations,
                failed: out.status.is_fallback(),
            },
        })
    }
}
