#!/usr/bin/env python3
"""Speed of vigil from Python, as ratios measured in the same run (a benchmark, not a timed test).

1. `StacDetector.observe` called from Python at B = 256 (h = 16, A = 2) against the same Rust call timed
   inside Rust (`vigil._vigil._time_rust_observe`: the same detector config and batches, no Python in
   the loop). The issue's target: overhead <= 10 %.
2. Stepping PushT: `vigil.envs.PushTVectorEnv` (one call into Rust for all N envs) against gymnasium's
   `SyncVectorEnv` of N `vigil/PushT-v0` envs, and of N gym-pusht envs when gym_pusht is importable
   (the fidelity venv: `bash scripts/fidelity/setup.sh`, then pip install ./crates/py into it).

    python examples/python/bench.py [--batch 256] [--steps 30] [--repeats 20] [--envs 16]
"""

from __future__ import annotations

import argparse
import os
import time
import warnings

import numpy as np

import vigil
from vigil import _vigil


def bench_observe(batch: int, steps: int, repeats: int) -> None:
    rng = np.random.default_rng(0)
    # A drifting random walk, so the statistic does real work (no zero distances).
    chunks = [rng.normal(size=(batch, 16, 2)).astype(np.float32) * (1 + 0.01 * t) for t in range(steps)]
    det = vigil.StacDetector.from_config(horizon=16, execution_horizon=8, action_dim=2)
    rounds = []
    for _ in range(5):
        start = time.perf_counter()
        for _ in range(repeats):
            det.reset()
            for c in chunks:
                det.observe(c)
        py = (time.perf_counter() - start) / (repeats * steps)
        rust = _vigil._time_rust_observe(det, chunks, repeats)
        rounds.append((py, rust))
    py = min(r[0] for r in rounds)
    rust = min(r[1] for r in rounds)
    print(f"StacDetector.observe, B = {batch}, h = 16, A = 2 (best of 5 rounds of {repeats * steps} calls)")
    print(f"  from Python: {py * 1e6:9.1f} us per call")
    print(f"  Rust alone:  {rust * 1e6:9.1f} us per call")
    print(f"  overhead:    {100 * (py / rust - 1):9.2f} %  (Python / Rust = {py / rust:.4f})")


def steps_per_second(envs, n: int, steps: int) -> float:
    rng = np.random.default_rng(1)
    actions = rng.uniform(100, 400, size=(steps, n, 2)).astype(np.float32)
    envs.reset(seed=0)
    start = time.perf_counter()
    for t in range(steps):
        envs.step(actions[t])
    return n * steps / (time.perf_counter() - start)


def bench_vector(n: int, steps: int) -> None:
    import gymnasium as gym

    rows = []
    ours = vigil.envs.PushTVectorEnv(num_envs=n)
    rows.append(("vigil PushTVectorEnv", steps_per_second(ours, n, steps)))
    sync = gym.vector.SyncVectorEnv([lambda: gym.make("vigil/PushT-v0") for _ in range(n)])
    rows.append(("SyncVectorEnv of vigil/PushT-v0", steps_per_second(sync, n, steps)))
    try:
        os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
        warnings.filterwarnings("ignore")
        import gym_pusht  # noqa: F401

        theirs = gym.vector.SyncVectorEnv(
            [lambda: gym.make("gym_pusht/PushT-v0", obs_type="state") for _ in range(n)]
        )
        rows.append(("SyncVectorEnv of gym_pusht/PushT-v0", steps_per_second(theirs, n, steps)))
    except ImportError:
        rows.append(("SyncVectorEnv of gym_pusht/PushT-v0", float("nan")))
    base = rows[-1][1] if rows[-1][1] == rows[-1][1] else rows[1][1]
    print(f"PushT, {n} envs x {steps} steps (env steps per second; ratio to the last measured row)")
    for name, sps in rows:
        note = "(gym_pusht not installed)" if sps != sps else f"{sps / base:6.2f}x"
        print(f"  {name:38s} {sps:10.0f}  {note}")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--batch", type=int, default=256)
    p.add_argument("--steps", type=int, default=30)
    p.add_argument("--repeats", type=int, default=20)
    p.add_argument("--envs", type=int, default=16)
    p.add_argument("--env-steps", type=int, default=200)
    args = p.parse_args()
    bench_observe(args.batch, args.steps, args.repeats)
    bench_vector(args.envs, args.env_steps)


if __name__ == "__main__":
    main()
