#!/usr/bin/env bash
# Checks the systemd units offline: `systemd-analyze verify` against a scratch root that holds
# the real binaries at the paths the units name, then `systemd-analyze security`, which must
# rate each unit at most MAX_EXPOSURE (0 = locked down, 10 = unprotected).
set -euo pipefail
cd "$(dirname "$0")/.."
MAX_EXPOSURE="${MAX_EXPOSURE:-3.0}"
BIN_DIR="${BIN_DIR:-${CARGO_TARGET_DIR:-target}/debug}"
for b in portrait-service robot-agent; do
  [[ -x "$BIN_DIR/$b" ]] || { echo "verify-systemd: $BIN_DIR/$b missing (cargo build --bins first)" >&2; exit 1; }
done

root=$(mktemp -d)
trap 'rm -rf "$root"' EXIT
mkdir -p "$root/usr/local/bin" "$root/etc/systemd/system" "$root/usr/lib/systemd"
cp "$BIN_DIR/portrait-service" "$BIN_DIR/robot-agent" "$root/usr/local/bin/"
cp -r /usr/lib/systemd/system "$root/usr/lib/systemd/"
cp deploy/systemd/*.service "$root/etc/systemd/system/"

status=0
for unit in deploy/systemd/*.service; do
  name=$(basename "$unit")
  if ! out=$(systemd-analyze verify --root="$root" "$root/etc/systemd/system/$name" 2>&1); then
    echo "verify-systemd: $name: verify failed:" >&2; echo "$out" >&2; status=1; continue
  fi
  if [[ -n "$out" ]]; then echo "verify-systemd: $name: $out" >&2; status=1; continue; fi
  score=$(systemd-analyze security --offline=true --root="$root" "$root/etc/systemd/system/$name" 2>/dev/null \
    | sed -n 's/.*Overall exposure level for [^:]*: \([0-9.]*\).*/\1/p')
  if [[ -z "$score" ]]; then echo "verify-systemd: $name: no exposure score" >&2; status=1; continue; fi
  if awk -v s="$score" -v m="$MAX_EXPOSURE" 'BEGIN { exit !(s > m) }'; then
    echo "verify-systemd: $name: exposure $score above $MAX_EXPOSURE" >&2; status=1; continue
  fi
  echo "verify-systemd: $name: verify clean, exposure $score"
done
exit $status
