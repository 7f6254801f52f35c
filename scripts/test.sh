#!/usr/bin/env bash
# Installs what the test suite needs (Debian packages, the npm glTF validator) and runs it.
# Usage: scripts/test.sh [extra cargo test args]
set -euo pipefail
cd "$(dirname "$0")/.."

sudo=""
if [ "$(id -u)" != 0 ]; then sudo="sudo"; fi

# Debian packages: lavapipe (CPU Vulkan) for GPU tests, Xvfb for window tests, Node for the
# Khronos glTF validator. Only installed when missing.
need=()
for pkg in mesa-vulkan-drivers xvfb nodejs npm; do
  if ! dpkg -s "$pkg" >/dev/null 2>&1; then need+=("$pkg"); fi
done
# Node may come from outside Debian (as on the project's machines): then skip nodejs/npm.
if command -v node >/dev/null 2>&1 && command -v npm >/dev/null 2>&1; then
  need=("${need[@]/nodejs}"); need=("${need[@]/npm}")
fi
pkgs=()
for p in "${need[@]}"; do [ -n "$p" ] && pkgs+=("$p"); done
if [ ${#pkgs[@]} -gt 0 ]; then
  echo "installing: ${pkgs[*]}"
  $sudo apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $sudo apt-get install -y -qq "${pkgs[@]}" >/dev/null
fi

# The Khronos glTF validator, pinned in package-lock.json.
if [ ! -d node_modules/gltf-validator ]; then
  npm ci --no-audit --no-fund --loglevel=error
fi

# Tests that cannot run here (no wgpu adapter, no validator, no model) record why in this file;
# the list is printed after the run so a skip is never counted silently among the passed. (Tests
# that need ../shared/data are compiled as ignored without it and show in cargo's summary.)
skips="$(mktemp)"
trap 'rm -f "$skips"' EXIT
status=0
CNS_TEST_SKIPS="$skips" cargo test --workspace "$@" || status=$?
if [ -s "$skips" ]; then
  echo
  echo "$(sort -u "$skips" | wc -l) tests skipped (they passed without running):"
  sort -u "$skips" | sed 's/^/  /'
else
  echo "no test skipped"
fi
exit $status
