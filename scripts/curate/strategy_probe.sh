#!/usr/bin/env bash
# Issue 17, experiment 2 (a brittle strategy, the thesis's TuckBox), step 0: find a strategy pair and a
# deployment shift under which one strategy fails and the other still works, before any attribution.
# Strategy "oblique": the default expert (pushes up to 40 degrees off a face's normal, a quarter of them on
# corners: it relies on the agent sliding along the block). Strategy "normal": the same expert restricted
# to pushes along faces' normals (scripts/curate/expert-normal.toml). The shift: agent-block
# friction (`friction-shift`, U(0.3, 0.8); the demonstrations are frictionless) and the block's centre of mass
# (`cog-shift`, moved 20-45 px along the bar: the TuckBox shift, a changed mass distribution), which the keypoint policy
# cannot observe. Per strategy: N high-tier demonstrations (the same reset seeds), a policy trained on
# them (the curves' recipe), evaluated on 200 episodes of `default` and of each shifted variation.
# Every step is skipped when its output exists (training resumes inside a step).
# Usage: bash scripts/curate/strategy_probe.sh   (env: OUT, N, STEPS, DOWN_DIMS, BATCH, SHIFTS, VIGIL;
#        DEMOS_ONLY=1 only collects the demonstrations, ~2 min: what strategy.sh needs on a fresh machine)
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
vigil="${VIGIL:-$root/target/release/vigil}"
out="${OUT:-$root/target/cupid-strategy}"
n="${N:-150}"
steps="${STEPS:-30000}"
dims="${DOWN_DIMS:-32,64,128}"
batch="${BATCH:-64}"
shifts="${SHIFTS:-friction-shift cog-shift}"
mkdir -p "$out"
out="$(cd "$out" && pwd)"
cd "$out"
mkdir -p policies evals
log() { printf '[%s] %s\n' "$(date +%T)" "$*" >&2; }
for strategy in ${STRATEGIES:-oblique normal}; do
    if [ ! -d "demos-$strategy" ]; then
        log "collecting $n $strategy demonstrations (seeds 0..$n)"
        # (each strategy is an expert settings file, scripts/curate/expert-<strategy>.toml)
        "$vigil" collect pusht --episodes "$n" --seed 0 --expert-config "$root/scripts/curate/expert-$strategy.toml" \
            --out "demos-$strategy" \
            $( [ -d "demos-$strategy.partial" ] && echo --resume ) >/dev/null
    fi
    [ "${DEMOS_ONLY:-0}" = 1 ] && continue
    if [ ! -f "policies/$strategy/.done" ]; then
        log "$strategy: training ($steps steps, $dims, batch $batch)"
        "$vigil" train pusht-dp --data "demos-$strategy" --out "policies/$strategy" --steps "$steps" \
            --down-dims "$dims" --batch-size "$batch" --lr 3e-4 --seed 0 >/dev/null
        touch "policies/$strategy/.done"
    fi
    for variation in default $shifts; do
        f="evals/$strategy-$variation.json"
        [ -f "$f" ] && continue
        log "$strategy: evaluating on $variation"
        "$vigil" eval pusht --policy "policies/$strategy" --variation "$variation" --episodes 200 \
            --seed 300000 --json > "$f.tmp"
        mv "$f.tmp" "$f"
    done
done
[ "${DEMOS_ONLY:-0}" = 1 ] && exit 0
python3 - "$root/scripts/results" evals <<'PY'
import json, pathlib, sys
sys.path.insert(0, sys.argv[1])
from intervals import wilson
for f in sorted(pathlib.Path(sys.argv[2]).glob("*.json")):
    e = json.loads(f.read_text())
    lo, hi = wilson(e["successes"], e["episodes"])
    print(f"{f.stem:32s} {e['successes']:4d} / {e['episodes']}  {100 * e['successes'] / e['episodes']:5.1f} % [{100 * lo:.1f}, {100 * hi:.1f}]")
PY
