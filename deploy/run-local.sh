#!/usr/bin/env bash
# `make run`: builds the release binaries, starts one simulated robot agent and the
# portrait-service with the local sketch generator, prints the URL, and stops both on Ctrl-C.
set -euo pipefail
cd "$(dirname "$0")/.."

LISTEN="${PAINTER_LISTEN:-127.0.0.1:8080}"
AGENT_LISTEN="${AGENT_LISTEN:-127.0.0.1:50051}"
DATA_DIR="${PAINTER_DATA_DIR:-run}"
SIM_SPEED="${AGENT_SIM_SPEED:-1}"

cargo build --release --bins -p portrait-service -p robot-agent
BIN=target/release
mkdir -p "$DATA_DIR"

pids=()
cleanup() {
  for p in "${pids[@]}"; do kill "$p" 2>/dev/null || true; done
  wait 2>/dev/null || true
}
trap cleanup EXIT INT TERM

"$BIN/robot-agent" serve --listen "$AGENT_LISTEN" --driver sim --sim-speed "$SIM_SPEED" \
  --robot-id sim-1 > "$DATA_DIR/robot-agent.out" 2> "$DATA_DIR/robot-agent.log" &
pids+=($!)

# The local generator is used unless the operator exported a Gemini key on purpose.
if [[ -z "${GEMINI_API_KEY:-}" ]]; then unset GEMINI_API_KEY; fi

"$BIN/portrait-service" serve --listen "$LISTEN" --database "sqlite://$DATA_DIR/painter.db" \
  --robot "http://$AGENT_LISTEN" > "$DATA_DIR/portrait-service.out" 2> >(tee -a "$DATA_DIR/portrait-service.log" >&2) &
pids+=($!)

for _ in $(seq 1 100); do
  if curl -fsS "http://$LISTEN/healthz" >/dev/null 2>&1; then break; fi
  sleep 0.1
done
echo
echo "GeminiPainter is running: http://$LISTEN/"
echo "  upload:  curl -F image=@tests/fixtures/matplotlib_grace_hopper.jpg http://$LISTEN/v1/jobs"
echo "  robots:  http://$LISTEN/v1/robots     metrics: http://$LISTEN/metrics"
echo "  logs:    $DATA_DIR/*.log    (Ctrl-C stops everything)"
wait -n "${pids[@]}"
