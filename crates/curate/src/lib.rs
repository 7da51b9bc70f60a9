//! CUPID (thesis ch. 3, app. C): curate demonstrations by their influence on a policy's closed-loop
//! success, with TRAK-style influence functions.
//!
//! # Brief overview
//! 1. [`features::featurize`] gives every sample (one per training window of the demonstrations, one
//!    per policy query of the rollouts) a TRAK feature: the gradient of the policy's output function
//!    ([`vigil_core::OutputGradient`]: for a diffusion policy the thesis's label-free `l_square`,
//!    averaged over 64 (timestep, noise) draws), projected to `d` dimensions by a [`projector`]
//!    (a structured SRHT by default; dense Gaussian, identity or a given matrix for checks) and
//!    divided by `sqrt(p)`. Features are written in chunks (`.npy`), resumably and by shard.
//! 2. [`influence::Kernel`] is `K = X^T X + lambda I` over the *training* rows only, and
//!    [`influence::influence_table`] scores every rollout sample against every demonstration sample
//!    (`g'^T K^-1 g`, the action influence) blockwise, aggregated per (rollout, demonstration):
//!    sums, max-of-min and min-of-max.
//! 3. [`scores::score`] turns the table into one score per demonstration: CUPID (performance
//!    influence, `R = +1 / -1` per rollout), CUPID-Quality, the quality score, and the random and
//!    oracle baselines ([`baselines`]: the state-based Success Similarity and Demo-SCORE);
//!    [`scores::filter_k`] and [`scores::select_k`] curate, and
//!    [`vigil_data::subset`] writes the curated dataset.
//! 4. [`curate`] ties the steps to files: [`curate::score_features`] (cached influence tables per
//!    `lambda`), [`curate::ScoresFile`] (what `vigil curate score --out` writes), and
//!    [`curate::write_curated`] (checks the dataset is the one featurised).
//!
//! 5. [`lds`] checks the attribution the way TRAK does: the linear datamodeling score of models
//!    retrained on subsets of the demonstrations ([`lds::evaluate_outputs`], [`lds::lds`]).
//!
//! [`mod@bench`] times featurisation against traker (`vigil bench curate`); [`npy`] reads and writes the float32 `.npy` matrices (what numpy users bring and take).
#![warn(missing_docs)]

pub mod baselines;
pub mod bench;
pub mod curate;
mod error;
pub mod features;
pub mod influence;
pub mod lds;
pub mod npy;
pub mod projector;
pub mod scores;

pub use error::{CurateError, Result};
pub use features::{FeaturesMeta, FeaturizeConfig, SetKind, Shard, Sources, featurize};
pub use influence::{InfluenceTable, Kernel};
pub use projector::{Projector, ProjectorConfig, ProjectorKind};
pub use scores::{Aggregation, DemoScore, Method, ScoreConfig};
