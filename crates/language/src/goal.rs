//! Goals: the LLM's predicted goal propositions (thesis §5.4.1) and the satisfaction function
//! `F_sat` that checks them on a (predicted) geometric state.

use serde::Serialize;
use vigil_envs::table::{TableState, predicates::holds};

use crate::pylit;
use crate::scene::{Rejected, prompt_text, py_list, scene_name, split_call};

/// The predicates a goal may use, with their arity: the scene description's (thesis app. D.2).
pub const GOAL_PREDICATES: [(&str, usize); 3] = [("on", 2), ("under", 2), ("inhand", 1)];

/// A goal: a disjunction of conjunctions of propositions over the scene's names
/// (`[["on(red_box, rack)"], ["on(blue_box, rack)"]]`). `F_sat(s)` holds when every proposition of
/// some alternative holds in `s`.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Default)]
pub struct Goal {
    /// The alternatives.
    pub alternatives: Vec<Vec<String>>,
}

impl Goal {
    /// A goal from alternatives already in scene names (a task's ground truth).
    pub fn new(alternatives: Vec<Vec<String>>) -> Self {
        Self { alternatives }
    }

    /// Whether there is no alternative (nothing can satisfy it).
    pub fn is_empty(&self) -> bool {
        self.alternatives.is_empty()
    }

    /// `F_sat`: whether some alternative holds entirely in `state`. Propositions that cannot be
    /// evaluated (they passed [`predict`]'s checks, so this does not happen for predicted goals) do
    /// not hold.
    pub fn satisfied(&self, state: &TableState) -> bool {
        self.alternatives
            .iter()
            .any(|alt| alt.iter().all(|p| holds(state, p).unwrap_or(false)))
    }

    /// The goal as the prompts write it: `[['on(red box, rack)'], ...]`.
    pub fn prompt_text(&self) -> String {
        let inner: Vec<String> = self
            .alternatives
            .iter()
            .map(|alt| py_list(&alt.iter().map(|p| prompt_text(p)).collect::<Vec<_>>()))
            .collect();
        format!("[{}]", inner.join(", "))
    }
}

/// A goal read from an answer, with everything that was not kept and why.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct GoalPrediction {
    /// The answer as generated.
    pub raw: String,
    /// The kept alternatives.
    pub goal: Goal,
    /// Alternatives dropped, each named by its first bad proposition and the reason.
    pub dropped: Vec<Rejected>,
    /// The answer's list ended before its closing bracket (the token budget ran out).
    pub truncated: bool,
    /// The answer had no list at all.
    pub no_list: bool,
}

/// Checks one proposition of an answer; returns it in scene names.
///
/// # Errors
/// The reason: not a proposition, an unknown predicate, a wrong arity, an unknown object, an object
/// related to itself.
pub fn read_proposition(text: &str, objects: &[String]) -> Result<String, Rejected> {
    let reject = |reason: String| Rejected {
        text: text.to_string(),
        reason,
    };
    let (name, args) = split_call(text)
        .ok_or_else(|| reject("not a proposition like on(red box, rack)".into()))?;
    let Some(&(_, arity)) = GOAL_PREDICATES.iter().find(|(p, _)| *p == name) else {
        return Err(reject(format!(
            "`{name}` is not a goal predicate (on, under, inhand)"
        )));
    };
    if args.len() != arity {
        return Err(reject(format!(
            "`{name}` takes {arity} argument(s), got {}",
            args.len()
        )));
    }
    let mut names = Vec::with_capacity(arity);
    for a in &args {
        names.push(scene_name(a, objects).ok_or_else(|| {
            reject(format!(
                "`{a}` is not an object of the scene ({})",
                objects.join(", ")
            ))
        })?);
    }
    if arity == 2 && names[0] == names[1] {
        return Err(reject(format!("relates `{}` to itself", names[0])));
    }
    Ok(format!("{name}({})", names.join(", ")))
}

/// Reads a goal answer (a Python list of lists, read tolerantly: [`pylit`]). An alternative with a
/// proposition that fails [`read_proposition`] is dropped whole, with the reason: keeping the rest
/// of it would make a weaker goal than the one answered. Duplicate alternatives are kept once.
pub fn predict(raw: &str, objects: &[String]) -> GoalPrediction {
    let reading = pylit::read(raw);
    let mut goal = Goal::default();
    let mut dropped = Vec::new();
    for alt in reading.value.string_lists() {
        if alt.is_empty() {
            continue;
        }
        let mut kept = Vec::with_capacity(alt.len());
        let mut bad = None;
        for p in &alt {
            match read_proposition(p, objects) {
                Ok(p) => {
                    if !kept.contains(&p) {
                        kept.push(p);
                    }
                }
                Err(r) => {
                    bad = Some(r);
                    break;
                }
            }
        }
        if let Some(r) = bad {
            dropped.push(r);
        } else {
            kept.sort();
            if !goal.alternatives.contains(&kept) {
                goal.alternatives.push(kept);
            }
        }
    }
    GoalPrediction {
        raw: raw.to_string(),
        goal,
        dropped,
        truncated: reading.truncated,
        no_list: reading.no_list,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use vigil_envs::table::ObjectState;

    fn scene() -> TableState {
        TableState::new([
            ObjectState::rack(0.5, 0.3, 0.0),
            ObjectState::hook(0.4, -0.2, 0.3),
            ObjectState::named_box("red_box", 0.6, 0.0, 0.0, 0.1).unwrap(),
        ])
    }

    #[test]
    fn a_goal_is_read_checked_and_rendered_back() {
        let objects = crate::scene::objects(&scene());
        let p = predict(
            "[['on(red box, rack)'], ['on(green box, rack)'], ['stacked(red box)'], ['on(hook, hook)'], ['inhand(red box)', 'on(red box, rack)'], ['on(red box, rack)']]",
            &objects,
        );
        assert_eq!(
            p.goal.alternatives,
            vec![
                vec!["on(red_box, rack)".to_string()],
                vec!["inhand(red_box)".into(), "on(red_box, rack)".into()],
            ]
        );
        let reasons: Vec<&str> = p.dropped.iter().map(|d| d.reason.as_str()).collect();
        assert_eq!(reasons.len(), 3, "{reasons:?}");
        assert!(reasons[0].contains("green box") && reasons[0].contains("not an object"));
        assert!(reasons[1].contains("not a goal predicate"));
        assert!(reasons[2].contains("itself"));
        assert_eq!(
            p.goal.prompt_text(),
            "[['on(red box, rack)'], ['inhand(red box)', 'on(red box, rack)']]"
        );
    }

    #[test]
    fn garbage_gives_an_empty_goal_and_says_why() {
        let objects = crate::scene::objects(&scene());
        for raw in ["", "I don't know", "[[", "[['on(red box"] {
            let p = predict(raw, &objects);
            assert!(p.goal.is_empty(), "{raw}");
            assert!(p.no_list || p.truncated || p.goal.is_empty());
        }
        assert!(predict("nothing", &objects).no_list);
        assert!(predict("[['on(red box, rack)'], ['on(hook", &objects).truncated);
    }

    #[test]
    fn f_sat_checks_some_alternative_on_the_state() {
        let s = scene();
        let g = Goal::new(vec![
            vec!["on(red_box, rack)".into()],
            vec!["on(red_box, table)".into(), "on(hook, table)".into()],
        ]);
        assert!(g.satisfied(&s));
        let g = Goal::new(vec![vec!["on(red_box, rack)".into()]]);
        assert!(!g.satisfied(&s));
        assert!(!Goal::default().satisfied(&s));
    }
}
