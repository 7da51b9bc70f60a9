#!/usr/bin/env bash
# The LDS at other projection dimensions (issue 17): after scripts/curate/lds.sh, the same full-data
# policy, demonstrations, rollouts and draws featurised again at each d in PROJ_DIMS (SRHT, seed 0),
# and `vigil curate lds` over the same retrained models' outputs (they depend on the draws, not on the
# projection): lds-d<d>.json beside lds.json. Resumable (featurisation resumes, a finished d is kept).
# Usage: bash scripts/curate/lds_projection.sh   (env: OUT, DEMOS, DRAWS, PROJ_DIMS, LAMBDA; as lds.sh)
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
vigil="$root/target/release/vigil"
out="${OUT:-$root/target/cupid-lds}"
demos="${DEMOS:-$root/target/cupid-mq-30k/demos-train}"
draws="${DRAWS:-64}"
dims="${PROJ_DIMS:-1000 2000 8000}"
lambda="${LAMBDA:-0}"
[ -d "$out/outputs" ] || { echo "no outputs in $out: run scripts/curate/lds.sh first" >&2; exit 2; }
demos="$(cd "$demos" && pwd)"
cd "$out"
log() { printf '[%s] %s\n' "$(date +%T)" "$*" >&2; }
for dim in $dims; do
    [ -f "lds-d$dim.json" ] && continue
    log "featurising at d = $dim"
    "$vigil" curate featurize --policy full --demos "$demos" --rollouts rollouts --out "features-d$dim" \
        --proj-dim "$dim" --draws "$draws" >/dev/null
    log "LDS at d = $dim"
    "$vigil" curate lds --features "features-d$dim" --lambda "$lambda" --out "lds-d$dim.json.tmp" \
        outputs/s*.json
    mv "lds-d$dim.json.tmp" "lds-d$dim.json"
done
