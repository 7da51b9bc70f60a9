#!/usr/bin/env bash
# Evaluates the recordings of scripts/sentinel/record_thesis.sh (issue 18, the thesis's setup) into
# results/sentinel-pusht-thesis/; then `python3 scripts/results/sentinel_thesis.py` renders
# results/sentinel-pusht-thesis.md.
#
#   1. Per rollout seed, its own calibration (the first 50 successes of cal-<seed>), every score, under
#      the constant and band thresholds; evaluated on the erratic pool (id + ood, + ood-more when
#      PART=extra recorded it) and, for seed 100000, the task-progression pool (id + goal-shift).
#   2. The batch ablation on the same recordings: STAC with the first B = 32, 64, 128 of the 256 chunks.
#   3. The cut-off sweep (T = 2..38), calibrated on cal-100000, over the three erratic pools.
#   4. When PART=sampler was recorded: DDPM-100 vs DDIM-10 at B = 64 on seed 100000.
#
#   bash scripts/sentinel/evaluate_thesis.sh [RUNS_DIR] [OUT_DIR]
#   5. With MODEL_BASED=1: the model-based baselines (ddpm-loss, temporal-ddpm-loss; constant threshold),
#      which cost denoising passes per chunk (their own pass, kept apart so it can run later).
#
#   MODEL_BASED=1 bash scripts/sentinel/evaluate_thesis.sh
#
#   With ONLY=sampler it runs step 4 alone (the sampler sets need no other recording).
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/../.."
runs="${1:-runs/sentinel-thesis}"
out="${2:-results/sentinel-pusht-thesis}"
policy="${VIGIL_POLICY:-models/pusht-dp-scale-id}"
vigil="${VIGIL_BIN:-target/release/vigil}"
[ -x "$vigil" ] || cargo build --release -p vigil
scores="stac-mmd,stac-fkl,stac-rkl,output-variance,temporal-min,embedding-mahalanobis,rnd,elapsed-time"
# The rollout seeds whose three sets are recorded (record_thesis.sh records them seed by seed).
seeds=()
for seed in 100000 200000 300000; do
    if [ -d "$runs/cal-$seed" ] && [ -d "$runs/id-$seed" ] && [ -d "$runs/ood-$seed" ]; then
        seeds+=("$seed")
    fi
done
evaluate_sampler() {
    for prefix in ddim64 ddpm; do
        dir="$out/cal/$prefix/cal-100000"
        mkdir -p "$dir" "$out/eval"
        "$vigil" monitor calibrate --rollouts "$runs/$prefix-cal-100000" --score "$scores" --policy "$policy" \
            --episodes 50 --delta 0.05 --out "$dir"
        "$vigil" monitor eval --calibration "$dir" --rollouts "$runs/$prefix-id-100000" "$runs/$prefix-ood-100000" \
            --pool "seed-100000=$prefix-id-100000,$prefix-ood-100000" --policy "$policy" \
            --json > "$out/eval/$prefix-seed-100000.json"
    done
}
if [ "${ONLY:-}" = sampler ]; then
    if [ ! -d "$runs/ddpm-ood-100000" ]; then
        echo "the sampler sets are not recorded in $runs (run PART=sampler scripts/sentinel/record_thesis.sh)" >&2
        exit 1
    fi
    evaluate_sampler
    exit 0
fi
if [ "${#seeds[@]}" = 0 ]; then
    echo "no rollout seed is fully recorded in $runs (run scripts/sentinel/record_thesis.sh)" >&2
    exit 1
fi
mkdir -p "$out/cal" "$out/eval"
evaluate() { # calibration-dir json seed [extra eval args]
    local dir="$1" json="$2" seed="$3"
    shift 3
    local sets=("$runs/id-$seed" "$runs/ood-$seed")
    local members="id-$seed,ood-$seed"
    if [ -d "$runs/ood-more-$seed" ]; then
        sets+=("$runs/ood-more-$seed")
        members="$members,ood-more-$seed"
    fi
    local pools=(--pool "seed-$seed=$members")
    if [ -d "$runs/goal-shift-$seed" ]; then
        sets+=("$runs/goal-shift-$seed")
        pools+=(--pool "goal-$seed=id-$seed,goal-shift-$seed")
    fi
    "$vigil" monitor eval --calibration "$dir" --rollouts "${sets[@]}" "${pools[@]}" --policy "$policy" \
        --json "$@" > "$json"
}
for rule in constant band; do
    for seed in "${seeds[@]}"; do
        dir="$out/cal/$rule/cal-$seed"
        mkdir -p "$dir"
        "$vigil" monitor calibrate --rollouts "$runs/cal-$seed" --score "$scores" --policy "$policy" \
            --episodes 50 --delta 0.05 --threshold-rule "$rule" --out "$dir"
        evaluate "$dir" "$out/eval/$rule-seed-$seed.json" "$seed"
    done
done
for b in 32 64 128; do
    for seed in "${seeds[@]}"; do
        dir="$out/cal/batch-$b/cal-$seed"
        mkdir -p "$dir"
        "$vigil" monitor calibrate --rollouts "$runs/cal-$seed" --score stac-mmd,stac-fkl,stac-rkl \
            --batch "$b" --episodes 50 --delta 0.05 --out "$dir"
        evaluate "$dir" "$out/eval/batch-$b-seed-$seed.json" "$seed"
    done
done
splits=()
pools=()
for seed in "${seeds[@]}"; do
    splits+=("$runs/id-$seed" "$runs/ood-$seed")
    members="id-$seed,ood-$seed"
    if [ -d "$runs/ood-more-$seed" ]; then
        splits+=("$runs/ood-more-$seed")
        members="$members,ood-more-$seed"
    fi
    pools+=(--pool "seed-$seed=$members")
done
"$vigil" monitor sweep --calibration "$out/cal/constant/cal-100000" --rollouts "${splits[@]}" "${pools[@]}" \
    --policy "$policy" --cutoffs 2:38 --rules constant,band --report "$out/sweep" > /dev/null
if [ "${MODEL_BASED:-0}" = 1 ]; then
    for seed in "${seeds[@]}"; do
        dir="$out/cal/model-based/cal-$seed"
        mkdir -p "$dir"
        "$vigil" monitor calibrate --rollouts "$runs/cal-$seed" --score ddpm-loss,temporal-ddpm-loss \
            --policy "$policy" --episodes 50 --delta 0.05 --out "$dir"
        evaluate "$dir" "$out/eval/model-based-seed-$seed.json" "$seed"
    done
fi
if [ -d "$runs/ddpm-ood-100000" ]; then
    evaluate_sampler
fi
