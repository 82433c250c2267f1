#!/usr/bin/env bash
# Set up evabench on a fresh machine: system GL libraries for rendering (if
# missing), a virtual environment in .venv, and the package with its pinned
# dependencies. Safe to re-run; it installs only what is missing.
set -euo pipefail
cd "$(dirname "$0")/.."

PYTHON=${PYTHON:-python3.11}
command -v "$PYTHON" >/dev/null 2>&1 || PYTHON=python3
if ! "$PYTHON" -c 'import sys; sys.exit(sys.version_info[:2] != (3, 11))'; then
  echo "evabench needs Python 3.11 (found $("$PYTHON" --version 2>&1)); set PYTHON=/path/to/python3.11" >&2
  exit 1
fi

# MuJoCo renders off-screen through EGL; Mesa provides a software EGL on CPU machines.
if ! ldconfig -p | grep -q 'libEGL.so.1' || ! ls /usr/lib/*/dri/swrast_dri.so >/dev/null 2>&1; then
  if [ "$(id -u)" = 0 ]; then
    echo "installing the EGL and Mesa libraries for off-screen rendering"
    apt-get update -qq
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq libegl1 libgl1 libgl1-mesa-dri libglx-mesa0 >/dev/null
  else
    echo "warning: libEGL or Mesa's software driver is missing; install libegl1 and libgl1-mesa-dri" >&2
  fi
fi

# The fault-injection tests kill commands at exact system calls with strace (Debian's strace package).
if ! command -v strace >/dev/null 2>&1; then
  if [ "$(id -u)" = 0 ]; then
    echo "installing strace for the fault-injection tests"
    apt-get update -qq
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq strace >/dev/null
  else
    echo "warning: strace is missing; the tests that kill commands at exact system calls will be skipped" >&2
  fi
fi

if [ ! -x .venv/bin/python ]; then
  "$PYTHON" -m venv .venv
  .venv/bin/python -m pip install -q --upgrade pip
fi
STAMP=.venv/.evabench-installed
if [ ! -f "$STAMP" ] || [ pyproject.toml -nt "$STAMP" ]; then
  .venv/bin/python -m pip install -q -e '.[dev,ray,torch]'
  touch "$STAMP"
fi
