#!/usr/bin/env bash
# Installs everything slice-bench needs into ./.venv, system GL libraries included.
# Idempotent: a second run only checks. Usage: bash scripts/install.sh
set -euo pipefail
cd "$(dirname "$0")/.."

# Headless OpenGL for MuJoCo's renderer: Mesa's EGL (software llvmpipe) and OSMesa as fallback;
# libopengl0 is GLVND's libOpenGL.so.0, the GL library PyOpenGL loads beside EGL (none of the
# others depends on it: a bare machine would lack it).
GL_PACKAGES="libegl1 libegl-mesa0 libgl1-mesa-dri libosmesa6 libopengl0"
missing=""
for pkg in $GL_PACKAGES; do
  dpkg-query -W -f='${Status}' "$pkg" 2>/dev/null | grep -q "install ok installed" || missing="$missing $pkg"
done
if [ -n "$missing" ]; then
  if [ "$(id -u)" = "0" ]; then
    echo "installing system packages:$missing"
    apt-get update -qq
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq $missing
  else
    echo "missing system packages:$missing -- run as root: apt-get install -y$missing" >&2
    exit 1
  fi
fi

# Headless Chromium for the test that opens the leaderboard's HTML page (tests/test_benchmark_html.py);
# optional: without it that test is skipped and says why.
if ! dpkg-query -W -f='${Status}' chromium 2>/dev/null | grep -q "install ok installed"; then
  if [ "$(id -u)" = "0" ]; then
    echo "installing system packages: chromium (for the HTML page test)"
    apt-get update -qq
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium
  else
    echo "note: chromium is not installed (apt-get install -y chromium, as root); the HTML page test will be skipped" >&2
  fi
fi

PYTHON="${PYTHON:-python3}"
if [ ! -x .venv/bin/python ]; then
  if ! "$PYTHON" -c "import sys; sys.exit(sys.version_info < (3, 11))" 2>/dev/null; then
    echo "slice-bench needs Python >= 3.11; $PYTHON is $("$PYTHON" --version 2>&1 | head -n 1) -- set PYTHON=python3.11 (or newer)" >&2
    exit 1
  fi
  # Debian's own python3 ships venv without ensurepip (package python3-venv).
  if ! "$PYTHON" -c "import ensurepip" 2>/dev/null; then
    if [ "$(id -u)" = "0" ]; then
      apt-get update -qq
      DEBIAN_FRONTEND=noninteractive apt-get install -y -qq python3-venv
    else
      echo "$PYTHON cannot create a venv (no ensurepip) -- run as root: apt-get install -y python3-venv" >&2
      exit 1
    fi
  fi
  "$PYTHON" -m venv .venv
fi
# torch first, pinned: this machine kind has the CPU build of 2.13.0 on disk; an open range
# would make the resolver fetch a multi-GB CUDA build.
.venv/bin/python -m pip install -q --upgrade pip
.venv/bin/python -m pip install -q "torch==2.13.0"
# The ray extra: `slice-bench run --executor ray` and its test against a local Ray instance.
.venv/bin/python -m pip install -q -e ".[dev,ray]"
