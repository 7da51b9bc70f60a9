//! STAP on the shipped skill library (`models/table-skills`): exact pruning, determinism, the
//! planners' ordering, episodes, bad input.

use std::path::PathBuf;

use rand::Rng;
use vigil_core::rng::seeded;
use vigil_envs::table::TableConfig;
use vigil_envs::table::tasks::builtin_task;
use vigil_plan::run::{Runner, sample_instance, skeleton_of};
use vigil_plan::{Method, PlannerConfig, Problem, SkillLibrary, StepScore, UqMode};
use vigil_skills::Skill;

fn models() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../models/table-skills")
}

fn library() -> SkillLibrary {
    SkillLibrary::load(&models(), Skill::ALL).expect("the shipped skill library")
}

/// CEM-like candidates: the greedy plan plus N(0, 0.3^2) noise, clipped, and some uniform ones.
fn candidates(problem: &Problem<'_>, n: usize, seed: u64) -> Vec<f32> {
    let mut rng = seeded(seed);
    let greedy = problem.policy_rollout(1, false, &mut rng).unwrap();
    let mut out = Vec::with_capacity(n * greedy.len());
    for i in 0..n {
        for g in &greedy {
            let v = if i % 5 == 4 {
                rng.random_range(-1.0f32..=1.0)
            } else {
                let eps: f32 = rng.sample(rand_distr::StandardNormal);
                0.3f32.mul_add(eps, *g)
            };
            out.push(v.clamp(-1.0, 1.0));
        }
    }
    out
}

#[test]
fn pruned_evaluation_keeps_exactly_the_unpruned_best_candidates() {
    let lib = library();
    let table = TableConfig::default();
    let task = builtin_task("hook_reach_0").unwrap();
    let skeleton = skeleton_of(&task, None).unwrap();
    let state = sample_instance(&task, 3, &table).unwrap();
    for uq in [UqMode::None, UqMode::Threshold, UqMode::Lcb] {
        let score = StepScore {
            uq,
            ..StepScore::default()
        };
        let problem = Problem::new(&lib, &state, &skeleton, score, &table).unwrap();
        let n = 3000;
        let actions = candidates(&problem, n, 7);
        let full = problem.evaluate(&actions, n, None).unwrap();
        let t = skeleton.len();
        assert_eq!(full.q_head_rows, n * t * 8);
        let reversed: Vec<usize> = (0..n).rev().collect();
        for keep in [1, 10] {
            for pruned in [
                problem.evaluate(&actions, n, Some(keep)).unwrap(),
                problem
                    .evaluate_in_order(&actions, n, Some(keep), &reversed)
                    .unwrap(),
            ] {
                let (a, b) = (full.top(keep), pruned.top(keep));
                assert_eq!(a, b, "{uq:?}, keep {keep}: top candidates differ");
                for &i in &a {
                    assert_eq!(
                        full.scores[i].map(f32::to_bits),
                        pruned.scores[i].map(f32::to_bits),
                        "{uq:?}: score of candidate {i}"
                    );
                    for s in 0..t {
                        assert_eq!(
                            full.step_scores[i * t + s].to_bits(),
                            pruned.step_scores[i * t + s].to_bits()
                        );
                    }
                }
                // Every pruned candidate really scores below the k-th best.
                let kth = full.scores[a[keep - 1]].unwrap();
                for i in 0..n {
                    if pruned.scores[i].is_none() {
                        assert!(full.scores[i].unwrap() < kth, "{uq:?}: candidate {i}");
                    }
                }
                assert!(
                    pruned.q_head_rows < full.q_head_rows,
                    "{uq:?}: pruning saved nothing ({} rows)",
                    pruned.q_head_rows
                );
            }
        }
    }
}

/// The planner computes step 0's state share of the first layers once for all candidates
/// (`Mlp::shared_prefix`); its step scores must equal the skill models' own whole-row functions
/// applied along the models' predicted states.
#[test]
fn evaluation_equals_the_models_applied_along_the_predicted_states() {
    let lib = library();
    let table = TableConfig::default();
    let task = builtin_task("hook_reach_0").unwrap();
    let skeleton = skeleton_of(&task, None).unwrap();
    let state = sample_instance(&task, 5, &table).unwrap();
    let problem = Problem::new(&lib, &state, &skeleton, StepScore::default(), &table).unwrap();
    let (n, t_steps) = (40, skeleton.len());
    let actions = candidates(&problem, n, 11);
    let full = problem.evaluate(&actions, n, None).unwrap();
    let mut s = vec![0f32; vigil_envs::table::POLICY_STATE_DIM];
    let mut worst = 0f32;
    for i in 0..n {
        let a = &actions[i * t_steps * 4..(i + 1) * t_steps * 4];
        let worlds = problem.predicted_states(a).unwrap();
        for t in 0..t_steps {
            problem.layout().gather(t, &worlds[t], 1, &mut s);
            let model = lib.get(problem.skills()[t]).unwrap();
            let stats = model.q_stats(&s, &a[t * 4..(t + 1) * 4]).unwrap()[0];
            let got = full.step_mean_q[i * t_steps + t];
            worst = worst.max((got - stats.mean).abs());
            assert!(
                (got - stats.mean).abs() < 1e-4,
                "candidate {i} step {t}: mean Q {got} vs the model's {}",
                stats.mean
            );
            let score = full.step_scores[i * t_steps + t];
            assert!(
                (score - stats.min.clamp(0.0, 1.0)).abs() < 1e-4,
                "candidate {i} step {t}: step score {score} vs min Q {}",
                stats.min
            );
        }
    }
    // Not bit-equal (the shared prefix sums in another order), but far closer than the bound.
    assert!(worst < 1e-4, "largest difference {worst}");
}

#[test]
fn planners_are_deterministic_and_pruning_does_not_change_the_plan() {
    let lib = library();
    let table = TableConfig::default();
    let task = builtin_task("constrained_packing_0").unwrap();
    let skeleton = skeleton_of(&task, None).unwrap();
    let state = sample_instance(&task, 1, &table).unwrap();
    for method in [Method::PolicyCem, Method::RandomCem, Method::PolicyShooting] {
        let config = PlannerConfig {
            method,
            samples: Some(600),
            iterations: 3,
            ..PlannerConfig::default()
        };
        let plan = |prune: bool, seed: u64| {
            let c = PlannerConfig { prune, ..config };
            let p = Problem::new(&lib, &state, &skeleton, c.step_score(), &table).unwrap();
            c.build().unwrap().plan(&p, &mut seeded(seed)).unwrap()
        };
        let a = plan(true, 5);
        let b = plan(true, 5);
        let c = plan(false, 5);
        assert_eq!(a.actions, b.actions, "{method:?}: same seed, same plan");
        assert_eq!(a.actions, c.actions, "{method:?}: pruning changed the plan");
        assert_eq!(a.predicted_success.to_bits(), c.predicted_success.to_bits());
        assert!(a.q_head_rows <= c.q_head_rows);
        assert_ne!(plan(true, 6).actions, a.actions, "{method:?}: seed ignored");
    }
}

#[test]
fn policy_cem_scores_at_least_the_greedy_plan_and_uses_the_true_state() {
    let lib = library();
    let table = TableConfig::default();
    let task = builtin_task("hook_reach_0").unwrap();
    let skeleton = skeleton_of(&task, None).unwrap();
    for seed in 0..3 {
        let state = sample_instance(&task, seed, &table).unwrap();
        let run = |method| {
            let c = PlannerConfig {
                method,
                samples: Some(500),
                iterations: 3,
                ..PlannerConfig::default()
            };
            let p = Problem::new(&lib, &state, &skeleton, c.step_score(), &table).unwrap();
            c.build().unwrap().plan(&p, &mut seeded(seed)).unwrap()
        };
        let greedy = run(Method::Greedy);
        let cem = run(Method::PolicyCem);
        assert!(
            cem.predicted_success >= greedy.predicted_success,
            "seed {seed}: CEM {} < greedy {}",
            cem.predicted_success,
            greedy.predicted_success
        );
        // The predicted success is the product of the step scores.
        let product: f32 = cem.step_q.iter().product();
        assert!((product - cem.predicted_success).abs() < 1e-5);
        // Step 0's state is the true one: the predicted trajectory starts at it.
        let p = Problem::new(&lib, &state, &skeleton, StepScore::default(), &table).unwrap();
        let flat: Vec<f32> = cem.actions.iter().flatten().copied().collect();
        let states = p.predicted_states(&flat).unwrap();
        assert_eq!(states.len(), skeleton.len() + 1);
        assert_ne!(states[0], states[2], "the dynamics moved nothing");
    }
}

#[test]
fn episodes_execute_open_and_closed_loop() {
    let lib = library();
    let table = TableConfig::default();
    let task = builtin_task("hook_reach_0").unwrap();
    let skeleton = skeleton_of(&task, None).unwrap();
    let config = PlannerConfig {
        method: Method::Greedy,
        ..PlannerConfig::default()
    };
    let mut successes = 0;
    for seed in 0..4 {
        let state = sample_instance(&task, seed, &table).unwrap();
        for closed in [false, true] {
            let runner = Runner {
                library: &lib,
                planner: config,
                closed_loop: closed,
                table,
            };
            let (ep, visited) = runner.run_episode(&task, &state, &skeleton, seed).unwrap();
            assert_eq!(visited.len(), ep.steps.len() + 1);
            assert_eq!(
                ep.success,
                ep.steps.len() == skeleton.len() && ep.steps.iter().all(|s| s.success)
            );
            assert_eq!(ep.plans, if closed { ep.steps.len() } else { 1 });
            if let Some(last) = ep.steps.last()
                && !last.success
            {
                assert!(last.failure.is_some());
            }
            successes += usize::from(ep.success);
        }
    }
    assert!(
        successes > 0,
        "greedy never solved hook_reach_0 in 8 episodes"
    );
}

#[test]
fn bad_input_is_named() {
    let lib = library();
    let table = TableConfig::default();
    let task = builtin_task("hook_reach_0").unwrap();
    let state = sample_instance(&task, 0, &table).unwrap();

    let e = skeleton_of(&task, Some("wave(hook)"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("wave"), "{e}");
    let absent = skeleton_of(&task, Some("pick(yellow_box)")).unwrap();
    let e = Problem::new(&lib, &state, &absent, StepScore::default(), &table)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("yellow_box") && e.contains("not in the scene"),
        "{e}"
    );
    let lh = builtin_task("lh_0").unwrap();
    let e = skeleton_of(&lh, None).unwrap_err().to_string();
    assert!(e.contains("--skeleton"), "{e}");

    let only_pick = SkillLibrary::load(&models(), [Skill::Pick]).unwrap();
    let skeleton = skeleton_of(&task, None).unwrap();
    let e = Problem::new(&only_pick, &state, &skeleton, StepScore::default(), &table)
        .unwrap_err()
        .to_string();
    assert!(e.contains("no `pull` model"), "{e}");

    let e = SkillLibrary::load(&models().join("absent"), [Skill::Pick])
        .unwrap_err()
        .to_string();
    assert!(e.contains("absent") && e.contains("model.json"), "{e}");

    let p = Problem::new(&lib, &state, &skeleton, StepScore::default(), &table).unwrap();
    let mut a = vec![0.0f32; skeleton.len() * 4];
    a[5] = 9.0;
    let e = p.evaluate(&a, 1, None).unwrap_err().to_string();
    assert!(e.contains("9 at index 5"), "{e}");
    let e = p.evaluate(&a[..3], 1, None).unwrap_err().to_string();
    assert!(e.contains("3 values"), "{e}");

    let e = Method::parse("astar").unwrap_err().to_string();
    assert!(e.contains("astar") && e.contains("policy-cem"), "{e}");
    let e = UqMode::parse("scod").unwrap_err().to_string();
    assert!(e.contains("scod"), "{e}");
    let c = PlannerConfig {
        elites: 0,
        ..PlannerConfig::default()
    };
    let e = c.build().err().expect("elites 0 is refused").to_string();
    assert!(e.contains("elites"), "{e}");
}
