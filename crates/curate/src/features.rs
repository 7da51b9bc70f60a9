//! TRAK features on disk: every sample's projected output gradient, featurised once, resumable and
//! sharded, so that scoring and re-scoring never featurise again.
//!
//! ## Layout of a features directory
//! | file | content |
//! | --- | --- |
//! | `features.json` | [`FeaturesMeta`]: the model's fingerprint and sample layout, the resolved [`FeaturizeConfig`], and per set the dataset, a fingerprint of its samples, its episodes and their rows |
//! | `<set>/chunk-NNNNN.npy` | `[rows, d]` float32: projected gradients of rows `NNNNN * chunk_rows ..`, divided by `sqrt(p)` (TRAK's convention) |
//!
//! A chunk file appears only when complete (written to a temporary file, then renamed), so an
//! interrupted run resumes at the first missing chunk and nothing half-written looks complete.
//! With `--shard i/n` a run computes the chunks `c` with `c % n == i` only; `n` runs on the same
//! directory (on one machine or many, then copied together) complete it.
//!
//! Samples: the training (and holdout) demonstrations give one sample per training window of the
//! policy ([`vigil_core::attribution::training_windows`]); a rollout dataset (`vigil rollout pusht`)
//! gives one per policy query, its recorded `observation.window` and executed `action.chunk`, and
//! its episodes' `success` is the return `R = +1 / -1`.

use std::path::{Path, PathBuf};

use rand::Rng as _;
use rand_distr::StandardNormal;
use serde::{Deserialize, Serialize};
use sha2::Digest as _;
use vigil_core::{OutputGradient, SampleLayout};

use crate::error::{CurateError, Result};
use crate::npy::{self, Matrix};
use crate::projector::{Projector, ProjectorConfig, ProjectorKind};

/// The metadata file of a features directory.
pub const META_FILE: &str = "features.json";
/// Version of the features layout.
pub const FORMAT: u32 = 1;

/// Which set of samples.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum SetKind {
    /// The demonstrations the policy was trained on (filter-k; the kernel's rows).
    Train,
    /// Demonstrations the policy was not trained on (select-k; featurised, not in the kernel).
    Holdout,
    /// The policy's rollouts (the test samples, with their returns).
    Rollouts,
}

impl SetKind {
    /// The set's name and directory.
    pub fn name(self) -> &'static str {
        match self {
            Self::Train => "train",
            Self::Holdout => "holdout",
            Self::Rollouts => "rollouts",
        }
    }
}

/// The rows of one episode in a set.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpisodeRows {
    /// The episode's index in its dataset.
    pub episode_index: usize,
    /// Its first row in the set.
    pub first_row: usize,
    /// Its number of rows (samples).
    pub rows: usize,
    /// Its recorded success (rollouts: the return; demonstrations: usually absent).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub success: Option<bool>,
    /// Its recorded `quality` label if any (the expert's tier: the oracle baseline's input).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub quality: Option<String>,
    /// Its recorded `strategy` label if any (a name the collection's expert settings gave: the oracle's
    /// input in strategy experiments).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub strategy: Option<String>,
}

/// One featurised set.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SetMeta {
    /// Which set.
    pub kind: SetKind,
    /// The dataset it was cut from.
    pub dataset: PathBuf,
    /// SHA-256 of the samples' values (windows and chunks), so that a curation step can check that
    /// a dataset is the one that was featurised.
    pub content_id: String,
    /// Samples in all.
    pub rows: usize,
    /// Its episodes, in dataset order.
    pub episodes: Vec<EpisodeRows>,
    /// Features computed elsewhere and imported ([`import`]): `content_id` is then the features'
    /// own fingerprint, and a curation step checks the dataset's episode count instead.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub external: bool,
}

impl SetMeta {
    /// Number of chunk files for `chunk_rows` rows per chunk.
    pub fn chunks(&self, chunk_rows: usize) -> usize {
        self.rows.div_ceil(chunk_rows)
    }
}

/// Settings of a featurisation (saved, resolved, in `features.json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FeaturizeConfig {
    /// The projection (default SRHT to 4000 dimensions, seed 0).
    pub projector: ProjectorConfig,
    /// The projection matrix file for [`ProjectorKind::Matrix`] (`[p, d]` `.npy`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub matrix: Option<PathBuf>,
    /// (timestep, noise) draws averaged in the output function per sample (default 64, the thesis's).
    pub draws: usize,
    /// Seed of the draws (sample `r` of set `s` draws from `derive_seed(derive_seed(seed, s), r)`).
    pub seed: u64,
    /// Rows per chunk file (default 128): the unit of resumption and of sharding.
    pub chunk_rows: usize,
}

impl Default for FeaturizeConfig {
    fn default() -> Self {
        Self {
            projector: ProjectorConfig::default(),
            matrix: None,
            draws: 64,
            seed: 0,
            chunk_rows: 128,
        }
    }
}

/// What `features.json` holds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FeaturesMeta {
    /// [`FORMAT`].
    pub format: u32,
    /// The model's fingerprint ([`OutputGradient::model_id`]).
    pub model_id: String,
    /// Parameters differentiated, `p`.
    pub num_params: usize,
    /// Feature dimension `d`.
    pub dim: usize,
    /// How samples were cut.
    pub layout: SampleLayout,
    /// The resolved settings.
    pub config: FeaturizeConfig,
    /// The sets, in the order given.
    pub sets: Vec<SetMeta>,
}

impl FeaturesMeta {
    /// The set of a kind.
    pub fn set(&self, kind: SetKind) -> Option<&SetMeta> {
        self.sets.iter().find(|s| s.kind == kind)
    }

    /// The training set (`featurize` and `import` always write one).
    ///
    /// # Panics
    /// If the metadata has none.
    pub fn train(&self) -> &SetMeta {
        self.set(SetKind::Train)
            .expect("a features directory has its training set")
    }
}

/// The samples of one set in memory: raw windows `[n, n_obs * obs_dim]` and chunks `[n, h * A]`.
#[derive(Debug, Clone)]
pub struct Samples {
    /// The set's metadata.
    pub meta: SetMeta,
    /// Windows, row-major.
    pub windows: Vec<f32>,
    /// Chunks, row-major.
    pub chunks: Vec<f32>,
}

/// Cuts the samples of a demonstration dataset (one per training window of every episode).
///
/// # Errors
/// The dataset's errors, or [`CurateError::Invalid`] when a column is missing or the wrong size.
pub fn demo_samples(dir: &Path, kind: SetKind, layout: &SampleLayout) -> Result<Samples> {
    let ds = vigil_data::Dataset::open(dir)?;
    let mut meta = SetMeta {
        kind,
        dataset: dir.to_path_buf(),
        content_id: String::new(),
        rows: 0,
        episodes: Vec::new(),
        external: false,
    };
    let (mut windows, mut chunks) = (Vec::new(), Vec::new());
    for em in ds.episodes() {
        let ep = ds.read_episode(em.episode_index)?;
        let obs = ep.f32_column(&layout.obs_key)?;
        let act = ep.f32_column(&layout.action_key)?;
        check_width(&ep, &layout.obs_key, obs.len(), layout.obs_dim)?;
        check_width(&ep, &layout.action_key, act.len(), layout.action_dim)?;
        let len = obs.len() / layout.obs_dim;
        let first_row = meta.rows;
        for start in vigil_core::attribution::training_windows(len, layout) {
            vigil_core::attribution::gather_window(
                obs,
                act,
                start,
                layout,
                &mut windows,
                &mut chunks,
            );
            meta.rows += 1;
        }
        // (recorded per-episode labels: the oracle's inputs)
        let label = |key: &str| {
            em.extra
                .get(key)
                .and_then(|v| v.as_str())
                .map(str::to_owned)
        };
        meta.episodes.push(EpisodeRows {
            episode_index: em.episode_index,
            first_row,
            rows: meta.rows - first_row,
            success: em.success,
            quality: label("quality"),
            strategy: label("strategy"),
        });
    }
    meta.content_id = content_id(&windows, &chunks);
    Ok(Samples {
        meta,
        windows,
        chunks,
    })
}

/// Reads the samples of a rollout dataset: one per policy query (`observation.window`,
/// `action.chunk`), with each episode's `success`.
///
/// # Errors
/// The dataset's errors; [`CurateError::Invalid`] when a column is missing or the wrong size, or an
/// episode has no recorded success.
pub fn rollout_samples(dir: &Path, layout: &SampleLayout) -> Result<Samples> {
    use vigil_data::columns::{ACTION_CHUNK, OBSERVATION_WINDOW};
    let ds = vigil_data::Dataset::open(dir)?;
    let mut meta = SetMeta {
        kind: SetKind::Rollouts,
        dataset: dir.to_path_buf(),
        content_id: String::new(),
        rows: 0,
        episodes: Vec::new(),
        external: false,
    };
    let (mut windows, mut chunks) = (Vec::new(), Vec::new());
    for em in ds.episodes() {
        let Some(success) = em.success else {
            return Err(CurateError::Invalid {
                path: dir.join("meta"),
                field: format!("episode {} success", em.episode_index),
                value: "absent".into(),
                reason: "rollouts need their outcome (R = +1 / -1)".into(),
            });
        };
        let ep = ds.read_episode(em.episode_index)?;
        let w = ep.f32_column(OBSERVATION_WINDOW)?;
        let c = ep.f32_column(ACTION_CHUNK)?;
        let rows = ep.len();
        check_width(&ep, OBSERVATION_WINDOW, w.len(), layout.window_len())?;
        check_width(&ep, ACTION_CHUNK, c.len(), layout.chunk_len())?;
        windows.extend_from_slice(w);
        chunks.extend_from_slice(c);
        meta.episodes.push(EpisodeRows {
            episode_index: em.episode_index,
            first_row: meta.rows,
            rows,
            success: Some(success),
            quality: None,
            strategy: None,
        });
        meta.rows += rows;
    }
    meta.content_id = content_id(&windows, &chunks);
    Ok(Samples {
        meta,
        windows,
        chunks,
    })
}

/// The samples of `dataset` as the featurised set `kind` (rollouts or demonstrations), checked
/// against `content_id`, the sample fingerprint recorded when the set was featurised.
///
/// # Errors
/// The readers' errors, or [`CurateError::Mismatch`] when the dataset's samples are not the
/// featurised ones (it was changed, or another was given).
pub fn checked_samples(
    dataset: &Path,
    kind: SetKind,
    layout: &SampleLayout,
    content_id: &str,
) -> Result<Samples> {
    let samples = if kind == SetKind::Rollouts {
        rollout_samples(dataset, layout)?
    } else {
        demo_samples(dataset, kind, layout)?
    };
    if samples.meta.content_id != content_id {
        return Err(CurateError::Mismatch {
            path: dataset.to_path_buf(),
            field: "sample fingerprint".into(),
            found: samples.meta.content_id,
            expected: format!("{content_id} (the featurised {} set)", kind.name()),
        });
    }
    Ok(samples)
}

/// The fingerprint a rollout run recorded for its policy (`meta/vigil_run.json`, field `policy_id`,
/// written by `vigil rollout`), if any.
///
/// # Errors
/// [`CurateError::Invalid`] for a run file that is not JSON.
pub fn recorded_policy_id(dir: &Path) -> Result<Option<String>> {
    let path = dir.join("meta/vigil_run.json");
    let Ok(text) = std::fs::read_to_string(&path) else {
        return Ok(None);
    };
    let run: serde_json::Value = serde_json::from_str(&text).map_err(|e| CurateError::Invalid {
        path: path.clone(),
        field: "json".into(),
        value: e.to_string(),
        reason: "the rollout run file is not JSON".into(),
    })?;
    Ok(run
        .get("policy_id")
        .and_then(|v| v.as_str())
        .map(str::to_owned))
}

/// Rollouts recorded by another policy than the one featurising are refused (their actions were not
/// this policy's); rollouts without a recorded fingerprint (other tools) are taken as they are.
fn check_rollout_policy(dir: &Path, model_id: &str) -> Result<()> {
    match recorded_policy_id(dir)? {
        Some(id) if id != model_id => Err(CurateError::Mismatch {
            path: dir.join("meta/vigil_run.json"),
            field: "policy_id".into(),
            found: id,
            expected: format!(
                "{model_id} (the policy being featurised): these rollouts are another policy's"
            ),
        }),
        _ => Ok(()),
    }
}

fn check_width(ep: &vigil_data::Episode, column: &str, len: usize, width: usize) -> Result<()> {
    if width == 0 || !len.is_multiple_of(width) || len / width != ep.len() {
        return Err(CurateError::Invalid {
            path: ep.path().to_owned(),
            field: format!("column {column}"),
            value: format!("{len} values in {} rows", ep.len()),
            reason: format!("the policy expects {width} per row"),
        });
    }
    Ok(())
}

/// SHA-256 (hex) of the samples' values.
pub fn content_id(windows: &[f32], chunks: &[f32]) -> String {
    let mut h = sha2::Sha256::new();
    for v in windows.iter().chain(chunks) {
        h.update(v.to_le_bytes());
    }
    hex(&h.finalize())
}

fn hex(bytes: &[u8]) -> String {
    use std::fmt::Write as _;
    bytes.iter().fold(String::new(), |mut s, b| {
        let _ = write!(s, "{b:02x}");
        s
    })
}

/// The `D` draws of one sample: timesteps in `[0, T)` and `[D, h, A]` standard-normal noises.
pub fn draws(
    seed: u64,
    set: SetKind,
    row: usize,
    count: usize,
    steps: usize,
    chunk_len: usize,
) -> (Vec<usize>, Vec<f32>) {
    let stream = vigil_core::rng::derive_seed(seed, set as u64);
    let mut rng = vigil_core::rng::seeded(vigil_core::rng::derive_seed(stream, row as u64));
    let ts: Vec<usize> = (0..count).map(|_| rng.random_range(0..steps)).collect();
    let noise: Vec<f32> = (0..count * chunk_len)
        .map(|_| rng.sample(StandardNormal))
        .collect();
    (ts, noise)
}

/// Where a featurisation stands.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Progress {
    /// Chunks of this shard done (including those found on disk).
    pub done: usize,
    /// Chunks of this shard in all.
    pub total: usize,
    /// Chunks found complete on disk when the run started.
    pub resumed: usize,
}

/// One shard `index / count` of the work.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Shard {
    /// This shard, `0..count`.
    pub index: usize,
    /// Shards in all.
    pub count: usize,
}

impl Default for Shard {
    fn default() -> Self {
        Self { index: 0, count: 1 }
    }
}

impl std::str::FromStr for Shard {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Self, String> {
        let (i, n) = s
            .split_once('/')
            .ok_or_else(|| format!("shard {s:?} is not i/n"))?;
        let index: usize = i.parse().map_err(|_| format!("shard index {i:?}"))?;
        let count: usize = n.parse().map_err(|_| format!("shard count {n:?}"))?;
        if count == 0 || index >= count {
            return Err(format!("shard {s:?}: need 0 <= i < n"));
        }
        Ok(Self { index, count })
    }
}

/// The sets to featurise.
#[derive(Debug, Clone, Default)]
pub struct Sources {
    /// The training demonstrations (required).
    pub train: PathBuf,
    /// Holdout demonstrations (select-k).
    pub holdout: Option<PathBuf>,
    /// Rollouts of the policy.
    pub rollouts: Option<PathBuf>,
}

/// Featurises every sample of the given sets with `model` into `out` (see the module docs), computing
/// only `shard`'s missing chunks. `progress` is called after each chunk.
///
/// Starting again on an existing directory checks that it holds the same model, config and samples
/// (else [`CurateError::Mismatch`] naming the field) and continues.
///
/// # Errors
/// Dataset errors, mismatches with an existing directory, a model failure or a non-finite gradient
/// (naming the set, episode and sample), or I/O errors naming the file.
pub fn featurize(
    model: &dyn OutputGradient,
    sources: &Sources,
    config: &FeaturizeConfig,
    out: &Path,
    shard: Shard,
    mut progress: impl FnMut(Progress),
) -> Result<FeaturesMeta> {
    if config.draws == 0 || config.chunk_rows == 0 {
        return Err(CurateError::Argument {
            name: "draws / chunk_rows".into(),
            value: format!("{} / {}", config.draws, config.chunk_rows),
            reason: "must be positive".into(),
        });
    }
    let layout = model.sample_layout();
    let p = model.num_params();
    let projector = match config.projector.kind {
        ProjectorKind::Matrix => {
            let path = config
                .matrix
                .as_ref()
                .ok_or_else(|| CurateError::Argument {
                    name: "projector".into(),
                    value: "matrix".into(),
                    reason: "needs the matrix file".into(),
                })?;
            let m = npy::read(path)?;
            if m.rows != p {
                return Err(CurateError::Mismatch {
                    path: path.clone(),
                    field: "rows of the projection matrix".into(),
                    found: m.rows.to_string(),
                    expected: format!("{p} (the model's parameters)"),
                });
            }
            Projector::from_matrix(m)
        }
        _ => Projector::new(&config.projector, p)?,
    };
    let mut samples = vec![demo_samples(&sources.train, SetKind::Train, &layout)?];
    if let Some(h) = &sources.holdout {
        samples.push(demo_samples(h, SetKind::Holdout, &layout)?);
    }
    if let Some(r) = &sources.rollouts {
        check_rollout_policy(r, &model.model_id())?;
        samples.push(rollout_samples(r, &layout)?);
    }
    let meta = FeaturesMeta {
        format: FORMAT,
        model_id: model.model_id(),
        num_params: p,
        dim: projector.output_dim(),
        layout,
        config: config.clone(),
        sets: samples.iter().map(|s| s.meta.clone()).collect(),
    };
    let meta_path = out.join(META_FILE);
    if meta_path.exists() {
        let old = read_meta(out)?;
        check_same(&meta_path, &old, &meta)?;
    } else {
        std::fs::create_dir_all(out).map_err(|e| CurateError::io(out, e))?;
        let text = serde_json::to_vec_pretty(&meta).expect("metadata serialises");
        vigil_core::fs::write_atomic(&meta_path, &text)
            .map_err(|e| CurateError::io(&meta_path, e))?;
    }

    let mut work = Vec::new();
    let mut resumed = 0;
    let mut c_global = 0usize;
    for s in &samples {
        let dir = out.join(s.meta.kind.name());
        std::fs::create_dir_all(&dir).map_err(|e| CurateError::io(&dir, e))?;
        for c in 0..s.meta.chunks(config.chunk_rows) {
            if c_global % shard.count == shard.index {
                if chunk_path(out, s.meta.kind, c).exists() {
                    resumed += 1;
                } else {
                    work.push((s, c));
                }
            }
            c_global += 1;
        }
    }
    let total = work.len() + resumed;
    progress(Progress {
        done: resumed,
        total,
        resumed,
    });
    let steps = model.diffusion_steps();
    #[allow(clippy::cast_precision_loss)]
    let scale = 1.0 / (p as f32).sqrt();
    for (done, (s, c)) in work.into_iter().enumerate() {
        let r0 = c * config.chunk_rows;
        let r1 = (r0 + config.chunk_rows).min(s.meta.rows);
        let n = r1 - r0;
        let d = projector.output_dim();
        let mut block = Matrix::zeros(n, d);
        rows_in_parallel(&mut block.data, d, |i, o| -> Result<()> {
            let row = r0 + i;
            let (wl, cl) = (meta.layout.window_len(), meta.layout.chunk_len());
            let (ts, noise) = draws(config.seed, s.meta.kind, row, config.draws, steps, cl);
            let mut grad = vec![0f32; p];
            let at = locate(&s.meta, row);
            model
                .output_gradient(
                    &s.windows[row * wl..(row + 1) * wl],
                    &s.chunks[row * cl..(row + 1) * cl],
                    &ts,
                    &noise,
                    &mut grad,
                )
                .map_err(|source| CurateError::Model {
                    set: s.meta.kind.name().into(),
                    episode: at.0,
                    sample: at.1,
                    source,
                })?;
            if let Some(v) = grad.iter().find(|v| !v.is_finite()) {
                return Err(CurateError::NonFinite {
                    set: s.meta.kind.name().into(),
                    episode: at.0,
                    sample: at.1,
                    what: "the output gradient".into(),
                    value: *v,
                });
            }
            projector.project(&grad, 1, o);
            for v in o.iter_mut() {
                *v *= scale;
            }
            Ok(())
        })?;
        npy::write(&chunk_path(out, s.meta.kind, c), &block)?;
        progress(Progress {
            done: resumed + done + 1,
            total,
            resumed,
        });
    }
    Ok(meta)
}

/// Runs `row(i, out_i)` for every row `out_i` (`d` values) of `out`: the rows are dealt out in turn
/// to one worker per thread of the rayon pool, and each worker runs its rows inside its own
/// one-thread pool, so that the model's own parallel loops (the U-Net's batch split, the GEMMs) run
/// serially inside a row instead of nesting one parallel region in another.
///
/// A row's values therefore do not depend on how many threads the machine has. Errors: the one of
/// the lowest row that failed.
pub(crate) fn rows_in_parallel<F>(out: &mut [f32], d: usize, row: F) -> Result<()>
where
    F: Fn(usize, &mut [f32]) -> Result<()> + Sync,
{
    let workers = rayon::current_num_threads().max(1);
    let mut dealt: Vec<Vec<(usize, &mut [f32])>> = (0..workers).map(|_| Vec::new()).collect();
    for (i, o) in out.chunks_mut(d.max(1)).enumerate() {
        dealt[i % workers].push((i, o));
    }
    let row = &row;
    let failures: Vec<(usize, CurateError)> = std::thread::scope(|scope| {
        let handles: Vec<_> = dealt
            .into_iter()
            .map(|rows| {
                scope.spawn(move || -> Option<(usize, CurateError)> {
                    let pool = match rayon::ThreadPoolBuilder::new().num_threads(1).build() {
                        Ok(pool) => pool,
                        Err(e) => {
                            let first = rows.first().map_or(0, |r| r.0);
                            return Some((
                                first,
                                CurateError::Argument {
                                    name: "featurising thread pool".into(),
                                    value: "1 thread".into(),
                                    reason: e.to_string(),
                                },
                            ));
                        }
                    };
                    pool.install(|| {
                        for (i, o) in rows {
                            if let Err(e) = row(i, o) {
                                return Some((i, e));
                            }
                        }
                        None
                    })
                })
            })
            .collect();
        handles
            .into_iter()
            .filter_map(|h| h.join().unwrap_or_else(|p| std::panic::resume_unwind(p)))
            .collect()
    });
    match failures.into_iter().min_by_key(|f| f.0) {
        Some((_, e)) => Err(e),
        None => Ok(()),
    }
}

/// `(episode index, sample within the episode)` of a row.
pub(crate) fn locate(meta: &SetMeta, row: usize) -> (usize, usize) {
    let i = meta
        .episodes
        .partition_point(|e| e.first_row + e.rows <= row);
    meta.episodes
        .get(i)
        .map_or((0, row), |e| (e.episode_index, row - e.first_row))
}

fn check_same(path: &Path, old: &FeaturesMeta, new: &FeaturesMeta) -> Result<()> {
    let mismatch = |field: &str, found: String, expected: String| CurateError::Mismatch {
        path: path.to_owned(),
        field: field.into(),
        found,
        expected: format!("{expected} (this run); use a new --out or delete the directory"),
    };
    if old.model_id != new.model_id {
        return Err(mismatch(
            "model_id",
            old.model_id.clone(),
            new.model_id.clone(),
        ));
    }
    if old.config != new.config {
        return Err(mismatch(
            "config",
            serde_json::to_string(&old.config).unwrap_or_default(),
            serde_json::to_string(&new.config).unwrap_or_default(),
        ));
    }
    for s in &new.sets {
        match old.set(s.kind) {
            Some(o) if o.content_id == s.content_id => {}
            Some(o) => {
                return Err(mismatch(
                    &format!("sets.{}.content_id", s.kind.name()),
                    o.content_id.clone(),
                    format!("{} from {}", s.content_id, s.dataset.display()),
                ));
            }
            None => {
                return Err(mismatch(
                    &format!("sets.{}", s.kind.name()),
                    "absent".into(),
                    format!("a set from {}", s.dataset.display()),
                ));
            }
        }
    }
    if old.sets.len() != new.sets.len() {
        return Err(mismatch(
            "sets",
            old.sets.len().to_string(),
            new.sets.len().to_string(),
        ));
    }
    Ok(())
}

/// The file of chunk `c` of a set.
pub fn chunk_path(dir: &Path, kind: SetKind, c: usize) -> PathBuf {
    dir.join(kind.name()).join(format!("chunk-{c:05}.npy"))
}

/// Reads `features.json`.
///
/// # Errors
/// [`CurateError::Io`] or [`CurateError::Invalid`] naming the file.
pub fn read_meta(dir: &Path) -> Result<FeaturesMeta> {
    let path = dir.join(META_FILE);
    let text = std::fs::read_to_string(&path).map_err(|e| CurateError::io(&path, e))?;
    let meta: FeaturesMeta = serde_json::from_str(&text).map_err(|e| CurateError::Invalid {
        path: path.clone(),
        field: format!("line {}", e.line()),
        value: e.to_string(),
        reason: "not a vigil features file".into(),
    })?;
    if meta.format != FORMAT {
        return Err(CurateError::Invalid {
            path,
            field: "format".into(),
            value: meta.format.to_string(),
            reason: format!("this vigil reads format {FORMAT}"),
        });
    }
    Ok(meta)
}

/// Reads every chunk of a set into one `[rows, d]` matrix.
///
/// # Errors
/// [`CurateError::Incomplete`] when chunks are missing; I/O or format errors naming the file;
/// [`CurateError::Mismatch`] for a chunk of the wrong shape.
pub fn read_set(dir: &Path, meta: &FeaturesMeta, kind: SetKind) -> Result<Matrix> {
    let set = meta.set(kind).ok_or_else(|| CurateError::Argument {
        name: "set".into(),
        value: kind.name().into(),
        reason: format!("{} has no such set", dir.join(META_FILE).display()),
    })?;
    let chunks = set.chunks(meta.config.chunk_rows);
    let missing: Vec<usize> = (0..chunks)
        .filter(|&c| !chunk_path(dir, kind, c).exists())
        .collect();
    if let Some(&first) = missing.first() {
        return Err(CurateError::Incomplete {
            dir: dir.to_owned(),
            set: kind.name().into(),
            missing: missing.len(),
            total: chunks,
            first: chunk_path(dir, kind, first).display().to_string(),
        });
    }
    let mut out = Matrix::zeros(set.rows, meta.dim);
    for c in 0..chunks {
        let path = chunk_path(dir, kind, c);
        let m = npy::read(&path)?;
        let r0 = c * meta.config.chunk_rows;
        let want = (set.rows - r0).min(meta.config.chunk_rows);
        if m.rows != want || m.cols != meta.dim {
            return Err(CurateError::Mismatch {
                path,
                field: "shape".into(),
                found: format!("{} x {}", m.rows, m.cols),
                expected: format!("{want} x {}", meta.dim),
            });
        }
        out.data[r0 * meta.dim..(r0 + want) * meta.dim].copy_from_slice(&m.data);
    }
    Ok(out)
}

/// One set of externally computed features to [`import`].
#[derive(Debug, Clone)]
pub struct ImportSet {
    /// Which set.
    pub kind: SetKind,
    /// `[rows, d]` float32 (or float64) `.npy` features, one row per sample.
    pub features: PathBuf,
    /// A JSON list with one object per episode, in row order: `episode_index`, `rows` and, for
    /// rollouts, `success` (optionally `quality` and `strategy`).
    pub episodes: PathBuf,
    /// The dataset the rows come from (what filter-k / select-k copy episodes of).
    pub dataset: PathBuf,
}

/// One line of an import's episode list.
#[derive(Deserialize)]
struct ImportEpisode {
    episode_index: usize,
    rows: usize,
    #[serde(default)]
    success: Option<bool>,
    #[serde(default)]
    quality: Option<String>,
    #[serde(default)]
    strategy: Option<String>,
}

/// Imports features computed elsewhere (for instance by a PyTorch user's own TRAK featuriser) into a
/// features directory that [`crate::curate::score_features`] scores like vigil's own. The model is
/// identified by the features' fingerprint (`external:<sha256>`).
///
/// # Errors
/// [`CurateError::Invalid`] naming the file when rows do not add up, a rollout lacks its success,
/// dimensions differ between sets, or a value is not finite; I/O errors.
pub fn import(sets: &[ImportSet], out: &Path) -> Result<FeaturesMeta> {
    let chunk_rows = FeaturizeConfig::default().chunk_rows;
    let mut metas = Vec::new();
    let mut matrices = Vec::new();
    let mut all = sha2::Sha256::new();
    let mut dim = None;
    for set in sets {
        let m = npy::read(&set.features)?;
        if let Some(d) = dim.filter(|&d| d != m.cols) {
            return Err(CurateError::Invalid {
                path: set.features.clone(),
                field: "columns".into(),
                value: m.cols.to_string(),
                reason: format!("the other sets have {d}"),
            });
        }
        dim = Some(m.cols);
        if let Some((i, v)) = m.data.iter().enumerate().find(|(_, v)| !v.is_finite()) {
            return Err(CurateError::Invalid {
                path: set.features.clone(),
                field: format!("row {}", i / m.cols.max(1)),
                value: v.to_string(),
                reason: "features must be finite".into(),
            });
        }
        let text = std::fs::read_to_string(&set.episodes)
            .map_err(|e| CurateError::io(&set.episodes, e))?;
        let eps: Vec<ImportEpisode> =
            serde_json::from_str(&text).map_err(|e| CurateError::Invalid {
                path: set.episodes.clone(),
                field: format!("line {}", e.line()),
                value: e.to_string(),
                reason: "expected a list of {episode_index, rows, success?, quality?, strategy?}"
                    .into(),
            })?;
        let mut meta = SetMeta {
            kind: set.kind,
            dataset: set.dataset.clone(),
            content_id: String::new(),
            rows: 0,
            episodes: Vec::new(),
            external: true,
        };
        for e in eps {
            if set.kind == SetKind::Rollouts && e.success.is_none() {
                return Err(CurateError::Invalid {
                    path: set.episodes.clone(),
                    field: format!("episode {} success", e.episode_index),
                    value: "absent".into(),
                    reason: "rollouts need their outcome (R = +1 / -1)".into(),
                });
            }
            meta.episodes.push(EpisodeRows {
                episode_index: e.episode_index,
                first_row: meta.rows,
                rows: e.rows,
                success: e.success,
                quality: e.quality,
                strategy: e.strategy,
            });
            meta.rows += e.rows;
        }
        if meta.rows != m.rows {
            return Err(CurateError::Invalid {
                path: set.episodes.clone(),
                field: "rows".into(),
                value: meta.rows.to_string(),
                reason: format!("{} has {} rows", set.features.display(), m.rows),
            });
        }
        let mut h = sha2::Sha256::new();
        for v in &m.data {
            h.update(v.to_le_bytes());
        }
        let id = hex(&h.finalize());
        all.update(id.as_bytes());
        meta.content_id = id;
        metas.push(meta);
        matrices.push(m);
    }
    if !metas.iter().any(|m| m.kind == SetKind::Train) {
        return Err(CurateError::Argument {
            name: "sets".into(),
            value: format!("{}", metas.len()),
            reason: "an import needs the training set".into(),
        });
    }
    let meta = FeaturesMeta {
        format: FORMAT,
        model_id: format!("external:{}", hex(&all.finalize())),
        num_params: 0,
        dim: dim.unwrap_or(0),
        layout: SampleLayout {
            obs_key: String::new(),
            action_key: String::new(),
            obs_dim: 0,
            action_dim: 0,
            n_obs_steps: 0,
            horizon: 0,
            n_action_steps: 0,
        },
        config: FeaturizeConfig {
            chunk_rows,
            ..FeaturizeConfig::default()
        },
        sets: metas,
    };
    std::fs::create_dir_all(out).map_err(|e| CurateError::io(out, e))?;
    for (set, m) in meta.sets.iter().zip(&matrices) {
        let dir = out.join(set.kind.name());
        std::fs::create_dir_all(&dir).map_err(|e| CurateError::io(&dir, e))?;
        for c in 0..set.chunks(chunk_rows) {
            let r0 = c * chunk_rows;
            let r1 = (r0 + chunk_rows).min(set.rows);
            let block = Matrix {
                rows: r1 - r0,
                cols: m.cols,
                data: m.data[r0 * m.cols..r1 * m.cols].to_vec(),
            };
            npy::write(&chunk_path(out, set.kind, c), &block)?;
        }
    }
    let path = out.join(META_FILE);
    let text = serde_json::to_vec_pretty(&meta).expect("metadata serialises");
    vigil_core::fs::write_atomic(&path, &text).map_err(|e| CurateError::io(&path, e))?;
    Ok(meta)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn fail(row: usize) -> CurateError {
        CurateError::Argument {
            name: "row".into(),
            value: row.to_string(),
            reason: "fails".into(),
        }
    }

    #[test]
    fn rows_in_parallel_fills_every_row_and_reports_the_lowest_failure() {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(3)
            .build()
            .unwrap();
        pool.install(|| {
            // Every row gets its own index, whatever thread ran it, and sees a one-thread pool.
            let mut out = vec![0f32; 7 * 2];
            rows_in_parallel(&mut out, 2, |i, o| {
                assert_eq!(rayon::current_num_threads(), 1);
                #[allow(clippy::cast_precision_loss)]
                o.fill(i as f32);
                Ok(())
            })
            .unwrap();
            let want: Vec<f32> = (0..7u8).flat_map(|i| [f32::from(i); 2]).collect();
            assert_eq!(out, want);
            // Rows 5 and 2 fail (on different workers): the error is row 2's.
            let mut out = vec![0f32; 7];
            let err = rows_in_parallel(&mut out, 1, |i, _| {
                if i == 5 || i == 2 {
                    Err(fail(i))
                } else {
                    Ok(())
                }
            })
            .unwrap_err();
            assert!(err.to_string().contains("row = 2"), "{err}");
        });
    }
}
