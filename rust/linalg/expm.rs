//! Matrix exponential by scaling and squaring with the [m/m] Padé approximant, m ∈ {3, 5, 7,
//! 9, 13} (Higham 2005, as SciPy's `expm`), and the exact zero-order-hold discretisation built on
//! it. Written once, generic over the dimension: a fixed-size `SMatrix` (the robot's hot step)
//! stays on the stack and allocation-free, a `DMatrix` (`LinearModel::from_continuous`, Python
//! models with `continuous = True`) works for any size.

use faer::{Mat, MatRef};
use nalgebra::allocator::Allocator;
use nalgebra::{DMatrix, DefaultAllocator, Dim, DimAdd, DimSum, OMatrix};

use crate::error::{Error, Result};
use crate::mpc::model::LinearModel;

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

/// A square matrix of dimension `D` (fixed or dynamic).
type Sq<D> = OMatrix<f64, D, D>;

/// Matrix 1-norm `‖A‖₁ = max_j Σ_i |a_ij|` (NaN-propagating).
fn one_norm<D: Dim>(a: &Sq<D>) -> f64
where
    DefaultAllocator: Allocator<D, D>,
{
    let mut best = 0.0f64;
    for j in 0..a.ncols() {
        let s: f64 = a.column(j).iter().map(|v| v.abs()).sum();
        if s.is_nan() {
            return f64::NAN;
        }
        best = best.max(s);
    }
    best
}

/// Solves `P X = Q` (both n × n) by Gaussian elimination with partial pivoting; `None` if `P`
/// is singular.
fn solve<D: Dim>(mut p: Sq<D>, mut q: Sq<D>) -> Option<Sq<D>>
where
    DefaultAllocator: Allocator<D, D>,
{
    let n = p.nrows();
    for k in 0..n {
        let mut piv = k;
        for i in k + 1..n {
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
        for i in k + 1..n {
            let f = p[(i, k)] / d;
            if f != 0.0 {
                for j in k..n {
                    p[(i, j)] -= f * p[(k, j)];
                }
                for j in 0..n {
                    q[(i, j)] -= f * q[(k, j)];
                }
            }
        }
    }
    for k in (0..n).rev() {
        let d = p[(k, k)];
        for j in 0..n {
            let mut v = q[(k, j)];
            for i in k + 1..n {
                v -= p[(k, i)] * q[(i, j)];
            }
            q[(k, j)] = v / d;
        }
    }
    Some(q)
}

/// Low-degree Padé numerator/denominator parts `(U, V)` for m ∈ {3, 5, 7, 9} from `A` and `A²`.
fn pade_low<D: Dim>(a: &Sq<D>, a2: &Sq<D>, b: &[f64]) -> (Sq<D>, Sq<D>)
where
    DefaultAllocator: Allocator<D, D>,
{
    let (r, c) = a.shape_generic();
    let mut p = Sq::<D>::identity_generic(r, c);
    let mut u = &p * b[1];
    let mut v = &p * b[0];
    let mut j = 2;
    while j + 1 < b.len() {
        p = &p * a2;
        u += &p * b[j + 1];
        v += &p * b[j];
        j += 2;
    }
    (a * u, v)
}

/// Degree-13 Padé parts `(U, V)` (Higham 2005, eq. 2.2 evaluation with A², A⁴, A⁶).
fn pade13<D: Dim>(a: &Sq<D>) -> (Sq<D>, Sq<D>)
where
    DefaultAllocator: Allocator<D, D>,
{
    let b = &B13;
    let (r, c) = a.shape_generic();
    let id = Sq::<D>::identity_generic(r, c);
    let a2 = a * a;
    let a4 = &a2 * &a2;
    let a6 = &a4 * &a2;
    let u_in = &a6 * (&a6 * b[13] + &a4 * b[11] + &a2 * b[9])
        + &a6 * b[7]
        + &a4 * b[5]
        + &a2 * b[3]
        + &id * b[1];
    let v = &a6 * (&a6 * b[12] + &a4 * b[10] + &a2 * b[8])
        + &a6 * b[6]
        + &a4 * b[4]
        + &a2 * b[2]
        + &id * b[0];
    (a * u_in, v)
}

/// Matrix exponential `e^A` of a square matrix, fixed-size (on the stack, no allocation) or
/// dynamic, by scaling and squaring with the [m/m] Padé approximant, m ∈ {3, 5, 7, 9, 13}
/// chosen from `‖A‖₁` (Higham 2005); an all-NaN matrix if `A` is not finite or the Padé
/// denominator is singular.
pub fn expm<D: Dim>(a: &Sq<D>) -> Sq<D>
where
    DefaultAllocator: Allocator<D, D>,
{
    let (r, c) = a.shape_generic();
    assert_eq!(r.value(), c.value(), "expm: the matrix must be square");
    let nan = Sq::<D>::from_element_generic(r, c, f64::NAN);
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
    let Some(mut r) = solve(&v - &u, &v + &u) else {
        return nan;
    };
    for _ in 0..s {
        r = &r * &r;
    }
    r
}

/// Zero-order hold at `ts` of `ẋ = A_c x + B_c u`: `[[A, B], [0, I]] = exp([[A_c, B_c], [0, 0]] ts)`,
/// returns `(A, B)`; fixed-size (`nx + nu` on the stack) or dynamic. The caller checks shapes,
/// finiteness and `ts > 0`.
pub fn zoh<R, C>(
    ac: &OMatrix<f64, R, R>,
    bc: &OMatrix<f64, R, C>,
    ts: f64,
) -> (OMatrix<f64, R, R>, OMatrix<f64, R, C>)
where
    R: DimAdd<C>,
    C: Dim,
    DefaultAllocator: Allocator<R, R> + Allocator<R, C> + Allocator<DimSum<R, C>, DimSum<R, C>>,
{
    let (nx, nu) = (ac.shape_generic().0, bc.shape_generic().1);
    let n = nx.add(nu);
    let mut aug = Sq::<DimSum<R, C>>::zeros_generic(n, n);
    aug.generic_view_mut((0, 0), (nx, nx)).copy_from(&(ac * ts));
    aug.generic_view_mut((0, nx.value()), (nx, nu))
        .copy_from(&(bc * ts));
    let e = expm(&aug);
    (
        e.generic_view((0, 0), (nx, nx)).into_owned(),
        e.generic_view((0, nx.value()), (nx, nu)).into_owned(),
    )
}

/// A faer matrix as an nalgebra one.
fn to_na(m: MatRef<'_, f64>) -> DMatrix<f64> {
    DMatrix::from_fn(m.nrows(), m.ncols(), |i, j| m[(i, j)])
}

/// An nalgebra matrix as a faer one.
fn to_faer(m: &DMatrix<f64>) -> Mat<f64> {
    Mat::from_fn(m.nrows(), m.ncols(), |i, j| m[(i, j)])
}

impl LinearModel {
    /// The exact zero-order-hold discretisation at `ts` of `ẋ = A_c x + B_c u`, `y = C x`.
    ///
    /// `a` (nx × nx), `b` (nx × nu) and `c` (ny × nx) are checked as by [`LinearModel::new`];
    /// `ts` must be positive and finite, and the discrete matrices must be finite (a fast
    /// unstable mode times a long `ts` can overflow: an error naming `ts`).
    pub fn from_continuous(a: Mat<f64>, b: Mat<f64>, c: Mat<f64>, ts: f64) -> Result<Self> {
        let cont = LinearModel::new(a, b, c)?;
        if !(ts.is_finite() && ts > 0.0) {
            return Err(Error::Invalid {
                name: "ts",
                reason: format!("must be positive and finite but found {ts}"),
            });
        }
        let (ad, bd) = zoh(&to_na(cont.a()), &to_na(cont.b()), ts);
        if ad.iter().chain(bd.iter()).any(|v| !v.is_finite()) {
            return Err(Error::Invalid {
                name: "ts",
                reason: format!(
                    "the discretised model exp([[A, B], [0, 0]] ts) is not finite at ts = {ts} \
                     (overflow: too fast an unstable mode for this sample time)"
                ),
            });
        }
        LinearModel::new(
            to_faer(&ad),
            to_faer(&bd),
            crate::mpc::model::Model::c(&cont),
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Matrix2, Matrix3, Matrix6, SMatrix};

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
    fn taylor(a: &DMatrix<f64>) -> DMatrix<f64> {
        let norm = one_norm(a);
        let j = if norm > 0.125 {
            (norm / 0.125).log2().ceil() as i32
        } else {
            0
        };
        let x = a * 2f64.powi(-j);
        let n = a.nrows();
        let mut term = DMatrix::<f64>::identity(n, n);
        let mut sum = term.clone();
        for k in 1..40 {
            term = &term * &x / k as f64;
            sum += &term;
        }
        for _ in 0..j {
            sum = &sum * &sum;
        }
        sum
    }

    fn rel(x: &DMatrix<f64>, y: &DMatrix<f64>) -> f64 {
        (x - y).amax() / y.amax()
    }

    /// Relative max-norm difference `max|X − Y| / max|Y|` of fixed-size matrices.
    fn rel_s<const N: usize, const M: usize>(
        x: &SMatrix<f64, N, M>,
        y: &SMatrix<f64, N, M>,
    ) -> f64 {
        (x - y).amax() / y.amax()
    }

    /// The dynamic-size copy of a fixed-size matrix.
    fn dyn_of<const N: usize, const M: usize>(a: &SMatrix<f64, N, M>) -> DMatrix<f64> {
        DMatrix::from_fn(N, M, |i, j| a[(i, j)])
    }

    #[test]
    fn random_sizes_against_taylor_at_every_pade_degree() {
        let mut rng = Lcg(11);
        for n in [1usize, 2, 3, 5, 8, 13] {
            for &scale in &[1e-3, 1e-2, 0.2, 0.8, 1.8, 4.0, 12.0, 40.0] {
                let mut a = DMatrix::from_fn(n, n, |_, _| rng.next());
                a *= scale / one_norm(&a);
                let r = rel(&expm(&a), &taylor(&a));
                assert!(r <= 1e-12, "n = {n}, norm {scale}: rel err {r:e}");
            }
        }
    }

    #[test]
    fn fixed_and_dynamic_sizes_agree() {
        // The same code instantiated twice: nalgebra multiplies fixed sizes column by column and
        // dynamic ones above 5 × 5 with `matrixmultiply`, so they agree to rounding only.
        let mut rng = Lcg(5);
        for &scale in &[1e-3, 0.2, 1.8, 40.0] {
            let a = SMatrix::<f64, 10, 10>::from_fn(|_, _| rng.next() * scale);
            let r = rel(&expm(&dyn_of(&a)), &dyn_of(&expm(&a)));
            assert!(r <= 1e-13, "scale {scale}: {r:e}");
        }
    }

    #[test]
    fn fixed_size_rotation_generator_gives_cos_sin() {
        for t in [1e-3, 0.01, 0.2, 0.9, 2.0, 5.0, 10.0, 100.0] {
            let a = Matrix2::new(0.0, -t, t, 0.0);
            let e = expm(&a);
            let (s, c) = f64::sin_cos(t);
            let want = Matrix2::new(c, -s, s, c);
            assert!((e - want).amax() < 1e-13 * t.max(1.0), "t = {t}: {e}");
        }
    }

    #[test]
    fn fixed_size_nilpotent_and_diagonal_closed_forms() {
        let n = Matrix3::new(0.0, 2.0, -3.0, 0.0, 0.0, 5.0, 0.0, 0.0, 0.0);
        for t in [0.001, 0.1, 1.0, 3.0, 30.0] {
            let a = n * t;
            let want = Matrix3::identity() + a + a * a / 2.0;
            assert!(rel_s(&expm(&a), &want) < 1e-13, "t = {t}");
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
    fn fixed_size_10x10_against_taylor_at_every_pade_degree() {
        let mut rng = Lcg(42);
        for &scale in &[1e-3, 1e-2, 0.2, 0.8, 1.8, 4.0, 12.0, 40.0] {
            for _ in 0..5 {
                let mut a = SMatrix::<f64, 10, 10>::from_fn(|_, _| rng.next());
                a *= scale / one_norm(&a);
                let r = rel(&dyn_of(&expm(&a)), &taylor(&dyn_of(&a)));
                assert!(r <= 1e-12, "norm {scale}: rel err {r:e}");
            }
        }
    }

    #[test]
    fn fixed_size_exp_a_times_exp_minus_a_is_identity() {
        let mut rng = Lcg(7);
        let a = Matrix6::from_fn(|_, _| rng.next());
        let p = expm(&a) * expm(&(-a));
        assert!((p - Matrix6::identity()).amax() < 1e-13);
        let mut bad = Matrix2::zeros();
        bad[(0, 1)] = f64::NAN;
        assert!(expm(&bad).iter().all(|v| v.is_nan()));
    }

    #[test]
    fn zoh_fixed_and_dynamic_agree() {
        let mut rng = Lcg(9);
        let ac = Matrix6::from_fn(|_, _| rng.next() * 3.0);
        let bc = SMatrix::<f64, 6, 4>::from_fn(|_, _| rng.next());
        for ts in [1e-3, 0.02, 0.5, 3.0] {
            let (ad, bd) = zoh(&ac, &bc, ts);
            let (add, bdd) = zoh(&dyn_of(&ac), &dyn_of(&bc), ts);
            assert!(rel(&add, &dyn_of(&ad)) <= 1e-13, "ts = {ts}");
            assert!(rel(&bdd, &dyn_of(&bd)) <= 1e-13, "ts = {ts}");
        }
    }

    #[test]
    fn rotation_and_non_finite() {
        let t = 3.0;
        let a = DMatrix::from_row_slice(2, 2, &[0.0, -t, t, 0.0]);
        let e = expm(&a);
        let (s, c) = f64::sin_cos(t);
        let want = DMatrix::from_row_slice(2, 2, &[c, -s, s, c]);
        assert!((e - want).amax() < 1e-13);
        let mut bad = DMatrix::<f64>::zeros(3, 3);
        bad[(1, 2)] = f64::INFINITY;
        assert!(expm(&bad).iter().all(|v| v.is_nan()));
        assert_eq!(expm(&DMatrix::zeros(4, 4)), DMatrix::identity(4, 4));
    }

    #[test]
    fn double_integrator_closed_form() {
        let a = Mat::from_fn(2, 2, |i, j| if i == 0 && j == 1 { 1.0 } else { 0.0 });
        let b = Mat::from_fn(2, 1, |i, _| if i == 1 { 1.0 } else { 0.0 });
        let c = Mat::from_fn(1, 2, |_, j| if j == 0 { 1.0 } else { 0.0 });
        for ts in [1e-4, 0.01, 0.1, 1.0, 7.0] {
            let m = LinearModel::from_continuous(a.clone(), b.clone(), c.clone(), ts).unwrap();
            let (ad, bd) = (m.a(), m.b());
            assert_eq!((ad[(0, 0)], ad[(1, 0)], ad[(1, 1)]), (1.0, 0.0, 1.0));
            assert!((ad[(0, 1)] - ts).abs() <= 1e-15 * ts);
            assert!((bd[(0, 0)] - ts * ts / 2.0).abs() <= 1e-15 * ts * ts);
            assert!((bd[(1, 0)] - ts).abs() <= 1e-15 * ts);
        }
    }

    #[test]
    fn first_order_lags_closed_form() {
        let lam = [-3.0, -0.5, 0.0, 1.0, 2.0];
        let a = Mat::from_fn(5, 5, |i, j| if i == j { lam[i] } else { 0.0 });
        let b = Mat::from_fn(5, 2, |i, j| if i % 2 == j { 1.0 } else { 0.0 });
        let c = Mat::from_fn(1, 5, |_, _| 1.0);
        let ts = 0.3;
        let m = LinearModel::from_continuous(a, b, c, ts).unwrap();
        for (i, &l) in lam.iter().enumerate() {
            let e = (l * ts).exp();
            let want = if l == 0.0 { ts } else { (e - 1.0) / l };
            assert!((m.a()[(i, i)] - e).abs() <= 1e-14 * e);
            assert!((m.b()[(i, i % 2)] - want).abs() <= 1e-14);
        }
    }

    #[test]
    fn rejects_bad_input_naming_it() {
        let a = Mat::<f64>::zeros(2, 2);
        let b = Mat::<f64>::zeros(2, 1);
        let c = Mat::<f64>::zeros(1, 2);
        let err = |a: &Mat<f64>, b: &Mat<f64>, c: &Mat<f64>, ts| {
            LinearModel::from_continuous(a.clone(), b.clone(), c.clone(), ts)
                .unwrap_err()
                .to_string()
        };
        for ts in [0.0, -1.0, f64::NAN, f64::INFINITY] {
            assert!(err(&a, &b, &c, ts).starts_with("ts:"), "{ts}");
        }
        assert!(err(&Mat::zeros(2, 3), &b, &c, 0.1).starts_with("a: expected"));
        assert!(err(&a, &Mat::zeros(3, 1), &c, 0.1).starts_with("b: expected"));
        assert!(err(&a, &b, &Mat::zeros(1, 3), 0.1).starts_with("c: expected"));
        let mut nan = a.clone();
        nan[(0, 1)] = f64::NAN;
        assert!(err(&nan, &b, &c, 0.1).starts_with("a: contains NaN"));
        let fast = Mat::from_fn(1, 1, |_, _| 1e3);
        let one = Mat::from_fn(1, 1, |_, _| 1.0);
        assert!(err(&fast, &one, &one, 10.0).starts_with("ts: the discretised"));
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
