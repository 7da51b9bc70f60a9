"""Reading vigil datasets from the result scripts of this folder (standard library, plus pyarrow for v3.0)."""

import glob
import json
import os


def read_episodes(dataset: str) -> list:
    """Episode metadata of a vigil dataset: `meta/episodes.jsonl` (v2.1) or `meta/episodes/*/*.parquet` (v3.0)."""
    jsonl = os.path.join(dataset, "meta", "episodes.jsonl")
    if os.path.exists(jsonl):
        with open(jsonl) as f:
            return [json.loads(line) for line in f if line.strip()]
    import pyarrow.parquet as pq

    rows = []
    for path in sorted(glob.glob(os.path.join(dataset, "meta", "episodes", "*", "*.parquet"))):
        rows.extend(pq.read_table(path).to_pylist())
    return rows
