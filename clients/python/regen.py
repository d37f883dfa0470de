#!/usr/bin/env python3
"""Regenerates the committed gRPC stubs of payload_mpc.v1 from the repository's proto file.

Run from anywhere: ``python clients/python/regen.py`` (needs the ``grpcio-tools`` pinned in
the package's ``test`` extra). The stubs land in
``src/payload_mpc_client/_proto/payload_mpc/v1/`` with the import of ``controller_pb2`` made
package-relative, so they never clash with another package named ``payload_mpc``. The
stub-drift test calls :func:`generate` into a temporary directory and compares.
"""

from __future__ import annotations

import argparse
import pathlib
import sys

HERE = pathlib.Path(__file__).resolve().parent
PROTO_ROOT = HERE.parent.parent / "proto"
PROTO_FILE = "payload_mpc/v1/controller.proto"
STUB_ROOT = HERE / "src" / "payload_mpc_client" / "_proto"
GENERATED = (
    "payload_mpc/v1/controller_pb2.py",
    "payload_mpc/v1/controller_pb2.pyi",
    "payload_mpc/v1/controller_pb2_grpc.py",
)
# grpcio-tools writes an absolute import of the message module into the service stub.
_ABSOLUTE_IMPORT = "from payload_mpc.v1 import controller_pb2 as"
_RELATIVE_IMPORT = "from . import controller_pb2 as"


def generate(out_dir: pathlib.Path, proto_root: pathlib.Path = PROTO_ROOT) -> list[pathlib.Path]:
    """Generates the three stub files under ``out_dir`` (laid out by proto package path) and
    returns their paths; raises ``RuntimeError`` if protoc fails."""
    from grpc_tools import protoc  # imported here: only regeneration needs grpcio-tools

    out_dir.mkdir(parents=True, exist_ok=True)
    include = pathlib.Path(protoc.__file__).resolve().parent / "_proto"
    args = [
        "grpc_tools.protoc",
        f"-I{proto_root}",
        f"-I{include}",
        f"--python_out={out_dir}",
        f"--pyi_out={out_dir}",
        f"--grpc_python_out={out_dir}",
        PROTO_FILE,
    ]
    if protoc.main(args) != 0:
        raise RuntimeError(f"protoc failed: {' '.join(args)}")
    grpc_stub = out_dir / "payload_mpc/v1/controller_pb2_grpc.py"
    text = grpc_stub.read_text()
    if _ABSOLUTE_IMPORT not in text:
        raise RuntimeError(f"{grpc_stub}: the expected import `{_ABSOLUTE_IMPORT}` is not there")
    grpc_stub.write_text(text.replace(_ABSOLUTE_IMPORT, _RELATIVE_IMPORT))
    return [out_dir / name for name in GENERATED]


def main(argv: list[str] | None = None) -> int:
    """Command line: regenerate into the package (default) or into ``--out``."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=pathlib.Path, default=STUB_ROOT, help="output root (default: the package)")
    args = parser.parse_args(argv)
    for path in generate(args.out):
        print(path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
