//! visor-core: learning-based, uncalibrated visual servoing of robot arms.
//!
//! The crate holds everything but the binaries: kinematics and camera models, the servo
//! environment, the offline dataset recipe of the MN-MD3+BC paper, and (in later modules) the
//! tensor backend and the learning algorithms.

pub mod algo;
pub mod camera;
pub mod control;
pub mod dataset;
pub mod env;
pub mod error;
pub mod eval;
pub mod fsutil;
pub mod geometry;
pub mod http;
pub mod kinematics;
pub mod memory;
pub mod nn;
#[cfg(feature = "onnx")]
pub mod onnx;
pub mod policy_server;
pub mod rig;
pub mod study;
pub mod tensor;

pub use error::{Error, Result};
pub use rig::{Rig, RigSpec};
