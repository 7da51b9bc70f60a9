//! Demonstration scores from an [`InfluenceTable`]: CUPID's performance influence, the quality
//! score, CUPID-Quality, and the random and oracle baselines; filter-k and select-k.
//!
//! - **Performance influence** (thesis eq. 3.3, alg. 1): `sum over rollouts of w(tau) * sum(tau, xi)`.
//!   [`Aggregation::Sum`] (default, the reference code) takes `w = R` with `R = +1 / -1`;
//!   [`Aggregation::Mean`] (the thesis's estimator) takes `w = R / (m * H_tau)`, `H_tau` the rollout's
//!   samples. Rankings differ only where rollouts differ in length. [`ScoreConfig::baseline`]
//!   subtracts the mean return from `R` first (beyond the thesis: a REINFORCE baseline against the
//!   variance the thesis names; with all rollouts failing, or all succeeding, every weight is then 0).
//! - **Quality** (eq. 3.4): `1/m sum over tau of max_of_min(tau, xi) - min_of_max(tau, xi)`; no returns.
//! - **CUPID-Quality** (app. C.3, as the reference code combines them): `0.5 * mm(performance) +
//!   0.25 * mm(mean max_of_min) + 0.25 * mm(-mean min_of_max)` with `mm` the min-max normalisation to
//!   `[0, 1]` over the demonstrations scored; a term that is constant is left out and the weights
//!   renormalised.
//! - **Random**: seeded uniform scores. **Oracle**: the demonstrations' recorded `quality` tier
//!   (`high` 2, `medium` 1, `low` 0), or with [`ScoreConfig::oracle_strategies`] their recorded
//!   `strategy` labels in that order (best first); ties broken by a seeded draw.
//!
//! Higher is better throughout: filter-k removes the `k` lowest-scored training demonstrations,
//! select-k adds the `k` highest-scored holdout ones.

use rand::Rng as _;
use serde::{Deserialize, Serialize};

use crate::error::{CurateError, Result};
use crate::features::SetKind;
use crate::influence::InfluenceTable;

/// A scoring method.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Method {
    /// Performance influence (CUPID).
    Cupid,
    /// Performance influence with the quality terms (CUPID-Quality).
    CupidQuality,
    /// The quality score alone.
    Quality,
    /// Seeded random scores.
    Random,
    /// The recorded quality tier.
    Oracle,
    /// Mean state distance to the successful rollouts (the thesis's Success Similarity baseline;
    /// [`crate::baselines::success_similarity`]).
    SuccessSimilarity,
    /// A classifier of successful vs failed rollout states (Demo-SCORE;
    /// [`crate::baselines::demo_score`]).
    DemoScore,
}

impl Method {
    /// Every method.
    pub const ALL: [Self; 7] = [
        Self::Cupid,
        Self::CupidQuality,
        Self::Quality,
        Self::Random,
        Self::Oracle,
        Self::SuccessSimilarity,
        Self::DemoScore,
    ];

    /// The command-line name.
    pub fn name(self) -> &'static str {
        match self {
            Self::Cupid => "cupid",
            Self::CupidQuality => "cupid-quality",
            Self::Quality => "quality",
            Self::Random => "random",
            Self::Oracle => "oracle",
            Self::SuccessSimilarity => "success-similarity",
            Self::DemoScore => "demo-score",
        }
    }

    /// Whether the method scores from the samples' states rather than from the influence table
    /// (then [`crate::curate::score_features`] computes it; [`score`] refuses it).
    pub fn from_states(self) -> bool {
        matches!(self, Self::SuccessSimilarity | Self::DemoScore)
    }
}

impl std::str::FromStr for Method {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Self, String> {
        Self::ALL
            .into_iter()
            .find(|m| m.name() == s)
            .ok_or_else(|| {
                let names: Vec<&str> = Self::ALL.iter().map(|m| m.name()).collect();
                format!("unknown method {s:?} ({})", names.join(", "))
            })
    }
}

/// How rollouts are weighted in the performance influence.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Aggregation {
    /// `R` per rollout (the reference code).
    #[default]
    Sum,
    /// `R / (m * H_tau)` (the thesis's estimator).
    Mean,
}

/// Settings of a scoring.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ScoreConfig {
    /// The method (default CUPID).
    pub method: Method,
    /// Rollout weights (default the reference's plain sum).
    pub aggregation: Aggregation,
    /// Subtract the mean return (default off, as the thesis).
    pub baseline: bool,
    /// Seed of the random scores and the oracle's tie-break (default 0).
    pub seed: u64,
    /// The oracle ranks by the demonstrations' `strategy` labels in this order, best first, instead
    /// of by their quality tiers (default: absent, the tiers).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub oracle_strategies: Option<Vec<String>>,
}

impl Default for ScoreConfig {
    fn default() -> Self {
        Self {
            method: Method::Cupid,
            aggregation: Aggregation::Sum,
            baseline: false,
            seed: 0,
            oracle_strategies: None,
        }
    }
}

/// One demonstration's score and its parts.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DemoScore {
    /// Its set.
    pub set: SetKind,
    /// Its episode index in its dataset.
    pub episode_index: usize,
    /// The method's score (higher is better).
    pub score: f64,
    /// Performance influence.
    pub performance: f64,
    /// Mean over rollouts of max_of_min.
    pub max_of_min: f64,
    /// Mean over rollouts of min_of_max.
    pub min_of_max: f64,
    /// Its recorded quality tier, if any.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub quality: Option<String>,
    /// Its recorded strategy label, if any.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub strategy: Option<String>,
}

/// Every demonstration's influence parts (performance influence under `config`'s aggregation and
/// baseline, mean max-of-min and min-of-max), its `score` left at 0: what every method starts
/// from, the state-based ones included.
///
/// # Errors
/// [`CurateError::Argument`] for an empty table.
pub fn parts(table: &InfluenceTable, config: &ScoreConfig) -> Result<Vec<DemoScore>> {
    let (m, n) = (table.rollouts.len(), table.demos.len());
    if m == 0 || n == 0 {
        return Err(CurateError::Argument {
            name: "influence table".into(),
            value: format!("{m} rollouts x {n} demonstrations"),
            reason: "nothing to score".into(),
        });
    }
    let returns: Vec<f64> = table
        .rollouts
        .iter()
        .map(|r| if r.success == Some(true) { 1.0 } else { -1.0 })
        .collect();
    #[allow(clippy::cast_precision_loss)]
    let mean_r = returns.iter().sum::<f64>() / m as f64;
    let weights: Vec<f64> = table
        .rollouts
        .iter()
        .zip(&returns)
        .map(|(r, &ret)| {
            let ret = if config.baseline { ret - mean_r } else { ret };
            #[allow(clippy::cast_precision_loss)]
            match config.aggregation {
                Aggregation::Sum => ret,
                Aggregation::Mean => ret / (m as f64 * r.rows.max(1) as f64),
            }
        })
        .collect();
    let mut out = Vec::with_capacity(n);
    for (j, demo) in table.demos.iter().enumerate() {
        let (mut perf, mut mom, mut mam) = (0f64, 0f64, 0f64);
        for (t, w) in weights.iter().enumerate() {
            perf += w * f64::from(table.sum.data[t * n + j]);
            mom += f64::from(table.max_of_min.data[t * n + j]);
            mam += f64::from(table.min_of_max.data[t * n + j]);
        }
        #[allow(clippy::cast_precision_loss)]
        let mf = m as f64;
        out.push(DemoScore {
            set: demo.set,
            episode_index: demo.rows.episode_index,
            score: 0.0,
            performance: perf,
            max_of_min: mom / mf,
            min_of_max: mam / mf,
            quality: demo.rows.quality.clone(),
            strategy: demo.rows.strategy.clone(),
        });
    }
    Ok(out)
}

/// Scores every demonstration of the table (training and holdout ones alike; each curation step
/// reads its own set's) with one of the influence-table methods.
///
/// # Errors
/// Those of [`parts`]; [`CurateError::Argument`] for the oracle without quality labels, or for a
/// method that scores from states ([`Method::from_states`]: [`crate::curate::score_features`]
/// computes those).
pub fn score(table: &InfluenceTable, config: &ScoreConfig) -> Result<Vec<DemoScore>> {
    let mut out = parts(table, config)?;
    let mut rng = vigil_core::rng::seeded(vigil_core::rng::derive_seed(config.seed, 7));
    match config.method {
        Method::Cupid => out.iter_mut().for_each(|d| d.score = d.performance),
        Method::Quality => out
            .iter_mut()
            .for_each(|d| d.score = d.max_of_min - d.min_of_max),
        Method::CupidQuality => {
            let terms = [
                (0.5, out.iter().map(|d| d.performance).collect::<Vec<_>>()),
                (0.25, out.iter().map(|d| d.max_of_min).collect()),
                (0.25, out.iter().map(|d| -d.min_of_max).collect()),
            ];
            let kept: Vec<(f64, Vec<f64>)> = terms
                .into_iter()
                .filter_map(|(w, v)| min_max(&v).map(|v| (w, v)))
                .collect();
            let total: f64 = kept.iter().map(|(w, _)| w).sum();
            for (i, d) in out.iter_mut().enumerate() {
                d.score = if total > 0.0 {
                    kept.iter().map(|(w, v)| w * v[i]).sum::<f64>() / total
                } else {
                    0.0
                };
            }
        }
        Method::Random => out.iter_mut().for_each(|d| d.score = rng.random()),
        Method::Oracle => {
            // The labels best first: the quality tiers, or the given strategy order.
            type Label = fn(&DemoScore) -> Option<&str>;
            let (field, order, label_of): (&str, Vec<&str>, Label) = match &config.oracle_strategies
            {
                Some(order) => (
                    "strategy",
                    order.iter().map(String::as_str).collect(),
                    |d| d.strategy.as_deref(),
                ),
                None => ("quality", vec!["high", "medium", "low"], |d| {
                    d.quality.as_deref()
                }),
            };
            for d in &mut out {
                let label = label_of(d);
                let Some(rank) = label.and_then(|l| order.iter().position(|o| *o == l)) else {
                    return Err(CurateError::Argument {
                        name: "method".into(),
                        value: "oracle".into(),
                        reason: format!(
                            "needs each demonstration's `{field}` label, one of {}; {} episode {} has {label:?}",
                            order.join(" / "),
                            d.set.name(),
                            d.episode_index
                        ),
                    });
                };
                // Earlier in the order scores higher (the last label 0); a tie-break below the
                // labels' spacing.
                #[allow(clippy::cast_precision_loss)]
                let best_first = (order.len() - 1 - rank) as f64;
                d.score = best_first + 0.5 * rng.random::<f64>();
            }
        }
        Method::SuccessSimilarity | Method::DemoScore => {
            return Err(CurateError::Argument {
                name: "method".into(),
                value: config.method.name().into(),
                reason: "scores from the samples' states, not from the influence table (use curate::score_features)".into(),
            });
        }
    }
    Ok(out)
}

/// Min-max normalisation to `[0, 1]`; `None` for a constant (or empty) vector.
fn min_max(v: &[f64]) -> Option<Vec<f64>> {
    let lo = v.iter().copied().fold(f64::INFINITY, f64::min);
    let hi = v.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    (hi > lo).then(|| v.iter().map(|x| (x - lo) / (hi - lo)).collect())
}

/// The episode indices of `set` that filter-k keeps (every one but the `k` lowest-scored) and the
/// ones it removes, both ascending.
///
/// # Errors
/// [`CurateError::Argument`] when `k` is not below the set's size.
pub fn filter_k(scores: &[DemoScore], k: usize) -> Result<(Vec<usize>, Vec<usize>)> {
    let mut train: Vec<&DemoScore> = scores.iter().filter(|d| d.set == SetKind::Train).collect();
    if k >= train.len() {
        return Err(CurateError::Argument {
            name: "k".into(),
            value: k.to_string(),
            reason: format!(
                "filter-k must keep at least one of the {} training demonstrations",
                train.len()
            ),
        });
    }
    train.sort_by(|a, b| {
        a.score
            .total_cmp(&b.score)
            .then(a.episode_index.cmp(&b.episode_index))
    });
    let mut removed: Vec<usize> = train[..k].iter().map(|d| d.episode_index).collect();
    let mut kept: Vec<usize> = train[k..].iter().map(|d| d.episode_index).collect();
    removed.sort_unstable();
    kept.sort_unstable();
    Ok((kept, removed))
}

/// The holdout episode indices select-k adds (the `k` highest-scored), ascending.
///
/// # Errors
/// [`CurateError::Argument`] when `k` exceeds the holdout set.
pub fn select_k(scores: &[DemoScore], k: usize) -> Result<Vec<usize>> {
    let mut holdout: Vec<&DemoScore> = scores
        .iter()
        .filter(|d| d.set == SetKind::Holdout)
        .collect();
    if k > holdout.len() || k == 0 {
        return Err(CurateError::Argument {
            name: "k".into(),
            value: k.to_string(),
            reason: format!(
                "select-k takes 1 to {} holdout demonstrations",
                holdout.len()
            ),
        });
    }
    holdout.sort_by(|a, b| {
        b.score
            .total_cmp(&a.score)
            .then(a.episode_index.cmp(&b.episode_index))
    });
    let mut chosen: Vec<usize> = holdout[..k].iter().map(|d| d.episode_index).collect();
    chosen.sort_unstable();
    Ok(chosen)
}
