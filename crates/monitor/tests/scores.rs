//! The score functions over recorded episodes: hand-computed values, the temporal joining, the
//! embedding fit, calibration round trips and the rollout reader's errors.
#![allow(clippy::needless_range_loop)] // steps index several parallel arrays

use vigil_core::{BoxError, ChunkBatch, DiffusionScoring};
use vigil_monitor::{
    Calibration, Gaussian, QuantileRule, RolloutEpisode, ScoreConfig, ScoreKind, Scorer,
    StacConfig, StacScorer,
};

const H: usize = 4;
const K: usize = 2;
const A: usize = 2;
const B: usize = 3;

/// An episode of `t` steps with window length 2; sample `b` of step `t` at index `i`, dim `d` is
/// `f(t, b, i, d)`; the executed chunk is sample 0 shifted by 0.5.
fn episode(
    t_len: usize,
    success: bool,
    f: impl Fn(usize, usize, usize, usize) -> f32,
) -> RolloutEpisode {
    let mut samples = Vec::new();
    let mut chunks = Vec::new();
    let mut windows = Vec::new();
    for t in 0..t_len {
        for b in 0..B {
            for i in 0..H {
                for d in 0..A {
                    samples.push(f(t, b, i, d));
                }
            }
        }
        for i in 0..H {
            for d in 0..A {
                chunks.push(f(t, 0, i, d) + 0.5);
            }
        }
        windows.extend([t as f32, 1.0 + (t * t) as f32]);
    }
    RolloutEpisode {
        dataset: "synthetic".into(),
        index: 0,
        control_period_secs: 0.1,
        seed: Some(7),
        variation: "default".into(),
        success,
        horizon: H,
        action_dim: A,
        batch: B,
        window_len: 2,
        execution_horizon: K,
        env_steps: (0..t_len).map(|t| t * K).collect(),
        obs_windows: windows,
        chunks,
        samples,
        state_dim: 0,
        states: Vec::new(),
        coverage: Vec::new(),
        success_env_step: None,
        fixed_length: false,
    }
}

fn smooth(t: usize, b: usize, i: usize, d: usize) -> f32 {
    ((t * K + i) as f32) * (1.0 + d as f32) + 0.1 * b as f32
}

#[test]
fn output_variance_and_temporal_min_match_hand_values() {
    let ep = episode(3, true, smooth);
    let var = Scorer::new(ScoreConfig::of(ScoreKind::OutputVariance), None).unwrap();
    let s = var.step_scores(&ep).unwrap();
    // Samples differ by 0.1 * b, b = 0, 1, 2: population variance 0.01 * 2 / 3 at every entry.
    for v in &s {
        assert!((v.unwrap() - 0.02 / 3.0).abs() < 1e-6, "{s:?}");
    }
    let min = Scorer::new(ScoreConfig::of(ScoreKind::TemporalMin), None).unwrap();
    let s = min.step_scores(&ep).unwrap();
    assert_eq!(s[0], None, "no previous chunk at the first step");
    // prev executed [K..H] = sample 0 of t-1 + 0.5 = sample 0 of t over the overlap + 0.5; the nearest
    // current sample is b = 2 (0.2 above sample 0): 0.3 in each of the (H-K)*A = 4 entries.
    for v in &s[1..] {
        assert!((v.unwrap() - (4.0 * 0.09_f64).sqrt()).abs() < 1e-5, "{s:?}");
    }
    let elapsed = Scorer::new(ScoreConfig::of(ScoreKind::ElapsedTime), None).unwrap();
    assert_eq!(elapsed.cumulative(&ep).unwrap(), vec![1.0, 2.0, 3.0]);
    let cut = ScoreConfig {
        horizon: Some(2),
        ..ScoreConfig::of(ScoreKind::ElapsedTime)
    };
    let cut = Scorer::new(cut, None).unwrap();
    assert_eq!(
        cut.cumulative(&ep).unwrap(),
        vec![1.0, 2.0],
        "only the first 2 steps count"
    );
    let c = min.cumulative(&ep).unwrap();
    assert_eq!(c.len(), 3);
    assert!((c[2] - 2.0 * (0.36_f64).sqrt()).abs() < 1e-5);
}

#[test]
fn stac_scores_are_the_stac_distance_of_consecutive_batches() {
    let ep = episode(4, false, |t, b, i, d| {
        smooth(t, b, i, d) + ((t * 7 + b * 3 + i) % 5) as f32
    });
    for kind in [ScoreKind::StacMmd, ScoreKind::StacFkl, ScoreKind::StacRkl] {
        let scorer = Scorer::new(ScoreConfig::of(kind), None).unwrap();
        let s = scorer.step_scores(&ep).unwrap();
        let mut direct = StacScorer::new(StacConfig {
            horizon: H,
            execution_horizon: K,
            action_dim: A,
            dims: None,
            statistic: kind.statistic().unwrap(),
        })
        .unwrap();
        assert_eq!(s[0], None);
        for t in 1..4 {
            let want = direct
                .distance(ep.samples(t - 1), B, ep.samples(t), B)
                .unwrap();
            assert_eq!(s[t], Some(want), "{kind} step {t}");
        }
    }
}

/// A fake policy: the "loss" of a chunk is its mean value plus the window's first entry; the
/// reconstruction error is depth / 100; the embedding is the window.
struct Fake;

impl DiffusionScoring for Fake {
    fn horizon(&self) -> usize {
        H
    }
    fn action_dim(&self) -> usize {
        A
    }
    fn ddpm_loss(
        &self,
        obs_window: &[f32],
        chunks: &ChunkBatch,
        _draws: usize,
        _seed: u64,
    ) -> Result<Vec<f32>, BoxError> {
        let [b, h, a] = chunks.shape();
        Ok((0..b)
            .map(|i| chunks.sample(i).iter().sum::<f32>() / (h * a) as f32 + obs_window[0])
            .collect())
    }
    fn reconstruction_error(
        &self,
        _obs_window: &[f32],
        chunks: &ChunkBatch,
        depth: usize,
        _seed: u64,
    ) -> Result<Vec<f32>, BoxError> {
        Ok(vec![depth as f32 / 100.0; chunks.shape()[0]])
    }
    fn observation_embedding(&self, obs_window: &[f32]) -> Result<Vec<f32>, BoxError> {
        Ok(obs_window.to_vec())
    }
}

#[test]
fn model_scores_join_the_previous_executed_actions_and_condition_on_the_previous_window() {
    let ep = episode(3, true, smooth);
    let config = ScoreConfig {
        model_samples: 2,
        ..ScoreConfig::of(ScoreKind::TemporalDdpmLoss)
    };
    let s = Scorer::new(config, Some(&Fake))
        .unwrap()
        .step_scores(&ep)
        .unwrap();
    assert_eq!(s[0], None);
    for t in 1..3 {
        // Joined chunk b: executed chunk of t-1 at [0..K], sample b of t at [0..H-K] after it.
        let mut want = 0.0;
        for b in 0..2 {
            let mut sum = 0.0;
            for i in 0..H {
                for d in 0..A {
                    sum += if i < K {
                        f64::from(ep.chunk(t - 1)[i * A + d])
                    } else {
                        f64::from(smooth(t, b, i - K, d))
                    };
                }
            }
            want += sum / (H * A) as f64 + f64::from(ep.window(t - 1)[0]);
        }
        want /= 2.0;
        assert!(
            (s[t].unwrap() - want).abs() < 1e-4,
            "step {t}: {s:?} vs {want}"
        );
    }
    let recon = Scorer::new(ScoreConfig::of(ScoreKind::Recon), Some(&Fake)).unwrap();
    let s = recon.step_scores(&ep).unwrap();
    // Mean of 5, 10, 25, 50 over 100.
    assert!(s.iter().all(|v| (v.unwrap() - 0.225).abs() < 1e-6), "{s:?}");
    assert!(matches!(
        Scorer::new(ScoreConfig::of(ScoreKind::DdpmLoss), None),
        Err(vigil_monitor::MonitorError::NeedsPolicy { .. })
    ));
}

#[test]
fn gaussian_fit_and_distance() {
    // Points on a 2-D grid: mean (1, 2), covariance diag(var_x, var_y).
    let pts: Vec<f64> = [(0.0, 1.0), (2.0, 1.0), (0.0, 3.0), (2.0, 3.0)]
        .iter()
        .flat_map(|(x, y)| [*x, *y])
        .collect();
    let g = Gaussian::fit(&pts, 2, 0.0).unwrap();
    assert_eq!(g.mean, vec![1.0, 2.0]);
    // ddof = 1: variance of (0, 2, 0, 2) is 4/3 in each coordinate.
    let d = g.distance(&[1.0 + (4.0_f64 / 3.0).sqrt(), 2.0]);
    assert!((d - 1.0).abs() < 1e-9, "{d}");
    assert!(Gaussian::fit(&pts[..2], 2, 0.0).is_err(), "one point");
}

#[test]
fn calibration_round_trips_and_leaves_each_embedding_episode_out() {
    let episodes: Vec<RolloutEpisode> = (0..25)
        .map(|e| {
            let mut ep = episode(3 + e % 3, true, |t, b, i, d| {
                smooth(t, b, i, d) + ((e * 13 + t * 7 + b * 3 + i) % 5) as f32
            });
            ep.index = e;
            for (j, w) in ep.obs_windows.iter_mut().enumerate() {
                *w += ((e * 31 + j * 17) % 11) as f32 * 0.3;
            }
            ep
        })
        .collect();
    let refs: Vec<&RolloutEpisode> = episodes.iter().collect();
    let dir = tempfile::tempdir().unwrap();
    for kind in [ScoreKind::StacMmd, ScoreKind::EmbeddingMahalanobis] {
        let scorer = Scorer::new(ScoreConfig::of(kind), Some(&Fake)).unwrap();
        let cal = scorer
            .calibrate(&refs, 0.1, QuantileRule::Conformal)
            .unwrap();
        assert_eq!(cal.episodes, 25);
        let path = dir.path().join(format!("{kind}.json"));
        cal.save(&path).unwrap();
        let loaded = Calibration::load(&path).unwrap();
        let again = Scorer::from_calibration(&loaded, Some(&Fake)).unwrap();
        assert_eq!(again.kind(), kind);
        assert_eq!(again.fitted().batch, Some(B));
        if kind == ScoreKind::StacMmd {
            // The streaming detector runs from the same file and agrees with the offline scorer.
            let mut detector = vigil_monitor::StacDetector::new(&loaded).unwrap();
            let offline = again.cumulative(refs[3]).unwrap();
            for (t, want) in offline.iter().enumerate() {
                let v = detector.observe(refs[3].samples(t), B).unwrap();
                assert!(
                    (v.cumulative - want).abs() <= 1e-12 * want.abs().max(1.0),
                    "step {t}"
                );
            }
        }
        if kind == ScoreKind::EmbeddingMahalanobis {
            // The file's Gaussian is fitted on all episodes; each calibration score used the others
            // only, so it is at least as large as the in-sample score.
            let in_sample: Vec<f64> = refs
                .iter()
                .map(|e| *again.cumulative(e).unwrap().last().unwrap())
                .collect();
            let larger = cal
                .scores
                .iter()
                .zip(&in_sample)
                .filter(|(held_out, inside)| *held_out > *inside)
                .count();
            assert!(
                larger >= 20,
                "{larger} of 25 held-out scores above in-sample"
            );
        } else {
            let finals: Vec<f64> = refs
                .iter()
                .map(|e| *again.cumulative(e).unwrap().last().unwrap())
                .collect();
            assert_eq!(
                finals, cal.scores,
                "a loaded calibration scores as it was calibrated"
            );
        }
    }
}

#[test]
fn score_names_parse_and_unknown_names_list_the_known_ones() {
    for kind in ScoreKind::ALL {
        assert_eq!(ScoreKind::from_name(kind.name()).unwrap(), kind);
    }
    let err = ScoreKind::from_name("stac-foo").unwrap_err().to_string();
    assert!(
        err.contains("stac-foo") && err.contains("embedding-mahalanobis"),
        "{err}"
    );
}

#[test]
fn reading_rollouts_without_samples_names_the_column() {
    use vigil_data::{DType, DatasetSpec, DatasetWriter, EpisodeBuffer, FeatureSpec};
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("rollouts");
    let spec = DatasetSpec::new(10, "pusht")
        .with_feature(
            "observation.window",
            FeatureSpec::new(DType::Float32, [2, 2]),
        )
        .with_feature("action.chunk", FeatureSpec::new(DType::Float32, [H, A]))
        .with_feature("env_step", FeatureSpec::new(DType::Int64, [1]));
    let mut w = DatasetWriter::create(&path, spec).unwrap();
    let mut ep = EpisodeBuffer::new("t");
    ep.success = Some(true);
    ep.set("observation.window", vec![0f32; 4]);
    ep.set("action.chunk", vec![0f32; H * A]);
    ep.set("env_step", vec![0i64]);
    w.add_episode(&ep).unwrap();
    w.finish().unwrap();
    let err = vigil_monitor::read_rollouts(&path).unwrap_err().to_string();
    assert!(
        err.contains("action.samples") && err.contains("rollouts"),
        "{err}"
    );
}

/// [`Fake`] whose losses also depend on the noise seed, so that a streamed step must be seeded as the
/// recorded one.
struct Seeded;

impl DiffusionScoring for Seeded {
    fn horizon(&self) -> usize {
        H
    }
    fn action_dim(&self) -> usize {
        A
    }
    fn ddpm_loss(
        &self,
        obs_window: &[f32],
        chunks: &ChunkBatch,
        draws: usize,
        seed: u64,
    ) -> Result<Vec<f32>, BoxError> {
        let base = Fake.ddpm_loss(obs_window, chunks, draws, seed)?;
        Ok(base.iter().map(|v| v + (seed % 97) as f32).collect())
    }
    fn reconstruction_error(
        &self,
        obs_window: &[f32],
        chunks: &ChunkBatch,
        depth: usize,
        seed: u64,
    ) -> Result<Vec<f32>, BoxError> {
        let base = Fake.reconstruction_error(obs_window, chunks, depth, seed)?;
        Ok(base.iter().map(|v| v + (seed % 89) as f32).collect())
    }
    fn observation_embedding(&self, obs_window: &[f32]) -> Result<Vec<f32>, BoxError> {
        Fake.observation_embedding(obs_window)
    }
}

fn noisy(t: usize, b: usize, i: usize, d: usize) -> f32 {
    smooth(t, b, i, d) + ((t * 7 + b * 3 + i * 5 + d) % 11) as f32 * 0.05
}

#[test]
fn the_streaming_detector_gives_the_offline_scores_of_every_builtin_score() {
    use vigil_monitor::{ChunkShape, ScoreDetector, StepInput, running_sum};
    let calibration_episodes: Vec<RolloutEpisode> = (0..6)
        .map(|e| {
            episode(5 + e % 3, true, move |t, b, i, d| {
                noisy(t, b, i, d) + 0.03 * (e * (i + 1)) as f32
            })
        })
        .collect();
    let refs: Vec<&RolloutEpisode> = calibration_episodes.iter().collect();
    let test = episode(7, false, |t, b, i, d| {
        noisy(t, b, i, d) * (1.0 + 0.1 * t as f32)
    });
    let shape = ChunkShape {
        horizon: H,
        execution_horizon: K,
        action_dim: A,
    };
    for kind in ScoreKind::ALL {
        let calibration = Scorer::new(ScoreConfig::of(kind), Some(&Seeded))
            .unwrap()
            .calibrate(&refs, 0.2, QuantileRule::Conformal)
            .unwrap();
        let offline = Scorer::from_calibration(&calibration, Some(&Seeded)).unwrap();
        let want = offline.step_scores(&test).unwrap();
        let want_cumulative = running_sum(&want);
        let mut detector = ScoreDetector::new(&calibration, Some(&Seeded), Some(shape)).unwrap();
        detector.reset(test.seed);
        let mut first_alarm = None;
        for t in 0..test.steps() {
            let verdict = detector
                .observe(StepInput {
                    samples: test.samples(t),
                    batch: B,
                    executed: Some(test.chunk(t)),
                    obs_window: Some(test.window(t)),
                    env_step: Some(test.env_steps[t]),
                })
                .unwrap();
            assert_eq!(verdict.step, t);
            match (verdict.score, want[t]) {
                (None, None) => {}
                (Some(got), Some(w)) if kind == ScoreKind::Rnd => {
                    // One row through the networks instead of T: the kernels may sum in another order.
                    assert!(
                        (got - w).abs() <= 1e-6 * w.abs().max(1.0),
                        "{kind} step {t}: {got} vs {w}"
                    );
                }
                (got, w) => assert_eq!(got, w, "{kind} step {t}"),
            }
            assert!(
                (verdict.cumulative - want_cumulative[t]).abs()
                    <= 1e-9 * want_cumulative[t].abs().max(1.0),
                "{kind} step {t}"
            );
            if first_alarm.is_none() && want_cumulative[t] > calibration.threshold {
                first_alarm = Some(t);
            }
            assert_eq!(verdict.first_alarm_step, first_alarm, "{kind} step {t}");
        }
        // A second episode after a reset scores from scratch.
        detector.reset(test.seed);
        let again = detector
            .observe(StepInput {
                samples: test.samples(0),
                batch: B,
                executed: Some(test.chunk(0)),
                obs_window: Some(test.window(0)),
                env_step: None,
            })
            .unwrap();
        assert_eq!(
            (again.step, again.first_alarm_step.is_some()),
            (0, first_alarm == Some(0))
        );
    }
}

#[test]
fn the_streaming_detector_names_missing_inputs_and_bad_shapes_and_keeps_its_state() {
    use vigil_monitor::{ChunkShape, MonitorError, ScoreDetector, StepInput};
    let ep = episode(4, true, noisy);
    let refs = vec![&ep; 5];
    let shape = ChunkShape {
        horizon: H,
        execution_horizon: K,
        action_dim: A,
    };
    let calibration = Scorer::new(ScoreConfig::of(ScoreKind::TemporalMin), None)
        .unwrap()
        .calibrate(&refs, 0.2, QuantileRule::Conformal)
        .unwrap();
    // temporal-min does not record its shape.
    let err = ScoreDetector::new(&calibration, None, None).unwrap_err();
    assert!(err.to_string().contains("give h, k and A"), "{err}");
    let mut detector = ScoreDetector::new(&calibration, None, Some(shape)).unwrap();
    let err = detector
        .observe(StepInput::samples(ep.samples(0), B))
        .unwrap_err();
    assert!(
        matches!(&err, MonitorError::InvalidRollouts { field, .. } if field == "action.chunk"),
        "{err}"
    );
    let step = |t: usize| StepInput {
        executed: Some(ep.chunk(t)),
        ..StepInput::samples(ep.samples(t), B)
    };
    detector.observe(step(0)).unwrap();
    // The batch is fixed by the first step; a short chunk is refused; neither counts as a step.
    let err = detector
        .observe(StepInput {
            batch: B - 1,
            samples: &ep.samples(1)[..(B - 1) * H * A],
            ..step(1)
        })
        .unwrap_err();
    assert!(
        matches!(
            err,
            MonitorError::ShapeMismatch {
                what: "observed batch",
                ..
            }
        ),
        "{err}"
    );
    let err = detector
        .observe(StepInput {
            executed: Some(&ep.chunk(1)[..3]),
            ..step(1)
        })
        .unwrap_err();
    assert!(
        matches!(
            err,
            MonitorError::ShapeMismatch {
                what: "executed chunk",
                ..
            }
        ),
        "{err}"
    );
    let v = detector.observe(step(1)).unwrap();
    assert_eq!(v.step, 1);
    let offline = Scorer::from_calibration(&calibration, None)
        .unwrap()
        .step_scores(&ep)
        .unwrap();
    assert_eq!(v.score, offline[1]);
    // A STAC calibration records its shape, and a contradicting one is refused.
    let stac = Scorer::new(ScoreConfig::of(ScoreKind::StacMmd), None)
        .unwrap()
        .calibrate(&refs, 0.2, QuantileRule::Conformal)
        .unwrap();
    assert_eq!(
        ScoreDetector::new(&stac, None, None).unwrap().shape(),
        shape
    );
    let other = ChunkShape {
        execution_horizon: 1,
        ..shape
    };
    assert!(ScoreDetector::new(&stac, None, Some(other)).is_err());
    // A model-based score needs the policy.
    let ddpm = Scorer::new(ScoreConfig::of(ScoreKind::DdpmLoss), Some(&Fake))
        .unwrap()
        .calibrate(&refs, 0.2, QuantileRule::Conformal)
        .unwrap();
    assert!(matches!(
        ScoreDetector::new(&ddpm, None, Some(shape)).unwrap_err(),
        MonitorError::NeedsPolicy { .. }
    ));
}
