#!/usr/bin/env bash
# Calibrates every score function on the calibration rollouts and evaluates them on the test rollouts
# of scripts/sentinel/record_pusht.sh, one pool per rollout seed (in-distribution + OOD), then the
# batch-size ablation; writes results/sentinel-pusht/ (calibration files, metrics.json, report.md,
# plots). Then `python3 scripts/results/sentinel_pusht.py` renders results/sentinel-pusht.md.
#
#   bash scripts/sentinel/evaluate_pusht.sh [RUNS_DIR] [OUT_DIR]
#   RECON=1 bash scripts/sentinel/evaluate_pusht.sh    # also the reconstruction baselines (slow)
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/../.."
runs="${1:-runs/sentinel-pusht}"
out="${2:-results/sentinel-pusht}"
policy="${VIGIL_POLICY:-models/pusht-dp}"
vigil="${VIGIL_BIN:-target/release/vigil}"
[ -x "$vigil" ] || cargo build --release -p vigil
mkdir -p "$out/calibration"
scores="stac-mmd,stac-fkl,stac-rkl,output-variance,temporal-min,ddpm-loss,temporal-ddpm-loss,embedding-mahalanobis,elapsed-time"
"$vigil" monitor calibrate --rollouts "$runs/calibration" --score "$scores" --policy "$policy" \
    --episodes 50 --delta 0.05 --out "$out/calibration"
splits=()
pools=()
for seed in 100000 200000 300000; do
    splits+=("$runs/id-$seed" "$runs/ood-$seed")
    pools+=(--pool "seed-$seed=id-$seed,ood-$seed")
done
"$vigil" monitor eval --calibration "$out/calibration" --rollouts "${splits[@]}" "${pools[@]}" \
    --policy "$policy" --report "$out" --json > "$out/eval.json"
# Batch-size ablation on the same recordings: the first B of the 128 chunks of each step.
for b in 32 64 128; do
    dir="$out/ablation-batch/b$b"
    mkdir -p "$dir"
    "$vigil" monitor calibrate --rollouts "$runs/calibration" --score stac-mmd,stac-fkl,stac-rkl \
        --batch "$b" --episodes 50 --out "$dir"
    "$vigil" monitor eval --calibration "$dir" --rollouts "${splits[@]}" "${pools[@]}" --json > "$out/ablation-batch/b$b.json"
done
if [ "${RECON:-0}" = 1 ]; then
    # The reconstruction baselines cost 94 denoising passes per chunk (depths 5, 10, 25, 50): 4 chunks per
    # step, and one rollout seed only.
    "$vigil" monitor calibrate --rollouts "$runs/calibration" --score recon,temporal-recon \
        --policy "$policy" --model-samples 4 --episodes 50 --delta 0.05 --out "$out/calibration-recon"
    "$vigil" monitor eval --calibration "$out/calibration-recon" \
        --rollouts "$runs/id-100000" "$runs/ood-100000" --pool "seed-100000=id-100000,ood-100000" \
        --policy "$policy" --report "$out/recon" --json > "$out/recon.json"
fi
# The false-positive guarantee on real rollouts: 1,000 calibration/test splits of every successful
# in-distribution episode (calibration + the three test seeds).
"$vigil" monitor splits --rollouts "$runs/calibration" "$runs/id-100000" "$runs/id-200000" "$runs/id-300000" \
    --score stac-mmd,stac-fkl,stac-rkl,output-variance,temporal-min,elapsed-time --splits 1000 --json > "$out/splits.json"
