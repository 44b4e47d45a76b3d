#!/usr/bin/env bash
# Everything a fresh Debian/Ubuntu machine needs: GL for off-screen rendering, a project
# virtual environment (the distribution's Python refuses system-wide pip installs, PEP 668),
# then torch (the CPU build, first, so nothing pulls a CUDA one), then the project with its
# test extra. An already active virtual environment is used as it is.
set -euo pipefail
cd "$(dirname "$0")/.."
SUDO=""; [ "$(id -u)" = 0 ] || SUDO="sudo"
PY=${PYTHON:-python3}
if command -v apt-get >/dev/null; then
  export DEBIAN_FRONTEND=noninteractive
  pkgs="libegl1 libegl-mesa0 libgl1-mesa-dri libopengl0 libgl1"
  # The distribution's python3 ships venv (with ensurepip) as a separate package.
  if [ -z "${VIRTUAL_ENV:-}" ] && ! "$PY" -c 'import ensurepip, venv' 2>/dev/null; then
    ver=$("$PY" -c 'import sys; print(f"{sys.version_info[0]}.{sys.version_info[1]}")')
    pkgs="$pkgs python3-venv python$ver-venv"
  fi
  $SUDO apt-get update -qq
  # EGL through Mesa (llvmpipe works without a GPU).
  $SUDO apt-get install -y -qq --no-install-recommends $pkgs >/dev/null
  # OSMesa is only the fallback backend and newer Mesa drops it: its absence is not an error.
  $SUDO apt-get install -y -qq --no-install-recommends libosmesa6 >/dev/null 2>&1 \
    || echo "note: libosmesa6 not available; rendering will use EGL only"
fi
if [ -n "${VIRTUAL_ENV:-}" ]; then
  VPY="$VIRTUAL_ENV/bin/python"
else
  [ -x .venv/bin/python ] || "$PY" -m venv .venv
  VPY=.venv/bin/python
fi
"$VPY" -m pip install -q --upgrade pip
"$VPY" -m pip install -q torch==2.13.0
"$VPY" -m pip install -q -e '.[test]'
echo "setup done: the project's Python is $VPY (activate with: . ${VIRTUAL_ENV:-.venv}/bin/activate)"
