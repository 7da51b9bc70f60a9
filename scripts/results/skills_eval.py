#!/usr/bin/env python3
"""Writes results/skills.md from the JSON of `vigil skills eval --json`.

Usage: python3 scripts/results/skills_eval.py EVAL.json --command "..." [--date YYYY-MM-DD] [--note TEXT]
"""
import json

from report import header, parse_args

TARGET = {"pick": 0.90, "place": 0.85, "pull": 0.80, "push": 0.85}
THESIS = {"pick": "99 %", "place": "90 %", "pull": "86 %", "push": "97 %"}
THESIS_OOD = {"pick": 0.10, "place": 0.12, "pull": 0.10, "push": 0.06}


def pct(x):
    return "-" if x is None else f"{100 * x:.1f} %"


def rate(r):
    return f"{100 * r['rate']:.1f} % [{100 * r['ci95_low']:.1f}, {100 * r['ci95_high']:.1f}] ({r['successes']}/{r['trials']})"


def main() -> None:
    a = parse_args("eval_json", "the output of `vigil skills eval --json`")
    d = json.load(open(a.eval_json))
    cfg = d["config"]
    header("Skill library evaluation (issue 14, section 3)",
           f"Command: `{a.command}` (release build). Seed {cfg['seed']}, {cfg['scenes']} fresh feasible scenes per skill. "
           f"Date: {a.date}. JSON: `results/skills.json`.", a.note)
    print("| skill | actor success (one try, mean action) [95 % CI] | target | thesis | random action | heuristic proposal | scenes sampled |")
    print("|---|---|---|---|---|---|---|")
    for s in d["skills"]:
        k = s["skill"]
        ok = "met" if s["actor"]["ci95_low"] >= TARGET[k] else ("point met" if s["actor"]["rate"] >= TARGET[k] else "**not met**")
        print(f"| {k} | {rate(s['actor'])} | >= {100 * TARGET[k]:.0f} % ({ok}) | {THESIS[k]} | {rate(s['random'])} | {rate(s['heuristic'])} | {s['scenes_sampled']} |")
    print("\n| skill | Q precision | Q recall | Q accuracy (held-out tuples) | dynamics: position error (median) | yaw error (median) | over |")
    print("|---|---|---|---|---|---|---|")
    for s in d["skills"]:
        q = s.get("q")
        pos = s.get("dynamics_position_error_m")
        yaw = s.get("dynamics_yaw_error_deg")
        print(f"| {s['skill']} | {pct(q and q['precision'])} | {pct(q and q['recall'])} | {pct(q and q['accuracy'])} ({q['tuples'] if q else '-'}) "
              f"| {'-' if pos is None else f'{1000 * pos:.1f} mm'} | {'-' if yaw is None else f'{yaw:.2f} deg'} | {s['dynamics_n']} |")
    print("\nTargets: Q precision / recall >= 90 %; dynamics <= 1 cm / <= 5 deg.\n")
    print("Q per proposal of the held-out tuples (precision / recall, success share, tuples). The thesis validated on uniform "
          "draws (upsampled successes aside); local draws sit on the decision boundary, the hardest part.\n")
    print("| skill | uniform | object-relative | local |")
    print("|---|---|---|---|")
    for s in d["skills"]:
        by = s.get("q_by_proposal") or {}
        cells = []
        for name in ("uniform", "object", "local"):
            q = by.get(name)
            cells.append("-" if not q else f"{pct(q['precision'])} / {pct(q['recall'])} ({pct(q['success_share'])}, {q['tuples']})")
        print(f"| {s['skill']} | " + " | ".join(cells) + " |")
    print("\nWhere the actor looks: the ensemble's mean Q at the actor's actions against the success they get, and the failure kinds of its failed tries.\n")
    print("| skill | mean Q at the actor's action | actor success | failures of the actor | label flips of the heuristic action at sigma 0.002 / 0.01 / 0.05 |")
    print("|---|---|---|---|---|")
    for s in d["skills"]:
        fails = sorted((s.get("actor_failures") or {}).items(), key=lambda kv: -kv[1])
        flips = s.get("label_flips") or {}
        fl = " / ".join(rate(flips[k]) for k in sorted(flips, key=float)) or "-"
        print(f"| {s['skill']} | {pct(s.get('actor_q_mean'))} | {pct(s['actor']['rate'])} | {', '.join(f'{k} {v}' for k, v in fails) or '-'} | {fl} |")
    print("\nLabel flips: the share of the feasible scenes in which the simulator's label of the one heuristic (object-relative) action "
          "differs from that of the same action moved by N(0, sigma^2) per normalised dimension; a landscape this rough bounds how "
          "sharp a Q of this state can be.")
    print()
    print("| skill | OOD threshold (ensemble variance, 5 % false flags on valid) | invalid inputs flagged | valid / invalid inputs | thesis threshold | mean Q valid / invalid | invalid with Q > 0.5 |")
    print("|---|---|---|---|---|---|---|")
    for s in d["skills"]:
        o = s.get("ood")
        if o:
            print(f"| {s['skill']} | {o['threshold_var']:.5f} | {pct(o['invalid_flagged'])} | {o['valid']} / {o['invalid']} | {THESIS_OOD[s['skill']]} "
                  f"| {pct(o.get('valid_q_mean'))} / {pct(o.get('invalid_q_mean'))} | {pct(o.get('invalid_q_above_half'))} |")
    print("\nHistograms: `results/skills/ood-<skill>.png`.")


if __name__ == "__main__":
    main()
