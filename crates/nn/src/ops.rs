//! The kernels of the hand-written networks, on flat row-major `f32` buffers.
//!
//! Activations of the 1-D U-Net are kept channels-last, `[B, T, C]` (rows `B * T`, columns `C`), so
//! that every convolution is one large matrix product over all `B * T` positions (im2col), which is
//! what small channel counts need to run near the machine's peak. Matrix products go through
//! the `gemm` crate. The GroupNorm and Mish kernels here are the plain, serial reference (`f64`
//! statistics, the C library's `expf`) that the fused, vectorised ones of [`crate::fused`], which the
//! U-Net runs, are tested against.

/// Products smaller than this many multiply-accumulates run on the calling thread.
const GEMM_PAR_MIN: usize = 1 << 18;

/// `c = a · b + beta c`, with `a` `[m, k]` (or its transpose stored `[k, m]` when `ta`) and `b`
/// `[k, n]` (or stored `[n, k]` when `tb`); `c` is `[m, n]`; `beta` is 0 or 1. With `beta` 0 the
/// previous contents of `c` are never read (`gemm` is told not to read its destination), so `c` need
/// not be zeroed first.
///
/// Runs on the `gemm` crate (AVX-512 / AVX2 kernels selected at run time), on the rayon pool for
/// large products. `gemm` takes raw pointers; this is the only `unsafe` in vigil, allowed because
/// `results/dp-bench.md` measured it 1.3-1.6x faster than the safe `matrixmultiply` path on these
/// shapes.
///
/// # Panics
/// If a buffer is shorter than its shape says (a programming error inside this crate).
#[allow(clippy::too_many_arguments, clippy::many_single_char_names)]
pub fn matmul(
    a: &[f32],
    ta: bool,
    b: &[f32],
    tb: bool,
    c: &mut [f32],
    m: usize,
    k: usize,
    n: usize,
    beta: f32,
) {
    product(a, ta, b, tb, c, [m, k, n], beta, true);
}

/// [`matmul`] on the calling thread only, whatever the size: for products that are themselves units of
/// a parallel loop (one head and one block of rows of [`crate::mlp::Mlp`]), where a nested split would
/// only add scheduling. Same arguments as [`matmul`].
///
/// # Panics
/// If a buffer is shorter than its shape says (a programming error inside this crate).
#[allow(clippy::too_many_arguments, clippy::many_single_char_names)]
pub fn matmul_serial(
    a: &[f32],
    ta: bool,
    b: &[f32],
    tb: bool,
    c: &mut [f32],
    m: usize,
    k: usize,
    n: usize,
    beta: f32,
) {
    product(a, ta, b, tb, c, [m, k, n], beta, false);
}

/// The one call into `gemm`, behind [`matmul`] and [`matmul_serial`]; `may_split` lets a large product
/// run on the rayon pool.
#[allow(clippy::too_many_arguments, clippy::many_single_char_names)]
fn product(
    a: &[f32],
    ta: bool,
    b: &[f32],
    tb: bool,
    c: &mut [f32],
    [m, k, n]: [usize; 3],
    beta: f32,
    may_split: bool,
) {
    assert!(
        a.len() >= m * k && b.len() >= k * n && c.len() >= m * n,
        "matmul buffer shorter than its shape"
    );
    if m == 0 || n == 0 {
        return;
    }
    if k == 0 {
        if beta == 0.0 {
            c[..m * n].fill(0.0);
        }
        return;
    }
    let (a_rs, a_cs) = if ta { (1, m as isize) } else { (k as isize, 1) };
    let (b_rs, b_cs) = if tb { (1, k as isize) } else { (n as isize, 1) };
    let threads = rayon::current_num_threads();
    let parallelism = if may_split && m * n * k >= GEMM_PAR_MIN && threads > 1 {
        gemm::Parallelism::Rayon(threads)
    } else {
        gemm::Parallelism::None
    };
    #[allow(unsafe_code)]
    // SAFETY: the assert above guarantees that every index the strides describe lies inside the
    // three slices (a: m x k, b: k x n, c: m x n, row- or column-major as given); `c` is a unique
    // borrow, so it cannot alias `a` or `b`; `read_dst` is only set when `beta` asks for it.
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            c.as_mut_ptr(),
            1,
            n as isize,
            beta != 0.0,
            a.as_ptr(),
            a_cs,
            a_rs,
            b.as_ptr(),
            b_cs,
            b_rs,
            beta,
            1.0,
            false,
            false,
            false,
            parallelism,
        );
    }
}

/// Adds `bias` (`[n]`) to every row of `x` (`[rows, n]`).
pub fn add_bias(x: &mut [f32], bias: &[f32]) {
    let n = bias.len();
    for row in x.chunks_exact_mut(n) {
        for (v, b) in row.iter_mut().zip(bias) {
            *v += b;
        }
    }
}

/// Adds `bias` (`[n]`) to every row of `x` (`[rows, n]`) and applies ReLU, in one pass.
pub fn add_bias_relu(x: &mut [f32], bias: &[f32]) {
    let n = bias.len();
    for row in x.chunks_exact_mut(n) {
        for (v, b) in row.iter_mut().zip(bias) {
            *v = (*v + b).max(0.0);
        }
    }
}

/// ReLU's backward from its output: `grad[i] = 0` where `post[i] <= 0` (the input was not positive),
/// as PyTorch's `threshold_backward` does.
pub fn relu_backward(grad: &mut [f32], post: &[f32]) {
    for (g, &p) in grad.iter_mut().zip(post) {
        *g = if p > 0.0 { *g } else { 0.0 };
    }
}

/// Accumulates the column sums of `x` (`[rows, n]`) into `out` (`[n]`).
pub fn col_sum_into(x: &[f32], out: &mut [f32]) {
    let n = out.len();
    for row in x.chunks_exact(n) {
        for (o, v) in out.iter_mut().zip(row) {
            *o += v;
        }
    }
}

/// The geometry of a 1-D (transposed) convolution's index map: output position `o` and tap `j` read
/// input position `o * stride + j - pad` (for a transposed convolution the roles of input and output
/// are swapped).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Taps {
    /// Kernel size.
    pub k: usize,
    /// Stride.
    pub stride: usize,
    /// Zero padding on each side.
    pub pad: usize,
}

impl Taps {
    /// Output length of a convolution over `t_in` positions.
    pub fn conv_out(self, t_in: usize) -> usize {
        (t_in + 2 * self.pad - self.k) / self.stride + 1
    }

    /// Output length of a transposed convolution over `t_in` positions.
    pub fn conv_transpose_out(self, t_in: usize) -> usize {
        (t_in - 1) * self.stride + self.k - 2 * self.pad
    }

    fn source(self, o: usize, j: usize, t_src: usize) -> Option<usize> {
        let i = (o * self.stride + j).checked_sub(self.pad)?;
        (i < t_src).then_some(i)
    }
}

/// im2col, on the calling thread (the U-Net splits its batch across threads): `src` `[B, t_src, C]` -> `col` `[B * t_dst, k * C]` with
/// `col[(b, o), j * C + c] = src[b, o * stride + j - pad, c]` (zero outside).
pub fn unfold(
    src: &[f32],
    batch: usize,
    t_src: usize,
    channels: usize,
    t_dst: usize,
    taps: Taps,
) -> Vec<f32> {
    let mut col = vec![0f32; batch * t_dst * taps.k * channels];
    unfold_into(src, batch, t_src, channels, t_dst, taps, &mut col);
    col
}

/// [`unfold`] into `col` (`[B * t_dst, k * C]`), whose previous contents are ignored: every value,
/// the zero padding included, is written.
///
/// # Panics
/// If `col` is not `B * t_dst * k * C` long.
pub fn unfold_into(
    src: &[f32],
    batch: usize,
    t_src: usize,
    channels: usize,
    t_dst: usize,
    taps: Taps,
    col: &mut [f32],
) {
    let width = taps.k * channels;
    assert_eq!(col.len(), batch * t_dst * width, "unfold_into column size");
    let work = |(row_index, row): (usize, &mut [f32])| {
        let (b, o) = (row_index / t_dst, row_index % t_dst);
        for j in 0..taps.k {
            let seg = &mut row[j * channels..(j + 1) * channels];
            if let Some(i) = taps.source(o, j, t_src) {
                let from = (b * t_src + i) * channels;
                seg.copy_from_slice(&src[from..from + channels]);
            } else {
                seg.fill(0.0);
            }
        }
    };
    col.chunks_mut(width).enumerate().for_each(work);
}

/// col2im, the adjoint of [`unfold`], on the calling thread: scatters `col` `[B * t_dst, k * C]` into `dst` `[B, t_src, C]`
/// (accumulating).
pub fn fold_into(
    col: &[f32],
    batch: usize,
    t_src: usize,
    channels: usize,
    t_dst: usize,
    taps: Taps,
    dst: &mut [f32],
) {
    debug_assert_eq!(
        dst.len(),
        batch * t_src * channels,
        "fold_into destination size"
    );
    let width = taps.k * channels;
    let per_batch = t_src * channels;
    let work = |(b, out): (usize, &mut [f32])| {
        for o in 0..t_dst {
            let row = &col[(b * t_dst + o) * width..(b * t_dst + o + 1) * width];
            for j in 0..taps.k {
                if let Some(i) = taps.source(o, j, t_src) {
                    let d = &mut out[i * channels..(i + 1) * channels];
                    for (dv, cv) in d.iter_mut().zip(&row[j * channels..(j + 1) * channels]) {
                        *dv += cv;
                    }
                }
            }
        }
    };
    dst.chunks_mut(per_batch).enumerate().for_each(work);
}

/// `mish(x) = x tanh(softplus(x))`, computed with one exponential as `x w / (w + 2)`,
/// `w = e^x (e^x + 2)`.
#[inline]
pub fn mish_scalar(x: f32) -> f32 {
    if x > 20.0 {
        return x;
    }
    let e = x.exp();
    let w = e * (e + 2.0);
    x * w / (w + 2.0)
}

/// `d mish / dx`.
#[inline]
pub fn mish_grad_scalar(x: f32) -> f32 {
    if x > 20.0 {
        return 1.0;
    }
    let e = x.exp();
    let w = e * (e + 2.0);
    let tsp = w / (w + 2.0);
    let sig = e / (1.0 + e);
    tsp + x * (1.0 - tsp * tsp) * sig
}

/// `out = mish(x)`.
pub fn mish(x: &[f32]) -> Vec<f32> {
    let mut out = vec![0f32; x.len()];
    mish_into(x, &mut out);
    out
}

/// [`mish`] into `out` (as long as `x`; its previous contents are ignored).
///
/// # Panics
/// If `out` and `x` differ in length.
pub fn mish_into(x: &[f32], out: &mut [f32]) {
    assert_eq!(out.len(), x.len(), "mish_into output size");
    for (o, i) in out.iter_mut().zip(x) {
        *o = mish_scalar(*i);
    }
}

/// In place: `grad *= mish'(x)`.
pub fn mish_backward(x: &[f32], grad: &mut [f32]) {
    for (g, i) in grad.iter_mut().zip(x) {
        *g *= mish_grad_scalar(*i);
    }
}

/// What GroupNorm's backward needs: the normalised input and `1 / std` per (sample, group).
#[derive(Debug, Clone, Default)]
pub struct GroupNormCache {
    /// `(x - mean) / std`, `[B, T, C]`.
    pub xhat: Vec<f32>,
    /// `1 / sqrt(var + eps)`, `[B, G]`.
    pub rstd: Vec<f32>,
}

/// GroupNorm over `[B, T, C]` channels-last with `groups` groups of `C / groups` channels, statistics
/// over `T x C / groups` values; `eps` inside the square root; `gamma`, `beta` per channel.
#[allow(clippy::too_many_arguments)]
pub fn group_norm(
    x: &[f32],
    batch: usize,
    t: usize,
    c: usize,
    groups: usize,
    gamma: &[f32],
    beta: &[f32],
    eps: f32,
    keep: bool,
) -> (Vec<f32>, Option<GroupNormCache>) {
    let mut y = vec![0f32; x.len()];
    let shape = NormShape {
        batch,
        t,
        c,
        groups,
    };
    if !keep {
        group_norm_into(x, shape, gamma, beta, eps, &mut y, None);
        return (y, None);
    }
    let mut cache = GroupNormCache {
        xhat: vec![0f32; x.len()],
        rstd: vec![0f32; batch * groups],
    };
    group_norm_into(x, shape, gamma, beta, eps, &mut y, Some(&mut cache));
    (y, Some(cache))
}

/// The shape of a [`group_norm_into`]: `[batch, t, c]` channels-last in `groups` groups.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct NormShape {
    /// Samples.
    pub batch: usize,
    /// Positions per sample.
    pub t: usize,
    /// Channels.
    pub c: usize,
    /// Groups (dividing `c`).
    pub groups: usize,
}

/// [`group_norm`] into `y` (as long as `x`; its previous contents are ignored), filling `cache`
/// (whose `xhat` must be as long as `x` and `rstd` `batch * groups` long) when given.
///
/// # Panics
/// If a buffer has the wrong length.
pub fn group_norm_into(
    x: &[f32],
    shape: NormShape,
    gamma: &[f32],
    beta: &[f32],
    eps: f32,
    y: &mut [f32],
    cache: Option<&mut GroupNormCache>,
) {
    let NormShape {
        batch,
        t,
        c,
        groups,
    } = shape;
    assert!(
        x.len() == batch * t * c && y.len() == x.len(),
        "group_norm_into buffer size"
    );
    let cg = c / groups;
    let count = (t * cg) as f64;
    let per_batch = t * c;
    // One sample: statistics per group, then the normalised values (kept in `hb` when given) and
    // the affine output.
    let sample =
        |b: usize, yb: &mut [f32], mut hb: Option<&mut [f32]>, mut rb: Option<&mut [f32]>| {
            let xb = &x[b * per_batch..(b + 1) * per_batch];
            for g in 0..groups {
                let (mut s, mut s2) = (0f64, 0f64);
                for ti in 0..t {
                    for &v in &xb[ti * c + g * cg..ti * c + (g + 1) * cg] {
                        s += f64::from(v);
                        s2 += f64::from(v) * f64::from(v);
                    }
                }
                let mean = s / count;
                let var = (s2 / count - mean * mean).max(0.0);
                let r = (1.0 / (var + f64::from(eps)).sqrt()) as f32;
                let mean = mean as f32;
                if let Some(rb) = rb.as_deref_mut() {
                    rb[g] = r;
                }
                for ti in 0..t {
                    let base = ti * c + g * cg;
                    for ch in 0..cg {
                        let h = (xb[base + ch] - mean) * r;
                        if let Some(hb) = hb.as_deref_mut() {
                            hb[base + ch] = h;
                        }
                        yb[base + ch] = h * gamma[g * cg + ch] + beta[g * cg + ch];
                    }
                }
            }
        };
    if let Some(cache) = cache {
        let GroupNormCache { xhat, rstd } = cache;
        assert!(
            xhat.len() == x.len() && rstd.len() == batch * groups,
            "group_norm_into cache size"
        );
        #[allow(clippy::type_complexity)]
        let work = |(b, ((yb, hb), rb)): (usize, ((&mut [f32], &mut [f32]), &mut [f32]))| {
            sample(b, yb, Some(hb), Some(rb));
        };
        y.chunks_mut(per_batch)
            .zip(xhat.chunks_mut(per_batch))
            .zip(rstd.chunks_mut(groups))
            .enumerate()
            .for_each(work);
    } else {
        let work = |(b, yb): (usize, &mut [f32])| sample(b, yb, None, None);
        y.chunks_mut(per_batch).enumerate().for_each(work);
    }
}

/// GroupNorm backward: returns `dx` and accumulates `dgamma`, `dbeta`.
#[allow(clippy::too_many_arguments)]
pub fn group_norm_backward(
    cache: &GroupNormCache,
    dy: &[f32],
    batch: usize,
    t: usize,
    c: usize,
    groups: usize,
    gamma: &[f32],
    dgamma: &mut [f32],
    dbeta: &mut [f32],
) -> Vec<f32> {
    debug_assert_eq!(dy.len(), batch * t * c, "group_norm_backward input size");
    let cg = c / groups;
    let count = (t * cg) as f32;
    let per_batch = t * c;
    for (i, (&d, &h)) in dy.iter().zip(&cache.xhat).enumerate() {
        let ch = i % c;
        dgamma[ch] += d * h;
        dbeta[ch] += d;
    }
    let mut dx = vec![0f32; dy.len()];
    let work = |(b, dxb): (usize, &mut [f32])| {
        let dyb = &dy[b * per_batch..(b + 1) * per_batch];
        let hb = &cache.xhat[b * per_batch..(b + 1) * per_batch];
        for g in 0..groups {
            let r = cache.rstd[b * groups + g];
            let (mut m1, mut m2) = (0f32, 0f32);
            for ti in 0..t {
                for ch in 0..cg {
                    let i = ti * c + g * cg + ch;
                    let dh = dyb[i] * gamma[g * cg + ch];
                    m1 += dh;
                    m2 += dh * hb[i];
                }
            }
            m1 /= count;
            m2 /= count;
            for ti in 0..t {
                for ch in 0..cg {
                    let i = ti * c + g * cg + ch;
                    let dh = dyb[i] * gamma[g * cg + ch];
                    dxb[i] = r * (dh - m1 - hb[i] * m2);
                }
            }
        }
    };
    dx.chunks_mut(per_batch).enumerate().for_each(work);
    dx
}

/// Elementwise `a += b`.
pub fn add_assign(a: &mut [f32], b: &[f32]) {
    for (x, y) in a.iter_mut().zip(b) {
        *x += y;
    }
}

/// Concatenates `[rows, ca]` and `[rows, cb]` along columns.
pub fn concat_cols(a: &[f32], ca: usize, b: &[f32], cb: usize) -> Vec<f32> {
    let mut out = vec![0f32; a.len() + b.len()];
    concat_cols_into(a, ca, b, cb, &mut out);
    out
}

/// [`concat_cols`] into `out` (`[rows, ca + cb]`; its previous contents are ignored).
///
/// # Panics
/// If `out` is not as long as `a` and `b` together.
pub fn concat_cols_into(a: &[f32], ca: usize, b: &[f32], cb: usize, out: &mut [f32]) {
    assert_eq!(out.len(), a.len() + b.len(), "concat_cols_into output size");
    for ((o, ra), rb) in out
        .chunks_exact_mut(ca + cb)
        .zip(a.chunks_exact(ca))
        .zip(b.chunks_exact(cb))
    {
        o[..ca].copy_from_slice(ra);
        o[ca..].copy_from_slice(rb);
    }
}

/// Splits `[rows, ca + cb]` into its first `ca` and last `cb` columns.
pub fn split_cols(x: &[f32], ca: usize, cb: usize) -> (Vec<f32>, Vec<f32>) {
    let w = ca + cb;
    let rows = x.len() / w;
    let mut a = Vec::with_capacity(rows * ca);
    let mut b = Vec::with_capacity(rows * cb);
    for r in 0..rows {
        a.extend_from_slice(&x[r * w..r * w + ca]);
        b.extend_from_slice(&x[r * w + ca..(r + 1) * w]);
    }
    (a, b)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn matmul_handles_transposes() {
        // a = [[1,2,3],[4,5,6]] (2x3), b = [[1,0],[0,1],[1,1]] (3x2)
        let a = [1.0, 2.0, 3.0, 4.0, 5.0, 6.0];
        let b = [1.0, 0.0, 0.0, 1.0, 1.0, 1.0];
        let mut c = [0f32; 4];
        matmul(&a, false, &b, false, &mut c, 2, 3, 2, 0.0);
        assert_eq!(c, [4.0, 5.0, 10.0, 11.0]);
        let at = [1.0, 4.0, 2.0, 5.0, 3.0, 6.0];
        let bt = [1.0, 0.0, 1.0, 0.0, 1.0, 1.0];
        let mut c2 = [1f32; 4];
        matmul(&at, true, &bt, true, &mut c2, 2, 3, 2, 1.0);
        assert_eq!(c2, [5.0, 6.0, 11.0, 12.0]);
    }

    #[test]
    fn fold_is_the_adjoint_of_unfold() {
        // <unfold(x), y> == <x, fold(y)> for random x, y.
        for taps in [
            Taps {
                k: 5,
                stride: 1,
                pad: 2,
            },
            Taps {
                k: 3,
                stride: 2,
                pad: 1,
            },
            Taps {
                k: 4,
                stride: 2,
                pad: 1,
            },
        ] {
            let (b, t, c) = (2, 8, 3);
            let t_dst = if taps.k == 4 { 4 } else { taps.conv_out(t) };
            let x: Vec<f32> = (0..b * t * c)
                .map(|i| ((i * 37 % 17) as f32) - 8.0)
                .collect();
            let col = unfold(&x, b, t, c, t_dst, taps);
            let y: Vec<f32> = (0..col.len())
                .map(|i| ((i * 13 % 11) as f32) - 5.0)
                .collect();
            let mut fx = vec![0f32; x.len()];
            fold_into(&y, b, t, c, t_dst, taps, &mut fx);
            let lhs: f32 = col.iter().zip(&y).map(|(a, b)| a * b).sum();
            let rhs: f32 = x.iter().zip(&fx).map(|(a, b)| a * b).sum();
            assert_eq!(lhs, rhs, "{taps:?}");
        }
    }

    #[test]
    fn mish_and_its_gradient() {
        for &x in &[-30f32, -3.0, -0.5, 0.0, 0.7, 4.0, 25.0] {
            let exact = f64::from(x) * (f64::from(x).exp().ln_1p()).tanh();
            assert!(
                (f64::from(mish_scalar(x)) - exact).abs() < 1e-5 * (1.0 + exact.abs()),
                "{x}"
            );
            let h = 1e-3f64;
            let f = |v: f64| v * (v.exp().ln_1p()).tanh();
            let fd = (f(f64::from(x) + h) - f(f64::from(x) - h)) / (2.0 * h);
            assert!(
                (f64::from(mish_grad_scalar(x)) - fd).abs() < 1e-4,
                "{x}: {} vs {fd}",
                mish_grad_scalar(x)
            );
        }
    }

    #[test]
    fn group_norm_normalises_each_group_and_its_gradient_checks() {
        let (b, t, c, g) = (2, 3, 4, 2);
        let x: Vec<f32> = (0..b * t * c)
            .map(|i| ((i * 29 % 23) as f32) * 0.3 - 2.0)
            .collect();
        let gamma = vec![1.5f32, 0.5, -1.0, 2.0];
        let beta = vec![0.1f32, -0.2, 0.3, 0.0];
        let (y, cache) = group_norm(&x, b, t, c, g, &gamma, &beta, 1e-5, true);
        let cache = cache.unwrap();
        // Unit variance of xhat per group.
        for bi in 0..b {
            for gi in 0..g {
                let vals: Vec<f32> = (0..t)
                    .flat_map(|ti| (0..2).map(move |ch| (bi * t + ti) * c + gi * 2 + ch))
                    .map(|i| cache.xhat[i])
                    .collect();
                let mean: f32 = vals.iter().sum::<f32>() / vals.len() as f32;
                let var: f32 =
                    vals.iter().map(|v| (v - mean).powi(2)).sum::<f32>() / vals.len() as f32;
                assert!(
                    mean.abs() < 1e-5 && (var - 1.0).abs() < 1e-3,
                    "{mean} {var}"
                );
            }
        }
        // Gradient check of sum(w * y) wrt x.
        let w: Vec<f32> = (0..y.len()).map(|i| ((i * 7 % 5) as f32) - 2.0).collect();
        let (mut dg, mut db) = (vec![0f32; c], vec![0f32; c]);
        let dx = group_norm_backward(&cache, &w, b, t, c, g, &gamma, &mut dg, &mut db);
        let loss = |x: &[f32]| -> f64 {
            let (y, _) = group_norm(x, b, t, c, g, &gamma, &beta, 1e-5, false);
            y.iter().zip(&w).map(|(a, b)| f64::from(a * b)).sum()
        };
        for i in [0usize, 5, 11, 17, 23] {
            let mut xp = x.clone();
            xp[i] += 1e-2;
            let mut xm = x.clone();
            xm[i] -= 1e-2;
            let fd = (loss(&xp) - loss(&xm)) / 2e-2;
            assert!(
                (f64::from(dx[i]) - fd).abs() < 2e-2 * (1.0 + fd.abs()),
                "{i}: {} vs {fd}",
                dx[i]
            );
        }
    }
}
