//! The 1-D temporal convolutional U-Net of diffusion policy (`ConditionalUnet1D`).
//!
//! The noisy action chunk `[B, T, A]` is convolved along time with channels `A -> down_dims[0] -> ...`,
//! downsampled by two at every level but the last, and upsampled back with skip connections. Every
//! residual block is FiLM-conditioned (per-channel scale and bias) on the concatenation of a sinusoidal
//! embedding of the diffusion step and a global conditioning vector (the flattened observation window).
//!
//! Parameter names follow the PyTorch module tree of the reference implementation
//! (`diffusion_step_encoder.1.weight`, `down_modules.0.0.blocks.0.block.0.weight`, ...), so a vigil
//! checkpoint loads into a PyTorch `ConditionalUnet1D` with `strict=True` and back.

use candle_core::{D, DType, Device, Module, Result, Tensor};
use candle_nn::{
    Conv1d, Conv1dConfig, ConvTranspose1d, ConvTranspose1dConfig, GroupNorm, Linear, VarBuilder,
};
use serde::{Deserialize, Serialize};

/// Shape of a [`ConditionalUnet1D`].
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct UnetConfig {
    /// Action dimension `A` (input and output channels).
    pub input_dim: usize,
    /// Length of the global conditioning vector (e.g. `n_obs * obs_dim`).
    pub global_cond_dim: usize,
    /// Channels per level. Default `[64, 128, 256]`.
    #[serde(default = "default_down_dims")]
    pub down_dims: Vec<usize>,
    /// Temporal kernel size of the convolutions. Default 5.
    #[serde(default = "default_kernel_size")]
    pub kernel_size: usize,
    /// GroupNorm groups. Default 8.
    #[serde(default = "default_n_groups")]
    pub n_groups: usize,
    /// Width of the diffusion-step embedding. Default 128.
    #[serde(default = "default_step_embed_dim")]
    pub diffusion_step_embed_dim: usize,
    /// FiLM with a learned scale as well as a bias (the reference's `cond_predict_scale`). Default true.
    #[serde(default = "default_true")]
    pub cond_predict_scale: bool,
}

fn default_down_dims() -> Vec<usize> {
    vec![64, 128, 256]
}
fn default_kernel_size() -> usize {
    5
}
fn default_n_groups() -> usize {
    8
}
fn default_step_embed_dim() -> usize {
    128
}
fn default_true() -> bool {
    true
}

impl UnetConfig {
    /// The default shape for the given action and conditioning sizes.
    pub fn new(input_dim: usize, global_cond_dim: usize) -> Self {
        Self {
            input_dim,
            global_cond_dim,
            down_dims: default_down_dims(),
            kernel_size: default_kernel_size(),
            n_groups: default_n_groups(),
            diffusion_step_embed_dim: default_step_embed_dim(),
            cond_predict_scale: true,
        }
    }

    /// Checks that the shape can be built; returns a description of the first problem.
    pub fn check(&self) -> std::result::Result<(), String> {
        if self.input_dim == 0 || self.global_cond_dim == 0 {
            return Err(format!(
                "input_dim ({}) and global_cond_dim ({}) must be positive",
                self.input_dim, self.global_cond_dim
            ));
        }
        if self.down_dims.is_empty() {
            return Err("down_dims must not be empty".into());
        }
        if self.kernel_size % 2 == 0 {
            return Err(format!("kernel_size must be odd, got {}", self.kernel_size));
        }
        if self.diffusion_step_embed_dim < 4 || self.diffusion_step_embed_dim % 2 != 0 {
            return Err(format!(
                "diffusion_step_embed_dim must be even and >= 4, got {}",
                self.diffusion_step_embed_dim
            ));
        }
        for &d in &self.down_dims {
            if self.n_groups == 0 || d % self.n_groups != 0 {
                return Err(format!(
                    "every down_dims entry must be a multiple of n_groups ({}), got {d}",
                    self.n_groups
                ));
            }
        }
        Ok(())
    }

    /// The chunk length must be divisible by `2^(levels - 1)`.
    pub fn horizon_multiple(&self) -> usize {
        1 << (self.down_dims.len() - 1)
    }

    /// Multiply-accumulate count of one forward pass for one sample of length `horizon`, times two
    /// (floating-point operations of the convolutions and linear layers; norms and activations excluded).
    pub fn flops_per_sample(&self, horizon: usize) -> f64 {
        let k = self.kernel_size as f64;
        let dsed = self.diffusion_step_embed_dim as f64;
        let cond_dim = dsed + self.global_cond_dim as f64;
        let mut flops = 2.0 * (dsed * dsed * 4.0 + dsed * 4.0 * dsed);
        let film =
            |out: f64| 2.0 * cond_dim * out * if self.cond_predict_scale { 2.0 } else { 1.0 };
        let res = |cin: f64, cout: f64, t: f64| {
            let mut f = 2.0 * t * (cin * cout * k + cout * cout * k) + film(cout);
            if cin != cout {
                f += 2.0 * t * cin * cout;
            }
            f
        };
        let mut dims = vec![self.input_dim];
        dims.extend(&self.down_dims);
        let levels = self.down_dims.len();
        let mut t = horizon as f64;
        let mut skip_t = Vec::new();
        for i in 0..levels {
            let (cin, cout) = (dims[i] as f64, dims[i + 1] as f64);
            flops += res(cin, cout, t) + res(cout, cout, t);
            skip_t.push(t);
            if i + 1 < levels {
                flops += 2.0 * (t / 2.0) * cout * cout * 3.0;
                t /= 2.0;
            }
        }
        let mid = *self.down_dims.last().expect("checked") as f64;
        flops += 2.0 * res(mid, mid, t);
        for i in (1..levels).rev() {
            let (cin, cout) = (dims[i] as f64, dims[i + 1] as f64);
            flops += res(cout * 2.0, cin, t) + res(cin, cin, t);
            flops += 2.0 * t * cin * cin * 4.0;
            t *= 2.0;
        }
        let start = self.down_dims[0] as f64;
        flops += 2.0 * t * start * start * k + 2.0 * t * start * self.input_dim as f64;
        flops
    }
}

/// Mish, `x * tanh(softplus(x))`, with a softplus that stays finite (and differentiable) for large `x`.
pub fn mish(x: &Tensor) -> Result<Tensor> {
    // softplus(x) = max(x, 0) + log(1 + exp(-|x|))
    let softplus = (x.relu()? + (x.abs()?.neg()?.exp()? + 1.0)?.log()?)?;
    x * softplus.tanh()?
}

/// `Conv1d -> GroupNorm -> Mish` (the reference's `Conv1dBlock`, parameters under `block.0` / `block.1`).
#[derive(Debug, Clone)]
struct Conv1dBlock {
    conv: Conv1d,
    norm: GroupNorm,
}

impl Conv1dBlock {
    fn new(cin: usize, cout: usize, k: usize, groups: usize, vb: &VarBuilder) -> Result<Self> {
        let vb = vb.pp("block");
        let cfg = Conv1dConfig {
            padding: k / 2,
            ..Default::default()
        };
        Ok(Self {
            conv: candle_nn::conv1d(cin, cout, k, cfg, vb.pp("0"))?,
            norm: candle_nn::group_norm(groups, cout, 1e-5, vb.pp("1"))?,
        })
    }

    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        mish(&self.norm.forward(&self.conv.forward(x)?)?)
    }
}

/// Two conv blocks with FiLM conditioning between them and a residual connection.
#[derive(Debug, Clone)]
struct ResidualBlock {
    block0: Conv1dBlock,
    block1: Conv1dBlock,
    cond_encoder: Linear,
    residual_conv: Option<Conv1d>,
    out_channels: usize,
    predict_scale: bool,
}

impl ResidualBlock {
    fn new(
        cin: usize,
        cout: usize,
        cond_dim: usize,
        cfg: &UnetConfig,
        vb: &VarBuilder,
    ) -> Result<Self> {
        let (k, g) = (cfg.kernel_size, cfg.n_groups);
        let film_channels = if cfg.cond_predict_scale {
            cout * 2
        } else {
            cout
        };
        let residual_conv = if cin == cout {
            None
        } else {
            Some(candle_nn::conv1d(
                cin,
                cout,
                1,
                Conv1dConfig::default(),
                vb.pp("residual_conv"),
            )?)
        };
        Ok(Self {
            block0: Conv1dBlock::new(cin, cout, k, g, &vb.pp("blocks.0"))?,
            block1: Conv1dBlock::new(cout, cout, k, g, &vb.pp("blocks.1"))?,
            cond_encoder: candle_nn::linear(cond_dim, film_channels, vb.pp("cond_encoder.1"))?,
            residual_conv,
            out_channels: cout,
            predict_scale: cfg.cond_predict_scale,
        })
    }

    /// `x`: `[B, C_in, T]`, `cond_act`: `mish(cond)` `[B, cond_dim]` -> `[B, C_out, T]`.
    fn forward(&self, x: &Tensor, cond_act: &Tensor) -> Result<Tensor> {
        let out = self.block0.forward(x)?;
        let embed = self.cond_encoder.forward(cond_act)?;
        let b = embed.dim(0)?;
        let out = if self.predict_scale {
            let embed = embed.reshape((b, 2, self.out_channels, 1))?;
            let scale = embed.narrow(1, 0, 1)?.squeeze(1)?;
            let bias = embed.narrow(1, 1, 1)?.squeeze(1)?;
            out.broadcast_mul(&scale)?.broadcast_add(&bias)?
        } else {
            out.broadcast_add(&embed.reshape((b, self.out_channels, 1))?)?
        };
        let out = self.block1.forward(&out)?;
        let residual = match &self.residual_conv {
            Some(conv) => conv.forward(x)?,
            None => x.clone(),
        };
        out + residual
    }
}

/// One level of the encoder or decoder: two residual blocks and an optional resampling convolution.
#[derive(Debug, Clone)]
struct Level<R> {
    res0: ResidualBlock,
    res1: ResidualBlock,
    resample: Option<R>,
}

/// The conditional 1-D U-Net noise predictor.
#[derive(Debug, Clone)]
pub struct ConditionalUnet1D {
    config: UnetConfig,
    step_linear0: Linear,
    step_linear1: Linear,
    step_freqs: Tensor,
    down: Vec<Level<Conv1d>>,
    mid: Vec<ResidualBlock>,
    up: Vec<Level<ConvTranspose1d>>,
    final_block: Conv1dBlock,
    final_conv: Conv1d,
}

impl ConditionalUnet1D {
    /// Builds the network, creating or loading its parameters through `vb`.
    ///
    /// # Errors
    /// A candle error if a parameter has the wrong shape (when loading) or the config is invalid.
    pub fn new(config: &UnetConfig, vb: &VarBuilder) -> Result<Self> {
        config.check().map_err(candle_core::Error::msg)?;
        let dsed = config.diffusion_step_embed_dim;
        let cond_dim = dsed + config.global_cond_dim;
        let step_linear0 = candle_nn::linear(dsed, dsed * 4, vb.pp("diffusion_step_encoder.1"))?;
        let step_linear1 = candle_nn::linear(dsed * 4, dsed, vb.pp("diffusion_step_encoder.3"))?;
        let half = dsed / 2;
        let scale = (10_000f64).ln() / (half as f64 - 1.0);
        let freqs: Vec<f32> = (0..half)
            .map(|i| (-(i as f64) * scale).exp() as f32)
            .collect();
        let step_freqs = Tensor::from_vec(freqs, (1, half), vb.device())?;

        let mut dims = vec![config.input_dim];
        dims.extend(&config.down_dims);
        let levels = config.down_dims.len();
        let mut down = Vec::with_capacity(levels);
        for i in 0..levels {
            let (cin, cout) = (dims[i], dims[i + 1]);
            let vb = vb.pp(format!("down_modules.{i}"));
            let resample = if i + 1 < levels {
                let cfg = Conv1dConfig {
                    padding: 1,
                    stride: 2,
                    ..Default::default()
                };
                Some(candle_nn::conv1d(cout, cout, 3, cfg, vb.pp("2.conv"))?)
            } else {
                None
            };
            down.push(Level {
                res0: ResidualBlock::new(cin, cout, cond_dim, config, &vb.pp("0"))?,
                res1: ResidualBlock::new(cout, cout, cond_dim, config, &vb.pp("1"))?,
                resample,
            });
        }
        let mid_dim = dims[levels];
        let mid = (0..2)
            .map(|i| {
                ResidualBlock::new(
                    mid_dim,
                    mid_dim,
                    cond_dim,
                    config,
                    &vb.pp(format!("mid_modules.{i}")),
                )
            })
            .collect::<Result<Vec<_>>>()?;
        let mut up = Vec::with_capacity(levels - 1);
        for (j, i) in (1..levels).rev().enumerate() {
            let (cin, cout) = (dims[i], dims[i + 1]);
            let vb = vb.pp(format!("up_modules.{j}"));
            let cfg = ConvTranspose1dConfig {
                padding: 1,
                stride: 2,
                ..Default::default()
            };
            up.push(Level {
                res0: ResidualBlock::new(cout * 2, cin, cond_dim, config, &vb.pp("0"))?,
                res1: ResidualBlock::new(cin, cin, cond_dim, config, &vb.pp("1"))?,
                resample: Some(candle_nn::conv_transpose1d(
                    cin,
                    cin,
                    4,
                    cfg,
                    vb.pp("2.conv"),
                )?),
            });
        }
        let start = config.down_dims[0];
        let final_block = Conv1dBlock::new(
            start,
            start,
            config.kernel_size,
            config.n_groups,
            &vb.pp("final_conv.0"),
        )?;
        let final_conv = candle_nn::conv1d(
            start,
            config.input_dim,
            1,
            Conv1dConfig::default(),
            vb.pp("final_conv.1"),
        )?;
        Ok(Self {
            config: config.clone(),
            step_linear0,
            step_linear1,
            step_freqs,
            down,
            mid,
            up,
            final_block,
            final_conv,
        })
    }

    /// The network's shape.
    pub fn config(&self) -> &UnetConfig {
        &self.config
    }

    /// The conditioning vector `mish(cat[step_embedding(t), global_cond])` `[B, cond_dim]`, shared by
    /// every residual block (each applies its own FiLM layer to it). `timesteps`: `[B]` f32.
    ///
    /// # Errors
    /// A candle error on shape mismatches.
    pub fn condition(&self, timesteps: &Tensor, global_cond: &Tensor) -> Result<Tensor> {
        let t = timesteps.unsqueeze(1)?.broadcast_mul(&self.step_freqs)?; // [B, half]
        let emb = Tensor::cat(&[t.sin()?, t.cos()?], 1)?;
        let emb = self
            .step_linear1
            .forward(&mish(&self.step_linear0.forward(&emb)?)?)?;
        mish(&Tensor::cat(&[emb, global_cond.clone()], D::Minus1)?)
    }

    /// Predicts the noise of `sample` (`[B, T, A]`) at diffusion steps `timesteps` (`[B]`, f32) given
    /// `global_cond` (`[B, C]`). Returns `[B, T, A]`.
    ///
    /// # Errors
    /// A candle error on shape mismatches (e.g. `T` not a multiple of [`UnetConfig::horizon_multiple`]).
    pub fn forward(
        &self,
        sample: &Tensor,
        timesteps: &Tensor,
        global_cond: &Tensor,
    ) -> Result<Tensor> {
        let cond = self.condition(timesteps, global_cond)?;
        self.forward_with_condition(sample, &cond)
    }

    /// [`Self::forward`] with a precomputed [`Self::condition`].
    ///
    /// # Errors
    /// A candle error on shape mismatches.
    pub fn forward_with_condition(&self, sample: &Tensor, cond: &Tensor) -> Result<Tensor> {
        let mut x = sample.transpose(1, 2)?.contiguous()?; // [B, A, T]
        let mut skips = Vec::with_capacity(self.down.len());
        for level in &self.down {
            x = level.res0.forward(&x, cond)?;
            x = level.res1.forward(&x, cond)?;
            skips.push(x.clone());
            if let Some(conv) = &level.resample {
                x = conv.forward(&x)?;
            }
        }
        for block in &self.mid {
            x = block.forward(&x, cond)?;
        }
        // The deepest skip is concatenated first, as in the reference (which pops from the end; its
        // last down level is not downsampled, so the deepest skip has the mid resolution).
        for level in &self.up {
            let skip = skips.pop().expect("one skip per down level");
            x = Tensor::cat(&[&x, &skip], 1)?;
            x = level.res0.forward(&x, cond)?;
            x = level.res1.forward(&x, cond)?;
            if let Some(conv) = &level.resample {
                x = conv.forward(&x)?;
            }
        }
        let x = self.final_conv.forward(&self.final_block.forward(&x)?)?;
        x.transpose(1, 2)?.contiguous()
    }
}

/// Re-initialises every parameter of a freshly built model from `seed`, with PyTorch's default
/// initialisation (weights and biases `U(-1/sqrt(fan_in), 1/sqrt(fan_in))`, GroupNorm weight 1 and
/// bias 0), so that initial weights are deterministic (candle's own initialisers are not seeded).
///
/// Parameters are visited in name order; each draws from its own stream derived from the seed.
///
/// # Errors
/// A candle error if a tensor cannot be set.
pub fn init_torch_default(varmap: &candle_nn::VarMap, seed: u64) -> Result<()> {
    use rand::Rng as _;
    let data = varmap.data().lock().expect("varmap lock");
    let mut names: Vec<&String> = data.keys().collect();
    names.sort();
    for (index, name) in names.iter().enumerate() {
        let var = &data[*name];
        let shape = var.dims().to_vec();
        let n: usize = shape.iter().product();
        let values: Vec<f32> = if is_norm_param(name, &shape) {
            let v = if name.ends_with(".weight") { 1.0 } else { 0.0 };
            vec![v; n]
        } else {
            let fan_in = fan_in_of(name, &data)?;
            let bound = 1.0 / (fan_in as f64).sqrt();
            let mut rng = vigil_core::rng::seeded(vigil_core::rng::derive_seed(seed, index as u64));
            (0..n)
                .map(|_| rng.random_range(-bound..bound) as f32)
                .collect()
        };
        var.set(&Tensor::from_vec(values, shape, var.device())?.to_dtype(var.dtype())?)?;
    }
    Ok(())
}

/// GroupNorm parameters live at `...block.1.{weight,bias}` and are 1-D.
fn is_norm_param(name: &str, shape: &[usize]) -> bool {
    shape.len() == 1 && (name.contains(".block.1."))
}

fn fan_in_of(
    name: &str,
    data: &std::collections::HashMap<String, candle_core::Var>,
) -> Result<usize> {
    let weight_name = match name.strip_suffix(".bias") {
        Some(prefix) => format!("{prefix}.weight"),
        None => name.to_string(),
    };
    let weight = data
        .get(&weight_name)
        .ok_or_else(|| candle_core::Error::msg(format!("no weight {weight_name} for {name}")))?;
    let dims = weight.dims();
    // Linear [out, in]; Conv1d [out, in, k]; ConvTranspose1d [in, out, k] (PyTorch computes its fan-in
    // from dimension 1 too).
    Ok(dims[1..].iter().product())
}

/// A fresh model with deterministic initial weights; returns the model and the `VarMap` holding them.
///
/// # Errors
/// A candle error if the config is invalid.
pub fn new_initialised(
    config: &UnetConfig,
    seed: u64,
    device: &Device,
) -> Result<(ConditionalUnet1D, candle_nn::VarMap)> {
    let varmap = candle_nn::VarMap::new();
    let vb = VarBuilder::from_varmap(&varmap, DType::F32, device);
    let model = ConditionalUnet1D::new(config, &vb)?;
    init_torch_default(&varmap, seed)?;
    Ok((model, varmap))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tiny() -> UnetConfig {
        UnetConfig {
            input_dim: 2,
            global_cond_dim: 6,
            down_dims: vec![8, 16],
            kernel_size: 3,
            n_groups: 4,
            diffusion_step_embed_dim: 8,
            cond_predict_scale: true,
        }
    }

    #[test]
    fn forward_keeps_the_chunk_shape_and_names_follow_the_reference() {
        let (model, varmap) = new_initialised(&tiny(), 0, &Device::Cpu).unwrap();
        let x = Tensor::zeros((3, 8, 2), DType::F32, &Device::Cpu).unwrap();
        let t = Tensor::new(&[0f32, 5.0, 99.0], &Device::Cpu).unwrap();
        let c = Tensor::ones((3, 6), DType::F32, &Device::Cpu).unwrap();
        let y = model.forward(&x, &t, &c).unwrap();
        assert_eq!(y.dims(), &[3, 8, 2]);
        let data = varmap.data().lock().unwrap();
        for name in [
            "diffusion_step_encoder.1.weight",
            "diffusion_step_encoder.3.bias",
            "down_modules.0.0.blocks.0.block.0.weight",
            "down_modules.0.0.blocks.1.block.1.bias",
            "down_modules.0.0.cond_encoder.1.weight",
            "down_modules.0.0.residual_conv.weight",
            "down_modules.0.2.conv.weight",
            "mid_modules.1.blocks.0.block.0.bias",
            "up_modules.0.0.residual_conv.weight",
            "up_modules.0.2.conv.weight",
            "final_conv.0.block.0.weight",
            "final_conv.1.weight",
        ] {
            assert!(data.contains_key(name), "missing {name}");
        }
        assert!(!data.contains_key("down_modules.1.2.conv.weight"));
        assert_eq!(
            data["up_modules.0.0.blocks.0.block.0.weight"].dims(),
            &[8, 32, 3]
        );
    }

    #[test]
    fn initialisation_is_seeded() {
        let get = |seed| {
            let (_, varmap) = new_initialised(&tiny(), seed, &Device::Cpu).unwrap();
            let data = varmap.data().lock().unwrap();
            data["mid_modules.0.cond_encoder.1.weight"]
                .flatten_all()
                .unwrap()
                .to_vec1::<f32>()
                .unwrap()
        };
        assert_eq!(get(1), get(1));
        assert_ne!(get(1), get(2));
        let w = get(1);
        let bound = 1.0 / (8f32 + 6.0).sqrt();
        assert!(w.iter().all(|v| v.abs() <= bound));
    }

    #[test]
    fn mish_matches_its_definition_and_stays_finite() {
        let x = Tensor::new(&[-100f32, -1.0, 0.0, 2.0, 100.0], &Device::Cpu).unwrap();
        let y = mish(&x).unwrap().to_vec1::<f32>().unwrap();
        for (xi, yi) in [-100f32, -1.0, 0.0, 2.0, 100.0].iter().zip(&y) {
            let expected = xi * (xi.exp().ln_1p()).tanh();
            let expected = if expected.is_finite() { expected } else { *xi };
            assert!((yi - expected).abs() < 1e-5, "{xi}: {yi} vs {expected}");
        }
    }

    #[test]
    fn bad_configs_are_rejected_with_the_value() {
        let mut c = tiny();
        c.down_dims = vec![8, 10];
        assert!(c.check().unwrap_err().contains("10"));
        let mut c = tiny();
        c.kernel_size = 4;
        assert!(c.check().unwrap_err().contains('4'));
    }
}
