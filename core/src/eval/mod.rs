//! Experiments, metrics and statistics (the paper's §4).

pub mod experiments;
mod metrics;
mod runner;
mod stats;

pub use experiments::{Episode, Experiment};
pub use metrics::{RunMetrics, run_metrics};
pub use runner::{
    ControllerGroup, ControllerResult, ExperimentResult, Trace, evaluate, run_episode,
};
pub use stats::{Estimate, estimate, t975};
