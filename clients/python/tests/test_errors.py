"""Refusals carry the server's code and field on both transports: wrong lengths, wrong k, unknown sessions, invalid settings."""

from __future__ import annotations

import grpc
import numpy as np
import pytest

from payload_mpc_client import (
    BaseClient,
    Conflict,
    FailedPrecondition,
    GrpcClient,
    InvalidArgument,
    NotFound,
    PayloadMpcError,
)


def expected_status(client: BaseClient, http: int, code: grpc.StatusCode) -> object:
    return code if isinstance(client, GrpcClient) else http


@pytest.fixture
def key(client: BaseClient):
    """A fresh session's (id, secret)."""
    info = client.create_session()
    assert info.secret is not None
    yield info.id, info.secret
    client.delete_session(info.id, secret=info.secret)


def test_wrong_output_length_names_outputs(client: BaseClient, key: tuple[str, str]) -> None:
    session_id, secret = key
    with pytest.raises(InvalidArgument) as e:
        client.step(session_id, 0, np.zeros(7), secret=secret)
    err = e.value
    assert err.code == "INVALID_ARGUMENT"
    assert err.status == expected_status(client, 422, grpc.StatusCode.INVALID_ARGUMENT)
    assert err.field == "outputs"
    assert "8" in err.description and "7" in err.description
    assert [v.field for v in err.violations] == ["outputs"]
    # A rejected step changes nothing: k = 0 is still the next index.
    assert client.get_session(session_id, secret=secret).next_k == 0
    assert client.step(session_id, 0, np.zeros(8), secret=secret).k == 0


def test_non_finite_output_names_the_entry(client: BaseClient, key: tuple[str, str]) -> None:
    session_id, secret = key
    """The server names it over gRPC; over REST (JSON has no infinity) the client does, alike."""
    y = np.zeros(8)
    y[3] = np.inf
    with pytest.raises(InvalidArgument) as e:
        client.step(session_id, 0, y, secret=secret)
    assert e.value.field == "outputs[3]"
    assert "finite" in e.value.description
    with pytest.raises(InvalidArgument) as e:
        client.run_mission({"duration": float("nan")})
    # REST: refused before sending; gRPC: the server names the field in the document.
    assert e.value.field in ("body", "duration", "mission_json")


def test_wrong_k_is_a_failed_precondition(client: BaseClient, key: tuple[str, str]) -> None:
    session_id, secret = key
    client.step(session_id, 0, np.zeros(8), secret=secret)
    with pytest.raises(FailedPrecondition) as e:
        client.step(session_id, 5, np.zeros(8), secret=secret)
    err = e.value
    assert isinstance(err, Conflict)
    assert err.code == "FAILED_PRECONDITION"
    assert err.status == expected_status(client, 409, grpc.StatusCode.FAILED_PRECONDITION)
    assert err.field == "k"
    assert "1" in err.description and "5" in err.description
    assert client.step(session_id, 1, np.zeros(8), secret=secret).k == 1


def test_unknown_session_is_not_found(client: BaseClient) -> None:
    missing = "0" * 32
    for call in (
        # An unknown id is not found whatever the secret.
        lambda: client.get_session(missing, secret="0" * 64),
        lambda: client.step(missing, 0, np.zeros(8), secret=""),
        lambda: client.reset_session(missing, secret="0" * 64),
        lambda: client.delete_session(missing, secret="0" * 64),
    ):
        with pytest.raises(NotFound) as e:
            call()
        assert e.value.code == "NOT_FOUND"
        assert e.value.status == expected_status(client, 404, grpc.StatusCode.NOT_FOUND)
        assert e.value.field in ("id", "session_id")
        assert missing in e.value.description


def test_invalid_controller_names_the_field(client: BaseClient) -> None:
    with pytest.raises(InvalidArgument) as e:
        client.create_session(controller={"ny": 0})
    assert e.value.field == "controller.ny"
    with pytest.raises(InvalidArgument) as e:
        client.create_session(reference=[1, 2, 3])
    assert e.value.field == "reference"


def test_full_state_session_needs_the_state(client: BaseClient) -> None:
    info = client.create_session(controller={"estimator": "full-state"})
    secret = info.secret or ""
    try:
        with pytest.raises(InvalidArgument) as e:
            client.step(info.id, 0, np.zeros(8), secret=secret)
        assert e.value.field == "state"
        with pytest.raises(InvalidArgument) as e:
            client.step(info.id, 0, np.zeros(8), state=np.zeros(15), secret=secret)
        assert e.value.field == "state"
    finally:
        client.delete_session(info.id, secret=secret)


def test_invalid_mission_names_the_field(client: BaseClient) -> None:
    with pytest.raises(InvalidArgument) as e:
        client.run_mission({"duration": -1})
    assert e.value.field == "duration"  # the same path on both transports
    assert e.value.field.endswith("duration")
    with pytest.raises(InvalidArgument) as e:
        client.run_mission({"no_such_field": 1})
    assert e.value.field is not None and e.value.field.endswith("no_such_field")


def test_errors_are_payload_mpc_errors(client: BaseClient) -> None:
    with pytest.raises(PayloadMpcError) as e:
        client.get_session("not-a-session", secret="")
    assert "NOT_FOUND" in str(e.value)


def test_unreachable_server_is_unavailable() -> None:
    from payload_mpc_client import RestClient, Unavailable

    with RestClient("http://127.0.0.1:9", timeout=2.0) as c:
        with pytest.raises(Unavailable):
            c.list_sessions()
        assert c.health() is False
    with GrpcClient("127.0.0.1:9", timeout=2.0) as g:
        with pytest.raises(Unavailable):
            g.list_sessions()
        assert g.health() is False
