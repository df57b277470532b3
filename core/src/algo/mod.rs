//! MN-MD3+BC and TD3+BC: configuration, the trainer, policies and checkpoints.

pub mod checkpoint;
mod cohort;
mod config;
mod encoding;
mod policy;
pub mod run;
pub mod side_by_side;
mod summary;
mod trainer;

pub use checkpoint::{
    checkpoint_kernels, load_policy, policy_from_bytes, policy_to_bytes, save_policy,
};
pub use cohort::{Cohort, STACK_BYTES, cohort_stacks, stack_limit};
pub use config::{ActorQ, Algo, BcWeight, TargetReduce, TrainConfig};
pub use encoding::{InputMap, StateEncoding};
pub use policy::{DenseLayer, FastActor, Policy, mlp_forward};
pub use summary::{PolicySummary, TensorInfo};
pub use trainer::{
    Normalizer, StepStats, TrainData, TrainMemory, Trainer, step_traffic, train_memory,
};
