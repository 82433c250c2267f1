#!/usr/bin/env bash
# Rebuild the committed static site, site/, from leaderboard/ (the accepted results and the paper's reported
# numbers), checking each result against the specs in benchmark_specs/. Commit site/ afterwards:
# tests/leaderboard/test_committed_site.py fails while a rebuild would give other bytes.
# --strict: exit 1 when a result or reported file is left out (the build still writes the site).
set -euo pipefail
cd "$(dirname "$0")/.."
exec .venv/bin/evabench leaderboard --results leaderboard --specs benchmark_specs --out site --strict "$@"
