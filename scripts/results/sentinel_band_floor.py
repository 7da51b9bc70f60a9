#!/usr/bin/env python3
"""Renders results/sentinel-band-floor.md from scripts/sentinel/band_floor.sh's evaluations.

Per setting (thesis-ddim64, thesis-ddpm, variable): balanced accuracy of every score under the
constant threshold and the band at each scale floor, then TPR / TNR of the STAC scores and RND.

    python3 scripts/results/sentinel_band_floor.py [DIR] > results/sentinel-band-floor.md
"""

import json
import os
import sys

SETTINGS = {
    "thesis-ddim64": "thesis setup (scale-id policy, fixed length 300 steps), DDIM-10, B = 64, seed 100000",
    "thesis-ddpm": "thesis setup, DDPM-100, B = 64, seed 100000 (same seeds as DDIM-10)",
    "variable": "variable-length episodes (models/pusht-dp, B = 128), one pool per rollout seed "
    "(100000 / 200000 / 300000), one calibration",
}


def rules_in(path):
    names = [f[:-5] for f in os.listdir(path) if f.endswith(".json")]
    bands = sorted((n for n in names if n.startswith("band-")), key=lambda n: float(n[5:]))
    return (["constant"] if "constant" in names else []) + bands


def fmt(stat, pools):
    if pools > 1:
        return f"{stat['mean']:.3f} ± {stat['std']:.3f}"
    return f"{stat['mean']:.3f}"


def header(rules):
    names = ["constant" if r == "constant" else f"band {r[5:]}" for r in rules]
    return "| score | " + " | ".join(names) + " |\n|" + " --- |" * (len(rules) + 1)


def main():
    root = sys.argv[1] if len(sys.argv) > 1 else "results/sentinel-band-floor"
    out = ["# The band threshold's scale floor (issue 18)", ""]
    run = os.path.join(root, "run.txt")
    if os.path.exists(run):
        out += ["```", open(run).read().strip(), "```", ""]
    out += [
        "The band `tau_t = mu_t + q sigma_t` (split functional conformal; `vigil monitor calibrate "
        "--threshold-rule band --band-floor F`) floors `sigma_t` at `F` times its mean over steps. "
        "The default `F = 0.1` keeps the earliest steps from dividing by almost nothing; a larger `F` "
        "flattens the band's early part, and `F` above the largest `sigma_t / mean` "
        "turns it into the successes' mean curve shifted by a constant, `mu_t + q F mean(sigma)` (a "
        "column equal to the largest floor's is past that point). "
        "Every floor keeps the band's episode-level guarantee (the scale is a fixed function of `t` "
        "once the fitting half is drawn). The constant threshold is the thesis's. Same calibration "
        "episodes and test episodes for every column; delta = 0.05.",
        "",
        "What the band pays for its shape: of M = 50 calibration successes the first 25 fit `mu_t` and "
        "`sigma_t` and only the other 25 give the quantile, whose conformal rank ceil(26 x 0.95) = 25 "
        "makes it the largest of the 25 normalised maxima; the constant threshold takes the 49th "
        "(ceil(51 x 0.95)) of 50 maxima. With few calibration episodes the band is the more conservative rule whatever "
        "its floor.",
        "",
    ]
    summary = {}
    best = {}
    for setting, what in SETTINGS.items():
        path = os.path.join(root, setting)
        if not os.path.isdir(path):
            out += [f"## {setting}", "", f"Not run here ({path} absent).", ""]
            continue
        rules = rules_in(path)
        table = {}
        pools = 1
        for r in rules:
            d = json.load(open(os.path.join(path, f"{r}.json")))
            pools = len(d["pools"])
            for s in d["summary_over_pools"]:
                table.setdefault(s["score"], {})[r] = s
        # Test episodes per pool, from the evaluation itself (one score's rows).
        first = d["results"][0]["score"]
        per_split = {x["split"]: x["metrics"]["n_episodes"] for x in d["results"] if x["score"] == first}
        sizes = sorted({sum(per_split[sp] for sp in p["splits"]) for p in d["pools"]})
        what += f"; {pools} pool(s) of {' / '.join(map(str, sizes))} test episodes, calibrated on 50 successes (`--episodes 50`)"
        out += [f"## {setting}", "", what + ".", "", "Balanced accuracy" + (" (mean ± sd over pools)" if pools > 1 else "") + ":", ""]
        out.append(header(rules))
        for score, row in table.items():
            out.append(f"| {score} | " + " | ".join(fmt(row[r]["balanced_accuracy"], pools) for r in rules) + " |")
            top = max(rules, key=lambda r: (row[r]["balanced_accuracy"]["mean"], r == "constant"))
            best.setdefault(setting, {})[score] = "constant" if top == "constant" else f"band {top[5:]}"
            if score.startswith("stac-") or score == "rnd":
                for r in rules:
                    summary.setdefault(r, []).append(row[r]["balanced_accuracy"]["mean"])
        out += ["", "TPR / TNR:", "", header(rules)]
        for score in ("stac-mmd", "stac-fkl", "stac-rkl", "rnd"):
            if score in table:
                row = table[score]
                out.append(
                    f"| {score} | "
                    + " | ".join(f"{row[r]['tpr']['mean']:.2f} / {row[r]['tnr']['mean']:.2f}" for r in rules)
                    + " |"
                )
        out.append("")
    if best:
        out += ["## Best rule per score and setting", ""]
        for setting, row in best.items():
            out.append(f"- {setting}: " + "; ".join(f"{sc} {r}" for sc, r in row.items()))
        out.append("")
    if summary:
        rules = list(summary)
        out += [
            "## Over the three settings",
            "",
            "Mean balanced accuracy of STAC-MMD / FKL / RKL and RND over the settings above:",
            "",
            "| " + " | ".join("constant" if r == "constant" else f"band {r[5:]}" for r in rules) + " |",
            "|" + " --- |" * len(rules),
            "| " + " | ".join(f"{sum(v) / len(v):.3f}" for v in summary.values()) + " |",
            "",
        ]
    print("\n".join(out))


if __name__ == "__main__":
    main()
