//! Issue 13: PushT rollouts on the generic runner are byte-identical to those of the binary before it.
//!
//! `tests/fixtures/rollout-v0` (every file) and `tests/fixtures/v0.sha256` (the dataset with frames, the
//! GIFs) were recorded with `vigil rollout pusht` on main before the runner existed (commands in
//! `tests/fixtures/README.md`). Here the same runs go through the library as the CLI drives it, and every
//! data and meta file must match byte for byte. Only `meta/vigil_run.json` is skipped: the CLI writes it
//! (with the command line and version); `crates/cli/tests/cli.rs` checks it.

use std::path::{Path, PathBuf};

use sha2::{Digest as _, Sha256};
use vigil_envs::pusht::{PushTConfig, Variation};
use vigil_nn::scheduler::Sampler;
use vigil_policy::diffusion::DiffusionPolicy;
use vigil_policy::episodes::{EpisodeSet, Unobserved, run_episodes};
use vigil_policy::rollout::{RolloutOptions, create_rollout_dataset, write_rollouts};

fn fixtures() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures")
}

fn shipped_policy() -> DiffusionPolicy {
    DiffusionPolicy::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("../../models/pusht-dp"))
        .expect("the shipped policy models/pusht-dp")
}

/// The fixture was recorded on an x86-64 CPU with AVX-512; `gemm` picks its kernels at run time, so
/// elsewhere the policy's sums may round differently in the last bit and the episodes diverge.
fn same_cpu_class_as_the_recording() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::arch::is_x86_feature_detected!("avx512f")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// What `vigil rollout pusht` does for a run without `--stac`: the dataset and one GIF per episode.
fn record(
    out: &Path,
    gifs: &Path,
    set: &EpisodeSet,
    opts: &RolloutOptions,
    threads: Option<usize>,
) {
    let policy = shipped_policy();
    // The v0 fixtures are v2.1 datasets (recorded before v3.0 became the default).
    let write = vigil_data::WriteOptions {
        version: vigil_data::Version::V2_1,
        ..vigil_data::WriteOptions::default()
    };
    let mut writer = create_rollout_dataset(out, &policy, &set.env, opts, write).unwrap();
    let rollouts: Vec<_> = run_episodes(&policy, set, threads, &Unobserved, &|_| {})
        .unwrap()
        .into_iter()
        .map(|(r, ())| r)
        .collect();
    write_rollouts(&mut writer, &rollouts, opts, Some(gifs)).unwrap();
    writer.finish().unwrap();
}

/// Every file under `dir`, relative, sorted.
fn files(dir: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for entry in std::fs::read_dir(&d).unwrap() {
            let path = entry.unwrap().path();
            if path.is_dir() {
                stack.push(path);
            } else {
                out.push(path.strip_prefix(dir).unwrap().to_path_buf());
            }
        }
    }
    out.sort();
    out
}

/// `(sha256, path)` of the fixture's hashed files under `prefix/`.
fn hashes(prefix: &str) -> Vec<(String, String)> {
    let text = std::fs::read_to_string(fixtures().join("v0.sha256")).unwrap();
    let rows: Vec<(String, String)> = text
        .lines()
        .filter_map(|l| l.split_once("  "))
        .filter(|(_, p)| p.starts_with(&format!("{prefix}/")))
        .map(|(h, p)| (h.to_owned(), p.to_owned()))
        .collect();
    assert!(!rows.is_empty(), "no hashes under {prefix}/");
    rows
}

fn sha256(path: &Path) -> String {
    let digest = Sha256::digest(std::fs::read(path).unwrap());
    digest.iter().fold(String::new(), |mut s, b| {
        let _ = std::fmt::Write::write_fmt(&mut s, format_args!("{b:02x}"));
        s
    })
}

fn check_hashes(root: &Path, prefix: &str) {
    for (expected, rel) in hashes(prefix) {
        assert_eq!(sha256(&root.join(&rel)), expected, "{rel} differs from v0");
    }
}

#[test]
fn issue_13_rollout_datasets_and_gifs_are_byte_identical_to_v0() {
    if !same_cpu_class_as_the_recording() {
        eprintln!(
            "skipped: the v0 fixture was recorded on an x86-64 CPU with AVX-512 (see the module docs)"
        );
        return;
    }
    let tmp = tempfile::tempdir().unwrap();

    // --episodes 3 --batch 2 --seed 7 --gif-dir: every file.
    let opts = RolloutOptions {
        samples: 2,
        gif_size: 256,
        ..RolloutOptions::default()
    };
    let set = EpisodeSet {
        episodes: 3,
        first_seed: 7,
        env: PushTConfig::default(),
        options: opts.clone(),
    };
    let out = tmp.path().join("rollout-v0");
    record(&out, &tmp.path().join("rollout-v0-gifs"), &set, &opts, None);
    let expected_dir = fixtures().join("rollout-v0");
    let run_file = Path::new("meta/vigil_run.json");
    let expected: Vec<PathBuf> = files(&expected_dir)
        .into_iter()
        .filter(|p| p != run_file)
        .collect();
    assert_eq!(files(&out), expected, "the same files");
    for rel in &expected {
        assert!(
            std::fs::read(out.join(rel)).unwrap() == std::fs::read(expected_dir.join(rel)).unwrap(),
            "{} differs from v0",
            rel.display()
        );
    }
    check_hashes(tmp.path(), "rollout-v0-gifs");

    // --episodes 1 --seed 7 --variation scale-ood --execution-horizon 5 --frames --batch 2
    // --sampler ddim-5 --threads 1 --gif-dir: hashed.
    let opts = RolloutOptions {
        samples: 2,
        frames: true,
        gif_size: 256,
        execution_horizon: Some(5),
        ..RolloutOptions::default()
    };
    let set = EpisodeSet {
        episodes: 1,
        first_seed: 7,
        env: PushTConfig {
            variation: Variation::ScaleOod,
            ..PushTConfig::default()
        },
        options: RolloutOptions {
            sampler: Some(Sampler::Ddim { steps: 5 }),
            ..opts.clone()
        },
    };
    let out = tmp.path().join("rollout-v0-frames");
    record(
        &out,
        &tmp.path().join("rollout-v0-frames-gifs"),
        &set,
        &opts,
        Some(1),
    );
    check_hashes(tmp.path(), "rollout-v0-frames");
    check_hashes(tmp.path(), "rollout-v0-frames-gifs");
}
