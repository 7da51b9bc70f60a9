#!/usr/bin/env bash
# Evaluates the execution-horizon ablation recorded by scripts/sentinel/record_ablation_k.sh: STAC (and
# the elapsed-time control) calibrated and tested at k = 8 (the main recording, first 64 chunks per step),
# 4 and 2, B = 64, one rollout seed (in-distribution + OOD pooled). Writes results/sentinel-pusht/ablation-k/.
#
#   bash scripts/sentinel/evaluate_ablation_k.sh [RUNS_DIR] [OUT_DIR]
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/../.."
runs="${1:-runs/sentinel-pusht}"
out="${2:-results/sentinel-pusht}/ablation-k"
vigil="${VIGIL_BIN:-target/release/vigil}"
[ -x "$vigil" ] || cargo build --release -p vigil
scores="stac-mmd,stac-fkl,stac-rkl,temporal-min,elapsed-time"
for k in 8 4 2; do
    if [ "$k" = 8 ]; then base="$runs"; else base="$runs/k$k"; fi
    if [ ! -d "$base/ood-100000" ]; then
        echo "skipping k = $k: $base is not recorded yet (scripts/sentinel/record_ablation_k.sh)" >&2
        continue
    fi
    mkdir -p "$out/k$k"
    "$vigil" monitor calibrate --rollouts "$base/calibration" --score "$scores" --batch 64 \
        --episodes 50 --out "$out/k$k"
    "$vigil" monitor eval --calibration "$out/k$k" --rollouts "$base/id-100000" "$base/ood-100000" \
        --pool "seed-100000=id-100000,ood-100000" --json > "$out/k$k.json"
done
