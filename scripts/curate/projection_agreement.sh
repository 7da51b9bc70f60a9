#!/usr/bin/env bash
# How well do projected TRAK scores keep the exact scores' ranking? On a small random U-Net
# (down dims [8], step embedding 8: p = 6,586 parameters) featurised with no projection (exact) and
# with the SRHT and the dense Gaussian at several d, on four expert demonstrations and two rollouts:
# Spearman of every projected [M, N] influence matrix against the exact one (and of the SRHT's
# against the Gaussian's at the same d), for three ridges.
# Writes results/cupid-projection-agreement.json (with the command, seed and date).
#
# Usage: bash scripts/curate/projection_agreement.sh   (target/release/vigil; the traker venv of
#        scripts/curate/setup_trak.sh for numpy and the random network; TRAK_VENV overrides)
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
py="${TRAK_VENV:-/work/venvs/trak}/bin/python"
vigil="$root/target/release/vigil"
seed=0
work="$(mktemp -d)"
trap 'rm -rf "$work"' EXIT
cd "$work"
"$py" "$root/scripts/curate/trak_torch.py" make-bundle small --dsed 8 --down-dims 8 --n-train 8 \
    --n-test 2 --proj-dim 64 --seed "$seed" >/dev/null
"$vigil" collect pusht --episodes 4 --seed 1 --out demos >/dev/null
"$vigil" rollout pusht --policy small/policy --episodes 2 --seed 100000 --batch 0 --out rollouts >/dev/null
specs="identity:0 srht:512 gaussian:512 srht:2048 gaussian:2048"
for spec in $specs; do
    kind="${spec%%:*}"; dim="${spec##*:}"
    "$vigil" curate featurize --policy small/policy --demos demos --rollouts rollouts --out "f-$kind-$dim" \
        --projector "$kind" --proj-dim "$dim" --proj-seed 7 --draws 4 --seed "$seed" >/dev/null
done
"$py" - "$root/results/cupid-projection-agreement.json" "$seed" $specs <<'PY'
import datetime, glob, json, sys
import numpy as np
out, seed, specs = sys.argv[1], int(sys.argv[2]), sys.argv[3:]
def load(d, s):
    return np.concatenate([np.load(f) for f in sorted(glob.glob(f"{d}/{s}/chunk-*.npy"))]).astype(np.float64)
def rank(a):
    r = np.empty(a.size); r[np.argsort(a.ravel(), kind="stable")] = np.arange(a.size); return r
def spearman(a, b):
    return float(np.corrcoef(rank(a), rank(b))[0, 1])
def scores(d, lam):
    x, t = load(d, "train"), load(d, "rollouts")
    return t @ np.linalg.solve(x.T @ x + lam * np.eye(x.shape[1]), x.T)
dirs = [f"f-{s.replace(':', '-')}" for s in specs]
x = load(dirs[0], "train")
top = float(np.linalg.eigvalsh(x @ x.T)[-1])
rows = []
for rel in [1e-4, 1e-2, 1.0]:
    exact = scores(dirs[0], rel * top)
    row = {"lambda_over_top_eigenvalue": rel}
    projected = {s: scores(d, rel * top) for s, d in zip(specs[1:], dirs[1:])}
    for s, m in projected.items():
        row[s] = spearman(exact, m)
    # The structured and the dense projection against each other at the same d.
    for s in specs[1:]:
        kind, dim = s.split(":")
        if kind == "srht" and f"gaussian:{dim}" in projected:
            row[f"srht~gaussian:{dim}"] = spearman(projected[s], projected[f"gaussian:{dim}"])
    rows.append(row)
    print(" | ".join(f"{k} {v:.3g}" for k, v in row.items()))
json.dump({"command": "bash scripts/curate/projection_agreement.sh", "seed": seed,
           "date": datetime.date.today().isoformat(), "p": int(x.shape[1]), "train_rows": int(x.shape[0]),
           "spearman_vs_exact": rows}, open(out, "w"), indent=1)
PY
