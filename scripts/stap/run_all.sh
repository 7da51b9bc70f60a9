#!/usr/bin/env bash
# Regenerates results/stap.md, results/stap.json, results/stap-calibration.png and results/stap-bench.json:
# every `vigil plan eval` / `vigil tamp` run of the issue-15 experiments (seed 0), then the bench, then the
# report. About 45 min on 2 quiet cores (the full-size policy CEM and the bench take most of it).
# Usage: bash scripts/stap/run_all.sh [OUT_DIR]   (the episode files, ~13 MB, stay in OUT_DIR)
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/../.."
OUT=${1:-runs/stap}
mkdir -p "$OUT"
cargo build --release -p vigil
V=target/release/vigil
ALL=hook_reach_0,hook_reach_1,hook_reach_2,constrained_packing_0,constrained_packing_1,constrained_packing_2,rearrangement_push_0,rearrangement_push_1,rearrangement_push_2
H1=hook_reach_0,constrained_packing_0
$V plan eval --tasks $H1 --methods random-shooting,policy-shooting,greedy,oracle --samples 1000 --instances 100 --seed 0 --json "$OUT/h1-a.json"
$V plan eval --tasks $H1 --methods random-cem,policy-cem --samples 100 --instances 100 --seed 0 --json "$OUT/h1-b.json"
$V plan eval --tasks $ALL --methods greedy,policy-cem,random-cem --samples 100 --instances 100 --seed 0 --json "$OUT/h2.json"
$V plan eval --tasks $H1 --methods policy-cem,random-cem --samples 100 --uq threshold --instances 100 --seed 0 --json "$OUT/uq-threshold.json"
$V plan eval --tasks $H1 --methods policy-cem,random-cem --samples 100 --uq lcb --instances 100 --seed 0 --json "$OUT/uq-lcb.json"
$V plan eval --tasks $ALL --methods greedy,policy-cem,random-cem --samples 100 --closed-loop --instances 100 --seed 0 --json "$OUT/closed.json"
$V plan eval --tasks $H1 --methods policy-cem --instances 100 --seed 0 --json "$OUT/h1-full.json"
$V tamp --task $H1 --instances 100 --samples 100 --seed 0 --out "$OUT/tamp-none.json"
$V tamp --task $H1 --instances 100 --samples 100 --uq lcb --seed 0 --out "$OUT/tamp-lcb.json"
H3=lh_1,crates/plan/tasks/h3_crowded_rack.toml
$V tamp --task $H3 --instances 100 --samples 100 --seed 0 --out "$OUT/h3-none.json"
$V tamp --task $H3 --instances 100 --samples 100 --uq threshold --seed 0 --out "$OUT/h3-threshold.json"
$V tamp --task $H3 --instances 100 --samples 100 --uq lcb --seed 0 --out "$OUT/h3-lcb.json"
$V bench stap --pairs 5 --repeats 3 --json > results/stap-bench.json
$V plan calibration "$OUT/h1-b.json" "$OUT/h2.json" "$OUT/h1-full.json" --methods greedy,policy-cem,random-cem --png results/stap-calibration.png
python3 scripts/results/stap.py --h1 "$OUT/h1-a.json" "$OUT/h1-b.json" --full "$OUT/h1-full.json" --h2 "$OUT/h2.json" \
    --uq "$OUT/uq-threshold.json" "$OUT/uq-lcb.json" --closed "$OUT/closed.json" \
    --tamp "$OUT/tamp-none.json" "$OUT/tamp-lcb.json" \
    --h3 "$OUT/h3-none.json" "$OUT/h3-threshold.json" "$OUT/h3-lcb.json" --bench results/stap-bench.json \
    --readings results/stap-readings.md --out-json results/stap.json > results/stap.md
