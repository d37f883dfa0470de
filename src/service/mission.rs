//! Missions and sweeps for every caller: a mission spec in, a controller built and flown, results out.
//!
//! Pure like the layers below it (no serde, no async runtime): the CLI and the transports decode
//! their own formats into a [`MissionSpec`] and call [`run_mission`], [`run_compare`] or
//! [`run_sweep`]. CPU-bound; an async caller runs these on a blocking thread.

use std::sync::Mutex;

use rayon::prelude::*;

use crate::model::FieldPath;
use crate::mpc::{nonlinear, BoundsPreview, Controller, MpcError, ControllerKind, ControllerPolicy, DesignCache, Settings};
use crate::sim::{self, Mission, MissionResult, Policy, SimError};

use super::ServiceError;

/// What to fly and with which controller.
///
/// The mission's metric weights (`mission.metrics.q`/`r`) are independent fields: callers that
/// want the running cost measured with the controller's own weights (the paper's `J_MPC`) set
/// them equal, as [`MissionSpec::paper`] and the mission JSON do by default.
#[derive(Debug, Clone, PartialEq)]
pub struct MissionSpec {
    /// The scenario: plant, initial state, timing, reference, disturbances, metrics.
    pub mission: Mission,
    /// The controller flying it (its `params` are its model; they may differ from the plant's).
    pub controller: Settings,
}

impl Default for MissionSpec {
    fn default() -> Self {
        Self::paper()
    }
}

impl MissionSpec {
    /// The paper scenario ([`Mission::paper`]) with the project's default controller
    /// ([`Settings::tuned`]), the metric weights following the controller's Q and R.
    pub fn paper() -> Self {
        let controller = Settings::tuned();
        let mut mission = Mission::paper();
        mission.metrics.q = controller.q;
        mission.metrics.r = controller.r;
        Self { mission, controller }
    }

    /// Checks the controller settings, then the mission against the controller's sampling
    /// time. The error names the field as a dotted path (`controller.ny`, `plant.cable_length`).
    pub fn validate(&self) -> Result<(), ServiceError> {
        self.controller.validate()?;
        self.mission.validate(self.controller.ts)?;
        self.check_schedule()?;
        Ok(())
    }

    /// Each knot of the bound schedule against the controller's bounds (only a bound the
    /// controller has can be moved; lower ≤ upper once combined), named
    /// `bounds_schedule.outputs[i].upper.alpha`, so that a schedule the controller would refuse
    /// mid-flight is refused before the mission starts.
    fn check_schedule(&self) -> Result<(), ServiceError> {
        let s = &self.mission.bounds_schedule;
        let knot = |kind: &'static str, i: usize, preview: BoundsPreview<'_>| {
            self.controller.check_bounds(&preview).map_err(|e| {
                // The knot's own path (the preview's is `bounds.outputs[0]…`), from the root.
                let field = e.field().replace_prefix(3, &FieldPath::new("bounds_schedule").key(kind).index(i));
                let (expected, got) = match e {
                    MpcError::Invalid { expected, got, .. } => (expected, got),
                    other => ("bounds the controller accepts".to_string(), other.to_string()),
                };
                ServiceError::Mission(SimError::InvalidField { field, expected, got })
            })
        };
        for (i, k) in s.outputs.iter().enumerate() {
            knot("outputs", i, BoundsPreview { outputs: std::slice::from_ref(&k.limits), ..BoundsPreview::default() })?;
        }
        for (i, k) in s.states.iter().enumerate() {
            knot("states", i, BoundsPreview { states: std::slice::from_ref(&k.limits), ..BoundsPreview::default() })?;
        }
        for (i, k) in s.inputs.iter().enumerate() {
            knot("inputs", i, BoundsPreview { inputs: std::slice::from_ref(&k.limits), ..BoundsPreview::default() })?;
        }
        Ok(())
    }

    /// The same scenario flown by another control law (everything else unchanged), except that
    /// the nonlinear law, continuous-time, keeps the sampling time only when it can run at it:
    /// otherwise it runs at [`nonlinear::DEFAULT_TS`] (rounded down to a multiple of the
    /// mission's `dt`), as it does when a mission names it without a `ts`.
    ///
    /// [`nonlinear::DEFAULT_TS`]: crate::mpc::nonlinear::DEFAULT_TS
    pub fn with_kind(&self, kind: ControllerKind) -> Self {
        let mut spec = self.clone();
        spec.controller.kind = kind;
        if kind == ControllerKind::Nonlinear && spec.controller.ts > nonlinear::DEFAULT_GAINS.max_ts() {
            let dt = spec.mission.dt;
            spec.controller.ts = dt * (nonlinear::DEFAULT_TS / dt + 1e-9).floor().max(1.0);
        }
        spec
    }
}

fn policy_for(spec: &MissionSpec, designs: Option<&DesignCache>) -> Result<ControllerPolicy, ServiceError> {
    spec.validate()?;
    let controller = match designs {
        Some(cache) => cache.controller(spec.controller.clone())?,
        None => Controller::new(spec.controller.clone())?,
    };
    Ok(ControllerPolicy::new(controller))
}

/// Builds the controller, wraps it as a simulator policy and flies the mission.
///
/// `Err` only for an invalid spec; a mission that ends early (plant or policy failure) is an
/// `Ok` whose `termination` says so.
pub fn run_mission(spec: &MissionSpec) -> Result<MissionResult, ServiceError> {
    let mut policy = policy_for(spec, None)?;
    Ok(sim::run(&spec.mission, &mut policy)?)
}

/// The control laws [`run_compare`] flies, in its order.
pub const COMPARED: [ControllerKind; 4] =
    [ControllerKind::Mpc, ControllerKind::MpcUnconstrained, ControllerKind::Lqr, ControllerKind::Nonlinear];

/// Flies the same scenario with the constrained MPC, the unconstrained MPC, LQR and the
/// nonlinear law (the spec's own `kind` is ignored; [`MissionSpec::with_kind`] says the
/// nonlinear law's rate), in parallel, results in [`COMPARED`] order.
///
/// Validates once up front, so an invalid spec is one error rather than three.
pub fn run_compare(spec: &MissionSpec) -> Result<Vec<(ControllerKind, MissionResult)>, ServiceError> {
    spec.validate()?;
    COMPARED.par_iter().map(|&kind| run_mission(&spec.with_kind(kind)).map(|r| (kind, r))).collect()
}

/// Flies many specs in parallel (rayon, via [`sim::sweep`]), results in input order. Each entry
/// is isolated: an invalid spec is that entry's `Err` (with its field), a panic becomes
/// [`SimError::Panicked`] for that index. `progress(done, total)` as in [`sim::sweep`].
/// Missions with equal controller settings share one design, built once.
pub fn run_sweep(
    specs: &[MissionSpec],
    progress: Option<&(dyn Fn(usize, usize) + Sync)>,
) -> Vec<Result<MissionResult, ServiceError>> {
    run_sweep_on(specs, progress, &sweep_designs(), &|r| r)
}

/// Bytes of designs a sweep keeps alive between its missions ([`DesignCache::keeping`]): a
/// grid over a few controller settings reuses each. The default design is well under 1 MiB, so
/// this keeps dozens of those, or one of the largest a server accepts
/// ([`DEFAULT_MAX_DESIGN_BYTES`](super::session::DEFAULT_MAX_DESIGN_BYTES)).
pub const SWEEP_DESIGN_BUDGET: usize = 64 << 20;

/// The design cache for one sweep: it keeps the most recently used designs, up to
/// [`SWEEP_DESIGN_BUDGET`] bytes, so the missions that follow one another on a worker build
/// each design once.
pub fn sweep_designs() -> DesignCache {
    DesignCache::keeping(SWEEP_DESIGN_BUDGET)
}

/// [`run_sweep`] keeping what `keep` says of each result as its mission finishes, with the
/// designs of `designs` (a sweep flown in chunks passes one cache to every chunk).
pub fn run_sweep_kept(
    specs: &[MissionSpec],
    progress: Option<&(dyn Fn(usize, usize) + Sync)>,
    designs: &DesignCache,
    keep: super::Keep,
) -> Vec<Result<MissionResult, ServiceError>> {
    run_sweep_on(specs, progress, designs, super::jobs::keeper(keep))
}

/// [`run_sweep`] with the designs of `designs` (a sweep run in chunks keeps one cache), each
/// result passed through `keep` in its worker ([`sim::sweep_with`]).
pub(crate) fn run_sweep_on(
    specs: &[MissionSpec],
    progress: Option<&(dyn Fn(usize, usize) + Sync)>,
    designs: &DesignCache,
    keep: &(dyn Fn(MissionResult) -> MissionResult + Sync),
) -> Vec<Result<MissionResult, ServiceError>> {
    // The sweep's factory can only return a SimError; the controller's own error (with its
    // field) is parked here per index and restored afterwards. One lock per slot, taken once.
    let setup_errors: Vec<Mutex<Option<ServiceError>>> = specs.iter().map(|_| Mutex::new(None)).collect();
    let results = sim::sweep_with(
        specs.len(),
        |i| {
            let spec = &specs[i];
            match policy_for(spec, Some(designs)) {
                Ok(policy) => Ok((spec.mission.clone(), Box::new(policy) as Box<dyn Policy + Send>)),
                Err(e) => {
                    let message = e.to_string();
                    *setup_errors[i].lock().unwrap_or_else(|p| p.into_inner()) = Some(e);
                    Err(SimError::Setup(message))
                }
            }
        },
        keep,
        progress,
    );
    results
        .into_iter()
        .zip(setup_errors)
        .map(|(r, slot)| {
            let parked = slot.into_inner().unwrap_or_else(|p| p.into_inner());
            r.map_err(|e| parked.unwrap_or(ServiceError::Mission(e)))
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mpc::EstimatorKind;

    #[test]
    fn a_sweep_keeps_dozens_of_default_designs_or_one_of_the_largest_a_server_accepts() {
        let default = Settings::tuned().design_bytes();
        assert!(SWEEP_DESIGN_BUDGET / default >= 32, "{default} bytes a design");
        assert!(default < 1 << 20, "the docs call it well under 1 MiB: {default} bytes");
        assert!(SWEEP_DESIGN_BUDGET >= crate::service::session::DEFAULT_MAX_DESIGN_BYTES);
        // Missions in turn on one thread build their design once.
        let designs = sweep_designs();
        for _ in 0..3 {
            drop(designs.controller(Settings::tuned()).unwrap());
            assert_eq!(designs.len(), 1);
        }
    }

    fn short(mut spec: MissionSpec) -> MissionSpec {
        spec.mission.duration = 1.0;
        spec
    }

    #[test]
    fn paper_spec_metrics_follow_the_controller_weights() {
        let spec = MissionSpec::paper();
        assert_eq!(spec.controller, Settings::tuned());
        assert_eq!(spec.mission.metrics.q, spec.controller.q);
        assert_eq!(spec.mission.metrics.r, spec.controller.r);
        spec.validate().unwrap();
    }

    #[test]
    fn errors_name_the_field_from_the_spec_root() {
        let mut spec = MissionSpec::paper();
        spec.controller.ny = 0;
        let e = run_mission(&spec).unwrap_err();
        assert_eq!(e.field(), "controller.ny");
        assert!(e.to_string().starts_with("controller.ny: expected 1 ..= 200"), "{e}");

        let mut spec = MissionSpec::paper();
        spec.controller.params.payload_mass = 0.0;
        assert_eq!(run_mission(&spec).unwrap_err().field(), "controller.params.payload_mass");

        let mut spec = MissionSpec::paper();
        spec.mission.plant.gravity = -9.8;
        assert_eq!(run_mission(&spec).unwrap_err().field(), "plant.gravity");

        let mut spec = MissionSpec::paper();
        spec.controller.ts = 0.1005;
        let e = run_mission(&spec).unwrap_err();
        assert_eq!(e.field(), "controller.ts");
        assert!(e.reason().contains("multiple of dt"), "{e}");
    }

    #[test]
    fn a_mission_flies_and_reports() {
        let mut spec = short(MissionSpec::paper());
        spec.controller.estimator = EstimatorKind::FullState;
        let r = run_mission(&spec).unwrap();
        assert!(r.termination.is_completed(), "{:?}", r.termination);
        assert_eq!(r.samples.len(), 10);
    }

    #[test]
    fn compare_runs_three_laws_in_order() {
        let spec = short(MissionSpec::paper());
        let results = run_compare(&spec).unwrap();
        let kinds: Vec<_> = results.iter().map(|(k, _)| *k).collect();
        assert_eq!(kinds, COMPARED);
        let mut bad = spec.clone();
        bad.controller.nu = 20;
        assert_eq!(run_compare(&bad).unwrap_err().field(), "controller.nu");
    }

    #[test]
    fn sweep_keeps_each_entry_isolated_and_named() {
        let good = short(MissionSpec::paper());
        let mut bad_controller = good.clone();
        bad_controller.controller.r[2] = 0.0;
        let mut bad_mission = good.clone();
        bad_mission.mission.dt = 0.0;
        let results = run_sweep(&[good, bad_controller, bad_mission], None);
        assert!(results[0].as_ref().unwrap().termination.is_completed());
        assert_eq!(results[1].as_ref().unwrap_err().field(), "controller.r.tau_theta");
        assert_eq!(results[2].as_ref().unwrap_err().field(), "dt");
    }
}
