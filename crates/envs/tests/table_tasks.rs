//! Table-domain tasks (data files) and the scene sampler.

use vigil_envs::EnvError;
use vigil_envs::table::predicates::holds;
use vigil_envs::table::sampler::{SamplerConfig, sample_scene};
use vigil_envs::table::tasks::{Suite, Task, builtin_task, builtin_tasks};
use vigil_envs::table::{TableConfig, parse_plan};

#[test]
fn sixteen_builtin_tasks_load_and_validate() {
    let tasks = builtin_tasks().unwrap();
    assert_eq!(tasks.len(), 16);
    let stap = tasks.iter().filter(|t| t.suite == Suite::Stap).count();
    assert_eq!(stap, 9);
    for t in &tasks {
        if t.suite == Suite::Stap {
            let plan = parse_plan(&t.skeleton.join(" ")).unwrap();
            assert_eq!(plan.len(), t.skeleton.len(), "{}", t.name);
        } else {
            assert!(t.instruction.is_some() && !t.goal.is_empty(), "{}", t.name);
        }
    }
    assert_eq!(builtin_task("lh_lg_po_2").unwrap().goal.len(), 3);
    assert!(builtin_task("nope").is_err());
}

#[test]
fn task_errors_name_the_file_field_and_value() {
    let text = r#"
name = "t"
suite = "stap"
objects = ["rack", "red_box"]
initial = ["on(red_box, rack)", "levitating(red_box)"]
skeleton = ["pick(red_box)"]
"#;
    let err = Task::parse(text, "bad.toml").unwrap_err();
    match &err {
        EnvError::InvalidTask {
            file, field, value, ..
        } => {
            assert_eq!((file.as_str(), field.as_str()), ("bad.toml", "initial[1]"));
            assert!(value.contains("levitating"), "{value}");
        }
        other => panic!("unexpected {other}"),
    }
    let text = text.replace("levitating(red_box)", "on(blue_box, rack)");
    let msg = Task::parse(&text, "bad.toml").unwrap_err().to_string();
    assert!(
        msg.contains("initial[1]") && msg.contains("blue_box"),
        "{msg}"
    );
    let text = "name = \"t\"\nsuite = \"stap\"\ninitial = []\ncolour = 3\n";
    assert!(
        Task::parse(text, "x.toml")
            .unwrap_err()
            .to_string()
            .contains("x.toml")
    );
}

#[test]
fn every_task_samples_a_scene_satisfying_its_specification() {
    let config = TableConfig::default();
    for t in builtin_tasks().unwrap() {
        let state = sample_scene(
            &t.initial,
            &t.objects,
            7,
            &SamplerConfig::default(),
            &config,
        )
        .unwrap_or_else(|e| panic!("{}: {e}", t.name));
        for p in &t.initial {
            assert!(
                holds(&state, p).unwrap(),
                "{}: {p} fails in the sampled scene",
                t.name
            );
        }
        assert_eq!(state.objects.len(), t.objects.len() + 1, "{}", t.name);
    }
}

/// Every initial proposition of every task holds in 100 sampled scenes per task (seeds 0..100).
#[test]
fn a_hundred_scenes_per_task_satisfy_every_initial_proposition() {
    let config = TableConfig::default();
    for t in builtin_tasks().unwrap() {
        for seed in 0..100 {
            let state = sample_scene(
                &t.initial,
                &t.objects,
                seed,
                &SamplerConfig::default(),
                &config,
            )
            .unwrap_or_else(|e| panic!("{} seed {seed}: {e}", t.name));
            for p in &t.initial {
                let (negated, body) = match p.strip_prefix("not ") {
                    Some(b) => (true, b),
                    None => (false, p.as_str()),
                };
                assert!(
                    holds(&state, body).unwrap() != negated,
                    "{} seed {seed}: {p} fails in the sampled scene",
                    t.name
                );
            }
        }
    }
}

/// The task files match the reference's (STAP sim_domains) where the issue found them apart.
#[test]
fn tasks_carry_the_reference_propositions() {
    let has = |task: &str, p: &str| builtin_task(task).unwrap().initial.iter().any(|q| q == p);
    let rp0 = builtin_task("rearrangement_push_0").unwrap();
    assert_eq!(rp0.objects, ["rack", "hook", "cyan_box"]);
    assert_eq!(
        rp0.skeleton,
        [
            "pick(cyan_box)",
            "place(cyan_box, table)",
            "pick(hook)",
            "push(cyan_box, hook, rack)"
        ]
    );
    assert!(has("rearrangement_push_0", "nonblocking(rack, hook)"));
    let rp1 = builtin_task("rearrangement_push_1").unwrap();
    assert_eq!(rp1.skeleton[0], "pick(red_box)");
    assert_eq!(rp1.skeleton[2], "pick(cyan_box)");
    assert_eq!(rp1.skeleton[5], "push(yellow_box, hook, rack)");
    for (task, props) in [
        (
            "hook_reach_0",
            &[
                "free(hook)",
                "free(blue_box)",
                "nonblocking(blue_box, rack)",
            ][..],
        ),
        (
            "hook_reach_1",
            &[
                "free(yellow_box)",
                "free(blue_box)",
                "nonblocking(yellow_box, rack)",
                "nonblocking(yellow_box, blue_box)",
            ],
        ),
        (
            "hook_reach_2",
            &[
                "free(red_box)",
                "nonblocking(red_box, rack)",
                "nonblocking(red_box, cyan_box)",
            ],
        ),
        (
            "constrained_packing_0",
            &["free(yellow_box)", "free(red_box)"],
        ),
        (
            "constrained_packing_2",
            &["free(red_box)", "free(blue_box)"],
        ),
        (
            "lh_1",
            &["infront(yellow_box, rack)", "infront(blue_box, rack)"],
        ),
    ] {
        for p in props {
            assert!(has(task, p), "{task} lacks {p}");
        }
    }
    assert_eq!(
        builtin_task("lh_lg_po_2").unwrap().instruction.as_deref(),
        Some("How would you move two primary colored boxes to the rack?")
    );
}

#[test]
fn sampling_is_deterministic_per_seed_and_reports_unsatisfiable_specs() {
    let t = builtin_task("hook_reach_1").unwrap();
    let cfg = SamplerConfig::default();
    let table = TableConfig::default();
    let a = sample_scene(&t.initial, &t.objects, 3, &cfg, &table).unwrap();
    let b = sample_scene(&t.initial, &t.objects, 3, &cfg, &table).unwrap();
    let c = sample_scene(&t.initial, &t.objects, 4, &cfg, &table).unwrap();
    assert_eq!(a, b);
    assert_ne!(a, c);
    let spec = vec![
        "inworkspace(red_box)".to_owned(),
        "beyondworkspace(red_box)".to_owned(),
    ];
    let cfg = SamplerConfig {
        max_tries: 20,
        ..cfg
    };
    let err = sample_scene(&spec, &[], 0, &cfg, &table).unwrap_err();
    let msg = err.to_string();
    assert!(
        matches!(err, EnvError::Unsatisfiable { tries: 20, .. })
            && msg.contains("beyondworkspace(red_box)"),
        "{msg}"
    );
    assert!(sample_scene(&["on(pink_box, table)".to_owned()], &[], 0, &cfg, &table).is_err());
}

#[test]
fn skill_envs_sample_held_objects_and_run_one_step() {
    use vigil_core::Env as _;
    use vigil_envs::table::Primitive;
    use vigil_envs::table::skill_env::{SkillEnv, SkillEnvConfig};
    let config = SkillEnvConfig {
        primitive: Primitive::parse("place(red_box, rack)").unwrap(),
        objects: vec!["rack".into(), "red_box".into(), "blue_box".into()],
        initial: vec![
            "on(rack, table)".into(),
            "inworkspace(rack)".into(),
            "on(blue_box, table)".into(),
        ],
        held: Some("red_box".into()),
        held_config: vigil_envs::table::held::HeldConfig::default(),
        table: TableConfig::default(),
        sampler: SamplerConfig::default(),
    };
    let mut env = SkillEnv::new(config.clone()).unwrap();
    let obs = env.reset(5);
    assert_eq!(obs.len(), 96);
    assert_eq!(env.state().held(), Some("red_box"));
    assert!(holds(env.state(), "inhand(red_box)").unwrap());
    let mut again = SkillEnv::new(config).unwrap();
    assert_eq!(again.reset(5), obs);
    // The rack's centre, 1 cm above its top.
    let step = env.step(&[0.0, 0.0, -0.8, -0.5]).unwrap();
    assert!(
        step.terminated && step.info.success,
        "{:?}",
        step.info.failure
    );
    assert_eq!(step.reward, 1.0);
    assert!(env.step(&[0.0; 3]).is_err());
    // Out of [-1, 1]: an error naming the value, not a silent clamp.
    let msg = env.step(&[0.0, 0.0, 9.0, 0.0]).unwrap_err().to_string();
    assert!(msg.contains("action[2] = 9"), "{msg}");
    // The hook in hand at a seeded handle grasp.
    let pull = SkillEnvConfig {
        primitive: Primitive::parse("pull(blue_box, hook)").unwrap(),
        objects: vec!["hook".into(), "blue_box".into()],
        initial: vec![
            "on(blue_box, table)".into(),
            "beyondworkspace(blue_box)".into(),
        ],
        held: Some("hook".into()),
        held_config: vigil_envs::table::held::HeldConfig::default(),
        table: TableConfig::default(),
        sampler: SamplerConfig::default(),
    };
    let mut env = SkillEnv::new(pull).unwrap();
    env.reset(1);
    assert!(holds(env.state(), "inhand(hook)").unwrap());
    assert!(holds(env.state(), "beyondworkspace(blue_box)").unwrap());
    assert!(env.step(&[0.0, 0.0, 0.0, 0.0]).unwrap().terminated);
}
