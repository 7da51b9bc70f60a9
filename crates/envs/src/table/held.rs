//! Held states from real picks: the gripper and the object where a simulated Pick leaves them.
//!
//! Place, Pull and Push start with an object in hand. At plan time that object is wherever a real pick
//! put it (any grasp point, any gripper yaw the pick allowed, the gripper above the place it picked from),
//! so their training scenes and evaluation scenes start from the same kind of state: [`sample_held_state`]
//! samples a scene with the object on the table, runs `pick(object)` in simulation with proposed actions
//! until one succeeds, and returns the state the pick left. [`super::skill_env::SkillEnv`] uses it; so
//! will the skills' training-data generator.
//!
//! Pick actions come from a [`PickProposal`]:
//! - [`PickProposal::Uniform`]: uniform over `[-1, 1]^4`. The successful picks are then distributed as
//!   uniform actions conditioned on success (about 1 % of uniform actions grasp the hook, 3 % a box).
//! - [`PickProposal::GraspRegion`] (default): uniform over [`grasp_region`], a union of boxes in action
//!   space that contains every action that can grasp the object (its grasp point must lie on the object
//!   and the fingers must close across it; 1 cm (boxes: 4 cm) and 0.05 rad of slack). Uniform on a superset of the
//!   successful actions, conditioned on success, is the same distribution as the uniform proposal's, at
//!   10-50x fewer tries. (Exact while the descending fingers do not nudge the object by more than the
//!   slack; a test checks that uniform successes fall inside the region.)

use std::f64::consts::{FRAC_PI_2, FRAC_PI_4};

use rand::Rng;
use serde::{Deserialize, Serialize};

use super::physics::{GRIPPER_OPENING, hook_segments};
use super::predicates::holds;
use super::sampler::{SamplerConfig, sample_scene};
use super::state::{HOOK_RADIUS, ObjectKind, ObjectState, TableState};
use super::{Primitive, TableConfig, action_bounds, execute};
use crate::{EnvError, Result};

/// How pick actions are drawn.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PickProposal {
    /// Uniform over `[-1, 1]^4`.
    Uniform,
    /// Uniform over the object's [`grasp_region`] (same distribution of successful picks, fewer tries).
    #[default]
    GraspRegion,
}

/// Held-state settings (serde; documented defaults).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct HeldConfig {
    /// How pick actions are drawn (`grasp_region`).
    pub proposal: PickProposal,
    /// Picks tried in one sampled scene before sampling another (200).
    pub picks_per_scene: usize,
    /// Scenes tried before giving up (16).
    pub scenes: usize,
}

impl Default for HeldConfig {
    fn default() -> Self {
        Self {
            proposal: PickProposal::GraspRegion,
            picks_per_scene: 200,
            scenes: 16,
        }
    }
}

/// A state with an object in hand, from a real pick.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct HeldState {
    /// The scene after the pick: the object in hand, the gripper at the pick's post-pose (z = 0.4 above
    /// the grasp point).
    pub state: TableState,
    /// The pick action that succeeded.
    pub pick_action: [f64; 4],
    /// The seed of the scene it was picked from.
    pub scene_seed: u64,
    /// Picks tried in all (failed ones included).
    pub picks_tried: usize,
}

/// An axis-aligned box in normalised action space.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ActionBox {
    /// Lower corner (each in `[-1, 1]`).
    pub low: [f64; 4],
    /// Upper corner.
    pub high: [f64; 4],
}

impl ActionBox {
    /// Whether `a` lies in the box.
    pub fn contains(&self, a: &[f64; 4]) -> bool {
        (0..4).all(|i| self.low[i] <= a[i] && a[i] <= self.high[i])
    }

    fn volume(&self) -> f64 {
        (0..4)
            .map(|i| (self.high[i] - self.low[i]).max(0.0))
            .product()
    }
}

/// Slack of the grasp region: position (metres) and yaw (radians). A descending finger that lands on a
/// box's edge can shove it a few centimetres under the grasp point, so boxes get more positional slack.
const REGION_SLACK_M: f64 = 0.01;
const BOX_SLACK_M: f64 = 0.04;
const REGION_SLACK_RAD: f64 = 0.05;

/// Disjoint boxes of normalised `pick(object)` actions outside which no pick of the upright `object` can
/// succeed; the whole action space for an object that is not upright or cannot be grasped.
///
/// - A box: the grasp point within the box (plus 4 cm: a finger landing on its edge shoves it) in x,
///   y, z; any yaw (the opening, 0.1 m, exceeds
///   every box's diagonal).
/// - The hook: per segment (handle, head), the grasp point within the segment's capsule (plus slack) and
///   the gripper yaw within the window where the fingers close across it (`|sin(yaw - axis)| <= 0.15`,
///   from the opening and the 0.04 m diameter, plus slack). Within the pick's yaw range
///   `[-pi/4, 3pi/4]` that is yaw near 0 on the handle and near pi/2 on the head.
pub fn grasp_region(object: &ObjectState) -> Vec<ActionBox> {
    grasp_boxes(object, Slack::Superset)
}

/// The *core* of the grasp region: the grasp point within 80 % of the box's half-extents (within 80 %
/// of the hook's radius of its axis) and, on the hook, 80 % of the yaw window without slack. Nearly
/// every pick in it succeeds when nothing is in the way; the object-relative pick proposal draws from
/// it ([`super::proposal`]).
pub fn grasp_core(object: &ObjectState) -> Vec<ActionBox> {
    grasp_boxes(object, Slack::Core)
}

#[derive(Clone, Copy, PartialEq, Eq)]
enum Slack {
    Superset,
    Core,
}

fn grasp_boxes(object: &ObjectState, slack: Slack) -> Vec<ActionBox> {
    let bounds = action_bounds(&Primitive::Pick {
        obj: object.name.clone(),
    });
    let norm = |v: f64, i: usize| {
        (2.0 * (v - bounds.low[i]) / (bounds.high[i] - bounds.low[i]) - 1.0).clamp(-1.0, 1.0)
    };
    let full = ActionBox {
        low: [-1.0; 4],
        high: [1.0; 4],
    };
    if object.upright_dot() < 0.99 {
        return vec![full];
    }
    let s = REGION_SLACK_M;
    let make = |x: [f64; 2], y: [f64; 2], z: [f64; 2], yaw: [f64; 2]| ActionBox {
        low: [norm(x[0], 0), norm(y[0], 1), norm(z[0], 2), norm(yaw[0], 3)],
        high: [norm(x[1], 0), norm(y[1], 1), norm(z[1], 2), norm(yaw[1], 3)],
    };
    match object.kind {
        ObjectKind::Box => {
            let h = object.size.map(|v| match slack {
                Slack::Superset => v / 2.0 + BOX_SLACK_M,
                Slack::Core => 0.8 * v / 2.0,
            });
            vec![make(
                [-h[0], h[0]],
                [-h[1], h[1]],
                [-h[2], h[2]],
                [-FRAC_PI_4, 3.0 * FRAC_PI_4],
            )]
        }
        ObjectKind::Hook => {
            let exact = ((GRIPPER_OPENING - 2.0 * HOOK_RADIUS) / 0.4).asin();
            let (r, half_window) = match slack {
                Slack::Superset => (HOOK_RADIUS + s, exact + REGION_SLACK_RAD),
                Slack::Core => (0.8 * HOOK_RADIUS, 0.8 * exact),
            };
            hook_segments()
                .iter()
                .map(|(a, b)| {
                    let axis = (b[1] - a[1]).atan2(b[0] - a[0]);
                    // The fingers close along the gripper's y: across the segment when the gripper's
                    // yaw is the segment's direction (mod pi). Pick the representative in range.
                    let centre = if axis.abs() < FRAC_PI_4 {
                        0.0
                    } else {
                        FRAC_PI_2
                    };
                    make(
                        [a[0].min(b[0]) - r, a[0].max(b[0]) + r],
                        [a[1].min(b[1]) - r, a[1].max(b[1]) + r],
                        [-r, r],
                        [centre - half_window, centre + half_window],
                    )
                })
                .collect()
        }
        ObjectKind::Table | ObjectKind::Rack => vec![full],
    }
}

/// Draws one normalised action uniformly from the union of disjoint `boxes`.
pub fn sample_in_boxes(boxes: &[ActionBox], rng: &mut impl Rng) -> [f64; 4] {
    let total: f64 = boxes.iter().map(ActionBox::volume).sum();
    let mut pick = rng.random_range(0.0..1.0) * total;
    let chosen = boxes
        .iter()
        .find(|b| {
            pick -= b.volume();
            pick < 0.0
        })
        .or(boxes.last());
    match chosen {
        Some(b) if total > 0.0 => [0, 1, 2, 3].map(|i| {
            if b.high[i] > b.low[i] {
                rng.random_range(b.low[i]..b.high[i])
            } else {
                b.low[i]
            }
        }),
        _ => [0; 4].map(|_| rng.random_range(-1.0..1.0)),
    }
}

/// One pick action for `object` from `proposal`.
pub fn propose_pick(object: &ObjectState, proposal: PickProposal, rng: &mut impl Rng) -> [f64; 4] {
    match proposal {
        PickProposal::Uniform => [0; 4].map(|_| rng.random_range(-1.0..1.0)),
        PickProposal::GraspRegion => sample_in_boxes(&grasp_region(object), rng),
    }
}

/// A successful pick: the state it left and its action.
pub type PickSuccess = (TableState, [f64; 4]);

/// Runs `pick(object)` in `scene` with up to `tries` proposed actions; the first success's state and
/// action, and the number of picks tried.
///
/// # Errors
/// [`EnvError::InvalidSpec`] when `object` is not in the scene.
pub fn pick_in_scene(
    scene: &TableState,
    object: &str,
    proposal: PickProposal,
    tries: usize,
    rng: &mut impl Rng,
    table: &TableConfig,
) -> Result<(Option<PickSuccess>, usize)> {
    let obj = scene.object(object).ok_or_else(|| EnvError::InvalidSpec {
        what: object.to_owned(),
        reason: format!(
            "no such object in the scene (known: {})",
            scene.names().join(", ")
        ),
    })?;
    let pick = Primitive::Pick {
        obj: object.to_owned(),
    };
    for k in 0..tries {
        let action = propose_pick(obj, proposal, rng);
        let r = execute(scene, &pick, &action, table);
        if r.success {
            return Ok((Some((r.state, action)), k + 1));
        }
    }
    Ok((None, tries))
}

fn negated_holds(state: &TableState, literal: &str) -> Result<bool> {
    let t = literal.trim();
    match t.strip_prefix("not ").or_else(|| t.strip_prefix('!')) {
        Some(body) => Ok(!holds(state, body.trim())?),
        None => holds(state, t),
    }
}

fn names_object(literal: &str, object: &str) -> bool {
    literal
        .split(['(', ')', ','])
        .skip(1)
        .any(|a| a.trim().replace(' ', "_") == object)
}

/// A state with `held` in hand from a real pick: samples a scene for `spec` (the propositions about the
/// other objects; those naming `held` are left out) with `held` also on the table, free and in the
/// workspace, picks it in simulation with `config.proposal`, and keeps the first success whose scene
/// still satisfies every proposition of `spec` not naming `held`. Scene `k` (0-based) uses `seed` for
/// `k = 0` and `derive_seed(seed, 1000 + k)` after; the picks of a scene draw from
/// `derive_seed(scene_seed, 7)`. Deterministic in `seed`.
///
/// # Errors
/// [`EnvError::InvalidSpec`] / [`EnvError::Unsatisfiable`] from the sampler (for the first scene);
/// [`EnvError::PickFailed`] when no scene gave a successful pick.
pub fn sample_held_state(
    spec: &[String],
    objects: &[String],
    held: &str,
    seed: u64,
    sampler: &SamplerConfig,
    config: &HeldConfig,
    table: &TableConfig,
) -> Result<HeldState> {
    let mut scene_spec: Vec<String> = spec
        .iter()
        .filter(|l| !names_object(l, held))
        .cloned()
        .collect();
    let kept = scene_spec.clone();
    scene_spec.extend([
        format!("on({held}, table)"),
        format!("inworkspace({held})"),
        format!("free({held})"),
    ]);
    let mut all_objects: Vec<String> = objects.to_vec();
    if !all_objects.iter().any(|o| o == held) {
        all_objects.push(held.to_owned());
    }
    let mut tried = 0;
    for k in 0..config.scenes.max(1) {
        let scene_seed = if k == 0 {
            seed
        } else {
            vigil_core::rng::derive_seed(seed, 1000 + k as u64)
        };
        let scene = match sample_scene(&scene_spec, &all_objects, scene_seed, sampler, table) {
            Ok(s) => s,
            Err(e) if k == 0 => return Err(e),
            Err(_) => continue,
        };
        let mut rng = vigil_core::rng::seeded(vigil_core::rng::derive_seed(scene_seed, 7));
        let (found, n) = pick_in_scene(
            &scene,
            held,
            config.proposal,
            config.picks_per_scene,
            &mut rng,
            table,
        )?;
        tried += n;
        if let Some((state, action)) = found {
            let mut ok = true;
            for l in &kept {
                ok &= negated_holds(&state, l)?;
            }
            if ok {
                return Ok(HeldState {
                    state,
                    pick_action: action,
                    scene_seed,
                    picks_tried: tried,
                });
            }
        }
    }
    Err(EnvError::PickFailed {
        object: held.to_owned(),
        tries: tried,
        seed,
    })
}
