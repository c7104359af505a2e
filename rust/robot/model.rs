//! The robot behind the general seams: a [`Model`] (the state-dependent `(A_k, B_k)` of
//! DESIGN §3), so that the controller treats it like any other model, and a [`Plant`] (RK4)
//! for the closed loop.

use faer::{Mat, MatMut};

use super::MovingSlide;
use crate::error::{check_finite, check_len, Result};
use crate::mpc::model::Model;
use crate::sim::Plant;

impl Model for MovingSlide {
    fn nx(&self) -> usize {
        6
    }
    fn nu(&self) -> usize {
        4
    }
    fn ny(&self) -> usize {
        3
    }
    fn c(&self) -> Mat<f64> {
        Mat::from_fn(3, 6, |i, j| if i == j { 1.0 } else { 0.0 })
    }
    fn discretize(
        &self,
        x: &[f64],
        ts: f64,
        mut a: MatMut<'_, f64>,
        mut b: MatMut<'_, f64>,
    ) -> Result<()> {
        check_len("x", x.len(), 6)?;
        check_finite("x", x)?;
        let xs = nalgebra::Vector6::from_column_slice(x);
        let (ad, bd) = MovingSlide::discretize(self, &xs, ts)?;
        for j in 0..6 {
            for i in 0..6 {
                a[(i, j)] = ad[(i, j)];
            }
        }
        for j in 0..4 {
            for i in 0..6 {
                b[(i, j)] = bd[(i, j)];
            }
        }
        Ok(())
    }
}

/// The robot as the closed loop's plant: RK4 with `substeps` steps per sample
/// ([`MovingSlide::simulate_step`]).
impl Plant for MovingSlide {
    fn nx(&self) -> usize {
        6
    }
    fn nu(&self) -> usize {
        4
    }
    fn step(&self, x: &[f64], u: &[f64], ts: f64, substeps: usize, next: &mut [f64]) -> Result<()> {
        check_len("x", x.len(), 6)?;
        check_len("u", u.len(), 4)?;
        let xs = nalgebra::Vector6::from_column_slice(x);
        let us = nalgebra::Vector4::from_column_slice(u);
        let x1 = self.simulate_step(&xs, &us, ts, substeps)?;
        next.copy_from_slice(x1.as_slice());
        Ok(())
    }
}
