//! Training jobs run on the cores at hand: one trainer per thread, each on a one-thread CPU
//! backend (two trainers on two cores beat one trainer split over both, and never contend).
//! `visor reproduce` and `visor sweep` both train through here.

use std::borrow::Cow;
use std::path::PathBuf;
use std::sync::{Arc, Mutex};

use crate::algo::run::{RunOptions, run as run_training};
use crate::algo::{Policy, TrainConfig, TrainData, Trainer, save_policy, train_memory};
use crate::dataset::Dataset;
use crate::error::{Error, Result};
use crate::tensor::{Backend, Cpu, Simd};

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

/// `job` cut into stacks of at most as many agents as keep a stack within [`STACK_BYTES`](crate::algo::STACK_BYTES)
/// (stacking saves per-op overhead only; past the caches a stack streams every agent's state on
/// every op, where lone runs keep theirs close)
/// (consecutive seeds, their output paths with them). A stacked agent trains bit for bit as a
/// lone run of its seed, so the cut changes no policy.
pub fn stacks(job: &TrainJob, ds: &Dataset) -> Vec<TrainJob> {
    let per = stack_limit(&job.cfg, ds).min(job.agents.max(1));
    (0..job.agents)
        .step_by(per)
        .map(|k0| {
            let k1 = (k0 + per).min(job.agents);
            TrainJob {
                dataset: job.dataset,
                cfg: TrainConfig {
                    seed: job.cfg.seed + k0 as u64,
                    ..job.cfg.clone()
                },
                agents: k1 - k0,
                outs: job.outs.get(k0..k1).map(<[_]>::to_vec).unwrap_or_default(),
            }
        })
        .collect()
}

/// The most agents of `cfg` on `ds` that one CPU stack holds within [`STACK_BYTES`](crate::algo::STACK_BYTES) (at least
/// one).
pub fn stack_limit(cfg: &TrainConfig, ds: &Dataset) -> usize {
    let t = &ds.transitions;
    crate::algo::stack_limit(cfg, t.state_dim, t.action_dim)
}

/// Runs `jobs` on `threads` threads (at least 1), each on the CPU kernels of `simd` (lowered to
/// what the CPU has); returns each job's policies, in job order. Each job trains as the
/// [`stacks`] it cuts into, spread over the threads like jobs.
/// `progress` advances by the agent-steps each log point adds (training steps times the stack's
/// agents), and is told when memory allows fewer trainings at once than `threads`. The first
/// failure is returned once the other jobs have finished.
pub fn train_all(
    datasets: &[Dataset],
    jobs: Vec<TrainJob>,
    threads: usize,
    simd: Simd,
    progress: &dyn Progress,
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
    let copy = data_copies(&jobs);
    // The stacks of the jobs sharing a copy run one after another, so that a copy lives only
    // while one of its stacks trains (what `threads_that_fit` assumes).
    let mut order: Vec<usize> = (0..jobs.len()).collect();
    order.sort_by_key(|&i| copy[i]);
    let mut cut = Vec::new();
    let mut owner = Vec::new();
    for i in order {
        let j = &jobs[i];
        for s in stacks(j, &datasets[j.dataset]) {
            cut.push(s);
            owner.push(i);
        }
    }
    let need: Vec<StackNeed> = cut
        .iter()
        .zip(&owner)
        .map(|(j, &i)| {
            let t = &datasets[j.dataset].transitions;
            let m = train_memory(&j.cfg, j.agents, t.state_dim, t.action_dim, t.len());
            StackNeed {
                own: m.map_or(u64::MAX, |m| m.bytes - m.data),
                data: m.map_or(0, |m| m.data),
                copy: copy[i],
            }
        })
        .collect();
    let available = crate::memory::available();
    let fit = threads_that_fit(threads, &need, available);
    if let (Some(have), true) = (available, fit < threads.min(cut.len())) {
        progress.note(&format!(
            "training {fit} run(s) at a time, not {}: {} of memory available",
            threads.min(cut.len()),
            crate::memory::gib(have)
        ));
    }
    let shared: Vec<Mutex<SharedData>> = jobs.iter().map(|_| Mutex::default()).collect();
    for &i in &owner {
        shared[copy[i]].lock().expect("shared data").left += 1;
    }
    let stacks: Vec<(usize, TrainJob)> = owner.iter().copied().zip(cut).collect();
    let trained = parallel_map(stacks, fit, |(i, job)| {
        let ds = &datasets[job.dataset];
        let mut be = Cpu::new().with_simd(simd);
        let slot = &shared[copy[i]];
        let data = shared_data(slot, &mut be, ds, &job);
        let pols = data.and_then(|d| {
            let tr = Trainer::sharing(&mut be, job.cfg.clone(), job.agents, &d);
            train_trainer(&mut be, tr, ds, &job, &|n| progress.advance(n))
        });
        // The last stack on the copy lets it go.
        let mut slot = slot.lock().expect("shared data");
        slot.left -= 1;
        if slot.left == 0 {
            slot.data = None;
        }
        pols
    })?;
    let mut out: Vec<Vec<Policy>> = jobs.iter().map(|_| Vec::new()).collect();
    for (i, pols) in owner.into_iter().zip(trained) {
        out[i].extend(pols);
    }
    Ok(out)
}

/// Which encoded copy of its dataset each job trains on: the first job on the same dataset
/// whose trainers encode it alike ([`TrainConfig::encodes_data_like`]), or itself. So a
/// sweep's points that differ in anything but the encoding share one copy, as a job's seeds do.
pub fn data_copies(jobs: &[TrainJob]) -> Vec<usize> {
    (0..jobs.len())
        .map(|i| {
            (0..i)
                .find(|&j| {
                    jobs[j].dataset == jobs[i].dataset
                        && jobs[j].cfg.encodes_data_like(&jobs[i].cfg)
                })
                .unwrap_or(i)
        })
        .collect()
}

/// What one stack needs in memory while it trains.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct StackNeed {
    /// Bytes of its own: networks, Adam moments, minibatch buffers.
    pub own: u64,
    /// Bytes of the encoded dataset it trains on, which the stacks sharing it hold once.
    pub data: u64,
    /// Which encoded copy that is: stacks with the same number share one.
    pub copy: usize,
}

/// How many of `threads` stacks can train at once when each needs `need[i]` and `available`
/// bytes are free: each trainer checks its own needs when it starts, so this keeps a set that
/// fits one at a time from running out of memory together. Assumes the largest stacks run side
/// by side, each with a different copy (the largest): [`train_all`] hands out stacks in order,
/// those sharing a copy one after another, so a copy lives only while one of its stacks
/// trains, and at most as many copies live as stacks train. At least one (a stack too big alone
/// is refused by its trainer, by name).
pub fn threads_that_fit(threads: usize, need: &[StackNeed], available: Option<u64>) -> usize {
    let Some(have) = available else {
        return threads.max(1);
    };
    let down = |v: &mut Vec<u64>| v.sort_unstable_by(|a, b| b.cmp(a));
    let mut own: Vec<u64> = need.iter().map(|n| n.own).collect();
    down(&mut own);
    let mut per_copy = std::collections::BTreeMap::<usize, u64>::new();
    for n in need {
        let d = per_copy.entry(n.copy).or_default();
        *d = (*d).max(n.data);
    }
    let mut data: Vec<u64> = per_copy.into_values().collect();
    down(&mut data);
    let mut sum = 0u64;
    let fit = own
        .iter()
        .enumerate()
        .take_while(|&(i, &o)| {
            sum = sum
                .saturating_add(o)
                .saturating_add(data.get(i).copied().unwrap_or(0));
            sum <= have
        })
        .count();
    fit.clamp(1, threads.max(1))
}

/// Progress of a study, for the binary's bars: stages, each `total` units long.
pub trait Progress: Sync {
    fn stage(&self, name: &str, total: u64);
    fn advance(&self, units: u64);
    /// A line for the user on how the study runs (such as fewer trainings at once than asked).
    fn note(&self, line: &str);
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

/// An encoded dataset while any stack that shares it is still to train: built by the first
/// that starts, dropped by the last that ends.
#[derive(Default)]
struct SharedData {
    data: Option<Arc<TrainData<Cpu>>>,
    left: usize,
}

/// The encoded dataset in `slot`, encoding it for `job` (after the checks a trainer of its
/// own makes) if no stack sharing it has yet. The lock is held while encoding: another stack
/// sharing it waits for the copy rather than make its own.
fn shared_data(
    slot: &Mutex<SharedData>,
    be: &mut Cpu,
    ds: &Dataset,
    job: &TrainJob,
) -> Result<Arc<TrainData<Cpu>>> {
    let mut slot = slot.lock().expect("shared data");
    if let Some(d) = &slot.data {
        return Ok(Arc::clone(d));
    }
    let bound = ds.meta.env.action_bound as f32;
    let d = TrainData::new(
        be,
        &job.cfg,
        job.agents,
        Cow::Borrowed(&ds.transitions),
        bound,
    )
    .map_err(|e| Error::config("training", format!("{}: {e}", job_name(job))))?;
    let d = Arc::new(d);
    slot.data = Some(Arc::clone(&d));
    Ok(d)
}

fn job_name(job: &TrainJob) -> String {
    format!("{:?} seed {}", job.cfg.algo, job.cfg.seed)
}

/// Trains one job's stacked agents on `be` (any backend), writing each policy to its path;
/// `progress` gets agent-steps.
pub fn train_stack<B: Backend>(
    be: &mut B,
    ds: &Dataset,
    job: &TrainJob,
    progress: &(dyn Fn(u64) + Sync),
) -> Result<Vec<Policy>> {
    let tr = Trainer::new(
        be,
        job.cfg.clone(),
        job.agents,
        &ds.transitions,
        ds.meta.env.action_bound as f32,
    );
    train_trainer(be, tr, ds, job, progress)
}

/// [`train_stack`] of a trainer already built (or the error building it gave).
fn train_trainer<B: Backend>(
    be: &mut B,
    tr: Result<Trainer<B>>,
    ds: &Dataset,
    job: &TrainJob,
    progress: &(dyn Fn(u64) + Sync),
) -> Result<Vec<Policy>> {
    let named = |e: Error| Error::config("training", format!("{}: {e}", job_name(job)));
    let mut tr = tr.map_err(named)?;
    // The same loop as `visor train` (NaN/Inf guard at every log point).
    let opts = RunOptions {
        log_every: 1000,
        ..Default::default()
    };
    let mut done = 0;
    run_training(be, &mut tr, &ds.meta.rig, &opts, |st| {
        progress((st.step - done) * job.agents as u64);
        done = st.step;
    })
    .map_err(named)?;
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

#[cfg(test)]
mod tests {
    use super::{StackNeed, threads_that_fit};

    /// Stacks of `own` GiB each, job by job, each job's copy `data` GiB.
    fn stacks(jobs: &[(u64, u64, usize)]) -> Vec<StackNeed> {
        let gib = 1u64 << 30;
        let mut out = Vec::new();
        for (job, &(own, data, n)) in jobs.iter().enumerate() {
            for _ in 0..n {
                out.push(StackNeed {
                    own: own * gib,
                    data: data * gib,
                    copy: job,
                });
            }
        }
        out
    }

    #[test]
    fn concurrent_trainings_are_capped_to_what_fits_together() {
        let gib = 1u64 << 30;
        // Two 6 GiB runs and a 1 GiB one on 10 GiB: only one of the big ones at a time.
        let three = stacks(&[(1, 0, 1), (6, 0, 1), (6, 0, 1)]);
        assert_eq!(threads_that_fit(2, &three, Some(10 * gib)), 1);
        assert_eq!(threads_that_fit(2, &three, Some(13 * gib)), 2);
        // Never more than asked, never fewer than one, unlimited where the OS does not say.
        assert_eq!(
            threads_that_fit(2, &stacks(&[(1, 0, 8)]), Some(100 * gib)),
            2
        );
        assert_eq!(threads_that_fit(4, &stacks(&[(20, 0, 1)]), Some(gib)), 1);
        assert_eq!(threads_that_fit(2, &[], Some(gib)), 1);
        let huge = StackNeed {
            own: u64::MAX,
            data: 0,
            copy: 0,
        };
        assert_eq!(threads_that_fit(3, &[huge; 4], None), 3);
    }

    #[test]
    fn the_stacks_of_one_job_count_its_dataset_once() {
        let gib = 1u64 << 30;
        // Two seeds of one job on a 6 GiB dataset: 1 + 1 + 6 fits in 10 GiB, side by side.
        assert_eq!(
            threads_that_fit(2, &stacks(&[(1, 6, 2)]), Some(10 * gib)),
            2
        );
        // Two jobs, each with its own copy: 1 + 1 + 6 + 6 does not.
        let two_jobs = stacks(&[(1, 6, 1), (1, 6, 1)]);
        assert_eq!(threads_that_fit(2, &two_jobs, Some(10 * gib)), 1);
        assert_eq!(threads_that_fit(2, &two_jobs, Some(14 * gib)), 2);
        // The largest copies and the largest stacks are assumed together, whichever job.
        let mixed = stacks(&[(4, 1, 1), (1, 5, 3)]);
        assert_eq!(threads_that_fit(3, &mixed, Some(11 * gib)), 2);
        assert_eq!(threads_that_fit(3, &mixed, Some(10 * gib)), 1);
    }
}
