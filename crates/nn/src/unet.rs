//! The 1-D temporal convolutional U-Net of diffusion policy (`ConditionalUnet1D`), with a
//! hand-written forward and backward pass.
//!
//! The noisy action chunk `[B, T, A]` is convolved along time with channels `A -> down_dims[0] -> ...`,
//! downsampled by two at every level but the last, and upsampled back with skip connections. Every
//! residual block (conv -> GroupNorm -> Mish, FiLM, conv -> GroupNorm -> Mish, plus a residual) is
//! conditioned on `mish(cat[step_embedding(t), global_cond])`, where the step embedding is a sinusoidal
//! embedding passed through `Linear -> Mish -> Linear`, and `global_cond` is the flattened observation
//! window.
//!
//! Parameter names and on-disk layouts follow the PyTorch module tree of the reference implementation
//! (`diffusion_step_encoder.1.weight`, `down_modules.0.0.blocks.0.block.0.weight`, ...), so a vigil
//! checkpoint loads into a PyTorch `ConditionalUnet1D` with `strict=True`.
//!
//! Why hand-written: with candle 0.11 on this CPU the same network ran at 3.5-9 GFLOP/s (its conv1d
//! runs one small matrix product per sample, and conv-transpose has no backward), against PyTorch's
//! 45-65 GFLOP/s. Here every convolution is one channels-last im2col product over all `B * T`
//! positions of a part of the batch, and GroupNorm -> Mish -> FiLM one fused pass
//! ([`crate::fused`]).
//!
//! Threads: [`ConditionalUnet1D::forward`], [`ConditionalUnet1D::forward_train`] and
//! [`ConditionalUnet1D::backward`] cut the batch into one part per thread of the rayon pool and run
//! each part through the whole network on its thread, every kernel serial: one parallel region per
//! pass, no hand-off between layers. A sample's output does not depend on the part it falls in (the
//! same operations in the same order), so outputs are bit-identical whatever the thread count;
//! gradients are summed over the parts in part order, so they are the same bits for a given thread
//! count and differ in rounding across thread counts (`results/dp-bench.md` has the figures).

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::NnError;
use crate::fused::{self, Film, FilmGrad, NormMishSaved};
use crate::ops::{self, NormShape, Taps};
use crate::params::{Init, Layout, ParamSet};
use crate::scratch::{Scratch, ScratchPool};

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
    /// Temporal kernel size of the convolutions (odd). Default 5.
    #[serde(default = "default_kernel_size")]
    pub kernel_size: usize,
    /// GroupNorm groups. Default 8.
    #[serde(default = "default_n_groups")]
    pub n_groups: usize,
    /// Width of the diffusion-step embedding (even). Default 128.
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

const GN_EPS: f32 = 1e-5;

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
    ///
    /// # Errors
    /// A message naming the field and value.
    pub fn check(&self) -> Result<(), NnError> {
        if self.input_dim == 0 {
            return Err(NnError::config(
                "input_dim",
                self.input_dim,
                "must be positive",
            ));
        }
        if self.global_cond_dim == 0 {
            return Err(NnError::config(
                "global_cond_dim",
                self.global_cond_dim,
                "must be positive",
            ));
        }
        if self.down_dims.is_empty() {
            return Err(NnError::config("down_dims", "[]", "must not be empty"));
        }
        if self.kernel_size.is_multiple_of(2) {
            return Err(NnError::config(
                "kernel_size",
                self.kernel_size,
                "must be odd",
            ));
        }
        if self.diffusion_step_embed_dim < 4 || !self.diffusion_step_embed_dim.is_multiple_of(2) {
            return Err(NnError::config(
                "diffusion_step_embed_dim",
                self.diffusion_step_embed_dim,
                "must be even and >= 4",
            ));
        }
        if self.n_groups == 0 {
            return Err(NnError::config(
                "n_groups",
                self.n_groups,
                "must be positive",
            ));
        }
        for &d in &self.down_dims {
            if d % self.n_groups != 0 {
                return Err(NnError::config(
                    "down_dims",
                    format!("{:?}", self.down_dims),
                    format!(
                        "every entry must be a multiple of n_groups ({}); {d} is not",
                        self.n_groups
                    ),
                ));
            }
        }
        Ok(())
    }

    /// The chunk length must be a multiple of this (`2^(levels - 1)`).
    pub fn horizon_multiple(&self) -> usize {
        1 << (self.down_dims.len() - 1)
    }

    fn cond_dim(&self) -> usize {
        self.diffusion_step_embed_dim + self.global_cond_dim
    }
}

/// A convolution's parameters (indices into the [`ParamSet`]) and geometry.
#[derive(Debug, Clone, Copy)]
struct Conv {
    w: usize,
    b: usize,
    cin: usize,
    cout: usize,
    taps: Taps,
}

impl Conv {
    fn new(p: &mut ParamSet, name: &str, cin: usize, cout: usize, taps: Taps) -> Self {
        let fan_in = cin * taps.k;
        let w = p.add(
            format!("{name}.weight"),
            vec![cout, cin, taps.k],
            Layout::Conv,
            Init::Uniform { fan_in },
        );
        let b = p.add(
            format!("{name}.bias"),
            vec![cout],
            Layout::Plain,
            Init::Uniform { fan_in },
        );
        Self {
            w,
            b,
            cin,
            cout,
            taps,
        }
    }

    /// `x` `[B, t, cin]` -> (`[B, t_out, cout]`, t_out, im2col of x when kept); buffers from `s`.
    fn forward(
        &self,
        p: &ParamSet,
        x: &[f32],
        batch: usize,
        t: usize,
        keep: bool,
        s: &mut Scratch,
    ) -> (Vec<f32>, usize, Option<Vec<f32>>) {
        let t_out = self.taps.conv_out(t);
        let rows = batch * t_out;
        // Fully written by the product (beta = 0), so not zero-filled.
        let mut y = s.take(rows * self.cout);
        let width = self.taps.k * self.cin;
        let col = if self.taps.k == 1 && self.taps.stride == 1 && self.taps.pad == 0 {
            None
        } else {
            let mut col = s.take(rows * width);
            ops::unfold_into(x, batch, t, self.cin, t_out, self.taps, &mut col);
            Some(col)
        };
        let a = col.as_deref().unwrap_or(x);
        ops::matmul_serial(
            a,
            false,
            p.get(self.w),
            false,
            &mut y,
            rows,
            width,
            self.cout,
            0.0,
        );
        ops::add_bias(&mut y, p.get(self.b));
        let saved = if keep {
            Some(col.unwrap_or_else(|| x.to_vec()))
        } else {
            if let Some(col) = col {
                s.give(col);
            }
            None
        };
        (y, t_out, saved)
    }

    /// Backward from `dy` `[B, t_out, cout]`; `col` is the saved im2col; returns `dx` `[B, t_in, cin]`.
    #[allow(clippy::too_many_arguments)]
    fn backward(
        &self,
        p: &ParamSet,
        g: &mut [Vec<f32>],
        col: &[f32],
        dy: &[f32],
        batch: usize,
        t_in: usize,
        t_out: usize,
        need_dx: bool,
    ) -> Option<Vec<f32>> {
        let rows = batch * t_out;
        let width = self.taps.k * self.cin;
        ops::matmul_serial(
            col,
            true,
            dy,
            false,
            &mut g[self.w],
            width,
            rows,
            self.cout,
            1.0,
        );
        ops::col_sum_into(dy, &mut g[self.b]);
        if !need_dx {
            return None;
        }
        let mut dcol = vec![0f32; rows * width];
        ops::matmul_serial(
            dy,
            false,
            p.get(self.w),
            true,
            &mut dcol,
            rows,
            self.cout,
            width,
            0.0,
        );
        if self.taps.k == 1 && self.taps.stride == 1 && self.taps.pad == 0 {
            return Some(dcol);
        }
        let mut dx = vec![0f32; batch * t_in * self.cin];
        ops::fold_into(&dcol, batch, t_in, self.cin, t_out, self.taps, &mut dx);
        Some(dx)
    }
}

/// A transposed convolution (the upsampler: k 4, stride 2, pad 1).
#[derive(Debug, Clone, Copy)]
struct ConvT {
    w: usize,
    b: usize,
    cin: usize,
    cout: usize,
    taps: Taps,
}

impl ConvT {
    fn new(p: &mut ParamSet, name: &str, cin: usize, cout: usize, taps: Taps) -> Self {
        // PyTorch computes the fan-in of a transposed convolution's weight [in, out, k] as out * k.
        let fan_in = cout * taps.k;
        let w = p.add(
            format!("{name}.weight"),
            vec![cin, cout, taps.k],
            Layout::ConvTranspose,
            Init::Uniform { fan_in },
        );
        let b = p.add(
            format!("{name}.bias"),
            vec![cout],
            Layout::Plain,
            Init::Uniform { fan_in },
        );
        Self {
            w,
            b,
            cin,
            cout,
            taps,
        }
    }

    fn forward(
        &self,
        p: &ParamSet,
        x: &[f32],
        batch: usize,
        t: usize,
        s: &mut Scratch,
    ) -> (Vec<f32>, usize) {
        let t_out = self.taps.conv_transpose_out(t);
        let width = self.taps.k * self.cout;
        let mut ycol = s.take(batch * t * width);
        ops::matmul_serial(
            x,
            false,
            p.get(self.w),
            false,
            &mut ycol,
            batch * t,
            self.cin,
            width,
            0.0,
        );
        // fold accumulates, so its destination starts at zero.
        let mut y = s.take_zeroed(batch * t_out * self.cout);
        // Rows of ycol are input positions; fold scatters them to output positions i*s - p + j.
        ops::fold_into(&ycol, batch, t_out, self.cout, t, self.taps, &mut y);
        s.give(ycol);
        ops::add_bias(&mut y, p.get(self.b));
        (y, t_out)
    }

    #[allow(clippy::too_many_arguments)]
    fn backward(
        &self,
        p: &ParamSet,
        g: &mut [Vec<f32>],
        x: &[f32],
        dy: &[f32],
        batch: usize,
        t_in: usize,
        t_out: usize,
    ) -> Vec<f32> {
        let width = self.taps.k * self.cout;
        let dycol = ops::unfold(dy, batch, t_out, self.cout, t_in, self.taps);
        ops::matmul_serial(
            x,
            true,
            &dycol,
            false,
            &mut g[self.w],
            self.cin,
            batch * t_in,
            width,
            1.0,
        );
        ops::col_sum_into(dy, &mut g[self.b]);
        let mut dx = vec![0f32; batch * t_in * self.cin];
        ops::matmul_serial(
            &dycol,
            false,
            p.get(self.w),
            true,
            &mut dx,
            batch * t_in,
            width,
            self.cin,
            0.0,
        );
        dx
    }
}

/// A linear layer.
#[derive(Debug, Clone, Copy)]
struct Lin {
    w: usize,
    b: usize,
    fin: usize,
    fout: usize,
}

impl Lin {
    fn new(p: &mut ParamSet, name: &str, fin: usize, fout: usize) -> Self {
        let init = Init::Uniform { fan_in: fin };
        let w = p.add(
            format!("{name}.weight"),
            vec![fout, fin],
            Layout::Linear,
            init,
        );
        let b = p.add(format!("{name}.bias"), vec![fout], Layout::Plain, init);
        Self { w, b, fin, fout }
    }

    fn forward(&self, p: &ParamSet, x: &[f32], rows: usize, s: &mut Scratch) -> Vec<f32> {
        let mut y = s.take(rows * self.fout);
        ops::matmul_serial(
            x,
            false,
            p.get(self.w),
            false,
            &mut y,
            rows,
            self.fin,
            self.fout,
            0.0,
        );
        ops::add_bias(&mut y, p.get(self.b));
        y
    }

    fn backward(
        &self,
        p: &ParamSet,
        g: &mut [Vec<f32>],
        x: &[f32],
        dy: &[f32],
        rows: usize,
        dx: Option<&mut [f32]>,
    ) {
        ops::matmul_serial(
            x,
            true,
            dy,
            false,
            &mut g[self.w],
            self.fin,
            rows,
            self.fout,
            1.0,
        );
        ops::col_sum_into(dy, &mut g[self.b]);
        if let Some(dx) = dx {
            ops::matmul_serial(
                dy,
                false,
                p.get(self.w),
                true,
                dx,
                rows,
                self.fout,
                self.fin,
                1.0,
            );
        }
    }
}

/// `Conv1d -> GroupNorm -> Mish`.
#[derive(Debug, Clone, Copy)]
struct ConvBlock {
    conv: Conv,
    gamma: usize,
    beta: usize,
    groups: usize,
}

#[derive(Debug, Default)]
struct ConvBlockCache {
    col: Vec<f32>,
    /// What the fused GroupNorm -> Mish (-> FiLM) backward needs.
    norm: NormMishSaved,
}

impl ConvBlock {
    fn new(p: &mut ParamSet, name: &str, cin: usize, cout: usize, k: usize, groups: usize) -> Self {
        let taps = Taps {
            k,
            stride: 1,
            pad: k / 2,
        };
        let conv = Conv::new(p, &format!("{name}.block.0"), cin, cout, taps);
        let gamma = p.add(
            format!("{name}.block.1.weight"),
            vec![cout],
            Layout::Plain,
            Init::Const(1.0),
        );
        let beta = p.add(
            format!("{name}.block.1.bias"),
            vec![cout],
            Layout::Plain,
            Init::Const(0.0),
        );
        Self {
            conv,
            gamma,
            beta,
            groups,
        }
    }

    /// Conv -> GroupNorm -> Mish, then FiLM when given (the first block of a residual block), the
    /// last three fused into one pass ([`fused::norm_mish`]).
    #[allow(clippy::too_many_arguments)]
    fn forward(
        &self,
        p: &ParamSet,
        x: &[f32],
        batch: usize,
        t: usize,
        film: Option<Film<'_>>,
        keep: bool,
        s: &mut Scratch,
    ) -> (Vec<f32>, Option<ConvBlockCache>) {
        let (h, _, col) = self.conv.forward(p, x, batch, t, keep, s);
        let shape = NormShape {
            batch,
            t,
            c: self.conv.cout,
            groups: self.groups,
        };
        let mut y = s.take(h.len());
        let mut saved = keep.then(|| NormMishSaved::for_shape(shape, film.is_some()));
        fused::norm_mish(
            &h,
            shape,
            p.get(self.gamma),
            p.get(self.beta),
            GN_EPS,
            film,
            &mut y,
            saved.as_mut(),
        );
        s.give(h);
        let cache = saved.map(|norm| ConvBlockCache {
            col: col.unwrap_or_default(),
            norm,
        });
        (y, cache)
    }

    /// Backward from `dy` (the gradient of the block's output, FiLM included when `film` is given);
    /// returns `dx` when asked.
    #[allow(clippy::too_many_arguments)]
    fn backward(
        &self,
        p: &ParamSet,
        g: &mut [Vec<f32>],
        cache: &ConvBlockCache,
        mut dy: Vec<f32>,
        batch: usize,
        t: usize,
        need_dx: bool,
        film: Option<FilmGrad<'_>>,
    ) -> Option<Vec<f32>> {
        let shape = NormShape {
            batch,
            t,
            c: self.conv.cout,
            groups: self.groups,
        };
        let (dg, db) = split_two(g, self.gamma, self.beta);
        fused::norm_mish_backward(&cache.norm, &mut dy, shape, p.get(self.gamma), dg, db, film);
        self.conv
            .backward(p, g, &cache.col, &dy, batch, t, t, need_dx)
    }
}

/// Two distinct mutable entries of the gradient list.
fn split_two(g: &mut [Vec<f32>], a: usize, b: usize) -> (&mut [f32], &mut [f32]) {
    assert!(a < b, "parameter indices in registration order");
    let (left, right) = g.split_at_mut(b);
    (&mut left[a], &mut right[0])
}

/// The FiLM-conditioned residual block.
#[derive(Debug, Clone, Copy)]
struct ResBlock {
    block0: ConvBlock,
    block1: ConvBlock,
    film: Lin,
    residual: Option<Conv>,
    cout: usize,
    scale: bool,
}

#[derive(Debug)]
struct ResBlockCache {
    x: Vec<f32>,
    /// Block 0, its Mish output (the FiLM input) kept in `b0.norm.post`.
    b0: ConvBlockCache,
    /// FiLM embedding `[B, 2C]` (or `[B, C]`).
    embed: Vec<f32>,
    b1: ConvBlockCache,
}

impl ResBlock {
    fn new(p: &mut ParamSet, name: &str, cin: usize, cout: usize, cfg: &UnetConfig) -> Self {
        let (k, gr) = (cfg.kernel_size, cfg.n_groups);
        let block0 = ConvBlock::new(p, &format!("{name}.blocks.0"), cin, cout, k, gr);
        let block1 = ConvBlock::new(p, &format!("{name}.blocks.1"), cout, cout, k, gr);
        let film_out = if cfg.cond_predict_scale {
            2 * cout
        } else {
            cout
        };
        let film = Lin::new(
            p,
            &format!("{name}.cond_encoder.1"),
            cfg.cond_dim(),
            film_out,
        );
        let residual = (cin != cout).then(|| {
            Conv::new(
                p,
                &format!("{name}.residual_conv"),
                cin,
                cout,
                Taps {
                    k: 1,
                    stride: 1,
                    pad: 0,
                },
            )
        });
        Self {
            block0,
            block1,
            film,
            residual,
            cout,
            scale: cfg.cond_predict_scale,
        }
    }

    #[allow(clippy::too_many_arguments)]
    fn forward(
        &self,
        p: &ParamSet,
        x: &[f32],
        cond: &[f32],
        batch: usize,
        t: usize,
        keep: bool,
        s: &mut Scratch,
    ) -> (Vec<f32>, Option<ResBlockCache>) {
        let embed = self.film.forward(p, cond, batch, s);
        let film = Film {
            embed: &embed,
            scale: self.scale,
        };
        let (f, b0) = self.block0.forward(p, x, batch, t, Some(film), keep, s);
        let (mut out, b1) = self.block1.forward(p, &f, batch, t, None, keep, s);
        s.give(f);
        match &self.residual {
            Some(conv) => {
                let (r, _, _) = conv.forward(p, x, batch, t, false, s);
                ops::add_assign(&mut out, &r);
                s.give(r);
            }
            None => ops::add_assign(&mut out, x),
        }
        let cache = if let (Some(b0), Some(b1)) = (b0, b1) {
            Some(ResBlockCache {
                x: x.to_vec(),
                b0,
                embed,
                b1,
            })
        } else {
            s.give(embed);
            None
        };
        (out, cache)
    }

    /// Returns `dx` and accumulates into `dcond`.
    #[allow(clippy::too_many_arguments, clippy::needless_pass_by_value)]
    fn backward(
        &self,
        p: &ParamSet,
        g: &mut [Vec<f32>],
        cache: ResBlockCache,
        cond: &[f32],
        dcond: &mut [f32],
        dout: &[f32],
        batch: usize,
        t: usize,
    ) -> Vec<f32> {
        let df = self
            .block1
            .backward(p, g, &cache.b1, dout.to_vec(), batch, t, true, None)
            .expect("dx");
        let mut dembed = vec![0f32; batch * self.film.fout];
        let film = FilmGrad {
            film: Film {
                embed: &cache.embed,
                scale: self.scale,
            },
            dembed: &mut dembed,
        };
        let mut dx = self
            .block0
            .backward(p, g, &cache.b0, df, batch, t, true, Some(film))
            .expect("dx");
        self.film.backward(p, g, cond, &dembed, batch, Some(dcond));
        match &self.residual {
            Some(conv) => {
                let dr = conv
                    .backward(p, g, &cache.x, dout, batch, t, t, true)
                    .expect("dx");
                ops::add_assign(&mut dx, &dr);
            }
            None => ops::add_assign(&mut dx, dout),
        }
        dx
    }
}

#[derive(Debug, Clone, Copy)]
struct DownLevel {
    res0: ResBlock,
    res1: ResBlock,
    down: Option<Conv>,
}

#[derive(Debug, Clone, Copy)]
struct UpLevel {
    res0: ResBlock,
    res1: ResBlock,
    up: ConvT,
}

/// The conditional 1-D U-Net noise predictor: its architecture; the values live in a [`ParamSet`].
#[derive(Debug, Clone)]
pub struct ConditionalUnet1D {
    config: UnetConfig,
    step0: Lin,
    step1: Lin,
    step_freqs: Vec<f32>,
    down: Vec<DownLevel>,
    mid: [ResBlock; 2],
    up: Vec<UpLevel>,
    final_block: ConvBlock,
    final_conv: Conv,
    /// Activation buffers [`Self::forward`] reuses between calls (one scratch per concurrent call).
    scratch: ScratchPool,
    /// Gradient buffers of the second and later parts of a split backward, kept between calls.
    grad_pool: GradPool,
}

/// Spare per-parameter gradient buffers (a clone starts empty).
#[derive(Debug, Default)]
struct GradPool(std::sync::Mutex<Vec<Vec<Vec<f32>>>>);

impl Clone for GradPool {
    fn clone(&self) -> Self {
        Self::default()
    }
}

impl GradPool {
    /// `n` zeroed buffer sets shaped like `like`.
    fn take(&self, n: usize, like: &[Vec<f32>]) -> Vec<Vec<Vec<f32>>> {
        let mut pool = self
            .0
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner);
        (0..n)
            .map(|_| {
                let fits = |set: &Vec<Vec<f32>>| {
                    set.len() == like.len() && set.iter().zip(like).all(|(a, b)| a.len() == b.len())
                };
                match pool.iter().rposition(fits) {
                    Some(i) => {
                        let mut set = pool.swap_remove(i);
                        for g in &mut set {
                            g.fill(0.0);
                        }
                        set
                    }
                    None => like.iter().map(|g| vec![0f32; g.len()]).collect(),
                }
            })
            .collect()
    }

    /// Keeps `sets` for the next call (at most as many as the machine has threads).
    fn give(&self, sets: Vec<Vec<Vec<f32>>>) {
        let mut pool = self
            .0
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner);
        let cap = rayon::current_num_threads();
        for set in sets {
            if pool.len() < cap {
                pool.push(set);
            }
        }
    }
}

/// Everything the backward pass needs from a training forward pass: one part tape per part of the
/// batch (see [`ConditionalUnet1D::forward`] on the split).
#[derive(Debug)]
pub struct Tape {
    /// Per part: its first sample and the part's tape.
    parts: Vec<(usize, PartTape)>,
}

/// The tape of one part of the batch.
#[derive(Debug)]
struct PartTape {
    batch: usize,
    horizon: usize,
    emb: Vec<f32>,
    step_hidden_pre: Vec<f32>,
    step_hidden: Vec<f32>,
    cond_pre: Vec<f32>,
    cond: Vec<f32>,
    down: Vec<(ResBlockCache, ResBlockCache, Option<Vec<f32>>, usize)>,
    mid: Vec<ResBlockCache>,
    up: Vec<(ResBlockCache, ResBlockCache, Vec<f32>, usize)>,
    final_block: ConvBlockCache,
    final_in: Vec<f32>,
}

/// Parts of a batch of `batch` samples, as `(first sample, samples)`: one per thread of the rayon pool
/// (at most one sample each), as equal as can be. The U-Net runs each part through the whole network
/// on one thread, with no hand-off between layers; every kernel inside is serial.
fn split_batch(batch: usize) -> Vec<(usize, usize)> {
    let parts = rayon::current_num_threads().clamp(1, batch.max(1));
    (0..parts)
        .map(|i| {
            let (a, b) = (batch * i / parts, batch * (i + 1) / parts);
            (a, b - a)
        })
        .collect()
}

/// The inputs of a forward pass, cut into the parts of [`split_batch`].
#[derive(Clone, Copy)]
struct PartInputs<'a> {
    sample: &'a [f32],
    timesteps: &'a [f32],
    global_cond: &'a [f32],
    horizon: usize,
}

impl<'a> PartInputs<'a> {
    /// `len` samples from `start`: (sample, timesteps, global conditioning).
    fn part(&self, c: &UnetConfig, start: usize, len: usize) -> (&'a [f32], &'a [f32], &'a [f32]) {
        let (a, g) = (self.horizon * c.input_dim, c.global_cond_dim);
        (
            &self.sample[start * a..(start + len) * a],
            &self.timesteps[start..start + len],
            &self.global_cond[start * g..(start + len) * g],
        )
    }
}

impl ConditionalUnet1D {
    /// Builds the architecture and registers its parameters (zero until [`ParamSet::init`] or a load).
    ///
    /// # Errors
    /// The config's problem, naming the field and value.
    pub fn new(config: &UnetConfig) -> Result<(Self, ParamSet), NnError> {
        config.check()?;
        let mut p = ParamSet::new();
        let dsed = config.diffusion_step_embed_dim;
        let step0 = Lin::new(&mut p, "diffusion_step_encoder.1", dsed, dsed * 4);
        let step1 = Lin::new(&mut p, "diffusion_step_encoder.3", dsed * 4, dsed);
        let half = dsed / 2;
        let scale = (10_000f64).ln() / (half as f64 - 1.0);
        let step_freqs = (0..half)
            .map(|i| (-(i as f64) * scale).exp() as f32)
            .collect();
        let mut dims = vec![config.input_dim];
        dims.extend(&config.down_dims);
        let levels = config.down_dims.len();
        let mut down = Vec::with_capacity(levels);
        for i in 0..levels {
            let (cin, cout) = (dims[i], dims[i + 1]);
            let name = format!("down_modules.{i}");
            let res0 = ResBlock::new(&mut p, &format!("{name}.0"), cin, cout, config);
            let res1 = ResBlock::new(&mut p, &format!("{name}.1"), cout, cout, config);
            let dn = (i + 1 < levels).then(|| {
                Conv::new(
                    &mut p,
                    &format!("{name}.2.conv"),
                    cout,
                    cout,
                    Taps {
                        k: 3,
                        stride: 2,
                        pad: 1,
                    },
                )
            });
            down.push(DownLevel {
                res0,
                res1,
                down: dn,
            });
        }
        let mid_dim = dims[levels];
        let mid = [
            ResBlock::new(&mut p, "mid_modules.0", mid_dim, mid_dim, config),
            ResBlock::new(&mut p, "mid_modules.1", mid_dim, mid_dim, config),
        ];
        let mut up = Vec::with_capacity(levels - 1);
        for (j, i) in (1..levels).rev().enumerate() {
            let (cin, cout) = (dims[i], dims[i + 1]);
            let name = format!("up_modules.{j}");
            let res0 = ResBlock::new(&mut p, &format!("{name}.0"), cout * 2, cin, config);
            let res1 = ResBlock::new(&mut p, &format!("{name}.1"), cin, cin, config);
            let upc = ConvT::new(
                &mut p,
                &format!("{name}.2.conv"),
                cin,
                cin,
                Taps {
                    k: 4,
                    stride: 2,
                    pad: 1,
                },
            );
            up.push(UpLevel {
                res0,
                res1,
                up: upc,
            });
        }
        let start = config.down_dims[0];
        let final_block = ConvBlock::new(
            &mut p,
            "final_conv.0",
            start,
            start,
            config.kernel_size,
            config.n_groups,
        );
        let final_conv = Conv::new(
            &mut p,
            "final_conv.1",
            start,
            config.input_dim,
            Taps {
                k: 1,
                stride: 1,
                pad: 0,
            },
        );
        Ok((
            Self {
                config: config.clone(),
                step0,
                step1,
                step_freqs,
                down,
                mid,
                up,
                final_block,
                final_conv,
                scratch: ScratchPool::default(),
                grad_pool: GradPool::default(),
            },
            p,
        ))
    }

    /// The network's shape.
    pub fn config(&self) -> &UnetConfig {
        &self.config
    }

    /// Floating-point operations of one forward pass for one chunk of `horizon` steps (two per
    /// multiply-accumulate of the matrix products; norms and activations excluded).
    pub fn flops_per_sample(&self, horizon: usize) -> f64 {
        let mut macs = 0f64;
        let lin = |l: &Lin| (l.fin * l.fout) as f64;
        let conv = |c: &Conv, t: usize| (c.taps.conv_out(t) * c.taps.k * c.cin * c.cout) as f64;
        let res = |r: &ResBlock, t: usize| {
            conv(&r.block0.conv, t)
                + conv(&r.block1.conv, t)
                + lin(&r.film)
                + r.residual.as_ref().map_or(0.0, |c| conv(c, t))
        };
        macs += lin(&self.step0) + lin(&self.step1);
        let mut t = horizon;
        for level in &self.down {
            macs += res(&level.res0, t) + res(&level.res1, t);
            if let Some(d) = &level.down {
                macs += conv(d, t);
                t = d.taps.conv_out(t);
            }
        }
        macs += res(&self.mid[0], t) + res(&self.mid[1], t);
        for level in &self.up {
            macs += res(&level.res0, t) + res(&level.res1, t);
            macs += (t * level.up.cin * level.up.taps.k * level.up.cout) as f64;
            t = level.up.taps.conv_transpose_out(t);
        }
        macs += conv(&self.final_block.conv, t) + conv(&self.final_conv, t);
        2.0 * macs
    }

    fn check_shapes(
        &self,
        batch: usize,
        horizon: usize,
        sample: &[f32],
        timesteps: &[f32],
        global_cond: &[f32],
    ) -> Result<(), NnError> {
        let a = self.config.input_dim;
        let m = self.config.horizon_multiple();
        if horizon == 0 || !horizon.is_multiple_of(m) {
            return Err(NnError::config(
                "horizon",
                horizon,
                format!("must be a positive multiple of {m} (2^(levels - 1))"),
            ));
        }
        let lengths = [
            (
                "sample",
                sample.len(),
                batch * horizon * a,
                format!("B*T*A = {batch}*{horizon}*{a}"),
            ),
            ("timesteps", timesteps.len(), batch, format!("B = {batch}")),
            (
                "global_cond",
                global_cond.len(),
                batch * self.config.global_cond_dim,
                format!("B*C = {batch}*{}", self.config.global_cond_dim),
            ),
        ];
        for (what, actual, expected, layout) in lengths {
            if actual != expected {
                return Err(NnError::InputLength {
                    what,
                    actual,
                    expected,
                    layout,
                });
            }
        }
        Ok(())
    }

    /// Predicts the noise of `sample` (`[B, T, A]`) at diffusion steps `timesteps` (`[B]`) given
    /// `global_cond` (`[B, C]`). Returns `[B, T, A]`.
    ///
    /// The activation buffers are kept in the network and reused by the next call (one set per
    /// concurrent caller), so that repeated calls with the same batch and horizon, as in sampling,
    /// allocate nothing large; a change of shape drops the old buffers. Results do not depend on
    /// what the buffers held.
    ///
    /// The batch is cut into one part per thread of the rayon pool (at most one sample each), and
    /// each part runs the whole network on its thread; a sample's output is the same bits whatever
    /// part it falls in (see the module documentation).
    ///
    /// # Errors
    /// A message naming the mismatched input.
    pub fn forward(
        &self,
        p: &ParamSet,
        sample: &[f32],
        timesteps: &[f32],
        global_cond: &[f32],
        batch: usize,
        horizon: usize,
    ) -> Result<Vec<f32>, NnError> {
        self.check_shapes(batch, horizon, sample, timesteps, global_cond)?;
        let a = self.config.input_dim;
        let mut y = vec![0f32; batch * horizon * a];
        // One part per thread; each part runs the whole network on its samples, on its thread.
        let parts = split_batch(batch);
        let mut outs = Vec::with_capacity(parts.len());
        let mut rest = y.as_mut_slice();
        for &(_, len) in &parts {
            let (head, tail) = rest.split_at_mut(len * horizon * a);
            outs.push(head);
            rest = tail;
        }
        let inputs = PartInputs {
            sample,
            timesteps,
            global_cond,
            horizon,
        };
        // Scratches are lent in part order and restored in reverse, so that part i gets the buffers
        // it had in the previous call (when no other caller interleaves).
        let mut scratches: Vec<Scratch> = parts.iter().map(|_| self.scratch.lend()).collect();
        let work =
            |((&(start, len), out), scratch): ((&(usize, usize), &mut [f32]), &mut Scratch)| {
                scratch.begin();
                let (x, ts, c) = inputs.part(&self.config, start, len);
                let part = self.run(p, x, ts, c, len, horizon, None, scratch);
                out.copy_from_slice(&part);
                scratch.give(part);
                scratch.end();
            };
        if parts.len() == 1 {
            let out = outs.pop().expect("one part");
            work(((&parts[0], out), &mut scratches[0]));
        } else {
            parts
                .par_iter()
                .zip(outs.into_par_iter())
                .zip(scratches.par_iter_mut())
                .for_each(work);
        }
        for scratch in scratches.into_iter().rev() {
            self.scratch.restore(scratch);
        }
        Ok(y)
    }

    /// [`Self::forward`], keeping what [`Self::backward`] needs.
    ///
    /// # Errors
    /// A message naming the mismatched input.
    pub fn forward_train(
        &self,
        p: &ParamSet,
        sample: &[f32],
        timesteps: &[f32],
        global_cond: &[f32],
        batch: usize,
        horizon: usize,
    ) -> Result<(Vec<f32>, Tape), NnError> {
        self.check_shapes(batch, horizon, sample, timesteps, global_cond)?;
        let inputs = PartInputs {
            sample,
            timesteps,
            global_cond,
            horizon,
        };
        let work = |&(start, len): &(usize, usize)| {
            let (x, ts, c) = inputs.part(&self.config, start, len);
            let mut tape = None;
            // A scratch of this call only: most buffers move into the tape.
            let y = self.run(
                p,
                x,
                ts,
                c,
                len,
                horizon,
                Some(&mut tape),
                &mut Scratch::default(),
            );
            (y, (start, tape.expect("tape filled")))
        };
        let parts = split_batch(batch);
        let done: Vec<(Vec<f32>, (usize, PartTape))> = if parts.len() == 1 {
            vec![work(&parts[0])]
        } else {
            parts.par_iter().map(work).collect()
        };
        let mut y = Vec::with_capacity(sample.len());
        let mut tapes = Vec::with_capacity(done.len());
        for (part, tape) in done {
            y.extend_from_slice(&part);
            tapes.push(tape);
        }
        Ok((y, Tape { parts: tapes }))
    }

    /// The forward pass; buffers come from and dead ones go back to `s`. With a tape, what the
    /// backward pass needs moves into it.
    #[allow(clippy::too_many_arguments)]
    fn run(
        &self,
        p: &ParamSet,
        sample: &[f32],
        timesteps: &[f32],
        global_cond: &[f32],
        batch: usize,
        horizon: usize,
        tape: Option<&mut Option<PartTape>>,
        s: &mut Scratch,
    ) -> Vec<f32> {
        let keep = tape.is_some();
        let dsed = self.config.diffusion_step_embed_dim;
        let half = dsed / 2;
        // Every value is written (sin and cos halves).
        let mut emb = s.take(batch * dsed);
        for (b, &ts) in timesteps.iter().enumerate() {
            for (i, &f) in self.step_freqs.iter().enumerate() {
                let v = ts * f;
                emb[b * dsed + i] = v.sin();
                emb[b * dsed + half + i] = v.cos();
            }
        }
        let step_hidden_pre = self.step0.forward(p, &emb, batch, s);
        let mut step_hidden = s.take(step_hidden_pre.len());
        fused::mish_into(&step_hidden_pre, &mut step_hidden);
        let step_out = self.step1.forward(p, &step_hidden, batch, s);
        let mut cond_pre = s.take(step_out.len() + global_cond.len());
        ops::concat_cols_into(
            &step_out,
            dsed,
            global_cond,
            self.config.global_cond_dim,
            &mut cond_pre,
        );
        s.give(step_out);
        let mut cond = s.take(cond_pre.len());
        fused::mish_into(&cond_pre, &mut cond);

        let mut x = s.copy_of(sample);
        let mut t = horizon;
        let mut skips = Vec::with_capacity(self.down.len());
        let mut down_caches = Vec::new();
        for level in &self.down {
            let (h0, c0) = level.res0.forward(p, &x, &cond, batch, t, keep, s);
            let (h, c1) = level.res1.forward(p, &h0, &cond, batch, t, keep, s);
            s.give(h0);
            let cs = level.res1.cout;
            // The skip is `h` itself unless `h` is also needed as the next input or for the tape.
            let (next, t_next, saved) = if let Some(d) = &level.down {
                let (y, t2, _) = d.forward(p, &h, batch, t, false, s);
                if keep {
                    skips.push((s.copy_of(&h), cs));
                    (y, t2, Some(h))
                } else {
                    skips.push((h, cs));
                    (y, t2, None)
                }
            } else {
                skips.push((s.copy_of(&h), cs));
                (h, t, None)
            };
            if keep {
                down_caches.push((c0.expect("kept"), c1.expect("kept"), saved, t));
            }
            s.give(std::mem::replace(&mut x, next));
            t = t_next;
        }
        let mut mid_caches = Vec::new();
        for block in &self.mid {
            let (h, c) = block.forward(p, &x, &cond, batch, t, keep, s);
            s.give(std::mem::replace(&mut x, h));
            if let Some(c) = c {
                mid_caches.push(c);
            }
        }
        let mut up_caches = Vec::new();
        for level in &self.up {
            let (skip, cs) = skips.pop().expect("one skip per level");
            let cx = x.len() / (batch * t);
            let mut xin = s.take(x.len() + skip.len());
            ops::concat_cols_into(&x, cx, &skip, cs, &mut xin);
            s.give(skip);
            let (h0, c0) = level.res0.forward(p, &xin, &cond, batch, t, keep, s);
            s.give(xin);
            let (h, c1) = level.res1.forward(p, &h0, &cond, batch, t, keep, s);
            s.give(h0);
            let (y, t2) = level.up.forward(p, &h, batch, t, s);
            if keep {
                up_caches.push((c0.expect("kept"), c1.expect("kept"), h, t));
            } else {
                s.give(h);
            }
            s.give(std::mem::replace(&mut x, y));
            t = t2;
        }
        // The first level's skip is never consumed (as in the reference, the decoder has one level
        // fewer than the encoder).
        for (skip, _) in skips {
            s.give(skip);
        }
        let (h, fb) = self.final_block.forward(p, &x, batch, t, None, keep, s);
        s.give(x);
        let (y, _, _) = self.final_conv.forward(p, &h, batch, t, false, s);
        if let Some(slot) = tape {
            *slot = Some(PartTape {
                batch,
                horizon,
                emb,
                step_hidden_pre,
                step_hidden,
                cond_pre,
                cond,
                down: down_caches,
                mid: mid_caches,
                up: up_caches,
                final_block: fb.expect("kept"),
                final_in: h,
            });
        } else {
            for v in [emb, step_hidden_pre, step_hidden, cond_pre, cond, h] {
                s.give(v);
            }
        }
        y
    }

    /// Accumulates into `grads` (shaped like the parameters, see [`ParamSet::zeros_like`]) the gradient
    /// of `sum(dy * output)` of the forward pass recorded in `tape`.
    ///
    /// Each part of the batch runs on its own thread into its own gradient buffers, which are then
    /// added to `grads` in part order: for a given thread count the result is the same on every run.
    ///
    /// # Panics
    /// If `dy` is not shaped like the forward's output.
    pub fn backward(&self, p: &ParamSet, grads: &mut [Vec<f32>], tape: Tape, dy: &[f32]) {
        let per_sample = match tape.parts.first() {
            Some((_, t)) => t.horizon * self.config.input_dim,
            None => return,
        };
        let batch: usize = tape.parts.iter().map(|(_, t)| t.batch).sum();
        assert_eq!(dy.len(), batch * per_sample, "backward: dy shape");
        let mut parts = tape.parts.into_iter();
        let (start0, first) = parts.next().expect("one part");
        let rest: Vec<(usize, PartTape)> = parts.collect();
        let mut extra = self.grad_pool.take(rest.len(), grads);
        let dy_of =
            |start: usize, t: &PartTape| &dy[start * per_sample..(start + t.batch) * per_sample];
        rayon::scope(|sc| {
            for ((start, t), g) in rest.into_iter().zip(extra.iter_mut()) {
                let d = dy_of(start, &t);
                sc.spawn(move |_| self.backward_part(p, g, t, d));
            }
            let d = dy_of(start0, &first);
            self.backward_part(p, grads, first, d);
        });
        for g in &extra {
            for (acc, part) in grads.iter_mut().zip(g) {
                ops::add_assign(acc, part);
            }
        }
        self.grad_pool.give(extra);
    }

    /// [`Self::backward`] of one part, on the calling thread.
    fn backward_part(&self, p: &ParamSet, grads: &mut [Vec<f32>], tape: PartTape, dy: &[f32]) {
        let PartTape {
            batch,
            horizon,
            emb,
            step_hidden_pre,
            step_hidden,
            cond_pre,
            cond,
            down,
            mid,
            up,
            final_block,
            final_in,
        } = tape;
        let cond_dim = self.config.cond_dim();
        let mut dcond = vec![0f32; batch * cond_dim];
        let t_final = horizon;
        let dh = self
            .final_conv
            .backward(p, grads, &final_in, dy, batch, t_final, t_final, true)
            .expect("dx");
        let mut dx = self
            .final_block
            .backward(p, grads, &final_block, dh, batch, t_final, true, None)
            .expect("dx");
        // Decoder, last level first. Gradients flowing into skips are collected per down level.
        let levels = self.down.len();
        let mut dskips: Vec<Option<Vec<f32>>> = vec![None; levels];
        let mut t = t_final;
        for (j, (level, (c0, c1, h, t_level))) in self.up.iter().zip(up).enumerate().rev() {
            let dh = level.up.backward(p, grads, &h, &dx, batch, t_level, t);
            t = t_level;
            let dh = level
                .res1
                .backward(p, grads, c1, &cond, &mut dcond, &dh, batch, t);
            let dxin = level
                .res0
                .backward(p, grads, c0, &cond, &mut dcond, &dh, batch, t);
            // up level j consumed the skip of down level (levels - 1 - j).
            let skip_level = levels - 1 - j;
            let cs = self.down[skip_level].res1.cout;
            let cx = dxin.len() / (batch * t) - cs;
            let (dxa, dskip) = ops::split_cols(&dxin, cx, cs);
            dskips[skip_level] = Some(dskip);
            dx = dxa;
        }
        for (block, cache) in self.mid.iter().zip(mid).rev() {
            dx = block.backward(p, grads, cache, &cond, &mut dcond, &dx, batch, t);
        }
        for (i, (level, (c0, c1, h, t_level))) in self.down.iter().zip(down).enumerate().rev() {
            let mut dh = match (&level.down, h) {
                (Some(d), Some(h)) => {
                    let col = ops::unfold(&h, batch, t_level, d.cin, t, d.taps);
                    d.backward(p, grads, &col, &dx, batch, t_level, t, true)
                        .expect("dx")
                }
                _ => dx,
            };
            t = t_level;
            if let Some(ds) = dskips[i].take() {
                ops::add_assign(&mut dh, &ds);
            }
            let dh = level
                .res1
                .backward(p, grads, c1, &cond, &mut dcond, &dh, batch, t);
            dx = level
                .res0
                .backward(p, grads, c0, &cond, &mut dcond, &dh, batch, t);
        }
        // Conditioning: mish, then the step encoder (no gradient to the global conditioning).
        fused::mish_backward(&cond_pre, &mut dcond);
        let dsed = self.config.diffusion_step_embed_dim;
        let (dstep_out, _) = ops::split_cols(&dcond, dsed, self.config.global_cond_dim);
        let mut dhidden = vec![0f32; batch * dsed * 4];
        self.step1.backward(
            p,
            grads,
            &step_hidden,
            &dstep_out,
            batch,
            Some(&mut dhidden),
        );
        fused::mish_backward(&step_hidden_pre, &mut dhidden);
        self.step0.backward(p, grads, &emb, &dhidden, batch, None);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tiny() -> UnetConfig {
        UnetConfig {
            input_dim: 2,
            global_cond_dim: 3,
            down_dims: vec![4, 8],
            kernel_size: 3,
            n_groups: 2,
            diffusion_step_embed_dim: 4,
            cond_predict_scale: true,
        }
    }

    fn inputs(batch: usize, horizon: usize, cfg: &UnetConfig) -> (Vec<f32>, Vec<f32>, Vec<f32>) {
        let x = (0..batch * horizon * cfg.input_dim)
            .map(|i| ((i * 31 % 17) as f32) / 8.0 - 1.0)
            .collect();
        let ts = (0..batch).map(|b| (b * 37 % 100) as f32).collect();
        let c = (0..batch * cfg.global_cond_dim)
            .map(|i| ((i * 13 % 7) as f32) / 3.0 - 1.0)
            .collect();
        (x, ts, c)
    }

    #[test]
    fn names_follow_the_reference_module_tree() {
        let (_, p) = ConditionalUnet1D::new(&tiny()).unwrap();
        let names: Vec<&str> = p.params().iter().map(|x| x.name.as_str()).collect();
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
            assert!(names.contains(&name), "missing {name}");
        }
        assert!(!names.contains(&"down_modules.1.2.conv.weight"));
        let w = p
            .params()
            .iter()
            .find(|x| x.name == "up_modules.0.0.blocks.0.block.0.weight")
            .unwrap();
        assert_eq!(w.torch_shape, vec![4, 16, 3]);
    }

    #[test]
    fn initialisation_is_seeded_and_bounded() {
        let (_, mut a) = ConditionalUnet1D::new(&tiny()).unwrap();
        let mut b = a.clone();
        a.init(1);
        b.init(1);
        assert_eq!(a.flat(), b.flat());
        b.init(2);
        assert_ne!(a.flat(), b.flat());
        let w = a
            .params()
            .iter()
            .find(|x| x.name == "mid_modules.0.cond_encoder.1.weight")
            .unwrap();
        let bound = 1.0 / (7f32).sqrt();
        assert!(w.data.iter().all(|v| v.abs() <= bound));
    }

    #[test]
    fn backward_matches_finite_differences() {
        let cfg = tiny();
        let (net, mut p) = ConditionalUnet1D::new(&cfg).unwrap();
        p.init(3);
        // Non-trivial norm parameters so that their gradients are exercised too.
        for i in 0..p.len() {
            if p.params()[i].name.contains(".block.1.") {
                for (j, v) in p.get_mut(i).iter_mut().enumerate() {
                    *v += 0.1 * (j as f32 - 1.0);
                }
            }
        }
        let (batch, horizon) = (2, 8);
        let (x, ts, c) = inputs(batch, horizon, &cfg);
        let w: Vec<f32> = (0..x.len()).map(|i| ((i * 7 % 5) as f32) - 2.0).collect();
        let loss = |p: &ParamSet| -> f64 {
            let y = net.forward(p, &x, &ts, &c, batch, horizon).unwrap();
            y.iter()
                .zip(&w)
                .map(|(a, b)| f64::from(*a) * f64::from(*b))
                .sum()
        };
        let (y, tape) = net.forward_train(&p, &x, &ts, &c, batch, horizon).unwrap();
        assert_eq!(y, net.forward(&p, &x, &ts, &c, batch, horizon).unwrap());
        let mut grads = p.zeros_like();
        net.backward(&p, &mut grads, tape, &w);
        let mut checked = 0;
        #[allow(clippy::needless_range_loop)]
        for i in 0..p.len() {
            let n = p.get(i).len();
            for j in [0, n / 2, n - 1] {
                let h = 1e-2f32;
                let mut pp = p.clone();
                pp.get_mut(i)[j] += h;
                let mut pm = p.clone();
                pm.get_mut(i)[j] -= h;
                let fd = (loss(&pp) - loss(&pm)) / (2.0 * f64::from(h));
                let g = f64::from(grads[i][j]);
                assert!(
                    (g - fd).abs() < 2e-2 * (1.0 + fd.abs()),
                    "{} [{j}]: analytic {g} vs numeric {fd}",
                    p.params()[i].name
                );
                checked += 1;
            }
        }
        assert!(checked > 100);
    }

    #[test]
    fn inference_forward_reuses_buffers_and_is_bit_identical() {
        let cfg = tiny();
        let (net, mut p) = ConditionalUnet1D::new(&cfg).unwrap();
        p.init(5);
        let horizon = 8;
        // What a network that never ran computes, for each batch size.
        let fresh = |batch: usize| {
            let (x, ts, c) = inputs(batch, horizon, &cfg);
            let y = net
                .clone()
                .forward(&p, &x, &ts, &c, batch, horizon)
                .unwrap();
            let (y_train, _) = net.forward_train(&p, &x, &ts, &c, batch, horizon).unwrap();
            assert_eq!(y, y_train, "inference and training forwards agree");
            (x, ts, c, y)
        };
        let (x3, ts3, c3, y3) = fresh(3);
        let (x2, ts2, c2, y2) = fresh(2);
        let bits = |v: &[f32]| v.iter().map(|f| f.to_bits()).collect::<Vec<_>>();
        let run3 = || net.forward(&p, &x3, &ts3, &c3, 3, horizon).unwrap();
        assert_eq!(bits(&run3()), bits(&y3), "first call");
        let pooled = net.scratch.pooled();
        assert!(
            pooled.iter().all(|&(b, _)| b > 0),
            "buffers kept after a call"
        );
        assert_eq!(bits(&run3()), bits(&y3), "second call, on reused buffers");
        assert_eq!(
            net.scratch.pooled(),
            pooled,
            "the second call allocates nothing but its output (outside the scratches)"
        );
        let y = net.forward(&p, &x2, &ts2, &c2, 2, horizon).unwrap();
        assert_eq!(bits(&y), bits(&y2), "another batch size");
        assert_eq!(bits(&run3()), bits(&y3), "back to the first batch size");
        assert_eq!(bits(&run3()), bits(&y3), "and again");
        let again = net.scratch.pooled();
        assert_eq!(again.len(), pooled.len());
        assert_eq!(
            again.iter().map(|p| p.0).collect::<Vec<_>>(),
            pooled.iter().map(|p| p.0).collect::<Vec<_>>(),
            "old sizes dropped"
        );
    }

    #[test]
    fn results_are_deterministic_and_the_batch_split_changes_only_gradient_rounding() {
        let cfg = UnetConfig {
            input_dim: 2,
            global_cond_dim: 5,
            down_dims: vec![16, 32],
            kernel_size: 5,
            n_groups: 4,
            diffusion_step_embed_dim: 8,
            cond_predict_scale: true,
        };
        let (net, mut p) = ConditionalUnet1D::new(&cfg).unwrap();
        p.init(11);
        let (batch, horizon) = (7, 8);
        let (x, ts, c) = inputs(batch, horizon, &cfg);
        let w: Vec<f32> = (0..x.len()).map(|i| ((i * 7 % 5) as f32) - 2.0).collect();
        let on = |threads: usize| {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap();
            pool.install(|| {
                assert_eq!(split_batch(batch).len(), threads.min(batch));
                let y = net.forward(&p, &x, &ts, &c, batch, horizon).unwrap();
                let (y_train, tape) = net.forward_train(&p, &x, &ts, &c, batch, horizon).unwrap();
                assert_eq!(y, y_train);
                let mut grads = p.zeros_like();
                net.backward(&p, &mut grads, tape, &w);
                (y, grads)
            })
        };
        let (y1, g1) = on(1);
        let (y3, g3) = on(3);
        assert_eq!(on(3), (y3.clone(), g3.clone()), "same threads, same bits");
        // Each sample's output is computed by the same operations whatever part it falls in.
        assert_eq!(y1, y3, "outputs do not depend on the split");
        // Gradients are summed over parts, so their rounding does.
        for (i, (a, b)) in g1.iter().zip(&g3).enumerate() {
            let scale = a.iter().fold(0f32, |m, v| m.max(v.abs())).max(1e-3);
            for (u, v) in a.iter().zip(b) {
                assert!(
                    (u - v).abs() <= 1e-5 * scale,
                    "{}: {u} vs {v}",
                    p.params()[i].name
                );
            }
        }
    }

    #[test]
    fn concurrent_inference_forwards_agree() {
        use rayon::prelude::*;
        let cfg = tiny();
        let (net, mut p) = ConditionalUnet1D::new(&cfg).unwrap();
        p.init(6);
        let horizon = 8;
        let expected: Vec<Vec<f32>> = (1..=4)
            .map(|batch| {
                let (x, ts, c) = inputs(batch, horizon, &cfg);
                net.clone()
                    .forward(&p, &x, &ts, &c, batch, horizon)
                    .unwrap()
            })
            .collect();
        (0..64usize).into_par_iter().for_each(|i| {
            let batch = i % 4 + 1;
            let (x, ts, c) = inputs(batch, horizon, &cfg);
            let y = net.forward(&p, &x, &ts, &c, batch, horizon).unwrap();
            assert_eq!(y, expected[batch - 1], "call {i}");
        });
    }

    #[test]
    fn bad_inputs_are_errors() {
        let cfg = tiny();
        let (net, p) = ConditionalUnet1D::new(&cfg).unwrap();
        let (x, ts, c) = inputs(2, 8, &cfg);
        let err = net.forward(&p, &x, &ts, &c, 2, 7).unwrap_err();
        assert!(
            matches!(err, NnError::InvalidConfig { field: "horizon", ref value, .. } if value == "7"),
            "{err}"
        );
        let err = net.forward(&p, &x[1..], &ts, &c, 2, 8).unwrap_err();
        assert!(
            matches!(err, NnError::InputLength { what: "sample", actual, expected, .. } if actual + 1 == expected),
            "{err}"
        );
        assert!(err.to_string().contains("B*T*A = 2*8*"), "{err}");
        let mut bad = cfg.clone();
        bad.down_dims = vec![4, 5];
        let err = ConditionalUnet1D::new(&bad).unwrap_err();
        assert!(
            matches!(
                err,
                NnError::InvalidConfig {
                    field: "down_dims",
                    ..
                }
            ),
            "{err}"
        );
        assert!(err.to_string().contains("5 is not"), "{err}");
    }
}
