//! Soak test: 256 sessions stepping at 100 Hz over StepStream for 10 minutes while sweeps run, on loopback.
//!
//! Prints one line per report interval (steps, p50/p99/max step latency, errors, missed ticks,
//! resident memory, live sessions, evictions, sweep missions) and a verdict; exits 1 when the
//! run fails what must hold on any machine (`SoakReport::failures`: no error, no stall, every
//! session stepping, abandoned sessions evicted, resident memory grown by at most
//! `--max-rss-growth` after warm-up).
//!
//! ```sh
//! cargo run --release --example soak                       # the full 10-minute run
//! cargo run --release --example soak -- --duration-s 30 --report-every-s 5 --max-rss-growth 0.25
//!                                                          # what scripts/test-all.sh runs
//! cargo run --release --example soak -- --store target/soak.redb   # sessions durable
//! ```

mod engine;

use std::time::Duration;

use clap::Parser;

/// Command-line options (defaults: the issue's load).
#[derive(Debug, Parser)]
struct Args {
    /// How long the load runs (s).
    #[arg(long, default_value_t = 600.0)]
    duration_s: f64,
    /// Sessions stepping at once.
    #[arg(long, default_value_t = 256)]
    sessions: usize,
    /// Steps per second per session.
    #[arg(long, default_value_t = 100.0)]
    rate_hz: f64,
    /// Missions per sweep (0: no sweeps).
    #[arg(long, default_value_t = 16)]
    sweep_missions: usize,
    /// One abandoned REST session per this many ms (0: no churn).
    #[arg(long, default_value_t = 100)]
    churn_ms: u64,
    /// Report interval (s).
    #[arg(long, default_value_t = 30.0)]
    report_every_s: f64,
    /// Largest allowed resident-memory growth after warm-up, as a fraction.
    #[arg(long, default_value_t = 0.10)]
    max_rss_growth: f64,
    /// Keep the sessions durable in this store file (created fresh: an existing file is
    /// refused), as `payload-mpc serve` does by default; without it, in memory.
    #[arg(long, value_name = "PATH")]
    store: Option<std::path::PathBuf>,
}

#[tokio::main]
async fn main() {
    let args = Args::parse();
    if !(args.duration_s > 0.0 && args.rate_hz > 0.0 && args.report_every_s > 0.0) {
        eprintln!("error: --duration-s, --rate-hz and --report-every-s must be positive");
        std::process::exit(2);
    }
    let mut cfg = engine::SoakConfig::standard(Duration::from_secs_f64(args.duration_s));
    cfg.sessions = args.sessions;
    cfg.rate_hz = args.rate_hz;
    cfg.sweep_missions = args.sweep_missions;
    cfg.report_every = Duration::from_secs_f64(args.report_every_s);
    cfg.churn_every = (args.churn_ms > 0).then(|| Duration::from_millis(args.churn_ms));
    if let Some(path) = &args.store {
        if path.exists() {
            eprintln!("error: --store {}: the file exists; the soak starts from an empty store", path.display());
            std::process::exit(2);
        }
    }
    cfg.store = args.store.clone();
    println!(
        "soak: {} sessions at {} Hz over StepStream, sweeps of {} missions, REST churn every {:?}, idle TTL {:?}, {} s, sessions {}",
        cfg.sessions,
        cfg.rate_hz,
        cfg.sweep_missions,
        cfg.churn_every,
        cfg.idle_ttl,
        args.duration_s,
        cfg.store.as_ref().map_or_else(|| "in memory".to_string(), |p| format!("durable in {}", p.display()))
    );
    println!("{}", engine::HEADER);
    let report = engine::run(cfg.clone(), |i| println!("{}", engine::format_interval(i))).await;
    let growth = report.rss_growth();
    println!(
        "steps {} of {} nominal ({:.1} %), errors {}, max latency {:.0} µs, fewest steps of a session {}, sweep missions {}, evicted {}, RSS growth after warm-up {}",
        report.steps,
        report.nominal_steps,
        100.0 * report.steps as f64 / report.nominal_steps.max(1) as f64,
        report.errors,
        report.max_us,
        report.min_session_steps,
        report.sweep_missions,
        report.evicted,
        growth.map_or_else(|| "unknown".to_string(), |g| format!("{:+.1} %", 100.0 * g))
    );
    let failures = report.failures(&cfg, args.max_rss_growth);
    for f in &failures {
        println!("failed: {f}");
    }
    if !failures.is_empty() {
        println!("FAIL");
        std::process::exit(1);
    }
    println!("PASS");
}
