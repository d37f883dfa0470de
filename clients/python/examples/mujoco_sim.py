#!/usr/bin/env python3
"""Flies the paper scenario in MuJoCo, with the server as the controller over gRPC ``StepStream``.

MuJoCo is a physics engine of its own: here it knows nothing of the project's equations. The
vehicle is a free body (mass M, diagonal inertia), the payload a second body hanging from the
vehicle's centre of mass by a frictionless ball joint on a rigid, massless link of length l
(docs/model.md §1's cable), with a point-like mass m and the model's small inertia Ip. MuJoCo
integrates it in its own generalized coordinates (quaternions for both joints) with its RK4 at
1 ms. Every Ts = 0.1 s the script reads the outputs ``[x y z ψ θ φ α β]`` off the simulated
bodies (ZYX Euler angles from the vehicle's orientation; α, β from the direction of the cable
in the world) and sends them over one ``StepStream``. It applies the reply through four
actuators on a site at the vehicle's centre: the thrust along the vehicle's z axis, and the body
torque ``W(η)⁻ᵀ [τψ τθ τφ]`` about its x, y, z axes, recomputed at every physics step from the
current attitude with the reply held.

With the default controller (Kalman filter on outputs only) it needs nothing but the outputs;
``--full-state`` sends the full state too, to a ``full-state`` session. ``--compare`` also flies
the same scenario on the server's own plant (``RunMission``) and prints how far the two
trajectories are apart. Over the 10-s mission they agree to about 15 µm in position and
2·10⁻⁵ rad in swing (measured; the Python tests hold them to 1 mm and 1 mrad). Both are the
same rigid-body system; what is left is how each integrates it. MuJoCo holds the body torque
fixed in the body frame over each 1-ms step, where the project's plant re-evaluates
``W(η)⁻ᵀ τ`` in every RK4 stage. It integrates quaternions rather than Euler angles. And it lets
the payload spin about the cable, a degree of freedom the model leaves out; with the payload's
inertia Ip = 10⁻⁶ kg·m², that spin is negligible. Applying the thrust as a world-frame force
(``xfrc_applied``) instead of a body-frame actuator would hold its direction fixed over each
step while the vehicle turns; that alone puts the trajectories 50 to 100 times further apart.

    python examples/mujoco_sim.py --grpc 127.0.0.1:50051 [--token T] [--json] [--compare] [--plot FILE.png]

Needs ``pip install mujoco`` (and matplotlib for ``--plot``).
"""

from __future__ import annotations

import argparse
import json
import math
import pathlib
import sys
import time
from typing import Optional

import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
import external_sim as ext  # noqa: E402  (the metrics, parameters and reporting of the Python-plant example)

from payload_mpc_client import GrpcClient, PayloadMpcError  # noqa: E402


def mjcf(p: ext.Params = ext.Params()) -> str:
    """The vehicle and the payload as an MJCF document: no contacts, gravity −g along z."""
    return f"""
<mujoco model="quadrotor-with-slung-payload">
  <option timestep="{ext.DT}" integrator="RK4" gravity="0 0 {-p.g}"/>
  <worldbody>
    <body name="vehicle">
      <freejoint name="vehicle"/>
      <inertial pos="0 0 0" mass="{p.M}" diaginertia="{p.Ix} {p.Iy} {p.Iz}"/>
      <geom type="box" size="{p.d} {p.d} 0.01" contype="0" conaffinity="0" mass="0" rgba="0.2 0.3 0.8 1"/>
      <site name="rotors" pos="0 0 0"/>
      <body name="payload">
        <joint name="cable" type="ball" pos="0 0 0"/>
        <geom type="capsule" fromto="0 0 0 0 0 {-p.l}" size="0.002" contype="0" conaffinity="0" mass="0"/>
        <inertial pos="0 0 {-p.l}" mass="{p.m}" diaginertia="{p.Ip} {p.Ip} {p.Ip}"/>
        <site name="payload" pos="0 0 {-p.l}" size="0.01"/>
      </body>
    </body>
  </worldbody>
  <actuator>
    <!-- Thrust along the vehicle's z axis and body torques about its x, y, z axes, in the
         site's (the body's) frame, so they turn with the vehicle within each RK4 stage. -->
    <general name="thrust" site="rotors" gear="0 0 1 0 0 0"/>
    <general name="torque_x" site="rotors" gear="0 0 0 1 0 0"/>
    <general name="torque_y" site="rotors" gear="0 0 0 0 1 0"/>
    <general name="torque_z" site="rotors" gear="0 0 0 0 0 1"/>
  </actuator>
</mujoco>
"""


def euler_zyx(R: np.ndarray) -> tuple[float, float, float]:
    """(ψ, θ, φ) of a rotation matrix R = Rz(ψ) Ry(θ) Rx(φ) (docs/model.md §1)."""
    theta = -math.asin(max(-1.0, min(1.0, R[2, 0])))
    return math.atan2(R[1, 0], R[0, 0]), theta, math.atan2(R[2, 1], R[2, 2])


def w_matrix(theta: float, phi: float) -> np.ndarray:
    """W(η): body rates ω = W [ψ̇ θ̇ φ̇]."""
    st, ct, sf, cf = math.sin(theta), math.cos(theta), math.sin(phi), math.cos(phi)
    return np.array([[-st, 0.0, 1.0], [ct * sf, cf, 0.0], [ct * cf, -sf, 0.0]])


class MujocoPlant:
    """The MuJoCo model, read out as the project's state and driven by its input."""

    def __init__(self, p: ext.Params = ext.Params()) -> None:
        import mujoco

        self.mj = mujoco
        self.p = p
        self.model = mujoco.MjModel.from_xml_string(mjcf(p))
        self.data = mujoco.MjData(self.model)
        self.vehicle = self.model.body("vehicle").id
        self.site = self.model.site("payload").id
        mujoco.mj_forward(self.model, self.data)

    def state(self) -> np.ndarray:
        """χ = [x ẋ y ẏ z ż ψ ψ̇ θ θ̇ φ φ̇ α α̇ β β̇] of the simulated bodies."""
        d, l = self.data, self.p.l
        xi, v = d.qpos[0:3], d.qvel[0:3]  # the free joint: world position and velocity
        R = d.xmat[self.vehicle].reshape(3, 3)
        psi, theta, phi = euler_zyx(R)
        # The free joint's angular velocity is in the body frame: η̇ = W⁻¹ ω.
        eta_d = np.linalg.solve(w_matrix(theta, phi), d.qvel[3:6])
        vel = np.zeros(6)
        self.mj.mj_objectVelocity(self.model, d, self.mj.mjtObj.mjOBJ_SITE, self.site, vel, 0)
        r = (d.site_xpos[self.site] - xi) / l  # [sin α cos β, sin β, −cos α cos β]
        r_d = (vel[3:6] - v) / l
        beta = math.asin(max(-1.0, min(1.0, r[1])))
        alpha = math.atan2(r[0], -r[2])
        sa, ca, sb, cb = math.sin(alpha), math.cos(alpha), math.sin(beta), math.cos(beta)
        beta_d = r_d[1] / cb
        alpha_d = (r_d[0] + sa * sb * beta_d) / (ca * cb)
        return np.array(
            [xi[0], v[0], xi[1], v[1], xi[2], v[2], psi, eta_d[0], theta, eta_d[1], phi, eta_d[2],
             alpha, alpha_d, beta, beta_d]
        )

    def step(self, u: np.ndarray) -> None:
        """One 1-ms physics step with input ``[u1 τψ τθ τφ]``: the thrust along the vehicle's z
        axis, the body torque W(η)⁻ᵀ τ at the current attitude, both at its centre of mass."""
        d = self.data
        _, theta, phi = euler_zyx(d.xmat[self.vehicle].reshape(3, 3))
        d.ctrl[0] = u[0]
        d.ctrl[1:4] = np.linalg.solve(w_matrix(theta, phi).T, u[1:4])
        self.mj.mj_step(self.model, d)


def fly(
    client: GrpcClient,
    duration: float = ext.DURATION,
    full_state: bool = False,
    params: ext.Params = ext.Params(),
) -> ext.Flight:
    """Flies from hover at the origin to the paper's setpoint in MuJoCo: every Ts the outputs
    (and with ``full_state`` the state) go over one ``StepStream``; the reply is held for Ts/dt
    physics steps."""
    plant = MujocoPlant(params)
    per_sample = round(ext.TS / ext.DT)
    steps = round(duration / ext.DT)
    controller = {"estimator": "full-state"} if full_state else {}
    x = plant.state()
    t_hist, x_hist, u_hist = [0.0], [x], []
    flight = ext.Flight(t=np.zeros(0), states=np.zeros((0, 16)), inputs=np.zeros((0, 4)))
    u = np.array([params.hover_thrust, 0.0, 0.0, 0.0])
    with client.session(controller=controller, reference=ext.SETPOINT) as s:
        s.stream()
        n = 0
        while n < steps:
            started = time.perf_counter()
            reply = s.step(x[ext.OUTPUT_INDEX], state=x if full_state else None)
            flight.step_latency_s.append(time.perf_counter() - started)
            u = reply.u
            flight.samples.append({"k": reply.k, "t": n * ext.DT, "u": u.tolist(), "status": reply.status, "path": reply.path})
            for _ in range(min(per_sample, steps - n)):
                u_hist.append(u)
                plant.step(u)
                x = plant.state()
                if not np.all(np.isfinite(x)):
                    raise RuntimeError(f"the MuJoCo state became non-finite at t = {(n + 1) * ext.DT} s")
                n += 1
                t_hist.append(n * ext.DT)
                x_hist.append(x)
    u_hist.append(u)
    flight.t, flight.states, flight.inputs = np.array(t_hist), np.array(x_hist), np.array(u_hist)
    return flight


def plot(flight: ext.Flight, path: str) -> None:
    """Positions with the setpoint, and the swing angles with the paper's bounds."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (top, bottom) = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
    for i, name in enumerate("xyz"):
        top.plot(flight.t, flight.outputs[:, i], label=name)
        top.axhline(ext.SETPOINT[i], color="grey", linestyle="--", linewidth=0.8)
    top.set_ylabel("position (m)")
    top.legend(loc="lower right")
    for i, (name, bound) in enumerate((("α", ext.ALPHA_BOUND), ("β", ext.BETA_BOUND))):
        line = bottom.plot(flight.t, flight.outputs[:, 6 + i], label=name)[0]
        for side in (-bound, bound):
            bottom.axhline(side, color=line.get_color(), linestyle=":", linewidth=0.8)
    bottom.set_ylabel("swing (rad)")
    bottom.set_xlabel("t (s)")
    bottom.legend(loc="lower right")
    fig.suptitle("Paper mission in MuJoCo, controlled by payload-mpc over StepStream")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: Optional[list[str]] = None) -> int:
    """Command line; returns 0 when the flight kept the swing within the paper's bounds (2 %
    tolerance) and x, y, z settled within 5 s, else 1."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--grpc", default="127.0.0.1:50051", help="gRPC target host:port (default %(default)s)")
    parser.add_argument("--token", default=None, help="bearer token, when the server wants one")
    parser.add_argument("--full-state", action="store_true", help="send the full state to a full-state session")
    parser.add_argument("--duration", type=float, default=ext.DURATION, help="seconds to fly (default %(default)s)")
    parser.add_argument("--json", action="store_true", help="print the results as JSON")
    parser.add_argument("--compare", action="store_true", help="also fly the scenario on the server's plant and compare")
    parser.add_argument("--plot", metavar="FILE", help="write positions and swing angles to FILE (matplotlib)")
    args = parser.parse_args(argv)

    with GrpcClient(args.grpc, token=args.token) as client:
        try:
            started = time.perf_counter()
            flight = fly(client, duration=args.duration, full_state=args.full_state)
            wall = time.perf_counter() - started
            server = None
            if args.compare:
                controller = {"estimator": "full-state"} if args.full_state else {}
                server = client.run_mission({"controller": controller, "duration": args.duration}, trajectory=True)
        except PayloadMpcError as e:
            print(f"error: {e} (field: {e.field})", file=sys.stderr)
            return 2
    report = ext.flight_report("mujoco", flight, wall, server)
    report["estimator"] = "full-state" if args.full_state else "kalman"
    if args.plot:
        plot(flight, args.plot)
    if args.json:
        print(json.dumps(report, indent=2))
    else:
        ext.print_report(report, "mujoco", f"MuJoCo (RK4, 1 ms) controlled over StepStream ({report['estimator']}):",
                         "Server-side mission (RunMission, the project's plant):", "Difference (MuJoCo − server):")
    return 0 if report["ok"] else 1


if __name__ == "__main__":
    sys.exit(main())
