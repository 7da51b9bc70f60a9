//! Snapshot test: every prompt template is the thesis's text (appendix A.1.2), compared with fixtures
//! extracted from the thesis's LaTeX by `scripts/monitor/extract_prompts.py`.

use vigil_monitor::{PromptTemplate, TaskSpec};

fn fixture(name: &str) -> String {
    let path = format!(
        "{}/tests/fixtures/prompts/{name}.txt",
        env!("CARGO_MANIFEST_DIR")
    );
    std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{path}: {e}"))
}

#[test]
fn templates_match_the_thesis_verbatim() {
    for t in PromptTemplate::ALL {
        let ours = t.template();
        let thesis = fixture(t.name());
        let thesis = thesis.strip_suffix('\n').unwrap_or(&thesis);
        if ours != thesis {
            let first = ours
                .lines()
                .zip(thesis.lines())
                .position(|(a, b)| a != b)
                .unwrap_or(ours.lines().count().min(thesis.lines().count()));
            panic!(
                "{t}: differs from the thesis at line {}:\n ours:   {:?}\n thesis: {:?}",
                first + 1,
                ours.lines().nth(first),
                thesis.lines().nth(first)
            );
        }
    }
}

#[test]
fn rendered_prompts_substitute_task_and_times_only() {
    let task = TaskSpec {
        description: "close the white box".to_owned(),
        time_limit_secs: 30.0,
    };
    let rendered = PromptTemplate::VideoQa.render(&task, 12.8);
    let expected = fixture("video-qa")
        .trim_end()
        .replace("{DESCRIPTION}", "close the white box")
        .replace("{TIME_LIMIT}", "30")
        .replace("{TIME}", "12.8");
    assert_eq!(rendered, expected);
    assert!(rendered.contains("The current elapsed time is 12.8 seconds."));
}
