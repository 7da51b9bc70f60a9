#!/usr/bin/env bash
# The LDS against the kernel's ridge (issue 17): after scripts/curate/lds.sh, `vigil curate lds` at
# each lambda in LAMBDAS over the same features (d = 4000) and outputs: lds-lambda<l>.json. The mean
# diagonal of X^T X there is 2.51 (results/cupid.md), so the default sweep runs from 0.4 % to 4x of it.
# Usage: bash scripts/curate/lds_lambda.sh   (env: OUT as lds.sh, LAMBDAS)
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
vigil="$root/target/release/vigil"
out="${OUT:-$root/target/cupid-lds}"
lambdas="${LAMBDAS:-0.01 0.1 1 10}"
[ -d "$out/outputs" ] || { echo "no outputs in $out: run scripts/curate/lds.sh first" >&2; exit 2; }
cd "$out"
for l in $lambdas; do
    [ -f "lds-lambda$l.json" ] && continue
    printf '[%s] LDS at lambda = %s\n' "$(date +%T)" "$l" >&2
    "$vigil" curate lds --features features --lambda "$l" --out "lds-lambda$l.json.tmp" outputs/s*.json
    mv "lds-lambda$l.json.tmp" "lds-lambda$l.json"
done
