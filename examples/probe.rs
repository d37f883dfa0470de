//! Scratch: closed-loop numbers of the paper scenario for several estimators.
use payload_mpc::mpc::{Controller, EstimatorKind, Settings, ControllerKind};
use payload_mpc::service::ControllerPolicy;
use payload_mpc::sim::{run, Mission};

fn show(name: &str, s: &Settings) {
    let c = Controller::new(s.clone()).unwrap();
    let mut p = ControllerPolicy::new(c);
    let r = run(&Mission::paper(), &mut p).unwrap();
    let m = &r.metrics;
    println!("{name:28} {:?} |a|={:.4} |b|={:.4} settle x={:?} y={:?} z={:?} a={:?} b={:?} os={:.4}/{:.4}/{:.4} cost={:.1} st={:?}",
        r.termination, m.max_swing.alpha, m.max_swing.beta, m.settling_time.x, m.settling_time.y, m.settling_time.z, m.settling_time.alpha, m.settling_time.beta,
        m.overshoot.x, m.overshoot.y, m.overshoot.z, m.cost, m.solver.status_counts);
}

fn main() {
    let mut s = Settings::tuned();
    s.estimator = EstimatorKind::FullState;
    for kind in [ControllerKind::MpcUnconstrained, ControllerKind::Lqr] {
        s.kind = kind; s.saturate_baselines = false;
        show(&format!("fs {} unsat", kind.name()), &s);
    }
    let mut s = Settings::tuned();
    for dist in [false, true] {
        for id in [1e-8, 1e-6, 1e-4, 1e-2] {
            for dq in [1e-8, 1e-6] {
                if !dist && dq != 1e-6 { continue; }
                s.kalman.disturbance_states = dist; s.kalman.identity = id; s.kalman.disturbance = dq;
                show(&format!("kal d={dist} id={id} dq={dq}"), &s);
            }
        }
    }
}
