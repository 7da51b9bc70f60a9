//! Expert demonstrations: recording, resumable parallel collection, the expert's evaluation, replay;
//! collected datasets byte-identical to those of the binary before the move (`tests/fixtures`).

use std::path::{Path, PathBuf};

use sha2::{Digest as _, Sha256};
use vigil_data::columns;
use vigil_envs::pusht::PushTConfig;
use vigil_envs::pusht::expert::{ExpertConfig, Quality};
use vigil_policy::PolicyError;
use vigil_policy::collect::{
    CollectOptions, ExpertRun, ResolvedRun, check_same_run, collect, evaluate_expert,
    record_episode, replay_episode_gif,
};

fn run(episodes: usize, seed: u64, quality: Quality, images: bool) -> ExpertRun {
    ExpertRun {
        episodes,
        seed,
        env: PushTConfig {
            observe_image: images,
            ..PushTConfig::default()
        },
        expert: ExpertConfig {
            quality,
            ..ExpertConfig::default()
        },
    }
}

fn collect_quietly(
    out: &Path,
    run: &ExpertRun,
    opts: &CollectOptions,
) -> Result<usize, PolicyError> {
    let mut calls = 0;
    let report = collect(out, run, opts, "test", &mut |_| calls += 1)?;
    assert_eq!(
        calls,
        1 + report.written.len(),
        "once at the start, once per episode"
    );
    Ok(report.written.len())
}

fn fixtures() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures")
}

fn sha256(path: &Path) -> String {
    let digest = Sha256::digest(std::fs::read(path).unwrap());
    digest.iter().fold(String::new(), |mut s, b| {
        let _ = std::fmt::Write::write_fmt(&mut s, format_args!("{b:02x}"));
        s
    })
}

/// The run file without what legitimately differs between two runs (command line, version).
fn run_file_without_command(path: &Path) -> serde_json::Value {
    let mut v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap();
    let map = v.as_object_mut().unwrap();
    map.remove("command");
    map.remove("vigil_version");
    v
}

#[test]
fn issue_13_collected_demonstrations_are_byte_identical_to_v0() {
    // No neural network here: the physics and the expert are deterministic on any machine.
    let tmp = tempfile::tempdir().unwrap();
    let sums = std::fs::read_to_string(fixtures().join("v0.sha256")).unwrap();
    for (name, run) in [
        ("collect-v0", run(2, 3, Quality::High, false)),
        ("collect-v0-images", run(1, 5, Quality::Medium, true)),
    ] {
        let out = tmp.path().join(name);
        // The v0 fixtures are v2.1 datasets (recorded before v3.0 became the default).
        let v21 = CollectOptions {
            dataset_version: vigil_data::Version::V2_1,
            ..CollectOptions::default()
        };
        collect_quietly(&out, &run, &v21).unwrap();
        let mut checked = 0;
        for (expected, rel) in sums.lines().filter_map(|l| l.split_once("  ")) {
            if let Some(rel) = rel.strip_prefix(&format!("{name}/")) {
                assert_eq!(
                    sha256(&out.join(rel)),
                    expected,
                    "{name}/{rel} differs from v0"
                );
                checked += 1;
            }
        }
        assert!(checked >= 4, "{name}: {checked} files checked");
        assert_eq!(
            run_file_without_command(&out.join("meta/vigil_run.json")),
            run_file_without_command(&fixtures().join(format!("runs/{name}.json"))),
            "{name}: meta/vigil_run.json, command line and version aside"
        );
    }
}

#[test]
fn an_episode_is_recorded_with_the_demonstration_columns() {
    let r = record_episode(&PushTConfig::default(), &ExpertConfig::default(), 3).unwrap();
    let steps = r.summary.steps;
    assert!(steps > 10 && r.summary.seed == 3);
    let b = &r.buffer;
    for (name, per_step) in [
        (columns::OBSERVATION_STATE, 5),
        (columns::OBSERVATION_KEYPOINTS, 20),
        (columns::ACTION, 2),
        (columns::NEXT_REWARD, 1),
        (columns::NEXT_COVERAGE, 1),
        (columns::NEXT_DONE, 1),
        (columns::NEXT_SUCCESS, 1),
    ] {
        let column = b.column(name).unwrap_or_else(|| panic!("no {name}"));
        assert_eq!(column.len(), steps * per_step, "{name}");
    }
    assert!(b.column(columns::OBSERVATION_IMAGE).is_none());
    assert_eq!(b.extra["seed"], 3);
    assert_eq!(b.extra["quality"], "high");
    assert_eq!(b.success, Some(r.summary.success));
    // Same seed, same episode.
    let again = record_episode(&PushTConfig::default(), &ExpertConfig::default(), 3).unwrap();
    assert_eq!(
        again.buffer.column(columns::ACTION),
        b.column(columns::ACTION)
    );
}

#[test]
fn a_collection_resumes_to_the_same_dataset_and_refuses_another_run() {
    let tmp = tempfile::tempdir().unwrap();
    let low = run(3, 11, Quality::Low, false);
    let straight = tmp.path().join("straight");
    assert_eq!(
        collect_quietly(&straight, &low, &CollectOptions::default()).unwrap(),
        3
    );

    let resumed = tmp.path().join("resumed");
    let first = CollectOptions {
        stop_after: Some(1),
        threads: Some(1),
        ..CollectOptions::default()
    };
    let report = collect(&resumed, &low, &first, "test", &mut |_| {}).unwrap();
    assert!(!report.finished && report.done == 1 && report.total == 3);
    assert!(!resumed.exists() && report.staging_dir.exists());

    // Without resume the staged work is not touched.
    let err = collect(
        &resumed,
        &low,
        &CollectOptions::default(),
        "test",
        &mut |_| {},
    )
    .unwrap_err();
    assert!(
        matches!(err, PolicyError::CollectionUnfinished { .. }),
        "{err}"
    );
    assert!(err.to_string().contains("--resume"), "{err}");
    // Resuming another run is refused, naming the setting and both values.
    let resume = CollectOptions {
        resume: true,
        ..CollectOptions::default()
    };
    let other = ExpertRun {
        seed: 12,
        ..low.clone()
    };
    let err = collect(&resumed, &other, &resume, "test", &mut |_| {}).unwrap_err();
    let text = err.to_string();
    assert!(
        text.contains("seed = 11") && text.contains("seed = 12"),
        "{text}"
    );

    let report = collect(&resumed, &low, &resume, "test", &mut |_| {}).unwrap();
    assert!(report.finished);
    assert_eq!(report.written.len(), 2, "only the missing episodes");
    for rel in [
        "data/chunk-000/file-000.parquet",
        "meta/episodes/chunk-000/file-000.parquet",
        "meta/tasks.parquet",
        "meta/stats.json",
        "meta/info.json",
    ] {
        assert_eq!(
            std::fs::read(straight.join(rel)).unwrap(),
            std::fs::read(resumed.join(rel)).unwrap(),
            "{rel}"
        );
    }
    assert!(vigil_data::validate(&resumed).unwrap().is_valid());
}

#[test]
fn check_same_run_names_the_file_it_cannot_read() {
    let tmp = tempfile::tempdir().unwrap();
    let now = ResolvedRun::new(&run(1, 0, Quality::High, false), "test");
    let missing = tmp.path().join("vigil_run.json");
    let err = check_same_run(&missing, &now).unwrap_err();
    assert!(matches!(err, PolicyError::Io { .. }) && err.to_string().contains("vigil_run.json"));
    std::fs::write(&missing, serde_json::to_vec(&now).unwrap()).unwrap();
    check_same_run(&missing, &now).unwrap();
    let low = ResolvedRun::new(&run(1, 0, Quality::Low, false), "test");
    let err = check_same_run(&missing, &low).unwrap_err().to_string();
    assert!(
        err.contains("started with expert = ") && err.contains("this run has expert = "),
        "{err}"
    );
    assert!(err.contains("\"low\"") && err.contains("\"high\""), "{err}");
}

#[test]
fn the_expert_evaluation_runs_the_collected_episodes() {
    let tmp = tempfile::tempdir().unwrap();
    let medium = run(2, 20, Quality::Medium, false);
    let out = tmp.path().join("d");
    let report = collect(
        &out,
        &medium,
        &CollectOptions::default(),
        "test",
        &mut |_| {},
    )
    .unwrap();
    let calls = std::sync::atomic::AtomicUsize::new(0);
    let eval = evaluate_expert(&medium, Some(2), &|p| {
        assert_eq!(p.total, 2);
        calls.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    })
    .unwrap();
    assert_eq!(calls.into_inner(), 2);
    let mean_steps = report.written.iter().map(|s| s.steps as f64).sum::<f64>() / 2.0;
    assert_eq!(eval.mean_steps, mean_steps);
    let failed: Vec<u64> = report
        .written
        .iter()
        .filter(|s| !s.success)
        .map(|s| s.seed)
        .collect();
    assert_eq!(eval.failed_seeds, failed);
    assert_eq!(
        (eval.quality.as_str(), eval.variation.as_str()),
        ("medium", "default")
    );

    // Replaying an episode from the dataset reproduces the recorded states.
    let gif = tmp.path().join("e0.gif");
    let replayed = replay_episode_gif(&out, 0, &gif, 64).unwrap();
    assert_eq!(replayed.steps, report.written[0].steps);
    assert!(replayed.max_state_error < 1e-3, "{replayed:?}");
    assert!(std::fs::metadata(&gif).unwrap().len() > 0);
    let err = replay_episode_gif(&out, 5, &gif, 64)
        .unwrap_err()
        .to_string();
    assert!(err.contains("no episode 5"), "{err}");
}
