//! Training a diffusion policy on a demonstration dataset, resumable from its last checkpoint.
//!
//! Step `s` draws its minibatch, timesteps and noise from `seeded(derive_seed(seed, s))`, so a run
//! killed and resumed from a checkpoint continues exactly as if it had not stopped.
//!
//! Output directory:
//! - `policy.json`, `model.safetensors`: the EMA weights and config, loadable by
//!   [`DiffusionPolicy::load`](crate::diffusion::DiffusionPolicy::load) (written at every checkpoint);
//! - `train_state.safetensors`: raw weights, AdamW moments and the EMA (prefixes `param.`, `adam_m.`,
//!   `adam_v.`, `ema.`), with the step counters in its metadata;
//! - `train_config.json`: the resolved training config; `loss.csv`: step, loss, learning rate.

use std::collections::HashMap;
use std::fmt::Write as _;
use std::io::Write as _;
use std::path::{Path, PathBuf};

use rand::Rng as _;
use rand_distr::StandardNormal;
use serde::{Deserialize, Serialize};
use vigil_core::rng::{derive_seed, seeded};
use vigil_nn::normalizer::RangeNormalizer;
use vigil_nn::optim::{AdamW, AdamWConfig, CosineSchedule, Ema};
use vigil_nn::params::{ParamSet, read_safetensors, write_safetensors};
use vigil_nn::scheduler::{NoiseSchedule, Sampler, ScheduleConfig};
use vigil_nn::unet::{ConditionalUnet1D, UnetConfig};

use crate::PolicyError;
use crate::diffusion::{DiffusionPolicyConfig, save_policy};

/// Training settings (saved as `train_config.json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainConfig {
    /// Dataset column of the observation. Default `observation.keypoints`.
    pub obs_key: String,
    /// Dataset column of the action. Default `action`.
    pub action_key: String,
    /// Gradient steps. Default 40 000.
    pub steps: u64,
    /// Minibatch size. Default 64.
    pub batch_size: usize,
    /// Seed of the initial weights and of every minibatch.
    pub seed: u64,
    /// Chunk length. Default 16.
    pub horizon: usize,
    /// Observation window. Default 2.
    pub n_obs_steps: usize,
    /// Executed actions per inference step. Default 8.
    pub n_action_steps: usize,
    /// U-Net channels per level. Default `[32, 64, 128]`.
    pub down_dims: Vec<usize>,
    /// Diffusion-step embedding width. Default 128.
    pub diffusion_step_embed_dim: usize,
    /// Noise schedule.
    pub schedule: ScheduleConfig,
    /// Inference sampler stored in the policy. Default `ddim-10`.
    pub sampler: Sampler,
    /// Optimiser.
    pub optimizer: AdamWConfig,
    /// Linear warm-up steps of the cosine schedule. Default 500.
    pub warmup_steps: u64,
    /// EMA warm-up power. Default 0.75.
    pub ema_power: f64,
    /// Steps between checkpoints. Default 1000.
    pub checkpoint_every: u64,
}

impl Default for TrainConfig {
    fn default() -> Self {
        Self {
            obs_key: vigil_data::columns::OBSERVATION_KEYPOINTS.into(),
            action_key: vigil_data::columns::ACTION.into(),
            steps: 40_000,
            batch_size: 64,
            seed: 0,
            horizon: 16,
            n_obs_steps: 2,
            n_action_steps: 8,
            down_dims: vec![32, 64, 128],
            diffusion_step_embed_dim: 128,
            schedule: ScheduleConfig::default(),
            sampler: Sampler::Ddim { steps: 10 },
            optimizer: AdamWConfig::default(),
            warmup_steps: 500,
            ema_power: 0.75,
            checkpoint_every: 1000,
        }
    }
}

/// Demonstrations in memory: per episode, observations `[T, obs_dim]` and actions `[T, action_dim]`.
#[derive(Debug, Clone)]
pub struct Demonstrations {
    /// Observation dimension.
    pub obs_dim: usize,
    /// Action dimension.
    pub action_dim: usize,
    /// Per-episode observations.
    pub obs: Vec<Vec<f32>>,
    /// Per-episode actions.
    pub actions: Vec<Vec<f32>>,
}

impl Demonstrations {
    /// Reads two columns of every episode of a dataset.
    ///
    /// # Errors
    /// [`PolicyError::Data`] naming the dataset, episode and column.
    pub fn load(dir: &Path, obs_key: &str, action_key: &str) -> Result<Self, PolicyError> {
        let ds = vigil_data::Dataset::open(dir)?;
        let dim = |key: &str| -> Result<usize, PolicyError> {
            let f = ds
                .info()
                .features
                .get(key)
                .ok_or_else(|| PolicyError::Dataset {
                    path: dir.to_path_buf(),
                    message: format!("no feature {key:?} in meta/info.json"),
                })?;
            Ok(f.shape.iter().product())
        };
        let (obs_dim, action_dim) = (dim(obs_key)?, dim(action_key)?);
        let mut obs = Vec::new();
        let mut actions = Vec::new();
        for i in 0..ds.num_episodes() {
            let ep = ds.read_episode(i)?;
            obs.push(ep.f32_column(obs_key)?.to_vec());
            actions.push(ep.f32_column(action_key)?.to_vec());
        }
        if obs.is_empty() {
            return Err(PolicyError::Dataset {
                path: dir.to_path_buf(),
                message: "the dataset has no episodes".into(),
            });
        }
        Ok(Self {
            obs_dim,
            action_dim,
            obs,
            actions,
        })
    }

    /// Number of frames.
    pub fn frames(&self) -> usize {
        self.obs.iter().map(|o| o.len() / self.obs_dim).sum()
    }
}

/// The training windows: `(episode, start)` over [`vigil_core::attribution::training_windows`] (the
/// reference's padding: up to `n_obs - 1` steps before an episode and `n_action - 1` after, filled
/// with the first / last frame).
fn windows(demos: &Demonstrations, layout: &vigil_core::SampleLayout) -> Vec<(usize, i64)> {
    let mut out = Vec::new();
    for (e, o) in demos.obs.iter().enumerate() {
        let len = o.len() / demos.obs_dim;
        out.extend(vigil_core::attribution::training_windows(len, layout).map(|s| (e, s)));
    }
    out
}

/// What [`train`] reports at each logged step.
#[derive(Debug, Clone, Copy)]
pub struct Progress {
    /// Steps done.
    pub step: u64,
    /// Total steps.
    pub total: u64,
    /// Minibatch loss of this step.
    pub loss: f32,
    /// Learning rate of this step.
    pub lr: f64,
}

/// The outcome of a training run.
#[derive(Debug, Clone)]
pub struct TrainReport {
    /// The step training started from (0, or the resumed checkpoint's).
    pub resumed_from: u64,
    /// Steps done.
    pub steps: u64,
    /// Mean loss of the last 100 steps.
    pub final_loss: f32,
    /// Output directory.
    pub out: PathBuf,
    /// Stopped early by the callback (no checkpoint written for the last steps).
    pub stopped: bool,
}

struct State {
    params: ParamSet,
    opt: AdamW,
    ema: Ema,
}

const STATE_FILE: &str = "train_state.safetensors";
const TRAIN_CONFIG_FILE: &str = "train_config.json";
const LOSS_FILE: &str = "loss.csv";

/// Trains (or resumes training of) a diffusion policy on `data` into `out`.
///
/// If `out` holds a checkpoint of the same config, training resumes from it; a different config is an
/// error ([`PolicyError::ResumeMismatch`]) unless `overwrite`. `on_step` is called after every step;
/// returning `false` stops at once without writing a checkpoint (as a kill would), which is how the
/// tests prove that resuming is exact.
///
/// # Errors
/// Data, config and I/O errors, each naming the file and value.
pub fn train(
    data: &Path,
    out: &Path,
    cfg: &TrainConfig,
    overwrite: bool,
    mut on_step: impl FnMut(&Progress) -> bool,
) -> Result<TrainReport, PolicyError> {
    let demos = Demonstrations::load(data, &cfg.obs_key, &cfg.action_key)?;
    let all_obs: Vec<f32> = demos.obs.concat();
    let all_act: Vec<f32> = demos.actions.concat();
    let obs_norm = RangeNormalizer::fit(&all_obs, demos.obs_dim);
    let act_norm = RangeNormalizer::fit(&all_act, demos.action_dim);
    let mut unet = UnetConfig::new(demos.action_dim, demos.obs_dim * cfg.n_obs_steps);
    unet.down_dims.clone_from(&cfg.down_dims);
    unet.diffusion_step_embed_dim = cfg.diffusion_step_embed_dim;
    let policy_config = DiffusionPolicyConfig {
        obs_key: cfg.obs_key.clone(),
        action_key: cfg.action_key.clone(),
        obs_dim: demos.obs_dim,
        action_dim: demos.action_dim,
        horizon: cfg.horizon,
        n_obs_steps: cfg.n_obs_steps,
        n_action_steps: cfg.n_action_steps,
        unet: unet.clone(),
        schedule: cfg.schedule.clone(),
        sampler: cfg.sampler,
        obs_normalizer: obs_norm.clone(),
        action_normalizer: act_norm.clone(),
    };
    policy_config.check()?;
    if cfg.batch_size == 0 || cfg.steps == 0 {
        return Err(PolicyError::Config(format!(
            "batch_size ({}) and steps ({}) must be positive",
            cfg.batch_size, cfg.steps
        )));
    }
    let (net, mut fresh) = ConditionalUnet1D::new(&unet)?;
    std::fs::create_dir_all(out).map_err(|source| PolicyError::Io {
        path: out.to_path_buf(),
        source,
    })?;

    // Resume or start.
    let cfg_path = out.join(TRAIN_CONFIG_FILE);
    let state_path = out.join(STATE_FILE);
    let cfg_text = serde_json::to_string_pretty(cfg).expect("config serialises");
    let mut state = None;
    if state_path.exists() && !overwrite {
        let saved = std::fs::read_to_string(&cfg_path).map_err(|source| PolicyError::Io {
            path: cfg_path.clone(),
            source,
        })?;
        let saved_cfg: TrainConfig =
            serde_json::from_str(&saved).map_err(|e| PolicyError::Parse {
                path: cfg_path.clone(),
                message: e.to_string(),
            })?;
        if &saved_cfg != cfg {
            return Err(PolicyError::ResumeMismatch {
                path: cfg_path,
                message: describe_difference(&saved_cfg, cfg),
            });
        }
        state = Some(load_state(&state_path, &fresh, cfg)?);
    }
    let resumed_from = state.as_ref().map_or(0, |s| s.opt.step);
    let mut state = if let Some(s) = state {
        s
    } else {
        fresh.init(cfg.seed);
        let opt = AdamW::new(cfg.optimizer.clone(), &fresh);
        let ema = Ema::new(&fresh, cfg.ema_power);
        vigil_nn::write_atomic(&cfg_path, cfg_text.as_bytes())?;
        let _ = std::fs::remove_file(out.join(LOSS_FILE));
        State {
            params: fresh,
            opt,
            ema,
        }
    };

    let schedule = NoiseSchedule::new(&cfg.schedule);
    let lr_schedule = CosineSchedule {
        peak_lr: cfg.optimizer.lr,
        warmup_steps: cfg.warmup_steps,
        total_steps: cfg.steps,
    };
    let layout = vigil_core::SampleLayout {
        obs_key: cfg.obs_key.clone(),
        action_key: cfg.action_key.clone(),
        obs_dim: demos.obs_dim,
        action_dim: demos.action_dim,
        n_obs_steps: cfg.n_obs_steps,
        horizon: cfg.horizon,
        n_action_steps: cfg.n_action_steps,
    };
    let wins = windows(&demos, &layout);
    let (b, h, a, od, no) = (
        cfg.batch_size,
        cfg.horizon,
        demos.action_dim,
        demos.obs_dim,
        cfg.n_obs_steps,
    );
    let mut losses: Vec<(u64, f32, f64)> = Vec::new();
    let mut recent: Vec<f32> = Vec::new();
    let mut grads = state.params.zeros_like();
    for step in resumed_from..cfg.steps {
        let mut rng = seeded(derive_seed(cfg.seed, step));
        let mut x0 = Vec::with_capacity(b * h * a);
        let mut cond = Vec::with_capacity(b * no * od);
        for _ in 0..b {
            let (e, s) = wins[rng.random_range(0..wins.len())];
            vigil_core::attribution::gather_window(
                &demos.obs[e],
                &demos.actions[e],
                s,
                &layout,
                &mut cond,
                &mut x0,
            );
        }
        obs_norm.normalize(&mut cond);
        act_norm.normalize(&mut x0);
        let mut ts = Vec::with_capacity(b);
        let mut eps = Vec::with_capacity(x0.len());
        let mut noisy = Vec::with_capacity(x0.len());
        for i in 0..b {
            let t = rng.random_range(0..schedule.len());
            ts.push(t as f32);
            let (sa, sb) = schedule.noising(t);
            for v in &x0[i * h * a..(i + 1) * h * a] {
                let e: f32 = rng.sample(StandardNormal);
                eps.push(e);
                noisy.push(sa as f32 * v + sb as f32 * e);
            }
        }
        let (pred, tape) = net.forward_train(&state.params, &noisy, &ts, &cond, b, h)?;
        let n = pred.len() as f32;
        let mut loss = 0f32;
        let dy: Vec<f32> = pred
            .iter()
            .zip(&eps)
            .map(|(p, e)| {
                let d = p - e;
                loss += d * d;
                2.0 * d / n
            })
            .collect();
        loss /= n;
        if !loss.is_finite() {
            return Err(PolicyError::Diverged { step, loss });
        }
        for g in &mut grads {
            g.fill(0.0);
        }
        net.backward(&state.params, &mut grads, tape, &dy);
        let lr = lr_schedule.lr(step);
        state.opt.update(&mut state.params, &grads, lr);
        state.ema.update(&state.params);
        losses.push((step, loss, lr));
        recent.push(loss);
        if recent.len() > 100 {
            recent.remove(0);
        }
        let go_on = on_step(&Progress {
            step: step + 1,
            total: cfg.steps,
            loss,
            lr,
        });
        if !go_on {
            return Ok(TrainReport {
                resumed_from,
                steps: step + 1,
                final_loss: recent.iter().sum::<f32>() / recent.len().max(1) as f32,
                out: out.to_path_buf(),
                stopped: true,
            });
        }
        let done = step + 1 == cfg.steps;
        if (step + 1) % cfg.checkpoint_every == 0 || done {
            append_losses(&out.join(LOSS_FILE), &losses)?;
            losses.clear();
            let mut ema_params = state.params.clone();
            ema_params.set_flat(&state.ema.weights)?;
            save_policy(out, &policy_config, &ema_params)?;
            save_state(&state_path, &state)?;
        }
    }
    Ok(TrainReport {
        resumed_from,
        steps: cfg.steps,
        final_loss: recent.iter().sum::<f32>() / recent.len().max(1) as f32,
        out: out.to_path_buf(),
        stopped: false,
    })
}

fn describe_difference(saved: &TrainConfig, now: &TrainConfig) -> String {
    let a = serde_json::to_value(saved).expect("serialises");
    let b = serde_json::to_value(now).expect("serialises");
    let (Some(a), Some(b)) = (a.as_object(), b.as_object()) else {
        return "configs differ".into();
    };
    let diffs: Vec<String> = a
        .iter()
        .filter(|(k, v)| b.get(*k) != Some(v))
        .map(|(k, v)| {
            format!(
                "{k}: checkpoint has {v}, requested {}",
                b.get(k).cloned().unwrap_or_default()
            )
        })
        .collect();
    diffs.join("; ")
}

fn append_losses(path: &Path, rows: &[(u64, f32, f64)]) -> Result<(), PolicyError> {
    let io = |source| PolicyError::Io {
        path: path.to_path_buf(),
        source,
    };
    let new = !path.exists();
    let mut f = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(path)
        .map_err(io)?;
    let mut text = String::new();
    if new {
        text.push_str("step,loss,lr\n");
    }
    for (s, l, lr) in rows {
        let _ = writeln!(text, "{},{l},{lr}", s + 1);
    }
    f.write_all(text.as_bytes()).map_err(io)
}

fn save_state(path: &Path, state: &State) -> Result<(), PolicyError> {
    let mut tensors = state.params.torch_tensors("param.");
    let mut as_set = state.params.clone();
    for (prefix, values) in [
        ("adam_m.", &state.opt.m),
        ("adam_v.", &state.opt.v),
        ("ema.", &state.ema.weights),
    ] {
        as_set.set_flat(values)?;
        tensors.extend(as_set.torch_tensors(prefix));
    }
    let meta = HashMap::from([
        ("adam_step".to_string(), state.opt.step.to_string()),
        ("ema_step".to_string(), state.ema.step.to_string()),
    ]);
    write_safetensors(path, &tensors, Some(meta))?;
    Ok(())
}

fn load_state(path: &Path, template: &ParamSet, cfg: &TrainConfig) -> Result<State, PolicyError> {
    let (tensors, meta) = read_safetensors(path)?;
    let load = |prefix: &str| -> Result<ParamSet, PolicyError> {
        let mut p = template.clone();
        p.load_from(&tensors, prefix, path)?;
        Ok(p)
    };
    let params = load("param.")?;
    let m = load("adam_m.")?.flat();
    let v = load("adam_v.")?.flat();
    let ema_w = load("ema.")?.flat();
    let counter = |key: &str| -> Result<u64, PolicyError> {
        meta.get(key)
            .and_then(|s| s.parse().ok())
            .ok_or_else(|| PolicyError::Parse {
                path: path.to_path_buf(),
                message: format!("metadata {key:?} missing or not a number"),
            })
    };
    let mut opt = AdamW::new(cfg.optimizer.clone(), &params);
    opt.step = counter("adam_step")?;
    opt.m = m;
    opt.v = v;
    let mut ema = Ema::new(&params, cfg.ema_power);
    ema.step = counter("ema_step")?;
    ema.weights = ema_w;
    Ok(State { params, opt, ema })
}

/// Plots a training run's `loss.csv` (step, loss, lr) as a log-scale curve into `png`: the per-step
/// loss and its `window`-step moving mean (at most 2,000 points each).
///
/// # Errors
/// [`PolicyError::Io`] when the CSV cannot be read, [`PolicyError::Report`] when the plot cannot be
/// drawn or written.
pub fn write_loss_plot(csv: &Path, png: &Path, window: usize) -> Result<(), PolicyError> {
    let text = std::fs::read_to_string(csv).map_err(|source| PolicyError::Io {
        path: csv.to_path_buf(),
        source,
    })?;
    let rows = parse_loss_csv(&text);
    let smooth = moving_mean(&rows, window.max(1));
    let stride = (rows.len() / 2000).max(1);
    let plot = vigil_report::LinePlot {
        title: "diffusion policy training loss (epsilon MSE)".into(),
        x_label: "step".into(),
        y_label: "loss".into(),
        log_y: true,
        series: vec![
            vigil_report::Series {
                label: "minibatch".into(),
                points: rows.iter().step_by(stride).copied().collect(),
                band: Vec::new(),
            },
            vigil_report::Series {
                label: format!("{window}-step mean"),
                points: smooth.iter().step_by(stride).copied().collect(),
                band: Vec::new(),
            },
        ],
    };
    plot.write_png(png, 900, 500)?;
    Ok(())
}

/// `(step, loss)` of every parseable row of a `loss.csv` (after its header).
fn parse_loss_csv(text: &str) -> Vec<(f64, f64)> {
    text.lines()
        .skip(1)
        .filter_map(|l| {
            let mut it = l.split(',');
            Some((it.next()?.parse().ok()?, it.next()?.parse().ok()?))
        })
        .collect()
}

/// The trailing `window`-row mean of the losses (fewer rows at the start).
fn moving_mean(rows: &[(f64, f64)], window: usize) -> Vec<(f64, f64)> {
    let mut smooth = Vec::with_capacity(rows.len());
    let mut sum = 0.0;
    for (i, (x, y)) in rows.iter().enumerate() {
        sum += y;
        if i >= window {
            sum -= rows[i - window].1;
        }
        smooth.push((*x, sum / (i + 1).min(window) as f64));
    }
    smooth
}

#[cfg(test)]
mod loss_plot_tests {
    use super::*;

    #[test]
    fn the_loss_csv_is_parsed_and_smoothed() {
        let rows = parse_loss_csv("step,loss,lr\n1,4.0,0.1\n2,2.0,0.1\nbad\n3,0.0,0.1\n");
        assert_eq!(rows, [(1.0, 4.0), (2.0, 2.0), (3.0, 0.0)]);
        assert_eq!(moving_mean(&rows, 2), [(1.0, 4.0), (2.0, 3.0), (3.0, 1.0)]);
    }

    #[test]
    fn the_plot_is_written_and_a_missing_csv_is_named() {
        let dir = tempfile::tempdir().unwrap();
        let csv = dir.path().join("loss.csv");
        let text: String = std::iter::once("step,loss,lr\n".to_owned())
            .chain((1..=50).map(|s| format!("{s},{},0.001\n", 1.0 / f64::from(s))))
            .collect();
        std::fs::write(&csv, text).unwrap();
        let png = dir.path().join("loss.png");
        write_loss_plot(&csv, &png, 10).unwrap();
        assert!(std::fs::metadata(&png).unwrap().len() > 0);
        let err = write_loss_plot(&dir.path().join("none.csv"), &png, 10).unwrap_err();
        assert!(err.to_string().contains("none.csv"), "{err}");
    }
}
