#!/usr/bin/env bash
# Evaluates the prediction-horizon ablation recorded by scripts/sentinel/record_ablation_h.sh: STAC (and
# the temporal-min baseline and the elapsed-time control) calibrated and tested with h = 8, 12 and 16
# (16: the shipped policy's k = 4 recording), k = 4, B = 64, one rollout seed (in-distribution + OOD
# pooled). Writes results/sentinel-pusht/ablation-h/.
#
#   bash scripts/sentinel/evaluate_ablation_h.sh [RUNS_DIR] [OUT_DIR]
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/../.."
runs="${1:-runs/sentinel-pusht}"
out="${2:-results/sentinel-pusht}/ablation-h"
vigil="${VIGIL_BIN:-target/release/vigil}"
[ -x "$vigil" ] || cargo build --release -p vigil
scores="stac-mmd,stac-fkl,stac-rkl,temporal-min,elapsed-time"
for h in 8 12 16; do
    if [ "$h" = 16 ]; then base="$runs/k4"; else base="$runs/h$h"; fi
    if [ ! -d "$base/ood-100000" ]; then
        echo "skipping h = $h: $base is not recorded yet" >&2
        continue
    fi
    mkdir -p "$out/h$h"
    "$vigil" monitor calibrate --rollouts "$base/calibration" --score "$scores" --batch 64 \
        --episodes 50 --out "$out/h$h"
    "$vigil" monitor eval --calibration "$out/h$h" --rollouts "$base/id-100000" "$base/ood-100000" \
        --pool "seed-100000=id-100000,ood-100000" --json > "$out/h$h.json"
done
