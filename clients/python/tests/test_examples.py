"""The examples: the Python plant against docs/model.md's reference values, the external-plant acceptance flight over StepStream, and the sweep heat map."""

from __future__ import annotations

import importlib.util
import json
import pathlib
import sys
import types

import numpy as np
import pytest

from conftest import Server

EXAMPLES = pathlib.Path(__file__).resolve().parents[1] / "examples"

# The paper's bounds with the 2 % tolerance the acceptance allows.
ALPHA_MAX = 0.1047 * 1.02
BETA_MAX = 0.1745 * 1.02
# Server trajectory vs the Python plant's, at the same instants. Both integrate docs/model.md §2
# with RK4 at 1 ms and the same controller computes both input sequences, so they differ by
# floating-point rounding only (measured: about 2e-13 m, 3e-13 rad). 1e-6 leaves six orders of
# magnitude for rounding amplified by the closed loop and still catches any modelling
# difference (a wrong term or step size moves the positions by millimetres or more).
POSITION_TOL_M = 1e-6
SWING_TOL_RAD = 1e-6


def load_example(name: str) -> types.ModuleType:
    spec = importlib.util.spec_from_file_location(f"example_{name}", EXAMPLES / f"{name}.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def external_sim() -> types.ModuleType:
    return load_example("external_sim")


def test_python_plant_matches_the_model_reference(external_sim: types.ModuleType) -> None:
    """docs/model.md §2 reference: free fall from a tumbling state, RK4 at 1 ms for 2 s, conserves
    energy to < 1e-9 J and ends at the listed q."""
    x = np.zeros(16)
    x[0::2] = [0, 0, 0, 0.3, -0.2, 0.1, 0.5, 0.2]
    x[1::2] = [0.1, 0, 0, 0, 0.2, -0.1, 0.3, 0]
    e0 = external_sim.energy(x)
    u = np.zeros(4)
    for _ in range(2000):
        x = external_sim.rk4_step(x, u, 0.001)
    np.testing.assert_allclose(
        x[0::2], [0.202641, 0.000815, -19.603138, 0.260805, 0.201366, -0.094650, 1.097370, 0.166070], atol=1e-6
    )
    assert abs(external_sim.energy(x) - e0) < 1e-9


def test_python_plant_hovers(external_sim: types.ModuleType) -> None:
    x = np.zeros(16)
    x[0:6:2] = [0.3, -1.0, 2.0]
    u = np.array([external_sim.Params().hover_thrust, 0, 0, 0])
    np.testing.assert_allclose(external_sim.derivative(x, u), 0.0, atol=1e-15)


def test_metrics_helpers(external_sim: types.ModuleType) -> None:
    t = np.arange(5.0)
    assert external_sim.settling_time(t, np.array([0, 0.5, 0.99, 1, 1]), 1.0, 0.02) == 1.0
    assert external_sim.settling_time(t, np.ones(5), 1.0, 0.02) == 0.0
    assert external_sim.settling_time(t, np.array([0, 1, 1, 1, 0.5]), 1.0, 0.02) is None


def test_external_sim_acceptance(server: Server, external_sim: types.ModuleType, capsys: pytest.CaptureFixture[str]) -> None:
    """The paper scenario flown on the Python plant over StepStream keeps the swing within the
    paper's bounds, settles within 5 s, and matches the server-side mission."""
    code = external_sim.main(["--grpc", server.grpc, "--compare", "--json"])
    report = json.loads(capsys.readouterr().out)
    ours = report["python_plant"]
    print(json.dumps(report, indent=2), file=sys.stderr)
    assert code == 0 and report["ok"] is True
    assert report["steps"] == 100
    assert ours["max_swing"]["alpha"] <= ALPHA_MAX
    assert ours["max_swing"]["beta"] <= BETA_MAX
    for axis in "xyz":
        t = ours["settling_time"][axis]
        assert t is not None and t <= 5.0, f"{axis} settles at {t}"
        assert ours["overshoot"][axis] < 0.02, f"{axis} overshoots by {ours['overshoot'][axis]} m"

    diff = report["trajectory_difference"]
    assert diff["position_m"] < POSITION_TOL_M
    assert diff["swing_rad"] < SWING_TOL_RAD
    server_metrics = report["server_mission"]
    for key in ("alpha", "beta"):
        assert ours["max_swing"][key] == pytest.approx(server_metrics["max_swing"][key], abs=SWING_TOL_RAD)
    for axis in ("x", "y", "z", "alpha", "beta"):
        # Same 1-ms grid, trajectories equal to 1e-6: the settling instants agree to one step.
        a, b = ours["settling_time"][axis], server_metrics["settling_time"][axis]
        assert (a is None) == (b is None)
        if a is not None:
            assert abs(a - b) <= 0.001 + 1e-12


def test_sweep_example_writes_a_heat_map(server: Server, tmp_path: pathlib.Path, capsys: pytest.CaptureFixture[str]) -> None:
    sweep = load_example("sweep")
    out = tmp_path / "sweep.png"
    args = ["--rest", f"http://{server.http}", "--masses", "0.02", "0.05", "--lengths", "0.3", "0.5",
            "--duration", "1.0", "--out", str(out), "--json"]
    assert sweep.main(args) == 0
    text = capsys.readouterr().out
    grid = json.loads(text[text.index("{"):])
    assert np.array(grid["alpha"]).shape == (2, 2)
    assert all(v is not None and v > 0 for row in grid["alpha"] for v in row)
    data = out.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 20_000


def test_sweep_example_over_grpc_without_tqdm(server: Server, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    sweep = load_example("sweep")
    monkeypatch.setitem(sys.modules, "tqdm", None)  # the plain fallback
    update, close = sweep.progress_bar(2)
    from payload_mpc_client import GrpcClient

    with GrpcClient(server.grpc) as c:
        data = sweep.sweep(c, [0.03], [0.3, 0.4], {"duration": 0.5}, progress=update)
    close()
    assert "missions 2/2" in capsys.readouterr().err
    assert data["beta"].shape == (1, 2) and np.all(data["beta"] > 0)


@pytest.fixture(scope="module")
def mujoco_sim() -> types.ModuleType:
    pytest.importorskip("mujoco", reason="examples/mujoco_sim.py needs pip mujoco")
    return load_example("mujoco_sim")


def test_mujoco_plant_reads_out_the_model_state_and_follows_the_model(
    mujoco_sim: types.ModuleType, external_sim: types.ModuleType
) -> None:
    """The MuJoCo bodies read out as docs/model.md's state, hover in equilibrium, and follow the
    project's equations (RK4, 1 ms) open loop under the same thrust and torques to 1e-5."""
    p = external_sim.Params()
    plant = mujoco_sim.MujocoPlant(p)
    np.testing.assert_allclose(plant.state(), 0.0, atol=1e-15)
    hover = np.array([p.hover_thrust, 0.0, 0.0, 0.0])
    for _ in range(200):
        plant.step(hover)
    np.testing.assert_allclose(plant.state(), 0.0, atol=1e-9)

    plant, x = mujoco_sim.MujocoPlant(p), np.zeros(16)
    rng = np.random.default_rng(7)
    worst = 0.0
    for k in range(1500):
        if k % 100 == 0:
            u = np.array([p.hover_thrust * (1 + 0.05 * rng.standard_normal()), *(2e-4 * rng.standard_normal(3))])
        x = external_sim.rk4_step(x, u, 0.001, p)
        plant.step(u)
        worst = max(worst, float(np.abs(plant.state() - x).max()))
    assert abs(x[12]) + abs(x[14]) > 0.01, "the inputs swing the payload"
    assert worst < 1e-5, f"MuJoCo and the model part by {worst}"


def test_mujoco_example_flies_the_paper_mission_within_the_bounds(
    server: Server, mujoco_sim: types.ModuleType, capsys: pytest.CaptureFixture[str]
) -> None:
    """The paper mission in MuJoCo, the default controller fed the outputs only over
    StepStream: within the swing bounds, settled within 5 s, and close to the server's own
    plant flying the same controller."""
    code = mujoco_sim.main(["--grpc", server.grpc, "--compare", "--json"])
    report = json.loads(capsys.readouterr().out)
    print(json.dumps(report, indent=2), file=sys.stderr)
    assert code == 0 and report["ok"] is True
    assert report["estimator"] == "kalman" and report["steps"] == 100
    ours = report["mujoco"]
    assert ours["max_swing"]["alpha"] <= ALPHA_MAX
    assert ours["max_swing"]["beta"] <= BETA_MAX
    diff = report["trajectory_difference"]
    # Measured: about 1.3e-5 m and 7e-6 rad; the integrators differ (see the example's docstring).
    assert diff["position_m"] < 1e-3
    assert diff["swing_rad"] < 1e-3


def test_mujoco_example_plots(server: Server, mujoco_sim: types.ModuleType, tmp_path: pathlib.Path) -> None:
    out = tmp_path / "mujoco.png"
    assert mujoco_sim.main(["--grpc", server.grpc, "--duration", "2", "--plot", str(out)]) in (0, 1)
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
