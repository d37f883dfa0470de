"""`GrpcClient`: the payload-mpc API over gRPC (grpcio, plaintext or TLS), with `StepStream` for lock-step loops over the bidirectional stream."""

from __future__ import annotations

import json
import math
import queue
import threading
from typing import Any, Iterator, Optional, Sequence

import grpc
from google.protobuf import json_format
from numpy.typing import ArrayLike

from ._base import BaseClient, ProgressCallback, SweepOutcome, floats, preview_rows, step_bounds
from ._tls import PathLike, handshake_error, is_handshake_failure, load_root_certificates
from ._proto.payload_mpc.v1 import controller_pb2 as pb
from ._proto.payload_mpc.v1 import controller_pb2_grpc as pb_grpc
from .errors import FieldViolation, InvalidArgument, MissionFailed, PayloadMpcError, Unavailable, from_field_errors, from_rpc_error
from .results import MissionResult, SessionInfo, StepResult

_HEALTH_CHECK = "/grpc.health.v1.Health/Check"
SECRET_METADATA = "x-session-secret"
"""Metadata key of the session secret, on every call on a session."""
SESSION_ID_METADATA = "x-session-id"
"""Metadata key of the session id, sent so that a proxy can route every call of a session alike."""
_SERVING = 1  # grpc.health.v1.HealthCheckResponse.ServingStatus.SERVING


def _health_status(data: bytes) -> int:
    """The ``status`` (field 1, a varint) of a serialized ``HealthCheckResponse``."""
    i, status = 0, 0
    while i < len(data):
        tag = data[i]
        i += 1
        if tag == 0x08:
            shift, value = 0, 0
            while True:
                b = data[i]
                i += 1
                value |= (b & 0x7F) << shift
                shift += 7
                if not b & 0x80:
                    break
            status = value
        else:  # no other field is expected; stop rather than guess its length
            break
    return status


def controller_config(controller: Optional[dict[str, Any]]) -> pb.ControllerConfig:
    """The ``ControllerConfig`` message of a mission-JSON ``controller`` object (same names);
    ``null`` bounds become ±inf, the proto's "unbounded"."""
    if not controller:
        return pb.ControllerConfig()
    doc = dict(controller)
    constraints = doc.get("constraints")
    if isinstance(constraints, dict):
        fixed = {}
        for kind, b in constraints.items():
            if isinstance(b, dict):
                b = dict(b)
                for side, inf in (("lower", "-Infinity"), ("upper", "Infinity")):
                    if b.get(side) is not None:
                        b[side] = [
                            inf if v is None else ("Infinity" if v == math.inf else "-Infinity" if v == -math.inf else v)
                            for v in b[side]
                        ]
            fixed[kind] = b
        doc["constraints"] = fixed
    try:
        return json_format.ParseDict(doc, pb.ControllerConfig())
    except json_format.ParseError as e:
        raise InvalidArgument(f"controller: {e}", violations=[FieldViolation("controller", str(e))]) from e


def step_request(
    session_id: str,
    k: int,
    outputs: ArrayLike,
    state: Optional[ArrayLike] = None,
    setpoint: Optional[ArrayLike] = None,
    preview: Optional[ArrayLike] = None,
    bounds: Optional[dict[str, Any]] = None,
) -> pb.StepRequest:
    """The ``StepRequest`` message of a step (``bounds`` as :meth:`BaseClient.step`; ``None``
    entries go as NaN, the proto's "the session's bound")."""
    if setpoint is not None and preview is not None:
        raise ValueError("give setpoint or preview, not both")
    req = pb.StepRequest(session_id=session_id, k=int(k), outputs=floats(outputs))
    if state is not None:
        req.state.extend(floats(state))
    if setpoint is not None:
        req.reference.setpoint.values.extend(floats(setpoint))
    elif preview is not None:
        req.reference.preview.values.extend(v for row in preview_rows(preview) for v in row)
    normalised = step_bounds(bounds)
    if normalised is not None:
        req.bounds.SetInParent()
        for kind, rows in normalised.items():
            for row in rows:
                values = getattr(req.bounds, kind).add()
                for side, entries in row.items():
                    getattr(values, side).extend(math.nan if v is None else v for v in entries)
    return req


def rpc_error(e: grpc.RpcError, target: str) -> PayloadMpcError:
    """The client exception of a failed call to ``target``: a refused TLS handshake (which
    grpc reports as ``UNAVAILABLE`` with OpenSSL's words) as :class:`TlsError`, any other
    failure as :func:`from_rpc_error` decodes it."""
    code = e.code() if hasattr(e, "code") else None
    details = (e.details() if hasattr(e, "details") else "") or ""
    if code == grpc.StatusCode.UNAVAILABLE and is_handshake_failure(details):
        err = handshake_error(target, details)
        err.status = code
        return err
    return from_rpc_error(e)


def _step_reply(reply: pb.StepReply) -> StepResult:
    """The result of a reply, or the in-band error raised."""
    if reply.HasField("error_code"):
        raise from_field_errors(reply.error_code, reply.error)
    return StepResult.from_proto(reply)


class StepStream:
    """A ``StepStream`` call for one session, used in lock-step: each :meth:`step` sends one
    request and waits for its reply. A refused step raises its error (the server answers it
    in-band) and the stream stays usable; a broken stream raises and is closed. Use as a
    context manager or call :meth:`close`.

    The stream serves the session it was opened for (:attr:`session_id`, sent with its secret
    as the call's metadata). A reply has no deadline of its own; the server closes a stream
    that sends nothing for its idle timeout (30 s by default), and the next step then raises.
    """

    _END = object()

    def __init__(
        self, stub: pb_grpc.ControllerStub, metadata: Sequence[tuple[str, str]], session_id: str, target: str = ""
    ) -> None:
        self._requests: "queue.Queue[Any]" = queue.Queue()
        self._target = target
        self._lock = threading.Lock()
        self.session_id = session_id
        """The session this stream steps."""
        self.closed = False
        """Whether the stream is closed (by :meth:`close` or because it broke)."""
        self._call = stub.StepStream(self._feed(), metadata=list(metadata))

    def _feed(self) -> Iterator[pb.StepRequest]:
        while True:
            item = self._requests.get()
            if item is self._END:
                return
            yield item

    def step(
        self,
        k: int,
        outputs: ArrayLike,
        state: Optional[ArrayLike] = None,
        setpoint: Optional[ArrayLike] = None,
        preview: Optional[ArrayLike] = None,
        bounds: Optional[dict[str, Any]] = None,
    ) -> StepResult:
        """Sends step ``k`` of the stream's session and returns its reply; the other arguments
        as :meth:`GrpcClient.step`."""
        req = step_request(self.session_id, k, outputs, state=state, setpoint=setpoint, preview=preview, bounds=bounds)
        with self._lock:
            if self.closed:
                raise Unavailable("the StepStream is closed", status=grpc.StatusCode.CANCELLED)
            self._requests.put(req)
            try:
                reply = next(self._call)
            except grpc.RpcError as e:
                self._shut()
                raise rpc_error(e, self._target) from None
            except StopIteration:
                self._shut()
                raise Unavailable("the server ended the StepStream", status=grpc.StatusCode.UNAVAILABLE) from None
        return _step_reply(reply)

    def _shut(self) -> None:
        self.closed = True
        self._requests.put(self._END)

    def close(self) -> None:
        """Half-closes the stream and waits for the server to end it (idempotent)."""
        if self.closed:
            return
        with self._lock:
            self._shut()
            try:
                for _ in self._call:  # nothing is pending in lock-step; this sees the end
                    pass
            except grpc.RpcError:
                pass

    def __enter__(self) -> "StepStream":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


class GrpcClient(BaseClient):
    """Client of the gRPC service ``payload_mpc.v1.Controller`` at ``target``.

    ``token`` is sent as ``authorization: Bearer <token>`` metadata on every call; a call on a
    session also sends the session's secret as ``x-session-secret`` and its id as
    ``x-session-id`` (for proxies that route by session). ``timeout``
    (s) is the deadline of each unary call (streams have none). ``options`` are extra channel
    options; the receive limit is raised to 256 MiB by default so long missions with a
    trajectory fit.

    ``target`` is ``host:port``, optionally with a scheme: ``https://host:port`` (or
    ``tls=True``) connects over TLS trusting grpc's default roots; ``ca_file=`` (a PEM file) or
    ``root_certificates=`` (PEM bytes) trusts that CA instead, and implies TLS. The server's
    certificate must name ``host``. A CA that cannot be read, and a handshake the channel
    refuses, raise :class:`TlsError`; TLS settings with an ``http://`` target raise
    ``ValueError`` rather than connect in plaintext.
    """

    def __init__(
        self,
        target: str = "127.0.0.1:50051",
        token: Optional[str] = None,
        timeout: Optional[float] = 60.0,
        options: Optional[Sequence[tuple[str, Any]]] = None,
        *,
        tls: Optional[bool] = None,
        ca_file: Optional[PathLike] = None,
        root_certificates: Optional[bytes] = None,
    ) -> None:
        opts = [("grpc.max_receive_message_length", 256 * 1024 * 1024)]
        opts.extend(options or [])
        scheme, sep, rest = target.partition("://")
        if sep and scheme.lower() not in ("http", "https"):
            raise ValueError(f"target: expected host:port, http://host:port or https://host:port, got {target!r}")
        address = rest.rstrip("/") if sep else target
        wants_tls = ca_file is not None or root_certificates is not None
        if sep and scheme.lower() == "http" and (tls or wants_tls):
            raise ValueError(f"target: TLS settings with a plaintext http:// target {target!r}; use https://")
        if tls is False and wants_tls:
            raise ValueError("tls=False with ca_file or root_certificates: the CA is only used over TLS")
        self.tls: bool = bool(tls) or wants_tls or (sep != "" and scheme.lower() == "https")
        """Whether the channel speaks TLS."""
        self.target = address
        self.timeout = timeout
        self._metadata: list[tuple[str, str]] = [("authorization", f"Bearer {token}")] if token is not None else []
        if self.tls:
            roots = load_root_certificates(ca_file, root_certificates)
            credentials = grpc.ssl_channel_credentials(root_certificates=roots)
            self._channel = grpc.secure_channel(address, credentials, options=opts)
        else:
            self._channel = grpc.insecure_channel(address, options=opts)
        self._stub = pb_grpc.ControllerStub(self._channel)

    def _call(self, method: Any, request: Any, metadata: Optional[list[tuple[str, str]]] = None) -> Any:
        try:
            return method(request, timeout=self.timeout, metadata=metadata if metadata is not None else self._metadata)
        except grpc.RpcError as e:
            raise rpc_error(e, self.target) from None

    def _session_metadata(self, session_id: str, secret: str) -> list[tuple[str, str]]:
        """The call metadata of a call on a session: the token's, the secret and the id."""
        return [*self._metadata, (SECRET_METADATA, secret), (SESSION_ID_METADATA, session_id)]

    # -- sessions ---------------------------------------------------------------------------

    def create_session(
        self,
        controller: Optional[dict[str, Any]] = None,
        reference: Optional[ArrayLike] = None,
        deadline_us: Optional[float] = None,
    ) -> SessionInfo:
        """``CreateSession``; see :meth:`BaseClient.create_session`."""
        req = pb.CreateSessionRequest(controller=controller_config(controller))
        if reference is not None:
            req.reference.extend(floats(reference))
        if deadline_us is not None:
            req.deadline_us = float(deadline_us)
        return SessionInfo.from_proto(self._call(self._stub.CreateSession, req))

    def _on_session(self, method: Any, session_id: str, secret: str) -> Any:
        return self._call(method, pb.SessionRef(session_id=session_id), self._session_metadata(session_id, secret))

    def get_session(self, session_id: str, *, secret: str) -> SessionInfo:
        """``GetSession``."""
        return SessionInfo.from_proto(self._on_session(self._stub.GetSession, session_id, secret))

    def list_sessions(self) -> list[SessionInfo]:
        """``ListSessions`` (an operator's call; see :meth:`BaseClient.list_sessions`)."""
        reply = self._call(self._stub.ListSessions, pb.ListSessionsRequest())
        return [SessionInfo.from_proto(s) for s in reply.sessions]

    def reset_session(self, session_id: str, *, secret: str) -> SessionInfo:
        """``ResetSession``."""
        return SessionInfo.from_proto(self._on_session(self._stub.ResetSession, session_id, secret))

    def delete_session(self, session_id: str, *, secret: str) -> None:
        """``DeleteSession``."""
        self._on_session(self._stub.DeleteSession, session_id, secret)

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
        """``Step``; see :meth:`BaseClient.step`."""
        req = step_request(session_id, k, outputs, state=state, setpoint=setpoint, preview=preview, bounds=bounds)
        return _step_reply(self._call(self._stub.Step, req, self._session_metadata(session_id, secret)))

    def step_stream(self, session_id: str, secret: str) -> StepStream:
        """Opens a ``StepStream`` for lock-step stepping of one session (see :class:`StepStream`)."""
        return StepStream(self._stub, self._session_metadata(session_id, secret), session_id, self.target)

    # -- missions ---------------------------------------------------------------------------

    def run_mission(self, mission: Optional[dict[str, Any]] = None, trajectory: bool = True) -> MissionResult:
        """``RunMission``; with ``trajectory`` the full result document (``result_json``),
        without it the summary the proto carries (no controller name, peaks or bounds)."""
        req = pb.RunMissionRequest(mission_json=json.dumps(mission or {}), include_trajectory=trajectory)
        return MissionResult.from_proto(self._call(self._stub.RunMission, req), trajectory=trajectory)

    def run_sweep(
        self,
        missions: Sequence[dict[str, Any]],
        progress: Optional[ProgressCallback] = None,
        trajectories: bool = False,
    ) -> list[SweepOutcome]:
        """``RunSweep``: progress events go to ``progress(done, total)``, then one item per
        mission; returns them in input order. Closing early cancels the sweep on the server."""
        req = pb.RunSweepRequest(
            missions_json=[json.dumps(m or {}) for m in missions], include_trajectories=trajectories
        )
        return self._sweep(req, len(missions), progress, trajectories)

    def run_sweep_file(
        self,
        sweep: dict[str, Any],
        progress: Optional[ProgressCallback] = None,
        trajectories: bool = False,
    ) -> list[SweepOutcome]:
        """``RunSweep`` with the sweep file as ``sweep_json``; the server expands it."""
        req = pb.RunSweepRequest(sweep_json=json.dumps(sweep), include_trajectories=trajectories)
        return self._sweep(req, None, progress, trajectories)

    def _sweep(
        self,
        req: Any,
        expected: Optional[int],
        progress: Optional[ProgressCallback],
        trajectories: bool,
    ) -> list[SweepOutcome]:
        """Reads a ``RunSweep`` stream into outcomes in index order; ``expected`` is the
        mission count when the caller knows it, else the stream's progress says it."""
        out: dict[int, SweepOutcome] = {}
        total = expected
        call = self._stub.RunSweep(req, metadata=self._metadata)
        try:
            for event in call:
                which = event.WhichOneof("event")
                if which == "progress":
                    total = int(event.progress.total)
                    if progress is not None:
                        progress(int(event.progress.done), total)
                elif which == "item":
                    item = event.item
                    index = int(item.index)
                    if item.HasField("result"):
                        out[index] = MissionResult.from_proto(item.result, trajectory=trajectories)
                    else:
                        err = from_field_errors("INVALID_ARGUMENT", item.error)
                        out[index] = MissionFailed(
                            err.message, index=index, violations=err.violations, status=None
                        )
        except grpc.RpcError as e:
            raise rpc_error(e, self.target) from None
        finally:
            call.cancel()
        count = len(out) if total is None else total
        if len(out) != count or any(i not in out for i in range(count)):
            raise PayloadMpcError(
                f"the sweep stream ended after {len(out)} of {count} results", code="DATA_LOSS"
            )
        return [out[i] for i in range(count)]

    # -- operations -------------------------------------------------------------------------

    def health(self) -> bool:
        """``grpc.health.v1.Health/Check`` of the whole server answers SERVING."""
        check = self._channel.unary_unary(
            _HEALTH_CHECK, request_serializer=lambda _: b"", response_deserializer=_health_status
        )
        try:
            return check(None, timeout=self.timeout) == _SERVING
        except grpc.RpcError:
            return False

    def close(self) -> None:
        """Closes the channel (open streams end with it)."""
        self._channel.close()

    def __repr__(self) -> str:
        return f"GrpcClient({self.target!r}, tls=True)" if self.tls else f"GrpcClient({self.target!r})"
