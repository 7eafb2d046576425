#!/usr/bin/env bash
# Creates the Python venv with Schemathesis (the OpenAPI fuzzer run by deploy/schemathesis.sh)
# from PyPI, pinned. Idempotent: a complete venv with the same pins is left alone.
# Usage: deploy/setup-schemathesis.sh [VENV_DIR]   (default deploy/.venv-schemathesis)
set -euo pipefail

here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
venv="${1:-${SCHEMATHESIS_VENV:-$here/.venv-schemathesis}}"
packages=(
  "schemathesis==4.32.5"
)
stamp="$venv/.installed"
want="$(printf '%s\n' "${packages[@]}")"

if [[ -f "$stamp" && "$(cat "$stamp")" == "$want" ]] && "$venv/bin/schemathesis" --version >/dev/null 2>&1; then
  exit 0
fi

python="${PYTHON:-python3}"
command -v "$python" >/dev/null || { echo "setup-schemathesis: $python not found" >&2; exit 1; }
if ! "$python" -m venv "$venv" 2>/dev/null; then
  # Debian splits venv support into its own package.
  if command -v apt-get >/dev/null && [[ $(id -u) -eq 0 ]]; then
    apt-get update -qq && apt-get install -y -qq --no-install-recommends python3-venv >/dev/null
    "$python" -m venv "$venv"
  else
    echo "setup-schemathesis: cannot create a venv with $python (install python3-venv)" >&2
    exit 1
  fi
fi
"$venv/bin/python" -m pip install -q --upgrade pip >/dev/null 2>&1 || true
"$venv/bin/python" -m pip install -q "${packages[@]}"
"$venv/bin/schemathesis" --version
printf '%s' "$want" > "$stamp"
echo "setup-schemathesis: ready in $venv" >&2
