#!/usr/bin/env bash
# Records Sentinel's PushT experiment on the thesis's setup (issue 18, section 2), under the fixed-length
# protocol (every episode runs the full 300 steps, labelled by "coverage reached 0.90 at some step"):
#
#   - the policy trained on the thesis's in-distribution T scale U(1.0, 1.3) (`models/pusht-dp-scale-id`),
#     so in distribution = `scale-id` and out of distribution = `scale-ood`;
#   - B = 256 sampled chunks per inference step (the thesis's PushT value), the policy's DDIM-10;
#   - per rollout seed (100000, 200000, 300000) its own calibration set `cal-<seed>` (80 `scale-id`
#     episodes from reset seeds 1100000, 1200000, 1300000; the first 50 successes are used), `id-<seed>`
#     (50 `scale-id`) and `ood-<seed>` (60 `scale-ood`).
#
# About 8.7 s of wall time (17 s of CPU) per episode on 2 cores at B = 256 (570 episodes: about 83 minutes;
# seeds 100000 and 200000 took 59 min on 2026-12-24).
#
# With PART=extra it records, at B = 256, `goal-shift-100000` (50 episodes: the task-progression split;
# the goal moves, the keypoint policy cannot see it) and `ood-more-<seed>` (40 more `scale-ood` per seed,
# so that the out-of-distribution successes number enough to report the TNR on them).
# With PART=sampler it records the sampler comparison at B = 64 (the largest B the budget allows for
# DDPM-100: 100 denoising steps against DDIM-10's 10, so roughly 10 times the sampling cost; not yet
# measured): for seed 100000, calibration, in- and out-of-distribution
# sets under DDPM-100 (`ddpm-*`) and the same seeds under DDIM-10 at the same B (`ddim64-*`).
#
# Resumable: a dataset that exists is kept (each is written atomically), and an interrupted one continues
# from its last written episodes (`vigil rollout pusht --resume`). Wall and CPU seconds per
# dataset go to timings.txt.
#
# SEEDS="100000" limits PART=main and PART=extra to those rollout seeds (default all three).
#
#   bash scripts/sentinel/record_thesis.sh [OUT_DIR]      # default runs/sentinel-thesis
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/../.."
out="${1:-runs/sentinel-thesis}"
policy="${VIGIL_POLICY:-models/pusht-dp-scale-id}"
vigil="${VIGIL_BIN:-target/release/vigil}"
part="${PART:-main}"
seeds="${SEEDS:-100000 200000 300000}"
[ -x "$vigil" ] || cargo build --release -p vigil
mkdir -p "$out"
record() { # name variation seed episodes batch [extra args]
    local name="$1" variation="$2" seed="$3" episodes="$4" batch="$5"
    shift 5
    if [ -d "$out/$name" ]; then
        echo "keeping $out/$name" >&2
        return
    fi
    local start=$SECONDS
    # An interrupted dataset (its staging directory) continues where it stopped, byte-identically.
    local resume=()
    [ -d "$out/$name.partial" ] && resume=(--resume)
    /usr/bin/time -o "$out/.cpu" -f "%U %S" "$vigil" rollout pusht --policy "$policy" \
        --variation "$variation" --seed "$seed" --episodes "$episodes" --batch "$batch" --fixed-length \
        --out "$out/$name" "${resume[@]}" "$@"
    echo "$name: $((SECONDS - start)) s wall, $(awk '{printf "%.0f", $1 + $2}' "$out/.cpu") s CPU" \
        >> "$out/timings.txt"
}
case "$part" in
main)
    for seed in $seeds; do
        record "cal-$seed" scale-id $((1000000 + seed)) 80 256
        record "id-$seed" scale-id "$seed" 50 256
        record "ood-$seed" scale-ood "$seed" 60 256
    done
    ;;
extra)
    record goal-shift-100000 goal-shift 100000 50 256
    for seed in $seeds; do
        record "ood-more-$seed" scale-ood $((seed + 60)) 40 256
    done
    ;;
sampler)
    for sampler in ddim-10 ddpm; do
        prefix=$([ "$sampler" = ddpm ] && echo ddpm || echo ddim64)
        record "$prefix-cal-100000" scale-id 1100000 80 64 --sampler "$sampler"
        record "$prefix-id-100000" scale-id 100000 50 64 --sampler "$sampler"
        record "$prefix-ood-100000" scale-ood 100000 50 64 --sampler "$sampler"
    done
    ;;
*)
    echo "PART must be main, extra or sampler, not '$part'" >&2
    exit 2
    ;;
esac
