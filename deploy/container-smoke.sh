#!/usr/bin/env bash
# Exercises the container deployment on this machine with Debian's podman, without pulling any
# image: a Debian 12 base is built with debootstrap from Debian packages and imported
# (`podman import`), the binaries are copied in (deploy/Containerfile.local, built with
# `--isolation chroot`), then two simulated agents and the service run from that image and a
# photo is uploaded and followed until the robot's drawing comes back.
#
# Where the OCI runtime cannot start containers (a sandbox without CAP_SYS_RESOURCE refuses
# the rlimits crun and runc set; crun refuses hybrid cgroups), the same image is mounted
# (`podman image mount`) and its binaries run chrooted into it, so the image's files,
# libraries and user are still what is tested; the script says which way it ran.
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
AGENT1=${AGENT1:-18051}
AGENT2=${AGENT2:-18052}
TAG=painter-smoke-$$
MIRROR=${MIRROR:-http://deb.debian.org/debian}
RUNTIME_PKGS=ca-certificates,libopencv-core406,libopencv-imgproc406,libopencv-imgcodecs406,libopencv-objdetect406,opencv-data

need() { command -v "$1" >/dev/null || { echo "container-smoke: $1 missing (apt-get install $2)" >&2; exit 1; }; }
need podman podman
need debootstrap debootstrap
need curl curl
CHROOT=$(command -v chroot)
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
pids=()
mnt=""
cleanup() {
  for c in agent-1 agent-2 service; do podman rm -f "$TAG-$c" >/dev/null 2>&1 || true; done
  for p in "${pids[@]}"; do kill "$p" 2>/dev/null || true; done
  wait 2>/dev/null || true
  if [[ -n "$mnt" ]]; then
    umount "$mnt/var/lib/painter" 2>/dev/null || true
    umount "$mnt/proc" 2>/dev/null || true
    podman image unmount "$IMAGE" >/dev/null 2>&1 || true
  fi
  rm -rf "$ctx"
}
trap cleanup EXIT
cp "$BIN_DIR/portrait-service" "$BIN_DIR/robot-agent" "$ctx/"
podman build --isolation=chroot -q -f deploy/Containerfile.local -t "$IMAGE" "$ctx" >/dev/null
echo "container-smoke: built $IMAGE"

# Can this machine start a container at all?
mode=podman
if ! why=$(podman run --rm --network host "$IMAGE" /bin/true 2>&1); then
  mode=chroot
  echo "container-smoke: podman cannot start containers here: ${why##*Error: }" >&2
  echo "container-smoke: running the image's binaries chrooted into the mounted image instead" >&2
  mnt=$(podman image mount "$IMAGE")
  mount -t proc proc "$mnt/proc"
  # The image mount is read-only; the state directory gets a scratch tmpfs owned by the
  # image's own `painter` user, as a volume would be.
  uid=$(awk -F: '$1 == "painter" { print $3 }' "$mnt/etc/passwd")
  gid=$(awk -F: '$1 == "painter" { print $4 }' "$mnt/etc/passwd")
  mount -t tmpfs -o "uid=$uid,gid=$gid,mode=0700" tmpfs "$mnt/var/lib/painter"
fi

# launch NAME ARGS...: one process from the image, on the host network like compose's ports.
launch() {
  local name=$1; shift
  if [[ $mode == podman ]]; then
    podman run -d --name "$TAG-$name" --network host -e GEMINI_API_KEY= "$IMAGE" "$@" >/dev/null
  else
    env -i PATH=/usr/local/bin:/usr/bin:/bin GEMINI_API_KEY= RUST_LOG=info \
      "$CHROOT" --userspec=painter:painter "$mnt" /bin/sh -c 'cd /var/lib/painter && exec "$@"' sh "$@" \
      >"$ctx/$name.out" 2>"$ctx/$name.log" &
    pids+=($!)
  fi
}
logs() {
  if [[ $mode == podman ]]; then podman logs "$TAG-service" 2>&1 | tail -20; else tail -20 "$ctx/service.log"; fi
}

launch agent-1 robot-agent serve --listen "127.0.0.1:$AGENT1" --driver sim --robot-id sim-1 --sim-speed 50
launch agent-2 robot-agent serve --listen "127.0.0.1:$AGENT2" --driver sim --robot-id sim-2 --sim-speed 50
launch service portrait-service serve --listen "127.0.0.1:$PORT" \
  --database sqlite:///var/lib/painter/smoke.db \
  --robot "http://127.0.0.1:$AGENT1" --robot "http://127.0.0.1:$AGENT2"

base="http://127.0.0.1:$PORT"
fail() { echo "container-smoke: $*" >&2; logs >&2; exit 1; }
h=""
for _ in $(seq 1 120); do
  h=$(curl -fsS "$base/healthz" 2>/dev/null || true)
  [[ "$h" == *'"healthy":2'* ]] && break
  for p in "${pids[@]}"; do kill -0 "$p" 2>/dev/null || fail "a process from the image exited"; done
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
echo "container-smoke: ok ($mode): job $id done on $robot, drawing.png and the web page served from $IMAGE"
