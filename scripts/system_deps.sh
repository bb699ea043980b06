#!/usr/bin/env bash
# Debian packages the real backends need at run time:
#   libusb-1.0-0  open3d 0.20 links it
#   libllvm19     Mitsuba's llvm_ad_rgb variant (the LLVM 15 of Debian 12 aborts)
#   libgomp1 libegl1 libgl1 libxrender1 libxi6 libxkbcommon0 libsm6   bpy / open3d / pymeshlab
# Installs only what is missing; needs root (or sudo) when something is.
set -euo pipefail
pkgs=(libusb-1.0-0 libllvm19 libgomp1 libegl1 libgl1 libxrender1 libxi6 libxkbcommon0 libsm6)
missing=()
for p in "${pkgs[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
[ ${#missing[@]} -eq 0 ] && exit 0
echo "installing Debian packages: ${missing[*]}"
SUDO=""
[ "$(id -u)" -ne 0 ] && SUDO="sudo"
export DEBIAN_FRONTEND=noninteractive
$SUDO apt-get update -q || true
$SUDO apt-get install -y -q --no-install-recommends "${missing[@]}"
