"""The `Session` context manager: it counts k, resets, and deletes its session on exit, also when the block raises."""

from __future__ import annotations

import numpy as np
import pytest

from payload_mpc_client import BaseClient, GrpcClient, InvalidArgument, NotFound, RestClient, Session


def test_session_counts_k_and_deletes_on_exit(client: BaseClient) -> None:
    with client.session(controller={"estimator": "full-state"}) as s:
        assert isinstance(s, Session)
        sid, secret = s.id, s.secret
        assert client.get_session(sid, secret=secret).next_k == 0
        for expected in range(3):
            r = s.step(np.zeros(8), state=np.zeros(16))
            assert r.k == expected
        assert s.k == 3
        assert s.get().next_k == 3
        s.reset()
        assert s.k == 0
        assert s.step(np.zeros(8), state=np.zeros(16)).k == 0
    with pytest.raises(NotFound):
        client.get_session(sid, secret=secret)


def test_session_is_deleted_when_the_block_raises(client: BaseClient) -> None:
    with pytest.raises(RuntimeError, match="boom"):
        with client.session() as s:
            sid, secret = s.id, s.secret
            s.step(np.zeros(8))
            raise RuntimeError("boom")
    with pytest.raises(NotFound):
        client.get_session(sid, secret=secret)


def test_refused_step_does_not_advance_k(client: BaseClient) -> None:
    with client.session() as s:
        s.step(np.zeros(8))
        with pytest.raises(InvalidArgument):
            s.step(np.zeros(5))
        assert s.k == 1
        assert s.step(np.zeros(8)).k == 1


def test_session_already_gone_closes_quietly(client: BaseClient) -> None:
    with client.session() as s:
        client.delete_session(s.id, secret=s.secret)
    assert s.info is None


def test_rest_session_has_no_stream(rest_client: RestClient) -> None:
    with rest_client.session() as s:
        with pytest.raises(TypeError):
            s.stream()


def test_grpc_session_steps_over_a_stream(grpc_client: GrpcClient) -> None:
    """Stepping over s.stream() gives the same inputs as unary steps."""
    ys = [np.full(8, 0.01 * k) for k in range(4)]
    with grpc_client.session() as unary:
        expected = [unary.step(y).u for y in ys]
    with grpc_client.session() as s:
        stream = s.stream()
        got = [s.step(y).u for y in ys]
        assert s.k == 4
    assert stream.closed
    for a, b in zip(expected, got):
        np.testing.assert_array_equal(a, b)
