//! The linear datamodeling score (LDS; Park et al. 2023, TRAK's own check of an attribution): how
//! well the influences predict what retraining on a subset of the demonstrations does to each
//! rollout sample.
//!
//! Models are retrained on subsets `S_1 .. S_k` of the featurised training demonstrations (random
//! halves, say) and each is evaluated on the featurised rollout samples with the featurisation's own
//! draws ([`evaluate_outputs`], one [`OutputsFile`] per model). The attribution predicts sample `z`
//! under the model trained on `S` as `g(z; S) = sum over xi in S of tau(z, xi)`, `tau(z, xi)` the
//! action influences of `z` on `xi`'s samples summed ([`crate::influence::sample_influences`], the
//! kernel of the full-data model's training features). The LDS of `z` is the Spearman correlation,
//! over the subsets, of `g(z; S)` with the measured value; [`lds`] reports its mean over the samples,
//! and per rollout (predictions and values summed over the rollout's samples) its mean over the
//! rollouts with a 95 % interval.
//!
//! **Sign.** `tau > 0` means that the demonstration supports the sample's action (the reference's
//! convention, which CUPID's performance influence rewards), so the measured value is the *negative
//! training loss* of the sample (a likelihood proxy): LDS > 0 says the attribution predicts which
//! subsets fit the sample better. The report also gives the correlation with the featurised output
//! function itself (`l_square`), whose sign has no such reading, and a control: the same
//! predictions with the demonstrations shuffled (each unit its own seeded permutation of the
//! columns), which should sit near 0. Intervals are cluster-robust: a rollout's samples are not
//! independent draws ([`Correlation::ci95`]).

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use rand::seq::SliceRandom as _;
use serde::{Deserialize, Serialize};
use vigil_core::OutputGradient;

use crate::error::{CurateError, Result};
use crate::features::{self, FeaturesMeta, SetKind};
use crate::influence::{self, Kernel};

/// Version of [`OutputsFile`].
pub const OUTPUTS_FORMAT: u32 = 1;

/// A model's values on the featurised rollout samples (what `vigil curate outputs` writes).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct OutputsFile {
    /// Version ([`OUTPUTS_FORMAT`]).
    pub format: u32,
    /// The features directory's model (the full-data model the attribution is of).
    pub features_model_id: String,
    /// The model evaluated.
    pub policy_id: String,
    /// The dataset the evaluated model was trained on.
    pub trained_on: PathBuf,
    /// Its demonstrations as positions in the featurised training set (its episodes in order),
    /// found by their samples' fingerprints; sorted.
    pub subset: Vec<usize>,
    /// Fingerprint of the rollout samples evaluated (the featurised rollout set's).
    pub rollouts_content_id: String,
    /// Draws per sample and their seed (the featurisation's).
    pub draws: usize,
    /// Seed of the draws.
    pub seed: u64,
    /// Per rollout sample, the output function (`l_square` for the diffusion policy).
    pub output: Vec<f32>,
    /// Per rollout sample, the training loss under the same draws.
    pub loss: Vec<f32>,
}

/// Evaluates `model` (trained on `trained_on`, a subset of the featurised training demonstrations)
/// on every rollout sample of the features directory `dir`, with the featurisation's draws.
///
/// # Errors
/// [`CurateError::Mismatch`] when the model's sample layout differs from the features', a dataset
/// is not the one featurised, or an episode of `trained_on` is not one of the featurised training
/// demonstrations; dataset, model and I/O errors.
pub fn evaluate_outputs(
    model: &dyn OutputGradient,
    dir: &Path,
    trained_on: &Path,
) -> Result<OutputsFile> {
    let meta = features::read_meta(dir)?;
    let layout = model.sample_layout();
    if layout != meta.layout {
        return Err(CurateError::Mismatch {
            path: dir.join(features::META_FILE),
            field: "layout".into(),
            found: format!("{:?}", meta.layout),
            expected: format!("{layout:?} (the evaluated model's)"),
        });
    }
    let subset = subset_positions(&meta, trained_on)?;
    let set = rollout_set(dir, &meta)?;
    let samples =
        features::checked_samples(&set.dataset, SetKind::Rollouts, &layout, &set.content_id)?;
    let (wl, cl) = (layout.window_len(), layout.chunk_len());
    let steps = model.diffusion_steps();
    let mut values = vec![0f32; 2 * set.rows];
    features::rows_in_parallel(&mut values, 2, |row, out| -> Result<()> {
        let (ts, noise) = features::draws(
            meta.config.seed,
            SetKind::Rollouts,
            row,
            meta.config.draws,
            steps,
            cl,
        );
        let v = model
            .output_values(
                &samples.windows[row * wl..(row + 1) * wl],
                &samples.chunks[row * cl..(row + 1) * cl],
                &ts,
                &noise,
            )
            .map_err(|source| {
                let (episode, sample) = features::locate(set, row);
                CurateError::Model {
                    set: SetKind::Rollouts.name().into(),
                    episode,
                    sample,
                    source,
                }
            })?;
        out[0] = v.output;
        out[1] = v.loss;
        Ok(())
    })?;
    Ok(OutputsFile {
        format: OUTPUTS_FORMAT,
        features_model_id: meta.model_id.clone(),
        policy_id: model.model_id(),
        trained_on: trained_on.to_owned(),
        subset,
        rollouts_content_id: set.content_id.clone(),
        draws: meta.config.draws,
        seed: meta.config.seed,
        output: values.iter().step_by(2).copied().collect(),
        loss: values.iter().skip(1).step_by(2).copied().collect(),
    })
}

fn rollout_set<'a>(dir: &Path, meta: &'a FeaturesMeta) -> Result<&'a features::SetMeta> {
    meta.set(SetKind::Rollouts)
        .ok_or_else(|| CurateError::Argument {
            name: "features".into(),
            value: dir.display().to_string(),
            reason: "no rollouts were featurised (featurize with --rollouts)".into(),
        })
}

/// The positions in the featurised training set of the episodes of `trained_on`, matched by the
/// fingerprint of each episode's samples.
fn subset_positions(meta: &FeaturesMeta, trained_on: &Path) -> Result<Vec<usize>> {
    let train = meta.train();
    let full = features::checked_samples(
        &train.dataset,
        SetKind::Train,
        &meta.layout,
        &train.content_id,
    )?;
    let mut by_id: HashMap<String, usize> = HashMap::new();
    for (pos, id) in episode_ids(&full, &meta.layout).into_iter().enumerate() {
        by_id.entry(id).or_insert(pos);
    }
    let sub = features::demo_samples(trained_on, SetKind::Train, &meta.layout)?;
    let mut positions = Vec::with_capacity(sub.meta.episodes.len());
    for (ep, id) in sub
        .meta
        .episodes
        .iter()
        .zip(episode_ids(&sub, &meta.layout))
    {
        let Some(&pos) = by_id.get(&id) else {
            return Err(CurateError::Mismatch {
                path: trained_on.to_owned(),
                field: format!("episode {}", ep.episode_index),
                found: format!("samples with fingerprint {id}"),
                expected: format!(
                    "one of the featurised training demonstrations of {}",
                    train.dataset.display()
                ),
            });
        };
        positions.push(pos);
    }
    positions.sort_unstable();
    if let Some(&[twice, _]) = positions.windows(2).find(|w| w[0] == w[1]) {
        return Err(CurateError::Invalid {
            path: trained_on.to_owned(),
            field: "episodes".into(),
            value: format!("training demonstration {twice} twice"),
            reason: "a subset holds each demonstration once".into(),
        });
    }
    Ok(positions)
}

fn episode_ids(samples: &features::Samples, layout: &vigil_core::SampleLayout) -> Vec<String> {
    let (wl, cl) = (layout.window_len(), layout.chunk_len());
    samples
        .meta
        .episodes
        .iter()
        .map(|e| {
            let rows = e.first_row..e.first_row + e.rows;
            features::content_id(
                &samples.windows[rows.start * wl..rows.end * wl],
                &samples.chunks[rows.start * cl..rows.end * cl],
            )
        })
        .collect()
}

/// Writes an outputs file atomically.
///
/// # Errors
/// I/O errors naming the file.
pub fn write_outputs(path: &Path, outputs: &OutputsFile) -> Result<()> {
    let text = serde_json::to_vec(outputs).expect("outputs serialise");
    vigil_core::fs::write_atomic(path, &text).map_err(|e| CurateError::io(path, e))
}

/// Reads an outputs file.
///
/// # Errors
/// I/O errors, or [`CurateError::Invalid`] for a file that is not one.
pub fn read_outputs(path: &Path) -> Result<OutputsFile> {
    let text = std::fs::read_to_string(path).map_err(|e| CurateError::io(path, e))?;
    let o: OutputsFile = serde_json::from_str(&text).map_err(|e| CurateError::Invalid {
        path: path.to_owned(),
        field: "json".into(),
        value: e.to_string(),
        reason: "not a vigil outputs file (`vigil curate outputs`)".into(),
    })?;
    if o.format != OUTPUTS_FORMAT {
        return Err(CurateError::Invalid {
            path: path.to_owned(),
            field: "format".into(),
            value: o.format.to_string(),
            reason: format!("this vigil reads format {OUTPUTS_FORMAT}"),
        });
    }
    Ok(o)
}

/// Correlations of one kind over the test units (samples or rollouts).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Correlation {
    /// Mean Spearman correlation over the units where it is defined.
    pub mean: f64,
    /// Its population standard deviation over the units.
    pub std: f64,
    /// Half-width of the normal 95 % interval of the mean: `1.96` times its cluster-robust
    /// standard error, `sqrt(sum over clusters of (sum of its deviations from the mean)^2) / n`.
    /// Samples are clustered by their rollout (the samples of one rollout are not independent
    /// draws, so treating them as such would make the interval too narrow); a rollout is its own
    /// cluster, where the error is the usual `std / sqrt(n)`.
    pub ci95: f64,
    /// Units where it is defined (neither side constant over the subsets).
    pub units: usize,
    /// Clusters (rollouts) those units come from.
    pub clusters: usize,
}

impl Correlation {
    /// `values[i]` of cluster `cluster[i]`.
    fn of(values: &[f64], cluster: &[usize]) -> Self {
        let (mean, std) = vigil_core::stats::mean_std(values).unwrap_or((f64::NAN, f64::NAN));
        let mut sums: HashMap<usize, f64> = HashMap::new();
        for (&v, &c) in values.iter().zip(cluster) {
            *sums.entry(c).or_default() += v - mean;
        }
        #[allow(clippy::cast_precision_loss)]
        let se = sums.values().map(|d| d * d).sum::<f64>().sqrt() / values.len() as f64;
        Self {
            mean,
            std,
            ci95: 1.96 * se,
            units: values.len(),
            clusters: sums.len(),
        }
    }
}

/// The LDS figures at one granularity.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct LdsFigures {
    /// The LDS: Spearman of the predictions with the negative training loss.
    pub neg_loss: Correlation,
    /// Spearman of the predictions with the featurised output function.
    pub output: Correlation,
    /// The control: shuffled demonstrations against the negative training loss.
    pub shuffled_neg_loss: Correlation,
}

/// What `vigil curate lds` reports.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LdsReport {
    /// The features directory.
    pub features: PathBuf,
    /// Ridge of the kernel.
    pub lambda: f64,
    /// Seed of the control's permutations (one per unit, derived from it).
    pub seed: u64,
    /// Retrained models (subsets).
    pub subsets: usize,
    /// Mean subset size, in demonstrations.
    pub mean_subset_size: f64,
    /// Training demonstrations featurised.
    pub demonstrations: usize,
    /// Per rollout sample.
    pub per_sample: LdsFigures,
    /// Per rollout (predictions and values summed over its samples).
    pub per_rollout: LdsFigures,
    /// The outputs files, in the order given.
    pub outputs: Vec<PathBuf>,
}

/// The linear datamodeling score of the features directory `dir` (see the module docs) from the
/// outputs of models retrained on subsets (at least 3; TRAK uses 50 or more).
///
/// # Errors
/// [`CurateError::Argument`] for fewer than 3 outputs files; [`CurateError::Mismatch`] for a file
/// of another features directory or rollout set, or two files of the same model; feature and
/// kernel errors.
pub fn lds(
    dir: &Path,
    lambda: f64,
    seed: u64,
    outputs: &[(PathBuf, OutputsFile)],
) -> Result<LdsReport> {
    let meta = features::read_meta(dir)?;
    if outputs.len() < 3 {
        return Err(CurateError::Argument {
            name: "outputs files".into(),
            value: outputs.len().to_string(),
            reason: "the LDS correlates over subsets: it needs at least 3 (TRAK uses 50 or more)"
                .into(),
        });
    }
    let set = rollout_set(dir, &meta)?;
    let train_meta = meta.train();
    let n = train_meta.episodes.len();
    let mut seen: HashMap<&str, &Path> = HashMap::new();
    for (path, o) in outputs {
        let mismatch = |field: &str, found: String, expected: String| CurateError::Mismatch {
            path: path.clone(),
            field: field.into(),
            found,
            expected,
        };
        if o.features_model_id != meta.model_id {
            return Err(mismatch(
                "features_model_id",
                o.features_model_id.clone(),
                format!("{} (the model of {})", meta.model_id, dir.display()),
            ));
        }
        if o.rollouts_content_id != set.content_id {
            return Err(mismatch(
                "rollouts_content_id",
                o.rollouts_content_id.clone(),
                format!("{} (the featurised rollouts)", set.content_id),
            ));
        }
        if (o.draws, o.seed) != (meta.config.draws, meta.config.seed) {
            return Err(mismatch(
                "draws",
                format!("{} draws of seed {}", o.draws, o.seed),
                format!(
                    "{} draws of seed {} (the featurisation's)",
                    meta.config.draws, meta.config.seed
                ),
            ));
        }
        if o.output.len() != set.rows || o.loss.len() != set.rows {
            return Err(mismatch(
                "values",
                format!("{} / {}", o.output.len(), o.loss.len()),
                format!("{} (one per rollout sample)", set.rows),
            ));
        }
        if let Some(j) = o.subset.iter().find(|&&j| j >= n) {
            return Err(mismatch(
                "subset",
                j.to_string(),
                format!("positions below {n} (the training demonstrations)"),
            ));
        }
        if let Some(other) = seen.insert(&o.policy_id, path) {
            return Err(mismatch(
                "policy_id",
                o.policy_id.clone(),
                format!("another model than {}'s", other.display()),
            ));
        }
    }
    let train = features::read_set(dir, &meta, SetKind::Train)?;
    let kernel = Kernel::fit(&train, lambda)?;
    let rollouts = features::read_set(dir, &meta, SetKind::Rollouts)?;
    let (_, infl) =
        influence::sample_influences(&kernel, (&rollouts, set), &[(&train, train_meta)])?;
    let k = outputs.len();
    let m = set.rows;
    // [M, k]: predictions, -loss, output.
    let mut pred = vec![0f64; m * k];
    let mut neg_loss = vec![0f64; m * k];
    let mut output = vec![0f64; m * k];
    for (s, (_, o)) in outputs.iter().enumerate() {
        for z in 0..m {
            let row = &infl[z * n..(z + 1) * n];
            pred[z * k + s] = o.subset.iter().map(|&j| row[j]).sum();
            neg_loss[z * k + s] = -f64::from(o.loss[z]);
            output[z * k + s] = f64::from(o.output[z]);
        }
    }
    // Each unit's rows and its rollout; `stream` separates the control's permutations of the two
    // granularities.
    let figures = |units: &[(std::ops::Range<usize>, usize)], stream: u64| {
        let sum_rows = |v: &[f64], r: &std::ops::Range<usize>| -> Vec<f64> {
            (0..k)
                .map(|s| r.clone().map(|z| v[z * k + s]).sum())
                .collect()
        };
        let corr = |a: &[f64], b: &[f64]| {
            let (values, cluster): (Vec<f64>, Vec<usize>) = units
                .iter()
                .filter_map(|(r, c)| {
                    vigil_core::stats::spearman(&sum_rows(a, r), &sum_rows(b, r)).map(|v| (v, *c))
                })
                .unzip();
            Correlation::of(&values, &cluster)
        };
        // The control: each unit's own seeded permutation of the demonstrations (one permutation
        // shared by every unit would give them all the same chance correlation, which their mean
        // would not average away).
        let (values, cluster): (Vec<f64>, Vec<usize>) = units
            .iter()
            .enumerate()
            .filter_map(|(u, (r, c))| {
                let mut perm: Vec<usize> = (0..n).collect();
                perm.shuffle(&mut vigil_core::rng::seeded(vigil_core::rng::derive_seed(
                    seed,
                    stream + u as u64,
                )));
                let shuffled: Vec<f64> = outputs
                    .iter()
                    .map(|(_, o)| {
                        r.clone()
                            .map(|z| {
                                let row = &infl[z * n..(z + 1) * n];
                                o.subset.iter().map(|&j| row[perm[j]]).sum::<f64>()
                            })
                            .sum()
                    })
                    .collect();
                vigil_core::stats::spearman(&shuffled, &sum_rows(&neg_loss, r)).map(|v| (v, *c))
            })
            .unzip();
        LdsFigures {
            neg_loss: corr(&pred, &neg_loss),
            output: corr(&pred, &output),
            shuffled_neg_loss: Correlation::of(&values, &cluster),
        }
    };
    let episodes: Vec<_> = set
        .episodes
        .iter()
        .enumerate()
        .map(|(i, e)| (e.first_row..e.first_row + e.rows, i))
        .collect();
    let samples: Vec<_> = episodes
        .iter()
        .flat_map(|(r, i)| r.clone().map(move |z| (z..z + 1, *i)))
        .collect();
    #[allow(clippy::cast_precision_loss)]
    let mean_subset_size =
        outputs.iter().map(|(_, o)| o.subset.len()).sum::<usize>() as f64 / k as f64;
    Ok(LdsReport {
        features: dir.to_owned(),
        lambda,
        seed,
        subsets: k,
        mean_subset_size,
        demonstrations: n,
        per_sample: figures(&samples, 0),
        per_rollout: figures(&episodes, 1 << 32),
        outputs: outputs.iter().map(|(p, _)| p.clone()).collect(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn correlation_interval_shrinks_with_the_clusters_not_with_repeats_inside_them() {
        let v = [0.1, 0.3, 0.2, 0.4];
        let a = Correlation::of(&v, &[0, 1, 2, 3]);
        assert!((a.mean - 0.25).abs() < 1e-12);
        assert_eq!((a.units, a.clusters), (4, 4));
        // One unit per cluster: the usual standard error, std / sqrt(n) (population std).
        let (_, std) = vigil_core::stats::mean_std(&v).unwrap();
        assert!((a.ci95 - 1.96 * std / 2.0).abs() < 1e-12);
        let twice = [v, v].concat();
        let b = Correlation::of(&twice, &[0, 1, 2, 3, 4, 5, 6, 7]);
        assert!((b.mean - a.mean).abs() < 1e-12 && b.ci95 < a.ci95);
        // The same eight values as four clusters of two equal copies: no more information than
        // the four values alone, so the same interval.
        let c = Correlation::of(&twice, &[0, 1, 2, 3, 0, 1, 2, 3]);
        assert_eq!(c.clusters, 4);
        assert!((c.ci95 - a.ci95).abs() < 1e-12, "{} vs {}", c.ci95, a.ci95);
    }
}
