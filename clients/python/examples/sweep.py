#!/usr/bin/env python3
"""Sweeps payload mass × cable length on the server (RunSweep or REST sweeps) and draws heat maps of the max swing and the settling time.

Each grid point is the paper scenario with that plant (the controller's model follows the
plant); the figure has three panels: max |α|, max |β| (rad) and the position settling time
(the slowest of x, y, z; blank where a position never settled). A progress bar shows the
sweep (tqdm when installed, a plain counter otherwise).

    python examples/sweep.py --grpc 127.0.0.1:50051 --out sweep.png
    python examples/sweep.py --rest http://127.0.0.1:8080 --masses 0.02 0.04 --lengths 0.3 0.5
"""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any, Callable, Optional, Sequence

import numpy as np

from payload_mpc_client import BaseClient, GrpcClient, MissionFailed, MissionResult, RestClient

DEFAULT_MASSES = [0.01, 0.02, 0.03, 0.05, 0.08]
DEFAULT_LENGTHS = [0.2, 0.35, 0.5, 0.75]


def grid_missions(
    masses: Sequence[float], lengths: Sequence[float], base: Optional[dict[str, Any]] = None
) -> list[dict[str, Any]]:
    """One mission per (mass, length), mass varying slowest (row-major in the heat map)."""
    out = []
    for m in masses:
        for l in lengths:
            doc = json.loads(json.dumps(base or {}))
            doc.setdefault("plant", {}).update({"payload_mass": float(m), "cable_length": float(l)})
            out.append(doc)
    return out


def progress_bar(total_hint: int) -> tuple[Callable[[int, int], None], Callable[[], None]]:
    """A ``progress(done, total)`` callback and a ``close()``: tqdm when it is installed, else
    a plain counter on stderr."""
    try:
        from tqdm import tqdm
    except ImportError:
        tqdm = None
    if tqdm is not None:
        bar = tqdm(total=total_hint, unit="mission", file=sys.stderr)

        def update(done: int, total: int) -> None:
            bar.total = total
            bar.n = done
            bar.refresh()

        return update, bar.close

    def plain(done: int, total: int) -> None:
        print(f"\rmissions {done}/{total}", end="", file=sys.stderr, flush=True)

    return plain, lambda: print(file=sys.stderr)


def sweep(
    client: BaseClient,
    masses: Sequence[float],
    lengths: Sequence[float],
    base: Optional[dict[str, Any]] = None,
    progress: Optional[Callable[[int, int], None]] = None,
) -> dict[str, np.ndarray]:
    """Flies the grid; returns (len(masses), len(lengths)) arrays ``alpha``, ``beta`` (max
    swing, rad) and ``settling`` (slowest position settling time, s; nan if never settled or
    the mission failed)."""
    outcomes = client.run_sweep(grid_missions(masses, lengths, base), progress=progress)
    shape = (len(masses), len(lengths))
    alpha, beta, settling = np.full(shape, np.nan), np.full(shape, np.nan), np.full(shape, np.nan)
    for n, outcome in enumerate(outcomes):
        i, j = divmod(n, len(lengths))
        if isinstance(outcome, MissionFailed):
            print(f"mission {n} (m = {masses[i]}, l = {lengths[j]}) did not fly: {outcome}", file=sys.stderr)
            continue
        assert isinstance(outcome, MissionResult)
        m = outcome.metrics
        alpha[i, j], beta[i, j] = m.max_swing.alpha, m.max_swing.beta
        times = [m.settling_time.x, m.settling_time.y, m.settling_time.z]
        if outcome.termination.completed and all(t is not None for t in times):
            settling[i, j] = max(t for t in times if t is not None)
    return {"alpha": alpha, "beta": beta, "settling": settling}


def heatmap(
    data: dict[str, np.ndarray], masses: Sequence[float], lengths: Sequence[float], path: Optional[str] = None
) -> Any:
    """The three heat maps side by side (values written in the cells); saved to ``path``."""
    import matplotlib
    from matplotlib.figure import Figure

    fig = Figure(figsize=(14, 4.6), layout="constrained")
    axes = fig.subplots(1, 3)
    panels = [
        ("alpha", "max |α| (rad)", "viridis"),
        ("beta", "max |β| (rad)", "viridis"),
        ("settling", "position settling time (s)", "magma"),
    ]
    for ax, (key, title, cmap) in zip(axes, panels):
        values = np.ma.masked_invalid(data[key])
        colormap = matplotlib.colormaps[cmap].with_extremes(bad="0.85")
        im = ax.imshow(values, origin="lower", aspect="auto", cmap=colormap)
        ax.set_xticks(range(len(lengths)), [f"{v:g}" for v in lengths])
        ax.set_yticks(range(len(masses)), [f"{v:g}" for v in masses])
        ax.set_xlabel("cable length l (m)")
        ax.set_ylabel("payload mass m (kg)")
        ax.set_title(title)
        for i in range(len(masses)):
            for j in range(len(lengths)):
                v = data[key][i, j]
                dark = np.isnan(v) or im.norm(v) > 0.6  # light cells (and blank ones) get dark text
                text = "never" if np.isnan(v) else f"{v:.3g}"
                ax.text(j, i, text, ha="center", va="center", fontsize=8, color="k" if dark else "w")
        fig.colorbar(im, ax=ax)
    fig.suptitle("payload mass × cable length sweep (paper scenario)")
    if path is not None:
        fig.savefig(path, dpi=110)
    return fig


def main(argv: Optional[list[str]] = None) -> int:
    """Command line."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    where = parser.add_mutually_exclusive_group()
    where.add_argument("--grpc", help="gRPC target host:port (default 127.0.0.1:50051)")
    where.add_argument("--rest", help="REST base URL, e.g. http://127.0.0.1:8080")
    parser.add_argument("--token", default=None, help="bearer token, when the server wants one")
    parser.add_argument("--masses", type=float, nargs="+", default=DEFAULT_MASSES, help="payload masses (kg)")
    parser.add_argument("--lengths", type=float, nargs="+", default=DEFAULT_LENGTHS, help="cable lengths (m)")
    parser.add_argument("--duration", type=float, default=10.0, help="mission duration (s), default %(default)s")
    parser.add_argument("--estimator", default=None, help="controller estimator (default: the server's)")
    parser.add_argument("--out", default="sweep.png", help="heat-map PNG (default %(default)s)")
    parser.add_argument("--json", action="store_true", help="also print the grid as JSON")
    args = parser.parse_args(argv)

    base: dict[str, Any] = {"duration": args.duration}
    if args.estimator:
        base["controller"] = {"estimator": args.estimator}
    client: BaseClient = (
        RestClient(args.rest, token=args.token) if args.rest else GrpcClient(args.grpc or "127.0.0.1:50051", token=args.token)
    )
    update, close = progress_bar(len(args.masses) * len(args.lengths))
    with client:
        try:
            data = sweep(client, args.masses, args.lengths, base, progress=update)
        finally:
            close()
    heatmap(data, args.masses, args.lengths, args.out)
    print(f"wrote {args.out}")
    if args.json:
        grid = {k: [[None if np.isnan(v) else float(v) for v in row] for row in a] for k, a in data.items()}
        print(json.dumps({"masses": args.masses, "lengths": args.lengths, **grid}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
