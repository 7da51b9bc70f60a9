//! Small helpers shared by the commands.

use std::io::Write as _;
use std::path::Path;

use anyhow::Context as _;
use indicatif::{ProgressBar, ProgressStyle};

/// A progress bar on stderr (hidden when stderr is not a terminal).
pub fn progress(len: u64, what: &str) -> ProgressBar {
    let bar = ProgressBar::new(len);
    bar.set_style(
        ProgressStyle::with_template("{msg:>12} [{bar:30}] {pos}/{len} ({elapsed}, eta {eta})")
            .unwrap_or_else(|_| ProgressStyle::default_bar())
            .progress_chars("=> "),
    );
    bar.set_message(what.to_owned());
    bar
}

/// Reads and parses a JSON file, naming the file in errors.
pub fn read_json<T: serde::de::DeserializeOwned>(path: &Path) -> anyhow::Result<T> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    serde_json::from_str(&text).with_context(|| format!("parsing {}", path.display()))
}

/// Writes `bytes` to `path` atomically (temp file in the same directory, sync, rename).
pub fn write_atomic(path: &Path, bytes: &[u8]) -> anyhow::Result<()> {
    vigil_core::fs::write_atomic(path, bytes).with_context(|| format!("writing {}", path.display()))
}

/// Writes table-domain scenes (an episode's initial state and the state after each step) as a GIF,
/// one frame per second.
pub fn write_table_gif(
    path: &Path,
    states: &[vigil_envs::table::TableState],
) -> anyhow::Result<()> {
    let frames: Vec<_> = states
        .iter()
        .map(|s| vigil_envs::table::render(s, 256))
        .collect();
    vigil_envs::pusht::write_gif(path, &frames, 1.0)
        .with_context(|| format!("writing {}", path.display()))
}

/// Prints one JSON value on stdout.
pub fn print_json(value: &impl serde::Serialize) -> anyhow::Result<()> {
    let mut out = std::io::stdout().lock();
    serde_json::to_writer(&mut out, value)?;
    writeln!(out)?;
    Ok(())
}
