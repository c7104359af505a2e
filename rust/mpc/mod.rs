//! The controller's pipeline, in the order one step runs it (DESIGN §2): the [`model`] gives
//! `(A_k, B_k)`, [`predict`] builds the prediction, [`weights`] forms the square-root
//! penalisation, [`solve`] finds the input sequence (least squares or Riccati, with the QP for
//! exact limits), [`tuning`] updates `Qy` from the prediction error, and [`controller`] runs the
//! stages and commits the state; [`targets`] holds the disturbance model and the steady-state
//! targets of offset-free tracking. [`estimate`] is the Kalman filter for output feedback.

pub mod controller;
pub mod estimate;
pub mod model;
pub mod predict;
pub mod solve;
pub mod targets;
pub mod tuning;
pub mod weights;

pub use model::{LinearModel, Model};
