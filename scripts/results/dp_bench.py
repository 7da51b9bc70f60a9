#!/usr/bin/env python3
"""Regenerates results/dp-bench.md: diffusion-policy batch sampling and training throughput, vigil vs
PyTorch (CPU) running the same network, scheduler and batch in the same run.

Run from the repository root:
    bash scripts/bench/setup_torch.sh && cargo build --release -p vigil && python3 scripts/results/dp_bench.py
`vigil bench dp` does the measuring (both implementations, in the same run); this script writes the report.
Standard library only.
"""
import argparse
import datetime
import json
import subprocess
import sys


def median(values):
    v = sorted(values)
    n = len(v)
    return v[n // 2] if n % 2 else 0.5 * (v[n // 2 - 1] + v[n // 2])


def spread(r, key):
    lo_hi = r.get("speedup_range", {}).get(key)
    return "" if not lo_hi else f" ({lo_hi[0]:.2f}-{lo_hi[1]:.2f})"


def combine(runs):
    """One report from several runs of `vigil bench dp`: medians over the runs of every time, throughput
    and per-run speedup, with the speedups' range in `speedup_range`."""
    r = json.loads(json.dumps(runs[0]))
    r["runs"] = len(runs)
    for side in ("vigil", "torch"):
        for name, v in r[side]["sampling"].items():
            for key in ("median_s", "chunks_per_s", "gflops"):
                v[key] = median([x[side]["sampling"][name][key] for x in runs])
        for key in ("median_step_s", "samples_per_s"):
            r[side]["train"][key] = median([x[side]["train"][key] for x in runs])
        if r[side]["train"].get("gflops") is not None:
            r[side]["train"]["gflops"] = median([x[side]["train"]["gflops"] for x in runs])
    if r.get("peak"):
        for key in ("one_thread_gflops", "all_threads_gflops"):
            r["peak"][key] = median([x["peak"][key] for x in runs])
    # The check: the worst of the runs (each run writes and checks its own file; they are identical).
    checks = [x["check"] for x in runs if x.get("check")]
    if checks:
        r["check"] = {
            "max_abs_diff": max(c["max_abs_diff"] for c in checks),
            "max_abs": max(c["max_abs"] for c in checks),
            "grad_worst_rel_diff": max(c.get("grad_worst_rel_diff", float("nan")) for c in checks),
            "grad_worst_param": max(checks, key=lambda c: c.get("grad_worst_rel_diff", 0))["grad_worst_param"],
            "grad_params": checks[0].get("grad_params"),
        }
    r["speedup_range"] = {}
    for key in r["speedup_vs_torch"]:
        values = [x["speedup_vs_torch"][key] for x in runs]
        r["speedup_vs_torch"][key] = median(values)
        r["speedup_range"][key] = [min(values), max(values)]
    return r


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--vigil", default="target/release/vigil")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--configs", default="32,64,128;64,128,256")
    ap.add_argument("--out", default="results/dp-bench.md")
    ap.add_argument("--pairs", type=int, default=1,
                    help="run `vigil bench dp` (vigil then torch, back to back) this many times per config and "
                         "report the median of the per-run speedups with their range (the machine is noisy)")
    ap.add_argument("--from-json", action="append", default=[],
                    help="render saved `vigil bench dp --json` outputs instead of measuring")
    args = ap.parse_args()
    date = datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d")
    cpu = "unknown"
    try:
        with open("/proc/cpuinfo") as f:
            cpu = next(line.split(":", 1)[1].strip() for line in f if line.startswith("model name"))
    except (OSError, StopIteration):
        pass
    reports = []
    for path in args.from_json:
        with open(path) as f:
            text = f.read().strip()
        saved = json.loads(text) if text.startswith("{\n") else json.loads(text.splitlines()[-1])
        # A results/dp-bench.json written by this script holds several reports; a `vigil bench dp --json`
        # output is one.
        reports.extend(saved["reports"] if "reports" in saved else [saved])
    for dims in ([] if args.from_json else args.configs.split(";")):
        cmd = [args.vigil, "bench", "dp", "--down-dims", dims, "--repeats", str(args.repeats), "--json"]
        runs = []
        for i in range(args.pairs):
            print(" ".join(cmd), f"({i + 1}/{args.pairs})", file=sys.stderr)
            out = subprocess.run(cmd, check=True, capture_output=True, text=True).stdout
            r = json.loads(out.strip().splitlines()[-1])
            if r.get("torch") is None:
                print("no PyTorch baseline: run `bash scripts/bench/setup_torch.sh` first", file=sys.stderr)
                return 1
            runs.append(r)
        reports.append(combine(runs))
    if not args.from_json:
        with open(args.out.replace(".md", ".json"), "w") as f:
            json.dump({"date": date, "machine": cpu, "reports": reports}, f, indent=2)
    t0 = reports[0]
    lines = [
        "# Diffusion-policy throughput: vigil vs PyTorch (CPU)",
        "",
        f"Regenerate: `bash scripts/bench/setup_torch.sh && cargo build --release -p vigil && "
        f"python3 scripts/results/dp_bench.py --pairs {args.pairs} --configs '{args.configs}'` (runs `vigil bench dp "
        f"--down-dims D --repeats {args.repeats}` {args.pairs} times per config: vigil, then PyTorch, in each run).",
        "",
        f"- date {date}; {cpu}, {t0['config']['threads']} threads for both; torch {t0['torch']['torch_version']} "
        f"(`torch.set_num_threads({t0['torch']['threads']})`); medians of {args.repeats} timings after a warm-up"
        + (f"; then medians over {t0['runs']} runs, the speedup's range over the runs in brackets"
           if t0.get("runs", 1) > 1 else ""),
        "- the same ConditionalUnet1D (kernel 5, GroupNorm 8, step embedding 128, FiLM scale+bias), observation "
        "window 2 x 20, chunk 16 x 2, DDPM 100 steps / DDIM-K, the same batch; GFLOP/s counts 2 x the "
        "multiply-accumulates of the convolutions and linear layers",
        "- speedup = torch time / vigil time (> 1: vigil faster); % peak = vigil's GFLOP/s over the cores' "
        "measured FMA peak (`vigil_nn::peak`, all threads, median over the runs); a training step counts as three "
        "forward passes",
    ]
    if t0.get("peak"):
        p = t0["peak"]
        lines.append(f"- measured FMA peak: {p['one_thread_gflops']:.1f} GFLOP/s on one thread, "
                     f"{p['all_threads_gflops']:.1f} on {p['threads']} ({p['lanes']} f32 lanes)")
    for r in reports:
        c = r.get("check")
        if c:
            dims = "[" + ", ".join(str(d) for d in r["config"]["down_dims"]) + "]"
            lines.append(f"- PyTorch's check of vigil's forward and backward, {dims}, B = 6 (perturbed GroupNorm "
                         f"affines; worst over the runs): output max |diff| {c['max_abs_diff']:.1e} (max |out| "
                         f"{c['max_abs']:.2f}); gradients of all {c['grad_params']} parameter tensors, worst max |diff| / "
                         f"max |grad| {c['grad_worst_rel_diff']:.1e} (`{c['grad_worst_param']}`)")
    lines += [
        "",
        "| U-Net | params | measurement | vigil | torch | vigil GFLOP/s | % peak | torch GFLOP/s | speedup |",
        "|---|---|---|---|---|---|---|---|---|",
    ]

    def of_peak(r, gflops):
        return f"{100 * gflops / r['peak']['all_threads_gflops']:.0f} %" if r.get("peak") else ""
    for r in reports:
        dims = "[" + ", ".join(str(d) for d in r["config"]["down_dims"]) + "]"
        b = r["config"]["batch"]
        for name, v in r["vigil"]["sampling"].items():
            t = r["torch"]["sampling"][name]
            lines.append(f"| {dims} | {r['params'] / 1e6:.2f} M | sample B = {b}, {name} | {v['median_s']:.3f} s "
                         f"({v['chunks_per_s']:.0f} chunks/s) | {t['median_s']:.3f} s ({t['chunks_per_s']:.0f}/s) | "
                         f"{v['gflops']:.1f} | {of_peak(r, v['gflops'])} | {t['gflops']:.1f} | "
                         f"{r['speedup_vs_torch']['sampling_' + name]:.2f}x"
                         f"{spread(r, 'sampling_' + name)} |")
        v, t = r["vigil"]["train"], r["torch"]["train"]
        lines.append(f"| {dims} | {r['params'] / 1e6:.2f} M | train step, batch {v['batch']} | {v['median_step_s'] * 1e3:.1f} ms "
                     f"({v['samples_per_s']:.0f} samples/s) | {t['median_step_s'] * 1e3:.1f} ms ({t['samples_per_s']:.0f}/s) "
                     f"| {v.get('gflops', float('nan')):.1f} | {of_peak(r, v.get('gflops', float('nan')))} | "
                     f"| {r['speedup_vs_torch']['train_step']:.2f}x{spread(r, 'train_step')} |")
    lines += [
        "",
        "## Where the time goes",
        "",
        "`perf record` of `target/release/examples/unet_step 64,128,256` (a training step; `cargo build --release "
        "-p vigil-nn --example unet_step`), AMD EPYC (AVX2, no AVX-512), 2026-12-23: the `gemm` microkernels ~66 %,",
        "its packing ~11 %, the fused GroupNorm / Mish / FiLM kernels with AdamW ~9 %, zero-filling (`memset`,",
        "mostly the tape's fresh buffers) ~6 %. `unet_step products` measures `gemm` alone on one thread at the U-Net's shapes: 77-88 GFLOP/s,",
        "80-88 % of the one-thread peak; the network as a whole reaches 54-68 % of the two cores' peak when",
        "sampling and 35-47 % when training (the table). What the kernels do (since 2026-12-23, `crates/nn/src/fused.rs`):",
        "",
        "- the batch is split into one part per thread, and each part runs the whole network on its thread",
        "  (serial `gemm`, serial elementwise kernels): one parallel region per pass instead of one per layer",
        "  and op. Outputs are bit-identical whatever the split; gradients are summed over the parts in a fixed",
        "  order (the same bits for a given thread count);",
        "- GroupNorm -> Mish -> FiLM is one function forward and one backward, `f32` two-pass statistics",
        "  accumulated along channels, a polynomial `exp` (within 2 ulp), compiled for AVX-512 / AVX2+FMA /",
        "  NEON at run time through `pulp`; AdamW likewise;",
        "- `gemm` with its `x86-v4` feature: its AVX-512 kernels are chosen at run time on CPUs that have",
        "  AVX-512 (stable Rust since 1.89), the AVX2/FMA ones otherwise. This machine has no AVX-512, so the",
        "  AVX-512 path is not measured here.",
        "",
        "Before (2026-12-15, Intel Xeon with AVX-512, per-op rayon parallelism, `gemm` on AVX2): sampling",
        "1.15-1.17x PyTorch and training 1.02x on [32, 64, 128], at 60-80 GFLOP/s; GroupNorm (`f64`",
        "statistics) ~9 %, `expf` ~6.5 %, rayon scheduling ~8 % of sampling. The two runs are on different",
        "machines: compare the ratios, each measured against PyTorch in the same run.",
        "",
        "Measure on a quiet machine: with a second process competing for the two cores both implementations",
        "lose 2-3x, and PyTorch's timings vary by up to 2x between runs here (hence the paired runs).",
        "",
        "candle 0.11, tried first for this network: 3.5 GFLOP/s for [32, 64, 128] and 9.2 GFLOP/s for",
        "[64, 128, 256] at B = 256 (forward only, measured with another job on the machine); its CPU conv1d",
        "runs one [T, k*C] x [k*C, C'] product per sample, and `conv_transpose1d` has no backward pass.",
    ]
    lines.append("")
    with open(args.out, "w") as f:
        f.write("\n".join(lines))
    print(f"wrote {args.out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
