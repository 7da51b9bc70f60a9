#!/usr/bin/env python3
"""Which training demonstrations each method's filter-k removes (issue 17's diagnostics): per scores file,
the mean length and final coverage of the k lowest-scored training demonstrations (what filter-k removes)
against the kept ones, the kept frames, the Spearman correlation of the score with the demonstration's
length (ties averaged), and the kept demonstrations' recorded quality tiers and strategy labels.
Usage: python3 scripts/curate/removed_demos.py DEMOS_TRAIN_DIR SCORES_DIR K [METHOD ...]
(e.g. target/cupid-mq-large-32/demos-train results/cupid-mq-large-32 43); needs pyarrow.
"""
import collections
import glob
import json
import statistics
import sys
from pathlib import Path

import pyarrow.parquet as pq

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "results"))
from ranks import spearman  # noqa: E402

demos_dir, scores_dir, k = sys.argv[1], sys.argv[2], int(sys.argv[3])
methods = sys.argv[4:] or ["cupid", "cupid-quality", "quality", "random", "oracle", "success-similarity",
                           "demo-score"]
episodes = {}
for f in sorted(glob.glob(f"{demos_dir}/meta/episodes/*/*.parquet")):
    for e in pq.read_table(f).to_pylist():
        episodes[e["episode_index"]] = e


def kept_labels(ds):
    """Counts of the kept demonstrations' recorded labels (quality tier, and strategy when recorded)."""
    out = []
    for key in ("quality", "strategy"):
        counts = collections.Counter(episodes[d["episode_index"]].get(key) for d in ds)
        if any(counts):
            out.append(", ".join(f"{v} {n}" for v, n in sorted(counts.items(), key=str) if v is not None))
    return "; ".join(out)


print("| method | removed: mean length | kept: mean length | kept: frames | removed: final coverage | kept | "
      "Spearman(score, length) | kept: labels |")
print("| --- | --- | --- | --- | --- | --- | --- | --- |")
for m in methods:
    try:
        s = json.load(open(f"{scores_dir}/scores-{m}.json"))
    except FileNotFoundError:
        continue
    demos = sorted((d for d in s["demos"] if d["set"] == "train"), key=lambda d: d["score"])
    removed, kept = demos[:k], demos[k:]
    length = lambda ds: statistics.mean(episodes[d["episode_index"]]["length"] for d in ds)
    cov = lambda ds: statistics.mean(episodes[d["episode_index"]]["final_coverage"] for d in ds)
    frames = sum(episodes[d["episode_index"]]["length"] for d in kept)
    rho = spearman([d["score"] for d in demos], [episodes[d["episode_index"]]["length"] for d in demos])
    print(f"| {m} | {length(removed):.1f} | {length(kept):.1f} | {frames} | {cov(removed):.3f} | {cov(kept):.3f} "
          f"| {rho:+.2f} | {kept_labels(kept)} |")
