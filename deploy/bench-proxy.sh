#!/usr/bin/env bash
# Refusals through a reverse proxy (not a test): uploads refused before their body is read
# (the upload rate limit), sent through a real nginx that buffers bodies, as a venue's HTTPS
# front would. Prints, per service binary, how many answers were the service's JSON and how
# many nginx's own 502, and the median time of a refused upload. Installs nginx-light when it
# is missing. Numbers go to docs/benchmarks.md by hand.
#
#   deploy/bench-proxy.sh                        # the dev binary of this checkout
#   deploy/bench-proxy.sh OLD_BINARY NEW_BINARY  # two builds side by side, alternating
#   ROUNDS=10 UPLOADS=20 SIZE=3000000 deploy/bench-proxy.sh …
set -euo pipefail
cd "$(dirname "$0")/.."

ROUNDS=${ROUNDS:-5}
UPLOADS=${UPLOADS:-20}
SIZE=${SIZE:-3000000}
SUDO=""
[[ $(id -u) -eq 0 ]] || SUDO=sudo
if ! command -v nginx >/dev/null && [[ ! -x /usr/sbin/nginx ]]; then
  $SUDO apt-get update -qq
  $SUDO apt-get install -y -qq --no-install-recommends nginx-light >/dev/null
fi
NGINX=$(command -v nginx || echo /usr/sbin/nginx)
if [[ $# -eq 0 ]]; then
  cargo build -p portrait-service --bin portrait-service >&2
  set -- "${CARGO_TARGET_DIR:-target}/debug/portrait-service"
fi

WORK=$(mktemp -d)
SVC_PID=""
cleanup() {
  [[ -n "$SVC_PID" ]] && kill "$SVC_PID" 2>/dev/null
  [[ -f "$WORK/nginx.pid" ]] && kill "$(cat "$WORK/nginx.pid")" 2>/dev/null
  wait 2>/dev/null
  [[ -n "${KEEP:-}" ]] && echo "kept $WORK" >&2 || rm -rf "$WORK"
}
trap cleanup EXIT

free_port() { python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1",0)); print(s.getsockname()[1])'; }
SVC_PORT=$(free_port)
PROXY_PORT=$(free_port)
cat >"$WORK/nginx.conf" <<CONF
worker_processes 1;
pid $WORK/nginx.pid;
error_log $WORK/error.log;
events { worker_connections 256; }
http {
  access_log off;
  client_body_temp_path $WORK/body;
  proxy_temp_path $WORK/proxy;
  server {
    listen 127.0.0.1:$PROXY_PORT;
    client_max_body_size 16m;
    location / {
      proxy_pass http://127.0.0.1:$SVC_PORT;
      proxy_set_header Host \$host;
      proxy_set_header X-Forwarded-For \$proxy_add_x_forwarded_for;
    }
  }
}
CONF
# nginx's workers drop root: they must be able to write the bodies they buffer.
mkdir -p "$WORK/body" "$WORK/proxy"
chmod 755 "$WORK"
chmod 777 "$WORK/body" "$WORK/proxy"
"$NGINX" -c "$WORK/nginx.conf"
head -c "$SIZE" /dev/urandom >"$WORK/body.bin"

one_round() {
  local bin="$1" extra=()
  # A build that knows --trusted-proxy is told of nginx; an older one counts it as one client.
  "$bin" serve --help | grep -q -- --trusted-proxy && extra=(--trusted-proxy 127.0.0.1/32)
  rm -f "$WORK"/svc.db*
  RUST_LOG=warn "$bin" serve --listen "127.0.0.1:$SVC_PORT" --database "sqlite://$WORK/svc.db" \
    --sketch-backend local --upload-rate 1 --upload-burst 1 "${extra[@]}" \
    >"$WORK/stdout" 2>"$WORK/service.log" &
  SVC_PID=$!
  for _ in $(seq 1 200); do grep -q '^listening on ' "$WORK/stdout" 2>/dev/null && break; sleep 0.05; done
  # The first upload takes the minute's one place (and is refused as not a photo).
  curl -s -o /dev/null -H 'Content-Type: image/jpeg' --data-binary @"$WORK/body.bin" \
    "http://127.0.0.1:$PROXY_PORT/v1/jobs"
  for _ in $(seq 1 "$UPLOADS"); do
    curl -s -o /dev/null -w '%{http_code} %{time_total}\n' -H 'Content-Type: image/jpeg' \
      --data-binary @"$WORK/body.bin" "http://127.0.0.1:$PROXY_PORT/v1/jobs"
  done >>"$WORK/$(basename "$bin").$2"
  kill "$SVC_PID"; wait "$SVC_PID" 2>/dev/null || true; SVC_PID=""
}

for i in $(seq 0 $(($# - 1))); do : >"$WORK/$(basename "${@:i+1:1}").$i"; done
for _ in $(seq 1 "$ROUNDS"); do
  i=0
  for bin in "$@"; do one_round "$bin" "$i"; i=$((i + 1)); done
done
echo "machine: $(nproc) cores, load $(cut -d' ' -f1-3 /proc/loadavg); $ROUNDS rounds × $UPLOADS refused uploads of $SIZE bytes through nginx"
i=0
for bin in "$@"; do
  f="$WORK/$(basename "$bin").$i"
  python3 - "$bin" "$f" <<'PY'
import statistics, sys
rows = [l.split() for l in open(sys.argv[2]) if l.strip()]
codes = [r[0] for r in rows]
ok = [float(r[1]) * 1000 for r in rows if r[0] == "429"]
med = statistics.median(ok) if ok else float("nan")
print(f"{sys.argv[1]}: {len(rows)} refused uploads: {codes.count('429')} answered 429 by the "
      f"service, {codes.count('502')} nginx 502, {len(rows) - codes.count('429') - codes.count('502')} "
      f"other; median 429 {med:.1f} ms")
PY
  i=$((i + 1))
done
