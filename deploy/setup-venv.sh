#!/usr/bin/env bash
# Creates the Python venv with the controller vendor's client (for the Motorcortex interop
# tests) and installs the pinned packages from PyPI. Idempotent: a complete venv is left alone.
# Usage: deploy/setup-venv.sh [VENV_DIR]   (default deploy/.venv-motorcortex)
set -euo pipefail

here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
venv="${1:-${MOTORCORTEX_VENV:-$here/.venv-motorcortex}}"
packages=(
  "motorcortex-python==1.2.1"
  "motorcortex-robot-control-python==3.2.1"
  "pynng>=0.9,<2"
)
stamp="$venv/.installed"
want="$(printf '%s\n' "${packages[@]}")"

if [[ -f "$stamp" && "$(cat "$stamp")" == "$want" ]] && "$venv/bin/python" -c 'import motorcortex, pynng, robot_control' 2>/dev/null; then
  exit 0
fi

# shellcheck source=deploy/venv-lib.sh
source "$here/venv-lib.sh"
new_venv setup-venv "$venv" "${packages[@]}"
"$venv/bin/python" -c 'import motorcortex, pynng, robot_control'
printf '%s' "$want" > "$stamp"
echo "setup-venv: vendor client ready in $venv" >&2
