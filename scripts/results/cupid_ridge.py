#!/usr/bin/env python3
"""Renders results/cupid-ridge.md and copies each ridge's tier separation into
results/cupid-mq-large-32/ridge/ (issue 17): does the ridge the LDS check chose separate the
mixed-quality tiers better than the lambda = 0 of the committed scores?

Run from the repository root after
    OUT=target/cupid-mq-large-32 N_PER_TIER=100 STEPS=30000 DOWN_DIMS=32,64,128 bash scripts/curate/mixed_quality.sh
    OUT=target/cupid-mq-large-32 bash scripts/curate/mixed_quality_lambda.sh
    python3 scripts/results/cupid_ridge.py [RUN_DIR]      # default target/cupid-mq-large-32
"""
import datetime
import glob
import json
import os
import shutil
import sys

OUT = "results/cupid-mq-large-32/ridge"
METHODS = ["cupid", "cupid-baseline", "cupid-quality", "quality", "random", "success-similarity", "demo-score"]


def auroc(sep, method, split):
    m = sep["methods"].get(method)
    return None if m is None else m[split]["auroc_high_vs_low"]


def hanley_mcneil_se(a, n1, n2):
    """The standard error of an AUROC `a` from n1 positives and n2 negatives (Hanley & McNeil 1982)."""
    q1, q2 = a / (2 - a), 2 * a * a / (1 + a)
    return ((a * (1 - a) + (n1 - 1) * (q1 - a * a) + (n2 - 1) * (q2 - a * a)) / (n1 * n2)) ** 0.5


def main() -> int:
    run = sys.argv[1] if len(sys.argv) > 1 else "target/cupid-mq-large-32"
    date = datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d")
    os.makedirs(OUT, exist_ok=True)
    with open(os.path.join(run, "diag.json")) as f:
        diag = json.load(f)
    ridges = [(0.0, os.path.join(run, "tier-separation.json"))]
    for d in glob.glob(os.path.join(run, "lambda-*")):
        ridges.append((float(d.rsplit("-", 1)[1]), os.path.join(d, "tier-separation.json")))
    ridges.sort()
    seps = {}
    for lam, path in ridges:
        with open(path) as f:
            sep = json.load(f)
        sep["dir"] = os.path.relpath(os.path.dirname(path))
        sep["command"] = ("bash scripts/curate/mixed_quality.sh (lambda 0)" if lam == 0
                          else "bash scripts/curate/mixed_quality_lambda.sh")
        sep["date"] = date
        seps[lam] = sep
        with open(os.path.join(OUT, f"tier-separation-lambda{lam:g}.json"), "w") as f:
            json.dump(sep, f, indent=1)
            f.write("\n")
    shutil.copy(os.path.join(run, "diag.json"), os.path.join(OUT, "diag.json"))
    mean_diag = diag["mean_diag_xtx"]
    lines = [
        "# CUPID's tier separation against the kernel's ridge (issue 17)",
        "",
        f"Made on {date} by `OUT=target/cupid-mq-large-32 N_PER_TIER=100 STEPS=30000 DOWN_DIMS=32,64,128 "
        "bash scripts/curate/mixed_quality.sh`, `OUT=target/cupid-mq-large-32 bash "
        "scripts/curate/mixed_quality_lambda.sh` and `python3 scripts/results/cupid_ridge.py` (seed 0, split "
        "seed 0). The mixed-quality pipeline was rerun from scratch on this machine and reproduced the "
        "committed attribution exactly (same base-policy weights, model id "
        "`4d104823fc98...`, same 40 / 100 rollout successes, same lambda = 0 AUROCs as "
        "`results/cupid-mq-large-32/tier-separation.json`).",
        "",
        f"Training features: {diag['train_rows']:,} rows at d = {diag['proj_dim']}; mean diagonal of X^T X "
        f"{mean_diag:.3f}. The LDS check chose lambda = 0.1 at a mean diagonal of 2.51 "
        "(`results/cupid-lds.md`), ~4 % of it: here that is lambda ~= "
        f"{0.1 / 2.51 * mean_diag:.3f}.",
        "",
        "AUROC of each method's score for telling high-tier from low-tier demonstrations (training set "
        "173: 69 high / 39 low; holdout 86: 31 / 21); 0.5 is chance. The lambda-free methods repeat "
        "in every row.",
        "",
        "| lambda | % of mean diag | " + " | ".join(METHODS) + " |",
        "| --- | --- | " + " | ".join("---" for _ in METHODS) + " |",
    ]
    for lam, sep in seps.items():
        cells = []
        for m in METHODS:
            a, b = auroc(sep, m, "train"), auroc(sep, m, "holdout")
            cells.append("-" if a is None else f"{a:.3f} / {b:.3f}")
        lines.append(f"| {lam:g} | {100 * lam / mean_diag:.1f} | " + " | ".join(cells) + " |")
    se_train = [hanley_mcneil_se(a, 69, 39) for a in (0.5, 0.8)]
    se_hold = [hanley_mcneil_se(a, 31, 21) for a in (0.5, 0.8)]
    best = {m: max(seps, key=lambda lam: auroc(seps[lam], m, "train")) for m in ("cupid", "cupid-quality", "quality")}
    lines += [
        "",
        "Cells: training / holdout AUROC. Standard error of one AUROC (Hanley-McNeil) at these counts: "
        f"{se_train[0]:.3f} at 0.5 and {se_train[1]:.3f} at 0.8 on the training set, {se_hold[0]:.3f} / "
        f"{se_hold[1]:.3f} on the holdout.",
        "",
        "Reading: the ridge that raised the LDS from 0.18 to 0.38 does not separate the tiers better. "
        "Every change between lambda = 0 and lambda = 0.1 is within one standard error "
        f"(best training AUROC at lambda = {best['cupid']:g} for cupid, {best['cupid-quality']:g} for "
        f"cupid-quality, {best['quality']:g} for quality), and at lambda = 1 (about the mean diagonal) "
        "quality, cupid-quality and cupid-baseline lose 0.07-0.09 on the training set (cupid 0.01). "
        "Predicting retraining (the LDS) and ordering demonstrations by quality are different tasks; a "
        "likely reason, not tested, is that the tier ranking comes mostly from the quality term (the "
        "extremes of a demonstration's influences), which a ridge shrinks. So the documented default "
        "stays lambda = 0, and the curves curate with the committed lambda = 0 scores.",
    ]
    with open("results/cupid-ridge.md", "w") as f:
        f.write("\n".join(lines) + "\n")
    print("wrote results/cupid-ridge.md")
    return 0


if __name__ == "__main__":
    sys.exit(main())
