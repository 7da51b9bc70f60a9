//! The curation steps on files: scoring a features directory (with its influence table cached per
//! `lambda`), the scores file, and writing a curated dataset.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::baselines::{self, EpisodeStates};
use crate::error::{CurateError, Result};
use crate::features::{self, FeaturesMeta, SetKind};
use crate::influence::{self, DemoRef, InfluenceTable, Kernel};
use crate::npy;
use crate::scores::{self, DemoScore, ScoreConfig};

/// The cached influence table of a features directory for one `lambda`.
fn table_dir(features: &Path, lambda: f64) -> PathBuf {
    features.join(format!("influence-lambda-{lambda:e}"))
}

#[derive(Serialize, Deserialize)]
struct TableMeta {
    lambda: f64,
    model_id: String,
    rollouts: Vec<features::EpisodeRows>,
    demos: Vec<DemoRef>,
}

/// The influence table of a features directory (training set, holdout if featurised, rollouts),
/// computed once per `lambda` and cached in `influence-lambda-<lambda>/` beside the features.
///
/// # Errors
/// Incomplete featurisations, a directory without rollouts, a singular kernel, I/O errors.
pub fn influence_for(dir: &Path, meta: &FeaturesMeta, lambda: f64) -> Result<InfluenceTable> {
    let cache = table_dir(dir, lambda);
    let meta_path = cache.join("table.json");
    if meta_path.exists() {
        let text =
            std::fs::read_to_string(&meta_path).map_err(|e| CurateError::io(&meta_path, e))?;
        let t: TableMeta = serde_json::from_str(&text).map_err(|e| CurateError::Invalid {
            path: meta_path.clone(),
            field: "json".into(),
            value: e.to_string(),
            reason: "not a vigil influence table".into(),
        })?;
        if t.model_id == meta.model_id {
            return Ok(InfluenceTable {
                rollouts: t.rollouts,
                demos: t.demos,
                sum: npy::read(&cache.join("sum.npy"))?,
                max_of_min: npy::read(&cache.join("max_of_min.npy"))?,
                min_of_max: npy::read(&cache.join("min_of_max.npy"))?,
            });
        }
    }
    let rollout_meta = meta
        .set(SetKind::Rollouts)
        .ok_or_else(|| CurateError::Argument {
            name: "features".into(),
            value: dir.display().to_string(),
            reason: "no rollouts were featurised (featurize with --rollouts)".into(),
        })?;
    let train = features::read_set(dir, meta, SetKind::Train)?;
    let kernel = Kernel::fit(&train, lambda)?;
    let rollouts = features::read_set(dir, meta, SetKind::Rollouts)?;
    let train_meta = meta.train();
    let holdout = match meta.set(SetKind::Holdout) {
        Some(h) => Some((features::read_set(dir, meta, SetKind::Holdout)?, h)),
        None => None,
    };
    let mut demos = vec![(&train, train_meta)];
    if let Some((m, h)) = &holdout {
        demos.push((m, h));
    }
    let table = influence::influence_table(&kernel, (&rollouts, rollout_meta), &demos)?;
    std::fs::create_dir_all(&cache).map_err(|e| CurateError::io(&cache, e))?;
    npy::write(&cache.join("sum.npy"), &table.sum)?;
    npy::write(&cache.join("max_of_min.npy"), &table.max_of_min)?;
    npy::write(&cache.join("min_of_max.npy"), &table.min_of_max)?;
    let t = TableMeta {
        lambda,
        model_id: meta.model_id.clone(),
        rollouts: table.rollouts.clone(),
        demos: table.demos.clone(),
    };
    let text = serde_json::to_vec_pretty(&t).expect("serialises");
    vigil_core::fs::write_atomic(&meta_path, &text).map_err(|e| CurateError::io(&meta_path, e))?;
    Ok(table)
}

/// What `vigil curate score --out` writes: the scores and everything a curation step checks.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ScoresFile {
    /// The features directory scored.
    pub features: PathBuf,
    /// The model's fingerprint.
    pub model_id: String,
    /// The kernel's ridge.
    pub lambda: f64,
    /// The scoring settings.
    pub config: ScoreConfig,
    /// The training set's dataset and sample fingerprint.
    pub train: SetRef,
    /// The holdout set's, if featurised.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub holdout: Option<SetRef>,
    /// Rollouts scored, and how many succeeded.
    pub rollouts: usize,
    /// Successful rollouts.
    pub successes: usize,
    /// One score per demonstration (training, then holdout).
    pub demos: Vec<DemoScore>,
    /// What training Demo-SCORE's classifier did (method `demo-score` only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub demo_score: Option<baselines::DemoScoreReport>,
    /// How the samples were cut (the features directory's layout), so that curation can check the
    /// datasets' sample fingerprints where the features directory is absent. `None` in scores files
    /// written before it was recorded.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub layout: Option<vigil_core::SampleLayout>,
}

/// A featurised dataset.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SetRef {
    /// Its directory.
    pub dataset: PathBuf,
    /// [`features::content_id`] of its samples.
    pub content_id: String,
    /// Its episodes.
    pub episodes: usize,
    /// Imported features (checked by episode count, not by sample fingerprint).
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub external: bool,
}

/// Scores the demonstrations of a features directory.
///
/// # Errors
/// Those of [`influence_for`] and [`scores::score`].
pub fn score_features(dir: &Path, lambda: f64, config: &ScoreConfig) -> Result<ScoresFile> {
    let meta = features::read_meta(dir)?;
    let table = influence_for(dir, &meta, lambda)?;
    let mut demo_score = None;
    let demos = if config.method.from_states() {
        // The influence parts as every method has them, the score from the states.
        let mut demos = scores::parts(&table, config)?;
        let (demo_states, rollout_states) = set_states(&meta)?;
        let dim = meta.layout.obs_dim;
        let values = if config.method == scores::Method::DemoScore {
            let settings = baselines::DemoScoreConfig {
                seed: config.seed,
                ..baselines::DemoScoreConfig::default()
            };
            let (values, report) =
                baselines::demo_score(&demo_states, &rollout_states, dim, &settings)?;
            demo_score = Some(report);
            values
        } else {
            baselines::success_similarity(&demo_states, &rollout_states, dim)?
        };
        let order: Vec<_> = demo_states
            .iter()
            .map(|e| (e.set, e.episode_index))
            .collect();
        let want: Vec<_> = demos.iter().map(|d| (d.set, d.episode_index)).collect();
        if order != want {
            return Err(CurateError::Mismatch {
                path: dir.to_path_buf(),
                field: "demonstrations".into(),
                found: format!("{} read back from the datasets", order.len()),
                expected: format!("the {} of the influence table, in its order", want.len()),
            });
        }
        for (d, v) in demos.iter_mut().zip(values) {
            d.score = v;
        }
        demos
    } else {
        scores::score(&table, config)?
    };
    let set_ref = |kind| {
        meta.set(kind).map(|s| SetRef {
            dataset: s.dataset.clone(),
            content_id: s.content_id.clone(),
            episodes: s.episodes.len(),
            external: s.external,
        })
    };
    Ok(ScoresFile {
        layout: Some(meta.layout.clone()),
        features: dir.to_path_buf(),
        model_id: meta.model_id.clone(),
        lambda,
        config: config.clone(),
        train: set_ref(SetKind::Train).expect("the training set"),
        holdout: set_ref(SetKind::Holdout),
        rollouts: table.rollouts.len(),
        successes: table
            .rollouts
            .iter()
            .filter(|r| r.success == Some(true))
            .count(),
        demos,
        demo_score,
    })
}

/// The states of the featurised sets, read back from their datasets (checked against the features'
/// sample fingerprints): the demonstrations (training, then holdout, in the table's order) and the
/// rollouts.
fn set_states(meta: &FeaturesMeta) -> Result<(Vec<EpisodeStates>, Vec<EpisodeStates>)> {
    let load = |kind: SetKind| -> Result<Option<Vec<EpisodeStates>>> {
        let Some(set) = meta.set(kind) else {
            return Ok(None);
        };
        if set.external {
            return Err(CurateError::Argument {
                name: format!("{} set", kind.name()),
                value: set.dataset.display().to_string(),
                reason: "imported features carry no states: the state-based baselines need vigil's own featurisation".into(),
            });
        }
        let samples = features::checked_samples(&set.dataset, kind, &meta.layout, &set.content_id)?;
        Ok(Some(EpisodeStates::from_samples(&samples, &meta.layout)))
    };
    let mut demos = load(SetKind::Train)?.unwrap_or_default();
    demos.extend(load(SetKind::Holdout)?.unwrap_or_default());
    let rollouts = load(SetKind::Rollouts)?.unwrap_or_default();
    Ok((demos, rollouts))
}

/// Reads a scores file.
///
/// # Errors
/// [`CurateError::Io`] or [`CurateError::Invalid`] naming the file.
pub fn read_scores(path: &Path) -> Result<ScoresFile> {
    let text = std::fs::read_to_string(path).map_err(|e| CurateError::io(path, e))?;
    serde_json::from_str(&text).map_err(|e| CurateError::Invalid {
        path: path.to_owned(),
        field: format!("line {}", e.line()),
        value: e.to_string(),
        reason: "not a vigil scores file (vigil curate score --out)".into(),
    })
}

/// Which curation.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Curation {
    /// Remove the `k` lowest-scored training demonstrations.
    Filter(usize),
    /// Add the `k` highest-scored holdout demonstrations to the training set.
    Select(usize),
}

/// What [`write_curated`] did.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CurationReport {
    /// The new dataset.
    pub output: PathBuf,
    /// Training episodes kept.
    pub kept: Vec<usize>,
    /// Training episodes removed (filter-k).
    pub removed: Vec<usize>,
    /// Holdout episodes added (select-k).
    pub added: Vec<usize>,
    /// Episodes written.
    pub episodes: usize,
    /// Frames written.
    pub frames: usize,
}

/// Writes the curated dataset at `output` (atomically, the LeRobot layout of `options`): filter-k
/// keeps the training demonstrations but the `k` lowest-scored, select-k appends the `k`
/// highest-scored holdout ones. The datasets are checked against the scores' sample fingerprints
/// first ([`CurateError::Mismatch`] when one was changed or another is given).
///
/// # Errors
/// Mismatched datasets, a bad `k`, and the dataset reader's and writer's errors.
pub fn write_curated(
    scores_file: &ScoresFile,
    layout: &vigil_core::SampleLayout,
    curation: Curation,
    output: &Path,
    options: vigil_data::ConvertOptions,
) -> Result<CurationReport> {
    let check = |r: &SetRef, kind: SetKind| -> Result<()> {
        if r.external {
            let n = vigil_data::Dataset::open(&r.dataset)?.num_episodes();
            if n != r.episodes {
                return Err(CurateError::Mismatch {
                    path: r.dataset.clone(),
                    field: "episodes".into(),
                    found: n.to_string(),
                    expected: format!("{} (the imported {} features)", r.episodes, kind.name()),
                });
            }
            return Ok(());
        }
        features::checked_samples(&r.dataset, kind, layout, &r.content_id).map(|_| ())
    };
    check(&scores_file.train, SetKind::Train)?;
    let (kept, removed, added) = match curation {
        Curation::Filter(k) => {
            let (kept, removed) = scores::filter_k(&scores_file.demos, k)?;
            (kept, removed, Vec::new())
        }
        Curation::Select(k) => {
            let holdout = scores_file
                .holdout
                .as_ref()
                .ok_or_else(|| CurateError::Argument {
                    name: "select".into(),
                    value: k.to_string(),
                    reason: "the features have no holdout set (featurize with --holdout)".into(),
                })?;
            check(holdout, SetKind::Holdout)?;
            let added = scores::select_k(&scores_file.demos, k)?;
            ((0..scores_file.train.episodes).collect(), Vec::new(), added)
        }
    };
    let mut parts: Vec<(&Path, &[usize])> = vec![(scores_file.train.dataset.as_path(), &kept)];
    if let (Some(h), false) = (&scores_file.holdout, added.is_empty()) {
        parts.push((h.dataset.as_path(), &added));
    }
    let report = vigil_data::subset(&parts, output, options)?;
    Ok(CurationReport {
        output: report.output,
        kept,
        removed,
        added,
        episodes: report.episodes,
        frames: report.frames,
    })
}
