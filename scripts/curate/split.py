#!/usr/bin/env python3
"""A seeded random split of N episodes into 2/3 and 1/3 (the curation experiments' training and holdout
sets): prints the two sorted, comma-separated index lists on one line.
Usage: python3 scripts/curate/split.py N SEED
"""
import random
import sys

n, seed = int(sys.argv[1]), int(sys.argv[2])
idx = list(range(n))
random.Random(seed).shuffle(idx)
cut = round(n * 2 / 3)
print(",".join(map(str, sorted(idx[:cut]))), ",".join(map(str, sorted(idx[cut:]))))
