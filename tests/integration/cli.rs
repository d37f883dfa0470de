//! The `payload-mpc` binary end to end: mission JSON in, summary/JSON/CSV out, exit codes.

use std::io::Write;
use std::process::{Command, Output, Stdio};

use serde_json::Value;

/// Runs `payload-mpc` with `args`, feeding `stdin` when given.
fn payload_mpc(args: &[&str], stdin: Option<&str>) -> Output {
    let mut child = Command::new(env!("CARGO_BIN_EXE_payload-mpc"))
        .args(args)
        .stdin(if stdin.is_some() { Stdio::piped() } else { Stdio::null() })
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("the binary starts");
    if let Some(text) = stdin {
        child.stdin.take().unwrap().write_all(text.as_bytes()).unwrap();
    }
    child.wait_with_output().expect("the binary finishes")
}

fn stdout(out: &Output) -> String {
    assert!(out.status.success(), "exit {:?}, stderr: {}", out.status, String::from_utf8_lossy(&out.stderr));
    String::from_utf8(out.stdout.clone()).unwrap()
}

fn json(out: &Output) -> Value {
    serde_json::from_str(&stdout(out)).expect("stdout is one JSON document")
}

#[test]
fn empty_mission_json_has_the_documented_keys() {
    let v = json(&payload_mpc(&["mission", "--format", "json"], None));
    assert_eq!(v["controller"], "mpc");
    assert_eq!(v["estimator"], "kalman");
    assert_eq!(v["termination"]["kind"], "completed");
    let m = &v["metrics"];
    assert!(m["cost"].is_number());
    for k in ["alpha", "beta"] {
        assert!(m["max_swing"][k].is_number(), "max_swing.{k}");
    }
    for k in ["x", "y", "z", "alpha", "beta"] {
        assert!(m["settling_time"][k].is_number() || m["settling_time"][k].is_null(), "settling_time.{k}");
    }
    for k in ["x", "y", "z"] {
        assert!(m["overshoot"][k].is_number(), "overshoot.{k}");
    }
    assert!(m["constraint_violation"]["max"].is_number());
    assert!(m["constraint_violation"]["integral"].is_number());
    for k in ["p50", "p99", "max"] {
        assert!(m["solver"]["solve_time_us"][k].is_number(), "solve_time_us.{k}");
    }
    assert!(m["solver"]["status_counts"].is_object());
    assert!(m["solver"]["iterations"]["max"].is_number());
    assert!(m["peaks"]["thrust_max"].is_number());
    let tr = &v["trajectory"];
    let n = tr["t"].as_array().unwrap().len();
    assert!((1000..=1002).contains(&n), "{n} points");
    for (key, width) in [("outputs", 8), ("inputs", 4), ("states", 16), ("references", 8)] {
        let rows = tr[key].as_array().unwrap();
        assert_eq!(rows.len(), n, "{key}");
        assert_eq!(rows[0].as_array().unwrap().len(), width, "{key} width");
    }
    let samples = v["samples"].as_array().unwrap();
    assert_eq!(samples.len(), 100);
    for k in ["k", "t", "u", "status", "solve_time_us", "model_in_use", "torque_gain", "learnt_noise"] {
        assert!(!samples[0][k].is_null(), "samples[0].{k}");
    }
    // The paper's vehicle is the model's: the torque adaptation's ratio stays near 1.
    for s in samples {
        for g in s["torque_gain"].as_array().unwrap() {
            let g = g.as_f64().unwrap();
            assert!((0.98..=1.02).contains(&g), "torque_gain {g} at k = {}", s["k"]);
        }
        // Calm air: what the climb's end leaves in the residuals reads as less than 2 mm of z
        // noise for a few seconds, nothing on x and y, and nothing at all from 7 s on.
        let noise: Vec<f64> = s["learnt_noise"].as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect();
        let k = s["k"].as_u64().unwrap();
        assert!(noise[0] == 0.0 && noise[1] == 0.0 && noise[2] < 2e-3, "learnt_noise {noise:?} at k = {k}");
        assert!(k < 70 || noise[2] == 0.0, "learnt_noise {noise:?} at k = {k}");
    }
    assert_eq!(v["final_state"].as_array().unwrap().len(), 16);
}

#[test]
fn paper_scenario_with_full_state_meets_the_paper_bounds() {
    let v = json(&payload_mpc(
        &["mission", "-", "--format", "json"],
        Some(r#"{"controller": {"estimator": "full-state"}}"#),
    ));
    assert_eq!(v["estimator"], "full-state");
    assert_eq!(v["termination"]["kind"], "completed");
    let m = &v["metrics"];
    let alpha = m["max_swing"]["alpha"].as_f64().unwrap();
    let beta = m["max_swing"]["beta"].as_f64().unwrap();
    assert!(alpha <= 0.1047 * 1.02, "max |alpha| = {alpha}");
    assert!(beta <= 0.1745 * 1.02, "max |beta| = {beta}");
    for axis in ["x", "y", "z"] {
        let t = m["settling_time"][axis].as_f64().unwrap_or_else(|| panic!("{axis} did not settle"));
        assert!(t <= 3.5, "{axis} settles at {t} s");
    }
}

#[test]
fn bad_input_exits_2_naming_the_field() {
    for (doc, path) in [
        (r#"{"controller": {"ny": "x"}}"#, "controller.ny: invalid type: string \"x\", expected usize"),
        (r#"{"controller": {"q": [1, 2]}}"#, "controller.q: expected 8 numbers"),
        (r#"{"plant": {"payload_mass": 0}}"#, "plant.payload_mass: expected a finite number > 0"),
        (r#"{"wind": {"speed": 3}}"#, "wind.speed: unknown field `speed`"),
        (r#"{"controller": {"ny": 2, "nu": 3}}"#, "controller.nu: expected 1 ..= ny (2)"),
        ("{\"duration\": \n", "duration: EOF while parsing"),
    ] {
        let out = payload_mpc(&["mission", "-"], Some(doc));
        assert_eq!(out.status.code(), Some(2), "{doc}");
        let err = String::from_utf8(out.stderr).unwrap();
        assert_eq!(err.lines().count(), 1, "one line: {err}");
        assert!(err.starts_with(&format!("error: {path}")), "{doc}: {err}");
        assert!(out.stdout.is_empty());
    }
    let out = payload_mpc(&["mission", "/definitely/not/here.json"], None);
    assert_eq!(out.status.code(), Some(2));
    let out = payload_mpc(&["mission", "--format", "yaml"], None);
    assert_eq!(out.status.code(), Some(2));
}

#[test]
fn compare_gives_a_row_per_law_and_reports_early_ends_and_rates() {
    let text = stdout(&payload_mpc(&["mission", "--compare"], None));
    let rows: Vec<&str> = text
        .lines()
        .filter(|l| ["mpc ", "mpc-unconstrained ", "lqr ", "nonlinear "].iter().any(|p| l.starts_with(p)))
        .collect();
    assert_eq!(rows.len(), 4, "{text}");
    assert!(
        rows[0].starts_with("mpc ")
            && rows[1].starts_with("mpc-unconstrained")
            && rows[2].starts_with("lqr")
            && rows[3].starts_with("nonlinear")
    );
    assert!(text.contains("note: nonlinear ran at Ts = 0.01 s; its cost sums 10 times as many samples"), "{text}");

    let v = json(&payload_mpc(&["mission", "--compare", "--format", "json"], None));
    let results = v["results"].as_array().unwrap();
    let names: Vec<&str> = results.iter().map(|r| r["controller"].as_str().unwrap()).collect();
    assert_eq!(names, ["mpc", "mpc-unconstrained", "lqr", "nonlinear"]);
    assert_eq!(results[3]["termination"]["kind"], "completed");
    assert_eq!(results[0]["termination"]["kind"], "completed");
    for r in results {
        // The paper-tuned baselines may lose the payload on the nonlinear plant: that is a
        // reported outcome with its message, not a crash.
        let kind = r["termination"]["kind"].as_str().unwrap();
        assert!(["completed", "plant-error", "policy-error", "diverged"].contains(&kind), "{kind}");
        if kind != "completed" {
            assert!(r["termination"]["message"].as_str().is_some_and(|m| !m.is_empty()));
            assert!(
                text.contains(&format!("note: {} ended early", r["controller"].as_str().unwrap())),
                "{text}"
            );
        }
    }
}

#[test]
fn csv_has_the_header_and_a_row_per_10_ms() {
    let text = stdout(&payload_mpc(&["mission", "--format", "csv"], None));
    let mut lines = text.lines();
    assert_eq!(
        lines.next().unwrap(),
        "t,x,y,z,psi,theta,phi,alpha,beta,u1,tau_psi,tau_theta,tau_phi,ref_x,ref_y,ref_z,ref_psi,ref_theta,ref_phi,ref_alpha,ref_beta"
    );
    let rows: Vec<&str> = lines.collect();
    assert!((1000..=1002).contains(&rows.len()), "{} rows", rows.len());
    assert!(rows.iter().all(|r| r.split(',').count() == 21));
    assert!(rows.last().unwrap().starts_with("10,"), "{}", rows.last().unwrap());
}

#[test]
fn svg_draws_the_figure_and_the_comparison() {
    let one = stdout(&payload_mpc(&["mission", "-", "--format", "svg"], Some(r#"{"duration": 1}"#)));
    assert!(one.starts_with("<svg") && one.trim_end().ends_with("</svg>"));
    assert!(one.contains("Swing angles") && one.contains("Torques"));
    let many = stdout(&payload_mpc(&["mission", "-", "--compare", "--format", "svg"], Some(r#"{"duration": 1}"#)));
    assert!(many.contains("Comparison: mpc / kalman, mpc-unconstrained / kalman, lqr / kalman, nonlinear / kalman"), "{}", many.chars().take(400).collect::<String>());
}

#[test]
fn print_defaults_round_trips_and_output_goes_to_a_file() {
    let defaults = stdout(&payload_mpc(&["mission", "--print-defaults"], None));
    let v: Value = serde_json::from_str(&defaults).unwrap();
    assert_eq!(v["controller"]["ny"], 15);
    assert_eq!(v["duration"], 10.0);
    let again = stdout(&payload_mpc(&["mission", "-", "--print-defaults"], Some(&defaults)));
    assert_eq!(again, defaults, "the rendered mission parses back to itself");

    let dir = std::env::temp_dir().join(format!("payload-mpc-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let mission = dir.join("mission.json");
    std::fs::write(&mission, r#"{"duration": 1, "controller": {"estimator": "full-state"}}"#).unwrap();
    let target = dir.join("out.json");
    let out = payload_mpc(
        &["mission", mission.to_str().unwrap(), "--format", "json", "--output", target.to_str().unwrap()],
        None,
    );
    assert!(stdout(&out).is_empty());
    let v: Value = serde_json::from_str(&std::fs::read_to_string(&target).unwrap()).unwrap();
    assert_eq!(v["samples"].as_array().unwrap().len(), 10);
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn serve_refuses_bad_store_tls_and_instance_flags_before_serving() {
    let key_only = std::env::temp_dir().join(format!("payload-mpc-cli-{}-key.pem", std::process::id()));
    std::fs::write(&key_only, "-----BEGIN PRIVATE KEY-----\nAAAA\n-----END PRIVATE KEY-----\n").unwrap();
    let key = key_only.to_str().unwrap();
    let cases: [(&[&str], &str); 13] = [
        (&["--ephemeral", "--instance", "Bad_Name"], "--instance"),
        // An empty token would serve openly while claiming auth; a non-ASCII one cannot travel.
        (&["--ephemeral", "--auth-token", ""], "is empty"),
        (&["--ephemeral", "--auth-token", "tökén"], "visible ASCII"),
        (&["--ephemeral", "--auth-token", "two words"], "--auth-token"),
        (&["--ephemeral", "--drain-timeout-s=-1"], "--drain-timeout-s"),
        (&["--ephemeral", "--max-streams-per-connection", "0"], "--max-streams-per-connection"),
        (&["--ephemeral", "--max-connections", "0"], "--max-connections"),
        (&["--ephemeral", "--store-recover"], "--store-recover"),
        (&["--ephemeral", "--preface-timeout-s", "0"], "--preface-timeout-s"),
        (&["--ephemeral", "--header-read-timeout-s=-1"], "--header-read-timeout-s"),
        (&["--ephemeral", "--tls-cert", "/nonexistent/cert.pem", "--tls-key", key], "/nonexistent/cert.pem"),
        (&["--ephemeral", "--tls-cert", key, "--tls-key", key], "certificate"),
        (&["--ephemeral", "--store", "elsewhere.redb"], "--ephemeral"),
    ];
    for (flags, named) in cases {
        let mut args = vec!["serve", "--grpc-addr", "127.0.0.1:0", "--http-addr", "127.0.0.1:0"];
        args.extend_from_slice(flags);
        let out = payload_mpc(&args, None);
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{flags:?}: {err}");
        assert!(err.contains(named), "{flags:?} should name {named}: {err}");
    }
    let _ = std::fs::remove_file(&key_only);
}

#[test]
fn suite_robustness_prints_a_table_and_json_and_strict_fails_on_a_failed_case() {
    let out = payload_mpc(
        &["suite", "robustness", "--quick", "--estimator", "kalman"],
        None,
    );
    let table = stdout(&out);
    assert!(
        table.contains("## estimator kalman:") && table.contains("| paper | pass |"),
        "{table}"
    );
    assert!(table.contains("| group | pass |"), "{table}");
    // The wide grid adds the three-grade table per group; it and the quick grid exclude
    // each other.
    let out = payload_mpc(&["suite", "robustness", "--wide", "--estimator", "kalman"], None);
    let table = stdout(&out);
    assert!(table.contains("## estimator kalman:") && table.contains("of 435 cases pass"), "{table}");
    assert!(table.contains("| group | missions | lost | swing ≤ 1.1× | swing ≤ 1.5× |"), "{table}");
    assert!(table.contains("| wide-mismatch | 90 | 0 |"), "{table}");
    // Told no noise, the default learns it and the noise cases still pass; without the
    // estimate they fail their position and thrust checks.
    let untold = |controller: Option<&str>| {
        let mut args = vec!["suite", "robustness", "--quick", "--estimator", "kalman", "--untold-noise"];
        if controller.is_some() {
            args.extend(["--controller", "-"]);
        }
        stdout(&payload_mpc(&args, controller))
    };
    let table = untold(None);
    assert!(table.contains("| noise/seed0 | pass |") && table.contains("thrust_sd"), "{table}");
    let table = untold(Some(r#"{"controller": {"kalman": {"estimate_noise": false}}}"#));
    assert!(table.contains("| noise/seed0 | FAIL |") && table.contains("**FAIL** thrust_sd"), "{table}");
    let out = payload_mpc(&["suite", "robustness", "--wide", "--quick"], None);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("--quick"));
    let out = payload_mpc(
        &[
            "suite",
            "robustness",
            "--quick",
            "--estimator",
            "full-state",
            "--format",
            "json",
        ],
        None,
    );
    let doc: Value = serde_json::from_str(&stdout(&out)).unwrap();
    let result = &doc["results"][0];
    assert_eq!(result["estimator"], "full-state");
    let cases = result["cases"].as_array().unwrap();
    assert_eq!(result["total"].as_u64().unwrap() as usize, cases.len());
    assert!(
        cases.iter().any(|c| c["pass"] == false),
        "full state is not offset-free"
    );
    // --strict turns a failed case into exit 3, after writing the output.
    let out = payload_mpc(
        &[
            "suite",
            "robustness",
            "--quick",
            "--estimator",
            "full-state",
            "--strict",
        ],
        None,
    );
    assert_eq!(out.status.code(), Some(3));
    assert!(String::from_utf8_lossy(&out.stdout).contains("FAIL"));
    // A controller file with an invalid field is refused by name, exit 2.
    let out = payload_mpc(
        &["suite", "robustness", "--quick", "--controller", "-"],
        Some(r#"{"controller": {"actuator_lag": [0, -1, 0, 0]}}"#),
    );
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("controller.actuator_lag[1]"), "{err}");
    // A file without a `controller` object, or with something else under that name, is refused
    // before any case flies.
    for doc in [r#"{"kalman": {}}"#, r#"{"controller": 3}"#, r#"{"controller": [1]}"#] {
        let out = payload_mpc(&["suite", "robustness", "--quick", "--controller", "-"], Some(doc));
        assert_eq!(out.status.code(), Some(2), "{doc}");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains("expected an object with a `controller` object"), "{doc}: {err}");
        assert!(out.stdout.is_empty(), "{doc}: nothing flown");
    }
}

#[test]
fn mission_json_takes_the_new_disturbances_and_reports_divergence() {
    let doc = r#"{"duration": 3, "wind": {"payload_force": [0, 0.01, 0], "onset": 1, "ramp": 0.5},
                  "actuator_lag": [0.01, 0.01, 0.01, 0.01], "controller": {"actuator_lag": [0.01, 0.01, 0.01, 0.01]}}"#;
    let out = payload_mpc(&["mission", "-", "--format", "json"], Some(doc));
    let r: Value = serde_json::from_str(&stdout(&out)).unwrap();
    assert_eq!(r["termination"]["kind"], "completed");
    assert!(r["cable"]["min_tension"].as_f64().unwrap() > 0.0);
    // Rotors off from the start: the vehicle falls out of a 1 m box.
    let doc = r#"{"duration": 3, "divergence_margin": 1, "controller": {"kind": "lqr"},
                  "initial_state": [0,0,0,0,0,0,0,0,0,0,0,0,1.5,4,0,0]}"#;
    let out = payload_mpc(&["mission", "-", "--format", "json"], Some(doc));
    let r: Value = serde_json::from_str(&stdout(&out)).unwrap();
    assert_eq!(r["termination"]["kind"], "diverged", "{}", r["termination"]);
    // The new fields are named in errors.
    let out = payload_mpc(&["mission", "-"], Some(r#"{"wind": {"onset": -1}}"#));
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("wind.onset"));
    let out = payload_mpc(
        &["mission", "-"],
        Some(r#"{"controller": {"kalman": {"noise_std": [0,0,0,0,0,0,-1,0]}}}"#),
    );
    assert_eq!(out.status.code(), Some(2));
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("controller.kalman.noise_std[6]"),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

/// The CSV trajectory of a mission file as (t, outputs) rows.
fn trajectory_of(path: &str) -> Vec<(f64, Vec<f64>)> {
    let file = format!("{}/{path}", env!("CARGO_MANIFEST_DIR"));
    let text = stdout(&payload_mpc(&["mission", &file, "--format", "csv"], None));
    text.lines()
        .skip(1)
        .map(|l| {
            let v: Vec<f64> = l.split(',').map(|x| x.parse().unwrap()).collect();
            (v[0], v[1..9].to_vec())
        })
        .collect()
}

#[test]
fn the_variable_constraint_examples_hold_their_scheduled_bounds() {
    // docs/missions/tighten-swing.json: the paper scenario with the swing bounds halved from
    // 1.6 s, when y enters its last metre. They hold from that sample on, and the preview
    // has the swing small already when they arrive.
    let tight = trajectory_of("docs/missions/tighten-swing.json");
    let worst = |rows: &[(f64, Vec<f64>)], from: f64, to: f64, c: usize| {
        rows.iter().filter(|(t, _)| *t >= from && *t < to).map(|(_, y)| y[c].abs()).fold(0.0, f64::max)
    };
    let (alpha, beta) = (worst(&tight, 1.6, 10.1, 6), worst(&tight, 1.6, 10.1, 7));
    assert!(alpha <= 0.05235 && beta <= 0.08725, "after 1.6 s: |α| {alpha}, |β| {beta}");
    let y_at = tight.iter().find(|(t, _)| *t >= 1.6).unwrap().1[1];
    assert!((0.9..1.05).contains(&y_at), "y = {y_at} at 1.6 s: entering the last metre");
    // docs/missions/corridor.json: the waypoint reference jumps to y = 2 at 2 s, but the
    // corridor y ≤ 0.1 holds until 2.5 s (within the soft tolerance: 0.108 m on instant rotors,
    // 0.111 m with the default's assumed lag, whose prediction is slower than the plant); then
    // it opens.
    let corridor = trajectory_of("docs/missions/corridor.json");
    let y_max = corridor.iter().filter(|(t, _)| *t < 2.5).map(|(_, y)| y[1]).fold(f64::MIN, f64::max);
    assert!(y_max <= 0.115, "y reached {y_max} inside the corridor");
    let end = &corridor.last().unwrap().1;
    assert!((end[0] - 1.0).abs() < 0.01 && (end[1] - 2.0).abs() < 0.01 && (end[2] - 3.0).abs() < 0.01, "{end:?}");
}

#[test]
fn the_bungee_descent_goes_slack_where_the_rigid_rod_only_dips() {
    // docs/missions/bungee-descent.json: down 3 m to (1, 2, 0) on 10 elastic links of 20 N/m.
    // The controller cuts the thrust to start the descent; the bungee is slack for about 1 s in
    // all, the first time from the start, and the swing still holds its bounds (docs/model.md §9).
    let file = format!("{}/docs/missions/bungee-descent.json", env!("CARGO_MANIFEST_DIR"));
    let r = json(&payload_mpc(&["mission", &file, "--format", "json"], None));
    assert_eq!(r["termination"]["kind"], "completed");
    let cable = &r["cable"];
    let slack = cable["slack_time"].as_f64().unwrap();
    let first = cable["slack_intervals"][0][0].as_f64().unwrap();
    assert!((0.5..2.0).contains(&slack) && first < 0.2, "{cable}");
    assert_eq!(cable["min_tension"], 0.0);
    let swing = &r["metrics"]["max_swing"];
    assert!(swing["alpha"].as_f64().unwrap() <= 0.1047 * 1.1 && swing["beta"].as_f64().unwrap() <= 0.1745 * 1.1, "{swing}");
    // The same descent on the rigid rod: slack for a tenth of a second at most (0.1 s on
    // instant rotors; none with the default's assumed lag); the bungee's summary notes its slack.
    let mut rigid: Value = serde_json::from_str(&std::fs::read_to_string(&file).unwrap()).unwrap();
    rigid.as_object_mut().unwrap().remove("cable");
    let text = rigid.to_string();
    let r = json(&payload_mpc(&["mission", "-", "--format", "json"], Some(&text)));
    let rod = r["cable"]["slack_time"].as_f64().unwrap();
    assert!((0.0..0.2).contains(&rod) && rod < slack / 5.0, "rigid rod slack {rod} s, bungee {slack} s");
    let summary = stdout(&payload_mpc(&["mission", &file], None));
    assert!(summary.contains("note: mpc: the cable was slack for "), "{summary}");
}

#[test]
fn a_bound_schedule_the_controller_cannot_follow_is_refused_before_flying() {
    let refused = |mission: &str| {
        let out = payload_mpc(&["mission", "-"], Some(mission));
        assert_eq!(out.status.code(), Some(2), "{}", String::from_utf8_lossy(&out.stdout));
        String::from_utf8_lossy(&out.stderr).to_string()
    };
    // ψ has no bound in the controller: nothing to move.
    let e = refused(r#"{"bounds_schedule": {"outputs": [{"t": 1, "upper": [null, null, null, 0.1, null, null, null, null]}]}}"#);
    assert!(e.contains("bounds_schedule.outputs[0].upper[3]") && e.contains("constraints.outputs"), "{e}");
    let e = refused(r#"{"bounds_schedule": {"outputs": [{"t": 2, "upper": [1, 2, 3, null, null, null, null, null]}, {"t": 1}]}}"#);
    assert!(e.contains("bounds_schedule.outputs[1].t"), "{e}");
    let e = refused(r#"{"bounds_schedule": {"inputs": [{"t": 0, "upper": [1, 2]}]}}"#);
    assert!(e.contains("bounds_schedule.inputs[0].upper") && e.contains("4 values"), "{e}");
    let e = refused(r#"{"bounds_schedule": {"interpolation": "cubic"}}"#);
    assert!(e.contains("bounds_schedule.interpolation") && e.contains("linear"), "{e}");
}
