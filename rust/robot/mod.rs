//! The Moving-Slide redundantly actuated planar parallel robot (DESIGN §3): parameters,
//! kinematics, dynamics, exact ZOH discretisation and the RK4 plant, on nalgebra fixed-size types.

pub mod dynamics;
pub mod expm;
pub mod kinematics;
pub mod params;
pub mod plant;

pub use kinematics::MovingSlide;
pub use params::MovingSlideParams;
