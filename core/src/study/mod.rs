//! Studies as data, runners interchangeable: a plan (what to build, train and evaluate, with
//! which seeds), the jobs that execute it on this machine's cores, and the reports. `visor
//! sweep` and `visor reproduce` both run through here.

pub mod bias;
pub mod jobs;
pub mod reproduce;
pub mod sweep;
pub mod sweep_run;

pub use crate::algo::STACK_BYTES;
pub use bias::{BiasConfig, BiasReport, run_bias};
pub use jobs::{
    Progress, StackNeed, TrainJob, data_copies, parallel_map, stack_limit, stacks,
    threads_that_fit, train_all, train_stack,
};
pub use reproduce::{ReproducePlan, Reproduction, figure_stem, report, run_reproduce};
pub use sweep::{DatasetSpec, PointResult, SweepFile, SweepPlan, SweepPoint, SweepReport};
pub use sweep_run::{
    Cell, JobListing, JobResult, SweepJob, assemble, finished, ibvs_reference, list_jobs, run_job,
    run_sweep,
};
