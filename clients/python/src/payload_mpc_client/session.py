"""`Session`: one controller session as a context manager that counts its own step index and deletes the session on exit.

::

    with client.session(controller={"estimator": "full-state"}) as s:
        r = s.step(outputs, state=state)      # k = 0, 1, 2, … tracked here
        s.reset()                              # back to k = 0
        saved = (s.id, s.secret)               # enough to client.attach(*saved) after a restart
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
    :meth:`BaseClient.attach` takes over one that exists. ``k`` is the index the next
    :meth:`step` sends; it advances only when a step is answered (a refused step changes
    nothing on the server either). The session's secret (:attr:`secret`) goes with every call.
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
        """The session as created, attached or last reset."""
        self.k: int = 0
        """The index the next step carries."""
        self._stream: Optional["StepStream"] = None
        self._key: Optional[tuple[str, str]] = None

    @classmethod
    def attached(cls, client: "BaseClient", session_id: str, secret: str) -> "Session":
        """An open :class:`Session` for the existing session ``session_id`` (see
        :meth:`BaseClient.attach`), at the server's next index."""
        s = cls(client)
        s.info = client.get_session(session_id, secret=secret)
        s._key = (s.info.id, secret)
        s.k = s.info.next_k
        return s

    def _require(self) -> tuple[str, str]:
        if self._key is None:
            raise RuntimeError("the session is not open: use `with client.session(...) as s:` or s.open()")
        return self._key

    @property
    def id(self) -> str:
        """The session id; raises ``RuntimeError`` before the session is open."""
        return self._require()[0]

    @property
    def secret(self) -> str:
        """The session's secret (keep it with :attr:`id` to :meth:`BaseClient.attach` later);
        raises ``RuntimeError`` before the session is open."""
        return self._require()[1]

    def open(self) -> "Session":
        """Creates the session on the server (idempotent); returns self."""
        if self._key is None:
            controller, reference, deadline_us = self._config
            info = self._client.create_session(controller=controller, reference=reference, deadline_us=deadline_us)
            if not info.secret:
                raise PayloadMpcError("the server's create reply carried no session secret", code="DATA_LOSS")
            self.info, self._key, self.k = info, (info.id, info.secret), 0
        return self

    def step(
        self,
        outputs: ArrayLike,
        state: Optional[ArrayLike] = None,
        setpoint: Optional[ArrayLike] = None,
        preview: Optional[ArrayLike] = None,
        bounds: Optional[dict[str, Any]] = None,
    ) -> StepResult:
        """Sends step ``k`` (over the session's stream when :meth:`stream` was called, else a
        unary call) and advances ``k`` when it is answered; ``bounds`` as :meth:`BaseClient.step`. If the stream breaks, that error
        is raised and later steps go unary until :meth:`stream` is called again."""
        session_id, secret = self._require()
        if self._stream is not None and not self._stream.closed:
            reply = self._stream.step(self.k, outputs, state=state, setpoint=setpoint, preview=preview, bounds=bounds)
        else:
            reply = self._client.step(
                session_id, self.k, outputs, state=state, setpoint=setpoint, preview=preview, secret=secret, bounds=bounds
            )
        self.k = reply.k + 1
        return reply

    def reset(self) -> SessionInfo:
        """Back to step 0 on the server (fresh estimator, hover as the previous input)."""
        session_id, secret = self._require()
        self.info = self._client.reset_session(session_id, secret=secret)
        self.k = 0
        return self.info

    def get(self) -> SessionInfo:
        """The session as the server describes it now."""
        session_id, secret = self._require()
        return self._client.get_session(session_id, secret=secret)

    def stream(self) -> "StepStream":
        """gRPC only: from now on :meth:`step` goes over one ``StepStream`` for this session
        (opened here, closed with the session). Returns the stream."""
        opener = getattr(self._client, "step_stream", None)
        if opener is None:
            raise TypeError(f"{type(self._client).__name__} has no StepStream; use a GrpcClient")
        if self._stream is None or self._stream.closed:
            session_id, secret = self._require()
            self._stream = opener(session_id, secret)
        return self._stream

    def close(self) -> None:
        """Closes the stream (if any) and deletes the session; a session already gone is fine."""
        if self._stream is not None:
            self._stream.close()
            self._stream = None
        if self._key is not None:
            (session_id, secret), self._key, self.info = self._key, None, None
            try:
                self._client.delete_session(session_id, secret=secret)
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
        sid = self._key[0] if self._key else None
        return f"Session(id={sid!r}, k={self.k})"
