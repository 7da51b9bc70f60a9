//! AdamW, the cosine learning-rate schedule with linear warm-up, and the EMA of weights, with their
//! state as plain buffers so that a checkpoint restores them exactly.

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::params::ParamSet;

/// AdamW hyperparameters (defaults: diffusion policy's lr 1e-4, betas (0.95, 0.999), eps 1e-8,
/// weight decay 1e-6).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AdamWConfig {
    /// Peak learning rate. Default 1e-4.
    #[serde(default = "default_lr")]
    pub lr: f64,
    /// First-moment decay. Default 0.95.
    #[serde(default = "default_beta1")]
    pub beta1: f64,
    /// Second-moment decay. Default 0.999.
    #[serde(default = "default_beta2")]
    pub beta2: f64,
    /// Denominator epsilon. Default 1e-8.
    #[serde(default = "default_eps")]
    pub eps: f64,
    /// Decoupled weight decay. Default 1e-6.
    #[serde(default = "default_wd")]
    pub weight_decay: f64,
}

fn default_lr() -> f64 {
    1e-4
}
fn default_beta1() -> f64 {
    0.95
}
fn default_beta2() -> f64 {
    0.999
}
fn default_eps() -> f64 {
    1e-8
}
fn default_wd() -> f64 {
    1e-6
}

impl Default for AdamWConfig {
    fn default() -> Self {
        Self {
            lr: default_lr(),
            beta1: default_beta1(),
            beta2: default_beta2(),
            eps: default_eps(),
            weight_decay: default_wd(),
        }
    }
}

/// AdamW (Loshchilov & Hutter) as PyTorch implements it.
#[derive(Debug, Clone)]
pub struct AdamW {
    /// Hyperparameters.
    pub config: AdamWConfig,
    /// Steps taken.
    pub step: u64,
    /// First moments, shaped like the parameters.
    pub m: Vec<Vec<f32>>,
    /// Second moments.
    pub v: Vec<Vec<f32>>,
}

impl AdamW {
    /// Zero moments for `params`.
    pub fn new(config: AdamWConfig, params: &ParamSet) -> Self {
        Self {
            config,
            step: 0,
            m: params.zeros_like(),
            v: params.zeros_like(),
        }
    }

    /// One update with learning rate `lr`.
    ///
    /// Elementwise (the compiler vectorises it), every tensor cut into chunks and all chunks of all
    /// tensors spread over the rayon pool in one pass (serially for small sets); each value's
    /// arithmetic is the same whatever the split.
    pub fn update(&mut self, params: &mut ParamSet, grads: &[Vec<f32>], lr: f64) {
        self.step += 1;
        let c = &self.config;
        let t = self.step as i32;
        let bc1 = 1.0 - c.beta1.powi(t);
        let bc2 = 1.0 - c.beta2.powi(t);
        let k = AdamStep {
            b1: c.beta1 as f32,
            b2: c.beta2 as f32,
            step_size: (lr / bc1) as f32,
            bc2_sqrt: bc2.sqrt() as f32,
            decay: (1.0 - lr * c.weight_decay) as f32,
            eps: c.eps as f32,
        };
        // Every tensor cut into chunks of at most PAR_CHUNK values, all chunks of all tensors in one
        // parallel pass (small tensors, e.g. biases and the first layers of an ensemble, no longer
        // run serially one after another).
        let total: usize = grads.iter().map(Vec::len).sum();
        let units: Vec<_> = params
            .values_mut()
            .zip(grads)
            .zip(self.m.iter_mut().zip(self.v.iter_mut()))
            .flat_map(|((p, g), (m, v))| {
                p.chunks_mut(PAR_CHUNK)
                    .zip(g.chunks(PAR_CHUNK))
                    .zip(m.chunks_mut(PAR_CHUNK).zip(v.chunks_mut(PAR_CHUNK)))
            })
            .collect();
        if total >= PAR_MIN {
            units
                .into_par_iter()
                .for_each(|((p, g), (m, v))| k.apply(p, g, m, v));
        } else {
            for ((p, g), (m, v)) in units {
                k.apply(p, g, m, v);
            }
        }
    }
}

/// Parameter sets with at least this many values are updated in parallel chunks of [`PAR_CHUNK`].
const PAR_MIN: usize = 1 << 15;
const PAR_CHUNK: usize = 1 << 13;

/// The constants of one AdamW step.
#[derive(Debug, Clone, Copy)]
struct AdamStep {
    b1: f32,
    b2: f32,
    step_size: f32,
    bc2_sqrt: f32,
    decay: f32,
    eps: f32,
}

impl AdamStep {
    /// One pass over a chunk, compiled for the CPU's widest vectors (chosen at run time; the same
    /// IEEE operations, so the same bits, on every path).
    fn apply(self, p: &mut [f32], g: &[f32], m: &mut [f32], v: &mut [f32]) {
        let (b1, b2) = (self.b1, self.b2);
        #[allow(clippy::inline_always)] // inlined into pulp's per-instruction-set entry points
        pulp::Arch::new().dispatch(
            #[inline(always)]
            || {
                for (((p, &g), m), v) in p.iter_mut().zip(g).zip(m.iter_mut()).zip(v.iter_mut()) {
                    *p *= self.decay;
                    *m = b1 * *m + (1.0 - b1) * g;
                    *v = b2 * *v + (1.0 - b2) * g * g;
                    let denom = v.sqrt() / self.bc2_sqrt + self.eps;
                    *p -= self.step_size * *m / denom;
                }
            },
        );
    }
}

/// Linear warm-up from 0 to the peak over `warmup_steps`, then half a cosine down to 0 at
/// `total_steps` (diffusers' `get_cosine_schedule_with_warmup`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CosineSchedule {
    /// Peak learning rate.
    pub peak_lr: f64,
    /// Warm-up steps.
    pub warmup_steps: u64,
    /// Total steps.
    pub total_steps: u64,
}

impl CosineSchedule {
    /// Learning rate at (0-based) step `step`.
    pub fn lr(&self, step: u64) -> f64 {
        if step < self.warmup_steps {
            return self.peak_lr * step as f64 / self.warmup_steps.max(1) as f64;
        }
        let progress = (step - self.warmup_steps) as f64
            / (self.total_steps.saturating_sub(self.warmup_steps)).max(1) as f64;
        self.peak_lr * 0.5 * (1.0 + (std::f64::consts::PI * progress.min(1.0)).cos())
    }
}

/// Exponential moving average of the weights with diffusion policy's warm-up:
/// `decay = clamp(1 - (1 + step)^-power, 0, max_decay)`.
#[derive(Debug, Clone)]
pub struct Ema {
    /// Warm-up power (0.75).
    pub power: f64,
    /// Upper bound of the decay (0.9999).
    pub max_decay: f64,
    /// Updates so far.
    pub step: u64,
    /// The averaged weights, shaped like the parameters.
    pub weights: Vec<Vec<f32>>,
}

impl Ema {
    /// Starts from a copy of `params`.
    pub fn new(params: &ParamSet, power: f64) -> Self {
        Self {
            power,
            max_decay: 0.9999,
            step: 0,
            weights: params.flat(),
        }
    }

    /// The decay used at the next update.
    pub fn decay(&self) -> f64 {
        (1.0 - (1.0 + self.step as f64).powf(-self.power)).clamp(0.0, self.max_decay)
    }

    /// Moves the average towards `params`.
    pub fn update(&mut self, params: &ParamSet) {
        let d = self.decay() as f32;
        for (i, w) in self.weights.iter_mut().enumerate() {
            for (a, b) in w.iter_mut().zip(params.get(i)) {
                *a = d * *a + (1.0 - d) * b;
            }
        }
        self.step += 1;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::params::{Init, Layout};

    #[test]
    fn adamw_minimises_a_quadratic_and_matches_a_hand_step() {
        let mut p = ParamSet::new();
        p.add("w".into(), vec![2], Layout::Plain, Init::Const(0.0));
        p.get_mut(0).copy_from_slice(&[3.0, -2.0]);
        let mut opt = AdamW::new(
            AdamWConfig {
                lr: 0.1,
                weight_decay: 0.0,
                ..Default::default()
            },
            &p,
        );
        // First step of Adam moves each weight by lr against its gradient's sign.
        opt.update(&mut p, &[vec![6.0, -4.0]], 0.1);
        assert!((p.get(0)[0] - 2.9).abs() < 1e-5 && (p.get(0)[1] + 1.9).abs() < 1e-5);
        for _ in 0..500 {
            let g: Vec<f32> = p.get(0).iter().map(|w| 2.0 * w).collect();
            opt.update(&mut p, &[g], 0.05);
        }
        assert!(p.get(0).iter().all(|w| w.abs() < 0.05), "{:?}", p.get(0));
    }

    #[test]
    fn cosine_schedule_warms_up_and_decays() {
        let s = CosineSchedule {
            peak_lr: 1.0,
            warmup_steps: 10,
            total_steps: 110,
        };
        assert_eq!(s.lr(0), 0.0);
        assert!((s.lr(5) - 0.5).abs() < 1e-12);
        assert!((s.lr(10) - 1.0).abs() < 1e-12);
        assert!((s.lr(60) - 0.5).abs() < 1e-12);
        assert!(s.lr(110).abs() < 1e-12);
    }

    #[test]
    fn ema_warms_up() {
        let mut p = ParamSet::new();
        p.add("w".into(), vec![1], Layout::Plain, Init::Const(0.0));
        let mut ema = Ema::new(&p, 0.75);
        assert_eq!(ema.decay(), 0.0);
        p.get_mut(0)[0] = 1.0;
        ema.update(&p);
        assert_eq!(
            ema.weights[0][0], 1.0,
            "decay 0 at the first step copies the weights"
        );
        assert!((ema.decay() - (1.0 - 2f64.powf(-0.75))).abs() < 1e-12);
    }
}
