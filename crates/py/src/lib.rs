//! Python bindings of vigil: the native module `vigil._vigil` of the Python package `vigil`
//! (built with maturin; the pure-Python parts, the gymnasium registration and the type stubs are in
//! `crates/py/python/vigil`).
//!
//! # Brief overview
//! - [`monitor`]: `StacDetector` (push-model STAC over `[B, h, A]` float32 batches, the GIL released
//!   while it scores), `Verdict`, `Calibration` (load / save the JSON of `vigil monitor calibrate`) and
//!   `calibrate` (a conformal threshold from lists of per-step batches), over [`vigil_monitor`].
//! - [`scores`]: `Episode`, `read_rollouts`, `Scorer` (every policy-free score over episodes, and its
//!   calibration) and `Detector` (any of them streaming, over [`vigil_monitor::ScoreDetector`]).
//! - [`vlm`]: `VlmMonitor` (the VLM task-progress monitor over the CLI's backends and key handling),
//!   `Sentinel` (STAC OR VLM), `SentinelVerdict`, `JointCalibration`.
//! - [`envs`]: `PushTBatch`, many [`vigil_envs::pusht::PushTEnv`]s stepped in one call (in parallel,
//!   the GIL released), under `vigil.envs.PushT` and `vigil.envs.PushTVectorEnv`.
//! - [`data`]: `DatasetReader`, a [`vigil_data::Dataset`] read into numpy arrays, under the map-style
//!   `vigil.data.Dataset`.
//! - [`arrays`] checks the arrays callers pass (dtype, shape, C-contiguity, finiteness) and borrows them
//!   without copying; [`error`] turns every error into a Python exception whose message is the Rust
//!   error's whole chain ([`BindingError`] is the crate's own error type).
//!
//! `docs/python.md` is the user's guide.

pub mod arrays;
pub mod data;
pub mod envs;
pub mod error;
pub mod monitor;
pub mod scores;
pub mod vlm;

pub use error::BindingError;

use pyo3::prelude::*;

/// The native module `vigil._vigil`.
#[pymodule]
fn _vigil(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    m.add_class::<monitor::PyCalibration>()?;
    m.add_class::<monitor::PyVerdict>()?;
    m.add_class::<monitor::PyStacDetector>()?;
    m.add_function(wrap_pyfunction!(monitor::calibrate, m)?)?;
    m.add_function(wrap_pyfunction!(monitor::time_rust_observe, m)?)?;
    m.add_class::<scores::PyEpisode>()?;
    m.add_class::<scores::PyScorer>()?;
    m.add_class::<scores::PyDetector>()?;
    m.add_function(wrap_pyfunction!(scores::read_rollouts, m)?)?;
    m.add_class::<vlm::PyVlmMonitor>()?;
    m.add_class::<vlm::PyJointCalibration>()?;
    m.add_class::<vlm::PySentinelVerdict>()?;
    m.add_class::<vlm::PySentinel>()?;
    m.add_class::<envs::PyPushTBatch>()?;
    m.add_class::<data::PyDatasetReader>()?;
    Ok(())
}
