//! Settings built field by field on a preset and checked once, in `build()`.
//!
//! The pattern of Clarabel's `DefaultSettingsBuilder`: start from [`Preset::Tuned`] or
//! [`Preset::Paper`], set what differs, and [`SettingsBuilder::build`] validates the whole.
//! The few links between fields live here, so every front end (the mission JSON, gRPC, a
//! library user) gets them the same way:
//!
//! - the preset's input bounds follow the model parameters (a heavier payload needs more
//!   thrust headroom), unless the input bounds are set;
//! - a bounds change replaces only the sides it gives ([`BoundsPatch`]);
//! - scenario factors of 1 and 1 are the nominal model itself: no second model;
//! - the preset's assumed rotor lag ([`DEFAULT_ASSUMED_LAG`]) goes with the offset-free Kalman
//!   filter: with another estimator it is dropped, unless the lag is set;
//! - the preset's torque adaptation ([`DEFAULT_TORQUE_ADAPTATION`]) is dropped with the
//!   paper's independent model (measured worse there), unless it is set.
//!
//! [`DEFAULT_TORQUE_ADAPTATION`]: super::DEFAULT_TORQUE_ADAPTATION
//! [`DEFAULT_ASSUMED_LAG`]: super::DEFAULT_ASSUMED_LAG

use crate::model::{names, Coefficients, Params, NU, NX, NY};

use super::settings::{
    default_input_bounds, Bounds, ControllerKind, EstimatorKind, KalmanSettings, MpcError, Scenario, Settings,
    SoftPenalty, SolverKind, TorqueAdaptation,
};

/// The settings a builder starts from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
#[non_exhaustive]
pub enum Preset {
    /// [`Settings::tuned`], the project's default.
    #[default]
    Tuned,
    /// [`Settings::paper`], the paper's tuning and estimator.
    Paper,
}

names!(Preset { Tuned => "tuned", Paper => "paper" });

impl From<Preset> for Settings {
    fn from(p: Preset) -> Self {
        match p {
            Preset::Tuned => Settings::tuned(),
            Preset::Paper => Settings::paper(),
        }
    }
}

/// A change to one constraint kind's bounds: the sides given replace the current ones
/// (an infinite entry is "unbounded on that side"), the others stay.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct BoundsPatch<const N: usize> {
    /// New lower bounds.
    pub lower: Option<[f64; N]>,
    /// New upper bounds.
    pub upper: Option<[f64; N]>,
    /// Soft (slack with an exact penalty) or hard.
    pub soft: Option<bool>,
}

impl<const N: usize> BoundsPatch<N> {
    fn apply(&self, b: &mut Bounds<N>) {
        if let Some(lower) = self.lower {
            b.lower = lower;
        }
        if let Some(upper) = self.upper {
            b.upper = upper;
        }
        if let Some(soft) = self.soft {
            b.soft = soft;
        }
    }

    /// The side a conflict in these bounds is told against: the one this patch gave (the
    /// lower when it gave both or neither).
    fn side(&self) -> &'static str {
        if self.lower.is_none() && self.upper.is_some() {
            "upper"
        } else {
            "lower"
        }
    }
}

/// Builds [`Settings`]; see the module docs. Every setter replaces that field; [`build`]
/// checks the result ([`Settings::validate`]) and names the field at fault.
///
/// [`build`]: SettingsBuilder::build
#[derive(Debug, Clone)]
#[must_use]
pub struct SettingsBuilder {
    settings: Settings,
    inputs_given: bool,
    ts_given: bool,
    lag_given: bool,
    adaptation_given: bool,
    /// The side each constraint kind's last patch gave (outputs, states, inputs, rates).
    sides: [&'static str; 4],
}

impl Default for SettingsBuilder {
    fn default() -> Self {
        Self::new(Preset::default())
    }
}

impl Settings {
    /// A builder starting from `preset`.
    pub fn builder(preset: Preset) -> SettingsBuilder {
        SettingsBuilder::new(preset)
    }
}

impl SettingsBuilder {
    /// Starts from `preset`.
    pub fn new(preset: Preset) -> Self {
        Self { settings: preset.into(), inputs_given: false, ts_given: false, lag_given: false, adaptation_given: false, sides: ["lower"; 4] }
    }

    /// The controller's model parameters. Unless the input bounds are set, they become the
    /// preset's at these parameters ([`default_input_bounds`]).
    pub fn params(mut self, params: Params) -> Self {
        self.settings.params = params;
        if !self.inputs_given {
            self.settings.constraints.inputs = default_input_bounds(&params);
        }
        self
    }

    /// Control law. The nonlinear law runs at [`nonlinear::DEFAULT_TS`] unless
    /// [`ts`](Self::ts) is set: it is continuous-time, and the presets' 0.1 s is too long for it.
    ///
    /// [`nonlinear::DEFAULT_TS`]: super::nonlinear::DEFAULT_TS
    pub fn kind(mut self, kind: ControllerKind) -> Self {
        self.settings.kind = kind;
        self
    }

    /// Estimator.
    pub fn estimator(mut self, estimator: EstimatorKind) -> Self {
        self.settings.estimator = estimator;
        self
    }

    /// QP path.
    pub fn solver(mut self, solver: SolverKind) -> Self {
        self.settings.solver = solver;
        self
    }

    /// Linear-model coefficients.
    pub fn coefficients(mut self, coefficients: Coefficients) -> Self {
        self.settings.coefficients = coefficients;
        self
    }

    /// Sampling time (s).
    pub fn ts(mut self, ts: f64) -> Self {
        self.settings.ts = ts;
        self.ts_given = true;
        self
    }

    /// Prediction horizon (steps).
    pub fn ny(mut self, ny: usize) -> Self {
        self.settings.ny = ny;
        self
    }

    /// Control horizon (steps).
    pub fn nu(mut self, nu: usize) -> Self {
        self.settings.nu = nu;
        self
    }

    /// Output weights.
    pub fn q(mut self, q: [f64; NY]) -> Self {
        self.settings.q = q;
        self
    }

    /// Input-move weights.
    pub fn r(mut self, r: [f64; NU]) -> Self {
        self.settings.r = r;
        self
    }

    /// Output-bound tightening fractions.
    pub fn tightening(mut self, tightening: [f64; NY]) -> Self {
        self.settings.tightening = tightening;
        self
    }

    /// Modelled actuator lag time constants (s); once set, kept whatever the estimator.
    pub fn actuator_lag(mut self, lag: [f64; NU]) -> Self {
        self.settings.actuator_lag = lag;
        self.lag_given = true;
        self
    }

    /// The torque adaptation (`None`: off); once set, kept whatever the estimator.
    pub fn torque_adaptation(mut self, adaptation: Option<TorqueAdaptation>) -> Self {
        self.settings.torque_adaptation = adaptation;
        self.adaptation_given = true;
        self
    }

    /// Changes the output bounds.
    pub fn output_bounds(mut self, patch: BoundsPatch<NY>) -> Self {
        patch.apply(&mut self.settings.constraints.outputs);
        self.sides[0] = patch.side();
        self
    }

    /// Changes the state bounds.
    pub fn state_bounds(mut self, patch: BoundsPatch<NX>) -> Self {
        patch.apply(&mut self.settings.constraints.states);
        self.sides[1] = patch.side();
        self
    }

    /// Changes the input bounds; from here on they no longer follow [`Self::params`].
    pub fn input_bounds(mut self, patch: BoundsPatch<NU>) -> Self {
        patch.apply(&mut self.settings.constraints.inputs);
        self.sides[2] = patch.side();
        self.inputs_given = true;
        self
    }

    /// Changes the input-move bounds.
    pub fn rate_bounds(mut self, patch: BoundsPatch<NU>) -> Self {
        patch.apply(&mut self.settings.constraints.rates);
        self.sides[3] = patch.side();
        self
    }

    /// Changes the soft-constraint penalty in place.
    pub fn penalty(mut self, change: impl FnOnce(&mut SoftPenalty)) -> Self {
        change(&mut self.settings.penalty);
        self
    }

    /// Changes the Kalman design in place.
    pub fn kalman(mut self, change: impl FnOnce(&mut KalmanSettings)) -> Self {
        change(&mut self.settings.kalman);
        self
    }

    /// The swing-bound scenario's factors on cable length and payload mass; a factor not
    /// given keeps the current one (1 where there is no scenario). 1 and 1 remove it.
    pub fn scenario(mut self, cable_length: Option<f64>, payload_mass: Option<f64>) -> Self {
        let base = self.settings.scenario.unwrap_or(Scenario { cable_length: 1.0, payload_mass: 1.0 });
        let sc = Scenario {
            cable_length: cable_length.unwrap_or(base.cable_length),
            payload_mass: payload_mass.unwrap_or(base.payload_mass),
        };
        self.settings.scenario = (sc.cable_length != 1.0 || sc.payload_mass != 1.0).then_some(sc);
        self
    }

    /// Iteration limit of the QP solver.
    pub fn max_iter(mut self, max_iter: u32) -> Self {
        self.settings.max_iter = max_iter;
        self
    }

    /// Clip the baselines' inputs to the input bounds.
    pub fn saturate_baselines(mut self, saturate: bool) -> Self {
        self.settings.saturate_baselines = saturate;
        self
    }

    /// The settings, checked. A bound whose lower side is above its upper is named by the side
    /// its patch gave (`constraints.outputs.upper.alpha` when only the upper side was given).
    pub fn build(mut self) -> Result<Settings, MpcError> {
        if self.settings.kind == ControllerKind::Nonlinear && !self.ts_given {
            self.settings.ts = super::nonlinear::DEFAULT_TS;
        }
        if !self.lag_given && !self.settings.offset_free() {
            self.settings.actuator_lag = [0.0; NU];
        }
        if !self.adaptation_given && self.settings.estimator == EstimatorKind::IndependentModel {
            self.settings.torque_adaptation = None;
        }
        self.settings.validate_naming(self.sides)?;
        Ok(self.settings)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_builder_with_nothing_set_is_its_preset() {
        assert_eq!(Settings::builder(Preset::Tuned).build().unwrap(), Settings::tuned());
        assert_eq!(Settings::builder(Preset::Paper).build().unwrap(), Settings::paper());
        assert_eq!("paper".parse::<Preset>().unwrap(), Preset::Paper);
        assert_eq!(Preset::Tuned.to_string(), "tuned");
    }

    #[test]
    fn the_input_bounds_follow_the_parameters_until_they_are_set() {
        let heavy = Params { payload_mass: 1.0, ..Params::default() };
        let s = Settings::builder(Preset::Tuned).params(heavy).build().unwrap();
        assert_eq!(s.constraints.inputs, default_input_bounds(&heavy));
        assert!(s.constraints.inputs.upper[0] > Settings::tuned().constraints.inputs.upper[0]);
        let set = BoundsPatch { upper: Some([9.0, 1.0, 1.0, 1.0]), ..BoundsPatch::default() };
        let s = Settings::builder(Preset::Tuned).input_bounds(set).params(heavy).build().unwrap();
        assert_eq!(s.constraints.inputs.upper, [9.0, 1.0, 1.0, 1.0]);
        assert_eq!(s.constraints.inputs.lower, Settings::tuned().constraints.inputs.lower, "the side not given stays");
    }

    #[test]
    fn build_validates_and_names_the_field() {
        let e = Settings::builder(Preset::Paper).nu(11).build().unwrap_err();
        assert_eq!(e.field(), "nu");
        let e = Settings::builder(Preset::Tuned).q([1.0, 1.0, -1.0, 1.0, 1.0, 1.0, 1.0, 1.0]).build().unwrap_err();
        assert_eq!(e.field(), "q.z");
        let mut upper = Settings::tuned().constraints.outputs.upper;
        upper[6] = -0.2;
        let e = Settings::builder(Preset::Tuned)
            .output_bounds(BoundsPatch { upper: Some(upper), ..BoundsPatch::default() })
            .build()
            .unwrap_err();
        assert_eq!(e.field(), "constraints.outputs.upper.alpha", "named by the side given");
        let mut lower = Settings::tuned().constraints.outputs.lower;
        lower[6] = 0.2;
        let e = Settings::builder(Preset::Tuned)
            .output_bounds(BoundsPatch { lower: Some(lower), ..BoundsPatch::default() })
            .build()
            .unwrap_err();
        assert_eq!(e.field(), "constraints.outputs.lower.alpha");
    }

    #[test]
    fn the_assumed_lag_goes_with_the_offset_free_filter_unless_set() {
        let lag = [super::super::DEFAULT_ASSUMED_LAG; NU];
        assert_eq!(Settings::tuned().actuator_lag, lag);
        assert_eq!(Settings::paper().actuator_lag, [0.0; NU], "the paper's rotors act at once");
        for e in [EstimatorKind::FullState, EstimatorKind::IndependentModel] {
            let s = Settings::builder(Preset::Tuned).estimator(e).build().unwrap();
            assert_eq!(s.actuator_lag, [0.0; NU], "{e:?}");
            let s = Settings::builder(Preset::Tuned).actuator_lag(lag).estimator(e).build().unwrap();
            assert_eq!(s.actuator_lag, lag, "{e:?}: a lag that was set is kept");
        }
        let s = Settings::builder(Preset::Tuned).kalman(|k| k.disturbance_states = false).build().unwrap();
        assert_eq!(s.actuator_lag, [0.0; NU], "a Kalman filter that is not offset-free");
        let s = Settings::builder(Preset::Tuned).estimator(EstimatorKind::Kalman).build().unwrap();
        assert_eq!(s.actuator_lag, lag);
        let s = Settings::builder(Preset::Paper).estimator(EstimatorKind::Kalman).build().unwrap();
        assert_eq!(s.actuator_lag, [0.0; NU], "the paper preset assumes none");
    }

    #[test]
    fn the_nonlinear_law_runs_at_its_own_rate_unless_told() {
        let s = Settings::builder(Preset::Tuned).kind(ControllerKind::Nonlinear).build().unwrap();
        assert_eq!(s.ts, super::super::nonlinear::DEFAULT_TS);
        let s = Settings::builder(Preset::Tuned).ts(0.005).kind(ControllerKind::Nonlinear).build().unwrap();
        assert_eq!(s.ts, 0.005, "a given ts is kept, in either order");
        let e = Settings::builder(Preset::Tuned).kind(ControllerKind::Nonlinear).ts(0.1).build().unwrap_err();
        assert_eq!(e.field(), "ts");
        assert!(e.to_string().contains("nonlinear law"), "{e}");
        assert_eq!(Settings::builder(Preset::Tuned).kind(ControllerKind::Lqr).build().unwrap().ts, 0.1);
    }

    #[test]
    fn scenario_factors_of_one_remove_the_second_model() {
        let s = Settings::builder(Preset::Tuned).scenario(Some(1.0), None).build().unwrap();
        assert_eq!(s.scenario, None);
        let s = Settings::builder(Preset::Paper).scenario(None, Some(2.0)).build().unwrap();
        assert_eq!(s.scenario, Some(Scenario { cable_length: 1.0, payload_mass: 2.0 }));
    }
}
