#!/usr/bin/env python3
"""Extracts the VLM monitor's prompt templates from the thesis's LaTeX into the fixtures that the test
`prompt_templates` (crates/monitor/tests) compares vigil's templates with.

The thesis prints Video QA and Image QA in full and the two ensemble variants as differences from Video QA
("# Same as Video QA"): the variants are expanded here by inserting their extra paragraph after the first
one and replacing the Questions line. Trailing whitespace is stripped from every line.

    python3 scripts/monitor/extract_prompts.py [THESIS_TEX]   # default ../shared/spec/thesis.tex
"""
import pathlib
import sys

root = pathlib.Path(__file__).resolve().parents[2]
tex_path = pathlib.Path(sys.argv[1]) if len(sys.argv) > 1 else root.parent / "shared/spec/thesis.tex"
tex = tex_path.read_text()


def block(after):
    i = tex.index(after)
    j = tex.index(r"\begin{lstlisting}", i)
    j = tex.index("\n", j) + 1
    k = tex.index(r"\end{lstlisting}", j)
    return [line.rstrip() for line in tex[j:k].rstrip("\n").split("\n")]


video = block(r"\paragraph{Prompt Template (Video QA)}")
image = block(r"\paragraph{Prompt Template (Image QA)}")


def variant(lines):
    paragraph = lines[2]
    questions = next(line for line in lines if line.startswith("Questions:"))
    out = list(video)
    out[1:1] = ["", paragraph]
    out[next(i for i, line in enumerate(out) if line.startswith("Questions:"))] = questions
    return out


out = root / "crates/monitor/tests/fixtures/prompts"
out.mkdir(parents=True, exist_ok=True)
for name, lines in [
    ("video-qa", video),
    ("image-qa", image),
    ("video-qa-success-video", variant(block(r"\paragraph{Prompt Template (Video QA + Success Video)}"))),
    ("video-qa-goal-images", variant(block(r"\paragraph{Prompt Template (Video QA + Goal Images)}"))),
]:
    (out / f"{name}.txt").write_text("\n".join(lines) + "\n")
    print(out / f"{name}.txt")
