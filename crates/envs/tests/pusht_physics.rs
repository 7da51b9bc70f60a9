//! Behaviour of the PushT physics: pushing moves the block, nothing moves it otherwise, determinism.

use vigil_core::Env as _;
use vigil_envs::pusht::{PhysicsConfig, PushTConfig, PushTEnv, Variation};

fn env_with(skip: bool) -> PushTEnv {
    PushTEnv::new(PushTConfig {
        physics: PhysicsConfig {
            skip_contact_free_substeps: skip,
            ..PhysicsConfig::default()
        },
        ..PushTConfig::default()
    })
}

#[test]
fn pushing_moves_the_block_and_free_motion_does_not() {
    let mut env = env_with(true);
    // Agent left of a block lying flat (angle 0) at (256, 300); the bar spans x in [196, 316].
    env.reset_to_state([120.0, 315.0, 256.0, 300.0, 0.0], false, 0)
        .unwrap();
    // Move away from the block: it must not move at all.
    for _ in 0..5 {
        let s = env.step(&[60.0, 100.0]).unwrap();
        assert_eq!(s.obs.state[2..5], [256.0, 300.0, 0.0]);
    }
    // Push the stem's end straight up, along the line through the centre of gravity (256, 345): the block
    // translates without turning. The stem ends at y = 420.
    env.reset_to_state([256.0, 470.0, 256.0, 300.0, 0.0], false, 0)
        .unwrap();
    let mut last = None;
    for _ in 0..15 {
        last = Some(env.step(&[256.0, 380.0]).unwrap());
    }
    let s = last.unwrap();
    let dy = 300.0 - s.obs.state[3];
    assert!(dy > 40.0, "block should have been pushed up, moved {dy}");
    let angle = s.info.block_pose.angle_rad;
    assert!(
        angle.abs() < 0.02 && (s.obs.state[2] - 256.0).abs() < 1.0,
        "a push through the centre of gravity does not turn: {:?}",
        s.obs.state
    );
    // The agent stops where it was sent, touching the stem's end (quasi-static: the block does not slide on).
    let agent_y = s.obs.state[1];
    assert!((agent_y - 380.0).abs() < 2.0, "agent at {agent_y}");
    let stem_end = s.obs.state[3] + 120.0;
    assert!(
        (stem_end - (agent_y - 15.0)).abs() < 1.5,
        "stem end {stem_end} vs agent top {}",
        agent_y - 15.0
    );
}

#[test]
fn off_centre_push_rotates_the_block() {
    let mut env = env_with(true);
    // Push the bar's right end upwards (from below, the stem side is +y): it should rotate.
    env.reset_to_state([300.0, 360.0, 256.0, 200.0, 0.0], false, 0)
        .unwrap();
    for _ in 0..15 {
        env.step(&[300.0, 150.0]).unwrap();
    }
    let a = env.sim_state().block.angle_rad;
    assert!(a.abs() > 0.1, "expected a rotation, angle {a}");
}

#[test]
fn skipping_contact_free_substeps_changes_nothing() {
    let actions: Vec<[f64; 2]> = (0..120)
        .map(|i| {
            let t = f64::from(i) * 0.21;
            [256.0 + 180.0 * t.cos(), 256.0 + 180.0 * (1.3 * t).sin()]
        })
        .collect();
    let mut skipped = 0;
    for seed in 0..5 {
        let mut a = env_with(true);
        let mut b = env_with(false);
        a.reset(seed);
        b.reset(seed);
        for act in &actions {
            let sa = a.step(act).unwrap();
            let sb = b.step(act).unwrap();
            // f32 rounding of the agent's integration (1e-4 px), amplified a little by contacts.
            for (x, y) in sa.obs.state.iter().zip(&sb.obs.state) {
                assert!(
                    (x - y).abs() < 0.5,
                    "seed {seed}: {:?} vs {:?}",
                    sa.obs.state,
                    sb.obs.state
                );
            }
            if sa.done() {
                break;
            }
        }
        skipped += a.solver_counts().1;
    }
    assert!(
        skipped > 100,
        "the fast path barely ran: {skipped} substeps"
    );
}

#[test]
fn same_seed_same_episode() {
    let run = |seed| {
        let mut env = env_with(true);
        let mut obs = env.reset(seed);
        let mut trace = vec![obs.state];
        for i in 0..60 {
            let target = [obs.state[2] + f64::from(i % 7) * 3.0, obs.state[3] - 10.0];
            let s = env.step(&target).unwrap();
            obs = s.obs;
            trace.push(obs.state);
        }
        trace
    };
    assert_eq!(run(7), run(7));
    assert_ne!(run(7), run(8));
}

#[test]
fn bad_actions_are_errors_not_panics() {
    let mut env = env_with(true);
    assert!(env.step(&[1.0, 2.0]).is_err(), "step before reset");
    env.reset(0);
    let e = env.step(&[f64::NAN, 1.0]).unwrap_err().to_string();
    assert!(e.contains("NaN") && e.contains("finite"), "{e}");
    let e = env.step(&[1.0, 2.0, 3.0]).unwrap_err().to_string();
    assert!(e.contains("[1.0, 2.0, 3.0]"), "{e}");
    assert!(
        env.reset_to_state([0.0, 0.0, f64::INFINITY, 0.0, 0.0], true, 0)
            .is_err()
    );
}

#[test]
fn episode_truncates_at_the_step_limit() {
    let mut env = PushTEnv::new(PushTConfig {
        max_episode_steps: 5,
        ..PushTConfig::default()
    });
    env.reset(3);
    for i in 0..5 {
        let s = env.step(&[30.0, 30.0]).unwrap();
        assert_eq!(s.truncated, i == 4);
    }
    assert!(
        env.step(&[30.0, 30.0]).is_err(),
        "stepping after the end is an error"
    );
}

#[test]
fn the_control_rate_follows_the_config() {
    let default = PushTConfig::default();
    assert_eq!(default.control_period_secs(), 0.1);
    assert_eq!(default.control_hz(), 10.0);
    assert_eq!(PushTEnv::new(default.clone()).control_hz(), 10.0);
    let coarse = PushTConfig {
        substeps_per_action: 5,
        ..default
    };
    assert!((PushTEnv::new(coarse).control_hz() - 20.0).abs() < 1e-9);
}

#[test]
fn a_shifted_centre_of_mass_turns_the_block_but_resets_it_where_the_default_does() {
    let env_on = |variation| {
        PushTEnv::new(PushTConfig {
            variation,
            ..PushTConfig::default()
        })
    };
    let (mut nominal, mut shifted) = (env_on(Variation::Default), env_on(Variation::CogShift));
    // Resets (gym-pusht's legacy placement) are the same but for rapier's f32 rounding of the settling
    // substep about another centre: the offset is invisible at reset.
    for seed in [0, 7, 1234] {
        let (a, b) = (nominal.reset(seed).state, shifted.reset(seed).state);
        let gap = a
            .iter()
            .zip(&b)
            .map(|(x, y)| (x - y).abs())
            .fold(0.0, f64::max);
        assert!(gap < 1e-3, "seed {seed}: {a:?} vs {b:?}");
    }
    // The stem push through the nominal centre (256, 345) that translates the default block straight
    // (`pushing_moves_the_block_and_free_motion_does_not`) turns the shifted one, each way by the sign of
    // its offset.
    let turn = |env: &mut PushTEnv, seed| {
        env.reset_to_state([256.0, 470.0, 256.0, 300.0, 0.0], false, seed)
            .unwrap();
        let offset = env.variation_params().cog_offset_px[0];
        let mut angle = 0.0;
        for _ in 0..15 {
            angle = env.step(&[256.0, 380.0]).unwrap().info.block_pose.angle_rad;
        }
        (offset, angle)
    };
    let (offset, angle) = turn(&mut nominal, 0);
    assert!(offset == 0.0 && angle.abs() < 0.02, "{offset} {angle}");
    let mut signs = std::collections::BTreeSet::new();
    for seed in 0..8 {
        let (offset, angle) = turn(&mut shifted, seed);
        assert!(
            (20.0..45.0).contains(&offset.abs()),
            "seed {seed}: offset {offset}"
        );
        assert!(
            angle.abs() > 0.05,
            "seed {seed}: offset {offset} turned it by {angle} only"
        );
        assert_eq!(
            offset.signum(),
            angle.signum(),
            "seed {seed}: {offset} {angle}"
        );
        signs.insert(offset > 0.0);
    }
    assert_eq!(signs.len(), 2, "both ends drawn in 8 seeds");
}
