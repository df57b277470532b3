//! The servo environment and target trajectories.

mod servo;
pub mod trajectory;

pub use servo::{EnvConfig, ServoEnv, Step, reward};

/// The state layout `[f, f*, q]` in words, for a rig with `n` controlled joints: what policy
/// files, the ONNX export and the policy server tell their users.
pub fn state_layout(n: usize) -> String {
    let qs: Vec<String> = (1..=n).map(|j| format!("q{j}")).collect();
    format!("u, v, depth, u*, v*, depth*, {}", qs.join(", "))
}
