//! Timing of the STAC scorer on seeded random data, for the CLI to print next to the policy's sampling
//! time. (No criterion benchmark: this runs in any build, e.g. `vigil bench`.)

use std::fmt::Write as _;
use std::time::Instant;

use rand::Rng as _;
use serde::{Deserialize, Serialize};

use crate::{KdeBandwidth, MmdBandwidth, Result, StacConfig, StacScorer, Statistic};

/// The timing of one statistic.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StatTiming {
    /// The statistic's label, e.g. `stac-mmd/median` ([`Statistic::label`]).
    pub statistic: String,
    /// Median nanoseconds per call.
    pub median_ns: f64,
    /// Fastest call, nanoseconds.
    pub min_ns: f64,
    /// Slowest call, nanoseconds.
    pub max_ns: f64,
    /// The distance computed (the same every call), so the work cannot be optimised away.
    pub value: f64,
}

/// Timings of the five STAC statistics at one size.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BenchReport {
    /// Samples per batch `B` (both batches).
    pub batch: usize,
    /// Prediction horizon `h`.
    pub horizon: usize,
    /// Execution horizon `k`.
    pub execution_horizon: usize,
    /// Action dimension `A` (all kept).
    pub action_dim: usize,
    /// Overlap vector length `d = (h - k) A`.
    pub overlap_dim: usize,
    /// Timed calls per statistic (after one warm-up call).
    pub repeats: usize,
    /// One entry per statistic: MMD median, MMD max-eig, MMD fixed, forward KL max-eig, reverse KL max-eig.
    pub timings: Vec<StatTiming>,
}

/// The five statistics [`bench_stac`] times.
pub fn bench_statistics() -> [Statistic; 5] {
    [
        Statistic::Mmd {
            bandwidth: MmdBandwidth::Median,
        },
        Statistic::Mmd {
            bandwidth: MmdBandwidth::MaxEig,
        },
        Statistic::Mmd {
            bandwidth: MmdBandwidth::Fixed(1e-4),
        },
        Statistic::ForwardKl {
            bandwidth: KdeBandwidth::MaxEig,
        },
        Statistic::ReverseKl {
            bandwidth: KdeBandwidth::MaxEig,
        },
    ]
}

/// Times one scorer call per statistic on seeded random PushT-like batches (`prev` and `curr` of `batch`
/// chunks each, values of a few hundred), on the calling thread: one warm-up call, then `repeats` timed
/// calls (at least 1).
///
/// # Errors
/// [`crate::MonitorError::InvalidConfig`] for an invalid shape (e.g. `k >= h`).
pub fn bench_stac(
    batch: usize,
    horizon: usize,
    execution_horizon: usize,
    action_dim: usize,
    repeats: usize,
    seed: u64,
) -> Result<BenchReport> {
    let mut rng = vigil_core::rng::seeded(seed);
    let n = batch * horizon * action_dim;
    let mut make = |offset: f32| -> Vec<f32> {
        let mut v = Vec::with_capacity(n);
        for _ in 0..batch {
            let start: Vec<f32> = (0..action_dim)
                .map(|_| 200.0 + 100.0 * rng.random::<f32>())
                .collect();
            for t in 0..horizon {
                for &s in &start {
                    v.push(s + offset + (t as f32) * 4.0 * rng.random::<f32>());
                }
            }
        }
        v
    };
    let prev = make(0.0);
    let curr = make(5.0);
    let repeats = repeats.max(1);
    let mut timings = Vec::new();
    for statistic in bench_statistics() {
        let config = StacConfig {
            horizon,
            execution_horizon,
            action_dim,
            dims: None,
            statistic,
        };
        let mut scorer = StacScorer::new(config)?;
        let value = scorer.distance(&prev, batch, &curr, batch)?;
        let ns: Vec<f64> = (0..repeats)
            .map(|_| {
                let t0 = Instant::now();
                let v = scorer.distance(&prev, batch, &curr, batch);
                let dt = t0.elapsed().as_nanos() as f64;
                debug_assert!(v.is_ok());
                std::hint::black_box(v.ok());
                dt
            })
            .collect();
        let ns = vigil_core::stats::Summary::of(&ns);
        timings.push(StatTiming {
            statistic: statistic.label(),
            median_ns: ns.median,
            min_ns: ns.min,
            max_ns: ns.max,
            value,
        });
    }
    Ok(BenchReport {
        batch,
        horizon,
        execution_horizon,
        action_dim,
        overlap_dim: (horizon - execution_horizon) * action_dim,
        repeats,
        timings,
    })
}

/// One row of `vigil bench stac`: a statistic's cost against NumPy's and against the policy's sampling.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ComparisonRow {
    /// The statistic's label ([`Statistic::label`]).
    pub statistic: String,
    /// vigil's median milliseconds per call.
    pub vigil_ms: f64,
    /// NumPy/SciPy's median milliseconds per call (when measured).
    pub numpy_ms: Option<f64>,
    /// NumPy's time over vigil's.
    pub numpy_over_vigil: Option<f64>,
    /// vigil's time over the policy's sampling time at the same step.
    pub fraction_of_sampling: f64,
}

/// The NumPy reference's timings (`scripts/monitor/stac_reference.py --bench`), when measured: its
/// versions (`numpy`) and one median per statistic label.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct NumpyTimings {
    /// What the script says of itself (e.g. numpy and scipy versions).
    pub about: Option<serde_json::Value>,
    /// `(statistic label, median nanoseconds)`.
    pub median_ns: Vec<(String, f64)>,
}

impl NumpyTimings {
    /// Runs the NumPy reference with `python` (numpy and scipy installed) on batches of `batch` chunks.
    ///
    /// # Errors
    /// [`crate::MonitorError::Core`] naming the command when the script fails.
    pub fn measure(python: &std::path::Path, batch: usize) -> Result<Self> {
        let v = vigil_core::external::python_json(
            python,
            std::path::Path::new("scripts/monitor/stac_reference.py"),
            &[
                "--bench".to_owned(),
                "--batch".to_owned(),
                batch.to_string(),
            ],
        )?;
        let median_ns = v["timings"]
            .as_array()
            .into_iter()
            .flatten()
            .filter_map(|t| {
                Some((
                    t["statistic"].as_str()?.to_owned(),
                    t["median_ns"].as_f64()?,
                ))
            })
            .collect();
        Ok(Self {
            about: v.get("numpy").cloned(),
            median_ns,
        })
    }

    fn get(&self, label: &str) -> Option<f64> {
        self.median_ns
            .iter()
            .find(|(l, _)| l == label)
            .map(|(_, v)| *v)
    }
}

/// Rows of `vigil bench stac`: each statistic of `report` against NumPy's time (when measured) and
/// against `sampling_secs`, the policy's time to sample the `1 + B` chunks of one inference step.
pub fn compare(
    report: &BenchReport,
    sampling_secs: f64,
    numpy: &NumpyTimings,
) -> Vec<ComparisonRow> {
    report
        .timings
        .iter()
        .map(|t| {
            let np = numpy.get(&t.statistic);
            ComparisonRow {
                statistic: t.statistic.clone(),
                vigil_ms: t.median_ns / 1e6,
                numpy_ms: np.map(|v| v / 1e6),
                numpy_over_vigil: np.map(|v| v / t.median_ns),
                fraction_of_sampling: t.median_ns / 1e9 / sampling_secs,
            }
        })
        .collect()
}

/// The rows as the markdown table `vigil bench stac` prints.
pub fn comparison_table(rows: &[ComparisonRow]) -> String {
    let mut s = String::from(
        "| statistic | vigil (ms) | NumPy (ms) | NumPy / vigil | vigil / sampling |\n| --- | --- | --- | --- | --- |\n",
    );
    for r in rows {
        let numpy = r.numpy_ms.map_or("-".into(), |v| format!("{v:.3}"));
        let ratio = r
            .numpy_over_vigil
            .map_or("-".into(), |v| format!("{v:.1}x"));
        let _ = writeln!(
            s,
            "| {} | {:.3} | {numpy} | {ratio} | {:.2} % |",
            r.statistic,
            r.vigil_ms,
            100.0 * r.fraction_of_sampling
        );
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bench_runs_on_a_tiny_size() {
        let r = bench_stac(4, 4, 2, 2, 3, 7).unwrap();
        assert_eq!(r.timings.len(), 5);
        assert_eq!(r.overlap_dim, 4);
        for t in &r.timings {
            assert!(t.min_ns <= t.median_ns && t.median_ns <= t.max_ns, "{t:?}");
            assert!(t.value.is_finite(), "{t:?}");
        }
        assert_eq!(r.timings[0].statistic, "stac-mmd/median");
        assert!(bench_stac(4, 4, 4, 2, 1, 7).is_err());
    }

    #[test]
    fn comparison_rows_divide_by_numpy_and_sampling() {
        let report = bench_stac(8, 16, 8, 2, 2, 0).unwrap();
        let label = report.timings[0].statistic.clone();
        let ns = report.timings[0].median_ns;
        let numpy = NumpyTimings {
            about: None,
            median_ns: vec![(label.clone(), 4.0 * ns)],
        };
        let rows = compare(&report, 1.0, &numpy);
        assert_eq!(rows.len(), report.timings.len());
        assert_eq!(rows[0].statistic, label);
        assert!((rows[0].numpy_over_vigil.unwrap() - 4.0).abs() < 1e-12);
        assert!((rows[0].fraction_of_sampling - ns / 1e9).abs() < 1e-18);
        assert_eq!(rows[1].numpy_ms, None);
        let table = comparison_table(&rows);
        assert_eq!(table.lines().count(), 2 + rows.len());
        assert!(table.contains("4.0x") && table.contains("| - |"), "{table}");
    }
}
