//! Throughput of the local model: prefill and decode tokens per second, and the cost of scoring
//! candidates with a shared prompt cache against one prefill and against independent scorings, all
//! measured in the same run (`vigil bench llm`).

use std::time::Instant;

use serde::Serialize;

use crate::llama::{KvCache, Logits, argmax, last_row};
use crate::{LocalModel, Result};

/// Benchmark sizes.
#[derive(Debug, Clone, Serialize)]
pub struct BenchConfig {
    /// Prompt length in tokens (prefill and scoring).
    pub prompt_tokens: usize,
    /// Tokens generated per decode timing.
    pub decode_tokens: usize,
    /// Timings of each measurement; medians are reported.
    pub repeats: usize,
}

impl Default for BenchConfig {
    fn default() -> Self {
        Self {
            prompt_tokens: 128,
            decode_tokens: 32,
            repeats: 5,
        }
    }
}

/// Median, min and max of a measurement.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct Summary {
    /// Median.
    pub median: f64,
    /// Smallest.
    pub min: f64,
    /// Largest.
    pub max: f64,
}

impl Summary {
    /// Summarises samples (empty: zeros).
    pub fn of(mut v: Vec<f64>) -> Self {
        if v.is_empty() {
            return Self {
                median: 0.0,
                min: 0.0,
                max: 0.0,
            };
        }
        v.sort_by(f64::total_cmp);
        let n = v.len();
        let median = if n % 2 == 1 {
            v[n / 2]
        } else {
            0.5 * (v[n / 2 - 1] + v[n / 2])
        };
        Self {
            median,
            min: v[0],
            max: v[n - 1],
        }
    }
}

/// What `vigil bench llm` reports.
#[derive(Debug, Clone, Serialize)]
pub struct BenchReport {
    /// The sizes used.
    pub config: BenchConfig,
    /// How the weights are held.
    pub weights: crate::WeightFormat,
    /// candle's CPU threads.
    pub threads: usize,
    /// Prefill throughput of a `prompt_tokens` prompt.
    pub prefill_tokens_per_sec: Summary,
    /// Greedy decode throughput (one token per forward pass) after a `prompt_tokens` prompt.
    pub decode_tokens_per_sec: Summary,
    /// Seconds of one prefill of the prompt.
    pub prefill_secs: Summary,
    /// Candidates scored per scoring timing.
    pub candidates: usize,
    /// Their lengths in tokens.
    pub candidate_tokens: Vec<usize>,
    /// Seconds to score the candidates with the prompt prefilled once.
    pub shared_scoring_secs: Summary,
    /// Seconds to score the candidates each with its own prefill.
    pub independent_scoring_secs: Summary,
    /// Median shared scoring time over median prefill time (target <= 1.5).
    pub shared_over_prefill: f64,
    /// Median independent scoring time over median shared scoring time.
    pub independent_over_shared: f64,
}

/// The Text2Motion-style candidates the scoring timings use.
pub const CANDIDATES: [&str; 5] = [
    " pick(hook)",
    " pull(blue_box, hook)",
    " place(red_box, rack)",
    " push(cyan_box, hook, rack)",
    " pick(yellow_box)",
];

fn prompt_ids(model: &LocalModel, tokens: usize) -> Result<Vec<u32>> {
    let base = "Available primitives: ['pick(a)', 'place(a, b)', 'pull(a, hook)', 'push(a, hook, rack)']\n\
                Available scene objects: ['table', 'hook', 'rack', 'red_box', 'blue_box', 'cyan_box']\n\
                Object relationships: ['on(hook, table)', 'on(red_box, table)', 'on(blue_box, rack)']\n\
                Human instruction: put the red box on the rack.\nExecuted action: pick(hook)\n";
    let mut ids = Vec::new();
    while ids.len() < tokens {
        ids.extend(model.tokenizer().encode(base)?);
    }
    ids.truncate(tokens.max(1));
    Ok(ids)
}

/// Runs the benchmark on `model`.
///
/// # Errors
/// Model errors from the forward passes.
pub fn run(model: &LocalModel, config: &BenchConfig) -> Result<BenchReport> {
    // Every timed prefill starts from nothing: no prompt is served from the previous call's cache.
    let model = &model.clone().with_prefix_reuse(false);
    let repeats = config.repeats.max(1);
    let prompt = prompt_ids(model, config.prompt_tokens)?;
    let conts: Vec<Vec<u32>> = CANDIDATES
        .iter()
        .map(|c| model.tokenizer().encode(c))
        .collect::<Result<_>>()?;
    // Warm-up: first-call allocations and thread pools.
    model.prefill(&prompt)?;

    let mut prefill_secs = Vec::new();
    let mut decode_tps = Vec::new();
    let mut shared = Vec::new();
    let mut independent = Vec::new();
    for _ in 0..repeats {
        let t = Instant::now();
        let (mut cache, mut logits): (KvCache, Vec<f32>) = model.prefill(&prompt)?;
        prefill_secs.push(t.elapsed().as_secs_f64());

        let t = Instant::now();
        for _ in 0..config.decode_tokens {
            let next = argmax(&logits) as u32;
            logits = last_row(&model.llama().forward(&[next], &mut cache, Logits::Last)?)?;
        }
        decode_tps.push(config.decode_tokens as f64 / t.elapsed().as_secs_f64().max(1e-12));

        let t = Instant::now();
        model.score_ids(&prompt, &conts, true)?;
        shared.push(t.elapsed().as_secs_f64());
        let t = Instant::now();
        model.score_ids(&prompt, &conts, false)?;
        independent.push(t.elapsed().as_secs_f64());
    }
    let prefill = Summary::of(prefill_secs);
    let shared = Summary::of(shared);
    let independent = Summary::of(independent);
    Ok(BenchReport {
        config: config.clone(),
        weights: model.llama().weight_format(),
        threads: candle_core::utils::get_num_threads(),
        prefill_tokens_per_sec: Summary {
            median: prompt.len() as f64 / prefill.median,
            min: prompt.len() as f64 / prefill.max,
            max: prompt.len() as f64 / prefill.min,
        },
        decode_tokens_per_sec: Summary::of(decode_tps),
        prefill_secs: prefill,
        candidates: conts.len(),
        candidate_tokens: conts.iter().map(Vec::len).collect(),
        shared_scoring_secs: shared,
        independent_scoring_secs: independent,
        shared_over_prefill: shared.median / prefill.median,
        independent_over_shared: independent.median / shared.median,
    })
}

#[cfg(test)]
mod tests {
    use super::Summary;

    #[test]
    fn median_of_odd_and_even() {
        assert_eq!(Summary::of(vec![3.0, 1.0, 2.0]).median, 2.0);
        assert_eq!(Summary::of(vec![4.0, 1.0, 2.0, 3.0]).median, 2.5);
        assert_eq!(Summary::of(vec![]).max, 0.0);
    }
}
