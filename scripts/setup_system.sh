#!/usr/bin/env bash
# System libraries for headless MuJoCo rendering (EGL through Mesa). Installs only what is missing.
set -euo pipefail
if ldconfig -p | grep -q 'libEGL.so.1' && ldconfig -p | grep -q 'libEGL_mesa.so.0'; then
  exit 0
fi
if [ "$(id -u)" -ne 0 ]; then
  echo "EGL libraries are missing; run: sudo apt-get install -y libegl1 libegl-mesa0 libgl1-mesa-dri libgles2" >&2
  exit 1
fi
echo "Installing EGL libraries for headless rendering (apt)..."
apt-get update -qq
DEBIAN_FRONTEND=noninteractive apt-get install -y -qq libegl1 libegl-mesa0 libgl1-mesa-dri libgles2 >/dev/null
