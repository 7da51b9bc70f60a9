//! The four primitives (Pick, Place, Pull, Push): parsing, the action mappings, execution on the simulator,
//! and the reference success rules.

use std::f64::consts::{FRAC_PI_2, FRAC_PI_4};
use std::fmt;

use serde::{Deserialize, Serialize};

use super::TableConfig;
use super::physics::{GRIPPER_OPENING, Physics, hook_segments};
use super::predicates::{
    WORKSPACE_MAX_RADIUS, inworkspace, on, parse_proposition, under, xy_in_workspace,
};
use super::state::{HOOK_RADIUS, ObjectKind, ObjectState, PRE_POSE_Z, Pose3, TableState};
use crate::{EnvError, Result};

/// A primitive call with its arguments (object names).
#[derive(Debug, Clone, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(tag = "primitive", rename_all = "snake_case")]
pub enum Primitive {
    /// `pick(obj)`.
    Pick {
        /// The object to grasp.
        obj: String,
    },
    /// `place(obj, target)`.
    Place {
        /// The held object.
        obj: String,
        /// Where to put it (the table or the rack).
        target: String,
    },
    /// `pull(obj, hook)`.
    Pull {
        /// The box to pull towards the base.
        obj: String,
        /// The held hook.
        hook: String,
    },
    /// `push(obj, hook, rack)`.
    Push {
        /// The box to push away from the base (under the rack).
        obj: String,
        /// The held hook.
        hook: String,
        /// The rack.
        rack: String,
    },
}

impl Primitive {
    /// Parses `pick(hook)`, `place(red_box, rack)`, `pull(blue_box, hook)`, `push(cyan_box, hook, rack)`
    /// (spaces inside names become `_`, so `red box` is `red_box`).
    ///
    /// # Errors
    /// [`EnvError::InvalidSpec`] for malformed text, an unknown primitive or a wrong number of arguments.
    pub fn parse(text: &str) -> Result<Self> {
        let (name, args) = parse_proposition(text)?;
        let bad = |reason: &str| EnvError::InvalidSpec {
            what: text.trim().to_owned(),
            reason: reason.to_owned(),
        };
        let mut a = args.into_iter();
        let mut next = || a.next();
        let p = match name.as_str() {
            "pick" => Self::Pick {
                obj: next().ok_or_else(|| bad("pick takes 1 argument"))?,
            },
            "place" => Self::Place {
                obj: next().ok_or_else(|| bad("place takes 2 arguments"))?,
                target: next().ok_or_else(|| bad("place takes 2 arguments"))?,
            },
            "pull" => Self::Pull {
                obj: next().ok_or_else(|| bad("pull takes 2 arguments"))?,
                hook: next().ok_or_else(|| bad("pull takes 2 arguments"))?,
            },
            "push" => Self::Push {
                obj: next().ok_or_else(|| bad("push takes 3 arguments"))?,
                hook: next().ok_or_else(|| bad("push takes 3 arguments"))?,
                rack: next().ok_or_else(|| bad("push takes 3 arguments"))?,
            },
            other => {
                return Err(bad(&format!(
                    "unknown primitive `{other}` (known: pick, place, pull, push)"
                )));
            }
        };
        if next().is_some() {
            return Err(bad("too many arguments"));
        }
        Ok(p)
    }

    /// The primitive's name (`pick`, `place`, `pull`, `push`).
    pub fn name(&self) -> &'static str {
        match self {
            Self::Pick { .. } => "pick",
            Self::Place { .. } => "place",
            Self::Pull { .. } => "pull",
            Self::Push { .. } => "push",
        }
    }

    /// The arguments in order.
    pub fn arguments(&self) -> Vec<&str> {
        match self {
            Self::Pick { obj } => vec![obj],
            Self::Place { obj, target } => vec![obj, target],
            Self::Pull { obj, hook } => vec![obj, hook],
            Self::Push { obj, hook, rack } => vec![obj, hook, rack],
        }
    }
}

impl fmt::Display for Primitive {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}({})", self.name(), self.arguments().join(", "))
    }
}

/// Parses a plan: primitives separated by spaces, commas or semicolons, e.g.
/// `"pick(hook) pull(blue_box, hook)"`.
///
/// # Errors
/// [`EnvError::InvalidSpec`] naming the first malformed step.
pub fn parse_plan(text: &str) -> Result<Vec<Primitive>> {
    let mut out = Vec::new();
    let mut rest = text.trim();
    while !rest.is_empty() {
        rest = rest.trim_start_matches(|c: char| c.is_whitespace() || c == ',' || c == ';');
        if rest.is_empty() {
            break;
        }
        let end = rest.find(')').ok_or_else(|| EnvError::InvalidSpec {
            what: text.to_owned(),
            reason: format!("step `{rest}` has no closing `)`"),
        })?;
        out.push(Primitive::parse(&rest[..=end])?);
        rest = &rest[end + 1..];
    }
    Ok(out)
}

/// Why a primitive failed. Symbolically invalid calls fail before anything moves.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, thiserror::Error)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum Failure {
    /// An argument names no object of the scene.
    #[error("unknown object `{name}`")]
    UnknownObject {
        /// The name given.
        name: String,
    },
    /// An argument is of the wrong kind (e.g. `pick(table)`, `pull(red_box, rack)`).
    #[error("`{argument}` cannot be used here: {reason}")]
    InvalidArgument {
        /// The argument.
        argument: String,
        /// What the primitive needs.
        reason: String,
    },
    /// The gripper already holds something (pick).
    #[error("the gripper already holds `{held}`")]
    HandOccupied {
        /// What it holds.
        held: String,
    },
    /// The primitive needs `object` in hand and the gripper holds something else or nothing.
    #[error("`{object}` is not in hand (holding: {held:?})")]
    NotInHand {
        /// The object that should be held.
        object: String,
        /// What is held instead.
        held: Option<String>,
    },
    /// The action has a non-finite value.
    #[error("action {action:?} has a non-finite value")]
    InvalidAction {
        /// The action as given.
        action: Vec<f64>,
    },
    /// The object (pick) or the placement point (place) is outside the workspace, or a gripper waypoint is
    /// beyond the maximum lift radius.
    #[error("`{object}` at ({:.3}, {:.3}) is out of reach", xy[0], xy[1])]
    OutOfReach {
        /// The object concerned.
        object: String,
        /// The offending point.
        xy: [f64; 2],
    },
    /// The pull target lies behind the base (`x < 0`).
    #[error("`{object}` is behind the base (x = {x:.3})")]
    BehindBase {
        /// The target.
        object: String,
        /// Its x.
        x: f64,
    },
    /// The grasp point is not on the object, or the object is too wide for the gripper at that yaw.
    #[error("grasp missed `{object}`: {reason}")]
    GraspMissed {
        /// The object.
        object: String,
        /// Why.
        reason: String,
    },
    /// A non-argument object moved (>= 0.05 m or >= 5 degrees).
    #[error("collision: `{object}` moved {moved_m:.3} m / {rotated_deg:.1} deg")]
    Collision {
        /// The object that moved.
        object: String,
        /// How far.
        moved_m: f64,
        /// How much it turned.
        rotated_deg: f64,
    },
    /// The rack (an argument of push) moved.
    #[error("the rack moved {moved_m:.3} m / {rotated_deg:.1} deg")]
    RackMoved {
        /// How far.
        moved_m: f64,
        /// How much it turned.
        rotated_deg: f64,
    },
    /// The placed object fell more than the allowed height after release.
    #[error("`{object}` dropped {drop_m:.3} m")]
    Dropped {
        /// The object.
        object: String,
        /// How far it fell.
        drop_m: f64,
    },
    /// The object is not upright (`|axis . z| < 0.99`).
    #[error("`{object}` is not upright (|axis . z| = {dot:.3})")]
    NotUpright {
        /// The object.
        object: String,
        /// `|local z . world z|`.
        dot: f64,
    },
    /// After place, `on(obj, target)` does not hold.
    #[error("`{object}` is not on `{target}`")]
    NotOnTarget {
        /// The object.
        object: String,
        /// The target.
        target: String,
    },
    /// After pull, the target is not in the workspace.
    #[error("`{object}` ended outside the workspace")]
    NotInWorkspace {
        /// The object.
        object: String,
    },
    /// After push, the target is not under the rack.
    #[error("`{object}` is not under `{rack}`")]
    NotUnder {
        /// The object.
        object: String,
        /// The rack.
        rack: String,
    },
    /// Pull / push did not change the target's distance to the base enough.
    #[error("`{object}` moved {progress_m:.3} m towards the goal (needs > {required_m:.3})")]
    InsufficientProgress {
        /// The target.
        object: String,
        /// Signed progress (pull: decrease of the distance to the base; push: increase).
        progress_m: f64,
        /// The threshold.
        required_m: f64,
    },
}

impl Failure {
    /// The variant's name in snake case (its serde tag), for tallies.
    pub fn kind(&self) -> &'static str {
        match self {
            Self::UnknownObject { .. } => "unknown_object",
            Self::InvalidArgument { .. } => "invalid_argument",
            Self::HandOccupied { .. } => "hand_occupied",
            Self::NotInHand { .. } => "not_in_hand",
            Self::InvalidAction { .. } => "invalid_action",
            Self::OutOfReach { .. } => "out_of_reach",
            Self::BehindBase { .. } => "behind_base",
            Self::GraspMissed { .. } => "grasp_missed",
            Self::Collision { .. } => "collision",
            Self::RackMoved { .. } => "rack_moved",
            Self::Dropped { .. } => "dropped",
            Self::NotUpright { .. } => "not_upright",
            Self::NotOnTarget { .. } => "not_on_target",
            Self::NotInWorkspace { .. } => "not_in_workspace",
            Self::NotUnder { .. } => "not_under",
            Self::InsufficientProgress { .. } => "insufficient_progress",
        }
    }
}

/// The outcome of one primitive execution.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PrimitiveResult {
    /// Binary reward: 1 on success, else 0.
    pub reward: f64,
    /// Whether every success condition held.
    pub success: bool,
    /// Why not, when not.
    pub failure: Option<Failure>,
    /// The scene afterwards (unchanged when the call was symbolically invalid).
    pub state: TableState,
    /// Physics steps simulated.
    pub physics_steps: u64,
}

fn lerp(a: f64, lo: f64, hi: f64) -> f64 {
    lo + f64::midpoint(a.clamp(-1.0, 1.0), 1.0) * (hi - lo)
}

/// The action mapping of each primitive, in world terms (what a normalised action means).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ActionBounds {
    /// Lower bounds of the 4 parameters.
    pub low: [f64; 4],
    /// Upper bounds.
    pub high: [f64; 4],
}

/// The mapping from `[-1, 1]^4` for each primitive: pick `(dx, dy, dz, yaw)` in the object frame; place
/// `(x, y, z, yaw)` (x, y as fractions of the target footprint here: `[-1, 1]`; z above the target's top);
/// pull `(r_reach, r_pull, y, yaw)`; push `(r_reach, r_push, y, yaw)`.
pub fn action_bounds(primitive: &Primitive) -> ActionBounds {
    match primitive {
        Primitive::Pick { .. } => ActionBounds {
            low: [-0.2, -0.1, -0.05, -FRAC_PI_4],
            high: [0.2, 0.1, 0.05, 3.0 * FRAC_PI_4],
        },
        Primitive::Place { .. } => ActionBounds {
            low: [-1.0, -1.0, 0.0, -FRAC_PI_4],
            high: [1.0, 1.0, 0.1, 3.0 * FRAC_PI_4],
        },
        Primitive::Pull { .. } => ActionBounds {
            low: [-0.2, -0.4, -0.05, -FRAC_PI_2],
            high: [0.0, -0.1, 0.05, FRAC_PI_2],
        },
        Primitive::Push { .. } => ActionBounds {
            low: [-0.4, 0.1, -0.05, -FRAC_PI_2],
            high: [-0.2, 0.4, 0.05, FRAC_PI_2],
        },
    }
}

fn map_action(primitive: &Primitive, action: [f64; 4]) -> [f64; 4] {
    let b = action_bounds(primitive);
    [0, 1, 2, 3].map(|i| lerp(action[i], b.low[i], b.high[i]))
}

/// Runs one primitive from `state` with a normalised action (each value in `[-1, 1]`; values outside are
/// clamped). Never panics on symbolically invalid calls: they return a failure with the state unchanged.
pub fn execute(
    state: &TableState,
    primitive: &Primitive,
    action: &[f64; 4],
    config: &TableConfig,
) -> PrimitiveResult {
    let fail = |failure: Failure| PrimitiveResult {
        reward: 0.0,
        success: false,
        failure: Some(failure),
        state: state.clone(),
        physics_steps: 0,
    };
    if action.iter().any(|a| !a.is_finite()) {
        return fail(Failure::InvalidAction {
            action: action.to_vec(),
        });
    }
    for arg in primitive.arguments() {
        if state.object(arg).is_none() {
            return fail(Failure::UnknownObject { name: arg.into() });
        }
    }
    let params = map_action(primitive, *action);
    let outcome = match primitive {
        Primitive::Pick { obj } => pick(state, obj, params, config),
        Primitive::Place { obj, target } => place(state, obj, target, params, config),
        Primitive::Pull { obj, hook } => tool(state, obj, hook, None, params, config),
        Primitive::Push { obj, hook, rack } => tool(state, obj, hook, Some(rack), params, config),
    };
    match outcome {
        Err(f) => fail(f),
        Ok((physics, failure)) => {
            let mut failure = failure;
            let new_state = physics.state();
            if failure.is_none() {
                failure = collision(state, &new_state, &primitive.arguments(), config);
            }
            if failure.is_none() {
                failure = success_rule(state, &new_state, primitive, config);
            }
            PrimitiveResult {
                reward: if failure.is_none() { 1.0 } else { 0.0 },
                success: failure.is_none(),
                failure,
                state: new_state,
                physics_steps: physics.steps,
            }
        }
    }
}

type Outcome = std::result::Result<(Physics, Option<Failure>), Failure>;

fn need_kind(
    o: &ObjectState,
    kinds: &[ObjectKind],
    reason: &str,
) -> std::result::Result<(), Failure> {
    if kinds.contains(&o.kind) {
        Ok(())
    } else {
        Err(Failure::InvalidArgument {
            argument: o.name.clone(),
            reason: reason.into(),
        })
    }
}

fn need_held(state: &TableState, name: &str) -> std::result::Result<(), Failure> {
    if state.held() == Some(name) {
        Ok(())
    } else {
        Err(Failure::NotInHand {
            object: name.into(),
            held: state.held().map(str::to_owned),
        })
    }
}

fn reach_check(name: &str, p: [f64; 3]) -> std::result::Result<(), Failure> {
    if p[0].hypot(p[1]) < WORKSPACE_MAX_RADIUS {
        Ok(())
    } else {
        Err(Failure::OutOfReach {
            object: name.into(),
            xy: [p[0], p[1]],
        })
    }
}

fn at_height(p: &Pose3, z: f64) -> Pose3 {
    Pose3 {
        position: [p.position[0], p.position[1], z],
        rotation: p.rotation,
    }
}

fn pick(state: &TableState, name: &str, a: [f64; 4], config: &TableConfig) -> Outcome {
    let obj = state.object(name).expect("checked");
    need_kind(
        obj,
        &[ObjectKind::Box, ObjectKind::Hook],
        "only boxes and the hook can be picked",
    )?;
    if let Some(held) = state.held() {
        return Err(Failure::HandOccupied { held: held.into() });
    }
    if !inworkspace(obj) {
        return Err(Failure::OutOfReach {
            object: name.into(),
            xy: [obj.pose.position[0], obj.pose.position[1]],
        });
    }
    let frame = Pose3::from_xyz_yaw(obj.pose.position, obj.pose.yaw_rad());
    let grasp = frame.compose(&Pose3::from_xyz_yaw([a[0], a[1], a[2]], a[3]));
    if !xy_in_workspace(grasp.position[0], grasp.position[1]) {
        return Err(Failure::OutOfReach {
            object: name.into(),
            xy: [grasp.position[0], grasp.position[1]],
        });
    }
    let mut physics = Physics::new(state, config.physics);
    let speed = physics.config().vertical_speed_mps;
    physics.teleport_gripper(at_height(&grasp, PRE_POSE_Z));
    physics.move_gripper(grasp, speed);
    let i = state.index_of(name).expect("checked");
    let now = ObjectState {
        pose: physics.object_pose(i),
        ..obj.clone()
    };
    let miss = grasp_miss(&now, &grasp);
    if miss.is_none() {
        physics.attach(i, grasp.inverse().compose(&now.pose));
    }
    physics.move_gripper(at_height(&grasp, PRE_POSE_Z), speed);
    physics.settle(physics.config().settle_steps);
    Ok((
        physics,
        miss.map(|reason| Failure::GraspMissed {
            object: name.into(),
            reason,
        }),
    ))
}

/// Why a parallel grasp at `grasp` (gripper frame; fingers close along its local y) misses `obj`.
fn grasp_miss(obj: &ObjectState, grasp: &Pose3) -> Option<String> {
    let local = obj.pose.inverse().compose(grasp);
    let p = local.position;
    // The closing direction in the object's frame.
    let d = local.rotate([0.0, 1.0, 0.0]);
    match obj.kind {
        ObjectKind::Box => {
            let h = obj.size.map(|s| s / 2.0);
            if (0..3).any(|k| p[k].abs() > h[k]) {
                return Some(format!(
                    "grasp point ({:.3}, {:.3}, {:.3}) is outside the box",
                    p[0], p[1], p[2]
                ));
            }
            let width = 2.0 * (h[0] * d[0].abs() + h[1] * d[1].abs() + h[2] * d[2].abs());
            (width > GRIPPER_OPENING)
                .then(|| format!("box is {width:.3} m wide across the fingers"))
        }
        ObjectKind::Hook => {
            if p[2].abs() > HOOK_RADIUS {
                return Some(format!("grasp height {:.3} is off the hook", p[2]));
            }
            let mut best: Option<(f64, [f64; 2])> = None;
            for (a, b) in hook_segments() {
                let ab = [b[0] - a[0], b[1] - a[1]];
                let len2 = ab[0] * ab[0] + ab[1] * ab[1];
                let t = (((p[0] - a[0]) * ab[0] + (p[1] - a[1]) * ab[1]) / len2).clamp(0.0, 1.0);
                let q = [a[0] + t * ab[0], a[1] + t * ab[1]];
                let dist = (p[0] - q[0]).hypot(p[1] - q[1]);
                if best.is_none_or(|(bd, _)| dist < bd) {
                    best = Some((dist, [ab[0] / len2.sqrt(), ab[1] / len2.sqrt()]));
                }
            }
            let (dist, axis) = best.expect("two segments");
            if dist > HOOK_RADIUS {
                return Some(format!("grasp point is {dist:.3} m from the hook's axis"));
            }
            let width = 2.0 * HOOK_RADIUS + 0.4 * (d[0] * axis[0] + d[1] * axis[1]).abs();
            (width > GRIPPER_OPENING)
                .then(|| "the fingers close along the hook's segment".to_owned())
        }
        _ => Some("not graspable".into()),
    }
}

fn place(
    state: &TableState,
    name: &str,
    target: &str,
    a: [f64; 4],
    config: &TableConfig,
) -> Outcome {
    let obj = state.object(name).expect("checked");
    let tgt = state.object(target).expect("checked");
    need_held(state, name)?;
    need_kind(
        tgt,
        &[ObjectKind::Table, ObjectKind::Rack],
        "objects are placed on the table or the rack",
    )?;
    let g = state.grasp.as_ref().expect("held").gripper_from_object;
    // The object's centre goes to a point of the target's footprint.
    let (x, y) = if tgt.kind == ObjectKind::Table {
        (lerp(a[0], 0.28, 0.7), lerp(a[1], -0.45, 0.45))
    } else {
        let (lo, hi) = tgt.local_bounds();
        let local = [
            f64::midpoint(lo[0], hi[0]) + a[0] * (hi[0] - lo[0]) / 2.0,
            f64::midpoint(lo[1], hi[1]) + a[1] * (hi[1] - lo[1]) / 2.0,
            0.0,
        ];
        let w = tgt.pose.transform_point(local);
        (w[0], w[1])
    };
    if !xy_in_workspace(x, y) {
        return Err(Failure::OutOfReach {
            object: name.into(),
            xy: [x, y],
        });
    }
    let yaw = tgt.pose.yaw_rad() + a[3];
    let probe = Pose3::from_xyz_yaw([0.0, 0.0, 0.0], yaw);
    let held_at_probe = ObjectState {
        pose: probe.compose(&g),
        ..obj.clone()
    };
    let offset = held_at_probe.pose.position;
    let bottom = held_at_probe.min_z();
    let gripper = Pose3::from_xyz_yaw(
        [x - offset[0], y - offset[1], tgt.max_z() + a[2] - bottom],
        yaw,
    );
    reach_check(name, gripper.position)?;
    let mut physics = Physics::new(state, config.physics);
    let speed = physics.config().vertical_speed_mps;
    physics.teleport_gripper(at_height(&gripper, PRE_POSE_Z));
    physics.move_gripper(gripper, speed);
    let i = state.index_of(name).expect("checked");
    let released_min_z = ObjectState {
        pose: physics.object_pose(i),
        ..obj.clone()
    }
    .min_z();
    physics.release();
    physics.move_gripper(at_height(&gripper, PRE_POSE_Z), speed);
    physics.settle(physics.config().settle_steps);
    let final_min_z = ObjectState {
        pose: physics.object_pose(i),
        ..obj.clone()
    }
    .min_z();
    let drop = released_min_z - final_min_z;
    let failure = (drop > config.max_drop_m).then(|| Failure::Dropped {
        object: name.into(),
        drop_m: drop,
    });
    Ok((physics, failure))
}

fn tool(
    state: &TableState,
    name: &str,
    hook: &str,
    rack: Option<&str>,
    a: [f64; 4],
    config: &TableConfig,
) -> Outcome {
    let obj = state.object(name).expect("checked");
    let hook_obj = state.object(hook).expect("checked");
    need_kind(hook_obj, &[ObjectKind::Hook], "the tool must be the hook")?;
    need_kind(obj, &[ObjectKind::Box], "only boxes are pulled or pushed")?;
    if let Some(r) = rack {
        need_kind(
            state.object(r).expect("checked"),
            &[ObjectKind::Rack],
            "push needs the rack",
        )?;
    }
    need_held(state, hook)?;
    let p = obj.pose.position;
    if rack.is_none() && p[0] < 0.0 {
        return Err(Failure::BehindBase {
            object: name.into(),
            x: p[0],
        });
    }
    let g = state.grasp.as_ref().expect("held").gripper_from_object;
    let (reach, end) = tool_gripper_poses(obj, &g, a, config);
    reach_check(name, reach.position)?;
    reach_check(name, end.position)?;
    let mut physics = Physics::new(state, config.physics);
    let (vertical, horizontal) = (
        physics.config().vertical_speed_mps,
        physics.config().tool_speed_mps,
    );
    physics.teleport_gripper(at_height(&reach, PRE_POSE_Z));
    physics.move_gripper(reach, vertical);
    physics.move_gripper(end, horizontal);
    // After a push the hook's head is under the rack: back out along the ray before rising.
    let lift_from = if rack.is_some() { reach } else { end };
    if rack.is_some() {
        physics.move_gripper(reach, horizontal);
    }
    physics.move_gripper(at_height(&lift_from, PRE_POSE_Z), vertical);
    physics.settle(physics.config().settle_steps);
    Ok((physics, None))
}

/// The gripper's reach and end poses of a pull / push of `obj` with mapped parameters
/// `(r_reach, r_move, y, theta)`, holding the hook with `gripper_from_hook`.
fn tool_gripper_poses(
    obj: &ObjectState,
    gripper_from_hook: &Pose3,
    a: [f64; 4],
    config: &TableConfig,
) -> (Pose3, Pose3) {
    let p = obj.pose.position;
    let r = p[0].hypot(p[1]).max(1e-9);
    let u = [p[0] / r, p[1] / r];
    let n = [-u[1], u[0]];
    let (r_reach, r_move, lateral, theta) = (a[0], a[1], a[2], a[3]);
    let z = config.hook_height_m - gripper_from_hook.position[2];
    let yaw = u[1].atan2(u[0]) + theta;
    let reach = Pose3::from_xyz_yaw(
        [
            p[0] + r_reach * u[0] + lateral * n[0],
            p[1] + r_reach * u[1] + lateral * n[1],
            z,
        ],
        yaw,
    );
    let end = Pose3::from_xyz_yaw(
        [
            reach.position[0] + r_move * u[0],
            reach.position[1] + r_move * u[1],
            z,
        ],
        yaw,
    );
    (reach, end)
}

/// For a pull or push in `state` with a normalised action: the held hook's world pose at the reach
/// point and at the end of the motion (before anything is simulated). `None` for other primitives,
/// unknown objects or when the hook is not in hand.
pub fn tool_hook_poses(
    state: &TableState,
    primitive: &Primitive,
    action: &[f64; 4],
    config: &TableConfig,
) -> Option<(Pose3, Pose3)> {
    let (Primitive::Pull { obj, hook } | Primitive::Push { obj, hook, .. }) = primitive else {
        return None;
    };
    let grasp = state.grasp.as_ref().filter(|g| &g.object == hook)?;
    let o = state.object(obj)?;
    let (reach, end) = tool_gripper_poses(
        o,
        &grasp.gripper_from_object,
        map_action(primitive, *action),
        config,
    );
    Some((
        reach.compose(&grasp.gripper_from_object),
        end.compose(&grasp.gripper_from_object),
    ))
}

/// The first non-argument object that moved by the collision thresholds (the table never moves).
fn collision(
    before: &TableState,
    after: &TableState,
    arguments: &[&str],
    config: &TableConfig,
) -> Option<Failure> {
    for (b, a) in before.objects.iter().zip(&after.objects) {
        if arguments.contains(&b.name.as_str()) || b.kind == ObjectKind::Table {
            continue;
        }
        let moved = b.pose.distance_to(&a.pose);
        let turned = b.pose.angle_to(&a.pose).to_degrees();
        if moved >= config.collision_distance_m || turned >= config.collision_angle_deg {
            return Some(Failure::Collision {
                object: b.name.clone(),
                moved_m: moved,
                rotated_deg: turned,
            });
        }
    }
    None
}

fn success_rule(
    before: &TableState,
    after: &TableState,
    primitive: &Primitive,
    config: &TableConfig,
) -> Option<Failure> {
    let get = |s: &TableState, n: &str| s.object(n).expect("checked").clone();
    let not_upright = |o: &ObjectState| {
        (o.upright_dot() < config.upright_min_dot).then(|| Failure::NotUpright {
            object: o.name.clone(),
            dot: o.upright_dot(),
        })
    };
    match primitive {
        Primitive::Pick { .. } => None,
        Primitive::Place { obj, target } => {
            let o = get(after, obj);
            not_upright(&o).or_else(|| {
                (!on(&o, &get(after, target))).then(|| Failure::NotOnTarget {
                    object: obj.clone(),
                    target: target.clone(),
                })
            })
        }
        Primitive::Pull { obj, .. } => {
            let (o0, o) = (get(before, obj), get(after, obj));
            let progress = o0.radius_xy() - o.radius_xy();
            not_upright(&o)
                .or_else(|| {
                    (!inworkspace(&o)).then(|| Failure::NotInWorkspace {
                        object: obj.clone(),
                    })
                })
                .or_else(|| {
                    (progress <= config.min_progress_m).then(|| Failure::InsufficientProgress {
                        object: obj.clone(),
                        progress_m: progress,
                        required_m: config.min_progress_m,
                    })
                })
        }
        Primitive::Push { obj, rack, .. } => {
            let (o0, o) = (get(before, obj), get(after, obj));
            let (r0, r) = (get(before, rack), get(after, rack));
            let progress = o.radius_xy() - o0.radius_xy();
            let moved = r0.pose.distance_to(&r.pose);
            let turned = r0.pose.angle_to(&r.pose).to_degrees();
            if moved >= config.collision_distance_m || turned >= config.collision_angle_deg {
                return Some(Failure::RackMoved {
                    moved_m: moved,
                    rotated_deg: turned,
                });
            }
            not_upright(&o)
                .or_else(|| {
                    (progress <= config.min_progress_m).then(|| Failure::InsufficientProgress {
                        object: obj.clone(),
                        progress_m: progress,
                        required_m: config.min_progress_m,
                    })
                })
                .or_else(|| {
                    (!under(&o, &r)).then(|| Failure::NotUnder {
                        object: obj.clone(),
                        rack: rack.clone(),
                    })
                })
        }
    }
}

/// `true` when `o` could be lifted at all (a box or the hook).
pub fn is_graspable(o: &ObjectState) -> bool {
    matches!(o.kind, ObjectKind::Box | ObjectKind::Hook)
}

/// The primitive's mapped parameters for a normalised action (for reports).
pub fn mapped_parameters(primitive: &Primitive, action: &[f64; 4]) -> [f64; 4] {
    map_action(primitive, *action)
}

/// Checks a normalised action for `primitive`: every value finite and within `[-1, 1]` (what a learned
/// skill's action space allows; [`execute`] itself clamps). `field` names the action in the error, e.g.
/// `actions[3]` gives `actions[3][2]`.
///
/// # Errors
/// [`EnvError::ActionOutOfRange`] naming the first offending value.
pub fn check_action(primitive: &Primitive, action: &[f64; 4], field: &str) -> Result<()> {
    match action
        .iter()
        .enumerate()
        .find(|(_, v)| !v.is_finite() || v.abs() > 1.0)
    {
        Some((i, v)) => Err(EnvError::ActionOutOfRange {
            field: format!("{field}[{i}]"),
            value: *v,
            primitive: primitive.to_string(),
        }),
        None => Ok(()),
    }
}
