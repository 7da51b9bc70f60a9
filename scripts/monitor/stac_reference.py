#!/usr/bin/env python3
"""Independent NumPy/SciPy implementation of vigil-monitor's STAC statistics.

Definitions (the same as crates/monitor/src/stac.rs, written from them, not from the Rust code):
  overlap:   X = prev[:, k:h][:, :, dims].reshape(B, -1), Y = curr[:, :h-k][:, :, dims].reshape(B', -1)
  MMD:       mean(Kxx) + mean(Kyy) - 2 mean(Kxy), diagonals included, K = exp(-gamma ||x - y||^2)
             median: gamma = 1 / (2 * numpy.median(nonzero pooled pairwise squared distances, i < j))
             max-eig: gamma = 1 / lambda_max(numpy.cov(pooled, rowvar=False))   (ddof = 1)
  KDE-KL:    log p_S(x) = logsumexp_j(-||x - s_j||^2 / (2 s^2)) - ln n_S - d/2 ln(2 pi s^2), in-sample
             fkl = mean_{y in curr} [log p_curr(y) - log p_prev(y)]     (KL(curr || prev))
             rkl = mean_{x in prev} [log p_prev(x) - log p_curr(x)]     (KL(prev || curr))
             max-eig: s = sqrt(lambda_max(cov(pooled)))

Usage (venv from scripts/monitor/setup.sh):
  .venv-monitor/bin/python scripts/monitor/stac_reference.py --make-fixture crates/monitor/tests/fixtures/stac_reference.json
  .venv-monitor/bin/python scripts/monitor/stac_reference.py --bench [--batch 256] [--repeats 30]
"""

import argparse
import json
import sys
import time

import numpy as np
from scipy.special import logsumexp


def overlap(prev, curr, k, dims):
    h = prev.shape[1]
    x = prev[:, k:h][:, :, dims].reshape(prev.shape[0], -1).astype(np.float64)
    y = curr[:, : h - k][:, :, dims].reshape(curr.shape[0], -1).astype(np.float64)
    return x, y


def sq_dists(a, b):
    diff = a[:, None, :] - b[None, :, :]
    return np.einsum("ijk,ijk->ij", diff, diff)


def lambda_max(x, y):
    pooled = np.concatenate([x, y], axis=0)
    cov = np.atleast_2d(np.cov(pooled, rowvar=False))
    return float(np.linalg.eigvalsh(cov).max())


def median_gamma(x, y):
    pooled = np.concatenate([x, y], axis=0)
    d = sq_dists(pooled, pooled)
    iu = np.triu_indices(len(pooled), k=1)
    v = d[iu]
    v = v[v > 0]
    return 1.0 / (2.0 * float(np.median(v)))


def mmd(x, y, gamma):
    kxx = np.exp(-gamma * sq_dists(x, x)).mean()
    kyy = np.exp(-gamma * sq_dists(y, y)).mean()
    kxy = np.exp(-gamma * sq_dists(x, y)).mean()
    return float(kxx + kyy - 2.0 * kxy)


def log_kde(points, batch, sigma):
    d = points.shape[1]
    z = -sq_dists(points, batch) / (2.0 * sigma**2)
    return logsumexp(z, axis=1) - np.log(len(batch)) - 0.5 * d * np.log(2.0 * np.pi * sigma**2)


def fkl(x, y, sigma):
    return float(np.mean(log_kde(y, y, sigma) - log_kde(y, x, sigma)))


def rkl(x, y, sigma):
    return float(np.mean(log_kde(x, x, sigma) - log_kde(x, y, sigma)))


FIXED_GAMMA = 1e-4
FIXED_SIGMA = 25.0


def all_statistics(x, y):
    lam = lambda_max(x, y)
    g_med = median_gamma(x, y)
    return {
        "median_gamma": g_med,
        "lambda_max": lam,
        "values": {
            "stac-mmd/median": mmd(x, y, g_med),
            "stac-mmd/max-eig": mmd(x, y, 1.0 / lam),
            f"stac-mmd/fixed={FIXED_GAMMA}": mmd(x, y, FIXED_GAMMA),
            "stac-fkl/max-eig": fkl(x, y, np.sqrt(lam)),
            "stac-rkl/max-eig": rkl(x, y, np.sqrt(lam)),
            f"stac-fkl/fixed={FIXED_SIGMA}": fkl(x, y, FIXED_SIGMA),
            f"stac-rkl/fixed={FIXED_SIGMA}": rkl(x, y, FIXED_SIGMA),
        },
    }


def pusht_like_batch(rng, b, h, a, start, step, gripper_dim=None):
    """[b, h, a] float32 trajectories around `start` (a few hundred), quantised to 1/64 so that the
    values are exact in f32 and short in JSON."""
    noise = rng.normal(0.0, 6.0, size=(b, 1, a))
    vel = step + rng.normal(0.0, 1.5, size=(b, 1, a))
    t = np.arange(h)[None, :, None]
    x = start[None, None, :] + noise + vel * t + rng.normal(0.0, 0.8, size=(b, h, a))
    if gripper_dim is not None:
        x[:, :, gripper_dim] = (rng.random((b, h)) < 0.5).astype(np.float64)
    return (np.round(x * 64.0) / 64.0).astype(np.float32)


def make_case(rng, name, b_prev, b_curr, h, k, a, dims, shift):
    start = rng.uniform(150.0, 350.0, size=a)
    step = rng.normal(0.0, 3.0, size=a)
    grip = a - 1 if a > 2 else None
    prev = pusht_like_batch(rng, b_prev, h, a, start, step, grip)
    # curr starts where prev is after k steps, plus a mode shift.
    curr = pusht_like_batch(rng, b_curr, h, a, start + step * k + shift, step, grip)
    x, y = overlap(prev, curr, k, dims)
    stats = all_statistics(x, y)
    return {
        "name": name,
        "horizon": h,
        "execution_horizon": k,
        "action_dim": a,
        "dims": None if dims == list(range(a)) else dims,
        "prev_batch": b_prev,
        "curr_batch": b_curr,
        "prev": [float(v) for v in prev.ravel()],
        "curr": [float(v) for v in curr.ravel()],
        **stats,
    }


def make_fixture(path):
    rng = np.random.default_rng(20261215)
    cases = [
        make_case(rng, "pusht_a2", 32, 40, 16, 8, 2, [0, 1], shift=np.array([4.0, -3.0])),
        make_case(rng, "gripper_a3_dims01", 32, 40, 16, 8, 3, [0, 1], shift=np.array([0.0, 2.0, 0.0])),
    ]
    doc = {
        "generator": "scripts/monitor/stac_reference.py --make-fixture",
        "numpy": np.__version__,
        "fixed_gamma": FIXED_GAMMA,
        "fixed_sigma": FIXED_SIGMA,
        "cases": cases,
    }
    with open(path, "w") as f:
        json.dump(doc, f, separators=(",", ":"))
        f.write("\n")
    print(json.dumps({c["name"]: c["values"] for c in cases}, indent=1))


def bench(batch, repeats):
    rng = np.random.default_rng(0)
    h, k, a = 16, 8, 2
    start = np.array([256.0, 256.0])
    step = np.array([3.0, -2.0])
    prev = pusht_like_batch(rng, batch, h, a, start, step)
    curr = pusht_like_batch(rng, batch, h, a, start + step * k, step)
    dims = [0, 1]

    def mmd_median():
        x, y = overlap(prev, curr, k, dims)
        return mmd(x, y, median_gamma(x, y))

    def mmd_maxeig():
        x, y = overlap(prev, curr, k, dims)
        return mmd(x, y, 1.0 / lambda_max(x, y))

    def mmd_fixed():
        x, y = overlap(prev, curr, k, dims)
        return mmd(x, y, FIXED_GAMMA)

    def fkl_maxeig():
        x, y = overlap(prev, curr, k, dims)
        return fkl(x, y, np.sqrt(lambda_max(x, y)))

    def rkl_maxeig():
        x, y = overlap(prev, curr, k, dims)
        return rkl(x, y, np.sqrt(lambda_max(x, y)))

    out = {"batch": batch, "horizon": h, "execution_horizon": k, "action_dim": a,
           "overlap_dim": (h - k) * a, "repeats": repeats, "numpy": np.__version__, "timings": []}
    for label, fn in [("stac-mmd/median", mmd_median), ("stac-mmd/max-eig", mmd_maxeig),
                      (f"stac-mmd/fixed={FIXED_GAMMA}", mmd_fixed), ("stac-fkl/max-eig", fkl_maxeig),
                      ("stac-rkl/max-eig", rkl_maxeig)]:
        for _ in range(3):
            value = fn()
        ns = []
        for _ in range(repeats):
            t0 = time.perf_counter_ns()
            fn()
            ns.append(time.perf_counter_ns() - t0)
        out["timings"].append({"statistic": label, "median_ns": float(np.median(ns)),
                               "min_ns": float(min(ns)), "max_ns": float(max(ns)), "value": value})
    json.dump(out, sys.stdout, indent=1)
    print()


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--make-fixture", metavar="OUT.json")
    p.add_argument("--bench", action="store_true")
    p.add_argument("--batch", type=int, default=256)
    p.add_argument("--repeats", type=int, default=30)
    args = p.parse_args()
    if not args.make_fixture and not args.bench:
        p.error("give --make-fixture OUT.json and/or --bench")
    if args.make_fixture:
        make_fixture(args.make_fixture)
    if args.bench:
        bench(args.batch, max(args.repeats, 20))


if __name__ == "__main__":
    main()
