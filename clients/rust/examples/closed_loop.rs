//! Flies the paper scenario against a running server: a full-state session, the nonlinear plant here at 1 ms, one step per 0.1 s over StepStream (gRPC) or REST.
//!
//! ```sh
//! cargo run --release -- serve                                    # in one terminal
//! cargo run -p payload-mpc-client --example closed_loop           # gRPC on 127.0.0.1:50051
//! cargo run -p payload-mpc-client --example closed_loop -- --rest http://127.0.0.1:8080
//! # a server with --tls-cert/--tls-key: https:// URLs, --ca for a CA the system does not hold
//! cargo run -p payload-mpc-client --example closed_loop -- --grpc https://localhost:50051 --ca ca.pem
//! ```
//!
//! Flags: `--grpc URL` or `--rest URL`, `--token TOKEN` (when the server has `--auth-token`),
//! `--ca FILE` (trust this PEM CA certificate as well as the system's roots), `--duration S`
//! (default 10).

#[path = "common/flight.rs"]
mod flight;

use payload_mpc_client::{Client, Estimator, GrpcClient, RestClient, Session, SessionConfig, TlsConfig};

const USAGE: &str = "usage: closed_loop [--grpc URL | --rest URL] [--token TOKEN] [--ca FILE] [--duration S]";

struct Args {
    grpc: Option<String>,
    rest: Option<String>,
    token: Option<String>,
    ca: Option<String>,
    duration: f64,
}

fn parse_args() -> Result<Args, String> {
    let mut args = Args { grpc: None, rest: None, token: None, ca: None, duration: 10.0 };
    let mut it = std::env::args().skip(1);
    while let Some(flag) = it.next() {
        let mut value = || it.next().ok_or_else(|| format!("{flag} expects a value\n{USAGE}"));
        match flag.as_str() {
            "--grpc" => args.grpc = Some(value()?),
            "--rest" => args.rest = Some(value()?),
            "--token" => args.token = Some(value()?),
            "--ca" => args.ca = Some(value()?),
            "--duration" => {
                let v = value()?;
                args.duration = v.parse().map_err(|_| format!("--duration expects seconds, got `{v}`"))?;
            }
            "-h" | "--help" => return Err(USAGE.to_string()),
            other => return Err(format!("unknown argument `{other}`\n{USAGE}")),
        }
    }
    if args.grpc.is_some() && args.rest.is_some() {
        return Err(format!("give --grpc or --rest, not both\n{USAGE}"));
    }
    Ok(args)
}

#[tokio::main]
async fn main() -> Result<(), Box<dyn std::error::Error + Send + Sync>> {
    let args = match parse_args() {
        Ok(a) => a,
        Err(message) => {
            eprintln!("{message}");
            std::process::exit(2);
        }
    };
    let tls = match &args.ca {
        Some(path) => Some(TlsConfig::new().with_ca_file(path)?),
        None => None,
    };
    let client: Client = match &args.rest {
        Some(url) => {
            let c = match &tls {
                Some(tls) => RestClient::new_with_tls(url, tls)?,
                None => RestClient::new(url)?,
            };
            match &args.token {
                Some(t) => c.with_token(t)?.into(),
                None => c.into(),
            }
        }
        None => {
            let url = args.grpc.as_deref().unwrap_or("http://127.0.0.1:50051");
            let c = match &tls {
                Some(tls) => GrpcClient::connect_with_tls(url, tls).await?,
                None => GrpcClient::connect(url).await?,
            };
            match &args.token {
                Some(t) => c.with_token(t)?.into(),
                None => c.into(),
            }
        }
    };
    let transport = client.transport();
    let mut session = Session::create(client, &SessionConfig::with_estimator(Estimator::FullState)).await?;
    // Over gRPC the steps go over one StepStream; over REST this does nothing.
    session.open_stream().await?;
    let started = std::time::Instant::now();
    let result = flight::fly(&mut session, args.duration, 0.1, 0.001, [1.0, 2.0, 3.0]).await;
    // Delete the session whatever happened; an error from the flight matters more.
    let closed = session.close().await;
    let f = result?;
    closed?;
    let (alpha_bound, beta_bound) = flight::SWING_BOUNDS;
    println!("flew {:.1} s over {transport}: {} steps in {:.2?}", args.duration, f.steps, started.elapsed());
    println!("max |alpha| = {:.4} rad (bound {alpha_bound})", f.max_alpha);
    println!("max |beta|  = {:.4} rad (bound {beta_bound})", f.max_beta);
    println!("final position error = {:.4} m", f.final_position_error);
    let statuses: Vec<String> = f.statuses.iter().map(|(s, n)| format!("{s}: {n}")).collect();
    println!("step statuses: {}", statuses.join(", "));
    Ok(())
}
