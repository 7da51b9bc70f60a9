"""Reference token ids for the SmolLM2 GGUF tokenizer, from the Python `tokenizers` library.

Builds SmolLM2's tokenizer from the GGUF metadata (vocab and merges) with SmolLM2's real pre-tokenizer
(Sequence[Digits(individual_digits=True), ByteLevel(add_prefix_space=False, trim_offsets=True,
use_regex=True)], as in its tokenizer.json) and writes the ids of a set of test strings (digits,
spaces, punctuation, code, special tokens) to crates/models/tests/fixtures/tokenizer_reference.json,
which crates/models/tests/tokenizer.rs compares against vigil's tokenizer. It also records what the
naive GPT-2 byte-level pre-tokenizer would give, to show where it differs.

Run:  python3 -m venv .venv-llm && .venv-llm/bin/pip install tokenizers gguf numpy
      .venv-llm/bin/python scripts/llm/tokenizer_reference.py GGUF_PATH
"""

import json
import sys
from pathlib import Path

from gguf import GGUFReader
from tokenizers import AddedToken, Tokenizer, decoders, models, pre_tokenizers

STRINGS = [
    "Hello, world!",
    "The capital of France is Paris.",
    " leading space",
    "  two leading spaces",
    "trailing space ",
    "1234567890",
    "3.14159 and 2,718",
    "x = 42; y = x ** 2 + 1000",
    "def f(a, b):\n    return a + b\n",
    "if (x != y) { return -1; }",
    "pick(hook) pull(blue_box, hook)",
    "Predicted goal predicate set (python list of lists): [['on(red_box, rack)']]",
    "Executed action: place(red_box, rack)",
    "new\nlines\n\n\nand\ttabs",
    "naïve café — “quotes” ünïcödé 日本語",
    "emoji 🤖🦾!",
    "<|im_start|>user\nWhat is 2+2?<|im_end|>\n<|im_start|>assistant\n",
    "<|im_start|>user",
    "'s 're 've 'll 't 'm 'd",
    "UPPER lower MiXeD 007 agent",
    "a" * 40,
    "",
]


def field_strings(reader, key):
    f = reader.fields[key]
    return [bytes(f.parts[i]).decode("utf-8") for i in f.data]


def field_ints(reader, key):
    f = reader.fields[key]
    return [int(f.parts[i][0]) for i in f.data]


def build(gguf_path, pre):
    reader = GGUFReader(gguf_path)
    tokens = field_strings(reader, "tokenizer.ggml.tokens")
    merges = [tuple(m.split(" ", 1)) for m in field_strings(reader, "tokenizer.ggml.merges")]
    types = field_ints(reader, "tokenizer.ggml.token_type")
    vocab = {t: i for i, t in enumerate(tokens)}
    tok = Tokenizer(models.BPE(vocab=vocab, merges=merges))
    tok.pre_tokenizer = pre
    tok.decoder = decoders.ByteLevel()
    tok.add_special_tokens([AddedToken(tokens[i], special=True) for i, t in enumerate(types) if t in (3, 4)])
    return tok


def main():
    gguf_path = sys.argv[1]
    reference = build(
        gguf_path,
        pre_tokenizers.Sequence(
            [
                pre_tokenizers.Digits(individual_digits=True),
                pre_tokenizers.ByteLevel(add_prefix_space=False, trim_offsets=True, use_regex=True),
            ]
        ),
    )
    naive = build(gguf_path, pre_tokenizers.ByteLevel(add_prefix_space=True, use_regex=True))
    cases = []
    differ = 0
    for s in STRINGS:
        ids = reference.encode(s, add_special_tokens=False).ids
        naive_ids = naive.encode(s, add_special_tokens=False).ids
        differ += ids != naive_ids
        assert reference.decode(ids, skip_special_tokens=False) == s, s
        cases.append({"text": s, "ids": ids, "naive_gpt2_ids": naive_ids})
    out = Path(__file__).resolve().parents[2] / "crates/models/tests/fixtures/tokenizer_reference.json"
    source = json.dumps("scripts/llm/tokenizer_reference.py (Python tokenizers, SmolLM2 pre-tokenizer)")
    lines = ",\n".join("  " + json.dumps(c, ensure_ascii=False) for c in cases)
    out.write_text(f'{{\n "source": {source},\n "cases": [\n{lines}\n ]\n}}\n')
    print(f"{len(cases)} cases -> {out}; the naive GPT-2 pre-tokenizer differs on {differ}")


if __name__ == "__main__":
    main()
