//! Shared types and traits of vigil.
//!
//! # Brief overview
//! - [`Env`] is a seeded simulated environment: [`Env::reset`] takes a seed and returns an observation,
//!   [`Env::step`] takes an action and returns a [`Step`] (observation, reward, `terminated`, `truncated`,
//!   info). The episode length comes from the environment's config, not from a constant.
//! - [`ActionChunk`] is a `[h, A]` block of actions predicted at one policy inference step, and
//!   [`ChunkBatch`] a `[B, h, A]` batch of sampled chunks (what STAC compares across steps).
//! - [`ChunkPolicy`] is a policy that samples `[n, h, A]` chunks from an observation window
//!   `[n_obs, obs_dim]` with a caller-given RNG and says which indices of a chunk are executed; the
//!   diffusion policy implements it, and `vigil_policy::runner` rolls any of them out on any [`Env`].
//! - [`observer`] holds the hooks of such a rollout ([`RolloutObserver`]: after the reset, after
//!   sampling and before execution, after each step, at the end) that monitors, recorders and GIF
//!   writers implement.
//! - [`Episode`] records one rollout: its seed, per-step observations, actions, rewards and outcome.
//! - [`rng`] holds the seeded random-number helpers: [`rng::seeded`] for vigil's own streams and
//!   [`rng::NumpyGenerator`], a bit-exact re-implementation of `numpy.random.Generator(PCG64(seed))`, so that
//!   vigil draws PushT resets exactly as gym-pusht does for the same seed.
//! - [`DiffusionScoring`] is what the model-based baseline failure detectors (DDPM loss,
//!   reconstruction, observation embedding) need from a diffusion policy.
//! - [`OutputGradient`] is what data attribution (CUPID's TRAK features) needs from a policy: the
//!   gradient of its scalar output function for one sample; [`attribution`] also cuts training samples
//!   from episodes ([`SampleLayout`]).
//! - [`external::python_json`] runs a reference implementation's script in the same run (benchmarks).
//! - [`stats`] holds the one median, mean ± std and timing [`stats::Summary`] every report uses.
//! - [`Error`] is the one error enum of this crate; every variant carries the offending values.
//!
//! ```
//! use vigil_core::{ActionChunk, rng::NumpyGenerator};
//!
//! // gymnasium's `np_random(0)` and vigil draw the same numbers.
//! let mut g = NumpyGenerator::from_seed(0);
//! let x = g.integers(50, 450);
//! assert!((50..450).contains(&x));
//!
//! let chunk = ActionChunk::new(vec![0.0; 16 * 2], 16, 2).unwrap();
//! assert_eq!(chunk.action(3), &[0.0, 0.0]);
//! ```
#![warn(missing_docs)]

pub mod attribution;
mod chunk;
mod env;
mod episode;
mod error;
pub mod external;
pub mod fs;
pub mod observer;
mod policy;
pub mod rng;
pub mod scoring;
pub mod stats;

pub use attribution::{OutputGradient, OutputValues, SampleLayout};
pub use chunk::{ActionChunk, ChunkBatch};
pub use env::{Env, Step};
pub use episode::{Episode, EpisodeOutcome};
pub use error::{Error, ErrorChain, Result};
pub use observer::{Flow, RolloutObserver};
pub use policy::ChunkPolicy;
pub use scoring::{BoxError, DiffusionScoring};
