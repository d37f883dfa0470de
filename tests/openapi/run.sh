#!/usr/bin/env bash
# Property-tests the REST API against its own OpenAPI document: schemathesis drives a live
# `payload-mpc serve`, once without and once with a bearer token, and the run fails on any 5xx,
# a crash (the server must still answer /healthz, and log no panic or error), an undocumented
# status code or content type, a response that breaks its schema, or a schema-violating request
# the server accepts.
#
#   tests/openapi/run.sh          the quick profile (scripts/test-all.sh): fixed seed, about a minute
#   tests/openapi/run.sh long     many more examples and a fresh seed (printed; SEED=… replays it)
#   tests/openapi/run.sh prepare  only create the virtualenv and install the tools (test-all.sh
#                                 runs it in the background while the Rust workspace builds)
#
# Environment: PAYLOAD_MPC_BIN (the server; default target/debug/payload-mpc, built when
# missing), SEED and EXAMPLES (override the profile's). Tools go to a virtualenv under
# target/ (target/openapi-venv, pinned by tests/openapi/requirements.txt); logs and JUnit
# reports to target/openapi-report/.
#
# The server runs with --max-sweep-missions 4 --max-mission-steps 20000 so that generated
# missions and sweeps stay small (a valid sweep of 10-s missions could otherwise run for
# minutes); the limits themselves are what makes the bigger ones refused, and tests/integration/hostile.rs
# tests those at their defaults.
set -euo pipefail
cd "$(dirname "$0")/../.."
root=$(pwd)
here="$root/tests/openapi"

profile="${1:-quick}"
case "$profile" in
  quick) examples="${EXAMPLES:-100}"; seed="${SEED:-20261212}" ;;
  long) examples="${EXAMPLES:-1000}"; seed="${SEED:-$((RANDOM * 32768 + RANDOM))}" ;;
  prepare) ;;
  *) echo "usage: $0 [quick|long|prepare]" >&2; exit 2 ;;
esac

venv="$root/target/openapi-venv"
if [ ! -x "$venv/bin/python" ]; then
  python3 -m venv "$venv"
fi
# Install only when the pins changed since the last install (a re-run costs nothing).
if ! cmp -s "$here/requirements.txt" "$venv/requirements.installed"; then
  "$venv/bin/python" -m pip install --quiet --disable-pip-version-check -r "$here/requirements.txt"
  cp "$here/requirements.txt" "$venv/requirements.installed"
fi
py="$venv/bin/python"
[ "$profile" = prepare ] && exit 0

bin="${PAYLOAD_MPC_BIN:-$root/target/debug/payload-mpc}"
if [ ! -x "$bin" ]; then
  cargo build --locked --bin payload-mpc
fi

out="$root/target/openapi-report"
mkdir -p "$out"

server_pid=""
stop_server() {
  if [ -n "$server_pid" ]; then
    kill "$server_pid" 2>/dev/null || true
    wait "$server_pid" 2>/dev/null || true
    server_pid=""
  fi
}
trap stop_server EXIT

# Starts the server with the extra flags "$@"; sets server_pid and http (host:port).
start_server() {
  local log="$1"; shift
  # A fresh durable store per run, beside the logs: the generated calls go through the store
  # as a deployed server's would.
  rm -f "$log.redb"
  "$bin" serve --grpc-addr 127.0.0.1:0 --http-addr 127.0.0.1:0 --log-format json --store "$log.redb" \
    --max-sweep-missions 4 --max-mission-steps 20000 "$@" > "$log.stdout" 2> "$log.stderr" &
  server_pid=$!
  http=""
  for _ in $(seq 200); do
    # The first stdout line is JSON naming the bound addresses.
    http=$(head -n 1 "$log.stdout" | "$py" -c 'import json, sys; print(json.loads(sys.stdin.readline())["fields"]["http"])' 2>/dev/null) && break
    if ! kill -0 "$server_pid" 2>/dev/null; then
      echo "the server exited at start:" >&2
      cat "$log.stdout" "$log.stderr" >&2
      exit 1
    fi
    sleep 0.1
  done
  if [ -z "$http" ]; then
    echo "the server did not say its address within 20 s" >&2
    exit 1
  fi
}

# The server must still answer its liveness probe, and have logged no panic and no error.
check_alive() {
  local log="$1"
  if ! "$py" - "http://$http/healthz" <<'EOF'
import json, sys, urllib.request
with urllib.request.urlopen(sys.argv[1], timeout=10) as r:
    assert r.status == 200 and json.load(r) == {"status": "ok"}, "unexpected /healthz answer"
EOF
  then
    echo "the server no longer answers /healthz after the run" >&2
    return 1
  fi
  if grep -E 'panicked|"level":"ERROR"' "$log.stdout" "$log.stderr"; then
    echo "the server logged a panic or an error during the run (above)" >&2
    return 1
  fi
}

failed=0
# One schemathesis run; "$@" are extra schemathesis arguments.
run() {
  local name="$1"; shift
  echo "== schemathesis ($name): $examples examples per operation, seed $seed" >&2
  local started=$SECONDS
  # positive_data_acceptance ("every schema-valid request is accepted") is left out: the
  # mission and controller documents have rules JSON Schema cannot say (nu <= ny, ts a multiple
  # of dt, lower <= upper, duration / dt under the server's limit), so a valid-looking document
  # is rightly refused with a 422 naming the field. docs/reliability.md has the list.
  # Run from the report folder: schemathesis keeps its replay cache in the working directory.
  if ! (cd "$out" && timeout 900 "$venv/bin/schemathesis" --config-file "$here/schemathesis.toml" --no-color run \
      "http://$http/openapi.json" \
      --checks all --exclude-checks positive_data_acceptance \
      --max-examples "$examples" --seed "$seed" --generation-database none --workers 1 \
      --request-timeout 60 \
      --report junit --report-junit-path "$out/$name.junit.xml" \
      "$@" > "$out/$name.txt" 2>&1); then
    cat "$out/$name.txt"
    echo "schemathesis ($name) found failures (full output above, also in $out/$name.txt)" >&2
    failed=1
  else
    # The summary only: the per-phase counts and the closing line.
    sed -n '/^=* SUMMARY/,$p' "$out/$name.txt"
  fi
  echo "== schemathesis ($name) took $((SECONDS - started)) s" >&2
}

start_server "$out/open.server"
run open
check_alive "$out/open.server" || failed=1
stop_server

# With a token: every API route must refuse a missing or wrong one (401, documented), and
# answer as before with it.
token="openapi-property-test-token"
start_server "$out/auth.server" --auth-token "$token"
run auth -H "Authorization: Bearer $token"
check_alive "$out/auth.server" || failed=1
stop_server

if [ "$failed" -ne 0 ]; then
  echo "OpenAPI property test: FAILED (seed $seed; replay with SEED=$seed $0 $profile)" >&2
  exit 1
fi
echo "OpenAPI property test: passed (profile $profile, seed $seed)" >&2
