//! Resets match gym-pusht 0.1.8 seed for seed: the numpy generator, the draw order, the legacy placement.
//!
//! Fixture: `tests/fixtures/gym_pusht_resets.json`, written by `scripts/fixtures/gym_pusht_resets.py` with
//! gym-pusht itself (`bash scripts/fidelity/setup.sh` makes the venv it runs in).

use serde_json::Value;
use vigil_core::Env as _;
use vigil_core::rng::{NumpyGenerator, SeedSequence};
use vigil_envs::pusht::{AGENT_RADIUS, GOAL_POSE, Pose2, PushTConfig, PushTEnv, TShape};

fn fixture() -> Value {
    let text = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/fixtures/gym_pusht_resets.json"
    ))
    .expect("fixture present");
    serde_json::from_str(&text).expect("fixture is JSON")
}

fn u64s(v: &Value) -> Vec<u64> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|s| s.as_str().unwrap().parse().unwrap())
        .collect()
}

#[test]
fn numpy_pcg64_and_seed_sequence_are_bit_exact() {
    let f = fixture();
    let raw = f["raw_generator"].as_array().unwrap();
    assert!(raw.len() >= 2);
    for entry in raw {
        let seed = entry["seed"].as_u64().unwrap();
        let state = SeedSequence::new(u128::from(seed)).generate_state_u64(4);
        assert_eq!(
            state,
            u64s(&entry["seed_sequence_generate_state_4_u64"]),
            "seed {seed}"
        );
        let mut g = NumpyGenerator::from_seed(seed);
        let ours: Vec<u64> = (0..8).map(|_| g.next_u64()).collect();
        assert_eq!(ours, u64s(&entry["pcg64_random_raw_8"]), "seed {seed}");
    }
}

#[test]
fn reset_draws_and_places_as_gym_pusht() {
    let f = fixture();
    let resets = f["resets"].as_array().unwrap();
    assert!(resets.len() >= 40);
    let mut env = PushTEnv::new(PushTConfig::default());
    for r in resets {
        let seed = r["seed"].as_u64().unwrap();
        let sampled: Vec<f64> = r["sampled"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_f64().unwrap())
            .collect();
        let ours = PushTEnv::sample_reset_state(seed);
        assert_eq!(ours.to_vec(), sampled, "seed {seed}: sampled values");

        let obs = env.reset(seed);
        let want: Vec<f64> = r["obs_after_reset"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_f64().unwrap())
            .collect();
        // f32 physics: positions to ~1e-4 px, angles to ~1e-6 rad. A block drawn overlapping a wall is pushed
        // out by the settling substep, and the two engines push differently: looser there.
        let cog_x = sampled[2];
        let cog_y = sampled[3] + 45.0;
        let near_wall = [cog_x, cog_y]
            .iter()
            .any(|c| *c < 5.0 + 2.0 + 77.0 || *c > 506.0 - 2.0 - 77.0);
        // Likewise when the agent is drawn overlapping the block: pymunk resolves the overlap one substep
        // later than rapier (it integrates positions before solving contacts).
        let placed = Pose2::new(want[2], want[3], want[4]);
        let gap = TShape::default().distance_to_point(&placed, [sampled[0], sampled[1]]);
        let near_wall = near_wall || gap < AGENT_RADIUS + 1.0;
        for (i, (a, b)) in obs.state.iter().zip(&want).enumerate() {
            let tol = match (near_wall, i == 4) {
                (false, true) => 1e-5,
                (false, false) => 1e-3,
                (true, true) => 0.02,
                (true, false) => 1.0,
            };
            let d = (a - b).abs().min(if i == 4 {
                std::f64::consts::TAU - (a - b).abs()
            } else {
                f64::INFINITY
            });
            assert!(d < tol, "seed {seed}: obs[{i}] = {a} vs gym-pusht {b}");
        }
        let cov = r["coverage_after_reset"].as_f64().unwrap();
        // Our coverage of gym-pusht's pose agrees with shapely's to f32 precision...
        let ours = TShape::default().coverage(&placed, &GOAL_POSE);
        assert!(
            (ours - cov).abs() < 1e-5,
            "seed {seed}: coverage of gym's pose {ours} vs {cov}"
        );
        // ... and the env's own pose gives nearly the same coverage.
        let tol = if near_wall { 0.01 } else { 1e-4 };
        assert!(
            (env.coverage() - cov).abs() < tol,
            "seed {seed}: coverage {} vs {cov}",
            env.coverage()
        );
    }
}
