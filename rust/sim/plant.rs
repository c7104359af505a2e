//! The plant seam of the closed loop: anything that advances the true state by one sample,
//! `x_{k+1} = f(x_k, u_k)` with `u_k` held over `Ts`. The robot (RK4, in `robot/`), a
//! [`LinearModel`] (exact), or a user type (a Python object through the binding).

use crate::error::{check_finite, check_len, numerical, Result};
use crate::mpc::model::{LinearModel, Model};

/// A simulated plant of `nx` states and `nu` inputs.
pub trait Plant {
    /// Number of states `nx`.
    fn nx(&self) -> usize;
    /// Number of inputs `nu`.
    fn nu(&self) -> usize;
    /// Writes `x_{k+1}` (nx) for `x_k` (nx) under `u_k` (nu) held over `ts`. `substeps` is the
    /// number of integrator steps per sample of a continuous-time plant; a discrete plant
    /// ignores it.
    fn step(&self, x: &[f64], u: &[f64], ts: f64, substeps: usize, next: &mut [f64]) -> Result<()>;
}

/// The exact discrete step `x_{k+1} = A x_k + B u_k`.
impl Plant for LinearModel {
    fn nx(&self) -> usize {
        Model::nx(self)
    }
    fn nu(&self) -> usize {
        Model::nu(self)
    }
    fn step(
        &self,
        x: &[f64],
        u: &[f64],
        _ts: f64,
        _substeps: usize,
        next: &mut [f64],
    ) -> Result<()> {
        let (a, b) = (self.a(), self.b());
        let (nx, nu) = (a.nrows(), b.ncols());
        check_len("x", x.len(), nx)?;
        check_len("u", u.len(), nu)?;
        check_finite("u", u)?;
        for (i, o) in next.iter_mut().enumerate().take(nx) {
            let mut acc = 0.0;
            for j in 0..nx {
                acc += a[(i, j)] * x[j];
            }
            for j in 0..nu {
                acc += b[(i, j)] * u[j];
            }
            *o = acc;
        }
        if next.iter().all(|v| v.is_finite()) {
            Ok(())
        } else {
            Err(numerical("linear plant", "the state is not finite"))
        }
    }
}
