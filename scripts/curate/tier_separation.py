#!/usr/bin/env python3
"""How each CUPID method's scores order the expert's quality tiers (scripts/curate/mixed_quality.sh):
per method and set, the mean score rank of each tier (0 = lowest, 1 = highest) and the AUROC of the
score for telling high-tier from low-tier demonstrations (1 = every high above every low, 0.5 =
chance). Prints one JSON object. Optional arguments FIELD GOOD BAD compare another label instead
(e.g. `strategy normal-pushes oblique` for scripts/curate/strategy.sh): the key `auroc_high_vs_low` then
means GOOD vs BAD. `auroc_se` is its Hanley-McNeil standard error.
"""
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "results"))
from ranks import auroc  # noqa: E402

out = Path(sys.argv[1])
field, good, bad = sys.argv[2:5] if len(sys.argv) >= 5 else ("quality", "high", "low")
result = {"dir": str(out), "label": field, "good": good, "bad": bad, "methods": {}}
for f in sorted(out.glob("scores-*.json")):
    s = json.loads(f.read_text())
    name = f.stem[len("scores-"):]
    per_set = {}
    for set_name in ("train", "holdout"):
        demos = [d for d in s["demos"] if d["set"] == set_name]
        if not demos:
            continue
        order = sorted(demos, key=lambda d: d["score"])
        rank = {id(d): i / max(1, len(order) - 1) for i, d in enumerate(order)}
        tiers = {}
        for d in demos:
            tiers.setdefault(d.get(field) or "unknown", []).append(rank[id(d)])
        hi = [d["score"] for d in demos if d.get(field) == good]
        lo = [d["score"] for d in demos if d.get(field) == bad]
        a, se = auroc(hi, lo)
        per_set[set_name] = {
            "demos": len(demos),
            "mean_rank_by_tier": {k: sum(v) / len(v) for k, v in sorted(tiers.items())},
            "count_by_tier": {k: len(v) for k, v in sorted(tiers.items())},
            "auroc_high_vs_low": a,
            "auroc_se": se,
        }
    result["methods"][name] = {"rollouts": s["rollouts"], "successes": s["successes"], **per_set}
print(json.dumps(result, indent=1))
