//! The model abstraction of DESIGN §2.1: any model yields the discrete `(A_k, B_k)` for the
//! current state, with a fixed output map `y = C x`.

use faer::{Mat, MatMut, MatRef};
use nalgebra::DMatrix;

use crate::error::{Error, Result};
use crate::linalg::expm::zoh;

/// A (possibly state-dependent) discrete model `x_{k+1} = A_k x_k + B_k u_k`, `y_k = C x_k`.
pub trait Model {
    /// Number of states `nx`.
    fn nx(&self) -> usize;
    /// Number of inputs `nu`.
    fn nu(&self) -> usize;
    /// Number of outputs `ny`.
    fn ny(&self) -> usize;
    /// The output matrix `C` (ny × nx).
    fn c(&self) -> Mat<f64>;
    /// Writes `A_k` (nx × nx) and `B_k` (nx × nu) for the state `x` and sample time `ts`.
    /// On error the outputs may be partly written; callers pass workspace, never state.
    fn discretize(&self, x: &[f64], ts: f64, a: MatMut<'_, f64>, b: MatMut<'_, f64>) -> Result<()>;
    /// The model as a time-invariant [`LinearModel`], if it is one (the steady-state Kalman
    /// filter needs it); `None`, the default, for a model re-linearised every step.
    fn as_linear(&self) -> Option<&LinearModel> {
        None
    }
}

/// Formats a shape as `(r, c)` for error messages.
pub(crate) fn shape_str(rows: usize, cols: usize) -> String {
    format!("({rows}, {cols})")
}

/// Fails with [`Error::Shape`] unless `m` is `rows × cols`.
pub(crate) fn check_shape(
    name: &'static str,
    m: MatRef<'_, f64>,
    rows: usize,
    cols: usize,
) -> Result<()> {
    if m.nrows() == rows && m.ncols() == cols {
        Ok(())
    } else {
        Err(Error::Shape {
            name,
            expected: shape_str(rows, cols),
            found: shape_str(m.nrows(), m.ncols()),
        })
    }
}

/// Fails with [`Error::NonFinite`] if `m` holds NaN or ±Inf.
pub(crate) fn check_finite_mat(name: &'static str, m: MatRef<'_, f64>) -> Result<()> {
    for j in 0..m.ncols() {
        for i in 0..m.nrows() {
            if !m[(i, j)].is_finite() {
                return Err(Error::NonFinite { name });
            }
        }
    }
    Ok(())
}

/// A fixed linear time-invariant model `(A, B, C)`.
#[derive(Clone, Debug)]
pub struct LinearModel {
    a: Mat<f64>,
    b: Mat<f64>,
    c: Mat<f64>,
}

impl LinearModel {
    /// Builds the model after checking that `A` is square, `B` has `nx` rows, `C` has `nx`
    /// columns, and that all are finite.
    pub fn new(a: Mat<f64>, b: Mat<f64>, c: Mat<f64>) -> Result<Self> {
        let nx = a.nrows();
        if nx == 0 {
            return Err(Error::Invalid {
                name: "a",
                reason: "must have at least one state".into(),
            });
        }
        check_shape("a", a.as_ref(), nx, nx)?;
        if b.ncols() == 0 {
            return Err(Error::Invalid {
                name: "b",
                reason: "must have at least one input column".into(),
            });
        }
        check_shape("b", b.as_ref(), nx, b.ncols())?;
        if c.nrows() == 0 {
            return Err(Error::Invalid {
                name: "c",
                reason: "must have at least one output row".into(),
            });
        }
        check_shape("c", c.as_ref(), c.nrows(), nx)?;
        check_finite_mat("a", a.as_ref())?;
        check_finite_mat("b", b.as_ref())?;
        check_finite_mat("c", c.as_ref())?;
        Ok(Self { a, b, c })
    }

    /// The state matrix `A`.
    pub fn a(&self) -> MatRef<'_, f64> {
        self.a.as_ref()
    }

    /// The input matrix `B`.
    pub fn b(&self) -> MatRef<'_, f64> {
        self.b.as_ref()
    }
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
        LinearModel::new(to_faer(&ad), to_faer(&bd), Model::c(&cont))
    }
}

impl Model for LinearModel {
    fn nx(&self) -> usize {
        self.a.nrows()
    }
    fn nu(&self) -> usize {
        self.b.ncols()
    }
    fn ny(&self) -> usize {
        self.c.nrows()
    }
    fn c(&self) -> Mat<f64> {
        self.c.clone()
    }
    fn discretize(
        &self,
        x: &[f64],
        ts: f64,
        mut a: MatMut<'_, f64>,
        mut b: MatMut<'_, f64>,
    ) -> Result<()> {
        let _ = (x, ts);
        a.copy_from(&self.a);
        b.copy_from(&self.b);
        Ok(())
    }
    fn as_linear(&self) -> Option<&LinearModel> {
        Some(self)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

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
