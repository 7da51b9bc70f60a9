//! A probe of the CPU's measured `f32` fused multiply-add peak, the yardstick `vigil bench dp` reports
//! its GFLOP/s against.
//!
//! Each thread runs twelve independent chains of vector FMAs (enough to hide the FMA latency of current
//! x86 and ARM cores) at the widest width the CPU has, chosen at run time (`pulp`: AVX-512, AVX2+FMA,
//! NEON, or scalar). Nothing is loaded from memory, so the figure is the arithmetic peak: no real
//! kernel reaches it.

use std::time::Instant;

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// Independent accumulators per thread.
const CHAINS: usize = 12;

/// What [`fma_peak`] measured.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Peak {
    /// `f32` lanes per vector of the instruction set used.
    pub lanes: usize,
    /// GFLOP/s of one thread (an FMA counts 2).
    pub one_thread_gflops: f64,
    /// GFLOP/s of all the rayon pool's threads at once.
    pub all_threads_gflops: f64,
    /// The threads of that measurement.
    pub threads: usize,
}

struct Chains {
    iters: usize,
}

impl pulp::WithSimd for Chains {
    /// (a value depending on every FMA, so none is optimised away; lanes)
    type Output = (f32, usize);

    #[inline(always)] // inlined into pulp's per-instruction-set entry points
    #[allow(clippy::inline_always)]
    fn with_simd<S: pulp::Simd>(self, simd: S) -> Self::Output {
        // acc <- acc * m + a converges to a / (1 - m) = 1: no overflow, no denormals.
        let m = simd.splat_f32s(0.999_99);
        let a = simd.splat_f32s(1e-5);
        let mut acc = [simd.splat_f32s(0.5); CHAINS];
        for _ in 0..self.iters {
            for v in &mut acc {
                *v = simd.mul_add_f32s(*v, m, a);
            }
        }
        let total = acc
            .iter()
            .fold(simd.splat_f32s(0.0), |s, v| simd.add_f32s(s, *v));
        (
            simd.reduce_sum_f32s(total),
            std::mem::size_of::<S::f32s>() / std::mem::size_of::<f32>(),
        )
    }
}

/// `iters` rounds of the chains on this thread: (seconds, lanes, checksum).
fn run_chains(iters: usize) -> (f64, usize, f32) {
    let start = Instant::now();
    let (sum, lanes) = pulp::Arch::new().dispatch(Chains { iters });
    (start.elapsed().as_secs_f64(), lanes, sum)
}

#[allow(clippy::cast_precision_loss)]
fn gflops(iters: usize, lanes: usize, secs: f64) -> f64 {
    (2 * CHAINS * lanes * iters) as f64 / secs.max(1e-9) / 1e9
}

/// Measures the FMA peak: the best of `repeats` runs of about `secs_per_run` seconds each, on one
/// thread and on all the rayon pool's threads at once.
#[must_use]
#[allow(
    clippy::cast_possible_truncation,
    clippy::cast_sign_loss,
    clippy::cast_precision_loss
)]
pub fn fma_peak(secs_per_run: f64, repeats: usize) -> Peak {
    // Calibrate the iteration count to the requested duration.
    let mut iters = 1 << 16;
    loop {
        let (secs, _, _) = run_chains(iters);
        if secs >= 0.02 || iters >= 1 << 34 {
            iters = ((iters as f64) * secs_per_run / secs.max(1e-9)).max(1.0) as usize;
            break;
        }
        iters *= 4;
    }
    let mut lanes = 1;
    let mut one = 0f64;
    for _ in 0..repeats.max(1) {
        let (secs, l, sum) = run_chains(iters);
        assert!(sum.is_finite(), "the probe's chains stay finite");
        lanes = l;
        one = one.max(gflops(iters, l, secs));
    }
    let threads = rayon::current_num_threads();
    let mut all = 0f64;
    for _ in 0..repeats.max(1) {
        let start = Instant::now();
        let sums: Vec<(f64, usize, f32)> = (0..threads)
            .into_par_iter()
            .map(|_| run_chains(iters))
            .collect();
        let secs = start.elapsed().as_secs_f64();
        assert!(sums.iter().all(|s| s.2.is_finite()));
        all = all.max(threads as f64 * gflops(iters, lanes, secs));
    }
    Peak {
        lanes,
        one_thread_gflops: one,
        all_threads_gflops: all,
        threads,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_probe_measures_a_positive_rate_at_a_vector_width() {
        let p = fma_peak(0.005, 1);
        assert!(p.lanes >= 1 && p.lanes.is_power_of_two(), "{p:?}");
        assert!(
            p.one_thread_gflops > 0.1 && p.all_threads_gflops > 0.1,
            "{p:?}"
        );
        assert_eq!(p.threads, rayon::current_num_threads());
    }
}
