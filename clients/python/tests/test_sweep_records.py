"""Sweep records of the payload-mpc binary (``sweep --shard``, ``merge``) read back with payload_mpc_client.sweeps, and the Kubernetes Indexed Job of docs/deploy run shard by shard."""

from __future__ import annotations

import csv
import io
import json
import math
import os
import pathlib
import shlex
import subprocess

import numpy as np
import pytest
import yaml

from payload_mpc_client import read_sweep
from payload_mpc_client.sweeps import flatten_record

from conftest import REPO, server_binary

SWEEP = {
    "base": {"duration": 1.0, "noise": {"outputs": [0.002] * 8}},
    "grid": {"plant.payload_mass": [0.02, 0.05]},
    "repeat": 2,
}


def payload_mpc(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([str(server_binary()), *args], capture_output=True, text=True, timeout=300)


@pytest.fixture
def sweep_file(tmp_path: pathlib.Path) -> pathlib.Path:
    path = tmp_path / "sweep.json"
    path.write_text(json.dumps(SWEEP))
    return path


def test_records_read_into_columns_and_match_the_csv(sweep_file: pathlib.Path, tmp_path: pathlib.Path) -> None:
    whole = tmp_path / "whole.ndjson"
    done = payload_mpc("sweep", str(sweep_file), "-q", "-o", str(whole))
    assert done.returncode == 0, done.stderr
    sweep = read_sweep(whole)
    assert sweep.header["missions"] == 4 and sweep.header["shard"] == "0/1"
    assert [r["index"] for r in sweep] == [0, 1, 2, 3]
    assert sweep.failed == []
    alpha = sweep.column("max_swing.alpha")
    assert alpha.shape == (4,) and np.all(np.isfinite(alpha)) and np.all(alpha > 0)
    assert np.all(np.isnan(sweep.column("settling_time.x"))), "a 1 s mission never settles: null is NaN"
    assert np.all(sweep.column("peaks.torque_max[2]") >= 0)
    # The CSV of the same records carries the same numbers under the same names.
    as_csv = payload_mpc("merge", "--format", "csv", str(whole))
    assert as_csv.returncode == 0, as_csv.stderr
    rows = list(csv.DictReader(io.StringIO(as_csv.stdout)))
    assert len(rows) == 4
    for row, record in zip(rows, sweep):
        flat = flatten_record(record)
        for name in ("cost", "max_swing.alpha", "peaks.thrust_max", "end_time"):
            assert float(row[name]) == flat[name], name
        assert row["termination"] == "completed"


def test_records_to_pandas(sweep_file: pathlib.Path, tmp_path: pathlib.Path) -> None:
    pd = pytest.importorskip("pandas", reason="pandas is optional; SweepRecords.to_pandas needs it")
    out = tmp_path / "whole.ndjson"
    assert payload_mpc("sweep", str(sweep_file), "-q", "-o", str(out)).returncode == 0
    frame = read_sweep(out).to_pandas()
    assert isinstance(frame, pd.DataFrame)
    assert list(frame.index) == [0, 1, 2, 3]
    assert (frame["termination"] == "completed").all()


def test_read_sweep_names_the_bad_line(tmp_path: pathlib.Path) -> None:
    bad = tmp_path / "bad.ndjson"
    bad.write_text('{"missions": 1}\n')
    with pytest.raises(ValueError, match="line 1: expected a payload-mpc sweep header"):
        read_sweep(bad)
    header = json.dumps({"payload_mpc_sweep": 1, "missions": 1})
    with pytest.raises(ValueError, match="line 2: expected a JSON record"):
        read_sweep([header + "\n", "{not json\n"])
    with pytest.raises(ValueError, match="line 1: expected records of format 1, got 9"):
        read_sweep([json.dumps({"payload_mpc_sweep": 9})])
    with pytest.raises(ValueError, match="empty file"):
        read_sweep([])


def test_the_kubernetes_indexed_job_runs_each_shard_and_merges_to_the_whole_sweep(
    sweep_file: pathlib.Path, tmp_path: pathlib.Path
) -> None:
    job = yaml.safe_load((REPO / "docs" / "deploy" / "sweep-job.yaml").read_text())
    assert job["apiVersion"] == "batch/v1" and job["kind"] == "Job"
    spec = job["spec"]
    assert spec["completionMode"] == "Indexed"
    container = spec["template"]["spec"]["containers"][0]
    env = {e["name"]: e["value"] for e in container["env"]}
    assert int(env["SHARDS"]) == spec["completions"], "SHARDS must equal completions"
    assert spec["template"]["spec"]["restartPolicy"] == "Never"
    mounts = {m["name"]: m["mountPath"] for m in container["volumeMounts"]}
    volumes = {v["name"] for v in spec["template"]["spec"]["volumes"]}
    assert set(mounts) <= volumes, "every mount has its volume"
    command = container["command"] + container["args"]
    assert command[:2] == ["/bin/sh", "-c"] and "$JOB_COMPLETION_INDEX" in command[2]

    # The pod's command as Kubernetes runs it, with the volumes and the image's binary mapped
    # onto this machine and 3 shards instead of the manifest's count.
    results = tmp_path / "results"
    results.mkdir()
    script = (
        command[2]
        .replace("payload-mpc sweep", f"{shlex.quote(str(server_binary()))} sweep", 1)
        .replace(mounts["sweep"] + "/sweep.json", shlex.quote(str(sweep_file)))
        .replace(mounts["results"] + "/", f"{results}/")
    )
    shards = 3
    procs = [
        subprocess.Popen(
            ["/bin/sh", "-c", script],
            env={**os.environ, **env, "SHARDS": str(shards), "JOB_COMPLETION_INDEX": str(i)},
            stderr=subprocess.PIPE,
            text=True,
        )
        for i in range(shards)
    ]
    for p in procs:
        _, err = p.communicate(timeout=300)
        assert p.returncode == 0, err
    files = sorted(str(p) for p in results.glob("shard-*.ndjson"))
    assert len(files) == shards
    merged = payload_mpc("merge", *files)
    assert merged.returncode == 0, merged.stderr
    whole = payload_mpc("sweep", str(sweep_file), "-q")
    assert whole.returncode == 0, whole.stderr
    assert merged.stdout == whole.stdout
    summary = json.loads(payload_mpc("merge", "--format", "summary", *files).stdout)
    assert summary["flown"] == 4 and not math.isnan(summary["metrics"]["cost"]["mean"])
