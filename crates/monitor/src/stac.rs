//! STAC: statistical distances between the temporally overlapping parts of two consecutive batches of
//! sampled action chunks.
//!
//! # Overlap
//! At inference step `t` the policy samples a batch `prev` of `B` chunks `[B, h, A]`; it then executes `k`
//! actions and samples `curr` `[B', h, A]` at step `t + k`. Actions `k..h` of `prev` and actions `0..h-k` of
//! `curr` predict the same time steps. Each sample's overlap, restricted to the kept action dimensions
//! `dims` (e.g. without a binary gripper dimension), is flattened to a vector of length
//! `d = (h - k) * |dims|`:
//!
//! - `X = prev[:, k..h, dims]` reshaped to `[B, d]` (the *previous* samples),
//! - `Y = curr[:, 0..h-k, dims]` reshaped to `[B', d]` (the *current* samples).
//!
//! `B` and `B'` may differ. Features are ordered time-major (`(t - k) * |dims| + i`), as numpy's
//! `prev[:, k:h][:, :, dims].reshape(B, -1)`; no statistic depends on the order.
//!
//! # Statistics
//! - **`stac-mmd`**: the biased (V-statistic) squared maximum mean discrepancy with the RBF kernel
//!   `k(x, y) = exp(-gamma ||x - y||^2)`: `mean(Kxx) + mean(Kyy) - 2 mean(Kxy)`, diagonals included.
//!   The value is clamped at 0 (it is a squared RKHS norm; rounding can make it `-1e-17`).
//!   The bandwidth ([`MmdBandwidth`]):
//!   - `Median`: pool `X` and `Y`, take the squared distances of all pairs `i < j` of pooled points,
//!     drop exact zeros (duplicate points), and set `gamma = 1 / (2 * median)` (so `2 sigma^2 = median`).
//!     The median of an even count is the mean of the two middle values (numpy.median's convention).
//!     It is found with a selection (`select_nth_unstable_by`), not a sort.
//!   - `MaxEig`: `gamma = 1 / lambda_max(cov(pooled))`, the covariance with `ddof = 1` (numpy.cov).
//!   - `Fixed(gamma)`.
//! - **KDE-KL**: a Gaussian kernel density estimate on each batch, isotropic with bandwidth `sigma`
//!   ([`KdeBandwidth`]: `MaxEig` gives `sigma = sqrt(lambda_max(cov(pooled)))`, the reference code's;
//!   `ThesisBeta` the thesis's kernel `exp(-||x - y||^2 / beta)`, `beta = sqrt(lambda_max)`, i.e.
//!   `sigma = sqrt(beta / 2)`; or `Fixed(sigma)`):
//!   `log p_S(x) = logsumexp_j(-||x - s_j||^2 / (2 sigma^2)) - ln(n_S) - (d / 2) ln(2 pi sigma^2)`,
//!   over the `n_S` samples `s_j` of batch `S`. Densities are scored in-sample (a point's own kernel is
//!   included). The two directions are:
//!   - **`stac-fkl`** (forward) = `KL(curr || prev)` estimated as the mean over the **current** samples
//!     `y` of `log p_curr(y) - log p_prev(y)`;
//!   - **`stac-rkl`** (reverse) = `KL(prev || curr)` estimated as the mean over the **previous** samples
//!     `x` of `log p_prev(x) - log p_curr(x)`.
//!
//!   Both batches share `sigma`, so the `(d / 2) ln(2 pi sigma^2)` terms cancel and are not computed. The
//!   in-sample estimate can be slightly negative; it is not clamped.
//!
//! When all pooled points coincide (every pairwise distance is 0, so the median and `lambda_max` are
//! undefined), every statistic is 0 and no bandwidth is computed.
//!
//! # Cost
//! [`StacScorer`] gathers the `n = B + B'` overlap vectors once into a transposed `[d, n]` f64 buffer,
//! computes each pairwise squared distance once (the upper triangle of the pooled distance matrix for MMD,
//! reused for `Kxx`, `Kyy`, `Kxy` and the median; the `[n_S, n]` rows of the scored batch for KL), and
//! keeps every buffer between calls, so repeated calls with the same shapes allocate nothing.

use serde::{Deserialize, Serialize};

use crate::linalg::{dot, max_eigenvalue_symmetric};
use crate::{MonitorError, Result};

/// The RBF bandwidth of [`Statistic::Mmd`]. Serialised as `"median"`, `"max-eig"` or `{"fixed": gamma}`.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum MmdBandwidth {
    /// `gamma = 1 / (2 * median)` of the nonzero pooled pairwise squared distances (the default).
    #[default]
    Median,
    /// `gamma = 1 / lambda_max(cov(pooled))`.
    MaxEig,
    /// A fixed `gamma > 0`.
    Fixed(f64),
}

/// The Gaussian KDE bandwidth `sigma` of the KL statistics. Serialised as `"max-eig"`,
/// `"thesis-beta"` or `{"fixed": sigma}`.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum KdeBandwidth {
    /// `sigma = sqrt(lambda_max(cov(pooled)))` (the default; the reference code's).
    #[default]
    MaxEig,
    /// The thesis's kernel read literally: `exp(-||x - y||^2 / beta)` with `beta =
    /// sqrt(lambda_max(cov(pooled)))`, i.e. `sigma = sqrt(beta / 2)`. `beta` has the units of a length,
    /// not of a squared length, so this kernel is narrower than [`KdeBandwidth::MaxEig`]'s where the
    /// actions spread more than one unit, wider where they spread less.
    ThesisBeta,
    /// A fixed `sigma > 0`.
    Fixed(f64),
}

/// Which STAC distance to compute (see the [module docs](self) for the definitions).
///
/// Serialised internally tagged by `name`, e.g. `{"name": "stac-mmd", "bandwidth": "median"}` or
/// `{"name": "stac-fkl", "bandwidth": {"fixed": 1.0}}`; a missing `bandwidth` takes its default.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "name", deny_unknown_fields)]
pub enum Statistic {
    /// `stac-mmd`: the biased squared MMD with an RBF kernel.
    #[serde(rename = "stac-mmd")]
    Mmd {
        /// The kernel bandwidth (default `median`).
        #[serde(default)]
        bandwidth: MmdBandwidth,
    },
    /// `stac-fkl`: `KL(curr || prev)`, the mean over current samples of `log p_curr - log p_prev`.
    #[serde(rename = "stac-fkl")]
    ForwardKl {
        /// The KDE bandwidth (default `max-eig`).
        #[serde(default)]
        bandwidth: KdeBandwidth,
    },
    /// `stac-rkl`: `KL(prev || curr)`, the mean over previous samples of `log p_prev - log p_curr`.
    #[serde(rename = "stac-rkl")]
    ReverseKl {
        /// The KDE bandwidth (default `max-eig`).
        #[serde(default)]
        bandwidth: KdeBandwidth,
    },
}

impl Default for Statistic {
    fn default() -> Self {
        Self::Mmd {
            bandwidth: MmdBandwidth::Median,
        }
    }
}

impl Statistic {
    /// The CLI names, in the order of the variants.
    pub const NAMES: [&'static str; 3] = ["stac-mmd", "stac-fkl", "stac-rkl"];

    /// The CLI name: `stac-mmd`, `stac-fkl` or `stac-rkl`.
    pub fn name(&self) -> &'static str {
        match self {
            Self::Mmd { .. } => "stac-mmd",
            Self::ForwardKl { .. } => "stac-fkl",
            Self::ReverseKl { .. } => "stac-rkl",
        }
    }

    /// The name with its bandwidth, e.g. `stac-mmd/median`, `stac-fkl/max-eig`, `stac-mmd/fixed=0.001`.
    pub fn label(&self) -> String {
        let bw = match self {
            Self::Mmd { bandwidth } => match bandwidth {
                MmdBandwidth::Median => "median".to_owned(),
                MmdBandwidth::MaxEig => "max-eig".to_owned(),
                MmdBandwidth::Fixed(g) => format!("fixed={g}"),
            },
            Self::ForwardKl { bandwidth } | Self::ReverseKl { bandwidth } => match bandwidth {
                KdeBandwidth::MaxEig => "max-eig".to_owned(),
                KdeBandwidth::ThesisBeta => "thesis-beta".to_owned(),
                KdeBandwidth::Fixed(s) => format!("fixed={s}"),
            },
        };
        format!("{}/{bw}", self.name())
    }

    /// The statistic named `name` (one of [`Statistic::NAMES`]) with its default bandwidth.
    ///
    /// # Errors
    /// [`MonitorError::InvalidConfig`] for an unknown name.
    pub fn from_name(name: &str) -> Result<Self> {
        match name {
            "stac-mmd" => Ok(Self::Mmd {
                bandwidth: MmdBandwidth::default(),
            }),
            "stac-fkl" => Ok(Self::ForwardKl {
                bandwidth: KdeBandwidth::default(),
            }),
            "stac-rkl" => Ok(Self::ReverseKl {
                bandwidth: KdeBandwidth::default(),
            }),
            other => Err(MonitorError::InvalidConfig {
                field: "statistic",
                value: other.to_owned(),
                reason: format!("expected one of {:?}", Self::NAMES),
            }),
        }
    }

    fn validate(&self) -> Result<()> {
        let fixed = match self {
            Self::Mmd {
                bandwidth: MmdBandwidth::Fixed(v),
            }
            | Self::ForwardKl {
                bandwidth: KdeBandwidth::Fixed(v),
            }
            | Self::ReverseKl {
                bandwidth: KdeBandwidth::Fixed(v),
            } => *v,
            _ => return Ok(()),
        };
        if fixed.is_finite() && fixed > 0.0 {
            Ok(())
        } else {
            Err(MonitorError::InvalidConfig {
                field: "statistic.bandwidth.fixed",
                value: fixed.to_string(),
                reason: "must be finite and > 0".to_owned(),
            })
        }
    }
}

impl std::str::FromStr for Statistic {
    type Err = MonitorError;

    fn from_str(s: &str) -> Result<Self> {
        Self::from_name(s)
    }
}

/// The STAC configuration: chunk shape, overlap and statistic.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct StacConfig {
    /// Prediction horizon `h`, actions per chunk (default 16).
    pub horizon: usize,
    /// Execution horizon `k`, actions executed between two inference steps; `1 <= k < h` (default 8).
    pub execution_horizon: usize,
    /// Action dimension `A` (default 2, PushT's target xy).
    pub action_dim: usize,
    /// Action dimensions to keep, each `< A`, no repeats; `None` keeps all (default). Use it to drop a
    /// binary gripper dimension.
    pub dims: Option<Vec<usize>>,
    /// The statistic (default `stac-mmd` with the median bandwidth).
    pub statistic: Statistic,
}

impl Default for StacConfig {
    fn default() -> Self {
        Self {
            horizon: 16,
            execution_horizon: 8,
            action_dim: 2,
            dims: None,
            statistic: Statistic::default(),
        }
    }
}

impl StacConfig {
    /// Checks every field.
    ///
    /// # Errors
    /// [`MonitorError::InvalidConfig`] naming the first offending field.
    pub fn validate(&self) -> Result<()> {
        let bad = |field, value: String, reason: &str| MonitorError::InvalidConfig {
            field,
            value,
            reason: reason.to_owned(),
        };
        if self.horizon == 0 {
            return Err(bad("horizon", "0".into(), "must be >= 1"));
        }
        if self.execution_horizon == 0 || self.execution_horizon >= self.horizon {
            return Err(bad(
                "execution_horizon",
                self.execution_horizon.to_string(),
                &format!("must satisfy 1 <= k < horizon = {}", self.horizon),
            ));
        }
        if self.action_dim == 0 {
            return Err(bad("action_dim", "0".into(), "must be >= 1"));
        }
        if let Some(dims) = &self.dims {
            if dims.is_empty() {
                return Err(bad("dims", "[]".into(), "keep at least one dimension"));
            }
            for (i, &d) in dims.iter().enumerate() {
                if d >= self.action_dim {
                    return Err(bad(
                        "dims",
                        format!("{dims:?}"),
                        &format!("dimension {d} >= action_dim = {}", self.action_dim),
                    ));
                }
                if dims[..i].contains(&d) {
                    return Err(bad(
                        "dims",
                        format!("{dims:?}"),
                        &format!("dimension {d} repeats"),
                    ));
                }
            }
        }
        self.statistic.validate()
    }

    /// The kept action dimensions (all of `0..A` when `dims` is `None`).
    pub fn kept_dims(&self) -> Vec<usize> {
        self.dims
            .clone()
            .unwrap_or_else(|| (0..self.action_dim).collect())
    }

    /// The overlap vector length `d = (h - k) * |dims|`.
    pub fn overlap_dim(&self) -> usize {
        let kept = self.dims.as_ref().map_or(self.action_dim, Vec::len);
        self.horizon.saturating_sub(self.execution_horizon) * kept
    }
}

/// Computes STAC distances, reusing its scratch buffers between calls.
///
/// Repeated calls with the same batch sizes allocate nothing: every buffer is resized in place and only
/// grows when a call needs more room than any call before it ([`StacScorer::scratch_capacity`] reports
/// the total). One scorer serves one thread; it is cheap to create one per thread.
#[derive(Debug, Clone)]
pub struct StacScorer {
    config: StacConfig,
    dims: Vec<usize>,
    d: usize,
    /// Pooled overlap vectors, transposed: `[d, n]`, previous samples first, centred on the pooled mean.
    cols: Vec<f64>,
    /// MMD: the packed upper triangle of pooled squared distances (`i < j`); KL: `[n_S, n]` rows.
    dist: Vec<f64>,
    /// The nonzero distances, reordered by the median selection.
    select: Vec<f64>,
    /// `[d, d]` covariance, destroyed by the eigenvalue iteration.
    cov: Vec<f64>,
    last_bandwidth: Option<f64>,
}

impl StacScorer {
    /// A scorer for `config`.
    ///
    /// # Errors
    /// [`MonitorError::InvalidConfig`] when the config does not validate.
    pub fn new(config: StacConfig) -> Result<Self> {
        config.validate()?;
        let dims = config.kept_dims();
        let d = config.overlap_dim();
        Ok(Self {
            config,
            dims,
            d,
            cols: Vec::new(),
            dist: Vec::new(),
            select: Vec::new(),
            cov: Vec::new(),
            last_bandwidth: None,
        })
    }

    /// The config this scorer was built with.
    pub fn config(&self) -> &StacConfig {
        &self.config
    }

    /// The bandwidth used by the last call: `gamma` for MMD, `sigma` for KL; `None` before the first call
    /// or when the pooled points all coincided.
    pub fn last_bandwidth(&self) -> Option<f64> {
        self.last_bandwidth
    }

    /// The total capacity (in f64 values) of the scratch buffers; stable across calls with the same shapes.
    pub fn scratch_capacity(&self) -> usize {
        self.cols.capacity() + self.dist.capacity() + self.select.capacity() + self.cov.capacity()
    }

    /// The STAC distance between `prev` (`[prev_batch, h, A]`, sampled at step `t`) and `curr`
    /// (`[curr_batch, h, A]`, sampled at step `t + k`), both flat row-major.
    ///
    /// # Errors
    /// [`MonitorError::ShapeMismatch`] when a buffer's length is not `batch * h * A` or a batch is empty.
    pub fn distance(
        &mut self,
        prev: &[f32],
        prev_batch: usize,
        curr: &[f32],
        curr_batch: usize,
    ) -> Result<f64> {
        let (h, a) = (self.config.horizon, self.config.action_dim);
        check_shape("previous batch", prev, prev_batch, h, a)?;
        check_shape("current batch", curr, curr_batch, h, a)?;
        self.gather(prev, prev_batch, curr, curr_batch);
        let (nx, ny) = (prev_batch, curr_batch);
        match self.config.statistic {
            Statistic::Mmd { bandwidth } => Ok(self.mmd(nx, ny, bandwidth)),
            Statistic::ForwardKl { bandwidth } => Ok(self.kl(nx, ny, bandwidth, false)),
            Statistic::ReverseKl { bandwidth } => Ok(self.kl(nx, ny, bandwidth, true)),
        }
    }

    /// Fills `cols` (`[d, n]`) with the overlap vectors, centred on their pooled mean (every statistic is
    /// translation invariant; centring keeps the covariance and distances well conditioned).
    fn gather(&mut self, prev: &[f32], nx: usize, curr: &[f32], ny: usize) {
        let (h, k, a) = (
            self.config.horizon,
            self.config.execution_horizon,
            self.config.action_dim,
        );
        let (n, nd) = (nx + ny, self.dims.len());
        self.cols.resize(self.d * n, 0.0);
        for (b, chunk) in prev.chunks_exact(h * a).enumerate() {
            for t in k..h {
                for (i, &dim) in self.dims.iter().enumerate() {
                    let f = (t - k) * nd + i;
                    self.cols[f * n + b] = f64::from(chunk[t * a + dim]);
                }
            }
        }
        for (b, chunk) in curr.chunks_exact(h * a).enumerate() {
            for t in 0..h - k {
                for (i, &dim) in self.dims.iter().enumerate() {
                    let f = t * nd + i;
                    self.cols[f * n + nx + b] = f64::from(chunk[t * a + dim]);
                }
            }
        }
        for col in self.cols.chunks_exact_mut(n) {
            let mean = col.iter().sum::<f64>() / n as f64;
            for v in col.iter_mut() {
                *v -= mean;
            }
        }
    }

    /// `lambda_max` of the pooled covariance (`ddof = 1`); `cols` is already centred.
    fn max_eig(&mut self, n: usize) -> f64 {
        let d = self.d;
        self.cov.resize(d * d, 0.0);
        for p in 0..d {
            for q in p..d {
                let c = dot(
                    &self.cols[p * n..(p + 1) * n],
                    &self.cols[q * n..(q + 1) * n],
                ) / (n - 1) as f64;
                self.cov[p * d + q] = c;
                self.cov[q * d + p] = c;
            }
        }
        max_eigenvalue_symmetric(&mut self.cov, d)
    }

    fn mmd(&mut self, nx: usize, ny: usize, bandwidth: MmdBandwidth) -> f64 {
        let n = nx + ny;
        self.last_bandwidth = None;
        // Packed upper triangle: row i holds j = i+1..n at offset i*n - i*(i+1)/2.
        self.dist.resize(n * (n - 1) / 2, 0.0);
        let mut off = 0;
        for i in 0..n {
            let row = &mut self.dist[off..off + (n - i - 1)];
            row.fill(0.0);
            for col in self.cols.chunks_exact(n) {
                let xi = col[i];
                for (r, &c) in row.iter_mut().zip(&col[i + 1..]) {
                    let t = xi - c;
                    *r += t * t;
                }
            }
            off += n - i - 1;
        }
        let gamma = match bandwidth {
            MmdBandwidth::Fixed(g) => g,
            MmdBandwidth::Median => {
                self.select.clear();
                self.select
                    .extend(self.dist.iter().copied().filter(|&v| v > 0.0));
                match median_in_place(&mut self.select) {
                    Some(m) => 1.0 / (2.0 * m),
                    None => return 0.0,
                }
            }
            MmdBandwidth::MaxEig => {
                let lambda = self.max_eig(n);
                if lambda.is_nan() || lambda <= 0.0 {
                    return 0.0;
                }
                1.0 / lambda
            }
        };
        self.last_bandwidth = Some(gamma);
        let (mut sxx, mut sxy, mut syy) = (0.0, 0.0, 0.0);
        let kernel_sum = |s: &[f64]| s.iter().map(|&v| (-gamma * v).exp()).sum::<f64>();
        let mut off = 0;
        for i in 0..n {
            let row = &self.dist[off..off + (n - i - 1)];
            if i < nx {
                let split = nx - i - 1;
                sxx += kernel_sum(&row[..split]);
                sxy += kernel_sum(&row[split..]);
            } else {
                syy += kernel_sum(row);
            }
            off += n - i - 1;
        }
        let (fx, fy) = (nx as f64, ny as f64);
        let mean_xx = (fx + 2.0 * sxx) / (fx * fx);
        let mean_yy = (fy + 2.0 * syy) / (fy * fy);
        let mean_xy = sxy / (fx * fy);
        (mean_xx + mean_yy - 2.0 * mean_xy).max(0.0)
    }

    /// `reverse == false`: mean over current samples of `log p_curr - log p_prev`; `true`: the mirror.
    fn kl(&mut self, nx: usize, ny: usize, bandwidth: KdeBandwidth, reverse: bool) -> f64 {
        let n = nx + ny;
        self.last_bandwidth = None;
        let sigma = match bandwidth {
            KdeBandwidth::Fixed(s) => s,
            KdeBandwidth::MaxEig | KdeBandwidth::ThesisBeta => {
                let lambda = self.max_eig(n);
                if lambda.is_nan() || lambda <= 0.0 {
                    return 0.0;
                }
                if bandwidth == KdeBandwidth::ThesisBeta {
                    (lambda.sqrt() / 2.0).sqrt()
                } else {
                    lambda.sqrt()
                }
            }
        };
        self.last_bandwidth = Some(sigma);
        let scale = 1.0 / (2.0 * sigma * sigma);
        // The scored batch S occupies pooled indices `scored`; its own points come first or second.
        let scored = if reverse { 0..nx } else { nx..n };
        let ns = scored.len();
        self.dist.resize(ns * n, 0.0);
        for (row, i) in self.dist.chunks_exact_mut(n).zip(scored.clone()) {
            row.fill(0.0);
            for col in self.cols.chunks_exact(n) {
                let xi = col[i];
                for (r, &c) in row.iter_mut().zip(col) {
                    let t = xi - c;
                    *r += t * t;
                }
            }
        }
        let (n_own, n_other) = if reverse { (nx, ny) } else { (ny, nx) };
        let log_ratio_n = (n_other as f64).ln() - (n_own as f64).ln();
        let mut total = 0.0;
        for row in self.dist.chunks_exact(n) {
            let (x_part, y_part) = row.split_at(nx);
            let (own, other) = if reverse {
                (x_part, y_part)
            } else {
                (y_part, x_part)
            };
            total += logsumexp_neg_scaled(own, scale) - logsumexp_neg_scaled(other, scale);
        }
        total / ns as f64 + log_ratio_n
    }
}

/// `ln sum_j exp(-scale * d_j)`, shifted by the smallest `d_j` for stability. `d` is nonempty.
fn logsumexp_neg_scaled(d: &[f64], scale: f64) -> f64 {
    let min = d.iter().copied().fold(f64::INFINITY, f64::min);
    let sum: f64 = d.iter().map(|&v| (-scale * (v - min)).exp()).sum();
    sum.ln() - scale * min
}

/// The median of `v` (reordered in place), numpy.median's convention: the mean of the two middle values
/// for an even count. `None` when `v` is empty. Linear time (two selections at most).
pub(crate) fn median_in_place(v: &mut [f64]) -> Option<f64> {
    vigil_core::stats::median(v)
}

fn check_shape(what: &'static str, v: &[f32], batch: usize, h: usize, a: usize) -> Result<()> {
    let expected = batch * h * a;
    if batch == 0 || v.len() != expected {
        return Err(MonitorError::ShapeMismatch {
            what,
            shape: vec![batch, h, a],
            expected,
            actual: v.len(),
        });
    }
    Ok(())
}

/// One-shot convenience: builds a [`StacScorer`] for `config` and scores one pair of batches. Use a
/// scorer directly in a loop.
///
/// # Errors
/// As [`StacScorer::new`] and [`StacScorer::distance`].
pub fn stac_distance(
    config: &StacConfig,
    prev: &[f32],
    prev_batch: usize,
    curr: &[f32],
    curr_batch: usize,
) -> Result<f64> {
    StacScorer::new(config.clone())?.distance(prev, prev_batch, curr, curr_batch)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A 1-D setup: h = 2, k = 1, A = 1, so each chunk's overlap is a single value.
    fn one_d(statistic: Statistic) -> StacScorer {
        StacScorer::new(StacConfig {
            horizon: 2,
            execution_horizon: 1,
            action_dim: 1,
            dims: None,
            statistic,
        })
        .unwrap()
    }

    /// Chunks whose overlap (index 1 of prev, index 0 of curr) holds `xs` / `ys`.
    fn prev_of(xs: &[f32]) -> Vec<f32> {
        xs.iter().flat_map(|&x| [x + 100.0, x]).collect()
    }
    fn curr_of(ys: &[f32]) -> Vec<f32> {
        ys.iter().flat_map(|&y| [y, y - 100.0]).collect()
    }

    fn mmd(bandwidth: MmdBandwidth) -> Statistic {
        Statistic::Mmd { bandwidth }
    }

    #[test]
    fn median_uses_numpy_even_convention() {
        assert_eq!(median_in_place(&mut []), None);
        assert_eq!(median_in_place(&mut [3.0]), Some(3.0));
        assert_eq!(median_in_place(&mut [9.0, 1.0, 4.0]), Some(4.0));
        assert_eq!(
            median_in_place(&mut [25.0, 1.0, 4.0, 9.0, 16.0, 4.0]),
            Some(6.5)
        );
    }

    #[test]
    fn median_bandwidth_by_hand() {
        // Pooled 1-D points {0, 1, 3, 5}; squared distances 1, 9, 25, 4, 16, 4; median (4 + 9) / 2 = 6.5,
        // so gamma = 1 / 13.
        let mut s = one_d(mmd(MmdBandwidth::Median));
        let v = s
            .distance(&prev_of(&[0.0, 1.0]), 2, &curr_of(&[3.0, 5.0]), 2)
            .unwrap();
        let gamma = 1.0 / 13.0;
        assert!((s.last_bandwidth().unwrap() - gamma).abs() < 1e-15);
        let k = |a: f64, b: f64| (-gamma * (a - b) * (a - b)).exp();
        let kxx = (2.0 + 2.0 * k(0.0, 1.0)) / 4.0;
        let kyy = (2.0 + 2.0 * k(3.0, 5.0)) / 4.0;
        let kxy = (k(0.0, 3.0) + k(0.0, 5.0) + k(1.0, 3.0) + k(1.0, 5.0)) / 4.0;
        assert!((v - (kxx + kyy - 2.0 * kxy)).abs() < 1e-14, "{v}");
    }

    #[test]
    fn median_drops_exact_zeros() {
        // Pooled {0, 0, 2, 2}: nonzero squared distances are four 4s; gamma = 1/8.
        let mut s = one_d(mmd(MmdBandwidth::Median));
        s.distance(&prev_of(&[0.0, 0.0]), 2, &curr_of(&[2.0, 2.0]), 2)
            .unwrap();
        assert_eq!(s.last_bandwidth(), Some(0.125));
    }

    #[test]
    fn max_eig_bandwidth_is_the_pooled_variance_in_1d() {
        // Pooled {0, 1, 3, 5}: mean 2.25, sample variance (ddof 1) = 14.75 / 3.
        let mut s = one_d(mmd(MmdBandwidth::MaxEig));
        s.distance(&prev_of(&[0.0, 1.0]), 2, &curr_of(&[3.0, 5.0]), 2)
            .unwrap();
        assert!((s.last_bandwidth().unwrap() - 3.0 / 14.75).abs() < 1e-14);
        let mut s = one_d(Statistic::ForwardKl {
            bandwidth: KdeBandwidth::MaxEig,
        });
        s.distance(&prev_of(&[0.0, 1.0]), 2, &curr_of(&[3.0, 5.0]), 2)
            .unwrap();
        assert!((s.last_bandwidth().unwrap() - (14.75_f64 / 3.0).sqrt()).abs() < 1e-14);
    }

    #[test]
    fn max_eig_on_a_known_2d_covariance() {
        // h = 2, k = 1, A = 2: the overlap is one 2-D point per sample. Points (+-a, 0) and (0, +-b), with
        // mean 0: cov (ddof 1, n = 4) = diag(2a^2, 2b^2) / 3; lambda_max = 2 * max(a, b)^2 / 3.
        let config = StacConfig {
            horizon: 2,
            execution_horizon: 1,
            action_dim: 2,
            dims: None,
            statistic: mmd(MmdBandwidth::MaxEig),
        };
        let mut s = StacScorer::new(config).unwrap();
        let prev = [9.0, 9.0, 3.0, 0.0, 9.0, 9.0, -3.0, 0.0];
        let curr = [0.0, 2.0, 7.0, 7.0, 0.0, -2.0, 7.0, 7.0];
        s.distance(&prev, 2, &curr, 2).unwrap();
        assert!((s.last_bandwidth().unwrap() - 1.0 / 6.0).abs() < 1e-14);
    }

    #[test]
    fn mmd_is_zero_for_identical_batches_symmetric_and_grows_with_shift() {
        let xs: Vec<f32> = (0..7).map(|i| (i * i) as f32 * 0.3).collect();
        for bw in [
            MmdBandwidth::Median,
            MmdBandwidth::MaxEig,
            MmdBandwidth::Fixed(0.2),
        ] {
            let mut s = one_d(mmd(bw));
            let same = s.distance(&prev_of(&xs), 7, &curr_of(&xs), 7).unwrap();
            assert!(same.abs() < 1e-12, "{bw:?}: {same}");
            let ys: Vec<f32> = xs.iter().map(|x| x + 0.5).collect();
            let a = s.distance(&prev_of(&xs), 7, &curr_of(&ys), 7).unwrap();
            let b = s.distance(&prev_of(&ys), 7, &curr_of(&xs), 7).unwrap();
            assert!((a - b).abs() < 1e-12, "{bw:?}: {a} vs {b}");
            if bw != MmdBandwidth::Fixed(0.2) {
                continue; // adaptive bandwidths rescale with the spread; check growth at a fixed gamma
            }
            let mut last = a;
            for shift in [1.0_f32, 2.0, 4.0] {
                let ys: Vec<f32> = xs.iter().map(|x| x + shift).collect();
                let v = s.distance(&prev_of(&xs), 7, &curr_of(&ys), 7).unwrap();
                assert!(v > last, "shift {shift}: {v} <= {last}");
                last = v;
            }
        }
    }

    #[test]
    fn coinciding_points_score_zero() {
        for st in [
            mmd(MmdBandwidth::Median),
            mmd(MmdBandwidth::MaxEig),
            Statistic::ForwardKl {
                bandwidth: KdeBandwidth::MaxEig,
            },
        ] {
            let mut s = one_d(st);
            let v = s
                .distance(&prev_of(&[2.0; 3]), 3, &curr_of(&[2.0; 4]), 4)
                .unwrap();
            assert_eq!(v, 0.0);
            assert_eq!(s.last_bandwidth(), None);
        }
    }

    /// Brute force KDE log-density with every constant, straight from the definition.
    fn log_kde(x: f64, batch: &[f64], sigma: f64) -> f64 {
        let s: f64 = batch
            .iter()
            .map(|b| (-(x - b) * (x - b) / (2.0 * sigma * sigma)).exp())
            .sum();
        s.ln() - (batch.len() as f64).ln() - 0.5 * (2.0 * std::f64::consts::PI * sigma * sigma).ln()
    }

    #[test]
    fn kl_directions_match_a_brute_force_formula() {
        let xs = [0.0_f32, 0.5, 1.0];
        let ys = [2.0_f32, 2.2, 3.0, 4.1];
        let (xd, yd): (Vec<f64>, Vec<f64>) = (
            xs.iter().map(|&v| f64::from(v)).collect(),
            ys.iter().map(|&v| f64::from(v)).collect(),
        );
        let sigma = 0.7;
        let fkl: f64 = yd
            .iter()
            .map(|&y| log_kde(y, &yd, sigma) - log_kde(y, &xd, sigma))
            .sum::<f64>()
            / 4.0;
        let rkl: f64 = xd
            .iter()
            .map(|&x| log_kde(x, &xd, sigma) - log_kde(x, &yd, sigma))
            .sum::<f64>()
            / 3.0;
        let fixed = KdeBandwidth::Fixed(sigma);
        let mut f = one_d(Statistic::ForwardKl { bandwidth: fixed });
        let mut r = one_d(Statistic::ReverseKl { bandwidth: fixed });
        let got_f = f.distance(&prev_of(&xs), 3, &curr_of(&ys), 4).unwrap();
        let got_r = r.distance(&prev_of(&xs), 3, &curr_of(&ys), 4).unwrap();
        assert!((got_f - fkl).abs() < 1e-12, "{got_f} vs {fkl}");
        assert!((got_r - rkl).abs() < 1e-12, "{got_r} vs {rkl}");
        assert!(got_f > 0.0 && got_r > 0.0);
        // Asymmetry: the directions differ, and swapping the batches swaps them.
        assert!((got_f - got_r).abs() > 1e-3);
        let swapped = r.distance(&prev_of(&ys), 4, &curr_of(&xs), 3).unwrap();
        assert!((swapped - got_f).abs() < 1e-12);
    }

    #[test]
    fn thesis_beta_is_sigma_sqrt_of_half_sqrt_lambda() {
        // Pooled {0, 1, 3, 5}: lambda_max = 14.75 / 3; beta = sqrt(lambda); sigma = sqrt(beta / 2).
        let lambda = 14.75_f64 / 3.0;
        let sigma = (lambda.sqrt() / 2.0).sqrt();
        let (prev, curr) = (prev_of(&[0.0, 1.0]), curr_of(&[3.0, 5.0]));
        let mut thesis = one_d(Statistic::ForwardKl {
            bandwidth: KdeBandwidth::ThesisBeta,
        });
        let got = thesis.distance(&prev, 2, &curr, 2).unwrap();
        assert!((thesis.last_bandwidth().unwrap() - sigma).abs() < 1e-14);
        let want = one_d(Statistic::ForwardKl {
            bandwidth: KdeBandwidth::Fixed(sigma),
        })
        .distance(&prev, 2, &curr, 2)
        .unwrap();
        assert!((got - want).abs() < 1e-12, "{got} vs {want}");
        let label = Statistic::ReverseKl {
            bandwidth: KdeBandwidth::ThesisBeta,
        }
        .label();
        assert_eq!(label, "stac-rkl/thesis-beta");
    }

    #[test]
    fn kl_of_identical_batches_is_zero() {
        let xs: Vec<f32> = (0..9).map(|i| (i as f32).sin() * 4.0).collect();
        for st in [
            Statistic::ForwardKl {
                bandwidth: KdeBandwidth::MaxEig,
            },
            Statistic::ReverseKl {
                bandwidth: KdeBandwidth::Fixed(1.0),
            },
        ] {
            let v = one_d(st)
                .distance(&prev_of(&xs), 9, &curr_of(&xs), 9)
                .unwrap();
            assert!(v.abs() < 1e-12, "{st:?}: {v}");
        }
    }

    #[test]
    fn config_validation_and_serde() {
        let ok = StacConfig::default();
        ok.validate().unwrap();
        assert_eq!(ok.overlap_dim(), 16);
        let bad = |c: StacConfig| c.validate().unwrap_err().to_string();
        let e = bad(StacConfig {
            execution_horizon: 16,
            ..StacConfig::default()
        });
        assert!(e.contains("execution_horizon = 16"), "{e}");
        let e = bad(StacConfig {
            dims: Some(vec![0, 2]),
            ..StacConfig::default()
        });
        assert!(e.contains("dimension 2 >= action_dim = 2"), "{e}");
        let e = bad(StacConfig {
            statistic: mmd(MmdBandwidth::Fixed(-1.0)),
            ..StacConfig::default()
        });
        assert!(e.contains("fixed = -1"), "{e}");

        let json = r#"{"horizon": 16, "action_dim": 3, "dims": [0, 1],
                       "statistic": {"name": "stac-fkl", "bandwidth": {"fixed": 2.5}}}"#;
        let c: StacConfig = serde_json::from_str(json).unwrap();
        assert_eq!(c.execution_horizon, 8);
        assert_eq!(
            c.statistic,
            Statistic::ForwardKl {
                bandwidth: KdeBandwidth::Fixed(2.5)
            }
        );
        let back: StacConfig = serde_json::from_str(&serde_json::to_string(&c).unwrap()).unwrap();
        assert_eq!(back, c);
        let m: Statistic = serde_json::from_str(r#"{"name": "stac-mmd"}"#).unwrap();
        assert_eq!(m, Statistic::default());
        assert!(serde_json::from_str::<StacConfig>(r#"{"horizn": 16}"#).is_err());
        assert!(
            serde_json::from_str::<Statistic>(r#"{"name": "stac-mmd", "bw": "median"}"#).is_err()
        );
        assert_eq!("stac-rkl".parse::<Statistic>().unwrap().name(), "stac-rkl");
        assert!("stac-xyz".parse::<Statistic>().is_err());
        assert_eq!(mmd(MmdBandwidth::Fixed(0.5)).label(), "stac-mmd/fixed=0.5");
    }

    #[test]
    fn shapes_are_checked() {
        let mut s = StacScorer::new(StacConfig::default()).unwrap();
        let e = s
            .distance(&[0.0; 31], 1, &[0.0; 32], 1)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("previous batch") && e.contains("[1, 16, 2]") && e.contains("31"),
            "{e}"
        );
        assert!(s.distance(&[], 0, &[0.0; 32], 1).is_err());
    }
}
