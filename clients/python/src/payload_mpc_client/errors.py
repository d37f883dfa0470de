"""Exceptions of the client: the server's refusal (code, field at fault, description) decoded from either transport.

Every error is a :class:`PayloadMpcError`. ``code`` is the canonical gRPC code name on both
transports (``INVALID_ARGUMENT``, ``FAILED_PRECONDITION``, …; REST problem types map onto
them), so code that handles errors does not depend on the transport; ``status`` is what the
transport said (the HTTP status as an ``int``, or the ``grpc.StatusCode``). ``field`` and
``description`` are the first field violation (``field`` is a dotted path from the request's
root, like ``outputs`` or ``controller.ny``); ``violations`` lists them all.

gRPC details come from the ``grpc-status-details-bin`` trailer (``google.rpc.Status`` with
``BadRequest`` / ``PreconditionFailure`` / ``ResourceInfo``); REST errors are RFC 9457
``application/problem+json`` documents with ``errors[].{field, message}``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Optional, Union

import grpc


@dataclass(frozen=True)
class FieldViolation:
    """One field at fault: its dotted path and what is wrong with it."""

    field: str
    description: str


class PayloadMpcError(Exception):
    """A request the server refused, or a transport failure."""

    #: gRPC code name this class stands for (subclasses set it).
    default_code: str = "UNKNOWN"

    def __init__(
        self,
        message: str,
        *,
        code: Optional[str] = None,
        status: Union[int, grpc.StatusCode, None] = None,
        violations: Optional[list[FieldViolation]] = None,
        problem_type: Optional[str] = None,
        details: Optional[dict[str, Any]] = None,
    ) -> None:
        super().__init__(message)
        self.message = message
        self.code: str = code or self.default_code
        self.status = status
        self.violations: list[FieldViolation] = list(violations or [])
        self.problem_type = problem_type
        """REST only: the problem ``type`` (``urn:payload-mpc:problem:…``)."""
        self.details: dict[str, Any] = dict(details or {})
        """Extra decoded details (the problem document, ``resource_info``, ``precondition_failure``)."""

    @property
    def field(self) -> Optional[str]:
        """The first field at fault, or ``None``."""
        return self.violations[0].field if self.violations else None

    @property
    def description(self) -> str:
        """What is wrong with the first field (the message when no field is named)."""
        return self.violations[0].description if self.violations else self.message

    def __str__(self) -> str:
        return f"{self.code}: {self.message}"

    def __repr__(self) -> str:
        return f"{type(self).__name__}(code={self.code!r}, status={self.status!r}, field={self.field!r}, message={self.message!r})"


class InvalidArgument(PayloadMpcError):
    """A field has a value the server does not accept (gRPC INVALID_ARGUMENT, HTTP 400/413/415/422)."""

    default_code = "INVALID_ARGUMENT"


class NotFound(PayloadMpcError):
    """No such session or sweep (gRPC NOT_FOUND, HTTP 404)."""

    default_code = "NOT_FOUND"


class FailedPrecondition(PayloadMpcError):
    """A step index the session does not expect (gRPC FAILED_PRECONDITION, HTTP 409)."""

    default_code = "FAILED_PRECONDITION"


Conflict = FailedPrecondition
"""HTTP's name for :class:`FailedPrecondition` (409)."""


class Unauthenticated(PayloadMpcError):
    """Bearer token missing or wrong (gRPC UNAUTHENTICATED, HTTP 401)."""

    default_code = "UNAUTHENTICATED"


class PermissionDenied(PayloadMpcError):
    """The call is not allowed (gRPC PERMISSION_DENIED, HTTP 403): the session's secret is
    missing or is not this session's (``field`` is ``secret``), or an operator's call
    (listing sessions) on a server started without a token (no field)."""

    default_code = "PERMISSION_DENIED"


class ResourceExhausted(PayloadMpcError):
    """A server limit was hit: sessions, running sweeps, requests in flight (gRPC
    RESOURCE_EXHAUSTED, HTTP 429)."""

    default_code = "RESOURCE_EXHAUSTED"


class Unavailable(PayloadMpcError):
    """The server cannot be reached or is shedding load (gRPC UNAVAILABLE, HTTP 503, connection errors)."""

    default_code = "UNAVAILABLE"


class TlsError(Unavailable):
    """TLS could not be set up: a CA certificate file that cannot be read or holds no usable
    certificate, or a handshake the client refused (the server's certificate is not signed by
    a trusted authority or does not name the host; a plaintext server at a TLS address).
    A kind of :class:`Unavailable` (the server could not be reached), but retrying does not
    help: the trust settings or the address must change."""


class DeadlineExceeded(PayloadMpcError):
    """The call took longer than its timeout (gRPC DEADLINE_EXCEEDED, an HTTP read timeout)."""

    default_code = "DEADLINE_EXCEEDED"


class Cancelled(PayloadMpcError):
    """The work was cancelled before it ran (gRPC CANCELLED, HTTP 409 ``cancelled``)."""

    default_code = "CANCELLED"


class InternalError(PayloadMpcError):
    """The server failed (gRPC INTERNAL/UNKNOWN, HTTP 500)."""

    default_code = "INTERNAL"


class MissionFailed(PayloadMpcError):
    """A mission of a sweep that could not fly; ``index`` is its place in the sweep."""

    default_code = "INVALID_ARGUMENT"

    def __init__(self, message: str, *, index: int, **kw: Any) -> None:
        super().__init__(message, **kw)
        self.index = index


_BY_CODE: dict[str, type[PayloadMpcError]] = {
    "INVALID_ARGUMENT": InvalidArgument,
    "OUT_OF_RANGE": InvalidArgument,
    "NOT_FOUND": NotFound,
    "FAILED_PRECONDITION": FailedPrecondition,
    "UNAUTHENTICATED": Unauthenticated,
    "PERMISSION_DENIED": PermissionDenied,
    "RESOURCE_EXHAUSTED": ResourceExhausted,
    "UNAVAILABLE": Unavailable,
    "DEADLINE_EXCEEDED": DeadlineExceeded,
    "CANCELLED": Cancelled,
    "INTERNAL": InternalError,
    "UNKNOWN": InternalError,
    "DATA_LOSS": InternalError,
}


def error_class(code: str) -> type[PayloadMpcError]:
    """The exception class of a gRPC code name."""
    return _BY_CODE.get(code, PayloadMpcError)


def make_error(code: str, message: str, **kw: Any) -> PayloadMpcError:
    """The exception of ``code`` (a gRPC code name) with this message and details."""
    return error_class(code)(message, code=code, **kw)


# ---------------------------------------------------------------------------------------------
# gRPC
# ---------------------------------------------------------------------------------------------


def _status_details(trailers: Any) -> tuple[list[FieldViolation], dict[str, Any]]:
    """Field violations and other details from the ``grpc-status-details-bin`` trailer."""
    from google.protobuf import json_format
    from google.rpc import error_details_pb2, status_pb2

    raw = None
    for key, value in trailers or ():
        if key == "grpc-status-details-bin":
            raw = value
    if raw is None:
        return [], {}
    status = status_pb2.Status.FromString(raw)
    violations: list[FieldViolation] = []
    details: dict[str, Any] = {}
    for any_msg in status.details:
        if any_msg.Is(error_details_pb2.BadRequest.DESCRIPTOR):
            br = error_details_pb2.BadRequest()
            any_msg.Unpack(br)
            violations.extend(FieldViolation(v.field, v.description) for v in br.field_violations)
        elif any_msg.Is(error_details_pb2.PreconditionFailure.DESCRIPTOR):
            pf = error_details_pb2.PreconditionFailure()
            any_msg.Unpack(pf)
            details["precondition_failure"] = json_format.MessageToDict(pf, preserving_proto_field_name=True)
        elif any_msg.Is(error_details_pb2.ResourceInfo.DESCRIPTOR):
            ri = error_details_pb2.ResourceInfo()
            any_msg.Unpack(ri)
            details["resource_info"] = json_format.MessageToDict(ri, preserving_proto_field_name=True)
    return violations, details


def from_rpc_error(e: grpc.RpcError) -> PayloadMpcError:
    """The client exception of a failed gRPC call, with its field violations."""
    code = e.code() if hasattr(e, "code") else grpc.StatusCode.UNKNOWN
    message = e.details() if hasattr(e, "details") else str(e)
    trailers = e.trailing_metadata() if hasattr(e, "trailing_metadata") else None
    try:
        violations, details = _status_details(trailers)
    except Exception:  # a malformed trailer must not hide the error itself
        violations, details = [], {}
    if not violations and "resource_info" in details:
        # NOT_FOUND names the missing resource; the request field is its id.
        info = details["resource_info"]
        kind = info.get("resource_type", "")
        violations = [FieldViolation("session_id" if kind == "session" else "id", info.get("description", message))]
    name = code.name if isinstance(code, grpc.StatusCode) else str(code)
    return make_error(name, message or name, status=code, violations=violations, details=details)


def from_field_errors(code: str, errors: Any, status: Optional[grpc.StatusCode] = None) -> PayloadMpcError:
    """An in-band error (``StepReply.error_code`` / ``error``, ``SweepItem.error``)."""
    violations = [FieldViolation(e.field, e.description) for e in errors]
    message = "; ".join(f"{v.field}: {v.description}" if v.field else v.description for v in violations) or code
    if status is None:
        status = getattr(grpc.StatusCode, code, None)
    return make_error(code, message, status=status, violations=violations)


# ---------------------------------------------------------------------------------------------
# REST
# ---------------------------------------------------------------------------------------------

_BY_PROBLEM: dict[str, str] = {
    "invalid-argument": "INVALID_ARGUMENT",
    "malformed-json": "INVALID_ARGUMENT",
    "payload-too-large": "INVALID_ARGUMENT",
    "unsupported-media-type": "INVALID_ARGUMENT",
    "bad-request": "INVALID_ARGUMENT",
    "method-not-allowed": "INVALID_ARGUMENT",
    "unauthorized": "UNAUTHENTICATED",
    "permission-denied": "PERMISSION_DENIED",
    "not-found": "NOT_FOUND",
    "failed-precondition": "FAILED_PRECONDITION",
    "cancelled": "CANCELLED",
    "resource-exhausted": "RESOURCE_EXHAUSTED",
    "overloaded": "UNAVAILABLE",
    "timeout": "UNAVAILABLE",
    "unavailable": "UNAVAILABLE",
    "internal": "INTERNAL",
}

_BY_HTTP: dict[int, str] = {
    400: "INVALID_ARGUMENT",
    401: "UNAUTHENTICATED",
    403: "PERMISSION_DENIED",
    404: "NOT_FOUND",
    409: "FAILED_PRECONDITION",
    413: "INVALID_ARGUMENT",
    415: "INVALID_ARGUMENT",
    422: "INVALID_ARGUMENT",
    429: "RESOURCE_EXHAUSTED",
    503: "UNAVAILABLE",
    504: "DEADLINE_EXCEEDED",
}


def from_problem(status: int, body: Any, text: str = "") -> PayloadMpcError:
    """The client exception of an HTTP error reply (a problem+json document, or any body)."""
    problem: dict[str, Any] = body if isinstance(body, dict) else {}
    ptype = str(problem.get("type", ""))
    kind = ptype.rsplit(":", 1)[-1] if ptype else ""
    code = _BY_PROBLEM.get(kind) or _BY_HTTP.get(status) or ("INTERNAL" if status >= 500 else "UNKNOWN")
    violations = [
        FieldViolation(str(v.get("field", "")), str(v.get("message", "")))
        for v in problem.get("errors") or []
        if isinstance(v, dict)
    ]
    message = str(problem.get("detail") or problem.get("title") or text or f"HTTP {status}")
    return make_error(
        code, message, status=status, violations=violations, problem_type=ptype or None, details=problem
    )
