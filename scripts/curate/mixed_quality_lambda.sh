#!/usr/bin/env bash
# Experiment 1's tier separation against the kernel's ridge (issue 17): after
# scripts/curate/mixed_quality.sh, rescore its features at each lambda in LAMBDAS with every
# influence-based method (cupid, cupid-quality, quality, cupid with the baseline-subtracted return)
# into lambda-<l>/, copy the lambda-free methods' scores beside them, and run tier_separation.py there.
# The LDS check (scripts/curate/lds_lambda.sh, results/cupid-lds.md) chose lambda = 0.1 at a mean
# diagonal of X^T X of 2.51, i.e. ~4 % of it; this prints the mean diagonal of these features first so
# that the sweep can be read on the same scale.
# Usage: bash scripts/curate/mixed_quality_lambda.sh   (env: OUT as mixed_quality.sh, LAMBDAS)
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
vigil="$root/target/release/vigil"
out="${OUT:-$root/target/cupid-mixed-quality}"
lambdas="${LAMBDAS:-0.01 0.043 0.1 1}"
[ -d "$out/features" ] || { echo "no features in $out: run scripts/curate/mixed_quality.sh first" >&2; exit 2; }
cd "$out"
python3 - <<'PY' > diag.json
import glob, json
import numpy as np
files = sorted(glob.glob("features/train/*.npy"))
total, rows, d = 0.0, 0, None
for f in files:
    x = np.load(f).astype(np.float64)
    total += (x ** 2).sum()
    rows += len(x)
    d = x.shape[1]
print(json.dumps({"train_rows": rows, "proj_dim": d, "mean_diag_xtx": total / d}))
PY
cat diag.json >&2
for l in $lambdas; do
    dir="lambda-$l"
    if [ -f "$dir/tier-separation.json" ]; then continue; fi
    mkdir -p "$dir"
    printf '[%s] scores at lambda = %s\n' "$(date +%T)" "$l" >&2
    for method in cupid cupid-quality quality; do
        [ -f "$dir/scores-$method.json" ] && continue
        "$vigil" curate score --features features --method "$method" --lambda "$l" \
            --out "$dir/scores-$method.json" --json > /dev/null
    done
    [ -f "$dir/scores-cupid-baseline.json" ] || "$vigil" curate score --features features --method cupid \
        --baseline --lambda "$l" --out "$dir/scores-cupid-baseline.json" --json > /dev/null
    for method in random oracle success-similarity demo-score; do
        cp "scores-$method.json" "$dir/"
    done
    python3 "$root/scripts/curate/tier_separation.py" "$dir" > "$dir/tier-separation.json.tmp"
    mv "$dir/tier-separation.json.tmp" "$dir/tier-separation.json"
done
