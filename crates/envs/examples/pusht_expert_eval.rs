//! Measures the scripted PushT expert: success rate, coverage, steps and time per episode.
//!
//! Run with: `cargo run --release -p vigil-envs --example pusht_expert_eval -- [--quality high|medium|low]
//! [--variation default|scale-id|...] [--seeds 0..100] [--verbose] [--trace]`
//!
//! Episodes run one after another on one thread, so the seconds per episode are single-threaded numbers.
//! `--verbose` prints every episode (failures are always printed), `--trace` every primitive.
//!
//! The numbers measured with it are in the module docs of `vigil_envs::pusht::expert`.

use std::time::Instant;

use vigil_envs::pusht::expert::{
    EpisodeResult, ExpertConfig, PushTExpert, Quality, SideCounts, run_episode,
};
use vigil_envs::pusht::{PushTConfig, PushTEnv, Variation};

fn print_trace(r: &EpisodeResult) {
    for (i, p) in r.primitives.iter().enumerate() {
        let end = r.primitives.get(i + 1).map_or(r.steps, |q| q.start_step);
        let actual = r.primitives.get(i + 1).map_or(f64::NAN, |q| q.cost_before);
        println!(
            "  #{i:2} step {:3} len {:3} ({:3} planned) {:?}{} {:?} contact ({:6.1}, {:6.1}) \
             push {:5.1} px: error {:6.2} -> predicted {:6.2}, actual {:6.2}{}{}",
            p.start_step,
            end - p.start_step,
            p.planned_steps,
            p.side,
            if p.side_drawn { " (drawn)" } else { "" },
            p.choice,
            p.contact_local[0],
            p.contact_local[1],
            p.push_px,
            p.cost_before,
            p.predicted_cost,
            actual,
            if p.predicted_success {
                ", predicts success"
            } else {
                ""
            },
            if p.detour { ", detour" } else { "" },
        );
    }
}

fn main() -> anyhow::Result<()> {
    let mut quality = Quality::High;
    let mut variation = Variation::Default;
    let mut seeds = 0..100_u64;
    let (mut verbose, mut trace) = (false, false);
    let mut args = std::env::args().skip(1);
    while let Some(arg) = args.next() {
        let mut value = || {
            args.next()
                .ok_or_else(|| anyhow::anyhow!("{arg} needs a value"))
        };
        match arg.as_str() {
            "--quality" => quality = Quality::from_name(&value()?)?,
            "--variation" => variation = Variation::from_name(&value()?)?,
            "--seeds" => {
                let v = value()?;
                let (a, b) = v
                    .split_once("..")
                    .ok_or_else(|| anyhow::anyhow!("--seeds wants A..B, got {v}"))?;
                seeds = a.parse()?..b.parse()?;
            }
            "--verbose" => verbose = true,
            "--trace" => (verbose, trace) = (true, true),
            other => anyhow::bail!("unknown argument {other}"),
        }
    }
    let mut env = PushTEnv::new(PushTConfig {
        variation,
        ..PushTConfig::default()
    });
    let mut expert = PushTExpert::new(ExpertConfig::with_quality(quality), 7);
    let (mut n, mut wins, mut drawn) = (0_u32, 0_u32, 0_usize);
    let (mut cov, mut steps, mut path, mut secs, mut worst) = (0.0, 0.0, 0.0, 0.0, 0.0_f64);
    let mut sides = SideCounts::default();
    for seed in seeds {
        let t = Instant::now();
        let r = run_episode(&mut env, &mut expert, seed);
        let dt = t.elapsed().as_secs_f64();
        n += 1;
        wins += u32::from(r.success);
        cov += r.max_coverage;
        steps += r.steps as f64;
        path += r.action_path_length();
        secs += dt;
        worst = worst.max(dt);
        sides = sides + r.side_counts();
        drawn += r.primitives.iter().filter(|p| p.side_drawn).count();
        if verbose || !r.success {
            println!(
                "seed {seed:4} success {:5} max_cov {:.3} steps {:3} primitives {:2} secs {dt:.2}",
                r.success,
                r.max_coverage,
                r.steps,
                r.primitives.len()
            );
        }
        if trace {
            print_trace(&r);
        }
    }
    let nf = f64::from(n.max(1));
    println!(
        "{quality} on {variation}: {wins}/{n} success ({:.1} %), mean max coverage {:.3}, mean steps {:.1}, \
         mean action path {:.0} px, {:.2} s/episode (max {worst:.2}); primitives by side: {} direct, \
         {} clockwise, {} counter-clockwise ({drawn} drawn at random)",
        100.0 * f64::from(wins) / nf,
        cov / nf,
        steps / nf,
        path / nf,
        secs / nf,
        sides.direct,
        sides.clockwise,
        sides.counter_clockwise,
    );
    Ok(())
}
