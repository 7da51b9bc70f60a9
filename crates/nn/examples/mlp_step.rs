//! Where one training step of the skill library's networks spends its time (the benchmark proper,
//! against PyTorch, is `vigil bench skills`): the medians over 300 steps of zeroing the gradients,
//! `forward_cached`, `backward` and the AdamW update, for the 8-head Q-ensemble at batch 256 and the
//! dynamics MLP at batch 512 (the shipped shapes and recipe batches), then the single-thread GFLOP/s of
//! `matmul_serial` at the shapes of one Q head's step.
//!
//! `cargo run --release -p vigil-nn --example mlp_step`
use std::time::Instant;

use vigil_nn::mlp::{Mlp, MlpCache, MlpConfig};
use vigil_nn::ops::matmul_serial;
use vigil_nn::optim::{AdamW, AdamWConfig};

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn step_phases(heads: usize, out_dim: usize, batch: usize) {
    let config = MlpConfig {
        heads,
        ..MlpConfig::new(100, out_dim)
    };
    let mut mlp = Mlp::new(config, 0).expect("a valid config");
    let x: Vec<f32> = (0..batch * 100)
        .map(|i| ((i * 7919) % 1000) as f32 / 500.0 - 1.0)
        .collect();
    let adam = AdamWConfig {
        lr: 1e-4,
        beta1: 0.9,
        beta2: 0.999,
        eps: 1e-8,
        weight_decay: 0.0,
    };
    let mut opt = AdamW::new(adam, mlp.params());
    let mut grads = mlp.params().zeros_like();
    let mut cache = MlpCache::new();
    let mut phases: [Vec<f64>; 4] = Default::default();
    for step in 0..320 {
        let t0 = Instant::now();
        for g in &mut grads {
            g.fill(0.0);
        }
        let t1 = Instant::now();
        let out = mlp.forward_cached(&x, batch, &mut cache).expect("shapes");
        let t2 = Instant::now();
        let grad_out: Vec<f32> = out.iter().map(|z| z * 1e-3).collect();
        let t3 = Instant::now();
        mlp.backward(&cache, &grad_out, &mut grads, None)
            .expect("shapes");
        let t4 = Instant::now();
        opt.update(mlp.params_mut(), &grads, 1e-4);
        let t5 = Instant::now();
        if step >= 20 {
            for (p, d) in phases.iter_mut().zip([t1 - t0, t2 - t1, t4 - t3, t5 - t4]) {
                p.push(d.as_secs_f64() * 1e3);
            }
        }
    }
    let [zero, fwd, bwd, adam] = phases.map(|mut p| median(&mut p));
    println!(
        "{heads} x [100 -> 256 -> 256 -> {out_dim}], batch {batch}: zero {zero:.3} ms, forward {fwd:.3} ms, \
         backward {bwd:.3} ms, AdamW {adam:.3} ms (medians of 300 steps)"
    );
}

fn gemm_rates() {
    let b = 256;
    let shapes = [
        (
            "forward layer 0 [B,100] x [100,256]",
            b,
            100,
            256,
            false,
            false,
        ),
        (
            "forward layer 1 [B,256] x [256,256]",
            b,
            256,
            256,
            false,
            false,
        ),
        (
            "weight grad layer 1 [256,B]^T x [B,256]",
            256,
            b,
            256,
            true,
            false,
        ),
        (
            "input grad layer 1 [B,256] x [256,256]^T",
            b,
            256,
            256,
            false,
            true,
        ),
        (
            "weight grad layer 0 [100,B]^T x [B,256]",
            100,
            b,
            256,
            true,
            false,
        ),
    ];
    for (name, m, k, n, ta, tb) in shapes {
        let a: Vec<f32> = (0..m * k).map(|i| (i % 13) as f32 * 0.1).collect();
        let w: Vec<f32> = (0..k * n).map(|i| (i % 7) as f32 * 0.1).collect();
        let mut c = vec![0f32; m * n];
        let mut times = Vec::new();
        for rep in 0..25 {
            let start = Instant::now();
            for _ in 0..100 {
                matmul_serial(&a, ta, &w, tb, &mut c, m, k, n, 0.0);
            }
            if rep >= 5 {
                times.push(start.elapsed().as_secs_f64() / 100.0);
            }
        }
        let t = median(&mut times);
        println!(
            "{name}: {:.1} us, {:.1} GFLOP/s on one thread",
            t * 1e6,
            2.0 * (m * k * n) as f64 / t / 1e9
        );
    }
}

fn main() {
    step_phases(8, 1, 256);
    step_phases(1, 48, 512);
    gemm_rates();
}
