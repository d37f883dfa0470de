//! The core alone, no server: fly the paper mission, then the same mission in a side wind.
//!
//! A package of its own that depends on `payload-mpc` with `default-features = false`, so it
//! builds and runs without the service, the transports or the durable store (and without
//! tokio, tonic, axum or redb in its dependency tree):
//!
//! ```sh
//! cargo run --release -p payload-mpc-core-example
//! ```
//!
//! It uses the three core modules only: `model` (the plant's parameters), `mpc` (the default
//! controller, `Settings::tuned()`, wrapped as a simulator policy) and `sim` (the nonlinear plant
//! and the mission's metrics). It exits with 1 if the calm mission breaks a swing bound, so it
//! doubles as a smoke test of the core build.

use payload_mpc::mpc::{Controller, ControllerPolicy, Settings};
use payload_mpc::sim::{run, Mission, MissionResult, Termination};

/// The paper's swing bounds (rad): |α| ≤ 6°, |β| ≤ 10°.
const SWING_BOUNDS: [f64; 2] = [0.1047, 0.1745];

fn fly(label: &str, mission: &Mission) -> MissionResult {
    let controller = Controller::new(Settings::tuned()).expect("the default settings are valid");
    let mut policy = ControllerPolicy::new(controller);
    let r = run(mission, &mut policy).expect("the mission is valid");
    let m = &r.metrics;
    let settle = |t: Option<f64>| t.map_or("never".to_string(), |t| format!("{t:.2} s"));
    println!("{label}:");
    println!("  termination      {:?}", r.termination);
    println!("  max |alpha|      {:.4} rad (bound {})", m.max_swing.alpha, SWING_BOUNDS[0]);
    println!("  max |beta|       {:.4} rad (bound {})", m.max_swing.beta, SWING_BOUNDS[1]);
    println!(
        "  settling x/y/z   {} / {} / {}",
        settle(m.settling_time.x),
        settle(m.settling_time.y),
        settle(m.settling_time.z)
    );
    let last = r.trajectory.outputs.last().expect("a mission records its outputs");
    println!("  final position   ({:.3}, {:.3}, {:.3}) m", last[0], last[1], last[2]);
    r
}

fn main() -> std::process::ExitCode {
    let calm = fly("paper mission, calm air", &Mission::paper());

    // A steady 0.3 N side force on the vehicle from t = 5 s: the offset-free estimator learns it
    // and the position returns to the reference.
    let mut windy = Mission::paper();
    windy.duration = 15.0;
    windy.wind.mean = [0.0, 0.3, 0.0];
    windy.wind.onset = 5.0;
    fly("paper mission, 0.3 N side force from 5 s", &windy);

    let within = calm.metrics.max_swing.alpha <= SWING_BOUNDS[0] && calm.metrics.max_swing.beta <= SWING_BOUNDS[1];
    if calm.termination == Termination::Completed && within {
        std::process::ExitCode::SUCCESS
    } else {
        eprintln!("the calm paper mission left its swing bounds or did not complete");
        std::process::ExitCode::FAILURE
    }
}
