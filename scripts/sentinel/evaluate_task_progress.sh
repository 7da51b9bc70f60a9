#!/usr/bin/env bash
# Evaluates the detectors calibrated by scripts/sentinel/evaluate_pusht.sh on the task-progression
# failure split `goal-shift` (recorded by scripts/sentinel/record_pusht.sh): one pool per rollout seed.
# Writes results/sentinel-pusht/task-progress.json. With a reachable VLM, append e.g.
#   --vlm openai --vlm-model gpt-4o --vlm-record results/sentinel-pusht/vlm-records
# to add the VLM and Sentinel rows (and --joint-calibration FILE from
# `vigil monitor calibrate --score stac-mmd --vlm .. --joint-out FILE`).
#
#   bash scripts/sentinel/evaluate_task_progress.sh [RUNS_DIR] [OUT_DIR] [extra eval args]
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/../.."
runs="${1:-runs/sentinel-pusht}"
out="${2:-results/sentinel-pusht}"
shift 2 || shift $#
vigil="${VIGIL_BIN:-target/release/vigil}"
[ -x "$vigil" ] || cargo build --release -p vigil
splits=()
pools=()
for seed in 100000 200000 300000; do
    splits+=("$runs/goal-shift-$seed")
    pools+=(--pool "seed-$seed=goal-shift-$seed")
done
cal=()
for score in stac-mmd stac-fkl stac-rkl output-variance temporal-min ddpm-loss temporal-ddpm-loss embedding-mahalanobis elapsed-time; do
    cal+=("$out/calibration/$score.json")
done
"$vigil" monitor eval --calibration "${cal[@]}" --rollouts "${splits[@]}" "${pools[@]}" \
    --policy "${VIGIL_POLICY:-models/pusht-dp}" "$@" --json > "$out/task-progress.json"
