#!/usr/bin/env bash
# The adversarially trained visuomotor reference: the configurations the lite
# run's attack found against submissions/visuomotor become oracle
# demonstrations, and the policy is fine-tuned on them mixed with clean ones.
# Every stage resumes where a killed run stopped and is skipped once done, so
# re-running this script after an interruption just carries on.
#
#   scripts/train_adversarial.sh                 # submissions/visuomotor-at
#   PER_TASK=10 WORK=data/at-small NAME=visuomotor-at-small scripts/train_adversarial.sh
#
# Then evaluate it as its baseline was (the search finds its own worst cases), on a lite spec the
# baseline has a result on (README, "Reference policy: visuomotor-at": eva-libero-lite-fast, 1 h 21 min):
#   .venv/bin/evabench run benchmark_specs/eva-libero-lite-fast.yaml --submission submissions/visuomotor-at \
#     --out data/runs/lite-fast-at --workers 2
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/setup.sh

BASELINE=${BASELINE:-visuomotor}                     # the submission fine-tuned, and the site's "before"
SOURCE=${SOURCE:-leaderboard/eva-libero-lite/$BASELINE}   # the run whose searches give the configurations
SPEC=${SPEC:-benchmark_specs/eva-libero-lite.yaml}    # that run's spec
SEED=${SEED:-0}
WORKERS=${WORKERS:-2}
WORK=${WORK:-data/visuomotor-at}
# Init states 0-9 (eva-libero-lite) and 40-49 (eva-libero-lite-clean) stay unseen.
CLEAN_INITS=${CLEAN_INITS:-10-39}
ADV_INITS=${ADV_INITS:-10-39}
PER_TASK=${PER_TASK:-20}              # kept per task and variation, as the Eva-VLA paper
EPOCHS=${EPOCHS:-10}
NAME=${NAME:-$BASELINE-at}
EVABENCH=.venv/bin/evabench

# The clean half of the mix: the baseline recipe's first collection (same seed, same episodes).
"$EVABENCH" demos --suite libero_object --inits "$CLEAN_INITS" --size 128 --seed "$SEED" --noise 0.1 \
  --workers "$WORKERS" --out "$WORK/clean"
if [ ! -f "$WORK/adversarial/demos.json" ]; then
  "$EVABENCH" adversarial-data "$SOURCE" --spec "$SPEC" --out "$WORK/adversarial" --inits "$ADV_INITS" \
    --per-task "$PER_TASK" --seed "$SEED"
fi
"$EVABENCH" demos --plan "$WORK/adversarial" --workers "$WORKERS"
if [ ! -f "$WORK/train/train.json" ]; then
  "$EVABENCH" train "$WORK/clean" "$WORK/adversarial" --out "$WORK/train" --seed "$SEED" --epochs "$EPOCHS" \
    --init "submissions/$BASELINE/policy.pt"
fi

mkdir -p "submissions/$NAME"
cp "$WORK/train/policy.pt" "$WORK/train/train_log.csv" "$WORK/train/loss.svg" "$WORK/train/train.json" \
  "submissions/$NAME/"
.venv/bin/python - "$WORK/train/submission.yaml" "submissions/$NAME/submission.yaml" "$NAME" "$BASELINE" "$SEED" <<'EOF'
import sys

import yaml

source, target, name, baseline, seed = sys.argv[1:]
document = yaml.safe_load(open(source))
document["name"] = name
document["display_name"] = "Visuomotor BC + DAgger + adversarial fine-tuning (evabench reference)"
document["baseline"] = baseline
document["notes"] = (
    f"submissions/{baseline} fine-tuned on oracle demonstrations under the configurations the attack of "
    "eva-libero-lite found against it, mixed uniformly by step with clean oracle demonstrations "
    "(scripts/train_adversarial.sh). The same network and observations as its baseline: the agent-view and "
    "wrist cameras, the proprioception and the instruction; never the simulator's object state. "
    f"Training seed {seed}."
)
open(target, "w").write(yaml.safe_dump(document, sort_keys=False, width=100))
EOF
echo "copied $WORK/train into submissions/$NAME/ (baseline: $BASELINE)"
