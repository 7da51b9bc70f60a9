//! Evaluating a trained skill library (`vigil skills eval`, issue 14 section 3).
//!
//! Per skill, on scenes the models never saw (their seeds come from the evaluation seed, not the
//! dataset's):
//! - **Q precision / recall** on the dataset's held-out scenes (`mean_h Q_h > 0.5` against the
//!   simulator's label), when the dataset is given, over all of them and per proposal (the uniform
//!   draws alone are the thesis's kind of validation set; local draws sit on the decision boundary);
//! - **actor success**: the actor's mean action, one try, on `scenes` fresh *feasible* scenes (a scene is
//!   feasible when one of up to [`FEASIBILITY_TRIES`] object-relative proposals succeeds in simulation;
//!   pull / push scenes whose tool sketch finds no plausible action in [`TOOL_DRAWS`] draws count as
//!   infeasible without simulating), held objects from real picks, with a 95 % Wilson interval; the
//!   random-action and heuristic-proposal baselines (one uniform draw, one object-relative draw) on the
//!   same scenes; the mean Q the ensemble predicts at the actor's actions (against the rate it gets)
//!   and the failure kinds of the actor's failed tries;
//! - **dynamics error**: on the actor's successful executions, the distance between the predicted and
//!   the simulated position of the skill's first argument, and the yaw difference (medians);
//! - **OOD**: the variance of the Q-ensemble at the actor's action on those valid inputs and on
//!   symbolically invalid ones (scenes of the other skills' contexts, where this skill's precondition on
//!   the hand fails), the threshold at 5 % false flags on the valid ones and the share of invalid
//!   inputs it flags; beside it the mean Q on both and the share of invalid inputs Q calls a success
//!   (`mean_h Q_h > 0.5`), the error the thesis's OOD check guards against.

use std::collections::BTreeMap;
use std::path::Path;
use std::time::Instant;

use rand::Rng as _;
use serde::{Deserialize, Serialize};
use vigil_core::rng::{derive_seed, seeded};
use vigil_envs::table::proposal::{Proposal, TOOL_DRAWS, plausible_tool_action, propose};
use vigil_envs::table::{
    POLICY_FEATURE_BOUNDS, POLICY_FEATURES, POLICY_STATE_DIM, Primitive, TableState, execute,
};

use crate::contexts::{Context, skill_contexts};
use crate::data::SkillData;
use crate::generate::{GenerateConfig, encode, other_rows, proposal_name};
use crate::models::{ACTION_DIM, QStats, SkillModel};
use crate::train::Confusion;
use crate::{Result, Skill, SkillError};

/// Simulated object-relative proposals that decide whether a scene is feasible.
pub const FEASIBILITY_TRIES: usize = 16;

/// Standard deviations (normalised action units) of the perturbations in the label-sensitivity
/// figure: how often the simulator's label of a heuristic action flips when the action moves by
/// about this much (0.01 is a few millimetres or about a degree; 0.002 about a millimetre).
pub const LABEL_FLIP_SIGMAS: [f64; 3] = [0.002, 0.01, 0.05];

/// The false-flag rate on valid inputs at which the OOD threshold is set.
pub const OOD_FALSE_FLAGS: f64 = 0.05;

/// What to evaluate.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EvalConfig {
    /// Fresh feasible scenes per skill (500).
    pub scenes: usize,
    /// Seed of the scenes (1; the datasets use 0 through their own derivation).
    pub seed: u64,
    /// Give up after sampling this many scenes per skill (`20 * scenes`).
    pub max_sampled: usize,
    /// Symbolically invalid inputs for the OOD figure (500).
    pub invalid_inputs: usize,
}

impl Default for EvalConfig {
    fn default() -> Self {
        Self {
            scenes: 500,
            seed: 1,
            max_sampled: 10_000,
            invalid_inputs: 500,
        }
    }
}

/// A success rate with its 95 % Wilson interval.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Rate {
    /// Successes.
    pub successes: usize,
    /// Trials.
    pub trials: usize,
    /// `successes / trials`.
    pub rate: f64,
    /// Lower end of the 95 % Wilson interval.
    pub ci95_low: f64,
    /// Upper end.
    pub ci95_high: f64,
}

impl Rate {
    /// The rate and its Wilson interval (z = 1.96).
    pub fn new(successes: usize, trials: usize) -> Self {
        let n = trials.max(1) as f64;
        let p = successes as f64 / n;
        let z = 1.96f64;
        let denom = 1.0 + z * z / n;
        let centre = (p + z * z / (2.0 * n)) / denom;
        let half = z * (p * (1.0 - p) / n + z * z / (4.0 * n * n)).sqrt() / denom;
        Self {
            successes,
            trials,
            rate: if trials == 0 { 0.0 } else { p },
            ci95_low: (centre - half).max(0.0),
            ci95_high: (centre + half).min(1.0),
        }
    }
}

/// The Q-ensemble's classification of the held-out tuples.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct QFigures {
    /// Held-out tuples.
    pub tuples: usize,
    /// Of the predicted successes, the share that succeeded.
    pub precision: f64,
    /// Of the successes, the share predicted.
    pub recall: f64,
    /// Share classified right.
    pub accuracy: f64,
    /// Share of the tuples that succeeded.
    #[serde(default)]
    pub success_share: f64,
}

impl QFigures {
    fn of(c: &Confusion) -> Self {
        let tuples = c.tp + c.fp + c.fn_ + c.tn;
        Self {
            tuples: tuples as usize,
            precision: c.precision(),
            recall: c.recall(),
            accuracy: c.accuracy(),
            success_share: (c.tp + c.fn_) as f64 / tuples.max(1) as f64,
        }
    }
}

/// The OOD figure.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct OodFigures {
    /// The ensemble-variance threshold at [`OOD_FALSE_FLAGS`] false flags on the valid inputs.
    pub threshold_var: f64,
    /// Valid inputs (the actor's action on feasible scenes).
    pub valid: usize,
    /// Share of the valid inputs above the threshold.
    pub valid_flagged: f64,
    /// Symbolically invalid inputs.
    pub invalid: usize,
    /// Share of the invalid inputs above the threshold.
    pub invalid_flagged: f64,
    /// Mean of the ensemble-mean Q on the valid inputs.
    #[serde(default)]
    pub valid_q_mean: f64,
    /// Mean of the ensemble-mean Q on the invalid inputs.
    #[serde(default)]
    pub invalid_q_mean: f64,
    /// Share of the invalid inputs whose ensemble-mean Q is above 0.5 (Q calls them successes).
    #[serde(default)]
    pub invalid_q_above_half: f64,
    /// The variances of the valid inputs (for the histogram).
    #[serde(skip)]
    pub valid_var: Vec<f64>,
    /// The variances of the invalid inputs.
    #[serde(skip)]
    pub invalid_var: Vec<f64>,
}

/// One skill's figures.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SkillEval {
    /// The skill.
    pub skill: Skill,
    /// The actor's success rate (mean action, one try) on the feasible scenes.
    pub success_rate: f64,
    /// The same with its interval.
    pub actor: Rate,
    /// One uniform action per scene.
    pub random: Rate,
    /// One object-relative proposal per scene.
    pub heuristic: Rate,
    /// Scenes sampled to find the feasible ones.
    pub scenes_sampled: usize,
    /// Q on the held-out tuples (when the dataset was given).
    pub q: Option<QFigures>,
    /// The same per proposal that drew the tuples' actions (`uniform`, `object`, `local`, `actor`).
    #[serde(default)]
    pub q_by_proposal: BTreeMap<String, QFigures>,
    /// Mean over the feasible scenes of the ensemble-mean Q at the actor's action (compare with the
    /// actor's success rate: the excess is Q's over-estimate where the actor looks).
    #[serde(default)]
    pub actor_q_mean: f64,
    /// The actor's failed tries by failure kind.
    #[serde(default)]
    pub actor_failures: BTreeMap<String, usize>,
    /// Label sensitivity, per perturbation σ of [`LABEL_FLIP_SIGMAS`] (keyed by its value): the share
    /// of scenes in which the simulator's label of the heuristic action differs from that of the same
    /// action perturbed by `N(0, σ²)` per dimension. High shares at small σ bound how sharp any Q can
    /// be from this state representation.
    #[serde(default)]
    pub label_flips: BTreeMap<String, Rate>,
    /// Median distance between the predicted and the simulated position of the first argument,
    /// metres (over the actor's successes).
    pub dynamics_position_error_m: Option<f64>,
    /// Median absolute yaw difference, degrees.
    pub dynamics_yaw_error_deg: Option<f64>,
    /// Executions the dynamics figures are over.
    pub dynamics_n: usize,
    /// OOD.
    pub ood: Option<OodFigures>,
    /// Wall-clock seconds.
    pub seconds: f64,
}

/// Decodes feature `j` of a normalised state value.
fn decode(v: f32, j: usize) -> f64 {
    let (lo, hi) = POLICY_FEATURE_BOUNDS[j];
    lo + (f64::from(v) + 0.5) * (hi - lo)
}

/// Yaw of an axis-angle rotation (radians): the heading of the rotated x axis.
fn yaw_of_axis_angle(aa: [f64; 3]) -> f64 {
    let theta = (aa[0] * aa[0] + aa[1] * aa[1] + aa[2] * aa[2]).sqrt();
    if theta < 1e-12 {
        return 0.0;
    }
    let k = aa.map(|v| v / theta);
    let (s, c) = theta.sin_cos();
    // First column of Rodrigues' rotation matrix.
    let r00 = c + k[0] * k[0] * (1.0 - c);
    let r10 = k[2] * s + k[1] * k[0] * (1.0 - c);
    r10.atan2(r00)
}

fn wrap_angle(a: f64) -> f64 {
    let t = std::f64::consts::TAU;
    (a + std::f64::consts::PI).rem_euclid(t) - std::f64::consts::PI
}

/// The encoded state of `state` for `call` (non-argument rows in scene order).
fn encoded(state: &TableState, call: &Primitive) -> Vec<f32> {
    let perm: Vec<usize> = (0..other_rows(state, call)).collect();
    encode(state, call, &perm).to_vec()
}

fn action_of(values: &[f32]) -> [f64; 4] {
    [0, 1, 2, 3].map(|i| f64::from(values[i]).clamp(-1.0, 1.0))
}

/// One fresh scene's instance and whether it is feasible.
fn feasible_scene(
    config: &GenerateConfig,
    context: &Context,
    seed: u64,
    rng: &mut impl rand::Rng,
) -> Option<TableState> {
    let state = context.sample_retrying(seed, &config.sampler, &config.held, &config.table)?;
    let call = &context.call;
    if matches!(call, Primitive::Pull { .. } | Primitive::Push { .. })
        && plausible_tool_action(&state, call, TOOL_DRAWS, rng, &config.table).is_none()
    {
        return None;
    }
    (0..FEASIBILITY_TRIES)
        .any(|_| {
            let a = propose(&state, call, Proposal::Object, rng, &config.table);
            execute(&state, call, &a, &config.table).success
        })
        .then_some(state)
}

/// Q's precision / recall on a dataset's held-out tuples: over all of them, and per proposal.
///
/// # Errors
/// Model errors (a dimension mismatch).
pub fn q_figures(
    model: &SkillModel,
    data: &SkillData,
) -> Result<(QFigures, BTreeMap<String, QFigures>)> {
    let h = &data.holdout;
    let mut all = Confusion::default();
    let mut by: BTreeMap<u8, Confusion> = BTreeMap::new();
    let n = h.len();
    let batch = 4096;
    for lo in (0..n).step_by(batch) {
        let hi = (lo + batch).min(n);
        let states = &h.state[lo * POLICY_STATE_DIM..hi * POLICY_STATE_DIM];
        let actions = &h.action[lo * ACTION_DIM..hi * ACTION_DIM];
        for (i, s) in model.q_stats(states, actions)?.iter().enumerate() {
            let (predicted, actual) = (s.mean > 0.5, h.reward[lo + i] > 0.5);
            all.add(predicted, actual);
            by.entry(h.proposal[lo + i])
                .or_default()
                .add(predicted, actual);
        }
    }
    let by_name = by
        .iter()
        .map(|(code, c)| {
            let name =
                proposal_name(*code).map_or_else(|| format!("proposal_{code}"), ToOwned::to_owned);
            (name, QFigures::of(c))
        })
        .collect();
    Ok((QFigures::of(&all), by_name))
}

/// Symbolically invalid inputs for `skill`: states of the other skills' contexts, re-encoded for a call
/// of `skill` whose arguments exist there but whose precondition on the hand fails.
fn invalid_inputs(
    skill: Skill,
    config: &EvalConfig,
    generate: &GenerateConfig,
) -> Result<Vec<Vec<f32>>> {
    let mut pools: Vec<Context> = Vec::new();
    for other in Skill::ALL.into_iter().filter(|s| *s != skill) {
        pools.extend(skill_contexts(other, &generate.sampler, &generate.table)?);
    }
    let invalid_call = |c: &Context| -> Option<Primitive> {
        let boxes = || c.objects.iter().filter(|o| o.ends_with("_box"));
        let has = |name: &str| c.objects.iter().any(|o| o == name);
        match skill {
            // Hand occupied.
            Skill::Pick => c.held.clone().map(|obj| Primitive::Pick { obj }),
            // Nothing in hand.
            Skill::Place => match &c.call {
                Primitive::Pick { obj } if c.held.is_none() => Some(Primitive::Place {
                    obj: obj.clone(),
                    target: "table".into(),
                }),
                _ => None,
            },
            // The hook on the table, not in hand.
            Skill::Pull | Skill::Push if c.held.is_none() && has("hook") => {
                let obj = boxes().next()?.clone();
                Some(if skill == Skill::Pull {
                    Primitive::Pull {
                        obj,
                        hook: "hook".into(),
                    }
                } else if has("rack") {
                    Primitive::Push {
                        obj,
                        hook: "hook".into(),
                        rack: "rack".into(),
                    }
                } else {
                    return None;
                })
            }
            Skill::Pull | Skill::Push => None,
        }
    };
    let usable: Vec<(&Context, Primitive)> = pools
        .iter()
        .filter_map(|c| invalid_call(c).map(|p| (c, p)))
        .collect();
    if usable.is_empty() {
        return Ok(Vec::new());
    }
    let mut out = Vec::with_capacity(config.invalid_inputs);
    let base = derive_seed(derive_seed(config.seed, 3000), skill.index());
    let mut i = 0u64;
    while out.len() < config.invalid_inputs && i < 20 * config.invalid_inputs as u64 {
        let (c, call) = &usable[(i as usize) % usable.len()];
        if let Ok(state) = c.sample(
            derive_seed(base, i),
            &generate.sampler,
            &generate.held,
            &generate.table,
        ) {
            out.push(encoded(&state, call));
        }
        i += 1;
    }
    Ok(out)
}

/// The variance threshold at `OOD_FALSE_FLAGS` false flags on `valid`, and the figures.
fn mean_of(values: impl ExactSizeIterator<Item = f64>) -> f64 {
    let n = values.len();
    values.sum::<f64>() / n.max(1) as f64
}

/// The OOD figures of the Q statistics at the actor's action on valid and on invalid inputs.
fn ood_figures(valid_stats: &[QStats], invalid_stats: &[QStats]) -> Option<OodFigures> {
    if valid_stats.is_empty() || invalid_stats.is_empty() {
        return None;
    }
    let var = |s: &[QStats]| s.iter().map(|s| f64::from(s.var)).collect::<Vec<_>>();
    let (valid, invalid) = (var(valid_stats), var(invalid_stats));
    let mut sorted = valid.clone();
    sorted.sort_by(f64::total_cmp);
    let k = ((1.0 - OOD_FALSE_FLAGS) * sorted.len() as f64).ceil() as usize;
    let threshold = sorted[k.clamp(1, sorted.len()) - 1];
    let share = |v: &[f64]| v.iter().filter(|x| **x > threshold).count() as f64 / v.len() as f64;
    Some(OodFigures {
        threshold_var: threshold,
        valid: valid.len(),
        valid_flagged: share(&valid),
        invalid: invalid.len(),
        invalid_flagged: share(&invalid),
        valid_q_mean: mean_of(valid_stats.iter().map(|s| f64::from(s.mean))),
        invalid_q_mean: mean_of(invalid_stats.iter().map(|s| f64::from(s.mean))),
        invalid_q_above_half: invalid_stats.iter().filter(|s| s.mean > 0.5).count() as f64
            / invalid_stats.len() as f64,
        valid_var: valid,
        invalid_var: invalid,
    })
}

/// Evaluates one skill's model.
///
/// # Errors
/// Context or model errors; [`SkillError::Incomplete`] when fewer than one feasible scene was found.
pub fn evaluate_skill(
    model: &SkillModel,
    data: Option<&SkillData>,
    config: &EvalConfig,
) -> Result<SkillEval> {
    let started = Instant::now();
    let skill = model.card.skill;
    let generate = GenerateConfig::for_skill(skill);
    let contexts = skill_contexts(skill, &generate.sampler, &generate.table)?;
    let base = derive_seed(derive_seed(config.seed, 4000), skill.index());
    let mut scenes: Vec<(usize, TableState)> = Vec::new();
    let mut sampled = 0usize;
    while scenes.len() < config.scenes && sampled < config.max_sampled {
        let seed = derive_seed(base, sampled as u64);
        let mut rng = seeded(seed);
        let ci = rng.random_range(0..contexts.len());
        if let Some(s) = feasible_scene(&generate, &contexts[ci], seed, &mut rng) {
            scenes.push((ci, s));
        }
        sampled += 1;
    }
    if scenes.is_empty() {
        return Err(SkillError::Incomplete {
            path: std::path::PathBuf::from(skill.name()),
            reason: format!("no feasible scene among {sampled} sampled"),
        });
    }
    let states: Vec<f32> = scenes
        .iter()
        .flat_map(|(ci, s)| encoded(s, &contexts[*ci].call))
        .collect();
    let actions = model.act(&states)?;
    let predicted = model.predict(&states, &actions)?;
    let stats = model.q_stats(&states, &actions)?;
    let (mut actor, mut random, mut heuristic) = (0, 0, 0);
    let (mut pos_err, mut yaw_err) = (Vec::new(), Vec::new());
    let mut actor_failures: BTreeMap<String, usize> = BTreeMap::new();
    let mut flips = [0usize; LABEL_FLIP_SIGMAS.len()];
    for (i, (ci, state)) in scenes.iter().enumerate() {
        let call = &contexts[*ci].call;
        let a = action_of(&actions[i * ACTION_DIM..(i + 1) * ACTION_DIM]);
        let r = execute(state, call, &a, &generate.table);
        if let Some(f) = &r.failure {
            *actor_failures.entry(f.kind().to_owned()).or_default() += 1;
        }
        if r.success {
            actor += 1;
            let arg = call.arguments()[0];
            if let Some(o) = r.state.object(arg) {
                let row = &predicted[i * POLICY_STATE_DIM + POLICY_FEATURES
                    ..i * POLICY_STATE_DIM + 2 * POLICY_FEATURES];
                let p = [0, 1, 2].map(|j| decode(row[j], j));
                let d = (0..3)
                    .map(|j| (p[j] - o.pose.position[j]).powi(2))
                    .sum::<f64>()
                    .sqrt();
                let aa = [3, 4, 5].map(|j| decode(row[j], j));
                pos_err.push(d);
                yaw_err.push(
                    wrap_angle(yaw_of_axis_angle(aa) - o.pose.yaw_rad())
                        .abs()
                        .to_degrees(),
                );
            }
        }
        let mut rng = seeded(derive_seed(derive_seed(base, 1 << 40), i as u64));
        let u = propose(state, call, Proposal::Uniform, &mut rng, &generate.table);
        random += usize::from(execute(state, call, &u, &generate.table).success);
        let h = propose(state, call, Proposal::Object, &mut rng, &generate.table);
        let h_success = execute(state, call, &h, &generate.table).success;
        heuristic += usize::from(h_success);
        for (k, sigma) in LABEL_FLIP_SIGMAS.iter().enumerate() {
            // One stream per sigma (keyed by its value): adding a sigma leaves the others' draws.
            let mut noise = seeded(derive_seed(
                derive_seed(derive_seed(base, 2 << 40), sigma.to_bits()),
                i as u64,
            ));
            let moved = h.map(|c| {
                let n: f64 =
                    rand_distr::Distribution::sample(&rand_distr::StandardNormal, &mut noise);
                (c + sigma * n).clamp(-1.0, 1.0)
            });
            flips[k] +=
                usize::from(execute(state, call, &moved, &generate.table).success != h_success);
        }
    }
    let invalid = invalid_inputs(skill, config, &generate)?;
    let ood = if invalid.is_empty() {
        None
    } else {
        let flat: Vec<f32> = invalid.concat();
        let inv_actions = model.act(&flat)?;
        let inv = model.q_stats(&flat, &inv_actions)?;
        ood_figures(&stats, &inv)
    };
    let (q, q_by_proposal) = match data {
        Some(d) => {
            let (q, by) = q_figures(model, d)?;
            (Some(q), by)
        }
        None => (None, BTreeMap::new()),
    };
    let actor_q_mean = mean_of(stats.iter().map(|s| f64::from(s.mean)));
    let n = scenes.len();
    let dynamics_n = pos_err.len();
    let actor_rate = Rate::new(actor, n);
    Ok(SkillEval {
        skill,
        success_rate: actor_rate.rate,
        actor: actor_rate,
        random: Rate::new(random, n),
        heuristic: Rate::new(heuristic, n),
        scenes_sampled: sampled,
        q,
        q_by_proposal,
        actor_q_mean,
        actor_failures,
        label_flips: LABEL_FLIP_SIGMAS
            .iter()
            .zip(flips)
            .map(|(sigma, f)| (sigma.to_string(), Rate::new(f, n)))
            .collect(),
        dynamics_position_error_m: vigil_core::stats::median(&mut pos_err),
        dynamics_yaw_error_deg: vigil_core::stats::median(&mut yaw_err),
        dynamics_n,
        ood,
        seconds: started.elapsed().as_secs_f64(),
    })
}

/// Writes the OOD histogram of one skill (valid vs invalid ensemble variances) to `path`.
///
/// # Errors
/// [`SkillError::Io`] naming the file.
pub fn write_ood_histogram(eval: &SkillEval, path: &Path) -> Result<()> {
    let Some(ood) = &eval.ood else {
        return Ok(());
    };
    let hi = ood
        .valid_var
        .iter()
        .chain(&ood.invalid_var)
        .copied()
        .fold(0.0f64, f64::max)
        .max(1e-6);
    let (edges, valid) = vigil_report::Histogram::bin(&ood.valid_var, 0.0, hi, 40);
    let (_, invalid) = vigil_report::Histogram::bin(&ood.invalid_var, 0.0, hi, 40);
    let plot = vigil_report::Histogram {
        title: format!(
            "{}: Q-ensemble variance (threshold {:.4} flags {:.0} % of invalid)",
            eval.skill.name(),
            ood.threshold_var,
            100.0 * ood.invalid_flagged
        ),
        x_label: "variance over the 8 heads".into(),
        y_label: "inputs".into(),
        bin_edges: edges,
        groups: vec![
            ("valid (actor action, feasible scene)".into(), valid),
            ("symbolically invalid".into(), invalid),
        ],
    };
    plot.write_png(path, 800, 480)
        .map_err(|e| SkillError::io(path, std::io::Error::other(e.to_string())))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wilson_interval_brackets_the_rate() {
        let r = Rate::new(90, 100);
        assert!((r.rate - 0.9).abs() < 1e-12);
        assert!(r.ci95_low < 0.9 && r.ci95_high > 0.9);
        assert!((r.ci95_low - 0.8256).abs() < 1e-3, "{r:?}");
        let z = Rate::new(0, 0);
        assert_eq!(z.rate, 0.0);
    }

    #[test]
    fn yaw_of_axis_angle_about_z() {
        assert!((yaw_of_axis_angle([0.0, 0.0, 0.5]) - 0.5).abs() < 1e-12);
        assert!((wrap_angle(std::f64::consts::TAU + 0.1) - 0.1).abs() < 1e-9);
        assert!((wrap_angle(3.0 * std::f64::consts::PI).abs() - std::f64::consts::PI).abs() < 1e-9);
    }

    #[test]
    fn ood_threshold_flags_five_percent_of_valid() {
        let stats = |mean: f32, var: f32| QStats {
            mean,
            min: mean,
            var,
        };
        let valid: Vec<QStats> = (0..100u8).map(|v| stats(0.8, f32::from(v))).collect();
        let invalid: Vec<QStats> = [50.0, 96.0, 200.0, 300.0]
            .iter()
            .zip([0.9, 0.1, 0.6, 0.2])
            .map(|(v, m)| stats(m, *v))
            .collect();
        let f = ood_figures(&valid, &invalid).unwrap();
        assert_eq!(f.threshold_var, 94.0);
        assert!((f.valid_flagged - 0.05).abs() < 1e-12);
        assert!((f.invalid_flagged - 0.75).abs() < 1e-12);
        assert!((f.valid_q_mean - 0.8).abs() < 1e-6);
        assert!((f.invalid_q_mean - 0.45).abs() < 1e-6);
        assert!((f.invalid_q_above_half - 0.5).abs() < 1e-12);
    }
}
