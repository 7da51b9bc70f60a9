//! The receding-horizon runner is generic: a 1-D point environment and a hand-written chunk policy,
//! nothing of PushT or of the diffusion policy.

use std::ops::Range;

use rand::{Rng as _, RngCore};
use vigil_core::observer::{Executed, Query, RolloutEnd, StopReason};
use vigil_core::{ChunkBatch, ChunkPolicy, Env, Flow, RolloutObserver, Step};
use vigil_policy::PolicyError;
use vigil_policy::runner::{EnvAdapter, RunnerOptions, executed_range, run_receding_horizon};

/// A point on a line; the action is a velocity. Terminates within 0.5 of the origin when asked to,
/// truncates after `limit` steps, rejects non-finite actions.
struct Point {
    x: f64,
    steps: usize,
    limit: usize,
    terminate_near_origin: bool,
}

#[derive(Debug, thiserror::Error)]
#[error("bad velocity {0}")]
struct BadVelocity(f64);

impl Env for Point {
    type Obs = f64;
    type Action = f64;
    type Info = ();
    type Error = BadVelocity;

    fn reset(&mut self, seed: u64) -> f64 {
        self.x = seed as f64;
        self.steps = 0;
        self.x
    }

    fn step(&mut self, v: &f64) -> Result<Step<f64, ()>, BadVelocity> {
        if !v.is_finite() {
            return Err(BadVelocity(*v));
        }
        self.x += v;
        self.steps += 1;
        let terminated = self.terminate_near_origin && self.x.abs() < 0.5;
        Ok(Step {
            obs: self.x,
            reward: -self.x.abs(),
            terminated,
            truncated: !terminated && self.steps >= self.limit,
            info: (),
        })
    }

    fn max_episode_steps(&self) -> usize {
        self.limit
    }

    fn elapsed_steps(&self) -> usize {
        self.steps
    }
}

fn point(start: u64, limit: usize, terminate_near_origin: bool) -> (Point, f64) {
    let mut env = Point {
        x: 0.0,
        steps: 0,
        limit,
        terminate_near_origin,
    };
    let obs = env.reset(start);
    (env, obs)
}

/// Chunks of `h = 4` velocities `-0.25 x + noise` from the newest observation of a 2-step window;
/// executes indices `1..3`. `nan` makes every action NaN (to test env errors).
struct TowardOrigin {
    noise: f32,
    nan: bool,
}

#[derive(Debug, thiserror::Error)]
#[error("window of {0} values")]
struct BadWindow(usize);

impl ChunkPolicy for TowardOrigin {
    type Error = BadWindow;

    fn horizon(&self) -> usize {
        4
    }

    fn action_dim(&self) -> usize {
        1
    }

    fn obs_dim(&self) -> usize {
        1
    }

    fn n_obs_steps(&self) -> usize {
        2
    }

    fn executed_range(&self) -> Range<usize> {
        1..3
    }

    fn sample_chunks(
        &self,
        window: &[f32],
        n: usize,
        rng: &mut dyn RngCore,
    ) -> Result<ChunkBatch, BadWindow> {
        let [_, newest] = window else {
            return Err(BadWindow(window.len()));
        };
        let values = (0..n * 4)
            .map(|_| {
                if self.nan {
                    f32::NAN
                } else {
                    -0.25 * newest + self.noise * (rng.random::<f32>() - 0.5)
                }
            })
            .collect();
        Ok(ChunkBatch::new(values, n, 4, 1).expect("n x 4 x 1 values"))
    }
}

struct Scalar {
    features: usize,
}

impl EnvAdapter<Point> for Scalar {
    type Action = f64;

    fn features(&self, obs: &f64) -> Vec<f32> {
        vec![*obs as f32; self.features]
    }

    fn action(&self, action: &[f32]) -> f64 {
        f64::from(action[0])
    }
}

/// What the observer saw, and when it stops the episode.
#[derive(Default)]
struct Log {
    began_at: Option<f64>,
    queries: Vec<(usize, Vec<f32>, usize, usize)>, // (env step, window, samples.len(), B)
    steps: Vec<(usize, usize, f64)>,               // (env steps, chunk index, x)
    end: Option<RolloutEnd>,
    stop_at_query: Option<usize>,
    stop_after_steps: Option<usize>,
}

impl RolloutObserver<Point> for Log {
    fn begin(&mut self, env: &Point, obs: &f64) -> Flow {
        assert_eq!(env.x, *obs);
        self.began_at = Some(*obs);
        Flow::Continue
    }

    fn before_execute(&mut self, q: &Query<'_, Point>) -> Flow {
        assert_eq!(q.chunk.len(), 4, "[h, A]");
        assert_eq!(q.env.steps, q.env_step);
        self.queries
            .push((q.env_step, q.obs_window.to_vec(), q.samples.len(), q.batch));
        Flow::continue_if(self.stop_at_query != Some(q.inference_step))
    }

    fn after_step(&mut self, x: &Executed<'_, Point>) -> Flow {
        assert_eq!(x.step.obs, x.env.x);
        self.steps.push((x.env_steps, x.chunk_index, x.step.obs));
        Flow::continue_if(self.stop_after_steps != Some(x.env_steps))
    }

    fn finish(&mut self, _env: &Point, end: &RolloutEnd) {
        self.end = Some(*end);
    }
}

fn opts(samples: usize, max_steps: usize) -> RunnerOptions {
    RunnerOptions {
        samples,
        max_steps,
        execution_horizon: None,
    }
}

fn run(
    start: u64,
    policy: &TowardOrigin,
    o: &RunnerOptions,
    seed: u64,
    log: &mut Log,
) -> Result<RolloutEnd, PolicyError> {
    let (mut env, obs) = point(start, 1000, false);
    let mut rng = vigil_core::rng::seeded(seed);
    run_receding_horizon(
        &mut env,
        obs,
        policy,
        &Scalar { features: 1 },
        o,
        &mut rng,
        log,
    )
}

const SMOOTH: TowardOrigin = TowardOrigin {
    noise: 0.1,
    nan: false,
};

#[test]
fn the_runner_drives_a_point_on_a_line_with_a_hand_written_chunk_policy() {
    let mut log = Log::default();
    let end = run(8, &SMOOTH, &opts(3, 11), 1, &mut log).unwrap();
    assert_eq!(
        end,
        RolloutEnd {
            env_steps: 11,
            inference_steps: 6,
            reason: StopReason::StepLimit
        },
        "2 actions per query, the last query cut after 1"
    );
    assert_eq!(log.began_at, Some(8.0));
    assert_eq!(log.end, Some(end));
    // The first window repeats the first observation; the next ends with the state after 2 actions.
    assert_eq!(log.queries[0], (0, vec![8.0, 8.0], 3 * 4, 3));
    let (env_step, window, _, _) = &log.queries[1];
    assert_eq!(*env_step, 2);
    assert_eq!(
        window,
        &[log.steps[0].2 as f32, log.steps[1].2 as f32],
        "[n_obs, obs_dim]: the last two observations, oldest first"
    );
    assert_eq!(
        log.steps.iter().map(|s| s.1).take(4).collect::<Vec<_>>(),
        [1, 2, 1, 2],
        "the executed range of each chunk"
    );
    let x_end = log.steps.last().unwrap().2;
    assert!(
        x_end.abs() < 8.0 * 0.8,
        "it moved towards the origin: {x_end}"
    );

    // Seeded: the same stream gives the same episode, another stream another.
    let mut again = Log::default();
    run(8, &SMOOTH, &opts(3, 11), 1, &mut again).unwrap();
    assert_eq!(again.steps, log.steps);
    let mut other = Log::default();
    run(8, &SMOOTH, &opts(3, 11), 2, &mut other).unwrap();
    assert_ne!(other.steps, log.steps);
}

/// Stops at the start.
struct Refuse;

impl RolloutObserver<Point> for Refuse {
    fn begin(&mut self, _env: &Point, _obs: &f64) -> Flow {
        Flow::Stop
    }
}

#[test]
fn observers_stop_before_a_chunk_runs_or_after_a_step() {
    let mut log = Log {
        stop_at_query: Some(2),
        ..Log::default()
    };
    let end = run(8, &SMOOTH, &opts(0, 100), 1, &mut log).unwrap();
    assert_eq!(
        (end.env_steps, end.inference_steps, end.reason),
        (4, 2, StopReason::Observer)
    );
    assert_eq!(log.queries.len(), 3, "the refused query was seen");
    assert_eq!(log.queries[0].2, 0, "B = 0: no extra chunks");

    let mut log = Log {
        stop_after_steps: Some(3),
        ..Log::default()
    };
    let end = run(8, &SMOOTH, &opts(0, 100), 1, &mut log).unwrap();
    assert_eq!((end.env_steps, end.reason), (3, StopReason::Observer));

    // An observer that stops at the start: no query at all.
    let (mut env, obs) = point(8, 100, false);
    let mut rng = vigil_core::rng::seeded(0);
    let end = run_receding_horizon(
        &mut env,
        obs,
        &SMOOTH,
        &Scalar { features: 1 },
        &opts(0, 100),
        &mut rng,
        &mut Refuse,
    )
    .unwrap();
    assert_eq!((end.env_steps, end.reason), (0, StopReason::Observer));
}

#[test]
fn the_environment_ends_episodes_by_termination_or_truncation() {
    let exact = TowardOrigin {
        noise: 0.0,
        nan: false,
    };
    let mut rng = vigil_core::rng::seeded(0);
    let (mut env, obs) = point(2, 1000, true);
    let end = run_receding_horizon(
        &mut env,
        obs,
        &exact,
        &Scalar { features: 1 },
        &opts(0, 1000),
        &mut rng,
        &mut (),
    )
    .unwrap();
    assert_eq!(end.reason, StopReason::Terminated);
    assert!(env.x.abs() < 0.5);
    let (mut env, obs) = point(2, 5, false);
    let end = run_receding_horizon(
        &mut env,
        obs,
        &exact,
        &Scalar { features: 1 },
        &opts(0, 1000),
        &mut rng,
        &mut (),
    )
    .unwrap();
    assert_eq!((end.env_steps, end.reason), (5, StopReason::Truncated));
}

#[test]
fn the_execution_horizon_and_every_failure_are_reported() {
    assert_eq!(executed_range(&SMOOTH, Some(1)).unwrap(), 1..2);
    assert_eq!(executed_range(&SMOOTH, Some(3)).unwrap(), 1..4);
    for bad in [0, 4] {
        let err = executed_range(&SMOOTH, Some(bad)).unwrap_err().to_string();
        assert!(
            err.contains(&format!("execution horizon {bad}")) && err.contains("1..=3"),
            "{err}"
        );
    }
    let mut log = Log::default();
    let one = RunnerOptions {
        execution_horizon: Some(1),
        ..opts(0, 3)
    };
    run(8, &SMOOTH, &one, 1, &mut log).unwrap();
    assert_eq!(log.queries.len(), 3, "one action per query");

    // Features of the wrong length.
    let (mut env, obs) = point(8, 100, false);
    let mut rng = vigil_core::rng::seeded(0);
    let err = run_receding_horizon(
        &mut env,
        obs,
        &SMOOTH,
        &Scalar { features: 2 },
        &opts(0, 10),
        &mut rng,
        &mut (),
    )
    .unwrap_err();
    assert!(
        matches!(
            err,
            PolicyError::Shape {
                expected: 1,
                actual: 2,
                ..
            }
        ),
        "{err}"
    );
    // The environment's error, naming the step.
    let nan = TowardOrigin {
        noise: 0.0,
        nan: true,
    };
    let err = run(8, &nan, &opts(0, 10), 1, &mut Log::default()).unwrap_err();
    assert!(
        matches!(err, PolicyError::EnvStep { env_step: 0, .. }),
        "{err}"
    );
    let chain = format!("{:#}", anyhow::Error::from(err));
    assert_eq!(chain, "env step 0: bad velocity NaN");
}

#[test]
fn the_policys_error_names_the_query() {
    /// A window of 3 rows: the toy policy wants 2.
    struct ThreeRows;
    impl ChunkPolicy for ThreeRows {
        type Error = BadWindow;
        fn horizon(&self) -> usize {
            4
        }
        fn action_dim(&self) -> usize {
            1
        }
        fn obs_dim(&self) -> usize {
            1
        }
        fn n_obs_steps(&self) -> usize {
            3
        }
        fn executed_range(&self) -> Range<usize> {
            0..2
        }
        fn sample_chunks(
            &self,
            window: &[f32],
            n: usize,
            rng: &mut dyn RngCore,
        ) -> Result<ChunkBatch, BadWindow> {
            SMOOTH.sample_chunks(window, n, rng)
        }
    }
    let (mut env, obs) = point(8, 100, false);
    let mut rng = vigil_core::rng::seeded(0);
    let err = run_receding_horizon(
        &mut env,
        obs,
        &ThreeRows,
        &Scalar { features: 1 },
        &opts(0, 10),
        &mut rng,
        &mut (),
    )
    .unwrap_err();
    let chain = format!("{:#}", anyhow::Error::from(err));
    assert_eq!(
        chain,
        "sampling the policy at env step 0: window of 3 values"
    );
}
