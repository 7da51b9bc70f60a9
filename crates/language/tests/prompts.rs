//! The prompts' in-context examples are the thesis appendix's, verbatim.

use std::path::Path;

use vigil_language::goal::predict;
use vigil_language::prompt::{IN_CONTEXT_EXAMPLES, Prompts, examples};

/// The appendix's boxes (a verbatim copy of the thesis lines is the fixture), with the LaTeX line
/// breaks removed, equal the data file block by block.
#[test]
fn in_context_examples_equal_the_thesis_appendix() {
    let tex = include_str!("fixtures/thesis_in_context_examples.tex");
    let mut boxes = Vec::new();
    let mut rest = tex;
    while let Some(i) = rest.find("\\texttt{{\\\\") {
        let after = &rest[i + "\\texttt{{\\\\".len()..];
        let end = after.find("}}}}}").expect("a closed box");
        let body: Vec<&str> = after[..end]
            .lines()
            .map(|l| l.strip_suffix("\\\\").unwrap_or(l))
            .filter(|l| !l.is_empty())
            .collect();
        boxes.push(body.join("\n"));
        rest = &after[end..];
    }
    assert_eq!(boxes.len(), 11);
    let data: Vec<&str> = IN_CONTEXT_EXAMPLES.trim_end().split("\n\n").collect();
    assert_eq!(data.len(), boxes.len());
    for (i, (d, b)) in data.iter().zip(&boxes).enumerate() {
        assert_eq!(d, b, "example {i}");
    }
    assert_eq!(examples().len(), 11);
    // Where the thesis source is at hand (the project's shared folder), the fixture is a verbatim
    // part of it.
    let thesis = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../../shared/spec/thesis.tex");
    if let Ok(text) = std::fs::read_to_string(&thesis) {
        assert!(
            text.contains(tex.trim_end()),
            "the fixture is not verbatim thesis text"
        );
    }
}

/// Every example's goal reads back whole with the goal reader over its own objects, and the
/// prompts carry all 11 examples.
#[test]
fn the_examples_goals_read_back_and_every_prompt_carries_them() {
    for ex in examples() {
        let objects: Vec<String> = vigil_language::pylit::read(&ex.objects)
            .value
            .strings()
            .iter()
            .map(|o| o.replace(' ', "_"))
            .collect();
        let p = predict(&ex.goal, &objects);
        assert!(p.dropped.is_empty(), "{}: {:?}", ex.instruction, p.dropped);
        assert!(!p.goal.is_empty() && !p.truncated);
    }
    let header = Prompts::thesis().header().to_string();
    assert_eq!(header.matches("Human instruction: ").count(), 11);
    assert!(header.starts_with("Available predicates: "));
}
