//! Offline evaluation of calibrated detectors over rollout splits: the tables of `vigil monitor eval`.
//!
//! An [`Evaluator`] scores every [`Split`] with each calibration's [`Scorer`] and adds one row per split
//! and per [`Pool`] of splits ([`crate::evaluate`]'s [`Metrics`]), plus the mean and population standard
//! deviation of the headline metrics over the pools ([`PoolSummary`]). With the VLM's alarms
//! ([`VlmAlarms`]) it adds the VLM's row and a `sentinel:<score>` row (STAC OR VLM, [`alarm_scored`])
//! per calibration, and `sentinel-joint:<score>` rows for joint calibrations. The result,
//! [`EvalReport`], serialises to the `--json` output of `vigil monitor eval` (object keys in
//! alphabetical order, as `serde_json` writes its maps); [`crate::report`] renders it as markdown and
//! plots.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize, Serializer};

use crate::scores::ScoreRegistry;
use crate::{
    Calibration, EpisodeScores, JointCalibration, Metrics, MonitorError, Result, RolloutEpisode,
    Scorer, alarm_episode, combine_alarms, evaluate, first_exceedance,
};

/// Alarm-based rows (the VLM, Sentinel) are 0/1 series evaluated at this threshold.
pub const ALARM_THRESHOLD: f64 = 0.5;

/// One test split: a rollout dataset's episodes under a name.
#[derive(Debug, Clone, PartialEq)]
pub struct Split {
    /// The split's name (the dataset directory's name by default).
    pub name: String,
    /// Its episodes.
    pub episodes: Vec<RolloutEpisode>,
}

impl Split {
    /// Reads the rollout dataset in `dir`, named after the directory.
    ///
    /// # Errors
    /// As [`crate::read_rollouts`].
    pub fn read(dir: &Path) -> Result<Self> {
        let name = dir.file_name().map_or_else(
            || dir.display().to_string(),
            |n| n.to_string_lossy().into_owned(),
        );
        Ok(Self {
            name,
            episodes: crate::read_rollouts(dir)?,
        })
    }

    /// The episodes by reference.
    pub fn refs(&self) -> Vec<&RolloutEpisode> {
        self.episodes.iter().collect()
    }
}

/// A split's episodes as evaluated: label, cumulative score, environment steps.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ScoredSplit {
    /// The split's name.
    pub split: String,
    /// One entry per episode, in the split's order.
    pub episodes: Vec<EpisodeScores>,
}

/// Scores every episode of `split` with `scorer` (in parallel): cumulative scores with the environment
/// step of each counted inference step.
///
/// # Errors
/// [`MonitorError::Scoring`] naming the split and score, with the scorer's error as its source.
pub fn score_split(scorer: &Scorer<'_>, split: &Split) -> Result<ScoredSplit> {
    let cumulative = scorer
        .cumulative_all(&split.refs())
        .map_err(|e| MonitorError::Scoring {
            split: split.name.clone(),
            score: scorer.name().to_owned(),
            source: Box::new(e),
        })?;
    let episodes = split
        .episodes
        .iter()
        .zip(cumulative)
        .map(|(e, c)| EpisodeScores {
            failed: !e.success,
            env_steps: Some(e.env_steps[..c.len()].to_vec()),
            steps: Some(e.steps()),
            last_progress: e.last_progress_step(),
            cumulative: c,
        })
        .collect();
    Ok(ScoredSplit {
        split: split.name.clone(),
        episodes,
    })
}

/// `scored` as `calibration` thresholds it: each cumulative series cut at the calibration's cut-off and,
/// for a time-varying threshold, replaced by its margins ([`Calibration::margins`]), so that
/// [`crate::evaluate`] at `calibration.threshold` flags exactly the episodes the calibration alarms on.
pub fn calibrated(calibration: &Calibration, scored: ScoredSplit) -> ScoredSplit {
    if calibration.cutoff.is_none() && calibration.time_varying.is_none() {
        return scored;
    }
    let episodes = scored
        .episodes
        .into_iter()
        .map(|e| {
            let cumulative = calibration.margins(&e.cumulative);
            let n = cumulative.len();
            EpisodeScores {
                env_steps: e.env_steps.map(|v| v[..n].to_vec()),
                cumulative,
                ..e
            }
        })
        .collect();
    ScoredSplit {
        split: scored.split,
        episodes,
    }
}

/// One episode's scores per inference step, as `vigil monitor scores` prints them (fields in
/// alphabetical order, the JSON object's).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ScoreSeries {
    /// The cumulative score of each counted step.
    pub cumulative: Vec<f64>,
    /// The environment step of every inference step.
    pub env_step: Vec<usize>,
    /// The episode's index.
    pub episode: usize,
    /// The score of each counted step (`None` where undefined).
    pub score: Vec<Option<f64>>,
    /// The reset seed, when recorded.
    pub seed: Option<u64>,
    /// Whether the policy succeeded.
    pub success: bool,
}

impl ScoreSeries {
    /// `ep` scored by `scorer` (one scoring pass: the model-based scores cost forward passes).
    ///
    /// # Errors
    /// As [`Scorer::counted_scores`].
    pub fn of(scorer: &Scorer<'_>, ep: &RolloutEpisode) -> Result<Self> {
        let score = scorer.counted_scores(ep)?;
        Ok(Self {
            cumulative: crate::running_sum(&score),
            env_step: ep.env_steps.clone(),
            episode: ep.index,
            score,
            seed: ep.seed,
            success: ep.success,
        })
    }
}

impl std::fmt::Display for ScoreSeries {
    /// `episode 3 (seed 100003, success): 19 steps, final cumulative 7.0444`.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "episode {} (seed {}, {}): {} steps, final cumulative {:.4}",
            self.episode,
            self.seed.map_or_else(|| "-".into(), |s| s.to_string()),
            if self.success { "success" } else { "failure" },
            self.score.len(),
            self.cumulative.last().copied().unwrap_or(0.0)
        )
    }
}

/// Per split, the episodes flagged at the earlier of the VLM's alarm (`vlm_alarms[split][episode]`,
/// an inference step) and, when `stac` is given, the first step at which its cumulative score exceeds
/// `threshold`; evaluate them at [`ALARM_THRESHOLD`].
///
/// # Errors
/// [`MonitorError::LengthMismatch`] when the alarms or the STAC scores do not have one entry per split
/// and episode.
pub fn alarm_scored(
    splits: &[Split],
    vlm_alarms: &[Vec<Option<usize>>],
    stac: Option<&[ScoredSplit]>,
    threshold: f64,
) -> Result<Vec<ScoredSplit>> {
    let check = |what, left: usize, right: usize| {
        if left == right {
            Ok(())
        } else {
            Err(MonitorError::LengthMismatch { what, left, right })
        }
    };
    check("VLM alarms vs splits", vlm_alarms.len(), splits.len())?;
    if let Some(s) = stac {
        check("STAC scores vs splits", s.len(), splits.len())?;
    }
    splits
        .iter()
        .enumerate()
        .map(|(i, split)| {
            check(
                "VLM alarms vs episodes",
                vlm_alarms[i].len(),
                split.episodes.len(),
            )?;
            let stac = stac.map(|s| &s[i].episodes);
            if let Some(s) = stac {
                check("STAC scores vs episodes", s.len(), split.episodes.len())?;
            }
            let episodes = split
                .episodes
                .iter()
                .enumerate()
                .map(|(j, e)| {
                    let stac_alarm =
                        stac.and_then(|s| first_exceedance(&s[j].cumulative, threshold));
                    let env_steps = stac.map_or_else(
                        || e.env_steps.clone(),
                        |s| s[j].env_steps.clone().unwrap_or_default(),
                    );
                    EpisodeScores {
                        steps: Some(e.steps()),
                        last_progress: e.last_progress_step(),
                        ..alarm_episode(
                            !e.success,
                            combine_alarms(stac_alarm, vlm_alarms[i][j]),
                            Some(env_steps),
                        )
                    }
                })
                .collect();
            Ok(ScoredSplit {
                split: split.name.clone(),
                episodes,
            })
        })
        .collect()
}

/// A named group of splits whose episodes are evaluated together.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Pool {
    /// The pool's name (its rows' `split`).
    pub name: String,
    /// Its splits' names.
    pub splits: Vec<String>,
}

/// Parses pool specifications `NAME=SPLIT,SPLIT` over the splits `splits`; without any, one pool
/// `pooled` of every split.
///
/// # Errors
/// [`MonitorError::InvalidPool`] for a specification without `=` or naming an unknown split.
pub fn parse_pools(specs: &[String], splits: &[String]) -> Result<Vec<Pool>> {
    if specs.is_empty() {
        return Ok(vec![Pool {
            name: "pooled".to_owned(),
            splits: splits.to_vec(),
        }]);
    }
    specs
        .iter()
        .map(|spec| {
            let invalid = |reason: String| MonitorError::InvalidPool {
                spec: spec.clone(),
                reason,
            };
            let (name, members) = spec
                .split_once('=')
                .ok_or_else(|| invalid("expected NAME=SPLIT,SPLIT".to_owned()))?;
            let members: Vec<String> = members.split(',').map(str::to_owned).collect();
            if let Some(m) = members.iter().find(|m| !splits.contains(m)) {
                return Err(invalid(format!(
                    "no split {m:?} among the rollouts ({})",
                    splits.join(", ")
                )));
            }
            Ok(Pool {
                name: name.to_owned(),
                splits: members,
            })
        })
        .collect()
}

/// The mean and population standard deviation of one metric over the pools where it is defined.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct MetricSummary {
    /// The mean (`None` when no pool defines the metric).
    pub mean: Option<f64>,
    /// The number of pools that define it.
    pub n: usize,
    /// The population standard deviation ([`vigil_core::stats::mean_std`]).
    pub std: Option<f64>,
}

impl MetricSummary {
    /// Summarises the defined (finite) values among `values`.
    pub fn of(values: impl IntoIterator<Item = Option<f64>>) -> Self {
        let v: Vec<f64> = values
            .into_iter()
            .flatten()
            .filter(|x| x.is_finite())
            .collect();
        let stats = vigil_core::stats::mean_std(&v);
        Self {
            mean: stats.map(|s| s.0),
            n: v.len(),
            std: stats.map(|s| s.1),
        }
    }
}

/// One score's headline metrics summarised over the pools (fields in alphabetical order: the JSON
/// object's).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[allow(missing_docs)] // each field is the metric of the same name in `Metrics`
pub struct PoolSummary {
    pub accuracy: MetricSummary,
    pub auroc: MetricSummary,
    pub balanced_accuracy: MetricSummary,
    pub detection_time_env_mean: MetricSummary,
    pub detection_time_mean: MetricSummary,
    pub f1: MetricSummary,
    pub fpr: MetricSummary,
    /// The number of pools.
    pub pools: usize,
    /// The row's name.
    pub score: String,
    pub tnr: MetricSummary,
    pub tpr: MetricSummary,
}

/// The mean and std over `pools` of each headline metric of `score`.
pub fn summarise(score: &str, pools: &[Metrics]) -> PoolSummary {
    let of = |f: fn(&Metrics) -> Option<f64>| MetricSummary::of(pools.iter().map(f));
    PoolSummary {
        accuracy: of(|m| Some(m.accuracy)),
        auroc: of(|m| m.auroc),
        balanced_accuracy: of(|m| m.balanced_accuracy),
        detection_time_env_mean: of(|m| m.detection_time_env_mean),
        detection_time_mean: of(|m| m.detection_time_mean),
        f1: of(|m| m.f1),
        fpr: of(|m| m.fpr),
        pools: pools.len(),
        score: score.to_owned(),
        tnr: of(|m| m.tnr),
        tpr: of(|m| m.tpr),
    }
}

/// Serialises through [`serde_json::Value`], whose maps sort their keys.
pub(crate) fn sorted<T: Serialize, S: Serializer>(
    value: &T,
    serializer: S,
) -> Result<S::Ok, S::Error> {
    serde_json::to_value(value)
        .map_err(serde::ser::Error::custom)?
        .serialize(serializer)
}

/// One row of the evaluation: a score (or alarm-based detector) on a split or pool.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ResultRow {
    /// The metrics (serialised with sorted keys).
    #[serde(serialize_with = "sorted")]
    pub metrics: Metrics,
    /// The row's name: a score, `vlm:..`, `sentinel:<score>` or `sentinel-joint:<score>`.
    pub score: String,
    /// The split's or pool's name.
    pub split: String,
}

/// What `vigil monitor eval` reports (fields in alphabetical order: the JSON object's).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EvalReport {
    /// The pools.
    pub pools: Vec<Pool>,
    /// Per row name, one row per split, then one per pool.
    pub results: Vec<ResultRow>,
    /// The rollout datasets evaluated.
    pub rollouts: Vec<PathBuf>,
    /// What counts as success and which class is positive.
    pub success_criterion: String,
    /// One entry per row name.
    pub summary_over_pools: Vec<PoolSummary>,
    /// The VLM's description ([`crate::sentinel::VlmSetup::describe`]), when one ran.
    pub vlm: Option<serde_json::Value>,
}

/// The rows of an evaluation, added one detector at a time.
#[derive(Debug, Clone, PartialEq)]
pub struct EvalTable {
    pools: Vec<Pool>,
    rows: Vec<ResultRow>,
    summary: Vec<PoolSummary>,
}

impl EvalTable {
    /// An empty table over `pools`.
    pub fn new(pools: Vec<Pool>) -> Self {
        Self {
            pools,
            rows: Vec::new(),
            summary: Vec::new(),
        }
    }

    /// Adds detector `name` at `threshold`: one row per scored split, one per pool (its member splits'
    /// episodes together, in `scored` order), and its summary over the pools.
    ///
    /// # Errors
    /// [`crate::evaluate`]'s, e.g. [`MonitorError::Empty`] for a pool without episodes.
    pub fn add(&mut self, name: &str, threshold: f64, scored: &[ScoredSplit]) -> Result<()> {
        for s in scored {
            self.rows.push(ResultRow {
                metrics: evaluate(&s.episodes, threshold)?,
                score: name.to_owned(),
                split: s.split.clone(),
            });
        }
        let mut pool_metrics = Vec::with_capacity(self.pools.len());
        for pool in &self.pools {
            let pooled: Vec<EpisodeScores> = scored
                .iter()
                .filter(|s| pool.splits.contains(&s.split))
                .flat_map(|s| s.episodes.iter().cloned())
                .collect();
            let metrics = evaluate(&pooled, threshold)?;
            self.rows.push(ResultRow {
                metrics: metrics.clone(),
                score: name.to_owned(),
                split: pool.name.clone(),
            });
            pool_metrics.push(metrics);
        }
        self.summary.push(summarise(name, &pool_metrics));
        Ok(())
    }

    /// The report with these rows.
    pub fn into_report(
        self,
        success_criterion: String,
        rollouts: Vec<PathBuf>,
        vlm: Option<serde_json::Value>,
    ) -> EvalReport {
        EvalReport {
            pools: self.pools,
            results: self.rows,
            rollouts,
            success_criterion,
            summary_over_pools: self.summary,
            vlm,
        }
    }
}

/// The VLM's first failure per split and episode (the inference step of its query), under its row
/// name.
#[derive(Debug, Clone, PartialEq)]
pub struct VlmAlarms {
    /// The row name, e.g. `vlm:openai:gpt-4o:video-qa`.
    pub row_name: String,
    /// `alarms[split][episode]`.
    pub alarms: Vec<Vec<Option<usize>>>,
}

/// A calibration with its scores on every split.
#[derive(Debug, Clone, PartialEq)]
pub struct ScoredCalibration {
    /// The calibration.
    pub calibration: Calibration,
    /// Its cumulative scores per split.
    pub splits: Vec<ScoredSplit>,
}

/// An evaluation's report and the scores behind it (what the plots show).
#[derive(Debug, Clone, PartialEq)]
pub struct Evaluation {
    /// The tables.
    pub report: EvalReport,
    /// Per calibration, its scores.
    pub scored: Vec<ScoredCalibration>,
}

/// Evaluates calibrations on splits, in the order of `vigil monitor eval`: the VLM's row first, then
/// per calibration its row and its Sentinel row, then the joint calibrations' rows.
#[derive(Debug)]
pub struct Evaluator<'s> {
    splits: &'s [Split],
    table: EvalTable,
    vlm: Option<VlmAlarms>,
    scored: Vec<ScoredCalibration>,
}

impl<'s> Evaluator<'s> {
    /// An evaluation of `splits` grouped into `pools`; with the VLM's alarms, its row comes first.
    ///
    /// # Errors
    /// As [`alarm_scored`] and [`EvalTable::add`].
    pub fn new(splits: &'s [Split], pools: Vec<Pool>, vlm: Option<VlmAlarms>) -> Result<Self> {
        let mut table = EvalTable::new(pools);
        if let Some(v) = &vlm {
            let scored = alarm_scored(splits, &v.alarms, None, f64::INFINITY)?;
            table.add(&v.row_name, ALARM_THRESHOLD, &scored)?;
        }
        Ok(Self {
            splits,
            table,
            vlm,
            scored: Vec::new(),
        })
    }

    /// Scores every split with `scorer` (from `calibration`) and adds its row, and with the VLM the
    /// `sentinel:<score>` row.
    ///
    /// # Errors
    /// As [`score_split`] and [`EvalTable::add`].
    pub fn add_calibration(&mut self, calibration: Calibration, scorer: &Scorer<'_>) -> Result<()> {
        let scored = self
            .splits
            .iter()
            .map(|s| Ok(calibrated(&calibration, score_split(scorer, s)?)))
            .collect::<Result<Vec<_>>>()?;
        self.table
            .add(&calibration.score_name, calibration.threshold, &scored)?;
        if let Some(v) = &self.vlm {
            let sentinel =
                alarm_scored(self.splits, &v.alarms, Some(&scored), calibration.threshold)?;
            self.table.add(
                &format!("sentinel:{}", calibration.score_name),
                ALARM_THRESHOLD,
                &sentinel,
            )?;
        }
        self.scored.push(ScoredCalibration {
            calibration,
            splits: scored,
        });
        Ok(())
    }

    /// Adds the `sentinel-joint:<score>` row of a joint calibration, from the scores of the STAC
    /// calibration it was made from (added before with [`Evaluator::add_calibration`]).
    ///
    /// # Errors
    /// [`MonitorError::JointWithoutStac`] when that calibration was not added;
    /// [`MonitorError::NeedsVlm`] without the VLM's alarms; as [`EvalTable::add`].
    pub fn add_joint(&mut self, joint: &JointCalibration) -> Result<()> {
        let Some(stac) = self.scored.iter().find(|s| {
            s.calibration.score_name == joint.stac.score_name
                && s.calibration.config == joint.stac.config
        }) else {
            return Err(MonitorError::JointWithoutStac {
                score: joint.stac.score_name.clone(),
            });
        };
        let vlm = self.vlm.as_ref().ok_or(MonitorError::NeedsVlm {
            what: "a joint calibration",
        })?;
        let sentinel = alarm_scored(
            self.splits,
            &vlm.alarms,
            Some(&stac.splits),
            joint.stac_threshold,
        )?;
        self.table.add(
            &format!("sentinel-joint:{}", joint.stac.score_name),
            ALARM_THRESHOLD,
            &sentinel,
        )
    }

    /// The report: `success_criterion` and the `rollouts` evaluated as given, the VLM's description.
    pub fn finish(
        self,
        success_criterion: String,
        rollouts: Vec<PathBuf>,
        vlm: Option<serde_json::Value>,
    ) -> Evaluation {
        Evaluation {
            report: self.table.into_report(success_criterion, rollouts, vlm),
            scored: self.scored,
        }
    }
}

/// The calibration files among `paths` (a directory gives its `*.json` files), ordered as `registry`
/// registers their scores (file stem = score name; STAC first for the built-in registry), unknown
/// names last, in the order given.
///
/// # Errors
/// [`MonitorError::Io`] when a directory cannot be listed.
pub fn calibration_files(paths: &[PathBuf], registry: &ScoreRegistry) -> Result<Vec<PathBuf>> {
    let mut out = Vec::new();
    for p in paths {
        if p.is_dir() {
            let entries = std::fs::read_dir(p).map_err(|source| MonitorError::Io {
                path: p.clone(),
                source,
            })?;
            let mut files: Vec<PathBuf> = entries
                .filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|f| f.extension().is_some_and(|x| x == "json"))
                .collect();
            files.sort();
            out.extend(files);
        } else {
            out.push(p.clone());
        }
    }
    let rank = |p: &PathBuf| {
        let stem = p.file_stem().and_then(|s| s.to_str()).unwrap_or("");
        registry.position(stem).unwrap_or(usize::MAX)
    };
    out.sort_by_key(rank);
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn episode(success: bool, steps: usize) -> RolloutEpisode {
        crate::rollouts::synthetic_episode(0, success, steps)
    }

    fn split(name: &str, outcomes: &[(bool, usize)]) -> Split {
        Split {
            name: name.to_owned(),
            episodes: outcomes.iter().map(|&(s, n)| episode(s, n)).collect(),
        }
    }

    #[test]
    fn pools_parse_and_name_unknown_splits() {
        let names = ["a".to_owned(), "b".to_owned()];
        assert_eq!(
            parse_pools(&[], &names).unwrap(),
            vec![Pool {
                name: "pooled".into(),
                splits: names.to_vec()
            }]
        );
        let pools = parse_pools(&["p=a,b".into(), "q=b".into()], &names).unwrap();
        assert_eq!(pools[1].splits, ["b"]);
        let err = parse_pools(&["p".into()], &names).unwrap_err().to_string();
        assert!(err.contains("NAME=SPLIT"), "{err}");
        let err = parse_pools(&["p=a,c".into()], &names)
            .unwrap_err()
            .to_string();
        assert!(err.contains("\"c\"") && err.contains("a, b"), "{err}");
    }

    #[test]
    fn summaries_are_mean_and_population_std_over_defined_pools() {
        let m = |tpr: Option<f64>, accuracy: f64| Metrics {
            tpr,
            accuracy,
            ..evaluate(&[EpisodeScores::new(true, vec![1.0])], 0.5).unwrap()
        };
        let s = summarise("x", &[m(Some(1.0), 0.5), m(None, 1.0), m(Some(0.5), 0.0)]);
        assert_eq!((s.score.as_str(), s.pools), ("x", 3));
        assert_eq!(
            (s.tpr.mean, s.tpr.std, s.tpr.n),
            (Some(0.75), Some(0.25), 2)
        );
        assert_eq!(s.accuracy.mean, Some(0.5));
        assert_eq!(s.accuracy.n, 3);
        // Only a failure: no negatives, so no TNR anywhere.
        assert_eq!((s.tnr.mean, s.tnr.std, s.tnr.n), (None, None, 0));
        let json = serde_json::to_value(s.tnr).unwrap();
        assert_eq!(json, serde_json::json!({"mean": null, "std": null, "n": 0}));
    }

    #[test]
    fn alarms_combine_stac_and_vlm_per_episode_at_the_earlier_step() {
        let splits = [split("s", &[(false, 4), (true, 3), (true, 3)])];
        let stac = [ScoredSplit {
            split: "s".into(),
            episodes: vec![
                EpisodeScores {
                    failed: true,
                    cumulative: vec![0.0, 1.0, 5.0, 9.0],
                    env_steps: Some(vec![0, 2, 4, 6]),
                    steps: None,
                    last_progress: None,
                },
                EpisodeScores {
                    failed: false,
                    cumulative: vec![0.0, 0.5, 0.7],
                    env_steps: Some(vec![0, 2, 4]),
                    steps: None,
                    last_progress: None,
                },
                EpisodeScores {
                    failed: false,
                    cumulative: vec![0.0, 0.1, 0.2],
                    env_steps: Some(vec![0, 2, 4]),
                    steps: None,
                    last_progress: None,
                },
            ],
        }];
        // The VLM flags episode 0 at step 3 (STAC is earlier, at step 2) and episode 1 at step 1.
        let vlm = [vec![Some(3), Some(1), None]];
        let both = alarm_scored(&splits, &vlm, Some(&stac), 2.0).unwrap();
        let m = evaluate(&both[0].episodes, ALARM_THRESHOLD).unwrap();
        assert_eq!((m.tp, m.fp, m.tn, m.fn_), (1, 1, 1, 0));
        assert_eq!(m.detection_time_mean, Some(2.0));
        assert_eq!(m.detection_time_env_mean, Some(4.0));
        let alone = alarm_scored(&splits, &vlm, None, f64::INFINITY).unwrap();
        let m = evaluate(&alone[0].episodes, ALARM_THRESHOLD).unwrap();
        assert_eq!(m.detection_time_mean, Some(3.0));
        let err = alarm_scored(&splits, &[vec![None]], None, 0.0).unwrap_err();
        assert!(matches!(err, MonitorError::LengthMismatch { .. }), "{err}");
    }

    #[test]
    fn the_evaluator_adds_score_pool_and_sentinel_rows_in_order() {
        let splits = [
            split("a", &[(true, 3), (false, 5)]),
            split("b", &[(true, 4), (false, 2)]),
        ];
        let pools = parse_pools(
            &["both=a,b".into(), "bonly=b".into()],
            &["a".into(), "b".into()],
        )
        .unwrap();
        let vlm = VlmAlarms {
            row_name: "vlm:fake:video-qa".into(),
            alarms: vec![vec![None, Some(1)], vec![None, None]],
        };
        let mut evaluator = Evaluator::new(&splits, pools, Some(vlm)).unwrap();
        let scorer =
            Scorer::new(crate::ScoreConfig::of(crate::ScoreKind::ElapsedTime), None).unwrap();
        let cal = scorer
            .calibrate(&splits[0].refs()[..1], 0.5, crate::QuantileRule::Plain)
            .unwrap();
        let scorer = Scorer::from_calibration(&cal, None).unwrap();
        evaluator.add_calibration(cal.clone(), &scorer).unwrap();
        let joint = JointCalibration {
            stac: Calibration {
                score_name: "stac-mmd".into(),
                ..cal
            },
            delta: 0.5,
            vlm_flagged: vec![false],
            vlm_false_alarms: 0,
            rank: 1,
            stac_threshold: 3.0,
            vlm: serde_json::Value::Null,
        };
        let err = evaluator.add_joint(&joint).unwrap_err();
        assert!(
            matches!(err, MonitorError::JointWithoutStac { .. }),
            "{err}"
        );
        let e = evaluator.finish("ok".into(), vec!["a".into(), "b".into()], None);
        let rows: Vec<(&str, &str)> = e
            .report
            .results
            .iter()
            .map(|r| (r.score.as_str(), r.split.as_str()))
            .collect();
        let mut want = Vec::new();
        for name in ["vlm:fake:video-qa", "elapsed-time", "sentinel:elapsed-time"] {
            for split in ["a", "b", "both", "bonly"] {
                want.push((name, split));
            }
        }
        assert_eq!(rows, want);
        // Elapsed time calibrated at 3 steps (the success of split a): the failures run 5 and 2 steps.
        let elapsed = &e.report.results[6].metrics;
        assert_eq!(e.report.results[6].split, "both");
        assert_eq!((elapsed.tp, elapsed.fn_, elapsed.fp), (1, 1, 1));
        assert_eq!(e.report.summary_over_pools.len(), 3);
        assert_eq!(
            e.scored[0].splits[1].episodes[0].env_steps,
            Some(vec![0, 2, 4, 6])
        );
        let json = serde_json::to_string(&e.report).unwrap();
        let via_value = serde_json::to_string(&serde_json::to_value(&e.report).unwrap()).unwrap();
        assert_eq!(json, via_value, "keys in serde_json's sorted order");
    }

    #[test]
    fn score_series_are_the_counted_steps_and_their_running_sum() {
        let config = crate::ScoreConfig {
            horizon: Some(2),
            ..crate::ScoreConfig::of(crate::ScoreKind::ElapsedTime)
        };
        let scorer = Scorer::new(config, None).unwrap();
        let ep = RolloutEpisode {
            seed: Some(9),
            ..episode(false, 3)
        };
        let s = ScoreSeries::of(&scorer, &ep).unwrap();
        assert_eq!(
            s.score,
            [Some(1.0), Some(1.0)],
            "the horizon counts 2 steps"
        );
        assert_eq!((s.cumulative, s.env_step), (vec![1.0, 2.0], vec![0, 2, 4]));
        let s = ScoreSeries::of(&scorer, &ep).unwrap();
        assert_eq!(
            s.to_string(),
            "episode 0 (seed 9, failure): 2 steps, final cumulative 2.0000"
        );
    }

    #[test]
    fn calibration_files_come_in_registry_order() {
        let dir = tempfile::tempdir().unwrap();
        for name in ["recon", "zeta", "stac-rkl", "elapsed-time"] {
            std::fs::write(dir.path().join(format!("{name}.json")), "{}").unwrap();
        }
        std::fs::write(dir.path().join("notes.txt"), "").unwrap();
        let extra = dir.path().join("stac-mmd.json");
        let files =
            calibration_files(&[dir.path().to_owned(), extra], &ScoreRegistry::builtin()).unwrap();
        let stems: Vec<String> = files
            .iter()
            .map(|f| f.file_stem().unwrap().to_string_lossy().into_owned())
            .collect();
        assert_eq!(
            stems,
            ["stac-mmd", "stac-rkl", "recon", "elapsed-time", "zeta"]
        );
    }
}
