#!/usr/bin/env bash
# Set up (if needed) and run the whole test suite, slow tests included, after lint, on every core.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
bash scripts/setup_browser.sh   # Debian's chromium, for the site's browser tests
export MUJOCO_GL=${MUJOCO_GL:-egl}
.venv/bin/ruff check .
.venv/bin/ruff format --check .
# One test worker per core (EVABENCH_TEST_WORKERS to choose; 0 runs in this process), each test file whole on one
# worker, the leaderboard tests together, the longest files first (tests/conftest.py): one test's episodes leave
# a core idle.
.venv/bin/python -m pytest -n "${EVABENCH_TEST_WORKERS:-auto}" --dist loadgroup --no-loadscope-reorder "$@"
