//! Vision-language models over HTTP: text and images in, text out ([`VisionLanguageModel`]).
//!
//! Two backends, both on the retrying client of [`crate::http`] (timeout, retries with backoff on
//! 429/5xx honouring `Retry-After`, typed [`ModelError`]s):
//! - [`OpenAiVision`]: an OpenAI-compatible `/chat/completions` endpoint (OpenAI, vLLM, Ollama, ...);
//!   images are sent as `image_url` parts with base64 `data:` URLs.
//! - [`AnthropicVision`]: Anthropic's `/messages` endpoint; images are base64 `image` blocks.
//!
//! [`VlmConfig`] is the serde configuration (CLI flags `--vlm openai|anthropic --vlm-base-url URL
//! --vlm-model NAME` and config files) and [`connect`] builds the backend it names. A backend can be
//! given a request budget ([`VlmConfig::max_requests`]): past it a request is not sent and fails with
//! [`ModelError::BudgetExhausted`].
//!
//! The API key never appears in `Debug` output (it prints as `Some("[redacted]")`), serialised configs
//! (it is skipped) or error messages.

use std::fmt;
use std::str::FromStr;
use std::sync::Arc;
use std::time::Instant;

use base64::Engine as _;
use serde::{Deserialize, Serialize};
use serde_json::{Value, json};

use crate::http::{Auth, Client, redacted};
use crate::lm::check_temperature;
use crate::{FinishReason, HttpConfig, ModelError, Result};

/// Environment variable read first for the API key of either backend.
pub const VLM_API_KEY_ENV: &str = "VIGIL_VLM_API_KEY";

/// The `anthropic-version` header [`AnthropicVision`] sends.
pub const ANTHROPIC_VERSION: &str = "2023-06-01";

/// An image attached to a request.
#[derive(Debug, Clone, PartialEq)]
pub struct VlmImage {
    /// The MIME type, e.g. `"image/png"`.
    pub media_type: String,
    /// The encoded image file (PNG bytes for `image/png`); cheap to clone.
    pub bytes: Arc<[u8]>,
}

impl VlmImage {
    /// A PNG image from its encoded bytes.
    pub fn png(bytes: impl Into<Arc<[u8]>>) -> Self {
        Self {
            media_type: "image/png".to_string(),
            bytes: bytes.into(),
        }
    }

    /// The bytes in standard base64 (with padding), as both backends send them.
    fn base64(&self) -> String {
        base64::engine::general_purpose::STANDARD.encode(&self.bytes)
    }
}

/// One part of the user message, in order.
#[derive(Debug, Clone, PartialEq)]
pub enum VlmPart {
    /// A text part.
    Text(String),
    /// An image part.
    Image(VlmImage),
}

/// One question to a vision-language model: a single user message made of `parts`, in order.
#[derive(Debug, Clone, PartialEq)]
pub struct VlmRequest {
    /// The message's parts, sent in this order. At least one.
    pub parts: Vec<VlmPart>,
    /// Most tokens to generate; above 0.
    pub max_tokens: usize,
    /// Sampling temperature; finite and >= 0 (0 is as deterministic as the server allows).
    pub temperature: f64,
}

impl VlmRequest {
    fn validate(&self) -> Result<()> {
        if self.parts.is_empty() {
            return Err(ModelError::InvalidArgument {
                name: "parts",
                reason: "a request needs at least one text or image part".to_string(),
            });
        }
        if self.max_tokens == 0 {
            return Err(ModelError::InvalidArgument {
                name: "max_tokens",
                reason: "0 is not a positive number of tokens".to_string(),
            });
        }
        check_temperature(self.temperature)?;
        for part in &self.parts {
            if let VlmPart::Image(image) = part
                && image.media_type.trim().is_empty()
            {
                return Err(ModelError::InvalidArgument {
                    name: "media_type",
                    reason: format!(
                        "an image of {} bytes has an empty media type",
                        image.bytes.len()
                    ),
                });
            }
        }
        Ok(())
    }
}

/// A vision-language model's answer.
#[derive(Debug, Clone, PartialEq)]
pub struct VlmResponse {
    /// The generated text (text parts or blocks concatenated).
    pub text: String,
    /// Why generation stopped.
    pub finish_reason: FinishReason,
    /// Tokens generated, as the server counts them (`None` if it does not say).
    pub output_tokens: Option<usize>,
    /// HTTP attempts made, the first one included (2 after one retry).
    pub attempts: u32,
    /// Wall-clock seconds of the whole call, retries and backoff included.
    pub latency_secs: f64,
}

/// Text and images in, text out. `Send + Sync` so a monitor can query from worker threads.
pub trait VisionLanguageModel: Send + Sync {
    /// A short name for messages and reports: `backend:model`, e.g. `"openai:gpt-4o"`.
    fn name(&self) -> String;

    /// Sends `request` as one user message and returns the model's answer.
    ///
    /// # Errors
    /// [`ModelError::InvalidArgument`] for an empty request, `max_tokens` 0 or an invalid temperature
    /// (nothing is sent); [`ModelError::BudgetExhausted`] when the request budget is spent; the HTTP
    /// errors ([`ModelError::Timeout`], [`ModelError::RateLimited`], [`ModelError::HttpStatus`],
    /// [`ModelError::Connection`]) and [`ModelError::MalformedResponse`] for a 2xx answer without the
    /// expected JSON.
    fn ask(&self, request: &VlmRequest) -> Result<VlmResponse>;
}

impl<M: VisionLanguageModel + ?Sized> VisionLanguageModel for Box<M> {
    fn name(&self) -> String {
        (**self).name()
    }
    fn ask(&self, request: &VlmRequest) -> Result<VlmResponse> {
        (**self).ask(request)
    }
}

impl<M: VisionLanguageModel + ?Sized> VisionLanguageModel for Arc<M> {
    fn name(&self) -> String {
        (**self).name()
    }
    fn ask(&self, request: &VlmRequest) -> Result<VlmResponse> {
        (**self).ask(request)
    }
}

/// Which HTTP API a [`VlmConfig`] talks to. Parsed from and shown as `openai` / `anthropic`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum VlmBackend {
    /// An OpenAI-compatible `/chat/completions` endpoint ([`OpenAiVision`]). The default.
    #[default]
    OpenAi,
    /// Anthropic's `/messages` endpoint ([`AnthropicVision`]).
    Anthropic,
}

impl VlmBackend {
    /// Every backend, in the order error messages list them.
    pub const ALL: [Self; 2] = [Self::OpenAi, Self::Anthropic];

    /// The name used by `FromStr`, `Display`, serde and [`VisionLanguageModel::name`].
    pub fn as_str(self) -> &'static str {
        match self {
            Self::OpenAi => "openai",
            Self::Anthropic => "anthropic",
        }
    }

    /// The base URL used when [`VlmConfig::base_url`] is `None`: `https://api.openai.com/v1` or
    /// `https://api.anthropic.com/v1`.
    pub fn default_base_url(self) -> &'static str {
        match self {
            Self::OpenAi => "https://api.openai.com/v1",
            Self::Anthropic => "https://api.anthropic.com/v1",
        }
    }

    /// The model used when [`VlmConfig::model`] is empty: `gpt-4o` or `claude-3-5-sonnet-latest`.
    pub fn default_model(self) -> &'static str {
        match self {
            Self::OpenAi => "gpt-4o",
            Self::Anthropic => "claude-3-5-sonnet-latest",
        }
    }

    /// The backend's own API-key variable, read after [`VLM_API_KEY_ENV`]: `OPENAI_API_KEY` or
    /// `ANTHROPIC_API_KEY`.
    pub fn api_key_env(self) -> &'static str {
        match self {
            Self::OpenAi => "OPENAI_API_KEY",
            Self::Anthropic => "ANTHROPIC_API_KEY",
        }
    }
}

impl fmt::Display for VlmBackend {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

impl FromStr for VlmBackend {
    type Err = ModelError;

    /// `openai` or `anthropic` (ASCII case and surrounding spaces ignored).
    fn from_str(s: &str) -> Result<Self> {
        let wanted = s.trim();
        Self::ALL
            .into_iter()
            .find(|b| b.as_str().eq_ignore_ascii_case(wanted))
            .ok_or_else(|| ModelError::InvalidArgument {
                name: "vlm backend",
                reason: format!(
                    "unknown backend {s:?}; known backends: {}",
                    Self::ALL.map(Self::as_str).join(", ")
                ),
            })
    }
}

/// Configuration of a vision-language backend, for CLI flags (`--vlm openai|anthropic --vlm-base-url
/// URL --vlm-model NAME`) and config files. Every field has a default; unknown fields are errors.
///
/// Backend-dependent defaults are resolved when the backend is built ([`connect`]), so that changing
/// only `backend` (in a file, on the command line or with `..VlmConfig::default()`) never pairs one
/// provider's URL, model or key with the other provider: `base_url: None` and an empty `model` mean
/// the backend's defaults, and a missing `api_key` is read from the environment for that backend.
///
/// `Debug` prints the API key as `Some("[redacted]")`; serialising skips it.
#[derive(Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct VlmConfig {
    /// Which API. Default [`VlmBackend::OpenAi`].
    pub backend: VlmBackend,
    /// Base URL up to the API version (`/chat/completions` or `/messages` is appended). Default `None`:
    /// [`VlmBackend::default_base_url`] (`https://api.openai.com/v1`, `https://api.anthropic.com/v1`).
    pub base_url: Option<String>,
    /// The `model` field of every request. Default empty: [`VlmBackend::default_model`] (`gpt-4o`,
    /// `claude-3-5-sonnet-latest`). Only whitespace is an error.
    pub model: String,
    /// The API key. Default `None`: read when the backend is built from `VIGIL_VLM_API_KEY`, else the
    /// backend's variable (`OPENAI_API_KEY`, `ANTHROPIC_API_KEY`); with none, no key is sent (local
    /// servers). Never serialised.
    #[serde(skip_serializing)]
    pub api_key: Option<String>,
    /// Timeout of one HTTP attempt in seconds; positive and finite. Default 120.
    pub timeout_secs: f64,
    /// Retries after a 429 or 5xx answer. Default 3.
    pub max_retries: u32,
    /// First backoff in seconds (doubled each retry) when the server sends no `Retry-After`; finite
    /// and >= 0. Default 1.
    pub backoff_secs: f64,
    /// Cap on one wait, `Retry-After` included; finite and >= 0. Default 30.
    pub max_backoff_secs: f64,
    /// Most HTTP requests over the backend's life, retries included (its clones share the count).
    /// Default `None`: unlimited.
    pub max_requests: Option<u64>,
    /// `max_tokens` of requests built by [`VlmConfig::request`]; above 0. Default 1000.
    pub max_tokens: usize,
    /// `temperature` of requests built by [`VlmConfig::request`]; finite and >= 0. Default 0.
    pub temperature: f64,
}

impl Default for VlmConfig {
    fn default() -> Self {
        Self {
            backend: VlmBackend::OpenAi,
            base_url: None,
            model: String::new(),
            api_key: None,
            timeout_secs: 120.0,
            max_retries: 3,
            backoff_secs: 1.0,
            max_backoff_secs: 30.0,
            max_requests: None,
            max_tokens: 1000,
            temperature: 0.0,
        }
    }
}

impl fmt::Debug for VlmConfig {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("VlmConfig")
            .field("backend", &self.backend)
            .field("base_url", &self.base_url)
            .field("model", &self.model)
            .field("api_key", &redacted(self.api_key.as_ref()))
            .field("timeout_secs", &self.timeout_secs)
            .field("max_retries", &self.max_retries)
            .field("backoff_secs", &self.backoff_secs)
            .field("max_backoff_secs", &self.max_backoff_secs)
            .field("max_requests", &self.max_requests)
            .field("max_tokens", &self.max_tokens)
            .field("temperature", &self.temperature)
            .finish()
    }
}

fn finite_at_least_zero(name: &'static str, value: f64) -> Result<()> {
    if value.is_finite() && value >= 0.0 {
        Ok(())
    } else {
        Err(ModelError::InvalidArgument {
            name,
            reason: format!("{value} is not a finite number >= 0"),
        })
    }
}

impl VlmConfig {
    /// The defaults for `backend`.
    pub fn new(backend: VlmBackend) -> Self {
        Self {
            backend,
            ..Self::default()
        }
    }

    /// The base URL requests go to: [`VlmConfig::base_url`], else the backend's default.
    pub fn resolved_base_url(&self) -> &str {
        self.base_url
            .as_deref()
            .unwrap_or_else(|| self.backend.default_base_url())
    }

    /// The model requests name: [`VlmConfig::model`], else (when empty) the backend's default.
    pub fn resolved_model(&self) -> &str {
        if self.model.is_empty() {
            self.backend.default_model()
        } else {
            &self.model
        }
    }

    /// The key that will be sent: [`VlmConfig::api_key`], else `VIGIL_VLM_API_KEY`, else the backend's
    /// variable ([`VlmBackend::api_key_env`]); empty values count as unset.
    pub fn resolved_api_key(&self) -> Option<String> {
        self.api_key.clone().filter(|k| !k.is_empty()).or_else(|| {
            [VLM_API_KEY_ENV, self.backend.api_key_env()]
                .iter()
                .find_map(|k| std::env::var(k).ok().filter(|v| !v.is_empty()))
        })
    }

    /// A request of `parts` with this config's `max_tokens` and `temperature`.
    pub fn request(&self, parts: Vec<VlmPart>) -> VlmRequest {
        VlmRequest {
            parts,
            max_tokens: self.max_tokens,
            temperature: self.temperature,
        }
    }

    /// Checks every value.
    ///
    /// # Errors
    /// [`ModelError::InvalidArgument`] naming the field and its value: a timeout that is not positive
    /// and finite; a negative or non-finite temperature, backoff or backoff cap; `max_tokens` 0; a
    /// model of only whitespace; a base URL that is not `http://` or `https://`.
    pub fn validate(&self) -> Result<()> {
        if !(self.timeout_secs.is_finite() && self.timeout_secs > 0.0) {
            return Err(ModelError::InvalidArgument {
                name: "timeout_secs",
                reason: format!("{} is not a positive finite number", self.timeout_secs),
            });
        }
        finite_at_least_zero("temperature", self.temperature)?;
        finite_at_least_zero("backoff_secs", self.backoff_secs)?;
        finite_at_least_zero("max_backoff_secs", self.max_backoff_secs)?;
        if self.max_tokens == 0 {
            return Err(ModelError::InvalidArgument {
                name: "max_tokens",
                reason: "0 is not a positive number of tokens".to_string(),
            });
        }
        if !self.model.is_empty() && self.model.trim().is_empty() {
            return Err(ModelError::InvalidArgument {
                name: "model",
                reason: format!(
                    "{:?} is blank (leave it empty for the {} default {:?})",
                    self.model,
                    self.backend,
                    self.backend.default_model()
                ),
            });
        }
        let url = self.resolved_base_url();
        if !(url.starts_with("http://") || url.starts_with("https://")) {
            return Err(ModelError::InvalidArgument {
                name: "base_url",
                reason: format!("{url:?} is not an http:// or https:// URL"),
            });
        }
        Ok(())
    }

    /// The retrying client for this config (validated, defaults resolved).
    fn client(&self) -> Result<Client> {
        self.validate()?;
        let http = HttpConfig {
            base_url: self.resolved_base_url().to_string(),
            model: self.resolved_model().to_string(),
            api_key: self.resolved_api_key(),
            timeout_secs: self.timeout_secs,
            max_retries: self.max_retries,
            backoff_secs: self.backoff_secs,
            max_backoff_secs: self.max_backoff_secs,
            seed: None,
        };
        Ok(Client::new(http)?.with_budget(self.max_requests))
    }
}

/// Builds the backend `config` names.
///
/// # Errors
/// [`ModelError::InvalidArgument`] for an invalid value ([`VlmConfig::validate`]).
pub fn connect(config: &VlmConfig) -> Result<Box<dyn VisionLanguageModel>> {
    Ok(match config.backend {
        VlmBackend::OpenAi => Box::new(OpenAiVision::new(config)?),
        VlmBackend::Anthropic => Box::new(AnthropicVision::new(config)?),
    })
}

const CHAT: &str = "chat/completions";
const MESSAGES: &str = "messages";

fn usize_at(answer: &Value, pointer: &str) -> Option<usize> {
    answer
        .pointer(pointer)
        .and_then(Value::as_u64)
        .map(|v| v as usize)
}

/// An OpenAI-compatible `/chat/completions` endpoint with image input (OpenAI, vLLM, Ollama, ...).
///
/// Sends one user message whose `content` is an array of `{"type":"text","text":...}` and
/// `{"type":"image_url","image_url":{"url":"data:<media type>;base64,..."}}` parts, with
/// `Authorization: Bearer KEY`; reads `choices[0].message.content` (a string, or an array of text
/// parts), `finish_reason` and `usage.completion_tokens`. `Debug` redacts the key; clones share the
/// request budget.
#[derive(Debug, Clone)]
pub struct OpenAiVision {
    client: Client,
}

impl OpenAiVision {
    /// A backend for `config` (its `backend` field is not consulted).
    ///
    /// # Errors
    /// [`ModelError::InvalidArgument`] for an invalid value ([`VlmConfig::validate`]).
    pub fn new(config: &VlmConfig) -> Result<Self> {
        Ok(Self {
            client: config.client()?,
        })
    }

    fn body(&self, request: &VlmRequest) -> Value {
        let content: Vec<Value> = request
            .parts
            .iter()
            .map(|part| match part {
                VlmPart::Text(text) => json!({ "type": "text", "text": text }),
                VlmPart::Image(image) => json!({
                    "type": "image_url",
                    "image_url": {
                        "url": format!("data:{};base64,{}", image.media_type, image.base64()),
                    },
                }),
            })
            .collect();
        json!({
            "model": self.client.config.model,
            "max_tokens": request.max_tokens,
            "temperature": request.temperature,
            "messages": [{ "role": "user", "content": content }],
        })
    }

    fn text(&self, answer: &Value) -> Result<String> {
        let content = answer.pointer("/choices/0/message/content");
        match content {
            Some(Value::String(text)) => Ok(text.clone()),
            Some(Value::Array(parts)) => parts
                .iter()
                .filter(|p| p.get("type").and_then(Value::as_str).unwrap_or("text") == "text")
                .map(|p| p.get("text").and_then(Value::as_str))
                .collect::<Option<String>>()
                .ok_or_else(|| {
                    self.client
                        .malformed(CHAT, "a text part without a string `text`", answer)
                }),
            _ => Err(self.client.malformed(
                CHAT,
                "no `choices[0].message.content` string or array of text parts",
                answer,
            )),
        }
    }
}

impl VisionLanguageModel for OpenAiVision {
    fn name(&self) -> String {
        format!("{}:{}", VlmBackend::OpenAi, self.client.config.model)
    }

    fn ask(&self, request: &VlmRequest) -> Result<VlmResponse> {
        request.validate()?;
        let start = Instant::now();
        let (answer, attempts) = self.client.post_counted(CHAT, &self.body(request))?;
        let text = self.text(&answer)?;
        let finish_reason = match answer
            .pointer("/choices/0/finish_reason")
            .and_then(Value::as_str)
        {
            Some("stop") => FinishReason::Stop,
            Some("length") => FinishReason::Length,
            _ => FinishReason::Other,
        };
        Ok(VlmResponse {
            text,
            finish_reason,
            output_tokens: usize_at(&answer, "/usage/completion_tokens"),
            attempts,
            latency_secs: start.elapsed().as_secs_f64(),
        })
    }
}

/// Anthropic's `/messages` endpoint with image input.
///
/// Sends `x-api-key: KEY` and `anthropic-version: 2023-06-01` ([`ANTHROPIC_VERSION`]) and one user
/// message whose `content` is an array of `{"type":"text","text":...}` and
/// `{"type":"image","source":{"type":"base64","media_type":...,"data":...}}` blocks; reads the `text`
/// blocks of `content` concatenated, `stop_reason` (`end_turn` and `stop_sequence` are
/// [`FinishReason::Stop`], `max_tokens` is [`FinishReason::Length`]) and `usage.output_tokens`.
/// `Debug` redacts the key; clones share the request budget.
#[derive(Debug, Clone)]
pub struct AnthropicVision {
    client: Client,
}

impl AnthropicVision {
    /// A backend for `config` (its `backend` field is not consulted).
    ///
    /// # Errors
    /// [`ModelError::InvalidArgument`] for an invalid value ([`VlmConfig::validate`]).
    pub fn new(config: &VlmConfig) -> Result<Self> {
        Ok(Self {
            client: config
                .client()?
                .with_auth(Auth::Header("x-api-key"))
                .with_header("anthropic-version", ANTHROPIC_VERSION),
        })
    }

    fn body(&self, request: &VlmRequest) -> Value {
        let content: Vec<Value> = request
            .parts
            .iter()
            .map(|part| match part {
                VlmPart::Text(text) => json!({ "type": "text", "text": text }),
                VlmPart::Image(image) => json!({
                    "type": "image",
                    "source": {
                        "type": "base64",
                        "media_type": image.media_type,
                        "data": image.base64(),
                    },
                }),
            })
            .collect();
        json!({
            "model": self.client.config.model,
            "max_tokens": request.max_tokens,
            "temperature": request.temperature,
            "messages": [{ "role": "user", "content": content }],
        })
    }

    fn text(&self, answer: &Value) -> Result<String> {
        let blocks = answer
            .get("content")
            .and_then(Value::as_array)
            .ok_or_else(|| {
                self.client
                    .malformed(MESSAGES, "no `content` array of blocks", answer)
            })?;
        blocks
            .iter()
            .filter(|b| b.get("type").and_then(Value::as_str) == Some("text"))
            .map(|b| b.get("text").and_then(Value::as_str))
            .collect::<Option<String>>()
            .ok_or_else(|| {
                self.client
                    .malformed(MESSAGES, "a text block without a string `text`", answer)
            })
    }
}

impl VisionLanguageModel for AnthropicVision {
    fn name(&self) -> String {
        format!("{}:{}", VlmBackend::Anthropic, self.client.config.model)
    }

    fn ask(&self, request: &VlmRequest) -> Result<VlmResponse> {
        request.validate()?;
        let start = Instant::now();
        let (answer, attempts) = self.client.post_counted(MESSAGES, &self.body(request))?;
        let text = self.text(&answer)?;
        let finish_reason = match answer.get("stop_reason").and_then(Value::as_str) {
            Some("end_turn" | "stop_sequence") => FinishReason::Stop,
            Some("max_tokens") => FinishReason::Length,
            _ => FinishReason::Other,
        };
        Ok(VlmResponse {
            text,
            finish_reason,
            output_tokens: usize_at(&answer, "/usage/output_tokens"),
            attempts,
            latency_secs: start.elapsed().as_secs_f64(),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn backend_names_round_trip() {
        for b in VlmBackend::ALL {
            assert_eq!(b.to_string().parse::<VlmBackend>().unwrap(), b);
            assert_eq!(
                serde_json::to_value(b).unwrap(),
                Value::String(b.to_string())
            );
        }
        assert_eq!(
            " OpenAI ".parse::<VlmBackend>().unwrap(),
            VlmBackend::OpenAi
        );
    }

    #[test]
    fn defaults_follow_the_backend() {
        let c = VlmConfig::new(VlmBackend::Anthropic);
        assert_eq!(c.resolved_base_url(), "https://api.anthropic.com/v1");
        assert_eq!(c.resolved_model(), "claude-3-5-sonnet-latest");
        let c = VlmConfig::default();
        assert_eq!(c.resolved_base_url(), "https://api.openai.com/v1");
        assert_eq!(c.resolved_model(), "gpt-4o");
        assert!(c.validate().is_ok());
    }
}
