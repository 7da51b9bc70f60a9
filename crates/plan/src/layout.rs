//! The planner's state: one fixed row order for the whole plan, and each step's view of it.
//!
//! A skill's networks read the 96-D policy state of [`vigil_envs::table::policy_state`]: row 0 the
//! gripper, then the skill's arguments, then the other objects (scene order, the table excluded), 8
//! rows of 12 features. The rows move with the arguments, so a plan of several skills cannot carry that
//! vector from step to step. The planner keeps a **world vector** instead: row 0 the gripper, then every
//! object of the scene in scene order (the table too), each row encoded exactly as the policy state
//! encodes it ([`WorldLayout::encode`]). Step `t` gathers its policy state from it by a row permutation
//! ([`WorldLayout::gather`]); the step's dynamics prediction is scattered back
//! ([`WorldLayout::scatter`]). Rows the policy state has no room for (more than 7 objects besides the
//! gripper) are never seen by the networks and keep their values.

use vigil_envs::table::{ObjectKind, Pose3, TableState, policy_state};
use vigil_envs::table::{
    POLICY_FEATURE_BOUNDS, POLICY_FEATURES, POLICY_MAX_OBJECTS, POLICY_STATE_DIM, Primitive,
};

use crate::{PlanError, Result};

/// The world vector's row order and each plan step's permutation of it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct WorldLayout {
    /// Object names of rows `1..`, scene order (row 0 is the gripper).
    names: Vec<String>,
    /// Per step: the world row of each policy-state row (`<= 8` entries).
    steps: Vec<Vec<usize>>,
}

impl WorldLayout {
    /// The layout of `state` for the plan `skeleton`.
    ///
    /// # Errors
    /// [`PlanError::Skeleton`] naming the step and the argument absent from the scene.
    pub fn new(state: &TableState, skeleton: &[Primitive]) -> Result<Self> {
        let names: Vec<String> = state.objects.iter().map(|o| o.name.clone()).collect();
        let table_rows: Vec<bool> = state
            .objects
            .iter()
            .map(|o| o.kind == ObjectKind::Table)
            .collect();
        let mut steps = Vec::with_capacity(skeleton.len());
        for (t, call) in skeleton.iter().enumerate() {
            let args = call.arguments();
            let mut rows = vec![0usize];
            for a in &args {
                let i = names
                    .iter()
                    .position(|n| n == a)
                    .ok_or_else(|| PlanError::Skeleton {
                        step: t,
                        call: call.to_string(),
                        reason: format!("`{a}` is not in the scene ({})", names.join(", ")),
                    })?;
                rows.push(1 + i);
            }
            for (i, n) in names.iter().enumerate() {
                if !table_rows[i] && !args.contains(&n.as_str()) {
                    rows.push(1 + i);
                }
            }
            rows.truncate(POLICY_MAX_OBJECTS);
            steps.push(rows);
        }
        Ok(Self { names, steps })
    }

    /// Rows of the world vector (the gripper and every object).
    pub fn rows(&self) -> usize {
        1 + self.names.len()
    }

    /// Length of the world vector, `rows * 12`.
    pub fn dim(&self) -> usize {
        self.rows() * POLICY_FEATURES
    }

    /// Plan steps.
    pub fn steps(&self) -> usize {
        self.steps.len()
    }

    /// Step `t`'s world rows, in policy-state row order (row 0 the gripper's, world row 0).
    pub fn step_rows(&self, t: usize) -> &[usize] {
        &self.steps[t]
    }

    /// The world vector of `state` (`[rows * 12]`), each row as [`policy_state`] encodes it.
    pub fn encode(&self, state: &TableState) -> Vec<f32> {
        let mut out = vec![0f32; self.dim()];
        let gripper = policy_state(state, &[]);
        for j in 0..POLICY_FEATURES {
            out[j] = gripper[j] as f32;
        }
        for (i, n) in self.names.iter().enumerate() {
            let s = policy_state(state, &[n.as_str()]);
            for j in 0..POLICY_FEATURES {
                out[(1 + i) * POLICY_FEATURES + j] = s[POLICY_FEATURES + j] as f32;
            }
        }
        out
    }

    /// The scene a world vector describes: `template` (the state the layout was made from: names,
    /// kinds, sizes) with every object's and the gripper's pose read from `world` `[dim]` (positions
    /// and axis-angle rotations, de-normalised). No object is held (`grasp` is `None`); the
    /// predicates read `inhand` from an object's height, so a predicted lifted object is in hand.
    /// Values the policy state clamps (a position outside [`POLICY_FEATURE_BOUNDS`]) stay clamped.
    /// The table is never moved. This is what a plan's goal check reads: the symbolic description
    /// of a *predicted* state.
    pub fn decode(&self, template: &TableState, world: &[f32]) -> TableState {
        let value = |row: usize, j: usize| {
            let (lo, hi) = POLICY_FEATURE_BOUNDS[j];
            lo + (f64::from(world[row * POLICY_FEATURES + j]) + 0.5) * (hi - lo)
        };
        let pose = |row: usize| {
            Pose3::from_axis_angle(
                [value(row, 0), value(row, 1), value(row, 2)],
                [value(row, 3), value(row, 4), value(row, 5)],
            )
        };
        let mut out = template.clone();
        out.grasp = None;
        out.gripper = pose(0);
        for (i, name) in self.names.iter().enumerate() {
            if let Some(o) = out.objects.iter_mut().find(|o| &o.name == name)
                && o.kind != ObjectKind::Table
            {
                o.pose = pose(1 + i);
            }
        }
        out
    }

    /// Step `t`'s policy states of `batch` world vectors (`world` `[B, dim]`) into `out` `[B, 96]`.
    pub fn gather(&self, t: usize, world: &[f32], batch: usize, out: &mut [f32]) {
        let d = self.dim();
        out[..batch * POLICY_STATE_DIM].fill(0.0);
        for b in 0..batch {
            let w = &world[b * d..(b + 1) * d];
            let o = &mut out[b * POLICY_STATE_DIM..(b + 1) * POLICY_STATE_DIM];
            for (r, &src) in self.steps[t].iter().enumerate() {
                o[r * POLICY_FEATURES..(r + 1) * POLICY_FEATURES]
                    .copy_from_slice(&w[src * POLICY_FEATURES..(src + 1) * POLICY_FEATURES]);
            }
        }
    }

    /// Writes step `t`'s predicted next policy states (`next` `[B, 96]`) back into `world` `[B, dim]`.
    pub fn scatter(&self, t: usize, next: &[f32], batch: usize, world: &mut [f32]) {
        let d = self.dim();
        for b in 0..batch {
            let n = &next[b * POLICY_STATE_DIM..(b + 1) * POLICY_STATE_DIM];
            let w = &mut world[b * d..(b + 1) * d];
            for (r, &dst) in self.steps[t].iter().enumerate() {
                w[dst * POLICY_FEATURES..(dst + 1) * POLICY_FEATURES]
                    .copy_from_slice(&n[r * POLICY_FEATURES..(r + 1) * POLICY_FEATURES]);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use vigil_envs::table::{ObjectState, Pose3, parse_plan};

    fn scene() -> TableState {
        let mut s = TableState::new([
            ObjectState::rack(0.5, 0.3, 0.0),
            ObjectState::hook(0.4, -0.2, 0.3),
            ObjectState::named_box("red_box", 0.6, 0.0, 0.0, 0.1).unwrap(),
            ObjectState::named_box("blue_box", 0.8, -0.1, 0.0, 0.2).unwrap(),
        ]);
        s.gripper = Pose3::from_xyz_yaw([0.3, 0.1, 0.4], 0.5);
        s
    }

    /// Each step's gathered state is exactly the policy state the skill was trained on.
    #[test]
    fn gathered_states_equal_the_policy_state_of_each_call() {
        let state = scene();
        let plan = parse_plan(
            "pick(hook) pull(blue_box, hook) place(hook, table) pick(blue_box) place(blue_box, rack)",
        )
        .unwrap();
        let layout = WorldLayout::new(&state, &plan).unwrap();
        let world = layout.encode(&state);
        let mut out = vec![0f32; POLICY_STATE_DIM];
        for (t, call) in plan.iter().enumerate() {
            layout.gather(t, &world, 1, &mut out);
            let want = policy_state(&state, &call.arguments());
            for (i, (a, b)) in out.iter().zip(want.iter()).enumerate() {
                assert_eq!(*a, *b as f32, "step {t} ({call}), index {i}");
            }
        }
    }

    #[test]
    fn scatter_writes_rows_back_where_they_came_from() {
        let state = scene();
        let plan = parse_plan("pull(blue_box, hook)").unwrap();
        let layout = WorldLayout::new(&state, &plan).unwrap();
        let world = layout.encode(&state);
        let mut step = vec![0f32; POLICY_STATE_DIM];
        layout.gather(0, &world, 1, &mut step);
        // Move the first argument (blue_box, policy row 1) and check it lands in blue_box's world row.
        step[POLICY_FEATURES] += 0.1;
        let mut w2 = world.clone();
        layout.scatter(0, &step, 1, &mut w2);
        let blue = 1 + state.index_of("blue_box").unwrap();
        for (i, (a, b)) in world.iter().zip(&w2).enumerate() {
            if i == blue * POLICY_FEATURES {
                assert!((b - a - 0.1).abs() < 1e-6);
            } else {
                assert_eq!(a, b, "index {i}");
            }
        }
    }

    /// Decoding an encoded state gives back its poses and its symbolic description.
    #[test]
    fn decode_inverts_encode_and_keeps_the_relations() {
        let state = scene();
        let plan = parse_plan("pick(red_box)").unwrap();
        let layout = WorldLayout::new(&state, &plan).unwrap();
        let back = layout.decode(&state, &layout.encode(&state));
        for (a, b) in state.objects.iter().zip(&back.objects) {
            assert_eq!(a.name, b.name);
            assert!(a.pose.distance_to(&b.pose) < 1e-6, "{}", a.name);
            assert!(a.pose.angle_to(&b.pose) < 1e-5, "{}", a.name);
        }
        assert!(state.gripper.distance_to(&back.gripper) < 1e-6);
        assert_eq!(
            vigil_envs::table::predicates::describe(&state),
            vigil_envs::table::predicates::describe(&back)
        );
        // A predicted lift reads as in hand.
        let mut world = layout.encode(&state);
        let red = 1 + state.index_of("red_box").unwrap();
        world[red * POLICY_FEATURES + 2] = 0.4; // z = 0.46 m
        let lifted = layout.decode(&state, &world);
        assert!(
            vigil_envs::table::predicates::describe(&lifted)
                .contains(&"inhand(red_box)".to_string())
        );
    }

    #[test]
    fn an_argument_missing_from_the_scene_is_named() {
        let plan = parse_plan("pick(yellow_box)").unwrap();
        let e = WorldLayout::new(&scene(), &plan).unwrap_err().to_string();
        assert!(e.contains("yellow_box") && e.contains("step 0"), "{e}");
    }
}
