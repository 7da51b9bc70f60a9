//! The diffusion policy end to end on small fixtures: training (exact resume, config mismatch),
//! sampling (determinism, shapes), the detector hooks, rollouts and their recording.

use std::path::Path;

use vigil_data::{DType, DatasetSpec, DatasetWriter, EpisodeBuffer, FeatureSpec, columns};
use vigil_envs::pusht::PushTConfig;
use vigil_nn::scheduler::Sampler;
use vigil_policy::PolicyError;
use vigil_policy::diffusion::DiffusionPolicy;
use vigil_policy::rollout::{RolloutOptions, rollout_buffer, rollout_pusht, rollout_spec};
use vigil_policy::train::{TrainConfig, train};

/// A small PushT-shaped dataset: keypoints drift towards a target the action points at.
fn write_demos(dir: &Path, episodes: usize) {
    let spec = DatasetSpec::new(10, "pusht")
        .with_feature(
            columns::OBSERVATION_KEYPOINTS,
            FeatureSpec::new(DType::Float32, [20]),
        )
        .with_feature(columns::ACTION, FeatureSpec::new(DType::Float32, [2]));
    let mut w = DatasetWriter::create(dir, spec).unwrap();
    for e in 0..episodes {
        let len = 30 + 3 * e;
        let mut obs = Vec::new();
        let mut act = Vec::new();
        for t in 0..len {
            let phase = (t as f32) / len as f32 + e as f32 * 0.1;
            for k in 0..20 {
                obs.push(100.0 + 300.0 * ((phase + k as f32 * 0.05).sin() * 0.5 + 0.5));
            }
            act.push(100.0 + 300.0 * phase.fract());
            act.push(400.0 - 200.0 * phase.fract());
        }
        let mut b = EpisodeBuffer::new("push");
        b.set(columns::OBSERVATION_KEYPOINTS, obs);
        b.set(columns::ACTION, act);
        w.add_episode(&b).unwrap();
    }
    w.finish().unwrap();
}

fn tiny_config(steps: u64) -> TrainConfig {
    let mut cfg = TrainConfig {
        steps,
        batch_size: 8,
        down_dims: vec![8, 16],
        diffusion_step_embed_dim: 8,
        warmup_steps: 5,
        checkpoint_every: 10,
        seed: 7,
        ..TrainConfig::default()
    };
    cfg.optimizer.lr = 3e-3;
    cfg
}

fn weights(dir: &Path) -> Vec<u8> {
    std::fs::read(dir.join("model.safetensors")).unwrap()
}

#[test]
fn training_resumes_exactly_after_a_kill_and_learns() {
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("demos");
    write_demos(&data, 4);
    let cfg = tiny_config(30);
    // Uninterrupted run.
    let full = tmp.path().join("full");
    let mut losses = Vec::new();
    let report = train(&data, &full, &cfg, false, |p| {
        losses.push(p.loss);
        true
    })
    .unwrap();
    assert_eq!(
        (report.resumed_from, report.steps, report.stopped),
        (0, 30, false)
    );
    // Killed at step 25 (after the checkpoint of step 20), then resumed.
    let killed = tmp.path().join("killed");
    let r = train(&data, &killed, &cfg, false, |p| p.step < 25).unwrap();
    assert!(r.stopped);
    let r = train(&data, &killed, &cfg, false, |_| true).unwrap();
    assert_eq!(r.resumed_from, 20);
    assert_eq!(
        weights(&full),
        weights(&killed),
        "a resumed run must end with the same weights"
    );
    assert_eq!(
        std::fs::read_to_string(full.join("loss.csv")).unwrap(),
        std::fs::read_to_string(killed.join("loss.csv")).unwrap()
    );
    // It learns: the mean loss of the last steps is below that of the first (noise prediction starts
    // near 1 for an untrained network).
    let first: f32 = losses[..5].iter().sum::<f32>() / 5.0;
    let last: f32 = losses[25..].iter().sum::<f32>() / 5.0;
    assert!(last < first, "loss went from {first} to {last}");
}

#[test]
fn resuming_with_another_config_is_an_error_that_names_the_field() {
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("demos");
    write_demos(&data, 2);
    let out = tmp.path().join("p");
    train(&data, &out, &tiny_config(10), false, |_| true).unwrap();
    let mut other = tiny_config(10);
    other.batch_size = 4;
    let err = train(&data, &out, &other, false, |_| true).unwrap_err();
    assert!(matches!(err, PolicyError::ResumeMismatch { .. }), "{err}");
    let text = err.to_string();
    assert!(
        text.contains("batch_size") && text.contains("train_config.json"),
        "{text}"
    );
    // --overwrite starts again.
    let r = train(&data, &out, &other, true, |_| true).unwrap();
    assert_eq!(r.resumed_from, 0);
}

#[test]
fn a_policy_whose_weights_do_not_match_its_config_fails_to_load_with_the_tensor_named() {
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("demos");
    write_demos(&data, 2);
    let out = tmp.path().join("p");
    train(&data, &out, &tiny_config(10), false, |_| true).unwrap();
    let path = out.join("policy.json");
    let text = std::fs::read_to_string(&path).unwrap();
    let mut json: serde_json::Value = serde_json::from_str(&text).unwrap();
    json["unet"]["down_dims"] = serde_json::json!([8, 24]);
    std::fs::write(&path, serde_json::to_string(&json).unwrap()).unwrap();
    let err = DiffusionPolicy::load(&out).unwrap_err().to_string();
    assert!(
        err.contains("model.safetensors") && err.contains("expected shape"),
        "{err}"
    );
    std::fs::write(&path, "{").unwrap();
    let err = DiffusionPolicy::load(&out).unwrap_err().to_string();
    assert!(err.contains("policy.json"), "{err}");
}

fn trained_policy(tmp: &Path) -> DiffusionPolicy {
    let data = tmp.join("demos");
    write_demos(&data, 3);
    let out = tmp.join("p");
    train(&data, &out, &tiny_config(10), false, |_| true).unwrap();
    DiffusionPolicy::load(&out).unwrap()
}

#[test]
fn sampling_is_batched_seeded_and_stochastic() {
    let tmp = tempfile::tempdir().unwrap();
    let policy = trained_policy(tmp.path());
    let window = vec![250f32; 40];
    let sample = |seed| {
        let mut rng = vigil_core::rng::seeded(seed);
        policy.sample(&window, 5, &mut rng).unwrap()
    };
    let a = sample(1);
    assert_eq!(a.shape(), [5, 16, 2]);
    assert_eq!(a.as_slice(), sample(1).as_slice());
    assert_ne!(a.as_slice(), sample(2).as_slice());
    assert_ne!(
        a.sample(0),
        a.sample(1),
        "chunks of one batch are independent draws"
    );
    // DDPM (ancestral) and DDIM both run; a window of the wrong size is an error naming it.
    let mut rng = vigil_core::rng::seeded(3);
    assert_eq!(
        policy
            .sample_with(&window, 2, Sampler::Ddpm, &mut rng)
            .unwrap()
            .shape(),
        [2, 16, 2]
    );
    let err = policy
        .sample(&window[..39], 2, &mut rng)
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("observation window") && err.contains("40"),
        "{err}"
    );
}

#[test]
fn detector_hooks_score_given_chunks() {
    let tmp = tempfile::tempdir().unwrap();
    let policy = trained_policy(tmp.path());
    let window = vec![250f32; 40];
    let mut rng = vigil_core::rng::seeded(4);
    let chunks = policy.sample(&window, 3, &mut rng).unwrap();
    let losses = policy.ddpm_loss(&window, &chunks, 10, &mut rng).unwrap();
    assert_eq!(losses.len(), 3);
    assert!(losses.iter().all(|l| l.is_finite() && *l >= 0.0));
    let (recon, errors) = policy
        .reconstruct(&window, &chunks, 25, Sampler::Ddim { steps: 10 }, &mut rng)
        .unwrap();
    assert_eq!(recon.shape(), [3, 16, 2]);
    assert!(errors.iter().all(|e| e.is_finite()));
    // Reconstruction from depth 0 changes little: one denoising step of a barely noised chunk.
    let (_, shallow) = policy
        .reconstruct(&window, &chunks, 0, Sampler::Ddim { steps: 100 }, &mut rng)
        .unwrap();
    assert!(
        shallow.iter().zip(&errors).all(|(s, e)| s <= e),
        "{shallow:?} vs {errors:?}"
    );
    assert!(
        policy
            .reconstruct(&window, &chunks, 100, Sampler::Ddpm, &mut rng)
            .is_err()
    );
    let emb = policy.embed_observation(&window).unwrap();
    assert_eq!(emb.len(), 40);
}

#[test]
fn attribution_values_agree_with_the_gradient_pass_and_the_training_loss() {
    use vigil_core::OutputGradient as _;
    let tmp = tempfile::tempdir().unwrap();
    let policy = trained_policy(tmp.path());
    let window = vec![250f32; 40];
    let mut rng = vigil_core::rng::seeded(5);
    let chunk = policy.sample(&window, 1, &mut rng).unwrap();
    let (ts, noise) = (vec![3, 40, 97], {
        use rand::Rng as _;
        (0..3 * 32)
            .map(|_| rng.sample::<f32, _>(rand_distr::StandardNormal))
            .collect::<Vec<f32>>()
    });
    let mut grad = vec![0f32; policy.num_params()];
    let output = policy
        .output_gradient(&window, chunk.as_slice(), &ts, &noise, &mut grad)
        .unwrap();
    let v = policy
        .output_values(&window, chunk.as_slice(), &ts, &noise)
        .unwrap();
    assert!(
        (v.output - output).abs() <= 1e-5 * output.abs(),
        "{v:?} vs {output}"
    );
    // The loss by hand: the network's noise prediction at each draw against the draw's noise.
    let (_, noisy) = policy
        .output_function_inputs(&window, chunk.as_slice(), &ts, &noise)
        .unwrap();
    let mut loss = 0.0;
    for (d, &t) in ts.iter().enumerate() {
        let eps = policy
            .predict_noise(&window, &noisy[d * 32..(d + 1) * 32], t, 1)
            .unwrap();
        loss += eps
            .iter()
            .zip(&noise[d * 32..(d + 1) * 32])
            .map(|(p, e)| (p - e) * (p - e))
            .sum::<f32>()
            / 96.0;
    }
    assert!((v.loss - loss).abs() <= 1e-5 * loss, "{} vs {loss}", v.loss);
    assert!(
        policy
            .output_values(&window, chunk.as_slice(), &[], &[])
            .is_err()
    );
}

#[test]
fn rollouts_execute_pred_1_to_9_and_record_the_documented_columns() {
    let tmp = tempfile::tempdir().unwrap();
    let policy = trained_policy(tmp.path());
    assert_eq!(policy.config().executed_range(), 1..9);
    let opts = RolloutOptions {
        samples: 4,
        frames: true,
        max_steps: 20,
        ..RolloutOptions::default()
    };
    let r = rollout_pusht(&policy, &PushTConfig::default(), 3, 11, &opts).unwrap();
    assert_eq!(r.env_steps, 20);
    assert_eq!(r.steps.len(), 3, "20 steps at 8 per inference step");
    assert_eq!(r.steps[2].executed, 4);
    assert_eq!(r.steps[1].env_step, 8);
    // The first executed action is pred[1] of the first chunk, the ninth is pred[1] of the second.
    assert_eq!(r.actions[0], [r.steps[0].chunk[2], r.steps[0].chunk[3]]);
    assert_eq!(r.actions[7], [r.steps[0].chunk[16], r.steps[0].chunk[17]]);
    assert_eq!(r.actions[8], [r.steps[1].chunk[2], r.steps[1].chunk[3]]);
    assert_eq!(r.steps[0].samples.len(), 4 * 16 * 2);
    // The window at the second inference step ends with the observation after 8 actions.
    assert_eq!(
        r.steps[0].obs_window[..20],
        r.steps[0].obs_window[20..],
        "first obs repeated"
    );
    // Same seeds, same rollout.
    let again = rollout_pusht(&policy, &PushTConfig::default(), 3, 11, &opts).unwrap();
    assert_eq!(again.actions, r.actions);
    assert_eq!(r.execution_horizon, 8);
    assert_eq!(
        r.block_poses.len(),
        r.env_steps + 1,
        "before the first action and after each"
    );

    // A shorter execution horizon: the first k of the executed range, from a given start state.
    let state = [100.0, 120.0, 300.0, 260.0, 0.5];
    let short = RolloutOptions {
        execution_horizon: Some(4),
        initial_state: Some(state),
        ..opts.clone()
    };
    let r4 = rollout_pusht(&policy, &PushTConfig::default(), 3, 11, &short).unwrap();
    assert_eq!(r4.execution_horizon, 4);
    assert_eq!(r4.steps.len(), 5, "20 steps at 4 per inference step");
    assert_eq!(r4.steps[1].env_step, 4);
    assert_eq!(
        r4.actions[3],
        [r4.steps[0].chunk[8], r4.steps[0].chunk[9]],
        "pred[4]"
    );
    assert_eq!(
        r4.actions[4],
        [r4.steps[1].chunk[2], r4.steps[1].chunk[3]],
        "pred[1] again"
    );
    let [x, y, angle] = r4.block_poses[0];
    assert!((x - 300.0).abs() < 1e-6 && (y - 260.0).abs() < 1e-6 && (angle - 0.5).abs() < 1e-6);
    for bad in [0, 16] {
        let o = RolloutOptions {
            execution_horizon: Some(bad),
            ..opts.clone()
        };
        let err = rollout_pusht(&policy, &PushTConfig::default(), 3, 11, &o).unwrap_err();
        assert!(err.to_string().contains("execution horizon"), "{err}");
    }

    let dir = tmp.path().join("rollouts");
    let mut w =
        DatasetWriter::create(&dir, rollout_spec(&policy, &PushTConfig::default(), &opts)).unwrap();
    w.add_episode(&rollout_buffer(&r, &opts).unwrap()).unwrap();
    w.finish().unwrap();
    let report = vigil_data::validate(&dir).unwrap();
    assert!(report.is_valid(), "{report:?}");
    let ds = vigil_data::Dataset::open(&dir).unwrap();
    let ep = ds.read_episode(0).unwrap();
    assert_eq!(ep.len(), 3);
    assert_eq!(ep.shape(columns::ACTION_SAMPLES).unwrap(), &[4, 16, 2]);
    assert_eq!(ep.shape(columns::OBSERVATION_WINDOW).unwrap(), &[2, 20]);
    assert_eq!(
        ep.f32_column(columns::ACTION_CHUNK).unwrap(),
        r.steps
            .iter()
            .flat_map(|s| s.chunk.clone())
            .collect::<Vec<_>>()
    );
    assert_eq!(ep.i64_column(columns::EXECUTED_STEPS).unwrap(), &[8, 8, 4]);
    assert!(ep.column(columns::OBSERVATION_IMAGE).is_some());
    assert_eq!(ds.episodes()[0].extra["seed"], 3);
}
