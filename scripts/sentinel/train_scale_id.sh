#!/usr/bin/env bash
# Trains the policy of Sentinel's thesis setup (issue 18): the diffusion policy on the thesis's
# in-distribution T scale U(1.0, 1.3) (`scale-id`), shipped as models/pusht-dp-scale-id.
#
# 500 high-tier expert demonstrations on `scale-id` (reset seeds 0..499; the expert solves every one),
# then 120,000 steps of the shipped policy's recipe otherwise (U-Net [32, 64, 128], batch 64, lr 3e-4,
# DDIM-10): three times the steps and twice the demonstrations of models/pusht-dp, which reaches 64 %
# on `default`. About 4 min of collection and 60 min of training on 2 quiet cores.
# Resumable: the collection is atomic, `vigil train` continues from its last checkpoint after a kill.
#
#   bash scripts/sentinel/train_scale_id.sh [OUT_DIR]     # default runs/scale-id (demos/, policy/)
#   then: cp runs/scale-id/policy/{model.safetensors,policy.json,train_config.json,loss.csv,loss.png} \
#         models/pusht-dp-scale-id/
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/../.."
out="${1:-runs/scale-id}"
vigil="${VIGIL_BIN:-target/release/vigil}"
[ -x "$vigil" ] || cargo build --release -p vigil
[ -d "$out/demos" ] || "$vigil" collect pusht --episodes 500 --seed 0 --variation scale-id --out "$out/demos"
"$vigil" train pusht-dp --data "$out/demos" --out "$out/policy" --steps 120000 --seed 0 --lr 0.0003 \
    --batch-size 64
