//! The language planners on the shipped skill library: with the scripted (TAMP) proposer, and with
//! fake language models that answer garbage.

use std::path::Path;
use std::sync::Mutex;

use vigil_envs::table::tasks::builtin_task;
use vigil_envs::table::{Primitive, TableConfig};
use vigil_language::planner::{Feasibility, hand_allows};
use vigil_language::run::true_goal;
use vigil_language::{
    AnswerMode, LlmProposer, LlmSettings, Method, Outcome, ScriptedProposer, T2mConfig, T2mRunner,
};
use vigil_models::{ContinuationScore, FinishReason, Generation, LanguageModel};
use vigil_plan::SkillLibrary;
use vigil_plan::run::sample_instance;

fn library() -> SkillLibrary {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../models/table-skills");
    SkillLibrary::load_all(&dir).expect("the shipped skill models")
}

fn config(method: Method) -> T2mConfig {
    let mut c = T2mConfig {
        method,
        ..T2mConfig::default()
    };
    // A small STAP budget keeps the test quick; the planners' logic is the same.
    c.stap.samples = Some(200);
    c.stap.iterations = 2;
    c
}

/// With the TAMP planner proposing, every plan-ahead method returns a plan whose predicted states
/// reach the true goal, executes it, and the episode is the same for the same seed.
#[test]
fn scripted_proposals_give_goal_reaching_plans_deterministically() {
    let lib = library();
    let table = TableConfig::default();
    let task = builtin_task("lg_po_0").unwrap();
    let state = sample_instance(&task, 0, &table).unwrap();
    for method in [Method::Hybrid, Method::Shooting, Method::Greedy] {
        let runner = T2mRunner {
            library: &lib,
            config: config(method),
            table,
        };
        let run = || {
            let mut p = ScriptedProposer::new(&state, true_goal(&task), 10).unwrap();
            runner.run(&task, &state, 0, &mut p).unwrap()
        };
        let ((a, visited), (b, _)) = (run(), run());
        // The visited states are the initial one and one per executed skill.
        assert_eq!(visited.len(), 1 + a.executed.len(), "{method:?}");
        assert_eq!(a.plan, b.plan, "{method:?}");
        assert_eq!(a.outcome, b.outcome, "{method:?}");
        assert_eq!(a.executed, b.executed, "{method:?}");
        let planned = a.planned.as_ref().unwrap();
        if let Some(p) = &planned.plan {
            // The plan ends with a box placed on the rack: the only way lg_po_0's goal holds.
            let last = p.skeleton.last().unwrap().to_string();
            assert!(
                last.starts_with("place(") && last.ends_with(", rack)"),
                "{method:?}: {last}"
            );
            assert!(!a.executed.is_empty());
            assert_ne!(a.outcome, Outcome::PlanningFailure);
        } else {
            assert_eq!(a.outcome, Outcome::PlanningFailure);
            assert!(planned.failure.is_some());
        }
        assert_eq!(a.llm.generate_calls, 0);
        assert!(a.stap_calls > 0);
        assert!((0.0..=1.0).contains(&a.subgoal_completion));
    }
}

/// A model that answers from a script (the same text for every call after it runs out), scoring
/// every continuation by its length.
struct Scripted {
    answers: Mutex<Vec<String>>,
    last: String,
}

impl Scripted {
    fn new(answers: &[&str]) -> Self {
        Self {
            answers: Mutex::new(answers.iter().rev().map(|s| (*s).to_string()).collect()),
            last: answers.last().map(|s| (*s).to_string()).unwrap_or_default(),
        }
    }
}

impl LanguageModel for Scripted {
    fn name(&self) -> String {
        "scripted-test".into()
    }
    fn generate(
        &self,
        _: &str,
        _: &[String],
        _: usize,
        _: f64,
    ) -> vigil_models::Result<Generation> {
        let text = self
            .answers
            .lock()
            .unwrap()
            .pop()
            .unwrap_or_else(|| self.last.clone());
        Ok(Generation {
            text,
            tokens: Some(3),
            finish_reason: FinishReason::Stop,
        })
    }
    fn score_detailed(
        &self,
        _: &str,
        cs: &[String],
    ) -> vigil_models::Result<Vec<ContinuationScore>> {
        Ok(cs
            .iter()
            .map(|c| ContinuationScore {
                logprob: -(c.len() as f64) / 4.0,
                tokens: vec![c.clone()],
                token_logprobs: vec![-(c.len() as f64) / 4.0],
            })
            .collect())
    }
}

/// Garbage, empty answers, unknown objects and a goal that never holds are outcomes with their
/// reasons, never errors or panics, and the search stays within its depth.
#[test]
fn bad_answers_are_recorded_outcomes() {
    let lib = library();
    let table = TableConfig::default();
    let task = builtin_task("lg_po_0").unwrap();
    let state = sample_instance(&task, 1, &table).unwrap();
    let cases: [(&str, &[&str], Method); 5] = [
        ("garbage goal", &["%%% not a list"], Method::Hybrid),
        ("empty answers", &[""], Method::Greedy),
        (
            "unknown objects",
            &["[['on(green box, rack)']]"],
            Method::Hybrid,
        ),
        (
            // A goal that cannot hold (the rack on a box), then proposals of unknown objects.
            "impossible goal",
            &[
                "[['on(rack, red box)']]",
                "['pick(green box)', 'fly(hook)']",
            ],
            Method::Greedy,
        ),
        ("myopic garbage", &["[[[[", "nonsense"], Method::Saycan),
    ];
    for (name, answers, method) in cases {
        let mut c = config(method);
        c.max_depth = 3;
        let runner = T2mRunner {
            library: &lib,
            config: c,
            table,
        };
        let mut p = LlmProposer::new(Scripted::new(answers), LlmSettings::default());
        let (ep, _) = runner.run(&task, &state, 1, &mut p).unwrap();
        assert!(!ep.success, "{name}");
        assert!(ep.plan.len() <= 3, "{name}: {:?}", ep.plan);
        if method.plans_ahead() {
            assert_eq!(ep.outcome, Outcome::PlanningFailure, "{name}");
            let planned = ep.planned.as_ref().unwrap();
            assert!(planned.failure.is_some(), "{name}");
        }
        if name == "unknown objects" {
            let g = ep.goal.as_ref().unwrap();
            assert!(g.goal.is_empty());
            assert!(g.dropped[0].reason.contains("green box"), "{:?}", g.dropped);
        }
        if name == "impossible goal" {
            let it = &ep.planned.as_ref().unwrap().iterations[0];
            assert_eq!(it.rejected.len(), 2, "{:?}", it.rejected);
        }
        assert!(ep.llm.generate_calls >= 1, "{name}");
    }
}

/// Ranked answers (`AnswerMode::Rank`): the goal and the next skills come from scoring alone, are
/// well formed, and the episode generates no text.
#[test]
fn ranked_answers_are_well_formed_and_generate_nothing() {
    let lib = library();
    let table = TableConfig::default();
    let task = builtin_task("lg_po_0").unwrap();
    let state = sample_instance(&task, 1, &table).unwrap();
    let settings = LlmSettings {
        goal_mode: AnswerMode::Rank,
        skill_mode: AnswerMode::Rank,
        ..LlmSettings::default()
    };
    for method in [Method::Greedy, Method::Saycan] {
        let mut c = config(method);
        c.max_depth = 2;
        let runner = T2mRunner {
            library: &lib,
            config: c,
            table,
        };
        let mut p = LlmProposer::new(Scripted::new(&["never generated"]), settings);
        let (ep, _) = runner.run(&task, &state, 1, &mut p).unwrap();
        assert_eq!(ep.llm.generate_calls, 0, "{method:?}");
        assert!(ep.llm.score_calls > 0, "{method:?}");
        assert!(ep.proposer.contains("ranked"), "{}", ep.proposer);
        if let Some(g) = &ep.goal {
            // The scorer prefers short texts: the shortest proposition, one alternative.
            assert!(g.dropped.is_empty(), "{:?}", g.dropped);
            assert_eq!(g.goal.alternatives.len(), 1, "{}", g.raw);
            assert!(g.raw.starts_with(" [['inhand("), "{}", g.raw);
        }
        let iterations = ep
            .planned
            .iter()
            .flat_map(|p| &p.iterations)
            .chain(&ep.decisions);
        let mut n = 0;
        for it in iterations {
            assert!(it.rejected.is_empty(), "{:?}", it.rejected);
            // K proposals (+ stop for the myopic agent), each a grounded call of the scene.
            assert!(it.considered.len() >= 5, "{:?}", it.considered);
            n += 1;
        }
        assert!(n >= 1, "{method:?}");
    }
}

/// The hand check marks a place of an object not in hand as invalid (and so OOD) on the
/// predicted state, and leaves pick-then-place alone.
#[test]
fn the_hand_check_rejects_calls_whose_hand_precondition_fails() {
    let lib = library();
    let table = TableConfig::default();
    let task = builtin_task("lg_po_0").unwrap();
    let state = sample_instance(&task, 0, &table).unwrap();
    let stap = config(Method::Greedy).stap;
    let boxed = state
        .objects
        .iter()
        .find(|o| o.name.ends_with("_box"))
        .map(|o| o.name.clone())
        .unwrap();
    let place = Primitive::parse(&format!("place({boxed}, rack)")).unwrap();
    let pick = Primitive::parse(&format!("pick({boxed})")).unwrap();
    for hand_check in [true, false] {
        let mut f = Feasibility::new(&lib, stap, table, &state, 0);
        f.hand_check = hand_check;
        let v = f.verify(std::slice::from_ref(&place), None).unwrap();
        assert_eq!(v.invalid, vec![true]);
        if hand_check {
            assert!(v.plan.ood[0]);
        }
        let v = f.verify(&[pick.clone(), place.clone()], None).unwrap();
        assert_eq!(v.invalid, vec![false, false], "{:?}", v.predicted_relations);
    }
    let rel = |r: &[&str]| r.iter().map(|s| (*s).to_string()).collect::<Vec<_>>();
    assert!(hand_allows(&pick, &rel(&["on(red_box, table)"])));
    assert!(!hand_allows(&pick, &rel(&["inhand(hook)"])));
    let pull = Primitive::parse(&format!("pull({boxed}, hook)")).unwrap();
    assert!(hand_allows(&pull, &rel(&["inhand(hook)"])));
    assert!(!hand_allows(&pull, &rel(&[&format!("inhand({boxed})")])));
}
