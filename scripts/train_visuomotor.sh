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
#   SUITE="libero_spatial libero_object libero_goal libero_10" PROFILE=fast DAGGER_STEPS= HIDDEN=512 \
#     WORK=data/visuomotor-libero NAME=visuomotor-libero scripts/train_visuomotor.sh
#                                             # one policy for all four suites (eva-libero-lite-4suites)
#
# SUITE may name several suites: each gets its own demonstration and DAgger
# folders (demos-SUITE, daggerN-SUITE) and one policy is trained on all of them.
# An empty DAGGER_STEPS lets each DAgger episode run to its suite's step limit.
# OBSERVED_AT (robosuite, the default, or step_end) is when within a step the
# demonstrations observe (evabench.sim.scene.OBSERVATION_INSTANTS); folders
# begun before 2026-12-21 observed at the step's end, and resume only so.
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
DEMO_EVERY=${DEMO_EVERY:-1}          # keep every N-th step of a demonstration: the cameras draw only there
DAGGER_INITS=${DAGGER_INITS:-10-19}
DAGGER_ROUNDS=${DAGGER_ROUNDS:-1}
DAGGER_BETA=${DAGGER_BETA:-0}
DAGGER_STEPS=${DAGGER_STEPS-200}
EPOCHS=${EPOCHS:-20}
DAGGER_EPOCHS=${DAGGER_EPOCHS:-10}
NOISE=${NOISE:-0.1}
PROFILE=${PROFILE:-}                 # a render profile: draw the demonstrations as the evaluation spec will
PROFILE_VERSION=${PROFILE_VERSION:-} # its version (default: the current one); folders begun before 2026-12-22 drew as 2
OBSERVED_AT=${OBSERVED_AT:-robosuite}
CHANNELS=${CHANNELS:-16}
HIDDEN=${HIDDEN:-256}
NAME=${NAME:-visuomotor}             # the submission folder the weights are copied into
EVABENCH=.venv/bin/evabench
drawing=(--observed-at "$OBSERVED_AT")
if [ -n "$PROFILE" ]; then drawing+=(--profile "$PROFILE"); fi
if [ -n "$PROFILE_VERSION" ]; then drawing+=(--profile-version "$PROFILE_VERSION"); fi

read -r -a suites <<< "$SUITE"
# One suite keeps the folder names the committed policies were trained from.
folder() { if [ "${#suites[@]}" -eq 1 ]; then echo "$WORK/$1"; else echo "$WORK/$1-$2"; fi; }
steps=()
if [ -n "$DAGGER_STEPS" ]; then steps=(--max-steps "$DAGGER_STEPS"); fi
network=(--channels "$CHANNELS" --hidden "$HIDDEN")

folders=()
for suite in "${suites[@]}"; do
  "$EVABENCH" demos --suite "$suite" --inits "$DEMO_INITS" --size "$SIZE" --seed "$SEED" --noise "$NOISE" \
    --every "$DEMO_EVERY" "${drawing[@]}" --workers "$WORKERS" --out "$(folder demos "$suite")"
  folders+=("$(folder demos "$suite")")
done
if [ ! -f "$WORK/round0/train.json" ]; then
  "$EVABENCH" train "${folders[@]}" --out "$WORK/round0" --seed "$SEED" --epochs "$EPOCHS" "${network[@]}"
fi
for round in $(seq 1 "$DAGGER_ROUNDS"); do
  previous="$WORK/round$((round - 1))"
  for suite in "${suites[@]}"; do
    "$EVABENCH" demos --suite "$suite" --inits "$DAGGER_INITS" --size "$SIZE" --seed "$((SEED + round))" \
      --learner "$previous" --beta "$DAGGER_BETA" "${steps[@]}" "${drawing[@]}" --workers "$WORKERS" \
      --out "$(folder "dagger$round" "$suite")"
    folders+=("$(folder "dagger$round" "$suite")")
  done
  if [ ! -f "$WORK/round$round/train.json" ]; then
    "$EVABENCH" train "${folders[@]}" --out "$WORK/round$round" --seed "$SEED" --epochs "$DAGGER_EPOCHS" \
      --init "$previous/policy.pt" "${network[@]}"
  fi
done

final="$WORK/round$DAGGER_ROUNDS"
mkdir -p "submissions/$NAME"
cp "$final/policy.pt" "$final/train_log.csv" "$final/loss.svg" "$final/train.json" "submissions/$NAME/"
sed "s/^name: .*/name: $NAME/" "$final/submission.yaml" > "submissions/$NAME/submission.yaml"
echo "copied $final into submissions/$NAME/"
