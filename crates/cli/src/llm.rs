//! `vigil llm generate|score`: the language models of `vigil-models` on the command line.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context as _;
use clap::{Subcommand, ValueEnum};
use serde_json::json;
use vigil_models::{
    ChatScoring, HttpConfig, LanguageModel, LocalConfig, LocalModel, OpenAiChat, OpenAiCompletions,
    WeightFormat,
};

use crate::util::print_json;

/// Language-model commands.
#[derive(Debug, Subcommand)]
pub enum Command {
    /// Generate text after a prompt.
    Generate {
        /// The prompt.
        #[arg(long)]
        prompt: String,
        /// Most tokens to generate.
        #[arg(long, default_value_t = 64)]
        max_tokens: usize,
        /// Stop before this string (repeatable).
        #[arg(long)]
        stop: Vec<String>,
        /// Sampling temperature; 0 is greedy.
        #[arg(long, default_value_t = 0.0)]
        temperature: f64,
        /// Wrap the prompt in the local model's chat template (one user message).
        #[arg(long)]
        chat: bool,
        /// Print JSON: {"text", "tokens", "finish_reason", "model"}.
        #[arg(long)]
        json: bool,
        #[command(flatten)]
        backend: BackendArgs,
    },
    /// Score candidate continuations of a prompt by their summed token log-probabilities.
    Score {
        /// The prompt.
        #[arg(long)]
        prompt: String,
        /// A candidate continuation (repeatable; the text is appended to the prompt as is).
        #[arg(long = "candidate", required = true)]
        candidates: Vec<String>,
        /// Print JSON: {"model", "scores": [{"candidate", "logprob", "tokens", "token_logprobs"}]}.
        #[arg(long)]
        json: bool,
        #[command(flatten)]
        backend: BackendArgs,
    },
}

/// Which backend.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Backend {
    /// The embedded SmolLM2-135M-Instruct GGUF on the CPU (fetched into the cache on first use).
    Local,
    /// An OpenAI-compatible /completions endpoint (vLLM, llama.cpp server): generation and scoring.
    Openai,
    /// An OpenAI-compatible /chat/completions endpoint: generation; scoring only with
    /// --chat-scoring multiple-choice.
    OpenaiChat,
}

/// Backend options shared by the commands.
#[derive(Debug, clap::Args)]
pub struct BackendArgs {
    /// The model backend.
    #[arg(long, value_enum, default_value_t = Backend::Local)]
    backend: Backend,
    /// Base URL of the HTTP API [default: $VIGIL_LLM_BASE_URL, else http://localhost:8000/v1].
    #[arg(long)]
    base_url: Option<String>,
    /// Model name sent to the HTTP API [default: $VIGIL_LLM_MODEL, else empty].
    #[arg(long)]
    model: Option<String>,
    /// HTTP timeout in seconds.
    #[arg(long, default_value_t = 60.0)]
    timeout_secs: f64,
    /// Retries after 429 / 5xx answers.
    #[arg(long, default_value_t = 3)]
    max_retries: u32,
    /// How the chat backend scores: refuse, or the multiple-choice approximation (docs/llm.md).
    #[arg(long, value_enum, default_value_t = ChatScoringArg::Unsupported)]
    chat_scoring: ChatScoringArg,
    /// Local backend: a GGUF file instead of the embedded default (no sha256 check).
    #[arg(long)]
    gguf: Option<PathBuf>,
    /// Local backend: weights in memory: f32 (dequantised at load, fastest), quantized, mixed.
    #[arg(long, default_value = "f32")]
    weights: String,
    /// Sampling seed (local backend; sent as `seed` to HTTP APIs).
    #[arg(long)]
    seed: Option<u64>,
}

/// `--chat-scoring`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum ChatScoringArg {
    /// `score` fails with a typed error.
    Unsupported,
    /// Ask for the best option's number and read its log-probability.
    MultipleChoice,
}

impl BackendArgs {
    fn http_config(&self) -> HttpConfig {
        let env = |k: &str| std::env::var(k).ok().filter(|v| !v.is_empty());
        let base_url = self
            .base_url
            .clone()
            .or_else(|| env("VIGIL_LLM_BASE_URL"))
            .unwrap_or_else(|| "http://localhost:8000/v1".to_string());
        let model = self
            .model
            .clone()
            .or_else(|| env("VIGIL_LLM_MODEL"))
            .unwrap_or_default();
        let mut c = HttpConfig::new(base_url, model);
        c.timeout_secs = self.timeout_secs;
        c.max_retries = self.max_retries;
        c.seed = self.seed;
        c
    }

    pub(crate) fn build(&self) -> anyhow::Result<Box<dyn LanguageModel>> {
        Ok(match self.backend {
            Backend::Local => {
                let config = LocalConfig {
                    gguf: self.gguf.clone(),
                    weights: self.weights.parse::<WeightFormat>()?,
                    seed: self.seed.unwrap_or(0),
                    ..LocalConfig::default()
                };
                Box::new(LocalModel::from_config(&config).context("loading the local model")?)
            }
            Backend::Openai => Box::new(OpenAiCompletions::new(self.http_config())?),
            Backend::OpenaiChat => {
                let scoring = match self.chat_scoring {
                    ChatScoringArg::Unsupported => ChatScoring::Unsupported,
                    ChatScoringArg::MultipleChoice => ChatScoring::MultipleChoice,
                };
                Box::new(OpenAiChat::new(self.http_config(), scoring)?)
            }
        })
    }
}

/// Runs an llm command.
pub fn run(command: Command) -> anyhow::Result<ExitCode> {
    match command {
        Command::Generate {
            prompt,
            max_tokens,
            stop,
            temperature,
            chat,
            json,
            backend,
        } => {
            let lm = backend.build()?;
            let prompt = if chat && backend.backend == Backend::Local {
                LocalModel::chat_prompt(&prompt)
            } else {
                prompt
            };
            let g = lm.generate(&prompt, &stop, max_tokens, temperature)?;
            if json {
                print_json(&json!({
                    "model": lm.name(),
                    "text": g.text,
                    "tokens": g.tokens,
                    "finish_reason": g.finish_reason,
                }))?;
            } else {
                println!("{}", g.text);
            }
        }
        Command::Score {
            prompt,
            candidates,
            json,
            backend,
        } => {
            let lm = backend.build()?;
            let scores = lm.score_detailed(&prompt, &candidates)?;
            if json {
                let rows: Vec<_> = candidates
                    .iter()
                    .zip(&scores)
                    .map(|(c, s)| {
                        json!({
                            "candidate": c,
                            "logprob": s.logprob,
                            "tokens": s.tokens,
                            "token_logprobs": s.token_logprobs,
                        })
                    })
                    .collect();
                print_json(&json!({ "model": lm.name(), "scores": rows }))?;
            } else {
                for (c, s) in candidates.iter().zip(&scores) {
                    println!("{:>10.4}  {c}", s.logprob);
                }
            }
        }
    }
    Ok(ExitCode::SUCCESS)
}
