#!/usr/bin/env bash
# The visuomotor reference policy from scratch: oracle demonstrations, behaviour
# cloning, DAgger rounds labelled by the oracle, then the weights copied into
# submissions/visuomotor/. Every stage resumes where a killed run stopped
# (demonstrations per episode, training per epoch) and is skipped once done,
# so re-running this script after an interruption just carries on.
#
#   scripts/train_visuomotor.sh                 # the committed policy's recipe
#   SEED=1 WORK=data/vm-seed1 scripts/train_visuomotor.sh
#   SUITE=libero_spatial PROFILE=fast WORK=data/visuomotor-spatial NAME=visuomotor-spatial \
#     scripts/train_visuomotor.sh             # the ablation spec's reference (eva-libero-ablations)
#
# On this 2-core CPU it takes hours; the README lists each stage's measured time.
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/setup.sh

SUITE=${SUITE:-libero_object}
SEED=${SEED:-0}
SIZE=${SIZE:-128}
WORKERS=${WORKERS:-2}
WORK=${WORK:-data/visuomotor}
DEMO_INITS=${DEMO_INITS:-10-39}      # 0-9 and 40-49 stay unseen: eva-libero-lite(-clean) run on them
DAGGER_INITS=${DAGGER_INITS:-10-19}
DAGGER_ROUNDS=${DAGGER_ROUNDS:-1}
DAGGER_BETA=${DAGGER_BETA:-0}
DAGGER_STEPS=${DAGGER_STEPS:-200}
EPOCHS=${EPOCHS:-20}
DAGGER_EPOCHS=${DAGGER_EPOCHS:-10}
NOISE=${NOISE:-0.1}
PROFILE=${PROFILE:-}                 # a render profile: draw the demonstrations as the evaluation spec will
NAME=${NAME:-visuomotor}             # the submission folder the weights are copied into
EVABENCH=.venv/bin/evabench
drawing=()
if [ -n "$PROFILE" ]; then drawing=(--profile "$PROFILE"); fi

"$EVABENCH" demos --suite "$SUITE" --inits "$DEMO_INITS" --size "$SIZE" --seed "$SEED" --noise "$NOISE" \
  "${drawing[@]}" --workers "$WORKERS" --out "$WORK/demos"
folders=("$WORK/demos")
if [ ! -f "$WORK/round0/train.json" ]; then
  "$EVABENCH" train "${folders[@]}" --out "$WORK/round0" --seed "$SEED" --epochs "$EPOCHS"
fi
for round in $(seq 1 "$DAGGER_ROUNDS"); do
  previous="$WORK/round$((round - 1))"
  "$EVABENCH" demos --suite "$SUITE" --inits "$DAGGER_INITS" --size "$SIZE" --seed "$((SEED + round))" \
    --learner "$previous" --beta "$DAGGER_BETA" --max-steps "$DAGGER_STEPS" "${drawing[@]}" --workers "$WORKERS" \
    --out "$WORK/dagger$round"
  folders+=("$WORK/dagger$round")
  if [ ! -f "$WORK/round$round/train.json" ]; then
    "$EVABENCH" train "${folders[@]}" --out "$WORK/round$round" --seed "$SEED" --epochs "$DAGGER_EPOCHS" \
      --init "$previous/policy.pt"
  fi
done

final="$WORK/round$DAGGER_ROUNDS"
mkdir -p "submissions/$NAME"
cp "$final/policy.pt" "$final/train_log.csv" "$final/loss.svg" "$final/train.json" "submissions/$NAME/"
sed "s/^name: .*/name: $NAME/" "$final/submission.yaml" > "submissions/$NAME/submission.yaml"
echo "copied $final into submissions/$NAME/"
