//! Exact zero-order-hold discretisation of a continuous linear model of any size: the
//! dynamic-size twin of the robot's fixed-size [`crate::robot::expm`] (same Padé degrees,
//! thresholds and scaling, Higham 2005), which the robot keeps using unchanged.

use faer::{Mat, MatRef};
use nalgebra::DMatrix;

use crate::error::{Error, Result};
use crate::mpc::model::LinearModel;
use crate::robot::expm::{B13, B3, B5, B7, B9, THETA};

/// Matrix 1-norm `‖A‖₁ = max_j Σ_i |a_ij|` (NaN-propagating).
fn one_norm(a: &DMatrix<f64>) -> f64 {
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
fn solve(mut p: DMatrix<f64>, mut q: DMatrix<f64>) -> Option<DMatrix<f64>> {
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

/// Low-degree Padé numerator/denominator parts `(U, V)` for m ∈ {3, 5, 7, 9}.
fn pade_low(a: &DMatrix<f64>, b: &[f64]) -> (DMatrix<f64>, DMatrix<f64>) {
    let n = a.nrows();
    let a2 = a * a;
    let mut p = DMatrix::<f64>::identity(n, n);
    let mut u = &p * b[1];
    let mut v = &p * b[0];
    let mut j = 2;
    while j + 1 < b.len() {
        p = &p * &a2;
        u += &p * b[j + 1];
        v += &p * b[j];
        j += 2;
    }
    (a * u, v)
}

/// Degree-13 Padé parts `(U, V)` (Higham 2005, evaluation with A², A⁴, A⁶).
fn pade13(a: &DMatrix<f64>) -> (DMatrix<f64>, DMatrix<f64>) {
    let b = &B13;
    let id = DMatrix::<f64>::identity(a.nrows(), a.ncols());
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

/// Matrix exponential `e^A` of a square matrix of any size, by scaling and squaring with the
/// [m/m] Padé approximant, m ∈ {3, 5, 7, 9, 13} chosen from `‖A‖₁` (Higham 2005, as
/// [`crate::robot::expm::expm`]); an all-NaN matrix if `A` is not finite or the Padé
/// denominator is singular.
pub fn expm(a: &DMatrix<f64>) -> DMatrix<f64> {
    assert_eq!(a.nrows(), a.ncols(), "expm: the matrix must be square");
    let nan = DMatrix::<f64>::from_element(a.nrows(), a.ncols(), f64::NAN);
    let norm = one_norm(a);
    if !norm.is_finite() {
        return nan;
    }
    let (u, v, s) = if norm <= THETA[0] {
        let (u, v) = pade_low(a, &B3);
        (u, v, 0)
    } else if norm <= THETA[1] {
        let (u, v) = pade_low(a, &B5);
        (u, v, 0)
    } else if norm <= THETA[2] {
        let (u, v) = pade_low(a, &B7);
        (u, v, 0)
    } else if norm <= THETA[3] {
        let (u, v) = pade_low(a, &B9);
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
/// returns `(A, B)`. The caller checks shapes, finiteness and `ts > 0`.
pub fn zoh(ac: &DMatrix<f64>, bc: &DMatrix<f64>, ts: f64) -> (DMatrix<f64>, DMatrix<f64>) {
    let (nx, nu) = (ac.nrows(), bc.ncols());
    let mut aug = DMatrix::<f64>::zeros(nx + nu, nx + nu);
    aug.view_mut((0, 0), (nx, nx)).copy_from(&(ac * ts));
    aug.view_mut((0, nx), (nx, nu)).copy_from(&(bc * ts));
    let e = expm(&aug);
    (
        e.view((0, 0), (nx, nx)).into_owned(),
        e.view((0, nx), (nx, nu)).into_owned(),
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
    use crate::robot::expm as fixed;
    use nalgebra::SMatrix;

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
    fn agrees_with_the_fixed_size_robot_expm() {
        let mut rng = Lcg(5);
        for &scale in &[1e-3, 0.2, 1.8, 40.0] {
            let a = SMatrix::<f64, 10, 10>::from_fn(|_, _| rng.next() * scale);
            let d = DMatrix::from_fn(10, 10, |i, j| a[(i, j)]);
            let want = fixed::expm(&a);
            let want = DMatrix::from_fn(10, 10, |i, j| want[(i, j)]);
            let r = rel(&expm(&d), &want);
            assert!(r <= 1e-13, "scale {scale}: {r:e}");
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
}
