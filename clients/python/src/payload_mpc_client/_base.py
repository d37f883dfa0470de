"""What both clients share: the method set (so GrpcClient and RestClient are interchangeable), sessions, the context manager and argument conversion."""

from __future__ import annotations

import abc
import math
from types import TracebackType
from typing import Any, Callable, Optional, Sequence, TypeVar, Union

import numpy as np
from numpy.typing import ArrayLike

from .errors import MissionFailed
from .results import MissionResult, SessionInfo, StepResult
from .session import Session

_Client = TypeVar("_Client", bound="BaseClient")

ProgressCallback = Callable[[int, int], None]
"""``progress(done, total)``, called whenever a sweep's count of finished missions moves."""

SweepOutcome = Union[MissionResult, MissionFailed]
"""One mission of a sweep: its result, or why it could not fly."""


def floats(values: Any) -> list[float]:
    """A flat list of Python floats from any array-like (numpy arrays, lists, tuples)."""
    return [float(v) for v in np.asarray(values, dtype=float).ravel()]


def preview_rows(preview: Any) -> list[list[float]]:
    """Preview rows of 8 outputs: an (R, 8) array-like, or one flat multiple of 8."""
    arr = np.asarray(preview, dtype=float)
    if arr.ndim == 1:
        arr = arr.reshape(-1, 8) if arr.size % 8 == 0 and arr.size else arr.reshape(1, -1)
    return [[float(v) for v in row] for row in arr]


def step_bounds(bounds: Optional[dict[str, Any]]) -> Optional[dict[str, list[dict[str, list[Optional[float]]]]]]:
    """A step's bound override, normalised: ``{"outputs": [...], "states": [...], "inputs": [...]}``,
    each a list over the horizon (outputs and states from k+1, inputs from k) of
    ``{"lower": [...], "upper": [...]}`` with one number or ``None`` (the session's bound) per
    channel; a missing kind or side keeps the session's bounds."""
    if bounds is None:
        return None
    unknown = set(bounds) - {"outputs", "states", "inputs"}
    if unknown:
        raise ValueError(f"bounds: unknown kind(s) {sorted(unknown)}; expected outputs, states, inputs")
    out: dict[str, list[dict[str, list[Optional[float]]]]] = {}
    for kind, rows in bounds.items():
        out[kind] = [
            {side: [None if v is None else float(v) for v in row[side]] for side in ("lower", "upper") if row.get(side) is not None}
            for row in rows
        ]
    return out


def bounds_to_null(controller: Optional[dict[str, Any]]) -> Optional[dict[str, Any]]:
    """A copy of a controller document whose ``constraints.*.lower/upper`` ±inf entries are
    ``null`` (JSON has no infinity; ``null`` is the documents' "unbounded")."""
    if not controller or not isinstance(controller.get("constraints"), dict):
        return controller
    out = dict(controller)
    constraints = {}
    for kind, b in controller["constraints"].items():
        if isinstance(b, dict):
            b = dict(b)
            for side in ("lower", "upper"):
                if isinstance(b.get(side), (list, tuple, np.ndarray)):
                    b[side] = [
                        None if v is None or (isinstance(v, float) and math.isinf(v)) else float(v) for v in b[side]
                    ]
        constraints[kind] = b
    out["constraints"] = constraints
    return out


class BaseClient(abc.ABC):
    """The payload-mpc API; :class:`GrpcClient` and :class:`RestClient` implement it with the
    same names, arguments and return types."""

    @abc.abstractmethod
    def create_session(
        self,
        controller: Optional[dict[str, Any]] = None,
        reference: Optional[ArrayLike] = None,
        deadline_us: Optional[float] = None,
    ) -> SessionInfo:
        """Creates a controller session. ``controller`` is the mission JSON's ``controller``
        object (``None``/``{}``: the tuned preset); ``reference`` the 8-output setpoint of steps
        without one (default (1, 2, 3)); ``deadline_us`` a step time budget. The returned
        info's ``secret`` is the session's secret, given only here: every later call on the
        session takes it as ``secret=``."""

    @abc.abstractmethod
    def get_session(self, session_id: str, *, secret: str) -> SessionInfo:
        """Describes one session (``secret``: the session's, as ``create_session`` gave it)."""

    @abc.abstractmethod
    def list_sessions(self) -> list[SessionInfo]:
        """Every live session, without secrets: an operator's call, answered only by a server
        started with a token (:class:`PermissionDenied` otherwise)."""

    @abc.abstractmethod
    def reset_session(self, session_id: str, *, secret: str) -> SessionInfo:
        """Back to step 0: fresh estimator, hover as the previous input."""

    @abc.abstractmethod
    def delete_session(self, session_id: str, *, secret: str) -> None:
        """Deletes a session."""

    @abc.abstractmethod
    def step(
        self,
        session_id: str,
        k: int,
        outputs: ArrayLike,
        state: Optional[ArrayLike] = None,
        setpoint: Optional[ArrayLike] = None,
        preview: Optional[ArrayLike] = None,
        *,
        secret: str,
        bounds: Optional[dict[str, Any]] = None,
    ) -> StepResult:
        """One controller step: index ``k`` (the session's next, or one of the last 64 to retry),
        the 8 measured ``outputs``, optionally the 16-value ``state`` (the full-state estimator
        needs it) and a reference (``setpoint``: 8 outputs, or ``preview``: rows of 8 for k+1, k+2, …);
        ``secret`` is the session's. ``bounds`` moves the session's bounds over this step's
        horizon: ``{"outputs": [{"lower": [8 × number or None], "upper": [...]}, ...]}`` (from
        k+1; ``states`` likewise, ``inputs`` from k), ``None`` keeping the session's bound on
        that channel. A missing or wrong secret raises :class:`PermissionDenied`."""

    @abc.abstractmethod
    def run_mission(self, mission: Optional[dict[str, Any]] = None, trajectory: bool = True) -> MissionResult:
        """Flies one mission on the server's nonlinear plant (``None``/``{}``: the paper
        scenario). ``trajectory=False`` asks for the metrics only."""

    @abc.abstractmethod
    def run_sweep(
        self,
        missions: Sequence[dict[str, Any]],
        progress: Optional[ProgressCallback] = None,
        trajectories: bool = False,
    ) -> list[SweepOutcome]:
        """Flies many missions; returns one outcome per mission, in input order: a
        :class:`MissionResult`, or a :class:`MissionFailed` for a mission that could not fly.
        ``progress(done, total)`` is called as missions finish."""

    @abc.abstractmethod
    def run_sweep_file(
        self,
        sweep: dict[str, Any],
        progress: Optional[ProgressCallback] = None,
        trajectories: bool = False,
    ) -> list[SweepOutcome]:
        """Flies a sweep file, the document of ``payload-mpc sweep`` and ``POST /v1/sweeps``:
        ``{"missions": [...]}`` or ``{"base": {...}, "grid": {"plant.payload_mass": [...]}}``,
        optionally with ``"repeat": R`` (each point flown R times, run r with seed + r). The
        server expands it, so both transports give the same missions in the same order
        (points in grid order, runs fastest); returns one outcome per mission, as
        :meth:`run_sweep` does. A bad field raises :class:`InvalidArgument` naming it
        (``grid.plant.payload_mass[1]``) before anything flies."""

    @abc.abstractmethod
    def health(self) -> bool:
        """Whether the server answers that it is serving (gRPC health / REST ``/readyz``)."""

    @abc.abstractmethod
    def close(self) -> None:
        """Releases the connection."""

    def session(
        self,
        controller: Optional[dict[str, Any]] = None,
        reference: Optional[ArrayLike] = None,
        deadline_us: Optional[float] = None,
    ) -> Session:
        """A :class:`Session` to use as ``with client.session(...) as s:``; it is created on
        entering and deleted on leaving, and holds the session's secret meanwhile."""
        return Session(self, controller=controller, reference=reference, deadline_us=deadline_us)

    def attach(self, session_id: str, secret: str) -> Session:
        """An existing session as a :class:`Session` (say after a restart, from the ``id`` and
        ``secret`` kept when it was created), at the server's next index. It is open already;
        leaving a ``with`` block (or :meth:`Session.close`) deletes it, as for any session.
        A wrong secret raises :class:`PermissionDenied`."""
        return Session.attached(self, session_id, secret)

    def __enter__(self: _Client) -> _Client:
        return self

    def __exit__(
        self,
        exc_type: Optional[type[BaseException]],
        exc: Optional[BaseException],
        tb: Optional[TracebackType],
    ) -> None:
        self.close()
