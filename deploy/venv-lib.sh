# Sourced by the deploy/setup-*.sh scripts: one way to make a pinned venv from PyPI.
# new_venv TAG VENV PACKAGE...: creates VENV (installing Debian's python3-venv when missing and
# running as root) and installs the packages into it.
new_venv() {
  local tag="$1" venv="$2"
  shift 2
  local python="${PYTHON:-python3}"
  command -v "$python" >/dev/null || { echo "$tag: $python not found" >&2; exit 1; }
  if ! "$python" -m venv "$venv" 2>/dev/null; then
    # Debian splits venv support into its own package.
    if command -v apt-get >/dev/null && [[ $(id -u) -eq 0 ]]; then
      apt-get update -qq && apt-get install -y -qq --no-install-recommends python3-venv >/dev/null
      "$python" -m venv "$venv"
    else
      echo "$tag: cannot create a venv with $python (install python3-venv)" >&2
      exit 1
    fi
  fi
  "$venv/bin/python" -m pip install -q --upgrade pip >/dev/null 2>&1 || true
  "$venv/bin/python" -m pip install -q "$@"
}
