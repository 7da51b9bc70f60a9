//! The prompts (thesis §5.5.3 and app. D.2.2), built from the in-context examples of the thesis
//! appendix, kept verbatim in `prompts/in_context_examples.txt`.
//!
//! Every prompt starts with the same text, so the local model's prefix cache serves it after the first
//! call (`vigil_models::LocalConfig::reuse_prefix`):
//!
//! ```text
//! Available predicates: ['on(a, b)', 'under(a, b)', 'inhand(a)']
//! Available primitives: ['pick(a)', 'place(a, b)', 'pull(a, hook)', 'push(a, hook, rack)']
//!
//! <the 11 examples, a blank line after each>
//! Available scene objects: ['table', 'rack', 'hook', 'red box', ...]
//! Object relationships: ['on(rack, table)', ...]
//! Human instruction: How would you put one box on the rack?
//! ```
//!
//! then, per query:
//! - goal prediction: `Goal predicate set:` (the answer is generated up to the end of the line);
//! - the later queries repeat the goal line with the predicted goal (`Goal predicate set: [[...]]`),
//!   then one `Executed action: <call>` line per step of the running plan, each followed by
//!   `New object relationships: [...]` (the predicted or observed relations after it) where the
//!   planner has them;
//! - whole plans (shooting): `Top 5 robot action sequences (python list of lists):`;
//! - next skills (greedy search, SayCan-GS, InnerMono-GS): `Top 5 next valid robot actions (python
//!   list):`;
//! - skill scoring: the same text ending with `Executed action:`, each candidate appended as
//!   ` <call>` and scored by the sum of its token log-probabilities.
//!
//! The examples end with `Top 1 robot action sequences: [...]`, the thesis's own format; the query
//! lines are the thesis's main-text figure's (`Top 5 next valid robot actions (python list): `).
//! Queries end at the colon, without the space: the space belongs to the answer's first token
//! (` [[`), as in the examples, and a prompt ending in a bare space makes a small model answer with
//! an empty line.

use std::fmt::Write as _;

use crate::goal::Goal;
use crate::scene::{prompt_name, py_list};

/// The thesis appendix's in-context examples, verbatim (one example per block, blocks separated by
/// a blank line).
pub const IN_CONTEXT_EXAMPLES: &str = include_str!("../prompts/in_context_examples.txt");

/// The predicates line of every prompt.
pub const PREDICATES_LINE: &str = "Available predicates: ['on(a, b)', 'under(a, b)', 'inhand(a)']";

/// The primitives line of every prompt.
pub const PRIMITIVES_LINE: &str =
    "Available primitives: ['pick(a)', 'place(a, b)', 'pull(a, hook)', 'push(a, hook, rack)']";

/// One in-context example, read from [`IN_CONTEXT_EXAMPLES`].
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Example {
    /// `Available scene objects: ...` (the list's text).
    pub objects: String,
    /// `Object relationships: ...`.
    pub relationships: String,
    /// `Human instruction: ...`.
    pub instruction: String,
    /// `Goal predicate set: ...`.
    pub goal: String,
    /// `Top 1 robot action sequences: ...`.
    pub plan: String,
}

/// The examples of [`IN_CONTEXT_EXAMPLES`]; a block that lacks one of the five lines is skipped (the
/// test of this crate checks there are 11 and that they equal the thesis text).
pub fn examples() -> Vec<Example> {
    IN_CONTEXT_EXAMPLES
        .split("\n\n")
        .filter_map(|block| {
            let field = |prefix: &str| {
                block
                    .lines()
                    .find_map(|l| l.strip_prefix(prefix))
                    .map(str::to_string)
            };
            Some(Example {
                objects: field("Available scene objects: ")?,
                relationships: field("Object relationships: ")?,
                instruction: field("Human instruction: ")?,
                goal: field("Goal predicate set: ")?,
                plan: field("Top 1 robot action sequences: ")?,
            })
        })
        .collect()
}

/// The scene a prompt describes: objects and relations in scene names, and the instruction.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Scene {
    /// Objects (`table`, `rack`, `red_box`, ...).
    pub objects: Vec<String>,
    /// The symbolic description (`on(red_box, table)`, ...).
    pub relations: Vec<String>,
    /// The human instruction.
    pub instruction: String,
}

/// One step of a running plan as a prompt shows it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct HistoryStep {
    /// The call, scene names (`pick(red_box)`).
    pub call: String,
    /// The relations after it (predicted or observed), when the planner shows them.
    pub relations: Option<Vec<String>>,
}

/// Builds the prompts (module docs).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Prompts {
    header: String,
}

impl Default for Prompts {
    fn default() -> Self {
        Self::thesis()
    }
}

impl Prompts {
    /// The thesis's prompts: the predicates and primitives lines and the 11 in-context examples.
    pub fn thesis() -> Self {
        let mut header = format!("{PREDICATES_LINE}\n{PRIMITIVES_LINE}\n\n");
        for block in IN_CONTEXT_EXAMPLES.trim_end().split("\n\n") {
            header.push_str(block.trim_end());
            header.push_str("\n\n");
        }
        Self { header }
    }

    /// The text every prompt starts with.
    pub fn header(&self) -> &str {
        &self.header
    }

    /// Header + the scene's three lines.
    fn scene(&self, scene: &Scene) -> String {
        let objects: Vec<String> = scene.objects.iter().map(|o| prompt_name(o)).collect();
        let relations: Vec<String> = scene.relations.iter().map(|r| prompt_name(r)).collect();
        format!(
            "{}Available scene objects: {}\nObject relationships: {}\nHuman instruction: {}\n",
            self.header,
            py_list(&objects),
            py_list(&relations),
            scene.instruction.trim()
        )
    }

    fn body(&self, scene: &Scene, goal: Option<&Goal>, history: &[HistoryStep]) -> String {
        let mut s = self.scene(scene);
        if let Some(g) = goal {
            let _ = writeln!(s, "Goal predicate set: {}", g.prompt_text());
        }
        for h in history {
            let _ = writeln!(s, "Executed action: {}", prompt_name(&h.call));
            if let Some(r) = &h.relations {
                let r: Vec<String> = r.iter().map(|x| prompt_name(x)).collect();
                let _ = writeln!(s, "New object relationships: {}", py_list(&r));
            }
        }
        s
    }

    /// The goal-prediction prompt (the answer is the rest of the line).
    pub fn goal_query(&self, scene: &Scene) -> String {
        format!("{}Goal predicate set:", self.scene(scene))
    }

    /// The whole-plan prompt of shooting, for `k` plans.
    pub fn plans_query(
        &self,
        scene: &Scene,
        goal: &Goal,
        history: &[HistoryStep],
        k: usize,
    ) -> String {
        format!(
            "{}Top {k} robot action sequences (python list of lists):",
            self.body(scene, Some(goal), history)
        )
    }

    /// The next-skill prompt, for `k` skills (`goal` is `None` for SayCan-GS / InnerMono-GS, which
    /// predict no goal).
    pub fn skills_query(
        &self,
        scene: &Scene,
        goal: Option<&Goal>,
        history: &[HistoryStep],
        k: usize,
    ) -> String {
        format!(
            "{}Top {k} next valid robot actions (python list):",
            self.body(scene, goal, history)
        )
    }

    /// The scoring prompt; each candidate is scored as the continuation ` <call>` ([`Self::candidate`]).
    pub fn score_prompt(
        &self,
        scene: &Scene,
        goal: Option<&Goal>,
        history: &[HistoryStep],
    ) -> String {
        format!("{}Executed action:", self.body(scene, goal, history))
    }

    /// A scored candidate's continuation text: ` pick(red box)`.
    pub fn candidate(call: &str) -> String {
        format!(" {}", prompt_name(call))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scene() -> Scene {
        Scene {
            objects: vec!["table".into(), "rack".into(), "red_box".into()],
            relations: vec!["on(red_box, table)".into(), "on(rack, table)".into()],
            instruction: "How would you put one box on the rack?".into(),
        }
    }

    #[test]
    fn every_prompt_starts_with_the_shared_header_and_ends_with_its_query() {
        let p = Prompts::thesis();
        let g = Goal::new(vec![vec!["on(red_box, rack)".into()]]);
        let h = vec![HistoryStep {
            call: "pick(red_box)".into(),
            relations: Some(vec!["inhand(red_box)".into()]),
        }];
        let goal_q = p.goal_query(&scene());
        assert!(goal_q.starts_with(p.header()));
        assert!(goal_q.ends_with(
            "Available scene objects: ['table', 'rack', 'red box']\nObject relationships: ['on(red box, table)', 'on(rack, table)']\nHuman instruction: How would you put one box on the rack?\nGoal predicate set:"
        ));
        let skills = p.skills_query(&scene(), Some(&g), &h, 5);
        assert!(skills.starts_with(p.header()));
        assert!(skills.ends_with(
            "Goal predicate set: [['on(red box, rack)']]\nExecuted action: pick(red box)\nNew object relationships: ['inhand(red box)']\nTop 5 next valid robot actions (python list):"
        ));
        assert!(
            p.plans_query(&scene(), &g, &[], 5)
                .ends_with("Top 5 robot action sequences (python list of lists):")
        );
        let score = p.score_prompt(&scene(), None, &h[..0]);
        assert!(score.ends_with(
            "Human instruction: How would you put one box on the rack?\nExecuted action:"
        ));
        assert_eq!(
            Prompts::candidate("place(red_box, rack)"),
            " place(red box, rack)"
        );
    }
}
