"""`Session`: one controller session as a context manager that counts its own step index and deletes the session on exit.

::

    with client.session(controller={"estimator": "full-state"}) as s:
        r = s.step(outputs, state=state)      # k = 0, 1, 2, … tracked here
        s.reset()                              # back to k = 0
    # the session is deleted here, also when the block raised
"""

from __future__ import annotations

from types import TracebackType
from typing import TYPE_CHECKING, Any, Optional

from numpy.typing import ArrayLike

from .errors import NotFound, PayloadMpcError
from .results import SessionInfo, StepResult

if TYPE_CHECKING:  # pragma: no cover
    from ._base import BaseClient
    from .grpc_client import StepStream


class Session:
    """A server-side controller session tracked by the client.

    Created by :meth:`GrpcClient.session` / :meth:`RestClient.session`; the session itself is
    created on ``__enter__`` (or :meth:`open`) and deleted on ``__exit__`` (or :meth:`close`).
    ``k`` is the index the next :meth:`step` sends; it advances only when a step is answered
    (a refused step changes nothing on the server either).
    """

    def __init__(
        self,
        client: "BaseClient",
        controller: Optional[dict[str, Any]] = None,
        reference: Optional[ArrayLike] = None,
        deadline_us: Optional[float] = None,
    ) -> None:
        self._client = client
        self._config = (controller, reference, deadline_us)
        self.info: Optional[SessionInfo] = None
        """The session as created (or as last reset)."""
        self.k: int = 0
        """The index the next step carries."""
        self._stream: Optional["StepStream"] = None

    @property
    def id(self) -> str:
        """The session id; raises ``RuntimeError`` before the session is open."""
        if self.info is None:
            raise RuntimeError("the session is not open: use `with client.session(...) as s:` or s.open()")
        return self.info.id

    def open(self) -> "Session":
        """Creates the session on the server (idempotent); returns self."""
        if self.info is None:
            controller, reference, deadline_us = self._config
            self.info = self._client.create_session(controller=controller, reference=reference, deadline_us=deadline_us)
            self.k = 0
        return self

    def step(
        self,
        outputs: ArrayLike,
        state: Optional[ArrayLike] = None,
        setpoint: Optional[ArrayLike] = None,
        preview: Optional[ArrayLike] = None,
    ) -> StepResult:
        """Sends step ``k`` (over the session's stream when :meth:`stream` was called, else a
        unary call) and advances ``k`` when it is answered. If the stream breaks, that error
        is raised and later steps go unary until :meth:`stream` is called again."""
        if self._stream is not None and not self._stream.closed:
            reply = self._stream.step(self.id, self.k, outputs, state=state, setpoint=setpoint, preview=preview)
        else:
            reply = self._client.step(self.id, self.k, outputs, state=state, setpoint=setpoint, preview=preview)
        self.k = reply.k + 1
        return reply

    def reset(self) -> SessionInfo:
        """Back to step 0 on the server (fresh estimator, hover as the previous input)."""
        self.info = self._client.reset_session(self.id)
        self.k = 0
        return self.info

    def get(self) -> SessionInfo:
        """The session as the server describes it now."""
        return self._client.get_session(self.id)

    def stream(self) -> "StepStream":
        """gRPC only: from now on :meth:`step` goes over one ``StepStream`` (opened here, closed
        with the session). Returns the stream."""
        opener = getattr(self._client, "step_stream", None)
        if opener is None:
            raise TypeError(f"{type(self._client).__name__} has no StepStream; use a GrpcClient")
        if self._stream is None or self._stream.closed:
            self._stream = opener()
        return self._stream

    def close(self) -> None:
        """Closes the stream (if any) and deletes the session; a session already gone is fine."""
        if self._stream is not None:
            self._stream.close()
            self._stream = None
        if self.info is not None:
            session_id, self.info = self.info.id, None
            try:
                self._client.delete_session(session_id)
            except NotFound:
                pass

    def __enter__(self) -> "Session":
        return self.open()

    def __exit__(
        self,
        exc_type: Optional[type[BaseException]],
        exc: Optional[BaseException],
        tb: Optional[TracebackType],
    ) -> None:
        if exc_type is None:
            self.close()
            return
        # Leaving on an exception: delete anyway, but never hide the original error.
        try:
            self.close()
        except PayloadMpcError:
            pass

    def __repr__(self) -> str:
        sid = self.info.id if self.info else None
        return f"Session(id={sid!r}, k={self.k})"
