//! Studies as data, runners interchangeable: a plan (what to build, train and evaluate, with
//! which seeds), the jobs that execute it on this machine's cores, and the reports. `visor
//! sweep` and `visor reproduce` both run through here.

pub mod bias;
pub mod jobs;
pub mod reproduce;
pub mod sweep;

pub use bias::{BiasConfig, BiasProgress, BiasReport, run_bias};
pub use jobs::{TrainJob, train_all};
pub use reproduce::{
    ReproducePlan, ReproduceProgress, Reproduction, figure_stem, report, run_reproduce,
};
pub use sweep::{
    DatasetSpec, PointResult, SweepFile, SweepPlan, SweepPoint, SweepProgress, SweepReport,
    run_sweep,
};
