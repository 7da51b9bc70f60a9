#!/usr/bin/env python3
"""The diffusion policy both ways between vigil and LeRobot 0.4.4, checked against the real client.

Run from the repository root with a Python that has lerobot==0.4.4 installed (PyTorch, diffusers), after
`cargo build --release -p vigil`:

    python scripts/interop/lerobot_policy.py [--vigil target/release/vigil] [--policy models/pusht-dp]
        [--work DIR] [--episodes 3] [--json OUT.json] [--write-fixtures]

1. Export: `vigil export lerobot` writes the vigil policy as a LeRobot folder; LeRobot loads it with
   `DiffusionPolicy.from_pretrained(DIR, strict=True)` and `make_pre_post_processors(config,
   pretrained_path=DIR)`. Both sides then denoise the same initial noise for the same observation
   window (DDIM is deterministic given the noise): LeRobot through its pre-processor,
   `_prepare_global_conditioning`, `conditional_sample(noise=...)`, `generate_actions(noise=...)` and
   its post-processor; vigil through `vigil export predictions`. Compared: the normalised
   conditioning, the U-Net's noise prediction at three timesteps, the denoised chunk (normalised),
   the executed actions (raw units).
2. Import: a diffusion policy made by LeRobot itself (random init, a small config, saved with
   `save_pretrained` and its processors; STATE normalised MEAN_STD, ACTION MIN_MAX, ENV left out of
   the mapping as in LeRobot's defaults, so identity) goes through
   `vigil import lerobot`; the same comparison runs the other way, then `vigil eval pusht` rolls
   the imported policy out (it fails the task: it is untrained; the point is that it runs).

`--write-fixtures` also writes the CI fixtures of `crates/policy/tests/lerobot.rs` into
`crates/policy/tests/fixtures/lerobot-0.4.4/`: LeRobot's tensor names and shapes for a policy shaped
like models/pusht-dp, and a tiny LeRobot-made policy folder with LeRobot's predictions for a fixed
noise. Prints one JSON summary (also to --json); exits 1 when a difference exceeds 1e-4.
"""

from __future__ import annotations

import argparse
import datetime
import json
import platform
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import torch

import lerobot
from lerobot.configs.types import FeatureType, NormalizationMode, PolicyFeature
from lerobot.policies.diffusion.configuration_diffusion import DiffusionConfig
from lerobot.policies.diffusion.modeling_diffusion import DiffusionPolicy
from lerobot.policies.factory import make_pre_post_processors

TOL = 1e-4
STATE, ENV, ACTION = "observation.state", "observation.environment_state", "action"
FIXTURES = Path("crates/policy/tests/fixtures/lerobot-0.4.4")


def run(cmd: list[str]) -> str:
    print("+", " ".join(cmd), file=sys.stderr)
    out = subprocess.run(cmd, check=True, capture_output=True, text=True)
    return out.stdout


def load(folder: Path):
    """LeRobot's own loading path, strict."""
    policy = DiffusionPolicy.from_pretrained(str(folder), strict=True)
    policy.eval()
    pre, post = make_pre_post_processors(policy.config, pretrained_path=str(folder))
    return policy, pre, post


def keypoints_to_lerobot(window: np.ndarray) -> dict[str, torch.Tensor]:
    """vigil's observation.keypoints window [n_obs, 20] -> LeRobot's features [1, n_obs, .]."""
    w = torch.from_numpy(window.astype(np.float32))[None]
    return {STATE: w[..., 18:20].clone(), ENV: w[..., 0:18].clone()}


def lerobot_side(policy, pre, post, window: np.ndarray, noise: np.ndarray, timesteps: list[int]):
    batch_size = noise.shape[0]
    obs = keypoints_to_lerobot(window)
    batch = pre(obs)
    batch = {k: v.expand(batch_size, *v.shape[1:]) for k, v in batch.items() if k in (STATE, ENV)}
    noise_t = torch.from_numpy(noise.astype(np.float32))
    with torch.no_grad():
        cond = policy.diffusion._prepare_global_conditioning(batch)
        eps = {
            t: policy.diffusion.unet(noise_t, torch.full((batch_size,), t, dtype=torch.long), global_cond=cond)
            for t in timesteps
        }
        chunk = policy.diffusion.conditional_sample(batch_size, global_cond=cond, noise=noise_t.clone())
        executed = policy.diffusion.generate_actions(batch, noise=noise_t.clone())
        executed_raw = post(executed)
    return {
        "cond": cond[0].numpy(),
        "eps": {t: v.numpy() for t, v in eps.items()},
        "chunk_normalized": chunk.numpy(),
        "executed": executed_raw.numpy(),
    }


def f32list(a: np.ndarray) -> list[float]:
    return np.asarray(a, dtype=np.float32).reshape(-1).astype(np.float64).tolist()


def f32(values) -> np.ndarray:
    """vigil's JSON floats (shortest f32 representations) back to the float32 values they are."""
    return np.asarray(values, dtype=np.float32).astype(np.float64)


def vigil_side(vigil: str, policy_dir: Path, window, noise, timesteps, work: Path, name: str):
    req = {
        # float32 values written exactly (vigil reads f32; LeRobot gets the same float32 tensors).
        "obs_window": f32list(window),
        "batch": int(noise.shape[0]),
        "noise": f32list(noise),
        "timesteps": timesteps,
    }
    req_path, resp_path = work / f"{name}-request.json", work / f"{name}-response.json"
    req_path.write_text(json.dumps(req))
    run([vigil, "export", "predictions", "--policy", str(policy_dir), "--input", str(req_path), "--out", str(resp_path)])
    return json.loads(resp_path.read_text())


def compare(lr, vg, window_shape, noise_shape, n_obs, n_action):
    b, h, a = noise_shape
    n, d = window_shape
    # vigil's cond is [n_obs, 20] in keypoint order; LeRobot's is [n_obs, state(2) + env(18)].
    vc = f32(vg["cond"]).reshape(n, d)
    vc_lr = np.concatenate([vc[:, 18:20], vc[:, 0:18]], axis=1).reshape(-1)
    out = {"cond": float(np.abs(vc_lr - lr["cond"]).max())}
    for e in vg["eps"]:
        t = e["t"]
        out[f"eps_t{t}"] = float(np.abs(f32(e["eps"]).reshape(b, h, a) - lr["eps"][t]).max())
    vchunk = f32(vg["chunk_normalized"]).reshape(b, h, a)
    out["chunk_normalized"] = float(np.abs(vchunk - lr["chunk_normalized"]).max())
    vraw = f32(vg["chunk"]).reshape(b, h, a)[:, n_obs - 1 : n_obs - 1 + n_action]
    # Raw units (pixels, up to ~500): float32's spacing there is 3e-5 to 6e-5, so this one is
    # compared relative to the largest value.
    out["executed_raw"] = float(np.abs(vraw - lr["executed"]).max())
    out["executed_raw_relative"] = out["executed_raw"] / float(np.abs(lr["executed"]).max())
    return out


def window_within(policy_dir_stats_min, policy_dir_stats_max, rng, n_obs):
    lo, hi = policy_dir_stats_min, policy_dir_stats_max
    return np.stack([lo + (hi - lo) * rng.uniform(0.1, 0.9, size=lo.shape) for _ in range(n_obs)])


def make_lerobot_policy(folder: Path, down_dims, step_embed, seed: int, stats_lo, stats_hi):
    """A diffusion policy made and saved by LeRobot itself (random init)."""
    cfg = DiffusionConfig(
        input_features={
            STATE: PolicyFeature(type=FeatureType.STATE, shape=(2,)),
            ENV: PolicyFeature(type=FeatureType.ENV, shape=(18,)),
        },
        output_features={ACTION: PolicyFeature(type=FeatureType.ACTION, shape=(2,))},
        down_dims=tuple(down_dims),
        diffusion_step_embed_dim=step_embed,
        noise_scheduler_type="DDIM",
        num_inference_steps=10,
        device="cpu",
        push_to_hub=False,
    )
    # LeRobot's defaults leave ENV out of the mapping (not normalised); STATE is MEAN_STD here to
    # exercise a second mode. A dataset's stats carry mean / std / min / max for every feature.
    cfg.normalization_mapping = {
        "VISUAL": NormalizationMode.MEAN_STD,
        "STATE": NormalizationMode.MEAN_STD,
        "ACTION": NormalizationMode.MIN_MAX,
    }
    torch.manual_seed(seed)
    policy = DiffusionPolicy(cfg)

    def st(lo, hi):
        lo, hi = torch.tensor(lo, dtype=torch.float32), torch.tensor(hi, dtype=torch.float32)
        return {"min": lo, "max": hi, "mean": (lo + hi) / 2, "std": (hi - lo) / 4}

    stats = {
        STATE: st(stats_lo[18:20], stats_hi[18:20]),
        ENV: st(stats_lo[0:18], stats_hi[0:18]),
        ACTION: st(stats_lo[18:20], stats_hi[18:20]),
    }
    pre, post = make_pre_post_processors(cfg, dataset_stats=stats)
    policy.save_pretrained(str(folder))
    pre.save_pretrained(str(folder))
    post.save_pretrained(str(folder))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--vigil", default="target/release/vigil")
    ap.add_argument("--policy", default="models/pusht-dp")
    ap.add_argument("--work", default=None)
    ap.add_argument("--episodes", type=int, default=3)
    ap.add_argument("--batch", type=int, default=4)
    ap.add_argument("--json", default=None)
    ap.add_argument("--write-fixtures", action="store_true")
    ap.add_argument("--fixtures-only", action="store_true", help="write the CI fixtures and stop (no vigil needed)")
    args = ap.parse_args()
    work = Path(args.work or tempfile.mkdtemp(prefix="vigil-lerobot-policy-"))
    work.mkdir(parents=True, exist_ok=True)
    timesteps = [90, 50, 0]
    if args.write_fixtures or args.fixtures_only:
        write_fixtures(Path(args.policy), timesteps, work)
        if args.fixtures_only:
            return 0
    rng = np.random.default_rng(0)
    summary = {
        "date": datetime.date.today().isoformat(),
        "lerobot": lerobot.__version__,
        "torch": torch.__version__,
        "python": platform.python_version(),
        "vigil": run([args.vigil, "--version"]).strip(),
        "tolerance": TOL,
        "work": str(work),
    }

    # 1. vigil -> LeRobot.
    exported = work / "exported"
    summary["export"] = json.loads(
        run([args.vigil, "export", "lerobot", "--policy", args.policy, "--out", str(exported), "--overwrite"])
    )
    policy, pre, post = load(exported)
    cfg = policy.config
    lo, hi = vigil_bounds(Path(args.policy))
    window = window_within(lo, hi, rng, cfg.n_obs_steps)
    noise = rng.standard_normal((args.batch, cfg.horizon, 2))
    lr = lerobot_side(policy, pre, post, window, noise, timesteps)
    vg = vigil_side(args.vigil, Path(args.policy), window, noise, timesteps, work, "export")
    summary["export_diff"] = compare(lr, vg, window.shape, noise.shape, cfg.n_obs_steps, cfg.n_action_steps)
    summary["export_strict_load"] = True
    summary["export_tensors"] = len(policy.state_dict())

    # 2. LeRobot -> vigil.
    made = work / "lerobot-made"
    make_lerobot_policy(made, (32, 64, 128), 128, 1, lo, hi)
    imported = work / "imported"
    summary["import"] = json.loads(run([args.vigil, "import", "lerobot", str(made), "--out", str(imported), "--overwrite"]))
    policy2, pre2, post2 = load(made)
    window2 = window_within(lo, hi, rng, policy2.config.n_obs_steps)
    noise2 = rng.standard_normal((args.batch, policy2.config.horizon, 2))
    lr2 = lerobot_side(policy2, pre2, post2, window2, noise2, timesteps)
    vg2 = vigil_side(args.vigil, imported, window2, noise2, timesteps, work, "import")
    summary["import_diff"] = compare(lr2, vg2, window2.shape, noise2.shape, policy2.config.n_obs_steps, policy2.config.n_action_steps)
    eval_cmd = [args.vigil, "eval", "pusht", "--policy", str(imported), "--episodes", str(args.episodes), "--seed", "0", "--json"]
    summary["import_eval_command"] = " ".join(eval_cmd)
    summary["import_eval"] = json.loads(run(eval_cmd))

    text = json.dumps(summary, indent=2, default=float)
    print(text)
    if args.json:
        Path(args.json).write_text(text + "\n")
    # The criterion: normalised quantities (conditioning, noise predictions, denoised chunk) to 1e-4
    # absolute, raw actions to 1e-4 relative.
    diffs = [
        v
        for d in (summary["export_diff"], summary["import_diff"])
        for k, v in d.items()
        if k != "executed_raw"
    ]
    worst = max(diffs)
    ok = worst <= TOL
    print(f"largest difference {worst:.3g} ({'within' if ok else 'above'} {TOL})", file=sys.stderr)
    return 0 if ok else 1


def vigil_bounds(policy_dir: Path):
    """[obs_dim] min / max of a vigil policy's observation normaliser (x * scale + offset in [-1, 1])."""
    cfg = json.loads((policy_dir / "policy.json").read_text())
    scale = np.asarray(cfg["obs_normalizer"]["scale"], dtype=np.float64)
    offset = np.asarray(cfg["obs_normalizer"]["offset"], dtype=np.float64)
    return (-1 - offset) / scale, (1 - offset) / scale


def write_fixtures(policy_dir: Path, timesteps, work: Path):
    """The CI fixtures: LeRobot's tensor names for a pusht-dp-shaped policy, a tiny LeRobot-made policy
    and LeRobot's predictions for it."""
    FIXTURES.mkdir(parents=True, exist_ok=True)
    lo, hi = vigil_bounds(policy_dir)
    shaped = work / "pusht-shaped"
    make_lerobot_policy(shaped, (32, 64, 128), 128, 0, lo, hi)
    sd = DiffusionPolicy.from_pretrained(str(shaped), strict=True).state_dict()
    (FIXTURES / "pusht-dp-tensors.txt").write_text("".join(f"{k} {list(v.shape)}\n" for k, v in sorted(sd.items())))
    tiny = FIXTURES / "tiny-diffusion"
    make_lerobot_policy(tiny, (8, 16), 8, 2, lo, hi)
    policy, pre, post = load(tiny)
    rng = np.random.default_rng(1)
    window = window_within(lo, hi, rng, policy.config.n_obs_steps)
    noise = rng.standard_normal((2, policy.config.horizon, 2))
    lr = lerobot_side(policy, pre, post, window, noise, timesteps)
    expected = {
        "made_by": f"scripts/interop/lerobot_policy.py --fixtures-only (lerobot {lerobot.__version__}, torch {torch.__version__})",
        "obs_window": f32list(window),
        "batch": 2,
        "noise": f32list(noise),
        "timesteps": timesteps,
        "lerobot_cond": lr["cond"].reshape(-1).astype(float).tolist(),
        "lerobot_eps": {str(t): v.reshape(-1).astype(float).tolist() for t, v in lr["eps"].items()},
        "lerobot_chunk_normalized": lr["chunk_normalized"].reshape(-1).astype(float).tolist(),
        "lerobot_executed": lr["executed"].reshape(-1).astype(float).tolist(),
    }
    (FIXTURES / "tiny-diffusion-expected.json").write_text(json.dumps(expected, indent=1) + "\n")


if __name__ == "__main__":
    sys.exit(main())
