#!/usr/bin/env python3
"""Benchmark baseline: gym-pusht 0.1.8's env.step throughput, single-threaded.

    bash scripts/fidelity/setup.sh && .venv-fidelity/bin/python scripts/fidelity/bench_gym_pusht.py [--steps N] [--seed S]

Setup, chosen to be the most favourable to gym-pusht:
  * gym.make("gym_pusht/PushT-v0", obs_type="state") (no rendering; the registered wrappers TimeLimit(300),
    OrderEnforcing and PassiveEnvChecker included, as any user of gym.make gets them);
  * the actions are drawn up front (uniform in [0, 512]^2, float32 like the action space), so the
    random number generation is not timed;
  * an untimed warm-up of 300 steps before each repeat.
The loop resets on termination (coverage > 0.95) or truncation (300 steps), like a real rollout loop.

Two timings per repeat:
  * rollout: wall time of the whole loop, resets included (the headline "steps_per_sec");
  * step-only: the sum of the times of the env.step calls alone (resets excluded).
It runs --repeats (default 5) repeats; "seconds"/"steps_per_sec" are those of the median repeat (by rollout
rate), so steps_per_sec == median_of_5_steps_per_sec. Prints one JSON object on stdout.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time
import warnings

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
warnings.filterwarnings("ignore")

import gymnasium as gym  # noqa: E402
import numpy as np  # noqa: E402
import pymunk  # noqa: E402

import gym_pusht  # noqa: E402,F401  (registers gym_pusht/PushT-v0)


def one_repeat(env, actions: np.ndarray, seed: int, episode_seeds: bool = False) -> dict:
    """With episode_seeds, episode k of the timed loop resets with seed + k (the --workload protocol, which
    vigil's bench replays identically); otherwise the first reset is seeded and later ones continue the
    env's stream."""
    perf = time.perf_counter
    env.reset(seed=seed + 1_000_000)
    for a in actions[:300]:  # warm-up, untimed
        _, _, term, trunc, _ = env.step(a)
        if term or trunc:
            env.reset()
    env.reset(seed=seed)
    step_time = 0.0
    resets = 0
    t_start = perf()
    for a in actions:
        t0 = perf()
        _, _, term, trunc, _ = env.step(a)
        step_time += perf() - t0
        if term or trunc:
            resets += 1
            env.reset(seed=seed + resets) if episode_seeds else env.reset()
    total = perf() - t_start
    n = len(actions)
    return {"seconds": total, "steps_per_sec": n / total, "step_only_seconds": step_time,
            "step_only_steps_per_sec": n / step_time, "resets": resets}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--steps", type=int, default=20000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--workload", help="JSON file {\"actions\": [[x, y], ...], \"first_episode_seed\": s}: "
                    "replay exactly these actions, episode k resetting with seed s + k (vigil bench pusht "
                    "writes it and runs the same workload itself)")
    args = ap.parse_args()
    if args.steps < 1 or args.repeats < 1:
        ap.error("--steps and --repeats must be >= 1")

    env = gym.make("gym_pusht/PushT-v0", obs_type="state")
    if args.workload:
        with open(args.workload) as f:
            w = json.load(f)
        actions = np.asarray(w["actions"], dtype=np.float64)
        args.steps = len(actions)
        reps = [one_repeat(env, actions, int(w["first_episode_seed"]), episode_seeds=True)
                for _ in range(args.repeats)]
    else:
        rng = np.random.default_rng(args.seed)
        actions = rng.uniform(0.0, 512.0, size=(args.steps, 2)).astype(np.float32)
        reps = [one_repeat(env, actions, args.seed + 2 * i) for i in range(args.repeats)]
    env.close()

    rates = [r["steps_per_sec"] for r in reps]
    med = sorted(range(len(reps)), key=lambda i: rates[i])[len(reps) // 2]
    out = {
        "env": "gym_pusht/PushT-v0 (gym-pusht 0.1.8, obs_type=state)",
        "workload": args.workload,
        "steps": args.steps,
        "seed": args.seed,
        "repeats": args.repeats,
        "seconds": reps[med]["seconds"],
        "steps_per_sec": reps[med]["steps_per_sec"],
        "median_of_5_steps_per_sec" if args.repeats == 5 else f"median_of_{args.repeats}_steps_per_sec":
            statistics.median(rates),
        "includes_resets": True,
        "resets_per_repeat": reps[med]["resets"],
        "step_only_median_steps_per_sec": statistics.median(r["step_only_steps_per_sec"] for r in reps),
        "repeats_steps_per_sec": rates,
        "repeats_step_only_steps_per_sec": [r["step_only_steps_per_sec"] for r in reps],
        "threads": 1,
        "versions": {"gymnasium": gym.__version__, "pymunk": pymunk.version, "numpy": np.__version__,
                     "python": platform.python_version()},
    }
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
