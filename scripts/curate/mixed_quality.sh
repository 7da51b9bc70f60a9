#!/usr/bin/env bash
# CUPID on mixed-quality PushT demonstrations (issue 17, experiment 1), in resumable steps: each step
# is skipped when its output exists, and training / collection / featurisation resume inside a step.
#   1. expert demonstrations of the high, medium and low tiers (N_PER_TIER each, disjoint seeds), the
#      successful ones merged, split at random (seed SPLIT_SEED) into 2/3 training and 1/3 holdout;
#   2. a base policy trained on the training split (STEPS steps, DOWN_DIMS), evaluated on 200 episodes;
#   3. ROLLOUTS recorded rollouts of it, every sample featurised (SRHT, d = PROJ_DIM, DRAWS draws);
#   4. every method's scores (the state-based success-similarity and demo-score too, and CUPID with the
#      baseline-subtracted return);
#   5. tier_separation.py: how each method's scores order the tiers (no retraining yet).
# Usage: bash scripts/curate/mixed_quality.sh   (env: OUT, N_PER_TIER, STEPS, DOWN_DIMS, ROLLOUTS, DRAWS,
#        PROJ_DIM, LAMBDA, SPLIT_SEED; DEMOS_ONLY=1 stops after step 1, which is all that
#        scripts/curate/curves.sh needs beside committed scores; target/release/vigil)
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
vigil="$root/target/release/vigil"
out="${OUT:-$root/target/cupid-mixed-quality}"
n="${N_PER_TIER:-30}"
steps="${STEPS:-10000}"
dims="${DOWN_DIMS:-32,64,128}"
rollouts="${ROLLOUTS:-100}"
draws="${DRAWS:-16}"
dim="${PROJ_DIM:-4000}"
lambda="${LAMBDA:-0}"
split_seed="${SPLIT_SEED:-0}"
mkdir -p "$out"
out="$(cd "$out" && pwd)"
cd "$out"
log() { printf '[%s] %s\n' "$(date +%T)" "$*" >&2; }

seed=0
for tier in high medium low; do
    if [ ! -d "demos-$tier" ]; then
        log "collecting $n $tier-tier demonstrations (seeds $seed..)"
        "$vigil" collect pusht --episodes "$n" --seed "$seed" --quality "$tier" --out "demos-$tier" \
            $( [ -d "demos-$tier.partial" ] && echo --resume ) >/dev/null
    fi
    seed=$((seed + 1000))
done
if [ ! -d demos-all ]; then
    "$vigil" dataset merge demos-high demos-medium demos-low --successful --out demos-all
fi
if [ ! -d demos-train ]; then
    total="$("$vigil" dataset info demos-all --json | python3 -c 'import json,sys; print(json.load(sys.stdin)["total_episodes"])')"
    read -r train_list holdout_list < <(python3 "$root/scripts/curate/split.py" "$total" "$split_seed")
    "$vigil" dataset merge "demos-all:$train_list" --out demos-train
    "$vigil" dataset merge "demos-all:$holdout_list" --out demos-holdout
fi
if [ "${DEMOS_ONLY:-0}" = 1 ]; then
    log "demonstrations ready (DEMOS_ONLY=1: stopping before the base policy)"
    exit 0
fi
if [ ! -f base/model.safetensors ] || [ ! -f base/.done ]; then
    log "training the base policy ($steps steps, $dims)"
    "$vigil" train pusht-dp --data demos-train --out base --steps "$steps" --down-dims "$dims" --lr 3e-4
    touch base/.done
fi
if [ ! -f base-eval.json ]; then
    log "evaluating the base policy (200 episodes, seeds from 300000)"
    "$vigil" eval pusht --policy base --episodes 200 --seed 300000 --json > base-eval.json.tmp
    mv base-eval.json.tmp base-eval.json
fi
if [ ! -d rollouts ]; then
    log "recording $rollouts rollouts (seeds from 100000)"
    "$vigil" rollout pusht --policy base --episodes "$rollouts" --seed 100000 --batch 0 --out rollouts
fi
log "featurising (d = $dim, $draws draws; resumes)"
"$vigil" curate featurize --policy base --demos demos-train --holdout demos-holdout --rollouts rollouts \
    --out features --proj-dim "$dim" --draws "$draws"
for method in cupid cupid-quality quality random oracle success-similarity demo-score; do
    "$vigil" curate score --features features --method "$method" --lambda "$lambda" --out "scores-$method.json" --json > /dev/null
done
"$vigil" curate score --features features --method cupid --baseline --lambda "$lambda" --out scores-cupid-baseline.json --json > /dev/null
python3 "$root/scripts/curate/tier_separation.py" "$out" > tier-separation.json
cat tier-separation.json
