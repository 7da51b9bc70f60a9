#!/usr/bin/env bash
# Evaluates the fixed-length recordings of scripts/sentinel/record_fixed.sh (issue 18) and writes
# results/sentinel-pusht-fixed/; then `python3 scripts/results/sentinel_fixed.py` renders
# results/sentinel-pusht-fixed.md.
#
#   1. Detection per rollout seed, each seed with its own calibration set (cal-0 for seed 100000, cal-1
#      for 200000, cal-2 for 300000; the first 50 successes of each), under the constant, band and
#      per-step thresholds.
#   2. The cut-off sweep (T = 2..38 inference steps), calibrated on cal-0, over the three seeds' pools.
#   3. The fresh-FPR test: each of cal-0 .. cal-9 on every in-distribution success of id-* and id-fresh;
#      the same with the final-value statistic for the KDE scores; the old re-drawn-splits check on the
#      same successes for comparison.
#   4. The thesis's KDE bandwidth (beta = sqrt(lambda_max)) beside ours, per seed, constant threshold.
#
#   bash scripts/sentinel/evaluate_fixed.sh [RUNS_DIR] [OUT_DIR]
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/../.."
runs="${1:-runs/sentinel-fixed}"
out="${2:-results/sentinel-pusht-fixed}"
policy="${VIGIL_POLICY:-models/pusht-dp}"
vigil="${VIGIL_BIN:-target/release/vigil}"
[ -x "$vigil" ] || cargo build --release -p vigil
scores="stac-mmd,stac-fkl,stac-rkl,output-variance,temporal-min,embedding-mahalanobis,rnd,elapsed-time"
# The scores `splits` can re-draw (not fitted on the calibration set); `fpr` also takes rnd.
fixed_scores="stac-mmd,stac-fkl,stac-rkl,output-variance,temporal-min,elapsed-time"
seeds=(100000 200000 300000)
mkdir -p "$out/cal" "$out/eval"
for rule in constant band per-step; do
    for i in 0 1 2; do
        seed="${seeds[$i]}"
        dir="$out/cal/$rule/cal-$i"
        mkdir -p "$dir"
        "$vigil" monitor calibrate --rollouts "$runs/cal-$i" --score "$scores" --policy "$policy" \
            --episodes 50 --delta 0.05 --threshold-rule "$rule" --out "$dir"
        "$vigil" monitor eval --calibration "$dir" --rollouts "$runs/id-$seed" "$runs/ood-$seed" \
            --pool "seed-$seed=id-$seed,ood-$seed" --policy "$policy" --json > "$out/eval/$rule-seed-$seed.json"
    done
done
pools=()
splits=()
for seed in "${seeds[@]}"; do
    splits+=("$runs/id-$seed" "$runs/ood-$seed")
    pools+=(--pool "seed-$seed=id-$seed,ood-$seed")
done
"$vigil" monitor sweep --calibration "$out/cal/constant/cal-0" --rollouts "${splits[@]}" "${pools[@]}" \
    --policy "$policy" --cutoffs 2:38 --rules constant,band,per-step --report "$out/sweep" > /dev/null
cals=()
for i in 0 1 2 3 4 5 6 7 8 9; do cals+=("$runs/cal-$i"); done
tests=("$runs/id-100000" "$runs/id-200000" "$runs/id-300000" "$runs/id-fresh")
"$vigil" monitor fpr --calibration-rollouts "${cals[@]}" --test-rollouts "${tests[@]}" \
    --score "$fixed_scores,rnd" --episodes 50 --delta 0.05 --rules constant,band,per-step --json > "$out/fpr.json"
"$vigil" monitor fpr --calibration-rollouts "${cals[@]}" --test-rollouts "${tests[@]}" \
    --score stac-fkl,stac-rkl --episodes 50 --delta 0.05 --rules constant --calibrate-on final \
    --json > "$out/fpr-final.json"
"$vigil" monitor splits --rollouts "${cals[@]}" "${tests[@]}" --score "$fixed_scores" --splits 1000 \
    --json > "$out/splits.json"
for i in 0 1 2; do
    seed="${seeds[$i]}"
    dir="$out/cal/thesis-beta/cal-$i"
    mkdir -p "$dir"
    "$vigil" monitor calibrate --rollouts "$runs/cal-$i" --score stac-fkl,stac-rkl --episodes 50 \
        --delta 0.05 --kde-bandwidth thesis-beta --out "$dir"
    "$vigil" monitor eval --calibration "$dir" --rollouts "$runs/id-$seed" "$runs/ood-$seed" \
        --pool "seed-$seed=id-$seed,ood-$seed" --json > "$out/eval/thesis-beta-seed-$seed.json"
done
