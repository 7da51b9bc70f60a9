//! Where one training step of the diffusion policy's U-Net spends its time (the benchmark proper,
//! against PyTorch, is `vigil bench dp`): the medians over `STEPS` steps of the forward with its tape,
//! the backward and the AdamW update, at batch 64 and horizon 16 for the given `down_dims` (default
//! `32,64,128`), and the GFLOP/s of each phase (a forward's multiply-adds counted twice; the backward
//! counted as two forwards). Run it under `perf record` to see the kernels.
//!
//! `cargo run --release -p vigil-nn --example unet_step -- 64,128,256`
use std::time::Instant;

use vigil_nn::optim::{AdamW, AdamWConfig};
use vigil_nn::unet::{ConditionalUnet1D, UnetConfig};

const STEPS: usize = 60;

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn main() {
    if std::env::args().nth(1).as_deref() == Some("products") {
        for (m, k, n, ta, tb, what) in [
            (
                512,
                1280,
                256,
                false,
                false,
                "forward   [rows, 5C] x [5C, C]",
            ),
            (
                1280,
                512,
                256,
                true,
                false,
                "dW        [5C, rows]^T x [rows, C]",
            ),
            (
                256,
                512,
                1280,
                true,
                false,
                "dW^T      [C, rows]^T x [rows, 5C]",
            ),
            (
                512,
                256,
                1280,
                false,
                true,
                "dcol      [rows, C] x [5C, C]^T",
            ),
            (2048, 1280, 256, false, false, "forward, rows 2048"),
            (1280, 2048, 256, true, false, "dW, rows 2048"),
            (2048, 256, 1280, false, true, "dcol, rows 2048"),
        ] {
            println!(
                "{what:<40} m {m:>5} k {k:>5} n {n:>5}: {:.1} GF/s",
                product_rate(m, k, n, ta, tb)
            );
        }
        return;
    }
    let dims: Vec<usize> = std::env::args()
        .nth(1)
        .unwrap_or_else(|| "32,64,128".into())
        .split(',')
        .map(|d| {
            d.trim()
                .parse()
                .expect("down_dims: comma-separated integers")
        })
        .collect();
    let (b, h, a, c) = (64, 16, 2, 40);
    let mut config = UnetConfig::new(a, c);
    config.down_dims.clone_from(&dims);
    let (net, mut params) = ConditionalUnet1D::new(&config).expect("a valid config");
    params.init(0);
    let mut opt = AdamW::new(AdamWConfig::default(), &params);
    let mut grads = params.zeros_like();
    let x: Vec<f32> = (0..b * h * a)
        .map(|i| ((i * 31 % 17) as f32) / 8.0 - 1.0)
        .collect();
    let ts: Vec<f32> = (0..b).map(|i| (i * 37 % 100) as f32).collect();
    let cond: Vec<f32> = (0..b * c)
        .map(|i| ((i * 13 % 7) as f32) / 3.0 - 1.0)
        .collect();
    let (mut fwd, mut bwd, mut upd) = (Vec::new(), Vec::new(), Vec::new());
    for _ in 0..STEPS {
        let t0 = Instant::now();
        let (y, tape) = net
            .forward_train(&params, &x, &ts, &cond, b, h)
            .expect("shapes");
        let t1 = Instant::now();
        let n = y.len() as f32;
        let dy: Vec<f32> = y.iter().zip(&x).map(|(p, t)| 2.0 * (p - t) / n).collect();
        for g in &mut grads {
            g.fill(0.0);
        }
        net.backward(&params, &mut grads, tape, &dy);
        let t2 = Instant::now();
        opt.update(&mut params, &grads, 1e-4);
        let t3 = Instant::now();
        fwd.push((t1 - t0).as_secs_f64());
        bwd.push((t2 - t1).as_secs_f64());
        upd.push((t3 - t2).as_secs_f64());
    }
    let gflop = net.flops_per_sample(h) * b as f64 / 1e9;
    let (f, bk, u) = (median(&mut fwd), median(&mut bwd), median(&mut upd));
    println!(
        "U-Net {dims:?}, batch {b}, {} threads: forward {:.2} ms ({:.1} GF/s), backward {:.2} ms ({:.1} GF/s), AdamW {:.2} ms; step {:.2} ms",
        rayon::current_num_threads(),
        f * 1e3,
        gflop / f,
        bk * 1e3,
        2.0 * gflop / bk,
        u * 1e3,
        (f + bk + u) * 1e3
    );
}

/// Single-thread GFLOP/s of `matmul_serial` for `c[m, n] = a · b` with the given transposes.
fn product_rate(m: usize, k: usize, n: usize, ta: bool, tb: bool) -> f64 {
    let a = vec![0.5f32; m * k];
    let b = vec![0.25f32; k * n];
    let mut c = vec![0f32; m * n];
    let mut times = Vec::new();
    for _ in 0..20 {
        let t = Instant::now();
        vigil_nn::ops::matmul_serial(&a, ta, &b, tb, &mut c, m, k, n, 1.0);
        times.push(t.elapsed().as_secs_f64());
    }
    2.0 * (m * k * n) as f64 / median(&mut times) / 1e9
}
