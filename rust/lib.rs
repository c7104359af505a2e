//! mpctune: Model Predictive Control with on-line tuning of its output penalisation
//! (after K. Belda, "On-line Parameter Tuning of Model Predictive Control").
//!
//! The modules follow the data flow of one control step (DESIGN §2):
//! [`model`] → [`predict`] → [`weights`] → [`solve_qr`] / [`solve_riccati`] → [`tuning`] →
//! [`controller`], with the Moving-Slide robot in [`robot`] and the closed loop in [`simulate`].

pub mod controller;
pub mod discretize;
pub mod error;
pub mod estimate;
pub mod kernels;
pub mod model;
pub mod predict;
pub mod qp;
pub mod robot;
pub mod scratch;
pub mod simulate;
pub mod solve_qr;
pub mod solve_riccati;
pub mod solve_sqrt;
pub mod tuning;
pub mod weights;

#[cfg(feature = "python")]
mod python;

pub use controller::{Controller, ControllerConfig, ControllerState, OnInvalid, Solver, Status};
pub use error::{Error, Result};
pub use estimate::{KalmanConfig, KalmanFilter, KalmanState};
pub use model::{AnyModel, ExternalModel, LinearModel, Model};
pub use robot::{MovingSlide, MovingSlideParams};
pub use tuning::{calibrate_phi, CovarianceTuning, Law};
