"""Plotting: Figure 2 and Figure 3 render to non-empty PNG files (Agg, no display needed)."""

from __future__ import annotations

import pathlib

import pytest

from payload_mpc_client import BaseClient, RestClient, plot_compare, plot_mission

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def assert_png(path: pathlib.Path) -> None:
    data = path.read_bytes()
    assert data[:8] == PNG_MAGIC, f"{path} is not a PNG"
    assert len(data) > 20_000, f"{path} is suspiciously small ({len(data)} bytes)"


def test_plot_mission_writes_a_png(rest_client: RestClient, tmp_path: pathlib.Path) -> None:
    result = rest_client.run_mission({"duration": 2.0, "controller": {"estimator": "full-state"}})
    path = tmp_path / "figure2.png"
    fig = plot_mission(result, path=path)
    assert_png(path)
    assert len(fig.axes) == 12
    labels = [ax.get_ylabel() for ax in fig.axes]
    assert "α (rad)" in labels and "u1 thrust (N)" in labels
    # The x panel draws the output, the reference and both bounds.
    x_axes = fig.axes[0]
    assert len(x_axes.lines) == 4


def test_plot_compare_writes_a_png(client: BaseClient, tmp_path: pathlib.Path) -> None:
    a = client.run_mission({"duration": 1.5, "controller": {"estimator": "full-state"}})
    b = client.run_mission({"duration": 1.5})
    path = tmp_path / "figure3.png"
    fig = plot_compare([a, b], labels=["full state", "kalman"], path=path)
    assert_png(path)
    assert len(fig.axes) == 9
    handles, labels = fig.axes[0].get_legend_handles_labels()
    assert labels[:2] == ["full state", "kalman"]


def test_a_diverged_flight_is_marked_and_does_not_set_the_scales(rest_client: RestClient, tmp_path: pathlib.Path) -> None:
    flown = rest_client.run_mission({"duration": 1.5})
    # The paper's LQR with its own weights loses the payload (α past π/2) at about 0.33 s.
    lost = rest_client.run_mission({"duration": 1.5, "controller": {"preset": "paper", "kind": "lqr"}})
    assert not lost.termination.completed
    fig = plot_compare([flown, lost], labels=["mpc", "lqr"], path=tmp_path / "compare.png")
    assert_png(tmp_path / "compare.png")
    _, labels = fig.axes[0].get_legend_handles_labels()
    assert labels[0] == "mpc"
    assert labels[1] == f"lqr ({lost.termination.kind} at {lost.end_time:.2f} s)", labels
    alpha = fig.axes[3]  # row 2, first column: the swing α
    lo, hi = alpha.get_ylim()
    assert hi < 0.5 and lo > -0.5, (lo, hi)  # the lost flight reached |α| > 1.5 rad
    assert abs(lost.outputs[:, 6]).max() > hi
    # Cut with a cross where the lost flight ends or first leaves a panel's scale (a panel it
    # never enters shows nothing of it), never past its end.
    crosses = [line for ax in fig.axes for line in ax.get_lines() if line.get_marker() == "x"]
    assert len(crosses) >= 5, len(crosses)
    assert all(float(c.get_xdata()[0]) <= lost.end_time + 1e-9 for c in crosses)
    # With every flight completed, nothing is marked and the scales are matplotlib's own.
    fig = plot_compare([flown, flown])
    assert not [line for ax in fig.axes for line in ax.get_lines() if line.get_marker() == "x"]


def test_plot_needs_a_trajectory(rest_client: RestClient) -> None:
    summary = rest_client.run_mission({"duration": 0.2}, trajectory=False)
    with pytest.raises(ValueError, match="trajectory"):
        plot_mission(summary)
