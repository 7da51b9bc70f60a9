#!/usr/bin/env bash
# The band threshold's scale floor (issue 18): calibrates every policy-free score with the band rule
# at several floors (`--band-floor`, a fraction of the band's mean scale) and with the constant rule,
# on the recordings this machine holds, and evaluates each on the same test episodes:
#   - thesis: the fixed-length scale-id sets of record_thesis.sh PART=sampler (DDIM-10 and DDPM-100 at
#     B = 64, seed 100000; policy models/pusht-dp-scale-id);
#   - variable: the variable-length sets of record_pusht.sh (three pools; policy models/pusht-dp).
# Writes $OUT/<setting>/<rule>.json (calibrations under $CAL_DIR, default runs/band-floor-cal); `python3 scripts/results/sentinel_band_floor.py` renders
# results/sentinel-band-floor.md. A few minutes on 2 cores; sets that are not recorded are skipped
# (and named).
#
#   bash scripts/sentinel/band_floor.sh            (env FLOORS="0.1 0.5 1 4", OUT=...)
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/../.."
thesis_runs="${THESIS_RUNS:-runs/sentinel-thesis}"
variable_runs="${VARIABLE_RUNS:-runs/sentinel-pusht}"
out="${OUT:-results/sentinel-band-floor}"
# The calibration files hold every calibration episode's series (~15 MB in all): kept outside results/.
cal_root="${CAL_DIR:-runs/band-floor-cal}"
floors="${FLOORS:-0.1 0.25 0.5 1 2 1000}"
vigil="${VIGIL_BIN:-target/release/vigil}"
[ -x "$vigil" ] || cargo build --release -p vigil
scores="stac-mmd,stac-fkl,stac-rkl,output-variance,temporal-min,embedding-mahalanobis,rnd"

# run SETTING POLICY CALIBRATION-SET TEST-SETS... -- POOL-ARGS...
run() {
    local setting="$1" policy="$2" cal="$3"
    shift 3
    local tests=() pools=()
    while [ "$1" != -- ]; do tests+=("$1"); shift; done
    shift
    pools=("$@")
    mkdir -p "$out/$setting"
    local rules=(constant)
    for f in $floors; do rules+=("band-$f"); done
    for r in "${rules[@]}"; do
        local dir="$cal_root/$setting/$r"
        local args=(--threshold-rule constant)
        case "$r" in band-*) args=(--threshold-rule band --band-floor "${r#band-}") ;; esac
        mkdir -p "$dir"
        "$vigil" monitor calibrate --rollouts "$cal" --score "$scores" --policy "$policy" \
            --episodes 50 --delta 0.05 "${args[@]}" --out "$dir" > /dev/null
        "$vigil" monitor eval --calibration "$dir" --rollouts "${tests[@]}" "${pools[@]}" \
            --policy "$policy" --json > "$out/$setting/$r.json"
        echo "$setting $r done"
    done
}

for prefix in ddim64 ddpm; do
    if [ -d "$thesis_runs/$prefix-ood-100000" ]; then
        run "thesis-$prefix" models/pusht-dp-scale-id "$thesis_runs/$prefix-cal-100000" \
            "$thesis_runs/$prefix-id-100000" "$thesis_runs/$prefix-ood-100000" -- \
            --pool "seed-100000=$prefix-id-100000,$prefix-ood-100000"
    else
        echo "skipped thesis-$prefix: $thesis_runs/$prefix-ood-100000 is not recorded" >&2
    fi
done
if [ -d "$variable_runs/ood-300000" ]; then
    splits=() pools=()
    for seed in 100000 200000 300000; do
        splits+=("$variable_runs/id-$seed" "$variable_runs/ood-$seed")
        pools+=(--pool "seed-$seed=id-$seed,ood-$seed")
    done
    run variable models/pusht-dp "$variable_runs/calibration" "${splits[@]}" -- "${pools[@]}"
else
    echo "skipped variable: $variable_runs/ood-300000 is not recorded" >&2
fi
{
    echo "command: bash scripts/sentinel/band_floor.sh (FLOORS=\"$floors\")"
    echo "date: $(date -u +%F)"
    echo "host: $(lscpu | sed -n 's/^Model name: *//p'), $(nproc) cores"
    echo "binary: $(git rev-parse --short HEAD)$(git diff --quiet HEAD -- crates || echo '+dirty')"
} > "$out/run.txt"
