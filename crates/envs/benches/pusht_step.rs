//! Profiling target: random PushT rollouts. Run with: `cargo bench -p vigil-envs --bench pusht_step`.
use rand::Rng as _;
use vigil_core::Env as _;
fn main() {
    let c = vigil_envs::pusht::PushTConfig::default();
    let t = vigil_envs::pusht::bench::random_rollout(&c, 100_000, 0);
    println!("{t:?}");
    let mut env = vigil_envs::pusht::PushTEnv::new(c);
    let mut rng = vigil_core::rng::seeded(0);
    env.reset(0);
    let (mut solved, mut skipped) = (0, 0);
    for i in 0..20_000u64 {
        let a = [rng.random_range(0.0..512.0), rng.random_range(0.0..512.0)];
        if env.step(&a).map_or(true, |s| s.done()) {
            let (x, y) = env.solver_counts();
            solved += x;
            skipped += y;
            env.reset(i);
        }
    }
    println!("solver substeps {solved}, skipped {skipped}");
}
