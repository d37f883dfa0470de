"""Fixtures: live payload-mpc servers (started from the binary at $PAYLOAD_MPC_BIN, on free ports) and clients of both transports."""

from __future__ import annotations

import collections
import json
import os
import pathlib
import signal
import subprocess
import threading
import time
from dataclasses import dataclass
from typing import Iterator, Optional

import pytest

from payload_mpc_client import BaseClient, GrpcClient, RestClient

CLIENT_DIR = pathlib.Path(__file__).resolve().parents[1]
REPO = CLIENT_DIR.parents[1]
TOKEN = "s3cret-token"


def server_binary() -> pathlib.Path:
    """The server binary: $PAYLOAD_MPC_BIN (relative to the working directory), else
    <repo>/target/debug/payload-mpc. Waits a little for it (a rebuild replaces it), then fails
    the run with a clear message."""
    configured = os.environ.get("PAYLOAD_MPC_BIN")
    path = pathlib.Path(configured).resolve() if configured else REPO / "target" / "debug" / "payload-mpc"
    deadline = time.monotonic() + 60.0
    while not (path.is_file() and os.access(path, os.X_OK)):
        if time.monotonic() > deadline:
            pytest.fail(
                f"the payload-mpc server binary is missing: {path} "
                "(build it with `cargo build`, or point PAYLOAD_MPC_BIN at it)",
                pytrace=False,
            )
        time.sleep(0.5)
    return path


@dataclass
class Server:
    """A running server process and where it listens."""

    process: subprocess.Popen
    grpc: str
    http: str
    token: Optional[str]
    log: "collections.deque[str]"

    def grpc_client(self, token: Optional[str] = None, **kw: object) -> GrpcClient:
        """A gRPC client of this server (with this server's token unless given another)."""
        return GrpcClient(self.grpc, token=token if token is not None else self.token, **kw)  # type: ignore[arg-type]

    def rest_client(self, token: Optional[str] = None, **kw: object) -> RestClient:
        """A REST client of this server (with this server's token unless given another)."""
        return RestClient(f"http://{self.http}", token=token if token is not None else self.token, **kw)  # type: ignore[arg-type]


def start_server(*extra: str, token: Optional[str] = None) -> Server:
    """Starts ``payload-mpc serve`` on ports 0 and reads the bound addresses from its first
    JSON log line; its output keeps being drained (the last lines are kept for diagnostics).
    Sessions stay in memory (``--ephemeral``): several servers run at once, and none should
    leave a store file behind."""
    args = [
        str(server_binary()),
        "serve",
        "--ephemeral",
        "--grpc-addr",
        "127.0.0.1:0",
        "--http-addr",
        "127.0.0.1:0",
        "--log-format",
        "json",
    ]
    if token is not None:
        args += ["--auth-token", token]
    args += list(extra)
    env = dict(os.environ)
    env.pop("PAYLOAD_MPC_AUTH_TOKEN", None)
    env.setdefault("RUST_LOG", "info")
    proc = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env)
    log: "collections.deque[str]" = collections.deque(maxlen=200)
    ready: dict[str, str] = {}
    found = threading.Event()

    def drain() -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            log.append(line.rstrip("\n"))
            if not found.is_set():
                try:
                    fields = json.loads(line).get("fields", {})
                except (ValueError, AttributeError):
                    continue
                if fields.get("message") == "payload-mpc serving":
                    ready.update(grpc=fields["grpc"], http=fields["http"])
                    found.set()
        found.set()  # the process ended

    threading.Thread(target=drain, name="payload-mpc-log", daemon=True).start()
    if not found.wait(30.0) or "grpc" not in ready:
        proc.kill()
        proc.wait(5)
        tail = "\n".join(log)
        pytest.fail(f"payload-mpc serve did not report its addresses (exit {proc.returncode}):\n{tail}", pytrace=False)
    return Server(proc, ready["grpc"], ready["http"], token, log)


def stop_server(server: Server) -> None:
    """SIGTERM, then a kill if it has not drained within 10 s."""
    if server.process.poll() is None:
        server.process.send_signal(signal.SIGTERM)
        try:
            server.process.wait(10.0)
        except subprocess.TimeoutExpired:
            server.process.kill()
            server.process.wait(5.0)


@pytest.fixture(scope="session")
def server() -> Iterator[Server]:
    """One open server for the whole run."""
    s = start_server()
    yield s
    stop_server(s)


@pytest.fixture(scope="session")
def auth_server() -> Iterator[Server]:
    """A server started with ``--auth-token``."""
    s = start_server(token=TOKEN)
    yield s
    stop_server(s)


@pytest.fixture(params=["grpc", "rest"])
def client(request: pytest.FixtureRequest, server: Server) -> Iterator[BaseClient]:
    """A client of each transport."""
    c: BaseClient = server.grpc_client() if request.param == "grpc" else server.rest_client()
    with c:
        yield c


@pytest.fixture(params=["grpc", "rest"])
def operator_client(request: pytest.FixtureRequest, auth_server: Server) -> Iterator[BaseClient]:
    """A client of each transport holding the token of a server that has one, so that the
    operator's call (listing sessions) is answered."""
    c: BaseClient = auth_server.grpc_client() if request.param == "grpc" else auth_server.rest_client()
    with c:
        yield c


@pytest.fixture
def grpc_client(server: Server) -> Iterator[GrpcClient]:
    """A gRPC client."""
    with server.grpc_client() as c:
        yield c


@pytest.fixture
def rest_client(server: Server) -> Iterator[RestClient]:
    """A REST client."""
    with server.rest_client() as c:
        yield c
