#!/usr/bin/env bash
# Debian packages priorlib needs at run time, each with why; prints them, installs only what is
# missing (needs root, or sudo, when something is). `--test`: the packages only the tests need
# (`make test` runs it; priorlib itself never needs them).
set -euo pipefail
run_deps=(
  "libusb-1.0-0|open3d 0.20 links it"
  "libllvm19|Mitsuba's llvm_ad_rgb variant (the LLVM 15 of Debian 12 aborts)"
  "libgomp1|loaded by bpy / open3d / pymeshlab"
  "libegl1|loaded by bpy / open3d / pymeshlab"
  "libgl1|loaded by bpy / open3d / pymeshlab"
  "libxrender1|loaded by bpy / open3d / pymeshlab"
  "libxi6|loaded by bpy / open3d / pymeshlab"
  "libxkbcommon0|loaded by bpy / open3d / pymeshlab"
  "libsm6|loaded by bpy / open3d / pymeshlab"
  "npm|fetches @google/model-viewer once for the report's 3D views (scripts/vendor_js.sh)"
)
test_deps=(
  "chromium|headless browser the tests open 'priorlib report' pages in"
)
case "${1:-}" in
  "") deps=("${run_deps[@]}"); what="Debian packages priorlib uses:" ;;
  --test) deps=("${test_deps[@]}"); what="Debian packages the tests use (not priorlib):" ;;
  *) echo "usage: $0 [--test]" >&2; exit 2 ;;
esac
missing=()
echo "$what"
for d in "${deps[@]}"; do
  p=${d%%|*}
  why=${d#*|}
  if dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" ||
    { [ "$p" = npm ] && command -v npm >/dev/null; }; then  # npm: also NodeSource's nodejs
    state="installed"
  else
    state="missing"
    missing+=("$p")
  fi
  printf '  %-14s %-9s %s\n' "$p" "$state" "$why"
done
[ ${#missing[@]} -eq 0 ] && exit 0
echo "installing Debian packages: ${missing[*]}"
SUDO=""
[ "$(id -u)" -ne 0 ] && SUDO="sudo"
export DEBIAN_FRONTEND=noninteractive
$SUDO apt-get update -q || true
$SUDO apt-get install -y -q --no-install-recommends "${missing[@]}"
