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

python="${PYTHON:-python3}"
command -v "$python" >/dev/null || { echo "setup-venv: $python not found" >&2; exit 1; }
if ! "$python" -m venv "$venv" 2>/dev/null; then
  # Debian splits venv support into its own package.
  if command -v apt-get >/dev/null && [[ $(id -u) -eq 0 ]]; then
    apt-get update -qq && apt-get install -y -qq --no-install-recommends python3-venv >/dev/null
    "$python" -m venv "$venv"
  else
    echo "setup-venv: cannot create a venv with $python (install python3-venv)" >&2
    exit 1
  fi
fi
"$venv/bin/python" -m pip install -q --upgrade pip >/dev/null 2>&1 || true
"$venv/bin/python" -m pip install -q "${packages[@]}"
"$venv/bin/python" -c 'import motorcortex, pynng, robot_control'
printf '%s' "$want" > "$stamp"
echo "setup-venv: vendor client ready in $venv" >&2
