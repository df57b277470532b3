//! What a policy file holds, as `visor inspect policy` prints it: enough to load the weights
//! in another framework (tensor names, shapes and layout, the input map and the normalisation)
//! and to tell which training run and rig they came from, without reading safetensors metadata
//! by hand.

use serde::Serialize;

use super::checkpoint::policy_tensors;
use super::config::TrainConfig;
use super::encoding::StateEncoding;
use super::policy::Policy;
use crate::camera::Intrinsics;

/// One stored tensor: its safetensors name and shape (PyTorch's `[out, in]` for weights).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct TensorInfo {
    pub name: String,
    pub shape: Vec<usize>,
}

/// The summary of a [`Policy`].
#[derive(Clone, Debug, Serialize)]
pub struct PolicySummary {
    /// `MN-MD3+BC` or `TD3+BC`.
    pub algorithm: String,
    pub critics: usize,
    /// Training steps behind these weights (the configured total is `config.steps`).
    pub trained_steps: u64,
    pub arm: String,
    pub controlled_joints: usize,
    pub camera: Intrinsics,
    /// What the network reads: `error` = `[f, clip(f* − f), q]`, `raw` = `[f, f*, q]`.
    pub encoding: StateEncoding,
    /// Largest `‖f* − f‖` the network is handed (feature units); a larger error is scaled down
    /// to it, keeping its direction.
    pub error_clip: f32,
    pub state_dim: usize,
    pub action_dim: usize,
    /// Actions are `action_bound · tanh(output)`, in radians per step.
    pub action_bound: f32,
    /// Layer widths from input to output.
    pub widths: Vec<usize>,
    pub parameters: usize,
    /// Every tensor of the file, in the order the network uses them.
    pub tensors: Vec<TensorInfo>,
    /// The input is `(x − obs_mean) / obs_std` after the input map.
    pub obs_mean: Vec<f32>,
    pub obs_std: Vec<f32>,
    pub config: TrainConfig,
}

impl PolicySummary {
    pub fn of(p: &Policy) -> Self {
        let tensors = policy_tensors(p)
            .into_iter()
            .map(|(name, shape, _)| TensorInfo { name, shape })
            .collect();
        let mut widths = vec![p.state_dim()];
        widths.extend(p.layers.iter().map(|l| l.out));
        PolicySummary {
            algorithm: p.config.algo.label().into(),
            critics: p.config.critics,
            trained_steps: p.step,
            arm: p.rig.arm.name.clone(),
            controlled_joints: p.action_dim(),
            camera: p.rig.camera.intrinsics.clone(),
            encoding: p.input.encoding,
            error_clip: p.input.error_clip,
            state_dim: p.state_dim(),
            action_dim: p.action_dim(),
            action_bound: p.action_bound,
            widths,
            parameters: p.layers.iter().map(|l| l.weight.len() + l.bias.len()).sum(),
            tensors,
            obs_mean: p.norm.mean.clone(),
            obs_std: p.norm.std.clone(),
            config: p.config.clone(),
        }
    }
}
