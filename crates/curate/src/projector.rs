//! Random projections of `p`-dimensional gradients to `d` dimensions that preserve inner products
//! (Johnson-Lindenstrauss), as TRAK uses them.
//!
//! - [`ProjectorKind::Srht`] (default): a subsampled randomised Hadamard transform, `x -> S H D x`
//!   with `D` seeded random signs, `H` the (unnormalised, `+-1`) Walsh-Hadamard transform of size
//!   `P = next_power_of_two(p)` (the gradient zero-padded) and `S` `d` distinct seeded coordinates.
//!   It costs `O(P log P)` per gradient and holds no `p x d` matrix: for the shipped 1.39M-parameter
//!   U-Net, `P = 2^21`. `E[<Sx, Sy>] = d <x, y>`, the same scale as a dense `N(0, 1)` matrix.
//! - [`ProjectorKind::Gaussian`]: a dense `N(0, 1)` `p x d` matrix, generated on the fly in blocks of
//!   rows from the seed (never held whole); `O(p d)` per gradient, for checking the structured one.
//! - [`ProjectorKind::Identity`]: no projection (`d = p`), for exact influence on tiny models.
//! - [`Projector::from_matrix`]: a given `p x d` matrix (for instance the one `traker` used), so two
//!   implementations can be compared on the same projection.

use rand::Rng as _;
use rand_distr::StandardNormal;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::error::{CurateError, Result};
use crate::npy::Matrix;

/// Which projection.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ProjectorKind {
    /// Subsampled randomised Hadamard transform (structured, `O(p log p)`).
    Srht,
    /// Dense Gaussian, generated in blocks from the seed (`O(p d)`).
    Gaussian,
    /// No projection: `d = p`.
    Identity,
    /// A matrix read from a `.npy` file (`[p, d]`).
    Matrix,
}

impl std::str::FromStr for ProjectorKind {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Self, String> {
        match s {
            "srht" => Ok(Self::Srht),
            "gaussian" => Ok(Self::Gaussian),
            "identity" => Ok(Self::Identity),
            "matrix" => Ok(Self::Matrix),
            other => Err(format!(
                "unknown projector {other:?} (srht, gaussian, identity, matrix)"
            )),
        }
    }
}

/// Settings of a projection.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ProjectorConfig {
    /// Which projection (default SRHT).
    pub kind: ProjectorKind,
    /// Output dimension `d` (default 4000, the thesis's; ignored by the identity).
    pub dim: usize,
    /// Seed of the signs, coordinates or Gaussian entries (default 0).
    pub seed: u64,
}

impl Default for ProjectorConfig {
    fn default() -> Self {
        Self {
            kind: ProjectorKind::Srht,
            dim: 4000,
            seed: 0,
        }
    }
}

/// Rows of the Gaussian matrix generated per block (one seeded stream each).
const GAUSSIAN_BLOCK_ROWS: usize = 1024;
/// Levels of the Hadamard transform done inside one cache-sized block before the strided passes.
const FWHT_BLOCK: usize = 1 << 12;

/// A projection of gradients of one length.
#[derive(Debug, Clone)]
pub struct Projector {
    kind: ProjectorKind,
    p: usize,
    d: usize,
    seed: u64,
    /// SRHT: `D`'s signs (`+-1`, `[p]`) and `S`'s coordinates (`[d]`, ascending) in `[0, P)`.
    signs: Vec<f32>,
    coords: Vec<usize>,
    padded: usize,
    /// A given matrix `[p, d]`.
    matrix: Option<Matrix>,
}

impl Projector {
    /// A projector of `p`-dimensional gradients.
    ///
    /// # Errors
    /// [`CurateError::Argument`] for `d = 0`, an SRHT with `d > P`, or the matrix kind (use
    /// [`Self::from_matrix`]).
    pub fn new(config: &ProjectorConfig, p: usize) -> Result<Self> {
        let bad = |reason: String| CurateError::Argument {
            name: "projector".into(),
            value: format!("{:?} d = {} for p = {p}", config.kind, config.dim),
            reason,
        };
        let d = match config.kind {
            ProjectorKind::Identity => p,
            _ => config.dim,
        };
        if d == 0 || p == 0 {
            return Err(bad("both dimensions must be positive".into()));
        }
        let mut out = Self {
            kind: config.kind,
            p,
            d,
            seed: config.seed,
            signs: Vec::new(),
            coords: Vec::new(),
            padded: p,
            matrix: None,
        };
        match config.kind {
            ProjectorKind::Srht => {
                let padded = p.next_power_of_two();
                if d > padded {
                    return Err(bad(format!(
                        "an SRHT keeps at most P = {padded} coordinates"
                    )));
                }
                let mut rng = vigil_core::rng::seeded(vigil_core::rng::derive_seed(config.seed, 1));
                out.signs = (0..p)
                    .map(|_| if rng.random::<bool>() { 1.0 } else { -1.0 })
                    .collect();
                let mut coords = rand::seq::index::sample(&mut rng, padded, d).into_vec();
                coords.sort_unstable();
                out.coords = coords;
                out.padded = padded;
            }
            ProjectorKind::Gaussian | ProjectorKind::Identity => {}
            ProjectorKind::Matrix => {
                return Err(bad(
                    "a matrix projector is built from its file (Projector::from_matrix)".into(),
                ));
            }
        }
        Ok(out)
    }

    /// A projector that multiplies by a given `[p, d]` matrix.
    pub fn from_matrix(matrix: Matrix) -> Self {
        Self {
            kind: ProjectorKind::Matrix,
            p: matrix.rows,
            d: matrix.cols,
            seed: 0,
            signs: Vec::new(),
            coords: Vec::new(),
            padded: matrix.rows,
            matrix: Some(matrix),
        }
    }

    /// Input dimension `p`.
    pub fn input_dim(&self) -> usize {
        self.p
    }

    /// Output dimension `d`.
    pub fn output_dim(&self) -> usize {
        self.d
    }

    /// Which projection.
    pub fn kind(&self) -> ProjectorKind {
        self.kind
    }

    /// Projects `n` gradients (`grads`: `[n, p]`) into `out` (`[n, d]`), in parallel over rows (the
    /// Gaussian and matrix kinds as one blocked matrix product).
    ///
    /// # Panics
    /// If a buffer's length does not match `n` (a programming error).
    pub fn project(&self, grads: &[f32], n: usize, out: &mut [f32]) {
        assert_eq!(grads.len(), n * self.p, "gradients [n, p]");
        assert_eq!(out.len(), n * self.d, "output [n, d]");
        match self.kind {
            ProjectorKind::Identity => out.copy_from_slice(grads),
            ProjectorKind::Srht => {
                out.par_chunks_mut(self.d)
                    .zip(grads.par_chunks(self.p))
                    .for_each(|(o, g)| self.srht_one(g, o));
            }
            ProjectorKind::Gaussian => {
                out.fill(0.0);
                let mut block = Vec::new();
                for (b, start) in (0..self.p).step_by(GAUSSIAN_BLOCK_ROWS).enumerate() {
                    let rows = GAUSSIAN_BLOCK_ROWS.min(self.p - start);
                    self.gaussian_block(b, rows, &mut block);
                    // out[n, d] += grads[n, start..start + rows] . block[rows, d]
                    let sub: Vec<f32> = grads
                        .chunks(self.p)
                        .flat_map(|g| g[start..start + rows].iter().copied())
                        .collect();
                    vigil_nn::ops::matmul(&sub, false, &block, false, out, n, rows, self.d, 1.0);
                }
            }
            ProjectorKind::Matrix => {
                let m = self
                    .matrix
                    .as_ref()
                    .expect("a matrix projector holds its matrix");
                vigil_nn::ops::matmul(grads, false, &m.data, false, out, n, self.p, self.d, 0.0);
            }
        }
    }

    /// The dense matrix `[p, d]` of this projection (for exporting it to another implementation).
    /// SRHT and identity are materialised column by column: only for small `p`.
    pub fn dense(&self) -> Matrix {
        match self.kind {
            ProjectorKind::Matrix => self.matrix.clone().expect("held"),
            ProjectorKind::Gaussian => {
                let mut m = Matrix::zeros(self.p, self.d);
                let mut block = Vec::new();
                for (b, start) in (0..self.p).step_by(GAUSSIAN_BLOCK_ROWS).enumerate() {
                    let rows = GAUSSIAN_BLOCK_ROWS.min(self.p - start);
                    self.gaussian_block(b, rows, &mut block);
                    m.data[start * self.d..(start + rows) * self.d].copy_from_slice(&block);
                }
                m
            }
            ProjectorKind::Srht | ProjectorKind::Identity => {
                let mut m = Matrix::zeros(self.p, self.d);
                let mut e = vec![0f32; self.p];
                let mut row = vec![0f32; self.d];
                for i in 0..self.p {
                    e[i] = 1.0;
                    self.project(&e, 1, &mut row);
                    e[i] = 0.0;
                    m.data[i * self.d..(i + 1) * self.d].copy_from_slice(&row);
                }
                m
            }
        }
    }

    /// Rows `[b * BLOCK, b * BLOCK + rows)` of the Gaussian matrix, `[rows, d]`.
    fn gaussian_block(&self, b: usize, rows: usize, block: &mut Vec<f32>) {
        let mut rng = vigil_core::rng::seeded(vigil_core::rng::derive_seed(
            vigil_core::rng::derive_seed(self.seed, 2),
            b as u64,
        ));
        block.clear();
        block.extend((0..rows * self.d).map(|_| rng.sample::<f32, _>(StandardNormal)));
    }

    fn srht_one(&self, g: &[f32], out: &mut [f32]) {
        let mut buf = vec![0f32; self.padded];
        for ((b, &x), &s) in buf.iter_mut().zip(g).zip(&self.signs) {
            *b = x * s;
        }
        fwht(&mut buf);
        for (o, &c) in out.iter_mut().zip(&self.coords) {
            *o = buf[c];
        }
    }
}

/// The unnormalised Walsh-Hadamard transform in place (`a.len()` a power of two): the levels that
/// fit a cache-sized block first, block by block, then the wide strided levels.
fn fwht(a: &mut [f32]) {
    let n = a.len();
    debug_assert!(n.is_power_of_two());
    let block = FWHT_BLOCK.min(n);
    for chunk in a.chunks_exact_mut(block) {
        let mut h = 1;
        while h < block {
            butterfly_level(chunk, h);
            h *= 2;
        }
    }
    let mut h = block;
    while h < n {
        butterfly_level(a, h);
        h *= 2;
    }
}

fn butterfly_level(a: &mut [f32], h: usize) {
    for pair in a.chunks_exact_mut(2 * h) {
        let (x, y) = pair.split_at_mut(h);
        for (u, v) in x.iter_mut().zip(y.iter_mut()) {
            let (s, t) = (*u + *v, *u - *v);
            *u = s;
            *v = t;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn dot(a: &[f32], b: &[f32]) -> f64 {
        a.iter()
            .zip(b)
            .map(|(x, y)| f64::from(*x) * f64::from(*y))
            .sum()
    }

    #[test]
    fn fwht_matches_the_definition() {
        let x: Vec<f32> = (0..8).map(|i| (i as f32).sin()).collect();
        let mut y = x.clone();
        fwht(&mut y);
        for (k, yk) in y.iter().enumerate() {
            let want: f32 = x
                .iter()
                .enumerate()
                .map(|(j, xj)| {
                    if (j & k).count_ones() % 2 == 0 {
                        *xj
                    } else {
                        -*xj
                    }
                })
                .sum();
            assert!((yk - want).abs() < 1e-5, "{k}: {yk} vs {want}");
        }
        // Blocked and plain agree beyond one block.
        let n = FWHT_BLOCK * 4;
        let x: Vec<f32> = (0..n).map(|i| ((i * 7919) % 13) as f32 - 6.0).collect();
        let mut blocked = x.clone();
        fwht(&mut blocked);
        let mut plain = x;
        let mut h = 1;
        while h < n {
            butterfly_level(&mut plain, h);
            h *= 2;
        }
        assert_eq!(blocked, plain);
    }

    #[test]
    fn projections_preserve_inner_products_on_average() {
        let p = 3000;
        let mut rng = vigil_core::rng::seeded(5);
        let x: Vec<f32> = (0..p).map(|_| rng.sample(StandardNormal)).collect();
        let y: Vec<f32> = x
            .iter()
            .map(|v| 0.6 * v + 0.8 * rng.sample::<f32, _>(StandardNormal))
            .collect();
        let exact = dot(&x, &y);
        for kind in [ProjectorKind::Srht, ProjectorKind::Gaussian] {
            let d = 1024;
            let proj = Projector::new(
                &ProjectorConfig {
                    kind,
                    dim: d,
                    seed: 3,
                },
                p,
            )
            .unwrap();
            let mut both = x.clone();
            both.extend_from_slice(&y);
            let mut out = vec![0f32; 2 * d];
            proj.project(&both, 2, &mut out);
            let est = dot(&out[..d], &out[d..]) / d as f64;
            // JL: relative error ~ sqrt(2 / d) of ||x|| ||y||.
            let scale = dot(&x, &x).sqrt() * dot(&y, &y).sqrt();
            assert!(
                (est - exact).abs() < 0.15 * scale,
                "{kind:?}: {est} vs {exact}"
            );
        }
    }

    #[test]
    fn dense_form_reproduces_the_projection() {
        let p = 40;
        for kind in [
            ProjectorKind::Srht,
            ProjectorKind::Gaussian,
            ProjectorKind::Identity,
        ] {
            let proj = Projector::new(
                &ProjectorConfig {
                    kind,
                    dim: 16,
                    seed: 9,
                },
                p,
            )
            .unwrap();
            let m = proj.dense();
            let g: Vec<f32> = (0..p).map(|i| (i as f32 * 0.37).cos()).collect();
            let mut fast = vec![0f32; proj.output_dim()];
            proj.project(&g, 1, &mut fast);
            let again = Projector::from_matrix(m);
            let mut slow = vec![0f32; proj.output_dim()];
            again.project(&g, 1, &mut slow);
            for (a, b) in fast.iter().zip(&slow) {
                assert!((a - b).abs() < 1e-4, "{kind:?}: {a} vs {b}");
            }
        }
    }
}
