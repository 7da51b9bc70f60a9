//! `vigil llm generate|score|check`: the language models of `vigil-models` on the command line.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context as _;
use clap::{Subcommand, ValueEnum};
use serde_json::json;
use vigil_models::check::{CheckConfig, CheckReport, check_scoring, require_passing};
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
    /// Test whether the backend's scores are the log-probabilities it generates by: greedy
    /// agreement, normalisation and (with --reference) agreement with another backend (docs/llm.md).
    /// Exits 0 when every check passes, 3 when one fails.
    Check {
        /// Also compare each score with this backend's (`local`: the embedded model, or --gguf;
        /// --weights applies).
        #[arg(long, value_enum)]
        reference: Option<Reference>,
        /// Probes and tolerances, a JSON `CheckConfig` (missing fields take the defaults).
        #[arg(long)]
        check_config: Option<PathBuf>,
        /// Print the report as JSON: {"model", "passed", "checks": [{"name", "passed", "detail"}]}.
        #[arg(long)]
        json: bool,
        #[command(flatten)]
        backend: BackendArgs,
    },
}

/// `--reference`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Reference {
    /// The embedded SmolLM2-135M-Instruct GGUF (or --gguf) on the CPU.
    Local,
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

    /// Whether the backend is a server (whose scores `vigil llm check` should vouch for).
    pub(crate) fn is_server(&self) -> bool {
        self.backend != Backend::Local
    }

    fn local(&self) -> anyhow::Result<LocalModel> {
        let config = LocalConfig {
            gguf: self.gguf.clone(),
            weights: self.weights.parse::<WeightFormat>()?,
            seed: self.seed.unwrap_or(0),
            ..LocalConfig::default()
        };
        LocalModel::from_config(&config).context("loading the local model")
    }

    pub(crate) fn build(&self) -> anyhow::Result<Box<dyn LanguageModel>> {
        Ok(match self.backend {
            Backend::Local => Box::new(self.local()?),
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
        Command::Check {
            reference,
            check_config,
            json,
            backend,
        } => return check(reference, check_config.as_deref(), json, &backend),
    }
    Ok(ExitCode::SUCCESS)
}

/// `vigil llm check`.
fn check(
    reference: Option<Reference>,
    check_config: Option<&std::path::Path>,
    json: bool,
    backend: &BackendArgs,
) -> anyhow::Result<ExitCode> {
    let config: CheckConfig = match check_config {
        Some(path) => {
            let text = std::fs::read_to_string(path)
                .with_context(|| format!("reading {}", path.display()))?;
            serde_json::from_str(&text).with_context(|| format!("parsing {}", path.display()))?
        }
        None => CheckConfig::default(),
    };
    let lm = backend.build()?;
    let reference: Option<Box<dyn LanguageModel>> = match reference {
        Some(Reference::Local) => Some(Box::new(backend.local()?)),
        None => None,
    };
    let report = check_scoring(lm.as_ref(), reference.as_deref(), &config)
        .with_context(|| format!("checking {}", lm.name()))?;
    if json {
        print_json(&report)?;
    } else {
        print_report(&report);
    }
    Ok(match require_passing(&report) {
        Ok(()) => ExitCode::SUCCESS,
        Err(err) => {
            eprintln!("error: {err}");
            ExitCode::from(3)
        }
    })
}

fn print_report(report: &CheckReport) {
    println!("model: {}", report.model);
    for c in &report.checks {
        let verdict = if c.passed { "pass" } else { "FAIL" };
        println!("{:<20} {verdict:<4}  {}", c.name, c.detail);
    }
    if report.passed {
        println!("verdict: PASS: the scores are the log-probabilities the model generates by");
    } else {
        println!(
            "verdict: FAIL ({}): do not plan with these scores",
            report.failed().join(", ")
        );
    }
}
