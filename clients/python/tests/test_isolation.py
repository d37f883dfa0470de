"""Session secrets through the client: a session opens only to its own secret, `attach` takes one over by id and secret, and listing sessions is an operator's call."""

from __future__ import annotations

from typing import Callable

import grpc
import numpy as np
import pytest

from conftest import Server
from payload_mpc_client import BaseClient, GrpcClient, PayloadMpcError, PermissionDenied, SessionInfo

HOVER = np.zeros(8)


def denied_status(client: BaseClient) -> object:
    return grpc.StatusCode.PERMISSION_DENIED if isinstance(client, GrpcClient) else 403


def test_another_session_s_secret_or_none_opens_nothing(client: BaseClient) -> None:
    a, b = client.create_session(), client.create_session()
    assert a.secret and b.secret and a.secret != b.secret
    try:
        first = client.step(a.id, 0, HOVER, secret=a.secret)
        for guess in (b.secret, "", "0" * 64):
            calls: list[Callable[[], object]] = [
                lambda: client.get_session(a.id, secret=guess),
                lambda: client.step(a.id, 1, HOVER, secret=guess),
                lambda: client.reset_session(a.id, secret=guess),
                lambda: client.delete_session(a.id, secret=guess),
                lambda: client.attach(a.id, guess),
            ]
            for call in calls:
                with pytest.raises(PermissionDenied) as e:
                    call()
                err = e.value
                assert isinstance(err, PayloadMpcError)
                assert (err.code, err.field) == ("PERMISSION_DENIED", "secret")
                assert err.status == denied_status(client)
                assert "secret" in err.description.lower()
                assert a.secret not in str(err), "a refusal never shows the secret"
        # A is as it was: its retry still answers the cached reply, and it goes on.
        now = client.get_session(a.id, secret=a.secret)
        assert now.next_k == 1 and now.last_status == first.status
        np.testing.assert_array_equal(client.step(a.id, 0, HOVER, secret=a.secret).u, first.u)
        assert client.step(a.id, 1, HOVER, secret=a.secret).k == 1
        assert client.get_session(b.id, secret=b.secret).next_k == 0, "B was never touched"
    finally:
        for s in (a, b):
            client.delete_session(s.id, secret=s.secret or "")


def test_a_session_is_attached_again_by_id_and_secret(server: Server, client: BaseClient) -> None:
    with client.session() as s:
        s.step(HOVER)
        assert len(s.secret) == 64 and s.secret not in repr(s)
        saved = (s.id, s.secret)
        # A client started afresh (another connection) goes on where the session is.
        fresh = server.grpc_client() if isinstance(client, GrpcClient) else server.rest_client()
        with fresh:
            again = fresh.attach(*saved)
            assert (again.id, again.secret, again.k) == (s.id, s.secret, 1)
            assert isinstance(again.info, SessionInfo) and again.info.secret is None
            assert again.step(HOVER).k == 1
        assert s.get().next_k == 2


def test_a_session_helper_streams_with_its_secret(grpc_client: GrpcClient) -> None:
    with grpc_client.session() as s:
        stream = s.stream()
        assert stream.session_id == s.id
        assert [s.step(HOVER).k for _ in range(3)] == [0, 1, 2]
        # Attached elsewhere, the same session streams on from its index.
        other = grpc_client.attach(s.id, s.secret)
        other.stream()
        assert other.step(HOVER).k == 3


def test_listing_sessions_needs_a_server_token(client: BaseClient, operator_client: BaseClient) -> None:
    with pytest.raises(PermissionDenied) as e:
        client.list_sessions()
    assert e.value.field is None
    assert "--auth-token" in e.value.message
    assert e.value.status == denied_status(client)

    info = operator_client.create_session()
    try:
        listed = {s.id: s for s in operator_client.list_sessions()}
        assert info.id in listed and listed[info.id].secret is None, "no secret in a list"
    finally:
        operator_client.delete_session(info.id, secret=info.secret or "")
