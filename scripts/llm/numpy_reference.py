"""An independent llama forward pass in NumPy over the SmolLM2 GGUF, for checking vigil's candle model.

Reads the GGUF with the `gguf` package, dequantises every tensor with gguf's own `dequantize` (Q4_1,
Q8_0 -> float32), tokenizes with the Python `tokenizers` library (scripts/llm/tokenizer_reference.py's
SmolLM2 tokenizer) and runs the llama forward pass as llama.cpp does for `general.architecture =
llama`: RMSNorm, RoPE on adjacent pairs (ggml's "norm" mode; the GGUF's q/k rows are permuted for it),
grouped-query attention, SwiGLU, output head tied to token_embd. Nothing is shared with vigil's code.

Writes crates/models/tests/fixtures/reference_logits.json: for 20 prompts the top-5 next tokens with
their log-probabilities, and the summed log-probabilities of scored continuations. The Rust test
crates/models/tests/reference.rs compares vigil against it.

Run:  .venv-llm/bin/python scripts/llm/numpy_reference.py GGUF_PATH
"""

import json
import sys
import time
from pathlib import Path

import numpy as np
from gguf import GGUFReader
from gguf.quants import dequantize

sys.path.insert(0, str(Path(__file__).resolve().parent))
from tokenizer_reference import build as build_tokenizer  # noqa: E402
from tokenizers import pre_tokenizers  # noqa: E402

PROMPTS = [
    "The capital of France is",
    "Once upon a time, there was a",
    "def fibonacci(n):\n    if n <= 1:\n        return",
    "1, 2, 3, 4, 5,",
    "The robot picked up the red box and placed it on the",
    "<|im_start|>user\nWhat is the capital of Germany?<|im_end|>\n<|im_start|>assistant\n",
    "<|im_start|>user\nName a primary colour.<|im_end|>\n<|im_start|>assistant\n",
    "Water boils at a temperature of",
    "Available primitives: ['pick(a)', 'place(a, b)', 'pull(a, hook)', 'push(a, hook, rack)']\nExecuted action:",
    "Human instruction: put the red box on the rack.\nPredicted goal predicate set (python list of lists):",
    "import numpy as np\nx = np.",
    "The quick brown fox jumps over the lazy",
    "In 1969, Neil Armstrong became the first person to",
    "Q: What is 7 times 8?\nA:",
    "She opened the door and saw",
    "The largest planet in the solar system is",
    "for i in range(10):\n    print(",
    "Monday, Tuesday, Wednesday,",
    "Translate to French: cat ->",
    "A hook can be used to pull objects that are out of",
]

SCORED = [
    ("The capital of France is", [" Paris", " Rome", " a banana"]),
    (
        "Available primitives: ['pick(a)', 'place(a, b)', 'pull(a, hook)', 'push(a, hook, rack)']\n"
        "Human instruction: put the red box on the rack.\nExecuted action:",
        [" pick(red_box)", " place(red_box, rack)", " pull(blue_box, hook)", " push(cyan_box, hook, rack)", " pick(hook)"],
    ),
    ("1, 2, 3, 4, 5,", [" 6, 7", " 8, 9"]),
]


class Llama:
    def __init__(self, path):
        r = GGUFReader(path)
        f = r.fields

        def scalar(key):
            return f[key].contents()

        self.n_layer = int(scalar("llama.block_count"))
        self.n_embd = int(scalar("llama.embedding_length"))
        self.n_head = int(scalar("llama.attention.head_count"))
        self.n_kv = int(scalar("llama.attention.head_count_kv"))
        self.hd = self.n_embd // self.n_head
        self.eps = float(scalar("llama.attention.layer_norm_rms_epsilon"))
        self.base = float(scalar("llama.rope.freq_base"))
        self.w = {}
        for t in r.tensors:
            a = dequantize(t.data, t.tensor_type).astype(np.float32)
            shape = tuple(int(x) for x in reversed(t.shape.tolist()))
            self.w[t.name] = a.reshape(shape)
        if "output.weight" not in self.w:
            self.w["output.weight"] = self.w["token_embd.weight"]

    def rms(self, x, w):
        return x / np.sqrt(np.mean(x.astype(np.float64) ** 2, axis=-1, keepdims=True) + self.eps).astype(np.float32) * w

    def rope(self, x, positions):
        # x [n, heads, hd]; rotate adjacent pairs (2i, 2i+1) by pos * base^(-2i/hd).
        i = np.arange(0, self.hd, 2, dtype=np.float64)
        inv = self.base ** (-i / self.hd)
        ang = positions[:, None].astype(np.float64) * inv[None, :]  # [n, hd/2]
        cos = np.cos(ang)[:, None, :].astype(np.float32)
        sin = np.sin(ang)[:, None, :].astype(np.float32)
        x0, x1 = x[..., 0::2], x[..., 1::2]
        out = np.empty_like(x)
        out[..., 0::2] = x0 * cos - x1 * sin
        out[..., 1::2] = x0 * sin + x1 * cos
        return out

    def logits(self, ids):
        """Logits [n, vocab] of every position of `ids`."""
        n = len(ids)
        x = self.w["token_embd.weight"][ids]  # [n, D]
        pos = np.arange(n)
        mask = np.triu(np.full((n, n), -np.inf, dtype=np.float32), k=1)
        rep = self.n_head // self.n_kv
        for l in range(self.n_layer):
            p = f"blk.{l}."
            h = self.rms(x, self.w[p + "attn_norm.weight"])
            q = (h @ self.w[p + "attn_q.weight"].T).reshape(n, self.n_head, self.hd)
            k = (h @ self.w[p + "attn_k.weight"].T).reshape(n, self.n_kv, self.hd)
            v = (h @ self.w[p + "attn_v.weight"].T).reshape(n, self.n_kv, self.hd)
            q, k = self.rope(q, pos), self.rope(k, pos)
            out = np.empty((n, self.n_head, self.hd), dtype=np.float32)
            for hh in range(self.n_head):
                kv = hh // rep
                att = q[:, hh, :] @ k[:, kv, :].T / np.sqrt(self.hd) + mask
                att = np.exp(att - att.max(axis=-1, keepdims=True))
                att /= att.sum(axis=-1, keepdims=True)
                out[:, hh, :] = att @ v[:, kv, :]
            x = x + out.reshape(n, self.n_embd) @ self.w[p + "attn_output.weight"].T
            h = self.rms(x, self.w[p + "ffn_norm.weight"])
            g = h @ self.w[p + "ffn_gate.weight"].T
            u = h @ self.w[p + "ffn_up.weight"].T
            x = x + ((g / (1.0 + np.exp(-g))) * u) @ self.w[p + "ffn_down.weight"].T
        x = self.rms(x, self.w["output_norm.weight"])
        return x @ self.w["output.weight"].T


def log_softmax(z):
    z = z.astype(np.float64)
    m = z.max(axis=-1, keepdims=True)
    return z - m - np.log(np.exp(z - m).sum(axis=-1, keepdims=True))


def main():
    gguf_path = sys.argv[1]
    t0 = time.time()
    model = Llama(gguf_path)
    tok = build_tokenizer(
        gguf_path,
        pre_tokenizers.Sequence(
            [
                pre_tokenizers.Digits(individual_digits=True),
                pre_tokenizers.ByteLevel(add_prefix_space=False, trim_offsets=True, use_regex=True),
            ]
        ),
    )
    enc = lambda s: tok.encode(s, add_special_tokens=False).ids  # noqa: E731
    prompts = []
    for p in PROMPTS:
        ids = enc(p)
        lp = log_softmax(model.logits(ids)[-1])
        top = np.argsort(-lp)[:5]
        prompts.append({"text": p, "ids": ids, "top5": [[int(i), float(lp[i])] for i in top]})
    scored = []
    for p, cands in SCORED:
        pids = enc(p)
        for c in cands:
            cids = enc(c)
            lp = log_softmax(model.logits(pids + cids)[len(pids) - 1 : -1])
            tlp = [float(lp[j, t]) for j, t in enumerate(cids)]
            scored.append({"prompt": p, "candidate": c, "ids": cids, "logprob": sum(tlp), "token_logprobs": tlp})
    out = Path(__file__).resolve().parents[2] / "crates/models/tests/fixtures/reference_logits.json"
    source = json.dumps("scripts/llm/numpy_reference.py (NumPy llama over gguf-dequantised weights)")
    lines_p = ",\n".join("  " + json.dumps(x, ensure_ascii=False) for x in prompts)
    lines_s = ",\n".join("  " + json.dumps(x, ensure_ascii=False) for x in scored)
    out.write_text(f'{{\n "source": {source},\n "prompts": [\n{lines_p}\n ],\n "scored": [\n{lines_s}\n ]\n}}\n')
    print(f"{len(prompts)} prompts, {len(scored)} scored continuations -> {out} ({time.time() - t0:.1f} s)")


if __name__ == "__main__":
    main()
