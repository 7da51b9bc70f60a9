//! Multi-layer perceptrons and ensembles of them (the skill library's Q-functions, actors and dynamics).
//!
//! An [`Mlp`] (config [`MlpConfig`]) is `heads` independent members of the same shape, all reading the
//! same input: `Linear -> ReLU -> ... -> Linear`, the output linear (the caller applies sigmoid, tanh
//! or a Gaussian head). `heads = 1` is a plain MLP.
//!
//! # Shapes
//! - input `x`: `[B, in]`, shared by every head;
//! - output: `[H, B, out]` (head-major: head `h`'s rows are `out[h * B * out..(h + 1) * B * out]`);
//! - the output gradient given to [`Mlp::backward`] is `[H, B, out]`; the input gradient it writes is
//!   `[B, in]`, summed over the heads.
//!
//! # Parameters
//! In a [`ParamSet`] under PyTorch's names and layouts, registered head-major (`weight`, `bias` per
//! layer, layer after layer, head after head):
//! - `heads = 1`: `net.0.weight`, `net.0.bias`, `net.2.weight`, ... (an `nn.Sequential(Linear, ReLU,
//!   Linear, ReLU, Linear)`: the linear layers are its even entries);
//! - `heads > 1`: `heads.{h}.net.{2 l}.weight` (an `nn.ModuleList` of those).
//!
//! Weights are stored `[in, out]` ([`crate::params::Layout::Linear`]) so that a layer is `y = x W + b`
//! on row-major activations, and written `[out, in]` to safetensors.
//!
//! # What is batched
//! One call evaluates every head. Its work is split into units of one head and one block of at most
//! [`TILE_ROWS`] rows, spread over the rayon pool; each unit runs its matrix products on its own thread
//! ([`crate::ops::matmul_serial`]), with the bias add and the ReLU fused into one pass over the
//! product. [`Mlp::forward`] (inference) runs a unit through all the layers at once, its activations in
//! two reusable tile buffers that stay in cache (no `[H, B, 256]` activation ever goes to memory), so
//! 10,000 candidates through 8 heads cost `8 x 40` cache-resident units and no allocation but the
//! output. [`Mlp::forward_cached`] (training) runs the same units through all the layers too, writing
//! every hidden activation into an [`MlpCache`] instead of reusing tile buffers; the two compute
//! bit-identical outputs (same products on the same rows). When every row starts with the same
//! features (a planner's candidates all leave the same true state), [`Mlp::shared_prefix`] computes
//! layer 0's share of that prefix once per head and [`Mlp::forward_shared_into`] /
//! [`Mlp::forward_head_shared_into`] take only the rest of each row (equal to [`Mlp::forward`] up to
//! float rounding; bit-identical to each other, the same units on the same rows). [`Mlp::backward`] runs the heads in
//! parallel (each head's products on one thread) or, with one head, splits each large product over
//! the pool.

use std::path::Path;
use std::sync::{Mutex, PoisonError};

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::ops;
use crate::params::{Init, Layout, ParamSet};
use crate::{NnError, Result};

pub mod bench;

/// Rows per unit of work: a unit's activations (`TILE_ROWS x 256` floats, 256 KiB) stay in a core's
/// L2 cache.
pub const TILE_ROWS: usize = 256;

/// Tile buffers a network keeps for reuse at most (more concurrent callers allocate their own).
const MAX_POOLED: usize = 64;

/// The shape of an [`Mlp`] (serde; a missing field takes its documented default).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MlpConfig {
    /// Input features.
    pub input_dim: usize,
    /// Widths of the hidden (ReLU) layers. Default `[256, 256]`.
    #[serde(default = "default_hidden")]
    pub hidden: Vec<usize>,
    /// Output features.
    pub output_dim: usize,
    /// Ensemble members, each with its own weights; 1 is a plain MLP. Default 1.
    #[serde(default = "default_heads")]
    pub heads: usize,
}

fn default_hidden() -> Vec<usize> {
    vec![256, 256]
}

fn default_heads() -> usize {
    1
}

impl MlpConfig {
    /// `input_dim -> [256, 256] -> output_dim`, one head.
    pub fn new(input_dim: usize, output_dim: usize) -> Self {
        Self {
            input_dim,
            hidden: default_hidden(),
            output_dim,
            heads: default_heads(),
        }
    }

    /// Checks that every width and the head count are positive.
    ///
    /// # Errors
    /// [`NnError::InvalidConfig`] naming the field and value.
    pub fn check(&self) -> Result<()> {
        if self.input_dim == 0 {
            return Err(NnError::config("input_dim", 0, "must be at least 1"));
        }
        if self.output_dim == 0 {
            return Err(NnError::config("output_dim", 0, "must be at least 1"));
        }
        if self.heads == 0 {
            return Err(NnError::config("heads", 0, "must be at least 1"));
        }
        if self.hidden.contains(&0) {
            return Err(NnError::config(
                "hidden",
                format!("{:?}", self.hidden),
                "every hidden width must be at least 1",
            ));
        }
        Ok(())
    }

    /// The layer widths, input to output: `[in, hidden.., out]`.
    pub fn widths(&self) -> Vec<usize> {
        let mut w = Vec::with_capacity(self.hidden.len() + 2);
        w.push(self.input_dim);
        w.extend_from_slice(&self.hidden);
        w.push(self.output_dim);
        w
    }

    /// Linear layers per head.
    pub fn layers(&self) -> usize {
        self.hidden.len() + 1
    }

    /// Multiply-accumulates of one sample through every head (`FLOP = 2 x` this).
    pub fn macs_per_sample(&self) -> usize {
        self.widths().windows(2).map(|w| w[0] * w[1]).sum::<usize>() * self.heads
    }

    /// The PyTorch name prefix of head `h`'s `nn.Sequential` (`net.` or `heads.{h}.net.`).
    pub fn head_prefix(&self, h: usize) -> String {
        if self.heads == 1 {
            "net.".to_owned()
        } else {
            format!("heads.{h}.net.")
        }
    }
}

/// `config` as a JSON object (the `mlp_config` metadata of the files [`Mlp::save`] writes).
fn config_json(c: &MlpConfig) -> String {
    format!(
        "{{\"input_dim\": {}, \"hidden\": {:?}, \"output_dim\": {}, \"heads\": {}}}",
        c.input_dim, c.hidden, c.output_dim, c.heads
    )
}

/// One unit of [`Mlp::forward_cached`]: head, first row, its rows of every hidden activation, its
/// rows of the output.
type TrainUnit<'a> = (usize, usize, Vec<&'a mut [f32]>, &'a mut [f32]);

/// Activations of a [`Mlp::forward_cached`], for [`Mlp::backward`]. Reusable: a later forward with the
/// same shape overwrites its buffers without allocating.
#[derive(Debug, Clone, Default)]
pub struct MlpCache {
    /// Rows of the batch it holds.
    batch: usize,
    /// The layer widths of the network that filled it.
    widths: Vec<usize>,
    /// Heads of the network that filled it.
    heads: usize,
    /// The input, `[B, in]`.
    x: Vec<f32>,
    /// Hidden activations after ReLU, one buffer per hidden layer `l`: `[H, B, hidden[l]]`.
    acts: Vec<Vec<f32>>,
}

impl MlpCache {
    /// An empty cache.
    pub fn new() -> Self {
        Self::default()
    }

    /// Rows of the batch it holds (0 before the first forward).
    pub fn batch(&self) -> usize {
        self.batch
    }

    fn prepare(&mut self, widths: &[usize], heads: usize, x: &[f32], batch: usize) {
        self.batch = batch;
        widths.clone_into(&mut self.widths);
        self.heads = heads;
        self.x.clear();
        self.x.extend_from_slice(x);
        let hidden = &widths[1..widths.len() - 1];
        self.acts.resize_with(hidden.len(), Vec::new);
        for (buf, &w) in self.acts.iter_mut().zip(hidden) {
            buf.resize(heads * batch * w, 0.0);
        }
    }
}

/// `f32` buffers of one length, kept between calls (one per concurrent unit of work).
#[derive(Debug, Default)]
struct BufferPool(Mutex<Vec<Vec<f32>>>);

impl BufferPool {
    /// A buffer of `len` values with stale contents.
    fn take(&self, len: usize) -> Vec<f32> {
        let mut pool = self.0.lock().unwrap_or_else(PoisonError::into_inner);
        match pool.iter().rposition(|v| v.len() == len) {
            Some(i) => pool.swap_remove(i),
            None => vec![0.0; len],
        }
    }

    fn give(&self, v: Vec<f32>) {
        let mut pool = self.0.lock().unwrap_or_else(PoisonError::into_inner);
        if pool.len() < MAX_POOLED {
            pool.push(v);
        }
    }
}

impl Clone for BufferPool {
    /// A clone starts with no buffers.
    fn clone(&self) -> Self {
        Self::default()
    }
}

/// Layer 0 of every head applied to an input prefix that all rows share ([`Mlp::shared_prefix`]).
#[derive(Debug, Clone, PartialEq)]
pub struct SharedPrefix {
    /// Features in the prefix `k`.
    features: usize,
    /// Layer 0's width.
    width: usize,
    /// `[H, n0]`: per head, the bias plus the prefix times the first `k` rows of layer 0's weight.
    partial: Vec<f32>,
}

impl SharedPrefix {
    /// Features in the prefix (the rows passed with it hold the other `in - features`).
    pub fn features(&self) -> usize {
        self.features
    }
}

/// The rows of one forward: whole rows, or the rest of rows that share a prefix.
#[derive(Debug, Clone, Copy)]
enum Rows<'a> {
    /// `[m, in]`.
    Full(&'a [f32]),
    /// `[m, in - k]`, the prefix's share of layer 0 precomputed.
    Shared(&'a SharedPrefix, &'a [f32]),
}

impl Rows<'_> {
    /// Rows `r0..r0 + rows` (`d_in` = the network's input width).
    fn tile(self, r0: usize, rows: usize, d_in: usize) -> Self {
        match self {
            Self::Full(x) => Self::Full(&x[r0 * d_in..(r0 + rows) * d_in]),
            Self::Shared(p, rest) => {
                let w = d_in - p.features;
                Self::Shared(p, &rest[r0 * w..(r0 + rows) * w])
            }
        }
    }
}

/// An MLP or an ensemble of `heads` MLPs of one shape; see the [module docs](self).
#[derive(Debug, Clone)]
pub struct Mlp {
    config: MlpConfig,
    /// `[in, hidden.., out]`.
    widths: Vec<usize>,
    params: ParamSet,
    /// Tile buffers of the inference forward and the per-head buffers of the backward.
    pool: BufferPool,
}

impl Mlp {
    /// A network with PyTorch's default `nn.Linear` initialisation (weights and biases uniform in
    /// `+-1/sqrt(fan_in)`), drawn from `seed` (each tensor from its own stream, [`ParamSet::init`]):
    /// the same seed and config give the same weights on every machine.
    ///
    /// # Errors
    /// [`NnError::InvalidConfig`] from [`MlpConfig::check`].
    pub fn new(config: MlpConfig, seed: u64) -> Result<Self> {
        let mut mlp = Self::zeros(config)?;
        mlp.params.init(seed);
        Ok(mlp)
    }

    /// The network with every parameter 0 (to be loaded or set).
    fn zeros(config: MlpConfig) -> Result<Self> {
        config.check()?;
        let widths = config.widths();
        let mut params = ParamSet::new();
        for h in 0..config.heads {
            let prefix = config.head_prefix(h);
            for (l, w) in widths.windows(2).enumerate() {
                let (fan_in, fan_out) = (w[0], w[1]);
                let init = Init::Uniform { fan_in };
                params.add(
                    format!("{prefix}{}.weight", 2 * l),
                    vec![fan_out, fan_in],
                    Layout::Linear,
                    init,
                );
                params.add(
                    format!("{prefix}{}.bias", 2 * l),
                    vec![fan_out],
                    Layout::Plain,
                    init,
                );
            }
        }
        Ok(Self {
            config,
            widths,
            params,
            pool: BufferPool::default(),
        })
    }

    /// The shape.
    pub fn config(&self) -> &MlpConfig {
        &self.config
    }

    /// The parameters (compute layout; PyTorch names and shapes).
    pub fn params(&self) -> &ParamSet {
        &self.params
    }

    /// The parameters, mutable (for the optimiser).
    pub fn params_mut(&mut self) -> &mut ParamSet {
        &mut self.params
    }

    /// Index in [`Self::params`] of head `h`'s layer `l` weight (`[in, out]`); its bias is the next.
    pub fn weight_index(&self, h: usize, l: usize) -> usize {
        2 * (h * self.config.layers() + l)
    }

    /// Multiply-accumulates of a forward pass over `batch` rows, every head.
    pub fn macs(&self, batch: usize) -> usize {
        self.config.macs_per_sample() * batch
    }

    fn check_input(&self, x: &[f32], batch: usize) -> Result<()> {
        let d = self.config.input_dim;
        if x.len() == batch * d {
            Ok(())
        } else {
            Err(NnError::InputLength {
                what: "x",
                actual: x.len(),
                expected: batch * d,
                layout: format!("B*in = {batch}*{d}"),
            })
        }
    }

    fn output_len(&self, batch: usize) -> usize {
        self.config.heads * batch * self.config.output_dim
    }

    fn check_output(&self, what: &'static str, len: usize, batch: usize) -> Result<()> {
        let expected = self.output_len(batch);
        if len == expected {
            Ok(())
        } else {
            Err(NnError::InputLength {
                what,
                actual: len,
                expected,
                layout: format!(
                    "H*B*out = {}*{batch}*{}",
                    self.config.heads, self.config.output_dim
                ),
            })
        }
    }

    /// Inference: `x` `[B, in]` -> `[H, B, out]` (every head, one call).
    ///
    /// # Errors
    /// [`NnError::InputLength`] if `x` is not `B * in` long.
    pub fn forward(&self, x: &[f32], batch: usize) -> Result<Vec<f32>> {
        let mut out = vec![0.0; self.output_len(batch)];
        self.forward_into(x, batch, &mut out)?;
        Ok(out)
    }

    /// [`Self::forward`] into `out` (`[H, B, out]`; its previous contents are ignored).
    ///
    /// # Errors
    /// [`NnError::InputLength`] if `x` or `out` has the wrong length.
    pub fn forward_into(&self, x: &[f32], batch: usize, out: &mut [f32]) -> Result<()> {
        self.check_input(x, batch)?;
        self.check_output("out", out.len(), batch)?;
        self.forward_rows(Rows::Full(x), batch, out);
        Ok(())
    }

    /// Layer 0's share of `prefix` (the first `k` input features, `0 < k < in`) for every head, to
    /// be passed with rows that all start with it ([`Self::forward_shared_into`]).
    ///
    /// # Errors
    /// [`NnError::InvalidConfig`] if the prefix is empty or not shorter than the input.
    pub fn shared_prefix(&self, prefix: &[f32]) -> Result<SharedPrefix> {
        let (k, d_in, n0) = (prefix.len(), self.config.input_dim, self.widths[1]);
        if k == 0 || k >= d_in {
            return Err(NnError::InvalidConfig {
                field: "prefix",
                value: format!("{k} features"),
                reason: format!("a shared prefix has 1 to {} of the {d_in} inputs", d_in - 1),
            });
        }
        let mut partial = vec![0f32; self.config.heads * n0];
        for (h, dst) in partial.chunks_exact_mut(n0).enumerate() {
            let wi = self.weight_index(h, 0);
            let w = self.params.get(wi); // [in, n0]
            ops::matmul_serial(prefix, false, &w[..k * n0], false, dst, 1, k, n0, 0.0);
            for (v, b) in dst.iter_mut().zip(self.params.get(wi + 1)) {
                *v += b;
            }
        }
        Ok(SharedPrefix {
            features: k,
            width: n0,
            partial,
        })
    }

    fn check_shared(&self, prefix: &SharedPrefix, rest: &[f32], batch: usize) -> Result<()> {
        let (d_in, n0) = (self.config.input_dim, self.widths[1]);
        if prefix.width != n0
            || prefix.partial.len() != self.config.heads * n0
            || prefix.features >= d_in
        {
            return Err(NnError::InvalidConfig {
                field: "prefix",
                value: format!(
                    "{} features, {} heads of width {}",
                    prefix.features,
                    prefix.partial.len() / prefix.width.max(1),
                    prefix.width
                ),
                reason: format!(
                    "made by another network (this one: {d_in} inputs, {} heads of width {n0})",
                    self.config.heads
                ),
            });
        }
        let w = d_in - prefix.features;
        if rest.len() == batch * w {
            Ok(())
        } else {
            Err(NnError::InputLength {
                what: "rest",
                actual: rest.len(),
                expected: batch * w,
                layout: format!("B*(in-k) = {batch}*{w}"),
            })
        }
    }

    /// [`Self::forward_into`] on rows `[prefix, rest]` that all share `prefix`: `rest` `[B, in - k]`
    /// -> `out` `[H, B, out]`. Layer 0 costs `in - k` instead of `in` multiply-adds per output; the
    /// result equals [`Self::forward`] on the whole rows up to float rounding.
    ///
    /// # Errors
    /// [`NnError::InputLength`] if `rest` or `out` has the wrong length, [`NnError::InvalidConfig`]
    /// for a prefix of another network's shape.
    pub fn forward_shared_into(
        &self,
        prefix: &SharedPrefix,
        rest: &[f32],
        batch: usize,
        out: &mut [f32],
    ) -> Result<()> {
        self.check_shared(prefix, rest, batch)?;
        self.check_output("out", out.len(), batch)?;
        self.forward_rows(Rows::Shared(prefix, rest), batch, out);
        Ok(())
    }

    /// Every head on `batch` rows into `out` `[H, B, out]` (lengths checked by the caller).
    fn forward_rows(&self, x: Rows<'_>, batch: usize, out: &mut [f32]) {
        if batch == 0 {
            return;
        }
        let (d_in, d_out) = (self.config.input_dim, self.config.output_dim);
        let widest = self.config.hidden.iter().copied().max().unwrap_or(0);
        // [H, B, out] -> units of one head and at most TILE_ROWS rows.
        out.par_chunks_mut(batch * d_out)
            .enumerate()
            .for_each(|(h, out_h)| {
                out_h
                    .par_chunks_mut(TILE_ROWS * d_out)
                    .enumerate()
                    .for_each(|(t, out_t)| {
                        let rows = out_t.len() / d_out;
                        let x_t = x.tile(t * TILE_ROWS, rows, d_in); // [m, in]
                        self.unit_all_layers(h, x_t, rows, out_t, widest);
                    });
            });
    }

    /// Inference of head `h` only: `x` `[B, in]` -> `out` `[B, out]`, bit-identical to head `h`'s rows
    /// of [`Self::forward`] (the same units on the same rows). A planner that bounds a min over heads
    /// evaluates the heads one at a time and stops early.
    ///
    /// # Errors
    /// [`NnError::InputLength`] if `x` or `out` has the wrong length, [`NnError::InvalidConfig`] if
    /// `h` is not a head.
    pub fn forward_head_into(
        &self,
        h: usize,
        x: &[f32],
        batch: usize,
        out: &mut [f32],
    ) -> Result<()> {
        self.check_input(x, batch)?;
        self.check_head_output(h, out.len(), batch)?;
        self.head_rows(h, Rows::Full(x), out);
        Ok(())
    }

    /// [`Self::forward_head_into`] on rows that share `prefix` (as [`Self::forward_shared_into`]):
    /// bit-identical to head `h`'s rows of [`Self::forward_shared_into`].
    ///
    /// # Errors
    /// As [`Self::forward_head_into`] and [`Self::forward_shared_into`].
    pub fn forward_head_shared_into(
        &self,
        h: usize,
        prefix: &SharedPrefix,
        rest: &[f32],
        batch: usize,
        out: &mut [f32],
    ) -> Result<()> {
        self.check_shared(prefix, rest, batch)?;
        self.check_head_output(h, out.len(), batch)?;
        self.head_rows(h, Rows::Shared(prefix, rest), out);
        Ok(())
    }

    fn check_head_output(&self, h: usize, len: usize, batch: usize) -> Result<()> {
        if h >= self.config.heads {
            return Err(NnError::InvalidConfig {
                field: "head",
                value: h.to_string(),
                reason: format!("the network has {} heads", self.config.heads),
            });
        }
        let d_out = self.config.output_dim;
        if len == batch * d_out {
            Ok(())
        } else {
            Err(NnError::InputLength {
                what: "out",
                actual: len,
                expected: batch * d_out,
                layout: format!("B*out = {batch}*{d_out}"),
            })
        }
    }

    /// Head `h` on the rows of `x` into `out` `[B, out]` (lengths checked by the caller).
    fn head_rows(&self, h: usize, x: Rows<'_>, out: &mut [f32]) {
        let (d_in, d_out) = (self.config.input_dim, self.config.output_dim);
        let widest = self.config.hidden.iter().copied().max().unwrap_or(0);
        out.par_chunks_mut(TILE_ROWS * d_out)
            .enumerate()
            .for_each(|(t, out_t)| {
                let rows = out_t.len() / d_out;
                self.unit_all_layers(h, x.tile(t * TILE_ROWS, rows, d_in), rows, out_t, widest);
            });
    }

    /// One head through every layer on `rows` rows, the hidden activations in two pooled tile buffers.
    fn unit_all_layers(&self, h: usize, x: Rows<'_>, rows: usize, out: &mut [f32], widest: usize) {
        let layers = self.config.layers();
        if layers == 1 {
            self.first_layer(h, x, rows, out);
            return;
        }
        let mut buf = self.pool.take(2 * TILE_ROWS * widest);
        let (mut cur, mut next) = buf.split_at_mut(TILE_ROWS * widest);
        self.first_layer(h, x, rows, &mut cur[..rows * self.widths[1]]);
        for l in 1..layers {
            let (k, n) = (self.widths[l], self.widths[l + 1]);
            let input: &[f32] = &cur[..rows * k];
            if l + 1 == layers {
                self.layer_rows(h, l, input, rows, out);
            } else {
                self.layer_rows(h, l, input, rows, &mut next[..rows * n]);
                std::mem::swap(&mut cur, &mut next);
            }
        }
        self.pool.give(buf);
    }

    /// Head `h`'s layer 0 on `rows` rows: [`Self::layer_rows`] on whole rows, or on a shared prefix's
    /// rows the product of the rest with the weight's last `in - k` rows plus the precomputed share.
    fn first_layer(&self, h: usize, x: Rows<'_>, rows: usize, dst: &mut [f32]) {
        match x {
            Rows::Full(x) => self.layer_rows(h, 0, x, rows, dst),
            Rows::Shared(prefix, rest) => {
                let (d_in, n) = (self.widths[0], self.widths[1]);
                let k = prefix.features;
                let w = self.params.get(self.weight_index(h, 0)); // [in, n0]
                ops::matmul_serial(rest, false, &w[k * n..], false, dst, rows, d_in - k, n, 0.0);
                let share = &prefix.partial[h * n..(h + 1) * n];
                if self.config.layers() == 1 {
                    ops::add_bias(dst, share);
                } else {
                    ops::add_bias_relu(dst, share);
                }
            }
        }
    }

    /// Head `h`'s layer `l` on `rows` rows: `dst = input W + b` (`[m, k] x [k, n]`), ReLU fused on the
    /// hidden layers. The one place a layer is evaluated, so both forwards agree bit for bit.
    fn layer_rows(&self, h: usize, l: usize, input: &[f32], rows: usize, dst: &mut [f32]) {
        let (k, n) = (self.widths[l], self.widths[l + 1]);
        let wi = self.weight_index(h, l);
        ops::matmul_serial(
            input,
            false,
            self.params.get(wi),
            false,
            dst,
            rows,
            k,
            n,
            0.0,
        );
        let bias = self.params.get(wi + 1);
        if l + 1 == self.config.layers() {
            ops::add_bias(dst, bias);
        } else {
            ops::add_bias_relu(dst, bias);
        }
    }

    /// Training forward: as [`Self::forward`] (bit-identical output), keeping the input and the hidden
    /// activations in `cache` for [`Self::backward`].
    ///
    /// # Errors
    /// [`NnError::InputLength`] if `x` is not `B * in` long.
    pub fn forward_cached(
        &self,
        x: &[f32],
        batch: usize,
        cache: &mut MlpCache,
    ) -> Result<Vec<f32>> {
        self.check_input(x, batch)?;
        let heads = self.config.heads;
        cache.prepare(&self.widths, heads, x, batch);
        let mut out = vec![0.0; self.output_len(batch)];
        if batch == 0 {
            return Ok(out);
        }
        let layers = self.config.layers();
        let MlpCache { x: cx, acts, .. } = cache;
        let cx: &[f32] = cx;
        // Units of one head and at most TILE_ROWS rows, each through every layer on one thread (its
        // activations stay in cache from one layer to the next), writing its rows of every hidden
        // activation [H, B, n] and of the output.
        let d_out = self.config.output_dim;
        let mut units: Vec<TrainUnit<'_>> = out
            .chunks_mut(batch * d_out)
            .enumerate()
            .flat_map(|(h, out_h)| {
                out_h
                    .chunks_mut(TILE_ROWS * d_out)
                    .enumerate()
                    .map(move |(t, out_t)| (h, t * TILE_ROWS, Vec::with_capacity(layers), out_t))
            })
            .collect();
        for (l, act) in acts.iter_mut().enumerate() {
            let n = self.widths[l + 1];
            for (unit, rows) in units.iter_mut().zip(
                act.chunks_mut(batch * n)
                    .flat_map(|a_h| a_h.chunks_mut(TILE_ROWS * n)),
            ) {
                unit.2.push(rows);
            }
        }
        units
            .into_par_iter()
            .for_each(|(h, r0, mut hidden, out_t)| {
                let rows = out_t.len() / d_out;
                for l in 0..layers {
                    let k = self.widths[l];
                    let (done, rest) = hidden.split_at_mut(l);
                    let input: &[f32] = if l == 0 {
                        &cx[r0 * k..(r0 + rows) * k]
                    } else {
                        &done[l - 1][..]
                    };
                    if l + 1 == layers {
                        self.layer_rows(h, l, input, rows, out_t);
                    } else {
                        self.layer_rows(h, l, input, rows, &mut rest[0][..]);
                    }
                }
            });
        Ok(out)
    }

    fn check_cache(&self, cache: &MlpCache) -> Result<()> {
        if cache.widths != self.widths || cache.heads != self.config.heads {
            return Err(NnError::Shape {
                what: "MlpCache (filled by another network?)".into(),
                expected: self.widths.clone(),
                actual: cache.widths.clone(),
            });
        }
        Ok(())
    }

    /// Backward pass of the last [`Self::forward_cached`] into `cache`.
    ///
    /// `grad_out` is `d loss / d output`, `[H, B, out]`. Parameter gradients are *added* to `grads`
    /// (shaped like `params().zeros_like()`), so several losses or minibatches accumulate; zero them
    /// between optimiser steps. When `grad_input` is given, `d loss / d x` (`[B, in]`, summed over the
    /// heads) is written into it (overwriting): an actor is trained through a critic's input.
    ///
    /// # Errors
    /// [`NnError::InputLength`] if `grad_out` or `grad_input` has the wrong length,
    /// [`NnError::Shape`] if `grads` is not shaped like the parameters or `cache` is another network's.
    pub fn backward(
        &self,
        cache: &MlpCache,
        grad_out: &[f32],
        grads: &mut [Vec<f32>],
        grad_input: Option<&mut [f32]>,
    ) -> Result<()> {
        if grads.len() != self.params.len() {
            return Err(NnError::Shape {
                what: "gradient list".into(),
                expected: vec![self.params.len()],
                actual: vec![grads.len()],
            });
        }
        for (g, p) in grads.iter().zip(self.params.params()) {
            if g.len() != p.data.len() {
                return Err(NnError::Shape {
                    what: format!("gradient of {}", p.name),
                    expected: vec![p.data.len()],
                    actual: vec![g.len()],
                });
            }
        }
        self.backward_impl(cache, grad_out, Some(grads), grad_input)
    }

    /// `d loss / d x` only (`[B, in]`, summed over the heads, overwriting `grad_input`), skipping the
    /// parameter gradients: for training an actor through a frozen critic.
    ///
    /// # Errors
    /// As [`Self::backward`].
    pub fn input_gradient(
        &self,
        cache: &MlpCache,
        grad_out: &[f32],
        grad_input: &mut [f32],
    ) -> Result<()> {
        self.backward_impl(cache, grad_out, None, Some(grad_input))
    }

    fn backward_impl(
        &self,
        cache: &MlpCache,
        grad_out: &[f32],
        grads: Option<&mut [Vec<f32>]>,
        grad_input: Option<&mut [f32]>,
    ) -> Result<()> {
        self.check_cache(cache)?;
        let batch = cache.batch;
        self.check_output("grad_out", grad_out.len(), batch)?;
        let d_in = self.config.input_dim;
        if let Some(gx) = grad_input.as_deref()
            && gx.len() != batch * d_in
        {
            return Err(NnError::InputLength {
                what: "grad_input",
                actual: gx.len(),
                expected: batch * d_in,
                layout: format!("B*in = {batch}*{d_in}"),
            });
        }
        let heads = self.config.heads;
        let want_input = grad_input.is_some();
        let per_head = 2 * self.config.layers();
        let head_grads: Vec<Option<&mut [Vec<f32>]>> = match grads {
            Some(g) => g.chunks_mut(per_head).map(Some).collect(),
            None => (0..heads).map(|_| None).collect(),
        };
        // Heads in parallel, each head's products on its thread; one head splits its products.
        let split = heads == 1;
        let run = |(h, g): (usize, Option<&mut [Vec<f32>]>)| {
            self.backward_head(cache, h, grad_out, g, want_input, split)
        };
        let gx_heads: Vec<Option<Vec<f32>>> = if split {
            head_grads.into_iter().enumerate().map(run).collect()
        } else {
            head_grads.into_par_iter().enumerate().map(run).collect()
        };
        if let Some(gx) = grad_input {
            gx.fill(0.0);
            for v in gx_heads.into_iter().flatten() {
                ops::add_assign(gx, &v);
                self.pool.give(v);
            }
        }
        Ok(())
    }

    /// One head's backward; returns its `d loss / d x` (a pooled buffer) when asked for.
    fn backward_head(
        &self,
        cache: &MlpCache,
        h: usize,
        grad_out: &[f32],
        mut grads: Option<&mut [Vec<f32>]>,
        want_input: bool,
        split: bool,
    ) -> Option<Vec<f32>> {
        let mm = if split {
            ops::matmul
        } else {
            ops::matmul_serial
        };
        let batch = cache.batch;
        let layers = self.config.layers();
        let d_out = self.config.output_dim;
        let widest = self.config.hidden.iter().copied().max().unwrap_or(0);
        let mut buf = self.pool.take(2 * batch * widest);
        let (mut cur, mut next) = buf.split_at_mut(batch * widest);
        let mut gx = None;
        for l in (0..layers).rev() {
            let (k, n) = (self.widths[l], self.widths[l + 1]);
            // g = d loss / d (pre-activation of layer l's output), [B, n].
            let g: &[f32] = if l + 1 == layers {
                &grad_out[h * batch * d_out..(h + 1) * batch * d_out]
            } else {
                &cur[..batch * n]
            };
            // The layer's input, [B, k]: x or the previous hidden activation (after ReLU).
            let input: &[f32] = if l == 0 {
                &cache.x
            } else {
                &cache.acts[l - 1][h * batch * k..(h + 1) * batch * k]
            };
            if let Some(gr) = grads.as_deref_mut() {
                let (gw, gb) = gr[2 * l..2 * l + 2].split_at_mut(1);
                mm(input, true, g, false, &mut gw[0], k, batch, n, 1.0); // [k, B] x [B, n]
                ops::col_sum_into(g, &mut gb[0]);
            }
            let w = self.params.get(self.weight_index(h, l)); // [k, n]
            if l > 0 {
                let g_prev = &mut next[..batch * k];
                mm(g, false, w, true, g_prev, batch, n, k, 0.0); // [B, n] x [n, k]
                ops::relu_backward(g_prev, input);
                std::mem::swap(&mut cur, &mut next);
            } else if want_input {
                let mut v = self.pool.take(batch * k);
                mm(g, false, w, true, &mut v, batch, n, k, 0.0);
                gx = Some(v);
            }
        }
        self.pool.give(buf);
        gx
    }

    /// Writes the weights to a safetensors file atomically, under PyTorch's names and layouts (a
    /// `state_dict` that loads into the module of the [module docs](self) with `strict=True`), with the
    /// config as JSON in the metadata (`mlp_config`).
    ///
    /// # Errors
    /// [`NnError::Io`] naming the path.
    pub fn save(&self, path: &Path) -> Result<()> {
        let meta =
            std::collections::HashMap::from([("mlp_config".to_owned(), config_json(&self.config))]);
        crate::params::write_safetensors(path, &self.params.torch_tensors(""), Some(meta))
    }

    /// Reads a network of shape `config` from a file written by [`Self::save`] (or PyTorch's
    /// `save_file(module.state_dict())`).
    ///
    /// # Errors
    /// [`NnError::Io`] / [`NnError::Safetensors`] for an unreadable file, [`NnError::MissingTensor`],
    /// [`NnError::Shape`] or [`NnError::UnexpectedTensor`] naming the file and tensor when the file
    /// does not hold exactly this config's tensors, [`NnError::InvalidConfig`] for a bad config.
    pub fn load(config: MlpConfig, path: &Path) -> Result<Self> {
        let mut mlp = Self::zeros(config)?;
        let (tensors, _) = crate::params::read_safetensors(path)?;
        mlp.params.load_from(&tensors, "", path)?;
        let mut extra: Vec<&String> = tensors
            .keys()
            .filter(|k| !mlp.params.params().iter().any(|p| &p.name == *k))
            .collect();
        extra.sort();
        if let Some(name) = extra.first() {
            return Err(NnError::UnexpectedTensor {
                file: path.to_path_buf(),
                name: (*name).clone(),
            });
        }
        Ok(mlp)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn small(heads: usize) -> MlpConfig {
        MlpConfig {
            input_dim: 5,
            hidden: vec![7, 6],
            output_dim: 3,
            heads,
        }
    }

    fn values(n: usize, salt: usize) -> Vec<f32> {
        (0..n)
            .map(|i| (((i * 7919 + salt * 104_729) % 2003) as f32 / 1001.5 - 1.0) * 1.3)
            .collect()
    }

    /// An independent f64 forward on the PyTorch-layout weights (`W [out, in]`): `[H, B, out]`.
    fn reference(torch: &[Vec<f64>], c: &MlpConfig, x: &[f64], batch: usize) -> Vec<f64> {
        let widths = c.widths();
        let layers = c.layers();
        let mut out = Vec::new();
        for h in 0..c.heads {
            for b in 0..batch {
                let mut a: Vec<f64> = x[b * c.input_dim..(b + 1) * c.input_dim].to_vec();
                for l in 0..layers {
                    let (k, n) = (widths[l], widths[l + 1]);
                    let w = &torch[2 * (h * layers + l)];
                    let bias = &torch[2 * (h * layers + l) + 1];
                    let mut y: Vec<f64> = (0..n)
                        .map(|o| bias[o] + (0..k).map(|i| w[o * k + i] * a[i]).sum::<f64>())
                        .collect();
                    if l + 1 < layers {
                        for v in &mut y {
                            *v = v.max(0.0);
                        }
                    }
                    a = y;
                }
                out.extend(a);
            }
        }
        out
    }

    fn torch64(mlp: &Mlp) -> Vec<Vec<f64>> {
        (0..mlp.params().len())
            .map(|i| {
                mlp.params()
                    .torch_values(i)
                    .iter()
                    .map(|&v| f64::from(v))
                    .collect()
            })
            .collect()
    }

    fn loss(out: &[f64], w: &[f32]) -> f64 {
        out.iter().zip(w).map(|(o, &w)| o * f64::from(w)).sum()
    }

    /// Every parameter's and every input's gradient of `sum(w * out)` against central differences of
    /// the f64 reference.
    fn gradient_check(heads: usize) {
        let c = small(heads);
        let batch = 4;
        let mlp = Mlp::new(c.clone(), 3).unwrap();
        let x = values(batch * c.input_dim, 1);
        let w = values(heads * batch * c.output_dim, 2);
        let mut cache = MlpCache::new();
        let out = mlp.forward_cached(&x, batch, &mut cache).unwrap();
        let x64: Vec<f64> = x.iter().map(|&v| f64::from(v)).collect();
        let torch = torch64(&mlp);
        let exact = reference(&torch, &c, &x64, batch);
        for (a, e) in out.iter().zip(&exact) {
            assert!((f64::from(*a) - e).abs() < 1e-5, "forward {a} vs {e}");
        }
        let mut grads = mlp.params().zeros_like();
        let mut gx = vec![f32::NAN; x.len()];
        mlp.backward(&cache, &w, &mut grads, Some(&mut gx)).unwrap();
        let eps = 1e-6;
        let close = |analytic: f32, fd: f64, what: &str| {
            assert!(
                (f64::from(analytic) - fd).abs() <= 1e-5 * (1.0 + fd.abs()),
                "{what}: analytic {analytic} vs finite difference {fd}"
            );
        };
        let mut checked = 0;
        for (i, p) in mlp.params().params().iter().enumerate() {
            // Gradients are in compute layout; compare through the PyTorch layout.
            let mut gp = ParamSet::new();
            gp.add(p.name.clone(), p.torch_shape.clone(), p.layout, p.init);
            gp.get_mut(0).copy_from_slice(&grads[i]);
            let g_torch = gp.torch_values(0);
            for j in 0..torch[i].len() {
                let mut plus = torch.clone();
                plus[i][j] += eps;
                let mut minus = torch.clone();
                minus[i][j] -= eps;
                let fd = (loss(&reference(&plus, &c, &x64, batch), &w)
                    - loss(&reference(&minus, &c, &x64, batch), &w))
                    / (2.0 * eps);
                close(g_torch[j], fd, &format!("{}[{j}]", p.name));
                checked += 1;
            }
        }
        assert_eq!(checked, mlp.params().num_scalars());
        for j in 0..x.len() {
            let mut plus = x64.clone();
            plus[j] += eps;
            let mut minus = x64.clone();
            minus[j] -= eps;
            let fd = (loss(&reference(&torch, &c, &plus, batch), &w)
                - loss(&reference(&torch, &c, &minus, batch), &w))
                / (2.0 * eps);
            close(gx[j], fd, &format!("x[{j}]"));
        }
        // Parameter gradients accumulate; the input gradient is overwritten; input_gradient agrees.
        let first = grads.clone();
        let mut gx2 = vec![5.0; x.len()];
        mlp.backward(&cache, &w, &mut grads, Some(&mut gx2))
            .unwrap();
        for (a, b) in grads.iter().flatten().zip(first.iter().flatten()) {
            // The second product accumulates into the first (bitwise equal only up to rounding).
            assert!(
                (a - 2.0 * b).abs() <= 1e-6 * (1.0 + b.abs()),
                "{a} vs 2 x {b}"
            );
        }
        assert_eq!(gx2, gx);
        let mut gx3 = vec![0.0; x.len()];
        mlp.input_gradient(&cache, &w, &mut gx3).unwrap();
        assert_eq!(gx3, gx);
    }

    #[test]
    fn gradients_match_finite_differences_one_head() {
        gradient_check(1);
    }

    #[test]
    fn gradients_match_finite_differences_three_heads() {
        gradient_check(3);
    }

    #[test]
    fn both_forwards_agree_bit_for_bit_over_many_tiles() {
        let c = MlpConfig {
            input_dim: 9,
            hidden: vec![33, 17],
            output_dim: 4,
            heads: 3,
        };
        let mlp = Mlp::new(c.clone(), 11).unwrap();
        for batch in [1, TILE_ROWS, 2 * TILE_ROWS + 37] {
            let x = values(batch * c.input_dim, 5);
            let a = mlp.forward(&x, batch).unwrap();
            let mut cache = MlpCache::new();
            let b = mlp.forward_cached(&x, batch, &mut cache).unwrap();
            assert_eq!(a, b, "batch {batch}");
            assert_eq!(cache.batch(), batch);
            // Each head's rows equal a one-row evaluation of that sample (units are independent).
            let last = batch - 1;
            let one = mlp
                .forward(&x[last * c.input_dim..(last + 1) * c.input_dim], 1)
                .unwrap();
            for h in 0..c.heads {
                let row = &a[(h * batch + last) * 4..(h * batch + last + 1) * 4];
                for (p, q) in row.iter().zip(&one[h * 4..(h + 1) * 4]) {
                    assert!((p - q).abs() < 1e-5, "head {h}: {p} vs {q}");
                }
            }
        }
        assert!(mlp.forward(&[], 0).unwrap().is_empty());
    }

    #[test]
    fn no_hidden_layer_is_a_linear_map() {
        let c = MlpConfig {
            input_dim: 3,
            hidden: vec![],
            output_dim: 2,
            heads: 2,
        };
        let mlp = Mlp::new(c.clone(), 0).unwrap();
        let x = values(6, 0);
        let out = mlp.forward(&x, 2).unwrap();
        let exact = reference(
            &torch64(&mlp),
            &c,
            &x.iter().map(|&v| f64::from(v)).collect::<Vec<_>>(),
            2,
        );
        for (a, e) in out.iter().zip(&exact) {
            assert!((f64::from(*a) - e).abs() < 1e-6);
        }
        let mut cache = MlpCache::new();
        mlp.forward_cached(&x, 2, &mut cache).unwrap();
        let mut grads = mlp.params().zeros_like();
        let mut gx = vec![0.0; 6];
        mlp.backward(&cache, &[1.0; 8], &mut grads, Some(&mut gx))
            .unwrap();
        // d sum(out) / d x = sum over heads and outputs of the weights.
        let expected: f32 = (0..2)
            .map(|h| {
                mlp.params().get(mlp.weight_index(h, 0))[0..2]
                    .iter()
                    .sum::<f32>()
            })
            .sum();
        assert!((gx[0] - expected).abs() < 1e-6);
    }

    #[test]
    fn same_seed_same_weights_and_heads_differ() {
        let a = Mlp::new(small(3), 7).unwrap();
        let b = Mlp::new(small(3), 7).unwrap();
        let c = Mlp::new(small(3), 8).unwrap();
        assert_eq!(a.params().flat(), b.params().flat());
        assert_ne!(a.params().flat(), c.params().flat());
        let x = values(10, 0);
        assert_eq!(a.forward(&x, 2).unwrap(), b.forward(&x, 2).unwrap());
        assert_ne!(
            a.params().get(a.weight_index(0, 0)),
            a.params().get(a.weight_index(1, 0))
        );
        // PyTorch's default bound, 1/sqrt(fan_in).
        let bound = 1.0 / 5f32.sqrt();
        let w0 = a.params().get(0);
        assert!(w0.iter().all(|v| v.abs() <= bound));
        assert!(w0.iter().any(|v| v.abs() > 0.5 * bound));
    }

    #[test]
    fn names_follow_pytorch() {
        let one = Mlp::new(small(1), 0).unwrap();
        let names: Vec<&str> = one
            .params()
            .params()
            .iter()
            .map(|p| p.name.as_str())
            .collect();
        assert_eq!(
            names,
            [
                "net.0.weight",
                "net.0.bias",
                "net.2.weight",
                "net.2.bias",
                "net.4.weight",
                "net.4.bias"
            ]
        );
        assert_eq!(one.params().params()[0].torch_shape, [7, 5]);
        let three = Mlp::new(small(3), 0).unwrap();
        let p = &three.params().params()[three.weight_index(2, 1)];
        assert_eq!(p.name, "heads.2.net.2.weight");
        assert_eq!(p.torch_shape, [6, 7]);
        assert_eq!(
            three.config().macs_per_sample(),
            3 * (5 * 7 + 7 * 6 + 6 * 3)
        );
    }

    #[test]
    fn save_load_round_trip_and_wrong_configs_name_the_tensor() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("q.safetensors");
        let mlp = Mlp::new(small(3), 4).unwrap();
        mlp.save(&path).unwrap();
        let back = Mlp::load(small(3), &path).unwrap();
        assert_eq!(back.params().flat(), mlp.params().flat());
        let x = values(10, 3);
        assert_eq!(back.forward(&x, 2).unwrap(), mlp.forward(&x, 2).unwrap());
        let (tensors, meta) = crate::params::read_safetensors(&path).unwrap();
        assert_eq!(tensors["heads.1.net.4.weight"].0, [3, 6]);
        assert!(meta["mlp_config"].contains("\"heads\": 3"), "{meta:?}");

        let err = |c: MlpConfig| Mlp::load(c, &path).unwrap_err().to_string();
        let e = err(small(1));
        assert!(
            e.contains("net.0.weight") && e.contains("q.safetensors"),
            "{e}"
        );
        let e = err(small(2));
        assert!(
            e.contains("heads.2.net.0.") && e.contains("unexpected"),
            "{e}"
        );
        let e = err(MlpConfig {
            hidden: vec![7, 8],
            ..small(3)
        });
        assert!(
            e.contains("heads.0.net.2.weight") && e.contains("[8, 7]"),
            "{e}"
        );
        let e = err(MlpConfig {
            hidden: vec![7],
            ..small(3)
        });
        assert!(e.contains("heads.0.net.2.weight"), "{e}");
        let e = Mlp::load(small(3), &dir.path().join("none.safetensors"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("none.safetensors"), "{e}");
        let e = Mlp::new(
            MlpConfig {
                heads: 0,
                ..small(1)
            },
            0,
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("heads"), "{e}");
    }

    #[test]
    fn wrong_lengths_are_errors_not_panics() {
        let mlp = Mlp::new(small(2), 0).unwrap();
        let is_len = |r: Result<()>, what: &str| match r {
            Err(NnError::InputLength { what: w, .. }) => assert_eq!(w, what),
            other => panic!("{what}: {other:?}"),
        };
        is_len(mlp.forward(&[0.0; 9], 2).map(drop), "x");
        is_len(mlp.forward_into(&[0.0; 10], 2, &mut [0.0; 3]), "out");
        let mut cache = MlpCache::new();
        is_len(mlp.forward_cached(&[0.0; 11], 2, &mut cache).map(drop), "x");
        mlp.forward_cached(&[0.0; 10], 2, &mut cache).unwrap();
        let mut grads = mlp.params().zeros_like();
        is_len(
            mlp.backward(&cache, &[0.0; 11], &mut grads, None),
            "grad_out",
        );
        is_len(
            mlp.backward(&cache, &[0.0; 12], &mut grads, Some(&mut [0.0; 9])),
            "grad_input",
        );
        assert!(matches!(
            mlp.backward(&cache, &[0.0; 12], &mut grads[1..], None),
            Err(NnError::Shape { .. })
        ));
        let other = Mlp::new(small(3), 0).unwrap();
        assert!(matches!(
            other.backward(&cache, &[0.0; 18], &mut other.params().zeros_like(), None),
            Err(NnError::Shape { .. })
        ));
    }

    #[test]
    fn a_small_ensemble_learns_a_function() {
        // Regression of y = sin(3 x0) x1 with Adam: the loss falls by 10x (the backward is usable).
        let c = MlpConfig {
            input_dim: 2,
            hidden: vec![32, 32],
            output_dim: 1,
            heads: 2,
        };
        let mut mlp = Mlp::new(c, 1).unwrap();
        let batch = 64;
        let x = values(2 * batch, 9);
        let y: Vec<f32> = x.chunks(2).map(|p| (3.0 * p[0]).sin() * p[1]).collect();
        let mut opt = crate::optim::AdamW::new(
            crate::optim::AdamWConfig {
                lr: 1e-2,
                beta1: 0.9,
                weight_decay: 0.0,
                ..Default::default()
            },
            mlp.params(),
        );
        let mut cache = MlpCache::new();
        let mut grads = mlp.params().zeros_like();
        let mut losses = Vec::new();
        for _ in 0..400 {
            let out = mlp.forward_cached(&x, batch, &mut cache).unwrap();
            let n = out.len() as f32;
            let mut l = 0.0;
            let g: Vec<f32> = out
                .iter()
                .enumerate()
                .map(|(i, o)| {
                    let d = o - y[i % batch];
                    l += d * d / n;
                    2.0 * d / n
                })
                .collect();
            losses.push(l);
            for g in &mut grads {
                g.fill(0.0);
            }
            mlp.backward(&cache, &g, &mut grads, None).unwrap();
            opt.update(mlp.params_mut(), &grads, 1e-2);
        }
        assert!(
            losses[399] < 0.1 * losses[0],
            "{} -> {}",
            losses[0],
            losses[399]
        );
    }
    /// A row's output does not depend on which other rows share its batch, and one head alone equals
    /// that head's rows of the full forward, bit for bit, on the skill library's shapes: a planner that
    /// prunes candidates (evaluates subsets, one head at a time) keeps exactly the values it would
    /// have had without pruning.
    #[test]
    fn rows_and_heads_evaluate_bit_identically_in_any_subset() {
        for (out_dim, heads) in [(1, 8), (48, 1)] {
            let c = MlpConfig {
                input_dim: 100,
                hidden: vec![256, 256],
                output_dim: out_dim,
                heads,
            };
            let mlp = Mlp::new(c, 3).unwrap();
            let batch = 700;
            let x = values(batch * 100, 5);
            let full = mlp.forward(&x, batch).unwrap(); // [H, B, out]
            for rows in [
                vec![0usize],
                vec![3, 9],
                (0..17).collect(),
                (100..357).collect(),
                (0..batch).step_by(3).collect::<Vec<_>>(),
            ] {
                let sub: Vec<f32> = rows
                    .iter()
                    .flat_map(|&r| x[r * 100..(r + 1) * 100].iter().copied())
                    .collect();
                for h in 0..heads {
                    let mut out = vec![0.0; rows.len() * out_dim];
                    mlp.forward_head_into(h, &sub, rows.len(), &mut out)
                        .unwrap();
                    for (i, &r) in rows.iter().enumerate() {
                        let want = &full[(h * batch + r) * out_dim..(h * batch + r + 1) * out_dim];
                        let got = &out[i * out_dim..(i + 1) * out_dim];
                        assert!(
                            want.iter()
                                .zip(got)
                                .all(|(a, b)| a.to_bits() == b.to_bits()),
                            "head {h}, row {r} of a {}-row subset differs",
                            rows.len()
                        );
                    }
                }
            }
            let e = mlp
                .forward_head_into(heads, &x, batch, &mut vec![0.0; batch * out_dim])
                .unwrap_err();
            assert!(e.to_string().contains("head"), "{e}");
        }
    }

    /// Rows that share a prefix: the shared forward equals the whole-row forward up to rounding, and
    /// is itself row- and head-independent bit for bit (so a pruned search over it stays exact).
    #[test]
    fn a_shared_prefix_gives_the_whole_rows_outputs() {
        for (out_dim, heads, hidden) in [(1, 8, vec![256, 256]), (48, 1, vec![64]), (3, 2, vec![])]
        {
            let c = MlpConfig {
                input_dim: 100,
                hidden,
                output_dim: out_dim,
                heads,
            };
            let mlp = Mlp::new(c, 4).unwrap();
            let batch = 600;
            let prefix = values(96, 6);
            let rest = values(batch * 4, 7);
            let x: Vec<f32> = (0..batch)
                .flat_map(|r| prefix.iter().chain(&rest[r * 4..(r + 1) * 4]).copied())
                .collect();
            let whole = mlp.forward(&x, batch).unwrap();
            let shared = mlp.shared_prefix(&prefix).unwrap();
            assert_eq!(shared.features(), 96);
            let mut out = vec![0.0; whole.len()];
            mlp.forward_shared_into(&shared, &rest, batch, &mut out)
                .unwrap();
            for (a, b) in whole.iter().zip(&out) {
                assert!((a - b).abs() <= 1e-5 * (1.0 + a.abs()), "{a} vs {b}");
            }
            assert_ne!(whole, vec![0.0; whole.len()]);
            let rows: Vec<usize> = (5..batch).step_by(7).collect();
            let sub: Vec<f32> = rows
                .iter()
                .flat_map(|&r| rest[r * 4..(r + 1) * 4].iter().copied())
                .collect();
            for h in 0..heads {
                let mut got = vec![0.0; rows.len() * out_dim];
                mlp.forward_head_shared_into(h, &shared, &sub, rows.len(), &mut got)
                    .unwrap();
                for (i, &r) in rows.iter().enumerate() {
                    let want = &out[(h * batch + r) * out_dim..(h * batch + r + 1) * out_dim];
                    assert!(
                        want.iter()
                            .zip(&got[i * out_dim..(i + 1) * out_dim])
                            .all(|(a, b)| a.to_bits() == b.to_bits()),
                        "head {h}, row {r}"
                    );
                }
            }
            // Bad input: an empty or whole-input prefix, a rest of the wrong width, another net's prefix.
            assert!(mlp.shared_prefix(&[]).is_err());
            assert!(mlp.shared_prefix(&values(100, 1)).is_err());
            let e = mlp
                .forward_shared_into(&shared, &rest[..batch * 3], batch, &mut out)
                .unwrap_err();
            assert!(e.to_string().contains("rest"), "{e}");
            let other = Mlp::new(
                MlpConfig {
                    input_dim: 100,
                    hidden: vec![32],
                    output_dim: 1,
                    heads: 1,
                },
                1,
            )
            .unwrap();
            let foreign = other.shared_prefix(&prefix).unwrap();
            let e = mlp
                .forward_shared_into(&foreign, &rest, batch, &mut out)
                .unwrap_err();
            assert!(e.to_string().contains("another network"), "{e}");
        }
    }
}
