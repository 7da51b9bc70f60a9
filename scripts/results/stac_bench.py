#!/usr/bin/env python3
"""Regenerates results/stac-bench.md: STAC's per-step cost (each statistic, B = 256 against B = 256,
overlap 8 x 2) against the shipped policy's sampling of 1 + B chunks, and against the NumPy/SciPy
reference implementation, all in one run of `vigil bench stac`.

Run from the repository root on a quiet machine:
    bash scripts/monitor/setup.sh && cargo build --release -p vigil && python3 scripts/results/stac_bench.py
Standard library only.
"""
import datetime
import json
import subprocess
import sys


def main() -> int:
    cmd = ["target/release/vigil", "bench", "stac", "--batch", "256", "--json"]
    print(" ".join(cmd), file=sys.stderr)
    out = json.loads(subprocess.run(cmd, check=True, capture_output=True, text=True).stdout)
    with open("results/stac-bench.json", "w") as f:
        json.dump(out, f, indent=2)
    cpu = "unknown"
    try:
        with open("/proc/cpuinfo") as f:
            cpu = next(line.split(":", 1)[1].strip() for line in f if line.startswith("model name"))
    except (OSError, StopIteration):
        pass
    date = datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d")
    lines = [
        "# STAC per-step cost",
        "",
        f"Regenerate: `bash scripts/monitor/setup.sh && cargo build --release -p vigil && python3 "
        f"scripts/results/stac_bench.py` (date {date}, {cpu}, {out['threads']} threads for the policy, 1 for "
        f"STAC; NumPy {out['numpy']}).",
        "",
        f"B = {out['batch']} chunks against B = {out['batch']}, overlap {out['overlap']} (h = {out['horizon']}, "
        f"k = {out['execution_horizon']}); medians. The policy's sampling of {out['sampling_chunks']} chunks "
        f"({out['sampler']['kind']}-{out['sampler'].get('steps', '')}) at the same step took "
        f"**{1e3 * out['sampling_median_s']:.0f} ms**. Target: STAC <= 1 % of it; faster than NumPy, same values "
        f"(agreement to 1e-6 is the test `crates/monitor/tests/stac_reference.rs`).",
        "",
        "| statistic | vigil (ms) | NumPy (ms) | NumPy / vigil | vigil / policy sampling |",
        "|---|---|---|---|---|",
    ]
    for r in out["rows"]:
        np_ms = "-" if r["numpy_ms"] is None else f"{r['numpy_ms']:.2f}"
        ratio = "-" if r["numpy_over_vigil"] is None else f"{r['numpy_over_vigil']:.1f}x"
        lines.append(f"| {r['statistic']} | {r['vigil_ms']:.2f} | {np_ms} | {ratio} | "
                     f"{100 * r['fraction_of_sampling']:.2f} % |")
    with open("results/stac-bench.md", "w") as f:
        f.write("\n".join(lines) + "\n")
    print("wrote results/stac-bench.md", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
