//! The servo environment and target trajectories.

mod servo;
pub mod trajectory;

pub use servo::{EnvConfig, ServoEnv, Step, reward};
