#!/usr/bin/env bash
# Issue 17, experiment 2 (a brittle strategy, the thesis's TuckBox), the attribution half, in resumable
# steps (each skipped when its output exists; training, collection and featurisation resume inside):
#   1. a 2:1 mixture of two expert strategies from scripts/curate/strategy_probe.sh's demonstrations
#      (DOMINANT episodes 0..2N/3-1 and MINORITY episodes 2N/3..N-1 of the probe's sets, so every reset
#      seed appears once), split at random (seed SPLIT_SEED) into 2/3 training and 1/3 holdout;
#   2. a base policy on the training split (STEPS, DOWN_DIMS), evaluated on 200 episodes of `default`
#      and of SHIFT;
#   3. ROLLOUTS recorded rollouts of it under SHIFT (the deployment the curation should fix), featurised
#      with every demonstration (SRHT, d = PROJ_DIM, DRAWS draws);
#   4. every method's scores, the oracle ranking the minority strategy first;
#   5. tier_separation.py on the strategy labels: how each method's scores order the two strategies.
# Usage: SHIFT=cog-shift bash scripts/curate/strategy.sh   (env: PROBE, OUT, DOMINANT, MINORITY, N, SHIFT,
#        STEPS, DOWN_DIMS, ROLLOUTS, DRAWS, PROJ_DIM, LAMBDA, SPLIT_SEED, VIGIL; DEMOS_ONLY=1 stops after
#        step 1: on a fresh machine `DEMOS_ONLY=1 bash scripts/curate/strategy_probe.sh` then
#        `DEMOS_ONLY=1 SHIFT=cog-shift bash scripts/curate/strategy.sh` rebuild the datasets that the
#        committed scores in results/cupid-strategy-mix/ name, and curves.sh can run on them)
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
vigil="${VIGIL:-$root/target/release/vigil}"
probe="$(cd "${PROBE:-$root/target/cupid-strategy}" && pwd)"
out="${OUT:-$root/target/cupid-strategy-mix}"
dominant="${DOMINANT:-oblique}"
minority="${MINORITY:-normal}"
n="${N:-150}"
shift_variation="${SHIFT:?set SHIFT to the variation under which the dominant strategy fails (strategy_probe.sh)}"
steps="${STEPS:-30000}"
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
label_of() { # probe strategy -> the `strategy` label its settings file writes into every episode
    local file="$root/scripts/curate/expert-$1.toml" label
    label="$(sed -n 's/^strategy = "\(.*\)"$/\1/p' "$file")"
    [ -n "$label" ] || { echo "no strategy label in $file" >&2; exit 2; }
    echo "$label"
}
cut=$((n * 2 / 3))
if [ ! -d demos-all ]; then
    "$vigil" dataset merge "$probe/demos-$dominant:0-$((cut - 1))" "$probe/demos-$minority:$cut-$((n - 1))" \
        --successful --out demos-all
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
if [ ! -f base/.done ]; then
    log "training the base policy ($steps steps, $dims)"
    "$vigil" train pusht-dp --data demos-train --out base --steps "$steps" --down-dims "$dims" --lr 3e-4 \
        >/dev/null
    touch base/.done
fi
for variation in default "$shift_variation"; do
    f="base-eval-$variation.json"
    [ -f "$f" ] && continue
    log "evaluating the base policy on $variation (200 episodes, seeds from 300000)"
    "$vigil" eval pusht --policy base --variation "$variation" --episodes 200 --seed 300000 --json > "$f.tmp"
    mv "$f.tmp" "$f"
done
if [ ! -d rollouts ]; then
    log "recording $rollouts rollouts on $shift_variation (seeds from 100000)"
    "$vigil" rollout pusht --policy base --variation "$shift_variation" --episodes "$rollouts" --seed 100000 \
        --batch 0 --out rollouts
fi
log "featurising (d = $dim, $draws draws; resumes)"
"$vigil" curate featurize --policy base --demos demos-train --holdout demos-holdout --rollouts rollouts \
    --out features --proj-dim "$dim" --draws "$draws"
for method in cupid cupid-quality quality random success-similarity demo-score; do
    [ -f "scores-$method.json" ] && continue
    if ! "$vigil" curate score --features features --method "$method" --lambda "$lambda" \
        --out "scores-$method.json" --json > /dev/null; then
        # (Demo-SCORE cannot run when the rollouts under the shift are all failures, as in the thesis's
        # TuckBox; any other method failing is an error)
        [ "$method" = demo-score ] || exit 1
        log "demo-score: no scores (the message above; it needs successes and failures)"
    fi
done
[ -f scores-oracle.json ] || "$vigil" curate score --features features --method oracle --lambda "$lambda" \
    --oracle-strategies "$(label_of "$minority"),$(label_of "$dominant")" --out scores-oracle.json --json > /dev/null
[ -f scores-cupid-baseline.json ] || "$vigil" curate score --features features --method cupid --baseline \
    --lambda "$lambda" --out scores-cupid-baseline.json --json > /dev/null
python3 "$root/scripts/curate/tier_separation.py" "$out" strategy "$(label_of "$minority")" \
    "$(label_of "$dominant")" > strategy-separation.json
cat strategy-separation.json
