//! A llama forward pass over GGUF weights on candle, with an explicit, clonable KV cache.
//!
//! candle-transformers' `quantized_llama::ModelWeights` returns only the last position's logits and
//! keeps its KV cache inside the model; scoring needs the logits of every continuation token and one
//! prompt cache shared by several continuations. [`Llama`] holds only immutable weights; the state of a
//! sequence is a [`KvCache`] the caller owns, and cloning one is cheap (tensors are reference counted and
//! never written in place), so a prompt is prefilled once and its cache extended by each continuation.
//!
//! The layer maths follows candle-transformers' quantised llama (RMSNorm, interleaved RoPE as in
//! llama.cpp's GGUF layout for `llama`, grouped-query attention, SwiGLU MLP, tied output embedding when
//! `output.weight` is absent). Attention computes grouped-query attention without copying the keys and
//! values per head: the query heads that share a KV head are stacked along the sequence axis.

use std::fs::File;
use std::path::Path;
use std::sync::Arc;

use candle_core::quantized::gguf_file::Content;
use candle_core::quantized::{QMatMul, QTensor};
use candle_core::{DType, Device, Module as _, Tensor};
use serde::{Deserialize, Serialize};

use crate::{ModelError, Result};

/// How the weight matrices are held in memory.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum WeightFormat {
    /// Dequantised to f32 at load (~4 bytes per weight, ~540 MB for SmolLM2-135M): candle's f32 matmul
    /// (gemm) picks its SIMD kernels at run time and uses every core. The default: measured fastest for
    /// prefill and decode on this model (docs/llm.md).
    #[default]
    F32,
    /// As stored in the file (Q4_1, Q8_0): least memory. candle's Q4_1 kernel is scalar, so this is
    /// slow for prefill.
    Quantized,
    /// Both: f32 for prompts (several rows), quantised for single-token decode steps.
    Mixed,
    /// Dequantised to f16 at load (half the memory of f32); activations are cast to f16 for each
    /// matmul.
    F16,
}

impl std::str::FromStr for WeightFormat {
    type Err = ModelError;
    fn from_str(s: &str) -> Result<Self> {
        match s {
            "f32" => Ok(Self::F32),
            "quantized" | "q" => Ok(Self::Quantized),
            "mixed" => Ok(Self::Mixed),
            "f16" => Ok(Self::F16),
            other => Err(ModelError::InvalidArgument {
                name: "weight format",
                reason: format!("`{other}`: expected f32, f16, quantized or mixed"),
            }),
        }
    }
}

/// Hyper-parameters read from the GGUF metadata (`llama.*`).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct LlamaConfig {
    /// Transformer blocks.
    pub n_layer: usize,
    /// Hidden size.
    pub n_embd: usize,
    /// Query heads.
    pub n_head: usize,
    /// Key/value heads.
    pub n_kv_head: usize,
    /// Per-head size.
    pub head_dim: usize,
    /// Vocabulary size (rows of the embedding).
    pub vocab_size: usize,
    /// Context length the model was trained for.
    pub context_length: usize,
    /// RMSNorm epsilon.
    pub rms_norm_eps: f64,
    /// RoPE base frequency.
    pub rope_freq_base: f32,
}

/// One weight matrix `[out, in]`, quantised, dequantised or both.
#[derive(Debug, Clone)]
struct Linear {
    quantized: Option<QMatMul>,
    dense: Option<QMatMul>,
}

impl Linear {
    fn new(qt: QTensor, format: WeightFormat, device: &Device) -> Result<Self> {
        let dense = match format {
            WeightFormat::F32 | WeightFormat::Mixed => {
                Some(QMatMul::Tensor(qt.dequantize(device)?))
            }
            WeightFormat::F16 => Some(QMatMul::TensorF16(qt.dequantize_f16(device)?)),
            WeightFormat::Quantized => None,
        };
        let quantized = match format {
            WeightFormat::Quantized | WeightFormat::Mixed => Some(QMatMul::QTensor(Arc::new(qt))),
            WeightFormat::F32 | WeightFormat::F16 => None,
        };
        Ok(Self { quantized, dense })
    }

    /// `xs [n, in] -> [n, out]`; `n > 1` prefers the dense weights, `n == 1` the quantised ones.
    ///
    /// # Errors
    /// [`ModelError::ContextOverflow`] past the context length, [`ModelError::InvalidArgument`]
    /// for no tokens, and candle errors.
    fn forward(&self, xs: &Tensor) -> Result<Tensor> {
        let rows = xs.dim(0)?;
        let w = match (&self.quantized, &self.dense) {
            (Some(q), Some(d)) => {
                if rows > 1 {
                    d
                } else {
                    q
                }
            }
            (Some(w), None) | (None, Some(w)) => w,
            (None, None) => unreachable!("a Linear always holds one of its forms"),
        };
        Ok(w.forward(xs)?)
    }
}

#[derive(Debug, Clone)]
struct Layer {
    attn_norm: Tensor,
    wq: Linear,
    wk: Linear,
    wv: Linear,
    wo: Linear,
    ffn_norm: Tensor,
    w_gate: Linear,
    w_up: Linear,
    w_down: Linear,
}

/// Which positions' logits a forward pass returns.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Logits {
    /// Only the last position's: `[1, vocab]`.
    Last,
    /// Every position's: `[n, vocab]`.
    All,
}

/// The keys and values of the tokens seen so far, per layer. Cheap to clone.
#[derive(Debug, Clone, Default)]
pub struct KvCache {
    // Per layer: k, v as [n_kv_head, len, head_dim].
    layers: Vec<(Tensor, Tensor)>,
    len: usize,
}

impl KvCache {
    /// An empty cache.
    pub fn new() -> Self {
        Self::default()
    }

    /// Tokens in the cache (the position of the next token).
    pub fn len(&self) -> usize {
        self.len
    }

    /// Whether no token has been fed.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// The cache of the first `len` tokens only (a view; `len` is capped at [`Self::len`]). Feeding
    /// tokens after it gives what feeding them after those `len` tokens from scratch gives.
    ///
    /// # Errors
    /// candle errors.
    pub fn truncated(&self, len: usize) -> Result<Self> {
        let len = len.min(self.len);
        let layers = self
            .layers
            .iter()
            .map(|(k, v)| Ok((k.narrow(1, 0, len)?, v.narrow(1, 0, len)?)))
            .collect::<Result<_>>()?;
        Ok(Self { layers, len })
    }
}

/// Llama weights loaded from a GGUF file.
#[derive(Debug, Clone)]
pub struct Llama {
    config: LlamaConfig,
    format: WeightFormat,
    embedding: Tensor, // [vocab, n_embd]
    layers: Vec<Layer>,
    output_norm: Tensor,
    output: Linear,
    cos: Tensor, // [context, head_dim / 2]
    sin: Tensor,
    device: Device,
}

fn md_u32(ct: &Content, path: &Path, key: &str) -> Result<usize> {
    ct.metadata
        .get(key)
        .ok_or_else(|| ModelError::gguf(path, format!("missing metadata `{key}`")))?
        .to_u32()
        .map(|v| v as usize)
        .map_err(|e| ModelError::gguf(path, format!("metadata `{key}`: {e}")))
}

fn md_f32(ct: &Content, key: &str) -> Option<f32> {
    ct.metadata.get(key).and_then(|v| v.to_f32().ok())
}

impl Llama {
    /// Loads a llama GGUF (`general.architecture = llama`), keeping the weights in `format`.
    ///
    /// # Errors
    /// [`ModelError::Gguf`] for an unsupported architecture or missing tensors and metadata.
    pub fn load(path: &Path, ct: &Content, format: WeightFormat) -> Result<Self> {
        let device = Device::Cpu;
        let arch = ct
            .metadata
            .get("general.architecture")
            .and_then(|v| v.to_string().ok())
            .cloned()
            .unwrap_or_default();
        if arch != "llama" {
            return Err(ModelError::gguf(
                path,
                format!("architecture `{arch}` is not supported (only llama)"),
            ));
        }
        let n_head = md_u32(ct, path, "llama.attention.head_count")?;
        let n_kv_head = md_u32(ct, path, "llama.attention.head_count_kv")?;
        let n_embd = md_u32(ct, path, "llama.embedding_length")?;
        let config = LlamaConfig {
            n_layer: md_u32(ct, path, "llama.block_count")?,
            n_embd,
            n_head,
            n_kv_head,
            head_dim: n_embd / n_head.max(1),
            vocab_size: 0,
            context_length: md_u32(ct, path, "llama.context_length").unwrap_or(2048),
            rms_norm_eps: md_f32(ct, "llama.attention.layer_norm_rms_epsilon").unwrap_or(1e-5)
                as f64,
            rope_freq_base: md_f32(ct, "llama.rope.freq_base").unwrap_or(10_000.0),
        };
        if n_head == 0 || n_kv_head == 0 || n_head % n_kv_head != 0 || n_embd % n_head != 0 {
            return Err(ModelError::gguf(
                path,
                format!("inconsistent heads: {n_head} heads, {n_kv_head} kv heads, {n_embd} wide"),
            ));
        }
        let mut file = File::open(path).map_err(|e| ModelError::io(path, e))?;
        let mut tensor = |name: &str| -> Result<QTensor> {
            ct.tensor(&mut file, name, &device)
                .map_err(|e| ModelError::gguf(path, format!("tensor `{name}`: {e}")))
        };
        let embedding_q = tensor("token_embd.weight")?;
        let embedding = embedding_q.dequantize(&device)?;
        let output_norm = tensor("output_norm.weight")?.dequantize(&device)?;
        let output_q = match tensor("output.weight") {
            Ok(t) => t,
            Err(_) => embedding_q, // tied embeddings
        };
        let output = Linear::new(output_q, format, &device)?;
        let mut layers = Vec::with_capacity(config.n_layer);
        for i in 0..config.n_layer {
            let p = format!("blk.{i}");
            let mut lin = |name: &str| -> Result<Linear> {
                Linear::new(tensor(&format!("{p}.{name}.weight"))?, format, &device)
            };
            layers.push(Layer {
                wq: lin("attn_q")?,
                wk: lin("attn_k")?,
                wv: lin("attn_v")?,
                wo: lin("attn_output")?,
                w_gate: lin("ffn_gate")?,
                w_up: lin("ffn_up")?,
                w_down: lin("ffn_down")?,
                attn_norm: tensor(&format!("{p}.attn_norm.weight"))?.dequantize(&device)?,
                ffn_norm: tensor(&format!("{p}.ffn_norm.weight"))?.dequantize(&device)?,
            });
        }
        let vocab_size = embedding.dim(0)?;
        let config = LlamaConfig {
            vocab_size,
            ..config
        };
        let (cos, sin) = rope_tables(
            config.head_dim,
            config.context_length,
            config.rope_freq_base,
            &device,
        )?;
        Ok(Self {
            config,
            format,
            embedding,
            layers,
            output_norm,
            output,
            cos,
            sin,
            device,
        })
    }

    /// The model's hyper-parameters.
    pub fn config(&self) -> &LlamaConfig {
        &self.config
    }

    /// How the weights are held.
    pub fn weight_format(&self) -> WeightFormat {
        self.format
    }

    /// Feeds `tokens` after the tokens already in `cache` (which it extends) and returns logits as
    /// `[1, vocab]` ([`Logits::Last`]) or `[tokens.len(), vocab]` ([`Logits::All`]).
    ///
    /// # Shapes
    /// tokens `[n]` -> hidden `[n, n_embd]` -> logits `[n | 1, vocab]`.
    ///
    /// # Errors
    /// [`ModelError::ContextOverflow`] past the context length, [`ModelError::InvalidArgument`]
    /// for no tokens, and candle errors.
    pub fn forward(&self, tokens: &[u32], cache: &mut KvCache, logits: Logits) -> Result<Tensor> {
        let n = tokens.len();
        if n == 0 {
            return Err(ModelError::InvalidArgument {
                name: "tokens",
                reason: "forward needs at least one token".to_string(),
            });
        }
        let pos = cache.len;
        self.check_context(pos + n)?;
        let rep = self.config.n_head / self.config.n_kv_head;
        let mask = if n > 1 {
            Some(causal_mask(n, pos, rep, &self.device)?) // [rep * n, pos + n]
        } else {
            None
        };
        let cos = self.cos.narrow(0, pos, n)?;
        let sin = self.sin.narrow(0, pos, n)?;
        let (x, layers) = self.blocks(tokens, cache, mask.as_ref(), &cos, &sin)?;
        cache.layers = layers;
        cache.len = pos + n;
        let x = match logits {
            Logits::Last => x.narrow(0, n - 1, 1)?,
            Logits::All => x,
        };
        self.head(&x)
    }

    /// Feeds several continuations ("branches") of the sequence in `prefix` in one forward pass and
    /// returns each branch's logits `[branch.len(), vocab]` (empty branches give `None`). Every branch
    /// token attends to the prefix and to its own branch's earlier tokens only (a block-causal mask),
    /// so the result equals feeding each branch after its own copy of the prefix, at the cost of one
    /// pass over the weights. `prefix` is not extended.
    ///
    /// # Errors
    /// [`ModelError::ContextOverflow`] past the context length, and candle errors.
    pub fn forward_branches(
        &self,
        prefix: &KvCache,
        branches: &[&[u32]],
    ) -> Result<Vec<Option<Tensor>>> {
        let p = prefix.len;
        let longest = branches.iter().map(|b| b.len()).max().unwrap_or(0);
        if longest == 0 {
            return Ok(vec![None; branches.len()]);
        }
        self.check_context(p + longest)?;
        let tokens: Vec<u32> = branches.iter().flat_map(|b| b.iter().copied()).collect();
        let m = tokens.len();
        let positions: Vec<u32> = branches
            .iter()
            .flat_map(|b| (0..b.len()).map(move |j| (p + j) as u32))
            .collect();
        let positions = Tensor::new(positions.as_slice(), &self.device)?;
        let cos = self.cos.index_select(&positions, 0)?;
        let sin = self.sin.index_select(&positions, 0)?;
        let rep = self.config.n_head / self.config.n_kv_head;
        let lens: Vec<usize> = branches.iter().map(|b| b.len()).collect();
        let mask = branch_mask(&lens, p, rep, &self.device)?; // [rep * m, p + m]
        let (x, _) = self.blocks(&tokens, prefix, Some(&mask), &cos, &sin)?;
        let logits = self.head(&x)?; // [m, vocab]
        let mut out = Vec::with_capacity(branches.len());
        let mut start = 0;
        for &len in &lens {
            out.push(if len == 0 {
                None
            } else {
                Some(logits.narrow(0, start, len)?)
            });
            start += len;
        }
        debug_assert_eq!(start, m);
        Ok(out)
    }

    fn check_context(&self, tokens: usize) -> Result<()> {
        if tokens > self.config.context_length {
            return Err(ModelError::ContextOverflow {
                tokens,
                max: self.config.context_length,
            });
        }
        Ok(())
    }

    /// The transformer blocks over `tokens` after `cache`; returns the hidden states `[n, D]` and each
    /// layer's keys and values (cache and new tokens).
    fn blocks(
        &self,
        tokens: &[u32],
        cache: &KvCache,
        mask: Option<&Tensor>,
        cos: &Tensor,
        sin: &Tensor,
    ) -> Result<(Tensor, Vec<(Tensor, Tensor)>)> {
        let ids = Tensor::new(tokens, &self.device)?;
        let mut x = self.embedding.index_select(&ids, 0)?; // [n, D]
        let eps = self.config.rms_norm_eps as f32;
        let mut layers = Vec::with_capacity(self.layers.len());
        for (li, layer) in self.layers.iter().enumerate() {
            let h = candle_nn::ops::rms_norm(&x, &layer.attn_norm, eps)?;
            let (attn, kv) = self.attention(layer, &h, cache.layers.get(li), mask, cos, sin)?;
            layers.push(kv);
            x = (x + attn)?;
            let h = candle_nn::ops::rms_norm(&x, &layer.ffn_norm, eps)?;
            let gate = candle_nn::ops::silu(&layer.w_gate.forward(&h)?)?;
            let up = layer.w_up.forward(&h)?;
            x = (x + layer.w_down.forward(&(gate * up)?)?)?;
        }
        Ok((x, layers))
    }

    /// Final norm and output projection: `[n, D] -> [n, vocab]`.
    fn head(&self, x: &Tensor) -> Result<Tensor> {
        let eps = self.config.rms_norm_eps as f32;
        let x = candle_nn::ops::rms_norm(x, &self.output_norm, eps)?;
        self.output.forward(&x)
    }

    /// Self-attention of `h [n, D]`; returns the output `[n, D]` and the layer's extended cache.
    fn attention(
        &self,
        layer: &Layer,
        h: &Tensor,
        past: Option<&(Tensor, Tensor)>,
        mask: Option<&Tensor>,
        cos: &Tensor,
        sin: &Tensor,
    ) -> Result<(Tensor, (Tensor, Tensor))> {
        let c = &self.config;
        let n = h.dim(0)?;
        let (nh, nkv, hd) = (c.n_head, c.n_kv_head, c.head_dim);
        let rep = nh / nkv;
        let heads = |t: Tensor, k: usize| -> Result<Tensor> {
            // [n, k * hd] -> [1, k, n, hd]
            Ok(t.reshape((n, k, hd))?
                .transpose(0, 1)?
                .contiguous()?
                .unsqueeze(0)?)
        };
        let q = heads(layer.wq.forward(h)?, nh)?;
        let k = heads(layer.wk.forward(h)?, nkv)?;
        let v = heads(layer.wv.forward(h)?, nkv)?.squeeze(0)?;
        let q = candle_nn::rotary_emb::rope_i(&q, cos, sin)?.squeeze(0)?; // [nh, n, hd]
        let k = candle_nn::rotary_emb::rope_i(&k, cos, sin)?.squeeze(0)?; // [nkv, n, hd]
        let (k, v) = match past {
            Some((pk, pv)) => (Tensor::cat(&[pk, &k], 1)?, Tensor::cat(&[pv, &v], 1)?),
            None => (k, v),
        };
        // Query heads h = j * rep + r share kv head j: stack them along the sequence axis.
        let q = q.reshape((nkv, rep * n, hd))?; // [nkv, rep * n, hd]
        let scale = 1.0 / (hd as f64).sqrt();
        let att = (q.matmul(&k.t()?)? * scale)?; // [nkv, rep * n, T]
        let att = match mask {
            Some(m) => att.broadcast_add(m)?,
            None => att,
        };
        let att = candle_nn::ops::softmax_last_dim(&att)?;
        let y = att.matmul(&v)?; // [nkv, rep * n, hd]
        let y = y
            .reshape((nh, n, hd))?
            .transpose(0, 1)?
            .contiguous()?
            .reshape((n, nh * hd))?;
        Ok((layer.wo.forward(&y)?, (k, v)))
    }
}

/// Additive causal mask `[rep * n, pos + n]`: row `r * n + i` (query `pos + i`) sees keys `0..=pos + i`.
fn causal_mask(n: usize, pos: usize, rep: usize, device: &Device) -> Result<Tensor> {
    let t = pos + n;
    let mut data = vec![0f32; rep * n * t];
    for r in 0..rep {
        for i in 0..n {
            let row = &mut data[(r * n + i) * t..(r * n + i + 1) * t];
            for v in &mut row[pos + i + 1..] {
                *v = f32::NEG_INFINITY;
            }
        }
    }
    Ok(Tensor::from_vec(data, (rep * n, t), device)?)
}

/// Additive block-causal mask `[rep * m, pos + m]` for branches of lengths `lens` (m = their sum) after
/// a shared prefix of `pos` tokens: a branch token sees the prefix and its own branch up to itself.
fn branch_mask(lens: &[usize], pos: usize, rep: usize, device: &Device) -> Result<Tensor> {
    let m: usize = lens.iter().sum();
    let t = pos + m;
    let mut data = vec![f32::NEG_INFINITY; rep * m * t];
    for r in 0..rep {
        let mut start = 0;
        for &len in lens {
            for j in 0..len {
                let row = r * m + start + j;
                let row = &mut data[row * t..(row + 1) * t];
                row[..pos].fill(0.0);
                row[pos + start..=pos + start + j].fill(0.0);
            }
            start += len;
        }
    }
    Ok(Tensor::from_vec(data, (rep * m, t), device)?)
}

fn rope_tables(
    head_dim: usize,
    context: usize,
    base: f32,
    device: &Device,
) -> Result<(Tensor, Tensor)> {
    let inv_freq: Vec<f32> = (0..head_dim)
        .step_by(2)
        .map(|i| 1.0 / base.powf(i as f32 / head_dim as f32))
        .collect();
    let half = inv_freq.len();
    let inv_freq = Tensor::from_vec(inv_freq, (1, half), device)?;
    let positions = Tensor::arange(0u32, context as u32, device)?
        .to_dtype(DType::F32)?
        .reshape((context, 1))?;
    let angles = positions.matmul(&inv_freq)?; // [context, half]
    Ok((angles.cos()?, angles.sin()?))
}

/// Log-softmax of each row of `logits [n, vocab]`, in f64.
///
/// # Errors
/// Candle errors when `logits` is not 2-D.
pub fn log_softmax_rows(logits: &Tensor) -> Result<Vec<Vec<f64>>> {
    let rows: Vec<Vec<f32>> = logits.to_dtype(DType::F32)?.to_vec2()?;
    Ok(rows.into_iter().map(|r| log_softmax(&r)).collect())
}

/// Log-softmax of one row, in f64.
pub fn log_softmax(row: &[f32]) -> Vec<f64> {
    let max = row.iter().copied().fold(f32::NEG_INFINITY, f32::max) as f64;
    let sum: f64 = row.iter().map(|&v| (v as f64 - max).exp()).sum();
    let lse = max + sum.ln();
    row.iter().map(|&v| v as f64 - lse).collect()
}

/// `log_softmax(row)[token]` without materialising the whole row in f64.
pub fn token_logprob(row: &[f32], token: u32) -> f64 {
    let max = row.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    // f64 accumulation: an f32 sum over 49k terms shifts log-probabilities by ~1e-4 per token.
    let sum: f64 = row.iter().map(|&v| ((v - max) as f64).exp()).sum();
    let lse = max as f64 + sum.ln();
    row.get(token as usize)
        .map_or(f64::NEG_INFINITY, |&v| v as f64 - lse)
}

/// Log-probabilities of `tokens[i]` under row `i` of `logits [n, vocab]` (n = tokens.len()).
///
/// # Errors
/// Candle errors when `logits` is not 2-D.
pub fn token_logprobs(logits: &Tensor, tokens: &[u32]) -> Result<Vec<f64>> {
    let rows: Vec<Vec<f32>> = logits.to_dtype(DType::F32)?.to_vec2()?;
    Ok(rows
        .iter()
        .zip(tokens)
        .map(|(row, &t)| token_logprob(row, t))
        .collect())
}

/// The index of the largest value (the first on ties).
pub fn argmax(row: &[f32]) -> usize {
    let mut best = 0;
    for (i, &v) in row.iter().enumerate() {
        if v > row[best] {
            best = i;
        }
    }
    best
}

/// `logits [1, vocab]` or `[vocab]` as a vector.
pub(crate) fn last_row(logits: &Tensor) -> Result<Vec<f32>> {
    let l = logits.to_dtype(DType::F32)?;
    let l = if l.rank() == 2 { l.squeeze(0)? } else { l };
    Ok(l.to_vec1()?)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mask_rows_see_their_prefix() {
        let m = causal_mask(2, 1, 2, &Device::Cpu).unwrap();
        let v: Vec<Vec<f32>> = m.to_vec2().unwrap();
        let inf = f32::NEG_INFINITY;
        assert_eq!(
            v,
            vec![
                vec![0., 0., inf],
                vec![0., 0., 0.],
                vec![0., 0., inf],
                vec![0., 0., 0.]
            ]
        );
    }

    #[test]
    fn branch_mask_is_block_causal() {
        let m = branch_mask(&[2, 1], 1, 1, &Device::Cpu).unwrap();
        let v: Vec<Vec<f32>> = m.to_vec2().unwrap();
        let x = f32::NEG_INFINITY;
        assert_eq!(
            v,
            vec![vec![0., 0., x, x], vec![0., 0., 0., x], vec![0., x, x, 0.]]
        );
    }

    #[test]
    fn model_and_cache_are_send_and_sync() {
        fn is<T: Send + Sync>() {}
        is::<Llama>();
        is::<KvCache>();
    }

    #[test]
    fn log_softmax_normalises() {
        let lp = log_softmax(&[1.0, 2.0, 3.0]);
        let total: f64 = lp.iter().map(|v| v.exp()).sum();
        assert!((total - 1.0).abs() < 1e-12);
        assert!((token_logprob(&[1.0, 2.0, 3.0], 1) - lp[1]).abs() < 1e-6);
        assert_eq!(argmax(&[1.0, 3.0, 3.0]), 1);
    }
}
