#!/usr/bin/env python3
"""Renders results/sentinel-pusht-thesis.md: Sentinel on PushT on the thesis's setup (issue 18, section 2).

Run from the repository root, after recording and evaluating (both resumable scripts):
    bash scripts/sentinel/record_thesis.sh              # runs/sentinel-thesis (B = 256, scale-id policy)
    PART=sampler bash scripts/sentinel/record_thesis.sh # optional: DDPM-100 vs DDIM-10 at B = 64
    bash scripts/sentinel/evaluate_thesis.sh            # results/sentinel-pusht-thesis/{cal,eval,sweep}
    PART=extra SEEDS=100000 bash scripts/sentinel/record_thesis.sh   # optional: goal-shift + more OOD,
    bash scripts/sentinel/evaluate_extra.sh             #   results/sentinel-pusht-thesis/extra
    python3 scripts/results/sentinel_thesis.py
Needs pyarrow for the datasets' episode tables (scripts/test.sh installs it).
"""
import datetime
import json
import os
import sys

import intervals  # scripts/results/intervals.py
from sentinel_fixed import cell, load, mean_std, pool_rows, sweep_tables  # scripts/results/sentinel_fixed.py
from vigil_datasets import read_episodes  # scripts/results/vigil_datasets.py

OUT = "results/sentinel-pusht-thesis"
RUNS = "runs/sentinel-thesis"
POLICY = "models/pusht-dp-scale-id"
SEEDS = [100000, 200000, 300000]
RULES = ["constant", "band"]
CUTOFFS = [3, 5, 10, 15, 20, 25, 30, 38]


def wilson(k, n):
    """The 95 % Wilson interval of k successes in n trials, in percent."""
    lo, hi = intervals.wilson(k, n)
    return (100 * lo, 100 * hi)


def recordings():
    """The recordings' table, and per variation the pooled successes of the B = 256 sets.

    Each dataset's size, successes and timing are cached in `OUT/recordings.json`, so the table keeps
    the datasets that were recorded on another machine (the datasets themselves are not committed)."""
    timings = {}
    path = os.path.join(RUNS, "timings.txt")
    if os.path.exists(path):
        with open(path) as f:
            for line in f:
                name, _, secs = line.partition(":")
                timings[name.strip()] = secs.strip()
    cache_path = os.path.join(OUT, "recordings.json")
    cache = load("recordings.json", OUT) if os.path.exists(cache_path) else {}
    lines = ["| dataset | variation | B | sampler | episodes | successes | success rate [95 %] | wall time |",
             "|---|---|---|---|---|---|---|---|"]
    pooled = {}
    names = [f"{k}-{s}" for s in SEEDS for k in ("cal", "id", "ood", "ood-more")] + ["goal-shift-100000"]
    names += [f"{p}-{k}-100000" for p in ("ddim64", "ddpm") for k in ("cal", "id", "ood")]
    for name in names:
        d = os.path.join(RUNS, name)
        if os.path.isdir(d):
            eps = read_episodes(d)
            cache[name] = {"episodes": len(eps), "successes": sum(1 for e in eps if e.get("success")),
                           # the first recording's timing is kept (a re-recording may share the cores)
                           "wall": cache.get(name, {}).get("wall") or timings.get(name, "-")}
        if name not in cache:
            continue
        n, ok = cache[name]["episodes"], cache[name]["successes"]
        kind = name.split("-")[0] if name.startswith(("ddim64", "ddpm")) else ""
        base = name[len(kind) + 1:] if kind else name
        variation = {"cal": "scale-id", "id": "scale-id", "ood": "scale-ood", "goal": "goal-shift"}[base.split("-")[0]]
        batch, sampler = (64, "DDPM-100" if kind == "ddpm" else "DDIM-10") if kind else (256, "DDIM-10")
        lo, hi = wilson(ok, n)
        lines.append(f"| {name} | {variation} | {batch} | {sampler} | {n} | {ok} | {100 * ok / n:.1f} % "
                     f"[{lo:.1f}, {hi:.1f}] | {cache[name]['wall']} |")
        if not kind:
            tot = pooled.setdefault(variation, [0, 0])
            tot[0] += ok
            tot[1] += n
    with open(cache_path + ".tmp", "w") as f:
        json.dump(cache, f, indent=1)
    os.replace(cache_path + ".tmp", cache_path)
    return lines, pooled


def detection_table(prefixes, seeds, pool="seed", ood="ood", out=OUT):
    lines = ["| score | rule | balanced accuracy | TPR | TNR | AUROC | detection step | before end | TNR (OOD) |",
             "|---|---|---|---|---|---|---|---|---|"]
    best = {}
    for label, prefix in prefixes:
        # (`ood` may name the split through its prefix: the sampler sets' splits are `<prefix>-ood-<seed>`)
        rows = pool_rows(prefix, out, seeds, pool, ood.format(prefix=prefix))
        more = pool_rows(prefix, out, seeds, pool, "ood-more") if ood == "ood" else {}
        for score, e in rows.items():
            p = e["pool"]
            if not p:
                continue
            f = lambda k: mean_std([m.get(k) for m in p])
            splits = e["ood"] + more.get(score, {}).get("ood", [])
            ood_ok = sum(m["tn"] + m["fp"] for m in splits)
            ood_tn = sum(m["tn"] for m in splits)
            tnr_ood = f"{ood_tn / ood_ok:.2f} ({ood_ok} successes)" if ood_ok else "-"
            ba = f("balanced_accuracy")
            if ba is not None:
                best.setdefault(label, []).append((ba[0], score))
            n = len(seeds)
            lines.append(
                f"| {score} | {label} | {cell(ba, 3, n)} | {cell(f('tpr'), 2, n)} | {cell(f('tnr'), 2, n)} | "
                f"{cell(f('auroc'), 3, n)} | {cell(f('detection_time_mean'), 1, n)} | "
                f"{cell(f('detection_before_end_mean'), 1, n)} | {tnr_ood} |"
            )
    return lines, best


def extra_sections():
    """The PART=extra evaluation of seed 100000 (scripts/sentinel/evaluate_extra.sh), when it exists."""
    extra = os.path.join(OUT, "extra")
    if not os.path.exists(os.path.join(extra, "eval/constant-seed-100000.json")):
        return []
    lines = []
    new = load("eval/constant-seed-100000.json", extra)
    old = load("eval/constant-seed-100000.json", OUT)
    key = lambda rows: {(r["score"], r["split"]): r["metrics"] for r in rows["results"]
                        if r["split"] in ("id-100000", "ood-100000")}
    a, b = key(new), key(old)
    same = [k for k in a if k in b and a[k] == b[k]]
    lines += ["", "## Seed 100000 again, with the extra recordings (`scripts/sentinel/evaluate_extra.sh`)", "",
              "Seed 100000's calibration, in- and out-of-distribution sets re-recorded with the same seeds "
              "on a fresh machine, beside `goal-shift-100000` and `ood-more-100000` "
              f"(`SEEDS=100000 bash scripts/sentinel/record_thesis.sh && PART=extra SEEDS=100000 bash "
              f"scripts/sentinel/record_thesis.sh`). Reproduction: {len(same)} of the {len(b)} (score, split) "
              "rows of `id-100000` and `ood-100000` equal the committed three-seed evaluation's exactly"
              + (" (the recordings are the same)." if len(same) == len(b) == len(a) else
                 f"; the others differ ({sorted(set(b) - set(same))[:4]} ...).")]
    goal, _ = detection_table([("constant", "constant")], [100000], pool="goal", ood="goal-shift",
                              out=extra)
    lines += ["", "### Task-progression failures: in distribution + `goal-shift` (seed 100000, constant threshold)",
              "", "STAC and the baselines alone: no VLM is reachable from this machine, so the VLM and STAC + VLM "
              "rows of the thesis's table are not measured here (`vigil rollout pusht --vlm ...` runs them where "
              "one is). Every `goal-shift` episode fails (the goal moves where the policy cannot see it), so the "
              "TPR is the share of those failures each score flags and the TNR is that of `id-100000`; "
              "TNR (OOD) would be the TNR on `goal-shift` successes.", ""] + goal
    per_score = {}
    for r in new["results"]:
        if r["split"] not in ("ood-100000", "ood-more-100000"):
            continue
        m = r["metrics"]
        t = per_score.setdefault(r["score"], [0, 0, 0, 0])
        t[0] += m["tn"]
        t[1] += m["tn"] + m["fp"]
        t[2] += m["tp"]
        t[3] += m["tp"] + m["fn"]
    if per_score:
        lines += ["", "### Out-of-distribution episodes alone: `ood-100000` + `ood-more-100000` (100 episodes)", "",
                  "Do the scores tell out-of-distribution successes from out-of-distribution failures, or do they "
                  "flag every OOD episode? TNR on the OOD successes, TPR on the OOD failures, 95 % Wilson "
                  "intervals.", "", "| score | TNR on OOD successes | TPR on OOD failures |", "|---|---|---|"]
        for score, (tn, ok, tp, bad) in per_score.items():
            cells = []
            for k, n in [(tn, ok), (tp, bad)]:
                if n:
                    lo, hi = wilson(k, n)
                    cells.append(f"{k} / {n} = {k / n:.2f} [{lo / 100:.2f}, {hi / 100:.2f}]")
                else:
                    cells.append("-")
            lines.append(f"| {score} | {cells[0]} | {cells[1]} |")
    return lines


def balanced_accuracy_se(m):
    """Balanced accuracy of one pool's confusion counts and its binomial standard error."""
    pos, neg = m["tp"] + m["fn"], m["tn"] + m["fp"]
    if not pos or not neg:
        return None
    tpr, tnr = m["tp"] / pos, m["tn"] / neg
    se = 0.5 * (tpr * (1 - tpr) / pos + tnr * (1 - tnr) / neg) ** 0.5
    return (tpr + tnr) / 2, se


def sampler_comparison():
    """Does STAC's accuracy depend on the sampler? The difference of balanced accuracies, DDPM-100 minus
    DDIM-10, against its standard error (the two pools are disjoint episodes), and the cost per episode."""
    rows = {p: pool_rows(p, OUT, [100000]) for p in ("ddim64", "ddpm")}
    lines = ["| score | DDIM-10 | DDPM-100 | DDPM - DDIM | z |", "|---|---|---|---|---|"]
    verdict = []
    for score in rows["ddim64"]:
        a, b = rows["ddim64"][score]["pool"], rows["ddpm"].get(score, {}).get("pool", [])
        if not a or not b:
            continue
        ea, eb = balanced_accuracy_se(a[0]), balanced_accuracy_se(b[0])
        if ea is None or eb is None:
            continue
        diff, se = eb[0] - ea[0], (ea[1] ** 2 + eb[1] ** 2) ** 0.5
        if se == 0:
            lines.append(f"| {score} | {ea[0]:.3f} | {eb[0]:.3f} | {diff:+.3f} | - |")
            continue
        z = diff / se
        lines.append(f"| {score} | {ea[0]:.3f} ± {ea[1]:.3f} | {eb[0]:.3f} ± {eb[1]:.3f} | {diff:+.3f} | {z:+.1f} |")
        if score.startswith("stac-"):
            verdict.append((score, diff, z, se))
    text = ("Balanced accuracy ± its binomial standard error, from each pool's confusion counts (id + ood of "
            "seed 100000).")
    if verdict:
        big = [v for v in verdict if abs(v[2]) >= 2]
        if big:
            text += (" STAC's accuracy **depends on the sampler** here: "
                     + ", ".join(f"{s} {d:+.3f} (z = {z:+.1f})" for s, d, z, _ in big)
                     + " differ by two standard errors or more.")
        else:
            text += (" STAC's accuracy **does not measurably depend on the sampler** here: every STAC score "
                     "differs by less than two standard errors ("
                     + ", ".join(f"{s} {d:+.3f}, z = {z:+.1f}" for s, d, z, _ in verdict) + "); at this "
                     f"size a difference below about {2 * max(v[3] for v in verdict):.2f} cannot be seen.")
    cache = load("recordings.json", OUT) if os.path.exists(os.path.join(OUT, "recordings.json")) else {}
    secs = {}
    for prefix in ("ddim64", "ddpm"):
        tot_s, tot_n = 0, 0
        for k in ("cal", "id", "ood"):
            c = cache.get(f"{prefix}-{k}-100000")
            wall = str(c.get("wall", "-")) if c else "-"
            if not c or " s wall" not in wall:
                break
            tot_s += int(wall.split(" s wall")[0])
            tot_n += c["episodes"]
        else:
            secs[prefix] = tot_s / tot_n
    rates = []
    for prefix, label in (("ddim64", "DDIM-10"), ("ddpm", "DDPM-100")):
        sets = [cache.get(f"{prefix}-{k}-100000") for k in ("cal", "id")]
        if all(sets):
            k, n = sum(c["successes"] for c in sets), sum(c["episodes"] for c in sets)
            lo, hi = wilson(k, n)
            rates.append(f"{label} {k} / {n} = {100 * k / n:.1f} % [{lo:.1f}, {hi:.1f}]")
    if len(rates) == 2:
        text += (" The sampler changes the policy too: in distribution (`cal` + `id`, the same reset seeds) it "
                 "succeeds " + " against ".join(rates[::-1]) + " (130 episodes each, fewer than the 200 "
                 "behind our policy success figures: an indication), so the two detectors face different failure "
                 "sets.")
    if len(secs) == 2:
        text += (f" Cost: {secs['ddpm']:.1f} s of wall time per 300-step episode under DDPM-100 against "
                 f"{secs['ddim64']:.1f} s under DDIM-10 ({secs['ddpm'] / secs['ddim64']:.1f}x), 2 cores, B = 64.")
    return [text, ""] + lines


def main() -> int:
    date = datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d")
    seeds = [s for s in SEEDS if os.path.exists(os.path.join(OUT, f"eval/constant-seed-{s}.json"))]
    if not seeds:
        print(f"no evaluation in {OUT}/eval: run scripts/sentinel/evaluate_thesis.sh first", file=sys.stderr)
        return 1
    n_seeds = f"{len(seeds)} rollout seed{'s' if len(seeds) > 1 else ''} ({', '.join(map(str, seeds))})"
    rec, pooled = recordings()
    rates = ", ".join(f"`{v}` {k} / {n} = {100 * k / n:.1f} % [{wilson(k, n)[0]:.1f}, {wilson(k, n)[1]:.1f}]"
                      for v, (k, n) in pooled.items())
    lines = [
        "# Sentinel on PushT, the thesis's setup: a policy trained on T scale U(1.0, 1.3), B = 256, fixed length",
        "",
        "Regenerate: `bash scripts/sentinel/record_thesis.sh && PART=sampler bash scripts/sentinel/record_thesis.sh "
        "&& bash scripts/sentinel/evaluate_thesis.sh && python3 scripts/results/sentinel_thesis.py` "
        "(the extra sets: see their section) "
        f"(date {date}; policy `{POLICY}`; seeds in the scripts; delta = 0.05; h = 16, k = 8).",
        "",
        "Setup (thesis ch. 2 / app. A): in distribution = `scale-id` (the T scaled by U(1.0, 1.3), the policy's "
        "training distribution), erratic failures out of distribution = `scale-ood` (per-axis scale U(1.0, 2.0)), "
        "task-progression failures = `goal-shift` (the goal moves; the keypoint policy cannot see it). "
        "B = 256 sampled chunks per inference step, DDIM-10 (the DDPM-100 split is below). Fixed length: every "
        "episode runs 300 steps and is labelled by \"coverage reached 0.90 at some step\", so length cannot "
        "separate successes from failures (the `elapsed-time` control is in every table). Each rollout seed "
        "has its own calibration set (the first 50 successes of 80 fresh `scale-id` episodes); tables give "
        f"mean ± std over {n_seeds}. Positive = failed episode; flagged when the cumulative score exceeds "
        "the threshold at any inference step.",
        "",
        f"The policy's success on these recordings (B = 256 sets pooled): {rates}.",
        "",
    ] + rec
    det, best = detection_table([(r, r) for r in RULES] + [("constant", "model-based")], seeds)
    lines += ["", f"## Erratic failures: in distribution + `scale-ood` (mean ± std over {n_seeds})", "",
              "`before end` = inference steps from the alarm to the episode's last (38 in all). TNR (OOD) is the "
              "TNR on out-of-distribution successes alone.", ""] + det
    for rule, v in best.items():
        v.sort(reverse=True)
        top = ", ".join(f"`{s}` {b:.3f}" for b, s in v[:4])
        above = [s for b, s in v if b > 0.90]
        lines += ["", f"Under the {rule} threshold the best are {top}; above 0.90: "
                  + (", ".join(f"`{s}`" for s in above) if above else "none") + "."]
    lines += ["", "The thesis's claim (its PushT detection figure, `fig:sentinel-pusht-result`): STAC is the only "
              "detector above 0.90 balanced accuracy on PushT. The thesis's episodes end at success (as in the "
              "reference code), so there length may help every cumulative score; it samples with DDPM-100."]

    lines += extra_sections()

    batch_rows = []
    for b in [32, 64, 128, 256]:
        prefix = "constant" if b == 256 else f"batch-{b}"
        rows = pool_rows(prefix, OUT, seeds)
        n = len(seeds)
        for name in ["stac-mmd", "stac-fkl", "stac-rkl"]:
            if name in rows:
                p = rows[name]["pool"]
                f = lambda k: mean_std([m.get(k) for m in p])
                batch_rows.append(f"| {name} | {b} | {cell(f('balanced_accuracy'), 3, n)} | "
                                  f"{cell(f('tpr'), 2, n)} | {cell(f('tnr'), 2, n)} | {cell(f('auroc'), 3, n)} |")
    if batch_rows:
        lines += ["", "## Batch size: STAC with the first B of the 256 recorded chunks (constant threshold)", "",
                  "| score | B | balanced accuracy | TPR | TNR | AUROC |", "|---|---|---|---|---|---|"] + sorted(
                      batch_rows, key=lambda r: (r.split("|")[1], int(r.split("|")[2])))

    full, compact = os.path.join(OUT, "sweep", "sweep.json"), os.path.join(OUT, "sweep", "summary.json")
    if os.path.exists(full):
        sweep = load("sweep/sweep.json", OUT)
        with open(compact, "w") as f:
            json.dump({"cutoffs": sweep["cutoffs"], "pools": sweep["pools"], "summary": sweep["summary"]}, f)
    if os.path.exists(compact):
        summary = load("sweep/summary.json", OUT)["summary"]
        lines += ["", "## Cut-off sweep: only the first T inference steps count", "",
                  f"Calibrated on cal-100000 at every T, evaluated on the erratic pools of {n_seeds}; balanced "
                  "accuracy, mean over the pools.", ""]
        lines += sweep_tables(summary, RULES, CUTOFFS)
        lines += ["![balanced accuracy vs T](sentinel-pusht-thesis/sweep/sweep-balanced-accuracy-constant.png)"]

    sampler = [(label, prefix) for label, prefix in [("DDIM-10, B = 64", "ddim64"), ("DDPM-100, B = 64", "ddpm")]
               if os.path.exists(os.path.join(OUT, f"eval/{prefix}-seed-100000.json"))]
    if sampler:
        det, _ = detection_table(sampler, [100000], ood="{prefix}-ood")
        lines += ["", "## The sampler: DDPM-100 beside DDIM-10 (seed 100000, B = 64, constant threshold)", "",
                  "Same reset and sampling seeds, the same policy; only the sampler differs, so the episodes "
                  "(and which of them succeed) differ too. Each sampler has its own calibration (the first 50 "
                  "successes of its `cal` set).", ""] + det
        if len(sampler) == 2:
            lines += ["", *sampler_comparison()]
    with open(OUT + ".md", "w") as f:
        f.write("\n".join(lines) + "\n")
    print(f"wrote {OUT}.md")
    return 0


if __name__ == "__main__":
    sys.exit(main())
