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

from intervals import wilson  # scripts/results/intervals.py

THESIS = [
    ("Text2Motion overall vs prior language planners", "82 % vs 13 %"),
    ("SayCan-GS and InnerMono-GS", "< 20 % success, 50-80 % of subgoals"),
    ("Task 3 (LH + LG)", "shooting = greedy = 100 %"),
    ("PAP tasks 4-6", "greedy 40-60 %; shooting 10 / 0 / 0 %"),
    ("H4", "goal prediction +10 % over stop scoring"),
]

ORDER = ["lh_0", "lh_1", "lh_lg_0", "lg_po_0", "lh_lg_po_0", "lh_lg_po_1", "lh_lg_po_2"]


def pct(k, n):
    lo, hi = wilson(k, n)
    return f"{100 * k / max(n, 1):.0f} % [{100 * lo:.0f}, {100 * hi:.0f}]"


def check(r):
    """The candidate filter of a report: the OOD filter, plus the hand check where it was on (runs
    before the check existed have no `hand_check` field: the OOD filter only); and K where it is
    not the thesis's 5 (`all`: at least as many as the scene's grounded skills)."""
    f = "OOD + hand" if r["config"].get("hand_check") else "OOD"
    k = r["config"]["k"]
    return f if k == 5 else f"{f}, K {k if k < 30 else 'all'}"


def goal_stats(eps):
    """Episodes that predicted a goal, and how many of those kept no alternative."""
    with_goal = [e for e in eps if e.get("goal") is not None]
    empty = [e for e in with_goal if not e["goal"]["goal"]["alternatives"]]
    return len(with_goal), len(empty)


def candidate_stats(eps):
    """Over every planning iteration: rejected proposals, candidates, invalid and OOD candidates."""
    rejected = candidates = invalid = ood = iterations = 0
    for e in eps:
        its = list(e.get("decisions", []))
        if e.get("planned"):
            its += e["planned"]["iterations"]
        for it in its:
            iterations += 1
            rejected += len(it["rejected"])
            for c in it["considered"]:
                if c["calls"] == "stop()":
                    continue
                candidates += 1
                invalid += bool(c.get("invalid"))
                ood += bool(c["ood"])
    return iterations, rejected, candidates, invalid, ood


def flat(e):
    """One episode, from a full run file or from a compact record of results/text2motion.json."""
    if "llm" in e:
        return {**e, "llm_secs": e["llm"]["secs"], "gen": e["llm"]["generate_calls"],
                "tokens": e["llm"]["generated_tokens"], "scorings": e["llm"]["score_calls"]}
    return {**e, "gen": e.get("llm_generate_calls", 0), "tokens": e.get("llm_generated_tokens", 0),
            "scorings": e.get("llm_score_calls", 0)}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("runs", nargs="+")
    ap.add_argument("--out-json", required=True)
    a = ap.parse_args()
    rows, compact, commands, seeds = [], [], [], set()
    for path in a.runs:
        d = json.load(open(path))
        if "commands" in d:
            # A previous results/text2motion.json: its compact records carry the rows of runs whose
            # full episode files are gone (the per-iteration candidates are not in them).
            commands += [c for c in d["commands"] if c not in commands]
            for r in d["reports"]:
                eps = [flat(e) for e in r["episodes"]]
                r = {**r, "mean_total_secs": sum(e["total_secs"] for e in eps) / max(len(eps), 1)}
                seeds.add((min(e["scene_seed"] for e in eps), len(eps)))
                rows.append((r["proposer"], r["method"], r, eps))
                compact.append({k: v for k, v in r.items() if k != "mean_total_secs"})
            continue
        commands.append(d["command"])
        seeds.add((d["seed"], d["instances"]))
        for entry in d["reports"]:
            r = entry["report"]
            eps = [flat(e) for e in r["episodes"]]
            rows.append((entry["proposer"], entry["method"], r, eps))
            compact.append({
                "proposer": entry["proposer"],
                "method": entry["method"],
                "task": r["task"],
                "config": r["config"],
                "check": check(r),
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
                    "goal_answer": (e.get("goal") or {}).get("raw"),
                    "llm_generate_calls": e["gen"],
                    "llm_generated_tokens": e["tokens"],
                    "llm_score_calls": e["scorings"],
                    "llm_secs": e["llm_secs"],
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
    print("| proposer | planner | check | task | success | planning fail | execution fail | subgoals | s / instance |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    key = lambda row: (row[0], row[1], check(row[2]), ORDER.index(row[2]["task"]) if row[2]["task"] in ORDER else 99)
    for proposer, method, r, eps in sorted(rows, key=key):
        s = r["success"]
        print(f"| {proposer} | {method} | {check(r)} | {r['task']} | {pct(s['successes'], s['trials'])} | "
              f"{r['planning_failures']} | {r['execution_failures']} | "
              f"{100 * r['mean_subgoal_completion']:.0f} % | {r['mean_total_secs']:.1f} |")
    print("\n## Pooled over the tasks\n")
    print("| proposer | planner | check | tasks | success | planning fail | execution fail | subgoals "
          "| LLM generations / tokens / scorings per instance | LLM s / total s per instance |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    pooled = {}
    for proposer, method, r, eps in rows:
        p = pooled.setdefault((proposer, method, check(r)), {"tasks": 0, "k": 0, "n": 0, "pf": 0, "ef": 0,
                                                             "sub": 0.0, "eps": []})
        p["eps"] += eps
        p["tasks"] += 1
        p["k"] += r["success"]["successes"]
        p["n"] += r["success"]["trials"]
        p["pf"] += r["planning_failures"]
        p["ef"] += r["execution_failures"]
        p["sub"] += sum(e["subgoal_completion"] for e in eps)
    for (proposer, method, chk), p in sorted(pooled.items()):
        n = max(len(p["eps"]), 1)
        mean = lambda f: sum(f(e) for e in p["eps"]) / n
        print(f"| {proposer} | {method} | {chk} | {p['tasks']} | {pct(p['k'], p['n'])} | {p['pf']} | {p['ef']} | "
              f"{100 * p['sub'] / max(p['n'], 1):.0f} % | "
              f"{mean(lambda e: e['gen']):.1f} / {mean(lambda e: e['tokens']):.0f} / "
              f"{mean(lambda e: e['scorings']):.1f} | "
              f"{mean(lambda e: e['llm_secs']):.1f} / {mean(lambda e: e['total_secs']):.1f} |")
    llm = [(k, p) for k, p in sorted(pooled.items()) if not k[0].startswith("scripted")]
    if llm:
        print("\n## Where the language model fails\n")
        print("Goal: episodes whose goal answer kept no alternative after the reader (unknown predicates or "
              "objects, skill calls instead of propositions, no list). Proposals: per planning iteration, "
              "answer items the reader rejected; candidates (stop excluded) whose hand precondition fails "
              "on the predicted state before them (invalid) or that the filter rejected (OOD, invalid "
              "included when the hand check is on).\n")
        print("| proposer | planner | check | goals predicted | of them empty | iterations | rejected items "
              "| candidates | invalid | rejected by the filter |")
        print("| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |")
        for (proposer, method, chk), p in llm:
            g, empty = goal_stats(p["eps"])
            its, rej, cands, inv, ood = candidate_stats(p["eps"])
            print(f"| {proposer} | {method} | {chk} | {g} | {empty} | {its} | {rej} | {cands} | {inv} | {ood} |")
    print("\n## The thesis's figures (2023 API models, its own skills)\n")
    print("| thesis claim | figure |\n| --- | --- |")
    for c, f in THESIS:
        print(f"| {c} | {f} |")


if __name__ == "__main__":
    main()
