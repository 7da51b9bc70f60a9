//! The table domain of STAP and Text2Motion on rapier3d.
//!
//! # Brief overview
//! - [`TableState`]: the scene as plain data (objects with kind, pose and size; the gripper's pose; the
//!   grasp). Everything here (predicates, the policy state, the sampler) works on it; the simulator is
//!   built from it for each primitive and hands a new one back.
//! - [`Primitive`] (`pick(obj)`, `place(obj, target)`, `pull(obj, hook)`, `push(obj, hook, rack)`),
//!   executed with a 4-D action in `[-1, 1]` by [`execute`] / [`TableEnv::execute`], giving a
//!   [`PrimitiveResult`]: binary reward, success, a [`Failure`] reason and the new state.
//! - [`predicates`]: `on`, `under`, `inhand`, `inworkspace`, `beyondworkspace`, the zones, `infront`,
//!   `nonblocking`, `free`, `aligned`, and [`predicates::describe`] (the symbolic scene description).
//! - [`policy_state`]: the 8 x 12 = 96-D normalised observation of a skill, arguments first.
//! - [`skill_env::SkillEnv`]: a single-step [`vigil_core::Env`] for learning one skill (sampled scene,
//!   optionally with an object in hand; one action; binary reward).
//!
//! # World
//! The table is a 1.2 x 0.9 x 0.05 slab with its top at z = 0 (x in [-0.3, 0.9], y in [-0.45, 0.45]); the
//! robot base is at the origin, x forward, z up. The rack (0.22 x 0.32, 0.16 tall, top and legs 0.01 thick,
//! 1 kg; frame at its top surface), the L-shaped hook (handle 0.38 along x, head 0.2 along y, radius 0.02,
//! 0.1 kg) and the red / blue / yellow / cyan boxes (0.1 kg) are dynamic rigid bodies with gravity and
//! contacts.
//!
//! # The robot: a simplification
//! There is **no arm and no inverse kinematics**. The robot is a free-floating kinematic parallel gripper
//! (a palm and two fingers, 0.1 m apart) that follows straight-line waypoint segments: it appears at the
//! pre-pose (z = 0.4, above every object, so that move is not simulated), descends, acts, and rises to
//! the post-pose (z = 0.4). Every waypoint must lie within the maximum lift radius (`|xy| < 0.70`);
//! objects must be in the workspace (`x >= 0.40`, `|xy| < 0.70`) to be picked and placement points must
//! be in it. Grasping attaches the object rigidly (it becomes kinematic and follows the gripper); a grasp
//! succeeds when the grasp point lies on the object and the object's width across the fingers is at most
//! the opening. The gripper does not collide with the table.
//!
//! # Primitives (action `[a0, a1, a2, a3]` in `[-1, 1]`, mapped linearly)
//! - `pick(obj)`: grasp offset `(x +-0.2, y +-0.1, z +-0.05)` in the object's (yaw) frame and gripper yaw
//!   `theta in [-pi/4, 3pi/4]` relative to the object. Needs an empty hand and `obj` in the workspace.
//!   Success: the object is held (no collision).
//! - `place(obj, target)` (target: table or rack): the object's centre goes to `(x, y)` spread over the
//!   target's footprint (table: x in [0.28, 0.7], y in [-0.45, 0.45]), its bottom `z in [0, 0.1]` above
//!   the target's top, gripper yaw `theta in [-pi/4, 3pi/4]` relative to the target. The point must be in
//!   the workspace. Fails when the object falls more than 0.05 m after release; success needs it upright
//!   and `on(obj, target)`.
//! - `pull(obj, hook)` (hook in hand): about the ray `u` from the base to `obj`, the gripper goes to
//!   `obj + r_reach u + y n` (`r_reach in [-0.2, 0]`, `y +-0.05`, `n` the ray's normal) with yaw
//!   `atan2(u) + theta` (`theta +-pi/2`), lowered until the hook's frame is at z = 0.03, then moves by
//!   `r_pull in [-0.4, -0.1]` along `u` (towards the base), then rises. Needs `x(obj) >= 0`. Success:
//!   `obj` upright, in the workspace, and its distance to the base dropped by more than
//!   [`TableConfig::min_progress_m`].
//! - `push(obj, hook, rack)`: as pull with `r_reach in [-0.4, -0.2]` and `r_push in [0.1, 0.4]` (away
//!   from the base), then back to the reach point (the head would otherwise lift the rack) and up. Success: the distance grew by more than `min_progress_m`, `obj` upright and under the
//!   rack, and the rack did not move.
//! - Any primitive fails when a non-argument object moves `>= 0.05 m` or `>= 5 deg` ([`Failure::Collision`]).
//!   Symbolically invalid calls (unknown object, `pick(table)`, `place` with the object not in hand, pull
//!   without the hook in hand) fail before anything moves and leave the state unchanged.
//!
//! The progress threshold: the reference implementation uses 0.01 m, the thesis 0.05 m. We take **0.05 m**
//! (the thesis): a pull or push that moves a box by only 1-5 cm rarely changes what the next skill can do,
//! and the larger threshold keeps such near-no-ops out of the skills' positive examples. It is
//! [`TableConfig::min_progress_m`] for whoever wants the reference's value.
//!
//! ```
//! use vigil_envs::table::{ObjectState, Primitive, TableConfig, TableEnv, TableState};
//!
//! let state = TableState::new([
//!     ObjectState::named_box("red_box", 0.5, 0.1, 0.0, 0.0).unwrap(),
//!     ObjectState::rack(0.44, -0.33, std::f64::consts::FRAC_PI_2),
//! ]);
//! let mut env = TableEnv::new(TableConfig::default(), state);
//! // Grasp the red box at its centre with the fingers along x.
//! let r = env.execute(&Primitive::parse("pick(red_box)").unwrap(), &[0.0, 0.0, 0.0, -0.5]);
//! assert!(r.success, "{:?}", r.failure);
//! assert_eq!(env.state().held(), Some("red_box"));
//! ```

pub mod bench;
pub mod held;
pub mod oracle;
mod physics;
pub mod predicates;
pub mod primitive;
pub mod proposal;
pub mod render;
pub mod sampler;
pub mod skill_env;
pub mod state;
pub mod tasks;

use serde::{Deserialize, Serialize};

pub use physics::{GRIPPER_OPENING, TablePhysicsConfig};
pub use primitive::{
    ActionBounds, Failure, Primitive, PrimitiveResult, action_bounds, check_action, execute,
    parse_plan,
};
pub use render::render;
pub use state::HOOK_HANDLE_Y;
pub use state::{Grasp, ObjectKind, ObjectState, Pose3, TableState};

use state::{HOOK_HANDLE_LENGTH, HOOK_HEAD_LENGTH};

/// Table-domain settings (serde; documented defaults).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TableConfig {
    /// Rigid-body settings.
    pub physics: TablePhysicsConfig,
    /// A non-argument object that moves at least this far collided (0.05 m).
    pub collision_distance_m: f64,
    /// ... or turns at least this much (5 degrees).
    pub collision_angle_deg: f64,
    /// Upright: `|local z . world z| >= this` (0.99).
    pub upright_min_dot: f64,
    /// Pull / push must change the target's distance to the base by more than this (0.05 m, the thesis;
    /// the reference implementation uses 0.01).
    pub min_progress_m: f64,
    /// Place fails when the object falls more than this after release (0.05 m).
    pub max_drop_m: f64,
    /// Height of the held hook's frame during pull and push (0.03 m).
    pub hook_height_m: f64,
}

impl Default for TableConfig {
    fn default() -> Self {
        Self {
            physics: TablePhysicsConfig::default(),
            collision_distance_m: 0.05,
            collision_angle_deg: 5.0,
            upright_min_dot: 0.99,
            min_progress_m: 0.05,
            max_drop_m: 0.05,
            hook_height_m: 0.03,
        }
    }
}

/// The table environment: a config and the current [`TableState`]. `Clone` copies both (planners simulate
/// from copies); each primitive builds a fresh rapier world from the state, so executions are
/// deterministic functions of `(state, primitive, action, config)`.
#[derive(Debug, Clone)]
pub struct TableEnv {
    config: TableConfig,
    state: TableState,
}

impl TableEnv {
    /// An environment at `state`.
    pub fn new(config: TableConfig, state: TableState) -> Self {
        Self { config, state }
    }

    /// The current scene.
    pub fn state(&self) -> &TableState {
        &self.state
    }

    /// The config.
    pub fn config(&self) -> &TableConfig {
        &self.config
    }

    /// Replaces the scene.
    pub fn set_state(&mut self, state: TableState) {
        self.state = state;
    }

    /// Runs one primitive and moves to the state it leaves (also on failure: a failed primitive may still
    /// have moved things; symbolically invalid calls leave the state unchanged).
    pub fn execute(&mut self, primitive: &Primitive, action: &[f64; 4]) -> PrimitiveResult {
        let result = execute(&self.state, primitive, action, &self.config);
        self.state = result.state.clone();
        result
    }

    /// The 96-D policy state for `primitive` (see [`policy_state`]).
    pub fn policy_state(&self, primitive: &Primitive) -> [f64; POLICY_STATE_DIM] {
        policy_state(&self.state, &primitive.arguments())
    }
}

/// Object rows of the policy state.
pub const POLICY_MAX_OBJECTS: usize = 8;
/// Features per row: x, y, z, axis-angle (3), size (3), hook head length, handle length, handle y.
pub const POLICY_FEATURES: usize = 12;
/// `8 * 12`.
pub const POLICY_STATE_DIM: usize = POLICY_MAX_OBJECTS * POLICY_FEATURES;

/// Per-feature `(low, high)` used to normalise to `[-0.5, 0.5]`.
pub const POLICY_FEATURE_BOUNDS: [(f64, f64); POLICY_FEATURES] = [
    (-0.3, 0.9),
    (-0.5, 0.5),
    (-0.1, 0.5),
    (-std::f64::consts::PI, std::f64::consts::PI),
    (-std::f64::consts::PI, std::f64::consts::PI),
    (-std::f64::consts::PI, std::f64::consts::PI),
    (0.0, 1.2),
    (0.0, 1.2),
    (0.0, 1.2),
    (0.0, 0.5),
    (0.0, 0.5),
    (-1.0, 1.0),
];

/// The policy state: row 0 the end-effector (gripper pose, zero size), then the skill's `arguments` in
/// order (the table's row only when it is an argument), then the other objects in scene order (the table
/// excluded; training shuffles these), then zero rows. Each feature is mapped from
/// [`POLICY_FEATURE_BOUNDS`] to `[-0.5, 0.5]` (clamped); zero rows are 0. Hook rows carry head length
/// 0.2, handle length 0.38 and handle y [`HOOK_HANDLE_Y`] = -1 (the reference's hook parameter, range
/// `[-1, 1]`: the handle at the head's -y end, the head pointing +y from the handle, as ours does);
/// other rows 0 there.
/// Unknown argument names are skipped.
pub fn policy_state(state: &TableState, arguments: &[&str]) -> [f64; POLICY_STATE_DIM] {
    let mut rows: Vec<[f64; POLICY_FEATURES]> = Vec::with_capacity(POLICY_MAX_OBJECTS);
    let pose_row = |p: &Pose3| {
        let aa = p.axis_angle();
        let mut r = [0.0; POLICY_FEATURES];
        r[..3].copy_from_slice(&p.position);
        r[3..6].copy_from_slice(&aa);
        r
    };
    let object_row = |o: &ObjectState| {
        let mut r = pose_row(&o.pose);
        r[6..9].copy_from_slice(&o.size);
        if o.kind == ObjectKind::Hook {
            r[9] = HOOK_HEAD_LENGTH;
            r[10] = HOOK_HANDLE_LENGTH;
            r[11] = HOOK_HANDLE_Y;
        }
        r
    };
    rows.push(pose_row(&state.gripper));
    for a in arguments {
        if let Some(o) = state.object(a) {
            rows.push(object_row(o));
        }
    }
    for o in &state.objects {
        if o.kind != ObjectKind::Table && !arguments.contains(&o.name.as_str()) {
            rows.push(object_row(o));
        }
    }
    let mut out = [0.0; POLICY_STATE_DIM];
    for (i, r) in rows.iter().take(POLICY_MAX_OBJECTS).enumerate() {
        for (j, v) in r.iter().enumerate() {
            let (lo, hi) = POLICY_FEATURE_BOUNDS[j];
            out[i * POLICY_FEATURES + j] = ((v - lo) / (hi - lo) - 0.5).clamp(-0.5, 0.5);
        }
    }
    out
}
