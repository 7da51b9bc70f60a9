//! Who proposes skills: an LLM ([`LlmProposer`], over the prompts of [`crate::prompt`]) or the
//! symbolic TAMP planner ([`ScriptedProposer`], a control that separates the LLM's quality from the
//! planners').

use std::collections::HashMap;
use std::time::Instant;

use serde::Serialize;
use vigil_envs::table::{Primitive, TableState};
use vigil_models::LanguageModel;
use vigil_plan::tamp::{SymbolicDomain, SymbolicState};

use crate::goal::{Goal, GoalPrediction, predict};
use crate::prompt::{HistoryStep, Prompts, Scene};
use crate::pylit;
use crate::rank::{GoalLimits, grounded_skills, rank_goal};
use crate::scene::{Rejected, prompt_name, py_list, read_call};
use crate::{LanguageError, Result};

/// The text of the `stop` "skill" that SayCan-GS, InnerMono-GS and the stop-scoring ablation score.
pub const STOP: &str = "stop()";

/// Proposals read from one answer, with what was not kept.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Proposed<T> {
    /// The kept proposals, in the answer's order, without duplicates.
    pub items: Vec<T>,
    /// Items not kept, with the reason.
    pub rejected: Vec<Rejected>,
    /// The answer as generated (empty for the scripted proposer).
    pub raw: String,
}

/// What the LLM did over an episode.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct LlmUsage {
    /// Generation calls.
    pub generate_calls: usize,
    /// Tokens generated.
    pub generated_tokens: usize,
    /// Scoring calls.
    pub score_calls: usize,
    /// Candidates scored.
    pub scored_candidates: usize,
    /// Wall-clock seconds in the model.
    pub secs: f64,
}

/// Proposes goals, skills and plans, and scores skills (by log-probability).
pub trait Proposer {
    /// A short name for reports.
    fn name(&self) -> String;

    /// Predicts the goal of `scene`'s instruction.
    ///
    /// # Errors
    /// The model's errors.
    fn goal(&mut self, scene: &Scene) -> Result<GoalPrediction>;

    /// Up to `k` whole plans continuing `history`.
    ///
    /// # Errors
    /// The model's errors.
    fn plans(
        &mut self,
        scene: &Scene,
        goal: &Goal,
        history: &[HistoryStep],
        k: usize,
    ) -> Result<Proposed<Vec<Primitive>>>;

    /// Up to `k` next skills after `history`.
    ///
    /// # Errors
    /// The model's errors.
    fn skills(
        &mut self,
        scene: &Scene,
        goal: Option<&Goal>,
        history: &[HistoryStep],
        k: usize,
    ) -> Result<Proposed<Primitive>>;

    /// The log-probability of each candidate (calls in scene names, or [`STOP`]) as the next
    /// executed action.
    ///
    /// # Errors
    /// The model's errors.
    fn score(
        &mut self,
        scene: &Scene,
        goal: Option<&Goal>,
        history: &[HistoryStep],
        candidates: &[String],
    ) -> Result<Vec<f64>>;

    /// What the model did so far.
    fn usage(&self) -> LlmUsage;
}

/// How [`LlmProposer`] obtains an answer.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum AnswerMode {
    /// Generates the answer and reads it (the thesis).
    #[default]
    Generate,
    /// Ranks the answers the grammar allows by the model's log-probability ([`crate::rank`];
    /// beyond the thesis).
    Rank,
}

impl AnswerMode {
    /// `generate` or `rank`.
    ///
    /// # Errors
    /// [`LanguageError::InvalidConfig`] for another text.
    pub fn parse(field: &'static str, text: &str) -> Result<Self> {
        match text {
            "generate" => Ok(Self::Generate),
            "rank" => Ok(Self::Rank),
            other => Err(LanguageError::InvalidConfig {
                field,
                value: other.to_string(),
                reason: "one of generate, rank".into(),
            }),
        }
    }
}

/// Token budgets, temperature and answer modes of [`LlmProposer`] (serde; documented defaults).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LlmSettings {
    /// Most tokens of a goal answer (96).
    pub goal_tokens: usize,
    /// Most tokens of a next-skills answer (80).
    pub skills_tokens: usize,
    /// Most tokens of a whole-plans answer (320).
    pub plans_tokens: usize,
    /// Sampling temperature (0: greedy decoding, as the thesis).
    pub temperature: f64,
    /// Goal prediction: generated (the thesis, default) or ranked over the grammar of
    /// propositions ([`crate::rank::rank_goal`]).
    pub goal_mode: AnswerMode,
    /// Next-skill proposals (greedy search and the myopic baselines): generated (the thesis,
    /// default) or the top `K` of every grounded call by its score ([`crate::rank::grounded_skills`],
    /// SayCan's scorer). Shooting's whole plans are always generated.
    pub skill_mode: AnswerMode,
}

impl Default for LlmSettings {
    fn default() -> Self {
        Self {
            goal_tokens: 96,
            skills_tokens: 80,
            plans_tokens: 320,
            temperature: 0.0,
            goal_mode: AnswerMode::Generate,
            skill_mode: AnswerMode::Generate,
        }
    }
}

/// An LLM proposing and scoring over [`Prompts`].
pub struct LlmProposer<M> {
    model: M,
    prompts: Prompts,
    settings: LlmSettings,
    usage: LlmUsage,
    /// The last scoring prompt and its candidates' scores: a ranked proposal's candidates are
    /// scored again by the planner with the same prompt.
    scored: Option<(String, HashMap<String, f64>)>,
}

impl<M: LanguageModel> LlmProposer<M> {
    /// A proposer over `model` with the thesis's prompts.
    pub fn new(model: M, settings: LlmSettings) -> Self {
        Self {
            model,
            prompts: Prompts::thesis(),
            settings,
            usage: LlmUsage::default(),
            scored: None,
        }
    }

    /// Scores `candidates` after `prompt` (summed log-probabilities), reusing the scores of the
    /// previous call's prompt.
    fn score_text(&mut self, prompt: &str, candidates: &[String]) -> Result<Vec<f64>> {
        if self.scored.as_ref().is_none_or(|(p, _)| p != prompt) {
            self.scored = Some((prompt.to_string(), HashMap::new()));
        }
        let Some((_, known)) = self.scored.as_mut() else {
            return Ok(Vec::new());
        };
        let missing: Vec<String> = candidates
            .iter()
            .filter(|c| !known.contains_key(*c))
            .cloned()
            .collect();
        if !missing.is_empty() {
            let start = Instant::now();
            let s = self
                .model
                .score(prompt, &missing)
                .map_err(|e| LanguageError::Model {
                    query: "score",
                    source: e,
                })?;
            self.usage.score_calls += 1;
            self.usage.scored_candidates += missing.len();
            self.usage.secs += start.elapsed().as_secs_f64();
            known.extend(missing.into_iter().zip(s));
        }
        Ok(candidates
            .iter()
            .map(|c| known.get(c).copied().unwrap_or(f64::NEG_INFINITY))
            .collect())
    }

    fn generate(&mut self, prompt: &str, max_tokens: usize) -> Result<String> {
        let start = Instant::now();
        let g = self
            .model
            .generate(
                prompt,
                &["\n".to_string()],
                max_tokens,
                self.settings.temperature,
            )
            .map_err(|e| LanguageError::Model {
                query: "generate",
                source: e,
            })?;
        self.usage.generate_calls += 1;
        self.usage.generated_tokens += g.tokens.unwrap_or(0);
        self.usage.secs += start.elapsed().as_secs_f64();
        Ok(g.text)
    }
}

/// Reads the calls of a flat list answer, dropping duplicates and rejected items.
fn read_calls(items: &[String], objects: &[String]) -> (Vec<Primitive>, Vec<Rejected>) {
    let (mut kept, mut rejected) = (Vec::new(), Vec::new());
    for it in items {
        match read_call(it, objects) {
            Ok(c) if !kept.contains(&c) => kept.push(c),
            Ok(_) => {}
            Err(r) => rejected.push(r),
        }
    }
    (kept, rejected)
}

impl<M: LanguageModel> Proposer for LlmProposer<M> {
    fn name(&self) -> String {
        let mode = |m: AnswerMode| match m {
            AnswerMode::Generate => "generated",
            AnswerMode::Rank => "ranked",
        };
        let (g, k) = (self.settings.goal_mode, self.settings.skill_mode);
        if g == AnswerMode::Generate && k == AnswerMode::Generate {
            self.model.name()
        } else {
            format!(
                "{} (goals {}, skills {})",
                self.model.name(),
                mode(g),
                mode(k)
            )
        }
    }

    fn goal(&mut self, scene: &Scene) -> Result<GoalPrediction> {
        let prompt = self.prompts.goal_query(scene);
        let raw = match self.settings.goal_mode {
            AnswerMode::Generate => self.generate(&prompt, self.settings.goal_tokens)?,
            AnswerMode::Rank => {
                let ranked = rank_goal(
                    &prompt,
                    &scene.objects,
                    GoalLimits::default(),
                    &mut |p, c| self.score_text(p, c),
                )?;
                ranked.text
            }
        };
        Ok(predict(&raw, &scene.objects))
    }

    fn plans(
        &mut self,
        scene: &Scene,
        goal: &Goal,
        history: &[HistoryStep],
        k: usize,
    ) -> Result<Proposed<Vec<Primitive>>> {
        let prompt = self.prompts.plans_query(scene, goal, history, k);
        let raw = self.generate(&prompt, self.settings.plans_tokens)?;
        let mut items: Vec<Vec<Primitive>> = Vec::new();
        let mut rejected = Vec::new();
        for plan in pylit::read(&raw).value.string_lists() {
            let (calls, bad) = read_calls(&plan, &scene.objects);
            // A plan with a rejected call is dropped whole (its remaining steps would not be the plan
            // answered).
            if let Some(b) = bad.into_iter().next() {
                rejected.push(b);
            } else if !calls.is_empty() && !items.contains(&calls) {
                items.push(calls);
            }
        }
        items.truncate(k);
        Ok(Proposed {
            items,
            rejected,
            raw,
        })
    }

    fn skills(
        &mut self,
        scene: &Scene,
        goal: Option<&Goal>,
        history: &[HistoryStep],
        k: usize,
    ) -> Result<Proposed<Primitive>> {
        if self.settings.skill_mode == AnswerMode::Rank {
            let all = grounded_skills(&scene.objects);
            let scores = self.score(scene, goal, history, &all)?;
            let mut order: Vec<usize> = (0..all.len()).collect();
            order.sort_by(|&a, &b| scores[b].total_cmp(&scores[a]));
            order.truncate(k);
            let top: Vec<String> = order.iter().map(|&i| all[i].clone()).collect();
            let (items, rejected) = read_calls(&top, &scene.objects);
            let shown: Vec<String> = top.iter().map(|c| prompt_name(c)).collect();
            return Ok(Proposed {
                items,
                rejected,
                raw: py_list(&shown),
            });
        }
        let prompt = self.prompts.skills_query(scene, goal, history, k);
        let raw = self.generate(&prompt, self.settings.skills_tokens)?;
        let (mut items, rejected) = read_calls(&pylit::read(&raw).value.strings(), &scene.objects);
        items.truncate(k);
        Ok(Proposed {
            items,
            rejected,
            raw,
        })
    }

    fn score(
        &mut self,
        scene: &Scene,
        goal: Option<&Goal>,
        history: &[HistoryStep],
        candidates: &[String],
    ) -> Result<Vec<f64>> {
        if candidates.is_empty() {
            return Ok(Vec::new());
        }
        let prompt = self.prompts.score_prompt(scene, goal, history);
        let conts: Vec<String> = candidates.iter().map(|c| Prompts::candidate(c)).collect();
        self.score_text(&prompt, &conts)
    }

    fn usage(&self) -> LlmUsage {
        self.usage
    }
}

/// The symbolic TAMP planner as a proposer: the task's true goal, and the skills and plans of the
/// shortest skeletons ([`SymbolicDomain::skeletons`]) from the symbolic state the running plan
/// reaches. Its scores are uniform (log-probability 0) except for [`STOP`], which scores 0 when the
/// goal holds symbolically and -20 otherwise. No language model is involved.
pub struct ScriptedProposer {
    domain: SymbolicDomain,
    state: TableState,
    start: SymbolicState,
    goal: Goal,
    max_depth: usize,
}

impl ScriptedProposer {
    /// A proposer for the scene `state` and the task's true `goal` (searching at most `max_depth`
    /// steps).
    ///
    /// # Errors
    /// [`LanguageError::Plan`] when the PDDL domain does not load or the state cannot be observed.
    pub fn new(state: &TableState, goal: Goal, max_depth: usize) -> Result<Self> {
        let domain = SymbolicDomain::table()?;
        let start = domain.observe(state)?;
        Ok(Self {
            domain,
            state: state.clone(),
            start,
            goal,
            max_depth,
        })
    }

    /// Skeletons from the symbolic state after `history`, shortest first, at most `max`.
    fn skeletons(&self, history: &[HistoryStep], max: usize) -> Vec<Vec<Primitive>> {
        let calls: Option<Vec<Primitive>> = history
            .iter()
            .map(|h| Primitive::parse(&h.call).ok())
            .collect();
        let Some(calls) = calls else {
            return Vec::new();
        };
        let Ok(now) = self.domain.after(&self.state, &self.start, &calls) else {
            return Vec::new(); // the running plan is symbolically invalid: nothing follows it
        };
        let depth = self.max_depth.saturating_sub(history.len());
        // The goal is the task's own, which the domain expresses; a failing search proposes nothing.
        self.goal
            .skeletons(&self.domain, &self.state, &now, max, depth)
            .unwrap_or_default()
    }

    fn reached(&self, history: &[HistoryStep]) -> bool {
        self.skeletons(history, 1)
            .first()
            .is_some_and(Vec::is_empty)
    }
}

impl Proposer for ScriptedProposer {
    fn name(&self) -> String {
        "scripted:tamp".into()
    }

    fn goal(&mut self, _scene: &Scene) -> Result<GoalPrediction> {
        Ok(GoalPrediction {
            raw: "(the task's true goal)".into(),
            goal: self.goal.clone(),
            dropped: Vec::new(),
            truncated: false,
            no_list: false,
        })
    }

    fn plans(
        &mut self,
        _scene: &Scene,
        _goal: &Goal,
        history: &[HistoryStep],
        k: usize,
    ) -> Result<Proposed<Vec<Primitive>>> {
        let items = self
            .skeletons(history, k)
            .into_iter()
            .filter(|s| !s.is_empty())
            .collect();
        Ok(Proposed {
            items,
            rejected: Vec::new(),
            raw: String::new(),
        })
    }

    fn skills(
        &mut self,
        _scene: &Scene,
        _goal: Option<&Goal>,
        history: &[HistoryStep],
        k: usize,
    ) -> Result<Proposed<Primitive>> {
        let mut items: Vec<Primitive> = Vec::new();
        for s in self.skeletons(history, 8 * k.max(1)) {
            if let Some(first) = s.into_iter().next()
                && !items.contains(&first)
            {
                items.push(first);
            }
            if items.len() >= k {
                break;
            }
        }
        Ok(Proposed {
            items,
            rejected: Vec::new(),
            raw: String::new(),
        })
    }

    fn score(
        &mut self,
        _scene: &Scene,
        _goal: Option<&Goal>,
        history: &[HistoryStep],
        candidates: &[String],
    ) -> Result<Vec<f64>> {
        let done = candidates.iter().any(|c| c == STOP) && self.reached(history);
        Ok(candidates
            .iter()
            .map(|c| match (c == STOP, done) {
                (true, true) | (false, _) => 0.0,
                (true, false) => -20.0,
            })
            .collect())
    }

    fn usage(&self) -> LlmUsage {
        LlmUsage::default()
    }
}
