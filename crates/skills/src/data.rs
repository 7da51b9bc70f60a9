//! Reading a generated skill dataset ([`crate::generate`]) and splitting it by scene.

use std::path::Path;

use vigil_envs::table::POLICY_STATE_DIM;

use crate::generate::{Chunk, DatasetConfig, Summary, chunk_path, read_chunk, read_config};
use crate::{Result, Skill, SkillError};

/// Tuples in column buffers (one split of a dataset).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Tuples {
    /// `[N, 96]`.
    pub state: Vec<f32>,
    /// `[N, 4]`.
    pub action: Vec<f32>,
    /// `[N]`, 0 or 1.
    pub reward: Vec<f32>,
    /// `[N, 96]`.
    pub next_state: Vec<f32>,
    /// `[N]`.
    pub scene: Vec<i64>,
    /// `[N]`.
    pub proposal: Vec<u8>,
}

impl Tuples {
    /// Number of tuples.
    pub fn len(&self) -> usize {
        self.reward.len()
    }

    /// True when empty.
    pub fn is_empty(&self) -> bool {
        self.reward.is_empty()
    }

    /// State `i`, `[96]`.
    pub fn state(&self, i: usize) -> &[f32] {
        &self.state[i * POLICY_STATE_DIM..(i + 1) * POLICY_STATE_DIM]
    }

    /// Next state `i`, `[96]`.
    pub fn next_state(&self, i: usize) -> &[f32] {
        &self.next_state[i * POLICY_STATE_DIM..(i + 1) * POLICY_STATE_DIM]
    }

    /// Action `i`, `[4]`.
    pub fn action(&self, i: usize) -> &[f32] {
        &self.action[i * 4..(i + 1) * 4]
    }

    fn push_from(&mut self, c: &Chunk, i: usize) {
        let d = POLICY_STATE_DIM;
        self.state.extend_from_slice(&c.state[i * d..(i + 1) * d]);
        self.next_state
            .extend_from_slice(&c.next_state[i * d..(i + 1) * d]);
        self.action.extend_from_slice(&c.action[i * 4..(i + 1) * 4]);
        self.reward.push(c.reward[i]);
        self.scene.push(c.scene[i]);
        self.proposal.push(c.proposal[i]);
    }

    /// The tuples whose index `keep` accepts.
    #[must_use]
    pub fn filter(&self, keep: impl Fn(usize) -> bool) -> Self {
        let d = POLICY_STATE_DIM;
        let mut out = Self::default();
        for i in (0..self.len()).filter(|i| keep(*i)) {
            out.state.extend_from_slice(self.state(i));
            out.next_state.extend_from_slice(self.next_state(i));
            out.action.extend_from_slice(self.action(i));
            out.reward.push(self.reward[i]);
            out.scene.push(self.scene[i]);
            out.proposal.push(self.proposal[i]);
        }
        debug_assert_eq!(out.state.len(), out.len() * d);
        out
    }

    /// Appends `other`'s tuples.
    pub fn append(&mut self, other: &Self) {
        self.state.extend_from_slice(&other.state);
        self.next_state.extend_from_slice(&other.next_state);
        self.action.extend_from_slice(&other.action);
        self.reward.extend_from_slice(&other.reward);
        self.scene.extend_from_slice(&other.scene);
        self.proposal.extend_from_slice(&other.proposal);
    }

    /// Share of rewards equal to 1.
    pub fn success_share(&self) -> f64 {
        self.reward.iter().filter(|r| **r > 0.5).count() as f64 / self.len().max(1) as f64
    }
}

/// A complete dataset, split 80/20 by scene.
#[derive(Debug, Clone)]
pub struct SkillData {
    /// `config.json`.
    pub config: DatasetConfig,
    /// `summary.json`.
    pub summary: Summary,
    /// Tuples of the training scenes.
    pub train: Tuples,
    /// Tuples of the held-out scenes.
    pub holdout: Tuples,
}

impl SkillData {
    /// Opens the datasets of one skill in `dirs` and joins them, training tuples after training
    /// tuples and held-out after held-out: a first round's data and the on-policy rounds generated
    /// with its actor ([`crate::generate::ActorDraws`]). `config` and `summary` are the first
    /// directory's, except `summary.data_sha256`: with more than one directory, the directories'
    /// hashes joined by `+` (what the model card records). One directory is [`Self::open`].
    ///
    /// # Errors
    /// As [`Self::open`] for each; [`SkillError::InvalidConfig`] for an empty list.
    pub fn open_all(dirs: &[impl AsRef<Path>], skill: Skill) -> Result<Self> {
        let Some((first, rest)) = dirs.split_first() else {
            return Err(SkillError::InvalidConfig {
                field: "data",
                value: "[]".into(),
                reason: "at least one dataset directory".into(),
            });
        };
        let mut data = Self::open(first.as_ref(), Some(skill))?;
        let mut hashes = vec![data.summary.data_sha256.clone()];
        for dir in rest {
            let more = Self::open(dir.as_ref(), Some(skill))?;
            data.train.append(&more.train);
            data.holdout.append(&more.holdout);
            hashes.push(more.summary.data_sha256);
        }
        data.summary.data_sha256 = hashes.join("+");
        Ok(data)
    }

    /// Opens the dataset in `dir`, checking that it is complete, of `skill` (when given), and that
    /// every chunk's sha256 matches the summary.
    ///
    /// # Errors
    /// [`SkillError::Incomplete`] for an interrupted or unmerged run; [`SkillError::BadFile`] for a
    /// corrupted or foreign file; [`SkillError::Io`].
    pub fn open(dir: &Path, skill: Option<Skill>) -> Result<Self> {
        let config = read_config(dir)?;
        if let Some(s) = skill.filter(|s| *s != config.config.skill) {
            return Err(SkillError::bad_file(
                dir.join("config.json"),
                "config.skill",
                format!("`{}`, expected `{s}`", config.config.skill),
            ));
        }
        let summary_path = dir.join("summary.json");
        if !summary_path.exists() {
            let missing = (0..config.config.chunks())
                .filter(|k| !chunk_path(dir, *k).exists())
                .count();
            return Err(SkillError::Incomplete {
                path: dir.to_path_buf(),
                reason: format!(
                    "no summary.json; {missing} of {} chunks missing (run `vigil skills generate \
                     --resume`, or `vigil skills merge` the shards)",
                    config.config.chunks()
                ),
            });
        }
        let text =
            std::fs::read_to_string(&summary_path).map_err(|e| SkillError::io(&summary_path, e))?;
        let summary: Summary = serde_json::from_str(&text)
            .map_err(|e| SkillError::bad_file(&summary_path, "summary", e.to_string()))?;
        let mut train = Tuples::default();
        let mut holdout = Tuples::default();
        for k in 0..config.config.chunks() {
            let path = chunk_path(dir, k);
            let bytes = std::fs::read(&path).map_err(|e| SkillError::io(&path, e))?;
            let hex = crate::generate::sha256_hex(&bytes);
            if summary.chunk_sha256.get(k) != Some(&hex) {
                return Err(SkillError::bad_file(
                    &path,
                    "sha256",
                    format!(
                        "{hex} does not match summary.json ({})",
                        summary.chunk_sha256.get(k).map_or("absent", String::as_str)
                    ),
                ));
            }
            drop(bytes);
            let c = read_chunk(&path, config.config.skill)?;
            for i in 0..c.len() {
                if config.config.is_holdout(c.scene[i] as u64) {
                    holdout.push_from(&c, i);
                } else {
                    train.push_from(&c, i);
                }
            }
        }
        Ok(Self {
            config,
            summary,
            train,
            holdout,
        })
    }
}
