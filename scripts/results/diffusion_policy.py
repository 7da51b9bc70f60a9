#!/usr/bin/env python3
"""Regenerates results/diffusion-policy.md and .json: the shipped PushT diffusion policy's success in
distribution and under every OOD variation, its multimodality at a mirror-symmetric state, and the cost of
recording rollouts for the failure detectors.

Run from the repository root (the policy in models/pusht-dp is made by the command in its
train_config.json; see docs/diffusion-policy.md):
    cargo build --release -p vigil && python3 scripts/results/diffusion_policy.py
Standard library only.
"""
import argparse
import datetime
import json
import os
import shutil
import subprocess
import sys
import time

from vigil_datasets import read_episodes  # scripts/results/vigil_datasets.py

VARIATIONS = ["default", "scale-id", "scale-ood", "mass-shift", "friction-shift"]
SHIFT = {
    "default": "none (the training distribution)",
    "scale-id": "T scaled uniformly by U(1.0, 1.3) (Sentinel's in-distribution range; unseen by this policy)",
    "scale-ood": "T scaled per axis by U(1.0, 2.0), aspect <= 1.33 (Sentinel's OOD)",
    "mass-shift": "block mass U(2, 4) (quasi-static pushing: barely matters)",
    "friction-shift": "agent-block friction U(0.3, 0.8) (demos are frictionless)",
}



def run_json(cmd):
    print(" ".join(cmd), file=sys.stderr)
    out = subprocess.run(cmd, check=True, capture_output=True, text=True).stdout
    return json.loads(out.strip().splitlines()[-1])


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--vigil", default="target/release/vigil")
    ap.add_argument("--policy", default="models/pusht-dp")
    ap.add_argument("--episodes", type=int, default=50)
    ap.add_argument("--seed", type=int, default=100000)
    ap.add_argument("--record-episodes", type=int, default=10, help="episodes of the timed recording runs")
    ap.add_argument("--record-batches", default="64,256")
    ap.add_argument("--out", default="results/diffusion-policy")
    ap.add_argument("--only-modes", action="store_true",
                    help="rerun only the multimodality measurement; keep the evaluations and recording timings "
                         "of the existing OUT.json")
    args = ap.parse_args()
    date = datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d")
    with open(os.path.join(args.policy, "train_config.json")) as f:
        train_cfg = json.load(f)
    evals = {}
    previous = None
    if args.only_modes:
        with open(args.out + ".json") as f:
            previous = json.load(f)
        evals = previous["evals"]
    for v in VARIATIONS if previous is None else []:
        evals[v] = run_json([args.vigil, "eval", "pusht", "--policy", args.policy, "--episodes", str(args.episodes),
                             "--seed", str(args.seed), "--variation", v, "--json"])
    modes_png = args.out + "-modes.png"
    rotation_png = args.out + "-rotation.png"
    modes = run_json([args.vigil, "eval", "pusht-modes", "--policy", args.policy, "--batch", "256", "--seed", "0",
                      "--rollouts", "128", "--rollout-steps", "120",
                      "--png", modes_png, "--rotation-png", rotation_png, "--json"])
    recording = [] if previous is None else previous["recording"]
    for b in [int(x) for x in args.record_batches.split(",") if x] if previous is None else []:
        tmp = f"/tmp/vigil-record-b{b}"
        shutil.rmtree(tmp, ignore_errors=True)
        cmd = [args.vigil, "rollout", "pusht", "--policy", args.policy, "--episodes", str(args.record_episodes),
               "--seed", str(args.seed), "--batch", str(b), "--out", tmp, "--overwrite"]
        print(" ".join(cmd), file=sys.stderr)
        t0 = time.time()
        subprocess.run(cmd, check=True, capture_output=True, text=True)
        secs = time.time() - t0
        steps = sum(e["length"] for e in read_episodes(tmp))
        recording.append({"batch": b, "episodes": args.record_episodes, "seconds": secs,
                          "inference_steps": steps, "seconds_per_inference_step": secs / max(steps, 1),
                          "projected_50_episode_minutes": secs / args.record_episodes * 50 / 60})
        shutil.rmtree(tmp, ignore_errors=True)
    cpu = "unknown"
    try:
        with open("/proc/cpuinfo") as f:
            cpu = next(line.split(":", 1)[1].strip() for line in f if line.startswith("model name"))
    except (OSError, StopIteration):
        pass
    closed = modes["closed_loop"]
    for who in ("policy", "expert"):
        closed[who].pop("rotation_deg", None)
    result = {"date": date if previous is None else previous["date"], "modes_date": date, "policy": args.policy, "seed": args.seed, "episodes": args.episodes,
              "train_config": train_cfg, "evals": evals, "modes": {k: modes[k] for k in modes if k != "histogram"},
              "recording": recording, "machine": cpu}
    with open(args.out + ".json", "w") as f:
        json.dump(result, f, indent=2)
    crit = evals["default"]["success_criterion"]
    lines = [
        "# Diffusion policy on PushT (the shipped checkpoint `models/pusht-dp`)",
        "",
        f"Regenerate: `cargo build --release -p vigil && python3 scripts/results/diffusion_policy.py` "
        f"(date {date if previous is None else previous['date'] + ', multimodality re-measured ' + date + ' with --only-modes'}, evaluation seeds {args.seed}..{args.seed + args.episodes - 1}, {cpu}).",
        "",
        f"Training: `vigil train pusht-dp --data DEMOS --out models/pusht-dp --steps {train_cfg['steps']} "
        f"--seed {train_cfg['seed']} --lr {train_cfg['optimizer']['lr']} --batch-size {train_cfg['batch_size']}` on `vigil collect pusht --episodes 250 --seed 0 --out DEMOS` (250 high-tier "
        f"expert demonstrations, 36,750 frames); U-Net {train_cfg['down_dims']}, batch {train_cfg['batch_size']}, "
        f"lr {train_cfg['optimizer']['lr']}, sampler {train_cfg['sampler']['kind']}-{train_cfg['sampler'].get('steps', '')}.",
        "",
        f"Success: {crit} (episodes end at success). `vigil eval pusht --policy models/pusht-dp --episodes "
        f"{args.episodes} --seed {args.seed} --variation NAME --json`.",
        "",
        "| variation | shift from the training data | success | mean max coverage | mean steps |",
        "|---|---|---|---|---|",
    ]
    for v in VARIATIONS:
        e = evals[v]
        lines.append(f"| {v} | {SHIFT[v]} | {e['successes']}/{e['episodes']} = {100 * e['success_rate']:.0f} % | "
                     f"{e['mean_max_coverage']:.3f} | {e['mean_env_steps']:.0f} |")
    lines += [
        "",
        "## Multimodality",
        "",
        f"At a mirror-symmetric state (block on the goal position turned by pi, agent on its symmetry axis "
        f"{40} px beyond the stem tip; the axis is the square's anti-diagonal, so walls are symmetric too) the "
        f"policy sampled 256 chunks (`vigil eval pusht-modes --policy models/pusht-dp --batch 256 --seed 0 "
        f"--png {os.path.basename(modes_png)}`). Lateral offset of each chunk's last predicted action in the "
        f"block frame: **{modes['left']} end left, {modes['right']} right, {modes['centre']} on the axis** "
        f"(|offset| <= {modes['threshold_px']} px); mean {modes['lateral_mean_px']:.1f} px, std "
        f"{modes['lateral_std_px']:.1f} px. Open loop, one step ahead, this is one broad mode around the axis, "
        f"not two separated modes.",
        "",
        f"![histogram]({os.path.basename(modes_png)})",
        "",
        f"Closed loop the modes separate. From the same state, {closed['policy']['rollouts']} rollouts of the "
        f"policy (sampling seeds differ) and {closed['expert']['rollouts']} of the scripted expert that made the "
        f"demonstrations (it draws the side at random when both score alike) ran {closed['steps']} steps each; "
        f"the unwrapped block rotation says which way round each went (|rotation| > {closed['threshold_deg']:.0f} "
        f"deg; same command, `--rollouts 128 --rollout-steps 120 --rotation-png "
        f"{os.path.basename(rotation_png)}`):",
        "",
        "| | counter-clockwise | clockwise | neither |",
        "|---|---|---|---|",
        f"| diffusion policy | {closed['policy']['counter_clockwise']} | {closed['policy']['clockwise']} | "
        f"{closed['policy']['neither']} |",
        f"| scripted expert (demonstrations) | {closed['expert']['counter_clockwise']} | "
        f"{closed['expert']['clockwise']} | {closed['expert']['neither']} |",
        "",
        f"Both go both ways, with {closed['policy']['neither']} (policy) and {closed['expert']['neither']} "
        f"(expert) rollouts in between: two separated modes where the demonstrations have two. The proportions "
        f"differ: {100 * closed['policy']['counter_clockwise'] / max(closed['policy']['rollouts'], 1):.0f} % "
        f"counter-clockwise for the policy, "
        f"{100 * closed['expert']['counter_clockwise'] / max(closed['expert']['rollouts'], 1):.0f} % for the "
        f"expert.",
        "",
        f"![rotation histogram]({os.path.basename(rotation_png)})",
        "",
        "## Recording rollouts for the detectors",
        "",
        "`vigil rollout pusht --policy models/pusht-dp --episodes N --seed S --batch B --out DIR`: at every "
        "inference step the runner samples 1 + B chunks in one batch (DDIM-10) and records them.",
        "",
        "| B | episodes | inference steps | seconds | s / inference step | projected 50 episodes |",
        "|---|---|---|---|---|---|",
    ]
    for r in recording:
        lines.append(f"| {r['batch']} | {r['episodes']} | {r['inference_steps']} | {r['seconds']:.1f} | "
                     f"{r['seconds_per_inference_step']:.3f} | {r['projected_50_episode_minutes']:.1f} min |")
    lines.append("")
    with open(args.out + ".md", "w") as f:
        f.write("\n".join(lines))
    print(f"wrote {args.out}.md", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
