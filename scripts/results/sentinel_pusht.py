#!/usr/bin/env python3
"""Renders results/sentinel-pusht.md from the outputs of the Sentinel PushT experiment.

Run from the repository root, after recording and evaluating (both resumable scripts):
    bash scripts/sentinel/record_pusht.sh          # rollouts into runs/sentinel-pusht (B = 128)
    bash scripts/sentinel/evaluate_pusht.sh        # results/sentinel-pusht/{calibration,metrics.json,...}
    python3 scripts/results/sentinel_pusht.py
Standard library only.
"""
import datetime
import json
import os
import sys

from vigil_datasets import read_episodes  # scripts/results/vigil_datasets.py

OUT = "results/sentinel-pusht"


def cell(m, digits=3):
    if m is None or m.get("mean") is None:
        return "-"
    return f"{m['mean']:.{digits}f} ± {m['std']:.{digits}f}"


def env_detection(report, score):
    """Mean and std over the pools of the detection time in environment steps (from the per-pool rows,
    for reports written before the summary carried it)."""
    pools = {p["name"] for p in report.get("pools", [])}
    v = [r["metrics"]["detection_time_env_mean"] for r in report["results"]
         if r["score"] == score and r["split"] in pools and r["metrics"].get("detection_time_env_mean") is not None]
    if not v:
        return None
    mean = sum(v) / len(v)
    return {"mean": mean, "std": (sum((x - mean) ** 2 for x in v) / len(v)) ** 0.5}



def calibration_note(directory):
    """A sentence for results evaluated by an older binary: calibration files of format 1 were made
    before issue 18, when every score calibrated on the episode's final cumulative value (today: its
    maximum over the episode)."""
    versions = set()
    for root, _, files in os.walk(directory):
        for name in files:
            if name.endswith(".json"):
                try:
                    with open(os.path.join(root, name)) as f:
                        v = json.load(f).get("format_version")
                except (OSError, ValueError, AttributeError):
                    continue
                if v is not None:
                    versions.add(v)
    if versions and max(versions) < 2:
        return (" **Not rerun:** calibrated and evaluated by the binary of 2026-12-15 (calibration format 1: "
                "thresholds on the episode's final cumulative score, not its maximum as today); its recordings "
                "are not on the machines of later sessions.")
    return ""


def main() -> int:
    with open(os.path.join(OUT, "metrics.json")) as f:
        report = json.load(f)
    runs = os.path.dirname(report["rollouts"][0])
    meta = {}
    for split in ["calibration"] + [os.path.basename(r) for r in report["rollouts"]]:
        if os.path.exists(os.path.join(runs, split, "meta")):
            eps = read_episodes(os.path.join(runs, split))
            meta[split] = {"episodes": len(eps), "successes": sum(1 for e in eps if e.get("success")),
                           "steps": sum(e["length"] for e in eps)}
    batch = None
    run_file = os.path.join(runs, "calibration", "meta", "vigil_run.json")
    if os.path.exists(run_file):
        with open(run_file) as f:
            batch = json.load(f)["options"]["samples"]
    date = datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d")
    lines = [
        "# Sentinel on PushT: STAC against the baselines",
        "",
        f"Regenerate: `bash scripts/sentinel/record_pusht.sh && bash scripts/sentinel/evaluate_pusht.sh && "
        f"python3 scripts/results/sentinel_pusht.py` (date {date}; policy `models/pusht-dp`; "
        f"B = {batch} sampled chunks per inference step, DDIM-10; h = 16, k = 8).",
        "",
        "Setup. In distribution = `default` (the policy's training distribution: T scale 1.0; Sentinel's own "
        "PushT trains on scales U(1.0, 1.3), which our policy never saw); out of distribution = `scale-ood` "
        "(T scaled per axis by U(1.0, 2.0), aspect <= 1.33, as Sentinel). Calibration: the first 50 successful "
        "episodes of 80 in-distribution rollouts (seeds 900000..), delta = 0.05, conformal quantile "
        "ceil((M+1)(1-delta))/M. Test: 50 in-distribution + 50 OOD episodes per rollout seed (reset seeds "
        "100000.., 200000.., 300000..), pooled per seed; the table gives mean ± std over the 3 seeds. "
        "Success = coverage >= 0.90 within 300 steps; positive = failed episode; an episode is flagged when its "
        "cumulative score exceeds the threshold at any inference step; detection step = the first such step.",
        "",
        "| split | episodes | successes | inference steps |",
        "|---|---|---|---|",
    ]
    for split, m in meta.items():
        lines.append(f"| {split} | {m['episodes']} | {m['successes']} | {m['steps']} |")
    lines += [
        "",
        "## Balanced accuracy and the other metrics (mean ± std over 3 rollout seeds)",
        "",
        "| score | balanced accuracy | TPR | TNR | AUROC | detection (inference step) | detection (env step) |",
        "|---|---|---|---|---|---|---|",
    ]
    for m in report["summary_over_pools"]:
        lines.append(f"| {m['score']} | {cell(m['balanced_accuracy'])} | {cell(m['tpr'], 2)} | {cell(m['tnr'], 2)} | "
                     f"{cell(m['auroc'])} | {cell(m['detection_time_mean'], 1)} | "
                     f"{cell(m.get('detection_time_env_mean') or env_detection(report, m['score']), 0)} |")
    recon_path = os.path.join(OUT, "recon.json")
    recon = None
    if os.path.exists(recon_path) and os.path.getsize(recon_path) > 0:
        with open(recon_path) as f:
            recon = json.load(f)
    for m in recon["summary_over_pools"] if recon else []:
        lines.append(f"| {m['score']} (1 seed, 4 chunks per step) | {cell(m['balanced_accuracy'])} | "
                     f"{cell(m['tpr'], 2)} | {cell(m['tnr'], 2)} | {cell(m['auroc'])} | "
                     f"{cell(m['detection_time_mean'], 1)} | "
                     f"{cell(m.get('detection_time_env_mean') or env_detection(recon, m['score']), 0)} |")
    recon_note = calibration_note(os.path.join(OUT, "calibration-recon")) if recon else ""
    if recon_note:
        lines += ["", "The reconstruction rows (`recon`, `temporal-recon`):" + recon_note]
    summ = {m["score"]: m for m in report["summary_over_pools"]}
    ba = lambda name: summ[name]["balanced_accuracy"]["mean"] if name in summ else None
    det = lambda name: summ[name]["detection_time_mean"]["mean"] if name in summ else None
    stac = max((n for n in summ if n.startswith("stac")), key=ba)
    baselines = [n for n in summ if not n.startswith("stac") and n != "elapsed-time"]
    best_base = max(baselines, key=ba) if baselines else None
    lines += [
        "",
        f"Target (STAC >= 0.90 balanced accuracy and above every baseline): best STAC `{stac}` "
        f"{ba(stac):.3f} ({'meets' if ba(stac) >= 0.90 else 'misses'} 0.90); best baseline `{best_base}` "
        f"{ba(best_base):.3f}, so STAC is {'above' if ba(stac) > ba(best_base) else 'not above'} every baseline "
        f"(the differences between the top scores are within one std over seeds).",
    ]
    if "elapsed-time" in summ:
        lines += [
            "",
            f"Read with the `elapsed-time` control (score 1 per inference step, calibrated the same way): it "
            f"reaches {ba('elapsed-time'):.3f}, detecting at inference step {det('elapsed-time'):.1f}, i.e. it "
            f"flags an episode that is still running when 95 % of successes have ended. Failed episodes run to "
            f"the step limit, so end-of-episode classification on this benchmark is nearly free; what a detector "
            f"adds is time: `{stac}` flags failures at step {det(stac):.1f} (environment step ~{8 * det(stac):.0f} "
            f"of 300), {det('elapsed-time') - det(stac):.1f} inference steps before the control. The "
            f"horizon-limited evaluation below removes the length signal.",
        ]
    lines += [
        "",
        "STAC against the baselines (left in the thesis's figure) and against the temporal variants and the "
        "non-distributional ablation (right), with the elapsed-time control:",
        "",
        "![balanced accuracy, baselines](sentinel-pusht/balanced-accuracy-baselines.png)",
        "",
        "![balanced accuracy, temporal variants](sentinel-pusht/balanced-accuracy-temporal.png)",
        "",
        "Per split (TPR on an all-failure split, TNR on an all-success one, are the meaningful rates):",
        "",
        "| score | split | episodes | TPR | TNR | balanced acc. | AUROC |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in report["results"]:
        if r["split"].startswith("seed-"):
            continue
        m = r["metrics"]
        f = lambda v, d=2: "-" if v is None else f"{v:.{d}f}"
        lines.append(f"| {r['score']} | {r['split']} | {m['n_episodes']} | {f(m['tpr'])} | {f(m['tnr'])} | "
                     f"{f(m['balanced_accuracy'], 3)} | {f(m['auroc'], 3)} |")
    abl = []
    for b in (32, 64, 128):
        path = os.path.join(OUT, "ablation-batch", f"b{b}.json")
        if os.path.exists(path):
            with open(path) as f:
                e = json.load(f)
            for m in e["summary_over_pools"]:
                abl.append((b, m))
    if abl:
        lines += [
            "",
            "## Ablation: batch size B (the first B of the 128 recorded chunks of each step)",
            "",
            "| B | score | balanced accuracy | TPR | TNR | AUROC |",
            "|---|---|---|---|---|---|",
        ]
        for b, m in abl:
            lines.append(f"| {b} | {m['score']} | {cell(m['balanced_accuracy'])} | {cell(m['tpr'], 2)} | "
                         f"{cell(m['tnr'], 2)} | {cell(m['auroc'])} |")
    for name, values, title, note in [
        ("k", (8, 4, 2), "execution horizon k (h = 16, B = 64",
         "Each k is its own recording (the policy executes k actions per inference step, so the closed loop "
         "changes), calibrated on its own 50 successes. Commands: `bash scripts/sentinel/record_ablation_k.sh "
         "&& bash scripts/sentinel/evaluate_ablation_k.sh`."),
        ("b", (32, 64, 128, 256), "batch size B on a B = 256 recording (h = 16, k = 8",
         "The shipped policy recorded with 256 sampled chunks per step (`bash scripts/sentinel/record_ablation_b.sh`); "
         "each B uses the first B chunks of every step, calibration included "
         "(`bash scripts/sentinel/evaluate_ablation_b.sh`)."),
        ("h", (8, 12, 16), "prediction horizon h (k = 4, B = 64",
         "h = 8 and h = 12 are their own policies, trained with the shipped policy's recipe "
         "(`bash scripts/sentinel/train_ablation_h.sh`: same demonstrations, steps, seed and learning rate); "
         "h = 16 is the shipped policy's k = 4 recording. Consecutive chunks overlap in h - k = 4, 8 and 12 "
         "actions. Each is calibrated on its own 50 successes. Commands: `bash scripts/sentinel/train_ablation_h.sh "
         "&& bash scripts/sentinel/record_ablation_h.sh && bash scripts/sentinel/evaluate_ablation_h.sh`."),
    ]:
        rows = []
        reports = {}
        for value in values:
            path = os.path.join(OUT, f"ablation-{name}", f"{name}{value}.json")
            if os.path.exists(path):
                with open(path) as f:
                    e = json.load(f)
                reports[value] = e
                for m in e["summary_over_pools"]:
                    rows.append((value, m))
        if not rows:
            continue
        rates = []
        for value, e in reports.items():
            for split in ("id-100000", "ood-100000"):
                r = next((r for r in e["results"] if r["split"] == split), None)
                if r is not None:
                    m = r["metrics"]
                    rates.append(f"{name} = {value} {split.split('-')[0]} "
                                 f"{1 - (m['tp'] + m['fn']) / m['n_episodes']:.0%}")
        lines += [
            "",
            f"## Ablation: {title}, one rollout seed: seeds 100000.., in distribution + OOD)",
            "",
            note + calibration_note(os.path.join(OUT, f"ablation-{name}")),
            "",
            "Policy success in the test splits (the detectors' task differs with it): " + ", ".join(rates) + ".",
            "",
            f"| {name} | score | balanced accuracy | TPR | TNR | AUROC | detection (inference step) | detection (env step) |",
            "|---|---|---|---|---|---|---|---|",
        ]
        for value, m in rows:
            v = lambda key, d: "-" if m[key]["mean"] is None else f"{m[key]['mean']:.{d}f}"
            lines.append(f"| {value} | {m['score']} | {v('balanced_accuracy', 3)} | {v('tpr', 2)} | {v('tnr', 2)} | "
                         f"{v('auroc', 3)} | {v('detection_time_mean', 1)} | "
                         f"{cell(m.get('detection_time_env_mean') or env_detection(reports[value], m['score']), 0)} |")
    tp_path = os.path.join(OUT, "task-progress.json")
    if os.path.exists(tp_path):
        with open(tp_path) as f:
            tp = json.load(f)
        lines += [
            "",
            "## Task-progression failures: the `goal-shift` split (issue 5)",
            "",
            "The goal moves 80-140 px and turns by U(pi/2, 3pi/2); the frames show it, the policy's keypoint "
            "observation does not, so the policy confidently pushes the block to the usual goal and fails. The "
            "detectors calibrated above (B = 128) are tested on 3 seeds x 50 `goal-shift` episodes; "
            "TNR is not defined on a split without successes. Commands: `bash scripts/sentinel/record_pusht.sh "
            "&& bash scripts/sentinel/evaluate_task_progress.sh`. The VLM rows need a reachable VLM "
            "(`--vlm openai|anthropic ...`); none is reachable from the machines these results come from, so "
            "there are none.",
            "",
            "| score | TPR (mean ± std over seeds) | detection (inference step) | detection (env step) |",
            "|---|---|---|---|",
        ]
        for m in tp["summary_over_pools"]:
            lines.append(f"| {m['score']} | {cell(m['tpr'], 2)} | {cell(m['detection_time_mean'], 1)} | "
                         f"{cell(m.get('detection_time_env_mean') or env_detection(tp, m['score']), 0)} |")
    hz = sorted(int(f[len("horizon-"):-len(".json")]) for f in os.listdir(OUT)
                if f.startswith("horizon-") and f.endswith(".json"))
    for t in hz:
        with open(os.path.join(OUT, f"horizon-{t}.json")) as f:
            e = json.load(f)
        lines += [
            "",
            f"## Horizon-limited evaluation: only the first {t} inference steps ({8 * t} environment steps) count",
            "",
            "Beyond the thesis. Failed PushT episodes run to the 300-step limit (38 inference steps) while "
            "successes stop early, so at the end of an episode any growing cumulative score separates them by "
            "length alone: the `elapsed-time` control (score 1 per step) reaches the accuracy above. Here every "
            f"episode, calibration included, is cut after {t} inference steps, which many successes outlive; "
            "the control then has no power and what is left is each score's rate. Command: "
            f"`bash scripts/sentinel/evaluate_horizon.sh {t}`.",
            "",
            "| score | balanced accuracy | TPR | TNR | AUROC | detection step |",
            "|---|---|---|---|---|---|",
        ]
        for m in e["summary_over_pools"]:
            lines.append(f"| {m['score']} | {cell(m['balanced_accuracy'])} | {cell(m['tpr'], 2)} | "
                         f"{cell(m['tnr'], 2)} | {cell(m['auroc'])} | {cell(m['detection_time_mean'], 1)} |")
    splits_path = os.path.join(OUT, "splits.json")
    if os.path.exists(splits_path):
        with open(splits_path) as f:
            sp = json.load(f)
        first = sp["results"][0]["check"]
        lines += [
            "",
            "## The false-positive guarantee on real rollouts",
            "",
            f"All {first['episodes']} successful in-distribution episodes (calibration + the three test seeds) "
            f"re-split {first['splits']} times into M = {first['calibration_episodes']} calibration and "
            f"{first['episodes'] - first['calibration_episodes']} test episodes; mean false-positive rate on the "
            f"test part (`vigil monitor splits`). With exchangeable episodes the conformal rule's expectation is "
            f"{first['conformal_expectation']:.4f} <= delta = {first['delta']}.",
            "",
            "| score | rule | mean FPR ± SE | within delta + 3 SE |",
            "|---|---|---|---|",
        ]
        for r in sp["results"]:
            c = r["check"]
            lines.append(f"| {r['score']} | {c['rule']} | {c['mean_fpr']:.4f} ± {c['mean_fpr_se']:.4f} | "
                         f"{'yes' if c['within_bound'] else 'no'} |")
    lines += [
        "",
        "## Cumulative scores: failures grow faster",
        "",
        "![stac-mmd](sentinel-pusht/cumulative-stac-mmd.png)",
        "",
        "![ROC](sentinel-pusht/roc.png)",
        "",
    ]
    notes_path = os.path.join(OUT, "notes.md")
    if os.path.exists(notes_path):
        with open(notes_path) as f:
            lines += [f.read()]
    with open(OUT + ".md", "w") as f:
        f.write("\n".join(lines) + "\n")
    print(f"wrote {OUT}.md", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
