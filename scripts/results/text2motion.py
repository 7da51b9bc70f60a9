#!/usr/bin/env python3
"""results/text2motion.md and results/text2motion.json from `vigil instruct --task all --out F.json` runs.

  python3 scripts/results/text2motion.py RUN.json [RUN2.json ...] --out-json results/text2motion.json \
      > results/text2motion.md

Each input is one `vigil instruct` evaluation (its command is inside). results/text2motion.json keeps,
per task and planner, the figures and a compact record per episode (scene seed, outcome, plan length,
greedy steps, by shooting, subgoal completion, seconds); the full episode files stay outside the
repository.
"""
import argparse
import datetime
import json
import math

THESIS = [
    ("Text2Motion overall vs prior language planners", "82 % vs 13 %"),
    ("SayCan-GS and InnerMono-GS", "< 20 % success, 50-80 % of subgoals"),
    ("Task 3 (LH + LG)", "shooting = greedy = 100 %"),
    ("PAP tasks 4-6", "greedy 40-60 %; shooting 10 / 0 / 0 %"),
    ("H4", "goal prediction +10 % over stop scoring"),
]

ORDER = ["lh_0", "lh_1", "lh_lg_0", "lg_po_0", "lh_lg_po_0", "lh_lg_po_1", "lh_lg_po_2"]


def wilson(k, n, z=1.96):
    if n == 0:
        return (0.0, 0.0)
    p = k / n
    d = 1 + z * z / n
    c = (p + z * z / (2 * n)) / d
    h = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / d
    return (max(0.0, c - h), min(1.0, c + h))


def pct(k, n):
    lo, hi = wilson(k, n)
    return f"{100 * k / max(n, 1):.0f} % [{100 * lo:.0f}, {100 * hi:.0f}]"


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("runs", nargs="+")
    ap.add_argument("--out-json", required=True)
    a = ap.parse_args()
    rows, compact, commands, seeds = [], [], [], set()
    for path in a.runs:
        d = json.load(open(path))
        commands.append(d["command"])
        seeds.add((d["seed"], d["instances"]))
        for entry in d["reports"]:
            r = entry["report"]
            eps = r["episodes"]
            rows.append((entry["proposer"], entry["method"], r, eps))
            compact.append({
                "proposer": entry["proposer"],
                "method": entry["method"],
                "task": r["task"],
                "config": r["config"],
                "success": r["success"],
                "planning_failures": r["planning_failures"],
                "execution_failures": r["execution_failures"],
                "mean_subgoal_completion": r["mean_subgoal_completion"],
                "episodes": [{
                    "scene_seed": e["scene_seed"],
                    "outcome": e["outcome"],
                    "plan": e["plan"],
                    "greedy_steps": e["greedy_steps"],
                    "by_shooting": e["by_shooting"],
                    "subgoal_completion": e["subgoal_completion"],
                    "llm_secs": e["llm"]["secs"],
                    "stap_secs": e["stap_secs"],
                    "total_secs": e["total_secs"],
                } for e in eps],
            })
    json.dump({"commands": commands, "reports": compact}, open(a.out_json, "w"), indent=1)

    print("# Text2Motion on the table domain (issue 16)\n")
    print(f"Generated {datetime.date.today()} by `scripts/results/text2motion.py` from:\n")
    for c in commands:
        print(f"- `{c}`")
    seed_text = ", ".join(f"{s}..{s + n - 1}" for s, n in sorted(seeds))
    print(f"\nScene seeds {seed_text} per task (the issue's and the thesis's 10 per task: pooled over 7 "
          "tasks that is 70 episodes per planner, fewer than the project's 200, so the intervals are "
          "wide), 2 shared cores. Success = the task's true "
          "goal holds after execution; planning failure = no plan reached the predicted goal (the "
          "myopic agents: no `stop()` within 10 skills); subgoals = mean `1 - L(final) / L(initial)`, "
          "`L` the shortest symbolic plan to the true goal. 95 % Wilson intervals.\n")
    print("| proposer | planner | task | success | planning fail | execution fail | subgoals | s / instance |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- |")
    key = lambda row: (row[0], row[1], ORDER.index(row[2]["task"]) if row[2]["task"] in ORDER else 99)
    for proposer, method, r, eps in sorted(rows, key=key):
        s = r["success"]
        print(f"| {proposer} | {method} | {r['task']} | {pct(s['successes'], s['trials'])} | "
              f"{r['planning_failures']} | {r['execution_failures']} | "
              f"{100 * r['mean_subgoal_completion']:.0f} % | {r['mean_total_secs']:.1f} |")
    print("\n## Pooled over the tasks\n")
    print("| proposer | planner | tasks | success | planning fail | execution fail | subgoals |")
    print("| --- | --- | --- | --- | --- | --- | --- |")
    pooled = {}
    for proposer, method, r, eps in rows:
        p = pooled.setdefault((proposer, method), {"tasks": 0, "k": 0, "n": 0, "pf": 0, "ef": 0, "sub": 0.0})
        p["tasks"] += 1
        p["k"] += r["success"]["successes"]
        p["n"] += r["success"]["trials"]
        p["pf"] += r["planning_failures"]
        p["ef"] += r["execution_failures"]
        p["sub"] += sum(e["subgoal_completion"] for e in eps)
    for (proposer, method), p in sorted(pooled.items()):
        print(f"| {proposer} | {method} | {p['tasks']} | {pct(p['k'], p['n'])} | {p['pf']} | {p['ef']} | "
              f"{100 * p['sub'] / max(p['n'], 1):.0f} % |")
    print("\n## The thesis's figures (2023 API models, its own skills)\n")
    print("| thesis claim | figure |\n| --- | --- |")
    for c, f in THESIS:
        print(f"| {c} | {f} |")


if __name__ == "__main__":
    main()
