//! A failure-detection score added from outside vigil-monitor: the chunk-endpoint spread, calibrated
//! and evaluated beside STAC with the library's machinery (no CLI involved).
//!
//! The score of inference step `t` is the spread of the final actions of the `B` sampled chunks,
//! `sqrt(1/B sum_b ||x_t^b[h-1] - mean_b x_t^b[h-1]||^2)` over the kept action dimensions: where the
//! policy is unsure where its chunk ends, the samples disagree.
//!
//! Run with: `cargo run --release -p vigil-monitor --example endpoint_spread -- [ID] [OOD] [OUT]`
//! (default: the rollout fixtures in `tests/fixtures/rollouts`, calibration and report in a temporary
//! directory). `tests/score_plugin.rs` runs it.

use std::path::{Path, PathBuf};

use vigil_data::columns::ACTION_SAMPLES;
use vigil_monitor::eval::{Evaluation, Evaluator, Split, parse_pools};
use vigil_monitor::{
    Calibration, QuantileRule, RolloutEpisode, ScoreContext, ScoreGroup, ScoreRegistry, StepScore,
};

/// The chunk-endpoint spread (module docs).
pub struct EndpointSpread;

impl StepScore for EndpointSpread {
    fn name(&self) -> &'static str {
        "endpoint-spread"
    }

    fn columns(&self) -> &[&'static str] {
        &[ACTION_SAMPLES]
    }

    fn group(&self) -> ScoreGroup {
        ScoreGroup::Baseline
    }

    fn step_scores(
        &self,
        ep: &RolloutEpisode,
        ctx: &ScoreContext<'_>,
    ) -> vigil_monitor::Result<Vec<Option<f64>>> {
        let (h, a) = (ep.horizon, ep.action_dim);
        let batch = ctx.batch(ep);
        let dims = ctx.dims(ep);
        Ok((0..ep.steps())
            .map(|t| {
                let samples = ctx.samples(ep, t); // [batch, h, A]
                let end = |b: usize, d: usize| f64::from(samples[(b * h + h - 1) * a + d]);
                let mut sq = 0.0;
                for &d in &dims {
                    let mean = (0..batch).map(|b| end(b, d)).sum::<f64>() / batch as f64;
                    sq += (0..batch).map(|b| (end(b, d) - mean).powi(2)).sum::<f64>();
                }
                Some((sq / batch as f64).sqrt())
            })
            .collect())
    }
}

/// The built-in scores and the endpoint spread.
///
/// # Errors
/// When the name is taken.
pub fn registry() -> anyhow::Result<ScoreRegistry> {
    let mut registry = ScoreRegistry::builtin();
    registry.register(EndpointSpread)?;
    Ok(registry)
}

/// Calibrates `stac-mmd` and the endpoint spread on the successes of `id` (conformal, delta 0.25),
/// writes the calibration files into `out`, reloads them and evaluates both on `id` and `ood`, writing
/// the report into `out/report`.
///
/// # Errors
/// Reading the rollouts, calibrating, writing the files.
pub fn run(id: &Path, ood: &Path, out: &Path) -> anyhow::Result<Evaluation> {
    let registry = registry()?;
    let splits = vec![Split::read(id)?, Split::read(ood)?];
    let successes: Vec<&RolloutEpisode> = splits[0].episodes.iter().filter(|e| e.success).collect();
    std::fs::create_dir_all(out)?;
    let mut files = Vec::new();
    for name in ["stac-mmd", "endpoint-spread"] {
        let scorer = registry.scorer(registry.config(name)?, None)?;
        let calibration = scorer.calibrate(&successes, 0.25, QuantileRule::Conformal)?;
        let file = out.join(format!("{name}.json"));
        calibration.save(&file)?;
        files.push(file);
    }
    let names: Vec<String> = splits.iter().map(|s| s.name.clone()).collect();
    let mut evaluator = Evaluator::new(&splits, parse_pools(&[], &names)?, None)?;
    for file in vigil_monitor::eval::calibration_files(&files, &registry)? {
        let calibration = Calibration::load(&file)?;
        let scorer = registry.from_calibration(&calibration, None)?;
        evaluator.add_calibration(calibration, &scorer)?;
    }
    let evaluation = evaluator.finish(
        "success as recorded; positive = failed episode".to_owned(),
        vec![id.to_owned(), ood.to_owned()],
        None,
    );
    vigil_monitor::report::write_report(&out.join("report"), &evaluation, &registry)?;
    Ok(evaluation)
}

fn main() -> anyhow::Result<()> {
    let fixtures = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/rollouts");
    let mut args = std::env::args().skip(1).map(PathBuf::from);
    let id = args.next().unwrap_or_else(|| fixtures.join("id"));
    let ood = args.next().unwrap_or_else(|| fixtures.join("ood"));
    let tmp = tempfile::tempdir()?;
    let out = args.next().unwrap_or_else(|| tmp.path().to_owned());
    let evaluation = run(&id, &ood, &out)?;
    let report = &evaluation.report;
    println!(
        "{}",
        vigil_monitor::report::summary_table(&report.summary_over_pools)
    );
    println!("{}", vigil_monitor::report::markdown_table(&report.results));
    Ok(())
}
