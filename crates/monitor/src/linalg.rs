//! The only linear algebra STAC needs: the largest eigenvalue of a small symmetric matrix (cyclic Jacobi),
//! and a dot product with four accumulators (so that the compiler can keep several additions in flight).

/// Dot product of two equal-length slices, summed in four interleaved partial sums.
pub(crate) fn dot(a: &[f64], b: &[f64]) -> f64 {
    debug_assert_eq!(a.len(), b.len());
    let mut acc = [0.0_f64; 4];
    let mut ca = a.chunks_exact(4);
    let mut cb = b.chunks_exact(4);
    for (x, y) in (&mut ca).zip(&mut cb) {
        acc[0] += x[0] * y[0];
        acc[1] += x[1] * y[1];
        acc[2] += x[2] * y[2];
        acc[3] += x[3] * y[3];
    }
    let tail: f64 = ca
        .remainder()
        .iter()
        .zip(cb.remainder())
        .map(|(x, y)| x * y)
        .sum();
    (acc[0] + acc[1]) + (acc[2] + acc[3]) + tail
}

/// The largest eigenvalue of the symmetric `n x n` matrix `a` (row-major), by cyclic Jacobi rotations.
///
/// `a` is overwritten (it converges to the diagonal matrix of eigenvalues). Jacobi is used rather than
/// power iteration because its convergence does not depend on the gap between the two largest
/// eigenvalues, and for `n` ~ 16 a sweep costs a few thousand flops. The iteration stops when the
/// off-diagonal mass is below `1e-30` of the total (about machine precision squared) or after 64 sweeps.
pub(crate) fn max_eigenvalue_symmetric(a: &mut [f64], n: usize) -> f64 {
    assert_eq!(a.len(), n * n, "matrix is not n x n");
    let total: f64 = a.iter().map(|v| v * v).sum();
    for _sweep in 0..64 {
        let mut off = 0.0;
        for p in 0..n {
            for q in p + 1..n {
                off += a[p * n + q] * a[p * n + q];
            }
        }
        if off <= 1e-30 * total || off == 0.0 {
            break;
        }
        for p in 0..n {
            for q in p + 1..n {
                let apq = a[p * n + q];
                if apq == 0.0 {
                    continue;
                }
                let theta = (a[q * n + q] - a[p * n + p]) / (2.0 * apq);
                let sign = if theta >= 0.0 { 1.0 } else { -1.0 };
                let t = sign / (theta.abs() + theta.hypot(1.0));
                let c = 1.0 / t.hypot(1.0);
                let s = t * c;
                // A <- A J (columns p, q), then A <- J^T A (rows p, q).
                for k in 0..n {
                    let akp = a[k * n + p];
                    let akq = a[k * n + q];
                    a[k * n + p] = c * akp - s * akq;
                    a[k * n + q] = s * akp + c * akq;
                }
                for k in 0..n {
                    let apk = a[p * n + k];
                    let aqk = a[q * n + k];
                    a[p * n + k] = c * apk - s * aqk;
                    a[q * n + k] = s * apk + c * aqk;
                }
            }
        }
    }
    (0..n)
        .map(|i| a[i * n + i])
        .fold(f64::NEG_INFINITY, f64::max)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn dot_matches_a_plain_sum() {
        let a: Vec<f64> = (0..11).map(f64::from).collect();
        let b: Vec<f64> = (0..11).map(|v| f64::from(v) * 0.5 - 1.0).collect();
        let plain: f64 = a.iter().zip(&b).map(|(x, y)| x * y).sum();
        assert!((dot(&a, &b) - plain).abs() < 1e-12);
    }

    #[test]
    fn max_eigenvalue_of_known_matrices() {
        let mut m2 = vec![2.0, 1.0, 1.0, 2.0];
        assert!((max_eigenvalue_symmetric(&mut m2, 2) - 3.0).abs() < 1e-12);
        // Tridiagonal (4, 3, 2; off-diagonal 1): eigenvalues 3 - sqrt(3), 3, 3 + sqrt(3).
        let mut m3 = vec![4.0, 1.0, 0.0, 1.0, 3.0, 1.0, 0.0, 1.0, 2.0];
        let expected = 3.0 + 3.0_f64.sqrt();
        assert!((max_eigenvalue_symmetric(&mut m3, 3) - expected).abs() < 1e-12);
        // A negative-definite matrix: the largest eigenvalue is the one closest to zero.
        let mut neg = vec![-2.0, 0.0, 0.0, -5.0];
        assert_eq!(max_eigenvalue_symmetric(&mut neg, 2), -2.0);
    }

    #[test]
    fn max_eigenvalue_of_a_rotated_diagonal_16x16() {
        // Q diag(l) Q^T with Q a product of Givens rotations: the eigenvalues stay l.
        let n = 16;
        let eig: Vec<f64> = (0..n).map(|i| 1.0 + f64::from(i as u32) * 0.37).collect();
        let mut a = vec![0.0; n * n];
        for i in 0..n {
            a[i * n + i] = eig[i];
        }
        for (step, (p, q)) in (0..n)
            .flat_map(|p| (p + 1..n).map(move |q| (p, q)))
            .enumerate()
        {
            let angle = 0.3 + 0.11 * step as f64;
            let (s, c) = angle.sin_cos();
            for k in 0..n {
                let (akp, akq) = (a[k * n + p], a[k * n + q]);
                a[k * n + p] = c * akp - s * akq;
                a[k * n + q] = s * akp + c * akq;
            }
            for k in 0..n {
                let (apk, aqk) = (a[p * n + k], a[q * n + k]);
                a[p * n + k] = c * apk - s * aqk;
                a[q * n + k] = s * apk + c * aqk;
            }
        }
        assert!(a[1] != 0.0, "the matrix is no longer diagonal");
        let max = eig.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        assert!((max_eigenvalue_symmetric(&mut a, n) - max).abs() < 1e-10);
    }
}

/// The inverse of the symmetric positive-definite `n x n` matrix `a` (row-major) by Cholesky
/// factorisation, or `None` when `a` is not positive definite.
pub(crate) fn spd_inverse(a: &[f64], n: usize) -> Option<Vec<f64>> {
    assert_eq!(a.len(), n * n, "matrix is not n x n");
    // a = l l^T, l lower triangular.
    let mut l = vec![0.0; n * n];
    for i in 0..n {
        for j in 0..=i {
            let s = a[i * n + j] - dot(&l[i * n..i * n + j], &l[j * n..j * n + j]);
            if i == j {
                if s <= 0.0 || !s.is_finite() {
                    return None;
                }
                l[i * n + i] = s.sqrt();
            } else {
                l[i * n + j] = s / l[j * n + j];
            }
        }
    }
    // Columns of a^-1: solve l y = e_c, then l^T x = y.
    let mut inv = vec![0.0; n * n];
    let mut y = vec![0.0; n];
    for c in 0..n {
        for i in 0..n {
            let rhs = if i == c { 1.0 } else { 0.0 };
            y[i] = (rhs - dot(&l[i * n..i * n + i], &y[..i])) / l[i * n + i];
        }
        for i in (0..n).rev() {
            let mut s = y[i];
            for k in i + 1..n {
                s -= l[k * n + i] * inv[k * n + c];
            }
            inv[i * n + c] = s / l[i * n + i];
        }
    }
    Some(inv)
}

#[cfg(test)]
mod spd_tests {
    use super::spd_inverse;

    #[test]
    fn inverse_of_a_known_matrix() {
        // [[4, 2], [2, 3]]^-1 = [[3, -2], [-2, 4]] / 8.
        let inv = spd_inverse(&[4.0, 2.0, 2.0, 3.0], 2).unwrap();
        for (got, want) in inv.iter().zip([0.375, -0.25, -0.25, 0.5]) {
            assert!((got - want).abs() < 1e-12, "{inv:?}");
        }
        assert!(
            spd_inverse(&[1.0, 2.0, 2.0, 1.0], 2).is_none(),
            "indefinite"
        );
    }
}
