//! The robot's exact zero-order hold: the fixed-size (6 states, 4 inputs, stack only) use of the
//! one generic [`crate::linalg::expm`].

use nalgebra::{Matrix6, SMatrix};

pub use crate::linalg::expm::expm;

/// Zero-order hold at `ts`: `[[A, B], [0, I]] = exp([[A_c, B_c], [0, 0]] ts)`, returns `(A, B)`.
/// `ts` must be positive and finite (checked by the caller, [`super::MovingSlide::discretize`]).
pub fn zoh(
    ac: &Matrix6<f64>,
    bc: &SMatrix<f64, 6, 4>,
    ts: f64,
) -> (Matrix6<f64>, SMatrix<f64, 6, 4>) {
    crate::linalg::expm::zoh(ac, bc, ts)
}
