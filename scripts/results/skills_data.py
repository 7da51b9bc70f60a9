#!/usr/bin/env python3
"""Writes results/skills-data.md from a `vigil skills generate` output directory.

Usage: python3 scripts/results/skills_data.py DATA_DIR [--date YYYY-MM-DD] [--note TEXT] > results/skills-data.md
Reads DATA_DIR/<skill>/{summary.json,config.json,runs.jsonl}; prints markdown.
"""
import json
import pathlib

from report import header, parse_args

SKILLS = ["pick", "place", "pull", "push"]


def main() -> None:
    a = parse_args("data", "a `vigil skills generate` output directory", command=False)
    root = pathlib.Path(a.data)
    rows, fails, cfgs = [], [], []
    for s in SKILLS:
        d = root / s
        if not (d / "summary.json").exists():
            rows.append(f"| {s} | (incomplete) | | | | | | | |")
            continue
        m = json.loads((d / "summary.json").read_text())
        cfg = json.loads((d / "config.json").read_text())["config"]
        runs = [json.loads(l) for l in (d / "runs.jsonl").read_text().splitlines() if l.strip()]
        c = m["counts"]
        bp = c["by_proposal"]
        share = lambda k: (f"{bp[k]['successes'] / max(bp[k]['tuples'], 1):.3f} ({bp[k]['tuples']:,})" if k in bp else "-")
        secs = sum(r["seconds"] for r in runs)
        written = sum(r["tuples"] for r in runs)
        rows.append(
            f"| {s} | {c['tuples']:,} | {m['success_share']:.3f} | {share('uniform')} | {share('object')} | {share('local')} "
            f"| {c['screened_instances']:,} / {c['implausible_scenes']:,} | {written / max(secs, 1e-9):.0f} | `{m['data_sha256'][:16]}` |"
        )
        top = sorted(c["failures"].items(), key=lambda kv: -kv[1])[:6]
        fails.append(f"| {s} | " + ", ".join(f"{k} {v:,}" for k, v in top) + " |")
        cfgs.append(
            f"| {s} | {cfg['scenes']:,} x {cfg['actions_per_scene']} | {cfg['uniform_share']} | {cfg['local_share']} | {cfg['screen_keep']} | {cfg['seed']} |"
        )
    header("Skill training data (issue 14, section 1)",
           f"Command: `vigil skills generate --skill all --out DATA` (release build, defaults, seed 0), then "
           f"`python3 scripts/results/skills_data.py DATA`. Date: {a.date}. Machine: 2-core CPU, 2 worker threads.", a.note)
    print("| skill | tuples | success share | uniform (n) | object-relative (n) | local (n) | screened / kept implausible | tuples/s | data sha256 |")
    print("|---|---|---|---|---|---|---|---|---|")
    print("\n".join(rows))
    print("\nThe success share counts the simulator's labels (never relabelled); per proposal: its success share "
          "and tuple count. 80/20 split by scene (`scene % 5 == 4` held out). Throughput: tuples written over "
          "the wall-clock seconds of the runs in `runs.jsonl`.\n")
    print("Most frequent failures (proposal/kind):\n")
    print("| skill | failures |\n|---|---|")
    print("\n".join(fails))
    print("\nConfig:\n")
    print("| skill | scenes x actions | uniform share | local share | screen keep | seed |\n|---|---|---|---|---|---|")
    print("\n".join(cfgs))


if __name__ == "__main__":
    main()
