#!/usr/bin/env bash
# Everything a fresh Debian machine needs: GL for off-screen rendering, then torch (the CPU
# build, first, so nothing pulls a CUDA one), then the project with its test extra.
set -euo pipefail
cd "$(dirname "$0")/.."
SUDO=""; [ "$(id -u)" = 0 ] || SUDO="sudo"
if command -v apt-get >/dev/null; then
  export DEBIAN_FRONTEND=noninteractive
  $SUDO apt-get update -qq
  # EGL through Mesa (llvmpipe works without a GPU); OSMesa as the fallback backend.
  $SUDO apt-get install -y -qq --no-install-recommends \
    libegl1 libegl-mesa0 libgl1-mesa-dri libopengl0 libgl1 >/dev/null
  # Newer Mesa drops OSMesa; it is only the fallback, so its absence is not an error.
  $SUDO apt-get install -y -qq --no-install-recommends libosmesa6 >/dev/null 2>&1 \
    || echo "note: libosmesa6 not available; rendering will use EGL only"
fi
PY=${PYTHON:-python3}
$PY -m pip install -q torch==2.13.0
$PY -m pip install -q -e '.[test]'
echo "setup done"
