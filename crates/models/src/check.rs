//! A self-test of a model's scoring: does `score` return the log-probabilities the model generates
//! by? Run it before trusting a server's scores ([`check_scoring`], then [`require_passing`]).
//!
//! Three checks, each a [`CheckResult`] of the [`CheckReport`]:
//!
//! - **greedy agreement** ([`GREEDY_AGREEMENT`]): for each probe prompt the model generates
//!   [`CheckConfig::greedy_tokens`] tokens at temperature 0, then scores that continuation and a few
//!   alternatives (the fixed [`CheckConfig::alternatives`] and the greedy continuation with its first
//!   word replaced by each of [`CheckConfig::first_words`]). The log-probability of the greedy
//!   continuation's *first token* must be at least every alternative's score, less
//!   [`CheckConfig::greedy_margin_nats`]. For a model whose scores are right this holds exactly: the
//!   greedy first token is the most likely next token, and any other continuation's score is at most
//!   the log-probability of its own first token (the others add terms <= 0). A server whose echoed
//!   log-probabilities are shifted by one token (token `i` reported under the distribution that
//!   predicts token `i + 1`, as llama-cpp-python 0.3's server does) scores its own greedy token as
//!   if it were repeated, which is unlikely, while `"\n"` after `"\n"` is likely: it fails.
//! - **normalisation** ([`NORMALISATION`]): for prompts with a closed set of candidates (digits after
//!   `"Count: 1, 2, 3,"`, yes / no), the candidates' probabilities (exp of their scores) must not sum
//!   above `1 + `[`CheckConfig::normalisation_tolerance`], and no score may be above 0. The
//!   candidates of a set are prefix-free texts, so for a normalised model their probabilities sum to
//!   at most 1.
//! - **reference agreement** ([`REFERENCE_AGREEMENT`], only with a reference model, e.g. the embedded
//!   [`LocalModel`](crate::LocalModel) when the server serves the same GGUF): on the closed sets and on
//!   the greedy prompts with the fixed alternatives, each candidate's score must be within
//!   [`CheckConfig::reference_tolerance_nats_per_token`] times its number of tokens (the larger count
//!   of the two models, at least 1) of the reference's, and the model's best candidate must be the
//!   reference's best (or score within that tolerance of it in the reference: a near tie).
//!
//! Errors of the model (HTTP, timeouts) are errors of [`check_scoring`], not failed checks.
//!
//! ```
//! use vigil_models::check::{CheckConfig, check_scoring, require_passing};
//! use vigil_models::testing::ToyModel;
//!
//! let good = ToyModel::new();
//! let report = check_scoring(&good, None, &CheckConfig::default())?;
//! assert!(report.passed);
//! require_passing(&report)?;
//!
//! let shifted = ToyModel::new().with_shifted_logprobs(true);
//! let report = check_scoring(&shifted, Some(&good), &CheckConfig::default())?;
//! assert!(!report.passed);
//! assert!(require_passing(&report).is_err());
//! # Ok::<(), vigil_models::ModelError>(())
//! ```

use std::fmt::Write as _;

use serde::{Deserialize, Serialize};

use crate::{ContinuationScore, LanguageModel, ModelError, Result};

/// The name of the greedy-agreement check.
pub const GREEDY_AGREEMENT: &str = "greedy-agreement";
/// The name of the normalisation check.
pub const NORMALISATION: &str = "normalisation";
/// The name of the reference-agreement check.
pub const REFERENCE_AGREEMENT: &str = "reference-agreement";

/// A prompt with a closed set of candidate continuations (prefix-free texts, so that a normalised
/// model's probabilities of them sum to at most 1).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ClosedSet {
    /// The prompt.
    pub prompt: String,
    /// The candidates, appended to the prompt as they are.
    pub candidates: Vec<String>,
}

/// What [`check_scoring`] probes and how strictly. Every field has a default (`#[serde(default)]`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CheckConfig {
    /// Prompts the greedy-agreement check generates from. Default `"Count: 1, 2, 3,"`,
    /// `"The capital of France is"`, `"Monday, Tuesday, Wednesday,"`. Prompts should not end in a
    /// space, so that the continuation's first token does not merge with the prompt's last.
    pub greedy_prompts: Vec<String>,
    /// Tokens generated greedily after each prompt. Default 4.
    pub greedy_tokens: usize,
    /// Fixed alternatives scored against each greedy continuation. Default `"\n"`, `" the"`,
    /// `" and"`, `" of"`, `" a"` (each starts with white space, like most greedy continuations, so
    /// that it is tokenized apart from the prompt).
    pub alternatives: Vec<String>,
    /// Words that replace the greedy continuation's first word to make more alternatives. Default
    /// `"the"`, `"banana"`.
    pub first_words: Vec<String>,
    /// Prompts with closed candidate sets for the normalisation check (and, with the greedy prompts,
    /// for reference agreement). Default: `" 0"` .. `" 9"` after `"Count: 1, 2, 3,"`, and `" yes"` /
    /// `" no"` after `"Question: Is the sky blue? Answer yes or no.\nAnswer:"`.
    pub closed_sets: Vec<ClosedSet>,
    /// Nats by which the greedy first token may score below an alternative (server numerics). Default
    /// 0.1.
    pub greedy_margin_nats: f64,
    /// A closed set's probabilities may sum to at most `1 + normalisation_tolerance`. Default 0.05.
    pub normalisation_tolerance: f64,
    /// Largest difference from the reference's score, in nats per token of the candidate. Default 0.5
    /// (the same GGUF on llama.cpp and on vigil's candle forward pass differs by far less; a shifted or
    /// different model by several nats per token).
    pub reference_tolerance_nats_per_token: f64,
}

impl Default for CheckConfig {
    fn default() -> Self {
        let strings = |xs: &[&str]| xs.iter().map(|s| (*s).to_string()).collect::<Vec<_>>();
        Self {
            greedy_prompts: strings(&[
                "Count: 1, 2, 3,",
                "The capital of France is",
                "Monday, Tuesday, Wednesday,",
            ]),
            greedy_tokens: 4,
            alternatives: strings(&["\n", " the", " and", " of", " a"]),
            first_words: strings(&["the", "banana"]),
            closed_sets: vec![
                ClosedSet {
                    prompt: "Count: 1, 2, 3,".to_string(),
                    candidates: (0..10).map(|d| format!(" {d}")).collect(),
                },
                ClosedSet {
                    prompt: "Question: Is the sky blue? Answer yes or no.\nAnswer:".to_string(),
                    candidates: strings(&[" yes", " no"]),
                },
            ],
            greedy_margin_nats: 0.1,
            normalisation_tolerance: 0.05,
            reference_tolerance_nats_per_token: 0.5,
        }
    }
}

impl CheckConfig {
    /// Checks that every probe list is non-empty and every tolerance a finite number >= 0.
    ///
    /// # Errors
    /// [`ModelError::InvalidArgument`] naming the field.
    pub fn validate(&self) -> Result<()> {
        let invalid =
            |name: &'static str, reason: String| Err(ModelError::InvalidArgument { name, reason });
        if self.greedy_prompts.iter().all(String::is_empty) {
            return invalid("greedy_prompts", "no non-empty prompt".to_string());
        }
        if self.greedy_tokens == 0 {
            return invalid("greedy_tokens", "must be at least 1".to_string());
        }
        if self.alternatives.is_empty() && self.first_words.is_empty() {
            return invalid(
                "alternatives",
                "no alternatives and no first words: nothing to compare with".to_string(),
            );
        }
        if self.closed_sets.is_empty() {
            return invalid("closed_sets", "no closed set".to_string());
        }
        if let Some(set) = self
            .closed_sets
            .iter()
            .find(|s| s.prompt.is_empty() || s.candidates.is_empty())
        {
            return invalid(
                "closed_sets",
                format!(
                    "{:?}: a closed set needs a prompt and candidates",
                    set.prompt
                ),
            );
        }
        for (name, value) in [
            ("greedy_margin_nats", self.greedy_margin_nats),
            ("normalisation_tolerance", self.normalisation_tolerance),
            (
                "reference_tolerance_nats_per_token",
                self.reference_tolerance_nats_per_token,
            ),
        ] {
            if !(value.is_finite() && value >= 0.0) {
                return invalid(name, format!("{value} is not a finite number >= 0"));
            }
        }
        Ok(())
    }

    /// The alternatives scored against `greedy`: the fixed ones, then `greedy` with its first word
    /// replaced by each first word; without duplicates and without `greedy` itself.
    fn alternatives_to(&self, greedy: &str) -> Vec<String> {
        let lead_len = greedy.len() - greedy.trim_start().len();
        let (lead, body) = greedy.split_at(lead_len);
        let rest = body.find(char::is_whitespace).map_or("", |i| &body[i..]);
        let mut out: Vec<String> = Vec::new();
        let replaced = self.first_words.iter().map(|w| format!("{lead}{w}{rest}"));
        for alt in self.alternatives.iter().cloned().chain(replaced) {
            if alt != greedy && !alt.is_empty() && !out.contains(&alt) {
                out.push(alt);
            }
        }
        out
    }
}

/// The outcome of one check.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CheckResult {
    /// [`GREEDY_AGREEMENT`], [`NORMALISATION`] or [`REFERENCE_AGREEMENT`].
    pub name: String,
    /// Whether the model passed it.
    pub passed: bool,
    /// The figures behind the verdict, one clause per probe (`; `-separated).
    pub detail: String,
}

/// The outcome of [`check_scoring`].
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CheckReport {
    /// The checked model's [`LanguageModel::name`].
    pub model: String,
    /// Whether every check passed.
    pub passed: bool,
    /// The checks, in the order run: greedy agreement, normalisation, reference agreement (with a
    /// reference only).
    pub checks: Vec<CheckResult>,
}

impl CheckReport {
    /// The names of the checks that failed, in order.
    pub fn failed(&self) -> Vec<String> {
        self.checks
            .iter()
            .filter(|c| !c.passed)
            .map(|c| c.name.clone())
            .collect()
    }
}

/// Runs the checks of the [module documentation](self) on `model`, the reference agreement only when
/// `reference` is given.
///
/// # Errors
/// [`ModelError::InvalidArgument`] for an invalid `config` ([`CheckConfig::validate`]); any error of
/// `model` or `reference` (HTTP, timeouts, [`ModelError::ScoringUnsupported`]).
pub fn check_scoring(
    model: &dyn LanguageModel,
    reference: Option<&dyn LanguageModel>,
    config: &CheckConfig,
) -> Result<CheckReport> {
    config.validate()?;
    let name = model.name();
    let _span = tracing::info_span!("check_scoring", model = %name).entered();
    let mut checks = vec![
        greedy_agreement(model, config)?,
        normalisation(model, config)?,
    ];
    if let Some(reference) = reference {
        checks.push(reference_agreement(model, reference, config)?);
    }
    for c in &checks {
        tracing::debug!(check = %c.name, passed = c.passed, detail = %c.detail, "scoring check");
    }
    Ok(CheckReport {
        model: name,
        passed: checks.iter().all(|c| c.passed),
        checks,
    })
}

/// `Ok` when `report` passed, else [`ModelError::CheckFailed`] naming the model and the failed checks:
/// for callers that refuse to plan with a server whose scores are wrong.
///
/// # Errors
/// [`ModelError::CheckFailed`].
pub fn require_passing(report: &CheckReport) -> Result<()> {
    if report.passed {
        Ok(())
    } else {
        Err(ModelError::CheckFailed {
            model: report.model.clone(),
            failed: report.failed(),
        })
    }
}

/// The index and value of the largest score (the first of equals).
fn argmax(scores: &[ContinuationScore]) -> (usize, f64) {
    scores
        .iter()
        .enumerate()
        .fold((0, f64::NEG_INFINITY), |(bi, bv), (i, s)| {
            if s.logprob > bv {
                (i, s.logprob)
            } else {
                (bi, bv)
            }
        })
}

/// Scores `continuations`, checking that the model answered one score per continuation.
fn score(
    model: &dyn LanguageModel,
    prompt: &str,
    continuations: &[String],
) -> Result<Vec<ContinuationScore>> {
    let scores = model.score_detailed(prompt, continuations)?;
    if scores.len() == continuations.len() {
        Ok(scores)
    } else {
        Err(ModelError::InvalidArgument {
            name: "continuations",
            reason: format!(
                "{} returned {} scores for {} continuations",
                model.name(),
                scores.len(),
                continuations.len()
            ),
        })
    }
}

fn greedy_agreement(model: &dyn LanguageModel, config: &CheckConfig) -> Result<CheckResult> {
    let mut detail = String::new();
    let (mut run, mut passed) = (0usize, 0usize);
    for prompt in config.greedy_prompts.iter().filter(|p| !p.is_empty()) {
        if !detail.is_empty() {
            detail.push_str("; ");
        }
        let greedy = model.generate(prompt, &[], config.greedy_tokens, 0.0)?.text;
        if greedy.is_empty() {
            let _ = write!(detail, "{prompt:?}: no text generated, skipped");
            continue;
        }
        let mut continuations = vec![greedy.clone()];
        continuations.extend(config.alternatives_to(&greedy));
        let scores = score(model, prompt, &continuations)?;
        let first = scores[0]
            .token_logprobs
            .first()
            .copied()
            .unwrap_or(scores[0].logprob);
        let (best, best_lp) = argmax(&scores[1..]);
        let ok = first + config.greedy_margin_nats >= best_lp;
        run += 1;
        passed += usize::from(ok);
        let _ = write!(
            detail,
            "{prompt:?} -> {greedy:?}: first token {first:.3} {} best alternative {:?} {best_lp:.3}",
            if ok { ">=" } else { "<" },
            continuations[best + 1],
        );
    }
    let ok = run > 0 && passed == run;
    Ok(CheckResult {
        name: GREEDY_AGREEMENT.to_string(),
        passed: ok,
        detail: format!("{passed}/{run} probes pass: {detail}"),
    })
}

fn normalisation(model: &dyn LanguageModel, config: &CheckConfig) -> Result<CheckResult> {
    let mut detail = String::new();
    let mut all_ok = true;
    for set in &config.closed_sets {
        if !detail.is_empty() {
            detail.push_str("; ");
        }
        let scores = score(model, &set.prompt, &set.candidates)?;
        let total: f64 = scores.iter().map(|s| s.logprob.exp()).sum();
        let (best, best_lp) = argmax(&scores);
        // Scores above 0 by float noise (a probability of 1 rounded up) are not a fault.
        let ok = total <= 1.0 + config.normalisation_tolerance && best_lp <= 1e-6;
        all_ok &= ok;
        let _ = write!(
            detail,
            "{:?} ({} candidates): probabilities sum to {total:.4} ({} {:.2}), highest score {best_lp:.3} ({:?})",
            set.prompt,
            set.candidates.len(),
            if total <= 1.0 + config.normalisation_tolerance {
                "<="
            } else {
                ">"
            },
            1.0 + config.normalisation_tolerance,
            set.candidates[best],
        );
    }
    Ok(CheckResult {
        name: NORMALISATION.to_string(),
        passed: all_ok,
        detail,
    })
}

fn reference_agreement(
    model: &dyn LanguageModel,
    reference: &dyn LanguageModel,
    config: &CheckConfig,
) -> Result<CheckResult> {
    let probes = config
        .closed_sets
        .iter()
        .map(|s| (s.prompt.clone(), s.candidates.clone()))
        .chain(
            config
                .greedy_prompts
                .iter()
                .filter(|p| !p.is_empty() && !config.alternatives.is_empty())
                .map(|p| (p.clone(), config.alternatives.clone())),
        );
    let tol = config.reference_tolerance_nats_per_token;
    let (mut candidates, mut within, mut prompts, mut same_best) = (0usize, 0usize, 0usize, 0usize);
    // The worst candidate: (difference per token, prompt, candidate, model score, reference score).
    let mut worst: Option<(f64, String, String, f64, f64)> = None;
    let mut argmax_misses = Vec::new();
    for (prompt, cands) in probes {
        let m = score(model, &prompt, &cands)?;
        let r = score(reference, &prompt, &cands)?;
        let tokens = |i: usize| m[i].tokens.len().max(r[i].tokens.len()).max(1) as f64;
        for i in 0..cands.len() {
            let per_token = (m[i].logprob - r[i].logprob).abs() / tokens(i);
            candidates += 1;
            within += usize::from(per_token <= tol);
            if worst
                .as_ref()
                .is_none_or(|w| per_token > w.0 || per_token.is_nan())
            {
                worst = Some((
                    per_token,
                    prompt.clone(),
                    cands[i].clone(),
                    m[i].logprob,
                    r[i].logprob,
                ));
            }
        }
        let (mi, _) = argmax(&m);
        let (ri, r_best) = argmax(&r);
        prompts += 1;
        if mi == ri || r_best - r[mi].logprob <= tol * tokens(mi) {
            same_best += 1;
        } else {
            argmax_misses.push(format!(
                "{prompt:?}: best {:?} (reference's best {:?})",
                cands[mi], cands[ri]
            ));
        }
    }
    let ok = within == candidates && same_best == prompts;
    let mut detail = format!(
        "against {}: {within}/{candidates} candidates within {tol} nats per token",
        reference.name()
    );
    if let Some((per_token, prompt, cand, ms, rs)) = worst {
        let _ = write!(
            detail,
            ", largest difference {per_token:.3} per token on {cand:?} after {prompt:?} ({ms:.3} vs reference {rs:.3})"
        );
    }
    let _ = write!(
        detail,
        "; same best candidate on {same_best}/{prompts} prompts"
    );
    for miss in argmax_misses {
        let _ = write!(detail, "; {miss}");
    }
    Ok(CheckResult {
        name: REFERENCE_AGREEMENT.to_string(),
        passed: ok,
        detail,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testing::ToyModel;
    use crate::{FinishReason, Generation};

    /// The toy model with every token log-probability changed by `f`.
    struct Warped<F: Fn(f64) -> f64>(ToyModel, F);

    impl<F: Fn(f64) -> f64> LanguageModel for Warped<F> {
        fn name(&self) -> String {
            "warped".to_string()
        }
        fn generate(&self, p: &str, s: &[String], n: usize, t: f64) -> Result<Generation> {
            self.0.generate(p, s, n, t)
        }
        fn score_detailed(&self, p: &str, cs: &[String]) -> Result<Vec<ContinuationScore>> {
            Ok(self
                .0
                .score_detailed(p, cs)?
                .into_iter()
                .map(|mut s| {
                    s.token_logprobs = s.token_logprobs.iter().map(|&x| (self.1)(x)).collect();
                    s.logprob = s.token_logprobs.iter().sum();
                    s
                })
                .collect())
        }
    }

    fn check(model: &dyn LanguageModel, reference: Option<&dyn LanguageModel>) -> CheckReport {
        check_scoring(model, reference, &CheckConfig::default()).unwrap()
    }

    fn passed(report: &CheckReport, name: &str) -> bool {
        report
            .checks
            .iter()
            .find(|c| c.name == name)
            .unwrap()
            .passed
    }

    #[test]
    fn a_correct_model_passes_every_check() {
        let toy = ToyModel::new();
        let report = check(&toy, Some(&toy));
        assert!(report.passed, "{report:#?}");
        assert_eq!(report.model, "toy");
        assert_eq!(report.checks.len(), 3);
        assert!(require_passing(&report).is_ok());
        assert!(
            report.checks[0].detail.starts_with("3/3 probes pass"),
            "{report:#?}"
        );
    }

    #[test]
    fn shifted_logprobs_fail_greedy_agreement() {
        let shifted = ToyModel::new().with_shifted_logprobs(true);
        let report = check(&shifted, None);
        assert!(!passed(&report, GREEDY_AGREEMENT), "{report:#?}");
        assert!(passed(&report, NORMALISATION), "{report:#?}");
        assert_eq!(report.checks.len(), 2, "no reference, no agreement check");
        match require_passing(&report).unwrap_err() {
            ModelError::CheckFailed { model, failed } => {
                assert_eq!(model, "toy-shifted");
                assert_eq!(failed, vec![GREEDY_AGREEMENT.to_string()]);
            }
            other => panic!("{other}"),
        }
    }

    #[test]
    fn unnormalised_scores_fail_normalisation() {
        // Every probability tripled: still ordered as the model generates, but sums exceed 1.
        let unnormalised = Warped(ToyModel::new(), |x| x + 3f64.ln());
        let report = check(&unnormalised, None);
        assert!(passed(&report, GREEDY_AGREEMENT), "{report:#?}");
        assert!(!passed(&report, NORMALISATION), "{report:#?}");
        assert!(report.checks[1].detail.contains("> 1.05"), "{report:#?}");
    }

    #[test]
    fn a_disagreeing_model_fails_reference_agreement() {
        // Log-probabilities tripled: same order, still normalised (p^3 sums to less), far from the
        // reference.
        let toy = ToyModel::new();
        let sharper = Warped(toy, |x| 3.0 * x);
        let report = check(&sharper, Some(&toy));
        assert!(passed(&report, GREEDY_AGREEMENT), "{report:#?}");
        assert!(passed(&report, NORMALISATION), "{report:#?}");
        assert!(!passed(&report, REFERENCE_AGREEMENT), "{report:#?}");
        assert!(
            report.checks[2].detail.contains("against toy"),
            "{report:#?}"
        );
        // A reversed order fails the best-candidate comparison as well.
        let reversed = Warped(toy, |x| -1.0 - x);
        let report = check(&reversed, Some(&toy));
        assert!(!passed(&report, REFERENCE_AGREEMENT), "{report:#?}");
        assert!(
            report.checks[2].detail.contains("reference's best"),
            "{report:#?}"
        );
    }

    #[test]
    fn a_model_that_generates_nothing_fails_greedy_agreement() {
        struct Mute;
        impl LanguageModel for Mute {
            fn name(&self) -> String {
                "mute".to_string()
            }
            fn generate(&self, _: &str, _: &[String], _: usize, _: f64) -> Result<Generation> {
                Ok(Generation {
                    text: String::new(),
                    tokens: Some(0),
                    finish_reason: FinishReason::EndOfSequence,
                })
            }
            fn score_detailed(&self, p: &str, cs: &[String]) -> Result<Vec<ContinuationScore>> {
                ToyModel::new().score_detailed(p, cs)
            }
        }
        let report = check(&Mute, None);
        assert!(!passed(&report, GREEDY_AGREEMENT), "{report:#?}");
        assert!(report.checks[0].detail.contains("no text generated"));
    }

    #[test]
    fn alternatives_replace_the_first_word() {
        let c = CheckConfig::default();
        assert_eq!(
            c.alternatives_to(" 4, 5,"),
            vec!["\n", " the", " and", " of", " a", " the 5,", " banana 5,"]
        );
        assert!(!c.alternatives_to(" the").contains(&" the".to_string()));
    }

    #[test]
    fn config_defaults_round_trip_and_are_validated() {
        let c = CheckConfig::default();
        let back: CheckConfig = serde_json::from_str(&serde_json::to_string(&c).unwrap()).unwrap();
        assert_eq!(back, c);
        let partial: CheckConfig = serde_json::from_str(r#"{"greedy_tokens": 2}"#).unwrap();
        assert_eq!(partial.greedy_tokens, 2);
        assert_eq!(partial.closed_sets, c.closed_sets);
        let bad = CheckConfig {
            normalisation_tolerance: -1.0,
            ..CheckConfig::default()
        };
        assert!(matches!(
            check_scoring(&ToyModel::new(), None, &bad),
            Err(ModelError::InvalidArgument {
                name: "normalisation_tolerance",
                ..
            })
        ));
        let empty = CheckConfig {
            closed_sets: Vec::new(),
            ..CheckConfig::default()
        };
        assert!(empty.validate().is_err());
    }
}
