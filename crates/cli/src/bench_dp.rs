//! `vigil bench dp`: diffusion-policy batch sampling and training throughput, against PyTorch running
//! the same network, scheduler and batch in the same run (`scripts/bench/dp_torch.py`).

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

use anyhow::{Context as _, bail};
use serde_json::{Value, json};
use vigil_nn::normalizer::RangeNormalizer;
use vigil_nn::optim::{AdamW, AdamWConfig};
use vigil_nn::scheduler::{Sampler, ScheduleConfig};
use vigil_nn::unet::{ConditionalUnet1D, UnetConfig};
use vigil_policy::diffusion::{DiffusionPolicy, DiffusionPolicyConfig};

use crate::util::print_json;

/// `vigil bench dp` options.
#[derive(Debug, clap::Args)]
pub struct DpArgs {
    /// U-Net channels per level.
    #[arg(long, default_value = "32,64,128", value_delimiter = ',')]
    down_dims: Vec<usize>,
    /// Diffusion-step embedding width.
    #[arg(long, default_value_t = 128)]
    dsed: usize,
    /// Chunks sampled per inference step.
    #[arg(long, default_value_t = 256)]
    batch: usize,
    /// Samplers to time, comma-separated (`ddpm`, `ddim-K`).
    #[arg(long, default_value = "ddpm,ddim-16,ddim-10", value_delimiter = ',')]
    samplers: Vec<String>,
    /// Minibatch of the training-step timing (0 skips it).
    #[arg(long, default_value_t = 64)]
    train_batch: usize,
    /// Timings per measurement; medians are reported.
    #[arg(long, default_value_t = 3)]
    repeats: usize,
    /// Python of the PyTorch venv (default: .venv-torch/bin/python; made by
    /// `bash scripts/bench/setup_torch.sh`).
    #[arg(long)]
    torch_python: Option<PathBuf>,
    /// Skip the PyTorch baseline.
    #[arg(long)]
    no_torch: bool,
    /// Print JSON.
    #[arg(long)]
    json: bool,
}

const HORIZON: usize = 16;
const OBS_DIM: usize = 20;
const N_OBS: usize = 2;
const ACTION_DIM: usize = 2;

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        f64::midpoint(v[n / 2 - 1], v[n / 2])
    }
}

fn policy(args: &DpArgs) -> anyhow::Result<DiffusionPolicy> {
    let mut unet = UnetConfig::new(ACTION_DIM, OBS_DIM * N_OBS);
    unet.down_dims.clone_from(&args.down_dims);
    unet.diffusion_step_embed_dim = args.dsed;
    let (_, mut params) = ConditionalUnet1D::new(&unet).map_err(anyhow::Error::msg)?;
    params.init(0);
    let identity = |d: usize| RangeNormalizer {
        scale: vec![1.0; d],
        offset: vec![0.0; d],
    };
    let config = DiffusionPolicyConfig {
        obs_key: "observation.keypoints".into(),
        action_key: "action".into(),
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
    Ok(DiffusionPolicy::new(config, params)?)
}

/// Runs `vigil bench dp`.
pub fn run(args: &DpArgs) -> anyhow::Result<ExitCode> {
    let repeats = args.repeats.max(1);
    let policy = policy(args)?;
    let net = policy.network();
    let gflop_per_forward = net.flops_per_sample(HORIZON) * args.batch as f64 / 1e9;
    let window = vec![0.1f32; OBS_DIM * N_OBS];
    let mut samplers = Vec::new();
    for name in &args.samplers {
        samplers.push((name.clone(), crate::policy::parse_sampler(name)?));
    }
    let mut vigil_sampling = serde_json::Map::new();
    let mut rng = vigil_core::rng::seeded(0);
    for (name, sampler) in &samplers {
        let evals = sampler.network_evaluations(policy.schedule());
        policy.sample_with(&window, args.batch, *sampler, &mut rng)?; // warm-up
        let times: Vec<f64> = (0..repeats)
            .map(|_| {
                let start = Instant::now();
                let _ = policy.sample_with(&window, args.batch, *sampler, &mut rng);
                start.elapsed().as_secs_f64()
            })
            .collect();
        let s = median(times);
        vigil_sampling.insert(
            name.clone(),
            json!({"median_s": s, "chunks_per_s": args.batch as f64 / s, "evals": evals, "gflops": evals as f64 * gflop_per_forward / s}),
        );
    }
    let vigil_train = if args.train_batch > 0 {
        let b = args.train_batch;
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
        let mut step = || -> anyhow::Result<f64> {
            let start = Instant::now();
            let (y, tape) = net
                .forward_train(&params, &x, &ts, &cond, b, HORIZON)
                .map_err(anyhow::Error::msg)?;
            let n = y.len() as f32;
            let dy: Vec<f32> = y.iter().zip(&x).map(|(p, t)| 2.0 * (p - t) / n).collect();
            for g in &mut grads {
                g.fill(0.0);
            }
            net.backward(&params, &mut grads, tape, &dy);
            opt.update(&mut params, &grads, 1e-4);
            Ok(start.elapsed().as_secs_f64())
        };
        step()?;
        let times = (0..repeats.max(5))
            .map(|_| step())
            .collect::<anyhow::Result<Vec<f64>>>()?;
        let s = median(times);
        Some(json!({"batch": b, "median_step_s": s, "samples_per_s": b as f64 / s}))
    } else {
        None
    };

    let torch = if args.no_torch {
        None
    } else {
        run_torch(args, repeats)?
    };
    let mut ratios = serde_json::Map::new();
    if let Some(t) = &torch {
        for (name, v) in &vigil_sampling {
            if let Some(ts) = t["sampling"][name]["median_s"].as_f64() {
                ratios.insert(
                    format!("sampling_{name}"),
                    json!(ts / v["median_s"].as_f64().unwrap_or(f64::NAN)),
                );
            }
        }
        if let (Some(vt), Some(tt)) = (&vigil_train, t["train"]["median_step_s"].as_f64()) {
            ratios.insert(
                "train_step".into(),
                json!(tt / vt["median_step_s"].as_f64().unwrap_or(f64::NAN)),
            );
        }
    }
    let threads = rayon::current_num_threads();
    let report = json!({
        "config": {"down_dims": args.down_dims, "dsed": args.dsed, "batch": args.batch, "horizon": HORIZON,
                   "action_dim": ACTION_DIM, "global_cond_dim": OBS_DIM * N_OBS, "repeats": repeats, "threads": threads},
        "params": policy.params().num_scalars(),
        "gflop_per_forward": gflop_per_forward,
        "vigil": {"sampling": vigil_sampling, "train": vigil_train},
        "torch": torch,
        "speedup_vs_torch": ratios,
    });
    if args.json {
        print_json(&report)?;
    } else {
        print_table(&report);
    }
    Ok(ExitCode::SUCCESS)
}

fn run_torch(args: &DpArgs, repeats: usize) -> anyhow::Result<Option<Value>> {
    let python = args
        .torch_python
        .clone()
        .unwrap_or_else(|| PathBuf::from(".venv-torch/bin/python"));
    if !python.exists() {
        eprintln!(
            "note: {} not found, PyTorch baseline skipped (make it with `bash scripts/bench/setup_torch.sh`)",
            python.display()
        );
        return Ok(None);
    }
    let script = PathBuf::from("scripts/bench/dp_torch.py");
    let threads = std::thread::available_parallelism().map_or(1, std::num::NonZero::get);
    let dims = args
        .down_dims
        .iter()
        .map(ToString::to_string)
        .collect::<Vec<_>>()
        .join(",");
    let out = std::process::Command::new(&python)
        .arg(&script)
        .args([
            "--down-dims",
            &dims,
            "--dsed",
            &args.dsed.to_string(),
            "--batch",
            &args.batch.to_string(),
        ])
        .args([
            "--horizon",
            &HORIZON.to_string(),
            "--obs-dim",
            &OBS_DIM.to_string(),
            "--n-obs",
            &N_OBS.to_string(),
        ])
        .args([
            "--action-dim",
            &ACTION_DIM.to_string(),
            "--samplers",
            &args.samplers.join(","),
        ])
        .args([
            "--train-batch",
            &args.train_batch.to_string(),
            "--repeats",
            &repeats.to_string(),
        ])
        .args(["--threads", &threads.to_string()])
        .output()
        .with_context(|| format!("running {} {}", python.display(), script.display()))?;
    if !out.status.success() {
        bail!(
            "{} failed ({}): {}",
            script.display(),
            out.status,
            String::from_utf8_lossy(&out.stderr)
                .lines()
                .last()
                .unwrap_or("")
        );
    }
    let text = String::from_utf8_lossy(&out.stdout);
    let line = text
        .lines()
        .rev()
        .find(|l| l.trim_start().starts_with('{'))
        .unwrap_or("");
    Ok(Some(serde_json::from_str(line).with_context(|| {
        format!("parsing the output of {}", script.display())
    })?))
}

fn print_table(report: &Value) {
    println!(
        "U-Net {} ({} parameters), B = {}, {:.2} GFLOP per forward, {} threads",
        report["config"]["down_dims"],
        report["params"],
        report["config"]["batch"],
        report["gflop_per_forward"].as_f64().unwrap_or(0.0),
        report["config"]["threads"]
    );
    println!(
        "{:<12} {:>14} {:>12} {:>14} {:>12} {:>9}",
        "measurement", "vigil s", "vigil GF/s", "torch s", "torch GF/s", "speedup"
    );
    if let Some(map) = report["vigil"]["sampling"].as_object() {
        for (name, v) in map {
            let t = &report["torch"]["sampling"][name];
            println!(
                "{:<12} {:>14.4} {:>12.1} {:>14.4} {:>12.1} {:>9.2}",
                name,
                v["median_s"].as_f64().unwrap_or(f64::NAN),
                v["gflops"].as_f64().unwrap_or(f64::NAN),
                t["median_s"].as_f64().unwrap_or(f64::NAN),
                t["gflops"].as_f64().unwrap_or(f64::NAN),
                report["speedup_vs_torch"][format!("sampling_{name}")]
                    .as_f64()
                    .unwrap_or(f64::NAN),
            );
        }
    }
    let v = &report["vigil"]["train"];
    if !v.is_null() {
        let t = &report["torch"]["train"];
        println!(
            "{:<12} {:>14.4} {:>12} {:>14.4} {:>12} {:>9.2}   (train step, batch {}; samples/s vigil {:.0}, torch {:.0})",
            "train",
            v["median_step_s"].as_f64().unwrap_or(f64::NAN),
            "",
            t["median_step_s"].as_f64().unwrap_or(f64::NAN),
            "",
            report["speedup_vs_torch"]["train_step"]
                .as_f64()
                .unwrap_or(f64::NAN),
            v["batch"],
            v["samples_per_s"].as_f64().unwrap_or(f64::NAN),
            t["samples_per_s"].as_f64().unwrap_or(f64::NAN),
        );
    }
}
