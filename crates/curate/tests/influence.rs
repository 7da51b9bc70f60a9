//! CUPID's influence pipeline on a tiny model with exact, analytic gradients: features on disk,
//! the kernel, the aggregated influence table and the scores equal a direct computation, and the
//! curation steps check their inputs.

use std::path::Path;

use anyhow::Result;
use vigil_core::{BoxError, OutputGradient, SampleLayout};
use vigil_curate::features::{self, SetKind};
use vigil_curate::{
    FeaturizeConfig, Method, ProjectorConfig, ProjectorKind, ScoreConfig, Shard, Sources,
};
use vigil_data::{DType, DatasetSpec, DatasetWriter, EpisodeBuffer, FeatureSpec};

const OBS: &str = "observation.state";
const ACT: &str = "action";

fn layout() -> SampleLayout {
    SampleLayout {
        obs_key: OBS.into(),
        action_key: ACT.into(),
        obs_dim: 2,
        action_dim: 2,
        n_obs_steps: 2,
        horizon: 4,
        n_action_steps: 2,
    }
}

/// `f = mean over draws of (theta . phi(sample, draw))^2`, gradient `mean 2 (theta . phi) phi`.
struct Quadratic {
    theta: Vec<f32>,
}

impl Quadratic {
    fn phi(&self, window: &[f32], chunk: &[f32], t: usize, noise: &[f32]) -> Vec<f32> {
        let s: f32 = window.iter().sum::<f32>() * 0.3
            + chunk
                .iter()
                .enumerate()
                .map(|(i, v)| v * (i as f32 * 0.1 + 0.5))
                .sum::<f32>()
            + t as f32 * 0.01
            + noise.iter().sum::<f32>() * 0.05;
        (0..self.theta.len())
            .map(|i| ((i as f32 + 1.0) * s).sin() + 0.1 * (i as f32 * window[0]).cos())
            .collect()
    }
}

impl OutputGradient for Quadratic {
    fn num_params(&self) -> usize {
        self.theta.len()
    }
    fn sample_layout(&self) -> SampleLayout {
        layout()
    }
    fn diffusion_steps(&self) -> usize {
        10
    }
    fn model_id(&self) -> String {
        let bits: Vec<String> = self.theta.iter().map(|v| v.to_bits().to_string()).collect();
        format!("quadratic-{}", bits.join("-"))
    }
    fn param_order(&self) -> Vec<(String, Vec<usize>)> {
        vec![("theta".into(), vec![self.theta.len()])]
    }
    fn output_gradient(
        &self,
        window: &[f32],
        chunk: &[f32],
        timesteps: &[usize],
        noise: &[f32],
        grad: &mut [f32],
    ) -> Result<f32, BoxError> {
        grad.fill(0.0);
        let per = chunk.len();
        let d = timesteps.len() as f32;
        let mut value = 0.0;
        for (k, &t) in timesteps.iter().enumerate() {
            let phi = self.phi(window, chunk, t, &noise[k * per..(k + 1) * per]);
            let y: f32 = self.theta.iter().zip(&phi).map(|(a, b)| a * b).sum();
            value += y * y / d;
            for (g, f) in grad.iter_mut().zip(&phi) {
                *g += 2.0 * y * f / d;
            }
        }
        Ok(value)
    }
    fn output_values(
        &self,
        window: &[f32],
        chunk: &[f32],
        timesteps: &[usize],
        noise: &[f32],
    ) -> Result<vigil_core::OutputValues, BoxError> {
        let mut grad = vec![0.0; self.theta.len()];
        let output = self.output_gradient(window, chunk, timesteps, noise, &mut grad)?;
        // A loss that falls as the output grows, so that the two differ.
        Ok(vigil_core::OutputValues {
            output,
            loss: 1.0 / (1.0 + output),
        })
    }
}

fn write_demos(dir: &Path, episodes: usize, seed: f32) -> Result<()> {
    let spec = DatasetSpec::new(10, "test")
        .with_feature(OBS, FeatureSpec::new(DType::Float32, [2]))
        .with_feature(ACT, FeatureSpec::new(DType::Float32, [2]));
    let mut w = DatasetWriter::create(dir, spec)?;
    for e in 0..episodes {
        let len = 5 + e % 3;
        let obs: Vec<f32> = (0..len * 2)
            .map(|i| ((i as f32 + seed) * 0.7 + e as f32).sin())
            .collect();
        let act: Vec<f32> = (0..len * 2)
            .map(|i| ((i as f32 * 1.3 + seed) + e as f32 * 0.4).cos())
            .collect();
        let mut b = EpisodeBuffer::new("push");
        b.extra
            .insert("quality".into(), ["high", "medium", "low"][e % 3].into());
        b.extra
            .insert("strategy".into(), ["slide", "lift"][e % 2].into());
        b.set(OBS, obs).set(ACT, act);
        w.add_episode(&b)?;
    }
    w.finish()?;
    Ok(())
}

fn write_rollouts(dir: &Path, episodes: usize) -> Result<()> {
    let spec = DatasetSpec::new(10, "test")
        .with_feature(
            "observation.window",
            FeatureSpec::new(DType::Float32, [2, 2]),
        )
        .with_feature("action.chunk", FeatureSpec::new(DType::Float32, [4, 2]));
    let mut w = DatasetWriter::create(dir, spec)?;
    for e in 0..episodes {
        let rows = 2 + e % 2;
        let win: Vec<f32> = (0..rows * 4)
            .map(|i| (i as f32 * 0.9 + e as f32 * 2.1).sin())
            .collect();
        let ch: Vec<f32> = (0..rows * 8)
            .map(|i| (i as f32 * 0.45 - e as f32).cos())
            .collect();
        let mut b = EpisodeBuffer::new("push");
        b.success = Some(e % 3 != 0);
        b.set("observation.window", win).set("action.chunk", ch);
        w.add_episode(&b)?;
    }
    w.finish()?;
    Ok(())
}

struct Fixture {
    _tmp: tempfile::TempDir,
    train: std::path::PathBuf,
    holdout: std::path::PathBuf,
    rollouts: std::path::PathBuf,
    root: std::path::PathBuf,
}

fn fixture() -> Result<Fixture> {
    let tmp = tempfile::tempdir()?;
    let root = tmp.path().to_path_buf();
    let (train, holdout, rollouts) = (
        root.join("train"),
        root.join("holdout"),
        root.join("rollouts"),
    );
    write_demos(&train, 6, 0.0)?;
    write_demos(&holdout, 3, 5.0)?;
    write_rollouts(&rollouts, 4)?;
    Ok(Fixture {
        _tmp: tmp,
        train,
        holdout,
        rollouts,
        root,
    })
}

fn model() -> Quadratic {
    Quadratic {
        theta: (0..12)
            .map(|i| ((i * 37 % 11) as f32 - 5.0) * 0.1)
            .collect(),
    }
}

fn identity_config() -> FeaturizeConfig {
    FeaturizeConfig {
        projector: ProjectorConfig {
            kind: ProjectorKind::Identity,
            dim: 0,
            seed: 0,
        },
        matrix: None,
        draws: 3,
        seed: 4,
        chunk_rows: 5,
    }
}

/// Exact gradients of every sample of a set, divided by sqrt(p), `[n, p]` in f64.
fn exact_rows(m: &Quadratic, s: &features::Samples, config: &FeaturizeConfig) -> Vec<Vec<f64>> {
    let l = layout();
    let (wl, cl) = (l.window_len(), l.chunk_len());
    let p = m.num_params();
    (0..s.meta.rows)
        .map(|r| {
            let (ts, noise) = features::draws(config.seed, s.meta.kind, r, config.draws, 10, cl);
            let mut g = vec![0f32; p];
            m.output_gradient(
                &s.windows[r * wl..(r + 1) * wl],
                &s.chunks[r * cl..(r + 1) * cl],
                &ts,
                &noise,
                &mut g,
            )
            .unwrap();
            g.iter()
                .map(|v| f64::from(*v) / (p as f64).sqrt())
                .collect()
        })
        .collect()
}

#[test]
fn identity_features_give_exactly_the_direct_influence() -> Result<()> {
    let fx = fixture()?;
    let m = model();
    let config = identity_config();
    let out = fx.root.join("features");
    let sources = Sources {
        train: fx.train.clone(),
        holdout: Some(fx.holdout.clone()),
        rollouts: Some(fx.rollouts.clone()),
    };
    let meta = vigil_curate::featurize(&m, &sources, &config, &out, Shard::default(), |_| {})?;
    assert_eq!(meta.dim, 12);
    // fp32 features, kernel inverse and products: with lambda 0.01 (condition ~1e3 here) the error
    // reaches 1.2e-5 relative; 0.1 keeps it under the 1e-5 this test asks.
    let lambda = 0.1;
    let scores = vigil_curate::curate::score_features(&out, lambda, &ScoreConfig::default())?;

    // Direct: K = X^T X + lambda I over the training rows, influence g'^T K^-1 g, summed per pair.
    let l = layout();
    let train = features::demo_samples(&fx.train, SetKind::Train, &l)?;
    let holdout = features::demo_samples(&fx.holdout, SetKind::Holdout, &l)?;
    let roll = features::rollout_samples(&fx.rollouts, &l)?;
    let (xt, xh, xr) = (
        exact_rows(&m, &train, &config),
        exact_rows(&m, &holdout, &config),
        exact_rows(&m, &roll, &config),
    );
    let p = 12;
    let mut k = nalgebra::DMatrix::<f64>::identity(p, p) * lambda;
    for row in &xt {
        let v = nalgebra::DVector::from_column_slice(row);
        k += &v * v.transpose();
    }
    let kinv = k.try_inverse().expect("positive definite");
    let infl = |a: &[f64], b: &[f64]| -> f64 {
        let (a, b) = (
            nalgebra::DVector::from_column_slice(a),
            nalgebra::DVector::from_column_slice(b),
        );
        (a.transpose() * &kinv * b)[(0, 0)]
    };
    let mut checked = 0;
    for (set, rows, samples) in [
        (SetKind::Train, &xt, &train),
        (SetKind::Holdout, &xh, &holdout),
    ] {
        for ep in &samples.meta.episodes {
            let mut perf = 0.0;
            let (mut mom_sum, mut mam_sum) = (0.0, 0.0);
            for r in &roll.meta.episodes {
                let ret = if r.success == Some(true) { 1.0 } else { -1.0 };
                let mut pair = 0.0;
                let (mut mom, mut mam) = (f64::NEG_INFINITY, f64::INFINITY);
                for x in &xr[r.first_row..r.first_row + r.rows] {
                    let vals: Vec<f64> = rows[ep.first_row..ep.first_row + ep.rows]
                        .iter()
                        .map(|g| infl(x, g))
                        .collect();
                    pair += vals.iter().sum::<f64>();
                    mom = mom.max(vals.iter().copied().fold(f64::INFINITY, f64::min));
                    mam = mam.min(vals.iter().copied().fold(f64::NEG_INFINITY, f64::max));
                }
                perf += ret * pair;
                mom_sum += mom;
                mam_sum += mam;
            }
            let got = scores
                .demos
                .iter()
                .find(|d| d.set == set && d.episode_index == ep.episode_index)
                .expect("every demo is scored");
            let close = |a: f64, b: f64| (a - b).abs() <= 1e-5 * b.abs().max(1e-3);
            assert!(
                close(got.performance, perf),
                "{set:?} {}: {} vs {perf}",
                ep.episode_index,
                got.performance
            );
            let mr = roll.meta.episodes.len() as f64;
            assert!(
                close(got.max_of_min, mom_sum / mr),
                "max_of_min {} vs {}",
                got.max_of_min,
                mom_sum / mr
            );
            assert!(
                close(got.min_of_max, mam_sum / mr),
                "min_of_max {} vs {}",
                got.min_of_max,
                mam_sum / mr
            );
            assert_eq!(
                got.score, got.performance,
                "CUPID's score is the performance influence"
            );
            checked += 1;
        }
    }
    assert_eq!(checked, 9);
    Ok(())
}

#[test]
fn featurisation_resumes_shards_and_is_deterministic() -> Result<()> {
    let fx = fixture()?;
    let m = model();
    let mut config = identity_config();
    config.projector = ProjectorConfig {
        kind: ProjectorKind::Srht,
        dim: 8,
        seed: 1,
    };
    let sources = Sources {
        train: fx.train.clone(),
        holdout: None,
        rollouts: Some(fx.rollouts.clone()),
    };
    // One directory in two shards, one in one go: the same bytes.
    let (a, b) = (fx.root.join("a"), fx.root.join("b"));
    for i in 0..2 {
        vigil_curate::featurize(
            &m,
            &sources,
            &config,
            &a,
            Shard { index: i, count: 2 },
            |_| {},
        )?;
    }
    vigil_curate::featurize(&m, &sources, &config, &b, Shard::default(), |_| {})?;
    let meta = features::read_meta(&a)?;
    for kind in [SetKind::Train, SetKind::Rollouts] {
        let chunks = meta.set(kind).unwrap().chunks(config.chunk_rows);
        assert!(chunks >= 2, "the fixture spans several chunks");
        for c in 0..chunks {
            assert_eq!(
                std::fs::read(features::chunk_path(&a, kind, c))?,
                std::fs::read(features::chunk_path(&b, kind, c))?
            );
        }
    }
    // Featurised on a pool of one thread and of three: the same bytes (rows are dealt out to the
    // threads, each row's work serial inside).
    for threads in [1, 3] {
        let dir = fx.root.join(format!("threads-{threads}"));
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()?;
        pool.install(|| {
            vigil_curate::featurize(&m, &sources, &config, &dir, Shard::default(), |_| {})
        })?;
        for kind in [SetKind::Train, SetKind::Rollouts] {
            for c in 0..meta.set(kind).unwrap().chunks(config.chunk_rows) {
                assert_eq!(
                    std::fs::read(features::chunk_path(&dir, kind, c))?,
                    std::fs::read(features::chunk_path(&b, kind, c))?,
                    "{threads} threads, {} chunk {c}",
                    kind.name()
                );
            }
        }
    }
    // A lost chunk is reported, then recomputed by a rerun, which touches nothing else.
    let lost = features::chunk_path(&a, SetKind::Train, 1);
    std::fs::remove_file(&lost)?;
    let err = vigil_curate::curate::score_features(&a, 0.1, &ScoreConfig::default())
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("incomplete") && err.contains("chunk-00001"),
        "{err}"
    );
    let mut progress = Vec::new();
    vigil_curate::featurize(&m, &sources, &config, &a, Shard::default(), |p| {
        progress.push(p);
    })?;
    assert_eq!(
        progress.last().unwrap().resumed + 1,
        progress.last().unwrap().total
    );
    assert_eq!(
        std::fs::read(&lost)?,
        std::fs::read(features::chunk_path(&b, SetKind::Train, 1))?
    );
    // Another model, or other settings, on the same directory is refused.
    let other = Quadratic {
        theta: vec![0.5; 12],
    };
    let err = vigil_curate::featurize(&other, &sources, &config, &a, Shard::default(), |_| {})
        .unwrap_err()
        .to_string();
    assert!(err.contains("model_id"), "{err}");
    let mut changed = config.clone();
    changed.draws = 5;
    let err = vigil_curate::featurize(&m, &sources, &changed, &a, Shard::default(), |_| {})
        .unwrap_err()
        .to_string();
    assert!(err.contains("config"), "{err}");
    Ok(())
}

#[test]
fn curation_writes_the_kept_and_selected_episodes_and_checks_its_inputs() -> Result<()> {
    let fx = fixture()?;
    let m = model();
    let out = fx.root.join("features");
    let sources = Sources {
        train: fx.train.clone(),
        holdout: Some(fx.holdout.clone()),
        rollouts: Some(fx.rollouts.clone()),
    };
    vigil_curate::featurize(
        &m,
        &sources,
        &identity_config(),
        &out,
        Shard::default(),
        |_| {},
    )?;
    let l = layout();
    for method in Method::ALL {
        let config = ScoreConfig {
            method,
            ..ScoreConfig::default()
        };
        let s = vigil_curate::curate::score_features(&out, 0.01, &config)?;
        assert_eq!(s.demos.len(), 9, "{method:?}");
        assert!(s.demos.iter().all(|d| d.score.is_finite()), "{method:?}");
        assert_eq!((s.rollouts, s.successes), (4, 2));
    }
    let scores = vigil_curate::curate::score_features(
        &out,
        0.01,
        &ScoreConfig {
            method: Method::Oracle,
            ..ScoreConfig::default()
        },
    )?;
    // The oracle removes the low tier first: episodes 2 and 5 of the fixture.
    let filtered = fx.root.join("filtered");
    let report = vigil_curate::curate::write_curated(
        &scores,
        &l,
        vigil_curate::curate::Curation::Filter(2),
        &filtered,
        vigil_data::ConvertOptions::default(),
    )?;
    assert_eq!(report.removed, [2, 5]);
    let ds = vigil_data::Dataset::open(&filtered)?;
    assert_eq!(ds.num_episodes(), 4);
    assert!(
        ds.episodes()
            .iter()
            .all(|e| e.extra.get("quality").and_then(|q| q.as_str()) != Some("low"))
    );
    let selected = fx.root.join("selected");
    let report = vigil_curate::curate::write_curated(
        &scores,
        &l,
        vigil_curate::curate::Curation::Select(1),
        &selected,
        vigil_data::ConvertOptions::default(),
    )?;
    assert_eq!(report.added, [0], "holdout episode 0 is the high tier");
    assert_eq!(vigil_data::Dataset::open(&selected)?.num_episodes(), 7);
    // The oracle by strategy labels, best first: "lift" (odd episodes) before "slide".
    let by_strategy = |order: &[&str]| {
        vigil_curate::curate::score_features(
            &out,
            0.01,
            &ScoreConfig {
                method: Method::Oracle,
                oracle_strategies: Some(order.iter().map(|s| (*s).to_owned()).collect()),
                ..ScoreConfig::default()
            },
        )
    };
    let strategies = by_strategy(&["lift", "slide"])?;
    let report = vigil_curate::curate::write_curated(
        &strategies,
        &l,
        vigil_curate::curate::Curation::Filter(3),
        &fx.root.join("lift-only"),
        vigil_data::ConvertOptions::default(),
    )?;
    assert_eq!(report.removed, [0, 2, 4], "the slide episodes go first");
    let err = by_strategy(&["lift"]).unwrap_err().to_string();
    assert!(err.contains("slide") && err.contains("lift"), "{err}");
    // Bad k, and a changed dataset.
    let err = vigil_curate::curate::write_curated(
        &scores,
        &l,
        vigil_curate::curate::Curation::Filter(6),
        &fx.root.join("x"),
        vigil_data::ConvertOptions::default(),
    )
    .unwrap_err()
    .to_string();
    assert!(err.contains("k = 6"), "{err}");
    let mut moved = scores.clone();
    moved.train.dataset = fx.holdout.clone();
    let err = vigil_curate::curate::write_curated(
        &moved,
        &l,
        vigil_curate::curate::Curation::Filter(1),
        &fx.root.join("y"),
        vigil_data::ConvertOptions::default(),
    )
    .unwrap_err()
    .to_string();
    assert!(err.contains("sample fingerprint"), "{err}");
    assert!(
        !fx.root.join("y").exists(),
        "nothing is written on a mismatch"
    );
    Ok(())
}

#[test]
fn imported_features_score_like_vigils_own() -> Result<()> {
    let fx = fixture()?;
    let m = model();
    let out = fx.root.join("features");
    let sources = Sources {
        train: fx.train.clone(),
        holdout: None,
        rollouts: Some(fx.rollouts.clone()),
    };
    let meta = vigil_curate::featurize(
        &m,
        &sources,
        &identity_config(),
        &out,
        Shard::default(),
        |_| {},
    )?;
    // Write each set as one .npy and its episodes as JSON, as a user of another featuriser would.
    let mut sets = Vec::new();
    for kind in [SetKind::Train, SetKind::Rollouts] {
        let x = features::read_set(&out, &meta, kind)?;
        let f = fx.root.join(format!("{}.npy", kind.name()));
        vigil_curate::npy::write(&f, &x)?;
        let eps: Vec<serde_json::Value> = meta
            .set(kind)
            .unwrap()
            .episodes
            .iter()
            .map(|e| serde_json::json!({"episode_index": e.episode_index, "rows": e.rows, "success": e.success}))
            .collect();
        let e = fx.root.join(format!("{}.json", kind.name()));
        std::fs::write(&e, serde_json::to_string(&eps)?)?;
        sets.push(features::ImportSet {
            kind,
            features: f,
            episodes: e,
            dataset: if kind == SetKind::Train {
                fx.train.clone()
            } else {
                std::path::PathBuf::new()
            },
        });
    }
    let imported = fx.root.join("imported");
    let im = features::import(&sets, &imported)?;
    assert!(im.model_id.starts_with("external:"));
    let a = vigil_curate::curate::score_features(&out, 0.1, &ScoreConfig::default())?;
    let b = vigil_curate::curate::score_features(&imported, 0.1, &ScoreConfig::default())?;
    let sa: Vec<f64> = a.demos.iter().map(|d| d.score).collect();
    let sb: Vec<f64> = b.demos.iter().map(|d| d.score).collect();
    assert_eq!(sa, sb);
    // Filter-k on imported features checks the dataset by its episode count.
    let report = vigil_curate::curate::write_curated(
        &b,
        &im.layout,
        vigil_curate::curate::Curation::Filter(1),
        &fx.root.join("f"),
        vigil_data::ConvertOptions::default(),
    )?;
    assert_eq!(report.episodes, 5);
    let mut wrong = b.clone();
    wrong.train.dataset = fx.holdout.clone();
    let err = vigil_curate::curate::write_curated(
        &wrong,
        &im.layout,
        vigil_curate::curate::Curation::Filter(1),
        &fx.root.join("g"),
        vigil_data::ConvertOptions::default(),
    )
    .unwrap_err()
    .to_string();
    assert!(err.contains("episodes"), "{err}");
    // Rows that do not add up are refused, naming the file.
    std::fs::write(&sets[0].episodes, r#"[{"episode_index": 0, "rows": 3}]"#)?;
    let err = features::import(&sets, &fx.root.join("bad"))
        .unwrap_err()
        .to_string();
    assert!(err.contains("train.json") && err.contains("rows"), "{err}");
    Ok(())
}

#[test]
fn lds_matches_subsets_by_their_samples_and_scores_exact_predictions_as_one() -> Result<()> {
    use vigil_curate::lds::{self, OutputsFile};
    let fx = fixture()?;
    let m = model();
    let out = fx.root.join("features");
    let sources = Sources {
        train: fx.train.clone(),
        holdout: Some(fx.holdout.clone()),
        rollouts: Some(fx.rollouts.clone()),
    };
    let config = identity_config();
    let meta = vigil_curate::featurize(&m, &sources, &config, &out, Shard::default(), |_| {})?;
    let lambda = 0.1;

    // A model "retrained" on training episodes 4, 1, 3 (in that order in its dataset).
    let sub = fx.root.join("subset");
    vigil_data::subset(
        &[(fx.train.as_path(), &[4, 1, 3][..])],
        &sub,
        vigil_data::ConvertOptions::default(),
    )?;
    let retrained = Quadratic {
        theta: m.theta.iter().map(|v| v * 0.9 + 0.01).collect(),
    };
    let o = lds::evaluate_outputs(&retrained, &out, &sub)?;
    assert_eq!(o.subset, [1, 3, 4]);
    assert_eq!(o.policy_id, retrained.model_id());
    assert_eq!(o.features_model_id, meta.model_id);
    // The values are the model's own at the featurisation's draws.
    let l = layout();
    let (wl, cl) = (l.window_len(), l.chunk_len());
    let roll = features::rollout_samples(&fx.rollouts, &l)?;
    assert_eq!(o.loss.len(), roll.meta.rows);
    for r in 0..roll.meta.rows {
        let (ts, noise) = features::draws(config.seed, SetKind::Rollouts, r, config.draws, 10, cl);
        let v = retrained
            .output_values(
                &roll.windows[r * wl..(r + 1) * wl],
                &roll.chunks[r * cl..(r + 1) * cl],
                &ts,
                &noise,
            )
            .unwrap();
        assert_eq!((o.output[r], o.loss[r]), (v.output, v.loss), "row {r}");
    }
    let path = fx.root.join("o.json");
    lds::write_outputs(&path, &o)?;
    assert_eq!(lds::read_outputs(&path)?, o);
    // A dataset holding a demonstration that was not featurised as training data is refused.
    let err = lds::evaluate_outputs(&retrained, &out, &fx.holdout)
        .unwrap_err()
        .to_string();
    assert!(err.contains("featurised training demonstrations"), "{err}");

    // The per-sample influences sum to the table's per-rollout sums.
    let train = features::read_set(&out, &meta, SetKind::Train)?;
    let rollouts = features::read_set(&out, &meta, SetKind::Rollouts)?;
    let kernel = vigil_curate::Kernel::fit(&train, lambda)?;
    let (train_meta, roll_meta) = (
        meta.set(SetKind::Train).unwrap(),
        meta.set(SetKind::Rollouts).unwrap(),
    );
    let (demos, infl) = vigil_curate::influence::sample_influences(
        &kernel,
        (&rollouts, roll_meta),
        &[(&train, train_meta)],
    )?;
    let n = demos.len();
    assert_eq!(n, 6);
    let table = vigil_curate::influence::influence_table(
        &kernel,
        (&rollouts, roll_meta),
        &[(&train, train_meta)],
    )?;
    for (t, ep) in roll_meta.episodes.iter().enumerate() {
        for j in 0..n {
            let s: f64 = (ep.first_row..ep.first_row + ep.rows)
                .map(|z| infl[z * n + j])
                .sum();
            let want = f64::from(table.sum.data[t * n + j]);
            assert!(
                (s - want).abs() <= 1e-5 * want.abs().max(1e-3),
                "{s} vs {want}"
            );
        }
    }

    // Outputs whose negative loss is exactly the predicted sum over the subset: LDS 1 per sample and
    // per rollout; with the sign flipped, -1; the shuffled control below 1.
    let subsets: [&[usize]; 8] = [
        &[0, 1, 2],
        &[3, 4, 5],
        &[0, 2, 4],
        &[1, 3, 5],
        &[0, 1, 5],
        &[2, 3, 4],
        &[0, 3],
        &[1, 2, 4, 5],
    ];
    let synthetic = |sign: f32| -> Vec<(std::path::PathBuf, OutputsFile)> {
        subsets
            .iter()
            .enumerate()
            .map(|(s, subset)| {
                let pred: Vec<f32> = (0..roll_meta.rows)
                    .map(|z| subset.iter().map(|&j| infl[z * n + j]).sum::<f64>() as f32)
                    .collect();
                let file = OutputsFile {
                    policy_id: format!("model-{s}"),
                    subset: subset.to_vec(),
                    loss: pred.iter().map(|p| -sign * p).collect(),
                    output: pred.clone(),
                    ..o.clone()
                };
                (fx.root.join(format!("s{s}.json")), file)
            })
            .collect()
    };
    let report = lds::lds(&out, lambda, 0, &synthetic(1.0))?;
    assert_eq!((report.subsets, report.demonstrations), (8, 6));
    for f in [&report.per_sample, &report.per_rollout] {
        assert!((f.neg_loss.mean - 1.0).abs() < 1e-6, "{f:?}");
        assert!((f.output.mean - 1.0).abs() < 1e-6, "{f:?}");
        assert!(f.shuffled_neg_loss.mean < 0.95, "{f:?}");
    }
    assert_eq!(report.per_sample.neg_loss.units, roll_meta.rows);
    assert_eq!(report.per_rollout.neg_loss.units, 4);
    assert_eq!(report.per_sample.neg_loss.clusters, 4);
    let flipped = lds::lds(&out, lambda, 0, &synthetic(-1.0))?;
    assert!((flipped.per_sample.neg_loss.mean + 1.0).abs() < 1e-6);
    // Deterministic, and the errors name what is wrong.
    assert_eq!(lds::lds(&out, lambda, 0, &synthetic(1.0))?, report);
    let err = lds::lds(&out, lambda, 0, &synthetic(1.0)[..2])
        .unwrap_err()
        .to_string();
    assert!(err.contains("at least 3"), "{err}");
    let mut twice = synthetic(1.0);
    twice[1].1.policy_id = twice[0].1.policy_id.clone();
    let err = lds::lds(&out, lambda, 0, &twice).unwrap_err().to_string();
    assert!(
        err.contains("policy_id") && err.contains("s0.json"),
        "{err}"
    );
    let mut other = synthetic(1.0);
    other[2].1.rollouts_content_id = "feed".into();
    let err = lds::lds(&out, lambda, 0, &other).unwrap_err().to_string();
    assert!(
        err.contains("rollouts_content_id") && err.contains("s2.json"),
        "{err}"
    );
    let mut redrawn = synthetic(1.0);
    redrawn[1].1.seed += 1;
    let err = lds::lds(&out, lambda, 0, &redrawn).unwrap_err().to_string();
    assert!(err.contains("draws") && err.contains("s1.json"), "{err}");
    Ok(())
}
