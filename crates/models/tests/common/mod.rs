//! Test helpers: the local model loaded once per test binary, and the scripted HTTP server
//! (`vigil_models::testing`).

#![allow(dead_code, unused_imports)] // each test file uses a different subset

use std::sync::OnceLock;

use vigil_models::LocalModel;
pub use vigil_models::testing::{Received, Reply, TestServer};

/// The embedded default model, fetched through vigil's own fetch path (never skipped) and loaded once.
pub fn model() -> &'static LocalModel {
    static MODEL: OnceLock<LocalModel> = OnceLock::new();
    MODEL
        .get_or_init(|| LocalModel::load_default().expect("fetching and loading the default model"))
}
