#!/usr/bin/env python3
"""Regenerates results/pusht-expert.md: the scripted PushT expert's success per quality tier and variation.

Run from the repository root after `cargo build --release -p vigil`:
    python3 scripts/results/pusht_expert.py [--vigil target/release/vigil] [--episodes 100] [--seed 0]
Standard library only.
"""
import argparse
import datetime
import json
import platform
import subprocess
import sys

ROWS = [
    ("high", "default"),
    ("medium", "default"),
    ("low", "default"),
    ("high", "scale-id"),
    ("high", "scale-ood"),
    ("high", "mass-shift"),
    ("high", "friction-shift"),
]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--vigil", default="target/release/vigil")
    ap.add_argument("--episodes", type=int, default=100)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default="results/pusht-expert.md")
    args = ap.parse_args()

    results = []
    for quality, variation in ROWS:
        cmd = [args.vigil, "expert", "pusht", "--episodes", str(args.episodes), "--seed", str(args.seed),
               "--quality", quality, "--variation", variation, "--json"]
        print(" ".join(cmd), file=sys.stderr)
        out = subprocess.run(cmd, check=True, capture_output=True, text=True).stdout
        r = json.loads(out.strip().splitlines()[-1])
        r["command"] = " ".join(["vigil"] + cmd[1:])
        results.append(r)

    date = datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d")
    lines = [
        "# PushT scripted expert",
        "",
        "Success = coverage > 0.95 within 300 control steps (gym-pusht's criterion). Episode i resets with seed "
        "`seed + i` (gym-pusht's reset for that seed); the expert's own randomness is derived from the same seed.",
        "",
        f"Regenerate: `cargo build --release -p vigil && python3 scripts/results/pusht_expert.py "
        f"--episodes {args.episodes} --seed {args.seed}`",
        "",
        f"- date {date}; seeds {args.seed}..{args.seed + args.episodes}; machine: {platform.machine()}, "
        f"{subprocess.run(['nproc'], capture_output=True, text=True).stdout.strip()} cores",
        "- each row is one `vigil expert pusht` command (printed below the table), episodes in parallel over the cores",
        "",
        "| quality | variation | episodes | success | mean max coverage | mean steps | wall-clock s | failed seeds |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in results:
        failed = ", ".join(str(s) for s in r["failed_seeds"][:12]) + (" ..." if len(r["failed_seeds"]) > 12 else "")
        lines.append(
            f"| {r['quality']} | {r['variation']} | {r['episodes']} | {100 * r['success_rate']:.0f} % | "
            f"{r['mean_coverage']:.3f} | {r['mean_steps']:.0f} | {r['seconds']:.1f} | {failed or '-'} |"
        )
    lines += ["", "Commands:", ""]
    lines += [f"- `{r['command']}`" for r in results]
    lines += [
        "",
        "Notes:",
        "- The expert is privileged: it plans on copies of the simulator with the episode's true physics, which is "
        "why it also solves the out-of-distribution variations. It is a demonstrator, not a baseline policy.",
        "- `medium` and `low` add action noise, hesitations, detours, fewer candidates and deliberate mistakes "
        "(see `vigil_envs::pusht::expert`), for CUPID's mixed-quality experiments.",
        "",
    ]
    with open(args.out, "w") as f:
        f.write("\n".join(lines))
    with open(args.out.replace(".md", ".json"), "w") as f:
        json.dump({"date": date, "episodes": args.episodes, "seed": args.seed, "rows": results}, f, indent=1)
    print(f"wrote {args.out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
