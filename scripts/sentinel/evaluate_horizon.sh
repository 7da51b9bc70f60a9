#!/usr/bin/env bash
# The horizon-limited evaluation (beyond the thesis): every episode, calibration included, is cut after
# T inference steps, so that episode length (failures run to the step limit, successes stop early) cannot
# separate them; the elapsed-time control then has no power and what remains is each score's rate.
# Writes results/sentinel-pusht/horizon-T.json.
#
#   bash scripts/sentinel/evaluate_horizon.sh [T] [RUNS_DIR] [OUT_DIR]     # default T = 20
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/../.."
horizon="${1:-20}"
runs="${2:-runs/sentinel-pusht}"
out="${3:-results/sentinel-pusht}"
policy="${VIGIL_POLICY:-models/pusht-dp}"
vigil="${VIGIL_BIN:-target/release/vigil}"
[ -x "$vigil" ] || cargo build --release -p vigil
dir="$out/horizon-$horizon"
mkdir -p "$dir"
"$vigil" monitor calibrate --rollouts "$runs/calibration" \
    --score stac-mmd,stac-fkl,stac-rkl,output-variance,temporal-min,embedding-mahalanobis,elapsed-time \
    --policy "$policy" --horizon "$horizon" --episodes 50 --out "$dir"
splits=()
pools=()
for seed in 100000 200000 300000; do
    splits+=("$runs/id-$seed" "$runs/ood-$seed")
    pools+=(--pool "seed-$seed=id-$seed,ood-$seed")
done
"$vigil" monitor eval --calibration "$dir" --rollouts "${splits[@]}" "${pools[@]}" --policy "$policy" \
    --json > "$out/horizon-$horizon.json"
