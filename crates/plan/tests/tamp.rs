//! The TAMP layer: the PDDL domain, symbolic states of real scenes, skeleton search, goals, and one
//! TAMP episode with the shipped skills.

use std::path::PathBuf;

use vigil_envs::table::TableConfig;
use vigil_envs::table::tasks::builtin_task;
use vigil_plan::run::{Runner, default_goal, sample_instance, skeleton_of};
use vigil_plan::tamp::{SymbolicDomain, parse_atom};
use vigil_plan::{Method, PlannerConfig, SkillLibrary};

fn atom(p: &str, args: &[&str]) -> (String, Vec<String>) {
    (p.to_owned(), args.iter().map(|a| (*a).to_owned()).collect())
}

#[test]
fn the_domain_parses_and_observes_real_scenes() {
    let d = SymbolicDomain::table().unwrap();
    assert_eq!(d.action_names(), ["pick", "place", "pull", "push"]);
    let table = TableConfig::default();
    let task = builtin_task("hook_reach_0").unwrap();
    let state = sample_instance(&task, 0, &table).unwrap();
    let s = d.observe(&state).unwrap();
    assert!(
        s.0.contains(&atom("beyondworkspace", &["blue_box"])),
        "{s:?}"
    );
    assert!(s.0.contains(&atom("on", &["blue_box", "table"])), "{s:?}");
    assert!(s.0.contains(&atom("on", &["hook", "table"])), "{s:?}");
    assert!(
        !s.0.iter().any(|a| a.0 == "inhand"),
        "nothing is held: {s:?}"
    );
}

#[test]
fn skeletons_reach_the_goal_shortest_first_and_include_the_tasks_own() {
    let d = SymbolicDomain::table().unwrap();
    let table = TableConfig::default();
    // Rearrangement Push 0's own skeleton first moves the cyan box in front of the rack (a geometric
    // need the PDDL does not state), so the search's skeletons differ from it there.
    for (name, has_own) in [
        ("hook_reach_0", true),
        ("constrained_packing_0", true),
        ("rearrangement_push_0", false),
    ] {
        let task = builtin_task(name).unwrap();
        let state = sample_instance(&task, 1, &table).unwrap();
        let start = d.observe(&state).unwrap();
        let goal = default_goal(&task, &state).unwrap();
        assert!(!goal.is_empty(), "{name}: empty goal");
        let found = d.skeletons(&state, &start, &goal, 6, 8).unwrap();
        assert!(!found.is_empty(), "{name}: no skeleton");
        let own: Vec<String> = skeleton_of(&task, None)
            .unwrap()
            .iter()
            .map(ToString::to_string)
            .collect();
        let texts: Vec<Vec<String>> = found
            .iter()
            .map(|s| s.iter().map(ToString::to_string).collect())
            .collect();
        assert_eq!(
            texts.contains(&own),
            has_own,
            "{name}: {own:?} vs {texts:?}"
        );
        for w in found.windows(2) {
            assert!(w[0].len() <= w[1].len(), "{name}: not shortest first");
        }
        for sk in &found {
            let achieved = d.achieved(&state, &start, sk).unwrap();
            for g in &goal {
                assert!(
                    achieved.contains(g) || start.0.contains(g),
                    "{name}: {sk:?} misses {g:?}"
                );
            }
        }
    }
    // Constrained Packing 0: both orders of the two boxes come first.
    let task = builtin_task("constrained_packing_0").unwrap();
    let state = sample_instance(&task, 1, &table).unwrap();
    let start = d.observe(&state).unwrap();
    let goal = vec![
        atom("on", &["yellow_box", "rack"]),
        atom("on", &["red_box", "rack"]),
    ];
    let found = d.skeletons(&state, &start, &goal, 2, 8).unwrap();
    assert_eq!(found.len(), 2);
    assert!(found.iter().all(|s| s.len() == 4));
    assert_ne!(found[0], found[1]);
}

/// H3's blocking case: in lh_1 the yellow and blue boxes stand in front of the rack, so the push of the
/// cyan box needs them moved first; and the crowded-rack scene file loads and samples.
#[test]
fn boxes_in_front_of_the_rack_must_move_before_a_push_and_task_files_load() {
    let d = SymbolicDomain::table().unwrap();
    let table = TableConfig::default();
    let task = builtin_task("lh_1").unwrap();
    let state = sample_instance(&task, 0, &table).unwrap();
    let start = d.observe(&state).unwrap();
    assert!(
        start.0.contains(&atom("infront", &["yellow_box", "rack"])),
        "{start:?}"
    );
    let goal = default_goal(&task, &state).unwrap();
    assert_eq!(goal, vec![atom("under", &["cyan_box", "rack"])]);
    let found = d.skeletons(&state, &start, &goal, 5, 8).unwrap();
    assert!(!found.is_empty());
    for sk in &found {
        let calls: Vec<String> = sk.iter().map(ToString::to_string).collect();
        assert_eq!(calls.len(), 6, "{calls:?}");
        for b in ["yellow_box", "blue_box"] {
            assert!(
                calls.contains(&format!("pick({b})")),
                "{b} not moved: {calls:?}"
            );
        }
        assert_eq!(calls.last().unwrap(), "push(cyan_box, hook, rack)");
    }
    let file = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tasks/h3_crowded_rack.toml");
    let crowded = vigil_envs::table::tasks::Task::from_file(&file).unwrap();
    let state = sample_instance(&crowded, 0, &table).unwrap();
    let start = d.observe(&state).unwrap();
    assert!(start.0.contains(&atom("on", &["blue_box", "rack"])));
    assert!(start.0.contains(&atom("on", &["cyan_box", "rack"])));
}

#[test]
fn bad_goals_are_named() {
    let d = SymbolicDomain::table().unwrap();
    let table = TableConfig::default();
    let task = builtin_task("hook_reach_0").unwrap();
    let state = sample_instance(&task, 0, &table).unwrap();
    let start = d.observe(&state).unwrap();
    let e = d
        .skeletons(&state, &start, &[atom("on", &["purple_box", "rack"])], 1, 4)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("purple_box") && e.contains("not in the scene"),
        "{e}"
    );
    let e = d
        .skeletons(&state, &start, &[atom("stacked", &["blue_box"])], 1, 4)
        .unwrap_err()
        .to_string();
    assert!(e.contains("stacked"), "{e}");
    let e = d
        .skeletons(&state, &start, &[atom("on", &["blue_box"])], 1, 4)
        .unwrap_err()
        .to_string();
    assert!(e.contains("2 arguments"), "{e}");
    let e = parse_atom("on red_box").unwrap_err().to_string();
    assert!(e.contains("on red_box"), "{e}");
    assert!(
        SymbolicDomain::parse("(define (domain x)")
            .unwrap_err()
            .to_string()
            .contains("does not parse")
    );
}

#[test]
fn a_tamp_episode_plans_every_skeleton_and_executes_the_best() {
    let lib = SkillLibrary::load_all(
        &PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../models/table-skills"),
    )
    .unwrap();
    let table = TableConfig::default();
    let task = builtin_task("constrained_packing_0").unwrap();
    let state = sample_instance(&task, 2, &table).unwrap();
    let runner = Runner {
        library: &lib,
        planner: PlannerConfig {
            method: Method::PolicyCem,
            samples: Some(200),
            iterations: 3,
            ..PlannerConfig::default()
        },
        closed_loop: false,
        table,
    };
    let goal = default_goal(&task, &state).unwrap();
    let (a, visited) = runner.tamp(&task, &state, &goal, 3, 8, 2).unwrap();
    let (b, _) = runner.tamp(&task, &state, &goal, 3, 8, 2).unwrap();
    // The same seed gives the same search, predictions, choice and execution (times aside).
    assert_eq!(
        (&a.skeletons, &a.predicted, a.chosen, a.success),
        (&b.skeletons, &b.predicted, b.chosen, b.success)
    );
    assert_eq!(
        a.episode.as_ref().map(|e| &e.steps),
        b.episode.as_ref().map(|e| &e.steps)
    );
    assert!((2..=3).contains(&a.skeletons.len()), "{:?}", a.skeletons);
    assert_eq!(a.predicted.len(), a.skeletons.len());
    let c = a.chosen.unwrap();
    assert!(a.predicted.iter().all(|p| *p <= a.predicted[c]));
    let ep = a.episode.as_ref().unwrap();
    assert_eq!(ep.steps[0].call, a.skeletons[c][0]);
    assert_eq!(visited.len(), ep.steps.len() + 1);
}
