//! Generation is deterministic, shards merge into exactly the single run, interrupted runs resume, and
//! damaged or unfinished datasets are refused with the file named.

use std::path::Path;

use vigil_skills::Skill;
use vigil_skills::SkillError;
use vigil_skills::data::SkillData;
use vigil_skills::generate::{GenerateConfig, RunOptions, chunk_path, generate, merge};

fn small(skill: Skill) -> GenerateConfig {
    let mut c = GenerateConfig::for_skill(skill);
    c.scenes = 10;
    c.scenes_per_chunk = 4;
    c.actions_per_scene = 3;
    c.seed = 7;
    c
}

fn files(dir: &Path) -> Vec<(String, Vec<u8>)> {
    let mut out = vec![(
        "summary.json".to_owned(),
        std::fs::read(dir.join("summary.json")).unwrap(),
    )];
    out.push((
        "config.json".to_owned(),
        std::fs::read(dir.join("config.json")).unwrap(),
    ));
    for k in 0..3 {
        out.push((
            format!("chunk {k}"),
            std::fs::read(chunk_path(dir, k)).unwrap(),
        ));
    }
    out
}

/// Same files, same bytes; a difference names the file (and shows JSON as text).
fn assert_same(a: &Path, b: &Path) {
    for ((name, x), (_, y)) in files(a).into_iter().zip(files(b)) {
        if x != y {
            let (x, y) = (String::from_utf8_lossy(&x), String::from_utf8_lossy(&y));
            let lines: Vec<String> = x
                .lines()
                .zip(y.lines())
                .filter(|(p, q)| p != q)
                .take(5)
                .map(|(p, q)| format!("{p}  vs  {q}"))
                .collect();
            panic!("{name} differs: {lines:?}");
        }
    }
}

#[test]
fn two_shards_merged_equal_one_run_and_resume_completes() -> anyhow::Result<()> {
    let tmp = tempfile::tempdir()?;
    let config = small(Skill::Pick);
    let one = tmp.path().join("one");
    let r = generate(&config, &one, RunOptions::default())?;
    let summary = r.summary.expect("a single run completes");
    assert_eq!(summary.chunks, 3);
    assert_eq!(
        summary.counts.tuples + 3 * summary.counts.skipped_scenes,
        30
    );

    let (a, b) = (tmp.path().join("a"), tmp.path().join("b"));
    let ra = generate(
        &config,
        &a,
        RunOptions {
            shard: (0, 2),
            resume: false,
        },
    )?;
    assert!(ra.summary.is_none(), "half the chunks: incomplete");
    assert!(matches!(
        SkillData::open(&a, Some(Skill::Pick)),
        Err(SkillError::Incomplete { .. })
    ));
    generate(
        &config,
        &b,
        RunOptions {
            shard: (1, 2),
            resume: false,
        },
    )?;
    let merged = tmp.path().join("merged");
    let m = merge(&merged, &[a.clone(), b])?;
    assert!(m.is_some());
    assert_same(&one, &merged);

    // An interrupted run (only shard 0 done) resumed as one run gives the same bytes.
    let rr = generate(
        &config,
        &a,
        RunOptions {
            shard: (0, 1),
            resume: true,
        },
    )?;
    assert_eq!(rr.chunks_skipped, 2);
    assert_eq!(rr.chunks_written, 1);
    assert_same(&one, &a);

    let data = SkillData::open(&one, Some(Skill::Pick))?;
    assert_eq!(
        data.train.len() + data.holdout.len(),
        summary.counts.tuples as usize
    );
    // Split by scene: no scene in both.
    assert!(data.holdout.scene.iter().all(|s| s % 5 == 4));
    assert!(data.train.scene.iter().all(|s| s % 5 != 4));
    // Every action in [-1, 1], every state in [-0.5, 0.5], rewards binary.
    assert!(data.train.action.iter().all(|v| v.abs() <= 1.0));
    assert!(data.train.state.iter().all(|v| v.abs() <= 0.5));
    assert!(data.train.reward.iter().all(|r| *r == 0.0 || *r == 1.0));
    Ok(())
}

#[test]
fn held_skills_start_from_real_picks_and_record_proposals() -> anyhow::Result<()> {
    let tmp = tempfile::tempdir()?;
    let mut config = small(Skill::Place);
    config.uniform_share = 0.5;
    let dir = tmp.path().join("place");
    generate(&config, &dir, RunOptions::default())?;
    let data = SkillData::open(&dir, Some(Skill::Place))?;
    let all = data.train.len() + data.holdout.len();
    assert!(all > 0);
    // Row 0 is the gripper; row 1 the held object (the first argument): both high above the table
    // (z = 0.4 is the post-pick pose), in every state.
    let z = |s: &[f32], row: usize| s[row * 12 + 2];
    for i in 0..data.train.len() {
        let s = data.train.state(i);
        assert!(z(s, 0) > 0.3 && z(s, 1) > 0.2, "state {i}: {:?}", &s[..24]);
    }
    let codes: std::collections::BTreeSet<u8> = data.train.proposal.iter().copied().collect();
    assert!(codes.iter().all(|c| *c <= 2));
    Ok(())
}

#[test]
fn the_proposal_column_and_tallies_agree_with_the_rewards() -> anyhow::Result<()> {
    let tmp = tempfile::tempdir()?;
    let mut config = small(Skill::Pull);
    config.scenes = 8;
    config.actions_per_scene = 6;
    let dir = tmp.path().join("pull");
    let summary = generate(&config, &dir, RunOptions::default())?
        .summary
        .expect("complete");
    let data = SkillData::open(&dir, Some(Skill::Pull))?;
    let mut tally = std::collections::BTreeMap::<&str, (u64, u64)>::new();
    for part in [&data.train, &data.holdout] {
        for (p, r) in part.proposal.iter().zip(&part.reward) {
            let name = vigil_envs::table::proposal::Proposal::from_code(*p)
                .expect("a known code")
                .name();
            let t = tally.entry(name).or_default();
            t.0 += 1;
            t.1 += u64::from(*r == 1.0);
        }
    }
    assert_eq!(tally.len(), summary.counts.by_proposal.len());
    for (name, t) in &summary.counts.by_proposal {
        assert_eq!(tally[name.as_str()], (t.tuples, t.successes), "{name}");
    }
    let failures: u64 = summary.counts.failures.values().sum();
    assert_eq!(failures + summary.counts.successes, summary.counts.tuples);
    Ok(())
}

#[test]
fn bad_inputs_are_refused_with_the_file_named() -> anyhow::Result<()> {
    let tmp = tempfile::tempdir()?;
    let config = small(Skill::Pick);
    let dir = tmp.path().join("pick");
    generate(&config, &dir, RunOptions::default())?;
    // Same directory without --resume.
    let e = generate(&config, &dir, RunOptions::default()).unwrap_err();
    assert!(e.to_string().contains("--resume"), "{e}");
    // Another config on resume.
    let mut other = config.clone();
    other.uniform_share = 0.9;
    let e = generate(
        &other,
        &dir,
        RunOptions {
            shard: (0, 1),
            resume: true,
        },
    )
    .unwrap_err();
    assert!(
        matches!(&e, SkillError::ConfigMismatch { field, .. } if field == "config.uniform_share"),
        "{e}"
    );
    // Wrong skill.
    let e = SkillData::open(&dir, Some(Skill::Push)).unwrap_err();
    assert!(e.to_string().contains("config.skill"), "{e}");
    // A damaged chunk.
    let path = chunk_path(&dir, 1);
    let mut bytes = std::fs::read(&path)?;
    let last = bytes.len() - 1;
    bytes[last] ^= 0xff;
    std::fs::write(&path, bytes)?;
    let e = SkillData::open(&dir, None).unwrap_err();
    assert!(
        e.to_string().contains("chunk-00001") && e.to_string().contains("sha256"),
        "{e}"
    );
    // A bad shard.
    let e = generate(
        &config,
        &tmp.path().join("x"),
        RunOptions {
            shard: (2, 2),
            resume: false,
        },
    )
    .unwrap_err();
    assert!(e.to_string().contains("2/2"), "{e}");
    Ok(())
}
