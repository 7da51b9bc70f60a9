#!/usr/bin/env bash
# Throughput of the local LLM for results/llm.md: `vigil bench llm` for each weight format, with
# candle's default threads and with one thread, in the default build and (if it exists) in a
# `-C target-cpu=native` build of the bench_llm example in target-native/.
#
# Run from the repository root after:
#   cargo build --release -p vigil -p vigil-models --example bench_llm
#   RUSTFLAGS="-C target-cpu=native" CARGO_TARGET_DIR=target-native \
#     cargo build --release -p vigil-models --example bench_llm     # optional
set -euo pipefail
formats=(f32 f16 mixed)
echo "# $(date -u +%FT%TZ) $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2) ($(nproc) threads)"
for threads in default 1; do
  envs=()
  [[ $threads == 1 ]] && envs=(RAYON_NUM_THREADS=1 CANDLE_NUM_THREADS=1)
  echo "## default build, threads: $threads; load: $(cut -d' ' -f1-3 /proc/loadavg)"
  env "${envs[@]}" ./target/release/vigil bench llm "${formats[@]/#/--weights=}" --repeats 5 --json
  if [[ -x target-native/release/examples/bench_llm ]]; then
    echo "## target-cpu=native build, threads: $threads; load: $(cut -d' ' -f1-3 /proc/loadavg)"
    env "${envs[@]}" target-native/release/examples/bench_llm "${formats[@]}" | grep -v '^ '
  fi
done
echo "## default build, quantized (Q4_1 as stored), 1 repeat, threads: 1; load: $(cut -d' ' -f1-3 /proc/loadavg)"
RAYON_NUM_THREADS=1 CANDLE_NUM_THREADS=1 ./target/release/vigil bench llm --weights quantized --repeats 1 --json
if [[ -x target-native/release/examples/bench_llm ]]; then
  echo "## target-cpu=native build, quantized, 1 repeat, threads: 1; load: $(cut -d' ' -f1-3 /proc/loadavg)"
  RAYON_NUM_THREADS=1 CANDLE_NUM_THREADS=1 VIGIL_BENCH_REPEATS=1 target-native/release/examples/bench_llm quantized | grep -v '^ '
fi
