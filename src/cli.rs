//! The command line: arguments (clap), reading the mission, writing summary/JSON/CSV/SVG, exit codes.
//!
//! Exit codes: 0 when the command ran (a mission that ended early is a result, not a failure),
//! 2 for bad input (arguments, an unreadable file, an invalid mission; one line on stderr,
//! `error: <field path>: <expected vs got>`), 1 when the output cannot be written.

use std::fmt::Write as _;
use std::io::{Read, Write};
use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Args, Parser, Subcommand, ValueEnum};

mod sweep;

use payload_mpc::doc::{self, CompareDoc, ResultDoc};
use payload_mpc::mpc::ControllerKind;
use payload_mpc::service::{self, MissionSpec};
use payload_mpc::sim::{MissionResult, Termination};

/// Constrained predictive control of a quadrotor with a cable-suspended payload.
#[derive(Debug, Parser)]
#[command(name = "payload-mpc", version, about, long_about = None)]
pub struct Cli {
    /// What to do.
    #[command(subcommand)]
    pub command: Command,
}

/// The subcommands.
#[derive(Debug, Subcommand)]
pub enum Command {
    /// Fly a mission on the nonlinear plant and report how it went.
    ///
    /// The mission is a JSON document (every field optional; `{}` is the paper scenario with
    /// the default constrained MPC). `--print-defaults` shows every field with its value.
    Mission(MissionArgs),
    /// Serve controller sessions, missions and sweeps over gRPC and HTTP until SIGINT/SIGTERM.
    ///
    /// Every flag has an environment variable (shown in `--help`); defaults bind loopback only.
    Serve(ServeArgs),
    /// Run a named grid of missions and print a pass/fail table against stated thresholds.
    ///
    /// `suite robustness` flies the robustness grid (steady forces on the vehicle and the
    /// payload, sensor noise, payload mismatch, initial swing, rotor lag, gusts and mixes of
    /// them; docs/robustness.md) for each estimator asked for. Exit 0 when it ran, whatever
    /// the verdicts; `--strict` makes a failed case exit 3.
    Suite(SuiteArgs),
    /// Fly a sweep, or one shard of it, and write one record per mission (NDJSON or CSV).
    ///
    /// The file is the body of `POST /v1/sweeps` (`missions`, or `base` with `grid`; `repeat`
    /// flies each with consecutive seeds). `--shard I/N` flies every N-th mission from I, so N
    /// machines (a Slurm array, a Kubernetes Indexed Job; docs/deploy.md) share a sweep.
    Sweep(sweep::SweepArgs),
    /// Put the records of a sweep's shards back together (byte for byte what one process
    /// writes), or summarise a sweep: terminations and statistics of every metric.
    Merge(sweep::MergeArgs),
}

/// The suites `payload-mpc suite` knows.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum SuiteName {
    /// Forces, noise, mismatch, initial swing, lag, gusts, combinations.
    Robustness,
}

/// Estimators the suite can fly.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum SuiteEstimator {
    /// Kalman filter from outputs only (the default controller).
    Kalman,
    /// Measured full state.
    FullState,
    /// The paper's independent model.
    IndependentModel,
}

/// Arguments of `payload-mpc suite`.
#[derive(Debug, Args)]
pub struct SuiteArgs {
    /// Which suite.
    #[arg(value_enum)]
    pub suite: SuiteName,
    /// The short grid the tests run (one or two cases per group).
    #[arg(long, conflicts_with = "wide")]
    pub quick: bool,
    /// The wide grid instead of the named one: 435 missions over products of payload, cable,
    /// noise, lag, wind from the start, the vehicle's mass and inertia, gusts over 20 seeds and
    /// sensor biases, each held to completing within 1.5× the swing bounds, with a table of how
    /// many were lost and how many stayed within 1.1× and 1.5× per group.
    #[arg(long)]
    pub wide: bool,
    /// Estimators to fly the grid with (repeat the flag); default: kalman and full-state.
    #[arg(long, value_enum)]
    pub estimator: Vec<SuiteEstimator>,
    /// A JSON file (or `-`) with a `controller` object, as in the mission JSON, to fly instead
    /// of the default controller (its `estimator` is replaced by each `--estimator`).
    #[arg(long, value_name = "FILE|-")]
    pub controller: Option<String>,
    /// Also measure the lag margin: the largest unmodelled actuator lag (5 ms steps up to
    /// 100 ms) the paper scenario survives.
    #[arg(long)]
    pub lag_margin: bool,
    /// Do not tell the controller the cases' sensor noise (a controller object's own
    /// `noise_std` still applies): how a session whose client states no noise flies the grid.
    #[arg(long)]
    pub untold_noise: bool,
    /// `table` (default) or `json`.
    #[arg(long, value_enum, default_value_t = SuiteFormat::Table)]
    pub format: SuiteFormat,
    /// Exit 3 when any case fails.
    #[arg(long)]
    pub strict: bool,
    /// Write the output to FILE instead of standard output.
    #[arg(long, short, value_name = "FILE")]
    pub output: Option<PathBuf>,
}

/// How suite results are written.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum SuiteFormat {
    /// One row per case, failures spelled out, a summary per group.
    Table,
    /// Every case with every measured value, as JSON.
    Json,
}

/// Arguments of `payload-mpc serve`.
#[derive(Debug, Args)]
pub struct ServeArgs {
    /// Address of the gRPC server.
    #[arg(long, env = "PAYLOAD_MPC_GRPC_ADDR", default_value = "127.0.0.1:50051")]
    pub grpc_addr: std::net::SocketAddr,
    /// Address of the HTTP (REST) server.
    #[arg(long, env = "PAYLOAD_MPC_HTTP_ADDR", default_value = "127.0.0.1:8080")]
    pub http_addr: std::net::SocketAddr,
    /// Require `Authorization: Bearer <token>` (visible ASCII, not empty) on every API call;
    /// health, readiness, metrics and the API docs stay open.
    #[arg(long, env = "PAYLOAD_MPC_AUTH_TOKEN", hide_env_values = true)]
    pub auth_token: Option<String>,
    /// Most sessions alive at once.
    #[arg(long, env = "PAYLOAD_MPC_MAX_SESSIONS", default_value_t = 10_000)]
    pub max_sessions: usize,
    /// Largest controller design a session, a mission or a sweep's mission may ask for (MiB):
    /// long horizons with long control horizons take memory and build time for every distinct
    /// design.
    #[arg(long, env = "PAYLOAD_MPC_MAX_DESIGN_MB", default_value_t = 64)]
    pub max_design_mb: usize,
    /// Seconds after which an unused session is evicted.
    #[arg(long, env = "PAYLOAD_MPC_IDLE_TTL_S", default_value_t = 600)]
    pub idle_ttl_s: u64,
    /// Most missions in one sweep.
    #[arg(long, env = "PAYLOAD_MPC_MAX_SWEEP_MISSIONS", default_value_t = 10_000)]
    pub max_sweep_missions: usize,
    /// Most integration steps (duration / dt) in one mission.
    #[arg(long, env = "PAYLOAD_MPC_MAX_MISSION_STEPS", default_value_t = 10_000_000)]
    pub max_mission_steps: u64,
    /// Largest recorded result (trajectory and controller samples) one mission request, or a
    /// sweep that keeps trajectories, may hold (MiB); over it the request is refused naming
    /// the `record_every` that would fit. The JSON answer is about twice as large.
    #[arg(long, env = "PAYLOAD_MPC_MAX_RESULT_MB", default_value_t = 64)]
    pub max_result_mb: usize,
    /// Seconds to wait for in-flight requests after SIGTERM or Ctrl-C before closing the
    /// connections still open.
    #[arg(long, env = "PAYLOAD_MPC_DRAIN_TIMEOUT_S", default_value_t = 25.0)]
    pub drain_timeout_s: f64,
    /// Requests served at once per transport before new ones are shed (503 / UNAVAILABLE).
    #[arg(long, env = "PAYLOAD_MPC_CONCURRENCY_LIMIT", default_value_t = 512)]
    pub concurrency_limit: usize,
    /// Most gRPC calls (HTTP/2 streams, open StepStreams included) at once on one connection;
    /// a client opening more waits for one to end.
    #[arg(long, env = "PAYLOAD_MPC_MAX_STREAMS_PER_CONNECTION", default_value_t = 256)]
    pub max_streams_per_connection: u32,
    /// Most connections open at once, both ports together; one more is answered 503 /
    /// RESOURCE_EXHAUSTED and closed. Lowered at start to what the open-file limit allows
    /// (the soft limit is first raised to the hard one).
    #[arg(long, env = "PAYLOAD_MPC_MAX_CONNECTIONS", default_value_t = 4096)]
    pub max_connections: usize,
    /// Seconds a new connection has to send its first 24 bytes (the HTTP/2 preface; any
    /// HTTP/1 request head is longer) and to finish its TLS handshake before it is closed.
    #[arg(long, env = "PAYLOAD_MPC_PREFACE_TIMEOUT_S", default_value_t = 10.0)]
    pub preface_timeout_s: f64,
    /// Seconds an HTTP/1 request head may take to arrive in full; also the longest idle time
    /// of a REST keep-alive connection between two requests.
    #[arg(long, env = "PAYLOAD_MPC_HEADER_READ_TIMEOUT_S", default_value_t = 20.0)]
    pub header_read_timeout_s: f64,
    /// Log format.
    #[arg(long, env = "PAYLOAD_MPC_LOG_FORMAT", value_enum, default_value_t = LogFormat::Text)]
    pub log_format: LogFormat,
    /// File the sessions are kept in (redb; created when missing, with its journal `PATH.log`).
    /// Sessions in it are restored at start, and every acknowledged create, step, reset and
    /// delete is recorded first, as --durability promises. One server per file.
    #[arg(long, env = "PAYLOAD_MPC_STORE", value_name = "PATH", default_value = "payload-mpc-sessions.redb")]
    pub store: PathBuf,
    /// Serve both gRPC and HTTP over TLS with this PEM certificate chain (leaf first); needs
    /// --tls-key.
    #[arg(long, env = "PAYLOAD_MPC_TLS_CERT", value_name = "PEM", requires = "tls_key")]
    pub tls_cert: Option<PathBuf>,
    /// The PEM private key (PKCS#8, PKCS#1 or SEC1) of --tls-cert.
    #[arg(long, env = "PAYLOAD_MPC_TLS_KEY", value_name = "PEM", requires = "tls_cert")]
    pub tls_key: Option<PathBuf>,
    /// Name of this server among several behind one proxy: session and sweep ids start with
    /// `NAME.` so the proxy can route each id to its server (docs/deploy.md). a-z, 0-9, -.
    #[arg(long, env = "PAYLOAD_MPC_INSTANCE", value_name = "NAME")]
    pub instance: Option<String>,
    /// Keep sessions in memory only (no file; a restart forgets them).
    #[arg(long, env = "PAYLOAD_MPC_EPHEMERAL", conflicts_with = "store")]
    pub ephemeral: bool,
    /// Start on a store some of whose sessions cannot be restored (a record that fails its
    /// integrity check, or cannot be read): set those aside in the file's `quarantine` table,
    /// each logged with why, and serve the rest. Without it such a store stops the start.
    #[arg(long, conflicts_with = "ephemeral")]
    pub store_recover: bool,
    /// What an acknowledged change to a session survives. `process`: the server's death
    /// (`kill -9`, a panic, the OOM killer); it is in the store's journal before the reply and
    /// fsync'd within a second, so a power cut or kernel crash can lose the last second.
    /// `power`: a power cut too; it is fsync'd before the reply (slower: one fsync per batch of
    /// steps).
    #[arg(
        long,
        env = "PAYLOAD_MPC_DURABILITY",
        value_name = "process|power",
        default_value = "process",
        value_parser = durability,
        conflicts_with = "ephemeral"
    )]
    pub durability: service::Durability,
}

/// `--durability`, by the policy's own names.
fn durability(s: &str) -> Result<service::Durability, String> {
    s.parse().map_err(|e: payload_mpc::model::UnknownName| e.to_string())
}

/// How the server logs (the level comes from `RUST_LOG`, default `info`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum LogFormat {
    /// Human-readable lines.
    Text,
    /// One JSON object per line.
    Json,
}

/// Arguments of `payload-mpc mission`.
#[derive(Debug, Args)]
pub struct MissionArgs {
    /// Mission JSON file, or `-` for standard input. Without it: `{}` (the paper scenario).
    #[arg(value_name = "FILE|-")]
    pub file: Option<String>,
    /// Output format.
    #[arg(long, value_enum, default_value_t = Format::Summary)]
    pub format: Format,
    /// Fly the constrained MPC, the unconstrained MPC, LQR and the nonlinear law on the same scenario.
    #[arg(long)]
    pub compare: bool,
    /// Write the output to FILE instead of standard output.
    #[arg(long, short, value_name = "FILE")]
    pub output: Option<PathBuf>,
    /// Print the effective mission JSON (every default filled in) and do not fly it.
    #[arg(long)]
    pub print_defaults: bool,
}

/// How results are written.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Format {
    /// A table in the style of the paper's Table 3, one row per controller.
    Summary,
    /// The result document (with `--compare`: `{"results": [...]}`), compact JSON.
    Json,
    /// The trajectory: t, outputs, inputs, references (with `--compare`: a controller column).
    Csv,
    /// A figure: the paper's Figure 2 panels (with `--compare`: Figure 3, the controllers overlaid).
    Svg,
}

/// Why a command failed, and so its exit code.
#[derive(Debug)]
enum Failure {
    /// Bad input: exit 2.
    Input(String),
    /// Output could not be written: exit 1.
    Output(String),
    /// `--strict` and some case failed: exit 3 (the output was written).
    Verdict,
    /// Standard output was closed by its reader (`| head`): stop, exit 0.
    Closed,
}

/// Parses the arguments, runs the command and returns its exit code.
pub fn main() -> ExitCode {
    let cli = Cli::parse();
    match run(&cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(Failure::Input(msg)) => {
            eprintln!("error: {msg}");
            ExitCode::from(2)
        }
        Err(Failure::Output(msg)) => {
            eprintln!("error: {msg}");
            ExitCode::from(1)
        }
        Err(Failure::Verdict) => ExitCode::from(3),
        Err(Failure::Closed) => ExitCode::SUCCESS,
    }
}

fn run(cli: &Cli) -> Result<(), Failure> {
    match &cli.command {
        Command::Mission(args) => mission(args),
        Command::Serve(args) => serve(args),
        Command::Suite(args) => suite(args),
        Command::Sweep(args) => sweep::sweep(args),
        Command::Merge(args) => sweep::merge(args),
    }
}

fn suite(args: &SuiteArgs) -> Result<(), Failure> {
    use payload_mpc::mpc::EstimatorKind;
    use payload_mpc::service::{lag_margin, robustness_cases, run_suite_told, Grid};

    // The controller object, each estimator set in it and the whole read as a mission's
    // controller is: the preset's links (the assumed lag goes with the Kalman filter) apply.
    let base = match &args.controller {
        None => serde_json::Map::new(),
        Some(file) => {
            let text = read_input(Some(file), "the controller")?;
            let value: serde_json::Value = serde_json::from_str(&text)
                .map_err(|e| Failure::Input(format!("{file}: not JSON: {e}")))?;
            match value.get("controller") {
                Some(serde_json::Value::Object(controller)) => controller.clone(),
                _ => {
                    return Err(Failure::Input(format!(
                        "{file}: expected an object with a `controller` object"
                    )))
                }
            }
        }
    };
    let controller_with = |estimator: EstimatorKind| {
        let mut controller = base.clone();
        controller.insert("estimator".into(), estimator.name().into());
        let doc = serde_json::json!({ "controller": controller }).to_string();
        doc::parse_mission(&doc).map(|spec| spec.controller).map_err(|e| {
            let place = args.controller.as_deref().unwrap_or("the default controller");
            Failure::Input(format!("{place}: {}", one_line(&e.to_string())))
        })
    };
    let estimators = if args.estimator.is_empty() {
        vec![SuiteEstimator::Kalman, SuiteEstimator::FullState]
    } else {
        args.estimator.clone()
    };
    let SuiteName::Robustness = args.suite;
    let cases = robustness_cases(if args.quick {
        Grid::Quick
    } else if args.wide {
        Grid::Wide
    } else {
        Grid::Full
    });
    let mut table = String::new();
    let mut json = Vec::new();
    let mut failed = 0usize;
    for e in estimators {
        let settings = controller_with(match e {
            SuiteEstimator::Kalman => EstimatorKind::Kalman,
            SuiteEstimator::FullState => EstimatorKind::FullState,
            SuiteEstimator::IndependentModel => EstimatorKind::IndependentModel,
        })?;
        let name = settings.estimator.name();
        let total = cases.len();
        let report = |done: usize, total: usize| {
            if std::io::IsTerminal::is_terminal(&std::io::stderr()) {
                eprint!("\r{name}: {done}/{total} missions");
            }
        };
        let results = run_suite_told(&cases, &settings, !args.untold_noise, Some(&report));
        if std::io::IsTerminal::is_terminal(&std::io::stderr()) {
            eprintln!();
        }
        let passed = results.iter().filter(|r| r.pass()).count();
        failed += total - passed;
        let margin = args.lag_margin.then(|| lag_margin(&settings, 0.005, 0.1));
        let _ = writeln!(
            table,
            "## estimator {name}: {passed} of {total} cases pass\n"
        );
        let _ = writeln!(
            table,
            "| case | verdict | max \\|α\\| | max \\|β\\| | checks (measured / limit) |"
        );
        let _ = writeln!(table, "|---|---|---|---|---|");
        for r in &results {
            let checks: Vec<String> = r
                .checks
                .iter()
                .map(|c| {
                    format!(
                        "{}{} {} / {}",
                        if c.pass { "" } else { "**FAIL** " },
                        c.name,
                        fmt_value(c.value),
                        fmt_value(c.limit)
                    )
                })
                .collect();
            let _ = writeln!(
                table,
                "| {} | {} | {:.4} | {:.4} | {} |",
                r.name,
                if r.pass() { "pass" } else { "FAIL" },
                r.max_swing[0],
                r.max_swing[1],
                checks.join("; ")
            );
        }
        let mut groups: Vec<&str> = Vec::new();
        for r in &results {
            if !groups.contains(&r.group) {
                groups.push(r.group);
            }
        }
        let _ = writeln!(table, "\n| group | pass |\n|---|---|");
        for g in &groups {
            let of: Vec<_> = results.iter().filter(|r| r.group == *g).collect();
            let _ = writeln!(
                table,
                "| {g} | {} / {} |",
                of.iter().filter(|r| r.pass()).count(),
                of.len()
            );
        }
        if args.wide {
            // The outcome in three grades, as the wide grid is read: lost, within 1.1×, 1.5×.
            let _ = writeln!(table, "\n| group | missions | lost | swing ≤ 1.1× | swing ≤ 1.5× |\n|---|---|---|---|---|");
            for g in &groups {
                let of: Vec<_> = results.iter().filter(|r| r.group == *g).collect();
                let flown: Vec<f64> = of
                    .iter()
                    .filter(|r| r.termination == "completed")
                    .map(|r| r.checks.iter().find(|c| c.name == "swing").map_or(f64::INFINITY, |c| c.value))
                    .collect();
                let within = |f: f64| flown.iter().filter(|v| **v <= f).count();
                let _ = writeln!(
                    table,
                    "| {g} | {} | {} | {} | {} |",
                    of.len(),
                    of.len() - flown.len(),
                    within(1.1),
                    within(1.5)
                );
            }
        }
        if let Some((m, per)) = &margin {
            let _ = writeln!(
                table,
                "\nlag margin (unmodelled, same τ on all inputs): {:.0} ms",
                m * 1e3
            );
            let row: Vec<String> = per
                .iter()
                .map(|(t, ok)| format!("{:.0}ms:{}", t * 1e3, if *ok { "ok" } else { "lost" }))
                .collect();
            let _ = writeln!(table, "{}", row.join(" "));
        }
        let _ = writeln!(table);
        json.push(serde_json::json!({
            "estimator": name,
            "passed": passed,
            "total": total,
            "lag_margin_s": margin.as_ref().map(|(m, _)| *m),
            "lag_sweep": margin.as_ref().map(|(_, per)| per.iter().map(|(t, ok)| serde_json::json!({"tau": t, "ok": ok})).collect::<Vec<_>>()),
            "cases": results.iter().map(|r| serde_json::json!({
                "group": r.group,
                "name": r.name,
                "pass": r.pass(),
                "termination": r.termination,
                "max_swing": {"alpha": r.max_swing[0], "beta": r.max_swing[1]},
                "checks": r.checks.iter().map(|c| serde_json::json!({
                    "name": c.name,
                    "value": c.value.is_finite().then_some(c.value),
                    "limit": c.limit,
                    "pass": c.pass,
                })).collect::<Vec<_>>(),
            })).collect::<Vec<_>>(),
        }));
    }
    let out = match args.format {
        SuiteFormat::Table => table,
        SuiteFormat::Json => {
            serde_json::json!({ "suite": "robustness", "quick": args.quick, "wide": args.wide, "results": json })
                .to_string()
                + "\n"
        }
    };
    write_output(args.output.as_ref(), &out)?;
    if args.strict && failed > 0 {
        return Err(Failure::Verdict);
    }
    Ok(())
}

fn fmt_value(v: f64) -> String {
    if !v.is_finite() {
        "never".into()
    } else if v != 0.0 && (v.abs() < 1e-3 || v.abs() >= 1e4) {
        format!("{v:.2e}")
    } else {
        format!("{v:.4}")
    }
}

fn serve(args: &ServeArgs) -> Result<(), Failure> {
    use payload_mpc::server::{self, ServerOptions};
    use payload_mpc::service::{Limits, Service, WorkLimits};

    let filter = tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "info".into());
    // Colour codes only on a terminal: logs piped to a file or a supervisor stay plain text.
    let builder = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stdout()));
    match args.log_format {
        LogFormat::Text => builder.init(),
        LogFormat::Json => builder.json().init(),
    }
    if args.max_sessions == 0
        || args.idle_ttl_s == 0
        || args.max_sweep_missions == 0
        || args.concurrency_limit == 0
        || args.max_streams_per_connection == 0
        || args.max_connections == 0
    {
        return Err(Failure::Input(
            "--max-sessions, --idle-ttl-s, --max-sweep-missions, --concurrency-limit, \
             --max-streams-per-connection and --max-connections must be positive"
                .into(),
        ));
    }
    let seconds = |flag: &str, s: f64| {
        std::time::Duration::try_from_secs_f64(s)
            .ok()
            .filter(|d| !d.is_zero())
            .ok_or_else(|| Failure::Input(format!("{flag}: expected seconds > 0, got {s}")))
    };
    let asked = payload_mpc::api::conn::ConnectionOptions {
        max_connections: args.max_connections,
        preface_timeout: seconds("--preface-timeout-s", args.preface_timeout_s)?,
        header_read_timeout: seconds("--header-read-timeout-s", args.header_read_timeout_s)?,
    };
    // Idle sockets past the soft limit (often 1024) would lock both ports out: raise it to the
    // hard limit, and keep the connection cap inside what is left.
    let connections = match payload_mpc::api::conn::raise_fd_limit() {
        Ok(Some(limit)) => {
            let (fitted, lowered) = asked.fitted(limit);
            if lowered {
                tracing::warn!(
                    asked = asked.max_connections,
                    max_connections = fitted.max_connections,
                    open_file_limit = limit,
                    "--max-connections lowered to fit the open-file limit"
                );
            }
            fitted
        }
        Ok(None) => asked,
        Err(e) => {
            tracing::warn!(error = %e, "cannot read or raise the open-file limit; the connection cap is as asked");
            asked
        }
    };
    let limits = Limits {
        max_sessions: args.max_sessions,
        idle_ttl: std::time::Duration::from_secs(args.idle_ttl_s),
        max_design_bytes: args.max_design_mb.saturating_mul(1 << 20),
        ..Limits::default()
    };
    let work = WorkLimits {
        max_sweep_missions: args.max_sweep_missions,
        max_mission_steps: args.max_mission_steps,
        max_design_bytes: args.max_design_mb.saturating_mul(1 << 20),
        max_result_bytes: args.max_result_mb.saturating_mul(1 << 20),
        ..WorkLimits::default()
    };
    if let Some(t) = &args.auth_token {
        payload_mpc::api::auth::validate_token(t)
            .map_err(|why| Failure::Input(format!("--auth-token (or PAYLOAD_MPC_AUTH_TOKEN) {why}")))?;
    }
    let mut options = ServerOptions::default();
    options.drain_timeout = Some(
        std::time::Duration::try_from_secs_f64(args.drain_timeout_s)
            .map_err(|_| Failure::Input(format!("--drain-timeout-s: expected seconds >= 0, got {}", args.drain_timeout_s)))?,
    );
    options.connections = connections;
    options.grpc.auth_token = args.auth_token.clone();
    options.grpc.concurrency_limit = args.concurrency_limit;
    options.grpc.max_streams_per_connection = args.max_streams_per_connection;
    options.rest.auth_token = args.auth_token.clone();
    options.rest.concurrency_limit = args.concurrency_limit;
    if let (Some(cert), Some(key)) = (&args.tls_cert, &args.tls_key) {
        let identity = payload_mpc::api::tls::TlsIdentity::from_files(cert, key)
            .map_err(|e| Failure::Input(format!("--tls-cert/--tls-key: {e}")))?;
        options.tls = Some(identity);
    }
    let store_failure = |e: payload_mpc::service::StoreError| Failure::Input(format!("--store: {e}"));
    let (service, set_aside) = if args.ephemeral {
        (Service::with_clock(limits, work, server::TokioClock), 0)
    } else {
        let options = service::StoreOptions { recover: args.store_recover, durability: args.durability };
        let (service, set_aside) =
            Service::durable_with(limits, work, server::TokioClock, &args.store, options).map_err(store_failure)?;
        for q in &set_aside {
            tracing::warn!(session = %q.id, reason = %q.reason, "session set aside in the store's quarantine table");
        }
        (service, set_aside.len())
    };
    let store = if args.ephemeral { "memory (--ephemeral)".to_string() } else { args.store.display().to_string() };
    let durability = if args.ephemeral { "none" } else { args.durability.name() };
    let restored = service.sessions.len();
    let service = match &args.instance {
        Some(name) => service.with_instance(name).map_err(|e| Failure::Input(format!("--instance: {}", e.reason())))?,
        None => service,
    };
    let runtime = tokio::runtime::Runtime::new().map_err(|e| Failure::Output(format!("starting the runtime: {e}")))?;
    let served = runtime.block_on(async {
        let grpc = tokio::net::TcpListener::bind(args.grpc_addr)
            .await
            .map_err(|e| Failure::Input(format!("--grpc-addr {}: {e}", args.grpc_addr)))?;
        let http = tokio::net::TcpListener::bind(args.http_addr)
            .await
            .map_err(|e| Failure::Input(format!("--http-addr {}: {e}", args.http_addr)))?;
        // The bound addresses, not the requested ones: with port 0 this is how a caller (a test
        // harness, a supervisor) learns the ports.
        let shown = |l: &tokio::net::TcpListener, asked| l.local_addr().unwrap_or(asked);
        let scheme = if args.tls_cert.is_some() { "https" } else { "http" };
        tracing::info!(
            grpc = %shown(&grpc, args.grpc_addr),
            http = %shown(&http, args.http_addr),
            docs = %format_args!("{scheme}://{}/docs", shown(&http, args.http_addr)),
            auth = args.auth_token.is_some(),
            tls = args.tls_cert.is_some(),
            store = %store,
            durability,
            restored,
            set_aside,
            max_connections = options.connections.max_connections,
            "payload-mpc serving"
        );
        server::run(grpc, http, service, options, server::shutdown_signal())
            .await
            .map_err(|e| Failure::Output(format!("server: {e}")))
    });
    // Dropping the runtime would wait for every blocking task (a mission of an abandoned
    // request, say) without limit; the drain timeout has already been spent.
    runtime.shutdown_timeout(std::time::Duration::from_millis(500));
    served
}

fn mission(args: &MissionArgs) -> Result<(), Failure> {
    let text = read_input(args.file.as_deref(), "the mission")?;
    let spec = doc::parse_mission(&text).map_err(|e| Failure::Input(one_line(&e.to_string())))?;
    let out = if args.print_defaults {
        doc::render_mission(&spec) + "\n"
    } else if args.compare {
        let results =
            service::run_compare(&spec).map_err(|e| Failure::Input(doc::InputError::from(e).to_string()))?;
        render(&spec, &results, args.format, true)?
    } else {
        let result =
            service::run_mission(&spec).map_err(|e| Failure::Input(doc::InputError::from(e).to_string()))?;
        render(&spec, &[(spec.controller.kind, result)], args.format, false)?
    };
    write_output(args.output.as_ref(), &out)
}

/// The text of `file` (`-`: standard input; none: `{}`), or a refusal naming it and `what` it holds.
fn read_input(file: Option<&str>, what: &str) -> Result<String, Failure> {
    match file {
        None => Ok("{}".to_string()),
        Some("-") => {
            let mut text = String::new();
            std::io::stdin()
                .read_to_string(&mut text)
                .map_err(|e| Failure::Input(format!("stdin: cannot read {what}: {e}")))?;
            Ok(text)
        }
        Some(path) => std::fs::read_to_string(path)
            .map_err(|e| Failure::Input(format!("{path}: cannot read {what}: {e}"))),
    }
}

fn write_output(path: Option<&PathBuf>, out: &str) -> Result<(), Failure> {
    match path {
        Some(p) => std::fs::write(p, out).map_err(|e| Failure::Output(format!("{}: {e}", p.display()))),
        None => {
            let mut stdout = std::io::stdout().lock();
            match stdout.write_all(out.as_bytes()).and_then(|_| stdout.flush()) {
                Ok(()) => Ok(()),
                // A closed pipe (`| head`) is the reader's choice, not a failure.
                Err(e) if e.kind() == std::io::ErrorKind::BrokenPipe => Ok(()),
                Err(e) => Err(Failure::Output(format!("stdout: {e}"))),
            }
        }
    }
}

/// Error messages can quote input; keep them on one line.
fn one_line(s: &str) -> String {
    s.split_whitespace().collect::<Vec<_>>().join(" ")
}

/// One result is written as itself, a comparison as a list (JSON) or with a controller column (CSV).
fn render(
    spec: &MissionSpec,
    results: &[(ControllerKind, MissionResult)],
    format: Format,
    compare: bool,
) -> Result<String, Failure> {
    let estimator = spec.controller.estimator;
    Ok(match format {
        Format::Summary => summary(spec, results),
        Format::Json => {
            let docs: Vec<ResultDoc> =
                results.iter().map(|(k, r)| ResultDoc::new(*k, estimator, r)).collect();
            let text = match docs.as_slice() {
                [one] if !compare => serde_json::to_string(one),
                _ => serde_json::to_string(&CompareDoc { results: docs }),
            };
            text.expect("result documents always serialize") + "\n"
        }
        Format::Csv => match results {
            [(_, one)] if !compare => doc::trajectory_csv(one, None),
            _ => doc::compare_csv(results),
        },
        Format::Svg => {
            let docs: Vec<ResultDoc> =
                results.iter().map(|(k, r)| ResultDoc::new(*k, estimator, r)).collect();
            let svg = match docs.as_slice() {
                [one] if !compare => doc::mission_svg(one),
                _ => doc::compare_svg(&docs, None),
            };
            svg.map_err(|e| Failure::Output(e.to_string()))?
        }
    })
}

/// Formats `v` to `prec` decimals, switching to exponent notation when that would not fit.
fn num(v: f64, prec: usize) -> String {
    if !v.is_finite() {
        return format!("{v}");
    }
    if v != 0.0 && (v.abs() >= 1e5 || v.abs() < 10f64.powi(-(prec as i32))) {
        format!("{v:.2e}")
    } else {
        format!("{v:.prec$}")
    }
}

fn settle(v: Option<f64>) -> String {
    v.map_or_else(|| "never".to_string(), |t| format!("{t:.2}"))
}

fn summary(spec: &MissionSpec, results: &[(ControllerKind, MissionResult)]) -> String {
    let (m, c) = (&spec.mission, &spec.controller);
    let mut out = String::new();
    let _ = writeln!(
        out,
        "mission: {} s at dt = {} s; controller Ts = {} s, ny = {}, nu = {}, estimator {}, solver {}",
        m.duration,
        m.dt,
        c.ts,
        c.ny,
        c.nu,
        c.estimator.name(),
        c.solver.name()
    );
    let _ = writeln!(
        out,
        "{:<17} {:<17} {:>7} {:>7} {:>6} {:>6} {:>6} {:>6} {:>6} {:>7} {:>7} {:>7} {:>10} {:>9} {:>8} {:>8}  statuses",
        "controller",
        "estimator",
        "max|α|",
        "max|β|",
        "ts x",
        "ts y",
        "ts z",
        "ts α",
        "ts β",
        "os x",
        "os y",
        "os z",
        "cost",
        "viol max",
        "p50 µs",
        "p99 µs",
    );
    for (kind, r) in results {
        let mt = &r.metrics;
        let statuses: Vec<String> =
            mt.solver.status_counts.iter().map(|(label, n)| format!("{label} {n}")).collect();
        let _ = writeln!(
            out,
            "{:<17} {:<17} {:>7} {:>7} {:>6} {:>6} {:>6} {:>6} {:>6} {:>7} {:>7} {:>7} {:>10} {:>9} {:>8} {:>8}  {}",
            kind.name(),
            c.estimator.name(),
            num(mt.max_swing.alpha, 4),
            num(mt.max_swing.beta, 4),
            settle(mt.settling_time.x),
            settle(mt.settling_time.y),
            settle(mt.settling_time.z),
            settle(mt.settling_time.alpha),
            settle(mt.settling_time.beta),
            num(mt.overshoot.x, 4),
            num(mt.overshoot.y, 4),
            num(mt.overshoot.z, 4),
            num(mt.cost, 3),
            num(mt.constraint_violation.max, 4),
            num(mt.solver.solve_time_p50_us, 1),
            num(mt.solver.solve_time_p99_us, 1),
            if statuses.is_empty() { "-".to_string() } else { statuses.join(", ") }
        );
    }
    let _ = writeln!(
        out,
        "(swing in rad; ts = settling time in s: positions within ±{}% of the step, swing below {} rad; \
         os = overshoot in m; viol max = largest bound excess, m or rad; solve times per step)",
        m.metrics.settling_band * 100.0,
        m.metrics.swing_threshold
    );
    for (kind, r) in results {
        let how = match &r.termination {
            Termination::Completed => continue,
            Termination::PlantError(msg) => format!("plant error: {msg}"),
            Termination::PolicyError(msg) => format!("controller error: {msg}"),
            Termination::Diverged(msg) => format!("diverged: {msg}"),
            // A way of ending added to the library later.
            other => format!("{other:?}"),
        };
        let _ = writeln!(
            out,
            "note: {} ended early at t = {} s ({how}); its metrics cover that part only",
            kind.name(),
            r.end_time
        );
    }
    for (kind, r) in results {
        if let Some((t0, _)) = r.cable.slack_intervals.first() {
            let _ = writeln!(
                out,
                "note: {}: the cable was slack for {:.3} s in {} interval{} from t = {t0:.3} s (least tension {} N)",
                kind.name(),
                r.cable.slack_time,
                r.cable.slack_intervals.len(),
                if r.cable.slack_intervals.len() == 1 { "" } else { "s" },
                num(r.cable.min_tension, 3)
            );
        }
    }
    for (kind, _) in results {
        let ts = spec.with_kind(*kind).controller.ts;
        if *kind != c.kind && ts != c.ts {
            let _ = writeln!(
                out,
                "note: {} ran at Ts = {ts} s; its cost sums {:.0} times as many samples",
                kind.name(),
                c.ts / ts
            );
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::CommandFactory;

    #[test]
    fn arguments_are_consistent() {
        Cli::command().debug_assert();
    }

    #[test]
    fn the_summary_says_when_the_cable_went_slack() {
        let paper = MissionSpec::paper();
        let rigid = payload_mpc::service::run_mission(&paper).unwrap();
        assert!(!summary(&paper, &[(paper.controller.kind, rigid)]).contains("slack"), "the paper scenario keeps it taut");
        let mut bungee = MissionSpec::paper();
        bungee.mission.cable = payload_mpc::sim::Cable::Elastic { links: 10, mass: 0.003, stiffness: 20.0, damping: 0.08 };
        let r = payload_mpc::service::run_mission(&bungee).unwrap();
        let (n, t0) = (r.cable.slack_intervals.len(), r.cable.slack_intervals[0].0);
        let text = summary(&bungee, &[(bungee.controller.kind, r)]);
        let note = text.lines().find(|l| l.contains("slack")).unwrap_or_else(|| panic!("{text}"));
        assert!(note.starts_with("note: mpc: the cable was slack for ") && note.contains(&format!("in {n} interval")), "{note}");
        assert!(note.contains(&format!("from t = {t0:.3} s")) && note.ends_with("(least tension 0.000 N)"), "{note}");
    }

    #[test]
    fn numbers_fit_their_columns() {
        assert_eq!(num(0.10471, 4), "0.1047");
        assert_eq!(num(123456.0, 3), "1.23e5");
        assert_eq!(num(0.0, 4), "0.0000");
        assert_eq!(num(1e-7, 4), "1.00e-7");
        assert_eq!(settle(None), "never");
        assert_eq!(settle(Some(2.346)), "2.35");
        assert_eq!(one_line("a\n  b"), "a b");
    }
}
