//! The README's shell recipes (`scripts/recipes.sh`) run end to end against a real `payload-mpc serve`.
//!
//! The server binary is started on ephemeral ports (its first log line names them) and the
//! script runs with curl and python3. The gRPC block needs `buf`: `scripts/test-all.sh`
//! installs it from npm and sets `PAYLOAD_MPC_BUF`, and then that block must run; without
//! the variable a `buf` on PATH is used if there is one, else the script's "skipped" line is
//! what is checked.

use std::ffi::OsStr;
use std::path::{Path, PathBuf};
use std::process::Command;

use serde_json::Value;

use crate::common;

/// A server with its store in a file of its own (not the working directory's).
fn serve(store: &Path) -> common::Server {
    common::serve([OsStr::new("--store"), store.as_os_str()])
}

/// The `buf` to use and whether the gRPC block is required to run.
fn buf() -> (Option<PathBuf>, bool) {
    if let Ok(path) = std::env::var("PAYLOAD_MPC_BUF") {
        let path = PathBuf::from(path);
        assert!(path.exists(), "PAYLOAD_MPC_BUF={} does not exist", path.display());
        return (Some(path), true);
    }
    let on_path = Command::new("buf").arg("--version").output().is_ok_and(|o| o.status.success());
    (on_path.then(|| PathBuf::from("buf")), false)
}

#[test]
fn every_readme_recipe_runs_against_a_live_server() {
    let out_dir = std::env::temp_dir().join(format!("payload-mpc-recipes-{}", std::process::id()));
    std::fs::create_dir_all(&out_dir).unwrap();
    // The default durable store, in a fresh file of its own (not the working directory's).
    let store = out_dir.join("sessions.redb");
    let _ = std::fs::remove_file(&store);
    let server = serve(&store);
    let (buf, required) = buf();
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("scripts/recipes.sh");
    let mut cmd = Command::new("bash");
    cmd.arg(&script)
        .env("BASE", format!("http://{}", server.http))
        .env("GRPC", &server.grpc)
        .env("OUT", &out_dir)
        .env_remove("TOKEN");
    // No buf: point BUF at a name that cannot exist, so a stray PATH entry cannot change the run.
    cmd.env("BUF", buf.as_deref().unwrap_or(Path::new("payload-mpc-no-buf")));
    let output = cmd.output().expect("bash runs");
    let stdout = String::from_utf8_lossy(&output.stdout);
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(output.status.success(), "recipes failed\n--- stdout\n{stdout}\n--- stderr\n{stderr}");

    for expected in [
        "status optimal",
        "HTTP 422 Invalid argument: outputs: expected 8 values, got 7 values",
        "next k still 1",
        "secret kept: 64 hex digits",
        "HTTP 403 Permission denied: secret",
        "HTTP 204",
        "termination completed",
        "finished, 4/4",
        "mission 3: max |beta|",
        "== all recipes ran",
    ] {
        assert!(stdout.contains(expected), "`{expected}` missing\n{stdout}");
    }
    for figure in ["paper.svg", "compare.svg"] {
        let svg = std::fs::read_to_string(out_dir.join(figure)).unwrap();
        assert!(svg.starts_with("<svg") && svg.contains("Swing"), "{figure} is not the figure");
    }
    let csv = std::fs::read_to_string(out_dir.join("paper.csv")).unwrap();
    assert!(csv.starts_with("t,x,y,z,") && csv.lines().count() > 100);
    // The paper mission's swing, as the recipe printed it, within the paper's bounds (+2 %).
    let paper: Value = serde_json::from_str(&std::fs::read_to_string(out_dir.join("paper.json")).unwrap()).unwrap();
    assert!(paper["metrics"]["max_swing"]["beta"].as_f64().unwrap() <= 0.1745 * 1.02);

    match buf {
        Some(_) => {
            for expected in ["payload_mpc.v1.Controller/StepStream", "gRPC session ", "gRPC step: u = [8.42"] {
                assert!(stdout.contains(expected), "`{expected}` missing from the gRPC block\n{stdout}\n{stderr}");
            }
        }
        None => {
            assert!(!required);
            assert!(stdout.contains("skipped: no `payload-mpc-no-buf`"), "{stdout}");
            eprintln!("note: no buf found; the gRPC reflection recipe was not exercised (scripts/test-all.sh installs it)");
        }
    }
    let _ = std::fs::remove_dir_all(&out_dir);
}
