#!/usr/bin/env bash
# The README's shell recipes for payload-mpc, runnable end to end against a live server:
#   payload-mpc serve &            # in another terminal
#   bash scripts/recipes.sh        # runs every recipe below, in order
# Each block is meant to be pasted on its own as well. Needs curl and python3 (for reading
# JSON); the last block needs `buf` (npm install @bufbuild/buf) and is skipped without it.
# Environment: BASE (REST, default http://127.0.0.1:8080), GRPC (default 127.0.0.1:50051),
# TOKEN (bearer token, when the server has --auth-token), OUT (where files go, default .),
# BUF (the buf binary, default `buf` on PATH).
# The project's tests run this script against a server they start (tests/integration/recipes.rs).
set -euo pipefail
BASE=${BASE:-http://127.0.0.1:8080}
GRPC=${GRPC:-127.0.0.1:50051}
OUT=${OUT:-.}
BUF=${BUF:-buf}
AUTH=()
if [ -n "${TOKEN:-}" ]; then AUTH=(-H "authorization: Bearer $TOKEN"); fi
# curl that fails on an HTTP error but still prints the problem document the server sent.
# (--fail-with-body needs curl 7.76 or later.)
api() { curl -sS --fail-with-body ${AUTH[@]+"${AUTH[@]}"} -H 'content-type: application/json' "$@"; }
# Reads one field of the JSON on stdin: json_get id, json_get metrics.max_swing.alpha.
json_get() { python3 -c 'import sys, json
v = json.load(sys.stdin)
for key in sys.argv[1].split("."):
    v = v[int(key)] if isinstance(v, list) else v[key]
print(v if not isinstance(v, (dict, list)) else json.dumps(v))' "$1"; }

echo "== 1. Create a session (the paper's controller; full-state so a step may carry the state)"
# The reply holds the session's secret, once: every later call on the session sends it.
api -X POST "$BASE/v1/sessions" -d '{"controller": {"estimator": "full-state"}}' > "$OUT/session.json"
ID=$(json_get id < "$OUT/session.json")
SECRET=$(json_get secret < "$OUT/session.json")
echo "session $ID (secret kept: ${#SECRET} hex digits)"

echo "== 2. Step it: k = 0 at rest on the ground, full state given"
api -X POST "$BASE/v1/sessions/$ID/step" -H "x-session-secret: $SECRET" \
    -d '{"k": 0, "outputs": [0,0,0,0,0,0,0,0], "state": [0,0,0,0,0,0,0,0,0,0,0,0,0,0,0,0]}' > "$OUT/step.json"
echo "u = $(json_get u < "$OUT/step.json"), status $(json_get status < "$OUT/step.json")"

echo "== 3. A rejected step (7 outputs) names the field and changes nothing"
if api -X POST "$BASE/v1/sessions/$ID/step" -H "x-session-secret: $SECRET" \
    -d '{"k": 1, "outputs": [0,0,0,0,0,0,0]}' > "$OUT/problem.json" 2> /dev/null; then
  echo "unexpected: a 7-output step was accepted" >&2; exit 1
fi
FIELD=$(json_get errors.0.field < "$OUT/problem.json")
echo "HTTP $(json_get status < "$OUT/problem.json") $(json_get title < "$OUT/problem.json"): $FIELD: $(json_get errors.0.message < "$OUT/problem.json")"
api "$BASE/v1/sessions/$ID" -H "x-session-secret: $SECRET" | json_get next_k | sed 's/^/next k still /'

echo "== 4. Without its secret the session does not open (nor with another session's)"
if api "$BASE/v1/sessions/$ID" > "$OUT/denied.json" 2> /dev/null; then
  echo "unexpected: a session opened without its secret" >&2; exit 1
fi
echo "HTTP $(json_get status < "$OUT/denied.json") $(json_get title < "$OUT/denied.json"): $(json_get errors.0.field < "$OUT/denied.json")"

echo "== 5. Delete it"
api -X DELETE "$BASE/v1/sessions/$ID" -H "x-session-secret: $SECRET" -o /dev/null -w 'HTTP %{http_code}\n'

echo "== 6. Fly the paper mission (10 s on the nonlinear plant) and read its metrics"
api -X POST "$BASE/v1/missions" -d '{}' > "$OUT/paper.json"
echo "termination $(json_get termination.kind < "$OUT/paper.json"); max |alpha| $(json_get metrics.max_swing.alpha < "$OUT/paper.json") rad, max |beta| $(json_get metrics.max_swing.beta < "$OUT/paper.json") rad"
echo "settling (s): $(json_get metrics.settling_time < "$OUT/paper.json")"

echo "== 7. The same mission as a figure (the paper's Figure 2 panels) and as CSV"
api -X POST "$BASE/v1/missions?format=svg" -d '{}' -o "$OUT/paper.svg"
api -X POST "$BASE/v1/missions?format=csv" -d '{"duration": 2}' -o "$OUT/paper.csv"
echo "wrote $OUT/paper.svg ($(wc -c < "$OUT/paper.svg") bytes) and $OUT/paper.csv ($(wc -l < "$OUT/paper.csv") lines)"

echo "== 8. Compare the control laws on it (Figure 3 as SVG)"
api -X POST "$BASE/v1/missions?format=svg&compare=true" -d '{"duration": 5}' -o "$OUT/compare.svg"
echo "wrote $OUT/compare.svg ($(wc -c < "$OUT/compare.svg") bytes)"

echo "== 9. Sweep payload mass x cable length (2 x 2 missions of 5 s), poll until done"
SWEEP=$(api -X POST "$BASE/v1/sweeps" \
    -d '{"base": {"duration": 5}, "grid": {"plant.payload_mass": [0.02, 0.04], "plant.cable_length": [0.3, 0.5]}}' | json_get id)
for _ in $(seq 240); do   # at most 2 minutes
  api "$BASE/v1/sweeps/$SWEEP" > "$OUT/sweep.json"
  STATE=$(json_get state < "$OUT/sweep.json")
  echo "sweep $SWEEP: $STATE, $(json_get done < "$OUT/sweep.json")/$(json_get total < "$OUT/sweep.json")"
  [ "$STATE" = running ] || break
  sleep 0.5
done
if [ "$STATE" = running ]; then echo "the sweep did not finish within 2 minutes" >&2; exit 1; fi
python3 -c 'import sys, json
for r in json.load(sys.stdin)["results"]:
    print("mission %d: max |beta| %.4f rad" % (r["index"], r["metrics"]["max_swing"]["beta"]))' < "$OUT/sweep.json"

echo "== 10. gRPC through server reflection (no proto file): list the methods, create a session"
if command -v "$BUF" > /dev/null; then
  GRPC_AUTH=()
  if [ -n "${TOKEN:-}" ]; then GRPC_AUTH=(-H "authorization: Bearer $TOKEN"); fi
  "$BUF" curl --protocol grpc --http2-prior-knowledge --list-methods "http://$GRPC"
  "$BUF" curl --protocol grpc --http2-prior-knowledge ${GRPC_AUTH[@]+"${GRPC_AUTH[@]}"} -d '{"reference": [1, 2, 3, 0, 0, 0, 0, 0]}' \
      "http://$GRPC/payload_mpc.v1.Controller/CreateSession" > "$OUT/grpc-session.json"
  GID=$(json_get id < "$OUT/grpc-session.json")
  # The secret as metadata on every call on the session; the id too, for proxies that route by it.
  GSESSION=(-H "x-session-secret: $(json_get secret < "$OUT/grpc-session.json")" -H "x-session-id: $GID")
  echo "gRPC session $GID"
  "$BUF" curl --protocol grpc --http2-prior-knowledge ${GRPC_AUTH[@]+"${GRPC_AUTH[@]}"} "${GSESSION[@]}" \
      -d "{\"session_id\": \"$GID\", \"k\": 0, \"outputs\": [0,0,0,0,0,0,0,0]}" \
      "http://$GRPC/payload_mpc.v1.Controller/Step" > "$OUT/grpc-step.json"
  echo "gRPC step: u = $(json_get u < "$OUT/grpc-step.json"), status $(json_get status < "$OUT/grpc-step.json")"
  "$BUF" curl --protocol grpc --http2-prior-knowledge ${GRPC_AUTH[@]+"${GRPC_AUTH[@]}"} "${GSESSION[@]}" \
      -d "{\"session_id\": \"$GID\"}" "http://$GRPC/payload_mpc.v1.Controller/DeleteSession" > /dev/null
else
  echo "skipped: no \`$BUF\` (npm install @bufbuild/buf, or set BUF)"
fi
echo "== all recipes ran"
