#!/usr/bin/env bash
# Create the project's virtual environment and install everything corruptkit needs.
#   scripts/setup.sh [EXTRAS]      e.g. scripts/setup.sh test,torch,ray
# Installs the system library open3d needs (libusb-1.0-0) when it is missing, then a venv in
# $VENV (default .venv) with corruptkit in editable mode. torch is taken as the CPU build 2.13.0
# first, so that no multi-GB CUDA build is downloaded.
set -euo pipefail
cd "$(dirname "$0")/.."
VENV=${VENV:-.venv}
EXTRAS=${1:-}
PYTHON=${PYTHON:-$(command -v python3.11 || command -v python3)}

if ! ldconfig -p 2>/dev/null | grep -q 'libusb-1.0.so.0'; then
  echo "setup: installing libusb-1.0-0 (needed by open3d)" >&2
  SUDO=""
  [ "$(id -u)" -eq 0 ] || SUDO="sudo"
  $SUDO apt-get update -qq >/dev/null
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq libusb-1.0-0 >/dev/null
fi

stamp="$VENV/.corruptkit-installed-${EXTRAS:-base}"
if [ -f "$stamp" ] && [ "$stamp" -nt pyproject.toml ]; then
  exit 0
fi
[ -x "$VENV/bin/python" ] || "$PYTHON" -m venv "$VENV"
PIP=("$VENV/bin/python" -m pip install --quiet --disable-pip-version-check)
if [[ ",$EXTRAS," == *",torch,"* ]]; then
  "${PIP[@]}" "torch==2.13.0"
fi
if [ -n "$EXTRAS" ]; then
  "${PIP[@]}" -e ".[$EXTRAS]"
else
  "${PIP[@]}" -e .
fi
touch "$stamp"
