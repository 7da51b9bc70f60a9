#!/usr/bin/env bash
# vigil's OpenAI-compatible backend against a real server: llama-cpp-python's server (PyPI
# `llama-cpp-python[server]`, which builds llama.cpp from source) serving the same SmolLM2 GGUF
# that vigil embeds. Runs `vigil llm check` (with the local model as the reference) and
# `vigil llm score` with three candidates against both backends, and writes what it saw.
# Not run by CI (it needs PyPI and builds llama.cpp: 26.5 minutes on a shared 2-core machine at
# nice 19); results/llm.md records a run.
#
#   bash scripts/llm/llama_cpp_server.sh            # from the repository root
#
# Environment (all optional):
#   VENV        the virtual environment, outside the repository   (default /work/venv-llamacpp)
#   LLAMA_CPP_PYTHON  the pip requirement                          (default 'llama-cpp-python[server]')
#   VIGIL       the vigil binary            (default $CARGO_TARGET_DIR/debug/vigil, built if missing)
#   PORT        the server's port                                  (default 8089)
#   OUT_DIR     where the outputs go                               (default /work/logs/llama_cpp_server)
#   PYTHON      the interpreter that makes the venv                (default python3)
#
# The pip build runs under `nice -n 19` with CMAKE_BUILD_PARALLEL_LEVEL=1 (a shared 2-core machine);
# for a long build run the whole script in the background:
#   nohup bash scripts/llm/llama_cpp_server.sh > /work/logs/llama_cpp_server.log 2>&1 &
set -euo pipefail

VENV=${VENV:-/work/venv-llamacpp}
REQUIREMENT=${LLAMA_CPP_PYTHON:-'llama-cpp-python[server]'}
PORT=${PORT:-8089}
OUT_DIR=${OUT_DIR:-/work/logs/llama_cpp_server}
PYTHON=${PYTHON:-python3}
TARGET=${CARGO_TARGET_DIR:-target}
VIGIL=${VIGIL:-$TARGET/debug/vigil}
BASE_URL="http://127.0.0.1:$PORT/v1"
mkdir -p "$OUT_DIR"
SUMMARY="$OUT_DIR/summary.txt"
: > "$SUMMARY"
say() { echo "$*" | tee -a "$SUMMARY"; }

say "date: $(date -u +%Y-%m-%dT%H:%M:%SZ)"

# 1. llama-cpp-python, built from source.
if [ ! -x "$VENV/bin/python" ]; then
    "$PYTHON" -m venv "$VENV"
fi
if ! "$VENV/bin/python" -c 'import llama_cpp.server' 2>/dev/null; then
    say "installing $REQUIREMENT into $VENV (builds llama.cpp; log $OUT_DIR/pip.log)"
    start=$(date +%s)
    nice -n 19 env CMAKE_BUILD_PARALLEL_LEVEL=1 "$VENV/bin/pip" install --no-cache-dir -v \
        "$REQUIREMENT" > "$OUT_DIR/pip.log" 2>&1 || {
        say "pip install failed after $(( $(date +%s) - start )) s; the tail of $OUT_DIR/pip.log:"
        tail -n 30 "$OUT_DIR/pip.log" | tee -a "$SUMMARY"
        exit 1
    }
    say "pip install took $(( $(date +%s) - start )) s"
fi
say "llama-cpp-python $("$VENV/bin/python" -c 'import llama_cpp; print(llama_cpp.__version__)')"

# 2. vigil and the embedded GGUF (fetched into vigil's cache by the first local call).
if [ ! -x "$VIGIL" ]; then
    nice cargo build -j1 -p vigil
fi
"$VIGIL" llm generate --prompt hi --max-tokens 1 > /dev/null
CACHE=${VIGIL_CACHE_DIR:-${XDG_CACHE_HOME:-$HOME/.cache}/vigil}
GGUF="$CACHE/models/SmolLM2-135M-Instruct.Q4_1.gguf"
say "model: $GGUF ($(sha256sum "$GGUF" | cut -c1-16)...)"

# 3. The server (one model, named smollm2). Echoed prompt log-probabilities need the logits of every
# position: logits_all.
"$VENV/bin/python" -m llama_cpp.server --model "$GGUF" --model_alias smollm2 --host 127.0.0.1 \
    --port "$PORT" --n_ctx 2048 --logits_all true > "$OUT_DIR/server.log" 2>&1 &
SERVER=$!
trap 'kill "$SERVER" 2>/dev/null || true' EXIT
for _ in $(seq 1 120); do
    if curl -sf "$BASE_URL/models" > /dev/null; then break; fi
    if ! kill -0 "$SERVER" 2>/dev/null; then
        say "the server exited; the tail of $OUT_DIR/server.log:"
        tail -n 30 "$OUT_DIR/server.log" | tee -a "$SUMMARY"
        exit 1
    fi
    sleep 1
done
curl -sf "$BASE_URL/models" > "$OUT_DIR/models.json"
say "server up at $BASE_URL"

# 4. What the server echoes for one text, raw (token_logprobs next to the tokens).
curl -s "$BASE_URL/completions" -H 'Content-Type: application/json' \
    -d '{"model": "smollm2", "prompt": "The capital of France is Paris", "max_tokens": 1, "temperature": 0, "echo": true, "logprobs": 1}' \
    > "$OUT_DIR/echo_raw.json"
# And what it does with a list of two prompts.
status=$(curl -s -o "$OUT_DIR/list_raw.txt" -w '%{http_code}' "$BASE_URL/completions" \
    -H 'Content-Type: application/json' \
    -d '{"model": "smollm2", "prompt": ["The capital of France is Paris", "The capital of France is Rome"], "max_tokens": 1, "temperature": 0, "echo": true, "logprobs": 1}')
say "a list of two prompts: HTTP $status"

# 5. The scoring check, the server against the embedded model.
set +e
"$VIGIL" llm check --backend openai --base-url "$BASE_URL" --model smollm2 --reference local --json \
    > "$OUT_DIR/check.json" 2> "$OUT_DIR/check.stderr"
check_rc=$?
"$VIGIL" llm check --backend openai --base-url "$BASE_URL" --model smollm2 --reference local \
    > "$OUT_DIR/check.txt" 2>> "$OUT_DIR/check.stderr"
"$VIGIL" llm check --json > "$OUT_DIR/check_local.json" 2> "$OUT_DIR/check_local.stderr"
local_rc=$?
set -e
say "vigil llm check --backend openai ... --reference local: exit $check_rc"
cat "$OUT_DIR/check.txt" | tee -a "$SUMMARY"
say "vigil llm check (local backend): exit $local_rc"

# 6. Three candidates against both backends.
CANDS=(--prompt "The capital of France is" --candidate " Paris" --candidate " Rome" --candidate " a banana")
"$VIGIL" llm score --backend openai --base-url "$BASE_URL" --model smollm2 "${CANDS[@]}" --json \
    > "$OUT_DIR/score_openai.json" 2> "$OUT_DIR/score_openai.stderr"
"$VIGIL" llm score "${CANDS[@]}" --json > "$OUT_DIR/score_local.json"
say "score, llama-cpp-python server: $(cat "$OUT_DIR/score_openai.json")"
say "score, local:                   $(cat "$OUT_DIR/score_local.json")"
if grep -q "one prompt per request" "$OUT_DIR/score_openai.stderr"; then
    say "list-prompt fallback: used (warning in $OUT_DIR/score_openai.stderr)"
fi
say "outputs in $OUT_DIR"
