//! The scripted PushT expert: a sampling planner that uses the simulator itself as its model.
//!
//! # Brief overview
//! - [`PushTExpert`] is called once per control step ([`PushTExpert::act`]) with the live [`PushTEnv`]. It
//!   keeps a queue of planned targets; when the queue is empty it plans the next *push primitive* on copies
//!   of the environment (`PushTEnv` is `Clone`: a clone is a full copy of the rapier world) and queues its
//!   actions. It never steps the live environment itself.
//! - [`ExpertConfig`] (serde) holds the planner's knobs and the [`Quality`] tier ([`TierParams`]).
//! - [`run_episode`] resets an environment, rolls the expert out until the episode ends and returns an
//!   [`EpisodeResult`] (actions, states, rewards, coverage, and a [`PrimitiveRecord`] per primitive, which
//!   says among other things which way round the block it went: [`ApproachSide`], [`SideCounts`]).
//!
//! # The algorithm
//! A *push primitive* is: a contact on the T's outline (a point on one of its 8 edges, or one of its 6
//! convex corners with a contact normal inside the corner's normal cone), a push direction (the inward
//! normal rotated by up to [`ExpertConfig::direction_spread_deg`]) and a push length. It runs as:
//! 1. *transit*: step away from the block if touching it, go round the block on a circle of radius
//!    `bounding radius + 15 + clearance` about its centre of gravity, clockwise or counter-clockwise, to the
//!    push line, then along the push line to a pre-contact point 2 px off the block. The polyline is
//!    shortened by string-pulling (a waypoint is skipped whenever the straight segment past it keeps the
//!    agent's disc half the clearance away from the T); when the pre-contact point is in plain view both
//!    ways collapse into one straight, [`ApproachSide::Direct`] path. The target moves along the path at
//!    [`ExpertConfig::transit_step_px`] per step, then waits (at most 10 steps) until the agent is within
//!    3 px of the pre-contact point;
//! 2. *push*: the target moves along the push direction by a fixed step per control step: the current
//!    keypoint error times [`ExpertConfig::push_step_gain`], clamped to
//!    [`ExpertConfig::min_push_step_px`]..=[`ExpertConfig::max_push_step_px`] (6 px far from the goal,
//!    under 1 px in the last few pixels);
//! 3. *retreat*: two steps backing off along the push line. The block is quasi-static (it moves only while
//!    pushed), so once the agent has let go the primitive's outcome is final.
//!
//! The *error* of a block pose is the mean distance between its 9 keypoints and the goal's, in pixels (it
//! combines translation and rotation). A primitive is scored by its *rate of progress*,
//! `(ln(e0 + 0.5) - ln(e1 + 0.5)) / (steps + step_overhead)`: relative progress per step, so that the same
//! trade-off holds 150 px from the goal and 3 px from it, and long productive pushes beat short ones that
//! barely help ([`ExpertConfig::step_overhead`]). A primitive that reaches success (coverage above the env's
//! threshold, where the episode ends) at some step beats every other and is ranked by how soon.
//!
//! Planning one primitive:
//! 1. sample [`ExpertConfig::candidates`] feasible contacts and directions (the agent's disc must fit along
//!    the push line all the way to the contact, and the pre-contact point must lie inside the walls) and
//!    simulate each on a clone of the env: transit by the shorter side, then a long push, recording the
//!    error after every push step, so one rollout scores every push length;
//! 2. re-simulate the [`ExpertConfig::refine_top`] best exactly, with the retreat, at push lengths
//!    `k-2..=k` around each one's best `k`, going round both sides;
//! 3. keep those that lower the error (or succeed) and take the best; if none does, sample again with
//!    twice, then three times as many candidates; if still none does, take the least bad.
//!
//! The queued actions are then replayed open-loop. They are rounded to `f32` (what datasets store), so the
//! `high` tier's live environment ends every primitive exactly where the planner's clone did (a test checks
//! this). If the live block drifts more than [`ExpertConfig::replan_deviation_px`] from the prediction (the
//! env was moved by someone else), or the env's step counter goes back (it was reset), the expert replans at
//! once. Every rollout is cut at the episode's remaining step budget.
//!
//! # Multimodality
//! Transits go round the block clockwise or counter-clockwise (as drawn, `y` pointing down). When the
//! chosen primitive scores within [`ExpertConfig::side_tie_steps`] steps' worth of the same primitive
//! approached from the other side (the contact is roughly opposite the agent), the side is drawn 50/50
//! from the expert's seeded stream ([`PrimitiveRecord::side_drawn`]): the same state then gets
//! demonstrations that go either way, the action multimodality that temporal action-consistency monitors
//! such as STAC must tolerate. Candidates are random too, so nearly equivalent contacts on different faces
//! also alternate between seeds. On `default`, seeds `0..100`, the high tier's 437 primitives went 187
//! clockwise, 164 counter-clockwise and 86 direct; 134 sides were drawn at random.
//!
//! # Quality tiers
//! [`Quality::params`] gives each tier's [`TierParams`]:
//! - `high`: the best plan, executed exactly; replans on drift.
//! - `medium`: Gaussian action noise (2.5 px per axis), a hesitation (hold position 1-3 steps) in 15 % of
//!   primitives, the plan drawn among the top 3, half the candidates, a random candidate executed 5 % of the
//!   time, no replanning mid-primitive.
//! - `low`: more noise (5 px), hesitations in 35 % of primitives (1-5 steps), detours (an extra waypoint
//!   20-80 px out from the path) in 35 %, the plan drawn among the top 6, a quarter of the candidates, and
//!   a random, often poor, candidate executed 30 % of the time.
//!
//! Measured (release, one thread, expert seed 7; `cargo run --release -p vigil-envs --example
//! pusht_expert_eval -- --quality Q --variation V --seeds A..B`):
//!
//! | tier   | variation | seeds  | success | mean max coverage | mean steps | action path | s / episode |
//! |--------|-----------|--------|---------|-------------------|------------|-------------|-------------|
//! | high   | default   | 0..100 | 100 %   | 0.954             | 146        | 1342 px     | 0.57        |
//! | high   | scale-id  | 0..100 | 100 %   | 0.954             | 151        | 1442 px     | 0.64        |
//! | medium | default   | 0..30  | 93 %    | 0.955             | 186        | 2132 px     | 0.45        |
//! | medium | scale-id  | 0..30  | 93 %    | 0.952             | 194        | 2255 px     | 0.47        |
//! | low    | default   | 0..30  | 53 %    | 0.907             | 253        | 3720 px     | 0.39        |
//! | low    | scale-id  | 0..30  | 47 %    | 0.893             | 256        | 3772 px     | 0.38        |
//!
//! (Success is gym-pusht's `coverage > 0.95`; "action path" is the total distance the target moved.)
//!
//! # Determinism
//! All the expert's randomness comes from one `vigil_core::rng::seeded` stream: the same (config, seed) and
//! the same env states give the same actions (no hash maps, no clocks, no threads).
//! [`PushTExpert::reset`] restarts the stream from the expert's seed; [`PushTExpert::begin_episode`] (what
//! [`run_episode`] calls) restarts it from `derive_seed(seed, episode_seed)`, so an episode depends only on
//! (config, expert seed, episode seed), whatever order episodes run in.
//!
//! # Limitations
//! - The expert is *privileged*: it plans with the live env's own physics (shape, mass, friction of the
//!   episode's variation), so it also solves the out-of-distribution variations (100 % of 20 seeds each on
//!   `scale-ood`, `mass-shift` and `friction-shift`). It is a demonstrator, not a baseline policy.
//! - Greedy: one primitive of look-ahead. On the reset distribution this has not mattered (no failure in
//!   the seeds above), but a block jammed in a corner may need a sequence of poor-looking pushes that the
//!   planner cannot see; it then takes the least bad primitive and may run out of steps.
//! - Compute: about 100-300 simulated rollouts (a few thousand control steps) per primitive, ~0.6 s per
//!   episode single-threaded; it grows with [`ExpertConfig::candidates`].
//! - The noisy tiers replan only between primitives, so a slip (the agent sliding off a face under noise)
//!   runs to the end of the primitive; that, the top-k choice and the mistakes are what make them fail.
//! - Hesitations hold the agent's current position, which the planner did not foresee; the rest of the
//!   primitive then runs a little late.

use std::collections::VecDeque;

use rand::{Rng as _, RngCore};
use rand_distr::StandardNormal;
use serde::{Deserialize, Serialize};
use vigil_core::Env as _;
use vigil_core::rng::{derive_seed, seeded};

use super::{AGENT_RADIUS, Pose2, PushTEnv, TShape, WORLD_SIZE};
use crate::{EnvError, Result};

/// Agent-centre limits: the walls' inner faces are at 7 and 504 px (segments at 5 / 506, radius 2).
const AGENT_MIN: f64 = 7.0 + AGENT_RADIUS + 1.0;
const AGENT_MAX: f64 = 504.0 - AGENT_RADIUS - 1.0;
/// Gap between the agent and the block at the pre-contact point, pixels.
const PRE_CONTACT_GAP_PX: f64 = 2.0;
/// The transit waits until the agent is this close to the pre-contact point, pixels.
const ARRIVE_TOLERANCE_PX: f64 = 3.0;
/// At most this many waiting steps at the pre-contact point.
const MAX_ARRIVE_HOLDS: usize = 10;
/// Retreat after a push: steps, and pixels per step.
const RETREAT_STEPS: usize = 2;
const RETREAT_STEP_PX: f64 = 6.0;
/// Floor of the log cost, pixels.
const COST_FLOOR_PX: f64 = 0.5;
/// Score of a candidate that succeeds (plus its length in steps): below any rate-of-progress score.
const SUCCESS_SCORE: f64 = -1.0e4;
/// Offset of the stage-1 score of candidates that lower the cost at no push length.
const NO_IMPROVEMENT_SCORE: f64 = 1.0e4;
/// Sampling rounds before giving up on strict improvement.
const MAX_ROUNDS: usize = 3;

/// How well the expert plays.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Quality {
    /// The best plan, executed exactly.
    #[default]
    High,
    /// Action noise, occasional hesitation, a choice among the top few plans.
    Medium,
    /// More noise and hesitation, detours, a wider choice and occasional mistakes.
    Low,
}

impl Quality {
    /// Every tier, best first.
    pub const ALL: [Self; 3] = [Self::High, Self::Medium, Self::Low];

    /// The command-line name: `high`, `medium` or `low`.
    pub fn name(self) -> &'static str {
        match self {
            Self::High => "high",
            Self::Medium => "medium",
            Self::Low => "low",
        }
    }

    /// Parses a command-line name.
    ///
    /// # Errors
    /// [`EnvError::InvalidConfig`] (field `quality`) for an unknown name.
    pub fn from_name(name: &str) -> Result<Self> {
        Self::ALL
            .into_iter()
            .find(|q| q.name() == name)
            .ok_or_else(|| EnvError::InvalidConfig {
                field: "quality",
                value: name.to_owned(),
                reason: "known tiers: high, medium, low",
            })
    }

    /// The tier's behaviour.
    pub fn params(self) -> TierParams {
        match self {
            Self::High => TierParams {
                action_noise_px: 0.0,
                hesitation_prob: 0.0,
                hesitation_max_steps: 0,
                top_k: 1,
                detour_prob: 0.0,
                mistake_prob: 0.0,
                replan_on_drift: true,
                candidate_fraction: 1.0,
            },
            Self::Medium => TierParams {
                action_noise_px: 2.5,
                hesitation_prob: 0.15,
                hesitation_max_steps: 3,
                top_k: 3,
                detour_prob: 0.0,
                mistake_prob: 0.05,
                replan_on_drift: false,
                candidate_fraction: 0.5,
            },
            Self::Low => TierParams {
                action_noise_px: 5.0,
                hesitation_prob: 0.35,
                hesitation_max_steps: 5,
                top_k: 6,
                detour_prob: 0.35,
                mistake_prob: 0.3,
                replan_on_drift: false,
                candidate_fraction: 0.25,
            },
        }
    }
}

impl std::fmt::Display for Quality {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for Quality {
    type Err = EnvError;
    fn from_str(s: &str) -> Result<Self> {
        Self::from_name(s)
    }
}

/// What a [`Quality`] tier changes.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TierParams {
    /// Standard deviation of the Gaussian noise added to every action, pixels per axis.
    pub action_noise_px: f64,
    /// Probability that a primitive contains a hesitation (the agent holds its position).
    pub hesitation_prob: f64,
    /// A hesitation lasts `1..=hesitation_max_steps` steps.
    pub hesitation_max_steps: usize,
    /// The executed plan is drawn uniformly among the `top_k` best improving plans.
    pub top_k: usize,
    /// Probability that the transit goes through an extra random waypoint.
    pub detour_prob: f64,
    /// Probability that a random sampled candidate (possibly a poor one) is executed instead.
    pub mistake_prob: f64,
    /// Replan as soon as the block drifts from the plan's prediction
    /// ([`ExpertConfig::replan_deviation_px`]); otherwise only between primitives.
    pub replan_on_drift: bool,
    /// Fraction of [`ExpertConfig::candidates`] sampled per planning round: a sloppier search.
    pub candidate_fraction: f64,
}

/// The expert's settings (serde; every field has the default shown).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ExpertConfig {
    /// Quality tier (`high`).
    pub quality: Quality,
    /// Candidate primitives simulated per planning round (96).
    pub candidates: usize,
    /// Candidates re-simulated exactly (push-length and side variants) in the second stage (6).
    pub refine_top: usize,
    /// Speed of the target during transits, pixels per step (24).
    pub transit_step_px: f64,
    /// Largest push speed, pixels per step (6).
    pub max_push_step_px: f64,
    /// Smallest push speed, used near the goal, pixels per step (0.75).
    pub min_push_step_px: f64,
    /// Push speed as a fraction of the current keypoint error (0.08 per step).
    pub push_step_gain: f64,
    /// Clearance between the agent and the block's bounding circle on transits, pixels (12).
    pub clearance_px: f64,
    /// Steps added to a primitive's length when its rate of progress is computed (5): the larger, the more
    /// the planner favours long, productive primitives over short ones that barely help.
    pub step_overhead: f64,
    /// Both sides of the block count as equally good when their scores differ by at most this many steps'
    /// worth; the side is then drawn at random (8).
    pub side_tie_steps: f64,
    /// Fraction of candidates that push on a corner rather than an edge (0.25).
    pub corner_fraction: f64,
    /// Largest angle between the push direction and the inward normal, degrees (40).
    pub direction_spread_deg: f64,
    /// Replan mid-primitive when the live block is this far (mean keypoint distance, pixels) from where the
    /// plan predicted it (10), in the tiers that do ([`TierParams::replan_on_drift`]: `high`). Exact
    /// replays never drift; this catches envs moved by someone else.
    pub replan_deviation_px: f64,
    /// A name for the strategy these settings give (none): no effect on the expert; collections write it
    /// into every episode's metadata as `strategy`, where curation's oracle can rank by it
    /// (`vigil curate score --method oracle --oracle-strategies ..`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub strategy: Option<String>,
}

impl Default for ExpertConfig {
    fn default() -> Self {
        Self {
            quality: Quality::High,
            candidates: 96,
            refine_top: 6,
            transit_step_px: 24.0,
            max_push_step_px: 6.0,
            min_push_step_px: 0.75,
            push_step_gain: 0.08,
            clearance_px: 12.0,
            step_overhead: 5.0,
            side_tie_steps: 8.0,
            corner_fraction: 0.25,
            direction_spread_deg: 40.0,
            replan_deviation_px: 10.0,
            strategy: None,
        }
    }
}

impl ExpertConfig {
    /// The default config at a quality tier.
    pub fn with_quality(quality: Quality) -> Self {
        Self {
            quality,
            ..Self::default()
        }
    }

    /// Checks ranges.
    ///
    /// # Errors
    /// [`EnvError::InvalidConfig`] naming the field and value.
    pub fn validate(&self) -> Result<()> {
        let bad = |field, value: String, reason| {
            Err(EnvError::InvalidConfig {
                field,
                value,
                reason,
            })
        };
        let positive = |v: f64| v.is_finite() && v > 0.0;
        if self.candidates == 0 {
            return bad("candidates", "0".into(), "must be >= 1");
        }
        if self.refine_top == 0 {
            return bad("refine_top", "0".into(), "must be >= 1");
        }
        for (field, v) in [
            ("transit_step_px", self.transit_step_px),
            ("max_push_step_px", self.max_push_step_px),
            ("min_push_step_px", self.min_push_step_px),
            ("push_step_gain", self.push_step_gain),
            ("clearance_px", self.clearance_px),
            ("replan_deviation_px", self.replan_deviation_px),
        ] {
            if !positive(v) {
                return bad(field, v.to_string(), "must be finite and > 0");
            }
        }
        if self.min_push_step_px > self.max_push_step_px {
            return bad(
                "min_push_step_px",
                self.min_push_step_px.to_string(),
                "must be <= max_push_step_px",
            );
        }
        if !(self.step_overhead.is_finite() && self.step_overhead >= 0.0) {
            return bad(
                "step_overhead",
                self.step_overhead.to_string(),
                "must be finite and >= 0",
            );
        }
        if !(self.side_tie_steps.is_finite() && self.side_tie_steps >= 0.0) {
            return bad(
                "side_tie_steps",
                self.side_tie_steps.to_string(),
                "must be finite and >= 0",
            );
        }
        if !(0.0..=1.0).contains(&self.corner_fraction) {
            return bad(
                "corner_fraction",
                self.corner_fraction.to_string(),
                "must be in [0, 1]",
            );
        }
        if !(0.0..90.0).contains(&self.direction_spread_deg) {
            return bad(
                "direction_spread_deg",
                self.direction_spread_deg.to_string(),
                "must be in [0, 90)",
            );
        }
        if let Some(strategy) = self.strategy.as_deref().filter(|s| s.trim().is_empty()) {
            return bad(
                "strategy",
                format!("{strategy:?}"),
                "must name the strategy (or be left out)",
            );
        }
        Ok(())
    }
}

/// How a transit went around the block.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ApproachSide {
    /// A straight path: the pre-contact point was visible from the agent.
    Direct,
    /// Around the block clockwise as drawn (`y` down; the angle `atan2(dy, dx)` about the block increases).
    Clockwise,
    /// Around the block counter-clockwise as drawn.
    CounterClockwise,
}

/// How the executed plan was chosen.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Choice {
    /// The best plan.
    Best,
    /// One of the top-k plans, not the best (medium and low tiers).
    TopK,
    /// The least bad plan: none lowered the cost.
    LeastBad,
    /// A random candidate (low tier's mistakes).
    Mistake,
}

/// One executed push primitive.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PrimitiveRecord {
    /// The episode step at which it was planned.
    pub start_step: usize,
    /// Its planned length, steps (hesitations excluded).
    pub planned_steps: usize,
    /// Which way the transit went around the block.
    pub side: ApproachSide,
    /// Both sides scored within [`ExpertConfig::side_tie_steps`] and the side was drawn at random.
    pub side_drawn: bool,
    /// The contact point in the block frame, pixels.
    pub contact_local: [f64; 2],
    /// The push direction in the block frame (unit).
    pub push_dir_local: [f64; 2],
    /// How far the target moved while pushing, pixels.
    pub push_px: f64,
    /// Keypoint error before, pixels.
    pub cost_before: f64,
    /// Keypoint error the plan predicted after, pixels (`0` when it predicted success).
    pub predicted_cost: f64,
    /// The plan predicted success within it.
    pub predicted_success: bool,
    /// How it was chosen.
    pub choice: Choice,
    /// It went through a random detour waypoint (low tier).
    pub detour: bool,
    /// Hesitation steps inserted (medium and low tiers).
    pub hesitation_steps: usize,
}

/// How many primitives approached from each side.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct SideCounts {
    /// Straight approaches.
    pub direct: usize,
    /// Clockwise transits.
    pub clockwise: usize,
    /// Counter-clockwise transits.
    pub counter_clockwise: usize,
}

impl SideCounts {
    /// Counts the sides of `records`.
    pub fn of(records: &[PrimitiveRecord]) -> Self {
        let mut c = Self::default();
        for r in records {
            match r.side {
                ApproachSide::Direct => c.direct += 1,
                ApproachSide::Clockwise => c.clockwise += 1,
                ApproachSide::CounterClockwise => c.counter_clockwise += 1,
            }
        }
        c
    }
}

impl std::ops::Add for SideCounts {
    type Output = Self;

    fn add(self, other: Self) -> Self {
        Self {
            direct: self.direct + other.direct,
            clockwise: self.clockwise + other.clockwise,
            counter_clockwise: self.counter_clockwise + other.counter_clockwise,
        }
    }
}

/// The scripted expert. `Send`; single-threaded (parallelise over episodes, one expert each).
pub struct PushTExpert {
    config: ExpertConfig,
    tier: TierParams,
    seed: u64,
    rng: Box<dyn RngCore + Send>,
    /// Planned actions, each with the block pose the plan predicts just before it.
    queue: VecDeque<([f64; 2], Pose2)>,
    /// The episode step of the last `act` call (a smaller one means the env was reset under us).
    last_elapsed: Option<usize>,
    /// Queue index before which the pending hesitation is inserted, and its remaining steps.
    hesitation: Option<(usize, usize)>,
    records: Vec<PrimitiveRecord>,
}

impl std::fmt::Debug for PushTExpert {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("PushTExpert")
            .field("config", &self.config)
            .field("seed", &self.seed)
            .field("queued", &self.queue.len())
            .field("primitives", &self.records.len())
            .finish_non_exhaustive()
    }
}

impl PushTExpert {
    /// An expert with its seeded random stream. Out-of-range config values are clamped to something that
    /// runs; call [`ExpertConfig::validate`] first to reject them instead.
    pub fn new(config: ExpertConfig, seed: u64) -> Self {
        let config = sanitize(config);
        Self {
            tier: config.quality.params(),
            config,
            seed,
            rng: Box::new(seeded(seed)),
            queue: VecDeque::new(),
            last_elapsed: None,
            hesitation: None,
            records: Vec::new(),
        }
    }

    /// The (sanitised) config.
    pub fn config(&self) -> &ExpertConfig {
        &self.config
    }

    /// The expert's seed.
    pub fn seed(&self) -> u64 {
        self.seed
    }

    /// Forgets the current plan and the episode's records and restarts the random stream from the seed.
    pub fn reset(&mut self) {
        self.rng = Box::new(seeded(self.seed));
        self.queue.clear();
        self.last_elapsed = None;
        self.hesitation = None;
        self.records.clear();
    }

    /// [`Self::reset`], with the random stream restarted from `derive_seed(seed, episode_seed)` instead: an
    /// episode then depends only on (config, expert seed, episode seed). [`run_episode`] calls this.
    pub fn begin_episode(&mut self, episode_seed: u64) {
        self.reset();
        self.rng = Box::new(seeded(derive_seed(self.seed, episode_seed)));
    }

    /// The primitives executed (or under way) since the last reset.
    pub fn primitives(&self) -> &[PrimitiveRecord] {
        &self.records
    }

    /// How many primitives approached from each side since the last reset.
    pub fn side_counts(&self) -> SideCounts {
        SideCounts::of(&self.records)
    }

    /// The next action, a target position in `[0, 512]^2`, for the live environment's current state.
    /// Plans on clones of `env` when its queue is empty, or when the live block has drifted more than
    /// [`ExpertConfig::replan_deviation_px`] from where the plan predicted it; never steps `env`.
    pub fn act(&mut self, env: &PushTEnv) -> [f64; 2] {
        let elapsed = env.elapsed_steps();
        if self.last_elapsed.is_some_and(|last| elapsed <= last) {
            // The env was reset (or rewound) without `reset`: the queued plan is for another state.
            self.queue.clear();
        }
        self.last_elapsed = Some(elapsed);
        if let Some((_, predicted)) = self.queue.front() {
            let shape = env.variation_params().shape;
            if self.tier.replan_on_drift
                && pose_distance(&shape, predicted, &env.sim_state().block)
                    > self.config.replan_deviation_px
            {
                self.queue.clear();
            }
        }
        if self.queue.is_empty() {
            self.hesitation = None;
            self.plan(env);
        }
        if let Some((at, left)) = self.hesitation
            && self.queue.len() <= at
            && left > 0
        {
            self.hesitation = Some((at, left - 1));
            // Hold position: target the agent's current position.
            return clamp_world(env.sim_state().agent_xy);
        }
        let planned = self
            .queue
            .pop_front()
            .map_or_else(|| env.sim_state().agent_xy, |(a, _)| a);
        let sigma = self.tier.action_noise_px;
        let action = if sigma > 0.0 {
            let nx: f64 = self.rng.sample(StandardNormal);
            let ny: f64 = self.rng.sample(StandardNormal);
            [planned[0] + sigma * nx, planned[1] + sigma * ny]
        } else {
            planned
        };
        clamp_world(action)
    }

    /// Plans one primitive and queues its actions.
    fn plan(&mut self, env: &PushTEnv) {
        let _span = tracing::debug_span!(
            "expert_plan",
            env_step = env.elapsed_steps(),
            quality = self.config.quality.name()
        )
        .entered();
        let ctx = PlanContext::new(env, &self.config);
        let budget = env
            .max_episode_steps()
            .saturating_sub(env.elapsed_steps())
            .max(1);
        let mut pool: Vec<Stage1> = Vec::new();
        let mut options: Vec<Plan> = Vec::new();
        for round in 0..MAX_ROUNDS {
            let per_round =
                (self.config.candidates as f64 * self.tier.candidate_fraction).ceil() as usize;
            let n = per_round.max(4) * (round + 1);
            let stage1 = self.sample_stage1(env, &ctx, n, budget);
            options = refine(env, &ctx, &stage1, self.config.refine_top, budget);
            pool.extend(stage1);
            if options.iter().any(|o| o.improves(ctx.cost_before)) {
                break;
            }
        }
        let mut choice = Choice::Best;
        let mut chosen: Option<Plan> = None;
        let mut side_drawn = false;
        // Low tier's mistakes: a random stage-1 candidate, whatever its score.
        if !pool.is_empty() && self.rng.random_bool(self.tier.mistake_prob.clamp(0.0, 1.0)) {
            let i = self.rng.random_range(0..pool.len());
            let s = &pool[i];
            chosen = Some(exact_plan(
                env,
                &ctx,
                &s.candidate,
                &s.geometry,
                s.side_path(),
                s.best_k,
                budget,
            ));
            choice = Choice::Mistake;
        }
        if chosen.is_none() {
            let mut improving: Vec<Plan> = options
                .iter()
                .filter(|o| o.improves(ctx.cost_before))
                .cloned()
                .collect();
            if improving.is_empty() {
                choice = Choice::LeastBad;
                chosen = options
                    .iter()
                    .min_by(|a, b| a.final_cost.total_cmp(&b.final_cost))
                    .cloned();
            } else {
                improving.sort_by(|a, b| a.score.total_cmp(&b.score));
                let k = self.tier.top_k.clamp(1, improving.len());
                let i = if k > 1 {
                    self.rng.random_range(0..k)
                } else {
                    0
                };
                if i > 0 {
                    choice = Choice::TopK;
                }
                let pick = improving.swap_remove(i);
                let (plan, drawn) = self.pick_side(pick, &options);
                side_drawn = drawn;
                chosen = Some(plan);
            }
        }
        let Some(mut plan) = chosen else {
            // No feasible candidate at all (e.g. the block jammed in a corner): hold position.
            let s = env.sim_state();
            self.queue.push_back((clamp_world(s.agent_xy), s.block));
            return;
        };
        let mut detour = false;
        if self.rng.random_bool(self.tier.detour_prob.clamp(0.0, 1.0)) {
            let path = self.detour_path(&ctx, env.sim_state().agent_xy, &plan);
            let (candidate, geometry) = (plan.candidate, plan.geometry);
            plan = exact_plan(
                env,
                &ctx,
                &candidate,
                &geometry,
                (plan.side, path),
                plan.push_steps,
                budget,
            );
            detour = true;
        }
        let mut hesitation_steps = 0;
        if self.tier.hesitation_max_steps > 0
            && self
                .rng
                .random_bool(self.tier.hesitation_prob.clamp(0.0, 1.0))
        {
            hesitation_steps = self.rng.random_range(1..=self.tier.hesitation_max_steps);
            let at = self.rng.random_range(0..plan.actions.len().max(1));
            // Inserted when `len - at` actions remain in the queue.
            self.hesitation = Some((plan.actions.len().saturating_sub(at), hesitation_steps));
        }
        let c = &plan.candidate;
        self.records.push(PrimitiveRecord {
            start_step: env.elapsed_steps(),
            planned_steps: plan.actions.len(),
            side: plan.side,
            side_drawn,
            contact_local: c.contact,
            push_dir_local: c.dir,
            push_px: plan.push_steps as f64 * ctx.push_step_px,
            cost_before: ctx.cost_before,
            predicted_cost: if plan.success { 0.0 } else { plan.final_cost },
            predicted_success: plan.success,
            choice,
            detour,
            hesitation_steps,
        });
        self.queue.extend(plan.actions.into_iter().zip(plan.poses));
    }

    /// Stage 1: `n` feasible candidates, each simulated once with a long push on its shorter side.
    fn sample_stage1(
        &mut self,
        env: &PushTEnv,
        ctx: &PlanContext,
        n: usize,
        budget: usize,
    ) -> Vec<Stage1> {
        let agent = env.sim_state().agent_xy;
        let mut out = Vec::with_capacity(n);
        let mut tries = 0;
        while out.len() < n && tries < 20 * n {
            tries += 1;
            let Some(candidate) = self.sample_candidate(ctx) else {
                continue;
            };
            let Some(geometry) = ctx.approach(&candidate) else {
                continue;
            };
            let paths = ctx.paths(agent, &geometry);
            let (side, path) = paths.shortest();
            let r = rollout(
                env,
                ctx,
                &RolloutSpec::new(path, &geometry, ctx.push_steps, false),
                budget,
            );
            let (best_k, score) = r.best_prefix(ctx);
            out.push(Stage1 {
                candidate,
                geometry,
                paths,
                first_side: side,
                best_k,
                score,
            });
        }
        out
    }

    /// A random contact and push direction in the block frame.
    fn sample_candidate(&mut self, ctx: &PlanContext) -> Option<Candidate> {
        let geo = &ctx.geo;
        let spread = self.config.direction_spread_deg.to_radians();
        let (contact, normal, delta) =
            if self.rng.random_bool(self.config.corner_fraction) && !geo.corners.is_empty() {
                let c = geo.corners[self.rng.random_range(0..geo.corners.len())];
                let a = c.angle_from + c.sweep * self.rng.random::<f64>();
                let delta = 0.5 * spread * (2.0 * self.rng.random::<f64>() - 1.0);
                (c.p, [a.cos(), a.sin()], delta)
            } else {
                let mut s = self.rng.random::<f64>() * geo.perimeter;
                let mut edge = *geo.edges.first()?;
                for e in &geo.edges {
                    edge = *e;
                    if s <= e.len {
                        break;
                    }
                    s -= e.len;
                }
                let t = (s / edge.len).clamp(0.0, 1.0);
                let p = [
                    edge.a[0] + t * (edge.b[0] - edge.a[0]),
                    edge.a[1] + t * (edge.b[1] - edge.a[1]),
                ];
                let delta = if self.rng.random_bool(0.2) {
                    0.0
                } else {
                    spread * (2.0 * self.rng.random::<f64>() - 1.0)
                };
                (p, edge.normal, delta)
            };
        let (s, c) = delta.sin_cos();
        let inward = [-normal[0], -normal[1]];
        let dir = [c * inward[0] - s * inward[1], s * inward[0] + c * inward[1]];
        Some(Candidate {
            contact,
            normal,
            dir,
        })
    }

    /// The plan's transit with one extra waypoint: a point of it pushed 20-80 px further from the block.
    fn detour_path(&mut self, ctx: &PlanContext, agent: [f64; 2], plan: &Plan) -> Vec<[f64; 2]> {
        let mut path = ctx.paths(agent, &plan.geometry).get(plan.side).to_vec();
        // Never bend the final approach along the push line (the last segment, near point to pre-contact).
        let n = path.len();
        if n < 3 {
            return path;
        }
        let seg = self.rng.random_range(0..n - 2);
        let t = self.rng.random_range(0.2..0.8);
        let (a, b) = (path[seg], path[seg + 1]);
        let p = [a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1])];
        let out = sub(p, ctx.cog_world);
        let len = norm(out).max(1e-9);
        let via = clamp_agent(add_scaled(
            p,
            [out[0] / len, out[1] / len],
            self.rng.random_range(20.0..80.0),
        ));
        path.insert(seg + 1, via);
        path
    }

    /// The multimodal side rule: if the other side of the block scores within the tie band, flip a coin.
    /// Returns the plan and whether the coin was flipped.
    fn pick_side(&mut self, pick: Plan, options: &[Plan]) -> (Plan, bool) {
        if pick.side == ApproachSide::Direct || pick.success {
            return (pick, false);
        }
        // Within `side_tie_steps` steps at the same gain: |score| scales as 1 / (steps + overhead).
        let len = pick.actions.len() as f64 + self.config.step_overhead;
        let band = pick.score.abs() * self.config.side_tie_steps / len.max(1.0);
        let other = options
            .iter()
            .filter(|o| {
                o.id == pick.id
                    && o.push_steps == pick.push_steps
                    && o.side != pick.side
                    && o.side != ApproachSide::Direct
            })
            .min_by(|a, b| a.score.total_cmp(&b.score));
        match other {
            Some(o) if o.improves(pick.cost_before) && (o.score - pick.score).abs() <= band => {
                if self.rng.random_bool(0.5) {
                    (o.clone(), true)
                } else {
                    (pick, true)
                }
            }
            _ => (pick, false),
        }
    }
}

/// Clamps config values into ranges that run.
fn sanitize(mut c: ExpertConfig) -> ExpertConfig {
    let d = ExpertConfig::default();
    let pos = |v: f64, default: f64| if v.is_finite() && v > 0.0 { v } else { default };
    c.candidates = c.candidates.max(1);
    c.refine_top = c.refine_top.max(1);
    c.transit_step_px = pos(c.transit_step_px, d.transit_step_px);
    c.max_push_step_px = pos(c.max_push_step_px, d.max_push_step_px);
    c.min_push_step_px = pos(c.min_push_step_px, d.min_push_step_px).min(c.max_push_step_px);
    c.push_step_gain = pos(c.push_step_gain, d.push_step_gain);
    c.clearance_px = pos(c.clearance_px, d.clearance_px);
    c.replan_deviation_px = pos(c.replan_deviation_px, d.replan_deviation_px);
    if !(c.step_overhead.is_finite() && c.step_overhead >= 0.0) {
        c.step_overhead = d.step_overhead;
    }
    if !(c.side_tie_steps.is_finite() && c.side_tie_steps >= 0.0) {
        c.side_tie_steps = d.side_tie_steps;
    }
    c.corner_fraction = if c.corner_fraction.is_finite() {
        c.corner_fraction.clamp(0.0, 1.0)
    } else {
        d.corner_fraction
    };
    c.direction_spread_deg = if c.direction_spread_deg.is_finite() {
        c.direction_spread_deg.clamp(0.0, 89.0)
    } else {
        d.direction_spread_deg
    };
    c
}

/// Mean distance between the keypoints of a T at two poses, pixels.
fn pose_distance(shape: &TShape, a: &Pose2, b: &Pose2) -> f64 {
    let k = shape.local_keypoints();
    k.iter()
        .map(|p| dist(a.transform_point(*p), b.transform_point(*p)))
        .sum::<f64>()
        / k.len() as f64
}

/// Clamps a target into the world and rounds it to the nearest `f32`, so that an action stored as `f32` (as
/// datasets store them) replays exactly what the planner simulated.
fn clamp_world(p: [f64; 2]) -> [f64; 2] {
    let f = |v: f64| {
        let v = if v.is_finite() {
            v.clamp(0.0, WORLD_SIZE)
        } else {
            WORLD_SIZE / 2.0
        };
        f64::from(v as f32)
    };
    [f(p[0]), f(p[1])]
}

fn clamp_agent(p: [f64; 2]) -> [f64; 2] {
    [
        p[0].clamp(AGENT_MIN, AGENT_MAX),
        p[1].clamp(AGENT_MIN, AGENT_MAX),
    ]
}

fn sub(a: [f64; 2], b: [f64; 2]) -> [f64; 2] {
    [a[0] - b[0], a[1] - b[1]]
}

fn add_scaled(a: [f64; 2], d: [f64; 2], s: f64) -> [f64; 2] {
    [a[0] + s * d[0], a[1] + s * d[1]]
}

fn norm(a: [f64; 2]) -> f64 {
    a[0].hypot(a[1])
}

fn dist(a: [f64; 2], b: [f64; 2]) -> f64 {
    norm(sub(a, b))
}

fn wrap_angle(a: f64) -> f64 {
    let t = std::f64::consts::TAU;
    let w = a.rem_euclid(t);
    if w > std::f64::consts::PI { w - t } else { w }
}

/// One edge of the T's outline (block frame).
#[derive(Debug, Clone, Copy)]
struct Edge {
    a: [f64; 2],
    b: [f64; 2],
    normal: [f64; 2],
    len: f64,
}

/// A convex corner and its normal cone (from `angle_from`, sweeping `sweep` radians).
#[derive(Debug, Clone, Copy)]
struct Corner {
    p: [f64; 2],
    angle_from: f64,
    sweep: f64,
}

/// The T in its block frame, for contact sampling and clearance checks.
#[derive(Debug, Clone)]
struct Geometry {
    /// The two rectangles as `[x0, y0, x1, y1]`.
    rects: [[f64; 4]; 2],
    edges: Vec<Edge>,
    corners: Vec<Corner>,
    perimeter: f64,
    cog: [f64; 2],
    safe_radius: f64,
}

impl Geometry {
    fn new(shape: &TShape, clearance_px: f64) -> Self {
        let [bar, stem] = shape.local_rects();
        let rect = |r: [[f64; 2]; 4]| {
            [
                r[0][0].min(r[2][0]),
                r[0][1].min(r[2][1]),
                r[0][0].max(r[2][0]),
                r[0][1].max(r[2][1]),
            ]
        };
        let rects = [rect(bar), rect(stem)];
        // The outline, going round: bar top, bar right end, bar underside right, stem right, stem end, stem
        // left, bar underside left, bar left end.
        let outline = [
            bar[0], bar[1], bar[2], stem[1], stem[2], stem[3], stem[0], bar[3],
        ];
        let mut geo = Self {
            rects,
            edges: Vec::with_capacity(8),
            corners: Vec::with_capacity(6),
            perimeter: 0.0,
            cog: shape.local_center_of_gravity(),
            safe_radius: shape.bounding_radius() + AGENT_RADIUS + clearance_px,
        };
        let n = outline.len();
        for i in 0..n {
            let (a, b) = (outline[i], outline[(i + 1) % n]);
            let e = sub(b, a);
            let len = norm(e);
            if len <= 1e-9 {
                continue;
            }
            let mut normal = [e[1] / len, -e[0] / len];
            let mid = [f64::midpoint(a[0], b[0]), f64::midpoint(a[1], b[1])];
            if geo.distance(add_scaled(mid, normal, 0.5)) <= 0.0 {
                normal = [-normal[0], -normal[1]];
            }
            geo.edges.push(Edge { a, b, normal, len });
            geo.perimeter += len;
        }
        // Convex corners turn the same way as the outline (the sign of its area); the two notch corners turn
        // the other way.
        let area: f64 = (0..n)
            .map(|i| {
                let (a, b) = (outline[i], outline[(i + 1) % n]);
                a[0] * b[1] - b[0] * a[1]
            })
            .sum();
        let m = geo.edges.len();
        for i in 0..m {
            let prev = geo.edges[(i + m - 1) % m];
            let next = geo.edges[i];
            let (ep, en) = (sub(prev.b, prev.a), sub(next.b, next.a));
            let cross = ep[0] * en[1] - ep[1] * en[0];
            if cross * area <= 0.0 {
                continue;
            }
            let from = prev.normal[1].atan2(prev.normal[0]);
            let to = next.normal[1].atan2(next.normal[0]);
            geo.corners.push(Corner {
                p: next.a,
                angle_from: from,
                sweep: wrap_angle(to - from),
            });
        }
        geo
    }

    /// Distance from a block-frame point to the T (0 inside).
    fn distance(&self, p: [f64; 2]) -> f64 {
        self.rects
            .iter()
            .map(|r| {
                let dx = (r[0] - p[0]).max(0.0).max(p[0] - r[2]);
                let dy = (r[1] - p[1]).max(0.0).max(p[1] - r[3]);
                dx.hypot(dy)
            })
            .fold(f64::INFINITY, f64::min)
    }

    /// The closest point of the T to a block-frame point.
    fn closest_point(&self, p: [f64; 2]) -> [f64; 2] {
        let mut best = p;
        let mut best_d = f64::INFINITY;
        for r in &self.rects {
            let q = [p[0].clamp(r[0], r[2]), p[1].clamp(r[1], r[3])];
            let d = dist(p, q);
            if d < best_d {
                best_d = d;
                best = q;
            }
        }
        best
    }
}

/// A contact and push direction, block frame.
#[derive(Debug, Clone, Copy)]
struct Candidate {
    contact: [f64; 2],
    normal: [f64; 2],
    dir: [f64; 2],
}

/// Where a candidate's approach ends, world frame.
#[derive(Debug, Clone, Copy)]
struct ApproachGeometry {
    /// The agent's centre 2 px off the block, on the push line.
    pre: [f64; 2],
    /// A point on the push line with transit clearance (the last string-pulled waypoint).
    near: [f64; 2],
    /// Where the push line leaves the safe circle.
    far: [f64; 2],
    /// Push direction, world frame.
    dir: [f64; 2],
}

/// The two ways round (one when they coincide).
#[derive(Debug, Clone)]
struct Paths {
    clockwise: Vec<[f64; 2]>,
    counter: Option<Vec<[f64; 2]>>,
}

impl Paths {
    fn side_of_first(&self) -> ApproachSide {
        if self.counter.is_some() {
            ApproachSide::Clockwise
        } else {
            ApproachSide::Direct
        }
    }

    /// The shorter side and its path.
    fn shortest(&self) -> (ApproachSide, &[[f64; 2]]) {
        match &self.counter {
            Some(ccw) if path_length(ccw) < path_length(&self.clockwise) => {
                (ApproachSide::CounterClockwise, ccw)
            }
            _ => (self.side_of_first(), &self.clockwise),
        }
    }

    fn get(&self, side: ApproachSide) -> &[[f64; 2]] {
        match (side, &self.counter) {
            (ApproachSide::CounterClockwise, Some(ccw)) => ccw,
            _ => &self.clockwise,
        }
    }

    fn sides(&self) -> Vec<ApproachSide> {
        if self.counter.is_some() {
            vec![ApproachSide::Clockwise, ApproachSide::CounterClockwise]
        } else {
            vec![ApproachSide::Direct]
        }
    }
}

fn path_length(p: &[[f64; 2]]) -> f64 {
    p.windows(2).map(|w| dist(w[0], w[1])).sum()
}

/// Everything one planning call shares.
struct PlanContext {
    geo: Geometry,
    pose: Pose2,
    cog_world: [f64; 2],
    local_keypoints: [[f64; 2]; 9],
    goal_keypoints: [[f64; 2]; 9],
    success_coverage: f64,
    cost_before: f64,
    push_step_px: f64,
    push_steps: usize,
    transit_step_px: f64,
    step_overhead: f64,
    shortcut_margin: f64,
}

impl PlanContext {
    fn new(env: &PushTEnv, config: &ExpertConfig) -> Self {
        let shape = env.variation_params().shape;
        let geo = Geometry::new(&shape, config.clearance_px);
        let pose = env.sim_state().block;
        let local_keypoints = shape.local_keypoints();
        let goal = env.variation_params().goal;
        let goal_keypoints = local_keypoints.map(|k| goal.transform_point(k));
        let mut ctx = Self {
            cog_world: pose.transform_point(geo.cog),
            geo,
            pose,
            local_keypoints,
            goal_keypoints,
            success_coverage: env.config().success_coverage,
            cost_before: 0.0,
            push_step_px: 1.0,
            push_steps: 1,
            transit_step_px: config.transit_step_px,
            step_overhead: config.step_overhead,
            shortcut_margin: 0.5 * config.clearance_px,
        };
        ctx.cost_before = ctx.cost(&pose);
        ctx.push_step_px = (config.push_step_gain * ctx.cost_before)
            .clamp(config.min_push_step_px, config.max_push_step_px);
        let max_push_px = (2.5 * ctx.cost_before + 10.0).clamp(8.0, 160.0);
        ctx.push_steps = ((max_push_px / ctx.push_step_px).ceil() as usize).clamp(2, 40);
        ctx
    }

    /// Mean keypoint distance to the goal, pixels.
    fn cost(&self, pose: &Pose2) -> f64 {
        let sum: f64 = self
            .local_keypoints
            .iter()
            .zip(&self.goal_keypoints)
            .map(|(k, g)| dist(pose.transform_point(*k), *g))
            .sum();
        sum / self.local_keypoints.len() as f64
    }

    /// Minus the rate of progress: the drop of `ln(cost + 0.5)` per step (negative is better).
    fn score(&self, cost: f64, steps: usize) -> f64 {
        let gain = (self.cost_before + COST_FLOOR_PX).ln() - (cost + COST_FLOOR_PX).ln();
        -gain / (steps as f64 + self.step_overhead).max(1.0)
    }

    fn local(&self, w: [f64; 2]) -> [f64; 2] {
        self.pose.inverse_transform_point(w)
    }

    fn world(&self, l: [f64; 2]) -> [f64; 2] {
        self.pose.transform_point(l)
    }

    fn rotate(&self, d: [f64; 2]) -> [f64; 2] {
        let (s, c) = self.pose.angle_rad.sin_cos();
        [c * d[0] - s * d[1], s * d[0] + c * d[1]]
    }

    /// The push line of a candidate, if the agent's disc can come along it to the contact.
    fn approach(&self, cand: &Candidate) -> Option<ApproachGeometry> {
        let r = AGENT_RADIUS;
        let q0 = add_scaled(cand.contact, cand.normal, r);
        let cos = -(cand.dir[0] * cand.normal[0] + cand.dir[1] * cand.normal[1]);
        if cos < 0.2 {
            return None;
        }
        let s_pre = PRE_CONTACT_GAP_PX / cos;
        let at = |s: f64| add_scaled(q0, cand.dir, -s);
        let mut s = s_pre;
        let mut s_near = None;
        let s_far;
        loop {
            let p = at(s);
            if self.geo.distance(p) < r + 0.5 * PRE_CONTACT_GAP_PX {
                return None;
            }
            if s_near.is_none() && self.geo.distance(p) >= r + self.shortcut_margin {
                s_near = Some(s);
            }
            if s_near.is_some() && dist(p, self.geo.cog) >= self.geo.safe_radius {
                s_far = s;
                break;
            }
            s += 2.0;
            if s > 400.0 {
                return None;
            }
        }
        let pre = self.world(at(s_pre));
        if !(AGENT_MIN..=AGENT_MAX).contains(&pre[0]) || !(AGENT_MIN..=AGENT_MAX).contains(&pre[1])
        {
            return None;
        }
        Some(ApproachGeometry {
            pre,
            near: self.world(at(s_near.unwrap_or(s_pre))),
            far: clamp_agent(self.world(at(s_far))),
            dir: self.rotate(cand.dir),
        })
    }

    /// Whether the agent's disc moving along the world segment `a -> b` stays `margin` clear of the T.
    fn clear(&self, a: [f64; 2], b: [f64; 2], margin: f64) -> bool {
        let (la, lb) = (self.local(a), self.local(b));
        let n = (dist(la, lb) / 2.0).ceil().max(1.0) as usize;
        (0..=n).all(|i| {
            let t = i as f64 / n as f64;
            let p = [la[0] + t * (lb[0] - la[0]), la[1] + t * (lb[1] - la[1])];
            self.geo.distance(p) >= AGENT_RADIUS + margin
        })
    }

    /// Both transits from `agent` to a candidate's pre-contact point.
    fn paths(&self, agent: [f64; 2], g: &ApproachGeometry) -> Paths {
        let (start, prefix) = self.retreat(agent);
        let cw = self.arc_path(start, g, 1.0);
        let ccw = self.arc_path(start, g, -1.0);
        let finish = |mut body: Vec<[f64; 2]>| {
            let mut p = prefix.clone();
            p.append(&mut body);
            p.push(g.pre);
            p
        };
        if cw == ccw {
            Paths {
                clockwise: finish(cw),
                counter: None,
            }
        } else {
            Paths {
                clockwise: finish(cw),
                counter: Some(finish(ccw)),
            }
        }
    }

    /// The agent's start and, if it touches the block, a first waypoint stepping away from it.
    fn retreat(&self, agent: [f64; 2]) -> ([f64; 2], Vec<[f64; 2]>) {
        let la = self.local(agent);
        let d = self.geo.distance(la);
        let want = AGENT_RADIUS + self.shortcut_margin + 1.0;
        if d >= want {
            return (agent, vec![agent]);
        }
        let q = self.geo.closest_point(la);
        let away = sub(la, q);
        let n = norm(away);
        let away = if n > 1e-6 {
            [away[0] / n, away[1] / n]
        } else {
            sub(la, self.geo.cog)
        };
        let n2 = norm(away).max(1e-9);
        let moved = add_scaled(la, [away[0] / n2, away[1] / n2], want - d);
        let p = clamp_agent(self.world(moved));
        (p, vec![agent, p])
    }

    /// The string-pulled path from `start` (clear of the block) round the safe circle in direction `sign`
    /// (+1: angle increasing) to the push line's near point (the pre-contact point excluded).
    fn arc_path(&self, start: [f64; 2], g: &ApproachGeometry, sign: f64) -> Vec<[f64; 2]> {
        let c = self.cog_world;
        let rs = self.geo.safe_radius;
        let mut raw = vec![start];
        let v = sub(start, c);
        let out = if norm(v) < rs {
            let n = norm(v).max(1e-9);
            add_scaled(c, [v[0] / n, v[1] / n], rs)
        } else {
            start
        };
        raw.push(clamp_agent(out));
        let a0 = (out[1] - c[1]).atan2(out[0] - c[0]);
        let a1 = (g.far[1] - c[1]).atan2(g.far[0] - c[0]);
        let mut sweep = wrap_angle(a1 - a0);
        if sign > 0.0 && sweep < 0.0 {
            sweep += std::f64::consts::TAU;
        } else if sign < 0.0 && sweep > 0.0 {
            sweep -= std::f64::consts::TAU;
        }
        let pieces = (sweep.abs() / 15f64.to_radians()).ceil().max(1.0) as usize;
        for i in 1..pieces {
            let a = a0 + sweep * i as f64 / pieces as f64;
            raw.push(clamp_agent([c[0] + rs * a.cos(), c[1] + rs * a.sin()]));
        }
        raw.push(g.far);
        raw.push(g.near);
        // String-pulling: from each kept point, jump to the farthest point reachable in a straight line.
        let mut kept = vec![raw[0]];
        let mut i = 0;
        let last = raw.len() - 1;
        while i < last {
            let mut j = last;
            while j > i + 1 && !self.clear(raw[i], raw[j], self.shortcut_margin) {
                j -= 1;
            }
            kept.push(raw[j]);
            i = j;
        }
        kept.remove(0);
        kept
    }
}

/// What a rollout runs.
struct RolloutSpec<'a> {
    path: &'a [[f64; 2]],
    pre: [f64; 2],
    dir: [f64; 2],
    push_steps: usize,
    retreat: bool,
}

impl<'a> RolloutSpec<'a> {
    fn new(path: &'a [[f64; 2]], g: &ApproachGeometry, push_steps: usize, retreat: bool) -> Self {
        Self {
            path,
            pre: g.pre,
            dir: g.dir,
            push_steps,
            retreat,
        }
    }
}

/// What a rollout did.
struct Rollout {
    actions: Vec<[f64; 2]>,
    /// The block pose before each action.
    poses: Vec<Pose2>,
    transit_steps: usize,
    /// Cost after each push step.
    prefix_costs: Vec<f64>,
    /// Number of actions up to and including the step that reached success.
    success_len: Option<usize>,
    final_cost: f64,
}

impl Rollout {
    /// The best push length (1-based) by score, and its score, from the prefix costs.
    fn best_prefix(&self, ctx: &PlanContext) -> (usize, f64) {
        if let Some(n) = self.success_len {
            return (self.prefix_costs.len().max(1), SUCCESS_SCORE + n as f64);
        }
        // Only push lengths that lower the cost compete; without one, rank by the lowest cost reached (a
        // large offset keeps those behind every improving candidate).
        let mut best = (1, f64::INFINITY);
        let mut least = (1, f64::INFINITY);
        for (i, &c) in self.prefix_costs.iter().enumerate() {
            if c < ctx.cost_before {
                let s = ctx.score(c, self.transit_steps + i + 1 + RETREAT_STEPS);
                if s < best.1 {
                    best = (i + 1, s);
                }
            }
            if c < least.1 {
                least = (i + 1, c);
            }
        }
        if best.1.is_finite() {
            best
        } else {
            (least.0, NO_IMPROVEMENT_SCORE + least.1)
        }
    }
}

/// A clone of the env that records what it is sent.
struct Recorder {
    sim: PushTEnv,
    actions: Vec<[f64; 2]>,
    /// The block pose before each action.
    poses: Vec<Pose2>,
    success_coverage: f64,
}

impl Recorder {
    /// Runs one action; true when it reached success.
    fn run(&mut self, target: [f64; 2]) -> bool {
        let t = clamp_world(target);
        self.poses.push(self.sim.sim_state().block);
        self.actions.push(t);
        self.sim.simulate(t) > self.success_coverage
    }

    fn len(&self) -> usize {
        self.actions.len()
    }

    fn finish(
        self,
        ctx: &PlanContext,
        transit_steps: usize,
        prefix_costs: Vec<f64>,
        success: bool,
    ) -> Rollout {
        let n = self.actions.len();
        Rollout {
            final_cost: ctx.cost(&self.sim.sim_state().block),
            actions: self.actions,
            poses: self.poses,
            transit_steps,
            prefix_costs,
            success_len: success.then_some(n),
        }
    }
}

/// The point at arc length `u` along a polyline with cumulative lengths `cum`.
fn point_along(path: &[[f64; 2]], cum: &[f64], u: f64) -> [f64; 2] {
    for i in 1..cum.len().min(path.len()) {
        if u <= cum[i] {
            let seg = cum[i] - cum[i - 1];
            let t = if seg > 1e-9 {
                (u - cum[i - 1]) / seg
            } else {
                1.0
            };
            let (a, b) = (path[i - 1], path[i]);
            return [a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1])];
        }
    }
    path.last().copied().unwrap_or([WORLD_SIZE / 2.0; 2])
}

/// Simulates a primitive on a clone of `env`: transit along the path, wait at the pre-contact point, push,
/// and (when asked) retreat; at most `budget` steps.
fn rollout(env: &PushTEnv, ctx: &PlanContext, spec: &RolloutSpec<'_>, budget: usize) -> Rollout {
    let mut rec = Recorder {
        sim: env.clone(),
        actions: Vec::with_capacity(64),
        poses: Vec::with_capacity(64),
        success_coverage: ctx.success_coverage,
    };
    let mut prefix_costs = Vec::with_capacity(spec.push_steps);
    // Transit.
    let mut cum = Vec::with_capacity(spec.path.len());
    let mut total = 0.0;
    cum.push(0.0);
    for w in spec.path.windows(2) {
        total += dist(w[0], w[1]);
        cum.push(total);
    }
    let mut u = 0.0;
    let mut holds = 0;
    while rec.len() < budget {
        let target = if u < total {
            u = (u + ctx.transit_step_px).min(total);
            point_along(spec.path, &cum, u)
        } else {
            let agent = rec.sim.sim_state().agent_xy;
            if dist(agent, spec.pre) <= ARRIVE_TOLERANCE_PX || holds >= MAX_ARRIVE_HOLDS {
                break;
            }
            holds += 1;
            spec.pre
        };
        if rec.run(target) {
            let n = rec.len();
            return rec.finish(ctx, n, prefix_costs, true);
        }
    }
    let transit_steps = rec.len();
    // Push.
    let mut last = spec.pre;
    for k in 1..=spec.push_steps {
        if rec.len() >= budget {
            break;
        }
        last = add_scaled(spec.pre, spec.dir, k as f64 * ctx.push_step_px);
        if rec.run(last) {
            prefix_costs.push(0.0);
            return rec.finish(ctx, transit_steps, prefix_costs, true);
        }
        prefix_costs.push(ctx.cost(&rec.sim.sim_state().block));
    }
    // Retreat.
    if spec.retreat {
        for r in 1..=RETREAT_STEPS {
            if rec.len() >= budget {
                break;
            }
            if rec.run(add_scaled(last, spec.dir, -(r as f64) * RETREAT_STEP_PX)) {
                return rec.finish(ctx, transit_steps, prefix_costs, true);
            }
        }
    }
    rec.finish(ctx, transit_steps, prefix_costs, false)
}

/// A stage-1 candidate.
struct Stage1 {
    candidate: Candidate,
    geometry: ApproachGeometry,
    paths: Paths,
    first_side: ApproachSide,
    best_k: usize,
    score: f64,
}

impl Stage1 {
    fn side_path(&self) -> (ApproachSide, Vec<[f64; 2]>) {
        (self.first_side, self.paths.get(self.first_side).to_vec())
    }
}

/// An exactly simulated plan.
#[derive(Debug, Clone)]
struct Plan {
    /// Index of its candidate in the refined list (side variants share it).
    id: usize,
    candidate: Candidate,
    geometry: ApproachGeometry,
    side: ApproachSide,
    push_steps: usize,
    actions: Vec<[f64; 2]>,
    poses: Vec<Pose2>,
    final_cost: f64,
    cost_before: f64,
    success: bool,
    score: f64,
}

impl Plan {
    fn improves(&self, cost_before: f64) -> bool {
        self.success || self.final_cost < cost_before - 1e-6
    }
}

fn exact_plan(
    env: &PushTEnv,
    ctx: &PlanContext,
    candidate: &Candidate,
    geometry: &ApproachGeometry,
    (side, path): (ApproachSide, Vec<[f64; 2]>),
    push_steps: usize,
    budget: usize,
) -> Plan {
    let geometry = *geometry;
    let r = rollout(
        env,
        ctx,
        &RolloutSpec::new(&path, &geometry, push_steps, true),
        budget,
    );
    let success = r.success_len.is_some();
    let score = if let Some(n) = r.success_len {
        SUCCESS_SCORE + n as f64
    } else {
        ctx.score(r.final_cost, r.actions.len())
    };
    Plan {
        id: usize::MAX,
        candidate: *candidate,
        geometry,
        side,
        push_steps,
        actions: r.actions,
        poses: r.poses,
        final_cost: r.final_cost,
        cost_before: ctx.cost_before,
        success,
        score,
    }
}

/// Stage 2: the best stage-1 candidates, re-simulated exactly around their best push length, both sides.
fn refine(
    env: &PushTEnv,
    ctx: &PlanContext,
    stage1: &[Stage1],
    top: usize,
    budget: usize,
) -> Vec<Plan> {
    let mut order: Vec<usize> = (0..stage1.len()).collect();
    order.sort_by(|&a, &b| stage1[a].score.total_cmp(&stage1[b].score).then(a.cmp(&b)));
    let mut out = Vec::new();
    for (id, &i) in order.iter().take(top).enumerate() {
        let s = &stage1[i];
        let ks: Vec<usize> = (s.best_k.saturating_sub(2).max(1)..=s.best_k).collect();
        for side in s.paths.sides() {
            for &k in &ks {
                let mut o = exact_plan(
                    env,
                    ctx,
                    &s.candidate,
                    &s.geometry,
                    (side, s.paths.get(side).to_vec()),
                    k,
                    budget,
                );
                o.id = id;
                out.push(o);
            }
        }
    }
    out
}

/// One rolled-out episode.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpisodeResult {
    /// The reset seed.
    pub seed: u64,
    /// Coverage went above the env's success threshold.
    pub success: bool,
    /// Largest coverage over the episode's steps.
    pub max_coverage: f64,
    /// Coverage after the last step.
    pub final_coverage: f64,
    /// Steps taken.
    pub steps: usize,
    /// The action of each step.
    pub actions: Vec<[f64; 2]>,
    /// The state (`[agent_x, agent_y, block_x, block_y, block_angle]`) each action was taken in.
    pub states: Vec<[f64; 5]>,
    /// The reward of each step.
    pub rewards: Vec<f64>,
    /// The coverage after each step.
    pub coverages: Vec<f64>,
    /// The primitives the expert executed.
    pub primitives: Vec<PrimitiveRecord>,
}

impl EpisodeResult {
    /// Total distance the agent's target moved over the episode, pixels (a path-quality measure).
    pub fn action_path_length(&self) -> f64 {
        self.actions.windows(2).map(|w| dist(w[0], w[1])).sum()
    }

    /// Sides of the episode's primitives.
    pub fn side_counts(&self) -> SideCounts {
        SideCounts::of(&self.primitives)
    }
}

/// Resets `env` with `seed`, starts the expert's episode ([`PushTExpert::begin_episode`]) and rolls out until
/// the episode terminates or is truncated.
pub fn run_episode(env: &mut PushTEnv, expert: &mut PushTExpert, seed: u64) -> EpisodeResult {
    let mut obs = env.reset(seed);
    expert.begin_episode(seed);
    let limit = env.max_episode_steps();
    let mut result = EpisodeResult {
        seed,
        success: false,
        max_coverage: env.coverage(),
        final_coverage: env.coverage(),
        steps: 0,
        actions: Vec::with_capacity(limit),
        states: Vec::with_capacity(limit),
        rewards: Vec::with_capacity(limit),
        coverages: Vec::with_capacity(limit),
        primitives: Vec::new(),
    };
    for _ in 0..limit {
        let action = expert.act(env);
        let state = obs.state;
        let Ok(step) = env.step(&action) else { break };
        result.actions.push(action);
        result.states.push(state);
        result.rewards.push(step.reward);
        result.coverages.push(step.info.coverage);
        result.max_coverage = result.max_coverage.max(step.info.coverage);
        result.final_coverage = step.info.coverage;
        result.success |= step.info.success;
        result.steps += 1;
        let done = step.done();
        obs = step.obs;
        if done {
            break;
        }
    }
    result.primitives = expert.primitives().to_vec();
    result
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::pusht::PushTConfig;

    #[test]
    fn outline_has_eight_edges_and_six_convex_corners() {
        let geo = Geometry::new(&TShape::default(), 12.0);
        assert_eq!(geo.edges.len(), 8);
        assert!((geo.perimeter - 480.0).abs() < 1e-9);
        assert_eq!(geo.corners.len(), 6);
        // The notch corners (+-15, 30) are concave: no contact there.
        assert!(
            geo.corners
                .iter()
                .all(|c| (c.p[1] - 30.0).abs() > 1e-9 || c.p[0].abs() > 15.0)
        );
        for e in &geo.edges {
            let mid = [f64::midpoint(e.a[0], e.b[0]), f64::midpoint(e.a[1], e.b[1])];
            assert!(geo.distance(add_scaled(mid, e.normal, 1.0)) > 0.99, "{e:?}");
            assert_eq!(geo.distance(add_scaled(mid, e.normal, -1.0)), 0.0, "{e:?}");
        }
        for c in &geo.corners {
            assert!(
                (c.sweep.abs() - std::f64::consts::FRAC_PI_2).abs() < 1e-9,
                "{c:?}"
            );
        }
    }

    #[test]
    fn push_lines_blocked_by_the_stem_are_rejected() {
        let mut env = PushTEnv::new(PushTConfig::default());
        env.reset_to_state([100.0, 100.0, 256.0, 256.0, 0.0], false, 0)
            .unwrap();
        let ctx = PlanContext::new(&env, &ExpertConfig::default());
        let up = |x: f64| Candidate {
            contact: [x, 30.0],
            normal: [0.0, 1.0],
            dir: [0.0, -1.0],
        };
        // Under the bar, 5 px from the stem: the agent's disc (r = 15) cannot get there.
        assert!(ctx.approach(&up(-20.0)).is_none());
        // 30 px from the stem it can; the pre-contact point is 2 px below the bar's underside.
        let g = ctx.approach(&up(-45.0)).unwrap();
        assert!((g.pre[0] - (256.0 - 45.0)).abs() < 1e-9);
        assert!((g.pre[1] - (256.0 + 30.0 + AGENT_RADIUS + PRE_CONTACT_GAP_PX)).abs() < 1e-9);
        assert_eq!(g.dir, [0.0, -1.0]);
    }

    #[test]
    fn cost_is_zero_at_the_goal_and_pose_distance_is_a_metric() {
        use crate::pusht::GOAL_POSE;
        let mut env = PushTEnv::new(PushTConfig::default());
        env.reset(0);
        let ctx = PlanContext::new(&env, &ExpertConfig::default());
        assert!(ctx.cost(&GOAL_POSE) < 1e-9);
        let shifted = Pose2::new(GOAL_POSE.x + 3.0, GOAL_POSE.y + 4.0, GOAL_POSE.angle_rad);
        assert!((ctx.cost(&shifted) - 5.0).abs() < 1e-9);
        let t = TShape::default();
        assert!((pose_distance(&t, &GOAL_POSE, &shifted) - 5.0).abs() < 1e-9);
        assert_eq!(pose_distance(&t, &shifted, &shifted), 0.0);
    }

    #[test]
    fn actions_are_clamped_and_f32_exact() {
        let a = clamp_world([-3.0, 600.123_456_789]);
        assert_eq!(a, [0.0, 512.0]);
        let b = clamp_world([100.123_456_789, f64::NAN]);
        assert_eq!(b[0], f64::from(b[0] as f32));
        assert_eq!(b[1], 256.0);
    }

    #[test]
    fn the_expert_is_send() {
        fn send<T: Send>() {}
        send::<PushTExpert>();
    }
}
