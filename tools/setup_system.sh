#!/usr/bin/env bash
# Debian packages minwarp needs at run time: Mesa's EGL + llvmpipe for headless moderngl, and
# Xvfb (xvfb-run, xauth) for the viewer's window tests on machines without a display.
# Installs only what is missing; needs root (or sudo) only when something is missing.
set -euo pipefail
need=()
for pkg in libegl1 libegl-mesa0 libgl1-mesa-dri libgl1 libgomp1 libglx-mesa0 xvfb xauth; do
  dpkg-query -W -f='${Status}' "$pkg" 2>/dev/null | grep -q "install ok installed" || need+=("$pkg")
done
if [ ${#need[@]} -eq 0 ]; then
  exit 0
fi
echo "setup: installing Debian packages: ${need[*]}"
SUDO=""
[ "$(id -u)" -eq 0 ] || SUDO="sudo"
$SUDO apt-get update -qq
DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends "${need[@]}"
