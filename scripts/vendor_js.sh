#!/usr/bin/env bash
# Vendor the JavaScript the report's interactive 3D views use: @google/model-viewer (Apache-2.0),
# one pinned version, its tarball checked against a pinned SHA-256.
#
#   bash scripts/vendor_js.sh [DEST]      # DEST default: .venv/share/priorlib/js
#
# Writes DEST/model-viewer/model-viewer.min.js (+ LICENSE, VERSION). `priorlib report` looks
# for that file at $PRIORLIB_MODEL_VIEWER, then <python prefix>/share/priorlib/js/model-viewer/
# (pipeline/report/viewer.py) and inlines it into the page, so the page opens with no network.
# Needs npm (the registry reachable) only here, once; without it the report says that its 3D
# views are missing and keeps its images. Exits 0 with a warning when npm fails, so that
# `make setup` still works offline.
set -euo pipefail
VERSION=4.4.0
SHA256=8b621bd58da86cfa9908aaedf5a263d49770d08fc9e04ca661e3019616565f02
DEST=${1:-.venv/share/priorlib/js}
OUT="$DEST/model-viewer"
if [ -f "$OUT/model-viewer.min.js" ] && [ "$(cat "$OUT/VERSION" 2>/dev/null)" = "$VERSION" ]; then
  echo "vendor_js: $OUT/model-viewer.min.js is @google/model-viewer $VERSION"
  exit 0
fi
if ! command -v npm >/dev/null; then
  echo "vendor_js: warning: npm not found: the report's interactive 3D views will be missing" \
    "(install Node.js with npm and rerun: bash scripts/vendor_js.sh $DEST)" >&2
  exit 0
fi
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
if ! (cd "$tmp" && npm pack --silent "@google/model-viewer@$VERSION" >/dev/null); then
  echo "vendor_js: warning: npm pack @google/model-viewer@$VERSION failed (offline?):" \
    "the report's interactive 3D views will be missing" >&2
  exit 0
fi
tgz="$tmp/google-model-viewer-$VERSION.tgz"
got=$(sha256sum "$tgz" | cut -d' ' -f1)
if [ "$got" != "$SHA256" ]; then
  echo "vendor_js: $tgz: SHA-256 $got, expected $SHA256: not installed" >&2
  exit 1
fi
tar -xzf "$tgz" -C "$tmp" package/dist/model-viewer.min.js package/LICENSE
mkdir -p "$OUT"
cp "$tmp/package/dist/model-viewer.min.js" "$tmp/package/LICENSE" "$OUT/"
echo "$VERSION" >"$OUT/VERSION"
echo "vendor_js: @google/model-viewer $VERSION -> $OUT/model-viewer.min.js"
