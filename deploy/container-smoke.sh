#!/usr/bin/env bash
# Exercises the container deployment on this machine with Debian's podman, without pulling any
# image: a Debian 12 base is built with debootstrap from Debian packages and imported
# (`podman import`), the binaries are copied in (deploy/Containerfile.local), and then a
# pod like docker-compose.yml's runs: two simulated agents and the service, sharing the pod's
# network. A photo is uploaded and followed until the robot's drawing comes back.
#
#   deploy/container-smoke.sh            # uses ${CARGO_TARGET_DIR:-target}/release binaries
#   BIN_DIR=target/debug deploy/container-smoke.sh
set -euo pipefail
cd "$(dirname "$0")/.."

BASE_IMAGE=localhost/painter-base:bookworm
IMAGE=localhost/geminipainter:local
ROOTFS=${ROOTFS:-/var/tmp/painter-rootfs}
BIN_DIR=${BIN_DIR:-${CARGO_TARGET_DIR:-target}/release}
PORT=${PORT:-18080}
POD=painter-smoke-$$
MIRROR=${MIRROR:-http://deb.debian.org/debian}
RUNTIME_PKGS=ca-certificates,libopencv-core406,libopencv-imgproc406,libopencv-imgcodecs406,libopencv-objdetect406,opencv-data

need() { command -v "$1" >/dev/null || { echo "container-smoke: $1 missing (apt-get install $2)" >&2; exit 1; }; }
need podman podman
need debootstrap debootstrap
need curl curl
for b in portrait-service robot-agent; do
  [[ -x "$BIN_DIR/$b" ]] || { echo "container-smoke: $BIN_DIR/$b missing (cargo build --release --bins)" >&2; exit 1; }
done

if ! podman image exists "$BASE_IMAGE"; then
  if [[ ! -x "$ROOTFS/rootfs/usr/bin/apt-get" ]]; then
    echo "container-smoke: debootstrap Debian 12 into $ROOTFS (a few minutes, once)" >&2
    mkdir -p "$ROOTFS"
    debootstrap --variant=minbase --include="$RUNTIME_PKGS" bookworm "$ROOTFS/rootfs" "$MIRROR" >"$ROOTFS/debootstrap.log"
  fi
  # Package caches and lists are not part of an image.
  rm -rf "$ROOTFS/rootfs/var/cache/apt/archives/"*.deb "$ROOTFS/rootfs/var/lib/apt/lists/"*
  tar -C "$ROOTFS/rootfs" -c . | podman import --change 'CMD ["/bin/bash"]' - "$BASE_IMAGE" >/dev/null
fi

ctx=$(mktemp -d)
cleanup() {
  podman pod rm -f "$POD" >/dev/null 2>&1 || true
  rm -rf "$ctx"
}
trap cleanup EXIT
cp "$BIN_DIR/portrait-service" "$BIN_DIR/robot-agent" "$ctx/"
podman build -q -f deploy/Containerfile.local -t "$IMAGE" "$ctx" >/dev/null
echo "container-smoke: built $IMAGE"

# The pod stands in for compose's network: its containers reach each other on localhost.
podman pod create --name "$POD" -p "127.0.0.1:$PORT:8080" >/dev/null
podman run -d --pod "$POD" --name "$POD-agent-1" "$IMAGE" \
  robot-agent serve --listen 127.0.0.1:50051 --driver sim --robot-id sim-1 --sim-speed 50 >/dev/null
podman run -d --pod "$POD" --name "$POD-agent-2" "$IMAGE" \
  robot-agent serve --listen 127.0.0.1:50052 --driver sim --robot-id sim-2 --sim-speed 50 >/dev/null
podman run -d --pod "$POD" --name "$POD-service" -e GEMINI_API_KEY= "$IMAGE" \
  portrait-service serve --listen 0.0.0.0:8080 --database sqlite:///var/lib/painter/painter.db \
  --robot http://127.0.0.1:50051 --robot http://127.0.0.1:50052 >/dev/null

base="http://127.0.0.1:$PORT"
fail() { echo "container-smoke: $*" >&2; podman logs "$POD-service" 2>&1 | tail -20 >&2; exit 1; }
for _ in $(seq 1 120); do
  h=$(curl -fsS "$base/healthz" 2>/dev/null || true)
  [[ "$h" == *'"healthy":2'* ]] && break
  sleep 0.5
done
[[ "$h" == *'"healthy":2'* ]] || fail "service not healthy with two robots: $h"
echo "container-smoke: healthz $h"

job=$(curl -fsS -F image=@tests/fixtures/matplotlib_grace_hopper.jpg "$base/v1/jobs") || fail "upload refused"
id=$(sed -n 's/.*"id":"\([^"]*\)".*/\1/p' <<<"$job")
[[ -n "$id" ]] || fail "no job id in $job"
state=""
for _ in $(seq 1 600); do
  j=$(curl -fsS "$base/v1/jobs/$id")
  state=$(sed -n 's/.*"state":"\([a-z]*\)".*/\1/p' <<<"$j")
  [[ "$state" == done || "$state" == failed || "$state" == canceled ]] && break
  sleep 0.5
done
[[ "$state" == done ]] || fail "job $id ended $state: $j"
magic=$(curl -fsS "$base/v1/jobs/$id/drawing.png" | head -c 4 | od -An -tx1 | tr -d ' \n')
[[ "$magic" == 89504e47 ]] || fail "drawing.png is not a PNG ($magic)"
page=$(curl -fsS "$base/")
[[ "$page" == *"/app.js"* ]] || fail "the web page is not served"
robot=$(sed -n 's/.*"robot_id":"\([^"]*\)".*/\1/p' <<<"$j")
echo "container-smoke: job $id done on $robot, drawing.png served; pod $POD ok"
