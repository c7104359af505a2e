//! The minimum-norm least-squares solve `x = M⁺ b` and the null space of a small dense `M`, by the
//! one-sided (Hestenes) Jacobi SVD: plane rotations `V` applied to the columns of `M` until they
//! are mutually orthogonal, so that `M V = U Σ` with the singular values the column norms. It
//! works on wide and tall matrices alike, is accurate to a few ulps in every singular value above
//! the rank cut, runs in place on caller-owned buffers (allocates nothing) and has a fixed bound
//! on its work ([`SVD_SWEEPS`]). Sizes here are a controller's `nx + nu`: tens at most.

/// Most cyclic sweeps over the column pairs; convergence is quadratic and takes 5–8 for the sizes
/// a controller meets, so reaching the cap leaves the rotations at rounding level anyway.
pub const SVD_SWEEPS: usize = 30;

/// A small SVD in place: `m` (rows × cols, column-major) is overwritten with `M V = U Σ` and `v`
/// (cols × cols, column-major) with `V`; `sigma` (cols) receives the column norms of `M V`.
pub fn jacobi_svd(rows: usize, cols: usize, m: &mut [f64], v: &mut [f64], sigma: &mut [f64]) {
    debug_assert!(m.len() == rows * cols && v.len() == cols * cols && sigma.len() == cols);
    v.fill(0.0);
    for j in 0..cols {
        v[j * cols + j] = 1.0;
    }
    for _ in 0..SVD_SWEEPS {
        let mut rotated = false;
        for p in 0..cols {
            for q in p + 1..cols {
                let (mut alpha, mut beta, mut gamma) = (0.0, 0.0, 0.0);
                for i in 0..rows {
                    let (a, b) = (m[p * rows + i], m[q * rows + i]);
                    alpha += a * a;
                    beta += b * b;
                    gamma += a * b;
                }
                if gamma == 0.0 || gamma.abs() <= f64::EPSILON * (alpha * beta).sqrt() {
                    continue;
                }
                rotated = true;
                // The rotation that zeroes the (p, q) entry of MᵀM (Rutishauser's form).
                let zeta = (beta - alpha) / (2.0 * gamma);
                // (`signum(0) = 1`: a 45° rotation when the two columns have equal norms.)
                let t = zeta.signum() / (zeta.abs() + (1.0 + zeta * zeta).sqrt());
                let c = 1.0 / (1.0 + t * t).sqrt();
                let s = c * t;
                rotate(m, rows, p, q, c, s);
                rotate(v, cols, p, q, c, s);
            }
        }
        if !rotated {
            break;
        }
    }
    for (j, s) in sigma.iter_mut().enumerate() {
        *s = m[j * rows..(j + 1) * rows]
            .iter()
            .map(|x| x * x)
            .sum::<f64>()
            .sqrt();
    }
}

/// Columns `p`, `q` of the column-major `m` (`rows` rows) rotated by `[c s; −s c]`.
fn rotate(m: &mut [f64], rows: usize, p: usize, q: usize, c: f64, s: f64) {
    for i in 0..rows {
        let (a, b) = (m[p * rows + i], m[q * rows + i]);
        m[p * rows + i] = c * a - s * b;
        m[q * rows + i] = s * a + c * b;
    }
}

/// Whether singular value `s` is above the rank cut `tol · σ_max` (nothing is when `σ_max = 0`).
#[inline]
pub fn in_rank(s: f64, sigma_max: f64, tol: f64) -> bool {
    sigma_max > 0.0 && s > tol * sigma_max
}

/// `x = M⁺ b` from [`jacobi_svd`]'s `us = M V` and `v`: `Σ_j v_j (us_jᵀ b) / σ_j²` over the
/// singular values above `tol · σ_max`; `x` has `cols` entries.
#[allow(clippy::too_many_arguments)]
pub fn pinv_solve(
    rows: usize,
    cols: usize,
    us: &[f64],
    v: &[f64],
    sigma: &[f64],
    tol: f64,
    b: &[f64],
    x: &mut [f64],
) {
    let smax = sigma.iter().fold(0.0f64, |a, &s| a.max(s));
    x.fill(0.0);
    for j in 0..cols {
        if !in_rank(sigma[j], smax, tol) {
            continue;
        }
        let col = &us[j * rows..(j + 1) * rows];
        let coef = col.iter().zip(b).map(|(a, b)| a * b).sum::<f64>() / (sigma[j] * sigma[j]);
        for (xi, vi) in x.iter_mut().zip(&v[j * cols..(j + 1) * cols]) {
            *xi += coef * vi;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wide_matrix_min_norm_and_null_space() {
        // M = [1 0 1; 0 1 0] (2 × 3): M⁺ b for b = (2, 3) is (1, 3, 1); null space (1, 0, −1)/√2.
        let (r, c) = (2, 3);
        let mut m = vec![1.0, 0.0, 0.0, 1.0, 1.0, 0.0];
        let (mut v, mut s) = (vec![0.0; 9], vec![0.0; 3]);
        jacobi_svd(r, c, &mut m, &mut v, &mut s);
        let mut x = vec![0.0; 3];
        pinv_solve(r, c, &m, &v, &s, 1e-10, &[2.0, 3.0], &mut x);
        for (a, b) in x.iter().zip([1.0, 3.0, 1.0]) {
            assert!((a - b).abs() < 1e-14, "{x:?}");
        }
        let smax = s.iter().cloned().fold(0.0, f64::max);
        let null: Vec<usize> = (0..c).filter(|&j| !in_rank(s[j], smax, 1e-10)).collect();
        assert_eq!(null.len(), 1);
        let n = &v[null[0] * c..(null[0] + 1) * c];
        assert!((n[0].abs() - 0.5f64.sqrt()).abs() < 1e-14 && n[1].abs() < 1e-14);
        assert!((n[0] + n[2]).abs() < 1e-14);
    }

    #[test]
    fn tall_inconsistent_least_squares() {
        // M = [1; 1] (2 × 1), b = (1, 3): x = 2.
        let mut m = vec![1.0, 1.0];
        let (mut v, mut s, mut x) = (vec![0.0; 1], vec![0.0; 1], vec![0.0; 1]);
        jacobi_svd(2, 1, &mut m, &mut v, &mut s);
        pinv_solve(2, 1, &m, &v, &s, 1e-10, &[1.0, 3.0], &mut x);
        assert!((x[0] - 2.0).abs() < 1e-15);
    }

    #[test]
    fn zero_matrix_has_rank_zero() {
        let mut m = vec![0.0; 4];
        let (mut v, mut s, mut x) = (vec![0.0; 4], vec![0.0; 2], vec![1.0; 2]);
        jacobi_svd(2, 2, &mut m, &mut v, &mut s);
        pinv_solve(2, 2, &m, &v, &s, 1e-10, &[1.0, 1.0], &mut x);
        assert_eq!(x, vec![0.0, 0.0]);
    }
}
