//! The closed loop of the example and of the tests: the nonlinear plant (RK4 at `dt`) flown by a server session, one step per controller sample.

use std::collections::BTreeMap;

use payload_mpc::model::{output, rk4_step, Input, Params, State};
use payload_mpc_client::{Session, Status};

/// What a flight measured on the plant's fine (`dt`) trajectory.
#[derive(Debug, Clone)]
pub struct Flight {
    /// max |α| (rad).
    pub max_alpha: f64,
    /// max |β| (rad).
    pub max_beta: f64,
    /// Distance from the final position to the setpoint (m).
    pub final_position_error: f64,
    /// Controller steps taken.
    pub steps: u64,
    /// How often each step status came back.
    pub statuses: BTreeMap<Status, u64>,
}

/// The paper's swing bounds |α| ≤ 0.1047 rad, |β| ≤ 0.1745 rad.
pub const SWING_BOUNDS: (f64, f64) = (0.1047, 0.1745);

/// Flies `session` (a full-state session of sampling time `ts`) from rest at the origin for
/// `duration` s towards `setpoint`: at each sample it sends the measured outputs and state,
/// then holds the answered input over `ts / dt` RK4 steps of the paper's plant.
pub async fn fly(
    session: &mut Session,
    duration: f64,
    ts: f64,
    dt: f64,
    setpoint: [f64; 3],
) -> Result<Flight, Box<dyn std::error::Error + Send + Sync>> {
    let params = Params::default();
    let substeps = (ts / dt).round() as usize;
    let samples = (duration / ts).round() as u64;
    let mut x = State::zeros();
    let mut flight =
        Flight { max_alpha: 0.0, max_beta: 0.0, final_position_error: f64::NAN, steps: 0, statuses: BTreeMap::new() };
    for _ in 0..samples {
        let outputs: [f64; 8] = output(&x).into();
        let state: [f64; 16] = x.into();
        let reply = session.step(outputs, Some(state)).await?;
        *flight.statuses.entry(reply.status).or_default() += 1;
        flight.steps += 1;
        let u = Input::from(reply.u);
        for _ in 0..substeps {
            x = rk4_step(&params, &x, &u, dt)?;
            flight.max_alpha = flight.max_alpha.max(x[12].abs());
            flight.max_beta = flight.max_beta.max(x[14].abs());
        }
    }
    let e = [x[0] - setpoint[0], x[2] - setpoint[1], x[4] - setpoint[2]];
    flight.final_position_error = e.iter().map(|v| v * v).sum::<f64>().sqrt();
    Ok(flight)
}
