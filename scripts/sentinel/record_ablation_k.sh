#!/usr/bin/env bash
# Records the execution-horizon ablation of the Sentinel PushT experiment: the shipped policy with
# k = 4 and k = 2 actions executed per inference step (k = 8 is the main recording, subsampled to the same
# B), B = 64 sampled chunks per step, calibration + one seed of in-distribution and OOD test rollouts.
# Resumable: a dataset that already exists is kept.
#
#   bash scripts/sentinel/record_ablation_k.sh [OUT_DIR]     # default runs/sentinel-pusht
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/../.."
out="${1:-runs/sentinel-pusht}"
policy="${VIGIL_POLICY:-models/pusht-dp}"
vigil="${VIGIL_BIN:-target/release/vigil}"
[ -x "$vigil" ] || cargo build --release -p vigil
for k in 4 2; do
    for spec in "calibration default 900000 80" "id-100000 default 100000 50" "ood-100000 scale-ood 100000 50"; do
        read -r name variation seed episodes <<< "$spec"
        dir="$out/k$k/$name"
        if [ -d "$dir" ]; then
            echo "keeping $dir" >&2
            continue
        fi
        mkdir -p "$out/k$k"
        "$vigil" rollout pusht --policy "$policy" --variation "$variation" --seed "$seed" \
            --episodes "$episodes" --batch 64 --execution-horizon "$k" --out "$dir"
    done
done
