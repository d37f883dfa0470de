//! Flies the paper mission a few times with the default controller, for instruction counts.
//!
//! Wall-clock timings on a shared machine are noisy; `valgrind --tool=callgrind` counts the
//! instructions of this fixed, deterministic workload instead (BENCHMARKS.md), and the printed
//! fingerprint (a hash of every applied input and measured output) shows whether a change to
//! the controller kept its arithmetic bit-identical.
//!
//! ```sh
//! cargo build --release --example paper_missions
//! valgrind --tool=callgrind target/release/examples/paper_missions [--no-scenario]
//! callgrind_annotate --inclusive=yes callgrind.out.* | grep step_with_deadline
//! ```

use payload_mpc::mpc::{Controller, ControllerPolicy, Settings};
use payload_mpc::sim::{run, Mission};

/// Missions flown (300 controller steps in all).
const RUNS: usize = 3;

fn main() {
    let mut settings = Settings::tuned();
    for arg in std::env::args().skip(1) {
        match arg.as_str() {
            "--no-scenario" => settings.scenario = None,
            other => {
                eprintln!("unknown argument {other:?}; usage: paper_missions [--no-scenario]");
                std::process::exit(2);
            }
        }
    }
    // FNV-1a over the bits of every input and output sample.
    let mut hash: u64 = 0xcbf2_9ce4_8422_2325;
    let mut mix = |v: f64| {
        for byte in v.to_bits().to_le_bytes() {
            hash = (hash ^ u64::from(byte)).wrapping_mul(0x0100_0000_01b3);
        }
    };
    let mut steps = 0;
    for _ in 0..RUNS {
        let mut policy = ControllerPolicy::new(Controller::new(settings.clone()).expect("the default settings are valid"));
        let r = run(&Mission::paper(), &mut policy).expect("the paper mission is valid");
        steps += r.samples.len();
        r.trajectory.inputs.iter().flatten().chain(r.trajectory.outputs.iter().flatten()).for_each(|&v| mix(v));
    }
    println!("{RUNS} paper missions, {steps} controller steps, fingerprint {hash:016x}");
}
