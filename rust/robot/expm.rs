//! Matrix exponential by scaling and squaring with Padé approximants (Higham 2005, as in
//! scipy's `expm`) and the exact zero-order-hold discretisation built on it; stack only.

use nalgebra::{Matrix6, SMatrix};

/// 1-norm thresholds `θ_m` for Padé degrees m = 3, 5, 7, 9, 13 (Higham 2005, Table 2.3).
pub(crate) const THETA: [f64; 5] = [
    1.495585217958292e-2,
    2.53939833006323e-1,
    9.504178996162932e-1,
    2.097847961257068e0,
    5.371920351148152e0,
];

/// Padé coefficients `b_j` of degree 3.
pub(crate) const B3: [f64; 4] = [120.0, 60.0, 12.0, 1.0];
/// Padé coefficients `b_j` of degree 5.
pub(crate) const B5: [f64; 6] = [30240.0, 15120.0, 3360.0, 420.0, 30.0, 1.0];
/// Padé coefficients `b_j` of degree 7.
pub(crate) const B7: [f64; 8] = [
    17297280.0, 8648640.0, 1995840.0, 277200.0, 25200.0, 1512.0, 56.0, 1.0,
];
/// Padé coefficients `b_j` of degree 9.
pub(crate) const B9: [f64; 10] = [
    17643225600.0,
    8821612800.0,
    2075673600.0,
    302702400.0,
    30270240.0,
    2162160.0,
    110880.0,
    3960.0,
    90.0,
    1.0,
];
/// Padé coefficients `b_j` of degree 13.
pub(crate) const B13: [f64; 14] = [
    64764752532480000.0,
    32382376266240000.0,
    7771770303897600.0,
    1187353796428800.0,
    129060195264000.0,
    10559470521600.0,
    670442572800.0,
    33522128640.0,
    1323241920.0,
    40840800.0,
    960960.0,
    16380.0,
    182.0,
    1.0,
];

/// Matrix 1-norm `‖A‖₁ = max_j Σ_i |a_ij|` (NaN-propagating).
fn one_norm<const N: usize>(a: &SMatrix<f64, N, N>) -> f64 {
    let mut best = 0.0f64;
    for j in 0..N {
        let s: f64 = a.column(j).iter().map(|v| v.abs()).sum();
        if s.is_nan() {
            return f64::NAN;
        }
        best = best.max(s);
    }
    best
}

/// Solves `P X = Q` by Gaussian elimination with partial pivoting; `None` if `P` is singular.
fn solve<const N: usize>(
    mut p: SMatrix<f64, N, N>,
    mut q: SMatrix<f64, N, N>,
) -> Option<SMatrix<f64, N, N>> {
    for k in 0..N {
        let mut piv = k;
        for i in k + 1..N {
            if p[(i, k)].abs() > p[(piv, k)].abs() {
                piv = i;
            }
        }
        let pivot = p[(piv, k)].abs();
        if pivot == 0.0 || pivot.is_nan() {
            return None;
        }
        if piv != k {
            p.swap_rows(k, piv);
            q.swap_rows(k, piv);
        }
        let d = p[(k, k)];
        for i in k + 1..N {
            let f = p[(i, k)] / d;
            if f != 0.0 {
                for j in k..N {
                    p[(i, j)] -= f * p[(k, j)];
                }
                for j in 0..N {
                    q[(i, j)] -= f * q[(k, j)];
                }
            }
        }
    }
    for k in (0..N).rev() {
        let d = p[(k, k)];
        for j in 0..N {
            let mut v = q[(k, j)];
            for i in k + 1..N {
                v -= p[(k, i)] * q[(i, j)];
            }
            q[(k, j)] = v / d;
        }
    }
    Some(q)
}

/// Low-degree Padé numerator/denominator parts `(U, V)` for m ∈ {3, 5, 7, 9} from `A` and `A²`.
fn pade_low<const N: usize>(
    a: &SMatrix<f64, N, N>,
    a2: &SMatrix<f64, N, N>,
    b: &[f64],
) -> (SMatrix<f64, N, N>, SMatrix<f64, N, N>) {
    let mut p = SMatrix::<f64, N, N>::identity();
    let mut u = p * b[1];
    let mut v = p * b[0];
    let mut j = 2;
    while j + 1 < b.len() {
        p *= a2;
        u += p * b[j + 1];
        v += p * b[j];
        j += 2;
    }
    (a * u, v)
}

/// Degree-13 Padé parts `(U, V)` (Higham 2005, eq. 2.2 evaluation with A², A⁴, A⁶).
fn pade13<const N: usize>(a: &SMatrix<f64, N, N>) -> (SMatrix<f64, N, N>, SMatrix<f64, N, N>) {
    let b = &B13;
    let id = SMatrix::<f64, N, N>::identity();
    let a2 = a * a;
    let a4 = a2 * a2;
    let a6 = a4 * a2;
    let u_in =
        a6 * (a6 * b[13] + a4 * b[11] + a2 * b[9]) + a6 * b[7] + a4 * b[5] + a2 * b[3] + id * b[1];
    let v =
        a6 * (a6 * b[12] + a4 * b[10] + a2 * b[8]) + a6 * b[6] + a4 * b[4] + a2 * b[2] + id * b[0];
    (a * u_in, v)
}

/// Matrix exponential `e^A` by scaling and squaring with the [m/m] Padé approximant,
/// m ∈ {3, 5, 7, 9, 13} chosen from `‖A‖₁` (Higham 2005); an all-NaN matrix if `A` is not finite.
pub fn expm<const N: usize>(a: &SMatrix<f64, N, N>) -> SMatrix<f64, N, N> {
    let nan = SMatrix::<f64, N, N>::from_element(f64::NAN);
    let norm = one_norm(a);
    if !norm.is_finite() {
        return nan;
    }
    let (u, v, s) = if norm <= THETA[0] {
        let (u, v) = pade_low(a, &(a * a), &B3);
        (u, v, 0)
    } else if norm <= THETA[1] {
        let (u, v) = pade_low(a, &(a * a), &B5);
        (u, v, 0)
    } else if norm <= THETA[2] {
        let (u, v) = pade_low(a, &(a * a), &B7);
        (u, v, 0)
    } else if norm <= THETA[3] {
        let (u, v) = pade_low(a, &(a * a), &B9);
        (u, v, 0)
    } else {
        let s = (norm / THETA[4]).log2().ceil().max(0.0) as i32;
        let scaled = a * 2f64.powi(-s);
        let (u, v) = pade13(&scaled);
        (u, v, s)
    };
    let Some(mut r) = solve(v - u, v + u) else {
        return nan;
    };
    for _ in 0..s {
        r = r * r;
    }
    r
}

/// Zero-order hold at `ts`: `[[A, B], [0, I]] = exp([[A_c, B_c], [0, 0]] ts)`, returns `(A, B)`.
/// `ts` must be positive and finite (checked by the caller, [`super::MovingSlide::discretize`]).
pub fn zoh(
    ac: &Matrix6<f64>,
    bc: &SMatrix<f64, 6, 4>,
    ts: f64,
) -> (Matrix6<f64>, SMatrix<f64, 6, 4>) {
    let mut aug = SMatrix::<f64, 10, 10>::zeros();
    aug.fixed_view_mut::<6, 6>(0, 0).copy_from(&(ac * ts));
    aug.fixed_view_mut::<6, 4>(0, 6).copy_from(&(bc * ts));
    let e = expm(&aug);
    (
        e.fixed_view::<6, 6>(0, 0).into_owned(),
        e.fixed_view::<6, 4>(0, 6).into_owned(),
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Matrix2, Matrix3, SMatrix};

    /// Relative max-norm difference `max|X − Y| / max|Y|`.
    fn rel<const N: usize, const M: usize>(x: &SMatrix<f64, N, M>, y: &SMatrix<f64, N, M>) -> f64 {
        (x - y).amax() / y.amax()
    }

    /// Deterministic pseudo-random numbers in [−1, 1] (64-bit LCG).
    struct Lcg(u64);
    impl Lcg {
        fn next(&mut self) -> f64 {
            self.0 = self
                .0
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((self.0 >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0
        }
    }

    /// Reference `e^A`: Taylor series (40 terms) of `A / 2^j` with ‖A/2^j‖₁ ≤ 1/8, then j squarings.
    fn taylor<const N: usize>(a: &SMatrix<f64, N, N>) -> SMatrix<f64, N, N> {
        let norm = one_norm(a);
        let j = if norm > 0.125 {
            (norm / 0.125).log2().ceil() as i32
        } else {
            0
        };
        let x = a * 2f64.powi(-j);
        let mut term = SMatrix::<f64, N, N>::identity();
        let mut sum = term;
        for k in 1..40 {
            term = term * x / k as f64;
            sum += term;
        }
        for _ in 0..j {
            sum = sum * sum;
        }
        sum
    }

    #[test]
    fn rotation_generator_gives_cos_sin() {
        for t in [1e-3, 0.01, 0.2, 0.9, 2.0, 5.0, 10.0, 100.0] {
            let a = Matrix2::new(0.0, -t, t, 0.0);
            let e = expm(&a);
            let (s, c) = f64::sin_cos(t);
            let want = Matrix2::new(c, -s, s, c);
            assert!((e - want).amax() < 1e-13 * t.max(1.0), "t = {t}: {e}");
        }
    }

    #[test]
    fn nilpotent_and_diagonal_closed_forms() {
        let n = Matrix3::new(0.0, 2.0, -3.0, 0.0, 0.0, 5.0, 0.0, 0.0, 0.0);
        for t in [0.001, 0.1, 1.0, 3.0, 30.0] {
            let a = n * t;
            let want = Matrix3::identity() + a + a * a / 2.0;
            assert!(rel(&expm(&a), &want) < 1e-13, "t = {t}");
        }
        for d in [[0.001, -0.002, 0.003], [1.0, -2.0, 0.5], [10.0, -20.0, 3.0]] {
            let a = Matrix3::from_diagonal(&d.into());
            let e = expm(&a);
            for i in 0..3 {
                assert!((e[(i, i)] / d[i].exp() - 1.0).abs() < 1e-13, "{d:?}");
            }
            assert_eq!(e[(0, 1)], 0.0);
        }
        assert_eq!(expm(&Matrix3::zeros()), Matrix3::identity());
    }

    #[test]
    fn random_10x10_against_taylor_at_every_pade_degree() {
        let mut rng = Lcg(42);
        for &scale in &[1e-3, 1e-2, 0.2, 0.8, 1.8, 4.0, 12.0, 40.0] {
            for _ in 0..5 {
                let mut a = SMatrix::<f64, 10, 10>::from_fn(|_, _| rng.next());
                a *= scale / one_norm(&a);
                let e = expm(&a);
                let r = rel(&e, &taylor(&a));
                assert!(r <= 1e-12, "norm {scale}: rel err {r:e}");
            }
        }
    }

    #[test]
    fn exp_a_times_exp_minus_a_is_identity() {
        let mut rng = Lcg(7);
        let a = SMatrix::<f64, 6, 6>::from_fn(|_, _| rng.next());
        let p = expm(&a) * expm(&(-a));
        assert!((p - SMatrix::<f64, 6, 6>::identity()).amax() < 1e-13);
    }

    #[test]
    fn non_finite_gives_nan() {
        let mut a = Matrix2::zeros();
        a[(0, 1)] = f64::NAN;
        assert!(expm(&a).iter().all(|v| v.is_nan()));
    }

    #[test]
    fn zoh_of_double_integrators() {
        let mut ac = Matrix6::zeros();
        ac.fixed_view_mut::<3, 3>(0, 3).fill_with_identity();
        let mut rng = Lcg(3);
        let g = SMatrix::<f64, 3, 4>::from_fn(|_, _| rng.next());
        let mut bc = SMatrix::<f64, 6, 4>::zeros();
        bc.fixed_view_mut::<3, 4>(3, 0).copy_from(&g);
        let ts = 0.02;
        let (ad, bd) = zoh(&ac, &bc, ts);
        let mut ad_want = Matrix6::identity();
        ad_want.fixed_view_mut::<3, 3>(0, 3).fill_diagonal(ts);
        assert!((ad - ad_want).amax() < 1e-15);
        assert!((bd.fixed_view::<3, 4>(0, 0) - g * (ts * ts / 2.0)).amax() < 1e-16);
        assert!((bd.fixed_view::<3, 4>(3, 0) - g * ts).amax() < 1e-16);
    }

    #[test]
    fn zoh_of_first_order_lags() {
        // ẋ_i = a_i x_i + u: A = e^{a ts}, B = (e^{a ts} − 1) / a.
        let a = [-3.0, -0.5, 0.0, 1.0, -20.0, 2.0];
        let ac = Matrix6::from_diagonal(&a.into());
        let mut bc = SMatrix::<f64, 6, 4>::zeros();
        for i in 0..6 {
            bc[(i, i % 4)] = 1.0;
        }
        let ts = 0.3;
        let (ad, bd) = zoh(&ac, &bc, ts);
        for i in 0..6 {
            let e = (a[i] * ts).exp();
            let b = if a[i] == 0.0 { ts } else { (e - 1.0) / a[i] };
            assert!((ad[(i, i)] - e).abs() < 1e-14 * e);
            assert!((bd[(i, i % 4)] - b).abs() < 1e-14);
        }
    }
}
