#!/usr/bin/env bash
# Runs every test of the project: the Rust workspace (library, server, Rust client; unit,
# integration, CLI, doc tests), a 30-s soak, the OpenAPI property test, then the Python
# client's pytest suite against a live server.
# This is the README's test command; .ci/run calls exactly this script.
#
# Needs the Rust toolchain, Python 3 and curl, with network access to crates.io and PyPI; with
# npm (and the npm registry) it also installs `buf` for the gRPC reflection recipe test. It
# installs nothing outside target/ (a virtualenv, an npm prefix, their download caches), so
# `cargo clean` removes it all. Tests that need a program it does not install (nginx for the
# deploy test) run when the program is there and are listed as skipped when it is not.
set -euo pipefail
cd "$(dirname "$0")/.."
root=$(pwd)
skipped=()

# Each section is announced with the time since the start, so a slow one shows.
started=$SECONDS
section() {
  local t=$((SECONDS - started))
  printf '== [%d:%02d] %s\n' $((t / 60)) $((t % 60)) "$1" >&2
}

# Download caches stay under target/ too.
export npm_config_cache="$root/target/npm-cache" PIP_CACHE_DIR="$root/target/pip-cache"

# `buf curl` speaks gRPC through server reflection; tests/integration/recipes.rs runs the README's grpc
# recipe with it (grpcurl is not packaged here). Pinned, installed under target/node. Without
# npm the recipe test runs the curl recipes only and says so.
buf="$root/target/node/node_modules/.bin/buf"
if command -v npm > /dev/null; then
  section "buf (npm @bufbuild/buf) for the gRPC reflection recipe"
  if [ ! -x "$buf" ] || [ "$("$buf" --version)" != "1.76.0" ]; then
    mkdir -p "$root/target/node"
    npm install --silent --no-audit --no-fund --prefix "$root/target/node" @bufbuild/buf@1.76.0 > /dev/null
  fi
  export PAYLOAD_MPC_BUF="$buf"
else
  skipped+=("the gRPC reflection recipe (buf curl): no npm")
fi

# nginx is the proxy of docs/deploy.md, which tests/integration/deploy.rs runs for real when nginx is on
# the machine (PATH or /usr/sbin). This script does not install it; .ci/run does, for CI.
# A PAYLOAD_MPC_NGINX set by the caller is kept as it is: the test then must run (and fails
# loudly if the path is wrong).
nginx=$(command -v nginx || { [ -x /usr/sbin/nginx ] && echo /usr/sbin/nginx; } || true)
if [ -n "${PAYLOAD_MPC_NGINX:-}" ]; then
  :
elif [ -n "$nginx" ]; then
  export PAYLOAD_MPC_NGINX="$nginx"
else
  skipped+=("the two-server deploy test behind nginx (tests/integration/deploy.rs): no nginx")
fi
if [ ${#skipped[@]} -gt 0 ]; then
  echo "== optional tests that will be skipped:" >&2
  printf '   - %s\n' "${skipped[@]}" >&2
fi

# Both Python environments (the client's tests, the OpenAPI property test) are prepared in the
# background while the Rust workspace builds: creating a virtualenv and installing wheels is
# mostly download and unpacking, so its minute or two hides behind the compile.
venv="$root/target/py-venv"
setup_log="$root/target/python-setup.log"
mkdir -p "$root/target"
section "Python environments: preparing in the background (log: target/python-setup.log)"
(
  if [ ! -x "$venv/bin/python" ]; then
    python3 -m venv "$venv" || {
      echo "error: python3 -m venv failed; on Debian or Ubuntu install python3-venv first"
      exit 1
    }
  fi
  "$venv/bin/python" -m pip install --quiet --disable-pip-version-check --upgrade pip
  "$venv/bin/python" -m pip install --quiet --disable-pip-version-check "$root/clients/python[test]"
  "$root/tests/openapi/run.sh" prepare
) > "$setup_log" 2>&1 &
python_setup=$!
# A failure elsewhere stops the setup too, rather than leaving it running.
trap 'kill "$python_setup" 2> /dev/null || true' EXIT

section "Rust workspace"
# The core example is built and run on its own below (without the default features); built
# here as well it would only be built twice.
cargo test --workspace --exclude payload-mpc-core-example --locked
target_dir="${CARGO_TARGET_DIR:-$root/target}"

# The benches are not built by `cargo test`, and a change to a type they construct broke them
# unseen once: build them (with the test profile's dependencies, so only the bench binaries).
section "benches build"
cargo test --locked --benches --no-run

# The soak, 30 s: 256 sessions at 100 Hz over StepStream while sweeps run and REST sessions
# churn, judged by the example's own verdict (no error or stall, every session stepping,
# abandoned sessions evicted, memory flat). It judges its own process's memory, so it is a
# process of its own; `cargo test` has just built it.
section "soak, 30 s (examples/soak)"
"$target_dir/debug/examples/soak" --duration-s 30 --report-every-s 5 --max-rss-growth 0.25

# The core alone (model, mpc, sim: no service, transport or store crate; tests/integration/layering.rs
# checks that Cargo.toml keeps those optional): a package that depends on the library without
# its default features builds and flies its missions.
section "the core alone (default-features = false) and its example"
cargo run --locked --quiet --profile test -p payload-mpc-core-example

# The server binary the Python tests start: the one `cargo test` just built.
export PAYLOAD_MPC_BIN="$target_dir/debug/payload-mpc"

section "Python environments: waiting for the background setup"
if ! wait "$python_setup"; then
  cat "$setup_log" >&2
  echo "error: preparing the Python environments failed (above, and in target/python-setup.log)" >&2
  exit 1
fi

# Property test of the REST API against its own OpenAPI document (schemathesis, quick profile:
# fixed seed, 100 examples per operation, with and without a token; its own venv under target/).
section "OpenAPI property test (schemathesis against a live server)"
"$root/tests/openapi/run.sh"

section "Python client"
MPLBACKEND=Agg "$venv/bin/python" -m pytest -q "$root/clients/python/tests"

section "all tests passed"
if [ ${#skipped[@]} -gt 0 ]; then
  echo "== skipped (optional):" >&2
  printf '   - %s\n' "${skipped[@]}" >&2
fi
