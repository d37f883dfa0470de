#!/usr/bin/env python3
"""Flies the paper scenario on a plant simulated here, in Python, with the server as the controller over gRPC ``StepStream``.

The plant is docs/model.md §2 written from the contract (not the server's simulator): the 5×5
translation–swing system solved with numpy at every evaluation, Euler's rotation equations
through ``W(η)``, classic RK4 at dt = 1 ms with the input held between samples. Every
Ts = 0.1 s the full measured state goes to a ``full-state`` session over one ``StepStream``
and the reply's input is applied. After 10 s it prints the docs/model.md §6 metrics measured on
the 1-ms trajectory (max |α|, |β|, settling times with the ±2 % band, overshoot).

``--compare`` also flies the same scenario server-side (``RunMission``, estimator
``full-state``) and prints both with their differences, including the largest position
difference between the two trajectories: both integrate the same equations with RK4 at
1 ms, so they differ only by floating-point rounding, amplified by the closed loop.

    python examples/external_sim.py --grpc 127.0.0.1:50051 [--token T] [--json] [--compare]
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from dataclasses import asdict, dataclass, field
from typing import Any, Optional, Sequence

import numpy as np
from numpy.typing import ArrayLike

from payload_mpc_client import GrpcClient, MissionResult, PayloadMpcError

# The paper scenario (docs/model.md §4) and the bounds the swing must respect.
SETPOINT = np.array([1.0, 2.0, 3.0, 0.0, 0.0, 0.0, 0.0, 0.0])
ALPHA_BOUND = 0.1047
BETA_BOUND = 0.1745
TS = 0.1
DT = 0.001
DURATION = 10.0
CONTROLLER = {"estimator": "full-state"}
# Outputs y = [x y z ψ θ φ α β] are these entries of the state [x ẋ y ẏ z ż ψ ψ̇ θ θ̇ φ φ̇ α α̇ β β̇].
OUTPUT_INDEX = [0, 2, 4, 6, 8, 10, 12, 14]


@dataclass(frozen=True)
class Params:
    """Physical parameters (paper Table 1, SI units)."""

    M: float = 0.4  # quadrotor mass, kg
    m: float = 0.03  # payload mass, kg
    d: float = 0.1  # arm length, m
    l: float = 0.35  # cable length, m
    g: float = 9.8
    Ix: float = 1.77e-3
    Iy: float = 1.77e-3
    Iz: float = 3.54e-3
    Ip: float = 1.0e-6

    @property
    def hover_thrust(self) -> float:
        """Thrust that holds the hanging equilibrium, (M + m) g."""
        return (self.M + self.m) * self.g


def derivative(x: np.ndarray, u: np.ndarray, p: Params = Params()) -> np.ndarray:
    """χ̇ = f(χ, u) of docs/model.md §2 for the state ``[x ẋ y ẏ z ż ψ ψ̇ θ θ̇ φ φ̇ α α̇ β β̇]`` and
    input ``[u1 τψ τθ τφ]``; raises ``ValueError`` at the Euler singularity θ = ±90°."""
    psi, th, ph, al, be = x[6], x[8], x[10], x[12], x[14]
    psid, thd, phd, ald, bed = x[7], x[9], x[11], x[13], x[15]
    sps, cps = math.sin(psi), math.cos(psi)
    st, ct = math.sin(th), math.cos(th)
    sf, cf = math.sin(ph), math.cos(ph)
    sa, ca = math.sin(al), math.cos(al)
    sb, cb = math.sin(be), math.cos(be)
    if abs(ct) < 1e-9:
        raise ValueError(f"attitude singularity: theta = {th}")
    M, m, l, g, Ip = p.M, p.m, p.l, p.g, p.Ip
    ml = m * l

    # Translation + swing: mass matrix of s = [x y z α β] and the right-hand side.
    r_a = np.array([ca * cb, 0.0, sa * cb])
    r_b = np.array([-sa * sb, cb, ca * sb])
    r_aa = np.array([-sa * cb, 0.0, ca * cb])
    r_ab = np.array([-ca * sb, 0.0, -sa * sb])
    r_bb = np.array([-sa * cb, -sb, ca * cb])
    mass = np.zeros((5, 5))
    mass[0:3, 0:3] = (M + m) * np.eye(3)
    mass[0:3, 3] = mass[3, 0:3] = ml * r_a
    mass[0:3, 4] = mass[4, 0:3] = ml * r_b
    mass[3, 3] = ml * l * cb * cb + Ip
    mass[4, 4] = ml * l + Ip
    re3 = np.array([cps * st * cf + sps * sf, sps * st * cf - cps * sf, ct * cf])
    rhs = np.empty(5)
    rhs[0:3] = u[0] * re3 - ml * (r_aa * ald * ald + 2.0 * r_ab * ald * bed + r_bb * bed * bed)
    rhs[2] -= (M + m) * g
    rhs[3] = 2.0 * ml * l * sb * cb * ald * bed - m * g * l * sa * cb
    rhs[4] = -ml * l * sb * cb * ald * ald - m * g * l * ca * sb
    acc = np.linalg.solve(mass, rhs)

    # Rotation: ω = W η̇, I ω̇ + ω × Iω = W^-T τ, η̈ = W^-1 (ω̇ − Ẇ η̇).
    eta_d = np.array([psid, thd, phd])
    W = np.array([[-st, 0.0, 1.0], [ct * sf, cf, 0.0], [ct * cf, -sf, 0.0]])
    W_dot = np.array(
        [
            [-ct * thd, 0.0, 0.0],
            [-st * thd * sf + ct * cf * phd, -sf * phd, 0.0],
            [-st * thd * cf - ct * sf * phd, -cf * phd, 0.0],
        ]
    )
    inertia = np.array([p.Ix, p.Iy, p.Iz])
    omega = W @ eta_d
    tau_body = np.linalg.solve(W.T, u[1:4])
    omega_d = (tau_body - np.cross(omega, inertia * omega)) / inertia
    eta_dd = np.linalg.solve(W, omega_d - W_dot @ eta_d)

    return np.array(
        [
            x[1], acc[0], x[3], acc[1], x[5], acc[2],
            psid, eta_dd[0], thd, eta_dd[1], phd, eta_dd[2],
            ald, acc[3], bed, acc[4],
        ]
    )


def rk4_step(x: np.ndarray, u: np.ndarray, dt: float = DT, p: Params = Params()) -> np.ndarray:
    """One classic RK4 step of length ``dt`` with ``u`` held."""
    k1 = derivative(x, u, p)
    k2 = derivative(x + 0.5 * dt * k1, u, p)
    k3 = derivative(x + 0.5 * dt * k2, u, p)
    k4 = derivative(x + dt * k3, u, p)
    return x + (dt / 6.0) * (k1 + 2.0 * (k2 + k3) + k4)


def energy(x: np.ndarray, p: Params = Params()) -> float:
    """Total mechanical energy T + V (J), potential zero at z = 0 (conserved for u = 0)."""
    th, ph, al, be = x[8], x[10], x[12], x[14]
    st, ct, sf, cf = math.sin(th), math.cos(th), math.sin(ph), math.cos(ph)
    sa, ca, sb, cb = math.sin(al), math.cos(al), math.sin(be), math.cos(be)
    xi_d = np.array([x[1], x[3], x[5]])
    r_a = np.array([ca * cb, 0.0, sa * cb])
    r_b = np.array([-sa * sb, cb, ca * sb])
    payload_d = xi_d + p.l * (r_a * x[13] + r_b * x[15])
    W = np.array([[-st, 0.0, 1.0], [ct * sf, cf, 0.0], [ct * cf, -sf, 0.0]])
    w = W @ np.array([x[7], x[9], x[11]])
    kinetic = (
        0.5 * p.M * xi_d @ xi_d
        + 0.5 * (p.Ix * w[0] ** 2 + p.Iy * w[1] ** 2 + p.Iz * w[2] ** 2)
        + 0.5 * p.m * payload_d @ payload_d
        + 0.5 * p.Ip * (x[13] ** 2 + x[15] ** 2)
    )
    potential = p.M * p.g * x[4] + p.m * p.g * (x[4] - p.l * ca * cb)
    return float(kinetic + potential)


@dataclass
class Flight:
    """A closed-loop flight on the Python plant: the 1-ms trajectory and the controller's replies."""

    t: np.ndarray  # (N,) s
    states: np.ndarray  # (N, 16)
    inputs: np.ndarray  # (N, 4), the input held from each time on
    samples: list[dict[str, Any]] = field(default_factory=list)  # per controller step: k, t, u, status, path
    step_latency_s: list[float] = field(default_factory=list)

    @property
    def outputs(self) -> np.ndarray:
        """Outputs (N, 8)."""
        return self.states[:, OUTPUT_INDEX]


def fly(
    client: GrpcClient,
    duration: float = DURATION,
    setpoint: ArrayLike = SETPOINT,
    params: Params = Params(),
    controller: Optional[dict[str, Any]] = None,
) -> Flight:
    """Flies from hover at the origin to ``setpoint``: every Ts the full state goes over one
    ``StepStream`` of a ``full-state`` session; the reply's input is held for Ts/dt RK4 steps."""
    per_sample = round(TS / DT)
    steps = round(duration / DT)
    x = np.zeros(16)
    u = np.array([params.hover_thrust, 0.0, 0.0, 0.0])
    t_hist = [0.0]
    x_hist = [x.copy()]
    u_hist: list[np.ndarray] = []
    flight = Flight(t=np.zeros(0), states=np.zeros((0, 16)), inputs=np.zeros((0, 4)))
    with client.session(controller=controller or CONTROLLER, reference=setpoint) as s:
        s.stream()
        n = 0
        while n < steps:
            started = time.perf_counter()
            reply = s.step(x[OUTPUT_INDEX], state=x)
            flight.step_latency_s.append(time.perf_counter() - started)
            u = reply.u
            flight.samples.append(
                {"k": reply.k, "t": n * DT, "u": u.tolist(), "status": reply.status, "path": reply.path}
            )
            for _ in range(min(per_sample, steps - n)):
                u_hist.append(u)
                x = rk4_step(x, u, DT, params)
                if not np.all(np.isfinite(x)):
                    raise RuntimeError(f"the plant state became non-finite at t = {(n + 1) * DT} s")
                n += 1
                t_hist.append(n * DT)
                x_hist.append(x.copy())
    u_hist.append(u)
    flight.t = np.array(t_hist)
    flight.states = np.array(x_hist)
    flight.inputs = np.array(u_hist)
    return flight


def settling_time(t: np.ndarray, y: np.ndarray, target: float, half_width: float) -> Optional[float]:
    """Last time ``|y − target| > half_width``; the first time if never outside; ``None`` if
    outside at the end (docs/model.md §6)."""
    outside = np.abs(y - target) > half_width
    if outside[-1]:
        return None
    idx = np.flatnonzero(outside)
    return float(t[idx[-1]]) if idx.size else float(t[0])


def flight_metrics(
    t: np.ndarray,
    outputs: np.ndarray,
    setpoint: ArrayLike = SETPOINT,
    band: float = 0.02,
    swing_threshold: float = 0.01,
) -> dict[str, Any]:
    """docs/model.md §6 metrics of a trajectory: max swing, settling times (positions: last time
    outside ±band·|step|; swing: last time above the threshold), overshoot past the reference."""
    r = np.asarray(setpoint, dtype=float)
    y0 = outputs[0]
    settling: dict[str, Optional[float]] = {}
    overshoot: dict[str, float] = {}
    for i, name in enumerate("xyz"):
        step = r[i] - y0[i]
        width = band * (abs(step) if abs(step) >= 1e-9 else 1.0)
        settling[name] = settling_time(t, outputs[:, i], r[i], width)
        dev = outputs[:, i] - r[i]
        past = np.abs(dev) if abs(step) < 1e-9 else dev * math.copysign(1.0, step)
        overshoot[name] = float(max(0.0, past.max()))
    for i, name in ((6, "alpha"), (7, "beta")):
        settling[name] = settling_time(t, np.abs(outputs[:, i]), 0.0, swing_threshold)
    return {
        "max_swing": {"alpha": float(np.abs(outputs[:, 6]).max()), "beta": float(np.abs(outputs[:, 7]).max())},
        "settling_time": settling,
        "overshoot": overshoot,
    }


def server_mission(client: GrpcClient, duration: float = DURATION) -> MissionResult:
    """The same scenario flown server-side (``RunMission``, estimator ``full-state``)."""
    return client.run_mission({"controller": dict(CONTROLLER), "duration": duration}, trajectory=True)


def trajectory_difference(flight: Flight, server: MissionResult) -> dict[str, float]:
    """Largest differences between the server's (decimated) trajectory and the flight's at the
    same instants: positions (m), swing angles (rad), thrust (N)."""
    idx = np.rint(server.t / DT).astype(int)
    if idx.max() >= len(flight.t) or np.abs(flight.t[idx] - server.t).max() > 1e-9:
        raise ValueError("the server's trajectory times do not fall on the flight's 1-ms grid")
    ours = flight.outputs[idx]
    return {
        "position_m": float(np.abs(ours[:, 0:3] - server.outputs[:, 0:3]).max()),
        "swing_rad": float(np.abs(ours[:, 6:8] - server.outputs[:, 6:8]).max()),
        "thrust_n": float(np.abs(flight.inputs[idx, 0] - server.inputs[:, 0]).max()),
    }


def _server_metrics(result: MissionResult) -> dict[str, Any]:
    m = result.metrics
    return {
        "max_swing": asdict(m.max_swing),
        "settling_time": {k: v for k, v in asdict(m.settling_time).items()},
        "overshoot": asdict(m.overshoot),
    }


def _differences(ours: dict[str, Any], theirs: dict[str, Any]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for group, values in ours.items():
        out[group] = {}
        for k, v in values.items():
            w = theirs[group][k]
            out[group][k] = None if v is None or w is None else v - w
    return out


def _print_table(title: str, rows: dict[str, Any]) -> None:
    print(title)
    for group, values in rows.items():
        text = ", ".join(f"{k} = {'never' if v is None else f'{v:.6g}'}" for k, v in values.items())
        print(f"  {group:14s} {text}")


def flight_report(plant: str, flight: Flight, wall: float, server: Optional[MissionResult]) -> dict[str, Any]:
    """What a flight came to: its metrics under the key ``plant``, the controller's statuses and
    round trips, with ``server`` the server-side mission and the differences, and ``ok``: the
    swing within the paper's bounds (2 % tolerance) and x, y, z settled within 5 s."""
    ours = flight_metrics(flight.t, flight.outputs)
    lat = np.array(flight.step_latency_s) * 1e6
    report: dict[str, Any] = {
        plant: ours,
        "steps": len(flight.samples),
        "statuses": {s: sum(1 for x in flight.samples if x["status"] == s) for s in {x["status"] for x in flight.samples}},
        "step_latency_us": {"p50": float(np.median(lat)), "max": float(lat.max())},
        "wall_time_s": wall,
    }
    if server is not None:
        theirs = _server_metrics(server)
        report["server_mission"] = theirs
        report["difference"] = _differences(ours, theirs)
        report["trajectory_difference"] = trajectory_difference(flight, server)
    swing_ok = ours["max_swing"]["alpha"] <= ALPHA_BOUND * 1.02 and ours["max_swing"]["beta"] <= BETA_BOUND * 1.02
    settle = [ours["settling_time"][k] for k in "xyz"]
    settle_ok = all(v is not None and v <= 5.0 for v in settle)
    report["ok"] = bool(swing_ok and settle_ok)
    return report


def print_report(report: dict[str, Any], plant: str, title: str, server_title: str, diff_title: str) -> None:
    """:func:`flight_report`'s report as tables, under the given titles."""
    _print_table(title, report[plant])
    print(f"  {report['steps']} steps {report['statuses']}, step round trip p50 "
          f"{report['step_latency_us']['p50']:.0f} µs, flight took {report['wall_time_s']:.1f} s")
    if "server_mission" in report:
        _print_table(server_title, report["server_mission"])
        _print_table(diff_title, report["difference"])
        d = report["trajectory_difference"]
        print(f"  trajectories: max |Δposition| = {d['position_m']:.3g} m, "
              f"max |Δswing| = {d['swing_rad']:.3g} rad, max |Δu1| = {d['thrust_n']:.3g} N")
    print("swing within the paper's bounds (+2 %) and x, y, z settled within 5 s:", "yes" if report["ok"] else "NO")


def main(argv: Optional[list[str]] = None) -> int:
    """Command line; returns 0 when the flight kept the swing within the paper's bounds
    (2 % tolerance) and the positions settled within 5 s, else 1."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--grpc", default="127.0.0.1:50051", help="gRPC target host:port (default %(default)s)")
    parser.add_argument("--token", default=None, help="bearer token, when the server wants one")
    parser.add_argument("--json", action="store_true", help="print the results as JSON")
    parser.add_argument("--compare", action="store_true", help="also fly the scenario server-side and compare")
    args = parser.parse_args(argv)

    with GrpcClient(args.grpc, token=args.token) as client:
        try:
            started = time.perf_counter()
            flight = fly(client)
            wall = time.perf_counter() - started
            server = server_mission(client) if args.compare else None
        except PayloadMpcError as e:
            print(f"error: {e} (field: {e.field})", file=sys.stderr)
            return 2
    report = flight_report("python_plant", flight, wall, server)
    if args.json:
        print(json.dumps(report, indent=2))
    else:
        print_report(report, "python_plant", "Python plant (RK4, 1 ms) controlled over StepStream:",
                     "Server-side mission (RunMission, full-state):", "Difference (Python − server):")
    return 0 if report["ok"] else 1


if __name__ == "__main__":
    sys.exit(main())
