#!/usr/bin/env bash
# Records the fixed-length protocol of the Sentinel PushT experiment (issue 18): every episode runs the
# full 300 steps (`vigil rollout pusht --fixed-length`), labelled by "coverage reached 0.90 at some
# step", so successes and failures are scored over the same time and episode length cannot decide.
#
#   - ten disjoint calibration sets `cal-0` .. `cal-9` (100 in-distribution episodes each, reset seeds
#     1000000 + 1000 i ..): the fresh-FPR test calibrates on each one's first 50 successes. (The
#     recording of 2026-12-23 has 80 episodes in the sets whose first 80 held at least 50 successes, 100
#     in cal-4, cal-5 and cal-7; an episode depends only on its seeds, so the first 50 successes, all
#     the evaluation uses, are the same.)
#   - test rollouts per rollout seed: `id-<seed>` (`default`, 50) and `ood-<seed>` (`scale-ood`, 50)
#     for seeds 100000, 200000, 300000, as the variable-length protocol;
#   - `id-fresh`: 330 more in-distribution episodes (reset seeds 500000..), so that with the three `id-*`
#     sets the held-out successes number >= 300 at the policy's ~64 %.
#
# B sampled chunks per inference step (default 64, the issue's budget for the FPR test), the policy's
# DDIM-10. Resumable: a dataset that exists is kept (each is written atomically). About 2.5 s of wall
# time per episode on 2 cores at B = 64 (1,630 episodes: about 70 minutes).
#
#   bash scripts/sentinel/record_fixed.sh [OUT_DIR] [BATCH]    # default runs/sentinel-fixed, 64
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/../.."
out="${1:-runs/sentinel-fixed}"
batch="${2:-64}"
policy="${VIGIL_POLICY:-models/pusht-dp}"
vigil="${VIGIL_BIN:-target/release/vigil}"
[ -x "$vigil" ] || cargo build --release -p vigil
mkdir -p "$out"
record() { # name variation seed episodes
    local name="$1" variation="$2" seed="$3" episodes="$4"
    if [ -d "$out/$name" ]; then
        echo "keeping $out/$name" >&2
        return
    fi
    local start=$SECONDS
    "$vigil" rollout pusht --policy "$policy" --variation "$variation" --seed "$seed" \
        --episodes "$episodes" --batch "$batch" --fixed-length --out "$out/$name" \
        $( [ -d "$out/$name.partial" ] && echo --resume )
    echo "$name: $((SECONDS - start)) s" >> "$out/timings.txt"
}
for seed in 100000 200000 300000; do
    record "id-$seed" default "$seed" 50
    record "ood-$seed" scale-ood "$seed" 50
done
for i in 0 1 2 3 4 5 6 7 8 9; do
    record "cal-$i" default $((1000000 + 1000 * i)) 100
done
record id-fresh default 500000 330
