//! The table world on rapier3d, built from a [`TableState`] and read back into one.
//!
//! - The table is a fixed slab (top at z = 0); the rack (top and four legs), the hook (two capsules) and the
//!   boxes are dynamic bodies with the reference masses, under gravity, with real contacts.
//! - The gripper is a kinematic body (a palm and two fingers) that follows straight-line waypoint segments at
//!   a fixed speed. It does not collide with the table (there is no arm: the fingers may dip below the
//!   table's surface when grasping low objects, which a real gripper would avoid by tilting).
//! - Grasping attaches the object rigidly: it becomes kinematic and follows the gripper. Releasing makes it
//!   dynamic again, at rest.

use rapier3d::prelude::*;

use super::state::{
    HOOK_HANDLE_LENGTH, HOOK_HEAD_LENGTH, HOOK_RADIUS, OBJECT_MASS, ObjectKind, ObjectState, Pose3,
    RACK_MASS, RACK_THICKNESS, TableState,
};

/// Rigid-body settings (serde; documented defaults).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TablePhysicsConfig {
    /// Physics step, seconds (1/60).
    pub dt_secs: f64,
    /// rapier solver iterations per step (4, rapier's default).
    pub solver_iterations: usize,
    /// Gripper speed along vertical segments, m/s (1.0).
    pub vertical_speed_mps: f64,
    /// Gripper speed along horizontal tool motions (pull, push), m/s (0.3: slow enough to push boxes
    /// quasi-statically).
    pub tool_speed_mps: f64,
    /// Most steps to let the scene come to rest after a primitive (60, one second at the default step).
    pub settle_steps: usize,
    /// Friction coefficient of every collider (0.5).
    pub friction: f64,
}

impl Default for TablePhysicsConfig {
    fn default() -> Self {
        Self {
            dt_secs: 1.0 / 60.0,
            solver_iterations: 4,
            vertical_speed_mps: 1.0,
            tool_speed_mps: 0.3,
            settle_steps: 60,
            friction: 0.5,
        }
    }
}

/// Gap between the fingers when open, metres (wider than every box's diagonal, 0.082).
pub const GRIPPER_OPENING: f64 = 0.1;
const FINGER_HALF: [f32; 3] = [0.01, 0.005, 0.03];
const PALM_HALF: [f32; 3] = [0.012, 0.065, 0.01];

const TABLE_GROUP: Group = Group::GROUP_1;
const OBJECT_GROUP: Group = Group::GROUP_2;
const GRIPPER_GROUP: Group = Group::GROUP_3;

fn v3(p: [f64; 3]) -> Vector {
    Vector::new(p[0] as f32, p[1] as f32, p[2] as f32)
}

pub(crate) fn to_pose(p: &Pose3) -> Pose {
    let q = p.rotation;
    Pose::from_parts(
        v3(p.position),
        Rotation::from_xyzw(q[0] as f32, q[1] as f32, q[2] as f32, q[3] as f32).normalize(),
    )
}

fn from_pose(p: &Pose) -> Pose3 {
    let t = p.translation;
    let q = p.rotation;
    Pose3 {
        position: [f64::from(t.x), f64::from(t.y), f64::from(t.z)],
        rotation: [
            f64::from(q.x),
            f64::from(q.y),
            f64::from(q.z),
            f64::from(q.w),
        ],
    }
}

/// The rapier world for one primitive execution.
pub(crate) struct Physics {
    config: TablePhysicsConfig,
    params: IntegrationParameters,
    pipeline: PhysicsPipeline,
    islands: IslandManager,
    broad_phase: DefaultBroadPhase,
    narrow_phase: NarrowPhase,
    bodies: RigidBodySet,
    colliders: ColliderSet,
    impulse_joints: ImpulseJointSet,
    multibody_joints: MultibodyJointSet,
    soft_bodies: SoftBodySet,
    ccd: CCDSolver,
    /// The scene's objects (the poses are refreshed by [`Physics::state`]).
    objects: Vec<ObjectState>,
    /// One body per object (`None` for the table, which is fixed and never moves).
    handles: Vec<Option<RigidBodyHandle>>,
    gripper: RigidBodyHandle,
    gripper_pose: Pose3,
    /// Held object's index and `gripper_from_object`.
    held: Option<(usize, Pose3)>,
    /// Physics steps taken.
    pub(crate) steps: u64,
}

impl Physics {
    /// Builds the world from a state; every body starts at rest.
    pub(crate) fn new(state: &TableState, config: TablePhysicsConfig) -> Self {
        let mut params = IntegrationParameters {
            dt: config.dt_secs as f32,
            ..IntegrationParameters::default()
        };
        params.num_solver_iterations = config.solver_iterations.max(1);
        let friction = config.friction as f32;
        let mut bodies = RigidBodySet::new();
        let mut colliders = ColliderSet::new();
        let object_groups = InteractionGroups::new(
            OBJECT_GROUP,
            TABLE_GROUP | OBJECT_GROUP | GRIPPER_GROUP,
            InteractionTestMode::And,
        );
        let mut handles = Vec::with_capacity(state.objects.len());
        for obj in &state.objects {
            match obj.kind {
                ObjectKind::Table => {
                    let body = bodies.insert(RigidBodyBuilder::fixed().pose(to_pose(&obj.pose)));
                    let [sx, sy, sz] = obj.size.map(|s| (s / 2.0) as f32);
                    colliders.insert_with_parent(
                        ColliderBuilder::cuboid(sx, sy, sz)
                            .translation(Vector::new(0.0, 0.0, -sz))
                            .friction(friction)
                            .collision_groups(InteractionGroups::new(
                                TABLE_GROUP,
                                OBJECT_GROUP,
                                InteractionTestMode::And,
                            )),
                        body,
                        &mut bodies,
                    );
                    handles.push(None);
                }
                kind => {
                    let body = bodies.insert(
                        RigidBodyBuilder::dynamic()
                            .pose(to_pose(&obj.pose))
                            .ccd_enabled(false),
                    );
                    for c in object_colliders(kind, obj.size) {
                        colliders.insert_with_parent(
                            c.friction(friction).collision_groups(object_groups),
                            body,
                            &mut bodies,
                        );
                    }
                    handles.push(Some(body));
                }
            }
        }
        let gripper = bodies.insert(
            RigidBodyBuilder::kinematic_position_based()
                .pose(to_pose(&state.gripper))
                .can_sleep(false),
        );
        let gripper_groups =
            InteractionGroups::new(GRIPPER_GROUP, OBJECT_GROUP, InteractionTestMode::And);
        let finger_y = (GRIPPER_OPENING / 2.0) as f32 + FINGER_HALF[1];
        for y in [-finger_y, finger_y] {
            colliders.insert_with_parent(
                ColliderBuilder::cuboid(FINGER_HALF[0], FINGER_HALF[1], FINGER_HALF[2])
                    .translation(Vector::new(0.0, y, FINGER_HALF[2] - 0.02))
                    .friction(friction)
                    .collision_groups(gripper_groups),
                gripper,
                &mut bodies,
            );
        }
        colliders.insert_with_parent(
            ColliderBuilder::cuboid(PALM_HALF[0], PALM_HALF[1], PALM_HALF[2])
                .translation(Vector::new(
                    0.0,
                    0.0,
                    2.0 * FINGER_HALF[2] - 0.02 + PALM_HALF[2],
                ))
                .friction(friction)
                .collision_groups(gripper_groups),
            gripper,
            &mut bodies,
        );

        let mut physics = Self {
            config,
            params,
            pipeline: PhysicsPipeline::new(),
            islands: IslandManager::new(),
            broad_phase: DefaultBroadPhase::default(),
            narrow_phase: NarrowPhase::new(),
            bodies,
            colliders,
            impulse_joints: ImpulseJointSet::new(),
            multibody_joints: MultibodyJointSet::new(),
            soft_bodies: SoftBodySet::new(),
            ccd: CCDSolver::new(),
            objects: state.objects.clone(),
            handles,
            gripper,
            gripper_pose: state.gripper,
            held: None,
            steps: 0,
        };
        if let Some(g) = &state.grasp
            && let Some(i) = state.index_of(&g.object)
        {
            physics.attach(i, g.gripper_from_object);
        }
        physics
    }

    pub(crate) fn config(&self) -> &TablePhysicsConfig {
        &self.config
    }

    /// Attaches object `i` rigidly to the gripper with the given `gripper_from_object`.
    pub(crate) fn attach(&mut self, i: usize, gripper_from_object: Pose3) {
        let Some(h) = self.handles[i] else { return };
        let body = &mut self.bodies[h];
        body.set_body_type(RigidBodyType::KinematicPositionBased, true);
        body.set_linvel(Vector::ZERO, true);
        body.set_angvel(Vector::ZERO, true);
        body.set_position(
            to_pose(&self.gripper_pose.compose(&gripper_from_object)),
            true,
        );
        self.held = Some((i, gripper_from_object));
    }

    /// Releases the held object: dynamic again, at rest where it is.
    pub(crate) fn release(&mut self) {
        if let Some((i, _)) = self.held.take()
            && let Some(h) = self.handles[i]
        {
            let body = &mut self.bodies[h];
            body.set_body_type(RigidBodyType::Dynamic, true);
            body.set_linvel(Vector::ZERO, true);
            body.set_angvel(Vector::ZERO, true);
        }
    }

    /// The current pose of object `i`.
    pub(crate) fn object_pose(&self, i: usize) -> Pose3 {
        match self.handles[i] {
            Some(h) => from_pose(self.bodies[h].position()),
            None => self.objects[i].pose,
        }
    }

    /// Puts the gripper (and what it holds) at `pose` without simulating the way there. Used only for moves
    /// at the pre-pose height, above every object.
    pub(crate) fn teleport_gripper(&mut self, pose: Pose3) {
        self.gripper_pose = pose;
        self.bodies[self.gripper].set_position(to_pose(&pose), true);
        if let Some((i, g)) = self.held
            && let Some(h) = self.handles[i]
        {
            self.bodies[h].set_position(to_pose(&pose.compose(&g)), true);
        }
    }

    /// Moves the gripper in a straight line (position interpolated linearly, yaw kept from `target`) at
    /// `speed_mps`, simulating every step.
    pub(crate) fn move_gripper(&mut self, target: Pose3, speed_mps: f64) {
        let start = self.gripper_pose;
        let dist = start.distance_to(&target);
        let n = ((dist / (speed_mps * self.config.dt_secs)).ceil() as usize).max(1);
        let (start_yaw, end_yaw) = (start.yaw_rad(), target.yaw_rad());
        let mut dyaw = end_yaw - start_yaw;
        dyaw =
            (dyaw + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU) - std::f64::consts::PI;
        for k in 1..=n {
            let t = k as f64 / n as f64;
            let p =
                [0, 1, 2].map(|j| start.position[j] + t * (target.position[j] - start.position[j]));
            let pose = if k == n {
                target
            } else {
                Pose3::from_xyz_yaw(p, start_yaw + t * dyaw)
            };
            self.gripper_pose = pose;
            self.bodies[self.gripper].set_next_kinematic_position(to_pose(&pose));
            if let Some((i, g)) = self.held
                && let Some(h) = self.handles[i]
            {
                self.bodies[h].set_next_kinematic_position(to_pose(&pose.compose(&g)));
            }
            self.step();
        }
    }

    /// Steps until every dynamic body is slow (or asleep), at most `max_steps`.
    pub(crate) fn settle(&mut self, max_steps: usize) {
        for _ in 0..max_steps {
            let moving = self.handles.iter().flatten().any(|h| {
                let b = &self.bodies[*h];
                b.is_dynamic()
                    && !b.is_sleeping()
                    && (b.linvel().length() > 1e-3 || b.angvel().length() > 1e-2)
            });
            if !moving && self.steps > 0 {
                break;
            }
            self.step();
        }
    }

    fn step(&mut self) {
        self.pipeline.step(
            Vector::new(0.0, 0.0, -9.81),
            &self.params,
            &mut self.islands,
            &mut self.broad_phase,
            &mut self.narrow_phase,
            &mut self.bodies,
            &mut self.colliders,
            &mut self.impulse_joints,
            &mut self.multibody_joints,
            &mut self.soft_bodies,
            &mut self.ccd,
            &(),
            &(),
        );
        self.steps += 1;
    }

    /// The current scene as plain data.
    pub(crate) fn state(&self) -> TableState {
        let objects = self
            .objects
            .iter()
            .enumerate()
            .map(|(i, o)| ObjectState {
                pose: self.object_pose(i),
                ..o.clone()
            })
            .collect();
        TableState {
            objects,
            gripper: self.gripper_pose,
            grasp: self.held.map(|(i, g)| super::state::Grasp {
                object: self.objects[i].name.clone(),
                gripper_from_object: g,
            }),
        }
    }
}

/// Colliders of a movable object, in its frame, with the reference masses.
fn object_colliders(kind: ObjectKind, size: [f64; 3]) -> Vec<ColliderBuilder> {
    match kind {
        ObjectKind::Table => Vec::new(),
        ObjectKind::Box => {
            let [hx, hy, hz] = size.map(|s| (s / 2.0) as f32);
            vec![ColliderBuilder::cuboid(hx, hy, hz).mass(OBJECT_MASS as f32)]
        }
        ObjectKind::Rack => {
            let [hx, hy, hz] = size.map(|s| (s / 2.0) as f32);
            let t = (RACK_THICKNESS / 2.0) as f32;
            let leg_half = hz - t;
            // The top carries 60 % of the mass, each leg 10 %.
            let mut out = vec![
                ColliderBuilder::cuboid(hx, hy, t)
                    .translation(Vector::new(0.0, 0.0, -t))
                    .mass((0.6 * RACK_MASS) as f32),
            ];
            for (sx, sy) in [(-1.0, -1.0), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0)] {
                out.push(
                    ColliderBuilder::cuboid(t, t, leg_half)
                        .translation(Vector::new(
                            sx * (hx - t),
                            sy * (hy - t),
                            -2.0 * t - leg_half,
                        ))
                        .mass((0.1 * RACK_MASS) as f32),
                );
            }
            out
        }
        ObjectKind::Hook => {
            let r = HOOK_RADIUS as f32;
            let hx = (HOOK_HANDLE_LENGTH / 2.0) as f32 - r + 0.01;
            let head_end = (HOOK_HEAD_LENGTH) as f32 - r;
            vec![
                ColliderBuilder::capsule_from_endpoints(
                    Vector::new(-hx, 0.0, 0.0),
                    Vector::new(hx, 0.0, 0.0),
                    r,
                )
                .mass((OBJECT_MASS / 2.0) as f32),
                ColliderBuilder::capsule_from_endpoints(
                    Vector::new(hx, 0.0, 0.0),
                    Vector::new(hx, head_end, 0.0),
                    r,
                )
                .mass((OBJECT_MASS / 2.0) as f32),
            ]
        }
    }
}

/// Local segments `(a, b)` of the hook's two capsules (handle, head), metres.
pub(crate) fn hook_segments() -> [([f64; 2], [f64; 2]); 2] {
    let hx = HOOK_HANDLE_LENGTH / 2.0 - HOOK_RADIUS + 0.01;
    let head_end = HOOK_HEAD_LENGTH - HOOK_RADIUS;
    [([-hx, 0.0], [hx, 0.0]), ([hx, 0.0], [hx, head_end])]
}
