"""The fixture's way of running the server holds: it reports its addresses on port 0, serves both transports, and exits 0 on SIGTERM."""

from __future__ import annotations

import time

from conftest import start_server, stop_server


def test_sigterm_drains_and_exits_cleanly() -> None:
    server = start_server()
    try:
        with server.grpc_client() as g, server.rest_client() as r:
            assert g.health() and r.health()
            info = g.create_session()
            same = r.get_session(info.id, secret=info.secret or "")
            assert same.id == info.id, "both transports share one service"
    finally:
        started = time.monotonic()
        stop_server(server)
    assert server.process.returncode == 0
    assert time.monotonic() - started < 10.0
    assert any("shutting down" in line for line in server.log)
