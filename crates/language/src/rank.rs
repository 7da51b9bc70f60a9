//! Answers by ranking instead of generating (beyond the thesis): the LLM only scores texts the
//! grammar allows, so every answer is well formed and names objects of the scene.
//!
//! - **Skills** ([`grounded_skills`]): every grounded primitive call of the scene (`pick(m)`,
//!   `place(m, table | rack)`, `pull(box, hook)`, `push(box, hook, rack)`; `m` a box or the hook) is
//!   scored as the next executed action, SayCan's original scorer; the top `K` are the proposals.
//! - **Goals** ([`rank_goal`]): the answer `[['p', ...], ...]` is decoded one grammar step at a
//!   time: each step scores every allowed continuation (`[['p'`, `, 'p'`, `]`, `, ['p'`, `]`) after the
//!   text so far and keeps the most probable one (greedy decoding over propositions rather than
//!   tokens). Propositions are `on(m, table | rack)`, `under(m, rack)` and `inhand(m)`; one per object in
//!   an alternative, no repeated alternative, bounded sizes.
//!
//! A small model (SmolLM2-135M) generates goal answers that are lists of skill calls, or skills in
//! the wrong syntax (`results/text2motion.md`); ranking keeps its preferences and drops its syntax.

use crate::Result;
use crate::scene::prompt_name;

/// The fixed objects of the table domain: everything else is movable.
const FIXED: [&str; 2] = ["table", "rack"];

/// The scene's movable objects (boxes and the hook), in the scene's order.
fn movables(objects: &[String]) -> Vec<&str> {
    objects
        .iter()
        .map(String::as_str)
        .filter(|o| !FIXED.contains(o))
        .collect()
}

/// Every grounded primitive call of the scene, in scene names (`pick(red_box)`), in a fixed order.
pub fn grounded_skills(objects: &[String]) -> Vec<String> {
    let movable = movables(objects);
    let has = |o: &str| objects.iter().any(|x| x == o);
    let hook = has("hook");
    let mut calls = Vec::new();
    for m in &movable {
        calls.push(format!("pick({m})"));
        for target in FIXED {
            if has(target) {
                calls.push(format!("place({m}, {target})"));
            }
        }
        if hook && *m != "hook" {
            calls.push(format!("pull({m}, hook)"));
            if has("rack") {
                calls.push(format!("push({m}, hook, rack)"));
            }
        }
    }
    calls
}

/// Every goal proposition of the scene, in scene names (`on(red_box, rack)`).
pub fn goal_propositions(objects: &[String]) -> Vec<String> {
    let has = |o: &str| objects.iter().any(|x| x == o);
    let mut props = Vec::new();
    for m in movables(objects) {
        for target in FIXED {
            if has(target) {
                props.push(format!("on({m}, {target})"));
            }
        }
        if has("rack") {
            props.push(format!("under({m}, rack)"));
        }
        props.push(format!("inhand({m})"));
    }
    props
}

/// The first argument of a proposition: the object it constrains.
fn subject(prop: &str) -> &str {
    prop.split_once('(')
        .map_or(prop, |(_, rest)| {
            rest.split([',', ')']).next().unwrap_or(rest)
        })
        .trim()
}

/// Scores continuations after a prompt: each one's summed token log-probability.
pub type Scorer<'a> = dyn FnMut(&str, &[String]) -> Result<Vec<f64>> + 'a;

/// Bounds of [`rank_goal`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct GoalLimits {
    /// Most alternatives (5).
    pub alternatives: usize,
    /// Most propositions per alternative (4).
    pub propositions: usize,
}

impl Default for GoalLimits {
    fn default() -> Self {
        Self {
            alternatives: 5,
            propositions: 4,
        }
    }
}

/// What [`rank_goal`] did.
#[derive(Debug, Clone, PartialEq)]
pub struct RankedGoal {
    /// The answer, as the model would have written it (` [['on(red box, rack)']]`).
    pub text: String,
    /// Scoring calls made.
    pub calls: usize,
    /// Continuations scored over all calls.
    pub scored: usize,
}

/// A continuation the grammar allows and what it does.
enum Step {
    /// Opens the answer or a new alternative with a proposition.
    Open(usize),
    /// Adds a proposition to the open alternative.
    Add(usize),
    /// Closes the open alternative.
    Close,
    /// Ends the answer.
    End,
}

/// Decodes a goal answer after `prompt` (the goal query) by greedy steps over the grammar of
/// propositions of `objects` (module docs); `score(prompt, continuations)` returns each
/// continuation's summed log-probability.
///
/// # Errors
/// The scorer's errors.
pub fn rank_goal(
    prompt: &str,
    objects: &[String],
    limits: GoalLimits,
    score: &mut Scorer<'_>,
) -> Result<RankedGoal> {
    let props = goal_propositions(objects);
    let quoted: Vec<String> = props
        .iter()
        .map(|p| format!("'{}'", prompt_name(p)))
        .collect();
    let mut text = String::new();
    let mut done: Vec<Vec<usize>> = Vec::new();
    let mut open: Option<Vec<usize>> = None;
    let (mut calls, mut scored) = (0, 0);
    // Each step adds a proposition or closes: the answer ends within this many steps.
    let max_steps = limits.alternatives * (limits.propositions + 1) + 1;
    for _ in 0..max_steps {
        let mut steps: Vec<(Step, String)> = Vec::new();
        match &open {
            None if done.is_empty() => {
                for (i, q) in quoted.iter().enumerate() {
                    steps.push((Step::Open(i), format!(" [[{q}")));
                }
            }
            None => {
                steps.push((Step::End, "]".into()));
                if done.len() < limits.alternatives.max(1) {
                    for (i, q) in quoted.iter().enumerate() {
                        steps.push((Step::Open(i), format!(", [{q}")));
                    }
                }
            }
            Some(alt) => {
                let mut sorted = alt.clone();
                sorted.sort_unstable();
                if !done.contains(&sorted) {
                    steps.push((Step::Close, "]".into()));
                }
                if alt.len() < limits.propositions.max(1) {
                    for (i, q) in quoted.iter().enumerate() {
                        let taken = alt
                            .iter()
                            .any(|&j| subject(&props[j]) == subject(&props[i]));
                        if !taken {
                            steps.push((Step::Add(i), format!(", {q}")));
                        }
                    }
                }
            }
        }
        if steps.is_empty() {
            // An alternative that repeats an earlier one and cannot grow: close it and end (the
            // repeat adds nothing to the disjunction).
            text.push_str("]]");
            return Ok(RankedGoal {
                text,
                calls,
                scored,
            });
        }
        let continuations: Vec<String> = steps.iter().map(|(_, c)| c.clone()).collect();
        let scores = score(&format!("{prompt}{text}"), &continuations)?;
        calls += 1;
        scored += continuations.len();
        let best = scores
            .iter()
            .enumerate()
            .filter(|(_, s)| s.is_finite())
            .max_by(|a, b| a.1.total_cmp(b.1))
            .map_or(0, |(i, _)| i);
        let (step, cont) = &steps[best];
        text.push_str(cont);
        match step {
            Step::Open(i) => open = Some(vec![*i]),
            Step::Add(i) => {
                if let Some(alt) = open.as_mut() {
                    alt.push(*i);
                }
            }
            Step::Close => {
                if let Some(mut alt) = open.take() {
                    alt.sort_unstable();
                    done.push(alt);
                }
            }
            Step::End => {
                return Ok(RankedGoal {
                    text,
                    calls,
                    scored,
                });
            }
        }
    }
    // The step bound was reached (or an alternative could not close): close what is open.
    if open.is_some() {
        text.push(']');
    }
    text.push(']');
    Ok(RankedGoal {
        text,
        calls,
        scored,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::goal::predict;

    fn objs() -> Vec<String> {
        ["table", "rack", "hook", "red_box", "blue_box"]
            .map(String::from)
            .to_vec()
    }

    #[test]
    fn grounded_skills_and_propositions_cover_the_scene_and_parse() {
        let o = objs();
        let skills = grounded_skills(&o);
        // hook: pick + 2 places; each box: pick + 2 places + pull + push.
        assert_eq!(skills.len(), 3 + 2 * 5);
        for s in &skills {
            crate::scene::read_call(s, &o).unwrap_or_else(|e| panic!("{s}: {e:?}"));
        }
        assert!(skills.contains(&"push(blue_box, hook, rack)".to_string()));
        assert!(!skills.iter().any(|s| s.starts_with("pull(hook")));
        let props = goal_propositions(&o);
        assert_eq!(props.len(), 3 * 4);
        for p in &props {
            crate::goal::read_proposition(p, &o).unwrap_or_else(|e| panic!("{p}: {e:?}"));
        }
        assert_eq!(subject("on(red_box, rack)"), "red_box");
        assert_eq!(subject("inhand(hook)"), "hook");
    }

    /// A scorer that prefers a fixed answer text: a continuation scores 0 when the text so far
    /// plus it is a prefix of `want`, else -10 - its length (so `]` beats a wrong proposition).
    fn scorer(want: &'static str) -> impl FnMut(&str, &[String]) -> Result<Vec<f64>> {
        move |prompt: &str, conts: &[String]| {
            let so_far = prompt.strip_prefix("Q:").unwrap_or(prompt);
            Ok(conts
                .iter()
                .map(|c| {
                    if want.starts_with(&format!("{so_far}{c}")) {
                        0.0
                    } else {
                        -10.0 - c.len() as f64
                    }
                })
                .collect())
        }
    }

    #[test]
    fn rank_goal_decodes_the_preferred_answer_through_the_grammar() {
        let o = objs();
        let want = " [['on(red box, rack)'], ['on(blue box, rack)', 'on(hook, table)']]";
        let mut s = scorer(want);
        let r = rank_goal("Q:", &o, GoalLimits::default(), &mut s).unwrap();
        assert_eq!(r.text, want);
        assert!(r.calls >= 6 && r.scored > r.calls);
        let g = predict(&r.text, &o);
        assert!(g.dropped.is_empty(), "{:?}", g.dropped);
        assert_eq!(
            g.goal.alternatives,
            vec![
                vec!["on(red_box, rack)".to_string()],
                vec!["on(blue_box, rack)".to_string(), "on(hook, table)".into()]
            ]
        );
    }

    #[test]
    fn rank_goal_stays_within_its_limits_for_any_scorer() {
        let o = objs();
        // A scorer that always prefers the longest continuation never chooses `]` voluntarily.
        let mut longest = |_: &str, conts: &[String]| -> Result<Vec<f64>> {
            Ok(conts.iter().map(|c| c.len() as f64).collect())
        };
        let limits = GoalLimits {
            alternatives: 2,
            propositions: 2,
        };
        let r = rank_goal("Q:", &o, limits, &mut longest).unwrap();
        let g = predict(&r.text, &o);
        assert!(g.dropped.is_empty(), "{}: {:?}", r.text, g.dropped);
        assert!(g.goal.alternatives.len() <= 2, "{}", r.text);
        assert!(
            g.goal.alternatives.iter().all(|a| a.len() <= 2),
            "{}",
            r.text
        );
        // One proposition per object in an alternative.
        for a in &g.goal.alternatives {
            let mut subjects: Vec<&str> = a.iter().map(|p| subject(p)).collect();
            subjects.dedup();
            assert_eq!(subjects.len(), a.len(), "{}", r.text);
        }
        // NaN scores do not break the choice.
        let mut nan =
            |_: &str, conts: &[String]| -> Result<Vec<f64>> { Ok(vec![f64::NAN; conts.len()]) };
        let r = rank_goal("Q:", &o, limits, &mut nan).unwrap();
        assert!(predict(&r.text, &o).dropped.is_empty(), "{}", r.text);
    }
}
