#!/usr/bin/env bash
# The check a maintainer's CI runs on a result filed by pull request (docs/leaderboard.md, "Filing a result
# made elsewhere"); no model, no GPU:
#
#   bash scripts/check_result.sh leaderboard/<spec>/<name> [--partial] [--base REF] [--specs DIR]
#
# 1. The trusted specs are benchmark_specs/ as committed at REF (the pull request's base), never the pull
#    request's own copy: a filer cannot bring the spec their result is checked against. --specs DIR names
#    the folder instead (for tests); with neither, the working tree's benchmark_specs/.
# 2. `evabench check-result`: the schemas, the spec's hash, integrity (digests, aggregates and search logs
#    rebuilt from the records, feasibility labels), a partial result refused unless --partial, and every
#    episode replayed from its recorded actions.
# 3. The site rebuilt with the result in it (--strict: nothing left out).
# Exit 0 only if all three pass.
set -euo pipefail
cd "$(dirname "$0")/.."
PYTHON=${PYTHON:-.venv/bin/python}
export MUJOCO_GL=${MUJOCO_GL:-egl}

result="" base="" specs="" partial=()
while [ $# -gt 0 ]; do
  case "$1" in
    --partial) partial=(--partial); shift ;;
    --base) base=${2:?--base needs a git ref}; shift 2 ;;
    --specs) specs=${2:?--specs needs a folder}; shift 2 ;;
    -*) echo "check_result.sh: unknown option $1" >&2; exit 2 ;;
    *) [ -z "$result" ] || { echo "check_result.sh: one result folder at a time" >&2; exit 2; }; result=$1; shift ;;
  esac
done
[ -n "$result" ] || { echo "usage: bash scripts/check_result.sh leaderboard/<spec>/<name> [--partial] [--base REF]" >&2; exit 2; }
[ -d "$result" ] || { echo "check_result.sh: $result: not a folder" >&2; exit 2; }

work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
if [ -n "$base" ]; then
  mkdir "$work/specs"
  git archive "$base" benchmark_specs | tar -x -C "$work/specs"
  specs="$work/specs/benchmark_specs"
fi
specs=${specs:-benchmark_specs}
results=$(dirname "$(dirname "$result")")

echo "== $result against the specs in $specs${base:+ (at $base)}"
"$PYTHON" -m evabench.cli check-result "$result" --specs "$specs" "${partial[@]}"
echo "== the site rebuilt from $results"
"$PYTHON" -m evabench.cli leaderboard --results "$results" --specs "$specs" --out "$work/site" --strict
echo "== $result: accepted"
