//! Quick timing of the U-Net forward and training step (the benchmark proper is `vigil bench dp`).
use std::time::Instant;
use vigil_nn::unet::{ConditionalUnet1D, UnetConfig};

fn main() -> anyhow::Result<()> {
    let dims: Vec<usize> = std::env::args()
        .nth(1)
        .unwrap_or("32,64,128".into())
        .split(',')
        .map(|s| s.parse().unwrap())
        .collect();
    let b: usize = std::env::args().nth(2).unwrap_or("256".into()).parse()?;
    let mut cfg = UnetConfig::new(2, 40);
    cfg.down_dims = dims;
    let (net, mut p) = ConditionalUnet1D::new(&cfg)?;
    p.init(0);
    let x: Vec<f32> = (0..b * 32)
        .map(|i| ((i * 31 % 17) as f32) / 8.0 - 1.0)
        .collect();
    let t = vec![10f32; b];
    let c: Vec<f32> = (0..b * 40)
        .map(|i| ((i * 13 % 7) as f32) / 3.0 - 1.0)
        .collect();
    let gflop = net.flops_per_sample(16) * b as f64 / 1e9;
    for _ in 0..2 {
        net.forward(&p, &x, &t, &c, b, 16)?;
    }
    let n = 10;
    let start = Instant::now();
    for _ in 0..n {
        net.forward(&p, &x, &t, &c, b, 16)?;
    }
    let dt = start.elapsed().as_secs_f64() / n as f64;
    println!(
        "dims {:?} B {b}: params {}, forward {:.1} ms, {:.2} GFLOP, {:.1} GFLOP/s",
        cfg.down_dims,
        p.num_scalars(),
        dt * 1e3,
        gflop,
        gflop / dt
    );
    let mut grads = p.zeros_like();
    let start = Instant::now();
    for _ in 0..n {
        let (y, tape) = net.forward_train(&p, &x, &t, &c, b, 16)?;
        net.backward(&p, &mut grads, tape, &y);
    }
    let dt = start.elapsed().as_secs_f64() / n as f64;
    println!(
        "train step {:.1} ms ({:.0} samples/s, {:.1} GFLOP/s at 3x forward)",
        dt * 1e3,
        b as f64 / dt,
        3.0 * gflop / dt
    );
    Ok(())
}
