//! Controller behaviour: reference values, estimator exactness, soft = hard, statuses, errors.

use super::*;
use crate::model::{Input, LinearModel, Output, State, NY};

use crate::reference_data::paper_vectors as reference_json;

fn setpoint() -> Output {
    Output::from_column_slice(&[1.0, 2.0, 3.0, 0.0, 0.0, 0.0, 0.0, 0.0])
}

/// The `tuned` preset on instant rotors (no assumed lag), for tests that fly a plant without
/// lag against the model it is, and compare to the last bit or to full-state feedback: the
/// preset's assumed lag is a robustness margin, and its own tests are the `lag` ones.
fn tuned_instant() -> Settings {
    let mut s = Settings::tuned();
    s.actuator_lag = [0.0; crate::model::NU];
    s
}

/// One step of the discrete linear plant in deviation coordinates.
fn linear_plant(model: &LinearModel, x: &State, u: &Input, u_eq: &Input) -> State {
    model.a * x + model.b * (u - u_eq)
}

fn step(c: &mut Controller, y: Output, x: Option<State>) -> ControlOutput {
    c.step(&Measurement { outputs: y, state: x, reference: ReferenceInput::Setpoint(setpoint()), bounds: None }).unwrap()
}

#[test]
fn unconstrained_law_on_the_linear_plant_matches_the_reference_inputs() {
    let reference = reference_json();
    let want = reference["unconstrained_linear_plant_inputs"]["u"].as_array().unwrap();
    let mut s = Settings::paper();
    s.kind = ControllerKind::MpcUnconstrained;
    s.saturate_baselines = false;
    s.estimator = EstimatorKind::IndependentModel;
    let mut c = Controller::new(s).unwrap();
    let model = c.model().clone();
    let u_eq = c.previous_input();
    let mut x = State::zeros();
    for (k, row) in want.iter().enumerate() {
        let out = step(&mut c, model.c * x, None);
        for (i, w) in row.as_array().unwrap().iter().enumerate() {
            let w = w.as_f64().unwrap();
            assert!((out.u[i] - w).abs() <= 1e-9 * w.abs().max(1e-3), "u[{k}][{i}] = {}, want {w}", out.u[i]);
        }
        x = linear_plant(&model, &x, &out.u, &u_eq);
    }
}

#[test]
fn independent_model_predicts_a_linear_plant_exactly() {
    let mut s = Settings::paper();
    s.estimator = EstimatorKind::IndependentModel;
    let mut c = Controller::new(s).unwrap();
    let model = c.model().clone();
    let u_eq = c.previous_input();
    // Start away from the origin: the model's positions come from the first measurement.
    let mut x = State::zeros();
    x[0] = 0.3;
    x[4] = -0.2;
    for _ in 0..30 {
        let out = step(&mut c, model.c * x, None);
        assert!(out.diagnostics.d_hat.norm() < 1e-9, "d̂ = {}", out.diagnostics.d_hat);
        x = linear_plant(&model, &x, &out.u, &u_eq);
    }
}

#[test]
fn soft_constraints_equal_hard_ones_while_the_hard_problem_is_feasible() {
    let mut hard = Settings::paper();
    hard.estimator = EstimatorKind::FullState;
    hard.constraints.outputs.soft = false;
    let mut soft = hard.clone();
    soft.constraints.outputs.soft = true;
    let mut ch = Controller::new(hard).unwrap();
    let mut cs = Controller::new(soft).unwrap();
    let model = ch.model().clone();
    let u_eq = ch.previous_input();
    let mut x = State::zeros();
    let mut compared = 0;
    let mut constrained = 0;
    for _ in 0..40 {
        let oh = step(&mut ch, model.c * x, Some(x));
        let os = step(&mut cs, model.c * x, Some(x));
        if oh.status.is_fallback() {
            break;
        }
        compared += 1;
        if !oh.diagnostics.active.is_empty() {
            constrained += 1;
        }
        assert_eq!(os.status, Status::Optimal, "soft QP relaxed a feasible constraint");
        for i in 0..4 {
            let scale = oh.u[i].abs().max(1e-3);
            assert!((oh.u[i] - os.u[i]).abs() <= 1e-5 * scale, "u[{i}]: hard {} soft {}", oh.u[i], os.u[i]);
        }
        x = linear_plant(&model, &x, &oh.u, &u_eq);
    }
    assert!(compared >= 3 && constrained >= 1, "compared {compared} steps, {constrained} with active bounds");
}

#[test]
fn infeasible_hard_constraints_fall_back_to_the_clipped_previous_input() {
    let mut s = Settings::paper();
    s.estimator = EstimatorKind::FullState;
    s.constraints.outputs.soft = false;
    // z ≤ −1 one step ahead, from rest at z = 0 with thrust ≥ 0: impossible.
    s.constraints.outputs.upper[2] = -1.0;
    s.constraints.outputs.lower[2] = -2.0;
    for solver in [SolverKind::Auto, SolverKind::Clarabel, SolverKind::ActiveSet] {
        s.solver = solver;
        let mut c = Controller::new(s.clone()).unwrap();
        let hover = c.previous_input();
        let out = step(&mut c, Output::zeros(), Some(State::zeros()));
        assert_eq!(out.status, Status::Infeasible, "{solver:?}");
        assert_eq!(out.diagnostics.path, SolvePath::Fallback);
        assert_eq!(out.u, hover);
        assert_eq!(c.previous_input(), hover);
    }
}

#[test]
fn auto_and_clarabel_give_the_same_inputs_along_a_closed_loop() {
    let mut s = tuned_instant();
    s.estimator = EstimatorKind::FullState;
    let mut auto = Controller::new(s.clone()).unwrap();
    s.solver = SolverKind::Clarabel;
    let mut clarabel = Controller::new(s).unwrap();
    let model = auto.model().clone();
    let u_eq = auto.previous_input();
    let mut x = State::zeros();
    let mut qp_steps = 0;
    for _ in 0..30 {
        let a = step(&mut auto, model.c * x, Some(x));
        let c = step(&mut clarabel, model.c * x, Some(x));
        assert_eq!(a.status, c.status);
        if a.diagnostics.path == SolvePath::ActiveSet {
            qp_steps += 1;
        }
        // The reference sits on the bound z ≤ 3, so near the end that row is weakly active and
        // the interior point stays a barrier's width inside it: up to ~10 mN of thrust (1e-4 m of
        // z), while the active set lands on it exactly. The torques must agree tightly.
        assert!((a.u[0] - c.u[0]).abs() <= 1e-2, "u1: auto {} clarabel {}", a.u[0], c.u[0]);
        for i in 1..4 {
            let scale = a.u[i].abs().max(0.1);
            assert!((a.u[i] - c.u[i]).abs() <= 1e-5 * scale, "u[{i}]: auto {} clarabel {}", a.u[i], c.u[i]);
        }
        x = linear_plant(&model, &x, &a.u, &u_eq);
    }
    assert!(qp_steps > 0, "the scenario never reached the active-set solver");
}

#[test]
fn input_bounds_hold_and_active_constraints_are_named() {
    let mut c = Controller::new(Settings::tuned()).unwrap();
    let out = step(&mut c, Output::zeros(), None);
    let b = default_input_bounds(&c.settings().params);
    for i in 0..4 {
        assert!(out.u[i] >= b.lower[i] - 1e-9 && out.u[i] <= b.upper[i] + 1e-9, "u[{i}] = {}", out.u[i]);
    }
    // The paper's tuning wants ~144 N at the first step: the thrust bound binds.
    assert!((out.u[0] - b.upper[0]).abs() < 1e-6, "u1 = {}", out.u[0]);
    assert!(out.diagnostics.active.iter().any(|n| n == "inputs.u1.upper@0"), "{:?}", out.diagnostics.active);
    assert!(c.constraint_names().iter().any(|n| n == "outputs.alpha.upper@15"));
}

#[test]
fn a_rejected_step_changes_nothing() {
    let mut s = Settings::tuned();
    s.estimator = EstimatorKind::IndependentModel;
    let mut c = Controller::new(s.clone()).unwrap();
    let mut fresh = Controller::new(s).unwrap();
    let mut bad = Output::zeros();
    bad[2] = f64::NAN;
    let err = c
        .step(&Measurement { outputs: bad, state: None, reference: ReferenceInput::Setpoint(setpoint()), bounds: None })
        .unwrap_err();
    assert_eq!(err.field(), "outputs.z");
    let err = c.step(&Measurement { outputs: Output::zeros(), state: None, reference: ReferenceInput::Preview(&[]), bounds: None }).unwrap_err();
    assert_eq!(err.field(), "reference.preview");
    assert_eq!(c.steps_taken(), 0);
    let a = step(&mut c, Output::zeros(), None);
    let b = step(&mut fresh, Output::zeros(), None);
    assert_eq!(a.u, b.u);
}

#[test]
fn full_state_estimator_requires_the_state_and_refuses_the_singularity() {
    let mut s = Settings::tuned();
    s.estimator = EstimatorKind::FullState;
    let mut c = Controller::new(s).unwrap();
    let err = c
        .step(&Measurement { outputs: Output::zeros(), state: None, reference: ReferenceInput::Setpoint(setpoint()), bounds: None })
        .unwrap_err();
    assert_eq!(err.field(), "state");
    let mut x = State::zeros();
    x[8] = std::f64::consts::FRAC_PI_2;
    let err = c
        .step(&Measurement { outputs: Output::zeros(), state: Some(x), reference: ReferenceInput::Setpoint(setpoint()), bounds: None })
        .unwrap_err();
    assert_eq!(err.field(), "state.theta");
    assert!(err.to_string().contains("singular"), "{err}");
    assert_eq!(c.steps_taken(), 0);
}

#[test]
fn a_preview_is_used_step_by_step() {
    let mut s = Settings::tuned();
    s.estimator = EstimatorKind::FullState;
    let mut a = Controller::new(s.clone()).unwrap();
    let mut b = Controller::new(s).unwrap();
    let r = setpoint();
    let same = [r; 15];
    let ua = a.step(&Measurement { outputs: Output::zeros(), state: Some(State::zeros()), reference: ReferenceInput::Preview(&same), bounds: None }).unwrap();
    let ub = b.step(&Measurement { outputs: Output::zeros(), state: Some(State::zeros()), reference: ReferenceInput::Setpoint(r), bounds: None }).unwrap();
    assert_eq!(ua.u, ub.u, "a constant preview equals the setpoint");
    let mut late = [Output::zeros(); 15];
    late[10..].iter_mut().for_each(|v| *v = r);
    a.reset();
    let ul = a.step(&Measurement { outputs: Output::zeros(), state: Some(State::zeros()), reference: ReferenceInput::Preview(&late), bounds: None }).unwrap();
    assert!(ul.u[0] < ub.u[0], "a step coming later asks for less thrust now");
}

#[test]
fn lqr_stabilizes_the_linear_model_and_reaches_the_setpoint() {
    let mut s = Settings::paper();
    s.kind = ControllerKind::Lqr;
    s.estimator = EstimatorKind::FullState;
    s.saturate_baselines = false;
    s.r = [1.0; 4];
    let mut c = Controller::new(s).unwrap();
    let model = c.model().clone();
    let u_eq = c.previous_input();
    let mut x = State::zeros();
    for _ in 0..400 {
        let out = step(&mut c, model.c * x, Some(x));
        assert_eq!(out.diagnostics.path, SolvePath::Lqr);
        x = linear_plant(&model, &x, &out.u, &u_eq);
    }
    let y = model.c * x;
    assert!((y - setpoint()).norm() < 1e-3, "y = {y}");
}

#[test]
fn kalman_recovers_velocities_from_outputs_on_the_linear_plant() {
    let mut s = tuned_instant();
    s.estimator = EstimatorKind::Kalman;
    // The linear filter, on the plant it models.
    s.kalman.prediction = KalmanPrediction::Linear;
    let mut c = Controller::new(s).unwrap();
    let model = c.model().clone();
    let u_eq = c.previous_input();
    let mut x = State::zeros();
    let mut ref_c = {
        let mut fs = tuned_instant();
        fs.estimator = EstimatorKind::FullState;
        Controller::new(fs).unwrap()
    };
    let mut last = (Input::zeros(), Input::zeros());
    for _ in 0..150 {
        let out = step(&mut c, model.c * x, None);
        let out_fs = step(&mut ref_c, model.c * x, Some(x));
        last = (out.u, out_fs.u);
        x = linear_plant(&model, &x, &out.u, &u_eq);
    }
    // By then the filter has converged: it commands what full-state feedback would.
    assert!((last.0 - last.1).norm() < 1e-4 * last.1.norm().max(1.0), "{:?}", last);
    let err = (model.c * x - setpoint()).norm();
    assert!(err < 0.02, "|y − r| = {err}");
}

#[test]
fn an_exhausted_deadline_applies_the_fallback_input() {
    let mut c = Controller::new(Settings::tuned()).unwrap();
    let hover = c.previous_input();
    let m = Measurement { outputs: Output::zeros(), state: None, reference: ReferenceInput::Setpoint(setpoint()), bounds: None };
    let out = c.step_with_deadline(&m, Some(std::time::Duration::ZERO)).unwrap();
    assert_eq!(out.status, Status::Deadline);
    assert_eq!(out.u, hover);
    assert_eq!(c.steps_taken(), 1);
    // A generous budget changes nothing compared with no budget.
    let mut a = Controller::new(Settings::tuned()).unwrap();
    let mut b = Controller::new(Settings::tuned()).unwrap();
    let ua = a.step_with_deadline(&m, Some(std::time::Duration::from_secs(10))).unwrap();
    let ub = b.step(&m).unwrap();
    assert_eq!(ua.u, ub.u);
    assert_ne!(ua.status, Status::Deadline);
}

#[test]
fn horizons_too_long_for_floating_point_are_refused_naming_ny_not_a_panic() {
    // Measured: these settings make H = ΦᵀQ̄Φ + R̄ lose positive definiteness in floating point
    // (in Prediction's Cholesky or in the active set's), which once panicked.
    for (ny, nu, ts) in [(200, 20, 0.1), (100, 100, 0.1), (30, 30, 0.1), (200, 3, 0.1), (15, 3, 5.0)] {
        for kind in [ControllerKind::Mpc, ControllerKind::MpcUnconstrained] {
            let mut s = Settings::tuned();
            (s.ny, s.nu, s.ts, s.kind) = (ny, nu, ts, kind);
            let got = std::panic::catch_unwind(|| Controller::new(s.clone()));
            let err = got.unwrap_or_else(|_| panic!("ny {ny} nu {nu} ts {ts} {kind:?}: panicked"));
            let err = err.err().unwrap_or_else(|| panic!("ny {ny} nu {nu} ts {ts} {kind:?}: accepted"));
            assert_eq!(err.field(), "ny", "{err}");
            assert!(err.to_string().contains("shorten ny or nu"), "{err}");
        }
    }
    // A long horizon that is well posed still builds.
    let mut s = Settings::tuned();
    s.ny = 25;
    assert!(Controller::new(s).is_ok());
}

#[test]
fn overflowing_measurements_are_a_solver_failure_and_do_not_poison_the_controller() {
    // On instant rotors: with a modelled lag the actuators answer the held fallback input over
    // the failed sample, so the controller rightly differs from one that never took it.
    for estimator in [EstimatorKind::Kalman, EstimatorKind::IndependentModel, EstimatorKind::FullState] {
        let mut s = tuned_instant();
        s.estimator = estimator;
        let mut hit = Controller::new(s.clone()).unwrap();
        let mut twin = Controller::new(s).unwrap();
        let state = |v: f64| (estimator == EstimatorKind::FullState).then(|| State::from_element(v));
        let normal = Output::from_column_slice(&[0.1, 0.2, 0.3, 0.0, 0.0, 0.0, 0.0, 0.0]);
        let a = step(&mut hit, normal, state(0.0));
        let b = step(&mut twin, normal, state(0.0));
        assert_eq!(a.u, b.u);
        // Finite but overflowing: the prediction turns it into inf/NaN.
        let huge = Output::from_element(1e300);
        let out = step(&mut hit, huge, state(1e300));
        assert_eq!(out.status, Status::SolverFailure, "{estimator:?}");
        assert_eq!(out.diagnostics.path, SolvePath::Fallback);
        assert!(out.u.iter().all(|v| v.is_finite()) && out.diagnostics.d_hat.iter().all(|v| v.is_finite()));
        assert_eq!(out.u, a.u, "the fallback holds the previous input");
        // The next normal step is finite and graded normally: nothing NaN was kept.
        let t2 = step(&mut twin, normal, state(0.0));
        let next = step(&mut hit, normal, state(0.0));
        assert!(next.u.iter().all(|v| v.is_finite()), "{estimator:?}: {:?}", next.u);
        assert!(!next.status.is_fallback(), "{estimator:?}: {:?} {:?} {:?}", next.status, next.diagnostics.path, next.u);
        // It is exactly the step a controller that never saw the overflow takes.
        assert_eq!(next.u, t2.u, "{estimator:?}");
    }
}

/// One RK4-at-1-ms sample of the nonlinear plant with the input held.
fn nonlinear_plant(x: &State, u: &Input, ts: f64) -> State {
    nonlinear_plant_with(&crate::model::Params::default(), x, u, ts)
}

/// [`nonlinear_plant`] with other parameters.
fn nonlinear_plant_with(p: &crate::model::Params, x: &State, u: &Input, ts: f64) -> State {
    let mut x = *x;
    for _ in 0..(ts / 1e-3).round() as usize {
        x = crate::model::rk4_step(p, &x, u, 1e-3).unwrap();
    }
    x
}

#[test]
fn a_cable_bank_weighs_the_model_whose_cable_the_plant_has() {
    // The default's bank runs models at 0.6 and 1.5 times the model's 0.35 m beside its own.
    // Three seconds of the paper flight are enough for the estimate to rest on the model
    // the plant's payload swings like.
    let fly = |cable: f64| {
        let plant = crate::model::Params { cable_length: cable, ..Default::default() };
        let mut c = Controller::new(Settings::tuned()).unwrap();
        let mut x = State::zeros();
        for _ in 0..30 {
            let out = step(&mut c, crate::model::output(&x), None);
            x = nonlinear_plant_with(&plant, &x, &out.u, 0.1);
        }
        c
    };
    for (cable, model) in [(0.35, 0), (0.21, 1), (0.525, 2)] {
        let w = fly(cable).model_weights().expect("the default has a bank");
        assert_eq!(w.len(), 3);
        assert!((w.iter().sum::<f64>() - 1.0).abs() < 1e-12, "{w:?}");
        assert!(w[model] > 0.9, "a {cable} m cable: weights {w:?}");
    }
    // Its memory: three priors of 16 states and 8 forces, three scores, the noise estimate's
    // 9 values and the start-up's count of measurements. A score that is not finite and >= 0
    // is refused, and the controller is left as it was.
    let mut c = fly(0.21);
    let st = c.state();
    let memory = st.estimator.clone().unwrap();
    assert_eq!(memory.len(), 3 * (16 + 8) + 3 + 9 + 1);
    let mut bad = st.clone();
    bad.estimator.as_mut().unwrap()[3 * (16 + 8) + 2] = -1.0;
    let e = c.set_state(&bad).unwrap_err();
    assert_eq!(e.field(), "estimator");
    assert_eq!(c.state(), st);
    // A bank of only the model's own cable is the one filter, bit for bit.
    let mut one = Settings::tuned();
    one.kalman.cable_bank = crate::mpc::CableBank::NONE;
    let mut own = Settings::tuned();
    own.kalman.cable_bank = crate::mpc::CableBank::new(&[1.0]).unwrap();
    let (mut a, mut b) = (Controller::new(one).unwrap(), Controller::new(own).unwrap());
    assert_eq!(b.model_weights(), None);
    let mut x = State::zeros();
    for _ in 0..20 {
        let (ua, ub) = (step(&mut a, crate::model::output(&x), None).u, step(&mut b, crate::model::output(&x), None).u);
        assert_eq!(ua, ub);
        x = nonlinear_plant(&x, &ua, 0.1);
    }
}

#[test]
fn the_predictive_laws_follow_the_bank_s_shorter_cables_only() {
    let s = Settings::tuned();
    assert_eq!(s.bank_models(), vec![0.6, 1.5]);
    assert_eq!(s.bank_designs(), vec![0.6], "a design on the shorter cable, none on the longer");
    let mut wide = Settings::tuned();
    wide.kalman.cable_bank = crate::mpc::CableBank::new(&[0.45, 0.6, 1.5, 2.0]).unwrap();
    assert_eq!(wide.bank_designs(), vec![0.45, 0.6]);
    // The design budget counts the designs held: one more for the one more shorter cable.
    let mut shorter = Settings::tuned();
    shorter.kalman.cable_bank = crate::mpc::CableBank::new(&[0.45, 0.6, 1.5]).unwrap();
    assert!(shorter.design_bytes() > s.design_bytes());
    let mut longer = Settings::tuned();
    longer.kalman.cable_bank = crate::mpc::CableBank::new(&[0.6, 1.5, 2.0]).unwrap();
    assert!(longer.design_bytes() > s.design_bytes(), "a filter more");
    assert!(longer.design_bytes() < shorter.design_bytes(), "but no design more");
    let mut lqr = Settings::tuned();
    lqr.kind = ControllerKind::Lqr;
    assert!(lqr.bank_designs().is_empty());
}

#[test]
fn the_mpc_steps_with_the_design_of_the_model_the_bank_favours() {
    // On the model's own cable the MPC never leaves its own design; on a 0.21 m plant the
    // evidence moves to the bank's first further model, and the MPC designed on that cable
    // takes the steps from then on (not at the first step, when the evidence is even).
    let fly = |cable: f64, settings: Settings, steps: usize| {
        let plant = crate::model::Params { cable_length: cable, ..Default::default() };
        let mut c = Controller::new(settings).unwrap();
        let mut x = State::zeros();
        let mut used = Vec::new();
        for _ in 0..steps {
            let out = step(&mut c, crate::model::output(&x), None);
            used.push(c.model_in_use());
            x = nonlinear_plant_with(&plant, &x, &out.u, 0.1);
        }
        (c, x, used)
    };
    let (_, _, used) = fly(0.35, Settings::tuned(), 60);
    assert!(used.iter().all(|&k| k == 0), "{used:?}");
    let (mut c, mut x, used) = fly(0.21, Settings::tuned(), 30);
    assert_eq!(used[0], 0);
    assert_eq!(used.last(), Some(&1), "{used:?}");
    // A step's diagnostics say so, with the weights of its estimate.
    let out = step(&mut c, crate::model::output(&x), None);
    assert_eq!(out.diagnostics.model_in_use, c.model_in_use());
    assert_eq!(Some(out.diagnostics.model_weights.clone()), c.model_weights());
    x = nonlinear_plant_with(&crate::model::Params { cable_length: 0.21, ..Default::default() }, &x, &out.u, 0.1);
    // Its QP is the other design's: the same rows, another Hessian.
    let fresh = Controller::new(Settings::tuned()).unwrap();
    let (ours, own) = (c.qp_snapshot().unwrap(), fresh.qp_snapshot().unwrap());
    assert_eq!(ours.g.shape(), own.g.shape());
    assert!((&ours.p - &own.p).norm() > 1e-6 * own.p.norm());
    // Which design is in use follows from the state: a controller rebuilt from it goes on
    // bit for bit.
    let mut d = Controller::new(Settings::tuned()).unwrap();
    d.set_state(&c.state()).unwrap();
    assert_eq!(d.model_in_use(), 1);
    let plant = crate::model::Params { cable_length: 0.21, ..Default::default() };
    for _ in 0..10 {
        let y = crate::model::output(&x);
        let (uc, ud) = (step(&mut c, y, None).u, step(&mut d, y, None).u);
        assert_eq!(uc, ud);
        x = nonlinear_plant_with(&plant, &x, &uc, 0.1);
    }
    c.reset();
    assert_eq!(c.model_in_use(), 0);
    // On a longer cable the evidence goes to the bank's longer model, but the MPC keeps its
    // own design: it follows the shorter cables only (`Settings::follows_bank_model`).
    let (c, _, used) = fly(0.525, Settings::tuned(), 30);
    let w = c.model_weights().unwrap();
    assert!(w[2] > w[0] && w[2] > w[1], "the evidence favours the longer cable: {w:?}");
    assert!(used.iter().all(|&k| k == 0), "{used:?}");
    // Laws without a prediction to redesign keep their own, bank or not.
    let mut lqr = Settings::tuned();
    lqr.kind = ControllerKind::Lqr;
    let (c, _, used) = fly(0.21, lqr, 30);
    assert!(used.iter().all(|&k| k == 0), "{used:?}");
    assert!(c.model_weights().unwrap()[1] > 0.9, "the bank still weighs: {:?}", c.model_weights());
}

#[test]
fn the_nonlinear_kalman_prediction_tracks_the_nonlinear_plant_from_outputs() {
    // Calm air, exact sensors, nominal payload: the constant-gain extended filter predicts
    // with the plant's own model, so after a few samples it commands what full-state feedback
    // would, through the whole transient; the linear filter does not.
    let run = |prediction: KalmanPrediction| {
        let mut s = tuned_instant();
        s.kalman.prediction = prediction;
        // The swing scenario applies to the offset-free filter only; without it both
        // controllers solve the same QP, so only the estimates can differ.
        s.scenario = None;
        let mut c = Controller::new(s).unwrap();
        let mut fs = tuned_instant();
        fs.estimator = EstimatorKind::FullState;
        let mut f = Controller::new(fs).unwrap();
        let mut x = State::zeros();
        let mut worst: f64 = 0.0;
        for k in 0..40 {
            let y = crate::model::output(&x);
            // Both start the step from the input actually applied, so they differ only in
            // the state they predict from.
            let mut st = f.state();
            st.u_prev = c.previous_input();
            st.actuator = st.u_prev;
            f.set_state(&st).unwrap();
            let out = step(&mut c, y, None);
            let out_fs = step(&mut f, y, Some(x));
            if k >= 5 {
                worst = worst.max((out.u - out_fs.u).norm());
            }
            x = nonlinear_plant(&x, &out.u, 0.1);
        }
        worst
    };
    let nonlinear = run(KalmanPrediction::Nonlinear);
    let linear = run(KalmanPrediction::Linear);
    assert!(
        nonlinear < 1e-3,
        "nonlinear prediction: largest input gap {nonlinear}"
    );
    assert!(
        linear > 10.0 * nonlinear,
        "linear prediction: {linear} vs {nonlinear}"
    );
}

#[test]
fn new_settings_are_validated_by_name() {
    let check = |f: &dyn Fn(&mut Settings), field: &str| {
        let mut s = Settings::tuned();
        f(&mut s);
        assert_eq!(Controller::new(s).unwrap_err().field(), field);
    };
    check(&|s| s.kalman.noise_std[6] = -0.1, "kalman.noise_std.alpha");
    check(&|s| s.kalman.noise_std[0] = f64::NAN, "kalman.noise_std.x");
    check(
        &|s| s.kalman.disturbance_scale[3] = -1.0,
        "kalman.disturbance_scale.psi",
    );
    check(&|s| s.kalman.noise_reference[2] = -1e-3, "kalman.noise_reference.z");
    check(&|s| s.kalman.noise_reference[0] = f64::INFINITY, "kalman.noise_reference.x");
    check(&|s| s.penalty.scale[1] = 0.0, "penalty.scale.y");
    check(&|s| s.actuator_lag[2] = -0.01, "actuator_lag.tau_theta");
    check(&|s| s.actuator_lag[0] = 11.0, "actuator_lag.u1");
    check(&|s| s.scenario.as_mut().unwrap().cable_length = 0.1, "scenario.cable_length");
    check(&|s| s.scenario.as_mut().unwrap().payload_mass = f64::INFINITY, "scenario.payload_mass");
}

#[test]
fn a_scenario_repeats_the_swing_rows_on_its_model_and_equal_parameters_add_none() {
    let base = Controller::new(Settings::tuned()).unwrap().constraint_names();
    let mut off = Settings::tuned();
    off.scenario = None;
    let nominal = Controller::new(off.clone()).unwrap().constraint_names();
    // 2 swing angles × 2 sides × ny = 15 steps, named apart from the nominal rows.
    assert_eq!(base.len(), nominal.len() + 60);
    assert!(base.iter().any(|n| n == "scenario.beta.lower@15"));
    assert!(!nominal.iter().any(|n| n.starts_with("scenario.")));
    let mut same = Settings::tuned();
    same.scenario = Some(crate::mpc::Scenario { cable_length: 1.0, payload_mass: 1.0 });
    assert_eq!(Controller::new(same).unwrap().constraint_names(), nominal);
    // Without a disturbance model there is no steady state to predict around: no rows.
    let mut full_state = Settings::tuned();
    full_state.estimator = EstimatorKind::FullState;
    let names = Controller::new(full_state).unwrap().constraint_names();
    assert!(!names.iter().any(|n| n.starts_with("scenario.")), "{names:?}");
    // Without swing bounds there is nothing to repeat.
    let mut unbounded = Settings::tuned();
    for c in 6..8 {
        unbounded.constraints.outputs.lower[c] = f64::NEG_INFINITY;
        unbounded.constraints.outputs.upper[c] = f64::INFINITY;
    }
    let names = Controller::new(unbounded).unwrap().constraint_names();
    assert!(!names.iter().any(|n| n.starts_with("scenario.")), "{names:?}");
}

#[test]
fn the_scenario_changes_nothing_while_its_swing_stays_inside_the_bounds() {
    // Near hover with a small reference step no swing row binds on either model, so the
    // scenario's moves are the nominal ones: bit for bit on instant rotors, and to rounding
    // with the preset's assumed lag (the lagged model's free response is summed differently).
    let r = Output::from_column_slice(&[0.01, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]);
    let y = Output::zeros();
    for (base, tol) in [(tuned_instant(), 0.0), (Settings::tuned(), 1e-12)] {
        let mut off = base.clone();
        off.scenario = None;
        let (mut a, mut b) = (Controller::new(base).unwrap(), Controller::new(off).unwrap());
        for _ in 0..3 {
            let m = Measurement { outputs: y, state: None, reference: ReferenceInput::Setpoint(r), bounds: None };
            let (ua, ub) = (a.step(&m).unwrap().u, b.step(&m).unwrap().u);
            assert!((ua - ub).amax() <= tol, "{ua:?} vs {ub:?}");
        }
    }
    // On the paper's step the long cable's swing binds, and the moves differ: at once on
    // instant rotors, within the first few samples with the assumed lag (whose first moves
    // are gentler).
    for (base, within) in [(tuned_instant(), 1), (Settings::tuned(), 5)] {
        let mut off = base.clone();
        off.scenario = None;
        let (mut a, mut b) = (Controller::new(base).unwrap(), Controller::new(off).unwrap());
        let p = setpoint();
        let m = Measurement { outputs: y, state: None, reference: ReferenceInput::Setpoint(p), bounds: None };
        let differs = (0..within).any(|_| {
            let (ua, ub) = (a.step(&m).unwrap(), b.step(&m).unwrap());
            (ua.u - ub.u).norm() > 1e-6 && ua.diagnostics.active.iter().any(|n| n.starts_with("scenario."))
        });
        assert!(differs, "no scenario row bound within {within} samples");
    }
}

#[test]
fn a_modelled_lag_extends_the_prediction_and_survives_a_restore() {
    let mut s = Settings::tuned();
    s.actuator_lag = [0.03; 4];
    let mut a = Controller::new(s.clone()).unwrap();
    let mut x = State::zeros();
    for _ in 0..5 {
        let out = step(&mut a, crate::model::output(&x), None);
        x = nonlinear_plant(&x, &out.u, 0.1);
    }
    // The actuators lag the last command, and a controller restored from the state steps
    // bit-identically.
    let st = a.state();
    assert!(
        (st.actuator - a.previous_input()).norm() > 1e-6,
        "{:?}",
        st.actuator
    );
    let mut b = Controller::new(s).unwrap();
    b.set_state(&st).unwrap();
    let y = crate::model::output(&x);
    assert_eq!(step(&mut a, y, None).u, step(&mut b, y, None).u);
    let mut bad = st.clone();
    bad.actuator[1] = f64::NAN;
    assert!(b.set_state(&bad).is_err());
}

#[test]
fn controllers_asked_of_a_cache_at_once_share_one_design_and_another_settings_builds_beside() {
    // Sixteen threads at once on one configuration and two on another: one design each (the
    // builds of equal settings wait for one another; the cache holds one design per settings),
    // every controller steps as one built on its own, and nothing is left waiting.
    let cache = DesignCache::new();
    let mut other = Settings::tuned();
    other.ny = 12;
    let outputs: Vec<_> = std::thread::scope(|scope| {
        let handles: Vec<_> = (0..18)
            .map(|i| {
                let cache = cache.clone();
                let s = if i < 16 { Settings::tuned() } else { other.clone() };
                scope.spawn(move || cache.controller(s).unwrap())
            })
            .collect();
        handles.into_iter().map(|h| h.join().unwrap()).collect()
    });
    assert_eq!(cache.len(), 2);
    let m = Measurement { outputs: Output::zeros(), state: None, reference: ReferenceInput::Setpoint(setpoint()), bounds: None };
    let want = Controller::new(Settings::tuned()).unwrap().step(&m).unwrap().u;
    for mut c in outputs.into_iter().take(16) {
        assert_eq!(c.step(&m).unwrap().u, want);
    }
    assert!(cache.building.lock().unwrap().is_empty(), "no build is left registered");
}

#[test]
fn a_design_cache_shares_equal_settings_and_lets_designs_go_with_their_controllers() {
    let cache = DesignCache::new();
    let a = cache.controller(Settings::tuned()).unwrap();
    let b = cache.controller(Settings::tuned()).unwrap();
    assert_eq!(cache.len(), 1, "equal settings share one design");
    let mut other = Settings::tuned();
    other.ny = 12;
    let c = cache.controller(other).unwrap();
    assert_eq!(cache.len(), 2);
    // A controller built on its own is in no cache.
    let own = Controller::new(Settings::tuned()).unwrap();
    assert_eq!(cache.len(), 2);
    // Shared or not, they step alike.
    let m = Measurement { outputs: Output::zeros(), state: None, reference: ReferenceInput::Setpoint(Output::zeros()), bounds: None };
    let (mut a, mut own) = (a, own);
    assert_eq!(a.step(&m).unwrap().u, own.step(&m).unwrap().u);
    drop((a, c));
    assert_eq!(cache.len(), 1, "b still holds the tuned design");
    drop(b);
    assert!(cache.is_empty(), "a design goes with its last controller");
    // An invalid design is an error, and nothing is cached.
    let mut bad = Settings::tuned();
    bad.ny = 0;
    assert!(cache.controller(bad).is_err());
    assert!(cache.is_empty());
}

#[test]
fn a_keeping_cache_keeps_its_recent_designs_with_no_controller_on_them_and_lets_older_ones_go() {
    let tuned = Settings::tuned();
    let mut twelve = Settings::tuned();
    twelve.ny = 12;
    let mut eleven = Settings::tuned();
    eleven.ny = 11;
    let bytes = |s: &Settings| s.design_bytes();
    assert!(bytes(&eleven) < bytes(&twelve) && bytes(&twelve) < bytes(&tuned));
    // Room for tuned and twelve together, so for any two of the three but not all three.
    let cache = DesignCache::keeping(bytes(&tuned) + bytes(&twelve));
    // Missions one after another: the controller is gone before the next is built.
    drop(cache.controller(tuned.clone()).unwrap());
    assert_eq!(cache.len(), 1, "kept with no controller on it");
    let a = cache.controller(tuned.clone()).unwrap();
    let b = cache.controller(tuned.clone()).unwrap();
    assert_eq!(cache.len(), 1, "the kept design is the one reused");
    drop((a, b));
    drop(cache.controller(twelve.clone()).unwrap());
    assert_eq!(cache.len(), 2);
    // A third design pushes out the least recently used one (tuned) ...
    drop(cache.controller(eleven.clone()).unwrap());
    assert_eq!(cache.len(), 2, "only what fits the budget outlives its controllers");
    // ... unless a controller still holds it: then it stays, weakly, as in `new`.
    let held = cache.controller(twelve).unwrap();
    drop(cache.controller(tuned.clone()).unwrap());
    assert_eq!(cache.len(), 2, "twelve is held by `held`, tuned is kept; eleven went");
    drop(held);
    assert_eq!(cache.len(), 2);
    // Shared or built afresh, a controller steps alike.
    let m = Measurement { outputs: Output::zeros(), state: None, reference: ReferenceInput::Setpoint(Output::zeros()), bounds: None };
    assert_eq!(cache.controller(tuned.clone()).unwrap().step(&m).unwrap().u, Controller::new(tuned.clone()).unwrap().step(&m).unwrap().u);
    // A design larger than the whole budget is held weakly only.
    let small = DesignCache::keeping(bytes(&tuned) - 1);
    drop(small.controller(tuned.clone()).unwrap());
    assert!(small.is_empty());
    drop(small.controller(eleven).unwrap());
    assert_eq!(small.len(), 1);
}

#[test]
fn the_active_set_a_solve_starts_from_is_state_and_a_restored_controller_steps_bit_identically() {
    let s = Settings::tuned();
    let mut a = Controller::new(s.clone()).unwrap();
    let mut x = State::zeros();
    let mut warm_steps = 0;
    for k in 0..30 {
        let y = crate::model::output(&x);
        let st = a.state();
        warm_steps += usize::from(!st.active.is_empty());
        let mut b = Controller::new(s.clone()).unwrap();
        b.set_state(&st).unwrap();
        let (ua, ub) = (step(&mut a, y, None).u, step(&mut b, y, None).u);
        assert_eq!(ua, ub, "step {k}");
        x = nonlinear_plant(&x, &ua, 0.1);
    }
    assert!(warm_steps > 0, "the first steps from hover at the origin bind the thrust bound");
    let mut bad = a.state();
    bad.active = vec![10_000];
    let e = Controller::new(s).unwrap().set_state(&bad).unwrap_err();
    assert_eq!(e.field(), "active[0]");
}

/// The paper's swing bounds halved.
fn halved_swing() -> crate::model::BoundValues<8> {
    let mut b = crate::model::BoundValues::default();
    (b.lower[6], b.upper[6]) = (Some(-0.05235), Some(0.05235));
    (b.lower[7], b.upper[7]) = (Some(-0.08725), Some(0.08725));
    b
}

#[test]
fn a_bound_given_in_the_preview_is_the_same_as_that_bound_configured() {
    // The same QP either way: a tighter α bound moved by the preview answers bit for bit what
    // a controller built with that bound answers, step after step.
    let mut tight = Settings::tuned();
    tight.constraints.outputs.lower[6] = -0.05235;
    tight.constraints.outputs.upper[6] = 0.05235;
    tight.constraints.outputs.lower[7] = -0.08725;
    tight.constraints.outputs.upper[7] = 0.08725;
    let mut a = Controller::new(Settings::tuned()).unwrap();
    let mut b = Controller::new(tight).unwrap();
    let rows = [halved_swing()];
    let preview = BoundsPreview { outputs: &rows, ..BoundsPreview::default() };
    let mut x = State::zeros();
    let model = a.model().clone();
    let u_eq = a.previous_input();
    let mut softened = 0;
    for _ in 0..30 {
        let y = model.c * x;
        let m = |bounds| Measurement { outputs: y, state: None, reference: ReferenceInput::Setpoint(setpoint()), bounds };
        let (mut ua, mut ub) = (a.step(&m(Some(preview))).unwrap(), b.step(&m(None)).unwrap());
        // Everything but the wall-clock time.
        (ua.diagnostics.solve_time_us, ub.diagnostics.solve_time_us) = (0.0, 0.0);
        assert_eq!(ua, ub);
        softened += usize::from(ua.status == Status::Softened);
        x = linear_plant(&model, &x, &ua.u, &u_eq);
    }
    assert!(softened > 0, "the tighter bound binds");
    // An empty preview is the settings' bounds.
    let mut c = Controller::new(Settings::tuned()).unwrap();
    let mut d = Controller::new(Settings::tuned()).unwrap();
    let y = Output::zeros();
    let m = |bounds| Measurement { outputs: y, state: None, reference: ReferenceInput::Setpoint(setpoint()), bounds };
    let (uc, ud) = (c.step(&m(Some(BoundsPreview::default()))).unwrap(), d.step(&m(None)).unwrap());
    assert_eq!((uc.u, uc.status), (ud.u, ud.status));
}

#[test]
fn a_noisy_position_bound_is_held_its_noise_band_further_out_also_when_the_preview_moves_it() {
    // On a position channel with stated sensor noise the box's rows sit NOISY_POSITION_BAND σ
    // past the bound (docs/robustness.md, "Soft constraints, their priority, and noise"). With
    // x ≤ 0.5 and the reference at 1 the vehicle is held near the bound without noise and the
    // band further out with σ = 5 cm on x; a bound the preview moves gets the same band, bit
    // for bit; a hard bound gets none. (The x force is learnt at the calm rate from the first
    // sample here, so that both flights settle within the 80 samples whatever the noise.)
    let fly = |sigma: f64, preview: bool| -> (Vec<ControlOutput>, f64) {
        let mut s = Settings::tuned();
        s.kalman.noise_std[0] = sigma;
        s.kalman.noise_reference[0] = 0.0;
        s.kalman.initial_disturbance = [0.0; 3];
        if !preview {
            s.constraints.outputs.upper[0] = 0.5;
        }
        let mut c = Controller::new(s).unwrap();
        let mut half = crate::model::BoundValues::default();
        half.upper[0] = Some(0.5);
        let rows = [half];
        let bounds = preview.then_some(BoundsPreview { outputs: &rows, ..BoundsPreview::default() });
        let model = c.model().clone();
        let u_eq = c.previous_input();
        let mut x = State::zeros();
        let outs = (0..80)
            .map(|_| {
                let m = Measurement { outputs: model.c * x, state: None, reference: ReferenceInput::Setpoint(setpoint()), bounds };
                let mut out = c.step(&m).unwrap();
                x = linear_plant(&model, &x, &out.u, &u_eq);
                out.diagnostics.solve_time_us = 0.0;
                out
            })
            .collect();
        (outs, (model.c * x)[0])
    };
    let settled = |sigma: f64| fly(sigma, false).1;
    // The soft box (10 per metre past it) gives a little to the tracking cost: 0.60 measured.
    let quiet = settled(0.0);
    assert!(quiet > 0.5 && quiet < 0.65, "without noise x is held near 0.5: {quiet}");
    let band = crate::mpc::NOISY_POSITION_BAND * 0.05;
    let noisy = settled(0.05);
    let moved = noisy - quiet;
    assert!(moved > 0.8 * band && moved < 1.2 * band, "with σ = 5 cm x is held {band} further out: {moved}");
    assert_eq!(fly(0.05, true), fly(0.05, false), "a bound the preview moves keeps the band");
    // A hard bound's row is where the bound is set, noise or not (first step from rest: the
    // free response is zero, so the row's right-hand side is the bound).
    for (soft, at) in [(true, 0.5 + band), (false, 0.5)] {
        let mut s = Settings::tuned();
        s.kalman.noise_std[0] = 0.05;
        s.constraints.outputs.soft = soft;
        s.constraints.outputs.upper[0] = 0.5;
        let mut c = Controller::new(s).unwrap();
        let m = Measurement { outputs: Output::zeros(), state: None, reference: ReferenceInput::Setpoint(setpoint()), bounds: None };
        c.step(&m).unwrap();
        let row = c.constraint_names().iter().position(|n| n == "outputs.x.upper@1").unwrap();
        let b = c.qp_snapshot().unwrap().b[row];
        assert!((b - at).abs() < 1e-12, "soft {soft}: the row holds x ≤ {b}, expected {at}");
    }
}

#[test]
fn the_noise_band_holds_the_box_at_hover_and_gives_way_to_the_full_price_on_the_move() {
    // One rule for stated and learnt noise: the larger σ of the two sets a hovering
    // coordinate's band (6σ) and L1 factor (1e-3 at 5 mm); both fade out between 0.3 and
    // 0.6 m/s of estimated speed, so an approach meets the box at its full price.
    use super::qp::noise_terms;
    let mut s = Settings::tuned();
    s.kalman.noise_std[0] = 0.005;
    let (band, price) = noise_terms(&s, &[0.0; 3], &[0.0; 3]);
    assert!((band[0] - 0.03).abs() < 1e-15 && (price[0] - 1e-3).abs() < 1e-12, "hovering: {band:?} {price:?}");
    assert_eq!((band[1], price[1], band[2], price[2]), (0.0, 1.0, 0.0, 1.0), "no noise on y and z");
    let (band, price) = noise_terms(&s, &[0.0; 3], &[-0.45, 0.0, 0.0]);
    assert!((band[0] - 0.015).abs() < 1e-12 && (price[0] - (1.0 - 0.5 * (1.0 - 1e-3))).abs() < 1e-12, "half way: {band:?} {price:?}");
    assert_eq!(noise_terms(&s, &[0.0; 3], &[0.6, 0.0, 0.0]), ([0.0; NY], [1.0; 3]), "on the move");
    let (band, price) = noise_terms(&s, &[0.01, 0.004, 0.0], &[0.0; 3]);
    assert!((band[0] - 0.06).abs() < 1e-15 && (band[1] - 0.024).abs() < 1e-15, "learnt above the stated: {band:?}");
    assert!((price[1] - 1.0 / (1.0 + 0.64 * 999.0)).abs() < 1e-12, "{price:?}");
    assert!(band[3..].iter().all(|&b| b == 0.0), "only positions have a band");
    s.constraints.outputs.soft = false;
    assert_eq!(noise_terms(&s, &[0.01; 3], &[0.0; 3]), ([0.0; NY], [1.0; 3]), "a hard box is held where it is set");
    let mut full_state = Settings::tuned();
    full_state.estimator = EstimatorKind::FullState;
    full_state.kalman.noise_std[0] = 0.005;
    assert_eq!(noise_terms(&full_state, &[0.0; 3], &[0.0; 3]), ([0.0; NY], [1.0; 3]), "no priorities without offset-free estimation");
}

#[test]
fn bounds_a_controller_does_not_have_or_that_cross_are_refused_naming_the_field() {
    let mut c = Controller::new(Settings::tuned()).unwrap();
    let before = c.state();
    let refuse = |c: &mut Controller, outputs: &[crate::model::BoundValues<8>], inputs: &[crate::model::BoundValues<4>]| {
        let bounds = Some(BoundsPreview { outputs, inputs, ..BoundsPreview::default() });
        let m = Measurement { outputs: Output::zeros(), state: None, reference: ReferenceInput::Setpoint(setpoint()), bounds };
        c.step(&m).unwrap_err().field().to_string()
    };
    // ψ has no bound in the settings: there is no row to move.
    let mut psi = crate::model::BoundValues::default();
    psi.upper[3] = Some(0.1);
    assert_eq!(refuse(&mut c, &[halved_swing(), psi], &[]), "bounds.outputs[1].upper.psi");
    let mut bad = halved_swing();
    bad.lower[6] = Some(f64::INFINITY);
    assert_eq!(refuse(&mut c, &[bad], &[]), "bounds.outputs[0].lower.alpha");
    // A lower bound above the settings' upper one (|α| ≤ 0.1047).
    let mut crossed = crate::model::BoundValues::default();
    crossed.lower[6] = Some(0.2);
    assert_eq!(refuse(&mut c, &[crossed], &[]), "bounds.outputs[0].lower.alpha");
    let mut thrust = crate::model::BoundValues::default();
    thrust.upper[0] = Some(-1.0);
    assert_eq!(refuse(&mut c, &[], &[thrust]), "bounds.inputs[0].upper.u1");
    assert_eq!(c.state(), before, "a refused step changes nothing");
    // The laws without constraints ignore bounds.
    let mut s = Settings::tuned();
    s.kind = ControllerKind::MpcUnconstrained;
    let mut u = Controller::new(s).unwrap();
    let bounds = Some(BoundsPreview { outputs: std::slice::from_ref(&psi), ..BoundsPreview::default() });
    u.step(&Measurement { outputs: Output::zeros(), state: None, reference: ReferenceInput::Setpoint(setpoint()), bounds }).unwrap();
}

/// The paper mission with its swing bounds halved from `t` on.
fn tightening_mission(t: f64) -> crate::sim::Mission {
    let mut mission = crate::sim::Mission::paper();
    mission.bounds_schedule.outputs.push(crate::sim::Knot { t, limits: halved_swing() });
    mission
}

/// A policy that sees the bound schedule only as it is now, not over its horizon.
struct WithoutBoundPreview(ControllerPolicy);

impl crate::sim::Policy for WithoutBoundPreview {
    fn sample_time(&self) -> f64 {
        self.0.sample_time()
    }

    fn act(&mut self, obs: &crate::sim::Observation<'_>) -> Result<crate::sim::Action, String> {
        let now = crate::sim::BoundSchedule {
            outputs: vec![crate::sim::Knot { t: 0.0, limits: obs.bounds.outputs_at(obs.t) }],
            ..Default::default()
        };
        self.0.act(&crate::sim::Observation { bounds: &now, ..*obs })
    }
}

#[test]
fn a_scheduled_bound_holds_from_its_sample_and_its_preview_readies_the_swing() {
    let t_on = 1.5;
    let mission = tightening_mission(t_on);
    let flown = |policy: &mut dyn crate::sim::Policy| crate::sim::run(&mission, policy).unwrap();
    let with = flown(&mut ControllerPolicy::new(Controller::new(Settings::tuned()).unwrap()));
    let without = flown(&mut WithoutBoundPreview(ControllerPolicy::new(Controller::new(Settings::tuned()).unwrap())));
    let swing_after = |r: &crate::sim::MissionResult, from: f64| {
        let tr = &r.trajectory;
        let mut worst = [0.0f64; 2];
        for (t, y) in tr.t.iter().zip(&tr.outputs) {
            if *t >= from {
                worst = [worst[0].max(y[6].abs() / 0.05235), worst[1].max(y[7].abs() / 0.08725)];
            }
        }
        worst[0].max(worst[1])
    };
    assert!(with.termination.is_completed() && without.termination.is_completed());
    // From the sample it takes effect the halved bound holds, within the soft tolerance.
    let held = swing_after(&with, t_on);
    assert!(held <= 1.0, "with the preview: {held:.3} × the halved bounds after {t_on} s");
    // Seen only when it arrives, the same bound is broken: the swing is still large then.
    let late = swing_after(&without, t_on);
    assert!(late > 1.05 * held && late > 1.0, "without the preview: {late:.3}×, with: {held:.3}×");
}

#[test]
fn the_torques_are_divided_by_the_ratio_learnt_and_a_restored_controller_steps_bit_identically() {
    // The nonlinear plant with 0.6× the model's inertia, flown from outputs: the adaptation
    // learns that the vehicle answers torques more strongly, and the torques it applies are
    // the model's divided by that ratio (the diagnostics say by how much).
    let p = crate::model::Params { ix: 1.77e-3 * 0.6, iy: 1.77e-3 * 0.6, iz: 3.54e-3 * 0.6, ..Default::default() };
    let s = Settings::tuned();
    assert!(s.adapts_torques());
    let mut a = Controller::new(s.clone()).unwrap();
    let mut x = State::zeros();
    for k in 0..30 {
        let y = crate::model::output(&x);
        let st = a.state();
        let mut b = Controller::new(s.clone()).unwrap();
        b.set_state(&st).unwrap();
        assert_eq!(b.previous_input(), a.previous_input(), "step {k}");
        let (oa, ob) = (step(&mut a, y, None), step(&mut b, y, None));
        assert_eq!(oa.u, ob.u, "step {k}");
        assert_eq!(oa.diagnostics.torque_gain, a.torque_gain());
        assert_eq!(a.previous_input(), oa.u, "the previous input is the one applied");
        x = nonlinear_plant_with(&p, &x, &oa.u, 0.1);
    }
    let g = a.torque_gain();
    assert!(g[1] > 1.2 && g[2] > 1.2, "pitch and roll answer 1/0.6 times as strongly: {g:?}");
    let st = a.state();
    assert_eq!(st.u_prev[0], a.previous_input()[0], "the thrust is not divided");
    for i in 1..4 {
        let applied = a.previous_input()[i];
        assert!((st.u_prev[i] - applied * g[i - 1]).abs() <= 1e-15 * st.u_prev[i].abs().max(1e-3), "input {i}");
    }
    // Without it the controller applies the model's torques, and the memories do not mix.
    let mut off = s.clone();
    off.torque_adaptation = None;
    let mut c = Controller::new(off.clone()).unwrap();
    assert_eq!(c.torque_gain(), [1.0; 3]);
    let e = c.set_state(&st).unwrap_err();
    assert_eq!(e.field(), "torque_adaptation");
    let e = a.set_state(&Controller::new(off).unwrap().state()).unwrap_err();
    assert_eq!(e.field(), "torque_adaptation");
    let mut bad = st.clone();
    bad.torque_adaptation.as_mut().unwrap()[2] = 9.0;
    let before = a.state();
    let e = a.set_state(&bad).unwrap_err();
    assert_eq!(e.field(), "torque_adaptation[2]");
    assert_eq!(a.state(), before, "a refused state changes nothing");
    // A reset forgets what was learnt.
    a.reset();
    assert_eq!(a.torque_gain(), [1.0; 3]);
    assert_eq!(a.state(), Controller::new(s).unwrap().state());
}

#[test]
fn the_torque_adaptation_goes_with_the_constrained_mpc_and_is_validated_by_name() {
    use super::{Preset, TorqueAdaptation};
    let paper = Settings::paper();
    assert_eq!(paper.torque_adaptation, None, "the paper's controller applies its torques as they are");
    for kind in [ControllerKind::MpcUnconstrained, ControllerKind::Lqr] {
        let s = Settings::builder(Preset::Tuned).kind(kind).build().unwrap();
        assert!(s.torque_adaptation.is_some() && !s.adapts_torques(), "{kind:?}");
        assert!(Controller::new(s).unwrap().state().torque_adaptation.is_none());
    }
    let independent = Settings::builder(Preset::Tuned).estimator(EstimatorKind::IndependentModel).build().unwrap();
    assert_eq!(independent.torque_adaptation, None, "dropped with the independent model");
    let kept = Settings::builder(Preset::Tuned)
        .torque_adaptation(Some(DEFAULT_TORQUE_ADAPTATION))
        .estimator(EstimatorKind::IndependentModel)
        .build()
        .unwrap();
    assert!(kept.adapts_torques(), "kept once set");
    for (t, field) in [
        (TorqueAdaptation { prior: 0.0, forgetting: 0.99 }, "torque_adaptation.prior"),
        (TorqueAdaptation { prior: f64::NAN, forgetting: 0.99 }, "torque_adaptation.prior"),
        (TorqueAdaptation { prior: 0.03, forgetting: 0.4 }, "torque_adaptation.forgetting"),
        (TorqueAdaptation { prior: 0.03, forgetting: 1.01 }, "torque_adaptation.forgetting"),
    ] {
        let e = Settings::builder(Preset::Tuned).torque_adaptation(Some(t)).build().unwrap_err();
        assert_eq!(e.field(), field, "{t:?}");
    }
}

#[test]
fn stated_position_noise_slows_the_learning_of_that_coordinates_force_by_its_reference() {
    // The random walk of a position coordinate's force is divided by 1 + (σ / reference)²;
    // without noise, with a zero reference, or on a non-position coordinate it is what
    // `disturbance · disturbance_scale` says.
    let mut k = KalmanSettings::default();
    k.noise_std[2] = 0.005;
    k.noise_std[0] = 0.005;
    k.noise_std[6] = 0.002;
    let full = |i: usize| k.disturbance * k.disturbance_scale[i];
    assert_eq!(k.noise_reference, DEFAULT_NOISE_REFERENCE);
    let expected_z = full(2) / (1.0 + (0.005_f64 / DEFAULT_NOISE_REFERENCE[2]).powi(2));
    assert!((k.disturbance_variance(2) - expected_z).abs() < 1e-15 * full(2));
    assert!(k.disturbance_variance(2) < 2e-3 * full(2), "a thousandth at 5 mm: {}", k.disturbance_variance(2) / full(2));
    let expected_x = full(0) / (1.0 + (0.005_f64 / 0.002).powi(2));
    assert!((k.disturbance_variance(0) - expected_x).abs() < 1e-15, "x at a seventh of the rate at 5 mm");
    k.noise_reference[0] = 0.0;
    assert_eq!(k.disturbance_variance(0), full(0), "a zero reference ignores the noise");
    assert_eq!(k.disturbance_variance(6), full(6), "swing forces are not slowed");
    assert_eq!(k.disturbance_variance(1), full(1), "no noise on y");
    k.noise_reference = [0.005; 3];
    assert!((k.disturbance_variance(0) - full(0) / 2.0).abs() < 1e-15, "half the rate at σ = reference");
}

#[test]
fn stated_position_noise_on_z_no_longer_makes_the_thrust_chatter() {
    // Hovering at the reference on the linear plant with 5 mm of white noise on z, told to the
    // filter: learnt at the calm rate, the vertical force follows the noise and the thrust
    // answers it (about 0.8 N of standard deviation on the nonlinear plant,
    // docs/robustness.md, "Position noise and the learning of forces"); slowed by the default
    // reference, the thrust is several times quieter. The position is held as well. Told
    // nothing, the noise learnt from the residuals picks a gain of the design told that much
    // (`Z_NOISE_LADDER`) once it has its evidence, and the thrust quietens as much.
    let fly_told = |told: f64, reference: [f64; 3], estimate: bool| -> (f64, f64) {
        let mut s = tuned_instant();
        s.kalman.noise_std[2] = told;
        s.kalman.noise_reference = reference;
        s.kalman.estimate_noise = estimate;
        let mut c = Controller::new(s).unwrap();
        let (mut thrust, mut z) = (Vec::new(), Vec::new());
        hover_noisy(&mut c, [0.0, 0.0, 0.005], 300, 7, |k, out, y| {
            if k >= 100 {
                thrust.push(out.u[0]);
                z.push(y[2] - 3.0);
            }
        });
        let mean = thrust.iter().sum::<f64>() / thrust.len() as f64;
        let sd = (thrust.iter().map(|u| (u - mean).powi(2)).sum::<f64>() / thrust.len() as f64).sqrt();
        let z_rms = (z.iter().map(|e| e * e).sum::<f64>() / z.len() as f64).sqrt();
        (sd, z_rms)
    };
    let fly = |reference: [f64; 3]| fly_told(0.005, reference, true);
    let (fast, fast_z) = fly([0.0; 3]);
    let (slow, slow_z) = fly(DEFAULT_NOISE_REFERENCE);
    assert!(slow < fast / 3.0, "thrust sd {slow} N against {fast} N learnt at the calm rate");
    assert!(slow_z < 0.01 && slow_z < 1.5 * fast_z, "z RMS {slow_z} m against {fast_z} m");
    let (untold, untold_z) = fly_told(0.0, DEFAULT_NOISE_REFERENCE, false);
    let (learnt, learnt_z) = fly_told(0.0, DEFAULT_NOISE_REFERENCE, true);
    assert!(learnt < untold / 3.0 && learnt < 1.5 * slow, "thrust sd {learnt} N learnt, {untold} N untold, {slow} N told");
    assert!(learnt_z < 0.01 && learnt_z < 1.5 * untold_z, "z RMS {learnt_z} m learnt, {untold_z} m untold");
}

#[test]
fn before_the_z_channel_has_hovered_the_filter_assumes_a_little_z_noise() {
    // Told nothing, with 5 mm of white noise on z: in the first 10 samples, before the noise
    // estimate has its evidence, the z gain is that of `NOISE_PRIOR_Z`, so the thrust answers
    // the noise less than half as much as with the calm gain (the estimate off). Once the
    // estimate speaks the assumption is gone: in calm air it then reads no noise.
    let first_thrust_sd = |estimate: bool| {
        let mut s = tuned_instant();
        s.kalman.estimate_noise = estimate;
        let mut c = Controller::new(s).unwrap();
        let mut thrust = Vec::new();
        hover_noisy(&mut c, [0.0, 0.0, 0.005], 10, 3, |_, out, _| thrust.push(out.u[0]));
        assert_eq!(c.learnt_noise().map(|n| n[2]).unwrap_or(0.0), 0.0, "no evidence yet");
        let mean = thrust.iter().sum::<f64>() / thrust.len() as f64;
        (thrust.iter().map(|u| (u - mean).powi(2)).sum::<f64>() / thrust.len() as f64).sqrt()
    };
    let (assumed, calm) = (first_thrust_sd(true), first_thrust_sd(false));
    assert!(assumed < calm / 2.0, "thrust sd {assumed} N assuming z noise, {calm} N at the calm gain");
    assert_eq!(hover_with_noise(0.0, 0.0, true, 30).learnt_noise(), Some([0.0; 3]), "calm air reads no noise");
}

/// Hovers `c` at the reference (1, 2, 3) on the linear plant for `steps` samples, with white
/// noise of `sigma` (m) on the measured x, y and z (seeded by `seed`); `each(k, output, y)`
/// sees every step's output and the true outputs after it.
fn hover_noisy(c: &mut Controller, sigma: [f64; 3], steps: usize, seed: u64, mut each: impl FnMut(usize, &ControlOutput, &Output)) {
    use rand::SeedableRng;
    use rand_distr::Distribution;
    let model = c.model().clone();
    let u_eq = c.previous_input();
    let mut x = State::zeros();
    for (i, v) in [1.0, 2.0, 3.0].iter().enumerate() {
        x[crate::model::OUTPUT_STATE_INDEX[i]] = *v;
    }
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let unit = rand_distr::StandardNormal;
    for k in 0..steps {
        let mut y = model.c * x;
        for i in 0..3 {
            let e: f64 = unit.sample(&mut rng);
            y[i] += sigma[i] * e;
        }
        let out = step(c, y, None);
        x = linear_plant(&model, &x, &out.u, &u_eq);
        each(k, &out, &(model.c * x));
    }
}

/// The default controller on instant rotors, told `told` (m) of noise on x, y and z, with the
/// noise estimate on or off, after hovering `steps` samples with `sigma` (m) of noise on them.
fn hover_with_noise(sigma: f64, told: f64, estimate: bool, steps: usize) -> Controller {
    let mut s = tuned_instant();
    s.kalman.estimate_noise = estimate;
    for c in 0..3 {
        s.kalman.noise_std[c] = told;
    }
    let mut c = Controller::new(s).unwrap();
    hover_noisy(&mut c, [sigma; 3], steps, 11, |_, _, _| {});
    c
}

#[test]
fn the_filter_learns_the_position_noise_it_is_not_told_of_while_hovering() {
    // The first difference of the posterior residual, over what it reads per unit of noise
    // for this design: within 25 % of the true σ on every axis after 30 s of hover, nothing in
    // calm air, nothing before it has 10 samples of evidence, and no estimate when switched off.
    for sigma in [0.002, 0.005, 0.01] {
        let mut c = hover_with_noise(sigma, 0.0, true, 300);
        let learnt = c.learnt_noise().unwrap();
        for (axis, v) in learnt.iter().enumerate() {
            assert!((v / sigma - 1.0).abs() < 0.25, "σ = {sigma}: axis {axis} learnt {v}");
        }
        // Each step reports what it has learnt after its measurement.
        let out = step(&mut c, setpoint(), None);
        assert_eq!(out.diagnostics.learnt_noise, c.learnt_noise().unwrap());
        assert!(out.diagnostics.learnt_noise.iter().all(|v| (v / sigma - 1.0).abs() < 0.25));
    }
    assert_eq!(hover_with_noise(0.0, 0.0, true, 100).learnt_noise(), Some([0.0; 3]), "calm air reads no noise");
    assert_eq!(hover_with_noise(0.005, 0.0, true, 5).learnt_noise(), Some([0.0; 3]), "too little evidence");
    assert_eq!(hover_with_noise(0.005, 0.0, false, 50).learnt_noise(), None);
}

#[test]
fn learnt_noise_holds_the_box_as_stated_noise_would_and_round_trips_through_the_state() {
    // After a minute of hover with 5 mm of noise it was not told of, the controller holds the
    // soft box 6σ̂ further out, as it holds it for stated noise: from the same estimator state,
    // the x row's right-hand side is the learnt band above that of a controller without the
    // estimate. The estimate is part of the controller's state.
    let learnt = hover_with_noise(0.005, 0.0, true, 600);
    let sigma = learnt.learnt_noise().unwrap()[0];
    assert!((sigma / 0.005 - 1.0).abs() < 0.25, "learnt {sigma}");
    let st = learnt.state();
    let with = |estimate: bool| {
        let mut s = tuned_instant();
        s.kalman.estimate_noise = estimate;
        Controller::new(s).unwrap()
    };
    let mut a = with(true);
    a.set_state(&st).unwrap();
    assert_eq!(a.learnt_noise(), learnt.learnt_noise(), "the noise estimate is part of the state");
    let mut b = with(false);
    let mut trimmed = st.clone();
    let memory = trimmed.estimator.as_mut().unwrap();
    // The noise estimate's 9 values stand before the start-up's count of measurements, and
    // without the estimate the start-up is designed for no x, y noise, so it is shorter: the
    // count is that of its end.
    let n = memory.len();
    memory.drain(n - 10..n - 1);
    let ended = *hover_with_noise(0.005, 0.0, false, 100).state().estimator.unwrap().last().unwrap();
    *memory.last_mut().unwrap() = ended;
    b.set_state(&trimmed).unwrap();
    assert!(b.set_state(&st).is_err(), "a state with a noise memory does not fit a controller without one");
    let y = setpoint();
    let (mut original, oa) = (learnt, step(&mut a, y, None));
    assert_eq!(step(&mut original, y, None).u, oa.u, "restored from its state it steps as the original");
    step(&mut b, y, None);
    let row = a.constraint_names().iter().position(|n| n == "outputs.x.upper@1").unwrap();
    let moved = a.qp_snapshot().unwrap().b[row] - b.qp_snapshot().unwrap().b[row];
    let expected = crate::mpc::NOISY_POSITION_BAND * a.learnt_noise().unwrap()[0];
    assert!((moved - expected).abs() < 1e-9, "moved {moved}, expected {expected}");
    // A noise memory out of range is refused, naming the estimator, and nothing changes.
    let mut bad = st.clone();
    let memory = bad.estimator.as_mut().unwrap();
    let n = memory.len();
    memory[n - 2] = 2.0;
    let before = a.state();
    assert_eq!(a.set_state(&bad).unwrap_err().field(), "estimator");
    assert_eq!(a.state(), before);
}

#[test]
fn the_filter_starts_unsure_of_the_horizontal_forces_and_counts_its_start_up_in_its_state() {
    // Hovering at the reference on the linear plant, a constant x force of 0.5 m/s² acting
    // from the first sample, the filter told 5 mm of position noise (so that its steady state
    // learns the horizontal forces at a seventh of the calm rate): with the default start-up
    // (`initial_disturbance` [3, 3, 0]) it weighs its first residuals more on the forces: its
    // estimate of the x force (the own model's, in the estimator memory) reaches half the true
    // one by the third measurement, where the steady-state gain takes six, and the vehicle is
    // pushed off less. The count of measurements is the estimator memory's last value,
    // restored with the state and checked.
    let push = |initial: [f64; 3]| {
        let mut s = tuned_instant();
        s.kalman.initial_disturbance = initial;
        s.kalman.noise_std[..3].copy_from_slice(&[0.005; 3]);
        let mut c = Controller::new(s).unwrap();
        let model = c.model().clone();
        let u_eq = c.previous_input();
        let mut x = State::zeros();
        for (i, v) in [1.0, 2.0, 3.0].iter().enumerate() {
            x[crate::model::OUTPUT_STATE_INDEX[i]] = *v;
        }
        let (ix, iv) = (crate::model::OUTPUT_STATE_INDEX[0], crate::model::OUTPUT_STATE_INDEX[0] + 1);
        let (ts, a) = (c.settings().ts, 0.5);
        let (mut worst, mut half): (f64, Option<usize>) = (0.0, None);
        for k in 0..60 {
            let out = step(&mut c, model.c * x, None);
            x = linear_plant(&model, &x, &out.u, &u_eq);
            x[ix] += a * ts * ts / 2.0;
            x[iv] += a * ts;
            worst = worst.max((x[ix] - 1.0).abs());
            // The own model's prior: 16 states, then the forces `[x y z …]`.
            if half.is_none() && c.state().estimator.unwrap()[16] >= a / 2.0 {
                half = Some(k);
            }
        }
        (worst, half.expect("the force is learnt"), c)
    };
    let (fast, fast_half, c) = push(DEFAULT_INITIAL_DISTURBANCE);
    let (steady, steady_half, plain) = push([0.0; 3]);
    assert!(fast_half <= 2 && steady_half >= 4, "half the force learnt at sample {fast_half} with the start-up, {steady_half} without");
    assert!(fast < steady, "pushed off {fast} m with the start-up, {steady} m without");
    let st = c.state();
    let memory = st.estimator.as_ref().unwrap();
    let longest = *memory.last().unwrap();
    assert!(longest > 1.0 && longest < 1.0 + crate::mpc::STARTUP_MAX as f64, "count {longest}: the start-up ends before its cap");
    assert_eq!(memory.len(), plain.state().estimator.unwrap().len() + 1, "one value more than without a start-up");
    let mut restored = Controller::new(c.settings().clone()).unwrap();
    restored.set_state(&st).unwrap();
    assert_eq!(restored.state(), st);
    for bad in [0.0, 0.5, longest + 1.0, f64::NAN] {
        let mut wrong = st.clone();
        *wrong.estimator.as_mut().unwrap().last_mut().unwrap() = bad;
        let before = restored.state();
        assert_eq!(restored.set_state(&wrong).unwrap_err().field(), "estimator", "count {bad}");
        assert_eq!(restored.state(), before, "a refused state changes nothing");
    }
}
