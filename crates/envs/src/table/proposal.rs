//! Action proposals for skill-learning data: where to look in a primitive's 4-D action space.
//!
//! Uniform actions succeed rarely in the table domain (pull and push about 1-3 %, pick a few per cent),
//! so the skills' training data mixes uniform actions with *object-relative* proposals that look where a
//! success is geometrically possible. A proposal only chooses which actions are tried: every label stays
//! the simulator's, and the generator records which proposal drew each action.
//!
//! - [`Proposal::Uniform`]: uniform over `[-1, 1]^4`.
//! - [`Proposal::Object`], per primitive:
//!   - pick: uniform over the object's [`grasp_core`] (the inner 80 % of the graspable actions);
//!   - place: the object's centre over the part of the target that is in the workspace (the rack: its
//!     inner 70 %), away from the other objects on it (the centre at least the held object's half
//!     diagonal from their footprints), 0-1.5 cm above the target, any yaw;
//!   - pull / push: uniform actions filtered by a kinematic sketch of the motion ([`tool_sketch`]): the
//!     gripper's waypoints must be within reach, the hook must come down on nothing, meet the target on
//!     its way (a pull: with its head first), move it by more than the required progress plus
//!     [`TOOL_MARGIN_M`], leave it that far inside the workspace (pull) or under the rack (push), and
//!     sweep past the other objects. At most [`TOOL_DRAWS`] draws; a uniform one when none passes.
//! - [`Proposal::Local`]: a small Gaussian step ([`perturb`]) from an action that already succeeded in
//!   the same scene (the generator's choice; successes cluster, so their neighbourhood is where the
//!   boundary between success and failure is).

use rand::Rng;
use serde::{Deserialize, Serialize};

use super::held::{grasp_core, sample_in_boxes};
use super::predicates::{WORKSPACE_MAX_RADIUS, WORKSPACE_MIN_X};
use super::primitive::tool_hook_poses;
use super::state::{ObjectKind, ObjectState, TableState, rect_distance};
use super::{Primitive, TableConfig};

/// Filtered draws of a tool proposal before it gives up and keeps the last one.
pub const TOOL_DRAWS: usize = 300;

/// Points along the motion at which the tool sketch checks contact and clearance.
const SAMPLES: usize = 20;

/// Margin of the tool sketch's predictions, metres: the predicted progress must exceed the required one
/// by it, and a pulled box must end this far inside the workspace.
pub const TOOL_MARGIN_M: f64 = 0.04;

/// Which proposal drew an action (stored with each training tuple as its `u8` code).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Proposal {
    /// Uniform over `[-1, 1]^4` (code 0).
    Uniform,
    /// The primitive's object-relative proposal (code 1).
    Object,
    /// A Gaussian perturbation of an earlier successful action in the same scene (code 2; see
    /// [`perturb`]).
    Local,
}

impl Proposal {
    /// The code stored in datasets.
    pub fn code(self) -> u8 {
        match self {
            Self::Uniform => 0,
            Self::Object => 1,
            Self::Local => 2,
        }
    }

    /// The name used in tallies and reports (`uniform`, `object`, `local`).
    pub fn name(self) -> &'static str {
        match self {
            Self::Uniform => "uniform",
            Self::Object => "object",
            Self::Local => "local",
        }
    }

    /// The proposal of a stored code.
    pub fn from_code(code: u8) -> Option<Self> {
        match code {
            0 => Some(Self::Uniform),
            1 => Some(Self::Object),
            2 => Some(Self::Local),
            _ => None,
        }
    }
}

/// Standard deviation of a [`Proposal::Local`] draw in each normalised action dimension.
pub const LOCAL_SIGMA: f64 = 0.05;

/// A [`Proposal::Local`] draw: `centre` plus independent normal noise of [`LOCAL_SIGMA`] per
/// dimension, clamped to `[-1, 1]`.
pub fn perturb(centre: &[f64; 4], rng: &mut impl Rng) -> [f64; 4] {
    centre.map(|c| {
        let n: f64 = rand_distr::Distribution::sample(&rand_distr::StandardNormal, rng);
        (c + LOCAL_SIGMA * n).clamp(-1.0, 1.0)
    })
}

/// For a pull or push: the first of up to `draws` uniform actions that the [`tool_sketch`] finds
/// plausible (`None`: none was, or `primitive` is not a tool primitive).
pub fn plausible_tool_action(
    state: &TableState,
    primitive: &Primitive,
    draws: usize,
    rng: &mut impl Rng,
    table: &TableConfig,
) -> Option<[f64; 4]> {
    let (Primitive::Pull { obj, .. } | Primitive::Push { obj, .. }) = primitive else {
        return None;
    };
    (0..draws).find_map(|_| {
        let a = [0; 4].map(|_| rng.random_range(-1.0..=1.0));
        tool_sketch(state, primitive, obj, &a, table)
            .is_some_and(|s| s.plausible)
            .then_some(a)
    })
}

/// Draws one normalised action for `primitive` in `state` from `proposal` ([`Proposal::Local`] has
/// no centre here and draws as [`Proposal::Object`]; the generator calls [`perturb`] itself).
pub fn propose(
    state: &TableState,
    primitive: &Primitive,
    proposal: Proposal,
    rng: &mut impl Rng,
    table: &TableConfig,
) -> [f64; 4] {
    let uniform = |rng: &mut dyn rand::RngCore| [0; 4].map(|_| rng.random_range(-1.0..=1.0));
    if proposal == Proposal::Uniform {
        return uniform(rng);
    }
    match primitive {
        Primitive::Pick { obj } => match state.object(obj) {
            Some(o) => sample_in_boxes(&grasp_core(o), rng),
            None => uniform(rng),
        },
        Primitive::Place { obj, target } => propose_place(state, obj, target, rng),
        Primitive::Pull { .. } | Primitive::Push { .. } => {
            plausible_tool_action(state, primitive, TOOL_DRAWS, rng, table)
                .unwrap_or_else(|| uniform(rng))
        }
    }
}

fn propose_place(state: &TableState, obj: &str, target: &str, rng: &mut impl Rng) -> [f64; 4] {
    let (Some(o), Some(t)) = (state.object(obj), state.object(target)) else {
        return [0; 4].map(|_| rng.random_range(-1.0..=1.0));
    };
    let half_diagonal = o.size[0].hypot(o.size[1]) / 2.0;
    let spread = if t.kind == ObjectKind::Table {
        1.0
    } else {
        0.7
    };
    let mut a = [0.0; 4];
    for _ in 0..100 {
        a = [
            rng.random_range(-spread..=spread),
            rng.random_range(-spread..=spread),
            rng.random_range(-1.0..=-0.7),
            rng.random_range(-1.0..=1.0),
        ];
        let (x, y) = if t.kind == ObjectKind::Table {
            (
                0.28 + f64::midpoint(a[0], 1.0) * 0.42,
                -0.45 + f64::midpoint(a[1], 1.0) * 0.9,
            )
        } else {
            let (lo, hi) = t.local_bounds();
            let local = [
                f64::midpoint(lo[0], hi[0]) + a[0] * (hi[0] - lo[0]) / 2.0,
                f64::midpoint(lo[1], hi[1]) + a[1] * (hi[1] - lo[1]) / 2.0,
                0.0,
            ];
            let w = t.pose.transform_point(local);
            (w[0], w[1])
        };
        let margin = half_diagonal + 0.01;
        let in_workspace =
            x >= WORKSPACE_MIN_X + 0.02 && x.hypot(y) < WORKSPACE_MAX_RADIUS - margin;
        let point = point_rect(x, y, margin);
        let clear = state.objects.iter().all(|other| {
            other.name == obj
                || other.name == target
                || other.kind == ObjectKind::Table
                || rect_distance(&point, &other.footprint()) > 0.0
        });
        if in_workspace && clear {
            break;
        }
    }
    a
}

/// A square of half-size `r` around `(x, y)`.
fn point_rect(x: f64, y: f64, r: f64) -> [[f64; 2]; 4] {
    [
        [x - r, y - r],
        [x + r, y - r],
        [x + r, y + r],
        [x - r, y + r],
    ]
}

/// What a kinematic sketch of a pull or push predicts (no simulation: the hook's footprints along the
/// straight motion, the target carried from the first contact on).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ToolSketch {
    /// Fraction of the motion at which the hook first overlaps the target (`None`: never).
    pub contact_at: Option<f64>,
    /// Predicted displacement of the target along the motion, metres.
    pub displacement_m: f64,
    /// Whether every check passed (see the module docs).
    pub plausible: bool,
}

/// The kinematic sketch of a pull / push with a normalised action (`None` for other primitives, unknown
/// objects or when the hook is not in hand).
pub fn tool_sketch(
    state: &TableState,
    primitive: &Primitive,
    target: &str,
    action: &[f64; 4],
    table: &TableConfig,
) -> Option<ToolSketch> {
    let (reach, end) = tool_hook_poses(state, primitive, action, table)?;
    let hook = state.object(state.held()?)?;
    let obj = state.object(target)?;
    let push = matches!(primitive, Primitive::Push { .. });
    let rack = state.objects.iter().find(|o| o.kind == ObjectKind::Rack);
    let hook_at = |t: f64| {
        let mut h = hook.clone();
        h.pose.position =
            [0, 1, 2].map(|k| reach.position[k] + t * (end.position[k] - reach.position[k]));
        h.pose.rotation = reach.rotation;
        h.part_footprints()
    };
    let overlaps = |parts: &[[[f64; 2]; 4]], o: &ObjectState| {
        let fp = o.footprint();
        parts.iter().any(|p| rect_distance(p, &fp) == 0.0)
    };
    let others = || {
        state.objects.iter().filter(move |o| {
            o.name != target && o.kind != ObjectKind::Table && o.kind != ObjectKind::Hook
        })
    };
    // Coming down: on nothing (the rack only matters for a pull: a push reaches in front of it).
    let start = hook_at(0.0);
    let lands_on_something = overlaps(&start, obj)
        || others().any(|o| (o.kind == ObjectKind::Box || !push) && overlaps(&start, o));
    // The gripper's own waypoints must be within the lift radius (the primitive's reach check).
    let grip = state.grasp.as_ref()?.gripper_from_object.inverse();
    let within_reach = [&reach, &end].iter().all(|hook_pose| {
        let g = hook_pose.compose(&grip).position;
        g[0].hypot(g[1]) < WORKSPACE_MAX_RADIUS
    });
    let contact_at = (1..=SAMPLES)
        .map(|i| i as f64 / SAMPLES as f64)
        .find(|t| overlaps(&hook_at(*t), obj));
    // A pull drags the box with the head (the segment across the motion); the first contact by the
    // handle alone pushes the box sideways instead.
    let head_first = push
        || contact_at.is_some_and(|t| {
            let parts = hook_at(t);
            parts.len() < 2 || overlaps(&parts[1..], obj)
        });
    let motion = [
        end.position[0] - reach.position[0],
        end.position[1] - reach.position[1],
    ];
    let length = motion[0].hypot(motion[1]);
    let displacement_m = contact_at.map_or(0.0, |t| (1.0 - t) * length);
    // Where the target would end, carried along the motion.
    let mut moved = obj.clone();
    if length > 0.0 {
        moved.pose.position[0] += motion[0] / length * displacement_m;
        moved.pose.position[1] += motion[1] / length * displacement_m;
    }
    let p = moved.pose.position;
    let ends_well = if push {
        rack.is_some_and(|r| {
            let (lo, hi) = r.local_bounds();
            let local = r.pose.inverse().transform_point(p);
            let half = obj.size[0].max(obj.size[1]) / 2.0;
            local[0] > lo[0] + half
                && local[0] < hi[0] - half
                && local[1] > lo[1] + half
                && local[1] < hi[1] - half
        })
    } else {
        p[0] >= WORKSPACE_MIN_X + TOOL_MARGIN_M
            && p[0].hypot(p[1]) < WORKSPACE_MAX_RADIUS - TOOL_MARGIN_M
    };
    // Sweeping: the hook and the carried target pass the other objects (the rack may be passed under
    // by a push).
    let sweeps_clear = (1..=SAMPLES).all(|i| {
        let t = i as f64 / SAMPLES as f64;
        let parts = hook_at(t);
        let mut carried = obj.clone();
        if let Some(t0) = contact_at.filter(|t0| t > *t0) {
            let d = (t - t0) * length;
            carried.pose.position[0] += motion[0] / length.max(1e-9) * d;
            carried.pose.position[1] += motion[1] / length.max(1e-9) * d;
        }
        let carried_fp = [carried.footprint()];
        others()
            .filter(|o| o.kind == ObjectKind::Box || !push)
            .all(|o| !overlaps(&parts, o) && !overlaps(&carried_fp, o))
    });
    let plausible = within_reach
        && !lands_on_something
        && contact_at.is_some()
        && head_first
        && displacement_m > table.min_progress_m + TOOL_MARGIN_M
        && ends_well
        && sweeps_clear;
    Some(ToolSketch {
        contact_at,
        displacement_m,
        plausible,
    })
}
