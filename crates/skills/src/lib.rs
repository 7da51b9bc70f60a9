//! The skill library of the table domain (thesis ch. 4 and the Text2Motion appendix): per-skill training
//! data, learned models and their evaluation, for STAP and Text2Motion to plan with.
//!
//! # Brief overview
//! - [`Skill`]: `pick`, `place`, `pull`, `push`, the primitives of [`vigil_envs::table`].
//! - [`contexts`]: the symbolic states in which the 16 tasks call each skill ([`contexts::Context`]:
//!   a primitive call, the sampler's specification of the scene before it, the object in hand), walked
//!   from the tasks' skeletons (STAP) and oracle plans (Text2Motion).
//! - [`generate`]: training data ([`generate::GenerateConfig`] -> chunk files of
//!   `(state [96], action [4], reward, next state [96])` tuples, with the proposal that drew each action
//!   and the scene it came from), resumable and sharded (`--shard i/n`): chunk `k`'s content depends only
//!   on the config and `k`, so shards merge exactly.
//! - [`data`]: reading a generated dataset ([`data::SkillData`]), the 80/20 split by scene.
//! - [`models`]: one skill's trained networks ([`models::SkillModel`]: the Q-ensemble, the actor,
//!   the dynamics; [`models::ModelCard`] on disk) and how to query them in batches.
//! - [`train`]: training them ([`train::TrainConfig`], the scaled recipe), resumable exactly.
//! - [`SkillError`]: this crate's one error enum.
#![warn(missing_docs)]

use std::path::PathBuf;

use serde::{Deserialize, Serialize};

pub mod contexts;
pub mod data;
pub mod eval;
pub mod generate;
pub mod models;
pub mod train;

/// The four skills.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Skill {
    /// `pick(obj)`.
    Pick,
    /// `place(obj, target)`.
    Place,
    /// `pull(obj, hook)`.
    Pull,
    /// `push(obj, hook, rack)`.
    Push,
}

impl Skill {
    /// All four, in a fixed order.
    pub const ALL: [Self; 4] = [Self::Pick, Self::Place, Self::Pull, Self::Push];

    /// The primitive's name (`pick`, ...).
    pub fn name(self) -> &'static str {
        match self {
            Self::Pick => "pick",
            Self::Place => "place",
            Self::Pull => "pull",
            Self::Push => "push",
        }
    }

    /// The skill of a primitive name.
    ///
    /// # Errors
    /// [`SkillError::UnknownSkill`] naming it and the known ones.
    pub fn parse(name: &str) -> Result<Self> {
        Self::ALL
            .into_iter()
            .find(|s| s.name() == name.trim())
            .ok_or_else(|| SkillError::UnknownSkill {
                name: name.to_owned(),
            })
    }

    /// A small stable index (0..4), used to derive seeds.
    pub fn index(self) -> u64 {
        self as u64
    }
}

impl std::fmt::Display for Skill {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// Errors of `vigil-skills`; every variant names the file, field or value at fault.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum SkillError {
    /// An unknown skill name.
    #[error("unknown skill `{name}` (known: pick, place, pull, push)")]
    UnknownSkill {
        /// The name given.
        name: String,
    },
    /// A table-domain error (task, sampler, primitive).
    #[error(transparent)]
    Env(#[from] vigil_envs::EnvError),
    /// A network error (shapes, checkpoints).
    #[error(transparent)]
    Nn(#[from] vigil_nn::NnError),
    /// Reading or writing a file failed.
    #[error("{}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        #[source]
        source: std::io::Error,
    },
    /// A file's content is not what it should be (a corrupted or foreign file).
    #[error("{}: {field}: {reason}", path.display())]
    BadFile {
        /// The file.
        path: PathBuf,
        /// The field or tensor at fault.
        field: String,
        /// What is wrong.
        reason: String,
    },
    /// A config value is out of its range.
    #[error("config field `{field}` = {value}: {reason}")]
    InvalidConfig {
        /// The field.
        field: &'static str,
        /// Its value.
        value: String,
        /// What is allowed.
        reason: String,
    },
    /// A dataset is incomplete (an interrupted run, or shards not merged yet).
    #[error("{}: incomplete: {reason}", path.display())]
    Incomplete {
        /// The dataset directory.
        path: PathBuf,
        /// What is missing.
        reason: String,
    },
    /// An existing output was made with a different config.
    #[error("{}: made with a different config ({field}: {existing} here, {requested} requested); use a new directory", path.display())]
    ConfigMismatch {
        /// The existing file.
        path: PathBuf,
        /// The first differing field.
        field: String,
        /// The value on disk.
        existing: String,
        /// The value asked for.
        requested: String,
    },
    /// An input vector has the wrong length.
    #[error("{what} has {actual} values, expected {expected}")]
    Dimension {
        /// Which input (`state`, `action`).
        what: String,
        /// Its length.
        actual: usize,
        /// The expected length.
        expected: usize,
    },
}

/// The result type of this crate.
pub type Result<T, E = SkillError> = std::result::Result<T, E>;

impl SkillError {
    pub(crate) fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Self::Io {
            path: path.into(),
            source,
        }
    }

    pub(crate) fn bad_file(
        path: impl Into<PathBuf>,
        field: impl Into<String>,
        reason: impl Into<String>,
    ) -> Self {
        Self::BadFile {
            path: path.into(),
            field: field.into(),
            reason: reason.into(),
        }
    }
}
