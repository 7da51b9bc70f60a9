#!/usr/bin/env bash
# Trains the two extra policies of the Sentinel PushT prediction-horizon ablation: h = 8 and h = 12, both
# executing k = 4 actions per inference step (with h = k there would be no overlap for STAC), otherwise the
# shipped policy's recipe (models/pusht-dp/train_config.json). h = 16 is the shipped policy itself.
# Resumable: `vigil train` continues from the last checkpoint in the output directory after a kill.
#
#   bash scripts/sentinel/train_ablation_h.sh [OUT_DIR]     # default runs/sentinel-pusht
#   PARALLEL=1 ...   trains both at once, one thread each (2-core machine)
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/../.."
out="${1:-runs/sentinel-pusht}"
demos="${VIGIL_DEMOS:-runs/demos-250}"
vigil="${VIGIL_BIN:-target/release/vigil}"
[ -x "$vigil" ] || cargo build --release -p vigil
[ -d "$demos" ] || "$vigil" collect pusht --episodes 250 --seed 0 --out "$demos"
train() {
    local h="$1"
    RAYON_NUM_THREADS="${THREADS:-1}" "$vigil" train pusht-dp --data "$demos" --out "$out/policies/h$h" \
        --steps 40000 --seed 0 --lr 0.0003 --batch-size 64 --horizon "$h" --n-action-steps 4
}
if [ "${PARALLEL:-0}" = 1 ]; then
    train 8 & train 12 & wait
else
    train 8
    train 12
fi
