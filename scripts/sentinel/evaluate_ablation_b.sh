#!/usr/bin/env bash
# Evaluates the batch-size ablation on the B = 256 recording of scripts/sentinel/record_ablation_b.sh:
# STAC calibrated and tested with the first B = 32, 64, 128 and 256 chunks of each step, one rollout seed
# (in distribution + OOD pooled). Writes results/sentinel-pusht/ablation-b/.
#
#   bash scripts/sentinel/evaluate_ablation_b.sh [RUNS_DIR] [OUT_DIR]
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/../.."
runs="${1:-runs/sentinel-pusht}/b256"
out="${2:-results/sentinel-pusht}/ablation-b"
vigil="${VIGIL_BIN:-target/release/vigil}"
[ -x "$vigil" ] || cargo build --release -p vigil
for b in 32 64 128 256; do
    mkdir -p "$out/b$b"
    "$vigil" monitor calibrate --rollouts "$runs/calibration" --score stac-mmd,stac-fkl,stac-rkl \
        --batch "$b" --episodes 50 --out "$out/b$b"
    "$vigil" monitor eval --calibration "$out/b$b" --rollouts "$runs/id-100000" "$runs/ood-100000" \
        --pool "seed-100000=id-100000,ood-100000" --json > "$out/b$b.json"
done
