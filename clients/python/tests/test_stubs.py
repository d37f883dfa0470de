"""The committed gRPC stubs are what grpcio-tools generates from proto/ today, and they live under the client package."""

from __future__ import annotations

import importlib.util
import pathlib
import sys

import pytest

CLIENT_DIR = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(CLIENT_DIR))
import regen  # noqa: E402  (clients/python/regen.py)


def test_committed_stubs_match_a_fresh_generation(tmp_path: pathlib.Path) -> None:
    fresh = regen.generate(tmp_path)
    stale = []
    for generated, name in zip(fresh, regen.GENERATED):
        committed = regen.STUB_ROOT / name
        assert committed.is_file(), f"missing committed stub {committed}"
        if committed.read_bytes() != generated.read_bytes():
            stale.append(name)
    assert not stale, f"stubs out of date with proto/: {stale}; run clients/python/regen.sh and commit"


def test_installed_stubs_are_the_committed_ones() -> None:
    from payload_mpc_client._proto.payload_mpc.v1 import controller_pb2, controller_pb2_grpc

    for module, name in ((controller_pb2, regen.GENERATED[0]), (controller_pb2_grpc, regen.GENERATED[2])):
        assert module.__file__ is not None
        assert pathlib.Path(module.__file__).read_bytes() == (regen.STUB_ROOT / name).read_bytes()


def test_stubs_do_not_claim_the_payload_mpc_name() -> None:
    from payload_mpc_client._proto.payload_mpc.v1 import controller_pb2_grpc

    assert controller_pb2_grpc.payload__mpc_dot_v1_dot_controller__pb2.__name__ == (
        "payload_mpc_client._proto.payload_mpc.v1.controller_pb2"
    )
    spec = importlib.util.find_spec("payload_mpc")
    if spec is not None:  # some other package may own the name; it must not be ours
        assert "payload_mpc_client" not in str(spec.origin)


def test_drift_is_detected(tmp_path: pathlib.Path) -> None:
    """The comparison can fail: a proto with one more message generates different stubs."""
    proto_root = tmp_path / "proto"
    (proto_root / "payload_mpc" / "v1").mkdir(parents=True)
    text = (regen.PROTO_ROOT / regen.PROTO_FILE).read_text() + "\nmessage DriftProbe {\n  string probe = 1;\n}\n"
    (proto_root / regen.PROTO_FILE).write_text(text)
    fresh = regen.generate(tmp_path / "out", proto_root=proto_root)
    assert fresh[0].read_bytes() != (regen.STUB_ROOT / regen.GENERATED[0]).read_bytes()


if __name__ == "__main__":
    sys.exit(pytest.main([__file__]))
