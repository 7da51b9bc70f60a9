//! DDPM noise schedule, forward noising, and the DDPM and DDIM reverse steps (epsilon prediction).
//!
//! The formulas are those of the DDPM paper (Ho et al. 2020) and DDIM (Song et al. 2021) as the
//! reference diffusion policy uses them through `diffusers`: `squaredcos_cap_v2` betas, `fixed_small`
//! posterior variance, optional clipping of the predicted clean sample to `[-1, 1]`, DDIM with
//! `eta = 0`, "leading" timestep spacing and `alpha_bar = 1` after the last step.

use serde::{Deserialize, Serialize};

/// How the betas are spaced over the training steps.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum BetaSchedule {
    /// The cosine schedule of Nichol & Dhariwal, betas capped at 0.999 (`squaredcos_cap_v2`).
    SquaredcosCapV2,
    /// Betas linear from `beta_start` to `beta_end`.
    Linear,
}

/// The noise schedule. Defaults: 100 steps, `squaredcos_cap_v2`, clipping on.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ScheduleConfig {
    /// Number of diffusion steps the model is trained on. Default 100.
    #[serde(default = "default_train_steps")]
    pub num_train_timesteps: usize,
    /// Beta spacing. Default `squaredcos_cap_v2`.
    #[serde(default = "default_beta_schedule")]
    pub beta_schedule: BetaSchedule,
    /// First beta of the linear schedule. Default 1e-4.
    #[serde(default = "default_beta_start")]
    pub beta_start: f64,
    /// Last beta of the linear schedule. Default 0.02.
    #[serde(default = "default_beta_end")]
    pub beta_end: f64,
    /// Clip the predicted clean sample to `[-1, 1]` at every reverse step. Default true.
    #[serde(default = "default_clip")]
    pub clip_sample: bool,
}

fn default_train_steps() -> usize {
    100
}
fn default_beta_schedule() -> BetaSchedule {
    BetaSchedule::SquaredcosCapV2
}
fn default_beta_start() -> f64 {
    1e-4
}
fn default_beta_end() -> f64 {
    0.02
}
fn default_clip() -> bool {
    true
}

impl Default for ScheduleConfig {
    fn default() -> Self {
        Self {
            num_train_timesteps: default_train_steps(),
            beta_schedule: default_beta_schedule(),
            beta_start: default_beta_start(),
            beta_end: default_beta_end(),
            clip_sample: default_clip(),
        }
    }
}

/// The reverse process used at inference.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum Sampler {
    /// Ancestral DDPM over every training step (stochastic).
    Ddpm,
    /// Deterministic DDIM (`eta = 0`) over `steps` evenly spaced ("leading") timesteps.
    Ddim {
        /// Number of denoising steps.
        steps: usize,
    },
}

impl Sampler {
    /// Parses `ddpm` or `ddim-K` / `ddimK`.
    pub fn parse(text: &str) -> Option<Self> {
        let t = text.trim().to_ascii_lowercase();
        if t == "ddpm" {
            return Some(Self::Ddpm);
        }
        let rest = t.strip_prefix("ddim")?;
        let rest = rest.strip_prefix('-').unwrap_or(rest);
        let steps: usize = rest.parse().ok()?;
        (steps > 0).then_some(Self::Ddim { steps })
    }

    /// Number of network evaluations per sample.
    pub fn network_evaluations(self, schedule: &NoiseSchedule) -> usize {
        match self {
            Self::Ddpm => schedule.len(),
            Self::Ddim { steps } => steps.min(schedule.len()),
        }
    }
}

impl std::fmt::Display for Sampler {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Ddpm => write!(f, "ddpm"),
            Self::Ddim { steps } => write!(f, "ddim-{steps}"),
        }
    }
}

/// The precomputed schedule (`f64` internally; applied to `f32` data).
#[derive(Debug, Clone)]
pub struct NoiseSchedule {
    config: ScheduleConfig,
    betas: Vec<f64>,
    alphas_cumprod: Vec<f64>,
}

/// One reverse step's coefficients: `x_prev = a * x_t + b * eps + sigma * z`, with the clean-sample
/// estimate `x0 = (x_t - sqrt(1 - abar_t) eps) / sqrt(abar_t)` optionally clipped in between (then the
/// step is `x_prev = c0 * x0 + c_t * x_t + sigma * z` for DDPM, `sqrt(abar_prev) x0 + sqrt(1 - abar_prev)
/// eps` for DDIM).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepCoefficients {
    /// The timestep being denoised.
    pub t: usize,
    /// `1 / sqrt(abar_t)`.
    pub inv_sqrt_abar: f64,
    /// `sqrt(1 - abar_t) / sqrt(abar_t)`.
    pub eps_to_x0: f64,
    /// Coefficient of the (clipped) `x0` estimate.
    pub coef_x0: f64,
    /// Coefficient of `x_t` (DDPM) or 0 (DDIM).
    pub coef_xt: f64,
    /// Coefficient of `eps` (DDIM: `sqrt(1 - abar_prev)`; DDPM: 0).
    pub coef_eps: f64,
    /// Standard deviation of the added noise (0 for DDIM and the last DDPM step).
    pub sigma: f64,
}

impl NoiseSchedule {
    /// Precomputes the schedule.
    ///
    /// # Panics
    /// Never for a config with `num_train_timesteps >= 1`; callers validate it first.
    pub fn new(config: &ScheduleConfig) -> Self {
        let n = config.num_train_timesteps.max(1);
        let betas: Vec<f64> = match config.beta_schedule {
            BetaSchedule::SquaredcosCapV2 => {
                let alpha_bar = |t: f64| {
                    ((t + 0.008) / 1.008 * std::f64::consts::FRAC_PI_2)
                        .cos()
                        .powi(2)
                };
                (0..n)
                    .map(|i| {
                        let (t1, t2) = (i as f64 / n as f64, (i + 1) as f64 / n as f64);
                        (1.0 - alpha_bar(t2) / alpha_bar(t1)).min(0.999)
                    })
                    .collect()
            }
            BetaSchedule::Linear => (0..n)
                .map(|i| {
                    let f = if n == 1 {
                        0.0
                    } else {
                        i as f64 / (n - 1) as f64
                    };
                    config.beta_start + f * (config.beta_end - config.beta_start)
                })
                .collect(),
        };
        let mut alphas_cumprod = Vec::with_capacity(n);
        let mut acc = 1.0;
        for b in &betas {
            acc *= 1.0 - b;
            alphas_cumprod.push(acc);
        }
        Self {
            config: config.clone(),
            betas,
            alphas_cumprod,
        }
    }

    /// Number of training timesteps.
    pub fn len(&self) -> usize {
        self.betas.len()
    }

    /// Never true (a schedule has at least one step).
    pub fn is_empty(&self) -> bool {
        self.betas.is_empty()
    }

    /// The config it was built from.
    pub fn config(&self) -> &ScheduleConfig {
        &self.config
    }

    /// `abar_t`.
    pub fn alpha_bar(&self, t: usize) -> f64 {
        self.alphas_cumprod[t]
    }

    /// `beta_t`.
    pub fn beta(&self, t: usize) -> f64 {
        self.betas[t]
    }

    /// Forward noising coefficients `(sqrt(abar_t), sqrt(1 - abar_t))`: `x_t = a x0 + b eps`.
    pub fn noising(&self, t: usize) -> (f64, f64) {
        let abar = self.alphas_cumprod[t];
        (abar.sqrt(), (1.0 - abar).sqrt())
    }

    /// The timesteps a sampler visits, from the noisiest.
    pub fn timesteps(&self, sampler: Sampler) -> Vec<usize> {
        let n = self.len();
        match sampler {
            Sampler::Ddpm => (0..n).rev().collect(),
            Sampler::Ddim { steps } => {
                let steps = steps.clamp(1, n);
                let ratio = n / steps;
                (0..steps).rev().map(|i| i * ratio).collect()
            }
        }
    }

    /// The timesteps visited when denoising from depth `start` (inclusive) with `sampler`: the sampler's
    /// timesteps that are `<= start` (used by partial noising and reconstruction).
    pub fn timesteps_from(&self, sampler: Sampler, start: usize) -> Vec<usize> {
        self.timesteps(sampler)
            .into_iter()
            .filter(|&t| t <= start)
            .collect()
    }

    /// The coefficients of the reverse step at timestep `t` for `sampler`.
    pub fn step_coefficients(&self, sampler: Sampler, t: usize) -> StepCoefficients {
        let abar_t = self.alphas_cumprod[t];
        let inv_sqrt_abar = 1.0 / abar_t.sqrt();
        let eps_to_x0 = (1.0 - abar_t).sqrt() * inv_sqrt_abar;
        match sampler {
            Sampler::Ddpm => {
                let abar_prev = if t > 0 {
                    self.alphas_cumprod[t - 1]
                } else {
                    1.0
                };
                let beta_t = self.betas[t];
                let alpha_t = 1.0 - beta_t;
                let coef_x0 = abar_prev.sqrt() * beta_t / (1.0 - abar_t);
                let coef_xt = alpha_t.sqrt() * (1.0 - abar_prev) / (1.0 - abar_t);
                let sigma = if t > 0 {
                    ((1.0 - abar_prev) / (1.0 - abar_t) * beta_t)
                        .max(1e-20)
                        .sqrt()
                } else {
                    0.0
                };
                StepCoefficients {
                    t,
                    inv_sqrt_abar,
                    eps_to_x0,
                    coef_x0,
                    coef_xt,
                    coef_eps: 0.0,
                    sigma,
                }
            }
            Sampler::Ddim { steps } => {
                let ratio = self.len() / steps.clamp(1, self.len());
                let abar_prev = if t >= ratio {
                    self.alphas_cumprod[t - ratio]
                } else {
                    1.0
                };
                StepCoefficients {
                    t,
                    inv_sqrt_abar,
                    eps_to_x0,
                    coef_x0: abar_prev.sqrt(),
                    coef_xt: 0.0,
                    coef_eps: (1.0 - abar_prev).sqrt(),
                    sigma: 0.0,
                }
            }
        }
    }

    /// Applies one reverse step in place to flat `f32` data: `x` is `x_t` on entry and `x_prev` on exit;
    /// `eps` is the predicted noise and `noise` standard normal draws (read only when `sigma > 0`).
    pub fn step_in_place(
        &self,
        c: &StepCoefficients,
        x: &mut [f32],
        eps: &[f32],
        noise: Option<&[f32]>,
    ) {
        let clip = self.config.clip_sample;
        let (inv, e2x, cx0, cxt, ceps) = (
            c.inv_sqrt_abar as f32,
            c.eps_to_x0 as f32,
            c.coef_x0 as f32,
            c.coef_xt as f32,
            c.coef_eps as f32,
        );
        let sigma = c.sigma as f32;
        for i in 0..x.len() {
            let xt = x[i];
            let e = eps[i];
            let mut x0 = xt * inv - e * e2x;
            if clip {
                x0 = x0.clamp(-1.0, 1.0);
            }
            let mut prev = cx0 * x0 + cxt * xt + ceps * e;
            if sigma > 0.0
                && let Some(z) = noise
            {
                prev += sigma * z[i];
            }
            x[i] = prev;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cosine_schedule_matches_known_values() {
        let s = NoiseSchedule::new(&ScheduleConfig::default());
        assert_eq!(s.len(), 100);
        // Values of diffusers' squaredcos_cap_v2 with 100 steps (computed from the closed form).
        let ab = |t: f64| {
            ((t + 0.008) / 1.008 * std::f64::consts::FRAC_PI_2)
                .cos()
                .powi(2)
        };
        assert!((s.beta(0) - (1.0 - ab(0.01) / ab(0.0))).abs() < 1e-15);
        assert!(
            (s.beta(99) - 0.999).abs() < 1e-12,
            "last beta is capped: {}",
            s.beta(99)
        );
        assert!(s.alpha_bar(0) > 0.999 && s.alpha_bar(99) < 1e-4);
        for t in 1..100 {
            assert!(s.alpha_bar(t) < s.alpha_bar(t - 1));
        }
    }

    #[test]
    fn ddim_timesteps_are_leading_and_reach_zero() {
        let s = NoiseSchedule::new(&ScheduleConfig::default());
        assert_eq!(
            s.timesteps(Sampler::Ddim { steps: 10 }),
            vec![90, 80, 70, 60, 50, 40, 30, 20, 10, 0]
        );
        assert_eq!(s.timesteps(Sampler::Ddim { steps: 16 })[0], 90);
        assert_eq!(s.timesteps(Sampler::Ddpm).len(), 100);
        assert_eq!(
            s.timesteps_from(Sampler::Ddim { steps: 10 }, 25),
            vec![20, 10, 0]
        );
    }

    #[test]
    fn the_exact_noise_denoises_to_the_clean_sample() {
        // With the true eps, one DDIM step to abar_prev = 1 recovers x0; a DDPM step's mean is the
        // posterior mean, which for the true eps equals its closed form.
        let s = NoiseSchedule::new(&ScheduleConfig::default());
        let x0 = [0.3f32, -0.7, 0.9];
        let eps = [0.5f32, -1.2, 0.1];
        for t in [0usize, 5, 50, 99] {
            let (a, b) = s.noising(t);
            let mut x: Vec<f32> = x0
                .iter()
                .zip(&eps)
                .map(|(x, e)| a as f32 * x + b as f32 * e)
                .collect();
            let c = s.step_coefficients(Sampler::Ddim { steps: 100 }, t);
            s.step_in_place(&c, &mut x, &eps, None);
            let (ap, bp) = if t == 0 { (1.0, 0.0) } else { s.noising(t - 1) };
            for i in 0..3 {
                let expected = ap as f32 * x0[i] + bp as f32 * eps[i];
                assert!(
                    (x[i] - expected).abs() < 1e-4,
                    "t={t}: {} vs {expected}",
                    x[i]
                );
            }
        }
    }

    #[test]
    fn sampler_names_parse() {
        assert_eq!(Sampler::parse("ddpm"), Some(Sampler::Ddpm));
        assert_eq!(Sampler::parse("ddim-16"), Some(Sampler::Ddim { steps: 16 }));
        assert_eq!(Sampler::parse("DDIM10"), Some(Sampler::Ddim { steps: 10 }));
        assert_eq!(Sampler::parse("ddim-0"), None);
        assert_eq!(Sampler::parse("euler"), None);
        assert_eq!(Sampler::Ddim { steps: 8 }.to_string(), "ddim-8");
    }
}
