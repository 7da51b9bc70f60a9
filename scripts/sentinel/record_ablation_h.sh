#!/usr/bin/env bash
# Records the prediction-horizon ablation of the Sentinel PushT experiment: the h = 8 and h = 12 policies
# of scripts/sentinel/train_ablation_h.sh, k = 4 actions executed per inference step, B = 64 sampled
# chunks per step, calibration + one seed of in-distribution and OOD test rollouts (h = 16 at k = 4 is the
# shipped policy's k = 4 recording of scripts/sentinel/record_ablation_k.sh). Resumable: a dataset that
# already exists is kept.
#
#   bash scripts/sentinel/record_ablation_h.sh [OUT_DIR] [H ...]     # default runs/sentinel-pusht, 8 12
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/../.."
out="${1:-runs/sentinel-pusht}"
shift || true
horizons=("$@")
[ "${#horizons[@]}" -gt 0 ] || horizons=(8 12)
vigil="${VIGIL_BIN:-target/release/vigil}"
[ -x "$vigil" ] || cargo build --release -p vigil
for h in "${horizons[@]}"; do
    policy="$out/policies/h$h"
    if [ ! -f "$policy/model.safetensors" ]; then
        echo "no policy in $policy: run scripts/sentinel/train_ablation_h.sh first" >&2
        exit 1
    fi
    for spec in "calibration default 900000 80" "id-100000 default 100000 50" "ood-100000 scale-ood 100000 50"; do
        read -r name variation seed episodes <<< "$spec"
        dir="$out/h$h/$name"
        if [ -d "$dir" ]; then
            echo "keeping $dir" >&2
            continue
        fi
        mkdir -p "$out/h$h"
        "$vigil" rollout pusht --policy "$policy" --variation "$variation" --seed "$seed" \
            --episodes "$episodes" --batch 64 --execution-horizon 4 --out "$dir"
    done
done
