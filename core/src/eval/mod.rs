//! Experiments, metrics and statistics (the paper's §4).

mod csv;
pub mod diagnose;
pub mod experiments;
mod groups;
mod metrics;
mod runner;
mod stats;
mod tune;

pub use csv::{RESULTS_CSV_HEADER, csv_field, results_csv};
pub use experiments::{Episode, Experiment};
pub use groups::{CONTROLLERS, controller_groups};
pub use metrics::{RunMetrics, run_metrics};
pub use runner::{
    ControllerGroup, ControllerResult, ExperimentResult, Trace, evaluate, evaluate_one,
    evaluate_with_noise, run_episode,
};
pub use stats::{Estimate, estimate, t975};
pub use tune::{
    LAMBDA_GRID, LAW_GRID, MU_GRID, MfacTrial, MfacTuning, RHO_GRID, TUNED_FEATURE_SCALE,
    TUNING_TARGETS_SEED, tune_mfac, tune_mfac_cached,
};
