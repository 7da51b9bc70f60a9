#!/usr/bin/env bash
# Records the rollout datasets of the Sentinel PushT experiment (results/sentinel-pusht.md) with the
# shipped policy: calibration rollouts in distribution, and three rollout seeds of in-distribution
# (`default`) and out-of-distribution (`scale-ood`) test rollouts, B sampled chunks per inference step,
# and the task-progression failure split (`goal-shift`: the goal moves, the keypoint policy cannot see it).
# Resumable: a dataset that already exists is kept (each is written atomically), and one that was
# interrupted is continued (`vigil rollout pusht --resume`: its episodes are written a few at a time).
#
#   bash scripts/sentinel/record_pusht.sh [OUT_DIR] [BATCH]     # default runs/sentinel-pusht, 128
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/../.."
out="${1:-runs/sentinel-pusht}"
batch="${2:-128}"
policy="${VIGIL_POLICY:-models/pusht-dp}"
vigil="${VIGIL_BIN:-target/release/vigil}"
[ -x "$vigil" ] || cargo build --release -p vigil
mkdir -p "$out"
record() { # name variation seed episodes [extra args]
    local name="$1" variation="$2" seed="$3" episodes="$4"
    shift 4
    if [ -d "$out/$name" ]; then
        echo "keeping $out/$name" >&2
        return
    fi
    "$vigil" rollout pusht --policy "$policy" --variation "$variation" --seed "$seed" \
        --episodes "$episodes" --batch "$batch" --frames --out "$out/$name" \
        $( [ -d "$out/$name.partial" ] && echo --resume ) "$@"
}
# Calibration: 80 in-distribution episodes (about 57 succeed at 72 %; the first 50 successes are used).
record calibration default 900000 80
for seed in 100000 200000 300000; do
    record "id-$seed" default "$seed" 50
    record "ood-$seed" scale-ood "$seed" 50
done
# Task-progression failures (issue 5): the policy confidently pushes the block to the usual goal.
for seed in 100000 200000 300000; do
    record "goal-shift-$seed" goal-shift "$seed" 50
done
