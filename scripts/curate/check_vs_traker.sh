#!/usr/bin/env bash
# vigil's TRAK influence scores against MadryLab's traker 0.3.2 on the same small policy, the same
# samples and draws, and the same projection matrix (issue 17's correctness check):
#   1. a small random ConditionalUnet1D saved as a vigil policy (trak_torch.py make-bundle; only its
#      policy/ directory is used),
#   2. two expert demonstrations (vigil collect) and two rollouts of that policy (vigil rollout),
#   3. vigil curate featurize (dense Gaussian projection, d = 256, 4 draws), vigil curate bundle
#      (the network inputs, the projection as a matrix, vigil's [M, N] influences),
#   4. trak_torch.py check: traker, a direct fp64 torch computation and vigil, pairwise.
# Writes results/cupid-traker-check.json (the check's JSON plus the command, seed and date).
#
# Usage: bash scripts/curate/check_vs_traker.sh        (needs target/release/vigil and the venv of
#        scripts/curate/setup_trak.sh; TRAK_VENV overrides its path)
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
py="${TRAK_VENV:-/work/venvs/trak}/bin/python"
vigil="$root/target/release/vigil"
seed=0
work="$(mktemp -d)"
trap 'rm -rf "$work"' EXIT
cd "$work"
"$py" "$root/scripts/curate/trak_torch.py" make-bundle synth --dsed 16 --down-dims 8,16 --n-train 8 \
    --n-test 2 --proj-dim 64 --seed "$seed" >/dev/null
"$vigil" collect pusht --episodes 2 --seed 1 --out demos >/dev/null
"$vigil" rollout pusht --policy synth/policy --episodes 2 --seed 100000 --batch 0 --out rollouts >/dev/null
"$vigil" curate featurize --policy synth/policy --demos demos --rollouts rollouts --out features \
    --projector gaussian --proj-dim 256 --proj-seed "$seed" --draws 4 --seed "$seed"
"$vigil" curate bundle --features features --policy synth/policy --lambda 0.001 --train-rows 362 \
    --test-rows 32 --out bundle
"$py" "$root/scripts/curate/trak_torch.py" check bundle --out check.json >/dev/null
python3 - "$root/results/cupid-traker-check.json" "$seed" <<'PY'
import datetime, json, sys
out, seed = sys.argv[1], int(sys.argv[2])
check = json.load(open("check.json"))
record = {
    "command": "bash scripts/curate/check_vs_traker.sh",
    "seed": seed,
    "date": datetime.date.today().isoformat(),
    "check": check,
}
json.dump(record, open(out, "w"), indent=1)
pairs = check["pairs"]
for k, v in pairs.items():
    print(f"{k:>14}: Spearman {v['spearman_all']:.10f} (per-row min {v['spearman_row_min']:.7f}), max|diff|/max {v['max_abs_diff_over_max_abs']:.2e}")
PY
