//! Success rates of uniform random actions per primitive on sampled task scenes (a measurement, not a
//! check; ignored by default). Run with:
//! `cargo test --release -p vigil-envs --test table_rates -- --ignored --nocapture`

use std::collections::BTreeMap;

use rand::Rng as _;
use vigil_envs::table::sampler::{SamplerConfig, sample_scene};
use vigil_envs::table::tasks::builtin_tasks;
use vigil_envs::table::{ObjectKind, Primitive, PrimitiveResult, TableConfig, execute};

#[derive(Default)]
struct Tally {
    runs: u32,
    successes: u32,
    outcomes: BTreeMap<String, u32>,
}

#[test]
#[ignore = "a measurement: prints success rates of uniform actions"]
fn uniform_action_success_rates() {
    let cfg = TableConfig::default();
    let mut rng = vigil_core::rng::seeded(0);
    let mut tallies: BTreeMap<&str, Tally> = BTreeMap::new();
    let mut record = |name: &'static str, r: &PrimitiveResult| {
        let t = tallies.entry(name).or_default();
        t.runs += 1;
        t.successes += u32::from(r.success);
        let kind = r.failure.as_ref().map_or_else(
            || "success".to_owned(),
            |f| {
                serde_json::to_value(f).unwrap()["kind"]
                    .as_str()
                    .unwrap()
                    .to_owned()
            },
        );
        *t.outcomes.entry(kind).or_default() += 1;
    };
    for task in builtin_tasks().unwrap() {
        for seed in 0..30 {
            let s = sample_scene(
                &task.initial,
                &task.objects,
                seed,
                &SamplerConfig::default(),
                &cfg,
            )
            .unwrap();
            let boxes: Vec<String> = s
                .objects
                .iter()
                .filter(|o| o.kind == ObjectKind::Box)
                .map(|o| o.name.clone())
                .collect();
            for b in &boxes {
                let mut u = || -> [f64; 4] { [0; 4].map(|_| rng.random_range(-1.0..=1.0)) };
                let r = execute(&s, &Primitive::Pick { obj: b.clone() }, &u(), &cfg);
                record("pick(box)", &r);
                let held = execute(
                    &s,
                    &Primitive::Pick { obj: b.clone() },
                    &[0.0, 0.0, 0.0, -0.5],
                    &cfg,
                );
                if held.success {
                    for target in ["table", "rack"] {
                        if s.object(target).is_some() {
                            let p = Primitive::Place {
                                obj: b.clone(),
                                target: target.into(),
                            };
                            let r = execute(&held.state, &p, &u(), &cfg);
                            record(
                                if target == "table" {
                                    "place(box, table)"
                                } else {
                                    "place(box, rack)"
                                },
                                &r,
                            );
                        }
                    }
                }
                if s.object("hook").is_some() {
                    let h = execute(
                        &s,
                        &Primitive::Pick { obj: "hook".into() },
                        &[-0.5, 0.15, 0.0, -0.5],
                        &cfg,
                    );
                    if h.success {
                        let pull = Primitive::Pull {
                            obj: b.clone(),
                            hook: "hook".into(),
                        };
                        record("pull(box, hook)", &execute(&h.state, &pull, &u(), &cfg));
                        if s.object("rack").is_some() {
                            let push = Primitive::Push {
                                obj: b.clone(),
                                hook: "hook".into(),
                                rack: "rack".into(),
                            };
                            record(
                                "push(box, hook, rack)",
                                &execute(&h.state, &push, &u(), &cfg),
                            );
                        }
                    }
                }
            }
        }
    }
    for (name, t) in &tallies {
        println!(
            "{name}: {}/{} = {:.3} {:?}",
            t.successes,
            t.runs,
            f64::from(t.successes) / f64::from(t.runs.max(1)),
            t.outcomes
        );
    }
}
