#!/usr/bin/env python3
"""Learning curves of the skill Q-ensembles: held-out precision / recall / accuracy against steps, for
runs on different numbers of training tuples (`vigil skills train --max-train-tuples N`).

Usage: python3 scripts/results/skills_curves.py --steps 5000,10000,20000,30000 LABEL=Q_LOG.csv ...
(Q_LOG.csv: a run's `OUT/SKILL/train/q-log.csv`, or the committed `results/skills/SKILL-q-curve.csv`.)
Prints a Markdown table: one row per run, one column per step.
"""
import argparse
import csv


def evals(path):
    out = {}
    with open(path) as f:
        for row in csv.DictReader(f):
            if row["eval"]:
                out[int(row["step"])] = dict(kv.split("=") for kv in row["eval"].split())
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", default="5000,10000,20000,30000")
    ap.add_argument("runs", nargs="+", help="LABEL=q-log.csv")
    a = ap.parse_args()
    steps = [int(s) for s in a.steps.split(",")]
    print("| train tuples | " + " | ".join(f"step {s:,}: precision / recall / accuracy" for s in steps) + " |")
    print("|---|" + "---|" * len(steps))
    for run in a.runs:
        label, path = run.split("=", 1)
        e = evals(path)
        cells = []
        for s in steps:
            v = e.get(s)
            cells.append("-" if v is None else " / ".join(f"{100 * float(v[k]):.1f}" for k in ("precision", "recall", "accuracy")))
        print(f"| {label} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
