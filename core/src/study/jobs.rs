//! Training jobs run on the cores at hand: one trainer per thread, each on a one-thread CPU
//! backend (two trainers on two cores beat one trainer split over both, and never contend).
//! `visor reproduce` and `visor sweep` both train through here.

use std::path::PathBuf;
use std::sync::Mutex;

use crate::algo::run::{RunOptions, run as run_training};
use crate::algo::{Policy, TrainConfig, Trainer, save_policy};
use crate::dataset::Dataset;
use crate::error::{Error, Result};
use crate::tensor::{Backend, Cpu};

/// One training run: `agents` stacked agents (seeds `cfg.seed ..`) of one config on one dataset.
#[derive(Clone, Debug)]
pub struct TrainJob {
    /// Index into the datasets handed to [`train_all`].
    pub dataset: usize,
    pub cfg: TrainConfig,
    pub agents: usize,
    /// Where agent k's policy is written (`agents` paths), or nothing.
    pub outs: Vec<PathBuf>,
}

/// Runs `jobs` on `threads` threads (at least 1); returns each job's policies, in job order.
/// `progress` is called with the training steps each log point adds (summed over jobs, not
/// agents). The first failure is returned once the other jobs have finished.
pub fn train_all(
    datasets: &[Dataset],
    jobs: Vec<TrainJob>,
    threads: usize,
    progress: &(dyn Fn(u64) + Sync),
) -> Result<Vec<Vec<Policy>>> {
    for (i, j) in jobs.iter().enumerate() {
        if j.dataset >= datasets.len() {
            return Err(Error::config(
                "jobs",
                format!("job {i} names dataset {}", j.dataset),
            ));
        }
        if !j.outs.is_empty() && j.outs.len() != j.agents {
            return Err(Error::config(
                "jobs",
                format!(
                    "job {i}: {} output paths for {} agents",
                    j.outs.len(),
                    j.agents
                ),
            ));
        }
    }
    parallel_map(jobs, threads, |job| {
        train_stack(&mut Cpu::new(), &datasets[job.dataset], &job, progress)
    })
}

/// Progress of a study, for the binary's bars: stages, each `total` units long.
pub trait Progress: Sync {
    fn stage(&self, name: &str, total: u64);
    fn advance(&self, units: u64);
}

/// Maps `f` over `items` on `threads` threads (at least 1), each taking the next item when it
/// is free; results come back in item order, and the first error once every item has run.
pub fn parallel_map<T: Send, R: Send>(
    items: Vec<T>,
    threads: usize,
    f: impl Fn(T) -> Result<R> + Sync,
) -> Result<Vec<R>> {
    let n = items.len();
    let queue = Mutex::new(items.into_iter().enumerate().rev().collect::<Vec<_>>());
    let results: Mutex<Vec<(usize, Result<R>)>> = Mutex::new(Vec::new());
    std::thread::scope(|s| {
        for _ in 0..threads.clamp(1, n.max(1)) {
            s.spawn(|| {
                loop {
                    let Some((i, item)) = queue.lock().expect("queue").pop() else {
                        break;
                    };
                    let r = f(item);
                    results.lock().expect("results").push((i, r));
                }
            });
        }
    });
    let mut rs = results.into_inner().expect("results");
    rs.sort_by_key(|(i, _)| *i);
    rs.into_iter().map(|(_, r)| r).collect()
}

/// Trains one job's stacked agents on `be` (any backend), writing each policy to its path.
pub fn train_stack<B: Backend>(
    be: &mut B,
    ds: &Dataset,
    job: &TrainJob,
    progress: &(dyn Fn(u64) + Sync),
) -> Result<Vec<Policy>> {
    let mut tr = Trainer::new(
        be,
        job.cfg.clone(),
        job.agents,
        &ds.transitions,
        ds.meta.env.action_bound as f32,
    )?;
    // The same loop as `visor train` (NaN/Inf guard at every log point).
    let opts = RunOptions {
        log_every: 1000,
        ..Default::default()
    };
    let mut done = 0;
    run_training(be, &mut tr, &ds.meta.rig, &opts, |st| {
        progress(st.step - done);
        done = st.step;
    })
    .map_err(|e| {
        Error::config(
            "training",
            format!("{:?} seed {}: {e}", job.cfg.algo, job.cfg.seed),
        )
    })?;
    let mut out = Vec::new();
    for k in 0..job.agents {
        let p = tr.policy(be, k, &ds.meta.rig);
        if let Some(path) = job.outs.get(k) {
            save_policy(&p, path)?;
        }
        out.push(p);
    }
    Ok(out)
}
