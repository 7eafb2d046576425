#!/usr/bin/env bash
# Installs the Debian packages GeminiPainter builds and runs with, only those missing.
# Idempotent: a machine that has everything does no apt work at all.
set -euo pipefail

PACKAGES=(
  libopencv-dev        # OpenCV 4 with contrib (imgproc, objdetect, imgcodecs)
  opencv-data          # Haar cascades: /usr/share/opencv4/haarcascades
  clang libclang-dev   # the opencv crate generates its bindings with libclang
  pkg-config
  protobuf-compiler    # protoc for tonic-prost-build
  sqlite3              # operators' shell into the job database
  python3              # tools/check-layers.py (make lint)
  systemd              # systemd-analyze for deploy/verify-systemd.sh (make test)
  postgresql           # the PostgreSQL tests start a throwaway server (crates/pg-harness)
)
# Load tools for `make bench-http`; not needed to build or test.
if [[ "${WITH_BENCH_TOOLS:-0}" == 1 ]]; then PACKAGES+=(wrk hyperfine); fi
# Container tools for `make container-smoke`.
if [[ "${WITH_CONTAINER_TOOLS:-0}" == 1 ]]; then PACKAGES+=(podman debootstrap curl); fi

missing=()
for p in "${PACKAGES[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done

if ((${#missing[@]} == 0)); then
  exit 0
fi

echo "install-deps: installing ${missing[*]}" >&2
SUDO=""
if [[ $(id -u) -ne 0 ]]; then SUDO="sudo"; fi
export DEBIAN_FRONTEND=noninteractive
$SUDO apt-get update -qq
$SUDO apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
