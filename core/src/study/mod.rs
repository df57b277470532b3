//! Studies as data, runners interchangeable: a plan (what to build, train and evaluate, with
//! which seeds), the jobs that execute it on this machine's cores, and the reports. `visor
//! sweep` and `visor reproduce` both run through here.

pub mod bias;
pub mod jobs;
pub mod reproduce;
pub mod sweep;

pub use bias::{BiasConfig, BiasReport, run_bias};
pub use jobs::{Progress, TrainJob, parallel_map, train_all};
pub use reproduce::{ReproducePlan, Reproduction, figure_stem, report, run_reproduce};
pub use sweep::{
    DatasetSpec, PointResult, SweepFile, SweepPlan, SweepPoint, SweepReport, run_sweep,
};
