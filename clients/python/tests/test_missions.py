"""Missions and sweeps over both transports: typed results with trajectories and bounds, summaries, progress, field errors."""

from __future__ import annotations

import numpy as np
import pytest

from payload_mpc_client import (
    BaseClient,
    GrpcClient,
    InvalidArgument,
    MissionFailed,
    MissionResult,
    PayloadMpcError,
    RestClient,
)

SHORT = {"duration": 1.0, "controller": {"estimator": "full-state"}}


def test_run_mission_with_trajectory(client: BaseClient) -> None:
    r = client.run_mission(SHORT)
    assert isinstance(r, MissionResult)
    assert (r.controller, r.estimator) == ("mpc", "full-state")
    assert r.termination.completed and r.termination.kind == "completed"
    assert r.end_time == pytest.approx(1.0)
    n = len(r.t)
    assert n == 101  # decimated to 10 ms, plus t = 0
    assert r.outputs.shape == (n, 8) and r.inputs.shape == (n, 4)
    assert r.states.shape == (n, 16) and r.references.shape == (n, 8)
    np.testing.assert_allclose(r.t[[0, -1]], [0.0, 1.0])
    np.testing.assert_array_equal(r.references[0], [1, 2, 3, 0, 0, 0, 0, 0])
    # The paper's output bounds; unbounded sides (the attitude) are infinite.
    np.testing.assert_array_equal(r.bounds_lower, [0, 0, 0, -np.inf, -np.inf, -np.inf, -0.1047, -0.1745])
    np.testing.assert_array_equal(r.bounds_upper, [1, 2, 3, np.inf, np.inf, np.inf, 0.1047, 0.1745])
    m = r.metrics
    assert m.max_swing.alpha == pytest.approx(np.abs(r.output("alpha")).max(), rel=0.05)
    assert m.settling_time.x is None, "1 s is too short for x to settle"
    assert m.peaks is not None and m.peaks.torque_max.shape == (3,)
    assert m.solver.samples == 10 and sum(m.solver.status_counts.values()) == 10
    assert r.final_state.shape == (16,)
    np.testing.assert_allclose(r.final_state, r.states[-1])
    assert r.raw["trajectory"]["t"][-1] == pytest.approx(1.0)


def test_an_elastic_cable_reports_its_slack(client: BaseClient) -> None:
    # A 20 N/m bungee of 10 links: the paper's promise holds, and the cable goes slack for a
    # moment where the controller stops the climb; the rigid rod stays taut (docs/model.md §9).
    bungee = {"duration": 4.0, "cable": {"model": "links", "links": 10, "stiffness": 20}}
    r = client.run_mission(bungee)
    assert r.termination.completed
    assert r.metrics.max_swing.alpha <= 1.1 * 0.1047 and r.metrics.max_swing.beta <= 1.1 * 0.1745
    assert r.cable is not None and r.cable.min_tension == 0.0
    assert r.cable.slack_intervals.shape[1] == 2 and len(r.cable.slack_intervals) >= 1
    assert r.cable.slack_time == pytest.approx(np.diff(r.cable.slack_intervals, axis=1).sum(), abs=1e-9)
    rigid = client.run_mission({"duration": 4.0})
    assert rigid.cable is not None and rigid.cable.slack_time == 0.0
    # Taut throughout: its tension dips where the climb stops (to 0.042 N with the default,
    # 0.045 N on instant rotors), well above zero and below the hanging payload's weight m g.
    assert 0.03 < rigid.cable.min_tension < 0.03 * 9.81
    assert rigid.cable.slack_intervals.shape == (0, 2)
    with pytest.raises(InvalidArgument) as e:
        client.run_mission({"cable": {"model": "links", "damping": 0.1}})
    assert e.value.field == "cable.damping"


def test_summary_without_trajectory(client: BaseClient) -> None:
    full = client.run_mission(SHORT)
    summary = client.run_mission(SHORT, trajectory=False)
    assert len(summary.t) == 0 and summary.outputs.shape == (0, 8)
    assert summary.metrics.cost == pytest.approx(full.metrics.cost, rel=1e-12)
    assert summary.metrics.max_swing == full.metrics.max_swing
    assert summary.termination == full.termination


def test_transports_fly_the_same_mission(grpc_client: GrpcClient, rest_client: RestClient) -> None:
    a = grpc_client.run_mission(SHORT)
    b = rest_client.run_mission(SHORT)
    np.testing.assert_array_equal(a.outputs, b.outputs)
    np.testing.assert_array_equal(a.inputs, b.inputs)
    assert a.metrics.cost == b.metrics.cost
    assert a.metrics.settling_time == b.metrics.settling_time


def test_run_sweep_reports_progress_and_keeps_order(client: BaseClient) -> None:
    masses = [0.02, 0.03, 0.05]
    missions = [{"duration": 0.5, "plant": {"payload_mass": m}} for m in masses]
    calls: list[tuple[int, int]] = []
    results = client.run_sweep(missions, progress=lambda done, total: calls.append((done, total)))
    assert len(results) == 3
    assert all(isinstance(r, MissionResult) and r.termination.completed for r in results)
    assert calls and calls[-1] == (3, 3)
    assert all(t == 3 for _, t in calls)
    assert [d for d, _ in calls] == sorted(d for d, _ in calls)
    # Each result is its own mission: fly the middle one alone and compare.
    alone = client.run_mission(missions[1], trajectory=False)
    first, middle, last = (r for r in results if isinstance(r, MissionResult))
    assert middle.metrics.cost == alone.metrics.cost
    assert first.metrics.cost != last.metrics.cost


def test_run_sweep_with_trajectories(client: BaseClient) -> None:
    results = client.run_sweep([{"duration": 0.3}, {"duration": 0.2}], trajectories=True)
    assert [len(r.t) for r in results] == [31, 21]  # type: ignore[union-attr]
    assert all(r.controller == "mpc" for r in results)  # type: ignore[union-attr]


def test_sweep_isolates_a_mission_that_cannot_fly(client: BaseClient) -> None:
    """A mission whose controller cannot be built at run time fails alone, as a MissionFailed
    naming the field. (Ts = 5 s is accepted by validation but gives a QP the server's solver
    refuses; should the server learn to build it, use another controller it cannot build.)"""
    results = client.run_sweep([{"duration": 0.2}, {"duration": 0.2, "controller": {"ts": 5.0}}])
    assert isinstance(results[0], MissionResult) and results[0].termination.completed
    failed = results[1]
    assert isinstance(failed, MissionFailed) and isinstance(failed, PayloadMpcError)
    assert failed.index == 1
    assert failed.field is not None and "controller" in failed.field
    assert failed.description


def test_sweep_with_an_invalid_mission_names_it(client: BaseClient) -> None:
    with pytest.raises(InvalidArgument) as e:
        client.run_sweep([{"duration": 0.5}, {"duration": 0}])
    assert e.value.field == "missions[1].duration"  # the same path on both transports


def test_run_sweep_file_flies_the_grid_with_repeats_in_order(client: BaseClient) -> None:
    sweep = {"base": {"duration": 0.3}, "grid": {"plant.payload_mass": [0.02, 0.05]}, "repeat": 2}
    calls: list[tuple[int, int]] = []
    results = client.run_sweep_file(sweep, progress=lambda done, total: calls.append((done, total)))
    assert len(results) == 4
    assert all(isinstance(r, MissionResult) and r.termination.completed for r in results)
    assert calls and calls[-1] == (4, 4)
    costs = [r.metrics.cost for r in results]  # type: ignore[union-attr]
    # Points in grid order, runs fastest: without noise a point's two runs fly alike.
    assert costs[0] == costs[1] and costs[2] == costs[3]
    assert costs[0] != costs[2]
    alone = client.run_mission({"duration": 0.3, "plant": {"payload_mass": 0.05}}, trajectory=False)
    assert costs[2] == alone.metrics.cost


def test_run_sweep_file_names_a_bad_field_before_flying(client: BaseClient) -> None:
    with pytest.raises(InvalidArgument) as e:
        client.run_sweep_file({"base": {}, "grid": {"plant.payload_mass": [0.02, -1]}})
    assert e.value.field == "grid.plant.payload_mass[1]"  # the same path on both transports


def test_paper_scenario_document(rest_client: RestClient) -> None:
    doc = rest_client.paper_scenario()
    assert doc["duration"] == 10.0
    assert doc["reference"] == {"setpoint": [1.0, 2.0, 3.0, 0.0, 0.0, 0.0, 0.0, 0.0]}
    assert doc["controller"]["constraints"]["outputs"]["upper"][6] == pytest.approx(0.1047)
