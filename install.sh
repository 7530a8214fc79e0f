#!/usr/bin/env bash
# Set-up: a virtual environment in .venv with acoustic-slam and its test extra installed.
# Installs the one system library open3d needs (libusb-1.0-0) through apt-get when run as root.
set -euo pipefail
cd "$(dirname "$0")"
PYTHON=${PYTHON:-python3}

if ! "$PYTHON" -c 'import sys; sys.exit(sys.version_info < (3, 11))' 2>/dev/null; then
  echo "install.sh: acoustic-slam needs Python 3.11 or newer as '$PYTHON' (set PYTHON=/path/to/python3.11)" >&2
  exit 2
fi

if ! /sbin/ldconfig -p 2>/dev/null | grep -q 'libusb-1.0.so.0'; then
  if [ "$(id -u)" = 0 ]; then
    echo "install.sh: installing libusb-1.0-0 (needed by open3d) with apt-get"
    apt-get update -qq >/dev/null
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq libusb-1.0-0 >/dev/null
  else
    echo "install.sh: open3d needs the system package libusb-1.0-0: run 'sudo apt-get install libusb-1.0-0', then this again" >&2
    exit 2
  fi
fi

[ -x .venv/bin/python ] || "$PYTHON" -m venv .venv
.venv/bin/python -m pip install -q --upgrade pip
.venv/bin/python -m pip install -q -e ".[test]"
# numba compiles the frontend's and backends' kernels on first use and caches them beside the
# code; a short exploration does that once here, so the first real run starts at full speed
echo "install.sh: compiling the numba kernels once (about half a minute)"
warm=$(mktemp -d)
.venv/bin/acoustic-slam explore --steps 30 --out "$warm/run" >/dev/null
rm -rf "$warm"
echo "install.sh: acoustic-slam is installed in .venv"
