//! Fused, vectorised kernels of the U-Net's `GroupNorm -> Mish [-> FiLM]` blocks, forward and
//! backward, on channels-last `[B, T, C]` buffers.
//!
//! [`crate::ops`] runs each of GroupNorm, Mish and FiLM as its own pass over memory, with `f64`
//! statistics and the C library's `expf`. Here one call does the whole block for the samples it is
//! given, on the calling thread (the U-Net splits its batch across threads once per pass instead):
//!
//! - statistics in `f32`, two-pass (the mean, then the mean squared deviation), accumulated per
//!   channel across positions (so the loop runs along contiguous channels and vectorises) and then
//!   summed over each group's channels in a fixed order;
//! - the affine map folded into one multiply-add per value, `x * a + b` with `a = gamma / std`,
//!   `b = beta - mean * a` (as PyTorch's CPU kernel does);
//! - Mish with a polynomial exponential ([`exp`]) that the compiler vectorises;
//! - every loop compiled for the best instruction set the CPU has (AVX2 + FMA, AVX-512, NEON), chosen
//!   at run time through `pulp`; the arithmetic is written without fused multiply-adds, so every
//!   path gives the same bits.
//!
//! Against [`crate::ops`] the results differ in the last bits (different summation order, `f32`
//! statistics, `exp` within 2 ulp of `expf`); the tests below bound the difference, and
//! `vigil bench dp` checks the U-Net against PyTorch in the same run.

// The scalar helpers must be inlined into the loops that `pulp` compiles for the CPU's instruction set
// (a call would run them at the baseline width); `#[inline(always)]` is what guarantees it.
#![allow(clippy::inline_always)]

use crate::ops::NormShape;

/// `log2(e)`.
const LOG2E: f32 = std::f32::consts::LOG2_E;
/// `ln(2)` split into a part exact in few bits and the rest (Cody-Waite range reduction).
const LN2_HI: f32 = 0.693_359_4;
const LN2_LO: f32 = -2.121_944_4e-4;
/// `1.5 * 2^23`: adding and subtracting it rounds an `f32` of magnitude below `2^22` to an integer.
const ROUND_MAGIC: f32 = 12_582_912.0;

/// `e^x`, within 2 ulp of the exact value for `x` in `[-87, 88]`, `x` clamped to that range outside
/// (so `exp(-inf)` is about `1.6e-38`, not 0). Branch-free, so loops over it vectorise. NaN gives NaN
/// through `max`/`min` only on some paths: callers never pass NaN on purpose.
#[inline(always)]
#[must_use]
pub fn exp(x: f32) -> f32 {
    #[allow(clippy::manual_clamp)] // max/min: no NaN or order checks in the vector loop
    let x = x.max(-87.0).min(88.0);
    // `shifted` holds round(x log2 e) in its low mantissa bits (its bits are those of 1.5 * 2^23 plus n).
    let shifted = x * LOG2E + ROUND_MAGIC;
    let n = shifted - ROUND_MAGIC;
    let r = (x - n * LN2_HI) - n * LN2_LO;
    // Minimax polynomial of e^r on [-ln2/2, ln2/2] (Cephes `expf`).
    let p = 1.987_569_1e-4_f32;
    let p = p * r + 1.398_2e-3;
    let p = p * r + 8.333_452e-3;
    let p = p * r + 4.166_579_6e-2;
    let p = p * r + 1.666_666_5e-1;
    let p = p * r + 0.5;
    let e_r = p * (r * r) + r + 1.0;
    // 2^n from its exponent bits; n lies in [-126, 127] after the clamp. Integer arithmetic on the
    // bits only (no float-to-int conversion), so that the loop vectorises.
    let n_bits = shifted.to_bits().wrapping_sub(ROUND_MAGIC.to_bits());
    let two_n = f32::from_bits(n_bits.wrapping_add(127) << 23);
    e_r * two_n
}

/// `mish(x) = x tanh(softplus(x)) = x w / (w + 2)`, `w = e^x (e^x + 2)`, with [`exp`]; exactly `x`
/// above 20 (where `tanh(softplus(x))` rounds to 1).
#[inline(always)]
#[must_use]
pub fn mish(x: f32) -> f32 {
    let e = exp(x.min(20.0));
    let w = e * (e + 2.0);
    let m = x * w / (w + 2.0);
    if x > 20.0 { x } else { m }
}

/// `d mish / dx` with [`exp`]; exactly 1 above 20.
#[inline(always)]
#[must_use]
pub fn mish_grad(x: f32) -> f32 {
    let e = exp(x.min(20.0));
    let w = e * (e + 2.0);
    let tsp = w / (w + 2.0);
    let sig = e / (1.0 + e);
    let g = tsp + x * (1.0 - tsp * tsp) * sig;
    if x > 20.0 { 1.0 } else { g }
}

/// Runs `f` compiled for the best instruction set this CPU has (chosen at run time).
#[inline(always)]
fn vectorised<R>(f: impl FnOnce() -> R) -> R {
    pulp::Arch::new().dispatch(f)
}

/// `out = mish(x)`, on the calling thread.
///
/// # Panics
/// If `out` and `x` differ in length.
pub fn mish_into(x: &[f32], out: &mut [f32]) {
    assert_eq!(out.len(), x.len(), "mish_into output size");
    vectorised(
        #[inline(always)]
        || {
            for (o, &v) in out.iter_mut().zip(x) {
                *o = mish(v);
            }
        },
    );
}

/// In place: `grad *= mish'(x)`, on the calling thread.
///
/// # Panics
/// If `grad` and `x` differ in length.
pub fn mish_backward(x: &[f32], grad: &mut [f32]) {
    assert_eq!(grad.len(), x.len(), "mish_backward gradient size");
    vectorised(
        #[inline(always)]
        || {
            for (g, &v) in grad.iter_mut().zip(x) {
                *g *= mish_grad(v);
            }
        },
    );
}

/// FiLM modulation of a block's output: per sample, `y = y * scale + bias` (`scale` and `bias` the two
/// halves of a `[B, 2C]` embedding) or `y = y + bias` (`[B, C]`).
#[derive(Debug, Clone, Copy)]
pub struct Film<'a> {
    /// `[B, 2C]` (scale then bias) when `scale`, else `[B, C]` (bias).
    pub embed: &'a [f32],
    /// Whether the embedding carries a scale.
    pub scale: bool,
}

impl Film<'_> {
    fn width(&self, c: usize) -> usize {
        if self.scale { 2 * c } else { c }
    }
}

/// What the backward pass of [`norm_mish`] needs, filled by a training forward.
#[derive(Debug, Clone, Default)]
pub struct NormMishSaved {
    /// `(x - mean) / std`, `[B, T, C]`.
    pub xhat: Vec<f32>,
    /// `1 / sqrt(var + eps)`, `[B, G]`.
    pub rstd: Vec<f32>,
    /// The GroupNorm output (Mish input), `[B, T, C]`.
    pub pre: Vec<f32>,
    /// The Mish output before FiLM, `[B, T, C]` (empty without FiLM).
    pub post: Vec<f32>,
}

impl NormMishSaved {
    /// Buffers for a forward over `shape` (with `post` when FiLM follows).
    #[must_use]
    pub fn for_shape(shape: NormShape, film: bool) -> Self {
        let n = shape.batch * shape.t * shape.c;
        Self {
            xhat: vec![0.0; n],
            rstd: vec![0.0; shape.batch * shape.groups],
            pre: vec![0.0; n],
            post: if film { vec![0.0; n] } else { Vec::new() },
        }
    }
}

fn check_shape(shape: NormShape, len: usize, what: &str) {
    let NormShape {
        batch,
        t,
        c,
        groups,
    } = shape;
    assert!(
        groups > 0 && c % groups == 0 && len == batch * t * c,
        "{what}: buffer of {len} values for shape {shape:?}"
    );
}

/// `out = film(mish(group_norm(x)))` over `shape` (`[B, T, C]` in `groups` groups, `eps` inside the
/// square root, `gamma` and `beta` per channel), FiLM only when given; `out`'s previous contents are
/// ignored. With `saved`, also fills what [`norm_mish_backward`] needs.
///
/// # Panics
/// If a buffer's length does not match `shape` (a programming error inside this crate).
#[allow(clippy::too_many_arguments)]
pub fn norm_mish(
    x: &[f32],
    shape: NormShape,
    gamma: &[f32],
    beta: &[f32],
    eps: f32,
    film: Option<Film<'_>>,
    out: &mut [f32],
    mut saved: Option<&mut NormMishSaved>,
) {
    check_shape(shape, x.len(), "norm_mish input");
    assert_eq!(out.len(), x.len(), "norm_mish output size");
    let NormShape {
        batch,
        t,
        c,
        groups,
    } = shape;
    assert!(gamma.len() == c && beta.len() == c, "norm_mish affine size");
    if let Some(f) = &film {
        assert_eq!(f.embed.len(), batch * f.width(c), "norm_mish FiLM size");
    }
    if let Some(s) = saved.as_deref() {
        assert!(
            s.xhat.len() == x.len()
                && s.pre.len() == x.len()
                && s.rstd.len() == batch * groups
                && s.post.len() == if film.is_some() { x.len() } else { 0 },
            "norm_mish saved buffers"
        );
    }
    let cg = c / groups;
    #[allow(clippy::cast_precision_loss)]
    let count = (t * cg) as f32;
    let per = t * c;
    // Per-channel scratch: sums, then the folded affine map.
    let mut acc = vec![0f32; c];
    let mut mean_c = vec![0f32; c];
    let mut a = vec![0f32; c];
    let mut b_aff = vec![0f32; c];
    let mut rstd_g = vec![0f32; groups];
    let mut rstd_c = vec![0f32; c];
    vectorised(
        #[inline(always)]
        || {
            for b in 0..batch {
                let xb = &x[b * per..(b + 1) * per];
                // Pass 1: the mean of each group.
                acc.fill(0.0);
                for row in xb.chunks_exact(c) {
                    for (s, &v) in acc.iter_mut().zip(row) {
                        *s += v;
                    }
                }
                for g in 0..groups {
                    let m = acc[g * cg..(g + 1) * cg].iter().sum::<f32>() / count;
                    mean_c[g * cg..(g + 1) * cg].fill(m);
                }
                // Pass 2: the variance about it.
                acc.fill(0.0);
                for row in xb.chunks_exact(c) {
                    for ((s, &v), &m) in acc.iter_mut().zip(row).zip(&mean_c) {
                        let d = v - m;
                        *s += d * d;
                    }
                }
                for g in 0..groups {
                    let var = acc[g * cg..(g + 1) * cg].iter().sum::<f32>() / count;
                    rstd_g[g] = 1.0 / (var + eps).sqrt();
                }
                for g in 0..groups {
                    rstd_c[g * cg..(g + 1) * cg].fill(rstd_g[g]);
                }
                for ch in 0..c {
                    a[ch] = gamma[ch] * rstd_c[ch];
                    b_aff[ch] = beta[ch] - mean_c[ch] * a[ch];
                }
                // Pass 3: normalise, Mish, FiLM.
                let ob = &mut out[b * per..(b + 1) * per];
                let emb = film.map(|f| {
                    let w = f.width(c);
                    (&f.embed[b * w..(b + 1) * w], f.scale)
                });
                match saved.as_deref_mut() {
                    None => {
                        for (orow, xrow) in ob.chunks_exact_mut(c).zip(xb.chunks_exact(c)) {
                            for ((o, &v), (&ai, &bi)) in
                                orow.iter_mut().zip(xrow).zip(a.iter().zip(&b_aff))
                            {
                                *o = mish(v * ai + bi);
                            }
                            film_row(orow, emb, c);
                        }
                    }
                    Some(s) => {
                        s.rstd[b * groups..(b + 1) * groups].copy_from_slice(&rstd_g);
                        let range = b * per..(b + 1) * per;
                        let (hb, pb) = (&mut s.xhat[range.clone()], &mut s.pre[range.clone()]);
                        for (ti, (orow, xrow)) in
                            ob.chunks_exact_mut(c).zip(xb.chunks_exact(c)).enumerate()
                        {
                            let cols = ti * c..(ti + 1) * c;
                            let (hrow, prow) = (&mut hb[cols.clone()], &mut pb[cols.clone()]);
                            let stats = mean_c.iter().zip(&rstd_c).zip(a.iter().zip(&b_aff));
                            for (((o, h), pr), (&v, ((&m, &r), (&ai, &bi)))) in orow
                                .iter_mut()
                                .zip(hrow.iter_mut())
                                .zip(prow.iter_mut())
                                .zip(xrow.iter().zip(stats))
                            {
                                *h = (v - m) * r;
                                let pre = v * ai + bi;
                                *pr = pre;
                                *o = mish(pre);
                            }
                            if emb.is_some() {
                                s.post[b * per + ti * c..b * per + (ti + 1) * c]
                                    .copy_from_slice(orow);
                            }
                            film_row(orow, emb, c);
                        }
                    }
                }
            }
        },
    );
}

/// FiLM on one row of `c` channels, in place.
#[inline(always)]
fn film_row(row: &mut [f32], emb: Option<(&[f32], bool)>, c: usize) {
    match emb {
        Some((e, true)) => {
            let (scale, bias) = e.split_at(c);
            for ((v, &s), &b) in row.iter_mut().zip(scale).zip(bias) {
                *v = *v * s + b;
            }
        }
        Some((e, false)) => {
            for (v, &b) in row.iter_mut().zip(e) {
                *v += b;
            }
        }
        None => {}
    }
}

/// The FiLM side of [`norm_mish_backward`]: the embedding the forward used and where its gradient
/// accumulates (`[B, 2C]` or `[B, C]`, as the embedding).
#[derive(Debug)]
pub struct FilmGrad<'a> {
    /// The forward's FiLM.
    pub film: Film<'a>,
    /// Accumulates the gradient of the embedding.
    pub dembed: &'a mut [f32],
}

/// Backward of [`norm_mish`]: `dy` holds the gradient of its output and is overwritten with the
/// gradient of its input `x`; `dgamma`, `dbeta` (and the FiLM embedding's gradient, when given)
/// accumulate.
///
/// # Panics
/// If a buffer's length does not match `shape` (a programming error inside this crate).
#[allow(clippy::too_many_arguments)]
pub fn norm_mish_backward(
    saved: &NormMishSaved,
    dy: &mut [f32],
    shape: NormShape,
    gamma: &[f32],
    dgamma: &mut [f32],
    dbeta: &mut [f32],
    mut film: Option<FilmGrad<'_>>,
) {
    check_shape(shape, dy.len(), "norm_mish_backward gradient");
    let NormShape {
        batch,
        t,
        c,
        groups,
    } = shape;
    assert!(
        saved.xhat.len() == dy.len() && saved.pre.len() == dy.len(),
        "norm_mish_backward saved buffers"
    );
    assert!(
        gamma.len() == c && dgamma.len() == c && dbeta.len() == c,
        "norm_mish_backward affine size"
    );
    if let Some(f) = &film {
        let w = f.film.width(c);
        assert!(
            f.film.embed.len() == batch * w
                && f.dembed.len() == batch * w
                && saved.post.len() == dy.len(),
            "norm_mish_backward FiLM size"
        );
    }
    let cg = c / groups;
    #[allow(clippy::cast_precision_loss)]
    let count = (t * cg) as f32;
    let per = t * c;
    let mut s1 = vec![0f32; c];
    let mut s2 = vec![0f32; c];
    let mut m1 = vec![0f32; c];
    let mut m2 = vec![0f32; c];
    let mut r_c = vec![0f32; c];
    vectorised(
        #[inline(always)]
        || {
            for b in 0..batch {
                let range = b * per..(b + 1) * per;
                let db = &mut dy[range.clone()];
                let (hb, pb) = (&saved.xhat[range.clone()], &saved.pre[range.clone()]);
                // FiLM: the embedding's gradient, and the gradient through the modulation.
                if let Some(f) = film.as_mut() {
                    let w = f.film.width(c);
                    let de = &mut f.dembed[b * w..(b + 1) * w];
                    let post = &saved.post[range.clone()];
                    if f.film.scale {
                        let e = &f.film.embed[b * w..(b + 1) * w];
                        let (dscale, dbias) = de.split_at_mut(c);
                        for (drow, prow) in db.chunks_exact_mut(c).zip(post.chunks_exact(c)) {
                            for (((d, &pv), &ev), (ds, dbi)) in drow
                                .iter_mut()
                                .zip(prow)
                                .zip(&e[..c])
                                .zip(dscale.iter_mut().zip(dbias.iter_mut()))
                            {
                                *ds += *d * pv;
                                *dbi += *d;
                                *d *= ev;
                            }
                        }
                    } else {
                        for drow in db.chunks_exact(c) {
                            for (s, &d) in de.iter_mut().zip(drow) {
                                *s += d;
                            }
                        }
                    }
                }
                // Pass 1: through Mish; per-channel sums of the gradient and of its product with xhat.
                s1.fill(0.0);
                s2.fill(0.0);
                for (drow, (hrow, prow)) in db
                    .chunks_exact_mut(c)
                    .zip(hb.chunks_exact(c).zip(pb.chunks_exact(c)))
                {
                    for (((d, &h), &pv), (a1, a2)) in drow
                        .iter_mut()
                        .zip(hrow)
                        .zip(prow)
                        .zip(s1.iter_mut().zip(s2.iter_mut()))
                    {
                        let g = *d * mish_grad(pv);
                        *d = g;
                        *a1 += g;
                        *a2 += g * h;
                    }
                }
                for ch in 0..c {
                    dbeta[ch] += s1[ch];
                    dgamma[ch] += s2[ch];
                }
                for g in 0..groups {
                    let (mut a1, mut a2) = (0f32, 0f32);
                    for ch in g * cg..(g + 1) * cg {
                        a1 += gamma[ch] * s1[ch];
                        a2 += gamma[ch] * s2[ch];
                    }
                    m1[g * cg..(g + 1) * cg].fill(a1 / count);
                    m2[g * cg..(g + 1) * cg].fill(a2 / count);
                }
                // Pass 2: through the normalisation.
                for g in 0..groups {
                    r_c[g * cg..(g + 1) * cg].fill(saved.rstd[b * groups + g]);
                }
                for (drow, hrow) in db.chunks_exact_mut(c).zip(hb.chunks_exact(c)) {
                    let coef = r_c.iter().zip(gamma).zip(m1.iter().zip(&m2));
                    for ((d, &h), ((&r, &gm), (&a1, &a2))) in drow.iter_mut().zip(hrow).zip(coef) {
                        *d = r * (*d * gm - a1 - h * a2);
                    }
                }
            }
        },
    );
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ops;

    fn values(n: usize, seed: u32, scale: f32) -> Vec<f32> {
        // A small deterministic generator (xorshift), values in [-scale, scale].
        let mut s = seed.wrapping_mul(2_654_435_761).max(1);
        (0..n)
            .map(|_| {
                s ^= s << 13;
                s ^= s >> 17;
                s ^= s << 5;
                #[allow(clippy::cast_precision_loss)]
                let u = (s as f32) / (u32::MAX as f32);
                (2.0 * u - 1.0) * scale
            })
            .collect()
    }

    #[test]
    fn exp_is_within_two_ulp_of_the_exact_value() {
        let mut worst = 0f64;
        let mut x = -87.0f32;
        while x <= 88.0 {
            let exact = f64::from(x).exp();
            let got = f64::from(exp(x));
            let ulp = f64::from(f32::EPSILON) * exact;
            worst = worst.max((got - exact).abs() / ulp);
            x += 0.000_37;
        }
        assert!(worst <= 2.0, "worst error {worst} ulp");
        assert!(exp(-1e30) > 0.0 && exp(-1e30) < 1e-37);
        assert!(exp(1e30).is_finite());
    }

    #[test]
    fn mish_matches_the_libm_version() {
        for &x in &[
            -100f32, -30.0, -3.0, -0.5, 0.0, 1e-3, 0.7, 4.0, 19.9, 20.1, 25.0,
        ] {
            let (a, b) = (mish(x), ops::mish_scalar(x));
            assert!(
                (a - b).abs() <= 4e-7 * (1.0 + b.abs()),
                "mish({x}): {a} vs {b}"
            );
            let (a, b) = (mish_grad(x), ops::mish_grad_scalar(x));
            assert!(
                (a - b).abs() <= 4e-7 * (1.0 + b.abs()),
                "mish'({x}): {a} vs {b}"
            );
        }
    }

    fn shape() -> NormShape {
        NormShape {
            batch: 3,
            t: 5,
            c: 16,
            groups: 4,
        }
    }

    /// The unfused reference: ops::group_norm, then Mish, then FiLM.
    fn reference(x: &[f32], gamma: &[f32], beta: &[f32], film: Option<Film<'_>>) -> Vec<f32> {
        let NormShape {
            batch,
            t,
            c,
            groups,
        } = shape();
        let (n, _) = ops::group_norm(x, batch, t, c, groups, gamma, beta, 1e-5, false);
        let mut y = ops::mish(&n);
        if let Some(f) = film {
            for b in 0..batch {
                let w = f.width(c);
                for row in y[b * t * c..(b + 1) * t * c].chunks_exact_mut(c) {
                    film_row(row, Some((&f.embed[b * w..(b + 1) * w], f.scale)), c);
                }
            }
        }
        y
    }

    #[test]
    fn the_fused_forward_matches_the_unfused_ops() {
        let s = shape();
        let n = s.batch * s.t * s.c;
        // An offset mean, so that the folded affine map is exercised away from zero.
        let x: Vec<f32> = values(n, 1, 3.0).iter().map(|v| v + 1.5).collect();
        let gamma = values(s.c, 2, 2.0);
        let beta = values(s.c, 3, 1.0);
        let embed = values(s.batch * 2 * s.c, 4, 1.0);
        for film in [
            None,
            Some(Film {
                embed: &embed,
                scale: true,
            }),
            Some(Film {
                embed: &embed[..s.batch * s.c],
                scale: false,
            }),
        ] {
            let want = reference(&x, &gamma, &beta, film);
            let mut got = vec![f32::NAN; n];
            norm_mish(&x, s, &gamma, &beta, 1e-5, film, &mut got, None);
            let mut saved = NormMishSaved::for_shape(s, film.is_some());
            let mut got2 = vec![f32::NAN; n];
            norm_mish(
                &x,
                s,
                &gamma,
                &beta,
                1e-5,
                film,
                &mut got2,
                Some(&mut saved),
            );
            assert_eq!(got, got2, "keeping the tape changes nothing");
            for (i, (a, b)) in got.iter().zip(&want).enumerate() {
                assert!((a - b).abs() <= 2e-6 * (1.0 + b.abs()), "{i}: {a} vs {b}");
            }
        }
    }

    #[test]
    fn the_fused_backward_matches_finite_differences() {
        let s = shape();
        let n = s.batch * s.t * s.c;
        let x = values(n, 5, 2.0);
        let gamma = values(s.c, 6, 2.0);
        let beta = values(s.c, 7, 1.0);
        let embed = values(s.batch * 2 * s.c, 8, 1.0);
        let w = values(n, 9, 1.0);
        let film = Film {
            embed: &embed,
            scale: true,
        };
        let loss = |x: &[f32], gamma: &[f32], embed: &[f32]| -> f64 {
            let mut y = vec![0f32; n];
            let f = Film { embed, scale: true };
            norm_mish(x, s, gamma, &beta, 1e-5, Some(f), &mut y, None);
            y.iter()
                .zip(&w)
                .map(|(a, b)| f64::from(*a) * f64::from(*b))
                .sum()
        };
        let mut saved = NormMishSaved::for_shape(s, true);
        let mut y = vec![0f32; n];
        norm_mish(
            &x,
            s,
            &gamma,
            &beta,
            1e-5,
            Some(film),
            &mut y,
            Some(&mut saved),
        );
        let mut dx = w.clone();
        let (mut dg, mut db) = (vec![0f32; s.c], vec![0f32; s.c]);
        let mut de = vec![0f32; embed.len()];
        norm_mish_backward(
            &saved,
            &mut dx,
            s,
            &gamma,
            &mut dg,
            &mut db,
            Some(FilmGrad {
                film,
                dembed: &mut de,
            }),
        );
        let h = 1e-2f32;
        let fd = |f: &dyn Fn(f32) -> f64| (f(h) - f(-h)) / f64::from(2.0 * h);
        for i in [0usize, 17, 80, n - 1] {
            let num = fd(&|e| {
                let mut xp = x.clone();
                xp[i] += e;
                loss(&xp, &gamma, &embed)
            });
            assert!(
                (f64::from(dx[i]) - num).abs() < 1e-2 * (1.0 + num.abs()),
                "dx[{i}]: {} vs {num}",
                dx[i]
            );
        }
        for ch in [0usize, 9, 15] {
            let num = fd(&|e| {
                let mut gp = gamma.clone();
                gp[ch] += e;
                loss(&x, &gp, &embed)
            });
            assert!(
                (f64::from(dg[ch]) - num).abs() < 1e-2 * (1.0 + num.abs()),
                "dgamma[{ch}]"
            );
        }
        for j in [0usize, 20, embed.len() - 1] {
            let num = fd(&|e| {
                let mut ep = embed.clone();
                ep[j] += e;
                loss(&x, &gamma, &ep)
            });
            assert!(
                (f64::from(de[j]) - num).abs() < 1e-2 * (1.0 + num.abs()),
                "dembed[{j}]"
            );
        }
        // dbeta is the plain sum of the gradient through Mish.
        let mut through = w.clone();
        for (i, v) in through.iter_mut().enumerate() {
            let b = i / (s.t * s.c);
            *v *= embed[b * 2 * s.c + i % s.c] * mish_grad(saved.pre[i]);
        }
        for (ch, &got) in db.iter().enumerate() {
            let want: f32 = through.iter().skip(ch).step_by(s.c).sum();
            assert!(
                (got - want).abs() < 1e-4 * (1.0 + want.abs()),
                "dbeta[{ch}]"
            );
        }
    }
}
