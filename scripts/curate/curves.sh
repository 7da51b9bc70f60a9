#!/usr/bin/env bash
# Experiment 1's curves (issue 17): policies retrained on curated data vs the number of demonstrations
# kept, per method. Needs a finished `scripts/curate/mixed_quality.sh` directory (its scores-*.json).
# Each point: filter-k (or select-k) -> train (STEPS, DOWN_DIMS, seed s) -> 200 evaluation episodes.
# Every output is skipped when it exists, and training resumes inside a point, so the script can be
# stopped and restarted at any time (or run point by point on several machines with POINTS=i/n).
# Each recipe (STEPS, DOWN_DIMS, BATCH) has its own directory $OUT/curves-<recipe>/ (curated/, policies/,
# evals/, curves.json), so trials of cheaper recipes never mix with the full one. SCORES names the
# directory of the scores-<method>.json files (default $OUT; results/cupid-mq-30k holds the committed
# ones, so that a fresh machine curates exactly the same subsets). FULL=1 also trains and evaluates the
# uncurated policy (all the training demonstrations) under the recipe, as the curves' reference line.
# Finished points accumulate across machines and sessions: each point's evaluation is also copied to
# KEEP/<recipe>/evals/ (default KEEP = $SCORES/curves, so with SCORES=results/... it lands in the repo to be
# committed, with a .host file naming the CPU it was trained on), points found there are not run again,
# and curves.json is copied to KEEP/<recipe>.json. VARIATIONS (default "default") names the PushT variations
# every policy is evaluated on: the first one's evaluations are evals/ (what curves.json summarises and what
# marks a point done), each other one's go to evals-<variation>/ (kept the same way; a finished point whose
# policy is still on this machine gets the missing ones without retraining).
# Usage: OUT=target/cupid-mq-30k bash scripts/curate/curves.sh   (env: METHODS, FILTER_KS, SELECT_KS,
#        SEEDS, STEPS, DOWN_DIMS, BATCH, POINTS, SCORES, FULL, KEEP, MAX_POINTS, VARIATIONS; writes curves.json with
#        every finished point; MAX_POINTS=n stops after training n points, to fit a session)
set -euo pipefail
log() { printf '[%s] %s\n' "$(date +%T)" "$*" >&2; }
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
vigil="${VIGIL:-$root/target/release/vigil}"
out="${OUT:?set OUT to a mixed_quality.sh directory}"
methods="${METHODS:-cupid cupid-quality quality random oracle success-similarity demo-score}"
filter_ks="${FILTER_KS-10 20 30}"
select_ks="${SELECT_KS-5 10 20}"  # (set empty to skip a mode)
seeds="${SEEDS:-0 1 2}"
steps="${STEPS:-30000}"
dims="${DOWN_DIMS:-32,64,128}"
batch="${BATCH:-64}"
points="${POINTS:-0/1}"
full="${FULL:-0}"
shard="${points%/*}"; nshard="${points#*/}"
scores="$(cd "${SCORES:-$out}" && pwd)"
keep="${KEEP:-$scores/curves}"
max_points="${MAX_POINTS:-0}"
variations="${VARIATIONS:-default}"
main_variation="${variations%% *}"
cd "$out"
out="$(pwd)"
recipe="curves-${steps}-${dims//,/-}-b${batch}"
mkdir -p "$recipe"
cd "$recipe"
eval_dir() { if [ "$1" = "$main_variation" ]; then echo evals; else echo "evals-$1"; fi; }
for variation in $variations; do
    mkdir -p curated policies "$(eval_dir "$variation")" "$keep/$recipe/$(eval_dir "$variation")"
done
keep="$(cd "$keep" && pwd)"
for variation in $variations; do
    d="$(eval_dir "$variation")"
    for f in "$keep/$recipe/$d"/*.json; do
        [ -e "$f" ] || continue
        [ -f "$d/$(basename "$f")" ] || cp "$f" "$d/$(basename "$f")"
    done
done
evaluate() { # name variation: evaluate a trained policy, keep the file
    local name="$1" variation="$2" d
    d="$(eval_dir "$2")"
    "$vigil" eval pusht --policy "policies/$name" --variation "$variation" --episodes 200 --seed 300000 \
        --json > "$d/$name.json.tmp"
    mv "$d/$name.json.tmp" "$d/$name.json"
    cp "$d/$name.json" "$keep/$recipe/$d/$name.json.tmp"
    mv "$keep/$recipe/$d/$name.json.tmp" "$keep/$recipe/$d/$name.json"
}
trained=0
train_eval() { # name data seed
    local name="$1" data="$2" s="$3"
    log "$name: training ($steps steps, $dims, batch $batch)"
    "$vigil" train pusht-dp --data "$data" --out "policies/$name" --steps "$steps" \
        --down-dims "$dims" --batch-size "$batch" --lr 3e-4 --seed "$s" >/dev/null
    for variation in $variations; do
        evaluate "$name" "$variation"
    done
    printf '%s; %s cores; avx512f: %s; %s\n' "$(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | xargs)" \
        "$(nproc)" "$(grep -q avx512f /proc/cpuinfo && echo yes || echo no)" "$(date -u +%F)" \
        > "$keep/$recipe/evals/$name.host"
    trained=$((trained + 1))
}
i=0
if [ "$full" = 1 ]; then
    for s in $seeds; do
        [ -f "evals/full-all-k0-s$s.json" ] || train_eval "full-all-k0-s$s" "$out/demos-train" "$s"
    done
fi
for mode in filter select; do
    ks="$filter_ks"; [ "$mode" = select ] && ks="$select_ks"
    # k outside, methods inside: a run cut short (MAX_POINTS) leaves every method at the same ks.
    for k in $ks; do
        for method in $methods; do
            data="curated/$mode-$method-k$k"
            # (the scores name their datasets relative to the directory they were featurised in: $out)
            # (--policy gives the sample layout where the features directory is not on this machine;
            # the demonstrations' sample fingerprints are checked against the scores either way)
            [ -d "$data" ] || (cd "$out" && "$vigil" curate "$mode" --scores "$scores/scores-$method.json" \
                --k "$k" --policy "${LAYOUT_POLICY:-$root/models/pusht-dp}" --out "$out/$recipe/$data" >/dev/null)
            for s in $seeds; do
                name="$mode-$method-k$k-s$s"
                if [ "$max_points" -gt 0 ] && [ "$trained" -ge "$max_points" ]; then
                    :
                elif [ $((i % nshard)) -eq "$shard" ] && [ ! -f "evals/$name.json" ]; then
                    train_eval "$name" "$data" "$s"
                fi
                if [ -f "evals/$name.json" ] && [ -f "policies/$name/model.safetensors" ]; then
                    for variation in $variations; do
                        [ -f "$(eval_dir "$variation")/$name.json" ] || evaluate "$name" "$variation"
                    done
                fi
                i=$((i + 1))
            done
        done
    done
done
python3 - "$root/scripts/results" "$keep/$recipe.json" <<'PY'
import json, pathlib, sys
sys.path.insert(0, sys.argv[1])
from intervals import wilson
rows = []
for f in sorted(pathlib.Path("evals").glob("*.json")):
    e = json.loads(f.read_text())
    mode, rest = f.stem.split("-", 1)
    method, k, seed = rest.rsplit("-", 2)
    n, s = e["episodes"], e["successes"]
    rows.append({"mode": mode, "method": method, "k": int(k[1:]), "seed": int(seed[1:]),
                 "success": s / n, "wilson95": list(wilson(s, n)), "episodes": n})
# Points of the kept curves.json whose evaluation file is not here (measured before evaluations were
# kept in the repo) stay, marked, until they are run again.
key = lambda r: (r["mode"], r["method"], r["k"], r["seed"])
have = {key(r) for r in rows}
kept = pathlib.Path(sys.argv[2])
if kept.exists():
    for r in json.loads(kept.read_text()).get("points", []):
        if key(r) not in have:
            r.setdefault("note", "from an earlier curves.json; its evaluation file was not kept")
            rows.append(r)
rows.sort(key=key)
json.dump({"recipe": pathlib.Path.cwd().name, "points": rows}, open("curves.json", "w"), indent=1)
print(f"{len(rows)} points in curves.json")
PY
cp curves.json "$keep/$recipe.json.tmp"
mv "$keep/$recipe.json.tmp" "$keep/$recipe.json"
