//! Scores as plug-ins: the [`StepScore`] trait and the [`ScoreRegistry`] that names them.
//!
//! A new failure-detection score is one [`StepScore`] implementation plus one
//! [`ScoreRegistry::register`] call: calibration ([`Scorer::calibrate`]), calibration files
//! ([`ScoreRegistry::from_calibration`]), evaluation ([`crate::eval`]) and the report's colours and
//! charts ([`ScoreGroup`]) then treat it as they treat the built-in scores, which register the same way
//! ([`ScoreRegistry::builtin`]).

use std::sync::Arc;

use serde::{Deserialize, Serialize};
use vigil_core::DiffusionScoring;

use super::{FittedScore, ScoreConfig, ScoreKind, Scorer};
use crate::rollouts::RolloutEpisode;
use crate::{Calibration, MonitorError, Result};

/// Where a score appears in a report: its bar colour and the balanced-accuracy charts that show it
/// (the two panels of the thesis's PushT figure, STAC against the baselines and STAC against the
/// temporal variants).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ScoreGroup {
    /// A STAC statistic: colour 0, in both panels.
    Stac,
    /// A baseline (and any row that is not a registered score, e.g. the VLM's): colour 1, in the
    /// baselines panel.
    Baseline,
    /// A temporal variant of a baseline: colour 2, in the temporal panel.
    Temporal,
    /// A control that is not a detector (elapsed time): colour 3, in the temporal panel.
    Control,
}

impl ScoreGroup {
    /// The bar colour (an index into the report's palette).
    pub fn colour(self) -> usize {
        match self {
            Self::Stac => 0,
            Self::Baseline => 1,
            Self::Temporal => 2,
            Self::Control => 3,
        }
    }

    /// Whether the "STAC vs baselines" panel shows it.
    pub fn in_baselines_chart(self) -> bool {
        matches!(self, Self::Stac | Self::Baseline)
    }

    /// Whether the "STAC vs temporal variants" panel shows it.
    pub fn in_temporal_chart(self) -> bool {
        matches!(self, Self::Stac | Self::Temporal | Self::Control)
    }
}

/// The number a calibration takes from each episode's cumulative scores `eta_0..eta_T`. An episode is
/// flagged when `eta_t` exceeds the threshold at any step, so the calibration must threshold the
/// maximum (the default); for a nonnegative score that is the final value. The final value is kept as
/// an option: the reference code's rule, which for a score that can be negative (KDE-KL) breaks the
/// guarantee.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum EpisodeStatistic {
    /// `eta_T` (0 for an empty episode).
    FinalCumulative,
    /// `max_t eta_t` (0 for an empty episode).
    MaxCumulative,
}

impl EpisodeStatistic {
    /// The statistic of one episode's cumulative scores.
    pub fn of(self, cumulative: &[f64]) -> f64 {
        match self {
            Self::FinalCumulative => cumulative.last().copied().unwrap_or(0.0),
            Self::MaxCumulative => cumulative.iter().copied().reduce(f64::max).unwrap_or(0.0),
        }
    }
}

/// What a score sees while it scores an episode: its settings, what calibration fitted, the policy.
#[derive(Clone, Copy)]
pub struct ScoreContext<'a> {
    name: &'a str,
    fitted: &'a FittedScore,
    policy: Option<&'a dyn DiffusionScoring>,
}

impl std::fmt::Debug for ScoreContext<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ScoreContext")
            .field("name", &self.name)
            .field("fitted", &self.fitted)
            .field("policy", &self.policy.is_some())
            .finish()
    }
}

impl<'a> ScoreContext<'a> {
    /// The context of score `name` with `fitted` settings and state.
    pub fn new(
        name: &'a str,
        fitted: &'a FittedScore,
        policy: Option<&'a dyn DiffusionScoring>,
    ) -> Self {
        Self {
            name,
            fitted,
            policy,
        }
    }

    /// The score's settings.
    pub fn config(&self) -> &'a ScoreConfig {
        &self.fitted.score
    }

    /// The settings with what calibration fitted.
    pub fn fitted(&self) -> &'a FittedScore {
        self.fitted
    }

    /// Sampled chunks per step the score uses on `ep` ([`ScoreConfig::batch`]).
    pub fn batch(&self, ep: &RolloutEpisode) -> usize {
        self.config().batch(ep)
    }

    /// The sampled chunks of step `t` that the score uses, `[batch, h, A]`.
    pub fn samples<'e>(&self, ep: &'e RolloutEpisode, t: usize) -> &'e [f32] {
        &ep.samples(t)[..self.batch(ep) * ep.horizon * ep.action_dim]
    }

    /// The action dimensions the score keeps ([`ScoreConfig::dims`], default all).
    pub fn dims(&self, ep: &RolloutEpisode) -> Vec<usize> {
        self.config()
            .dims
            .clone()
            .unwrap_or_else(|| (0..ep.action_dim).collect())
    }

    /// The policy.
    ///
    /// # Errors
    /// [`MonitorError::NeedsPolicy`] when the scorer has none.
    pub fn policy(&self) -> Result<&'a dyn DiffusionScoring> {
        self.policy.ok_or_else(|| MonitorError::NeedsPolicy {
            score: self.name.to_owned(),
        })
    }

    /// A policy error at step `t` of `ep`, naming the score.
    pub fn model_error(
        &self,
        ep: &RolloutEpisode,
        t: usize,
        source: vigil_core::BoxError,
    ) -> MonitorError {
        MonitorError::Model {
            score: self.name.to_owned(),
            episode: ep.index,
            step: t,
            source,
        }
    }
}

/// A failure-detection score: one number per inference step of a recorded episode, summed into the
/// cumulative score that a calibrated threshold flags.
pub trait StepScore: Send + Sync {
    /// The score's name, unique in a registry (e.g. `stac-mmd`): the calibration's `score_name`, the
    /// report's row.
    fn name(&self) -> &str;

    /// The recorded columns it reads ([`vigil_data::columns`]); scoring an episode without one of them
    /// fails naming it ([`crate::RolloutEpisode::has_column`]).
    fn columns(&self) -> &[&'static str];

    /// The value at each inference step of `ep`, `[T]` (`None` where undefined, e.g. the first step of a
    /// temporal score).
    ///
    /// # Errors
    /// Whatever the score's computation fails with.
    fn step_scores(&self, ep: &RolloutEpisode, ctx: &ScoreContext<'_>) -> Result<Vec<Option<f64>>>;

    /// The value at inference step `t` of `ep` alone, equal to entry `t` of
    /// [`StepScore::step_scores`]: what the streaming [`crate::ScoreDetector`] asks at each step, with
    /// `ep` holding the episode's steps so far. The default scores every step and keeps entry `t`
    /// (correct for any score, quadratic over a streamed episode); the built-in scores compute step `t`
    /// only.
    ///
    /// # Errors
    /// As [`StepScore::step_scores`].
    fn step_score(
        &self,
        ep: &RolloutEpisode,
        t: usize,
        ctx: &ScoreContext<'_>,
    ) -> Result<Option<f64>> {
        Ok(self.step_scores(ep, ctx)?.get(t).copied().flatten())
    }

    /// Whether every value is `>= 0` (default true), so that the final cumulative score is its maximum.
    fn nonnegative(&self) -> bool {
        true
    }

    /// The statistic a calibration thresholds (default: the maximum of the cumulative score, which
    /// for a nonnegative score is its final value). An episode alarms when its cumulative score
    /// exceeds the threshold at any step, so the maximum is what the conformal guarantee is about.
    fn calibration_statistic(&self) -> EpisodeStatistic {
        EpisodeStatistic::MaxCumulative
    }

    /// Its group in reports (default [`ScoreGroup::Baseline`]).
    fn group(&self) -> ScoreGroup {
        ScoreGroup::Baseline
    }

    /// Whether it needs the policy (default false).
    fn needs_policy(&self) -> bool {
        false
    }

    /// Whether it is fitted on the calibration episodes and cannot score without that fit (default
    /// false). Calibration then scores each calibration episode with a fit on the others
    /// (leave-one-episode-out) so that its scores are not optimistic.
    fn fits_on_calibration(&self) -> bool {
        false
    }

    /// Fits the score on calibration episodes, storing what it learns in `fitted` (its own state in
    /// [`FittedScore::state`]); default: nothing to fit.
    ///
    /// # Errors
    /// Whatever the fit fails with.
    fn fit(
        &self,
        fitted: &mut FittedScore,
        episodes: &[&RolloutEpisode],
        policy: Option<&dyn DiffusionScoring>,
    ) -> Result<()> {
        let _ = (fitted, episodes, policy);
        Ok(())
    }
}

/// The scores known by name, in registration order (the order of reports and of `all`).
#[derive(Clone, Default)]
pub struct ScoreRegistry {
    scores: Vec<Arc<dyn StepScore>>,
}

impl std::fmt::Debug for ScoreRegistry {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_list().entries(self.names()).finish()
    }
}

impl ScoreRegistry {
    /// A registry without scores.
    pub fn empty() -> Self {
        Self::default()
    }

    /// The built-in scores, in the order of [`ScoreKind::ALL`] (STAC first).
    pub fn builtin() -> Self {
        Self {
            scores: ScoreKind::ALL
                .iter()
                .filter_map(|kind| kind.step_score())
                .collect(),
        }
    }

    /// Adds a score.
    ///
    /// # Errors
    /// [`MonitorError::DuplicateScore`] when a score of that name is registered already.
    pub fn register(&mut self, score: impl StepScore + 'static) -> Result<()> {
        self.register_arc(Arc::new(score))
    }

    /// Adds a shared score ([`ScoreRegistry::register`]).
    ///
    /// # Errors
    /// [`MonitorError::DuplicateScore`].
    pub fn register_arc(&mut self, score: Arc<dyn StepScore>) -> Result<()> {
        if self.position(score.name()).is_some() {
            return Err(MonitorError::DuplicateScore {
                name: score.name().to_owned(),
            });
        }
        self.scores.push(score);
        Ok(())
    }

    /// The registered names, in order.
    pub fn names(&self) -> impl Iterator<Item = &str> {
        self.scores.iter().map(|s| s.name())
    }

    /// The registered scores, in order.
    pub fn scores(&self) -> &[Arc<dyn StepScore>] {
        &self.scores
    }

    /// The position of `name` in registration order.
    pub fn position(&self, name: &str) -> Option<usize> {
        self.scores.iter().position(|s| s.name() == name)
    }

    /// The score named `name`.
    ///
    /// # Errors
    /// [`MonitorError::UnknownScore`] listing the registered names.
    pub fn get(&self, name: &str) -> Result<&Arc<dyn StepScore>> {
        self.position(name)
            .map(|i| &self.scores[i])
            .ok_or_else(|| MonitorError::UnknownScore {
                name: name.to_owned(),
                known: self.names().collect::<Vec<_>>().join(", "),
            })
    }

    /// The scores `names` select, in the order given; `all` anywhere selects every registered score.
    ///
    /// # Errors
    /// [`MonitorError::UnknownScore`] for the first unknown name.
    pub fn select(&self, names: &[String]) -> Result<Vec<Arc<dyn StepScore>>> {
        if names.iter().any(|n| n == "all") {
            return Ok(self.scores.clone());
        }
        names.iter().map(|n| self.get(n).cloned()).collect()
    }

    /// The report group of a result row: the registered score's, [`ScoreGroup::Baseline`] for any other
    /// row (the VLM's, Sentinel's).
    pub fn group(&self, row: &str) -> ScoreGroup {
        self.position(row)
            .map_or(ScoreGroup::Baseline, |i| self.scores[i].group())
    }

    /// The default config of the score named `name`: [`ScoreConfig::of`] its kind for a built-in one,
    /// [`ScoreConfig::custom`] otherwise.
    ///
    /// # Errors
    /// [`MonitorError::UnknownScore`].
    pub fn config(&self, name: &str) -> Result<ScoreConfig> {
        self.get(name)?;
        Ok(match ScoreKind::from_name(name) {
            Ok(kind) => ScoreConfig::of(kind),
            Err(_) => ScoreConfig::custom(name),
        })
    }

    fn resolve(&self, config: &ScoreConfig) -> Result<Arc<dyn StepScore>> {
        let name = config
            .score_name()
            .ok_or_else(|| MonitorError::InvalidConfig {
                field: "name",
                value: "none".to_owned(),
                reason: "a custom score config names its registered score".to_owned(),
            })?;
        self.get(name).cloned()
    }

    /// A scorer for `config` (the score it names, with its settings).
    ///
    /// # Errors
    /// [`MonitorError::UnknownScore`], [`MonitorError::InvalidConfig`] for a custom config without a
    /// name, [`MonitorError::NeedsPolicy`].
    pub fn scorer<'a>(
        &self,
        config: ScoreConfig,
        policy: Option<&'a dyn DiffusionScoring>,
    ) -> Result<Scorer<'a>> {
        Scorer::with_score(self.resolve(&config)?, config, policy)
    }

    /// The scorer a calibration file describes (what it fitted included).
    ///
    /// # Errors
    /// [`MonitorError::ConfigMismatch`] when the file's config is not a [`FittedScore`]; as
    /// [`ScoreRegistry::scorer`].
    pub fn from_calibration<'a>(
        &self,
        calibration: &Calibration,
        policy: Option<&'a dyn DiffusionScoring>,
    ) -> Result<Scorer<'a>> {
        let fitted: FittedScore =
            serde_json::from_value(calibration.config.clone()).map_err(|source| {
                MonitorError::ConfigMismatch {
                    expected: "FittedScore",
                    source,
                }
            })?;
        Scorer::fitted_with(self.resolve(&fitted.score)?, fitted, policy)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    struct Constant(&'static str, f64);

    impl StepScore for Constant {
        fn name(&self) -> &str {
            self.0
        }
        fn columns(&self) -> &[&'static str] {
            &[]
        }
        fn nonnegative(&self) -> bool {
            self.1 >= 0.0
        }
        fn step_scores(
            &self,
            ep: &RolloutEpisode,
            _: &ScoreContext<'_>,
        ) -> Result<Vec<Option<f64>>> {
            Ok(vec![Some(self.1); ep.steps()])
        }
    }

    #[test]
    fn builtin_registry_has_every_kind_in_order_with_its_group() {
        let r = ScoreRegistry::builtin();
        let names: Vec<&str> = r.names().collect();
        assert_eq!(names, ScoreKind::ALL.map(ScoreKind::name).to_vec());
        // Today's report rules: `stac*` colour 0, `temporal*` 2, elapsed time 3, the rest 1.
        for name in names {
            let colour = if name.starts_with("stac") {
                0
            } else if name.starts_with("temporal") {
                2
            } else if name == "elapsed-time" {
                3
            } else {
                1
            };
            assert_eq!(r.group(name).colour(), colour, "{name}");
        }
        assert_eq!(r.group("sentinel:stac-mmd"), ScoreGroup::Baseline);
        assert_eq!(r.group("vlm:x:video-qa"), ScoreGroup::Baseline);
        assert!(
            ScoreGroup::Control.in_temporal_chart() && !ScoreGroup::Control.in_baselines_chart()
        );
        assert!(ScoreGroup::Stac.in_temporal_chart() && ScoreGroup::Stac.in_baselines_chart());
        assert_eq!(
            r.position("elapsed-time"),
            Some(11),
            "the last built-in score"
        );
    }

    #[test]
    fn registering_adds_a_score_by_name_and_refuses_duplicates() {
        let mut r = ScoreRegistry::builtin();
        r.register(Constant("constant", 2.0)).unwrap();
        assert_eq!(r.position("constant"), Some(12));
        let err = r.register(Constant("stac-mmd", 1.0)).unwrap_err();
        assert!(
            matches!(&err, MonitorError::DuplicateScore { name } if name == "stac-mmd"),
            "{err}"
        );
        let config = r.config("constant").unwrap();
        assert_eq!(
            (config.kind, config.name.as_deref()),
            (ScoreKind::Custom, Some("constant"))
        );
        assert_eq!(
            r.config("recon").unwrap(),
            ScoreConfig::of(ScoreKind::Recon)
        );
        let picked = r
            .select(&["constant".to_owned(), "stac-rkl".to_owned()])
            .unwrap();
        assert_eq!(
            picked.iter().map(|s| s.name()).collect::<Vec<_>>(),
            ["constant", "stac-rkl"]
        );
        assert_eq!(r.select(&["all".to_owned()]).unwrap().len(), 13);
        let err = r.get("nope").map(|_| ()).unwrap_err().to_string();
        assert!(err.contains("nope") && err.contains("constant"), "{err}");
        let err = ScoreRegistry::builtin().scorer(ScoreConfig::custom("constant"), None);
        assert!(matches!(err, Err(MonitorError::UnknownScore { .. })));
        let mismatch = Scorer::with_score(
            Arc::new(Constant("constant", 1.0)),
            ScoreConfig::of(ScoreKind::StacMmd),
            None,
        );
        assert!(matches!(
            mismatch,
            Err(MonitorError::InvalidConfig { field: "kind", .. })
        ));
        let scorer = r.scorer(config, None).unwrap();
        assert_eq!(
            (scorer.name(), scorer.kind()),
            ("constant", ScoreKind::Custom)
        );
    }

    #[test]
    fn episode_statistics_and_the_default_for_signed_scores() {
        assert_eq!(EpisodeStatistic::FinalCumulative.of(&[1.0, 3.0, 2.0]), 2.0);
        assert_eq!(EpisodeStatistic::MaxCumulative.of(&[1.0, 3.0, 2.0]), 3.0);
        assert_eq!(EpisodeStatistic::MaxCumulative.of(&[]), 0.0);
        assert_eq!(
            Constant("down", -1.0).calibration_statistic(),
            EpisodeStatistic::MaxCumulative
        );
        // For a nonnegative score the maximum is the final value: the default is the maximum for all.
        assert_eq!(
            Constant("up", 1.0).calibration_statistic(),
            EpisodeStatistic::MaxCumulative
        );
    }
}
