//! Throughput of [`Mlp`] on the skill library's networks, for `vigil bench skills`, and the check file
//! that `scripts/bench/mlp_torch.py --check` compares against PyTorch.
//!
//! A [`Case`] is one network, batch and measurement: inference (one [`Mlp::forward`] over the batch)
//! or a training step (zeroed gradients, [`Mlp::forward_cached`], the loss gradient, [`Mlp::backward`]
//! and an Adam update). [`skill_cases`] are the four of issue 14, on the networks and batches given in
//! [`SkillNets`] (`vigil bench skills` passes the skill library's: the 8-head Q-ensemble
//! `[100 -> 256 -> 256 -> 1]` and the dynamics MLP `[100 -> 256 -> 256 -> 48]` at their training
//! batches): each network at the CEM batch (10,000 candidates) and its training step (BCE on the
//! logits for Q, MSE for the dynamics). The same cases, as JSON, drive the PyTorch script.

use std::path::Path;
use std::time::Instant;

use serde::{Deserialize, Serialize};

use super::{Mlp, MlpCache, MlpConfig};
use crate::Result;
use crate::optim::{AdamW, AdamWConfig};

/// What a case measures.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Measure {
    /// One forward pass over the batch.
    Infer,
    /// One training step with binary cross-entropy on the logits (targets 0 / 1), Adam.
    TrainBce,
    /// One training step with the mean squared error, Adam.
    TrainMse,
}

/// One benchmarked network, batch and measurement.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Case {
    /// Name in the report (`q_infer`, ...).
    pub name: String,
    /// The network.
    pub config: MlpConfig,
    /// Rows per call.
    pub batch: usize,
    /// What is timed.
    pub measure: Measure,
    /// Calls (forwards or training steps) per timing; the time reported is per call.
    pub iters: usize,
    /// Adam's learning rate (training cases).
    pub lr: f64,
}

impl Case {
    /// FLOP of one call: `2 x` the multiply-accumulates of the forward, `3 x` that for a training step
    /// (the backward's two products per layer; the input gradient of the first layer is not computed).
    pub fn gflop_per_call(&self) -> f64 {
        let forward = 2.0 * (self.config.macs_per_sample() * self.batch) as f64;
        let factor = if self.measure == Measure::Infer {
            1.0
        } else {
            // Backward: the weight gradient of every layer and the input gradient of all but the first.
            let w = self.config.widths();
            let first = (w[0] * w[1] * self.config.heads) as f64;
            let all = self.config.macs_per_sample() as f64;
            1.0 + 1.0 + (all - first) / all
        };
        forward * factor / 1e9
    }
}

/// The networks and training batches [`skill_cases`] benchmarks.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SkillNets {
    /// The Q-ensemble.
    pub q: MlpConfig,
    /// Its training batch.
    pub q_batch: usize,
    /// The dynamics MLP.
    pub dynamics: MlpConfig,
    /// Its training batch.
    pub dynamics_batch: usize,
}

/// The four cases of issue 14, section 4 on `nets` (see the [module docs](self)); inference at
/// 10,000 rows.
pub fn skill_cases(nets: &SkillNets) -> Vec<Case> {
    let q = nets.q.clone();
    let dynamics = nets.dynamics.clone();
    vec![
        Case {
            name: "q_infer".into(),
            config: q.clone(),
            batch: 10_000,
            measure: Measure::Infer,
            iters: 3,
            lr: 0.0,
        },
        Case {
            name: "q_train".into(),
            config: q,
            batch: nets.q_batch,
            measure: Measure::TrainBce,
            iters: 50,
            lr: 1e-4,
        },
        Case {
            name: "dynamics_infer".into(),
            config: dynamics.clone(),
            batch: 10_000,
            measure: Measure::Infer,
            iters: 5,
            lr: 0.0,
        },
        Case {
            name: "dynamics_train".into(),
            config: dynamics,
            batch: nets.dynamics_batch,
            measure: Measure::TrainMse,
            iters: 30,
            lr: 5e-4,
        },
    ]
}

/// A timing of one case.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Timing {
    /// Median seconds per call over the timings.
    pub median_s: f64,
    /// Rows per second (`batch / median_s`).
    pub rows_per_s: f64,
    /// GFLOP/s ([`Case::gflop_per_call`] over `median_s`).
    pub gflops: f64,
}

/// Deterministic inputs in `[-1, 1)`.
pub fn inputs(n: usize, seed: u64) -> Vec<f32> {
    use rand::Rng as _;
    let mut rng = vigil_core::rng::seeded(seed);
    (0..n).map(|_| rng.random_range(-1.0f32..1.0)).collect()
}

/// Times `case` (seeded weights and inputs): `repeats` timings of `case.iters` calls after one
/// untimed timing, the median per call.
///
/// # Errors
/// An invalid config ([`crate::NnError::InvalidConfig`]).
pub fn time_case(case: &Case, repeats: usize) -> Result<Timing> {
    let mut mlp = Mlp::new(case.config.clone(), 0)?;
    let b = case.batch;
    let x = inputs(b * case.config.input_dim, 1);
    let iters = case.iters.max(1);
    let mut times = Vec::new();
    if case.measure == Measure::Infer {
        let mut out = vec![0.0; case.config.heads * b * case.config.output_dim];
        for r in 0..=repeats.max(1) {
            let start = Instant::now();
            for _ in 0..iters {
                mlp.forward_into(&x, b, &mut out)?;
            }
            if r > 0 {
                times.push(start.elapsed().as_secs_f64() / iters as f64);
            }
        }
    } else {
        let n_out = case.config.heads * b * case.config.output_dim;
        let target: Vec<f32> = if case.measure == Measure::TrainBce {
            // Binary rewards, the same for every head: [B, 1] broadcast over [H, B, out].
            inputs(b * case.config.output_dim, 2)
                .iter()
                .map(|&v| f32::from(u8::from(v > 0.0)))
                .collect()
        } else {
            inputs(b * case.config.output_dim, 2)
        };
        let config = AdamWConfig {
            lr: case.lr,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
            weight_decay: 0.0,
        };
        let mut opt = AdamW::new(config, mlp.params());
        let mut grads = mlp.params().zeros_like();
        let mut cache = MlpCache::new();
        let mut grad_out = vec![0.0; n_out];
        let per_head = target.len();
        let scale = 1.0 / n_out as f32;
        for r in 0..=repeats.max(1) {
            let start = Instant::now();
            for _ in 0..iters {
                for g in &mut grads {
                    g.fill(0.0);
                }
                let out = mlp.forward_cached(&x, b, &mut cache)?;
                for (i, (g, z)) in grad_out.iter_mut().zip(&out).enumerate() {
                    let t = target[i % per_head];
                    *g = if case.measure == Measure::TrainBce {
                        // d/dz mean(BCE(sigmoid(z), t)) = (sigmoid(z) - t) / N
                        (1.0 / (1.0 + (-z).exp()) - t) * scale
                    } else {
                        2.0 * (z - t) * scale
                    };
                }
                mlp.backward(&cache, &grad_out, &mut grads, None)?;
                opt.update(mlp.params_mut(), &grads, case.lr);
            }
            if r > 0 {
                times.push(start.elapsed().as_secs_f64() / iters as f64);
            }
        }
    }
    let median_s = vigil_core::stats::median(&mut times).unwrap_or(f64::NAN);
    Ok(Timing {
        median_s,
        rows_per_s: b as f64 / median_s,
        gflops: case.gflop_per_call() / median_s,
    })
}

/// Writes a check file for `scripts/bench/mlp_torch.py --check`: `mlp`'s weights under their PyTorch
/// names, `input.x` `[B, in]` and `input.grad_out` `[H, B, out]` (seeded), and vigil's
/// `expected.output` `[H, B, out]`, `expected.grad_input` `[B, in]` and `expected.grad.<name>` (each
/// parameter's gradient, PyTorch layout) for the loss `sum(grad_out * output)`; the config as JSON
/// in the metadata (`mlp_config`).
///
/// # Errors
/// [`crate::NnError::Io`] naming the path.
pub fn write_check_file(mlp: &Mlp, path: &Path, batch: usize, seed: u64) -> Result<()> {
    let c = mlp.config();
    let x = inputs(batch * c.input_dim, seed);
    let grad_out = inputs(c.heads * batch * c.output_dim, seed + 1);
    let mut cache = MlpCache::new();
    let out = mlp.forward_cached(&x, batch, &mut cache)?;
    let mut grads = mlp.params().zeros_like();
    let mut gx = vec![0.0; x.len()];
    mlp.backward(&cache, &grad_out, &mut grads, Some(&mut gx))?;
    let mut tensors = mlp.params().torch_tensors("");
    let mut grad_set = mlp.params().clone();
    grad_set.set_flat(&grads)?;
    tensors.extend(grad_set.torch_tensors("expected.grad."));
    let hbo = vec![c.heads, batch, c.output_dim];
    tensors.push(("input.x".into(), vec![batch, c.input_dim], x));
    tensors.push(("input.grad_out".into(), hbo.clone(), grad_out));
    tensors.push(("expected.output".into(), hbo, out));
    tensors.push(("expected.grad_input".into(), vec![batch, c.input_dim], gx));
    let meta = std::collections::HashMap::from([("mlp_config".to_owned(), super::config_json(c))]);
    crate::params::write_safetensors(path, &tensors, Some(meta))
}

/// The check files `vigil bench skills` has PyTorch compare: the Q-ensemble and the dynamics MLP of
/// `nets` (batch 64) and a 3-head network with three hidden layers of odd widths (batch 300, two row
/// blocks), written into `dir`.
///
/// # Errors
/// [`crate::NnError::Io`] naming the path.
pub fn write_check_files(dir: &Path, nets: &SkillNets) -> Result<Vec<std::path::PathBuf>> {
    let odd = MlpConfig {
        input_dim: 13,
        hidden: vec![31, 64, 17],
        output_dim: 5,
        heads: 3,
    };
    let nets = [
        ("q_ensemble", nets.q.clone(), 64),
        ("dynamics", nets.dynamics.clone(), 64),
        ("odd_3_heads", odd, 300),
    ];
    let mut paths = Vec::new();
    for (i, (name, config, batch)) in nets.into_iter().enumerate() {
        let mlp = Mlp::new(config, 100 + i as u64)?;
        let path = dir.join(format!("check_{name}.safetensors"));
        write_check_file(&mlp, &path, batch, 7 + i as u64)?;
        paths.push(path);
    }
    Ok(paths)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn nets() -> SkillNets {
        SkillNets {
            q: MlpConfig {
                heads: 8,
                ..MlpConfig::new(100, 1)
            },
            q_batch: 256,
            dynamics: MlpConfig::new(100, 48),
            dynamics_batch: 512,
        }
    }

    #[test]
    fn cases_time_and_check_files_hold_what_the_script_reads() {
        let mut cases = skill_cases(&nets());
        assert_eq!(cases.len(), 4);
        assert_eq!(cases[0].config.heads, 8);
        for c in &mut cases {
            c.batch = 8;
            c.iters = 1;
            let t = time_case(c, 1).unwrap();
            assert!(t.median_s > 0.0 && t.gflops > 0.0, "{}", c.name);
        }
        let dir = tempfile::tempdir().unwrap();
        let paths = write_check_files(dir.path(), &nets()).unwrap();
        let (t, meta) = crate::params::read_safetensors(&paths[2]).unwrap();
        assert_eq!(t["input.x"].0, [300, 13]);
        assert_eq!(t["expected.output"].0, [3, 300, 5]);
        assert_eq!(t["expected.grad.heads.2.net.6.weight"].0, [5, 17]);
        assert_eq!(t["heads.2.net.6.weight"].0, [5, 17]);
        assert!(meta["mlp_config"].contains("[31, 64, 17]"));
    }
}
