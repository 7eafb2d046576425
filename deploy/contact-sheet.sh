#!/usr/bin/env bash
# Regenerates docs/sketches.png: for every photo in ../shared/faces (when present) and the test
# fixtures, the photo | the classical local sketch (Haar crop) | the learned local sketch | the
# robot's drawing of it (robot-agent plan). Grey cells: the detector refused the photo.
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
cd "$root"
CARGO="${CARGO:-cargo}"
target="${CARGO_TARGET_DIR:-$root/target}"
$CARGO build -q -p robot-agent --bin robot-agent
$CARGO build -q -p portrait-service --example contact_sheet
photos=()
shared="${FACES_DIR:-$root/../shared/faces}"
[[ -d "$shared" ]] || shared="/work/shared/faces"
if [[ -d "$shared" ]]; then
    for f in "$shared"/*.jpg "$shared"/*.png; do [[ -e "$f" ]] && photos+=("$f"); done
fi
declare -A seen=()
for f in "${photos[@]}"; do seen["$(basename "${f%.*}")"]=1; done
for f in tests/fixtures/*.jpg tests/fixtures/*.png; do
    [[ -e "$f" ]] || continue
    [[ -n "${seen[$(basename "${f%.*}")]:-}" ]] && continue
    photos+=("$f")
done
work="$(mktemp -d)"
trap 'rm -rf "$work"' EXIT
"$target/debug/examples/contact_sheet" docs/sketches.png "$work" "$target/debug/robot-agent" "${photos[@]}"
echo "wrote docs/sketches.png (${#photos[@]} photos)"
