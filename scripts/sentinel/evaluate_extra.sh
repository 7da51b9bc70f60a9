#!/usr/bin/env bash
# Evaluates the PART=extra recordings of scripts/sentinel/record_thesis.sh for rollout seed 100000
# (issue 18): the task-progression pool (id-100000 + goal-shift-100000) and the out-of-distribution
# successes of ood-100000 + ood-more-100000, under seed 100000's own constant-threshold calibration
# (the first 50 successes of cal-100000, every score, delta = 0.05: as evaluate_thesis.sh does).
#
# The erratic pool stays id-100000 + ood-100000, the same as in evaluate_thesis.sh's three-seed tables,
# so its per-split rows can be compared with the committed ones: they are the same recordings when the
# datasets were re-recorded with the same seeds (the renderer says whether they match).
#
#   SEEDS=100000 bash scripts/sentinel/record_thesis.sh && PART=extra SEEDS=100000 bash scripts/sentinel/record_thesis.sh
#   bash scripts/sentinel/evaluate_extra.sh [RUNS_DIR] [OUT_DIR]   # then python3 scripts/results/sentinel_thesis.py
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/../.."
runs="${1:-runs/sentinel-thesis}"
out="${2:-results/sentinel-pusht-thesis/extra}"
policy="${VIGIL_POLICY:-models/pusht-dp-scale-id}"
vigil="${VIGIL_BIN:-target/release/vigil}"
[ -x "$vigil" ] || cargo build --release -p vigil
scores="stac-mmd,stac-fkl,stac-rkl,output-variance,temporal-min,embedding-mahalanobis,rnd,elapsed-time"
seed=100000
for name in cal id ood ood-more goal-shift; do
    [ -d "$runs/$name-$seed" ] || {
        echo "missing $runs/$name-$seed (see the usage in $0)" >&2
        exit 1
    }
done
cal="$(mktemp -d)"
trap 'rm -rf "$cal"' EXIT
"$vigil" monitor calibrate --rollouts "$runs/cal-$seed" --score "$scores" --policy "$policy" \
    --episodes 50 --delta 0.05 --threshold-rule constant --out "$cal"
mkdir -p "$out/eval"
"$vigil" monitor eval --calibration "$cal" --policy "$policy" --json \
    --rollouts "$runs/id-$seed" "$runs/ood-$seed" "$runs/ood-more-$seed" "$runs/goal-shift-$seed" \
    --pool "seed-$seed=id-$seed,ood-$seed" --pool "goal-$seed=id-$seed,goal-shift-$seed" \
    > "$out/eval/constant-seed-$seed.json.tmp"
mv "$out/eval/constant-seed-$seed.json.tmp" "$out/eval/constant-seed-$seed.json"
echo "wrote $out" >&2
