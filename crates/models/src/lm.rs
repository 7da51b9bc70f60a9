//! The [`LanguageModel`] trait and the values it returns.

use serde::Serialize;

use crate::Result;

/// Why generation stopped.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum FinishReason {
    /// A stop string was produced (it is not part of the text).
    Stop,
    /// The model produced its end-of-sequence token.
    EndOfSequence,
    /// `max_tokens` tokens were generated.
    Length,
    /// The server gave another reason (its own word).
    Other,
}

/// Generated text.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Generation {
    /// The text after the prompt, cut before the first stop string.
    pub text: String,
    /// Tokens generated (as the backend counts them; `None` if a server does not say).
    pub tokens: Option<usize>,
    /// Why generation stopped.
    pub finish_reason: FinishReason,
}

/// The log-probability of one continuation given the prompt.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ContinuationScore {
    /// Sum of the continuation's token log-probabilities (natural log).
    pub logprob: f64,
    /// The continuation's tokens as text, in order.
    pub tokens: Vec<String>,
    /// Each token's log-probability; sums to `logprob`.
    pub token_logprobs: Vec<f64>,
}

/// A language model that generates text and scores continuations by their token log-probabilities.
///
/// Implemented by [`LocalModel`](crate::LocalModel) (the embedded SmolLM2 GGUF on candle) and the HTTP
/// backends [`OpenAiCompletions`](crate::OpenAiCompletions) and [`OpenAiChat`](crate::OpenAiChat).
/// Methods take `&self`: backends keep no per-call state, so one model serves many callers.
pub trait LanguageModel {
    /// A short name for messages and reports (`local:SmolLM2-135M-Instruct.Q4_1`, `openai:gpt-...`).
    fn name(&self) -> String;

    /// Generates up to `max_tokens` tokens after `prompt`. Generation ends early at the first of the
    /// `stop` strings (which is cut from the text) or at the end-of-sequence token. `temperature` 0 is
    /// greedy decoding; above 0 samples (seeded by the backend's configuration where it has one).
    ///
    /// # Errors
    /// The backend's errors: [`ModelError::EmptyPrompt`](crate::ModelError::EmptyPrompt) (local), invalid temperatures,
    /// HTTP errors.
    fn generate(
        &self,
        prompt: &str,
        stop: &[String],
        max_tokens: usize,
        temperature: f64,
    ) -> Result<Generation>;

    /// Scores each continuation: its tokens, their log-probabilities given `prompt` and the tokens
    /// before them, and their sum.
    ///
    /// # Errors
    /// [`ModelError::EmptyPrompt`](crate::ModelError::EmptyPrompt), [`ModelError::ScoringUnsupported`](crate::ModelError::ScoringUnsupported) for backends that
    /// cannot score, HTTP and model errors.
    fn score_detailed(
        &self,
        prompt: &str,
        continuations: &[String],
    ) -> Result<Vec<ContinuationScore>>;

    /// Summed token log-probabilities of each continuation given `prompt` (natural log).
    ///
    /// # Errors
    /// As [`LanguageModel::score_detailed`].
    fn score(&self, prompt: &str, continuations: &[String]) -> Result<Vec<f64>> {
        Ok(self
            .score_detailed(prompt, continuations)?
            .into_iter()
            .map(|s| s.logprob)
            .collect())
    }
}

impl<M: LanguageModel + ?Sized> LanguageModel for Box<M> {
    fn name(&self) -> String {
        (**self).name()
    }
    fn generate(
        &self,
        prompt: &str,
        stop: &[String],
        max_tokens: usize,
        temperature: f64,
    ) -> Result<Generation> {
        (**self).generate(prompt, stop, max_tokens, temperature)
    }
    fn score_detailed(
        &self,
        prompt: &str,
        continuations: &[String],
    ) -> Result<Vec<ContinuationScore>> {
        (**self).score_detailed(prompt, continuations)
    }
}

impl<M: LanguageModel + ?Sized> LanguageModel for &M {
    fn name(&self) -> String {
        (**self).name()
    }
    fn generate(
        &self,
        prompt: &str,
        stop: &[String],
        max_tokens: usize,
        temperature: f64,
    ) -> Result<Generation> {
        (**self).generate(prompt, stop, max_tokens, temperature)
    }
    fn score_detailed(
        &self,
        prompt: &str,
        continuations: &[String],
    ) -> Result<Vec<ContinuationScore>> {
        (**self).score_detailed(prompt, continuations)
    }
}

impl<M: LanguageModel + ?Sized> LanguageModel for std::sync::Arc<M> {
    fn name(&self) -> String {
        (**self).name()
    }
    fn generate(
        &self,
        prompt: &str,
        stop: &[String],
        max_tokens: usize,
        temperature: f64,
    ) -> Result<Generation> {
        (**self).generate(prompt, stop, max_tokens, temperature)
    }
    fn score_detailed(
        &self,
        prompt: &str,
        continuations: &[String],
    ) -> Result<Vec<ContinuationScore>> {
        (**self).score_detailed(prompt, continuations)
    }
}

/// Cuts `text` before the earliest occurrence of any of `stop`; returns the cut text and whether a stop
/// string was found.
pub(crate) fn cut_at_stop<'a>(text: &'a str, stop: &[String]) -> (&'a str, bool) {
    let first = stop
        .iter()
        .filter(|s| !s.is_empty())
        .filter_map(|s| text.find(s.as_str()))
        .min();
    match first {
        Some(i) => (&text[..i], true),
        None => (text, false),
    }
}

pub(crate) fn check_temperature(temperature: f64) -> Result<()> {
    if temperature.is_finite() && temperature >= 0.0 {
        Ok(())
    } else {
        Err(crate::ModelError::InvalidArgument {
            name: "temperature",
            reason: format!("{temperature} is not a finite number >= 0"),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cut_at_earliest_stop() {
        let stop = vec!["\n".to_string(), "]]".to_string()];
        assert_eq!(cut_at_stop("[[a]] b\nc", &stop), ("[[a", true));
        assert_eq!(cut_at_stop("abc", &stop), ("abc", false));
        assert_eq!(cut_at_stop("abc", &[String::new()]), ("abc", false));
    }

    #[test]
    fn temperature_is_checked() {
        assert!(check_temperature(0.0).is_ok());
        assert!(check_temperature(-1.0).is_err());
        assert!(check_temperature(f64::NAN).is_err());
    }
}
