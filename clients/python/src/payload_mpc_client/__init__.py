"""payload_mpc_client: Python client of the payload-mpc predictive controller service (gRPC and REST).

::

    from payload_mpc_client import GrpcClient, RestClient

    with GrpcClient("127.0.0.1:50051") as client:          # or RestClient("http://127.0.0.1:8080")
        result = client.run_mission({})                      # the paper scenario
        print(result.metrics.max_swing.alpha)
        with client.session(controller={"estimator": "full-state"}) as s:
            reply = s.step(outputs, state=state)              # k is tracked by the session

Sessions are isolated by a secret the server gives once, when it creates the session
(``SessionInfo.secret``): every call on the session takes it (``secret=``), a
:class:`Session` holds it (``s.id``, ``s.secret``; ``client.attach(id, secret)`` takes a
session over again), and a missing or wrong one raises :class:`PermissionDenied`.

Both connect over TLS when asked (``GrpcClient("https://host:50051")`` or ``tls=True``,
``RestClient("https://host:8080")``), trusting the default roots or, with ``ca_file=`` /
``root_certificates=``, that CA alone; a refused handshake raises :class:`TlsError`.

Both clients have the same methods and return the same typed results
(:mod:`payload_mpc_client.results`); refusals raise :class:`PayloadMpcError` subclasses that
name the field at fault. Plotting (matplotlib) is in :mod:`payload_mpc_client.plot`; the
records of ``payload-mpc sweep`` (one shard or merged) read with
:func:`payload_mpc_client.sweeps.read_sweep` into numpy arrays or pandas.
"""

from typing import Any

from ._base import BaseClient, ProgressCallback, SweepOutcome
from .errors import (
    Cancelled,
    Conflict,
    DeadlineExceeded,
    FailedPrecondition,
    FieldViolation,
    InternalError,
    InvalidArgument,
    MissionFailed,
    NotFound,
    PayloadMpcError,
    PermissionDenied,
    ResourceExhausted,
    TlsError,
    Unauthenticated,
    Unavailable,
)
from .grpc_client import GrpcClient, StepStream
from .rest_client import RestClient
from .results import (
    INPUT_NAMES,
    OUTPUT_NAMES,
    STATE_NAMES,
    CableReport,
    Metrics,
    MissionResult,
    SessionInfo,
    StepResult,
    Termination,
)
from .session import Session
from .sweeps import SweepRecords, read_sweep

__version__ = "0.1.0"


def plot_mission(*args: Any, **kwargs: Any) -> Any:
    """The paper's Figure 2 for one result; see :func:`payload_mpc_client.plot.plot_mission`
    (imported on first use, so the client works without matplotlib)."""
    from .plot import plot_mission as impl

    return impl(*args, **kwargs)


def plot_compare(*args: Any, **kwargs: Any) -> Any:
    """The paper's Figure 3 for several results; see :func:`payload_mpc_client.plot.plot_compare`
    (imported on first use)."""
    from .plot import plot_compare as impl

    return impl(*args, **kwargs)


__all__ = [
    "BaseClient",
    "CableReport",
    "Cancelled",
    "Conflict",
    "DeadlineExceeded",
    "FailedPrecondition",
    "FieldViolation",
    "GrpcClient",
    "INPUT_NAMES",
    "InternalError",
    "InvalidArgument",
    "Metrics",
    "MissionFailed",
    "MissionResult",
    "NotFound",
    "OUTPUT_NAMES",
    "PayloadMpcError",
    "PermissionDenied",
    "ProgressCallback",
    "ResourceExhausted",
    "RestClient",
    "STATE_NAMES",
    "Session",
    "SessionInfo",
    "StepResult",
    "StepStream",
    "SweepOutcome",
    "SweepRecords",
    "Termination",
    "TlsError",
    "Unauthenticated",
    "Unavailable",
    "plot_compare",
    "plot_mission",
    "read_sweep",
]
