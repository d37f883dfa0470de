"""Typed results of the payload-mpc API (sessions, steps, missions), built from either transport's replies.

Vectors are numpy arrays in the order of docs/model.md §1, SI units: outputs ``[x y z ψ θ φ α β]``
(8), state ``[x ẋ y ẏ z ż ψ ψ̇ θ θ̇ φ φ̇ α α̇ β β̇]`` (16), inputs ``[u1 τψ τθ τφ]`` (4).
The same dataclasses come back from :class:`~payload_mpc_client.GrpcClient` and
:class:`~payload_mpc_client.RestClient`; non-finite numbers (a diverged run, which JSON writes
as ``null``) become ``nan``.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from typing import Any, Mapping, Optional, Sequence

import numpy as np

OUTPUT_NAMES: tuple[str, ...] = ("x", "y", "z", "psi", "theta", "phi", "alpha", "beta")
"""Names of the 8 outputs, in order."""
INPUT_NAMES: tuple[str, ...] = ("u1", "tau_psi", "tau_theta", "tau_phi")
"""Names of the 4 inputs, in order."""
STATE_NAMES: tuple[str, ...] = (
    "x", "xd", "y", "yd", "z", "zd", "psi", "psid", "theta", "thetad", "phi", "phid",
    "alpha", "alphad", "beta", "betad",
)
"""Names of the 16 states, in order."""


def _vec(values: Optional[Sequence[Any]], n: Optional[int] = None) -> np.ndarray:
    """A float vector; ``None`` entries (JSON's non-finite numbers) become nan."""
    arr = np.array([] if values is None else list(values), dtype=float)
    if n is not None and arr.size == 0:
        return np.full(n, np.nan)
    return arr


def _rows(values: Optional[Sequence[Any]], width: int) -> np.ndarray:
    """An (N, width) float array from rows (or a flat list of N·width numbers)."""
    if not values:
        return np.zeros((0, width))
    return np.array(values, dtype=float).reshape(-1, width)


def _opt_float(v: Any) -> Optional[float]:
    return None if v is None else float(v)


@dataclass(frozen=True)
class SessionInfo:
    """A controller session as the server describes it."""

    id: str
    """Session id (32 hex digits, after ``NAME.`` when the server has an instance name)."""
    next_k: int
    """The index the next step must carry."""
    idle_s: float
    """Seconds since the session was last used."""
    kind: str
    """Control law: ``mpc``, ``mpc-unconstrained``, ``lqr`` or ``nonlinear``."""
    estimator: str
    """Estimator: ``kalman``, ``full-state`` or ``independent-model``."""
    ts: float
    """Sampling time (s)."""
    ny: int
    """Prediction horizon (steps)."""
    nu: int
    """Control horizon (steps)."""
    reference: np.ndarray
    """Setpoint of steps without a reference (8 outputs)."""
    deadline_us: Optional[float]
    """Step time budget (µs), ``None`` when there is none."""
    last_status: Optional[str]
    """Status of the last step, ``None`` before the first."""
    controller: dict[str, Any]
    """The effective controller settings as the mission JSON's ``controller`` object."""
    secret: Optional[str] = field(default=None, repr=False)
    """The session's secret (64 hex digits): set only in what ``create_session`` returns (the
    server gives it once and keeps only its hash), ``None`` everywhere else. Every later call
    on the session needs it; it is left out of ``repr``."""

    @classmethod
    def from_json(cls, d: Mapping[str, Any]) -> "SessionInfo":
        """From the REST document."""
        return cls(
            id=str(d["id"]),
            next_k=int(d["next_k"]),
            idle_s=float(d["idle_s"]),
            kind=str(d["kind"]),
            estimator=str(d["estimator"]),
            ts=float(d["ts"]),
            ny=int(d["ny"]),
            nu=int(d["nu"]),
            reference=_vec(d.get("reference")),
            deadline_us=_opt_float(d.get("deadline_us")),
            last_status=d.get("last_status") or None,
            controller=dict(d.get("controller") or {}),
            secret=d.get("secret") or None,
        )

    @classmethod
    def from_proto(cls, m: Any) -> "SessionInfo":
        """From a ``payload_mpc.v1.SessionInfo`` message."""
        return cls(
            id=m.id,
            next_k=int(m.next_k),
            idle_s=float(m.idle_s),
            kind=m.kind,
            estimator=m.estimator,
            ts=float(m.ts),
            ny=int(m.ny),
            nu=int(m.nu),
            reference=_vec(m.reference),
            deadline_us=float(m.deadline_us) if m.HasField("deadline_us") else None,
            last_status=m.last_status or None,
            controller=json.loads(m.controller_json) if m.controller_json else {},
            secret=m.secret or None,
        )


@dataclass(frozen=True)
class StepResult:
    """The controller's answer to one step."""

    k: int
    """The step index answered."""
    u: np.ndarray
    """Absolute input ``[u1 τψ τθ τφ]`` (N, N·m), shape (4,)."""
    body_torques: np.ndarray
    """Body-frame torques ``[τp τq τr]`` (N·m), shape (3,)."""
    status: str
    """``optimal``, ``softened``, ``saturated``, ``infeasible``, ``solver_failure`` or ``deadline``."""
    d_hat: np.ndarray
    """Output-disturbance estimate (8,) (independent-model estimator; zero otherwise)."""
    path: str
    """What computed the input: ``closed-form``, ``active-set``, ``clarabel``, ``lqr``, ``nonlinear``, ``fallback``."""
    iterations: int
    """QP iterations (0 for closed forms)."""
    solve_time_us: float
    """Wall time of the controller's computation (µs)."""
    active_constraints: list[str]
    """Constraints active at the optimum, ``kind.channel.side@step``."""
    slacks: dict[str, float]
    """Softened channels with their slack size."""
    du: np.ndarray
    """The applied move Δu (4,)."""
    model_in_use: int
    """Which model's MPC design computed the step: 0 for the controller's own cable, ``k`` for
    the k-th further cable of its Kalman bank (``controller.kalman.cable_bank``'s factors in
    order, a factor of 1 left out)."""
    model_weights: np.ndarray
    """With the Kalman filter's cable bank, each model's weight in this step's estimate (own
    cable first; they sum to 1); empty otherwise."""
    torque_gain: np.ndarray
    """The torque adaptation's ratio per axis ``[ψ θ φ]`` that divided this step's torques:
    how many times more strongly the vehicle seems to answer a torque than the controller's
    model (an inertia that is not the model's); ones without the adaptation, shape (3,)."""
    learnt_noise: np.ndarray
    """The position sensor noise σ ``[x y z]`` (m) the controller has learnt from its filter's
    residuals after this step (``controller.kalman.estimate_noise``); zeros without the
    estimate, before it has evidence of hover, in calm air, and from a server that does not
    report it, shape (3,)."""

    @classmethod
    def from_json(cls, d: Mapping[str, Any]) -> "StepResult":
        """From the REST document."""
        return cls(
            k=int(d["k"]),
            u=_vec(d["u"]),
            body_torques=_vec(d["body_torques"]),
            status=str(d["status"]),
            d_hat=_vec(d["d_hat"]),
            path=str(d["path"]),
            iterations=int(d["iterations"]),
            solve_time_us=float(d["solve_time_us"]),
            active_constraints=list(d.get("active_constraints") or []),
            slacks={str(k): float(v) for k, v in (d.get("slacks") or {}).items()},
            du=_vec(d["du"]),
            model_in_use=int(d.get("model_in_use", 0)),
            model_weights=_vec(d.get("model_weights") or []),
            torque_gain=_vec(d.get("torque_gain") or [1.0, 1.0, 1.0]),
            learnt_noise=_vec(d.get("learnt_noise") or [0.0, 0.0, 0.0]),
        )

    @classmethod
    def from_proto(cls, m: Any) -> "StepResult":
        """From a ``payload_mpc.v1.StepReply`` message (without an in-band error)."""
        return cls(
            k=int(m.k),
            u=_vec(m.u),
            body_torques=_vec(m.body_torques),
            status=m.status,
            d_hat=_vec(m.d_hat),
            path=m.path,
            iterations=int(m.iterations),
            solve_time_us=float(m.solve_time_us),
            active_constraints=list(m.active_constraints),
            slacks={str(k): float(v) for k, v in sorted(m.slacks.items())},
            du=_vec(m.du),
            model_in_use=int(m.model_in_use),
            model_weights=_vec(m.model_weights),
            torque_gain=_vec(list(m.torque_gain) or [1.0, 1.0, 1.0]),
            learnt_noise=_vec(list(m.learnt_noise) or [0.0, 0.0, 0.0]),
        )


@dataclass(frozen=True)
class Swing:
    """Largest swing magnitudes (rad)."""

    alpha: float
    beta: float


@dataclass(frozen=True)
class Settling:
    """Settling times (s); ``None`` where the signal never settled (or the mission ended early)."""

    x: Optional[float]
    y: Optional[float]
    z: Optional[float]
    alpha: Optional[float]
    beta: Optional[float]


@dataclass(frozen=True)
class Xyz:
    """One number per position axis (m)."""

    x: float
    y: float
    z: float


@dataclass(frozen=True)
class Violation:
    """How far the outputs left the bounds: largest excess, and its time integral."""

    max: float
    integral: float


@dataclass(frozen=True)
class Peaks:
    """Extremes of the applied inputs."""

    thrust_max: float
    thrust_min: float
    torque_max: np.ndarray
    """Largest |τ| per channel ``[τψ τθ τφ]`` (N·m), shape (3,)."""


@dataclass(frozen=True)
class SolveTime:
    """Step computation time per sample (µs); ``mean`` is ``None`` in a gRPC summary."""

    p50: float
    p99: float
    max: float
    mean: Optional[float]


@dataclass(frozen=True)
class SolverStats:
    """What the controller reported about its solves. Fields the transport did not send
    (a gRPC summary has only status counts and solve times) are ``None``."""

    status_counts: dict[str, int]
    solve_time_us: SolveTime
    samples: Optional[int] = None
    failures: Optional[int] = None
    iterations_mean: Optional[float] = None
    iterations_max: Optional[int] = None


@dataclass(frozen=True)
class Metrics:
    """Mission metrics (docs/model.md §6), named as in the result JSON's ``metrics``."""

    cost: float
    max_swing: Swing
    settling_time: Settling
    overshoot: Xyz
    constraint_violation: Violation
    peaks: Optional[Peaks]
    """``None`` in a gRPC summary (the proto's Metrics has no peaks)."""
    solver: SolverStats

    @classmethod
    def from_json(cls, d: Mapping[str, Any]) -> "Metrics":
        """From the result JSON's ``metrics`` object."""
        st, sv, pk = d["settling_time"], d["solver"], d.get("peaks")
        stime = sv.get("solve_time_us") or {}
        return cls(
            cost=float(_nan(d["cost"])),
            max_swing=Swing(float(_nan(d["max_swing"]["alpha"])), float(_nan(d["max_swing"]["beta"]))),
            settling_time=Settling(*(_opt_float(st.get(k)) for k in ("x", "y", "z", "alpha", "beta"))),
            overshoot=Xyz(*(float(_nan(d["overshoot"][k])) for k in ("x", "y", "z"))),
            constraint_violation=Violation(
                float(_nan(d["constraint_violation"]["max"])), float(_nan(d["constraint_violation"]["integral"]))
            ),
            peaks=None
            if pk is None
            else Peaks(float(_nan(pk["thrust_max"])), float(_nan(pk["thrust_min"])), _vec(pk["torque_max"])),
            solver=SolverStats(
                status_counts={str(k): int(v) for k, v in (sv.get("status_counts") or {}).items()},
                solve_time_us=SolveTime(
                    float(_nan(stime.get("p50"))),
                    float(_nan(stime.get("p99"))),
                    float(_nan(stime.get("max"))),
                    _opt_float(stime.get("mean")),
                ),
                samples=sv.get("samples"),
                failures=sv.get("failures"),
                iterations_mean=_opt_float((sv.get("iterations") or {}).get("mean")),
                iterations_max=(sv.get("iterations") or {}).get("max"),
            ),
        )

    @classmethod
    def from_proto(cls, m: Any) -> "Metrics":
        """From a ``payload_mpc.v1.Metrics`` message (negative settling times mean "never")."""

        def settled(v: float) -> Optional[float]:
            return None if v < 0 else float(v)

        return cls(
            cost=float(m.cost),
            max_swing=Swing(float(m.max_alpha), float(m.max_beta)),
            settling_time=Settling(
                settled(m.settling_x), settled(m.settling_y), settled(m.settling_z),
                settled(m.settling_alpha), settled(m.settling_beta),
            ),
            overshoot=Xyz(float(m.overshoot_x), float(m.overshoot_y), float(m.overshoot_z)),
            constraint_violation=Violation(float(m.violation_max), float(m.violation_integral)),
            peaks=None,
            solver=SolverStats(
                status_counts={str(k): int(v) for k, v in sorted(m.status_counts.items())},
                solve_time_us=SolveTime(
                    float(m.solve_time_p50_us), float(m.solve_time_p99_us), float(m.solve_time_max_us), None
                ),
            ),
        )


def _nan(v: Any) -> float:
    return float("nan") if v is None else v


@dataclass(frozen=True)
class CableReport:
    """Where the cable went slack: for the rigid rod and rigid links, where the tension the model
    implies at the vehicle fell to zero or below; for elastic links, where a link did not pull."""

    min_tension: float
    """Smallest tension over the mission (N); the hanging payload alone gives m g."""
    slack_time: float
    """Total time slack (s)."""
    slack_intervals: np.ndarray
    """The slack intervals ``[start, end]`` (s), shape (n, 2), at most 100."""

    @classmethod
    def from_json(cls, d: Mapping[str, Any]) -> "CableReport":
        """From the result document's ``cable`` object."""
        return cls(
            min_tension=float(d["min_tension"]),
            slack_time=float(d["slack_time"]),
            slack_intervals=_rows(d.get("slack_intervals"), 2),
        )


@dataclass(frozen=True)
class Termination:
    """How a mission ended: ``completed``, ``plant-error``, ``policy-error`` or ``diverged`` (with a message)."""

    kind: str
    message: Optional[str] = None

    @property
    def completed(self) -> bool:
        """Whether the mission ran its full duration."""
        return self.kind == "completed"


@dataclass(frozen=True)
class MissionResult:
    """One flown mission: metrics, and (when asked for) the decimated plant trajectory.

    Without a trajectory (``trajectory=False``, sweeps without trajectories) the arrays have
    zero rows. ``bounds_lower``/``bounds_upper`` are the output bounds the metrics judged
    against, ``-inf``/``+inf`` where a side is unbounded, ``nan`` when the reply did not carry
    them (summaries).
    """

    controller: Optional[str]
    """Control law (``None`` in a gRPC summary, which does not name it)."""
    estimator: Optional[str]
    """Estimator (``None`` in a gRPC summary)."""
    termination: Termination
    end_time: float
    """Time of the last valid plant state (s)."""
    metrics: Metrics
    t: np.ndarray
    """Trajectory times (N,), s."""
    outputs: np.ndarray
    """True outputs (N, 8)."""
    inputs: np.ndarray
    """Inputs held from each time on (N, 4)."""
    states: np.ndarray
    """True states (N, 16)."""
    references: np.ndarray
    """References (N, 8)."""
    bounds_lower: np.ndarray
    """Lower output bounds (8,)."""
    bounds_upper: np.ndarray
    """Upper output bounds (8,)."""
    final_state: np.ndarray
    """Last valid plant state (16,); nan when not sent."""
    cable: Optional[CableReport] = None
    """Cable tension and slack (``None`` in a gRPC summary, which does not carry it)."""
    raw: dict[str, Any] = field(repr=False, default_factory=dict)
    """The document as received (the result JSON, or the summary)."""

    @classmethod
    def from_json(cls, d: Mapping[str, Any], trajectory: bool = True) -> "MissionResult":
        """From a result document (``POST /v1/missions``, gRPC ``result_json``) or a REST sweep
        summary; ``trajectory=False`` leaves the arrays empty."""
        tr = d.get("trajectory") if trajectory else None
        tr = tr or {}
        bounds = d.get("bounds")
        if bounds is None:
            lower = upper = np.full(8, np.nan)
        else:
            lower = np.array([-np.inf if v is None else v for v in bounds["lower"]], dtype=float)
            upper = np.array([np.inf if v is None else v for v in bounds["upper"]], dtype=float)
        term = d["termination"]
        return cls(
            controller=d.get("controller"),
            estimator=d.get("estimator"),
            termination=Termination(str(term["kind"]), term.get("message")),
            end_time=float(d["end_time"]),
            metrics=Metrics.from_json(d["metrics"]),
            t=_vec(tr.get("t")),
            outputs=_rows(tr.get("outputs"), 8),
            inputs=_rows(tr.get("inputs"), 4),
            states=_rows(tr.get("states"), 16),
            references=_rows(tr.get("references"), 8),
            bounds_lower=lower,
            bounds_upper=upper,
            final_state=_vec(d.get("final_state"), 16),
            cable=CableReport.from_json(d["cable"]) if d.get("cable") is not None else None,
            raw=dict(d),
        )

    @classmethod
    def from_proto(cls, m: Any, trajectory: bool = True) -> "MissionResult":
        """From a ``payload_mpc.v1.MissionResult``: its ``result_json`` when present, else the
        summary fields."""
        if m.result_json:
            return cls.from_json(json.loads(m.result_json), trajectory=trajectory)
        from google.protobuf import json_format

        return cls(
            controller=None,
            estimator=None,
            termination=Termination(m.termination, m.termination_message or None),
            end_time=float(m.end_time),
            metrics=Metrics.from_proto(m.metrics),
            t=np.zeros(0),
            outputs=np.zeros((0, 8)),
            inputs=np.zeros((0, 4)),
            states=np.zeros((0, 16)),
            references=np.zeros((0, 8)),
            bounds_lower=np.full(8, np.nan),
            bounds_upper=np.full(8, np.nan),
            final_state=np.full(16, np.nan),
            raw=json_format.MessageToDict(m, preserving_proto_field_name=True),
        )

    def __repr__(self) -> str:
        m = self.metrics
        return (
            f"MissionResult(controller={self.controller!r}, estimator={self.estimator!r}, "
            f"termination={self.termination.kind!r}, end_time={self.end_time}, "
            f"max_swing=({m.max_swing.alpha:.4g}, {m.max_swing.beta:.4g}), settling={m.settling_time}, "
            f"points={len(self.t)})"
        )

    def output(self, name: str) -> np.ndarray:
        """One output's trajectory by name (``"x"``, ``"alpha"``, …), shape (N,)."""
        return self.outputs[:, OUTPUT_NAMES.index(name)]
