"""Sessions and steps over both transports: create, get, list, step, retry, reset, delete, and that both transports answer alike."""

from __future__ import annotations

import numpy as np
import pytest

from payload_mpc_client import BaseClient, GrpcClient, NotFound, RestClient, SessionInfo, StepResult

HOVER = np.zeros(8)
STATUSES = {"optimal", "softened", "saturated", "infeasible", "solver_failure", "deadline"}


def test_health(client: BaseClient) -> None:
    assert client.health() is True


def test_create_get_list_reset_delete(operator_client: BaseClient) -> None:
    client = operator_client  # listing is an operator's call: a server with a token
    reference = [0.5, 1.0, 1.5, 0, 0, 0, 0, 0]
    info = client.create_session(
        controller={"estimator": "full-state", "ny": 12}, reference=reference, deadline_us=50_000.0
    )
    assert isinstance(info, SessionInfo)
    assert len(info.id) == 32 and int(info.id, 16) >= 0
    assert (info.next_k, info.kind, info.estimator, info.ny, info.nu) == (0, "mpc", "full-state", 12, 3)
    assert info.ts == pytest.approx(0.1)
    np.testing.assert_array_equal(info.reference, reference)
    assert info.deadline_us == pytest.approx(50_000.0)
    assert info.last_status is None
    assert info.controller["estimator"] == "full-state" and info.controller["ny"] == 12
    secret = info.secret
    assert secret is not None and len(secret) == 64 and int(secret, 16) >= 0
    assert secret not in repr(info), "repr leaves the secret out"
    try:
        got = client.get_session(info.id, secret=secret)
        assert got.id == info.id and got.secret is None, "only the create reply carries the secret"
        listed = {s.id: s for s in client.list_sessions()}
        assert info.id in listed and listed[info.id].secret is None

        r = client.step(info.id, 0, HOVER, state=np.zeros(16), secret=secret)
        assert isinstance(r, StepResult)
        assert r.k == 0 and r.status in STATUSES
        assert r.u.shape == (4,) and r.body_torques.shape == (3,) and r.d_hat.shape == (8,) and r.du.shape == (4,)
        assert 0.0 < r.u[0] <= 2 * 0.43 * 9.8 + 1e-9, "thrust within its default bounds"
        np.testing.assert_allclose(r.du, r.u - [0.43 * 9.8, 0, 0, 0], atol=1e-12)
        assert isinstance(r.active_constraints, list) and isinstance(r.slacks, dict)
        assert r.iterations >= 0 and r.solve_time_us > 0
        # Full state: no filter bank, so nothing to weigh and the one design.
        assert r.model_in_use == 0 and r.model_weights.shape == (0,)

        after = client.get_session(info.id, secret=secret)
        assert after.next_k == 1 and after.last_status == r.status

        again = client.step(info.id, 0, HOVER, state=np.zeros(16), secret=secret)
        np.testing.assert_array_equal(again.u, r.u)  # a retry answers the cached reply
        assert client.get_session(info.id, secret=secret).next_k == 1

        second = client.step(info.id, 1, HOVER, state=np.zeros(16), setpoint=[1, 1, 1, 0, 0, 0, 0, 0], secret=secret)
        assert second.k == 1
        preview = np.tile([1, 2, 3, 0, 0, 0, 0, 0], (4, 1))
        third = client.step(info.id, 2, HOVER, state=np.zeros(16), preview=preview, secret=secret)
        assert third.k == 2

        reset = client.reset_session(info.id, secret=secret)
        assert reset.next_k == 0
        assert client.step(info.id, 0, HOVER, state=np.zeros(16), secret=secret).k == 0
    finally:
        client.delete_session(info.id, secret=secret)
    with pytest.raises(NotFound):
        client.get_session(info.id, secret=secret)
    assert info.id not in {s.id for s in client.list_sessions()}


def test_empty_create_is_the_default_controller(client: BaseClient) -> None:
    info = client.create_session()
    try:
        assert (info.kind, info.estimator, info.ny) == ("mpc", "kalman", 15)
        np.testing.assert_array_equal(info.reference, [1, 2, 3, 0, 0, 0, 0, 0])
        assert info.deadline_us is None
        # Its filter's cable bank: three models weighed; at hover the first step is evenly
        # explained, so the controller's own design computes it.
        r = client.step(info.id, 0, HOVER, secret=info.secret or "")
        assert r.model_in_use == 0 and r.model_weights.shape == (3,)
        assert abs(r.model_weights.sum() - 1.0) < 1e-9
        # Its torque adaptation: nothing learnt from the first measurement; nor noise.
        np.testing.assert_array_equal(r.torque_gain, [1.0, 1.0, 1.0])
        np.testing.assert_array_equal(r.learnt_noise, [0.0, 0.0, 0.0])
    finally:
        client.delete_session(info.id, secret=info.secret or "")


def test_the_step_reports_the_position_noise_it_learnt(client: BaseClient) -> None:
    """Told nothing, hovering under 5 mm of position noise, the controller learns it from its
    residuals and says so in every step's ``learnt_noise``."""
    info = client.create_session(reference=np.zeros(8))
    rng = np.random.default_rng(5)
    try:
        for k in range(150):
            y = HOVER.copy()
            y[:3] = rng.normal(0.0, 0.005, 3)
            r = client.step(info.id, k, y, secret=info.secret or "")
        assert r.learnt_noise.shape == (3,)
        assert np.all((r.learnt_noise > 0.0035) & (r.learnt_noise < 0.0065)), r.learnt_noise
    finally:
        client.delete_session(info.id, secret=info.secret or "")


def test_unbounded_sides_round_trip(client: BaseClient) -> None:
    """None (REST's null) and ±inf (gRPC's unbounded) both mean "no bound" on either transport."""
    controller = {"constraints": {"rates": {"lower": [None, -np.inf, -1.0, -1.0], "upper": [np.inf, None, 1.0, 1.0]}}}
    info = client.create_session(controller=controller)
    try:
        rates = info.controller["constraints"]["rates"]
        assert rates["lower"] == [None, None, -1.0, -1.0]
        assert rates["upper"] == [None, None, 1.0, 1.0]
    finally:
        client.delete_session(info.id, secret=info.secret or "")


def test_transports_agree(grpc_client: GrpcClient, rest_client: RestClient) -> None:
    """The same steps give bit-identical inputs over gRPC and REST."""
    rng = np.random.default_rng(7)
    measurements = [rng.normal(scale=0.05, size=8) for _ in range(5)]
    replies = []
    for c in (grpc_client, rest_client):
        info = c.create_session()
        try:
            replies.append([c.step(info.id, k, y, secret=info.secret or "").u for k, y in enumerate(measurements)])
        finally:
            c.delete_session(info.id, secret=info.secret or "")
    for a, b in zip(*replies):
        np.testing.assert_array_equal(a, b)


def test_step_bounds_move_the_sessions_bounds_over_the_horizon(client: BaseClient) -> None:
    """A step's ``bounds`` caps the thrust over its horizon on either transport; a side the
    session does not bound is refused naming the field, and changes nothing."""
    from payload_mpc_client import InvalidArgument

    capped = {"inputs": [{"upper": [4.5, None, None, None]}]}
    free, held = client.create_session(), client.create_session()
    try:
        u_free = client.step(free.id, 0, HOVER, secret=free.secret or "").u
        u_held = client.step(held.id, 0, HOVER, secret=held.secret or "", bounds=capped).u
        assert u_free[0] > 4.6 and u_held[0] <= 4.5 + 1e-9, (u_free, u_held)
        psi = {"outputs": [{"upper": [None, None, None, 0.1, None, None, None, None]}]}
        with pytest.raises(InvalidArgument) as e:
            client.step(held.id, 1, HOVER, secret=held.secret or "", bounds=psi)
        assert e.value.field == "bounds.outputs[0].upper[3]"
        assert client.get_session(held.id, secret=held.secret or "").next_k == 1
    finally:
        for s in (free, held):
            client.delete_session(s.id, secret=s.secret or "")


def test_a_nonlinear_session_runs_at_its_own_rate(client: BaseClient) -> None:
    info = client.create_session(controller={"kind": "nonlinear"})
    try:
        assert info.kind == "nonlinear" and info.controller["ts"] == 0.01
        assert client.step(info.id, 0, HOVER, secret=info.secret or "").path == "nonlinear"
    finally:
        client.delete_session(info.id, secret=info.secret or "")
