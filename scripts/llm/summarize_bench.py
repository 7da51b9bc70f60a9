"""Turns the output of scripts/llm/bench.sh into the Markdown table of results/llm.md.

Run:  bash scripts/llm/bench.sh > bench.log; python3 scripts/llm/summarize_bench.py bench.log
"""

import json
import re
import sys


def main():
    rows = []
    section = ("?", "?", "?")
    for line in open(sys.argv[1]):
        line = line.strip()
        m = re.match(r"## (.*?)(?:, threads: (\w+))?; load: ([\d. ]+)", line)
        if m:
            section = (m.group(1), m.group(2) or "1", m.group(3).split()[0])
            continue
        if not line.startswith("{"):
            continue
        v = json.loads(line)
        for r in v.get("reports", [v]):
            rows.append((section, r))
    print("| build | threads | weights | prefill tok/s | decode tok/s | 5 candidates shared / 1 prefill | independent / shared | load (1 min) |")
    print("|---|---|---|---|---|---|---|---|")
    for (build, threads, load), r in rows:
        p, d = r["prefill_tokens_per_sec"], r["decode_tokens_per_sec"]
        print(
            f"| {build} | {threads} | {r['weights']} | {p['median']:.0f} ({p['min']:.0f}-{p['max']:.0f}) "
            f"| {d['median']:.1f} ({d['min']:.1f}-{d['max']:.1f}) | {r['shared_over_prefill']:.2f}x "
            f"| {r['independent_over_shared']:.2f}x | {load} |"
        )


if __name__ == "__main__":
    main()
