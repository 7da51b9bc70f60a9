//! `vigil bench curate`: featurisation throughput (per-sample output gradient + projection), with
//! where the time goes, against MadryLab's traker on the same network in the same run
//! (`scripts/curate/trak_torch.py bench`, through the traker venv).

use std::path::PathBuf;
use std::time::Instant;

use rand::Rng as _;
use serde::Serialize;
use vigil_core::OutputGradient;
use vigil_core::stats::Summary;

use crate::error::{CurateError, Result};
use crate::features::{self, SetKind};
use crate::projector::{Projector, ProjectorConfig};

/// Passes of the featurising measurement (its median is reported).
pub const FEATURIZE_REPEATS: usize = 5;

/// What to measure.
#[derive(Debug, Clone)]
pub struct BenchOptions {
    /// The projection (default SRHT, d = 4000).
    pub projector: ProjectorConfig,
    /// Draws per sample (64, the thesis's).
    pub draws: usize,
    /// Samples timed one by one (gradient and projection apart), and again featurised as
    /// `featurize` does (rows dealt out to the threads).
    pub samples: usize,
    /// Seed of the synthetic samples and draws.
    pub seed: u64,
    /// traker: the venv's python, the script, and its arguments' policy directory (skipped when
    /// `None`).
    pub traker: Option<(PathBuf, PathBuf, PathBuf)>,
}

/// What `vigil bench curate` reports.
#[derive(Debug, Clone, Serialize)]
pub struct BenchReport {
    /// Parameters differentiated.
    pub params: usize,
    /// Projection dimension.
    pub dim: usize,
    /// Draws per sample.
    pub draws: usize,
    /// Samples timed.
    pub samples: usize,
    /// rayon threads.
    pub threads: usize,
    /// Per-sample output gradient (ms), one sample at a time.
    pub gradient_ms: Summary,
    /// Per-sample projection (ms), one sample at a time.
    pub projection_ms: Summary,
    /// Samples per second as `featurize` runs them (the median of [`FEATURIZE_REPEATS`] passes):
    /// rows dealt out to the threads, each row's gradient and projection serial inside.
    pub samples_per_sec: f64,
    /// Samples per second one at a time, each gradient spread over all the threads (the U-Net's
    /// own batch split of the draws): the other way to use the cores, measured for comparison.
    pub one_by_one_samples_per_sec: f64,
    /// traker's report (`trak_torch.py bench`), when run.
    pub traker: Option<serde_json::Value>,
    /// `samples_per_sec` over traker's samples per second.
    pub ratio_vs_traker: Option<f64>,
}

/// Runs the benchmark on `model` with synthetic samples (values do not change the cost).
///
/// # Errors
/// A projector or model error, or a failing traker run ([`CurateError::Argument`] quoting it).
pub fn bench_featurize(model: &dyn OutputGradient, options: &BenchOptions) -> Result<BenchReport> {
    let layout = model.sample_layout();
    let p = model.num_params();
    let projector = Projector::new(&options.projector, p)?;
    let d = projector.output_dim();
    let (wl, cl) = (layout.window_len(), layout.chunk_len());
    let mut rng = vigil_core::rng::seeded(options.seed);
    let n = options.samples.max(1);
    let windows: Vec<f32> = (0..n * wl).map(|_| rng.random_range(0.0..512.0)).collect();
    let chunks: Vec<f32> = (0..n * cl).map(|_| rng.random_range(0.0..512.0)).collect();
    let steps = model.diffusion_steps();
    // Sample i's output gradient into g.
    let gradient = |i: usize, g: &mut [f32]| -> Result<()> {
        let (ts, noise) =
            features::draws(options.seed, SetKind::Train, i, options.draws, steps, cl);
        let (w, c) = (
            &windows[i * wl..(i + 1) * wl],
            &chunks[i * cl..(i + 1) * cl],
        );
        model
            .output_gradient(w, c, &ts, &noise, g)
            .map(|_| ())
            .map_err(|source| CurateError::Model {
                set: "bench".into(),
                episode: 0,
                sample: i,
                source,
            })
    };
    let (mut grad_ms, mut proj_ms) = (Vec::new(), Vec::new());
    let mut grad = vec![0f32; p];
    let mut out = vec![0f32; d];
    let t_loop = Instant::now();
    for i in 0..n {
        let t0 = Instant::now();
        gradient(i, &mut grad)?;
        let t1 = Instant::now();
        projector.project(&grad, 1, &mut out);
        let t2 = Instant::now();
        grad_ms.push((t1 - t0).as_secs_f64() * 1e3);
        proj_ms.push((t2 - t1).as_secs_f64() * 1e3);
    }
    #[allow(clippy::cast_precision_loss)]
    let one_by_one_samples_per_sec = n as f64 / t_loop.elapsed().as_secs_f64();
    // As featurize runs them: rows dealt out to the threads, each row serial inside; the median of
    // FEATURIZE_REPEATS passes (one pass over 16 samples lasts about half a second).
    let mut rates = Vec::with_capacity(FEATURIZE_REPEATS);
    let mut block = vec![0f32; n * d];
    for _ in 0..FEATURIZE_REPEATS {
        let t0 = Instant::now();
        features::rows_in_parallel(&mut block, d, |i, o| {
            let mut g = vec![0f32; p];
            gradient(i, &mut g)?;
            projector.project(&g, 1, o);
            Ok(())
        })?;
        #[allow(clippy::cast_precision_loss)]
        rates.push(n as f64 / t0.elapsed().as_secs_f64());
    }
    let samples_per_sec = Summary::of(&rates).median;
    let traker = match &options.traker {
        None => None,
        Some((python, script, policy)) => {
            let args = vec![
                "bench".to_owned(),
                "--policy".to_owned(),
                policy.display().to_string(),
                "--proj-dim".to_owned(),
                d.to_string(),
                "--draws".to_owned(),
                options.draws.to_string(),
                "--samples".to_owned(),
                n.to_string(),
                "--proj-batch".to_owned(),
                n.to_string(),
                "--threads".to_owned(),
                rayon::current_num_threads().to_string(),
            ];
            Some(
                vigil_core::external::python_json(python, script, &args).map_err(|e| {
                    CurateError::Argument {
                        name: "traker baseline".into(),
                        value: script.display().to_string(),
                        reason: e.to_string(),
                    }
                })?,
            )
        }
    };
    let ratio_vs_traker = traker
        .as_ref()
        .and_then(|t| t.get("samples_per_s"))
        .and_then(serde_json::Value::as_f64)
        .map(|t| samples_per_sec / t);
    Ok(BenchReport {
        params: p,
        dim: d,
        draws: options.draws,
        samples: n,
        threads: rayon::current_num_threads(),
        gradient_ms: Summary::of(&grad_ms),
        projection_ms: Summary::of(&proj_ms),
        samples_per_sec,
        one_by_one_samples_per_sec,
        traker,
        ratio_vs_traker,
    })
}

impl std::fmt::Display for BenchReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        writeln!(
            f,
            "featurisation, p = {} parameters, d = {}, {} draws, {} samples, {} threads",
            self.params, self.dim, self.draws, self.samples, self.threads
        )?;
        writeln!(
            f,
            "  vigil : gradient {:.1} ms (min {:.1}), projection {:.1} ms (min {:.1}) per sample; {:.2} samples/s featurising ({:.2} one by one)",
            self.gradient_ms.median,
            self.gradient_ms.min,
            self.projection_ms.median,
            self.projection_ms.min,
            self.samples_per_sec,
            self.one_by_one_samples_per_sec
        )?;
        if let Some(t) = &self.traker {
            let g = t
                .get("grad_ms_per_sample_median")
                .and_then(serde_json::Value::as_f64)
                .unwrap_or(f64::NAN);
            let pr = t
                .get("proj_ms_per_sample_median")
                .and_then(serde_json::Value::as_f64)
                .unwrap_or(f64::NAN);
            let s = t
                .get("samples_per_s")
                .and_then(serde_json::Value::as_f64)
                .unwrap_or(f64::NAN);
            writeln!(
                f,
                "  traker: gradient {g:.1} ms, projection {pr:.1} ms per sample; {s:.2} samples/s"
            )?;
        }
        if let Some(r) = self.ratio_vs_traker {
            writeln!(f, "  vigil / traker: {r:.1}x")?;
        }
        Ok(())
    }
}
