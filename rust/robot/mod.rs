//! The Moving-Slide redundantly actuated planar parallel robot (DESIGN §3): parameters,
//! kinematics, dynamics, exact ZOH discretisation, the RK4 plant and its [`crate::mpc::Model`] impl, on nalgebra fixed-size types.

pub mod dynamics;
pub mod expm;
pub mod kinematics;
mod model;
pub mod params;
pub mod plant;

pub use kinematics::MovingSlide;
pub use params::MovingSlideParams;
