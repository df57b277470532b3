//! Arm kinematics: DH links and chains, forward kinematics, Jacobians, presets.

mod arm;
mod dh;
mod jacobian;
pub mod presets;

pub use arm::{Arm, ArmSpec, DhRow};
pub use dh::{Chain, DhLink, transform_point};
