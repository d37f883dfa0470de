//! Scratch: compare QP solutions.
use payload_mpc::mpc::{Controller, EstimatorKind, Settings, SolverKind, Measurement, ReferenceInput};
use payload_mpc::model::{Output, State};

fn obj(p: &nalgebra::DMatrix<f64>, q: &[f64], z: &[f64]) -> f64 {
    let z = nalgebra::DVector::from_column_slice(z);
    0.5 * (z.transpose() * p * &z)[0] + q.iter().zip(z.iter()).map(|(a, b)| a * b).sum::<f64>()
}
fn main() {
    let mut s = Settings::tuned();
    s.estimator = EstimatorKind::FullState;
    let mut auto = Controller::new(s.clone()).unwrap();
    s.solver = SolverKind::Clarabel;
    let mut cl = Controller::new(s).unwrap();
    let model = auto.model().clone();
    let u_eq = auto.previous_input();
    let mut x = State::zeros();
    let r = Output::from_column_slice(&[1.0, 2.0, 3.0, 0.0, 0.0, 0.0, 0.0, 0.0]);
    for k in 0..30 {
        let m = Measurement { outputs: model.c * x, state: Some(x), reference: ReferenceInput::Setpoint(r) };
        let a = auto.step(&m).unwrap();
        let c = cl.step(&m).unwrap();
        if (a.u - c.u).norm() > 1e-6 * a.u.norm() {
            println!("k={k} auto {:?} {:?} it {} active {:?} slacks {:?}", a.u.as_slice(), a.diagnostics.path, a.diagnostics.iterations, a.diagnostics.active, a.diagnostics.slacks);
            println!("      clar {:?} {:?} it {} active {:?} slacks {:?}", c.u.as_slice(), c.diagnostics.path, c.diagnostics.iterations, c.diagnostics.active, c.diagnostics.slacks);
        }
        x = model.a * x + model.b * (a.u - u_eq);
    }
    println!("final y {:?}", (model.c * x).as_slice());
}
