#!/usr/bin/env bash
# Records the B = 256 data of the Sentinel PushT batch-size ablation: the shipped policy with 256 sampled
# chunks per inference step, calibration + one seed of in-distribution and OOD test rollouts (the same
# seeds as the main experiment). scripts/sentinel/evaluate_ablation_b.sh subsamples B = 32, 64, 128 and
# 256 from it. Resumable: a dataset that already exists is kept.
#
#   bash scripts/sentinel/record_ablation_b.sh [OUT_DIR]     # default runs/sentinel-pusht
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/../.."
out="${1:-runs/sentinel-pusht}"
policy="${VIGIL_POLICY:-models/pusht-dp}"
vigil="${VIGIL_BIN:-target/release/vigil}"
[ -x "$vigil" ] || cargo build --release -p vigil
for spec in "id-100000 default 100000 50" "ood-100000 scale-ood 100000 50" "calibration default 900000 80"; do
    read -r name variation seed episodes <<< "$spec"
    dir="$out/b256/$name"
    if [ -d "$dir" ]; then
        echo "keeping $dir" >&2
        continue
    fi
    mkdir -p "$out/b256"
    "$vigil" rollout pusht --policy "$policy" --variation "$variation" --seed "$seed" \
        --episodes "$episodes" --batch 256 --out "$dir"
done
