//! The parallel episode engine (observer factories, seeds, errors), the evaluation summary, observers
//! in PushT rollouts, and the modes analysis, on the shipped policy.

use std::path::Path;
use std::sync::atomic::{AtomicUsize, Ordering};

use vigil_core::observer::{Executed, Query, RolloutEnd, StopReason};
use vigil_core::{BoxError, Flow, RolloutObserver};
use vigil_envs::pusht::{PushTConfig, PushTEnv, PushTObs};
use vigil_policy::PolicyError;
use vigil_policy::diffusion::DiffusionPolicy;
use vigil_policy::episodes::{
    EpisodeSet, EvalSummary, FnObservers, ObserverFactory, Unobserved, run_episodes,
};
use vigil_policy::modes::{ModesConfig, pusht_modes};
use vigil_policy::rollout::{PushTRollout, RolloutOptions, rollout_pusht, rollout_pusht_with};

fn shipped_policy() -> DiffusionPolicy {
    DiffusionPolicy::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("../../models/pusht-dp"))
        .expect("the shipped policy models/pusht-dp")
}

fn short_set(episodes: usize) -> EpisodeSet {
    EpisodeSet {
        episodes,
        first_seed: 100,
        env: PushTConfig::default(),
        options: RolloutOptions {
            samples: 1,
            max_steps: 40,
            ..RolloutOptions::default()
        },
    }
}

/// Counts queries per episode and stops episode `stop_episode` at its inference step 2.
struct Counting {
    stop_episode: usize,
}

/// One episode of [`Counting`]: its index and the queries seen.
struct Count {
    index: usize,
    stop_episode: usize,
    queries: usize,
}

impl RolloutObserver<PushTEnv> for Count {
    fn before_execute(&mut self, q: &Query<'_, PushTEnv>) -> Flow {
        assert_eq!(q.samples.len(), 16 * 2, "B = 1: [1, h, A]");
        self.queries += 1;
        Flow::continue_if(!(self.index == self.stop_episode && q.inference_step == 2))
    }
}

impl ObserverFactory for Counting {
    type Observer = Count;
    type Record = (u64, usize);

    fn start(&self, index: usize, _seed: u64) -> Result<Count, BoxError> {
        Ok(Count {
            index,
            stop_episode: self.stop_episode,
            queries: 0,
        })
    }

    fn finish(&self, o: Count, _index: usize, r: &PushTRollout) -> Result<(u64, usize), BoxError> {
        Ok((r.seed, o.queries))
    }
}

#[test]
fn episodes_are_seeded_whatever_the_threads_and_each_gets_its_observer() {
    let policy = shipped_policy();
    let set = short_set(3);
    let done = AtomicUsize::new(0);
    let on_progress = |p: vigil_policy::episodes::Progress| {
        assert_eq!(p.total, 3);
        done.fetch_max(p.done, Ordering::Relaxed);
    };
    let one = run_episodes(
        &policy,
        &set,
        Some(1),
        &Counting { stop_episode: 1 },
        &on_progress,
    )
    .unwrap();
    assert_eq!(done.load(Ordering::Relaxed), 3);
    let two = run_episodes(&policy, &set, Some(2), &Unobserved, &|_| {}).unwrap();
    let seeds: Vec<u64> = one.iter().map(|(r, _)| r.seed).collect();
    assert_eq!(
        seeds,
        [100, 101, 102],
        "episode i resets with first_seed + i"
    );
    assert_eq!(one[0].0.sample_seed, set.sample_seed(0));
    // Episodes 0 and 2 are not stopped: the same as without an observer, on another thread count.
    for i in [0, 2] {
        assert_eq!(one[i].0.actions, two[i].0.actions, "episode {i}");
        assert_eq!(one[i].1, (set.reset_seed(i), 5), "40 steps at 8 per query");
    }
    // Episode 1 stopped before its third chunk ran: that query is not recorded.
    let (stopped, (_, queries)) = &one[1];
    assert_eq!(*queries, 3);
    assert_eq!((stopped.steps.len(), stopped.env_steps), (2, 16));
}

#[test]
fn a_failing_observer_names_its_episode() {
    let policy = shipped_policy();
    let factory = FnObservers::new(
        |index, seed| {
            if index == 1 {
                Err(format!("no monitor for seed {seed}").into())
            } else {
                Ok(())
            }
        },
        |_state: &mut (), _q: &Query<'_, PushTEnv>| Flow::Continue,
        |(), _, _r: &PushTRollout| Ok(()),
    );
    let err = run_episodes(&policy, &short_set(2), None, &factory, &|_| {}).unwrap_err();
    assert!(
        matches!(
            err,
            PolicyError::Episode {
                index: 1,
                seed: 101,
                ..
            }
        ),
        "{err}"
    );
    assert_eq!(
        format!("{:#}", anyhow::Error::from(err)),
        "episode 1 (seed 101): no monitor for seed 101"
    );
}

#[test]
fn the_summary_serialises_with_sorted_keys_and_labels_from_the_options() {
    let policy = shipped_policy();
    let set = short_set(2);
    let rollouts: Vec<PushTRollout> = run_episodes(&policy, &set, None, &Unobserved, &|_| {})
        .unwrap()
        .into_iter()
        .map(|(r, ())| r)
        .collect();
    let s = EvalSummary::of(&rollouts, &set, 1.5);
    assert_eq!(s.success_criterion, "coverage >= 0.9 within 40 steps");
    assert_eq!(
        (s.episodes, s.first_seed, s.variation.as_str()),
        (2, 100, "default")
    );
    assert_eq!(s.successes + s.failed_seeds.len(), 2);
    assert_eq!(s.mean_env_steps, 40.0, "no episode reaches 0.9 in 40 steps");
    let direct = serde_json::to_string(&s).unwrap();
    let sorted = serde_json::to_string(&serde_json::to_value(&s).unwrap()).unwrap();
    assert_eq!(
        direct, sorted,
        "the field order is the sorted key order of the old JSON"
    );
    let empty = EvalSummary::of(&[], &set, 0.0);
    assert_eq!((empty.success_rate, empty.mean_max_coverage), (0.0, 0.0));
}

/// A GIF-writer-shaped observer: counts frames it would render and sees how the episode ended.
#[derive(Default)]
struct Frames {
    begun: usize,
    after_steps: usize,
    end: Option<RolloutEnd>,
}

impl RolloutObserver<PushTEnv> for Frames {
    fn begin(&mut self, _env: &PushTEnv, obs: &PushTObs) -> Flow {
        assert_eq!(obs.keypoints.len(), 20);
        self.begun += 1;
        Flow::Continue
    }

    fn after_step(&mut self, x: &Executed<'_, PushTEnv>) -> Flow {
        assert_eq!(x.action.len(), 2);
        self.after_steps += 1;
        Flow::Continue
    }

    fn finish(&mut self, _env: &PushTEnv, end: &RolloutEnd) {
        self.end = Some(*end);
    }
}

#[test]
fn an_observer_in_a_pusht_rollout_changes_nothing_it_does_not_stop() {
    let policy = shipped_policy();
    let opts = RolloutOptions {
        max_steps: 30,
        gif_size: 32,
        ..RolloutOptions::default()
    };
    let config = PushTConfig::default();
    let plain = rollout_pusht(&policy, &config, 5, 9, &opts).unwrap();
    let mut frames = Frames::default();
    let watched = rollout_pusht_with(&policy, &config, 5, 9, &opts, &mut frames).unwrap();
    assert_eq!(plain.actions, watched.actions);
    assert_eq!((frames.begun, frames.after_steps), (1, 30));
    assert_eq!(
        frames.end,
        Some(RolloutEnd {
            env_steps: 30,
            inference_steps: 4,
            reason: StopReason::Truncated
        })
    );
    assert_eq!(
        watched.gif_frames.len(),
        31,
        "before the first action and after each"
    );
    assert_eq!(
        watched.control_hz, 10.0,
        "the GIF's frame rate is PushT's control rate"
    );

    // Coverage already above the success threshold at the reset: no query at all.
    let done = RolloutOptions {
        success_coverage: 0.0,
        ..opts
    };
    let r = rollout_pusht(&policy, &config, 5, 9, &done).unwrap();
    assert!(r.success && r.steps.is_empty() && r.env_steps == 0);
}

#[test]
fn fixed_length_rollouts_run_to_the_limit_and_keep_the_first_success() {
    let policy = shipped_policy();
    let config = PushTConfig::default();
    let base = RolloutOptions {
        max_steps: 24,
        ..RolloutOptions::default()
    };
    let fixed = RolloutOptions {
        fixed_length: true,
        ..base.clone()
    };
    // Coverage 0.0 counts as success at the reset: a normal episode stops there, a fixed-length one
    // runs every step and remembers that success came at step 0.
    let at_reset = |o: &RolloutOptions| RolloutOptions {
        success_coverage: 0.0,
        ..o.clone()
    };
    let stopped = rollout_pusht(&policy, &config, 5, 9, &at_reset(&base)).unwrap();
    assert!(stopped.success && stopped.env_steps == 0);
    let full = rollout_pusht(&policy, &config, 5, 9, &at_reset(&fixed)).unwrap();
    assert!(full.success);
    assert_eq!((full.env_steps, full.steps.len()), (24, 3));
    assert_eq!(full.success_env_step, Some(0));
    let buffer = vigil_policy::rollout::rollout_buffer(&full, &at_reset(&fixed)).unwrap();
    assert_eq!(buffer.extra["fixed_length"], true);
    assert_eq!(buffer.extra["success_env_step"], 0);
    // Without a success, fixed length changes nothing: the same actions, no success step.
    let a = rollout_pusht(&policy, &config, 5, 9, &base).unwrap();
    let b = rollout_pusht(&policy, &config, 5, 9, &fixed).unwrap();
    assert!(!a.success);
    assert_eq!(
        (a.actions, a.success_env_step),
        (b.actions, b.success_env_step)
    );
    assert!(fixed.success_criterion().contains("every episode runs"));
}

#[test]
fn the_modes_analysis_counts_every_chunk_and_rollout_and_writes_its_plots() {
    let policy = shipped_policy();
    let config = ModesConfig {
        batch: 8,
        seed: 0,
        agent_offset_px: 40.0,
        rollouts: 2,
        rollout_steps: 12,
    };
    let tmp = tempfile::tempdir().unwrap();
    let (png, rotation) = (tmp.path().join("m.png"), tmp.path().join("r.png"));
    let report = pusht_modes(&policy, &config, Some(&png), Some(&rotation)).unwrap();
    assert_eq!(report.left + report.right + report.centre, 8);
    assert_eq!(report.histogram.counts.iter().sum::<f64>(), 8.0);
    assert_eq!(
        report.histogram.edges.len(),
        report.histogram.counts.len() + 1
    );
    let c = &report.closed_loop;
    assert_eq!((c.policy.rollouts, c.expert.rollouts, c.steps), (2, 2, 12));
    assert_eq!(
        c.policy.counter_clockwise + c.policy.clockwise + c.policy.neither,
        2
    );
    assert!(png.exists() && rotation.exists());
    let again = pusht_modes(&policy, &config, None, None).unwrap();
    assert_eq!(again, report, "seeded");
}
