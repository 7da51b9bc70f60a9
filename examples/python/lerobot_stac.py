#!/usr/bin/env python3
"""STAC watching a LeRobot diffusion policy on vigil/PushT-v0, from Python (issue 19's proof).

The policy is LeRobot 0.4.4's own `DiffusionPolicy` class, loaded with LeRobot's own
`from_pretrained` and processors from `models/pusht-dp` exported by `vigil export lerobot` (vigil's
shipped policy: 72 % in-distribution success, trained on vigil-collected PushT demos; not randomly
initialised). At every inference step the script samples B chunks [B, h = 16, A = 2] from one
observation window with LeRobot's `conditional_sample`, hands them to `vigil.StacDetector` (the
shipped calibration `models/pusht-dp/monitor/stac-mmd.json`, B = 128), and executes chunk 0's
actions 1..9 (LeRobot's and vigil's `n_obs_steps - 1` offset) in `vigil/PushT-v0` (obs_type
"keypoints": what the policy observes). Episodes run in distribution and on `scale-ood`, where the
policy fails and STAC should alarm.

Not run by CI (LeRobot pulls PyTorch, ~5 GB). By hand:

    bash scripts/interop/lerobot.sh   # or: python3.11 -m venv .venv-lerobot && \\
                                      #   .venv-lerobot/bin/pip install -r scripts/interop/requirements-lerobot.txt
    .venv-lerobot/bin/pip install ./crates/py
    cargo build --release -p vigil && target/release/vigil export lerobot --policy models/pusht-dp \\
        --out target/lerobot-pusht-dp --overwrite
    .venv-lerobot/bin/python examples/python/lerobot_stac.py --policy target/lerobot-pusht-dp \\
        --episodes 5 --out results/python-lerobot.json

With `--steps N` it stops every episode after N inference steps (the quick check of
`test_lerobot_example.py`).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch
from lerobot.policies.diffusion.modeling_diffusion import DiffusionPolicy
from lerobot.policies.factory import make_pre_post_processors

import vigil

STATE, ENV = "observation.state", "observation.environment_state"
REPO = Path(__file__).resolve().parents[2]


def load(folder: Path):
    """LeRobot's own loading path, strict."""
    policy = DiffusionPolicy.from_pretrained(str(folder), strict=True)
    policy.eval()
    pre, post = make_pre_post_processors(policy.config, pretrained_path=str(folder))
    return policy, pre, post


class ChunkSampler:
    """B chunks [B, h, A] from one observation window with LeRobot's diffusion model."""

    def __init__(self, policy, pre, post, batch: int) -> None:
        self.policy, self.pre, self.post, self.batch = policy, pre, post, batch

    @torch.no_grad()
    def __call__(self, window: np.ndarray) -> np.ndarray:
        # vigil's keypoints [n_obs, 20] -> LeRobot's features: agent xy as the state, the block keypoints
        # as the environment state (docs/lerobot-policy.md).
        w = torch.from_numpy(window.astype(np.float32))[None]
        batch = self.pre({STATE: w[..., 18:20].clone(), ENV: w[..., 0:18].clone()})
        batch = {k: v.expand(self.batch, *v.shape[1:]) for k, v in batch.items() if k in (STATE, ENV)}
        cond = self.policy.diffusion._prepare_global_conditioning(batch)
        normalized = self.policy.diffusion.conditional_sample(self.batch, global_cond=cond)
        chunks = self.post(normalized)  # un-normalised actions, [B, h, A]
        return np.ascontiguousarray(chunks.cpu().numpy(), dtype=np.float32)


def episode(env, sampler: ChunkSampler, detector: vigil.StacDetector, seed: int, max_steps: int | None):
    n_obs = sampler.policy.config.n_obs_steps
    start = n_obs - 1
    stop = start + sampler.policy.config.n_action_steps
    obs, _ = env.reset(seed=seed)
    window = [obs] * n_obs
    detector.reset()
    verdict = None
    max_coverage, steps, inference = 0.0, 0, 0
    done = False
    while not done and (max_steps is None or inference < max_steps):
        chunks = sampler(np.stack(window[-n_obs:]))
        verdict = detector.observe(chunks)
        inference += 1
        for action in chunks[0, start:stop]:
            obs, _, terminated, truncated, info = env.step(action)
            window.append(obs)
            steps += 1
            max_coverage = max(max_coverage, info["coverage"])
            if terminated or truncated:
                done = True
                break
    return {
        "seed": seed,
        "success": max_coverage >= 0.9,
        "max_coverage": round(max_coverage, 4),
        "env_steps": steps,
        "inference_steps": inference,
        "final_cumulative": verdict.cumulative if verdict else 0.0,
        "alarm": bool(verdict and verdict.alarm),
        "first_alarm_step": verdict.first_alarm_step if verdict else None,
    }


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--policy", type=Path, default=REPO / "target" / "lerobot-pusht-dp")
    p.add_argument("--calibration", type=Path, default=REPO / "models/pusht-dp/monitor/stac-mmd.json")
    p.add_argument("--batch", type=int, default=128)
    p.add_argument("--episodes", type=int, default=5, help="per variation")
    p.add_argument("--seed", type=int, default=100000)
    p.add_argument("--variations", default="default,scale-ood")
    p.add_argument("--steps", type=int, default=None, help="stop each episode after N inference steps")
    p.add_argument("--torch-seed", type=int, default=0)
    p.add_argument("--out", type=Path, default=None)
    args = p.parse_args()

    torch.manual_seed(args.torch_seed)
    policy, pre, post = load(args.policy)
    sampler = ChunkSampler(policy, pre, post, args.batch)
    detector = vigil.StacDetector(args.calibration)
    rows = []
    start = time.perf_counter()
    for variation in args.variations.split(","):
        env = gym.make("vigil/PushT-v0", obs_type="keypoints", variation=variation)
        for i in range(args.episodes):
            row = episode(env, sampler, detector, args.seed + i, args.steps)
            row["variation"] = variation
            rows.append(row)
            print(json.dumps(row), flush=True)
    elapsed = time.perf_counter() - start
    summary = {
        "lerobot_policy": str(args.policy),
        "calibration": str(args.calibration),
        "threshold": detector.threshold,
        "batch": args.batch,
        "torch_seed": args.torch_seed,
        "seconds": round(elapsed, 1),
        "episodes": rows,
    }
    for variation in args.variations.split(","):
        mine = [r for r in rows if r["variation"] == variation]
        summary[variation] = {
            "episodes": len(mine),
            "success": sum(r["success"] for r in mine),
            "alarms": sum(r["alarm"] for r in mine),
            "alarms_on_failures": sum(r["alarm"] and not r["success"] for r in mine),
            "alarms_on_successes": sum(r["alarm"] and r["success"] for r in mine),
        }
        print(variation, json.dumps(summary[variation]), file=sys.stderr)
    if args.out is not None:
        args.out.write_text(json.dumps(summary, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
