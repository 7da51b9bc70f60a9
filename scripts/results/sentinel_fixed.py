#!/usr/bin/env python3
"""Renders results/sentinel-pusht-fixed.md: Sentinel on PushT under the fixed-length protocol (issue 18).

Run from the repository root, after recording and evaluating (both resumable scripts):
    bash scripts/sentinel/record_fixed.sh          # rollouts into runs/sentinel-fixed (B = 64)
    bash scripts/sentinel/evaluate_fixed.sh        # results/sentinel-pusht-fixed/{cal,eval,sweep,fpr*.json}
    python3 scripts/results/sentinel_fixed.py
Needs pyarrow for the datasets' episode tables (scripts/test.sh installs it).
"""
import datetime
import json
import os
import sys

from vigil_datasets import read_episodes  # scripts/results/vigil_datasets.py

OUT = "results/sentinel-pusht-fixed"
RUNS = "runs/sentinel-fixed"
SEEDS = [100000, 200000, 300000]
RULES = ["constant", "band", "per-step"]
CUTOFFS = [3, 5, 10, 15, 20, 25, 30, 38]


def load(path, out=OUT):
    with open(os.path.join(out, path)) as f:
        return json.load(f)


def mean_std(values):
    v = [x for x in values if x is not None]
    if not v:
        return None
    m = sum(v) / len(v)
    return m, (sum((x - m) ** 2 for x in v) / len(v)) ** 0.5, len(v)


def cell(ms, digits=3, seeds=len(SEEDS)):
    if ms is None:
        return "-"
    m, s, n = ms
    if n == 1:
        return f"{m:.{digits}f}" + ("" if seeds == 1 else " (n=1)")
    suffix = "" if n == seeds else f" (n={n})"
    return f"{m:.{digits}f} ± {s:.{digits}f}{suffix}"


def pool_rows(prefix, out=OUT, seeds=SEEDS, pool="seed", ood="ood"):
    """Per score: the pool row's metrics of each seed's evaluation file, and the OOD split's.

    `pool` and `ood` name the pool and the out-of-distribution split (`<name>-<seed>`)."""
    by_score = {}
    for seed in seeds:
        path = f"eval/{prefix}-seed-{seed}.json"
        if not os.path.exists(os.path.join(out, path)):
            continue
        report = load(path, out)
        for row in report["results"]:
            entry = by_score.setdefault(row["score"], {"pool": [], "ood": []})
            if row["split"] == f"{pool}-{seed}":
                entry["pool"].append(row["metrics"])
            elif row["split"] == f"{ood}-{seed}":
                entry["ood"].append(row["metrics"])
    return by_score


def sweep_tables(summary, rules, cutoffs):
    """Per threshold rule, a table of the sweep's mean balanced accuracy per score at each cut-off T."""
    lines = []
    for rule in rules:
        rows = [s for s in summary if s["rule"] == rule]
        names = list(dict.fromkeys(s["score"] for s in rows))
        if not names:
            continue
        lines += [f"**{rule}**", "", "| score | " + " | ".join(f"T = {t}" for t in cutoffs) + " |",
                  "|---|" + "---|" * len(cutoffs)]
        for name in names:
            cells = []
            for t in cutoffs:
                hit = [s for s in rows if s["score"] == name and s["cutoff"] == t]
                v = hit[0]["balanced_accuracy"]["mean"] if hit else None
                cells.append("-" if v is None else f"{v:.3f}")
            lines.append(f"| {name} | " + " | ".join(cells) + " |")
        lines.append("")
    return lines


def recordings():
    lines = ["| dataset | episodes | successes | success rate | inference steps | wall time |", "|---|---|---|---|---|---|"]
    timings = {}
    path = os.path.join(RUNS, "timings.txt")
    if os.path.exists(path):
        with open(path) as f:
            for line in f:
                name, _, secs = line.partition(":")
                timings[name.strip()] = secs.strip()
    names = [f"{k}-{s}" for s in SEEDS for k in ("id", "ood")] + [f"cal-{i}" for i in range(10)] + ["id-fresh"]
    total = {"episodes": 0, "steps": 0}
    for name in names:
        d = os.path.join(RUNS, name)
        if not os.path.isdir(d):
            continue
        eps = read_episodes(d)
        n, ok = len(eps), sum(1 for e in eps if e.get("success"))
        steps = sum(e["length"] for e in eps)
        total["episodes"] += n
        total["steps"] += steps
        lines.append(f"| {name} | {n} | {ok} | {100 * ok / n:.1f} % | {steps} | {timings.get(name, '-')} |")
    return lines, total


def main() -> int:
    date = datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d")
    rec, total = recordings()
    lines = [
        "# Sentinel on PushT, fixed-length protocol: every episode runs the full 300 steps",
        "",
        "Regenerate: `bash scripts/sentinel/record_fixed.sh && bash scripts/sentinel/evaluate_fixed.sh && "
        f"python3 scripts/results/sentinel_fixed.py` (date {date}; policy `models/pusht-dp`, trained on T scale "
        "1.0; B = 64 sampled chunks per inference step, DDIM-10; h = 16, k = 8; delta = 0.05; seeds in the "
        "scripts).",
        "",
        "Protocol. `vigil rollout pusht --fixed-length`: no episode stops at success; the label is \"coverage "
        "reached 0.90 at some step of 300\", so successes and failures are scored over the same 38 inference "
        "steps and episode length cannot separate them (the `elapsed-time` control is in every table). In "
        "distribution = `default`, out of distribution = `scale-ood`. Each rollout seed's pool (50 `default` + "
        "50 `scale-ood` episodes) is evaluated with its own calibration set (cal-0, cal-1, cal-2: the first 50 "
        "successes of 80 or 100 fresh in-distribution episodes each); tables give mean ± std over the three seeds. "
        "Positive = failed episode; an episode is flagged when its cumulative score exceeds the threshold at "
        "any inference step (for a time-varying threshold: that step's threshold). Constant thresholds are "
        "calibrated on each episode's maximum cumulative score.",
        "",
        f"Recordings ({total['episodes']} episodes, {total['steps']} inference steps; wall time on 2 cores, "
        "about 2.4 s per episode on a quiet machine, 1 h 5 min for the first 1,430 episodes, 115 min of CPU; "
        "cal-3 ran beside a compile, hence its 398 s; cal-4, cal-5 and cal-7 were recorded again with 100 "
        "episodes when their first 80 held fewer than 50 successes):",
        "",
    ] + rec
    lines += [
        "",
        "## Detection per threshold rule (mean ± std over 3 rollout seeds)",
        "",
        "`before end` = inference steps from the alarm to the episode's last step (episodes have 38); `after progress` = "
        "alarm step minus the failure's last step at which coverage still rose (positive: the alarm came after "
        "the task had stopped progressing). TNR (OOD) is the TNR on out-of-distribution successes alone.",
        "",
        "| score | rule | balanced accuracy | TPR | TNR | AUROC | detection step | before end | after progress | TNR (OOD) |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    best = {}
    for rule in RULES:
        rows = pool_rows(rule)
        for score, e in rows.items():
            p = e["pool"]
            f = lambda k: mean_std([m.get(k) for m in p])
            ood_ok = sum(m["tn"] + m["fp"] for m in e["ood"])
            ood_tn = sum(m["tn"] for m in e["ood"])
            tnr_ood = f"{ood_tn / ood_ok:.2f} ({ood_ok} successes)" if ood_ok else "-"
            ba = f("balanced_accuracy")
            if ba is not None:
                best.setdefault(rule, []).append((ba[0], score))
            lines.append(
                f"| {score} | {rule} | {cell(ba)} | {cell(f('tpr'), 2)} | {cell(f('tnr'), 2)} | {cell(f('auroc'))} | "
                f"{cell(f('detection_time_mean'), 1)} | {cell(f('detection_before_end_mean'), 1)} | "
                f"{cell(f('detection_after_progress_mean'), 1)} | {tnr_ood} |"
            )
    for rule, v in best.items():
        v.sort(reverse=True)
        top = ", ".join(f"`{s}` {b:.3f}" for b, s in v[:3])
        lines.append("")
        lines.append(f"Best under the {rule} threshold: {top}.")

    full, compact = os.path.join(OUT, "sweep", "sweep.json"), os.path.join(OUT, "sweep", "summary.json")
    if os.path.exists(full):
        # sweep.json (3 MB, every pool's row) stays out of git; its summary is committed.
        sweep = load("sweep/sweep.json")
        with open(compact, "w") as f:
            json.dump({"cutoffs": sweep["cutoffs"], "pools": sweep["pools"], "summary": sweep["summary"]}, f)
    if os.path.exists(compact):
        sweep = load("sweep/summary.json")
        lines += [
            "",
            "## Cut-off sweep: only the first T inference steps count",
            "",
            "Calibrated on cal-0 at every T (from the series the calibration file keeps), evaluated on the three "
            "seeds' pools; balanced accuracy, mean over the pools (AUROC in the plots), for each threshold rule. "
            "T = 38 is the whole episode (one calibration set here, three in the table above).",
            "",
        ]
        lines += sweep_tables(sweep["summary"], RULES, CUTOFFS)
        lines += [
            "![balanced accuracy vs T, constant](sentinel-pusht-fixed/sweep/sweep-balanced-accuracy-constant.png)",
            "",
            "![AUROC vs T](sentinel-pusht-fixed/sweep/sweep-auroc.png)",
        ]

    if os.path.exists(os.path.join(OUT, "fpr.json")):
        fpr = load("fpr.json")
        lines += [
            "",
            "## The false-positive guarantee on fresh episodes",
            "",
            f"Ten disjoint calibration sets (cal-0 .. cal-9, {fpr['episodes_per_set']} successes each, from their own "
            f"reset and sampling seeds), each tested on the same {fpr['test_successes']} held-out in-distribution "
            "successes (id-100000, id-200000, id-300000, id-fresh). Theory (split conformal, continuous exchangeable "
            "scores): a set's FPR follows Beta(m + 1 - r, r); 90 % of sets fall in the interval given; the test "
            "set adds binomial noise (sd at delta given). The per-step rule has no episode-level guarantee.",
            "",
            "| score | rule | mean FPR | std | max | sets above delta | theory mean | theory 90 % | binomial sd |",
            "|---|---|---|---|---|---|---|---|---|",
        ]
        extra = load("fpr-final.json")["results"] if os.path.exists(os.path.join(OUT, "fpr-final.json")) else []
        for r in fpr["results"] + [dict(x, rule="constant (final value)") for x in extra]:
            t = r.get("theory")
            th = ("-", "-", "-") if not t else (f"{t['mean']:.3f}", f"[{t['q05']:.3f}, {t['q95']:.3f}]",
                                                 f"{t['binomial_sd_at_delta']:.3f}")
            lines.append(
                f"| {r['score']} | {r['rule']} | {r['mean_fpr']:.3f} | {r['fpr_std']:.3f} | {r['max_fpr']:.3f} | "
                f"{r['above_delta']} of {len(r['sets'])} | {th[0]} | {th[1]} | {th[2]} |"
            )
        if os.path.exists(os.path.join(OUT, "splits.json")):
            sp = load("splits.json")
            lines += ["", "For comparison, the re-drawn-splits check on the same successes (`vigil monitor splits`, "
                      "1,000 splits of one pool; it tests the quantile code, not the guarantee):", "",
                      "| score | rule | mean FPR | SE | conformal expectation |", "|---|---|---|---|---|"]
            for r in sp["results"]:
                c = r["check"]
                lines.append(f"| {r['score']} | {c['rule']} | {c['mean_fpr']:.4f} | {c['mean_fpr_se']:.4f} | "
                             f"{c['conformal_expectation']:.4f} |")

    thesis = pool_rows("thesis-beta")
    if thesis:
        ours = pool_rows("constant")
        lines += [
            "",
            "## The KDE bandwidth: the thesis's literal kernel beside ours",
            "",
            "Ours (the reference code's): sigma = sqrt(lambda_max(cov(pooled))). The thesis's text: "
            "exp(-||x - y||^2 / beta) with beta = sqrt(lambda_max), i.e. sigma = sqrt(beta / 2). Constant "
            "threshold; every other table uses ours.",
            "",
            "| score | bandwidth | balanced accuracy | TPR | TNR | AUROC |",
            "|---|---|---|---|---|---|",
        ]
        for name in ["stac-fkl", "stac-rkl"]:
            for label, rows in [("max-eig (ours)", ours), ("thesis-beta", thesis)]:
                if name not in rows:
                    continue
                p = rows[name]["pool"]
                f = lambda k: mean_std([m.get(k) for m in p])
                lines.append(f"| {name} | {label} | {cell(f('balanced_accuracy'))} | {cell(f('tpr'), 2)} | "
                             f"{cell(f('tnr'), 2)} | {cell(f('auroc'))} |")
    with open(OUT + ".md", "w") as f:
        f.write("\n".join(lines) + "\n")
    print(f"wrote {OUT}.md")
    return 0


if __name__ == "__main__":
    sys.exit(main())
