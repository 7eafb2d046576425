#!/usr/bin/env bash
# `make test`: Schemathesis against /openapi.json of the real portrait-service binary, with
# the admin key, a temporary database and a simulated robot agent. Checks: no 5xx, and every
# response's status code, content type and body conform to the document. One real portrait
# is drawn first and its job id (plus a canceled job's) is handed to the fuzzer for half of
# the examples, so the job endpoints answer 200s and 409s, not only 404s.
# Env: PAINTER_BIN_DIR (default $CARGO_TARGET_DIR/debug), SCHEMATHESIS_EXAMPLES (per operation
# and pass, default 60), SCHEMATHESIS_SEED (default fixed, so a run is repeatable).
set -euo pipefail

here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
root="$(cd "$here/.." && pwd)"
bin="${PAINTER_BIN_DIR:-${CARGO_TARGET_DIR:-$root/target}/debug}"
examples="${SCHEMATHESIS_EXAMPLES:-60}"
seed="${SCHEMATHESIS_SEED:-20261212}"
venv="${SCHEMATHESIS_VENV:-$here/.venv-schemathesis}"
photo="$root/tests/fixtures/matplotlib_grace_hopper.jpg"

for b in portrait-service robot-agent; do
  [[ -x "$bin/$b" ]] || { echo "schemathesis: $bin/$b missing (cargo build --bins first)" >&2; exit 1; }
done
"$here/setup-schemathesis.sh" "$venv"

work="$(mktemp -d)"
pids=()
cleanup() {
  for p in "${pids[@]}"; do kill "$p" 2>/dev/null || true; done
  wait 2>/dev/null || true
  rm -rf "$work"
}
trap cleanup EXIT INT TERM

# Waits for a process to print `listening on ...` on stdout and echoes the address.
listening() {
  local out="$1" pid="$2"
  for _ in $(seq 1 300); do
    if grep -q '^listening on ' "$out" 2>/dev/null; then
      sed -n 's/^listening on \(http:\/\/\)\{0,1\}//p' "$out" | head -1
      return 0
    fi
    kill -0 "$pid" 2>/dev/null || break
    sleep 0.1
  done
  echo "schemathesis: $out: never listened" >&2
  return 1
}

"$bin/robot-agent" serve --listen 127.0.0.1:0 --driver sim --sim-speed 50 --robot-id fuzz-arm \
  > "$work/agent.out" 2> "$work/agent.log" &
pids+=($!)
agent="$(listening "$work/agent.out" "$!")" || { cat "$work/agent.log" >&2; exit 1; }

admin="fuzz-admin-$RANDOM$RANDOM"
# Rate limits off: the fuzzer is one client, and 429s would hide the handlers behind them.
GEMINI_API_KEY='' "$bin/portrait-service" serve --listen 127.0.0.1:0 \
  --database "sqlite://$work/fuzz.db" --admin-key "$admin" --robot "http://$agent" \
  --sketch-backend local --upload-rate 1000000 --upload-burst 1000000 \
  > "$work/service.out" 2> "$work/service.log" &
pids+=($!)
svc_pid=$!
svc="http://$(listening "$work/service.out" "$svc_pid")" || { cat "$work/service.log" >&2; exit 1; }
auth="Authorization: Bearer $admin"

# A job that is drawn to the end, and one canceled while it waits (python3 rather than curl:
# it is there wherever the venv is).
read -r done_id canceled_id < <(python3 - "$svc" "$admin" "$photo" <<'PY'
import json, sys, time, urllib.request
svc, key, photo = sys.argv[1:]
def call(method, path, body=None, ctype=None):
    req = urllib.request.Request(svc + path, data=body, method=method)
    req.add_header("Authorization", "Bearer " + key)
    if ctype:
        req.add_header("Content-Type", ctype)
    with urllib.request.urlopen(req, timeout=30) as r:
        return json.load(r)
data = open(photo, "rb").read()
done = call("POST", "/v1/jobs", data, "image/jpeg")["id"]
canceled = call("POST", "/v1/jobs", data, "image/jpeg")["id"]
call("POST", f"/v1/jobs/{canceled}/cancel")
for _ in range(600):
    state = call("GET", f"/v1/jobs/{done}")["state"]
    if state in ("done", "failed", "canceled"):
        break
    time.sleep(0.2)
if state != "done":
    sys.exit(f"schemathesis: the seed job ended {state}")
print(done, canceled)
PY
) || { tail -20 "$work/service.log" >&2; exit 1; }

cat > "$work/known-ids.toml" <<TOML
# The second pass: job paths get the real jobs, robot paths the real robot (first match wins).
[[operations]]
include-path-regex = "^/v1/jobs/\\\\{id\\\\}/(cancel|retry)$"
parameters = { id = "$canceled_id" }
[[operations]]
include-path-regex = "^/v1/jobs/\\\\{id\\\\}"
parameters = { id = "$done_id" }
[[operations]]
include-path-regex = "^/v1/robots/\\\\{id\\\\}"
parameters = { id = "fuzz-arm" }
TOML

# The 5xx the document promises: a reset, a sheet confirmation or a test drawing of a robot
# whose agent does not answer (the fuzzer registers robots at addresses where nothing listens) is 502
# robot_unreachable.
cat > "$work/base.toml" <<'TOML'
[[operations]]
include-name = "POST /v1/robots/{id}/reset"
checks.not_a_server_error.expected-statuses = ["2xx", "3xx", "4xx", "502"]
[[operations]]
include-name = "POST /v1/robots/{id}/sheet"
checks.not_a_server_error.expected-statuses = ["2xx", "3xx", "4xx", "502"]
[[operations]]
include-name = "GET /v1/robots/{id}/test.png"
checks.not_a_server_error.expected-statuses = ["2xx", "3xx", "4xx", "502"]
TOML
cat "$work/base.toml" >> "$work/known-ids.toml"

checks=not_a_server_error,status_code_conformance,content_type_conformance,response_schema_conformance,response_headers_conformance
run() {
  local cfg=()
  [[ -n "${config:-}" ]] && cfg=(--config-file "$config")
  (cd "$work" && "$venv/bin/st" "${cfg[@]}" run "$svc/openapi.json" --header "$auth" --checks "$checks" \
    --max-examples "$examples" --seed "$seed" --workers 2 --request-timeout 20 \
    --phases examples,coverage,fuzzing --suppress-health-check all --generation-database none --no-color "$@")
}
start=$(date +%s)
status=0
# Removing the one robot would leave the second pass without it; it is fuzzed last.
config="$work/base.toml" run --exclude-method DELETE > "$work/pass1.txt" 2>&1 || status=$?
[[ $status -eq 0 ]] && { config="$work/known-ids.toml" run > "$work/pass2.txt" 2>&1 || status=$?; }
[[ $status -eq 0 ]] && { config="$work/base.toml" run --include-method DELETE > "$work/pass3.txt" 2>&1 || status=$?; }
elapsed=$(( $(date +%s) - start ))
kill -0 "$svc_pid" 2>/dev/null || { echo "schemathesis: the service died" >&2; status=1; }
for f in "$work"/pass*.txt; do
  echo "--- schemathesis $(basename "$f" .txt)"
  cat "$f"
done
if [[ $status -ne 0 ]]; then
  echo "--- service log (tail)" >&2
  tail -n 40 "$work/service.log" >&2
  echo "schemathesis: FAILED (${elapsed} s)" >&2
  exit "$status"
fi
echo "schemathesis: 3 passes, $examples examples per operation each, ${elapsed} s: no failures"
