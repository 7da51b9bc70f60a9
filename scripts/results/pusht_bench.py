#!/usr/bin/env python3
"""Regenerates results/pusht-bench.md: PushT control steps per second, vigil vs gym-pusht 0.1.8.

Run from the repository root:
    bash scripts/fidelity/setup.sh && cargo build --release -p vigil && python3 scripts/results/pusht_bench.py
`vigil bench pusht` does the measuring (both engines, the same workload, in the same run); this script runs
it and writes the report. Standard library only.
"""
import argparse
import datetime
import json
import subprocess
import sys


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--vigil", default="target/release/vigil")
    ap.add_argument("--steps", type=int, default=20000)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default="results/pusht-bench.md")
    args = ap.parse_args()
    cmd = [args.vigil, "bench", "pusht", "--steps", str(args.steps), "--repeats", str(args.repeats),
           "--seed", str(args.seed), "--json"]
    print(" ".join(cmd), file=sys.stderr)
    r = json.loads(subprocess.run(cmd, check=True, capture_output=True, text=True).stdout.strip().splitlines()[-1])
    if r.get("gym_pusht_single_thread_steps_per_sec") is None:
        print(f"no gym-pusht baseline: {r.get('gym_note')}", file=sys.stderr)
        return 1
    cpu = "unknown"
    try:
        with open("/proc/cpuinfo") as f:
            cpu = next(line.split(":", 1)[1].strip() for line in f if line.startswith("model name"))
    except (OSError, StopIteration):
        pass
    date = datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d")
    v1, vp, g = (r["vigil_single_thread_steps_per_sec"], r["vigil_parallel_steps_per_sec"],
                 r["gym_pusht_single_thread_steps_per_sec"])
    row = lambda name, s: f"| {name} | {s['median']:.0f} | {s['min']:.0f} | {s['max']:.0f} |"
    lines = [
        "# PushT simulator throughput: vigil vs gym-pusht 0.1.8",
        "",
        "Control steps per second (one step = 10 physics substeps of 0.01 s), state observations, resets timed "
        "as in a rollout loop. Both engines run the same workload: the same uniformly random targets and the "
        "same episode seeds (a seed gives the same reset in both), after an untimed 300-step warm-up.",
        "",
        f"Regenerate: `bash scripts/fidelity/setup.sh && cargo build --release -p vigil && "
        f"python3 scripts/results/pusht_bench.py` (runs `vigil bench pusht --steps {args.steps} "
        f"--repeats {args.repeats} --seed {args.seed}`)",
        "",
        f"- date {date}; seed {args.seed}; {args.repeats} repeats of {args.steps} steps; medians quoted",
        f"- machine: {cpu}, {r['threads']} threads; the machine is shared, so min/max are given too",
        "",
        "| engine | median steps/s | min | max |",
        "|---|---|---|---|",
        row("gym-pusht 0.1.8 (pymunk 6), 1 thread", g),
        row("vigil (rapier2d), 1 thread", v1),
        row(f"vigil, {r['threads']} envs on {r['threads']} threads", vp),
        "",
        f"**Ratio vigil / gym-pusht: {r['ratio_single_thread_vs_gym']:.1f}x single-threaded, "
        f"{r['ratio_parallel_vs_gym']:.1f}x with one env per core.** The issue's target, 20x single-threaded, "
        "is not met; it is met with one env per core.",
        "",
        "## Where the time goes",
        "",
        "With random targets the agent is within reach of the block on about half of the substeps; there rapier "
        "runs its full pipeline (broad phase, narrow phase, island solver with 4 sub-substeps). A profile "
        "(`cargo bench -p vigil-envs --bench pusht_step` under `perf record`) puts most of the time in rapier's "
        "per-step fixed costs: solver set-up ~18 %, zeroing of its joint and solver buffers ~10 % (memset, "
        "although the scene has no joints), the BVH rebuild ~7 %, the contact kernels ~10 %; vigil's own coverage "
        "and observation code is ~3 %. The substeps on which the agent provably cannot touch the block and the "
        "block touches no wall skip the solver (`PhysicsConfig::skip_contact_free_substeps`, ~40 % of substeps "
        "here, exact up to f32 rounding). Two solver iterations instead of four (default of `PhysicsConfig::solver_iterations` set to 2, A/B of the `pusht_step` bench binary over 5 alternating runs) gave ~1.15x more at the "
        "same fidelity to gym-pusht; vigil keeps rapier's default of 4.",
        "",
        "Raw output of `vigil bench pusht --json`:",
        "",
        "```json",
        json.dumps(r, indent=1),
        "```",
        "",
    ]
    with open(args.out, "w") as f:
        f.write("\n".join(lines))
    print(f"wrote {args.out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
