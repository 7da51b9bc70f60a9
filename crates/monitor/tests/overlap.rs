//! The overlap indices: `prev[:, k..h, dims]` is compared with `curr[:, 0..h-k, dims]`.

use vigil_monitor::{KdeBandwidth, MmdBandwidth, StacConfig, StacScorer, Statistic};

const B: usize = 6;
const H: usize = 16;
const K: usize = 8;
const A: usize = 3;

/// A distinct value for every (sample, time, dim) of the window, so that any misaligned index shows.
fn window_value(b: usize, t: usize, a: usize) -> f32 {
    (b * 37 + t * t * 3 + a * 11) as f32 * 0.5 + ((b + t) % 5) as f32
}

/// prev holds the window at times k..h, curr at times shift..shift+h-k; everything else differs.
fn batches(shift: usize) -> (Vec<f32>, Vec<f32>) {
    let mut prev = vec![0.0_f32; B * H * A];
    let mut curr = vec![0.0_f32; B * H * A];
    for b in 0..B {
        for t in 0..H {
            for a in 0..A {
                let i = (b * H + t) * A + a;
                prev[i] = if t >= K {
                    window_value(b, t - K, a)
                } else {
                    -500.0 - (b * t) as f32
                };
                let in_window = t >= shift && t < shift + H - K;
                curr[i] = if in_window {
                    window_value(b, t - shift, a)
                } else {
                    900.0 + (b + t) as f32
                };
            }
        }
    }
    (prev, curr)
}

fn statistics() -> [Statistic; 4] {
    [
        Statistic::Mmd {
            bandwidth: MmdBandwidth::Median,
        },
        Statistic::Mmd {
            bandwidth: MmdBandwidth::MaxEig,
        },
        Statistic::ForwardKl {
            bandwidth: KdeBandwidth::MaxEig,
        },
        Statistic::ReverseKl {
            bandwidth: KdeBandwidth::Fixed(3.0),
        },
    ]
}

#[test]
fn only_the_overlapping_window_matters() {
    for statistic in statistics() {
        let config = StacConfig {
            horizon: H,
            execution_horizon: K,
            action_dim: A,
            dims: None,
            statistic,
        };
        let mut s = StacScorer::new(config).unwrap();
        let (prev, curr) = batches(0);
        let aligned = s.distance(&prev, B, &curr, B).unwrap();
        assert!(aligned.abs() < 1e-12, "{statistic:?}: {aligned}");
        let (prev, curr) = batches(1);
        let shifted = s.distance(&prev, B, &curr, B).unwrap();
        assert!(
            shifted > 1e-3,
            "{statistic:?}: shifted window gives {shifted}"
        );
    }
}

#[test]
fn dropped_dims_are_ignored() {
    let config = StacConfig {
        horizon: H,
        execution_horizon: K,
        action_dim: A,
        dims: Some(vec![0, 2]),
        statistic: Statistic::default(),
    };
    let mut s = StacScorer::new(config).unwrap();
    let (prev, mut curr) = batches(0);
    // Scramble the dropped dimension 1 of curr (a "gripper"): the distance stays 0.
    for (i, v) in curr.iter_mut().enumerate() {
        if i % A == 1 {
            *v = (i % 2) as f32;
        }
    }
    assert!(s.distance(&prev, B, &curr, B).unwrap().abs() < 1e-12);
    // Scrambling a kept dimension does not.
    curr[A * (H * 2) + 2] += 50.0;
    assert!(s.distance(&prev, B, &curr, B).unwrap() > 1e-6);
}
