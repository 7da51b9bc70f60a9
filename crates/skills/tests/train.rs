//! Training resumes exactly after a kill, refuses another recipe's directory, and the trained model
//! refuses bad inputs and damaged files with the value or file named.

use std::path::Path;

use vigil_skills::data::SkillData;
use vigil_skills::generate::{GenerateConfig, RunOptions, generate};
use vigil_skills::models::{ACTION_DIM, SkillModel};
use vigil_skills::train::{Stage, StageConfig, TrainConfig, train};
use vigil_skills::{Skill, SkillError};

fn dataset(dir: &Path) -> anyhow::Result<SkillData> {
    let mut c = GenerateConfig::for_skill(Skill::Pick);
    c.scenes = 12;
    c.scenes_per_chunk = 6;
    c.actions_per_scene = 4;
    c.seed = 3;
    generate(&c, dir, RunOptions::default())?;
    Ok(SkillData::open(dir, Some(Skill::Pick))?)
}

fn tiny() -> TrainConfig {
    let stage = |steps| StageConfig {
        steps,
        batch: 8,
        lr: 1e-3,
        warmup_steps: 2,
    };
    TrainConfig {
        hidden: vec![16],
        q: stage(12),
        actor: stage(8),
        dynamics: stage(8),
        checkpoint_every: 4,
        eval_every: 4,
        eval_rows: 16,
        ..TrainConfig::default()
    }
}

/// Pick's dataset in `root/data` and its models, trained with [`tiny`], in `root/models`.
fn trained(root: &Path) -> anyhow::Result<(SkillData, std::path::PathBuf)> {
    let data = dataset(&root.join("data"))?;
    let out = root.join("models");
    train(&data, &out, &tiny(), |_| true)?;
    Ok((data, out))
}

fn model_bytes(dir: &Path) -> Vec<Vec<u8>> {
    ["q", "actor", "dynamics"]
        .iter()
        .map(|n| std::fs::read(dir.join("pick").join(format!("{n}.safetensors"))).unwrap())
        .chain([std::fs::read(dir.join("pick").join("model.json")).unwrap()])
        .collect()
}

#[test]
fn a_killed_run_resumes_to_the_same_bytes() -> anyhow::Result<()> {
    let tmp = tempfile::tempdir()?;
    let data = dataset(&tmp.path().join("data"))?;
    let config = tiny();

    let whole = tmp.path().join("whole");
    let r = train(&data, &whole, &config, |_| true)?;
    assert!(!r.stopped);
    let expected = model_bytes(&whole);

    // Killed mid-Q (after step 6: the checkpoint of step 4 stands), then mid-actor (step 5).
    let killed = tmp.path().join("killed");
    let r = train(&data, &killed, &config, |p| {
        !(p.stage == Stage::Q && p.step == 6)
    })?;
    assert!(r.stopped);
    assert!(
        !killed.join("pick").join("model.json").exists(),
        "an interrupted run leaves no model card"
    );
    let r = train(&data, &killed, &config, |p| {
        !(p.stage == Stage::Actor && p.step == 5)
    })?;
    assert!(r.stopped);
    assert!(
        r.resumed_from.contains(&(Stage::Q, 4)),
        "{:?}",
        r.resumed_from
    );
    let r = train(&data, &killed, &config, |_| true)?;
    assert!(!r.stopped);
    assert!(
        r.resumed_from.contains(&(Stage::Actor, 4)),
        "{:?}",
        r.resumed_from
    );
    assert_eq!(
        model_bytes(&killed),
        expected,
        "resumed run differs from the whole one"
    );

    // Another recipe in the same directory is refused, naming the field.
    let mut other = config.clone();
    other.alpha = 0.5;
    let e = train(&data, &killed, &other, |_| true).unwrap_err();
    assert!(matches!(e, SkillError::ConfigMismatch { .. }), "{e}");
    assert!(e.to_string().contains("config.alpha"), "{e}");
    Ok(())
}

#[test]
fn the_model_refuses_bad_inputs_and_damaged_files() -> anyhow::Result<()> {
    let tmp = tempfile::tempdir()?;
    let (data, out) = trained(tmp.path())?;
    let model = SkillModel::load(&out, Skill::Pick)?;

    let states = data.holdout.state[..2 * 96].to_vec();
    let q = model.q_stats(&states, &[0.0; 2 * ACTION_DIM])?;
    assert_eq!(q.len(), 2);
    assert!(
        q.iter()
            .all(|s| (0.0..=1.0).contains(&s.mean) && s.min <= s.mean && s.var >= 0.0)
    );
    let next = model.predict(&states, &[0.0; 2 * ACTION_DIM])?;
    assert_eq!(next.len(), states.len());
    assert!(next.iter().all(|v| (-0.5..=0.5).contains(v)));
    let a = model.act(&states)?;
    assert!(a.iter().all(|v| (-1.0..=1.0).contains(v)));

    let e = model.q_stats(&states[..95], &[0.0; 4]).unwrap_err();
    assert!(e.to_string().contains("states has 95 values"), "{e}");
    let e = model
        .predict(&states[..96], &[9.0, 9.0, 9.0, 9.0])
        .unwrap_err();
    assert!(e.to_string().contains("9 at index 0"), "{e}");

    // Another skill's directory, a damaged card, a truncated weight file.
    let e = SkillModel::load(&out, Skill::Place).unwrap_err();
    assert!(e.to_string().contains("place"), "{e}");
    let card = out.join("pick").join("model.json");
    let text = std::fs::read_to_string(&card)?;
    std::fs::write(
        &card,
        text.replace("\"skill\": \"pick\"", "\"skill\": \"push\""),
    )?;
    let e = SkillModel::load(&out, Skill::Pick).unwrap_err();
    assert!(
        e.to_string().contains("skill") && e.to_string().contains("model.json"),
        "{e}"
    );
    std::fs::write(&card, &text)?;
    let q_file = out.join("pick").join("q.safetensors");
    let bytes = std::fs::read(&q_file)?;
    std::fs::write(&q_file, &bytes[..bytes.len() / 2])?;
    let e = SkillModel::load(&out, Skill::Pick).unwrap_err();
    assert!(e.to_string().contains("q.safetensors"), "{e}");
    Ok(())
}

#[test]
fn evaluation_is_deterministic_and_its_figures_are_consistent() -> anyhow::Result<()> {
    use vigil_skills::eval::{EvalConfig, evaluate_skill};
    let tmp = tempfile::tempdir()?;
    let (data, out) = trained(tmp.path())?;
    let model = SkillModel::load(&out, Skill::Pick)?;
    let config = EvalConfig {
        scenes: 6,
        seed: 5,
        max_sampled: 60,
        invalid_inputs: 12,
    };
    let a = evaluate_skill(&model, Some(&data), &config)?;
    let b = evaluate_skill(&model, Some(&data), &config)?;
    let strip = |mut e: vigil_skills::eval::SkillEval| {
        e.seconds = 0.0;
        e
    };
    assert_eq!(strip(a.clone()), strip(b));
    assert_eq!(a.actor.trials, 6);
    assert_eq!(a.random.trials, 6);
    assert!(a.scenes_sampled >= 6);
    assert_eq!(a.success_rate, a.actor.rate);
    assert!(a.actor.ci95_low <= a.actor.rate && a.actor.rate <= a.actor.ci95_high);
    assert_eq!(a.dynamics_n, a.actor.successes);
    let q = a.q.expect("the dataset was given");
    assert_eq!(q.tuples, data.holdout.len());
    assert!((0.0..=1.0).contains(&q.precision) && (0.0..=1.0).contains(&q.recall));
    let ood = a.ood.expect("pick has invalid inputs (the hand occupied)");
    assert_eq!((ood.valid, ood.invalid), (6, 12));
    assert!(ood.valid_flagged <= 0.2);
    assert!((0.0..=1.0).contains(&ood.invalid_q_mean) && (0.0..=1.0).contains(&ood.valid_q_mean));
    assert!(
        (ood.valid_q_mean - a.actor_q_mean).abs() < 1e-12,
        "both are Q at the actor's action"
    );
    // Per proposal: the held-out tuples split by the proposal column, counts adding up.
    let by: usize = a.q_by_proposal.values().map(|f| f.tuples).sum();
    assert_eq!(by, data.holdout.len());
    for (name, f) in &a.q_by_proposal {
        let code = ["uniform", "object", "local", "actor"]
            .iter()
            .position(|n| n == name)
            .expect("a known proposal name") as u8;
        let n: usize = data
            .holdout
            .proposal
            .iter()
            .map(|p| usize::from(*p == code))
            .sum();
        assert_eq!(f.tuples, n, "{name}");
    }
    // Every failed try of the actor has its failure kind counted.
    let failures: usize = a.actor_failures.values().sum();
    assert_eq!(failures, a.actor.trials - a.actor.successes);
    for r in a.label_flips.values() {
        assert_eq!(r.trials, 6);
    }
    assert_eq!(
        a.label_flips.len(),
        vigil_skills::eval::LABEL_FLIP_SIGMAS.len()
    );
    Ok(())
}

#[test]
fn a_second_round_draws_from_the_actor_and_joins_the_first() -> anyhow::Result<()> {
    use vigil_skills::generate::{ACTOR_PROPOSAL_CODE, ActorDraws, sha256_hex};
    let tmp = tempfile::tempdir()?;
    let (data, models) = trained(tmp.path())?;
    let first = tmp.path().join("data");
    let actor_file = models.join("pick").join("actor.safetensors");
    let mut c = GenerateConfig::for_skill(Skill::Pick);
    c.scenes = 8;
    c.scenes_per_chunk = 4;
    c.actions_per_scene = 4;
    c.seed = 4;
    c.actor = Some(ActorDraws::of(&models, Skill::Pick, 1.0)?);
    assert_eq!(
        c.actor.as_ref().map(|a| a.actor_sha256.clone()),
        Some(sha256_hex(&std::fs::read(&actor_file)?)),
        "the recorded hash is the weights'"
    );
    let (a, b) = (tmp.path().join("r2a"), tmp.path().join("r2b"));
    generate(&c, &a, RunOptions::default())?;
    generate(&c, &b, RunOptions::default())?;
    for k in 0..2 {
        let chunk = |d: &Path| std::fs::read(vigil_skills::generate::chunk_path(d, k)).unwrap();
        assert_eq!(
            chunk(&a),
            chunk(&b),
            "chunk {k}: the same actor gives the same bytes"
        );
    }
    let second = SkillData::open(&a, Some(Skill::Pick))?;
    let all = second.train.proposal.iter().chain(&second.holdout.proposal);
    let actor_draws: usize = all.map(|p| usize::from(*p == ACTOR_PROPOSAL_CODE)).sum();
    assert!(
        actor_draws > 0,
        "share 1.0: the object-relative draws come from the actor"
    );
    assert!(second.summary.counts.by_proposal.contains_key("actor"));
    for v in second.train.action.iter().chain(&second.holdout.action) {
        assert!((-1.0..=1.0).contains(v), "actions stay in [-1, 1]: {v}");
    }

    // Joined: the first round's tuples, then the second's; the hashes of both recorded.
    let joined = SkillData::open_all(&[&first, &a], Skill::Pick)?;
    assert_eq!(joined.train.len(), data.train.len() + second.train.len());
    assert_eq!(
        joined.holdout.len(),
        data.holdout.len() + second.holdout.len()
    );
    assert_eq!(
        joined.train.state[..data.train.state.len()],
        data.train.state[..]
    );
    assert_eq!(
        joined.summary.data_sha256,
        format!(
            "{}+{}",
            data.summary.data_sha256, second.summary.data_sha256
        )
    );

    // Other weights than the recorded ones: refused, the file named.
    std::fs::write(&actor_file, b"not the actor")?;
    let err = generate(&c, &tmp.path().join("r2c"), RunOptions::default()).unwrap_err();
    assert!(matches!(err, SkillError::BadFile { .. }), "{err}");
    assert!(err.to_string().contains("actor.safetensors"), "{err}");
    Ok(())
}
