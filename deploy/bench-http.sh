#!/usr/bin/env bash
# HTTP load benchmark of the release portrait-service (not a test): read throughput of
# GET /v1/jobs/{id} with wrk, 100 parallel uploads, and upload → ready latency with the
# local sketch backend. Numbers go to docs/bench-notes/service.md by hand.
#
#   deploy/bench-http.sh            # builds the release binary first
#   BENCH_PHOTO=path.jpg DURATION=10s CONNECTIONS=64 deploy/bench-http.sh
set -euo pipefail
cd "$(dirname "$0")/.."

PHOTO=${BENCH_PHOTO:-tests/fixtures/matplotlib_grace_hopper.jpg}
DURATION=${DURATION:-10s}
CONNECTIONS=${CONNECTIONS:-64}
THREADS=${THREADS:-2}
UPLOADS=${UPLOADS:-100}
E2E_RUNS=${E2E_RUNS:-20}
TARGET=${CARGO_TARGET_DIR:-target}

for tool in wrk curl python3; do
  command -v "$tool" >/dev/null || { echo "bench-http: $tool is missing (make bench-http installs wrk)" >&2; exit 1; }
done

cargo build --release -p portrait-service --bin portrait-service >&2
BIN="$TARGET/release/portrait-service"

WORK=$(mktemp -d)
SVC_PID=""
cleanup() { [[ -n "$SVC_PID" ]] && kill "$SVC_PID" 2>/dev/null; wait 2>/dev/null; rm -rf "$WORK"; }
trap cleanup EXIT

start_service() {
  local db="$1"; shift
  GEMINI_API_KEY="" RUST_LOG=warn "$BIN" serve --listen 127.0.0.1:0 --database "sqlite://$db" \
    --sketch-backend local --upload-rate 0 --read-rate 0 --max-backlog 100000 --max-uploads-per-ip 1000 "$@" \
    >"$WORK/stdout" 2>"$WORK/service.log" &
  SVC_PID=$!
  for _ in $(seq 1 1200); do
    if grep -q '^listening on ' "$WORK/stdout" 2>/dev/null; then break; fi
    kill -0 "$SVC_PID" 2>/dev/null || break
    sleep 0.05
  done
  BASE=$(sed -n 's/^listening on //p' "$WORK/stdout" | head -1)
  [[ -n "$BASE" ]] || { echo "service did not start:"; cat "$WORK/stdout" "$WORK/service.log"; exit 1; }
}

stop_service() { kill "$SVC_PID" 2>/dev/null || true; wait "$SVC_PID" 2>/dev/null || true; SVC_PID=""; }

upload() { curl -s -o "$1" -w '%{http_code} %{time_total}\n' --data-binary "@$PHOTO" -H 'Content-Type: image/jpeg' "$BASE/v1/jobs"; }

wait_state() { # id state
  for _ in $(seq 1 2000); do
    st=$(curl -s "$BASE/v1/jobs/$1" | python3 -c 'import json,sys; print(json.load(sys.stdin)["state"])')
    [[ "$st" == "$2" ]] && return 0
    sleep 0.01
  done
  echo "job $1 never reached $2" >&2; return 1
}

echo "== machine: $(nproc) cores, $(uname -sr); photo $PHOTO ($(stat -c %s "$PHOTO") bytes)"

# 1. Read throughput: one job waiting in `ready` (its queue position is computed on every
#    read) and one `canceled` job (final: served from the in-memory cache).
start_service "$WORK/read.db"
upload "$WORK/job.json" >/dev/null
JOB=$(python3 -c 'import json,sys; print(json.load(open(sys.argv[1]))["id"])' "$WORK/job.json")
wait_state "$JOB" ready
upload "$WORK/job2.json" >/dev/null
JOB2=$(python3 -c 'import json,sys; print(json.load(open(sys.argv[1]))["id"])' "$WORK/job2.json")
curl -s -X POST "$BASE/v1/jobs/$JOB2/cancel" >/dev/null
for id in "$JOB" "$JOB2"; do
  state=$(curl -s "$BASE/v1/jobs/$id" | python3 -c 'import json,sys; print(json.load(sys.stdin)["state"])')
  echo "== wrk GET /v1/jobs/{id} ($state job), $CONNECTIONS connections, $THREADS threads, $DURATION"
  wrk -t"$THREADS" -c"$CONNECTIONS" -d"$DURATION" --latency "$BASE/v1/jobs/$id" | grep -E 'Requests/sec|Latency|50%|90%|99%|Non-2xx|Socket'
done
stop_service

# 2. 100 uploads in parallel into a fresh queue.
start_service "$WORK/upload.db"
echo "== $UPLOADS parallel uploads"
seq 1 "$UPLOADS" | xargs -P "$UPLOADS" -I{} curl -s -o /dev/null -w '%{http_code} %{time_total}\n' \
  --data-binary "@$PHOTO" -H 'Content-Type: image/jpeg' "$BASE/v1/jobs" >"$WORK/uploads.txt"
python3 - "$WORK/uploads.txt" <<'PY'
import sys
rows = [l.split() for l in open(sys.argv[1]) if l.strip()]
codes = {}
for c, _ in rows: codes[c] = codes.get(c, 0) + 1
t = sorted(float(x) * 1000 for _, x in rows)
q = lambda p: t[min(len(t) - 1, int(round(p * (len(t) - 1))))]
print(f"status codes {codes}; latency ms: p50 {q(.5):.1f}  p90 {q(.9):.1f}  p99 {q(.99):.1f}  max {t[-1]:.1f}")
PY
stop_service

# 3. Upload → ready, one at a time, local backend (server-side: created_at → updated_at of
#    the `ready` job, and client-side: from sending the upload to seeing `ready`).
start_service "$WORK/e2e.db"
echo "== upload → ready, $E2E_RUNS sequential runs"
: >"$WORK/e2e.txt"
for _ in $(seq 1 "$E2E_RUNS"); do
  t0=$(date +%s%N)
  upload "$WORK/e.json" >/dev/null
  id=$(python3 -c 'import json,sys; print(json.load(open(sys.argv[1]))["id"])' "$WORK/e.json")
  # Poll with curl alone (no interpreter start-up in the loop).
  while :; do
    body=$(curl -s "$BASE/v1/jobs/$id")
    [[ "$body" == *'"state":"ready"'* ]] && break
    [[ "$body" == *'"state":"failed"'* ]] && { echo "failed: $body"; exit 1; }
  done
  t1=$(date +%s%N)
  python3 - "$body" "$(( (t1 - t0) / 1000 ))" >>"$WORK/e2e.txt" <<'PY'
import json, sys, datetime
j = json.loads(sys.argv[1])
p = lambda s: datetime.datetime.fromisoformat(s.replace("Z", "+00:00"))
server = (p(j["updated_at"]) - p(j["created_at"])).total_seconds() * 1000 + j["timings_ms"]["face"]
t = j["timings_ms"]
print(f'{server:.1f} {int(sys.argv[2]) / 1000:.1f} {t["face"]:.1f} {t["sketch"]:.1f} {t["strokes"]:.1f} {t["planning"]:.1f}')
PY
done
python3 - "$WORK/e2e.txt" <<'PY'
import statistics, sys
rows = [list(map(float, l.split())) for l in open(sys.argv[1]) if l.strip()]
cols = list(zip(*rows))
names = ["server upload→ready", "client upload→ready (incl. polling)", "face", "sketch", "strokes", "planning"]
for n, c in zip(names, cols):
    s = sorted(c)
    print(f"{n:38s} median {statistics.median(c):7.1f} ms   p90 {s[int(0.9 * (len(s) - 1))]:7.1f} ms")
PY
stop_service
