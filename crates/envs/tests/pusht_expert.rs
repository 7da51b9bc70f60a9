//! The scripted PushT expert: it solves resets, is deterministic, goes round both sides of the block, its
//! quality tiers differ, and it returns valid actions from awkward states. Kept fast (release: a few seconds).

use std::sync::OnceLock;

use vigil_core::Env as _;
use vigil_envs::pusht::expert::{
    ApproachSide, EpisodeResult, ExpertConfig, PushTExpert, Quality, run_episode,
};
use vigil_envs::pusht::{Pose2, PushTConfig, PushTEnv, PushTState, WORLD_SIZE};

const HIGH_SEEDS: std::ops::Range<u64> = 0..6;

/// High-tier episodes on seeds 0..6, computed once and shared by the tests below.
fn high_results() -> &'static [EpisodeResult] {
    static RESULTS: OnceLock<Vec<EpisodeResult>> = OnceLock::new();
    RESULTS.get_or_init(|| {
        let mut env = PushTEnv::new(PushTConfig::default());
        let mut expert = PushTExpert::new(ExpertConfig::default(), 7);
        HIGH_SEEDS
            .map(|seed| run_episode(&mut env, &mut expert, seed))
            .collect()
    })
}

fn episode(quality: Quality, expert_seed: u64, seed: u64) -> EpisodeResult {
    let mut env = PushTEnv::new(PushTConfig::default());
    let mut expert = PushTExpert::new(ExpertConfig::with_quality(quality), expert_seed);
    run_episode(&mut env, &mut expert, seed)
}

fn in_world(a: [f64; 2]) -> bool {
    a.iter()
        .all(|v| v.is_finite() && (0.0..=WORLD_SIZE).contains(v))
}

#[test]
fn high_tier_solves_a_handful_of_resets() {
    for r in high_results() {
        assert!(
            r.success,
            "seed {}: max coverage {:.3} after {} steps",
            r.seed, r.max_coverage, r.steps
        );
        assert!(r.steps < 300 && r.max_coverage > 0.95);
        assert_eq!(r.actions.len(), r.steps);
        assert_eq!(r.states.len(), r.steps);
        assert_eq!(r.rewards.len(), r.steps);
        assert!(r.actions.iter().all(|a| in_world(*a)));
    }
}

#[test]
fn high_tier_plans_are_exact() {
    // The high tier replays its plans open-loop; the live env ends each primitive where the planner's clone
    // did, so the next primitive starts from the predicted error.
    for r in high_results() {
        for w in r.primitives.windows(2) {
            assert!(!w[0].predicted_success);
            let (predicted, actual) = (w[0].predicted_cost, w[1].cost_before);
            assert!(
                (predicted - actual).abs() < 1e-9,
                "seed {}: predicted {predicted}, got {actual}",
                r.seed
            );
        }
        assert!(r.primitives.last().is_some_and(|p| p.predicted_success));
    }
}

#[test]
fn approaches_go_round_both_sides() {
    let mut clockwise = 0;
    let mut counter = 0;
    let mut drawn = 0;
    for r in high_results() {
        let c = r.side_counts();
        clockwise += c.clockwise;
        counter += c.counter_clockwise;
        drawn += r.primitives.iter().filter(|p| p.side_drawn).count();
        for p in &r.primitives {
            if p.side_drawn {
                assert_ne!(p.side, ApproachSide::Direct);
            }
        }
    }
    assert!(
        clockwise >= 3 && counter >= 3,
        "clockwise {clockwise}, counter-clockwise {counter}"
    );
    assert!(drawn >= 1, "no side was ever drawn at random");
}

#[test]
fn same_config_and_seed_give_the_same_actions() {
    let a = &high_results()[3];
    let b = episode(Quality::High, 7, 3);
    assert_eq!(a.actions, b.actions);
    assert_eq!(a.primitives, b.primitives);
    // Noisy tiers too: all their randomness comes from the seeded stream.
    let m1 = episode(Quality::Medium, 11, 4);
    let m2 = episode(Quality::Medium, 11, 4);
    assert_eq!(m1.actions, m2.actions);
    // Another expert seed samples other candidates.
    let other = episode(Quality::High, 8, 3);
    assert_ne!(a.actions, other.actions);
}

#[test]
fn lower_quality_plays_differently_and_worse() {
    let seeds = 0..3;
    let mut high_path = 0.0;
    let mut low_path = 0.0;
    let mut high_steps = 0;
    let mut low_steps = 0;
    for seed in seeds {
        let high = &high_results()[seed as usize];
        let low = episode(Quality::Low, 7, seed);
        assert_ne!(high.actions, low.actions);
        assert!(low.actions.iter().all(|a| in_world(*a)));
        high_path += high.action_path_length();
        low_path += low.action_path_length();
        high_steps += high.steps;
        low_steps += low.steps;
    }
    assert!(
        low_path > 1.2 * high_path,
        "action path: low {low_path:.0} px, high {high_path:.0} px"
    );
    assert!(
        low_steps > high_steps,
        "steps: low {low_steps}, high {high_steps}"
    );
}

#[test]
fn awkward_states_still_get_valid_actions() {
    // [agent x, agent y, block x, block y, angle]: block against each wall and in a corner, agent pinned
    // between block and wall, agent overlapping the block, agent in a corner.
    let states = [
        [256.0, 256.0, 30.0, 200.0, 0.0],
        [256.0, 256.0, 480.0, 300.0, 3.0],
        [256.0, 256.0, 250.0, 10.0, 1.5],
        [256.0, 256.0, 250.0, 470.0, -1.5],
        [30.0, 30.0, 20.0, 20.0, 0.8],
        [25.0, 300.0, 60.0, 260.0, 0.0],
        [256.0, 300.0, 256.0, 256.0, 0.0],
        [500.0, 500.0, 256.0, 256.0, 2.0],
    ];
    let mut env = PushTEnv::new(PushTConfig::default());
    for (i, s) in states.iter().enumerate() {
        for quality in [Quality::High, Quality::Low] {
            env.reset_to_state(*s, false, 0).unwrap();
            let mut expert = PushTExpert::new(ExpertConfig::with_quality(quality), i as u64);
            for _ in 0..25 {
                let a = expert.act(&env);
                assert!(in_world(a), "state {s:?}: action {a:?}");
                if env.step(&a).unwrap().done() {
                    break;
                }
            }
        }
    }
    // After the episode ended, and before any reset, `act` still answers.
    let mut expert = PushTExpert::new(ExpertConfig::default(), 0);
    assert!(in_world(expert.act(&PushTEnv::new(PushTConfig::default()))));
    let r = run_episode(&mut env, &mut expert, 9);
    assert!(r.steps > 0);
    assert!(in_world(expert.act(&env)));
}

#[test]
fn replans_when_the_env_is_reset_or_the_block_moves() {
    let mut env = PushTEnv::new(PushTConfig::default());
    let mut expert = PushTExpert::new(ExpertConfig::default(), 1);
    env.reset(0);
    for _ in 0..3 {
        let a = expert.act(&env);
        env.step(&a).unwrap();
    }
    assert_eq!(expert.primitives().len(), 1);
    // Someone moves the block mid-primitive (the step counter is kept): the stale plan is dropped.
    let s = env.sim_state();
    let moved = PushTState {
        block: Pose2::new(s.block.x + 40.0, s.block.y, s.block.angle_rad),
        ..s
    };
    env.set_sim_state(&moved);
    let a = expert.act(&env);
    assert_eq!(expert.primitives().len(), 2);
    env.step(&a).unwrap();
    // A reset under the expert's feet (without `expert.reset()`): it plans afresh.
    env.reset(1);
    expert.act(&env);
    assert_eq!(expert.primitives().len(), 3);
    assert_eq!(expert.primitives()[2].start_step, 0);
}

#[test]
fn config_round_trips_and_validates() {
    let c = ExpertConfig::with_quality(Quality::Medium);
    let json = serde_json::to_string(&c).unwrap();
    assert!(json.contains("\"quality\":\"medium\""), "{json}");
    let back: ExpertConfig = serde_json::from_str(&json).unwrap();
    assert_eq!(back, c);
    let partial: ExpertConfig =
        serde_json::from_str(r#"{"quality": "low", "candidates": 32}"#).unwrap();
    assert_eq!((partial.quality, partial.candidates), (Quality::Low, 32));
    assert!(serde_json::from_str::<ExpertConfig>(r#"{"nope": 1}"#).is_err());
    assert!(ExpertConfig::default().validate().is_ok());
    let bad = ExpertConfig {
        candidates: 0,
        ..ExpertConfig::default()
    };
    assert!(
        bad.validate()
            .unwrap_err()
            .to_string()
            .contains("candidates")
    );
    let bad = ExpertConfig {
        min_push_step_px: 10.0,
        ..ExpertConfig::default()
    };
    assert!(bad.validate().is_err());
    for q in Quality::ALL {
        assert_eq!(Quality::from_name(q.name()).unwrap(), q);
        assert_eq!(q.to_string(), q.name());
    }
    let err = Quality::from_name("best").unwrap_err().to_string();
    assert!(err.contains("best") && err.contains("medium"), "{err}");
    // An out-of-range config still runs (clamped).
    let mut env = PushTEnv::new(PushTConfig::default());
    env.reset(2);
    let wild = ExpertConfig {
        candidates: 0,
        transit_step_px: f64::NAN,
        corner_fraction: 7.0,
        ..ExpertConfig::default()
    };
    let mut expert = PushTExpert::new(wild, 0);
    assert!(in_world(expert.act(&env)));
}
