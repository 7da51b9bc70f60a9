#!/usr/bin/env python3
"""Renders results/cupid-lds.md and copies the LDS reports into results/cupid-lds/ (issue 17).

Run from the repository root after the resumable scripts that compute them:
    bash scripts/curate/lds.sh                    # 50 subsets (SUBSETS=100 adds 50 more), d = 4000: lds.json
    bash scripts/curate/lds_projection.sh         # d = 1000, 2000, 8000 (PROJ_DIMS="250 500" for more)
    bash scripts/curate/lds_lambda.sh             # d = 4000, lambda = 0.01 .. 10
    python3 scripts/results/cupid_lds.py [RUN_DIR]   # default target/cupid-lds
Each report copied gets the command that made it and the date; the per-model `outputs` list is kept.
"""
import datetime
import glob
import json
import os
import re
import sys

OUT = "results/cupid-lds"


def cell(c):
    units = f"{c['units']}" if c["units"] == c["clusters"] else f"{c['units']} in {c['clusters']}"
    return f"{c['mean']:+.3f} ± {c['ci95']:.3f} (n {units})"


def main() -> int:
    run = sys.argv[1] if len(sys.argv) > 1 else "target/cupid-lds"
    date = datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d")
    os.makedirs(OUT, exist_ok=True)
    rows = []
    for path in sorted(glob.glob(os.path.join(run, "lds*.json"))):
        name = os.path.basename(path)
        with open(path) as f:
            report = json.load(f)
        dim = re.search(r"-d(\d+)", name)
        dim = int(dim.group(1)) if dim else 4000
        if name == "lds.json":
            command = f"SUBSETS={report['subsets']} bash scripts/curate/lds.sh"
        elif name.startswith("lds-lambda"):
            command = "bash scripts/curate/lds_lambda.sh"
        elif "-lambda" in name:
            command = (f"vigil curate lds --features features-d{dim} --lambda {report['lambda']} "
                       f"outputs/s*.json (after scripts/curate/lds_projection.sh)")
        else:
            command = f'PROJ_DIMS="{dim}" bash scripts/curate/lds_projection.sh'
        stored = os.path.join(OUT, name if name != "lds.json" else f"lds-d4000-{report['subsets']}.json")
        existing = {}
        if os.path.exists(stored):
            with open(stored) as f:
                existing = json.load(f)
        keep = {k: v for k, v in existing.items() if k not in ("command", "date")}
        if keep != report:  # a new or changed report: stamp it
            with open(stored + ".tmp", "w") as f:
                json.dump({"command": command, "date": date, **report}, f, indent=1)
            os.replace(stored + ".tmp", stored)
        rows.append((dim, report["lambda"], report["subsets"], report))
    for stored in sorted(glob.glob(os.path.join(OUT, "lds-d4000-*.json"))):
        with open(stored) as f:
            report = json.load(f)
        if not any(r[0] == 4000 and r[1] == report["lambda"] and r[2] == report["subsets"] for r in rows):
            rows.append((4000, report["lambda"], report["subsets"], report))
    if not rows:
        print(f"no LDS reports in {run}: run scripts/curate/lds.sh first", file=sys.stderr)
        return 1
    rows.sort(key=lambda r: (r[2], r[0], r[1]))
    lines = [
        "# The linear datamodeling score of vigil's attribution (issue 17)",
        "",
        f"Rendered {date} by `python3 scripts/results/cupid_lds.py` from the reports in `{OUT}/` (each with "
        "its command and date). Setup: the 51 training demonstrations of the mixed-quality pilot "
        "(`OUT=target/cupid-mq-30k DEMOS_ONLY=1 bash scripts/curate/mixed_quality.sh`); a policy trained on "
        "all of them and one retrained on each random half (26 demonstrations, subset s drawn with "
        "`random.Random(s)`) under one recipe (5,000 steps, down dims [16, 32, 64], lr 3e-4, training seed 0); "
        "30 rollouts of the full policy (seeds from 100000) give the 1,115 test samples; features of the full "
        "policy, SRHT seed 0, 64 draws of seed 0. LDS = Spearman over the subsets of the predicted "
        "(sum of the sample's action influences over the subset) against the measured negative training loss; "
        "mean over the units, 95 % interval clustered by rollout. The control permutes each unit's "
        "demonstrations.",
        "",
        "| subsets | d | lambda | LDS per sample | LDS per rollout | vs l_square, per sample | control, per sample |",
        "|---|---|---|---|---|---|---|",
    ]
    for dim, lam, k, r in rows:
        s, ro = r["per_sample"], r["per_rollout"]
        lines.append(f"| {k} | {dim} | {lam:g} | {cell(s['neg_loss'])} | {cell(ro['neg_loss'])} | "
                     f"{cell(s['output'])} | {cell(s['shuffled_neg_loss'])} |")
    with open("results/cupid-lds.md", "w") as f:
        f.write("\n".join(lines) + "\n")
    print("wrote results/cupid-lds.md")
    return 0


if __name__ == "__main__":
    sys.exit(main())
