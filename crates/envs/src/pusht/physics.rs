//! The PushT rigid-body world on rapier2d.
//!
//! Matches gym-pusht 0.1.8's pymunk world where the engines allow (see `results/pusht-fidelity.md`):
//! zero gravity; walls as capsules (5,5)-(506,506) of radius 2; a kinematic circular agent (r = 15) driven
//! by the PD law `acc = k_p (target - pos) + k_v (0 - vel)` at every 0.01 s substep; a dynamic T block of
//! mass 1 with the reference's centre of gravity (0, 45) and moment of inertia (3000); frictionless,
//! inelastic contacts; and the block's velocity zeroed before every substep (what pymunk's `damping = 0`
//! does), so the block moves only while it is pushed (quasi-static pushing).

use rapier2d::prelude::*;

use super::geometry::{Pose2, TShape};
use super::variation::VariationParams;

/// The agent's radius, pixels.
pub const AGENT_RADIUS: f64 = 15.0;
/// Where `reset` puts the agent before placing the drawn state (the reference's `(256, 400)`).
const AGENT_START: [f64; 2] = [256.0, 400.0];
/// Where the reference builds the block before placing the drawn state.
const BLOCK_START: Pose2 = Pose2::new(256.0, 300.0, 0.0);
/// Wall segments of the reference (endpoints, pixels) and their radius.
const WALLS: [([f32; 2], [f32; 2]); 4] = [
    ([5.0, 506.0], [5.0, 5.0]),
    ([5.0, 5.0], [506.0, 5.0]),
    ([506.0, 5.0], [506.0, 506.0]),
    ([5.0, 506.0], [506.0, 506.0]),
];
const WALL_RADIUS: f32 = 2.0;

/// Physics settings (serde; defaults are the reference's).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PhysicsConfig {
    /// Substep length, seconds (reference: 0.01, i.e. 100 Hz).
    pub dt_secs: f64,
    /// PD position gain of the agent (reference: 100).
    pub k_p: f64,
    /// PD velocity gain of the agent (reference: 20).
    pub k_v: f64,
    /// Fraction of the block's velocity kept per second, as pymunk's `space.damping` (reference: 0, the
    /// velocity is zeroed every substep).
    pub block_damping: f64,
    /// rapier solver iterations per substep (rapier's default, 4; each is a sub-substep of its TGS-soft
    /// solver). pymunk's 10 are Gauss-Seidel sweeps, not the same thing; 4 gives the same fidelity as 10 here
    /// (`results/pusht-fidelity.md`) at about twice the speed.
    pub solver_iterations: usize,
    /// rapier's length unit in pixels (scales its tolerances: allowed penetration 0.005 units, predictive
    /// contact distance 0.02 units). 20 px puts the allowed penetration at pymunk's collision slop (0.1 px).
    pub length_unit_px: f64,
    /// Skip the rigid-body solver on substeps where the agent provably cannot touch the block and the block
    /// touches no wall: nothing but the agent moves then, and it moves by the same formula (rapier's solver
    /// integrates in several sub-substeps, the fast path in one, so results differ by `f32` rounding only; a
    /// test bounds the difference over whole episodes).
    pub skip_contact_free_substeps: bool,
}

impl Default for PhysicsConfig {
    fn default() -> Self {
        Self {
            dt_secs: 0.01,
            k_p: 100.0,
            k_v: 20.0,
            block_damping: 0.0,
            solver_iterations: 4,
            length_unit_px: 20.0,
            skip_contact_free_substeps: true,
        }
    }
}

/// The rapier world and the handles of its two moving bodies.
pub(crate) struct Physics {
    config: PhysicsConfig,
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
    agent: RigidBodyHandle,
    block: RigidBodyHandle,
    block_bounding_radius: f64,
    shape: TShape,
    local_rects: [[[f64; 2]; 4]; 2],
    local_cog: [f64; 2],
    /// Substeps on which the solver ran / was skipped (diagnostics).
    pub(crate) solver_substeps: u64,
    pub(crate) skipped_substeps: u64,
}

fn v(x: f64, y: f64) -> Vector {
    Vector::new(x as f32, y as f32)
}

impl Physics {
    /// Builds the world for one episode's parameters, with the bodies at the reference's start poses.
    pub(crate) fn new(config: PhysicsConfig, variation: &VariationParams) -> Self {
        let mut params = IntegrationParameters {
            dt: config.dt_secs as f32,
            ..IntegrationParameters::default()
        };
        params.num_solver_iterations = config.solver_iterations.max(1);
        params.length_unit = config.length_unit_px as f32;

        let mut bodies = RigidBodySet::new();
        let mut colliders = ColliderSet::new();

        let walls = bodies.insert(RigidBodyBuilder::fixed());
        for (a, b) in WALLS {
            colliders.insert_with_parent(
                ColliderBuilder::capsule_from_endpoints(
                    Vector::new(a[0], a[1]),
                    Vector::new(b[0], b[1]),
                    WALL_RADIUS,
                )
                .friction(0.0)
                .restitution(0.0),
                walls,
                &mut bodies,
            );
        }

        let agent = bodies.insert(
            RigidBodyBuilder::kinematic_velocity_based()
                .translation(v(AGENT_START[0], AGENT_START[1]))
                .can_sleep(false),
        );
        colliders.insert_with_parent(
            ColliderBuilder::ball(AGENT_RADIUS as f32)
                .friction(variation.agent_block_friction as f32)
                .friction_combine_rule(CoefficientCombineRule::Max)
                .restitution(0.0),
            agent,
            &mut bodies,
        );

        let shape: TShape = variation.shape;
        // (placement uses the nominal centre; the dynamics the shifted one: `VariationParams::cog_offset_px`)
        let local_cog = shape.local_center_of_gravity();
        let [dx, dy] = variation.cog_offset_px;
        let mass_props = MassProperties::new(
            v(local_cog[0] + dx, local_cog[1] + dy),
            variation.block_mass as f32,
            shape.reference_inertia(variation.block_mass) as f32,
        );
        let block = bodies.insert(
            RigidBodyBuilder::dynamic()
                .pose(Pose::new(
                    v(BLOCK_START.x, BLOCK_START.y),
                    BLOCK_START.angle_rad as f32,
                ))
                .additional_mass_properties(mass_props)
                .allow_fast_rotation(true)
                // A sleeping block would answer a push one substep late; pymunk's block never sleeps.
                .can_sleep(false),
        );
        for rect in shape.local_rects() {
            let cx = f64::midpoint(rect[0][0], rect[2][0]);
            let cy = f64::midpoint(rect[0][1], rect[2][1]);
            let hx = (rect[2][0] - rect[0][0]) / 2.0;
            let hy = (rect[2][1] - rect[0][1]) / 2.0;
            colliders.insert_with_parent(
                ColliderBuilder::cuboid(hx as f32, hy as f32)
                    .translation(v(cx, cy))
                    .density(0.0)
                    .friction(0.0)
                    .restitution(0.0),
                block,
                &mut bodies,
            );
        }

        Self {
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
            agent,
            block,
            block_bounding_radius: shape.bounding_radius(),
            shape,
            local_rects: shape.local_rects(),
            local_cog,
            solver_substeps: 0,
            skipped_substeps: 0,
        }
    }

    /// Puts the agent (at rest) and the block (at rest, body origin at `block`) exactly where given.
    pub(crate) fn place(&mut self, agent_xy: [f64; 2], block: Pose2) {
        let a = &mut self.bodies[self.agent];
        a.set_translation(v(agent_xy[0], agent_xy[1]), true);
        a.set_linvel(Vector::ZERO, true);
        let b = &mut self.bodies[self.block];
        b.set_position(Pose::new(v(block.x, block.y), block.angle_rad as f32), true);
        b.set_linvel(Vector::ZERO, true);
        b.set_angvel(0.0, true);
    }

    /// Where gym-pusht's `_set_state` leaves the block's body origin for a state `(x, y, angle)`: pymunk sets
    /// the position first (with the angle still 0, so the centre of gravity lands at `(x, y) + cog`), then the
    /// angle, which rotates the body about its centre of gravity.
    pub(crate) fn legacy_block_pose(&self, x: f64, y: f64, angle_rad: f64) -> Pose2 {
        let cog_world = [x + self.local_cog[0], y + self.local_cog[1]];
        let (s, c) = angle_rad.sin_cos();
        let rotated = [
            c * self.local_cog[0] - s * self.local_cog[1],
            s * self.local_cog[0] + c * self.local_cog[1],
        ];
        Pose2::new(
            cog_world[0] - rotated[0],
            cog_world[1] - rotated[1],
            angle_rad,
        )
    }

    /// One substep towards the agent's target position.
    pub(crate) fn substep(&mut self, target: [f64; 2]) {
        let dt = self.config.dt_secs;
        let (pos, vel) = (self.agent_position(), self.agent_velocity());
        let acc = [
            self.config.k_p * (target[0] - pos[0]) + self.config.k_v * (0.0 - vel[0]),
            self.config.k_p * (target[1] - pos[1]) + self.config.k_v * (0.0 - vel[1]),
        ];
        let new_vel = [vel[0] + acc[0] * dt, vel[1] + acc[1] * dt];
        self.bodies[self.agent].set_linvel(v(new_vel[0], new_vel[1]), true);

        let retain = if self.config.block_damping > 0.0 {
            self.config.block_damping.powf(dt)
        } else {
            0.0
        };
        let b = &mut self.bodies[self.block];
        let (lv, av) = (b.linvel(), b.angvel());
        b.set_linvel(lv * retain as f32, true);
        b.set_angvel(av * retain as f32, true);

        if self.config.skip_contact_free_substeps
            && retain == 0.0
            && self.contact_free(pos, new_vel)
        {
            // Only the agent moves; integrate it as rapier would.
            let p = self.bodies[self.agent].translation();
            let step = v(new_vel[0], new_vel[1]) * dt as f32;
            self.bodies[self.agent].set_translation(p + step, false);
            self.skipped_substeps += 1;
            return;
        }
        self.pipeline.step(
            Vector::ZERO,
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
        self.solver_substeps += 1;
    }

    /// Zero-time pipeline step (re-runs collision detection after a teleport), then one real substep with
    /// the agent held in place: what gym-pusht's `_set_state` does after placing the bodies.
    pub(crate) fn settle(&mut self) {
        let pos = self.agent_position();
        // Agent at rest: the PD law with target = position keeps it at rest.
        let saved = self.config.skip_contact_free_substeps;
        self.config.skip_contact_free_substeps = false;
        self.substep(pos);
        self.config.skip_contact_free_substeps = saved;
    }

    /// True when, this substep, the agent cannot come near the block and the block is clear of the walls.
    fn contact_free(&self, agent_pos: [f64; 2], agent_vel: [f64; 2]) -> bool {
        let travel = agent_vel[0].hypot(agent_vel[1]) * self.config.dt_secs;
        let margin = 1.0 + 4.0 * f64::from(self.params.prediction_distance());
        let gap = self.shape.distance_to_point(&self.block_pose(), agent_pos);
        if gap <= AGENT_RADIUS + travel + margin {
            return false;
        }
        // The block touches no wall: every corner is clear of the walls' inner faces (5 + 2, 506 - 2).
        let pose = self.block_pose();
        let lo = 5.0 + f64::from(WALL_RADIUS) + margin;
        let hi = 506.0 - f64::from(WALL_RADIUS) - margin;
        self.local_rects.iter().flatten().all(|v| {
            let w = pose.transform_point(*v);
            (lo..=hi).contains(&w[0]) && (lo..=hi).contains(&w[1])
        })
    }

    /// Agent position, pixels.
    pub(crate) fn agent_position(&self) -> [f64; 2] {
        let t = self.bodies[self.agent].translation();
        [f64::from(t.x), f64::from(t.y)]
    }

    /// Agent velocity, pixels per second.
    pub(crate) fn agent_velocity(&self) -> [f64; 2] {
        let l = self.bodies[self.agent].linvel();
        [f64::from(l.x), f64::from(l.y)]
    }

    /// The block's body-origin pose (angle in `(-pi, pi]`).
    pub(crate) fn block_pose(&self) -> Pose2 {
        let b = &self.bodies[self.block];
        let t = b.translation();
        Pose2::new(
            f64::from(t.x),
            f64::from(t.y),
            f64::from(b.rotation().angle()),
        )
    }
}

impl Clone for Physics {
    /// A full copy of the world (the pipeline's scratch buffers are made anew): planners simulate from it.
    fn clone(&self) -> Self {
        Self {
            config: self.config,
            params: self.params,
            pipeline: PhysicsPipeline::new(),
            islands: self.islands.clone(),
            broad_phase: self.broad_phase.clone(),
            narrow_phase: self.narrow_phase.clone(),
            bodies: self.bodies.clone(),
            colliders: self.colliders.clone(),
            impulse_joints: self.impulse_joints.clone(),
            multibody_joints: self.multibody_joints.clone(),
            soft_bodies: self.soft_bodies.clone(),
            ccd: self.ccd.clone(),
            agent: self.agent,
            block: self.block,
            block_bounding_radius: self.block_bounding_radius,
            shape: self.shape,
            local_rects: self.local_rects,
            local_cog: self.local_cog,
            solver_substeps: self.solver_substeps,
            skipped_substeps: self.skipped_substeps,
        }
    }
}

impl Physics {
    /// Sets the agent's velocity (pixels per second), for restoring saved states.
    pub(crate) fn set_agent_velocity(&mut self, vel: [f64; 2]) {
        self.bodies[self.agent].set_linvel(v(vel[0], vel[1]), true);
    }
}
