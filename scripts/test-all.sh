#!/usr/bin/env bash
# Runs every test of the project: the Rust workspace (library, server, Rust client; unit,
# integration, CLI, doc tests), the OpenAPI property test, then the Python client's pytest
# suite against a live server.
# This is the README's test command; .ci/run calls exactly this script.
#
# Needs the Rust toolchain, Python 3 and curl, with network access to crates.io and PyPI; with
# npm (and the npm registry) it also installs `buf` for the gRPC reflection recipe test, and
# with apt-get (as root) Debian's nginx for the multi-server deploy test. Everything it installs
# goes under target/ (a virtualenv, an npm prefix), so `cargo clean` removes it.
set -euo pipefail
cd "$(dirname "$0")/.."
root=$(pwd)

# `buf curl` speaks gRPC through server reflection; tests/recipes.rs runs the README's grpc
# recipe with it (grpcurl is not packaged here). Pinned, installed under target/node. Without
# npm the recipe test runs the curl recipes only and says so.
buf="$root/target/node/node_modules/.bin/buf"
if command -v npm > /dev/null; then
  echo "== buf (npm @bufbuild/buf) for the gRPC reflection recipe" >&2
  if [ ! -x "$buf" ] || [ "$("$buf" --version)" != "1.76.0" ]; then
    mkdir -p "$root/target/node"
    npm install --silent --no-audit --no-fund --prefix "$root/target/node" @bufbuild/buf@1.76.0 > /dev/null
  fi
  export PAYLOAD_MPC_BUF="$buf"
else
  echo "== no npm: the gRPC reflection recipe (buf curl) will not be exercised" >&2
fi

# nginx (Debian's package) is the proxy of docs/deploy.md, which tests/deploy.rs runs for real.
# Installed with apt-get when it is missing and this script may (root, or passwordless sudo);
# without it the deploy test says it was skipped.
nginx=$(command -v nginx || { [ -x /usr/sbin/nginx ] && echo /usr/sbin/nginx; } || true)
if [ -z "$nginx" ] && command -v apt-get > /dev/null; then
  sudo=""
  [ "$(id -u)" -eq 0 ] || sudo="sudo -n"
  echo "== nginx (apt-get) for the multi-server deploy test" >&2
  if $sudo env DEBIAN_FRONTEND=noninteractive apt-get update -qq > /dev/null \
    && $sudo env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends nginx > /dev/null; then
    nginx=$(command -v nginx || echo /usr/sbin/nginx)
  else
    echo "== could not install nginx: the deploy test will be skipped" >&2
  fi
fi
if [ -n "$nginx" ] && [ -x "$nginx" ]; then
  export PAYLOAD_MPC_NGINX="$nginx"
fi

# The reference numbers live in ../shared/reference (MODEL.md §3); tests fail loudly without them.
echo "== Rust workspace" >&2
cargo test --workspace --locked

# The server binary the Python tests start: the one `cargo test` just built.
export PAYLOAD_MPC_BIN="${CARGO_TARGET_DIR:-$root/target}/debug/payload-mpc"

# Property test of the REST API against its own OpenAPI document (schemathesis, quick profile:
# fixed seed, 100 examples per operation, with and without a token; its own venv under target/).
echo "== OpenAPI property test (schemathesis against a live server)" >&2
"$root/tests/openapi/run.sh"

echo "== Python client" >&2
venv="$root/target/py-venv"
if [ ! -x "$venv/bin/python" ]; then
  python3 -m venv "$venv" || {
    echo "error: python3 -m venv failed; on Debian or Ubuntu install python3-venv first" >&2
    exit 1
  }
fi
"$venv/bin/python" -m pip install --quiet --disable-pip-version-check --upgrade pip
"$venv/bin/python" -m pip install --quiet --disable-pip-version-check "$root/clients/python[test]"
MPLBACKEND=Agg "$venv/bin/python" -m pytest -q "$root/clients/python/tests"
