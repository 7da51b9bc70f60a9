#!/usr/bin/env bash
# The linear datamodeling score of vigil's attribution (issue 17: TRAK's own check, on a small fast
# recipe), in resumable steps (each skipped when its output exists):
#   1. a policy trained on all the demonstrations DEMOS (STEPS steps, DOWN_DIMS, lr 3e-4, seed 0);
#   2. ROLLOUTS recorded rollouts of it (seeds from 100000): the test samples;
#   3. every training and rollout sample featurised (SRHT, d = PROJ_DIM, DRAWS draws);
#   4. SUBSETS random subsets of the demonstrations (ALPHA of them each, subset s drawn with
#      random.Random(SUBSET_SEED * 1000 + s)), a policy retrained on each with the same recipe and
#      seed, and its outputs on the rollout samples (`vigil curate outputs`);
#   5. `vigil curate lds` over them: lds.json.
# Usage: bash scripts/curate/lds.sh   (env: OUT, DEMOS, STEPS, DOWN_DIMS, ROLLOUTS, DRAWS, PROJ_DIM,
#        LAMBDA, SUBSETS, ALPHA, SUBSET_SEED; target/release/vigil). DEMOS defaults to the pilot's
#        51 mixed-quality training demonstrations: on a fresh machine make them with
#        `OUT=target/cupid-mq-30k DEMOS_ONLY=1 bash scripts/curate/mixed_quality.sh`.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
vigil="$root/target/release/vigil"
out="${OUT:-$root/target/cupid-lds}"
demos="${DEMOS:-$root/target/cupid-mq-30k/demos-train}"
steps="${STEPS:-5000}"
dims="${DOWN_DIMS:-16,32,64}"
rollouts="${ROLLOUTS:-30}"
draws="${DRAWS:-64}"
dim="${PROJ_DIM:-4000}"
lambda="${LAMBDA:-0}"
subsets="${SUBSETS:-50}"
alpha="${ALPHA:-0.5}"
subset_seed="${SUBSET_SEED:-0}"
[ -d "$demos" ] || { echo "no demonstrations at $demos (see the usage above)" >&2; exit 2; }
demos="$(cd "$demos" && pwd)"
mkdir -p "$out"
out="$(cd "$out" && pwd)"
cd "$out"
log() { printf '[%s] %s\n' "$(date +%T)" "$*" >&2; }
train() { # data out
    if [ ! -f "$2/.done" ]; then
        "$vigil" train pusht-dp --data "$1" --out "$2" --steps "$steps" --down-dims "$dims" --lr 3e-4 \
            --seed 0 >/dev/null
        touch "$2/.done"
    fi
}

log "training on all $(basename "$demos") ($steps steps, $dims)"
train "$demos" full
if [ ! -d rollouts ]; then
    log "recording $rollouts rollouts (seeds from 100000)"
    "$vigil" rollout pusht --policy full --episodes "$rollouts" --seed 100000 --batch 0 --out rollouts \
        >/dev/null
fi
log "featurising (d = $dim, $draws draws; resumes)"
"$vigil" curate featurize --policy full --demos "$demos" --rollouts rollouts --out features \
    --proj-dim "$dim" --draws "$draws" >/dev/null
total="$("$vigil" dataset info "$demos" --json | python3 -c 'import json,sys; print(json.load(sys.stdin)["total_episodes"])')"
mkdir -p subsets models outputs
for s in $(seq 0 $((subsets - 1))); do
    [ -f "outputs/s$s.json" ] && continue
    if [ ! -d "subsets/s$s" ]; then
        episodes="$(python3 - "$total" "$alpha" "$subset_seed" "$s" <<'PY'
import random, sys
n, alpha, seed, s = int(sys.argv[1]), float(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4])
print(",".join(map(str, sorted(random.Random(seed * 1000 + s).sample(range(n), round(alpha * n))))))
PY
)"
        "$vigil" dataset merge "$demos:$episodes" --out "subsets/s$s" >/dev/null
    fi
    log "subset $s: training"
    train "subsets/s$s" "models/s$s"
    "$vigil" curate outputs --features features --policy "models/s$s" --trained-on "subsets/s$s" \
        --out "outputs/s$s.json"
done
"$vigil" curate lds --features features --lambda "$lambda" --out lds.json outputs/s*.json
