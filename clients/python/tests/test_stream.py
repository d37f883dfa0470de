"""`GrpcClient.step_stream()`: lock-step replies over the bidirectional StepStream; in-band refusals raise and keep the stream usable."""

from __future__ import annotations

import grpc
import numpy as np
import pytest

from payload_mpc_client import FailedPrecondition, GrpcClient, InvalidArgument, NotFound, Unavailable


def test_in_band_errors_keep_the_stream_usable(grpc_client: GrpcClient) -> None:
    info = grpc_client.create_session()
    try:
        with grpc_client.step_stream() as stream:
            assert stream.step(info.id, 0, np.zeros(8)).k == 0

            with pytest.raises(FailedPrecondition) as e:
                stream.step(info.id, 5, np.zeros(8))
            assert e.value.field == "k" and e.value.status == grpc.StatusCode.FAILED_PRECONDITION
            assert not stream.closed

            assert stream.step(info.id, 1, np.zeros(8)).k == 1

            with pytest.raises(InvalidArgument) as invalid:
                stream.step(info.id, 2, np.zeros(3))
            assert invalid.value.field == "outputs" and invalid.value.code == "INVALID_ARGUMENT"

            with pytest.raises(NotFound) as missing:
                stream.step("f" * 32, 0, np.zeros(8))
            assert missing.value.field == "session_id"

            r = stream.step(info.id, 2, np.zeros(8), setpoint=[0, 0, 1, 0, 0, 0, 0, 0])
            assert r.k == 2 and r.u.shape == (4,)
        assert stream.closed
        with pytest.raises(Unavailable):
            stream.step(info.id, 3, np.zeros(8))
        assert grpc_client.get_session(info.id).next_k == 3
    finally:
        grpc_client.delete_session(info.id)


def test_stream_replies_match_unary_steps(grpc_client: GrpcClient) -> None:
    a = grpc_client.create_session()
    b = grpc_client.create_session()
    try:
        with grpc_client.step_stream() as stream:
            for k in range(5):
                y = np.full(8, 0.02 * k)
                np.testing.assert_array_equal(stream.step(a.id, k, y).u, grpc_client.step(b.id, k, y).u)
    finally:
        grpc_client.delete_session(a.id)
        grpc_client.delete_session(b.id)
