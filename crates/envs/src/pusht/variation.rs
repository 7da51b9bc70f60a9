//! Named, seeded variations of PushT for in- and out-of-distribution tests.
//!
//! A variation draws its physical parameters ([`VariationParams`]) from its own random stream, derived from the
//! reset seed, so the reset itself (agent and block poses) stays gym-pusht's for that seed.

use rand::Rng as _;
use serde::{Deserialize, Serialize};

use super::geometry::{GOAL_POSE, Pose2, TShape};
use crate::{EnvError, Result};

/// The physical parameters an episode runs with.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct VariationParams {
    /// The T's shape (per-axis scale).
    pub shape: TShape,
    /// Block mass. The moment of inertia is the reference's formula at this mass and shape, so a mass shift
    /// changes how much a push rotates rather than translates the block.
    pub block_mass: f64,
    /// Coulomb friction coefficient between the agent and the block (the reference has 0).
    pub agent_block_friction: f64,
    /// The goal pose the block must cover ([`GOAL_POSE`] except in `goal-shift`). Rendered in every frame;
    /// not part of the policy's keypoint observation.
    #[serde(default = "default_goal")]
    pub goal: Pose2,
    /// Where the block's centre of mass sits relative to the reference's `(0, 45)`, in the block frame,
    /// pixels (`[0, 0]` except in `cog-shift`). Only the dynamics see it: the mass and moment of inertia
    /// stay the same (the mass is redistributed), resets place the block as without the offset
    /// (gym-pusht's placement rotates about the *nominal* centre; the settling substep differs by `f32`
    /// rounding), and neither the keypoint observation nor the rendered frames show it. Omitted from
    /// JSON when zero.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub cog_offset_px: [f64; 2],
}

fn default_goal() -> Pose2 {
    GOAL_POSE
}

#[allow(clippy::trivially_copy_pass_by_ref)] // (serde's skip_serializing_if passes a reference)
fn is_zero(v: &[f64; 2]) -> bool {
    *v == [0.0, 0.0]
}

impl Default for VariationParams {
    fn default() -> Self {
        Self {
            shape: TShape::default(),
            block_mass: 1.0,
            agent_block_friction: 0.0,
            goal: GOAL_POSE,
            cog_offset_px: [0.0, 0.0],
        }
    }
}

/// A named variation.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Variation {
    /// gym-pusht 0.1.8 exactly: unit T, mass 1, frictionless.
    Default,
    /// Sentinel's in-distribution PushT: uniform T scale `s ~ U(1.0, 1.3)`.
    ScaleId,
    /// Sentinel's out-of-distribution PushT: non-uniform scale, each axis in `U(1.0, 2.0)`, aspect ratio
    /// `max/min <= 1.33` (rejection sampled).
    ScaleOod,
    /// Block mass `U(2, 4)` instead of 1 (inertia by the reference's formula at that mass).
    MassShift,
    /// Agent-block contact friction `U(0.3, 0.8)` instead of 0.
    FrictionShift,
    /// A task-progression failure split: the goal moves (centre 80-140 px away from the usual one, turned
    /// by `U(pi/2, 3pi/2)`) and success is coverage of the new goal. The frames show it; a keypoint policy
    /// does not see it, so it confidently pushes the block to the usual goal.
    GoalShift,
    /// The block's centre of mass moved `U(20, 45)` px along the bar towards one of its ends (either,
    /// 50/50), mass and inertia unchanged: the same pushes turn the block differently, and a keypoint
    /// policy cannot see why (the thesis's TuckBox shift, a changed mass distribution, on PushT).
    CogShift,
}

impl Variation {
    /// Every variation, in display order.
    pub const ALL: [Self; 7] = [
        Self::Default,
        Self::ScaleId,
        Self::ScaleOod,
        Self::MassShift,
        Self::FrictionShift,
        Self::GoalShift,
        Self::CogShift,
    ];

    /// The command-line name.
    pub fn name(self) -> &'static str {
        match self {
            Self::Default => "default",
            Self::ScaleId => "scale-id",
            Self::ScaleOod => "scale-ood",
            Self::MassShift => "mass-shift",
            Self::FrictionShift => "friction-shift",
            Self::GoalShift => "goal-shift",
            Self::CogShift => "cog-shift",
        }
    }

    /// One line on what it changes.
    pub fn description(self) -> &'static str {
        match self {
            Self::Default => "gym-pusht 0.1.8: unit T, mass 1, frictionless contacts",
            Self::ScaleId => "Sentinel in-distribution: uniform T scale U(1.0, 1.3)",
            Self::ScaleOod => {
                "Sentinel out-of-distribution: per-axis T scale U(1.0, 2.0), aspect ratio <= 1.33"
            }
            Self::MassShift => "block mass U(2, 4) (inertia by the reference formula)",
            Self::FrictionShift => "agent-block friction U(0.3, 0.8)",
            Self::GoalShift => {
                "goal moved 80-140 px and turned by U(pi/2, 3pi/2) (a task-progression failure split)"
            }
            Self::CogShift => {
                "block's centre of mass moved U(20, 45) px along the bar, either way (mass, inertia unchanged)"
            }
        }
    }

    /// Whether policies trained on `default` or `scale-id` data see this variation as in-distribution.
    pub fn in_distribution(self) -> bool {
        matches!(self, Self::Default | Self::ScaleId)
    }

    /// Parses a command-line name.
    ///
    /// # Errors
    /// [`EnvError::UnknownVariation`] listing the known names.
    pub fn from_name(name: &str) -> Result<Self> {
        Self::ALL
            .into_iter()
            .find(|v| v.name() == name)
            .ok_or_else(|| EnvError::UnknownVariation {
                name: name.to_owned(),
                known: Self::ALL
                    .iter()
                    .map(|v| v.name())
                    .collect::<Vec<_>>()
                    .join(", "),
            })
    }

    /// Draws the episode's parameters for a reset seed (deterministic).
    pub fn sample(self, seed: u64) -> VariationParams {
        let mut rng = vigil_core::rng::seeded(vigil_core::rng::derive_seed(seed, 0x7661_7269)); // "vari"
        let mut p = VariationParams::default();
        match self {
            Self::Default => {}
            Self::ScaleId => {
                let s = rng.random_range(1.0..1.3);
                p.shape = TShape {
                    scale_x: s,
                    scale_y: s,
                };
            }
            Self::ScaleOod => loop {
                let sx: f64 = rng.random_range(1.0..2.0);
                let sy: f64 = rng.random_range(1.0..2.0);
                if sx.max(sy) / sx.min(sy) <= 1.33 {
                    p.shape = TShape {
                        scale_x: sx,
                        scale_y: sy,
                    };
                    break;
                }
            },
            Self::MassShift => p.block_mass = rng.random_range(2.0..4.0),
            Self::FrictionShift => p.agent_block_friction = rng.random_range(0.3..0.8),
            Self::GoalShift => {
                let distance_px: f64 = rng.random_range(80.0..140.0);
                let direction_rad: f64 = rng.random_range(0.0..std::f64::consts::TAU);
                let turn_rad: f64 = rng
                    .random_range(std::f64::consts::FRAC_PI_2..3.0 * std::f64::consts::FRAC_PI_2);
                let (sin, cos) = direction_rad.sin_cos();
                p.goal = Pose2::new(
                    (GOAL_POSE.x + distance_px * cos).clamp(140.0, 372.0),
                    (GOAL_POSE.y + distance_px * sin).clamp(140.0, 372.0),
                    (GOAL_POSE.angle_rad + turn_rad).rem_euclid(std::f64::consts::TAU),
                );
            }
            Self::CogShift => {
                let along_bar_px: f64 = rng.random_range(20.0..45.0);
                let sign = if rng.random_bool(0.5) { 1.0 } else { -1.0 };
                p.cog_offset_px = [sign * along_bar_px, 0.0];
            }
        }
        p
    }
}

impl std::fmt::Display for Variation {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for Variation {
    type Err = EnvError;
    fn from_str(s: &str) -> Result<Self> {
        Self::from_name(s)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip_and_unknown_is_an_error() {
        for v in Variation::ALL {
            assert_eq!(Variation::from_name(v.name()).unwrap(), v);
        }
        let err = Variation::from_name("nope").unwrap_err().to_string();
        assert!(err.contains("nope") && err.contains("scale-ood"), "{err}");
    }

    #[test]
    fn samples_are_seeded_and_in_range() {
        for seed in 0..200 {
            let id = Variation::ScaleId.sample(seed);
            assert!((1.0..1.3).contains(&id.shape.scale_x) && id.shape.scale_x == id.shape.scale_y);
            let ood = Variation::ScaleOod.sample(seed);
            let (a, b) = (ood.shape.scale_x, ood.shape.scale_y);
            assert!(
                (1.0..2.0).contains(&a) && (1.0..2.0).contains(&b) && a.max(b) / a.min(b) <= 1.33
            );
            assert_eq!(ood, Variation::ScaleOod.sample(seed));
        }
        assert_eq!(Variation::Default.sample(3), VariationParams::default());
        for seed in 0..200 {
            let g = Variation::GoalShift.sample(seed).goal;
            let moved = (g.x - GOAL_POSE.x).hypot(g.y - GOAL_POSE.y);
            assert!(moved > 50.0 && (140.0..=372.0).contains(&g.x), "{g:?}");
            let turn = (g.angle_rad - GOAL_POSE.angle_rad).rem_euclid(std::f64::consts::TAU);
            assert!((1.5..4.8).contains(&turn), "{g:?}");
            assert_eq!(Variation::GoalShift.sample(seed).shape, TShape::default());
            let cog = Variation::CogShift.sample(seed);
            assert!(
                (20.0..45.0).contains(&cog.cog_offset_px[0].abs()) && cog.cog_offset_px[1] == 0.0
            );
            assert_eq!(cog.shape, TShape::default());
        }
        // Zero offsets stay out of JSON (older records read back unchanged).
        let json = serde_json::to_value(VariationParams::default()).unwrap();
        assert!(json.get("cog_offset_px").is_none(), "{json}");
    }
}
