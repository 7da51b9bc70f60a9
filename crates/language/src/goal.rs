//! Goals: the LLM's predicted goal propositions (thesis §5.4.1) and the satisfaction function
//! `F_sat` that checks them on a (predicted) geometric state.

use serde::Serialize;
use vigil_envs::table::{Primitive, TableState, predicates::holds};
use vigil_plan::tamp::{SymbolicDomain, SymbolicState, parse_atom};

use crate::pylit;
use crate::scene::{Grammar, Rejected, prompt_name, py_list, read_grounded};

/// The predicates a goal may use, with their arity: the scene description's (thesis app. D.2).
pub const GOAL_PREDICATES: [(&str, usize); 3] = [("on", 2), ("under", 2), ("inhand", 1)];

const PROPOSITIONS: Grammar = Grammar {
    shape: "a proposition like on(red box, rack)",
    names: &GOAL_PREDICATES,
    kind: "a goal predicate (on, under, inhand)",
};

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

    /// Up to `max` symbolic plans from `start` (the scene `state`'s symbolic state, or one a plan
    /// reaches) to any alternative, shortest first, at most `max_depth` steps: breadth-first search
    /// per alternative ([`SymbolicDomain::skeletons`]). Once `max` are kept, later alternatives are
    /// searched only as deep as the longest kept one, since nothing longer can enter.
    ///
    /// # Errors
    /// [`crate::LanguageError::Plan`] for a proposition the PDDL domain cannot express.
    pub fn skeletons(
        &self,
        domain: &SymbolicDomain,
        state: &TableState,
        start: &SymbolicState,
        max: usize,
        max_depth: usize,
    ) -> crate::Result<Vec<Vec<Primitive>>> {
        let mut all: Vec<Vec<Primitive>> = Vec::new();
        for alt in &self.alternatives {
            let atoms = alt
                .iter()
                .map(|p| parse_atom(p))
                .collect::<vigil_plan::Result<Vec<_>>>()?;
            let depth = if all.len() >= max {
                all.last().map_or(max_depth, Vec::len)
            } else {
                max_depth
            };
            all.extend(domain.skeletons(state, start, &atoms, max, depth)?);
            all.sort_by_key(Vec::len);
            all.dedup();
            all.truncate(max);
        }
        Ok(all)
    }

    /// The goal as the prompts write it: `[['on(red box, rack)'], ...]`.
    pub fn prompt_text(&self) -> String {
        let inner: Vec<String> = self
            .alternatives
            .iter()
            .map(|alt| py_list(&alt.iter().map(|p| prompt_name(p)).collect::<Vec<_>>()))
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
    let (name, args) = read_grounded(text, objects, PROPOSITIONS)?;
    if args.len() == 2 && args[0] == args[1] {
        return Err(Rejected {
            text: text.to_string(),
            reason: format!("relates `{}` to itself", args[0]),
        });
    }
    Ok(format!("{name}({})", args.join(", ")))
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
