#!/usr/bin/env python3
"""Writes results/skills-bench.md from the JSON of `vigil bench skills --json`.

Usage: python3 scripts/results/skills_bench.py BENCH.json --command "..." [--date YYYY-MM-DD] [--note TEXT]
"""
import json

from report import header, parse_args

TARGET = 1.5


def main() -> None:
    a = parse_args("bench_json", "the output of `vigil bench skills --json`")
    d = json.load(open(a.bench_json))
    header("Skill-library network speed against PyTorch (issue 14, section 4)",
           f"Command: `{a.command}` (release build). Date: {a.date}. {d['pairs']} paired runs (vigil, then PyTorch, in each), "
           f"{d['repeats']} timings per case per run; {d['threads']} threads for both (PyTorch {d['torch_version']}, "
           f"{d['torch_threads']} intra-op threads). Target: PyTorch's time / vigil's >= {TARGET}.", a.note)
    print("| case | network | batch | vigil (median) | PyTorch (median; faster implementation) | speed-up median [min, max over pairs] | vigil GFLOP/s | target |")
    print("|---|---|---|---|---|---|---|---|")
    for c in d["cases"]:
        cfg = c["config"]
        net = f"{cfg['heads']} x [{cfg['input_dim']} -> {' -> '.join(map(str, cfg['hidden']))} -> {cfg['output_dim']}]"
        impls = sorted(set(c["torch_impl"]))
        sp = c["speedup_median"]
        ok = "-" if sp is None else ("met" if sp >= TARGET else "**not met**")
        torch = "-" if c["torch_median_s"] is None else f"{1e3 * c['torch_median_s']:.2f} ms ({', '.join(impls)})"
        spd = "-" if sp is None else f"{sp:.2f}x [{c['speedup_min']:.2f}, {c['speedup_max']:.2f}]"
        print(f"| {c['name']} ({c['measure']}) | {net} | {c['batch']:,} | {1e3 * c['vigil_median_s']:.2f} ms | {torch} | {spd} | {c['vigil_gflops']:.0f} | {ok} |")
    checks = d.get("checks") or []
    if checks:
        print("\nPyTorch's check of vigil's forward and backward (max relative difference; pass at <= 1e-5):\n")
        print("| network | batch | output | parameter gradients | input gradient | pass |")
        print("|---|---|---|---|---|---|")
        for c in checks:
            cfg = c["config"]
            net = f"{cfg['heads']} x [{cfg['input_dim']} -> {' -> '.join(map(str, cfg['hidden']))} -> {cfg['output_dim']}]"
            print(f"| {net} | {c['batch']} | {c['max_rel_output']:.1e} | {c['max_rel_grad_params']:.1e} | {c['max_rel_grad_input']:.1e} | {c['pass']} |")


if __name__ == "__main__":
    main()
