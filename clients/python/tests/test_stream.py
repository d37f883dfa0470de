"""`GrpcClient.step_stream()`: lock-step replies over the bidirectional StepStream; in-band refusals raise and keep the stream usable."""

from __future__ import annotations

import grpc
import numpy as np
import pytest

from payload_mpc_client import FailedPrecondition, GrpcClient, InvalidArgument, NotFound, PermissionDenied, Unavailable


def test_in_band_errors_keep_the_stream_usable(grpc_client: GrpcClient) -> None:
    info = grpc_client.create_session()
    secret = info.secret or ""
    try:
        with grpc_client.step_stream(info.id, secret) as stream:
            assert stream.session_id == info.id
            assert stream.step(0, np.zeros(8)).k == 0

            with pytest.raises(FailedPrecondition) as e:
                stream.step(5, np.zeros(8))
            assert e.value.field == "k" and e.value.status == grpc.StatusCode.FAILED_PRECONDITION
            assert not stream.closed

            assert stream.step(1, np.zeros(8)).k == 1

            with pytest.raises(InvalidArgument) as invalid:
                stream.step(2, np.zeros(3))
            assert invalid.value.field == "outputs" and invalid.value.code == "INVALID_ARGUMENT"

            r = stream.step(2, np.zeros(8), setpoint=[0, 0, 1, 0, 0, 0, 0, 0])
            assert r.k == 2 and r.u.shape == (4,)
        assert stream.closed
        with pytest.raises(Unavailable):
            stream.step(3, np.zeros(8))
        assert grpc_client.get_session(info.id, secret=secret).next_k == 3
    finally:
        grpc_client.delete_session(info.id, secret=secret)


def test_a_stream_for_a_missing_session_refuses_in_band(grpc_client: GrpcClient) -> None:
    with grpc_client.step_stream("f" * 32, "0" * 64) as stream:
        with pytest.raises(NotFound) as missing:
            stream.step(0, np.zeros(8))
        assert missing.value.field == "session_id"
        assert not stream.closed


def test_a_stream_with_another_session_s_secret_steps_nothing(grpc_client: GrpcClient) -> None:
    a, b = grpc_client.create_session(), grpc_client.create_session()
    try:
        with grpc_client.step_stream(a.id, b.secret or "") as stream:
            for _ in range(2):  # refused in-band each time; the stream stays open
                with pytest.raises(PermissionDenied) as denied:
                    stream.step(0, np.zeros(8))
                assert denied.value.field == "secret" and denied.value.status == grpc.StatusCode.PERMISSION_DENIED
                assert not stream.closed
        assert grpc_client.get_session(a.id, secret=a.secret or "").next_k == 0
    finally:
        grpc_client.delete_session(a.id, secret=a.secret or "")
        grpc_client.delete_session(b.id, secret=b.secret or "")


def test_stream_replies_match_unary_steps(grpc_client: GrpcClient) -> None:
    a = grpc_client.create_session()
    b = grpc_client.create_session()
    sa, sb = a.secret or "", b.secret or ""
    try:
        with grpc_client.step_stream(a.id, sa) as stream:
            for k in range(5):
                y = np.full(8, 0.02 * k)
                np.testing.assert_array_equal(stream.step(k, y).u, grpc_client.step(b.id, k, y, secret=sb).u)
    finally:
        grpc_client.delete_session(a.id, secret=sa)
        grpc_client.delete_session(b.id, secret=sb)
