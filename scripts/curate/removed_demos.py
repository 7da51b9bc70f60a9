#!/usr/bin/env python3
"""Which training demonstrations each method's filter-k removes (issue 17's diagnostics): per scores file,
the mean length and final coverage of the k lowest-scored training demonstrations against the kept ones,
and the Spearman correlation of the score with the demonstration's length.
Usage: python3 scripts/curate/removed_demos.py DEMOS_TRAIN_DIR SCORES_DIR K [METHOD ...]
(e.g. target/cupid-mq-large-32/demos-train results/cupid-mq-large-32 43); needs pyarrow.
"""
import glob
import json
import statistics
import sys

import pyarrow.parquet as pq

demos_dir, scores_dir, k = sys.argv[1], sys.argv[2], int(sys.argv[3])
methods = sys.argv[4:] or ["cupid", "cupid-quality", "quality", "random", "oracle", "success-similarity",
                           "demo-score"]
episodes = {}
for f in sorted(glob.glob(f"{demos_dir}/meta/episodes/*/*.parquet")):
    for e in pq.read_table(f).to_pylist():
        episodes[e["episode_index"]] = e


def ranks(values):
    order = sorted(range(len(values)), key=lambda i: values[i])
    r = [0.0] * len(values)
    for pos, i in enumerate(order):
        r[i] = float(pos)
    return r


def spearman(xs, ys):
    rx, ry = ranks(xs), ranks(ys)
    mx, my = statistics.mean(rx), statistics.mean(ry)
    cov = sum((a - mx) * (b - my) for a, b in zip(rx, ry))
    return cov / (sum((a - mx) ** 2 for a in rx) * sum((b - my) ** 2 for b in ry)) ** 0.5


print(f"| method | removed: mean length | kept: mean length | removed: final coverage | kept | Spearman(score, length) |")
print("| --- | --- | --- | --- | --- | --- |")
for m in methods:
    try:
        s = json.load(open(f"{scores_dir}/scores-{m}.json"))
    except FileNotFoundError:
        continue
    demos = sorted((d for d in s["demos"] if d["set"] == "train"), key=lambda d: d["score"])
    removed, kept = demos[:k], demos[k:]
    length = lambda ds: statistics.mean(episodes[d["episode_index"]]["length"] for d in ds)
    cov = lambda ds: statistics.mean(episodes[d["episode_index"]]["final_coverage"] for d in ds)
    rho = spearman([d["score"] for d in demos], [episodes[d["episode_index"]]["length"] for d in demos])
    print(f"| {m} | {length(removed):.1f} | {length(kept):.1f} | {cov(removed):.3f} | {cov(kept):.3f} | {rho:+.2f} |")
