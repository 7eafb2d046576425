#!/usr/bin/env bash
# Installs Debian's Chromium and its WebDriver (chromium-driver) for the browser tests, only
# when missing. Idempotent: a machine that has both does no apt work at all.
set -euo pipefail

PACKAGES=(
  chromium           # the browser the page tests drive, headless
  chromium-driver    # chromedriver: the WebDriver server the tests talk to
  fonts-dejavu-core  # a font with the glyphs the pages use, so screenshots show text
)

missing=()
for p in "${PACKAGES[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
if ((${#missing[@]} == 0)); then
  exit 0
fi

echo "install-browser: installing ${missing[*]}" >&2
SUDO=""
if [[ $(id -u) -ne 0 ]]; then SUDO="sudo"; fi
export DEBIAN_FRONTEND=noninteractive
$SUDO apt-get update -qq
$SUDO apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
