"""Figures of mission results (matplotlib): the paper's Figure 2 for one flight, Figure 3 for several overlaid.

Figures are built on :class:`matplotlib.figure.Figure` directly, never through pyplot, so they
need no GUI backend (safe under ``MPLBACKEND=Agg``, in threads and on servers). Needs the
``plot`` extra (``pip install "payload-mpc-client[plot]"``).
"""

from __future__ import annotations

import os
from typing import TYPE_CHECKING, Any, Optional, Sequence, Union

import numpy as np

from .results import MissionResult

if TYPE_CHECKING:  # pragma: no cover
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

PathLike = Union[str, "os.PathLike[str]"]

_LABELS = {
    "x": "x (m)", "y": "y (m)", "z": "z (m)",
    "psi": "ψ (rad)", "theta": "θ (rad)", "phi": "φ (rad)",
    "alpha": "α (rad)", "beta": "β (rad)",
    "u1": "u1 thrust (N)", "tau_psi": "τψ (N·m)", "tau_theta": "τθ (N·m)", "tau_phi": "τφ (N·m)",
}
_OUTPUT_INDEX = {n: i for i, n in enumerate(("x", "y", "z", "psi", "theta", "phi", "alpha", "beta"))}
_INPUT_INDEX = {n: i for i, n in enumerate(("u1", "tau_psi", "tau_theta", "tau_phi"))}


def _figure(rows: int, cols: int, width: float, height: float) -> "tuple[Figure, Any]":
    try:
        from matplotlib.figure import Figure
    except ImportError as e:  # pragma: no cover - depends on the environment
        raise ImportError('plotting needs matplotlib: pip install "payload-mpc-client[plot]"') from e

    fig = Figure(figsize=(width, height), layout="constrained")
    axes = fig.subplots(rows, cols, sharex=True, squeeze=False)
    return fig, axes


def _check(result: MissionResult) -> None:
    if len(result.t) == 0:
        raise ValueError("the result has no trajectory: run the mission with trajectory=True")


def _bounds(ax: "Axes", result: MissionResult, i: int, label: bool) -> None:
    """Dotted red lines at the finite output bounds of channel ``i``."""
    for j, v in enumerate((result.bounds_lower[i], result.bounds_upper[i])):
        if np.isfinite(v):
            ax.axhline(v, color="tab:red", linestyle=":", linewidth=1.0, label="bound" if label and j == 0 else None)


def _output_panel(
    ax: "Axes",
    results: Sequence[MissionResult],
    name: str,
    colors: Sequence[str],
    labels: Sequence[str],
    reference: bool,
    bounds: bool,
) -> None:
    i = _OUTPUT_INDEX[name]
    for r, c, lab in zip(results, colors, labels):
        (line,) = ax.plot(r.t, r.outputs[:, i], color=c, linewidth=1.3, label=lab)
        line._payload_mpc_result = r  # which flight drew it (plot_compare's scales and marks)
    first = results[0]
    if reference and len(first.references):
        ax.plot(first.t, first.references[:, i], color="0.35", linestyle="--", linewidth=1.0, label="reference")
    if bounds:
        _bounds(ax, first, i, label=True)
    ax.set_ylabel(_LABELS[name])
    ax.grid(True, alpha=0.3)


def _input_panel(
    ax: "Axes", results: Sequence[MissionResult], name: str, colors: Sequence[str], labels: Sequence[str]
) -> None:
    i = _INPUT_INDEX[name]
    for r, c, lab in zip(results, colors, labels):
        (line,) = ax.step(r.t, r.inputs[:, i], where="post", color=c, linewidth=1.2, label=lab)
        line._payload_mpc_result = r  # which flight drew it (plot_compare's scales and marks)
    ax.set_ylabel(_LABELS[name])
    ax.grid(True, alpha=0.3)


def _finish(fig: "Figure", axes: Any, path: Optional[PathLike]) -> "Figure":
    for ax in axes[-1]:
        ax.set_xlabel("t (s)")
    if path is not None:
        fig.savefig(os.fspath(path), dpi=110)
    return fig


def plot_mission(result: MissionResult, path: Optional[PathLike] = None, title: Optional[str] = None) -> "Figure":
    """The paper's Figure 2 for one flight: positions x, y, z with their references and bounds,
    attitude ψ θ φ, swing α β with their bounds, thrust u1 and the three torques.

    Returns the :class:`matplotlib.figure.Figure`; with ``path``, also saves it there (the
    format follows the extension: ``.png``, ``.svg``, ``.pdf``). The result needs its
    trajectory (``run_mission(..., trajectory=True)``).
    """
    _check(result)
    fig, axes = _figure(4, 3, 13.0, 10.5)
    color = ["tab:blue"]
    label = [result.controller or "flight"]
    for ax, name in zip(axes[0], ("x", "y", "z")):
        _output_panel(ax, [result], name, color, label, reference=True, bounds=True)
    for ax, name in zip(axes[1], ("psi", "theta", "phi")):
        _output_panel(ax, [result], name, color, label, reference=False, bounds=False)
    for ax, name in zip(axes[2][:2], ("alpha", "beta")):
        _output_panel(ax, [result], name, color, label, reference=False, bounds=True)
    _input_panel(axes[2][2], [result], "u1", color, label)
    for ax, name in zip(axes[3], ("tau_psi", "tau_theta", "tau_phi")):
        _input_panel(ax, [result], name, color, label)
    axes[0][0].legend(loc="lower right", fontsize="small")
    m = result.metrics
    fig.suptitle(
        title
        or f"{result.controller or 'mission'} / {result.estimator or '?'}: "
        f"max |α| = {m.max_swing.alpha:.4f}, max |β| = {m.max_swing.beta:.4f} rad"
    )
    return _finish(fig, axes, path)


def _fit_to_completed(axes: Any, results: Sequence[MissionResult]) -> None:
    """Each panel's vertical scale from the flights that completed (all of them when none
    did), so that a flight that diverged does not flatten the others to a line; what a
    diverged flight draws beyond the scale is clipped by the axes."""
    done = [r for r in results if r.termination.completed] or list(results)
    if len(done) == len(results):
        return
    for ax in np.ravel(axes):
        lows, highs = [], []
        for line in ax.get_lines():
            owner = getattr(line, "_payload_mpc_result", None)
            if owner is not None and not any(owner is d for d in done):
                continue
            y = np.asarray(line.get_ydata(), dtype=float)
            y = y[np.isfinite(y)]
            if y.size:
                lows.append(y.min())
                highs.append(y.max())
        if lows:
            lo, hi = min(lows), max(highs)
            pad = 0.05 * (hi - lo) if hi > lo else max(abs(hi), 1.0) * 0.05
            ax.set_ylim(lo - pad, hi + pad)


def _mark_ends(axes: Any) -> None:
    """Each flight that did not complete is cut where it ends, or where it first leaves the
    panel's scale, and marked there with a cross (a panel it never enters shows nothing of it)."""
    for ax in np.ravel(axes):
        lo, hi = ax.get_ylim()
        for line in list(ax.get_lines()):
            r = getattr(line, "_payload_mpc_result", None)
            if r is None or r.termination.completed:
                continue
            t = np.asarray(line.get_xdata(), dtype=float)
            y = np.asarray(line.get_ydata(), dtype=float)
            outside = np.flatnonzero(~(np.isfinite(y) & (y >= lo) & (y <= hi)))
            end = len(y) if outside.size == 0 else int(outside[0])
            line.set_data(t[:end], y[:end])
            if end > 0:
                ax.plot([t[end - 1]], [y[end - 1]], marker="x", markersize=8, color=line.get_color(), linestyle="none")


def plot_compare(
    results: Sequence[MissionResult],
    labels: Optional[Sequence[str]] = None,
    path: Optional[PathLike] = None,
    title: Optional[str] = None,
) -> "Figure":
    """The paper's Figure 3: several flights overlaid, one colour each: positions x, y, z with
    the reference and bounds, swing α β with bounds, thrust u1 and the torques.

    ``labels`` default to each result's controller and estimator. A flight that did not
    complete (the paper's LQR with its weights diverges) is labelled with how and when it
    ended, left out of the panels' scales (the completed flights set them), and cut with a
    cross where it ends or first leaves a panel. Returns the Figure; with ``path``, also saves it.
    """
    if not results:
        raise ValueError("plot_compare needs at least one result")
    for r in results:
        _check(r)
    if labels is None:
        labels = [f"{r.controller or 'mission'} / {r.estimator or '?'}" for r in results]
    if len(labels) != len(results):
        raise ValueError(f"expected {len(results)} labels, got {len(labels)}")
    labels = [
        lab if r.termination.completed else f"{lab} ({r.termination.kind} at {r.end_time:.2f} s)"
        for lab, r in zip(labels, results)
    ]
    colors = [f"C{i % 10}" for i in range(len(results))]
    fig, axes = _figure(3, 3, 13.0, 8.5)
    for ax, name in zip(axes[0], ("x", "y", "z")):
        _output_panel(ax, results, name, colors, labels, reference=True, bounds=True)
    for ax, name in zip(axes[1][:2], ("alpha", "beta")):
        _output_panel(ax, results, name, colors, labels, reference=False, bounds=True)
    _input_panel(axes[1][2], results, "u1", colors, labels)
    for ax, name in zip(axes[2], ("tau_psi", "tau_theta", "tau_phi")):
        _input_panel(ax, results, name, colors, labels)
    _fit_to_completed(axes, results)
    _mark_ends(axes)
    axes[0][0].legend(loc="lower right", fontsize="small")
    fig.suptitle(title or "comparison")
    return _finish(fig, axes, path)
