#!/usr/bin/env bash
# Set up ans-debit on a fresh machine: the system library open3d needs, a virtual environment in .venv,
# and the package with its dev tools. Safe to run again (it only does what is missing).
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}

if ! ldconfig -p 2>/dev/null | grep -q 'libusb-1.0.so.0'; then
  echo "setup: installing libusb-1.0-0 (needed by open3d)" >&2
  SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO="sudo"
  $SUDO apt-get update -qq >/dev/null && $SUDO apt-get install -y -qq libusb-1.0-0 >/dev/null
fi

if [ ! -x .venv/bin/python ]; then
  echo "setup: creating .venv" >&2
  "$PY" -m venv .venv
fi
stamp=.venv/.ans-debit-installed
if [ ! -f "$stamp" ] || [ pyproject.toml -nt "$stamp" ]; then
  echo "setup: installing ans-debit and its dependencies into .venv" >&2
  .venv/bin/python -m pip install -q --upgrade pip >/dev/null
  # torch is pinned to 2.13.0 in pyproject.toml: the CPU build that this machine kind keeps on local disk.
  .venv/bin/python -m pip install -q -e '.[dev]'
  touch "$stamp"
fi
