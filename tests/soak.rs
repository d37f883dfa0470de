//! The soak test's 30-second version: 256 sessions at 100 Hz over StepStream while sweeps run and REST sessions churn.
//!
//! The long run is `cargo run --release --example soak` (10 minutes; BENCHMARKS.md). Here the
//! same engine runs for 30 s and the test checks what must hold whatever the machine's speed:
//! no errors, every interval made progress (no stall), every session stepped, abandoned
//! sessions were evicted so the live count stayed bounded, sweeps completed, and resident
//! memory stayed flat after warm-up. Latencies are printed, not asserted (shared machines).

#[path = "../examples/soak/engine.rs"]
mod engine;

use std::time::Duration;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn thirty_seconds_of_256_sessions_at_100_hz_with_sweeps() {
    let mut cfg = engine::SoakConfig::standard(Duration::from_secs(30));
    cfg.report_every = Duration::from_secs(5);
    let ttl = cfg.idle_ttl;
    let churn = cfg.churn_every.unwrap();
    println!("{}", engine::HEADER);
    let report = engine::run(cfg.clone(), |i| println!("{}", engine::format_interval(i))).await;
    println!(
        "steps {} of {} nominal, max latency {:.0} µs, fewest steps of a session {}, sweep missions {}, evicted {}, RSS growth {:?}",
        report.steps, report.nominal_steps, report.max_us, report.min_session_steps, report.sweep_missions, report.evicted,
        report.rss_growth()
    );

    assert_eq!(report.errors, 0, "errors: {:?}", report.error_samples);
    assert_eq!(report.intervals.len(), 6);
    for i in &report.intervals {
        assert!(i.steps > 0, "no step answered in the interval ending at {:.1} s: a stall", i.t_s);
    }
    // Every session kept stepping: at least a tenth of its nominal 3000 steps.
    assert!(report.min_session_steps >= 300, "a session made only {} steps", report.min_session_steps);
    assert!(report.max_us < 5e6, "a step took {:.1} s: a stall", report.max_us / 1e6);
    assert!(report.sweep_missions > 0, "no sweep mission completed");
    // Churned sessions live about one TTL plus one eviction period: the gauge stays bounded.
    let churn_alive = (ttl.as_secs_f64() + 2.0) / churn.as_secs_f64();
    let bound = cfg.sessions as f64 + 2.0 * churn_alive;
    for i in &report.intervals {
        let live = i.sessions.expect("the sessions gauge is scraped");
        assert!(live <= bound, "{live} sessions alive at {:.1} s, bound {bound}", i.t_s);
    }
    assert!(report.evicted >= 100.0, "only {} abandoned sessions evicted", report.evicted);
    if let Some(growth) = report.rss_growth() {
        assert!(growth <= 0.25, "resident memory grew {:.1} % after warm-up", 100.0 * growth);
    }
}
