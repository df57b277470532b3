//! Arm kinematics: DH links and URDF joints, chains, forward kinematics, Jacobians, presets.

mod arm;
mod chain;
mod dh;
mod jacobian;
pub mod presets;
#[cfg(feature = "urdf")]
pub mod urdf;

pub use arm::{Arm, ArmSpec, DhRow, JointKind, JointRow};
pub use chain::{Chain, Joint, Motion, UrdfJoint, transform_point};
pub use dh::DhLink;
