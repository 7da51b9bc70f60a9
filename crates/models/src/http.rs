//! OpenAI-compatible HTTP backends: completions ([`OpenAiCompletions`]) and chat completions
//! ([`OpenAiChat`]).
//!
//! Scoring needs the log-probabilities of tokens the caller gives, not of tokens the model generates.
//! The completions endpoint returns them with `echo: true` and `logprobs` (vLLM and OpenAI-style
//! servers): the prompt and each continuation are sent as one text, and the continuation's tokens are
//! those whose text offset lies past the prompt (a token that straddles the boundary counts as the
//! continuation's). The chat endpoint cannot return them: [`OpenAiChat`] either refuses
//! ([`ChatScoring::Unsupported`], a typed [`ModelError::ScoringUnsupported`]) or, when the caller opts
//! in, approximates ([`ChatScoring::MultipleChoice`]).
//!
//! Every request has a timeout; 429 and 5xx answers are retried with exponential backoff (honouring
//! `Retry-After`) up to [`HttpConfig::max_retries`] times; timeouts, connection failures and other
//! statuses are not retried. All of them, and 2xx answers that are not the expected JSON, are typed
//! [`ModelError`]s.
//!
//! Some servers take one prompt per request (llama-cpp-python's server answers a list of prompts with
//! HTTP 500). [`OpenAiCompletions`] sends all continuations as one list first; when the server refuses
//! it (see [`refuses_list`]) or answers with fewer choices than prompts, it scores that call one prompt
//! per request and keeps doing so for the life of the backend (and its clones).

use std::fmt::Write as _;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::Duration;

use serde::{Deserialize, Serialize};
use serde_json::{Value, json};

use crate::lm::{
    ContinuationScore, FinishReason, Generation, LanguageModel, check_temperature, cut_at_stop,
};
use crate::{ModelError, Result};

/// Environment variable read for the API key (before `OPENAI_API_KEY`).
pub const API_KEY_ENV: &str = "VIGIL_LLM_API_KEY";

/// Connection options of an HTTP backend.
///
/// `Debug` prints the API key as `Some("[redacted]")`; serialising skips it.
#[derive(Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct HttpConfig {
    /// Base URL up to the API version, e.g. `http://localhost:8000/v1` (vLLM) or
    /// `https://api.openai.com/v1`; `/completions` or `/chat/completions` is appended.
    pub base_url: String,
    /// The `model` field of every request.
    pub model: String,
    /// Bearer token; default from `VIGIL_LLM_API_KEY`, else `OPENAI_API_KEY`, else none.
    #[serde(skip_serializing)]
    pub api_key: Option<String>,
    /// Whole-request timeout in seconds. Default 60.
    pub timeout_secs: f64,
    /// Retries after a 429 or 5xx answer. Default 3.
    pub max_retries: u32,
    /// First backoff in seconds (doubled each retry) when the server sends no `Retry-After`. Default 0.5.
    pub backoff_secs: f64,
    /// Cap on one wait, `Retry-After` included. Default 30.
    pub max_backoff_secs: f64,
    /// `seed` sent with generation requests (servers that support it sample reproducibly). Default none.
    pub seed: Option<u64>,
}

impl Default for HttpConfig {
    fn default() -> Self {
        Self {
            base_url: "http://localhost:8000/v1".to_string(),
            model: String::new(),
            api_key: api_key_from_env(),
            timeout_secs: 60.0,
            max_retries: 3,
            backoff_secs: 0.5,
            max_backoff_secs: 30.0,
            seed: None,
        }
    }
}

impl HttpConfig {
    /// A config for `base_url` and `model` with the defaults (the API key from the environment).
    pub fn new(base_url: impl Into<String>, model: impl Into<String>) -> Self {
        Self {
            base_url: base_url.into(),
            model: model.into(),
            ..Self::default()
        }
    }
}

impl std::fmt::Debug for HttpConfig {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("HttpConfig")
            .field("base_url", &self.base_url)
            .field("model", &self.model)
            .field("api_key", &redacted(self.api_key.as_ref()))
            .field("timeout_secs", &self.timeout_secs)
            .field("max_retries", &self.max_retries)
            .field("backoff_secs", &self.backoff_secs)
            .field("max_backoff_secs", &self.max_backoff_secs)
            .field("seed", &self.seed)
            .finish()
    }
}

/// What `Debug` shows in place of an API key.
pub(crate) fn redacted(key: Option<&String>) -> Option<&'static str> {
    key.map(|_| "[redacted]")
}

fn api_key_from_env() -> Option<String> {
    [API_KEY_ENV, "OPENAI_API_KEY"]
        .iter()
        .find_map(|k| std::env::var(k).ok().filter(|v| !v.is_empty()))
}

/// The start of a body, for error messages.
pub(crate) fn snippet(body: &str) -> String {
    const MAX: usize = 300;
    if body.len() <= MAX {
        return body.to_string();
    }
    let mut end = MAX;
    while !body.is_char_boundary(end) {
        end -= 1;
    }
    format!("{}...", &body[..end])
}

/// How the API key is sent.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Auth {
    /// `Authorization: Bearer KEY` (OpenAI-compatible servers).
    Bearer,
    /// The key as the whole value of this header (Anthropic's `x-api-key`).
    Header(&'static str),
}

/// A request budget shared by the clones of one client: HTTP attempts, retries included.
#[derive(Debug)]
struct Budget {
    limit: u64,
    used: AtomicU64,
}

impl Budget {
    /// Takes one request from the budget, or says it is spent.
    fn take(&self) -> Result<()> {
        self.used
            .fetch_update(Ordering::SeqCst, Ordering::SeqCst, |used| {
                (used < self.limit).then_some(used + 1)
            })
            .map(|_| ())
            .map_err(|_| ModelError::BudgetExhausted { limit: self.limit })
    }
}

/// A blocking JSON-over-HTTP client with timeouts and bounded retries. `Debug` redacts the API key
/// (through [`HttpConfig`]'s `Debug`).
#[derive(Debug, Clone)]
pub(crate) struct Client {
    agent: ureq::Agent,
    pub(crate) config: HttpConfig,
    auth: Auth,
    /// Sent with every request, after the auth header.
    headers: Vec<(&'static str, &'static str)>,
    budget: Option<Arc<Budget>>,
}

impl Client {
    pub(crate) fn new(config: HttpConfig) -> Result<Self> {
        if !(config.timeout_secs.is_finite() && config.timeout_secs > 0.0) {
            return Err(ModelError::InvalidArgument {
                name: "timeout_secs",
                reason: format!("{} is not a positive number", config.timeout_secs),
            });
        }
        // ring instead of ureq's default aws-lc-rs, which builds a large C library. rustls 0.23.48
        // deprecates ring's provider for lacking post-quantum key exchange; classical TLS 1.2/1.3 is
        // what OpenAI-compatible endpoints need.
        #[allow(deprecated)]
        let provider = rustls::crypto::ring::default_provider();
        let tls = ureq::tls::TlsConfig::builder()
            .provider(ureq::tls::TlsProvider::Rustls)
            .unversioned_rustls_crypto_provider(Arc::new(provider))
            .build();
        let agent: ureq::Agent = ureq::Agent::config_builder()
            .timeout_global(Some(Duration::from_secs_f64(config.timeout_secs)))
            .http_status_as_error(false)
            .tls_config(tls)
            .build()
            .into();
        Ok(Self {
            agent,
            config,
            auth: Auth::Bearer,
            headers: Vec::new(),
            budget: None,
        })
    }

    /// Sends the API key as `auth` says (default [`Auth::Bearer`]).
    pub(crate) fn with_auth(mut self, auth: Auth) -> Self {
        self.auth = auth;
        self
    }

    /// Adds a header to every request.
    pub(crate) fn with_header(mut self, name: &'static str, value: &'static str) -> Self {
        self.headers.push((name, value));
        self
    }

    /// Limits the HTTP attempts (retries included) over the life of this client and its clones; past
    /// the limit a request is not sent and fails with [`ModelError::BudgetExhausted`].
    pub(crate) fn with_budget(mut self, max_requests: Option<u64>) -> Self {
        self.budget = max_requests.map(|limit| {
            Arc::new(Budget {
                limit,
                used: AtomicU64::new(0),
            })
        });
        self
    }

    pub(crate) fn url(&self, path: &str) -> String {
        format!("{}/{path}", self.config.base_url.trim_end_matches('/'))
    }

    fn backoff(&self, retry: u32, retry_after: Option<f64>) -> Duration {
        let exp = self.config.backoff_secs * 2f64.powi(retry as i32);
        let secs = retry_after
            .unwrap_or(exp)
            .clamp(0.0, self.config.max_backoff_secs);
        Duration::from_secs_f64(secs)
    }

    fn map_transport(&self, url: &str, err: ureq::Error) -> ModelError {
        match err {
            ureq::Error::Timeout(_) => ModelError::Timeout {
                url: url.to_string(),
                timeout_secs: self.config.timeout_secs,
            },
            other => ModelError::Connection {
                url: url.to_string(),
                reason: other.to_string(),
            },
        }
    }

    /// POSTs `body` to `path` and returns the parsed JSON answer.
    fn post(&self, path: &str, body: &Value) -> Result<Value> {
        self.post_counted(path, body).map(|(answer, _)| answer)
    }

    /// POSTs `body` to `path` and returns the parsed JSON answer and the number of HTTP attempts made.
    pub(crate) fn post_counted(&self, path: &str, body: &Value) -> Result<(Value, u32)> {
        self.post_with(path, body, |_| false)
    }

    /// As [`Client::post_counted`], but an answer whose status satisfies `fail_fast` is returned as
    /// [`ModelError::HttpStatus`] at once, without the retries a 5xx would get.
    fn post_with(
        &self,
        path: &str,
        body: &Value,
        fail_fast: impl Fn(u16) -> bool,
    ) -> Result<(Value, u32)> {
        let url = self.url(path);
        let mut attempts = 0u32;
        loop {
            if let Some(budget) = &self.budget {
                budget.take()?;
            }
            attempts += 1;
            let _span = tracing::debug_span!("llm_http", url = %url, attempt = attempts).entered();
            let mut req = self
                .agent
                .post(&url)
                .header("Content-Type", "application/json");
            if let Some(key) = &self.config.api_key {
                req = match self.auth {
                    Auth::Bearer => req.header("Authorization", &format!("Bearer {key}")),
                    Auth::Header(name) => req.header(name, key),
                };
            }
            for (name, value) in &self.headers {
                req = req.header(*name, *value);
            }
            let mut resp = req
                .send(body.to_string().as_bytes())
                .map_err(|e| self.map_transport(&url, e))?;
            let status = resp.status().as_u16();
            let retry_after = resp
                .headers()
                .get("retry-after")
                .and_then(|v| v.to_str().ok())
                .and_then(|v| v.trim().parse::<f64>().ok())
                .filter(|v| v.is_finite() && *v >= 0.0);
            let text = resp
                .body_mut()
                .read_to_string()
                .map_err(|e| self.map_transport(&url, e))?;
            if (200..300).contains(&status) {
                return serde_json::from_str(&text)
                    .map(|answer| (answer, attempts))
                    .map_err(|e| ModelError::MalformedResponse {
                        url: url.clone(),
                        reason: format!("not JSON: {e}"),
                        body: snippet(&text),
                    });
            }
            let retryable = (status == 429 || (500..600).contains(&status)) && !fail_fast(status);
            if retryable && attempts <= self.config.max_retries {
                let wait = self.backoff(attempts - 1, retry_after);
                tracing::warn!(
                    url,
                    status,
                    attempts,
                    wait_secs = wait.as_secs_f64(),
                    "retrying"
                );
                std::thread::sleep(wait);
                continue;
            }
            return Err(if status == 429 {
                ModelError::RateLimited {
                    url,
                    attempts,
                    retry_after_secs: retry_after,
                }
            } else {
                ModelError::HttpStatus {
                    url,
                    status,
                    attempts,
                    body: snippet(&text),
                }
            });
        }
    }

    pub(crate) fn malformed(
        &self,
        path: &str,
        reason: impl Into<String>,
        body: &Value,
    ) -> ModelError {
        ModelError::MalformedResponse {
            url: self.url(path),
            reason: reason.into(),
            body: snippet(&body.to_string()),
        }
    }
}

fn finish_reason(v: Option<&Value>) -> FinishReason {
    match v.and_then(Value::as_str) {
        Some("stop") => FinishReason::Stop,
        Some("length") => FinishReason::Length,
        _ => FinishReason::Other,
    }
}

fn generation_body(
    model: &str,
    stop: &[String],
    max_tokens: usize,
    temperature: f64,
    seed: Option<u64>,
) -> Value {
    let mut body = json!({
        "model": model,
        "max_tokens": max_tokens,
        "temperature": temperature,
    });
    if !stop.is_empty() {
        body["stop"] = json!(stop);
    }
    if let Some(seed) = seed {
        body["seed"] = json!(seed);
    }
    body
}

/// An OpenAI-compatible `/completions` endpoint (vLLM, llama.cpp server, OpenAI's legacy models):
/// generation and scoring (by `echo` + `logprobs`).
///
/// Scoring sends all continuations as one list of prompts; a server that refuses lists is detected on
/// the first call and then sent one prompt per request (shared by the clones of a backend; see
/// [`OpenAiCompletions::one_prompt_per_request`]).
#[derive(Debug, Clone)]
pub struct OpenAiCompletions {
    client: Client,
    /// Set once the server has refused a list of prompts.
    single_prompts: Arc<AtomicBool>,
}

/// Whether an HTTP status answering a *list* of prompts means "this server takes one prompt per
/// request", so that scoring falls back at once (no retries with backoff):
/// 400 and 422 (request validation: `prompt` must be a string), 413 (the batch is too large),
/// 500 (llama-cpp-python's server fails an assertion on a list) and 501 (not implemented).
/// 429 (rate limits), 502-504 (gateway or overload, transient) and the other 4xx (401, 403, 404: a
/// single prompt would fail the same way) are not: they are retried or reported as for any request.
pub fn refuses_list(status: u16) -> bool {
    matches!(status, 400 | 413 | 422 | 500 | 501)
}

/// What a batched scoring request came to.
enum Batch {
    /// One score per continuation.
    Scores(Vec<ContinuationScore>),
    /// The server refused the list (the reason, for the log).
    Refused(String),
}

const COMPLETIONS: &str = "completions";
const CHAT: &str = "chat/completions";

impl OpenAiCompletions {
    /// A backend for `config`.
    ///
    /// # Errors
    /// [`ModelError::InvalidArgument`] for a timeout that is not positive.
    pub fn new(config: HttpConfig) -> Result<Self> {
        Ok(Self {
            client: Client::new(config)?,
            single_prompts: Arc::new(AtomicBool::new(false)),
        })
    }

    /// Whether scoring sends one prompt per request: false until the server has refused a list of
    /// prompts (an error status [`refuses_list`] names, or fewer choices than prompts).
    pub fn one_prompt_per_request(&self) -> bool {
        self.single_prompts.load(Ordering::Relaxed)
    }

    /// The scoring request for `prompt`, a string or a list of strings.
    fn score_body(&self, prompt: &Value) -> Value {
        json!({
            "model": self.client.config.model,
            "prompt": prompt,
            "max_tokens": 1,
            "temperature": 0.0,
            "echo": true,
            "logprobs": 1,
        })
    }

    /// Scores all `fulls` (prompt + continuation) in one request with a list of prompts.
    fn score_batch(&self, prompt_chars: usize, fulls: &[String]) -> Result<Batch> {
        let body = self.score_body(&json!(fulls));
        let answer = match self.client.post_with(COMPLETIONS, &body, refuses_list) {
            Ok((answer, _)) => answer,
            Err(ModelError::HttpStatus { status, body, .. }) if refuses_list(status) => {
                return Ok(Batch::Refused(format!("HTTP {status}: {body}")));
            }
            Err(e) => return Err(e),
        };
        let choices = answer
            .get("choices")
            .and_then(Value::as_array)
            .ok_or_else(|| {
                self.client
                    .malformed(COMPLETIONS, "no `choices` array", &answer)
            })?;
        if choices.len() < fulls.len() {
            return Ok(Batch::Refused(format!(
                "{} choices for {} prompts",
                choices.len(),
                fulls.len()
            )));
        }
        let mut out: Vec<Option<ContinuationScore>> = vec![None; fulls.len()];
        for (pos, choice) in choices.iter().enumerate() {
            let index = choice
                .get("index")
                .and_then(Value::as_u64)
                .map_or(pos, |i| i as usize);
            let Some(slot) = out.get_mut(index) else {
                return Err(self.client.malformed(
                    COMPLETIONS,
                    format!("choice index {index} for {} prompts", fulls.len()),
                    &answer,
                ));
            };
            let full_chars = fulls[index].chars().count();
            *slot = Some(self.continuation_tokens(choice, prompt_chars, full_chars, &answer)?);
        }
        out.into_iter()
            .enumerate()
            .map(|(i, s)| {
                s.ok_or_else(|| {
                    self.client.malformed(
                        COMPLETIONS,
                        format!("no choice for continuation {i}"),
                        &answer,
                    )
                })
            })
            .collect::<Result<_>>()
            .map(Batch::Scores)
    }

    /// Scores one `full` text (prompt + continuation) in a request of its own (`prompt` a string).
    fn score_one(&self, prompt_chars: usize, full: &str) -> Result<ContinuationScore> {
        let answer = self
            .client
            .post(COMPLETIONS, &self.score_body(&json!(full)))?;
        let choice = answer
            .get("choices")
            .and_then(|v| v.get(0))
            .ok_or_else(|| {
                self.client
                    .malformed(COMPLETIONS, "no `choices[0]`", &answer)
            })?;
        self.continuation_tokens(choice, prompt_chars, full.chars().count(), &answer)
    }

    /// Extracts the continuation's tokens from one echoed choice; `prompt_chars` and `full_chars` are
    /// character counts (OpenAI `text_offset`s count characters).
    fn continuation_tokens(
        &self,
        choice: &Value,
        prompt_chars: usize,
        full_chars: usize,
        body: &Value,
    ) -> Result<ContinuationScore> {
        let lp = choice
            .get("logprobs")
            .filter(|v| v.is_object())
            .ok_or_else(|| {
                self.client.malformed(
                    COMPLETIONS,
                    "choice without `logprobs` (does the server support echo + logprobs?)",
                    body,
                )
            })?;
        let tokens: Vec<String> = lp
            .get("tokens")
            .and_then(Value::as_array)
            .ok_or_else(|| {
                self.client
                    .malformed(COMPLETIONS, "`logprobs.tokens` missing", body)
            })?
            .iter()
            .map(|t| t.as_str().map(str::to_string))
            .collect::<Option<_>>()
            .ok_or_else(|| {
                self.client
                    .malformed(COMPLETIONS, "a token is not a string", body)
            })?;
        let token_lps = lp
            .get("token_logprobs")
            .and_then(Value::as_array)
            .ok_or_else(|| {
                self.client
                    .malformed(COMPLETIONS, "`logprobs.token_logprobs` missing", body)
            })?;
        if token_lps.len() != tokens.len() {
            return Err(self.client.malformed(
                COMPLETIONS,
                format!(
                    "{} tokens but {} token_logprobs",
                    tokens.len(),
                    token_lps.len()
                ),
                body,
            ));
        }
        let offsets: Vec<usize> = match lp.get("text_offset").and_then(Value::as_array) {
            Some(o) if o.len() == tokens.len() => o
                .iter()
                .map(|v| v.as_u64().map(|x| x as usize))
                .collect::<Option<_>>()
                .ok_or_else(|| {
                    self.client
                        .malformed(COMPLETIONS, "a text_offset is not an integer", body)
                })?,
            Some(o) => {
                return Err(self.client.malformed(
                    COMPLETIONS,
                    format!("{} tokens but {} text_offsets", tokens.len(), o.len()),
                    body,
                ));
            }
            // No offsets: the tokens' texts laid end to end.
            None => tokens
                .iter()
                .scan(0usize, |acc, t| {
                    let start = *acc;
                    *acc += t.chars().count();
                    Some(start)
                })
                .collect(),
        };
        let mut score = ContinuationScore {
            logprob: 0.0,
            tokens: Vec::new(),
            token_logprobs: Vec::new(),
        };
        for ((tok, lp), &start) in tokens.iter().zip(token_lps).zip(&offsets) {
            let end = start + tok.chars().count().max(1);
            if end <= prompt_chars || start >= full_chars {
                continue; // a prompt token, or the generated one after the echo
            }
            let lp = lp.as_f64().ok_or_else(|| {
                self.client.malformed(
                    COMPLETIONS,
                    format!("continuation token {tok:?} has no log-probability"),
                    body,
                )
            })?;
            score.logprob += lp;
            score.tokens.push(tok.clone());
            score.token_logprobs.push(lp);
        }
        Ok(score)
    }
}

impl LanguageModel for OpenAiCompletions {
    fn name(&self) -> String {
        format!("openai-completions:{}", self.client.config.model)
    }

    fn generate(
        &self,
        prompt: &str,
        stop: &[String],
        max_tokens: usize,
        temperature: f64,
    ) -> Result<Generation> {
        check_temperature(temperature)?;
        let c = &self.client.config;
        let mut body = generation_body(&c.model, stop, max_tokens, temperature, c.seed);
        body["prompt"] = json!(prompt);
        let answer = self.client.post(COMPLETIONS, &body)?;
        let choice = answer
            .get("choices")
            .and_then(|v| v.get(0))
            .ok_or_else(|| {
                self.client
                    .malformed(COMPLETIONS, "no `choices[0]`", &answer)
            })?;
        let text = choice.get("text").and_then(Value::as_str).ok_or_else(|| {
            self.client
                .malformed(COMPLETIONS, "no `choices[0].text`", &answer)
        })?;
        let (text, stopped) = cut_at_stop(text, stop);
        Ok(Generation {
            text: text.to_string(),
            tokens: answer
                .pointer("/usage/completion_tokens")
                .and_then(Value::as_u64)
                .map(|v| v as usize),
            finish_reason: if stopped {
                FinishReason::Stop
            } else {
                finish_reason(choice.get("finish_reason"))
            },
        })
    }

    /// One request for all continuations: `prompt` is an array of `prompt + continuation`, with
    /// `echo: true, logprobs: 1, max_tokens: 1, temperature: 0`; the generated token is dropped. A
    /// server that refuses the list gets one request per continuation (`prompt` a string), in this
    /// call and every later one.
    fn score_detailed(
        &self,
        prompt: &str,
        continuations: &[String],
    ) -> Result<Vec<ContinuationScore>> {
        if prompt.is_empty() {
            return Err(ModelError::EmptyPrompt);
        }
        if continuations.is_empty() {
            return Ok(Vec::new());
        }
        let fulls: Vec<String> = continuations
            .iter()
            .map(|c| format!("{prompt}{c}"))
            .collect();
        let prompt_chars = prompt.chars().count();
        if !self.one_prompt_per_request() {
            match self.score_batch(prompt_chars, &fulls)? {
                Batch::Scores(scores) => return Ok(scores),
                Batch::Refused(reason) => {
                    let scores = fulls
                        .iter()
                        .map(|full| self.score_one(prompt_chars, full))
                        .collect::<Result<Vec<_>>>()?;
                    // Remembered only once one prompt per request has worked, and logged once.
                    if !self.single_prompts.swap(true, Ordering::Relaxed) {
                        tracing::warn!(
                            url = %self.client.url(COMPLETIONS),
                            reason,
                            "the server refused a list of prompts; scoring one prompt per request from now on"
                        );
                    }
                    return Ok(scores);
                }
            }
        }
        fulls
            .iter()
            .map(|full| self.score_one(prompt_chars, full))
            .collect()
    }
}

/// How [`OpenAiChat`] answers `score`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum ChatScoring {
    /// `score` returns [`ModelError::ScoringUnsupported`]: chat endpoints return log-probabilities of
    /// generated tokens only. The default.
    #[default]
    Unsupported,
    /// An approximation the caller opts into: the continuations are listed as numbered options after
    /// the prompt, the model is asked for the number of the best one (one token, temperature 0,
    /// `logprobs` with `top_logprobs: 20`), and a continuation's score is the log-probability of its
    /// number (summed over the tokens that spell it, e.g. `"2"` and `" 2"`). A number missing from the
    /// top 20 gets the smallest listed log-probability (an upper bound). At most 20 continuations.
    /// These are log-probabilities of a choice, not of the continuation's tokens: compare them only
    /// with each other.
    MultipleChoice,
}

/// An OpenAI-compatible `/chat/completions` endpoint (OpenAI, vLLM, Ollama, llama.cpp server,
/// Gemini's compatible endpoint): generation; scoring only as [`ChatScoring`] says.
#[derive(Debug, Clone)]
pub struct OpenAiChat {
    client: Client,
    scoring: ChatScoring,
}

/// Most options [`ChatScoring::MultipleChoice`] scores (OpenAI's `top_logprobs` limit).
pub const MAX_CHOICES: usize = 20;

impl OpenAiChat {
    /// A backend for `config`, scoring as `scoring` says.
    ///
    /// # Errors
    /// [`ModelError::InvalidArgument`] for a timeout that is not positive.
    pub fn new(config: HttpConfig, scoring: ChatScoring) -> Result<Self> {
        Ok(Self {
            client: Client::new(config)?,
            scoring,
        })
    }

    /// The multiple-choice question [`ChatScoring::MultipleChoice`] asks.
    pub fn multiple_choice_prompt(prompt: &str, continuations: &[String]) -> String {
        let mut q = format!("{prompt}\n\nWhich of these options continues the text above best?\n");
        for (i, c) in continuations.iter().enumerate() {
            let _ = writeln!(q, "{}. {c}", i + 1);
        }
        q.push_str("Answer with the number of the option only.");
        q
    }
}

fn logsumexp(a: f64, b: f64) -> f64 {
    if a == f64::NEG_INFINITY {
        return b;
    }
    let m = a.max(b);
    m + ((a - m).exp() + (b - m).exp()).ln()
}

impl LanguageModel for OpenAiChat {
    fn name(&self) -> String {
        format!("openai-chat:{}", self.client.config.model)
    }

    fn generate(
        &self,
        prompt: &str,
        stop: &[String],
        max_tokens: usize,
        temperature: f64,
    ) -> Result<Generation> {
        check_temperature(temperature)?;
        let c = &self.client.config;
        let mut body = generation_body(&c.model, stop, max_tokens, temperature, c.seed);
        body["messages"] = json!([{ "role": "user", "content": prompt }]);
        let answer = self.client.post(CHAT, &body)?;
        let choice = answer
            .get("choices")
            .and_then(|v| v.get(0))
            .ok_or_else(|| self.client.malformed(CHAT, "no `choices[0]`", &answer))?;
        let text = choice
            .pointer("/message/content")
            .and_then(Value::as_str)
            .ok_or_else(|| {
                self.client
                    .malformed(CHAT, "no `choices[0].message.content`", &answer)
            })?;
        let (text, stopped) = cut_at_stop(text, stop);
        Ok(Generation {
            text: text.to_string(),
            tokens: answer
                .pointer("/usage/completion_tokens")
                .and_then(Value::as_u64)
                .map(|v| v as usize),
            finish_reason: if stopped {
                FinishReason::Stop
            } else {
                finish_reason(choice.get("finish_reason"))
            },
        })
    }

    fn score_detailed(
        &self,
        prompt: &str,
        continuations: &[String],
    ) -> Result<Vec<ContinuationScore>> {
        match self.scoring {
            ChatScoring::Unsupported => Err(ModelError::ScoringUnsupported {
                backend: self.name(),
                reason:
                    "chat completions return log-probabilities of generated tokens only; use the \
                         completions backend (vLLM, llama.cpp server) or opt into multiple-choice \
                         scoring"
                        .to_string(),
            }),
            ChatScoring::MultipleChoice => {
                if continuations.is_empty() {
                    return Ok(Vec::new());
                }
                if continuations.len() > MAX_CHOICES {
                    return Err(ModelError::InvalidArgument {
                        name: "continuations",
                        reason: format!(
                            "{} continuations: multiple-choice scoring takes at most {MAX_CHOICES}",
                            continuations.len()
                        ),
                    });
                }
                let question = Self::multiple_choice_prompt(prompt, continuations);
                let mut body = json!({
                    "model": self.client.config.model,
                    "messages": [{ "role": "user", "content": question }],
                    "max_tokens": 1,
                    "temperature": 0.0,
                    "logprobs": true,
                    "top_logprobs": MAX_CHOICES,
                });
                if let Some(seed) = self.client.config.seed {
                    body["seed"] = json!(seed);
                }
                let answer = self.client.post(CHAT, &body)?;
                let top = answer
                    .pointer("/choices/0/logprobs/content/0/top_logprobs")
                    .and_then(Value::as_array)
                    .ok_or_else(|| {
                        self.client.malformed(
                            CHAT,
                            "no `choices[0].logprobs.content[0].top_logprobs` (does the server support logprobs?)",
                            &answer,
                        )
                    })?;
                let mut by_number = vec![f64::NEG_INFINITY; continuations.len()];
                let mut smallest = f64::INFINITY;
                for entry in top {
                    let (Some(token), Some(lp)) = (
                        entry.get("token").and_then(Value::as_str),
                        entry.get("logprob").and_then(Value::as_f64),
                    ) else {
                        return Err(self.client.malformed(
                            CHAT,
                            "a top_logprobs entry without `token` and `logprob`",
                            &answer,
                        ));
                    };
                    smallest = smallest.min(lp);
                    if let Ok(k) = token.trim().trim_end_matches('.').parse::<usize>()
                        && (1..=continuations.len()).contains(&k)
                    {
                        by_number[k - 1] = logsumexp(by_number[k - 1], lp);
                    }
                }
                let floor = if smallest.is_finite() {
                    smallest
                } else {
                    -100.0
                };
                Ok(by_number
                    .into_iter()
                    .map(|lp| {
                        let lp = if lp.is_finite() { lp } else { floor };
                        ContinuationScore {
                            logprob: lp,
                            tokens: Vec::new(),
                            token_logprobs: Vec::new(),
                        }
                    })
                    .collect())
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn snippet_cuts_on_a_char_boundary() {
        let s = "é".repeat(400);
        let c = snippet(&s);
        assert!(c.ends_with("..."));
        assert!(c.len() <= 303);
    }

    #[test]
    fn backoff_doubles_and_is_capped() {
        let mut cfg = HttpConfig::new("http://x", "m");
        cfg.backoff_secs = 1.0;
        cfg.max_backoff_secs = 3.0;
        let c = Client::new(cfg).unwrap();
        assert_eq!(c.backoff(0, None), Duration::from_secs(1));
        assert_eq!(c.backoff(1, None), Duration::from_secs(2));
        assert_eq!(c.backoff(3, None), Duration::from_secs(3));
        assert_eq!(c.backoff(0, Some(10.0)), Duration::from_secs(3));
    }

    #[test]
    fn logsumexp_adds_probabilities() {
        let v = logsumexp(0.5f64.ln(), 0.25f64.ln());
        assert!((v - 0.75f64.ln()).abs() < 1e-12);
        assert_eq!(logsumexp(f64::NEG_INFINITY, -1.0), -1.0);
    }
}
