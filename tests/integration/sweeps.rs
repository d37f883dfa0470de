//! Sweeps beyond one process: `payload-mpc sweep --shard I/N` run as separate processes (through the documented Slurm script), put back together by `payload-mpc merge`, equal the single-process sweep byte for byte.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use serde_json::Value;

use crate::common::{scratch, Scratch};

const BIN: &str = env!("CARGO_BIN_EXE_payload-mpc");

/// A small Monte Carlo: three payload masses, each flown three times with sensor noise (so
/// each repeat's seed shows in its record), 1.5 s each.
const SWEEP: &str = r#"{
  "base": {"duration": 1.5, "noise": {"outputs": [0.002, 0.002, 0.002, 0.001, 0.001, 0.001, 0.002, 0.002]}},
  "grid": {"plant.payload_mass": [0.02, 0.04, 0.06]},
  "repeat": 3
}"#;

fn run(args: &[&str]) -> Output {
    Command::new(BIN).args(args).output().expect("the binary runs")
}

fn ok(out: Output) -> Output {
    assert!(out.status.success(), "exit {:?}: {}", out.status, String::from_utf8_lossy(&out.stderr));
    out
}

fn refused(out: Output) -> String {
    assert_eq!(out.status.code(), Some(2), "stderr: {}", String::from_utf8_lossy(&out.stderr));
    String::from_utf8_lossy(&out.stderr).into_owned()
}

fn setup(name: &str) -> (Scratch, PathBuf) {
    let dir = scratch(&format!("sweeps-{name}"));
    let file = dir.0.join("sweep.json");
    std::fs::write(&file, SWEEP).unwrap();
    (dir, file)
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// Runs `docs/deploy/sweep-slurm.sh` as `count` array tasks at once, as Slurm would.
fn slurm_shards(sweep: &Path, out: &Path, count: usize) {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("docs/deploy/sweep-slurm.sh");
    let tasks: Vec<_> = (0..count)
        .map(|i| {
            Command::new("bash")
                .arg(&script)
                .args([s(sweep), s(out)])
                .env("PAYLOAD_MPC", BIN)
                .env("SLURM_ARRAY_TASK_ID", i.to_string())
                .env("SLURM_ARRAY_TASK_COUNT", count.to_string())
                .env("SLURM_CPUS_PER_TASK", "1")
                .spawn()
                .expect("bash runs the script")
        })
        .collect();
    for mut t in tasks {
        let status = t.wait().unwrap();
        assert!(status.success(), "a shard task failed: {status}");
    }
}

#[test]
fn shards_run_as_slurm_tasks_merge_to_the_single_process_sweep_byte_for_byte() {
    let (dir, sweep) = setup("merge");
    let whole = dir.0.join("whole.ndjson");
    ok(run(&["sweep", s(&sweep), "--quiet", "--output", s(&whole)]));
    let results = dir.0.join("results");
    slurm_shards(&sweep, &results, 4);
    let shards: Vec<String> = (0..4).rev().map(|i| s(&results.join(format!("shard-{i}.ndjson"))).to_string()).collect();
    let mut args = vec!["merge"];
    args.extend(shards.iter().map(String::as_str));
    let merged = ok(run(&args)).stdout;
    let whole_bytes = std::fs::read(&whole).unwrap();
    assert_eq!(String::from_utf8_lossy(&merged), String::from_utf8_lossy(&whole_bytes));

    // The records: a header, then missions 0..9 in order, point by point with the repeats fastest.
    let lines: Vec<Value> = whole_bytes.split(|&b| b == b'\n').filter(|l| !l.is_empty()).map(|l| serde_json::from_slice(l).unwrap()).collect();
    assert_eq!(lines.len(), 10);
    assert_eq!(lines[0]["missions"], 9);
    assert_eq!(lines[0]["shard"], "0/1");
    for (i, r) in lines[1..].iter().enumerate() {
        assert_eq!(r["index"], i);
        assert_eq!(r["termination"]["kind"], "completed", "{r}");
        assert!(r["metrics"]["solver"].get("solve_time_us").is_none(), "no wall-clock times by default");
    }
    assert_ne!(lines[1]["metrics"]["cost"], lines[2]["metrics"]["cost"], "each repeat has its own noise");
    let heavier = |i: usize| lines[1 + i]["metrics"]["peaks"]["thrust_max"].as_f64().unwrap();
    assert!(heavier(6) > heavier(0), "the last grid point carries the heaviest payload");

    // The summary and the CSV of the shards equal those of the whole sweep.
    for format in ["summary", "csv"] {
        let mut args = vec!["merge", "--format", format];
        args.extend(shards.iter().map(String::as_str));
        let of_shards = ok(run(&args)).stdout;
        let of_whole = ok(run(&["merge", "--format", format, s(&whole)])).stdout;
        assert_eq!(String::from_utf8_lossy(&of_shards), String::from_utf8_lossy(&of_whole), "{format}");
    }
    let summary: Value = serde_json::from_slice(&ok(run(&["merge", "--format", "summary", s(&whole)])).stdout).unwrap();
    assert_eq!((summary["missions"].as_u64(), summary["flown"].as_u64()), (Some(9), Some(9)));
    assert_eq!(summary["terminations"]["completed"], 9);
    assert_eq!(summary["metrics"]["cost"]["count"], 9);
    let csv = String::from_utf8(ok(run(&["sweep", s(&sweep), "-q", "--shard", "1/4", "--format", "csv"])).stdout).unwrap();
    let rows: Vec<&str> = csv.lines().collect();
    assert!(rows[0].starts_with("index,controller,estimator,termination,"), "{}", rows[0]);
    assert_eq!(rows.iter().skip(1).map(|r| r.split(',').next().unwrap()).collect::<Vec<_>>(), ["1", "5"]);
}

#[test]
fn a_merge_refuses_what_is_not_every_whole_shard_of_one_sweep() {
    let (dir, sweep) = setup("refuse");
    let shard = |i: usize, n: usize, file: &str| {
        let out = dir.0.join(file);
        ok(run(&["sweep", s(&sweep), "-q", "--shard", &format!("{i}/{n}"), "-o", s(&out)]));
        out
    };
    let (a, b, c) = (shard(0, 3, "a"), shard(1, 3, "b"), shard(2, 3, "c"));
    assert!(refused(run(&["merge", s(&a), s(&c)])).contains("expected all 3 shards, missing 1/3"));
    assert!(refused(run(&["merge", s(&a), s(&b), s(&c), s(&a)])).contains("is also"));
    // A shard cut short (a killed task that wrote to stdout, say).
    let text = std::fs::read_to_string(&b).unwrap();
    let cut = dir.0.join("cut");
    std::fs::write(&cut, &text[..text.trim_end().rfind('\n').unwrap() + 1]).unwrap();
    let merged = dir.0.join("merged.ndjson");
    assert!(refused(run(&["merge", s(&a), s(&cut), s(&c), "-o", s(&merged)])).contains("an unfinished shard?"));
    assert!(!merged.exists() && !dir.0.join("merged.ndjson.partial").exists(), "a failed merge leaves no file");
    // Another sweep's shard.
    let other = dir.0.join("other.json");
    std::fs::write(&other, SWEEP.replace("0.06", "0.07")).unwrap();
    let foreign = dir.0.join("foreign");
    ok(run(&["sweep", s(&other), "-q", "--shard", "1/3", "-o", s(&foreign)]));
    assert!(refused(run(&["merge", s(&a), s(&foreign), s(&c)])).contains("not shards of one sweep"));
    // More records than the shard's missions.
    let long = dir.0.join("long");
    std::fs::write(&long, std::fs::read_to_string(&a).unwrap() + "{\"index\": 99}\n").unwrap();
    assert!(refused(run(&["merge", s(&long), s(&b), s(&c)])).contains("expected the end of the shard, got more records"));
    // Not records at all.
    assert!(refused(run(&["merge", s(&sweep)])).contains("expected the header of `payload-mpc sweep` records"));
    let empty = dir.0.join("empty");
    std::fs::write(&empty, "").unwrap();
    assert!(refused(run(&["merge", s(&empty)])).contains("expected a sweep header, got an empty file"));
    ok(run(&["merge", s(&a), s(&b), s(&c)]));
}

#[test]
fn a_bad_sweep_fails_before_flying_naming_the_field_and_writes_nothing() {
    let (dir, _) = setup("bad");
    let out = dir.0.join("out.ndjson");
    for (doc, field) in [
        (r#"{"grid": {"plant.payload_mass": [0.02, -1]}}"#, "error: grid.plant.payload_mass[1]: "),
        (r#"{"missions": [{}, {"controller": {"horizon": 0}}]}"#, "error: missions[1].controller."),
        (r#"{"missions": [{}], "repeat": 0}"#, "error: repeat: "),
        (r#"{"grid": {"seed": [1]}, "shards": 2}"#, "error: shards: "),
    ] {
        let file = dir.0.join("bad.json");
        std::fs::write(&file, doc).unwrap();
        let err = refused(run(&["sweep", s(&file), "-o", s(&out)]));
        assert!(err.starts_with(field), "{doc}: {err}");
        assert!(!out.exists() && !dir.0.join("out.ndjson.partial").exists(), "nothing written for {doc}");
    }
    let good = dir.0.join("good.json");
    std::fs::write(&good, r#"{"grid": {"seed": [1]}}"#).unwrap();
    assert!(refused(run(&["sweep", s(&good), "--threads", "0"])).contains("--threads: expected at least 1"));
    for bad in ["3/3", "x", "1/0"] {
        let out = run(&["sweep", s(&good), "--shard", bad]);
        assert_eq!(out.status.code(), Some(2), "--shard {bad}");
        assert!(String::from_utf8_lossy(&out.stderr).contains("--shard"), "--shard {bad}");
    }
}
