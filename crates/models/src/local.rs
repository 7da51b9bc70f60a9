//! [`LocalModel`]: a GGUF llama on candle, by default the embedded SmolLM2-135M-Instruct.

use std::fs::File;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex, PoisonError};

use candle_core::Tensor;
use candle_core::quantized::gguf_file::Content;
use candle_transformers::generation::LogitsProcessor;
use serde::{Deserialize, Serialize};

use crate::fetch::ensure_default_model;
use crate::llama::{
    KvCache, Llama, Logits, WeightFormat, argmax, last_row, token_logprob, token_logprobs,
};
use crate::lm::{
    ContinuationScore, FinishReason, Generation, LanguageModel, check_temperature, cut_at_stop,
};
use crate::tokenizer::GgufTokenizer;
use crate::{ModelError, Result};

/// Options of a [`LocalModel`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LocalConfig {
    /// A GGUF file to load instead of the embedded default (no sha256 check: it is the caller's file).
    /// Default: the embedded SmolLM2-135M-Instruct Q4_1, fetched into the cache on first use.
    pub gguf: Option<PathBuf>,
    /// How weights are held in memory. Default: [`WeightFormat::F32`] (dequantised at load; fastest).
    pub weights: WeightFormat,
    /// Seed of sampling when `temperature > 0`; every call starts from it. Default 0.
    pub seed: u64,
    /// Keep the last prompt's KV cache and start the next call from the tokens both prompts share
    /// (Text2Motion's prompts share their in-context examples, 1,926 tokens). Default true.
    pub reuse_prefix: bool,
}

impl Default for LocalConfig {
    fn default() -> Self {
        Self {
            gguf: None,
            weights: WeightFormat::default(),
            seed: 0,
            reuse_prefix: true,
        }
    }
}

/// Prompts sharing fewer tokens than this with the cached one are prefilled from scratch.
const MIN_REUSED_TOKENS: usize = 8;

/// The last prompt's tokens and their KV cache ([`LocalConfig::reuse_prefix`]).
#[derive(Debug, Default)]
struct PrefixCache {
    tokens: Vec<u32>,
    cache: KvCache,
    /// Prompt tokens served from the cache, over all calls.
    reused: usize,
    /// Prompt tokens fed through the network, over all calls.
    computed: usize,
}

/// A llama GGUF model running on the CPU with candle: generation and continuation scoring.
///
/// Scoring prefills the shared prompt once, then feeds every continuation in one more forward pass
/// over the prompt's KV cache (a block-causal mask keeps continuations from seeing each other). The
/// prompt and each continuation are tokenized separately (the boundary between them is a token
/// boundary), as lm-evaluation-harness does; the continuation's token log-probabilities are summed.
///
/// With [`LocalConfig::reuse_prefix`] (the default) the model keeps the last prompt's KV cache: a
/// call whose prompt starts with the same tokens feeds only the tokens after them. Clones share that
/// cache (behind a mutex).
#[derive(Debug, Clone)]
pub struct LocalModel {
    llama: Llama,
    tokenizer: GgufTokenizer,
    path: PathBuf,
    seed: u64,
    prefix: Option<Arc<Mutex<PrefixCache>>>,
}

/// Per-token log-probabilities of one continuation (token ids and their log-probabilities).
pub type TokenLogprobs = Vec<(u32, f64)>;

impl LocalModel {
    /// The embedded default (SmolLM2-135M-Instruct Q4_1), fetched into the cache if needed, with the
    /// default options.
    ///
    /// # Errors
    /// As [`LocalModel::from_config`].
    pub fn load_default() -> Result<Self> {
        Self::from_config(&LocalConfig::default())
    }

    /// Loads the model a [`LocalConfig`] names.
    ///
    /// # Errors
    /// Fetch errors ([`crate::fetch`]) and those of [`LocalModel::load`].
    pub fn from_config(config: &LocalConfig) -> Result<Self> {
        let path = match &config.gguf {
            Some(p) => p.clone(),
            None => ensure_default_model()?,
        };
        let mut model = Self::load(&path, config.weights)?;
        model.seed = config.seed;
        model.prefix = config
            .reuse_prefix
            .then(|| Arc::new(Mutex::new(PrefixCache::default())));
        Ok(model)
    }

    /// Loads a llama GGUF file.
    ///
    /// # Errors
    /// [`ModelError::Io`], [`ModelError::Gguf`] and tokenizer errors.
    pub fn load(path: &Path, weights: WeightFormat) -> Result<Self> {
        let start = std::time::Instant::now();
        let mut file = File::open(path).map_err(|e| ModelError::io(path, e))?;
        let ct = Content::read(&mut file).map_err(|e| ModelError::gguf(path, e.to_string()))?;
        let tokenizer = GgufTokenizer::from_gguf(&ct)?;
        let llama = Llama::load(path, &ct, weights)?;
        tracing::info!(
            path = %path.display(),
            ?weights,
            secs = start.elapsed().as_secs_f64(),
            "loaded GGUF model"
        );
        Ok(Self {
            llama,
            tokenizer,
            path: path.to_path_buf(),
            seed: 0,
            prefix: None,
        })
    }

    /// The same model with prompt-prefix reuse on or off ([`LocalConfig::reuse_prefix`]; a model
    /// from [`LocalModel::load`] starts without).
    #[must_use]
    pub fn with_prefix_reuse(mut self, on: bool) -> Self {
        self.prefix = on.then(|| Arc::new(Mutex::new(PrefixCache::default())));
        self
    }

    /// Prompt tokens served from the prefix cache and fed through the network over all calls so far
    /// (`(0, 0)` without prefix reuse).
    pub fn prefix_stats(&self) -> (usize, usize) {
        self.prefix.as_ref().map_or((0, 0), |p| {
            let p = p.lock().unwrap_or_else(PoisonError::into_inner);
            (p.reused, p.computed)
        })
    }

    /// [`Self::prefill`], starting from the cached prompt's KV for the tokens both share.
    fn prefill_prompt(&self, tokens: &[u32]) -> Result<(KvCache, Vec<f32>)> {
        let Some(prefix) = &self.prefix else {
            return self.prefill(tokens);
        };
        if tokens.is_empty() {
            return Err(ModelError::EmptyPrompt);
        }
        let mut p = prefix.lock().unwrap_or_else(PoisonError::into_inner);
        let shared = p
            .tokens
            .iter()
            .zip(tokens)
            .take_while(|(a, b)| a == b)
            .count()
            .min(tokens.len() - 1); // at least one token to feed, for the last logits
        let (cache, last) = if shared >= MIN_REUSED_TOKENS {
            let mut cache = p.cache.truncated(shared)?;
            let logits = self
                .llama
                .forward(&tokens[shared..], &mut cache, Logits::Last)?;
            p.reused += shared;
            p.computed += tokens.len() - shared;
            (cache, last_row(&logits)?)
        } else {
            p.computed += tokens.len();
            self.prefill(tokens)?
        };
        p.tokens = tokens.to_vec();
        p.cache = cache.clone();
        Ok((cache, last))
    }

    /// The tokenizer.
    pub fn tokenizer(&self) -> &GgufTokenizer {
        &self.tokenizer
    }

    /// The network.
    pub fn llama(&self) -> &Llama {
        &self.llama
    }

    /// The GGUF file.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// SmolLM2's chat template for one user message, ready for generation of the assistant's answer
    /// (no system message).
    pub fn chat_prompt(user: &str) -> String {
        format!("<|im_start|>user\n{user}<|im_end|>\n<|im_start|>assistant\n")
    }

    /// Feeds `tokens` into a fresh cache; returns it and the last position's logits.
    ///
    /// # Errors
    /// [`ModelError::EmptyPrompt`] for no tokens, and model errors.
    pub fn prefill(&self, tokens: &[u32]) -> Result<(KvCache, Vec<f32>)> {
        if tokens.is_empty() {
            return Err(ModelError::EmptyPrompt);
        }
        let mut cache = KvCache::new();
        let logits = self.llama.forward(tokens, &mut cache, Logits::Last)?;
        Ok((cache, last_row(&logits)?))
    }

    /// Log-probabilities of each continuation's tokens after `prompt` (token ids). With
    /// `share_prefix` the prompt is prefilled once and all continuations are then fed together in one
    /// pass over its cache ([`Llama::forward_branches`]); without, each continuation prefills the
    /// prompt again (for benchmarks and tests: the results are the same).
    ///
    /// # Errors
    /// [`ModelError::EmptyPrompt`] for an empty prompt, and model errors.
    pub fn score_ids(
        &self,
        prompt: &[u32],
        continuations: &[Vec<u32>],
        share_prefix: bool,
    ) -> Result<Vec<TokenLogprobs>> {
        if !share_prefix {
            return continuations
                .iter()
                .map(|cont| {
                    let Some((&first, rest)) = cont.split_first() else {
                        return Ok(Vec::new());
                    };
                    let (mut cache, last) = self.prefill(prompt)?;
                    let mut lps = vec![(first, token_logprob(&last, first))];
                    if !rest.is_empty() {
                        let logits =
                            self.llama
                                .forward(&cont[..cont.len() - 1], &mut cache, Logits::All)?;
                        lps.extend(rest.iter().copied().zip(token_logprobs(&logits, rest)?));
                    }
                    Ok(lps)
                })
                .collect();
        }
        let (cache, last) = self.prefill_prompt(prompt)?;

        // Every continuation but its last token, all in one pass after the shared prompt.
        let branches: Vec<&[u32]> = continuations
            .iter()
            .map(|c| &c[..c.len().saturating_sub(1)])
            .collect();
        let logits = self.llama.forward_branches(&cache, &branches)?;
        continuations
            .iter()
            .zip(logits)
            .map(|(cont, logits)| {
                let Some((&first, rest)) = cont.split_first() else {
                    return Ok(Vec::new());
                };
                let mut lps = vec![(first, token_logprob(&last, first))];
                if let Some(logits) = logits {
                    lps.extend(rest.iter().copied().zip(token_logprobs(&logits, rest)?));
                }
                Ok(lps)
            })
            .collect()
    }

    fn sample(logits: &[f32], sampler: Option<&mut LogitsProcessor>) -> Result<u32> {
        match sampler {
            None => Ok(argmax(logits) as u32),
            Some(s) => Ok(s.sample(&Tensor::new(logits, &candle_core::Device::Cpu)?)?),
        }
    }

    fn is_end(&self, id: u32) -> bool {
        Some(id) == self.tokenizer.eos_id() || self.tokenizer.special_ids().contains(&id)
    }
}

impl LanguageModel for LocalModel {
    fn name(&self) -> String {
        let file = self
            .path
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_default();
        format!("local:{file}")
    }

    /// Generation ends at `max_tokens`, a stop string, or any control token (`<|im_end|>`,
    /// `<|endoftext|>`, `<|im_start|>`, ...).
    fn generate(
        &self,
        prompt: &str,
        stop: &[String],
        max_tokens: usize,
        temperature: f64,
    ) -> Result<Generation> {
        check_temperature(temperature)?;
        let ids = self.tokenizer.encode(prompt)?;
        let mut sampler =
            (temperature > 0.0).then(|| LogitsProcessor::new(self.seed, Some(temperature), None));
        let mut generated: Vec<u32> = Vec::new();
        let mut finish = FinishReason::Length;
        let mut text = String::new();
        if max_tokens > 0 {
            let (mut cache, mut logits) = self.prefill_prompt(&ids)?;
            loop {
                let next = Self::sample(&logits, sampler.as_mut())?;
                if self.is_end(next) {
                    finish = FinishReason::EndOfSequence;
                    break;
                }
                generated.push(next);
                text = self.tokenizer.decode(&generated)?;
                let (cut, stopped) = cut_at_stop(&text, stop);
                if stopped {
                    text = cut.to_string();
                    finish = FinishReason::Stop;
                    break;
                }
                if generated.len() >= max_tokens {
                    break;
                }
                let l = self.llama.forward(&[next], &mut cache, Logits::Last)?;
                logits = last_row(&l)?;
            }
        }
        Ok(Generation {
            text,
            tokens: Some(generated.len()),
            finish_reason: finish,
        })
    }

    fn score_detailed(
        &self,
        prompt: &str,
        continuations: &[String],
    ) -> Result<Vec<ContinuationScore>> {
        let prompt_ids = self.tokenizer.encode(prompt)?;
        if prompt_ids.is_empty() {
            return Err(ModelError::EmptyPrompt);
        }
        let conts: Vec<Vec<u32>> = continuations
            .iter()
            .map(|c| self.tokenizer.encode(c))
            .collect::<Result<_>>()?;
        let longest = conts.iter().map(Vec::len).max().unwrap_or(0);
        let max = self.llama.config().context_length;
        if prompt_ids.len() + longest > max {
            return Err(ModelError::ContextOverflow {
                tokens: prompt_ids.len() + longest,
                max,
            });
        }
        let scored = self.score_ids(&prompt_ids, &conts, true)?;
        Ok(scored
            .into_iter()
            .map(|lps| ContinuationScore {
                logprob: lps.iter().map(|(_, lp)| lp).sum(),
                tokens: lps
                    .iter()
                    .map(|(id, _)| self.tokenizer.token_text(*id))
                    .collect(),
                token_logprobs: lps.iter().map(|(_, lp)| *lp).collect(),
            })
            .collect())
    }
}
