//! Diagnostic: for tool skills, how often the sketch finds a plausible action and how those execute.
use std::collections::BTreeMap;

use vigil_core::rng::seeded;
use vigil_envs::table::execute;
use vigil_envs::table::proposal::{TOOL_DRAWS, tool_sketch};
use vigil_skills::Skill;
use vigil_skills::generate::{GenerateConfig, sample_scene_of};

fn main() -> anyhow::Result<()> {
    use rand::Rng as _;
    for skill in [Skill::Pull, Skill::Push] {
        let config = GenerateConfig::for_skill(skill);
        let contexts =
            vigil_skills::contexts::skill_contexts(skill, &config.sampler, &config.table)?;
        let (mut none, mut found, mut ok) = (0, 0, 0);
        let mut fails = BTreeMap::new();
        let mut per_ctx: BTreeMap<String, (u32, u32, u32)> = BTreeMap::new();
        for s in 0..300u64 {
            let mut rng = seeded(s + 77);
            let Some((ci, state)) = sample_scene_of(&config, &contexts, s, &mut rng) else {
                continue;
            };
            let call = &contexts[ci].call;
            let obj = call.arguments()[0];
            let e = per_ctx
                .entry(format!("{}:{}", contexts[ci].task, contexts[ci].step))
                .or_default();
            e.0 += 1;
            let mut got = None;
            for _ in 0..TOOL_DRAWS * 3 {
                let a: [f64; 4] = [0; 4].map(|_| rng.random_range(-1.0..=1.0));
                if tool_sketch(&state, call, obj, &a, &config.table).is_some_and(|s| s.plausible) {
                    got = Some(a);
                    break;
                }
            }
            let Some(a) = got else {
                none += 1;
                continue;
            };
            found += 1;
            e.1 += 1;
            let r = execute(&state, call, &a, &config.table);
            if r.success {
                ok += 1;
                e.2 += 1;
            } else if let Some(f) = r.failure {
                *fails.entry(f.kind()).or_insert(0) += 1;
            }
        }
        println!(
            "{skill:?}: no plausible in {} draws: {none}; found {found}, succeeded {ok}; {fails:?}",
            TOOL_DRAWS * 3
        );
        for (k, v) in per_ctx {
            println!("  {k}: scenes {} found {} ok {}", v.0, v.1, v.2);
        }
    }
    Ok(())
}
