//! TRAK's kernel and the action influences of rollout samples on demonstration samples, aggregated
//! per (rollout, demonstration) pair without holding the `[M, N]` sample matrix.
//!
//! With `X` the training rows' features (`[N, d]`), the kernel is `K = X^T X + lambda I` (fp32
//! product, f64 Cholesky factorisation), and the action influence of demonstration sample `s` on
//! rollout sample `s'` is `g(s')^T K^-1 g(s)` (thesis eq. C.4 with TRAK's Gauss-Newton Hessian).
//! Holdout rows are scored the same way but are not in `K` (the add-one-in influence select-k needs).
//! Unlike traker, the inverse is not divided by its mean absolute value: that rescales every score by
//! one positive constant and changes no ranking.

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::error::{CurateError, Result};
use crate::features::{EpisodeRows, SetKind, SetMeta};
use crate::npy::Matrix;

/// Training rows per block of the blockwise scoring.
const SCORE_BLOCK_ROWS: usize = 1024;

/// `K^-1` of the training features.
#[derive(Debug, Clone)]
pub struct Kernel {
    dim: usize,
    lambda: f64,
    rows: usize,
    /// `[d, d]`, symmetric.
    inverse: Vec<f32>,
}

impl Kernel {
    /// Factorises `X^T X + lambda I` of the training rows `train` (`[N, d]`).
    ///
    /// # Errors
    /// [`CurateError::Singular`] when the kernel is not positive definite;
    /// [`CurateError::Argument`] for a negative or non-finite `lambda`.
    pub fn fit(train: &Matrix, lambda: f64) -> Result<Self> {
        if !(lambda >= 0.0 && lambda.is_finite()) {
            return Err(CurateError::Argument {
                name: "lambda".into(),
                value: lambda.to_string(),
                reason: "must be finite and >= 0".into(),
            });
        }
        let d = train.cols;
        let mut gram = vec![0f32; d * d];
        // K = X^T X: [d, N] x [N, d].
        vigil_nn::ops::matmul(
            &train.data,
            true,
            &train.data,
            false,
            &mut gram,
            d,
            train.rows,
            d,
            0.0,
        );
        let mut k = nalgebra::DMatrix::<f64>::from_fn(d, d, |i, j| f64::from(gram[i * d + j]));
        for i in 0..d {
            k[(i, i)] += lambda;
        }
        let singular = || CurateError::Singular {
            lambda,
            rows: train.rows,
            dim: d,
        };
        let chol = nalgebra::linalg::Cholesky::new(k).ok_or_else(singular)?;
        let inv = chol.inverse();
        #[allow(clippy::cast_possible_truncation)]
        let inverse: Vec<f32> = (0..d * d).map(|x| inv[(x / d, x % d)] as f32).collect();
        if inverse.iter().any(|v| !v.is_finite()) {
            return Err(singular());
        }
        Ok(Self {
            dim: d,
            lambda,
            rows: train.rows,
            inverse,
        })
    }

    /// The feature dimension `d`.
    pub fn dim(&self) -> usize {
        self.dim
    }

    /// The ridge `lambda`.
    pub fn lambda(&self) -> f64 {
        self.lambda
    }

    /// Training rows in the kernel.
    pub fn rows(&self) -> usize {
        self.rows
    }

    /// `rows . K^-1` (`[M, d]`).
    pub fn apply(&self, rows: &Matrix) -> Matrix {
        let mut out = Matrix::zeros(rows.rows, self.dim);
        vigil_nn::ops::matmul(
            &rows.data,
            false,
            &self.inverse,
            false,
            &mut out.data,
            rows.rows,
            self.dim,
            self.dim,
            0.0,
        );
        out
    }
}

/// The full `[M, N]` matrix of action influences `g(test)^T K^-1 g(train)` (small sets only: checks
/// against other implementations).
pub fn action_influences(kernel: &Kernel, test: &Matrix, train: &Matrix) -> Matrix {
    let u = kernel.apply(test);
    let mut out = Matrix::zeros(test.rows, train.rows);
    vigil_nn::ops::matmul(
        &u.data,
        false,
        &train.data,
        true,
        &mut out.data,
        test.rows,
        kernel.dim,
        train.rows,
        0.0,
    );
    out
}

/// One demonstration in an [`InfluenceTable`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DemoRef {
    /// Its set (train or holdout).
    pub set: SetKind,
    /// Its rows.
    #[serde(flatten)]
    pub rows: EpisodeRows,
}

/// Action influences aggregated per (rollout `tau`, demonstration `xi`) pair, `[m, n]` each:
/// - `sum`: `sum over s' in tau, s in xi` of the action influence;
/// - `max_of_min`: `max over s' in tau` of `min over s in xi`;
/// - `min_of_max`: `min over s' in tau` of `max over s in xi`.
#[derive(Debug, Clone)]
pub struct InfluenceTable {
    /// The rollouts (rows of the matrices), with their success.
    pub rollouts: Vec<EpisodeRows>,
    /// The demonstrations (columns): the training set's, then the holdout's.
    pub demos: Vec<DemoRef>,
    /// Sums `[m, n]`.
    pub sum: Matrix,
    /// Max over rollout samples of the min over demo samples `[m, n]`.
    pub max_of_min: Matrix,
    /// Min over rollout samples of the max over demo samples `[m, n]`.
    pub min_of_max: Matrix,
}

/// Scores every rollout sample against every demonstration sample, blockwise (memory
/// `O(M * d + M * blocks)`), and aggregates per pair.
///
/// # Errors
/// [`CurateError::Argument`] when a matrix's shape disagrees with its set's rows or the kernel.
pub fn influence_table(
    kernel: &Kernel,
    rollouts: (&Matrix, &SetMeta),
    demos: &[(&Matrix, &SetMeta)],
) -> Result<InfluenceTable> {
    check_shapes(kernel, rollouts, demos)?;
    let (test, test_meta) = rollouts;
    let PerSample {
        demos: demo_refs,
        sum: row_sum,
        min: row_min,
        max: row_max,
    } = per_sample(kernel, test, demos);
    let n = demo_refs.len();
    let m = test_meta.episodes.len();
    let mut table = InfluenceTable {
        rollouts: test_meta.episodes.clone(),
        demos: demo_refs,
        sum: Matrix::zeros(m, n),
        max_of_min: Matrix {
            rows: m,
            cols: n,
            data: vec![f32::NEG_INFINITY; m * n],
        },
        min_of_max: Matrix {
            rows: m,
            cols: n,
            data: vec![f32::INFINITY; m * n],
        },
    };
    let mut sum = vec![0f64; m * n];
    for (t, ep) in test_meta.episodes.iter().enumerate() {
        for r in ep.first_row..ep.first_row + ep.rows {
            for j in 0..n {
                let k = r * n + j;
                sum[t * n + j] += row_sum[k];
                let a = &mut table.max_of_min.data[t * n + j];
                *a = a.max(row_min[k]);
                let b = &mut table.min_of_max.data[t * n + j];
                *b = b.min(row_max[k]);
            }
        }
    }
    #[allow(clippy::cast_possible_truncation)]
    for (o, v) in table.sum.data.iter_mut().zip(&sum) {
        *o = *v as f32;
    }
    Ok(table)
}

/// Per rollout sample and demonstration, the sum, min and max of the action influences over the
/// demonstration's samples (`[M, n]` each, row-major).
struct PerSample {
    demos: Vec<DemoRef>,
    sum: Vec<f64>,
    min: Vec<f32>,
    max: Vec<f32>,
}

fn per_sample(kernel: &Kernel, test: &Matrix, demos: &[(&Matrix, &SetMeta)]) -> PerSample {
    let u = kernel.apply(test);
    let big_m = test.rows;
    let demo_refs: Vec<DemoRef> = demos
        .iter()
        .flat_map(|(_, meta)| {
            meta.episodes.iter().map(|e| DemoRef {
                set: meta.kind,
                rows: e.clone(),
            })
        })
        .collect();
    let n = demo_refs.len();
    // Per rollout sample and demo: sum, min and max over the demo's samples.
    let mut row_sum = vec![0f64; big_m * n];
    let mut row_min = vec![f32::INFINITY; big_m * n];
    let mut row_max = vec![f32::NEG_INFINITY; big_m * n];
    let mut demo_offset = 0;
    for (x, meta) in demos {
        let d = kernel.dim;
        for start in (0..x.rows).step_by(SCORE_BLOCK_ROWS) {
            let rows = SCORE_BLOCK_ROWS.min(x.rows - start);
            let mut s = vec![0f32; big_m * rows];
            vigil_nn::ops::matmul(
                &u.data,
                false,
                &x.data[start * d..(start + rows) * d],
                true,
                &mut s,
                big_m,
                d,
                rows,
                0.0,
            );
            // The demos that overlap this block, with their column ranges inside it.
            let first = meta
                .episodes
                .partition_point(|e| e.first_row + e.rows <= start);
            let spans: Vec<(usize, usize, usize)> = meta.episodes[first..]
                .iter()
                .enumerate()
                .take_while(|(_, e)| e.first_row < start + rows)
                .map(|(i, e)| {
                    let lo = e.first_row.max(start) - start;
                    let hi = (e.first_row + e.rows).min(start + rows) - start;
                    (demo_offset + first + i, lo, hi)
                })
                .collect();
            row_sum
                .par_chunks_mut(n)
                .zip(row_min.par_chunks_mut(n))
                .zip(row_max.par_chunks_mut(n))
                .zip(s.par_chunks(rows))
                .for_each(|(((sum, mn), mx), srow)| {
                    for &(j, lo, hi) in &spans {
                        for &v in &srow[lo..hi] {
                            sum[j] += f64::from(v);
                            mn[j] = mn[j].min(v);
                            mx[j] = mx[j].max(v);
                        }
                    }
                });
        }
        demo_offset += meta.episodes.len();
    }
    PerSample {
        demos: demo_refs,
        sum: row_sum,
        min: row_min,
        max: row_max,
    }
}

/// The action influences of every rollout sample on every demonstration, summed over the
/// demonstration's samples: `[M, n]` row-major (`M` rollout samples, `n` demonstrations in the order
/// of [`InfluenceTable::demos`]), in f64. The linear datamodeling score ([`crate::lds`]) predicts a
/// sample's output under a model trained on a subset of the demonstrations from these.
///
/// # Errors
/// As [`influence_table`].
pub fn sample_influences(
    kernel: &Kernel,
    rollouts: (&Matrix, &SetMeta),
    demos: &[(&Matrix, &SetMeta)],
) -> Result<(Vec<DemoRef>, Vec<f64>)> {
    check_shapes(kernel, rollouts, demos)?;
    let p = per_sample(kernel, rollouts.0, demos);
    Ok((p.demos, p.sum))
}

fn check_shapes(
    kernel: &Kernel,
    rollouts: (&Matrix, &SetMeta),
    demos: &[(&Matrix, &SetMeta)],
) -> Result<()> {
    for (m, meta) in std::iter::once(&rollouts).chain(demos) {
        if m.rows != meta.rows || m.cols != kernel.dim {
            return Err(CurateError::Argument {
                name: format!("features of set {}", meta.kind.name()),
                value: format!("{} x {}", m.rows, m.cols),
                reason: format!("expected {} x {}", meta.rows, kernel.dim),
            });
        }
    }
    Ok(())
}
