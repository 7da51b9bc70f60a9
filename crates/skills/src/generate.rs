//! Training data for one skill: `(state, action, reward, next state)` tuples from simulated executions.
//!
//! # What one scene gives
//! Scene `s` (global index) draws a [`Context`] of the skill uniformly, samples its geometric instance
//! (the held object from a real pick), draws one shuffle of the rows of the objects that are not the
//! skill's arguments, and executes [`GenerateConfig::actions_per_scene`] actions from the same state,
//! each drawn from the proposal mixture: uniform with probability [`GenerateConfig::uniform_share`], else
//! the primitive's object-relative proposal ([`vigil_envs::table::proposal`]), a local step around
//! one of the scene's earlier successes, or (a second round, [`GenerateConfig::actor`]) a draw from an
//! earlier round's trained actor, so that the simulator labels the actions that actor and the
//! Q-ensemble it maximised favour (where Q over-estimates). Each execution gives one
//! tuple; its reward is the simulator's, never relabelled. All randomness of scene `s` comes from
//! `derive_seed(derive_seed(seed, 1000 + skill), s)`.
//!
//! # On disk
//! `<dir>/config.json` (the resolved config and the contexts), `<dir>/chunks/chunk-XXXXX.safetensors`
//! (scenes `[k * scenes_per_chunk, (k + 1) * scenes_per_chunk)`), and `<dir>/summary.json` once every
//! chunk exists (counts and a sha256 over the chunks; no timings, so a merged sharded run writes the same
//! bytes as a single run). Timings go to `<dir>/runs.jsonl`. Chunks are written atomically; a chunk's
//! content depends only on the config and its index, so `--resume` skips finished chunks and
//! `--shard i/n` (chunks `k` with `k % n == i`) spreads a run over processes or machines; [`merge`] joins
//! shard directories.
//!
//! Chunk tensors: `state` f32 `[N, 96]`, `action` f32 `[N, 4]`, `reward` f32 `[N]`, `next_state` f32
//! `[N, 96]`, `scene` i64 `[N]`, `context` i32 `[N]` (index into the config's contexts), `proposal` u8
//! `[N]` ([`Proposal::code`], or [`ACTOR_PROPOSAL_CODE`]; [`proposal_name`]).

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

use rand::Rng as _;
use rand::seq::SliceRandom as _;
use rayon::prelude::*;
use safetensors::tensor::{Dtype, SafeTensors, TensorView};
use serde::{Deserialize, Serialize};
use sha2::{Digest as _, Sha256};
use vigil_core::rng::{derive_seed, seeded};
use vigil_envs::table::held::HeldConfig;
use vigil_envs::table::proposal::{Proposal, TOOL_DRAWS, perturb, plausible_tool_action, propose};
use vigil_envs::table::sampler::SamplerConfig;
use vigil_envs::table::{
    POLICY_FEATURES, POLICY_MAX_OBJECTS, POLICY_STATE_DIM, Primitive, TableConfig, TableState,
    execute, policy_state,
};

use crate::contexts::{Context, skill_contexts};
use crate::models::SkillModel;
use crate::{Result, Skill, SkillError};

/// Instances a pull / push scene draws before it keeps one regardless of the screening.
pub const SCREEN_TRIES: u64 = 16;

/// The proposal code of actions drawn from an earlier round's actor ([`ActorDraws`]); the domain's
/// [`Proposal`]s use 0-2.
pub const ACTOR_PROPOSAL_CODE: u8 = 3;

/// The name of a stored proposal code (`uniform`, `object`, `local`, `actor`).
pub fn proposal_name(code: u8) -> Option<&'static str> {
    if code == ACTOR_PROPOSAL_CODE {
        Some("actor")
    } else {
        Proposal::from_code(code).map(Proposal::name)
    }
}

/// A second round's on-policy draws: actions from the Gaussian of a trained actor of the same skill
/// (`tanh(mean + std * eps)`), labelled by the simulator like every other draw.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ActorDraws {
    /// The model directory (of `vigil skills train`) holding this skill's actor.
    pub models: PathBuf,
    /// sha256 of its `SKILL/actor.safetensors`, checked when generation starts (the data depend on
    /// exactly these weights).
    pub actor_sha256: String,
    /// Of the draws that are neither uniform nor local, the share drawn from the actor (the rest
    /// object-relative).
    pub share: f64,
}

impl ActorDraws {
    /// Draws from the actor of `skill` in `models`, recording the sha256 of its weights now.
    ///
    /// # Errors
    /// [`SkillError::Io`] naming the actor's file.
    pub fn of(models: &Path, skill: Skill, share: f64) -> Result<Self> {
        let path = actor_path(models, skill);
        let bytes = std::fs::read(&path).map_err(|e| SkillError::io(&path, e))?;
        Ok(Self {
            models: models.to_path_buf(),
            actor_sha256: sha256_hex(&bytes),
            share,
        })
    }
}

/// `models/SKILL/actor.safetensors`.
fn actor_path(models: &Path, skill: Skill) -> PathBuf {
    SkillModel::skill_dir(models, skill).join("actor.safetensors")
}

/// The data format's name, in `config.json` and each chunk's metadata.
pub const FORMAT: &str = "vigil-skill-data/1";

/// What to generate for one skill (serde; the defaults are [`GenerateConfig::for_skill`]'s).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GenerateConfig {
    /// The skill.
    pub skill: Skill,
    /// The run's seed (0).
    pub seed: u64,
    /// Scenes in all (pick, place: 40,000, 320,000 tuples; pull, push: 26,000, 312,000 tuples).
    pub scenes: usize,
    /// Actions executed from each scene's state (pick, place: 8; pull, push: 12, so that more of a
    /// feasible scene's draws are local steps from its successes).
    pub actions_per_scene: usize,
    /// Scenes per chunk file (250).
    pub scenes_per_chunk: usize,
    /// Probability that an action is drawn uniformly; the rest come from the object-relative proposal
    /// (pick, place: 0.3; pull, push: 0.1; chosen so that successes make at least 40 % of the data).
    pub uniform_share: f64,
    /// Once a scene has a success, the share of its non-uniform draws that are [`Proposal::Local`]
    /// steps from one of its successes (pick, place: 0.25; pull, push: 0.9; the rest stay
    /// object-relative).
    pub local_share: f64,
    /// Pull / push: the probability of keeping an instance in which [`TOOL_DRAWS`] sketch draws find
    /// no plausible action (0.1); otherwise the scene resamples its instance (up to
    /// [`SCREEN_TRIES`] times). Such instances are mostly infeasible: kept at this rate, the data still
    /// shows the Q-ensemble what infeasible looks like without drowning the successes.
    pub screen_keep: f64,
    /// Scene `s` is held out when `s % holdout_every == holdout_every - 1` (5: an 80/20 split by scene).
    pub holdout_every: usize,
    /// Scene sampler.
    #[serde(default)]
    pub sampler: SamplerConfig,
    /// Held states (real picks).
    #[serde(default)]
    pub held: HeldConfig,
    /// Domain settings.
    #[serde(default)]
    pub table: TableConfig,
    /// On-policy draws from an earlier round's actor (none by default).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub actor: Option<ActorDraws>,
}

impl GenerateConfig {
    /// The documented defaults for `skill`.
    pub fn for_skill(skill: Skill) -> Self {
        Self {
            skill,
            seed: 0,
            scenes: match skill {
                Skill::Pick | Skill::Place => 40_000,
                Skill::Pull | Skill::Push => 26_000,
            },
            actions_per_scene: match skill {
                Skill::Pick | Skill::Place => 8,
                Skill::Pull | Skill::Push => 12,
            },
            scenes_per_chunk: 250,
            uniform_share: match skill {
                Skill::Pick | Skill::Place => 0.3,
                Skill::Pull | Skill::Push => 0.1,
            },
            local_share: match skill {
                Skill::Pick | Skill::Place => 0.25,
                Skill::Pull | Skill::Push => 0.9,
            },
            screen_keep: 0.1,
            holdout_every: 5,
            sampler: SamplerConfig::default(),
            held: HeldConfig::default(),
            table: TableConfig::default(),
            actor: None,
        }
    }

    /// Checks the ranges.
    ///
    /// # Errors
    /// [`SkillError::InvalidConfig`] naming the field.
    pub fn validate(&self) -> Result<()> {
        let bad = |field: &'static str, value: String, reason: &str| {
            Err(SkillError::InvalidConfig {
                field,
                value,
                reason: reason.to_owned(),
            })
        };
        if self.scenes == 0 {
            return bad("scenes", "0".into(), "at least 1");
        }
        if self.actions_per_scene == 0 {
            return bad("actions_per_scene", "0".into(), "at least 1");
        }
        if self.scenes_per_chunk == 0 {
            return bad("scenes_per_chunk", "0".into(), "at least 1");
        }
        if !(0.0..=1.0).contains(&self.uniform_share) {
            return bad(
                "uniform_share",
                self.uniform_share.to_string(),
                "a probability in [0, 1]",
            );
        }
        for (field, v) in [
            ("local_share", self.local_share),
            ("screen_keep", self.screen_keep),
        ] {
            if !(0.0..=1.0).contains(&v) {
                return bad(field, v.to_string(), "a probability in [0, 1]");
            }
        }
        if let Some(a) = &self.actor
            && !(0.0..=1.0).contains(&a.share)
        {
            return bad(
                "actor.share",
                a.share.to_string(),
                "a probability in [0, 1]",
            );
        }
        if self.holdout_every < 2 {
            return bad(
                "holdout_every",
                self.holdout_every.to_string(),
                "at least 2",
            );
        }
        Ok(())
    }

    /// Number of chunk files.
    pub fn chunks(&self) -> usize {
        self.scenes.div_ceil(self.scenes_per_chunk)
    }

    /// Whether scene `s` is held out.
    pub fn is_holdout(&self, scene: u64) -> bool {
        scene % self.holdout_every as u64 == self.holdout_every as u64 - 1
    }
}

/// `config.json` of a dataset.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DatasetConfig {
    /// [`FORMAT`].
    pub format: String,
    /// The generation config.
    pub config: GenerateConfig,
    /// The skill's contexts (the `context` column indexes them).
    pub contexts: Vec<Context>,
}

/// Tuples and successes of one proposal.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Tally {
    /// Tuples.
    pub tuples: u64,
    /// Successful tuples.
    pub successes: u64,
}

impl Tally {
    /// Share of successes (0 when empty).
    pub fn share(&self) -> f64 {
        self.successes as f64 / self.tuples.max(1) as f64
    }
}

/// Counts of one chunk or a whole dataset.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Counts {
    /// Tuples.
    pub tuples: u64,
    /// Successful tuples.
    pub successes: u64,
    /// Per proposal ([`Proposal::name`]).
    pub by_proposal: std::collections::BTreeMap<String, Tally>,
    /// Scenes whose instance could not be sampled (skipped).
    pub skipped_scenes: u64,
    /// Pull / push instances that the screening resampled (no plausible sketch action, not kept; see
    /// [`GenerateConfig::screen_keep`]).
    pub screened_instances: u64,
    /// Pull / push scenes kept although the sketch found no plausible action.
    pub implausible_scenes: u64,
    /// Failed tuples by proposal and failure kind (`"object/grasp_missed"`, see
    /// [`vigil_envs::table::Failure::kind`]).
    pub failures: std::collections::BTreeMap<String, u64>,
}

impl Counts {
    fn add(&mut self, o: &Self) {
        self.tuples += o.tuples;
        self.successes += o.successes;
        for (k, v) in &o.by_proposal {
            let t = self.by_proposal.entry(k.clone()).or_default();
            t.tuples += v.tuples;
            t.successes += v.successes;
        }
        self.skipped_scenes += o.skipped_scenes;
        self.screened_instances += o.screened_instances;
        self.implausible_scenes += o.implausible_scenes;
        for (k, v) in &o.failures {
            *self.failures.entry(k.clone()).or_default() += v;
        }
    }

    /// Share of successes.
    pub fn success_share(&self) -> f64 {
        self.successes as f64 / self.tuples.max(1) as f64
    }
}

/// `summary.json`: written when every chunk exists.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Summary {
    /// [`FORMAT`].
    pub format: String,
    /// The skill.
    pub skill: Skill,
    /// Chunk files.
    pub chunks: usize,
    /// All counts.
    pub counts: Counts,
    /// Share of successes over all tuples.
    pub success_share: f64,
    /// sha256 over the chunk files' sha256s, in chunk order (the data hash models record).
    pub data_sha256: String,
    /// Per-chunk sha256.
    pub chunk_sha256: Vec<String>,
}

/// How a run is split and resumed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RunOptions {
    /// This process's shard `(i, n)`: chunks `k` with `k % n == i`.
    pub shard: (usize, usize),
    /// Continue in an existing directory made with the same config.
    pub resume: bool,
}

impl Default for RunOptions {
    fn default() -> Self {
        Self {
            shard: (0, 1),
            resume: false,
        }
    }
}

/// What a run did.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunReport {
    /// Chunks written by this run.
    pub chunks_written: usize,
    /// Chunks found finished and skipped.
    pub chunks_skipped: usize,
    /// Tuples written by this run.
    pub tuples: u64,
    /// Wall-clock seconds.
    pub seconds: f64,
    /// Tuples per second of wall-clock time.
    pub tuples_per_sec: f64,
    /// The summary, when the dataset is complete.
    pub summary: Option<Summary>,
}

/// Path of chunk `k`.
pub fn chunk_path(dir: &Path, k: usize) -> PathBuf {
    dir.join("chunks").join(format!("chunk-{k:05}.safetensors"))
}

/// The 96-D state with the rows of the non-argument objects (those present, after row 0 and the
/// arguments) permuted by `perm` (`perm[i]`: which of them goes to slot `i`).
pub fn encode(state: &TableState, call: &Primitive, perm: &[usize]) -> [f32; POLICY_STATE_DIM] {
    let args = call.arguments();
    let raw = policy_state(state, &args);
    let first = 1 + args.iter().filter(|a| state.object(a).is_some()).count();
    let mut out = [0f32; POLICY_STATE_DIM];
    for (i, v) in raw.iter().enumerate() {
        out[i] = *v as f32;
    }
    for (slot, &src) in perm.iter().enumerate() {
        let (to, from) = (first + slot, first + src);
        if to >= POLICY_MAX_OBJECTS || from >= POLICY_MAX_OBJECTS {
            continue;
        }
        for j in 0..POLICY_FEATURES {
            out[to * POLICY_FEATURES + j] = raw[from * POLICY_FEATURES + j] as f32;
        }
    }
    out
}

/// Number of non-argument object rows of `state` for `call`.
pub fn other_rows(state: &TableState, call: &Primitive) -> usize {
    let args = call.arguments();
    let first = 1 + args.iter().filter(|a| state.object(a).is_some()).count();
    let others = state
        .objects
        .iter()
        .filter(|o| {
            o.kind != vigil_envs::table::ObjectKind::Table && !args.contains(&o.name.as_str())
        })
        .count();
    others.min(POLICY_MAX_OBJECTS.saturating_sub(first))
}

/// The tuples of one chunk, in column buffers.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Chunk {
    /// `[N, 96]`.
    pub state: Vec<f32>,
    /// `[N, 4]`.
    pub action: Vec<f32>,
    /// `[N]`.
    pub reward: Vec<f32>,
    /// `[N, 96]`.
    pub next_state: Vec<f32>,
    /// `[N]`.
    pub scene: Vec<i64>,
    /// `[N]`.
    pub context: Vec<i32>,
    /// `[N]`.
    pub proposal: Vec<u8>,
    /// Counts.
    pub counts: Counts,
}

impl Chunk {
    /// Number of tuples.
    pub fn len(&self) -> usize {
        self.reward.len()
    }

    /// True when empty.
    pub fn is_empty(&self) -> bool {
        self.reward.is_empty()
    }
}

/// The seed of scene `s`.
pub fn scene_seed(config: &GenerateConfig, scene: u64) -> u64 {
    derive_seed(derive_seed(config.seed, 1000 + config.skill.index()), scene)
}

/// Instance `attempt` of scene `s`: its context index and state (`None` when every seed failed).
fn sample_instance(
    config: &GenerateConfig,
    contexts: &[Context],
    scene: u64,
    attempt: u64,
    rng: &mut impl rand::Rng,
) -> Option<(usize, TableState)> {
    let seed = derive_seed(scene_seed(config, scene), 100 * attempt);
    let ci = rng.random_range(0..contexts.len());
    contexts[ci]
        .sample_retrying(seed, &config.sampler, &config.held, &config.table)
        .map(|s| (ci, s))
}

/// Scene `s`'s instance after the pull / push screening, and whether the sketch found a plausible
/// action in it.
fn screened_instance(
    config: &GenerateConfig,
    contexts: &[Context],
    scene: u64,
    rng: &mut impl rand::Rng,
    counts: &mut Counts,
) -> Option<(usize, TableState)> {
    let tool = matches!(config.skill, Skill::Pull | Skill::Push);
    for attempt in 0..SCREEN_TRIES {
        let (ci, state) = sample_instance(config, contexts, scene, attempt, rng)?;
        if !tool {
            return Some((ci, state));
        }
        let call = &contexts[ci].call;
        if plausible_tool_action(&state, call, TOOL_DRAWS, rng, &config.table).is_some() {
            return Some((ci, state));
        }
        if attempt + 1 == SCREEN_TRIES || rng.random_range(0.0..1.0) < config.screen_keep {
            counts.implausible_scenes += 1;
            return Some((ci, state));
        }
        counts.screened_instances += 1;
    }
    None
}

/// Loads the actor of [`GenerateConfig::actor`] and checks its sha256 (`None` without one).
///
/// # Errors
/// Model errors naming the file; [`SkillError::BadFile`] when the weights are not the recorded ones.
pub fn load_actor(config: &GenerateConfig) -> Result<Option<SkillModel>> {
    let Some(a) = &config.actor else {
        return Ok(None);
    };
    let path = actor_path(&a.models, config.skill);
    let got = sha256_hex(&std::fs::read(&path).map_err(|e| SkillError::io(&path, e))?);
    if got != a.actor_sha256 {
        return Err(SkillError::bad_file(
            &path,
            "actor_sha256",
            format!("{got}, the config records {}", a.actor_sha256),
        ));
    }
    SkillModel::load(&a.models, config.skill).map(Some)
}

/// The lowercase hex sha256 of `bytes` (as the summaries and model cards record hashes).
pub fn sha256_hex(bytes: &[u8]) -> String {
    hex(&Sha256::digest(bytes))
}

/// Generates chunk `k` (deterministic in the config, `k` and the actor's weights); `actor` is
/// [`load_actor`]'s.
///
/// # Errors
/// [`SkillError::Dimension`] if the actor does not take this state.
pub fn generate_chunk(
    config: &GenerateConfig,
    contexts: &[Context],
    k: usize,
    actor: Option<&SkillModel>,
) -> Result<Chunk> {
    let actor_share = config.actor.as_ref().map_or(0.0, |a| a.share);
    let mut c = Chunk::default();
    let lo = k * config.scenes_per_chunk;
    let hi = ((k + 1) * config.scenes_per_chunk).min(config.scenes);
    for s in lo..hi {
        let s = s as u64;
        let mut rng = seeded(scene_seed(config, s));
        let Some((ci, state)) = screened_instance(config, contexts, s, &mut rng, &mut c.counts)
        else {
            c.counts.skipped_scenes += 1;
            continue;
        };
        let call = &contexts[ci].call;
        let mut perm: Vec<usize> = (0..other_rows(&state, call)).collect();
        perm.shuffle(&mut rng);
        let encoded = encode(&state, call, &perm);
        let gaussian = actor.map(|m| m.actor_gaussian(&encoded)).transpose()?;
        let mut successes: Vec<[f64; 4]> = Vec::new();
        for _ in 0..config.actions_per_scene {
            let proposal = if rng.random_range(0.0..1.0) < config.uniform_share {
                Proposal::Uniform
            } else if !successes.is_empty() && rng.random_range(0.0..1.0) < config.local_share {
                Proposal::Local
            } else {
                Proposal::Object
            };
            // Only a config with an actor draws this extra number: without one, the stream (and
            // the data) are those of the rounds before actors existed.
            let from_actor = proposal == Proposal::Object
                && gaussian.is_some()
                && rng.random_range(0.0..1.0) < actor_share;
            let action = if let (true, Some((mean, log_std))) = (from_actor, &gaussian) {
                [0, 1, 2, 3].map(|j| {
                    let eps: f64 =
                        rand_distr::Distribution::sample(&rand_distr::StandardNormal, &mut rng);
                    (f64::from(mean[j]) + f64::from(log_std[j]).exp() * eps).tanh()
                })
            } else if proposal == Proposal::Local {
                perturb(&successes[rng.random_range(0..successes.len())], &mut rng)
            } else {
                propose(&state, call, proposal, &mut rng, &config.table)
            };
            let (code, name) = if from_actor {
                (ACTOR_PROPOSAL_CODE, "actor")
            } else {
                (proposal.code(), proposal.name())
            };
            let r = execute(&state, call, &action, &config.table);
            if r.success {
                successes.push(action);
            }
            c.state.extend_from_slice(&encoded);
            c.next_state
                .extend_from_slice(&encode(&r.state, call, &perm));
            c.action.extend(action.iter().map(|v| *v as f32));
            c.reward.push(if r.success { 1.0 } else { 0.0 });
            c.scene.push(s as i64);
            c.context.push(ci as i32);
            c.proposal.push(code);
            c.counts.tuples += 1;
            c.counts.successes += u64::from(r.success);
            let tally = c.counts.by_proposal.entry(name.to_owned()).or_default();
            tally.tuples += 1;
            tally.successes += u64::from(r.success);
            if let Some(f) = &r.failure {
                *c.counts
                    .failures
                    .entry(format!("{name}/{}", f.kind()))
                    .or_default() += 1;
            }
        }
    }
    Ok(c)
}

fn le_bytes<T: Copy, const N: usize>(v: &[T], f: impl Fn(T) -> [u8; N]) -> Vec<u8> {
    v.iter().flat_map(|x| f(*x)).collect()
}

/// Serialises a chunk to safetensors bytes (metadata: format, skill, chunk index, counts).
///
/// # Panics
/// Never for a chunk made by [`generate_chunk`] (the buffers match their shapes).
pub fn chunk_bytes(chunk: &Chunk, skill: Skill, k: usize) -> Vec<u8> {
    let n = chunk.len();
    let bufs: Vec<(&str, Dtype, Vec<usize>, Vec<u8>)> = vec![
        (
            "action",
            Dtype::F32,
            vec![n, 4],
            le_bytes(&chunk.action, f32::to_le_bytes),
        ),
        (
            "context",
            Dtype::I32,
            vec![n],
            le_bytes(&chunk.context, i32::to_le_bytes),
        ),
        (
            "next_state",
            Dtype::F32,
            vec![n, POLICY_STATE_DIM],
            le_bytes(&chunk.next_state, f32::to_le_bytes),
        ),
        ("proposal", Dtype::U8, vec![n], chunk.proposal.clone()),
        (
            "reward",
            Dtype::F32,
            vec![n],
            le_bytes(&chunk.reward, f32::to_le_bytes),
        ),
        (
            "scene",
            Dtype::I64,
            vec![n],
            le_bytes(&chunk.scene, i64::to_le_bytes),
        ),
        (
            "state",
            Dtype::F32,
            vec![n, POLICY_STATE_DIM],
            le_bytes(&chunk.state, f32::to_le_bytes),
        ),
    ];
    let views: Vec<(&str, TensorView<'_>)> = bufs
        .iter()
        .map(|(name, dt, shape, b)| {
            (
                *name,
                TensorView::new(*dt, shape.clone(), b).expect("shape matches"),
            )
        })
        .collect();
    let mut meta = HashMap::new();
    meta.insert("format".to_owned(), FORMAT.to_owned());
    meta.insert("skill".to_owned(), skill.name().to_owned());
    meta.insert("chunk".to_owned(), k.to_string());
    meta.insert(
        "counts".to_owned(),
        serde_json::to_string(&chunk.counts).expect("plain data"),
    );
    vigil_nn::params::canonical_safetensors(
        safetensors::tensor::serialize(views, Some(meta)).expect("valid tensors"),
    )
}

/// Reads a chunk file, checking its format, skill and shapes.
///
/// # Errors
/// [`SkillError::Io`] / [`SkillError::BadFile`] naming the file and tensor.
pub fn read_chunk(path: &Path, skill: Skill) -> Result<Chunk> {
    let bytes = std::fs::read(path).map_err(|e| SkillError::io(path, e))?;
    parse_chunk(&bytes, path, skill)
}

fn parse_chunk(bytes: &[u8], path: &Path, skill: Skill) -> Result<Chunk> {
    let bad = |field: &str, reason: String| SkillError::bad_file(path, field, reason);
    let (_, header) = SafeTensors::read_metadata(bytes)
        .map_err(|e| bad("header", format!("not a safetensors file: {e}")))?;
    let meta = header.metadata().clone().unwrap_or_default();
    let get = |k: &str| meta.get(k).cloned().unwrap_or_default();
    if get("format") != FORMAT {
        return Err(bad(
            "format",
            format!("`{}`, expected `{FORMAT}`", get("format")),
        ));
    }
    if get("skill") != skill.name() {
        return Err(bad(
            "skill",
            format!("`{}`, expected `{}`", get("skill"), skill.name()),
        ));
    }
    let counts: Counts = serde_json::from_str(&get("counts"))
        .map_err(|e| bad("counts", format!("unreadable: {e}")))?;
    let st = SafeTensors::deserialize(bytes).map_err(|e| bad("tensors", e.to_string()))?;
    let n = counts.tuples as usize;
    let tensor = |name: &str, dtype: Dtype, shape: &[usize]| -> Result<Vec<u8>> {
        let t = st
            .tensor(name)
            .map_err(|_| bad(name, "missing".to_owned()))?;
        if t.dtype() != dtype || t.shape() != shape {
            return Err(bad(
                name,
                format!(
                    "{:?} {:?}, expected {dtype:?} {shape:?}",
                    t.dtype(),
                    t.shape()
                ),
            ));
        }
        Ok(t.data().to_vec())
    };
    let f32s = |b: Vec<u8>| -> Vec<f32> {
        b.chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect()
    };
    Ok(Chunk {
        state: f32s(tensor("state", Dtype::F32, &[n, POLICY_STATE_DIM])?),
        action: f32s(tensor("action", Dtype::F32, &[n, 4])?),
        reward: f32s(tensor("reward", Dtype::F32, &[n])?),
        next_state: f32s(tensor("next_state", Dtype::F32, &[n, POLICY_STATE_DIM])?),
        scene: tensor("scene", Dtype::I64, &[n])?
            .chunks_exact(8)
            .map(|c| i64::from_le_bytes(c.try_into().expect("8 bytes")))
            .collect(),
        context: tensor("context", Dtype::I32, &[n])?
            .chunks_exact(4)
            .map(|c| i32::from_le_bytes(c.try_into().expect("4 bytes")))
            .collect(),
        proposal: tensor("proposal", Dtype::U8, &[n])?,
        counts,
    })
}

pub(crate) fn hex(bytes: &[u8]) -> String {
    use std::fmt::Write as _;
    bytes.iter().fold(String::new(), |mut s, b| {
        let _ = write!(s, "{b:02x}");
        s
    })
}

fn write_json(path: &Path, value: &impl Serialize) -> Result<()> {
    let mut text = serde_json::to_string_pretty(value).expect("plain data");
    text.push('\n');
    vigil_core::fs::write_atomic(path, text.as_bytes()).map_err(|e| SkillError::io(path, e))
}

/// Reads and checks `config.json`.
///
/// # Errors
/// [`SkillError::Io`] / [`SkillError::BadFile`].
pub fn read_config(dir: &Path) -> Result<DatasetConfig> {
    let path = dir.join("config.json");
    let text = std::fs::read_to_string(&path).map_err(|e| SkillError::io(&path, e))?;
    let c: DatasetConfig = serde_json::from_str(&text)
        .map_err(|e| SkillError::bad_file(&path, "config", e.to_string()))?;
    if c.format != FORMAT {
        return Err(SkillError::bad_file(
            &path,
            "format",
            format!("`{}`, expected `{FORMAT}`", c.format),
        ));
    }
    Ok(c)
}

/// The first field where two JSON values differ, with both values.
pub(crate) fn first_difference(
    a: &serde_json::Value,
    b: &serde_json::Value,
    at: &str,
) -> Option<(String, String, String)> {
    match (a, b) {
        (serde_json::Value::Object(x), serde_json::Value::Object(y)) => {
            for (k, va) in x {
                let field = if at.is_empty() {
                    k.clone()
                } else {
                    format!("{at}.{k}")
                };
                match y.get(k) {
                    Some(vb) => {
                        if let Some(d) = first_difference(va, vb, &field) {
                            return Some(d);
                        }
                    }
                    None => return Some((field, va.to_string(), "(absent)".into())),
                }
            }
            None
        }
        _ if a != b => Some((at.to_owned(), a.to_string(), b.to_string())),
        _ => None,
    }
}

/// Writes `config.json` for a new directory, or checks that an existing one matches (`resume`).
fn prepare(dir: &Path, wanted: &DatasetConfig, resume: bool) -> Result<()> {
    let path = dir.join("config.json");
    if path.exists() {
        if !resume {
            return Err(SkillError::InvalidConfig {
                field: "out",
                value: dir.display().to_string(),
                reason: "exists already: pass --resume to continue it, or choose a new directory"
                    .into(),
            });
        }
        let existing = read_config(dir)?;
        if existing != *wanted {
            let a = serde_json::to_value(&existing).expect("plain data");
            let b = serde_json::to_value(wanted).expect("plain data");
            let (field, e, r) =
                first_difference(&a, &b, "").unwrap_or(("config".into(), "?".into(), "?".into()));
            return Err(SkillError::ConfigMismatch {
                path,
                field,
                existing: e,
                requested: r,
            });
        }
        return Ok(());
    }
    std::fs::create_dir_all(dir.join("chunks")).map_err(|e| SkillError::io(dir, e))?;
    write_json(&path, wanted)
}

/// Whether chunk `k` exists and reads back (a corrupted one is regenerated).
fn chunk_done(dir: &Path, k: usize, skill: Skill) -> bool {
    read_chunk(&chunk_path(dir, k), skill).is_ok()
}

/// Writes `summary.json` when every chunk exists; returns it.
///
/// # Errors
/// A chunk that exists but cannot be read.
pub fn summarise(dir: &Path) -> Result<Option<Summary>> {
    let cfg = read_config(dir)?;
    let n = cfg.config.chunks();
    if (0..n).any(|k| !chunk_path(dir, k).exists()) {
        return Ok(None);
    }
    let mut counts = Counts::default();
    let mut hashes = Vec::with_capacity(n);
    let mut all = Sha256::new();
    for k in 0..n {
        let path = chunk_path(dir, k);
        let bytes = std::fs::read(&path).map_err(|e| SkillError::io(&path, e))?;
        let chunk = parse_chunk(&bytes, &path, cfg.config.skill)?;
        counts.add(&chunk.counts);
        let h = Sha256::digest(&bytes);
        all.update(h);
        hashes.push(hex(&h));
    }
    let summary = Summary {
        format: FORMAT.to_owned(),
        skill: cfg.config.skill,
        chunks: n,
        success_share: counts.success_share(),
        counts,
        data_sha256: hex(&all.finalize()),
        chunk_sha256: hashes,
    };
    write_json(&dir.join("summary.json"), &summary)?;
    Ok(Some(summary))
}

/// Generates (this shard of) a skill's dataset into `dir`, in parallel over chunks on the rayon pool.
///
/// # Errors
/// An invalid config or shard, an existing directory without `resume` or made with another config, a
/// failing context, or a write error.
pub fn generate(config: &GenerateConfig, dir: &Path, options: RunOptions) -> Result<RunReport> {
    config.validate()?;
    let (i, n) = options.shard;
    if n == 0 || i >= n {
        return Err(SkillError::InvalidConfig {
            field: "shard",
            value: format!("{i}/{n}"),
            reason: "i/n with 0 <= i < n".into(),
        });
    }
    let contexts = skill_contexts(config.skill, &config.sampler, &config.table)?;
    let wanted = DatasetConfig {
        format: FORMAT.to_owned(),
        config: config.clone(),
        contexts: contexts.clone(),
    };
    // The actor first: wrong weights are refused before anything is written.
    let actor = load_actor(config)?;
    prepare(dir, &wanted, options.resume)?;
    let start = Instant::now();
    let mine: Vec<usize> = (0..config.chunks()).filter(|k| k % n == i).collect();
    let todo: Vec<usize> = mine
        .iter()
        .copied()
        .filter(|k| !chunk_done(dir, *k, config.skill))
        .collect();
    let tuples: Vec<Result<u64>> = todo
        .par_iter()
        .map(|&k| {
            let chunk = generate_chunk(config, &contexts, k, actor.as_ref())?;
            let path = chunk_path(dir, k);
            vigil_core::fs::write_atomic(&path, &chunk_bytes(&chunk, config.skill, k))
                .map_err(|e| SkillError::io(&path, e))?;
            Ok(chunk.counts.tuples)
        })
        .collect();
    let mut written = 0;
    for t in tuples {
        written += t?;
    }
    let seconds = start.elapsed().as_secs_f64();
    let report = RunReport {
        chunks_written: todo.len(),
        chunks_skipped: mine.len() - todo.len(),
        tuples: written,
        seconds,
        tuples_per_sec: written as f64 / seconds.max(1e-9),
        summary: summarise(dir)?,
    };
    append_run_log(dir, options, &report)?;
    Ok(report)
}

fn append_run_log(dir: &Path, options: RunOptions, report: &RunReport) -> Result<()> {
    use std::io::Write as _;
    let path = dir.join("runs.jsonl");
    let line = serde_json::json!({
        "shard": format!("{}/{}", options.shard.0, options.shard.1),
        "chunks_written": report.chunks_written,
        "chunks_skipped": report.chunks_skipped,
        "tuples": report.tuples,
        "seconds": report.seconds,
        "tuples_per_sec": report.tuples_per_sec,
        "threads": rayon::current_num_threads(),
    });
    let mut f = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(&path)
        .map_err(|e| SkillError::io(&path, e))?;
    writeln!(f, "{line}").map_err(|e| SkillError::io(&path, e))
}

/// Joins shard directories into `out` (made with the same config): copies their chunks, then writes
/// the summary when every chunk is there.
///
/// # Errors
/// Differing configs, unreadable chunks, write errors.
pub fn merge(out: &Path, inputs: &[PathBuf]) -> Result<Option<Summary>> {
    let Some(first) = inputs.first() else {
        return Err(SkillError::InvalidConfig {
            field: "inputs",
            value: "[]".into(),
            reason: "at least one shard directory".into(),
        });
    };
    let cfg = read_config(first)?;
    prepare(out, &cfg, true)?;
    for dir in inputs {
        let c = read_config(dir)?;
        if c != cfg {
            let a = serde_json::to_value(&cfg).expect("plain data");
            let b = serde_json::to_value(&c).expect("plain data");
            let (field, e, r) =
                first_difference(&a, &b, "").unwrap_or(("config".into(), "?".into(), "?".into()));
            return Err(SkillError::ConfigMismatch {
                path: dir.join("config.json"),
                field,
                existing: e,
                requested: r,
            });
        }
        for k in 0..cfg.config.chunks() {
            let src = chunk_path(dir, k);
            if !src.exists() || chunk_path(out, k).exists() {
                continue;
            }
            let bytes = std::fs::read(&src).map_err(|e| SkillError::io(&src, e))?;
            parse_chunk(&bytes, &src, cfg.config.skill)?;
            let dst = chunk_path(out, k);
            vigil_core::fs::write_atomic(&dst, &bytes).map_err(|e| SkillError::io(&dst, e))?;
        }
    }
    summarise(out)
}
