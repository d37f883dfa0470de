"""`RestClient`: the payload-mpc API over HTTP/JSON (httpx, plaintext or TLS), errors decoded from problem+json."""

from __future__ import annotations

import math
import ssl
import time
from typing import Any, Optional, Sequence
from urllib.parse import quote

import httpx
from numpy.typing import ArrayLike

from ._base import BaseClient, ProgressCallback, SweepOutcome, bounds_to_null, floats, preview_rows, step_bounds
from ._tls import PathLike, handshake_error, load_root_certificates, ssl_context
from .errors import (
    DeadlineExceeded,
    FieldViolation,
    InvalidArgument,
    MissionFailed,
    PayloadMpcError,
    Unavailable,
    from_problem,
)
from .results import MissionResult, SessionInfo, StepResult


SECRET_HEADER = "x-session-secret"
"""The header of the session secret, on every call on a session (HTTP names are case-blind)."""


def _session_path(session_id: str, *rest: str) -> str:
    """``/v1/sessions/{id}[/rest]``, the id percent-encoded (it is one path segment)."""
    return "/".join(["/v1/sessions", quote(session_id, safe=""), *rest])


def _finite(field: str, values: list[float]) -> list[float]:
    """``values``, or the error naming the first non-finite entry as the server names it
    (JSON cannot carry NaN or infinity, so the client checks what gRPC leaves to the server)."""
    for i, v in enumerate(values):
        if not math.isfinite(v):
            raise InvalidArgument(
                f"{field}[{i}]: expected a finite number, got {v}",
                violations=[FieldViolation(f"{field}[{i}]", f"expected a finite number, got {v}")],
            )
    return values


def _ssl_cause(e: BaseException) -> Optional[ssl.SSLError]:
    """The ``ssl.SSLError`` among an exception's causes (httpx wraps httpcore's error, which
    wraps OpenSSL's), if a TLS handshake is what failed."""
    seen: set[int] = set()
    cur: Optional[BaseException] = e
    while cur is not None and id(cur) not in seen:
        if isinstance(cur, ssl.SSLError):
            return cur
        seen.add(id(cur))
        cur = cur.__cause__ or cur.__context__
    return None


class RestClient(BaseClient):
    """Client of the REST API at ``base_url``.

    ``token`` is sent as ``Authorization: Bearer <token>``; a call on a session sends the
    session's secret as ``X-Session-Secret``. ``timeout`` (s) bounds each HTTP request; ``poll_interval`` (s) is how often :meth:`run_sweep` asks for progress.

    An ``https://`` base URL speaks TLS, trusting httpx's default roots (certifi's bundle, or
    ``SSL_CERT_FILE`` / ``SSL_CERT_DIR``); ``ca_file=`` (a PEM file) or
    ``root_certificates=`` (PEM bytes) trusts that CA instead. The server's certificate must
    name the URL's host. A CA that cannot be read, and a handshake the client refuses (on the
    first call), raise :class:`TlsError`; TLS settings with an ``http://`` URL raise
    ``ValueError`` rather than connect in plaintext.
    """

    def __init__(
        self,
        base_url: str = "http://127.0.0.1:8080",
        token: Optional[str] = None,
        timeout: Optional[float] = 60.0,
        poll_interval: float = 0.1,
        *,
        ca_file: Optional[PathLike] = None,
        root_certificates: Optional[bytes] = None,
    ) -> None:
        headers = {"accept": "application/json"}
        if token is not None:
            headers["authorization"] = f"Bearer {token}"
        self.base_url = base_url.rstrip("/")
        self.timeout = timeout
        self.poll_interval = poll_interval
        verify: "ssl.SSLContext | bool" = True
        if ca_file is not None or root_certificates is not None:
            if not self.base_url.lower().startswith("https://"):
                raise ValueError(f"base_url: TLS settings with a plaintext URL {base_url!r}; use https://")
            pem = load_root_certificates(ca_file, root_certificates)
            if pem is not None:
                verify = ssl_context(pem)
        self._http = httpx.Client(base_url=self.base_url, headers=headers, timeout=timeout, verify=verify)

    # -- plumbing ---------------------------------------------------------------------------

    def _request(
        self,
        method: str,
        path: str,
        json: Any = None,
        params: Optional[dict[str, str]] = None,
        secret: Optional[str] = None,
    ) -> Any:
        """One request (on a session when ``secret`` is given); the decoded JSON body (``None``
        for 204), or the decoded error."""
        headers = {SECRET_HEADER: secret} if secret is not None else None
        try:
            r = self._http.request(method, path, json=json, params=params, headers=headers)
        except ValueError as e:  # JSON has no NaN or infinity: refused before sending
            raise InvalidArgument(f"body: {e}", violations=[FieldViolation("body", str(e))]) from e
        except httpx.TimeoutException as e:
            raise DeadlineExceeded(f"{method} {path}: {e}", status=None) from e
        except httpx.ConnectError as e:
            cause = _ssl_cause(e)
            if cause is not None:
                raise handshake_error(self.base_url, str(cause)) from e
            raise Unavailable(f"{method} {path}: {e}", status=None) from e
        except httpx.TransportError as e:
            raise Unavailable(f"{method} {path}: {e}", status=None) from e
        if r.status_code >= 400:
            try:
                body = r.json()
            except ValueError:
                body = None
            raise from_problem(r.status_code, body, r.text)
        if r.status_code == 204 or not r.content:
            return None
        return r.json()

    # -- sessions ---------------------------------------------------------------------------

    def create_session(
        self,
        controller: Optional[dict[str, Any]] = None,
        reference: Optional[ArrayLike] = None,
        deadline_us: Optional[float] = None,
    ) -> SessionInfo:
        """``POST /v1/sessions``; see :meth:`BaseClient.create_session`."""
        body: dict[str, Any] = {}
        if controller is not None:
            body["controller"] = bounds_to_null(controller)
        if reference is not None:
            body["reference"] = floats(reference)
        if deadline_us is not None:
            body["deadline_us"] = float(deadline_us)
        return SessionInfo.from_json(self._request("POST", "/v1/sessions", json=body))

    def get_session(self, session_id: str, *, secret: str) -> SessionInfo:
        """``GET /v1/sessions/{id}``."""
        return SessionInfo.from_json(self._request("GET", _session_path(session_id), secret=secret))

    def list_sessions(self) -> list[SessionInfo]:
        """``GET /v1/sessions`` (an operator's call; see :meth:`BaseClient.list_sessions`)."""
        return [SessionInfo.from_json(s) for s in self._request("GET", "/v1/sessions")["sessions"]]

    def reset_session(self, session_id: str, *, secret: str) -> SessionInfo:
        """``POST /v1/sessions/{id}/reset``."""
        return SessionInfo.from_json(self._request("POST", _session_path(session_id, "reset"), json={}, secret=secret))

    def delete_session(self, session_id: str, *, secret: str) -> None:
        """``DELETE /v1/sessions/{id}``."""
        self._request("DELETE", _session_path(session_id), secret=secret)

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
        """``POST /v1/sessions/{id}/step``; see :meth:`BaseClient.step`."""
        body: dict[str, Any] = {"k": int(k), "outputs": _finite("outputs", floats(outputs))}
        if state is not None:
            body["state"] = _finite("state", floats(state))
        if setpoint is not None and preview is not None:
            raise ValueError("give setpoint or preview, not both")
        if setpoint is not None:
            body["reference"] = {"setpoint": _finite("reference.setpoint", floats(setpoint))}
        elif preview is not None:
            rows = preview_rows(preview)
            for i, row in enumerate(rows):
                _finite(f"reference.preview[{i}]", row)
            body["reference"] = {"preview": rows}
        normalised = step_bounds(bounds)
        if normalised is not None:
            body["bounds"] = normalised
        return StepResult.from_json(self._request("POST", _session_path(session_id, "step"), json=body, secret=secret))

    # -- missions ---------------------------------------------------------------------------

    def run_mission(self, mission: Optional[dict[str, Any]] = None, trajectory: bool = True) -> MissionResult:
        """``POST /v1/missions``; the server always sends the trajectory, ``trajectory=False``
        leaves the arrays empty so results look the same on both transports."""
        doc = self._request("POST", "/v1/missions", json=mission or {})
        return MissionResult.from_json(doc, trajectory=trajectory)

    def run_sweep(
        self,
        missions: Sequence[dict[str, Any]],
        progress: Optional[ProgressCallback] = None,
        trajectories: bool = False,
    ) -> list[SweepOutcome]:
        """``POST /v1/sweeps``, then polls ``GET /v1/sweeps/{id}`` until every mission has
        finished; the sweep is deleted on the server afterwards (cancelled if interrupted)."""
        return self._sweep({"missions": list(missions)}, progress, trajectories)

    def run_sweep_file(
        self,
        sweep: dict[str, Any],
        progress: Optional[ProgressCallback] = None,
        trajectories: bool = False,
    ) -> list[SweepOutcome]:
        """The sweep file as the body of ``POST /v1/sweeps``, then as :meth:`run_sweep`."""
        return self._sweep(dict(sweep), progress, trajectories)

    def _sweep(
        self, body: dict[str, Any], progress: Optional[ProgressCallback], trajectories: bool
    ) -> list[SweepOutcome]:
        # A sweep keeps trajectories only when asked at the start.
        body = {**body, "trajectories": trajectories}
        started = self._request("POST", "/v1/sweeps", json=body)
        sweep_id, total = started["id"], int(started["total"])
        path = f"/v1/sweeps/{sweep_id}"
        params = {"trajectories": "true" if trajectories else "false"}
        last_done = -1
        finished = False
        try:
            while True:
                status = self._request("GET", path, params=params)
                done = int(status["done"])
                results = status.get("results")
                if results is not None:
                    done = int(status["total"])
                if progress is not None and done != last_done:
                    progress(done, total)
                last_done = done
                if results is not None:
                    finished = True
                    return [self._sweep_item(item, trajectories) for item in results]
                if status.get("state") == "cancelled":
                    raise PayloadMpcError(f"sweep {sweep_id} was cancelled", code="CANCELLED", status=200)
                time.sleep(self.poll_interval)
        finally:
            try:
                self._request("DELETE", path)
            except PayloadMpcError:
                if not finished:
                    raise

    @staticmethod
    def _sweep_item(item: dict[str, Any], trajectories: bool) -> SweepOutcome:
        if "error" in item:
            err = item["error"]
            v = FieldViolation(str(err.get("field", "")), str(err.get("message", "")))
            return MissionFailed(f"{v.field}: {v.description}", index=int(item["index"]), violations=[v])
        return MissionResult.from_json(item, trajectory=trajectories)

    def paper_scenario(self) -> dict[str, Any]:
        """``GET /v1/scenarios/paper``: the paper scenario as a complete mission document
        (every field with its default), a starting point to edit."""
        return self._request("GET", "/v1/scenarios/paper")

    # -- operations -------------------------------------------------------------------------

    def health(self) -> bool:
        """``GET /readyz`` answers ``ready``."""
        try:
            return self._request("GET", "/readyz").get("status") == "ready"
        except PayloadMpcError:
            return False

    def close(self) -> None:
        """Closes the HTTP connection pool."""
        self._http.close()

    def __repr__(self) -> str:
        return f"RestClient({self.base_url!r})"
