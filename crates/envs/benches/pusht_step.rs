//! Profiling target: 100,000 random PushT control steps in chunks of 10,000, with the share of substeps
//! that ran rapier's solver. Run with: `cargo bench -p vigil-envs --bench pusht_step`
//! (or `perf record -g target/release/deps/pusht_step-*`). For the A/B against gym-pusht use
//! `vigil bench pusht`.

use std::time::Instant;

use vigil_core::Env as _;
use vigil_envs::pusht::bench::Workload;
use vigil_envs::pusht::{PushTConfig, PushTEnv};

fn main() {
    let workload = Workload::random(100_000, 0, 0);
    let mut env = PushTEnv::new(PushTConfig::default());
    let mut episode = workload.first_episode_seed;
    env.reset(episode);
    let mut t = Instant::now();
    let (mut solved, mut skipped) = (0, 0);
    for (i, a) in workload.actions.iter().enumerate() {
        if env.step(a).map_or(true, |s| s.done()) {
            let (x, y) = env.solver_counts();
            solved += x;
            skipped += y;
            episode += 1;
            env.reset(episode);
        }
        if (i + 1) % 10_000 == 0 {
            let rate = 10_000.0 / t.elapsed().as_secs_f64();
            let share = solved as f64 / (solved + skipped).max(1) as f64;
            println!(
                "steps {:>6}: {rate:>8.0} steps/s, solver ran on {:.0} % of substeps",
                i + 1,
                100.0 * share
            );
            t = Instant::now();
            (solved, skipped) = (0, 0);
        }
    }
}
