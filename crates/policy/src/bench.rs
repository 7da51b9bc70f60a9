//! Throughput of the diffusion policy, for `vigil bench dp` and `vigil bench stac`: batch sampling with
//! each sampler and one training step, against PyTorch running the same network, scheduler and batch in
//! the same run (`scripts/bench/dp_torch.py`).
//!
//! The network is the PushT policy's shape (`h = 16`, `A = 2`, two 20-D observations) with seeded weights
//! and identity normalisers, so the timing needs no checkpoint.

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::time::Instant;

use serde::{Deserialize, Serialize};
use vigil_core::stats::median;
use vigil_nn::normalizer::RangeNormalizer;
use vigil_nn::optim::{AdamW, AdamWConfig};
use vigil_nn::scheduler::{Sampler, ScheduleConfig};
use vigil_nn::unet::{ConditionalUnet1D, UnetConfig};

use crate::diffusion::{DiffusionPolicy, DiffusionPolicyConfig};
use crate::{PolicyError, Result};

/// Chunk length of the benchmarked network.
pub const HORIZON: usize = 16;
/// Observation features per step.
pub const OBS_DIM: usize = 20;
/// Observation steps conditioned on.
pub const N_OBS: usize = 2;
/// Action dimension.
pub const ACTION_DIM: usize = 2;

/// `vigil bench dp`'s settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DpBenchOptions {
    /// U-Net channels per level.
    pub down_dims: Vec<usize>,
    /// Diffusion-step embedding width.
    pub dsed: usize,
    /// Chunks sampled per timing.
    pub batch: usize,
    /// Samplers to time, by name (`ddpm`, `ddim-K`).
    pub samplers: Vec<String>,
    /// Minibatch of the training-step timing (0 skips it).
    pub train_batch: usize,
    /// Timings per measurement; medians are reported.
    pub repeats: usize,
    /// Python of a venv with PyTorch (`None`: no baseline).
    pub torch_python: Option<PathBuf>,
}

/// What the report says of the run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DpBenchConfig {
    /// U-Net channels per level.
    pub down_dims: Vec<usize>,
    /// Diffusion-step embedding width.
    pub dsed: usize,
    /// Chunks per sampling timing.
    pub batch: usize,
    /// Chunk length.
    pub horizon: usize,
    /// Action dimension.
    pub action_dim: usize,
    /// Conditioning width (`n_obs * obs_dim`).
    pub global_cond_dim: usize,
    /// Timings per measurement.
    pub repeats: usize,
    /// rayon threads.
    pub threads: usize,
}

/// One sampler's timing.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SamplingTiming {
    /// Median seconds per batch.
    pub median_s: f64,
    /// Chunks per second.
    pub chunks_per_s: f64,
    /// Network evaluations per batch.
    pub evals: usize,
    /// GFLOP/s of the network evaluations.
    pub gflops: f64,
}

/// The training step's timing.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrainTiming {
    /// Minibatch.
    pub batch: usize,
    /// Median seconds per step (forward, backward, AdamW).
    pub median_step_s: f64,
    /// Samples per second.
    pub samples_per_s: f64,
    /// GFLOP/s, counting a step as three forward passes (the backward's two products per layer).
    pub gflops: f64,
}

/// vigil's timings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct VigilTimings {
    /// Per sampler name.
    pub sampling: BTreeMap<String, SamplingTiming>,
    /// The training step (unless skipped).
    pub train: Option<TrainTiming>,
}

/// The report of `vigil bench dp` (its `--json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DpBenchReport {
    /// The run.
    pub config: DpBenchConfig,
    /// Network parameters.
    pub params: usize,
    /// GFLOP of one forward pass over the batch.
    pub gflop_per_forward: f64,
    /// vigil's timings.
    pub vigil: VigilTimings,
    /// PyTorch's timings, as its script printed them (same keys as `vigil`).
    pub torch: Option<serde_json::Value>,
    /// PyTorch's time over vigil's: `sampling_<name>` and `train_step`.
    pub speedup_vs_torch: BTreeMap<String, f64>,
    /// The cores' measured FMA peak ([`vigil_nn::peak::fma_peak`]), the yardstick of the GFLOP/s.
    pub peak: Option<vigil_nn::peak::Peak>,
    /// PyTorch's check of vigil's forward and backward on a batch of [`CHECK_BATCH`] (perturbed
    /// GroupNorm affines, [`write_check_file`]): `max_abs_diff`, `max_abs`, `grad_worst_rel_diff`,
    /// `grad_worst_param` (with the baseline only).
    pub check: Option<serde_json::Value>,
}

/// Samples in the numerical check file of `vigil bench dp`.
pub const CHECK_BATCH: usize = 6;

/// Deterministic values in `[-1, 1)` for the check inputs.
fn pseudo(n: usize, salt: usize) -> Vec<f32> {
    (0..n)
        .map(|i| (((i + salt) * 7919 + salt * 104_729) % 2000) as f32 / 1000.0 - 1.0)
        .collect()
}

/// Writes the check file `scripts/bench/dp_torch.py --check` compares against PyTorch
/// (`scripts/bench/README.md`): `policy`'s weights with the GroupNorm affines perturbed (so that their
/// gradients are not trivial), `batch` inputs (one fractional timestep), vigil's output and the
/// gradient of `sum(output * grad_out)` with respect to every parameter, from the same forward and
/// backward passes training uses.
///
/// # Errors
/// Writing the file ([`PolicyError::Nn`]).
pub fn write_check_file(
    policy: &DiffusionPolicy,
    path: &std::path::Path,
    batch: usize,
) -> Result<()> {
    let net = policy.network();
    let mut params = policy.params().clone();
    for i in 0..params.len() {
        if params.params()[i].name.contains(".block.1.") {
            for (j, v) in params.get_mut(i).iter_mut().enumerate() {
                *v += 0.1 * ((j % 7) as f32 - 3.0) / 3.0;
            }
        }
    }
    let c = net.config();
    let a = c.input_dim;
    let x = pseudo(batch * HORIZON * a, 1);
    let ts: Vec<f32> = (0..batch)
        .map(|i| (i * 37 % 100) as f32 + if i == 1 { 0.5 } else { 0.0 })
        .collect();
    let cond = pseudo(batch * c.global_cond_dim, 2);
    let grad_out = pseudo(batch * HORIZON * a, 3);
    let (y, tape) = net.forward_train(&params, &x, &ts, &cond, batch, HORIZON)?;
    let mut grads = params.zeros_like();
    net.backward(&params, &mut grads, tape, &grad_out);
    let mut tensors = params.torch_tensors("");
    let mut grad_set = params.clone();
    grad_set.set_flat(&grads)?;
    tensors.extend(grad_set.torch_tensors("expected.grad."));
    let bta = vec![batch, HORIZON, a];
    tensors.push(("input.sample".into(), bta.clone(), x));
    tensors.push(("input.timesteps".into(), vec![batch], ts));
    tensors.push((
        "input.global_cond".into(),
        vec![batch, c.global_cond_dim],
        cond,
    ));
    tensors.push(("input.grad_out".into(), bta.clone(), grad_out));
    tensors.push(("expected.output".into(), bta, y));
    let dims: Vec<String> = c.down_dims.iter().map(ToString::to_string).collect();
    let meta = std::collections::HashMap::from([
        ("down_dims".to_owned(), dims.join(",")),
        ("dsed".to_owned(), c.diffusion_step_embed_dim.to_string()),
        ("kernel_size".to_owned(), c.kernel_size.to_string()),
        ("n_groups".to_owned(), c.n_groups.to_string()),
        ("input_dim".to_owned(), a.to_string()),
        ("global_cond_dim".to_owned(), c.global_cond_dim.to_string()),
        (
            "cond_predict_scale".to_owned(),
            c.cond_predict_scale.to_string(),
        ),
    ]);
    vigil_nn::params::write_safetensors(path, &tensors, Some(meta))?;
    Ok(())
}

/// The benchmarked policy: `down_dims` and `dsed` as given, seeded weights, identity normalisers.
///
/// # Errors
/// An invalid U-Net shape ([`PolicyError::Nn`]).
pub fn bench_policy(down_dims: &[usize], dsed: usize) -> Result<DiffusionPolicy> {
    let mut unet = UnetConfig::new(ACTION_DIM, OBS_DIM * N_OBS);
    unet.down_dims = down_dims.to_vec();
    unet.diffusion_step_embed_dim = dsed;
    let (_, mut params) = ConditionalUnet1D::new(&unet)?;
    params.init(0);
    let identity = |d: usize| RangeNormalizer {
        scale: vec![1.0; d],
        offset: vec![0.0; d],
    };
    let config = DiffusionPolicyConfig {
        obs_key: vigil_data::columns::OBSERVATION_KEYPOINTS.into(),
        action_key: vigil_data::columns::ACTION.into(),
        obs_dim: OBS_DIM,
        action_dim: ACTION_DIM,
        horizon: HORIZON,
        n_obs_steps: N_OBS,
        n_action_steps: 8,
        unet,
        schedule: ScheduleConfig::default(),
        sampler: Sampler::Ddim { steps: 10 },
        obs_normalizer: identity(OBS_DIM),
        action_normalizer: identity(ACTION_DIM),
    };
    DiffusionPolicy::new(config, params)
}

/// Median seconds of `policy` sampling `chunks` chunks with its own sampler from a zero observation
/// window, over `repeats` timings (at least 1) after one warm-up.
///
/// # Errors
/// Sampling errors.
pub fn time_sampling(policy: &DiffusionPolicy, chunks: usize, repeats: usize) -> Result<f64> {
    let pc = policy.config();
    let window = vec![0.0_f32; pc.n_obs_steps * pc.obs_dim];
    let mut rng = vigil_core::rng::seeded(0);
    median_of(repeats.max(1), || {
        let start = Instant::now();
        policy.sample(&window, chunks, &mut rng)?;
        Ok(start.elapsed().as_secs_f64())
    })
}

fn parse_sampler(name: &str) -> Result<Sampler> {
    Sampler::parse(name).ok_or_else(|| {
        PolicyError::Config(format!(
            "sampler {name:?}: expected `ddpm` or `ddim-K` (K >= 1)"
        ))
    })
}

/// The median of `repeats` timings by `time`, after one untimed warm-up call.
fn median_of<F: FnMut() -> Result<f64>>(repeats: usize, mut time: F) -> Result<f64> {
    time()?; // warm-up
    let mut times = (0..repeats).map(|_| time()).collect::<Result<Vec<f64>>>()?;
    Ok(median(&mut times).unwrap_or(f64::NAN))
}

fn time_train_step(policy: &DiffusionPolicy, b: usize, repeats: usize) -> Result<TrainTiming> {
    let net = policy.network();
    let mut params = policy.params().clone();
    let mut opt = AdamW::new(AdamWConfig::default(), &params);
    let mut grads = params.zeros_like();
    let x: Vec<f32> = (0..b * HORIZON * ACTION_DIM)
        .map(|i| ((i * 31 % 17) as f32) / 8.0 - 1.0)
        .collect();
    let ts: Vec<f32> = (0..b).map(|i| (i * 37 % 100) as f32).collect();
    let cond: Vec<f32> = (0..b * OBS_DIM * N_OBS)
        .map(|i| ((i * 13 % 7) as f32) / 3.0 - 1.0)
        .collect();
    let s = median_of(repeats.max(5), || {
        let start = Instant::now();
        let (y, tape) = net.forward_train(&params, &x, &ts, &cond, b, HORIZON)?;
        let n = y.len() as f32;
        let dy: Vec<f32> = y.iter().zip(&x).map(|(p, t)| 2.0 * (p - t) / n).collect();
        for g in &mut grads {
            g.fill(0.0);
        }
        net.backward(&params, &mut grads, tape, &dy);
        opt.update(&mut params, &grads, 1e-4);
        Ok(start.elapsed().as_secs_f64())
    })?;
    Ok(TrainTiming {
        batch: b,
        median_step_s: s,
        samples_per_s: b as f64 / s,
        gflops: 3.0 * net.flops_per_sample(HORIZON) * b as f64 / s / 1e9,
    })
}

/// Runs `vigil bench dp`: vigil's sampling with each sampler and its training step, then PyTorch's on
/// the same shapes (when `torch_python` is given), and the ratios of their medians.
///
/// # Errors
/// An unknown sampler name or invalid shape ([`PolicyError::Config`] / [`PolicyError::Nn`]), or a
/// failing PyTorch script ([`PolicyError::Core`], naming the command).
pub fn bench_dp(opts: &DpBenchOptions) -> Result<DpBenchReport> {
    let _span = tracing::debug_span!("bench_dp", batch = opts.batch).entered();
    let repeats = opts.repeats.max(1);
    let policy = bench_policy(&opts.down_dims, opts.dsed)?;
    let gflop_per_forward = policy.network().flops_per_sample(HORIZON) * opts.batch as f64 / 1e9;
    let window = vec![0.1f32; OBS_DIM * N_OBS];
    let mut rng = vigil_core::rng::seeded(0);
    let mut sampling = BTreeMap::new();
    for name in &opts.samplers {
        let sampler = parse_sampler(name)?;
        let evals = sampler.network_evaluations(policy.schedule());
        let s = median_of(repeats, || {
            let start = Instant::now();
            policy.sample_with(&window, opts.batch, sampler, &mut rng)?;
            Ok(start.elapsed().as_secs_f64())
        })?;
        sampling.insert(
            name.clone(),
            SamplingTiming {
                median_s: s,
                chunks_per_s: opts.batch as f64 / s,
                evals,
                gflops: evals as f64 * gflop_per_forward / s,
            },
        );
    }
    let train = (opts.train_batch > 0)
        .then(|| time_train_step(&policy, opts.train_batch, repeats))
        .transpose()?;
    let peak = Some(vigil_nn::peak::fma_peak(0.2, 3));
    let torch = opts
        .torch_python
        .as_deref()
        .map(|python| {
            let path = std::env::temp_dir().join(format!(
                "vigil-bench-dp-check-{}.safetensors",
                std::process::id()
            ));
            write_check_file(&policy, &path, CHECK_BATCH)?;
            let out = run_torch(python, opts, repeats, &path);
            let _ = std::fs::remove_file(&path);
            out
        })
        .transpose()?;
    let check = torch
        .as_ref()
        .map(|t| t["check"].clone())
        .filter(|c| !c.is_null());
    let mut speedup_vs_torch = BTreeMap::new();
    if let Some(t) = &torch {
        for (name, v) in &sampling {
            if let Some(ts) = t["sampling"][name]["median_s"].as_f64() {
                speedup_vs_torch.insert(format!("sampling_{name}"), ts / v.median_s);
            }
        }
        if let (Some(vt), Some(tt)) = (&train, t["train"]["median_step_s"].as_f64()) {
            speedup_vs_torch.insert("train_step".into(), tt / vt.median_step_s);
        }
    }
    Ok(DpBenchReport {
        config: DpBenchConfig {
            down_dims: opts.down_dims.clone(),
            dsed: opts.dsed,
            batch: opts.batch,
            horizon: HORIZON,
            action_dim: ACTION_DIM,
            global_cond_dim: OBS_DIM * N_OBS,
            repeats,
            threads: rayon::current_num_threads(),
        },
        params: policy.params().num_scalars(),
        gflop_per_forward,
        vigil: VigilTimings { sampling, train },
        torch,
        speedup_vs_torch,
        peak,
        check,
    })
}

fn run_torch(
    python: &std::path::Path,
    opts: &DpBenchOptions,
    repeats: usize,
    check_file: &std::path::Path,
) -> Result<serde_json::Value> {
    let threads = std::thread::available_parallelism().map_or(1, std::num::NonZero::get);
    let dims: Vec<String> = opts.down_dims.iter().map(ToString::to_string).collect();
    let args: Vec<String> = [
        ("--down-dims", dims.join(",")),
        ("--dsed", opts.dsed.to_string()),
        ("--batch", opts.batch.to_string()),
        ("--horizon", HORIZON.to_string()),
        ("--obs-dim", OBS_DIM.to_string()),
        ("--n-obs", N_OBS.to_string()),
        ("--action-dim", ACTION_DIM.to_string()),
        ("--samplers", opts.samplers.join(",")),
        ("--train-batch", opts.train_batch.to_string()),
        ("--repeats", repeats.to_string()),
        ("--threads", threads.to_string()),
        ("--check", check_file.display().to_string()),
    ]
    .into_iter()
    .flat_map(|(k, v)| [k.to_owned(), v])
    .collect();
    let script = std::path::Path::new("scripts/bench/dp_torch.py");
    Ok(vigil_core::external::python_json(python, script, &args)?)
}

impl std::fmt::Display for DpBenchReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let c = &self.config;
        writeln!(
            f,
            "U-Net {:?} ({} parameters), B = {}, {:.2} GFLOP per forward, {} threads",
            c.down_dims, self.params, c.batch, self.gflop_per_forward, c.threads
        )?;
        if let Some(p) = &self.peak {
            writeln!(
                f,
                "measured FMA peak: {:.1} GFLOP/s on 1 thread, {:.1} on {} ({} f32 lanes)",
                p.one_thread_gflops, p.all_threads_gflops, p.threads, p.lanes
            )?;
        }
        let of_peak = |gflops: f64| {
            self.peak
                .map_or(f64::NAN, |p| 100.0 * gflops / p.all_threads_gflops)
        };
        write!(
            f,
            "{:<12} {:>14} {:>12} {:>7} {:>14} {:>12} {:>9}",
            "measurement", "vigil s", "vigil GF/s", "% peak", "torch s", "torch GF/s", "speedup"
        )?;
        let null = serde_json::Value::Null;
        let torch = self.torch.as_ref().unwrap_or(&null);
        let nan = |v: &serde_json::Value| v.as_f64().unwrap_or(f64::NAN);
        for (name, v) in &self.vigil.sampling {
            let t = &torch["sampling"][name];
            let speedup = self.speedup_vs_torch.get(&format!("sampling_{name}"));
            write!(
                f,
                "\n{:<12} {:>14.4} {:>12.1} {:>7.1} {:>14.4} {:>12.1} {:>9.2}",
                name,
                v.median_s,
                v.gflops,
                of_peak(v.gflops),
                nan(&t["median_s"]),
                nan(&t["gflops"]),
                speedup.copied().unwrap_or(f64::NAN),
            )?;
        }
        if let Some(v) = &self.vigil.train {
            let t = &torch["train"];
            let speedup = self.speedup_vs_torch.get("train_step");
            write!(
                f,
                "\n{:<12} {:>14.4} {:>12.1} {:>7.1} {:>14.4} {:>12} {:>9.2}   (train step, batch {}; samples/s vigil {:.0}, torch {:.0})",
                "train",
                v.median_step_s,
                v.gflops,
                of_peak(v.gflops),
                nan(&t["median_step_s"]),
                "",
                speedup.copied().unwrap_or(f64::NAN),
                v.batch,
                v.samples_per_s,
                nan(&t["samples_per_s"]),
            )?;
        }
        if let Some(c) = &self.check {
            write!(
                f,
                "\ncheck vs PyTorch (B = {CHECK_BATCH}): output max |diff| {:.2e} (max |out| {:.2}), gradients worst relative diff {:.2e} ({})",
                nan(&c["max_abs_diff"]),
                nan(&c["max_abs"]),
                nan(&c["grad_worst_rel_diff"]),
                c["grad_worst_param"].as_str().unwrap_or("?"),
            )?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tiny(samplers: &[&str], train_batch: usize) -> DpBenchOptions {
        DpBenchOptions {
            down_dims: vec![8, 16],
            dsed: 8,
            batch: 4,
            samplers: samplers.iter().map(|s| (*s).to_owned()).collect(),
            train_batch,
            repeats: 1,
            torch_python: None,
        }
    }

    #[test]
    fn bench_dp_times_each_sampler_and_the_train_step() {
        let r = bench_dp(&tiny(&["ddim-2", "ddim-3"], 2)).unwrap();
        assert_eq!(r.vigil.sampling.len(), 2);
        assert_eq!(r.vigil.sampling["ddim-2"].evals, 2);
        assert_eq!(r.vigil.sampling["ddim-3"].evals, 3);
        assert!(
            r.vigil
                .sampling
                .values()
                .all(|t| t.median_s > 0.0 && t.gflops > 0.0)
        );
        let train = r.vigil.train.as_ref().unwrap();
        assert_eq!(train.batch, 2);
        assert!(train.median_step_s > 0.0);
        assert!(r.torch.is_none() && r.speedup_vs_torch.is_empty());
        let text = r.to_string();
        assert!(text.contains("ddim-2") && text.contains("train"), "{text}");
        assert!(
            bench_dp(&tiny(&["ddim-2"], 0))
                .unwrap()
                .vigil
                .train
                .is_none()
        );
    }

    #[test]
    fn unknown_samplers_and_missing_baselines_are_errors() {
        let err = bench_dp(&tiny(&["euler"], 0)).unwrap_err().to_string();
        assert!(err.contains("\"euler\""), "{err}");
        let mut opts = tiny(&["ddim-2"], 0);
        opts.torch_python = Some("/nonexistent/python".into());
        let err = bench_dp(&opts).unwrap_err().to_string();
        assert!(err.contains("dp_torch.py"), "{err}");
    }

    #[test]
    fn time_sampling_is_positive() {
        let policy = bench_policy(&[8, 16], 8).unwrap();
        assert!(time_sampling(&policy, 3, 2).unwrap() > 0.0);
    }
}
