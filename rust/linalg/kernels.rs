//! Dense kernels on contiguous column-major slices, for the small matrices of one control step
//! (a few to a few hundred rows). Plain loops the compiler vectorises; no allocation. A matrix
//! `m × n` is a slice of `m·n` values, column `j` at `j·m..(j+1)·m`.
//!
//! Run-time SIMD dispatch ([`simd`]): the portable build targets the x86-64 baseline (SSE2, no
//! FMA). A solver instantiates its inner loops twice, through the `*_with::<FMA>` kernels
//! below, and calls the copy compiled with `#[target_feature(enable = "avx2,fma")]` when the CPU
//! has both; `MPCTUNE_NO_SIMD=1` forces the portable copy. The dispatch sits at the level of a
//! whole factorisation or solve (a `target_feature` function cannot be inlined into a portable
//! caller), so its cost is one predictable branch. The square-root recursion
//! ([`crate::mpc::solve::sqrt`]) and the Riccati recursion's fixed-size path
//! ([`crate::mpc::solve::riccati`]) use it; for the products and Cholesky factors below,
//! `Prediction::build` and [`crate::linalg::expm`] an AVX2 + FMA copy measured no faster at these
//! sizes (BENCHMARKS.md, issue 14), so they stay portable.

use faer::linalg::matmul::matmul;
use faer::prelude::ReborrowMut;
use faer::{Accum, MatMut, MatRef, Par};

/// Run-time selection of the AVX2 + FMA code paths.
pub mod simd {
    use std::sync::atomic::{AtomicU8, Ordering};

    /// 0 = not decided yet, 1 = portable, 2 = AVX2 + FMA.
    static STATE: AtomicU8 = AtomicU8::new(0);

    /// Whether this CPU supports AVX2 and FMA (always `false` off x86-64).
    pub fn detected() -> bool {
        #[cfg(target_arch = "x86_64")]
        {
            std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma")
        }
        #[cfg(not(target_arch = "x86_64"))]
        {
            false
        }
    }

    /// Whether `MPCTUNE_NO_SIMD` is set to anything but empty or `0`.
    fn forced_off() -> bool {
        std::env::var_os("MPCTUNE_NO_SIMD").is_some_and(|v| !v.is_empty() && v != "0")
    }

    /// Whether the AVX2 + FMA paths are used: [`detected`] and not switched off by the
    /// environment variable `MPCTUNE_NO_SIMD`. Decided on the first call (which reads the
    /// environment and may allocate) and fixed for the process; workspaces call it in `new`.
    pub fn enabled() -> bool {
        match STATE.load(Ordering::Relaxed) {
            1 => false,
            2 => true,
            _ => {
                let on = detected() && !forced_off();
                STATE.store(if on { 2 } else { 1 }, Ordering::Relaxed);
                on
            }
        }
    }
}

/// `a·b + c`, fused (one rounding) in the FMA instantiation. Only call the `FMA = true`
/// version from code compiled with the `fma` target feature: elsewhere `mul_add` is a slow
/// library call.
#[inline(always)]
pub fn madd<const FMA: bool>(a: f64, b: f64, c: f64) -> f64 {
    if FMA {
        a.mul_add(b, c)
    } else {
        a * b + c
    }
}

/// [`dot`] for either instantiation (see [`madd`]).
#[inline(always)]
pub fn dot_with<const FMA: bool>(a: &[f64], b: &[f64]) -> f64 {
    let n = a.len().min(b.len());
    let (a, b) = (&a[..n], &b[..n]);
    let mut acc = [0.0f64; 4];
    let mut ca = a.chunks_exact(4);
    let mut cb = b.chunks_exact(4);
    for (x, y) in (&mut ca).zip(&mut cb) {
        for l in 0..4 {
            acc[l] = madd::<FMA>(x[l], y[l], acc[l]);
        }
    }
    let mut tail = 0.0;
    for (x, y) in ca.remainder().iter().zip(cb.remainder()) {
        tail = madd::<FMA>(*x, *y, tail);
    }
    (acc[0] + acc[2]) + (acc[1] + acc[3]) + tail
}

/// `Σ a_i b_i` over slices whose common length is a multiple of 8 (zero-padded columns), with
/// eight independent accumulators: two AVX2 registers, or four SSE2 ones, and no remainder loop.
#[inline(always)]
pub fn dot8_with<const FMA: bool>(a: &[f64], b: &[f64]) -> f64 {
    debug_assert!(a.len() == b.len() && a.len() % 8 == 0);
    let mut acc = [0.0f64; 8];
    for (x, y) in a.chunks_exact(8).zip(b.chunks_exact(8)) {
        for l in 0..8 {
            acc[l] = madd::<FMA>(x[l], y[l], acc[l]);
        }
    }
    ((acc[0] + acc[4]) + (acc[2] + acc[6])) + ((acc[1] + acc[5]) + (acc[3] + acc[7]))
}

/// `y += alpha x` over slices whose common length is a multiple of 8.
#[inline(always)]
pub fn axpy8_with<const FMA: bool>(alpha: f64, x: &[f64], y: &mut [f64]) {
    debug_assert!(x.len() == y.len() && x.len() % 8 == 0);
    for (yc, xc) in y.chunks_exact_mut(8).zip(x.chunks_exact(8)) {
        for l in 0..8 {
            yc[l] = madd::<FMA>(alpha, xc[l], yc[l]);
        }
    }
}

/// [`axpy`] for either instantiation (see [`madd`]).
#[inline(always)]
pub fn axpy_with<const FMA: bool>(alpha: f64, x: &[f64], y: &mut [f64]) {
    for (yi, xi) in y.iter_mut().zip(x) {
        *yi = madd::<FMA>(alpha, *xi, *yi);
    }
}

/// `Σ a_i b_i` with four independent accumulators, so that the sum is not one serial chain.
#[inline]
pub fn dot(a: &[f64], b: &[f64]) -> f64 {
    let n = a.len().min(b.len());
    let (a, b) = (&a[..n], &b[..n]);
    let mut acc = [0.0f64; 4];
    let mut ca = a.chunks_exact(4);
    let mut cb = b.chunks_exact(4);
    for (x, y) in (&mut ca).zip(&mut cb) {
        for l in 0..4 {
            acc[l] += x[l] * y[l];
        }
    }
    let mut tail = 0.0;
    for (x, y) in ca.remainder().iter().zip(cb.remainder()) {
        tail += x * y;
    }
    (acc[0] + acc[2]) + (acc[1] + acc[3]) + tail
}

/// `y += alpha x`.
#[inline]
pub fn axpy(alpha: f64, x: &[f64], y: &mut [f64]) {
    for (yi, xi) in y.iter_mut().zip(x) {
        *yi += alpha * xi;
    }
}

/// `C = A B` (`add = false`) or `C += A B`, with `A` m × k, `B` k × n, `C` m × n.
pub fn gemm_nn(m: usize, k: usize, n: usize, a: &[f64], b: &[f64], c: &mut [f64], add: bool) {
    gemm_nn_impl::<false>(m, k, n, a, b, c, add)
}

#[inline(always)]
fn gemm_nn_impl<const FMA: bool>(
    m: usize,
    k: usize,
    n: usize,
    a: &[f64],
    b: &[f64],
    c: &mut [f64],
    add: bool,
) {
    debug_assert!(a.len() >= m * k && b.len() >= k * n && c.len() >= m * n);
    for j in 0..n {
        let cj = &mut c[j * m..(j + 1) * m];
        if !add {
            cj.fill(0.0);
        }
        for p in 0..k {
            axpy_with::<FMA>(b[j * k + p], &a[p * m..(p + 1) * m], cj);
        }
    }
}

/// `C = alpha Aᵀ B` (`add = false`) or `C += alpha Aᵀ B`, with `A` k × m, `B` k × n, `C` m × n.
pub fn gemm_tn(
    m: usize,
    k: usize,
    n: usize,
    alpha: f64,
    a: &[f64],
    b: &[f64],
    c: &mut [f64],
    add: bool,
) {
    gemm_tn_impl::<false>(m, k, n, alpha, a, b, c, add)
}

#[inline(always)]
fn gemm_tn_impl<const FMA: bool>(
    m: usize,
    k: usize,
    n: usize,
    alpha: f64,
    a: &[f64],
    b: &[f64],
    c: &mut [f64],
    add: bool,
) {
    debug_assert!(a.len() >= m * k && b.len() >= k * n && c.len() >= m * n);
    for j in 0..n {
        let bj = &b[j * k..(j + 1) * k];
        for i in 0..m {
            let v = alpha * dot_with::<FMA>(&a[i * k..(i + 1) * k], bj);
            let cij = &mut c[j * m + i];
            *cij = if add { *cij + v } else { v };
        }
    }
}

/// Copies the matrix view `m` into the contiguous column-major slice `out` (`m.nrows()·m.ncols()`).
pub fn copy_col_major(m: MatRef<'_, f64>, out: &mut [f64]) {
    let r = m.nrows();
    for j in 0..m.ncols() {
        for i in 0..r {
            out[j * r + i] = m[(i, j)];
        }
    }
}

/// `y = A x` (`add = false`) or `y += A x` on a column-major view `A` (m × n, any column
/// stride): one [`axpy`] per column, so `y_r` sums `A_rj x_j` in the order `j = 0, 1, …`.
pub fn mat_vec(a: MatRef<'_, f64>, x: &[f64], y: &mut [f64], add: bool) {
    let a = a
        .try_as_col_major()
        .expect("mat_vec: A must be column-major");
    debug_assert!(x.len() == a.ncols() && y.len() == a.nrows());
    if !add {
        y.fill(0.0);
    }
    for (j, &xj) in x.iter().enumerate() {
        axpy(xj, a.col(j).as_slice(), y);
    }
}

/// `dst = lhs · rhs` for the small matrices of one step (views, any column strides): [`axpy`]
/// per column when `lhs` is column-major, [`dot`] per entry when `lhsᵀ` is; faer's `matmul`
/// for large or row-strided operands (its dispatch costs more than the arithmetic at these
/// sizes).
pub fn mat_mul(mut dst: MatMut<'_, f64>, lhs: MatRef<'_, f64>, rhs: MatRef<'_, f64>) {
    let (m, k, n) = (lhs.nrows(), lhs.ncols(), rhs.ncols());
    assert!(dst.nrows() == m && dst.ncols() == n && rhs.nrows() == k);
    let small = m * k * n <= 32 * 32 * 32;
    if let (true, Some(rhs), Some(mut dst)) = (
        small,
        rhs.try_as_col_major(),
        dst.rb_mut().try_as_col_major_mut(),
    ) {
        if let Some(lhs) = lhs.try_as_col_major() {
            // dst[:, j] = Σ_p lhs[:, p] · rhs[p, j]
            for j in 0..n {
                let d = dst.rb_mut().col_mut(j).as_slice_mut();
                d.fill(0.0);
                for (p, &rp) in rhs.col(j).as_slice().iter().enumerate() {
                    axpy(rp, lhs.col(p).as_slice(), d);
                }
            }
            return;
        }
        if let Some(lt) = lhs.transpose().try_as_col_major() {
            // dst[i, j] = lhsᵀ[:, i] · rhs[:, j]
            for j in 0..n {
                let r = rhs.col(j).as_slice();
                let d = dst.rb_mut().col_mut(j).as_slice_mut();
                for (i, di) in d.iter_mut().enumerate() {
                    *di = dot(lt.col(i).as_slice(), r);
                }
            }
            return;
        }
    }
    matmul(dst, Accum::Replace, lhs, rhs, 1.0, Par::Seq);
}

/// In-place Cholesky `A = L Lᵀ` of the symmetric n × n `a` (lower triangle read and written,
/// upper left as is). `false` when `A` is not numerically positive definite.
pub fn cholesky(n: usize, a: &mut [f64]) -> bool {
    cholesky_impl::<false>(n, a)
}

#[inline(always)]
fn cholesky_impl<const FMA: bool>(n: usize, a: &mut [f64]) -> bool {
    for j in 0..n {
        let mut d = a[j * n + j];
        for p in 0..j {
            d = madd::<FMA>(-a[p * n + j], a[p * n + j], d);
        }
        if !(d > 0.0 && d.is_finite()) {
            return false;
        }
        let d = d.sqrt();
        a[j * n + j] = d;
        for i in j + 1..n {
            let mut v = a[j * n + i];
            for p in 0..j {
                v = madd::<FMA>(-a[p * n + i], a[p * n + j], v);
            }
            a[j * n + i] = v / d;
        }
    }
    true
}

/// Solves `L Lᵀ X = B` in place for the n × nrhs `b`, with `l` from [`cholesky`].
pub fn cholesky_solve(n: usize, l: &[f64], nrhs: usize, b: &mut [f64]) {
    cholesky_solve_impl::<false>(n, l, nrhs, b)
}

#[inline(always)]
fn cholesky_solve_impl<const FMA: bool>(n: usize, l: &[f64], nrhs: usize, b: &mut [f64]) {
    for r in 0..nrhs {
        let x = &mut b[r * n..(r + 1) * n];
        for i in 0..n {
            let mut v = x[i];
            for p in 0..i {
                v = madd::<FMA>(-l[p * n + i], x[p], v);
            }
            x[i] = v / l[i * n + i];
        }
        for i in (0..n).rev() {
            let mut v = x[i];
            for p in i + 1..n {
                v = madd::<FMA>(-l[i * n + p], x[p], v);
            }
            x[i] = v / l[i * n + i];
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn naive(m: usize, k: usize, n: usize, a: &[f64], b: &[f64]) -> Vec<f64> {
        let mut c = vec![0.0; m * n];
        for j in 0..n {
            for i in 0..m {
                c[j * m + i] = (0..k).map(|p| a[p * m + i] * b[j * k + p]).sum();
            }
        }
        c
    }

    fn seq(len: usize, s: f64) -> Vec<f64> {
        (0..len).map(|i| ((i as f64 + s) * 0.7).sin()).collect()
    }

    #[test]
    fn dot_matches_serial_sum() {
        for n in 0..13 {
            let (a, b) = (seq(n, 0.1), seq(n, 0.5));
            let serial: f64 = a.iter().zip(&b).map(|(x, y)| x * y).sum();
            assert!((dot(&a, &b) - serial).abs() <= 1e-14 * (1.0 + serial.abs()));
        }
    }

    #[test]
    fn products_match_naive() {
        let (m, k, n) = (5, 3, 4);
        let (a, b) = (seq(m * k, 0.0), seq(k * n, 1.0));
        let want = naive(m, k, n, &a, &b);
        let mut c = vec![1.0; m * n];
        gemm_nn(m, k, n, &a, &b, &mut c, false);
        assert!(c.iter().zip(&want).all(|(x, y)| (x - y).abs() < 1e-14));
        gemm_nn(m, k, n, &a, &b, &mut c, true);
        assert!(c
            .iter()
            .zip(&want)
            .all(|(x, y)| (x - 2.0 * y).abs() < 1e-14));
        // Aᵀ B with A stored k × m: transpose a into at (k × m).
        let mut at = vec![0.0; k * m];
        for i in 0..m {
            for p in 0..k {
                at[i * k + p] = a[p * m + i];
            }
        }
        let mut c = vec![0.0; m * n];
        gemm_tn(m, k, n, -0.5, &at, &b, &mut c, false);
        assert!(c
            .iter()
            .zip(&want)
            .all(|(x, y)| (x + 0.5 * y).abs() < 1e-14));
    }

    #[test]
    fn cholesky_solves_spd_and_rejects_indefinite() {
        let n = 4;
        let g = seq(n * n, 0.3);
        let mut a = naive(n, n, n, &g, &{
            let mut t = vec![0.0; n * n];
            for i in 0..n {
                for j in 0..n {
                    t[j * n + i] = g[i * n + j];
                }
            }
            t
        });
        for i in 0..n {
            a[i * n + i] += 0.5;
        }
        let x_true = seq(n * 2, 2.0);
        let b = naive(n, n, 2, &a, &x_true);
        let mut l = a.clone();
        assert!(cholesky(n, &mut l));
        let mut x = b.clone();
        cholesky_solve(n, &l, 2, &mut x);
        assert!(x.iter().zip(&x_true).all(|(p, q)| (p - q).abs() < 1e-12));
        let mut bad = a.clone();
        bad[0] = -1.0;
        assert!(!cholesky(n, &mut bad));
        let mut nan = a;
        nan[5] = f64::NAN;
        assert!(!cholesky(n, &mut nan));
    }

    /// The FMA instantiations against the portable ones (`mul_add` is exactly rounded, so
    /// outside an `fma` function it gives the same bits as the AVX2 + FMA copy, only slower).
    #[test]
    fn simd_and_portable_kernels_agree() {
        let close = |x: &[f64], y: &[f64]| {
            let scale = y.iter().fold(1e-300f64, |m, v| m.max(v.abs()));
            x.iter().zip(y).all(|(p, q)| (p - q).abs() <= 1e-13 * scale)
        };
        for (m, k, n) in [(6, 6, 6), (7, 3, 5), (1, 9, 2), (13, 10, 4)] {
            let (a, b) = (seq(m * k, 0.2), seq(k * n, 0.9));
            let mut c0 = seq(m * n, 0.4);
            let mut c1 = c0.clone();
            let mut c2 = c0.clone();
            gemm_nn_impl::<false>(m, k, n, &a, &b, &mut c0, true);
            gemm_nn(m, k, n, &a, &b, &mut c1, true);
            gemm_nn_impl::<true>(m, k, n, &a, &b, &mut c2, true);
            assert!(close(&c1, &c0) && close(&c2, &c0));
            let at = seq(k * m, 0.6);
            gemm_tn_impl::<false>(m, k, n, -0.7, &at, &b, &mut c0, false);
            gemm_tn(m, k, n, -0.7, &at, &b, &mut c1, false);
            gemm_tn_impl::<true>(m, k, n, -0.7, &at, &b, &mut c2, false);
            assert!(close(&c1, &c0) && close(&c2, &c0));
        }
        let n = 7;
        let g = seq(n * n, 0.3);
        let mut spd = vec![0.0; n * n];
        for i in 0..n {
            for j in 0..n {
                spd[j * n + i] = (0..n).map(|p| g[p * n + i] * g[p * n + j]).sum::<f64>();
            }
            spd[i * n + i] += 0.1;
        }
        let (mut l0, mut l1, mut l2) = (spd.clone(), spd.clone(), spd.clone());
        assert!(cholesky_impl::<false>(n, &mut l0) && cholesky(n, &mut l1));
        assert!(cholesky_impl::<true>(n, &mut l2));
        assert!(close(&l1, &l0) && close(&l2, &l0));
        let b = seq(n * 3, 1.7);
        let (mut x0, mut x1, mut x2) = (b.clone(), b.clone(), b.clone());
        cholesky_solve_impl::<false>(n, &l0, 3, &mut x0);
        cholesky_solve(n, &l1, 3, &mut x1);
        cholesky_solve_impl::<true>(n, &l2, 3, &mut x2);
        assert!(close(&x1, &x0) && close(&x2, &x0));
        let (a, b) = (seq(24, 0.1), seq(24, 0.8));
        let want = [dot(&a, &b)];
        assert!(close(&[dot_with::<true>(&a, &b)], &want));
        assert!(close(&[dot8_with::<true>(&a, &b)], &want));
        assert!(close(&[dot8_with::<false>(&a, &b)], &want));
    }
}
