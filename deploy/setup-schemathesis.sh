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

# shellcheck source=deploy/venv-lib.sh
source "$here/venv-lib.sh"
new_venv setup-schemathesis "$venv" "${packages[@]}"
"$venv/bin/schemathesis" --version
printf '%s' "$want" > "$stamp"
echo "setup-schemathesis: ready in $venv" >&2
