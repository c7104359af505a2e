//! The built-in models in one enum, [`AnyModel`]: a fixed [`LinearModel`], the Moving-Slide
//! robot, or any user [`Model`]. It sits above `mpc`, `sim` and `robot` (each of which knows
//! only the [`Model`] and [`crate::sim::Plant`] seams), so that a controller of any model is
//! one concrete type for the binding and the closed loop.

use std::sync::Arc;

use faer::{Mat, MatMut};

use crate::error::{Error, Result};
use crate::mpc::model::{check_finite_mat, check_shape, LinearModel, Model};
use crate::robot::MovingSlide;

/// A model of any kind, so that controllers stay `Clone + Send + Sync`: the built-in ones by
/// value (re-linearised without allocating), any other behind a shared trait object.
#[derive(Clone)]
pub enum AnyModel {
    /// A fixed linear model.
    Linear(LinearModel),
    /// The Moving-Slide robot, re-linearised every step.
    MovingSlide(MovingSlide),
    /// A user model (a Rust type, or a Python object through the binding); build it with
    /// [`AnyModel::custom`], which checks its sizes and `C`.
    Custom(Arc<dyn Model + Send + Sync>),
}

impl AnyModel {
    /// A user model, after checking `nx, nu, ny >= 1` and that `C` is a finite `ny × nx`.
    pub fn custom(model: impl Model + Send + Sync + 'static) -> Result<Self> {
        let (nx, nu, ny) = (model.nx(), model.nu(), model.ny());
        if nx == 0 || nu == 0 || ny == 0 {
            return Err(Error::Invalid {
                name: "model",
                reason: format!("needs nx, nu, ny >= 1 but found ({nx}, {nu}, {ny})"),
            });
        }
        let c = model.c();
        check_shape("model.c", c.as_ref(), ny, nx)?;
        check_finite_mat("model.c", c.as_ref())?;
        Ok(Self::Custom(Arc::new(model)))
    }
}

impl std::fmt::Debug for AnyModel {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            AnyModel::Linear(m) => f.debug_tuple("Linear").field(m).finish(),
            AnyModel::MovingSlide(m) => f.debug_tuple("MovingSlide").field(m).finish(),
            AnyModel::Custom(m) => write!(f, "Custom(nx={}, nu={}, ny={})", m.nx(), m.nu(), m.ny()),
        }
    }
}

impl Model for AnyModel {
    fn nx(&self) -> usize {
        match self {
            AnyModel::Linear(m) => m.nx(),
            AnyModel::MovingSlide(m) => Model::nx(m),
            AnyModel::Custom(m) => m.nx(),
        }
    }
    fn nu(&self) -> usize {
        match self {
            AnyModel::Linear(m) => m.nu(),
            AnyModel::MovingSlide(m) => Model::nu(m),
            AnyModel::Custom(m) => m.nu(),
        }
    }
    fn ny(&self) -> usize {
        match self {
            AnyModel::Linear(m) => m.ny(),
            AnyModel::MovingSlide(m) => Model::ny(m),
            AnyModel::Custom(m) => m.ny(),
        }
    }
    fn c(&self) -> Mat<f64> {
        match self {
            AnyModel::Linear(m) => m.c(),
            AnyModel::MovingSlide(m) => Model::c(m),
            AnyModel::Custom(m) => m.c(),
        }
    }
    fn discretize(&self, x: &[f64], ts: f64, a: MatMut<'_, f64>, b: MatMut<'_, f64>) -> Result<()> {
        match self {
            AnyModel::Linear(m) => m.discretize(x, ts, a, b),
            AnyModel::MovingSlide(m) => Model::discretize(m, x, ts, a, b),
            AnyModel::Custom(m) => m.discretize(x, ts, a, b),
        }
    }
    /// The [`AnyModel::Linear`] arm only (a user model is never taken as time-invariant).
    fn as_linear(&self) -> Option<&LinearModel> {
        match self {
            AnyModel::Linear(m) => Some(m),
            _ => None,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A user model: a scalar integrator whose `B` is `ts`.
    struct Integrator;

    impl Model for Integrator {
        fn nx(&self) -> usize {
            1
        }
        fn nu(&self) -> usize {
            1
        }
        fn ny(&self) -> usize {
            1
        }
        fn c(&self) -> Mat<f64> {
            Mat::from_fn(1, 1, |_, _| 1.0)
        }
        fn discretize(
            &self,
            _x: &[f64],
            ts: f64,
            mut a: MatMut<'_, f64>,
            mut b: MatMut<'_, f64>,
        ) -> Result<()> {
            a[(0, 0)] = 1.0;
            b[(0, 0)] = ts;
            Ok(())
        }
    }

    /// Sizes that do not fit.
    struct Broken(usize, usize);

    impl Model for Broken {
        fn nx(&self) -> usize {
            self.0
        }
        fn nu(&self) -> usize {
            1
        }
        fn ny(&self) -> usize {
            1
        }
        fn c(&self) -> Mat<f64> {
            Mat::zeros(1, self.1)
        }
        fn discretize(
            &self,
            _: &[f64],
            _: f64,
            _: MatMut<'_, f64>,
            _: MatMut<'_, f64>,
        ) -> Result<()> {
            Ok(())
        }
    }

    #[test]
    fn a_custom_model_is_called_through_the_seam() {
        let m = AnyModel::custom(Integrator).unwrap();
        let (mut a, mut b) = (Mat::zeros(1, 1), Mat::zeros(1, 1));
        m.discretize(&[0.0], 0.25, a.as_mut(), b.as_mut()).unwrap();
        assert_eq!((a[(0, 0)], b[(0, 0)]), (1.0, 0.25));
        assert_eq!((m.nx(), m.nu(), m.ny()), (1, 1, 1));
        assert_eq!(format!("{m:?}"), "Custom(nx=1, nu=1, ny=1)");
    }

    #[test]
    fn a_custom_model_of_the_wrong_sizes_is_rejected() {
        let e = AnyModel::custom(Broken(0, 0)).unwrap_err();
        assert!(
            e.to_string().starts_with("model: needs nx, nu, ny >= 1"),
            "{e}"
        );
        let e = AnyModel::custom(Broken(2, 3)).unwrap_err();
        assert_eq!(
            e.to_string(),
            "model.c: expected shape (1, 2) but found (1, 3)"
        );
    }
}
