"""Bearer auth: a server started with --auth-token refuses missing and wrong tokens and accepts the right one, on both transports."""

from __future__ import annotations

from typing import Optional

import grpc
import numpy as np
import pytest

from conftest import TOKEN, Server
from payload_mpc_client import BaseClient, GrpcClient, RestClient, Unauthenticated


def make_client(server: Server, transport: str, token: Optional[str]) -> BaseClient:
    """A client sending exactly ``token`` (``None``: no Authorization at all)."""
    if transport == "grpc":
        return GrpcClient(server.grpc, token=token)
    return RestClient(f"http://{server.http}", token=token)


@pytest.mark.parametrize("transport", ["grpc", "rest"])
@pytest.mark.parametrize("token", [None, "wrong-token"], ids=["missing", "wrong"])
def test_missing_or_wrong_token_is_refused(auth_server: Server, transport: str, token: Optional[str]) -> None:
    with make_client(auth_server, transport, token) as c:
        for call in (c.list_sessions, c.create_session, lambda: c.run_mission({"duration": 0.1})):
            with pytest.raises(Unauthenticated) as e:
                call()
            assert e.value.code == "UNAUTHENTICATED"
            assert e.value.status == (grpc.StatusCode.UNAUTHENTICATED if transport == "grpc" else 401)
        assert c.health() is True, "health stays open without a token"


@pytest.mark.parametrize("transport", ["grpc", "rest"])
def test_right_token_is_accepted(auth_server: Server, transport: str) -> None:
    with make_client(auth_server, transport, TOKEN) as c:
        with c.session() as s:
            assert s.step(np.zeros(8)).k == 0
            assert s.id in {i.id for i in c.list_sessions()}
        assert c.run_mission({"duration": 0.1}, trajectory=False).termination.completed


def test_stream_needs_the_token(auth_server: Server) -> None:
    with GrpcClient(auth_server.grpc, token=TOKEN) as good, GrpcClient(auth_server.grpc) as bad:
        info = good.create_session()
        secret = info.secret or ""
        try:
            with good.step_stream(info.id, secret) as stream:
                assert stream.step(0, np.zeros(8)).k == 0
            stream = bad.step_stream(info.id, secret)
            with pytest.raises(Unauthenticated):
                stream.step(1, np.zeros(8))
            assert stream.closed
            assert good.get_session(info.id, secret=secret).next_k == 1
        finally:
            good.delete_session(info.id, secret=secret)
