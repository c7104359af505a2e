//! mpctune: Model Predictive Control with on-line tuning of its output penalisation
//! (after K. Belda, "On-line Parameter Tuning of Model Predictive Control").
//!
//! The folders follow the data flow of one control step (DESIGN §2); every arrow runs down,
//! `linalg` ← `mpc` ← `sim` ← `robot` ← `models` ← `python`:
//! - [`mpc`]: model → prediction → penalisation → solve (least squares, Riccati, the QP for
//!   exact limits) → covariance tuning → the [`Controller`] that runs these stages; the
//!   Kalman filter for output feedback;
//! - [`linalg`]: the small dense kernels (SIMD dispatched at run time), scratch memory, `expm`;
//! - [`sim`]: the closed loop (plant, measurement noise, controller, log), seeded and parallel;
//! - [`robot`]: the Moving-Slide robot (parameters, kinematics, dynamics), a model and a plant
//!   like any other;
//! - [`models`]: [`AnyModel`], the built-in models and user ones as one type;
//! - `python` (feature `python`): the pyo3 skin, `mpctune._core`.

pub mod error;
pub mod linalg;
pub mod models;
pub mod mpc;
pub mod robot;
pub mod sim;

#[cfg(feature = "python")]
mod python;

pub use error::{Error, ExternalError, Result};
pub use models::AnyModel;
pub use mpc::controller::{
    Controller, ControllerConfig, ControllerState, OnInvalid, Solver, Status,
};
pub use mpc::estimate::{KalmanConfig, KalmanFilter, KalmanState};
pub use mpc::model::{LinearModel, Model};
pub use mpc::targets::Disturbance;
pub use mpc::tuning::{calibrate_phi, CovarianceTuning, Law};
pub use robot::{MovingSlide, MovingSlideParams};
