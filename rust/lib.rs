//! mpctune: Model Predictive Control with on-line tuning of its output penalisation
//! (after K. Belda, "On-line Parameter Tuning of Model Predictive Control").
//!
//! The folders follow the data flow of one control step (DESIGN §2):
//! - [`mpc`]: model → prediction → penalisation → solve (least squares, Riccati, the QP for
//!   exact limits) → covariance tuning → the [`Controller`] that runs these stages; the
//!   Kalman filter for output feedback;
//! - [`linalg`]: the small dense kernels (SIMD dispatched at run time), scratch memory, `expm`;
//! - [`robot`]: the Moving-Slide robot (parameters, kinematics, dynamics, RK4 plant) as a model;
//! - [`sim`]: the closed loop (plant, measurement noise, controller, log), seeded and parallel;
//! - `python` (feature `python`): the pyo3 skin, `mpctune._core`.

pub mod error;
pub mod linalg;
pub mod mpc;
pub mod robot;
pub mod sim;

#[cfg(feature = "python")]
mod python;

pub use error::{Error, ExternalError, Result};
pub use mpc::controller::{
    Controller, ControllerConfig, ControllerState, OnInvalid, Solver, Status,
};
pub use mpc::estimate::{KalmanConfig, KalmanFilter, KalmanState};
pub use mpc::model::{AnyModel, LinearModel, Model};
pub use mpc::tuning::{calibrate_phi, CovarianceTuning, Law};
pub use robot::{MovingSlide, MovingSlideParams};
